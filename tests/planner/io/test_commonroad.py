"""CommonRoad import and export (planner.io.commonroad) on the real files in tests/data/commonroad/.

The files are BSD-3 CommonRoad scenarios (see tests/data/commonroad/LICENSES.md).  Expected
counts and kinds are the facts of each file (listed in that LICENSES.md table), cross-checked
against commonroad-io's own reading of the file.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("commonroad", reason="CommonRoad tests need the extra csplan[commonroad]")

from planner import ScenarioError, plan  # noqa: E402
from planner.cli.main import main as cli_main  # noqa: E402
from planner.io.commonroad import (  # noqa: E402
    DEFAULT_VEHICLE,
    ROAD_BEHIND,
    TYPE_TO_KIND,
    import_commonroad,
    read_commonroad,
    scenario_xml,
    solution_xml,
)
from planner.model.presets import SEVERITY_PRESETS, ObstacleKind  # noqa: E402
from planner.model.scenario import load_scenario  # noqa: E402
from planner.result import Trajectory  # noqa: E402
from tests.conftest import GENEROUS  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "data" / "commonroad"
FILES = sorted(DATA.glob("*.xml"))
TUTORIAL_PATH = DATA / "ZAM_Tutorial-1_2_T-1.xml"

# file -> (CommonRoad types of the obstacles we keep, ids dropped as the ego's copy)
EXPECTED: dict[str, tuple[Counter[str], set[str]]] = {
    "BEL_Putte-8_2_T-1.xml": (Counter(car=8, bus=1, motorcycle=1), set()),
    "OSC_PedestrianCollision-1_1_T-1.xml": (Counter(pedestrian=1), {"34"}),
    "OSC_PedestrianCollision-1_1_T-26.xml": (Counter(pedestrian=1), {"34"}),
    "ZAM_Tutorial-1_2_T-1.xml": (Counter(car=2, parkedVehicle=1), set()),
    "ZAM_Loading_Bay-1_1_T.xml": (Counter(), set()),  # 67 road boundaries, skipped by default
    "test_reading_all.xml": (Counter(unknown=2, building=1), {"2"}),  # phantom skipped by default
    "ZAM_Zip-1_56_T-1.xml": (Counter(car=3), set()),  # the legacy 2018b format: commonroad-io reads it
}


def straight(sc_ego: object, n: int, duration: float) -> Trajectory:
    """A constant-speed straight path for the export tests (any trajectory will do)."""
    e = sc_ego
    t = np.linspace(0.0, duration, n + 1)
    x = e.position[0] + e.speed * t * math.cos(e.heading)  # type: ignore[attr-defined]
    y = e.position[1] + e.speed * t * math.sin(e.heading)  # type: ignore[attr-defined]
    states = np.column_stack([x, y, np.full(n + 1, e.heading), np.full(n + 1, e.speed),  # type: ignore[attr-defined]
                              np.zeros(n + 1)])
    return Trajectory(t, states, np.zeros((n, 2)))


def test_every_file_is_covered() -> None:
    assert {f.name for f in FILES} == set(EXPECTED)
    assert (DATA / "LICENSES.md").is_file()
    for f in FILES:  # the authors' attribution stays in each file's header
        assert re.search(r'<commonRoad[^>]*author="[^"]+"', f.read_text(encoding="utf-8")), f.name


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_counts_and_kinds_match_the_file(path: Path) -> None:
    sc = import_commonroad(path)
    types, dropped = EXPECTED[path.name]
    assert Counter(o.source_type for o in sc.obstacles) == types
    for o in sc.obstacles:
        assert o.kind == TYPE_TO_KIND[o.source_type or ""]
        assert sc.severity_value(o) == SEVERITY_PRESETS["setting_1"][o.kind.value]
    ids = {o.id for o in sc.obstacles}
    assert not ids & dropped
    # cross-check with commonroad-io: every obstacle of the file is kept, dropped or skipped
    cr, problems, _ = read_commonroad(path)
    n_file = (len(cr.dynamic_obstacles) + len(cr.static_obstacles) + len(cr.environment_obstacle)
              + len(cr.phantom_obstacle))
    skipped = sum(1 for o in cr.static_obstacles if o.obstacle_type.value == "roadBoundary")
    assert n_file == len(sc.obstacles) + len(dropped) + skipped + len(cr.phantom_obstacle)
    assert sc.source is not None
    assert sc.source.planning_problem_id == next(iter(problems.planning_problem_dict))
    assert sc.source.time_step_size == pytest.approx(cr.dt)


def test_ego_is_the_planning_problem_at_the_rear_axle() -> None:
    sc = import_commonroad(DATA / "ZAM_Tutorial-1_2_T-1.xml")
    _, problems, _ = read_commonroad(DATA / "ZAM_Tutorial-1_2_T-1.xml")
    init = problems.planning_problem_dict[100].initial_state
    e = sc.ego
    assert (e.length, e.width, e.wheelbase) == (DEFAULT_VEHICLE.length, DEFAULT_VEHICLE.width,
                                                DEFAULT_VEHICLE.wheelbase)
    centre = np.array(e.position) + e.wheelbase / 2 * np.array([math.cos(e.heading), math.sin(e.heading)])
    assert centre == pytest.approx(np.asarray(init.position), abs=1e-9)
    assert e.heading == pytest.approx(init.orientation) and e.speed == pytest.approx(init.velocity)
    assert any("default vehicle" in n for n in sc.source.notes)  # type: ignore[union-attr]


def test_ego_copy_is_dropped_and_gives_the_size() -> None:
    path = DATA / "OSC_PedestrianCollision-1_1_T-1.xml"
    sc = import_commonroad(path)
    cr, _, _ = read_commonroad(path)
    copy = next(o for o in cr.dynamic_obstacles if o.obstacle_id == 34)
    assert "34" not in {o.id for o in sc.obstacles}
    assert sc.ego.length == pytest.approx(copy.obstacle_shape.length)
    assert sc.ego.width == pytest.approx(copy.obstacle_shape.width)
    assert any("dropped obstacle 34" in n for n in sc.source.notes)  # type: ignore[union-attr]


@pytest.mark.parametrize("name, oid", [("BEL_Putte-8_2_T-1.xml", "356"), ("ZAM_Tutorial-1_2_T-1.xml", "42"),
                                       ("OSC_PedestrianCollision-1_1_T-1.xml", "35")])
def test_moving_obstacle_at_one_second_matches_the_prediction(name: str, oid: str) -> None:
    sc = import_commonroad(DATA / name)
    cr, _, _ = read_commonroad(DATA / name)
    o_cr = next(o for o in cr.dynamic_obstacles if str(o.obstacle_id) == oid)
    step = round(1.0 / cr.dt)
    state = next(s for s in o_cr.prediction.trajectory.state_list if s.time_step == step)
    x, y, h, vx, vy = sc.obstacle(oid).states(np.array([1.0]))
    assert (float(x[0]), float(y[0])) == pytest.approx(tuple(state.position), abs=1e-6)
    assert math.remainder(float(h[0]) - state.orientation, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
    assert math.hypot(float(vx[0]), float(vy[0])) == pytest.approx(state.velocity, rel=0.05, abs=0.05)


def test_set_based_prediction_is_an_uncertain_position() -> None:
    """The pedestrian of T-26 (a circle of 0.6 m, occupancies growing to 4 m along its walk): its own
    body moves with each step's occupancy, and the occupancy's growth is its position's uncertainty."""
    path = DATA / "OSC_PedestrianCollision-1_1_T-26.xml"
    sc = import_commonroad(path)
    cr, _, _ = read_commonroad(path)
    ped_cr = next(o for o in cr.dynamic_obstacles if o.obstacle_id == 35)
    ped = sc.obstacle("35")
    assert ped.shape == "circle" and ped.length == pytest.approx(2 * ped_cr.obstacle_shape.radius)
    assert ped.uncertainty is not None and ped.trajectory is not None
    assert ped.uncertainty.growth[0] > 0.2 > ped.uncertainty.growth[1]  # the set grows along the walk
    assert any("35: set-based prediction as an uncertain position" in n for n in sc.source.notes)  # type: ignore[union-attr]
    for ts, occ in ped_cr.prediction.occupancies.items():
        k = int(getattr(ts, "start", ts))
        if k > sc.horizon.steps:
            continue
        x, y, *_ = ped.states(np.array([k * cr.dt]))
        centre = occ.shapely_object.minimum_rotated_rectangle.centroid
        assert (float(x[0]), float(y[0])) == pytest.approx((centre.x, centre.y), abs=1e-6), k


def test_set_based_growth_is_read_as_sigma_and_growth(tmp_path: Path) -> None:
    """A file built here: a pedestrian whose occupancy rectangles grow linearly beyond its body, by
    2 sqrt(3) (sigma + growth t) on each side (the set of a position spread evenly with that standard
    deviation); the import gives back sigma and growth."""
    from commonroad.common.file_writer import CommonRoadFileWriter
    from commonroad.common.util import FileFormat
    from commonroad.common.writer.file_writer_interface import OverwriteExistingFile
    from commonroad.geometry.occupancy.rect_occupancy import RectOccupancy
    from commonroad.prediction.prediction import SetBasedPrediction
    from shapely import Point

    src = DATA / "OSC_PedestrianCollision-1_1_T-26.xml"
    cr, problems, _ = read_commonroad(src)
    ped = next(o for o in cr.dynamic_obstacles if o.obstacle_id == 35)
    x0, y0 = (float(v) for v in ped.initial_state.position)
    body = 2 * float(ped.obstacle_shape.radius)
    sigma, growth, heading, speed = (0.1, 0.05), (0.4, 0.1), 0.3, 1.5
    occupancies = {}
    for k in range(1, 31):
        t = k * cr.dt
        side = [body + 2 * math.sqrt(3) * (s + g * t) for s, g in zip(sigma, growth, strict=True)]
        centre = Point(x0 + speed * t * math.cos(heading), y0 + speed * t * math.sin(heading))
        occupancies[k] = RectOccupancy(rect_center=centre, length=side[0], width=side[1], orientation=heading)
    ped.prediction = SetBasedPrediction(1, occupancies)
    path = tmp_path / "growing.xml"
    CommonRoadFileWriter(cr, problems, author="csplan test", affiliation="", source="built in the test", tags=set(),
                         file_format=FileFormat.XML).write_to_file(str(path), OverwriteExistingFile.ALWAYS)
    sc = import_commonroad(path, duration=2.0)
    unc = sc.obstacle("35").uncertainty
    assert unc is not None
    assert unc.sigma == pytest.approx(sigma, abs=1e-3) and unc.growth == pytest.approx(growth, abs=1e-3)


def test_polygons_become_minimum_area_rectangles() -> None:
    sc = import_commonroad(DATA / "test_reading_all.xml")
    cr, _, _ = read_commonroad(DATA / "test_reading_all.xml")
    building = sc.obstacle("1234")
    poly = next(o for o in cr.environment_obstacle if o.obstacle_id == 1234).occupancy.shapely_object
    rect = poly.minimum_rotated_rectangle
    assert building.kind == ObstacleKind.BUILDING and building.shape == "rectangle"
    assert building.length * building.width == pytest.approx(rect.area, rel=1e-9)
    assert building.position == pytest.approx((rect.centroid.x, rect.centroid.y), abs=1e-9)


def test_options_keep_road_boundaries_phantoms_and_pick_a_problem() -> None:
    bay = DATA / "ZAM_Loading_Bay-1_1_T.xml"
    sc = import_commonroad(bay, keep_road_boundaries=True, problem_id=105)
    assert Counter(o.source_type for o in sc.obstacles) == Counter(roadBoundary=67)
    assert sc.source is not None and sc.source.planning_problem_id == 105
    assert sc.horizon.duration == pytest.approx(15.0)  # goal at step 10000, capped by the service limit
    first = import_commonroad(bay)
    assert any("first of 12" in n for n in first.source.notes)  # type: ignore[union-attr]
    with_phantom = import_commonroad(DATA / "test_reading_all.xml", keep_phantoms=True)
    assert Counter(o.source_type for o in with_phantom.obstacles)["phantom"] == 1


def test_map_lanelets_markings_and_edges() -> None:
    path = DATA / "BEL_Putte-8_2_T-1.xml"
    sc = import_commonroad(path)
    cr, _, _ = read_commonroad(path)
    lanelets = cr.lanelet_network.lanelets
    first = [ll for ll in lanelets if not ll.predecessor]  # this map's carriageways all start at its edge
    assert len(sc.map.areas) == len(lanelets) + len(first)
    for ll, behind in zip(first, sc.map.areas[len(lanelets):], strict=True):  # each continued straight back
        quad = np.asarray(behind.polygon)
        assert quad[1] == pytest.approx(ll.left_vertices[0]) and quad[2] == pytest.approx(ll.right_vertices[0])
        assert np.hypot(*(quad[0] - quad[1])) == pytest.approx(ROAD_BEHIND)
    assert any(f"continued straight back by {ROAD_BEHIND:g} m" in n for n in sc.source.notes)  # type: ignore[union-attr]
    ll = cr.lanelet_network.lanelets[0]
    assert np.asarray(sc.map.areas[0].polygon)[: len(ll.left_vertices)] == pytest.approx(ll.left_vertices)
    no_left = sum(1 for ll in cr.lanelet_network.lanelets if ll.adj_left is None)
    assert len(sc.map.road_edges) >= no_left // 2 and sc.map.road_edges
    assert {m.style for m in sc.map.markings} <= {"dashed", "solid"} and sc.map.markings


def test_imported_obstacles_are_labelled_with_their_type_and_the_files_id() -> None:
    sc = import_commonroad(DATA / "OSC_PedestrianCollision-1_1_T-1.xml")
    assert sc.obstacles
    for o in sc.obstacles:
        assert o.label == f"{o.source_type} {o.id}" and o.display_name == o.label


def test_horizon_window_parameter() -> None:
    sc = import_commonroad(DATA / "ZAM_Tutorial-1_2_T-1.xml", duration=1.5)
    assert (sc.horizon.duration, sc.horizon.steps) == (pytest.approx(1.5), 15)
    full = import_commonroad(DATA / "ZAM_Tutorial-1_2_T-1.xml")
    assert full.horizon.steps == 40  # the goal's latest time step
    capped = import_commonroad(DATA / "ZAM_Tutorial-1_2_T-1.xml", max_duration=2.0)
    assert capped.horizon.steps == 20


# ------------------------------------------------------------------ errors


def test_not_xml_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"LICENSES.md: .*not XML"):
        import_commonroad(DATA / "LICENSES.md")


def test_other_xml_is_not_commonroad() -> None:
    with pytest.raises(ScenarioError, match=r"<x\.xml>|not CommonRoad XML: the root element is <svg>"):
        import_commonroad(b"<svg><rect/></svg>", name="x.xml")


def test_unreadable_format_version_names_the_element() -> None:
    data = (DATA / "ZAM_Zip-1_56_T-1.xml").read_bytes().replace(b'commonRoadVersion="2018b"',
                                                                 b'commonRoadVersion="2017a"')
    with pytest.raises(ScenarioError) as err:
        import_commonroad(data, name="old.xml")
    assert err.value.problems[0][0] == "commonRoad.commonRoadVersion"
    assert "old.xml" in str(err.value) and "2017a" in str(err.value)


@pytest.mark.parametrize("angle", ["1e300", "-inf", "nan"])
def test_an_unbounded_orientation_is_refused_before_commonroad_io_reads_it(angle: str) -> None:
    """commonroad-io normalises an angle by subtracting 2 pi in a loop, which never ends for 1e300 or
    infinity: the importer (CLI, API and designer alike) refuses it, naming the file."""
    text = (DATA / "ZAM_Tutorial-1_2_T-1.xml").read_text(encoding="utf-8")
    bad = text.replace("<orientation>0.0</orientation>", f"<orientation>{angle}</orientation>", 1)
    assert bad != text
    with pytest.raises(ScenarioError) as err:
        import_commonroad(bad.encode(), name="spin.xml")
    assert err.value.problems[0][0] == "commonRoad" and "orientation" in err.value.problems[0][1]
    assert "spin.xml" in str(err.value)


def test_no_planning_problem_and_unknown_problem_id() -> None:
    text = (DATA / "ZAM_Tutorial-1_2_T-1.xml").read_text(encoding="utf-8")
    stripped = re.sub(r"<planningProblem .*?</planningProblem>", "", text, flags=re.S)
    with pytest.raises(ScenarioError) as err:
        import_commonroad(stripped.encode(), name="np.xml")
    assert err.value.problems == [("planningProblem", "the file has no planning problem")]
    with pytest.raises(ScenarioError, match=r"no planning problem with id 7; the file has 100"):
        import_commonroad(DATA / "ZAM_Tutorial-1_2_T-1.xml", problem_id=7)


def test_bad_window_and_entity_declarations_are_rejected() -> None:
    with pytest.raises(ScenarioError, match=r"duration: must be a positive number"):
        import_commonroad(TUTORIAL_PATH, duration=float("nan"))
    huge = import_commonroad(TUTORIAL_PATH, duration=1e300)  # capped, not an overflow
    assert huge.horizon.duration == pytest.approx(15.0)
    with pytest.raises(ScenarioError, match=r"may not declare a DTD or entities \(<!DOCTYPE x ...> found at line 1\)"):
        import_commonroad(b'<!DOCTYPE x [<!ENTITY a "b">]><commonRoad commonRoadVersion="2020a"/>', name="e.xml")


def test_export_rejects_a_trajectory_outside_the_horizon() -> None:
    sc = import_commonroad(TUTORIAL_PATH, duration=1.0)
    bad = Trajectory(np.array([0.0, 50.0]), np.zeros((2, 5)), np.zeros((1, 2)))
    with pytest.raises(ScenarioError, match=r"trajectory: ends at 50 s"):
        solution_xml(sc, bad)
    base = straight(sc.ego, sc.horizon.steps, sc.horizon.duration)
    turned = base.states.copy()
    turned[:, 2] += 40 * math.pi  # headings many turns round still export
    wound = Trajectory(base.t, turned, base.controls)
    assert "<orientation>" in solution_xml(sc, wound)


def test_broken_content_is_a_scenario_error_not_a_crash() -> None:
    text = (DATA / "ZAM_Tutorial-1_2_T-1.xml").read_text(encoding="utf-8")
    broken = text.replace("<x>", "<x>nan-", 1)
    with pytest.raises(ScenarioError, match=r"broken.xml: commonRoad: commonroad-io 2026.1 cannot read it"):
        import_commonroad(broken.encode(), name="broken.xml")


# ------------------------------------------------------------------ export and round trip


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_round_trip_keeps_obstacles_within_a_centimetre(path: Path, tmp_path: Path) -> None:
    sc = import_commonroad(path, keep_phantoms=True)
    traj = straight(sc.ego, sc.horizon.steps, sc.horizon.duration)
    (tmp_path / "out.xml").write_text(scenario_xml(sc, traj), encoding="utf-8")
    assert sc.source is not None
    back = import_commonroad(tmp_path / "out.xml", problem_id=sc.source.planning_problem_id)
    t = np.linspace(0.0, sc.horizon.duration, sc.horizon.steps + 1)
    assert {o.id for o in back.obstacles} == {o.id for o in sc.obstacles}  # the planned ego is the copy
    for o in sc.obstacles:
        o2 = back.obstacle(o.id)
        assert o2.shape == o.shape
        assert o2.source_type == (o.source_type if o.source_type != "phantom" else "unknown")  # no phantom type
        assert o2.length == pytest.approx(o.length, abs=0.01) and o2.width == pytest.approx(o.width, abs=0.01)
        a, b = np.array(o.states(t)[:2]), np.array(o2.states(t)[:2])
        assert np.abs(a - b).max() < 0.01, o.id
    assert back.ego.position == pytest.approx(sc.ego.position, abs=0.01)
    assert back.horizon.steps == sc.horizon.steps


def test_exported_scenario_has_the_planned_ego_as_a_dynamic_obstacle(tmp_path: Path) -> None:
    sc = import_commonroad(DATA / "ZAM_Tutorial-1_2_T-1.xml")
    traj = straight(sc.ego, sc.horizon.steps, sc.horizon.duration)
    (tmp_path / "out.xml").write_text(scenario_xml(sc, traj), encoding="utf-8")
    cr, _, _ = read_commonroad(tmp_path / "out.xml")
    known = {int(o.id) for o in sc.obstacles}
    egos = [o for o in cr.dynamic_obstacles if o.obstacle_id not in known]
    assert len(egos) == 1
    last = egos[0].prediction.trajectory.state_list[-1]
    wb = sc.ego.wheelbase
    assert last.position == pytest.approx([traj.states[-1, 0] + wb / 2, traj.states[-1, 1]], abs=1e-3)
    assert len(cr.lanelet_network.lanelets) == len(sc.map.areas)


def test_solution_reads_back_with_commonroad_io(tmp_path: Path) -> None:
    from commonroad.common.solution import CommonRoadSolutionReader, VehicleModel

    sc = import_commonroad(DATA / "BEL_Putte-8_2_T-1.xml")
    traj = straight(sc.ego, sc.horizon.steps, sc.horizon.duration)
    path = tmp_path / "solution.xml"
    path.write_text(solution_xml(sc, traj, computation_time=1.25), encoding="utf-8")
    sol = CommonRoadSolutionReader.open(str(path))
    assert sol.benchmark_id == "KS2:SM1:BEL_Putte-8_2_T-1:2020a"
    pps = sol.planning_problem_solutions[0]
    assert pps.planning_problem_id == 1 and pps.vehicle_model == VehicleModel.KS
    states = pps.trajectory.state_list
    assert [s.time_step for s in states] == list(range(sc.horizon.steps + 1))
    got = np.array([[*s.position, s.orientation, s.velocity, s.steering_angle] for s in states])
    assert got == pytest.approx(traj.states, abs=1e-9)


def test_cli_import_and_export(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "scenario.json"
    assert cli_main(["import", str(DATA / "ZAM_Loading_Bay-1_1_T.xml"), "--problem", "103", "--out", str(out),
                     "--duration", "1.0"]) == 0
    err = capsys.readouterr().err
    assert "planning problem 103" in err and "obstacles 0" in err
    sc = load_scenario(out)
    assert sc.source is not None and sc.source.planning_problem_id == 103
    nested = tmp_path / "new" / "folder" / "scenario.json"  # its folder is made, as `csplan plan --out` makes its own
    assert cli_main(["import", str(DATA / "ZAM_Loading_Bay-1_1_T.xml"), "--problem", "103", "--out", str(nested),
                     "--duration", "1.0"]) == 0
    assert load_scenario(nested).source == sc.source
    assert cli_main(["import", str(DATA / "ZAM_Loading_Bay-1_1_T.xml"), "--problem", "7"]) == 2
    assert "ZAM_Loading_Bay-1_1_T.xml: planningProblem: no planning problem with id 7" in capsys.readouterr().err
    assert cli_main(["import", str(DATA / "LICENSES.md")]) == 2
    # export a result.json written by `csplan plan --out`
    traj = straight(sc.ego, sc.horizon.steps, sc.horizon.duration)
    import json

    result = {"level2": {"trajectory": traj.to_dict()}, "timing": {"total_s": 0.5}}
    (tmp_path / "result.json").write_text(json.dumps(result), encoding="utf-8")
    assert cli_main(["export", str(tmp_path / "result.json"), "--commonroad", str(tmp_path / "cr")]) == 0
    names = sorted(p.name for p in (tmp_path / "cr").iterdir())
    assert names == ["ZAM_Tutorial-1_1_T-1_planned.xml", "solution_ZAM_Tutorial-1_1_T-1.xml"]
    (tmp_path / "bad.json").write_text("{}", encoding="utf-8")
    assert cli_main(["export", str(tmp_path / "bad.json"), "--commonroad", str(tmp_path / "cr"),
                     "--scenario", str(out)]) == 2


# ------------------------------------------------------------------ planning


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_every_imported_scenario_plans(path: Path) -> None:
    # a 1 s window keeps the seven plans affordable; the horizon from the goal time is tested above
    sc = import_commonroad(path, duration=1.0)
    res = plan(sc, options=GENEROUS)
    assert res.status != "failed", res.message
    assert math.isfinite(res.J1_level1) and math.isfinite(res.J2_level2)
    assert res.trajectory.states.shape == (sc.horizon.steps + 1, 5)
    assert res.trajectory.states[0, :2] == pytest.approx(sc.ego.position)


@pytest.mark.parametrize("step", ["0", "nan", "-0.1"])
def test_a_time_step_that_is_not_positive_is_named(step: str) -> None:
    """timeStepSize 0 divided by zero inside the importer (a traceback in the CLI, a 422 that said
    "ZeroDivisionError" over HTTP): now it names the attribute."""
    text = TUTORIAL_PATH.read_text(encoding="utf-8").replace('timeStepSize="0.1"', f'timeStepSize="{step}"', 1)
    with pytest.raises(ScenarioError) as err:
        import_commonroad(text.encode(), name="dt.xml")
    assert err.value.problems[0][0] == "timeStepSize", err.value.problems
    assert "dt.xml" in str(err.value)


@pytest.mark.parametrize("step", ["1e-9", "1e300", "0.6"])
def test_a_time_step_the_model_cannot_plan_is_named_with_its_range(step: str) -> None:
    """1e-9 said "horizon.duration: Input should be greater than or equal to 0.1" (a field the file
    does not have) and 1e300 put the validation library's help URL in the message."""
    text = TUTORIAL_PATH.read_text(encoding="utf-8").replace('timeStepSize="0.1"', f'timeStepSize="{step}"', 1)
    with pytest.raises(ScenarioError) as err:
        import_commonroad(text.encode(), name="dt.xml")
    (path, msg), = err.value.problems
    assert path == "timeStepSize" and err.value.source == "dt.xml"
    assert msg.startswith(f"a time step of {float(step):g} s; CommonRoad time steps here must be between "
                          "0.00025 and 0.5 s"), msg
    assert "pydantic" not in str(err.value) and "Input should" not in str(err.value)


def test_a_goal_sooner_than_the_shortest_horizon_extends_the_horizon_with_a_note() -> None:
    """A 1 ms time step with the goal 40 steps on: 0.04 s, shorter than the model's 0.1 s."""
    text = TUTORIAL_PATH.read_text(encoding="utf-8").replace('timeStepSize="0.1"', 'timeStepSize="0.001"', 1)
    text = re.sub(r"<dynamicObstacle .*?</dynamicObstacle>", "", text, flags=re.S)  # (1000 times as fast)
    sc = import_commonroad(text.encode(), name="dt.xml")
    assert sc.horizon.steps == 100 and sc.horizon.duration == pytest.approx(0.1)
    assert sc.source is not None and any("extended to 0.1 s, the model's shortest" in n for n in sc.source.notes)


def test_an_ego_speed_above_the_model_is_cut_with_a_note() -> None:
    sc = import_commonroad(Path(__file__).resolve().parents[2] / "data" / "red_cr_ego_velocity_500.xml")
    assert sc.ego.speed == 70.0
    assert sc.source is not None and any("500 m/s" in n for n in sc.source.notes)


def test_a_road_limit_the_ego_starts_outside_is_refused_at_import() -> None:
    """test_reading_all's ego starts 1.2 m behind its lanelets: with drivable_area "road" every plan
    failed; the import says so and how to import it instead."""
    path = DATA / "test_reading_all.xml"
    assert import_commonroad(path).drivable_area == "none"
    with pytest.raises(ScenarioError) as err:
        import_commonroad(path, drivable_area="road")
    assert err.value.problems[0][0] == "drivable_area"
    assert "starts off the drivable area" in str(err.value) and "'none'" in str(err.value)
