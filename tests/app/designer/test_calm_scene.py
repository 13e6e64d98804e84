"""A calm scene: drag handles on the selected obstacle only, labels that never pile up, a path label
that covers no obstacle's, and a clicked start's label gone with the next edit."""

from __future__ import annotations

import math

import numpy as np
import pytest
import viser

from app.designer import geometry as geo
from app.designer.panels.scene import ScenePanel, obstacle_labels
from planner import Scenario, load_scenario

from .conftest import SCENARIOS, FakePlanner
from .test_sweep_compare import Harness


def _scene(server: viser.ViserServer, scenario: Scenario) -> tuple[Harness, ScenePanel]:
    h = Harness(server, FakePlanner(auto=True), scenario)
    scene: ScenePanel = h.add(ScenePanel(h.ctx))
    h.mark("scenario")
    h.render()
    return h, scene


def _handles_shown(scene: ScenePanel) -> list[str]:
    return [oid for oid, n in scene._obstacles.items() if not n["gizmo"].disable_axes]


def test_only_the_selected_obstacle_shows_its_drag_handles(server: viser.ViserServer, scn1: Scenario) -> None:
    h, scene = _scene(server, scn1)
    try:
        assert _handles_shown(scene) == []
        h.ctx.select("bus")
        h.render()
        assert _handles_shown(scene) == ["bus"]
        assert not scene._obstacles["bus"]["gizmo"].disable_rotations
        h.ctx.select("static_car_3")
        h.render()
        assert _handles_shown(scene) == ["static_car_3"]
        h.ctx.select(None)
        h.render()
        assert _handles_shown(scene) == []
    finally:
        h.close()


def test_a_rooms_fixed_scene_shows_no_handles(server: viser.ViserServer, scn1: Scenario) -> None:
    h, scene = _scene(server, scn1)
    try:
        h.session.fix_all_but_weights("the room's scenario")
        h.ctx.select("bus")
        h.render()
        assert _handles_shown(scene) == []
    finally:
        h.close()


@pytest.mark.parametrize("name", ["scenario1", "scenario2", "scenario2_child"])
def test_no_two_labels_stand_closer_than_the_group_radius(name: str) -> None:
    sc = load_scenario(SCENARIOS / f"{name}.json")
    labels = obstacle_labels(sc)
    at = {o.id: o.position for o in sc.obstacles}
    shown = list(labels)
    for i, a in enumerate(shown):
        for b in shown[i + 1:]:
            assert math.dist(at[a], at[b]) >= geo.LABEL_GROUP_RADIUS, (a, b)
    named = "\n".join(labels.values())
    for o in sc.obstacles:  # every obstacle is named in one label
        assert named.count(f"{o.display_name}\n") + named.count(f"{o.display_name} · ") == 1, o.id


def test_scenario2s_four_pedestrians_share_one_label(server: viser.ViserServer) -> None:
    sc = load_scenario(SCENARIOS / "scenario2.json")
    group = [o.id for o in sc.obstacles if o.id in {"pedestrian_3", "pedestrian_4", "pedestrian_5", "pedestrian_6"}]
    assert len(group) == 4
    h, scene = _scene(server, sc)
    try:
        shown = [oid for oid in group if scene._obstacles[oid]["label"].visible]
        assert len(shown) == 1
        text = scene._obstacles[shown[0]]["label"].text
        assert all(f"{oid} · C = 40" in text for oid in group)
    finally:
        h.close()


def test_a_crowd_is_named_in_five_lines_and_counted() -> None:
    from tests.conftest import street

    crowd = street([{"id": f"p{i}", "kind": "pedestrian", "position": [12.0 + 0.8 * i, 2.0]} for i in range(8)])
    (text,) = obstacle_labels(crowd).values()
    assert text.splitlines() == [f"p{i} · C = 40" for i in range(5)] + ["and 3 more"]


def test_the_path_label_stands_where_the_path_is_farthest_from_every_obstacle() -> None:
    path = np.column_stack([np.linspace(0.0, 20.0, 21), np.zeros(21)])
    assert geo.clear_spot(path, [(20.0, 0.5), (0.0, 1.0)]) == (10.0, 0.0)
    assert geo.clear_spot(path, []) == (20.0, 0.0)


def test_a_clicked_starts_label_goes_with_the_next_edit(server: viser.ViserServer, scn1: Scenario) -> None:
    h, scene = _scene(server, scn1)
    try:
        h.show_plan()
        result = h.replanner.state.result
        assert result is not None
        cand = type("Start", (), {"trajectory": result.trajectory, "seed": "left", "J1": 12.5, "status": "optimal"})()
        scene.show_candidate(0, cand)
        assert scene._candidate_label is not None
        assert h.session.set_severity("car", 5.0).ok
        h.render()
        assert scene._candidate_label is None
    finally:
        h.close()


def test_the_sweeps_board_goes_away_with_the_camera_when_another_part_takes_the_scene(
        server: viser.ViserServer) -> None:
    from types import SimpleNamespace

    from app.designer.panels.base import set_value
    from app.designer.panels.scene import frame_camera
    from app.designer.panels.sweep import SweepPanel
    from tests.planner.studies.test_sweep import tiny

    from .test_sweep_compare import inline_runner

    h = Harness(server, FakePlanner(auto=True), tiny())
    cam = h.ctx.client.camera = SimpleNamespace(fov=1.0, position=(0.0, 0.0, 0.0), look_at=(0.0, 0.0, 0.0),
                                                up_direction=(0.0, 0.0, 1.0))
    street = SimpleNamespace(fov=1.0, position=None, look_at=None, up_direction=None)
    frame_camera(street, h.session.scenario)
    panel: SweepPanel = h.add(SweepPanel(h.ctx, inline_runner()))
    try:
        for c in panel.count:
            set_value(c, 2)
        job = panel.start_sweep()
        assert job is not None
        h.until(lambda: not job.running and panel.map_cells == 4)
        board = panel.board._nodes[0]
        assert board.visible and cam.position != street.position  # zoomed out to show the board too
        h.ctx.focus("compare")
        h.render()
        assert not board.visible and (cam.position, cam.look_at) == (street.position, street.look_at)
        panel.look_at_map()  # the Sweep tab's button brings both back
        h.render()
        assert board.visible and cam.position != street.position
        h.ctx.focus("street")  # a drag or a load
        h.render()
        assert not board.visible and cam.position == street.position
    finally:
        h.close()
