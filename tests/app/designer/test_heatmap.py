"""The heat-map layer: planner values on the grid, adaptive resolution under the budget, sharp colours."""

from __future__ import annotations

import re

import numpy as np
import pytest
import viser

from app.designer.heatmap import (
    AdaptiveHeatmap,
    Bounds,
    ColourScale,
    ScaleChoice,
    colorize,
    colour_scale,
    legend_html,
    room_scale,
    scene_bounds,
    sharp_texture,
)
from app.designer.panels.base import set_value
from app.designer.panels.scene import ScenePanel
from app.rooms.heatmap_scale import check_scale_top
from planner import Scenario, parse_scenario
from planner.formulation.evaluate import severity_field
from planner.formulation.geometry import footprint_of
from planner.model.presets import SEVERITY_PRESETS

from .conftest import FakePlanner
from .test_sweep_compare import Harness


class FakeClock:
    """A field function whose cost is ``per_cell`` seconds of a fake clock for each grid cell."""

    def __init__(self, per_cell: float) -> None:
        self.now = 0.0
        self.per_cell = per_cell
        self.sizes: list[int] = []

    def clock(self) -> float:
        return self.now

    def field(self, scenario, t, xs, ys, ego_speed=None, ego_heading=None):
        xs, ys = np.broadcast_arrays(xs, ys)
        self.now += self.per_cell * xs.size
        self.sizes.append(xs.size)
        return np.zeros(xs.shape)


def test_values_are_the_planners_severity_field(scn1: Scenario) -> None:
    hm = AdaptiveHeatmap(budget_s=10.0)
    b = Bounds(10.0, 30.0, -6.0, 6.0)
    frame = hm.compute(scn1, 0.5, ego_speed=8.0, ego_heading=3.0, bounds=b)
    ny, nx = frame.shape
    c = frame.cell
    j, i = ny // 3, nx // 2
    expect = severity_field(scn1, 0.5, np.array(b.x0 + (i + 0.5) * c), np.array(b.y0 + (j + 0.5) * c), 8.0, 3.0)
    assert frame.values[j, i] == pytest.approx(float(expect))
    assert frame.values.max() > 0  # the bus and the parked cars lie in these bounds


def test_resolution_coarsens_to_meet_the_budget_and_refines_when_cheap(scn1: Scenario) -> None:
    fc = FakeClock(per_cell=1e-5)  # 0.5 m cells over scenario 1's reach: far over 50 ms
    hm = AdaptiveHeatmap(budget_s=0.05, field_fn=fc.field, clock=fc.clock)
    b = scene_bounds(scn1)
    times = []
    for _ in range(6):
        f = hm.compute(scn1, 0.0, bounds=b)
        times.append(f.elapsed_s)
    assert times[0] > 0.05
    assert all(t <= 0.05 for t in times[2:]), times
    coarse = hm.cell
    fc.per_cell = 1e-8  # a hundred times cheaper: the grid refines back towards the finest level
    for _ in range(12):
        f = hm.compute(scn1, 0.0, bounds=b)
        assert f.elapsed_s <= 0.05
    assert hm.cell < coarse and hm.cell == hm.levels[0]


def test_real_update_stays_near_budget_after_adapting(scn1: Scenario) -> None:
    hm = AdaptiveHeatmap(budget_s=0.05)
    frames = [hm.compute(scn1, 1.0) for _ in range(5)]
    # a loaded 2-core machine may exceed it now and then; the adaptation must have reacted: every
    # frame over the budget is followed by a coarser one, unless it already had the coarsest cells
    for f, after in zip(frames[:-1], frames[1:], strict=True):
        assert f.elapsed_s <= hm.budget_s or after.cell > f.cell or f.cell == hm.levels[-1], (f.elapsed_s, f.cell)


def test_colours_are_sharp_transparent_at_zero_and_rows_keep_grid_order() -> None:
    v = np.zeros((3, 4))
    v[2, 0] = 100.0  # highest y row, first column
    rgba = colorize(v, vmax=100.0)
    assert rgba.shape == (3, 4, 4) and rgba.dtype == np.uint8
    assert rgba[2, 0, 3] > 200 and rgba[0, 0, 3] == 0  # viser puts image row 0 at the plane's -y edge
    tex = sharp_texture(rgba, max_pixels=24)
    assert tex.shape == (18, 24, 4)
    assert (tex[12:, :6] == rgba[2, 0]).all() and (tex[6:12, :6] == rgba[1, 0]).all()


def test_legend_states_scale_and_units() -> None:
    html = legend_html(ColourScale(400.0, "colour scale: automatic", clips=False), 0.5, 1.5)
    assert "C·m/s" in html and ">400<" in html and ">0<" in html and "t = 1.5 s" in html and "0.5 m" in html
    assert "colour scale: automatic" in html and "≥" not in html
    assert "http" not in html


def test_a_clipping_scale_says_at_or_above_at_its_top_and_draws_above_it_at_the_top_colour() -> None:
    html = legend_html(ColourScale(2000.0, "colour scale: fixed by you", clips=True), 0.5, 0.0)
    assert ">≥2000<" in html and ">1000<" in html
    rgba = colorize(np.array([[2000.0, 9000.0]]), vmax=2000.0)
    assert (rgba[0, 0] == rgba[0, 1]).all()


# ---------------------------------------------------------------------------- the colour scale
def field_of(scenario: Scenario) -> np.ndarray:
    return AdaptiveHeatmap(budget_s=10.0, min_cell=1.0, max_cell=1.0).compute(scenario, 0.0, ego_speed=8.0).values


def with_pedestrians_c(scenario: Scenario, c: float) -> Scenario:
    """The scenario with the C of its pedestrians' kind set to ``c`` (the Severity tab's "C pedestrian")."""
    table = {**scenario.severity_table, "pedestrian": c}
    return scenario.model_copy(update={"severity_table": table})


def scales(choice: ScaleChoice, *scenarios: Scenario) -> list[float]:
    return [colour_scale(choice, s, field_of(s)).top for s in scenarios]


def two_pedestrians(scenario: Scenario, apart: bool) -> Scenario:
    """Scenario 1's standing pedestrian and a copy of it, 30 m away or moved onto it."""
    first = scenario.obstacle("pedestrian_1")
    other = first.model_copy(update={"id": "other", "position": (first.position[0] + 20, first.position[1] - 23)})
    two = scenario.model_copy(update={"obstacles": [first, other]})
    return two if apart else two.with_obstacle_moved("other", -20.0, 23.0)


def test_the_presets_scale_stays_when_a_c_changes_or_an_obstacle_moves(scn1: Scenario) -> None:
    child = scn1.model_copy(deep=True)
    child.obstacles[4].severity = 5.0  # an obstacle's own C
    low = with_pedestrians_c(scn1, 5.0)  # the pedestrians' C from 40 to 5
    top, *others = scales(ScaleChoice(), scn1, child, low, two_pedestrians(scn1, True), two_pedestrians(scn1, False))
    assert others == [top, top, top, top]
    ego = scn1.ego
    discs = len(footprint_of(ego).offsets)
    assert top == pytest.approx(40.0 * (ego.speed + ego.accel_limits[1] * scn1.horizon.duration) * discs)
    setting_2 = scn1.model_copy(update={"severity_table": {**scn1.severity_table, "pedestrian": 200.0,
                                                           "bicycle": 200.0}})
    assert scales(ScaleChoice(), setting_2) == [pytest.approx(5 * top)]  # another preset, another scale


def test_the_automatic_scale_follows_every_edit(scn1: Scenario) -> None:
    apart = two_pedestrians(scn1, True)
    top, low, together = scales(ScaleChoice("automatic"), apart, with_pedestrians_c(apart, 5.0),
                                two_pedestrians(scn1, False))
    assert top == pytest.approx(float(field_of(apart).max()))
    assert low == pytest.approx(top / 8) and together == pytest.approx(2 * top)  # the C from 40 to 5; a move


def test_a_custom_top_is_the_scale(scn1: Scenario) -> None:
    scale = colour_scale(ScaleChoice("custom", 2000.0), scn1, field_of(scn1))
    assert (scale.top, scale.clips) == (2000.0, True)
    assert scale.words == "colour scale: fixed by you (Scene tab) at 2000 C·m/s"
    assert check_scale_top(" 1e3 ") == 1000.0


@pytest.mark.parametrize(("bad", "says"), [
    (0.0, "above 0"), (-5, "above 0"), (float("nan"), "finite"), (float("inf"), "finite"),
    ("lots", "'lots' is not a number"), ("", "'' is not a number"), (True, "not a boolean"), (None, "not NoneType"),
])
def test_a_bad_custom_top_is_refused_naming_what_is_wrong(bad: object, says: str) -> None:
    with pytest.raises(ValueError, match="heat-map scale top") as err:
        ScaleChoice("custom", bad)  # type: ignore[arg-type]
    assert says in str(err.value)


def test_the_legend_says_which_scale_is_in_force(scn1: Scenario) -> None:
    v = field_of(scn1)
    words = {name: colour_scale(choice, scn1, v).words for name, choice in {
        "preset": ScaleChoice(), "automatic": ScaleChoice("automatic"),
        "room": room_scale(2000.0), "room preset": room_scale(None)}.items()}
    assert words["preset"].startswith("colour scale: fixed by the severity preset 'setting_1': 0–")
    assert words["automatic"].startswith(f"colour scale: automatic: this view's maximum {v.max():.0f} C·m/s")
    assert "changes with every edit" in words["automatic"]
    assert words["room"] == "colour scale: fixed by the room (facilitator) at 2000 C·m/s"
    assert words["room preset"].startswith(
        "colour scale: fixed by the room (facilitator) to the severity preset 'setting_1'")


# ---------------------------------------------------------------------------- the Scene tab's selector
def top_tick(legend: str) -> str:
    return re.findall(r">(≥?\d+)</span>", legend)[-1]


def test_the_scene_tabs_selector_picks_the_scale_and_a_room_overrides_it(server: viser.ViserServer,
                                                                          scn1: Scenario) -> None:
    h = Harness(server, FakePlanner(auto=True), scn1)
    legends: list[str] = []
    h.ctx.legend_fn = legends.append
    scene: ScenePanel = h.add(ScenePanel(h.ctx, heatmap_budget_s=10.0))

    def legend() -> str:
        h.mark("heat")
        h.render()
        return legends[-1]

    try:
        first = legend()
        assert "fixed by the severity preset &#x27;setting_1&#x27;" in first and top_tick(first).startswith("≥")
        assert h.session.set_severity("pedestrian", 5.0).ok  # the default, fixed: an edit keeps the colours
        assert top_tick(legend()) == top_tick(first)
        set_value(scene.scale, "automatic (this view's maximum)")
        auto = legend()
        assert "automatic: this view&#x27;s maximum" in auto and top_tick(auto) != top_tick(first)
        set_value(scene.scale, "fixed: my own top")
        assert scene.scale_top.visible
        set_value(scene.scale_top, 2000.0)
        assert "fixed by you (Scene tab) at 2000 C·m/s" in legend() and top_tick(legends[-1]) == "≥2000"
        set_value(scene.scale_top, -3.0)  # refused, said, and the last good top stays
        assert "must be above 0" in scene.scale_note.content and top_tick(legend()) == "≥2000"

        scene.room_scale = lambda: room_scale(1500.0)  # the tab is in a room: the room's scale wins
        h.mark("room")
        h.render()
        assert scene.scale.disabled and scene.scale.value == "fixed by the room (facilitator)"
        assert "facilitator sets the heat-map scale" in scene.scale_note.content
        assert "fixed by the room (facilitator) at 1500 C·m/s" in legend()
    finally:
        h.close()


def test_the_preset_scale_is_the_loaded_scenes_whatever_weights_a_tab_has_edited(scn1: Scenario) -> None:
    """Setting 2 by hand (pedestrians and bicycles at 200) in one tab of a room must not move its
    scale away from its neighbours': the preset is the scene's as loaded."""
    d = scn1.to_json_dict()
    d["severity_table"].update(pedestrian=200.0, bicycle=200.0)
    edited = parse_scenario(d)
    v = field_of(scn1)
    same = colour_scale(ScaleChoice(), edited, v, preset_from=scn1)
    assert same.top == colour_scale(ScaleChoice(), scn1, v).top
    assert colour_scale(ScaleChoice(), edited, v).top > same.top  # (its own table would say setting 2)


def test_a_standing_ego_keeps_a_scale_of_one_metre_a_second(scn1: Scenario) -> None:
    d = scn1.to_json_dict()
    d["ego"]["speed"] = 0.0
    d["ego"]["accel_limits"] = [d["ego"]["accel_limits"][0], 0.0]
    still = parse_scenario(d)
    top = colour_scale(ScaleChoice(), still, field_of(still)).top
    assert top == max(SEVERITY_PRESETS["setting_1"].values()) * 1.0 * len(footprint_of(still.ego).offsets)
