"""The scenario model (planner/model/scenario.py) and the severity presets of Table 1 (planner/model/presets.py)."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner.errors import ScenarioError
from planner.model.presets import SEVERITY_PRESETS, ObstacleKind, preset
from planner.model.scenario import Obstacle, load_scenario, parse_scenario, save_scenario

SCENARIO_DIR = Path(__file__).resolve().parents[3] / "scenarios"
SCENARIO_FILES = sorted(SCENARIO_DIR.glob("*.json"))
ALL_KINDS = {k.value for k in ObstacleKind}


def base() -> dict:
    return {
        "ego": {"position": [0.0, 0.0], "heading": 0.0, "speed": 10.0},
        "severity_table": "setting_1",
        "obstacles": [
            {"id": "ped", "kind": "pedestrian", "position": [10.0, 1.0]},
            {"id": "car", "kind": "car", "position": [20.0, -1.0], "heading": 0.5, "speed": 5.0},
        ],
    }


def problems_of(data) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data)
    return info.value


def assert_rejected(data, path: str) -> ScenarioError:
    err = problems_of(data)
    paths = [p for p, _ in err.problems]
    assert path in paths, err.problems
    assert path in str(err)
    return err


# --------------------------------------------------------------------------- files and round trip


def test_scenario_files_exist():
    assert SCENARIO_FILES, f"no scenario files in {SCENARIO_DIR}"


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.name)
def test_scenario_file_loads_and_round_trips(path, tmp_path):
    s = load_scenario(path)
    assert s.obstacles
    dumped = s.to_json_dict()
    assert parse_scenario(dumped) == s
    text = json.dumps(dumped)
    back = json.loads(text)
    assert back["schema_version"] == 1
    assert set(back["severity_table"]) == ALL_KINDS
    assert parse_scenario(back) == s
    out = tmp_path / "copy.json"
    save_scenario(s, out)
    assert load_scenario(out) == s
    saved = json.loads(out.read_text(encoding="utf-8"))
    assert saved["schema_version"] == 1 and set(saved["severity_table"]) == ALL_KINDS


def test_scenario_file_severity_matches_the_raw_table():
    for path in SCENARIO_FILES:
        raw = json.loads(path.read_text(encoding="utf-8"))
        s = load_scenario(path)
        table = raw["severity_table"]
        name = table if isinstance(table, str) else table.get("preset")
        if name is not None:
            for kind in ObstacleKind:
                expected = (
                    table.get(kind.value, SEVERITY_PRESETS[name][kind.value])
                    if isinstance(table, dict)
                    else SEVERITY_PRESETS[name][kind.value]
                )
                assert s.severity_table[kind] == expected


def test_round_trip_of_a_built_scenario_with_trajectory():
    d = base()
    d["obstacles"].append(
        {"id": "walker", "kind": "pedestrian", "trajectory": [[0, 1, 2, 0], [1, 2, 2, 0.5], [3, 2, 4, 1.0]]}
    )
    d["ego"]["lateral_accel_limit"] = None
    s = parse_scenario(d)
    assert parse_scenario(json.loads(json.dumps(s.to_json_dict()))) == s
    assert s.obstacle("walker").position == (1.0, 2.0)  # taken from the first pose
    assert s.obstacle("walker").heading == 0.0


def test_an_obstacle_moved_takes_its_trajectory_along_and_leaves_the_original():
    d = base()
    d["obstacles"].append({"id": "walker", "kind": "pedestrian", "trajectory": [[0, 1, 2, 0], [1, 2, 2, 0.5]]})
    s = parse_scenario(d)
    m = s.with_obstacle_moved("walker", 0.5, -1.0)
    assert m.obstacle("walker").position == (1.5, 1.0)
    assert m.obstacle("walker").trajectory == [(0, 1.5, 1.0, 0), (1, 2.5, 1.0, 0.5)]
    assert s.obstacle("walker").trajectory == [(0, 1, 2, 0), (1, 2, 2, 0.5)]  # a copy: the scenario is as it was
    assert [o.id for o in m.obstacles] == [o.id for o in s.obstacles]
    with pytest.raises(KeyError):
        s.with_obstacle_moved("nobody", 1.0, 0.0)


# --------------------------------------------------------------------------- presets (Table 1)


def test_setting_2_values():
    d = base()
    d["severity_table"] = "setting_2"
    t = parse_scenario(d).severity_table
    assert t[ObstacleKind.PEDESTRIAN] == 200.0
    assert t[ObstacleKind.BUS] == 30.0
    assert t[ObstacleKind.CAR] == 20.0
    assert t[ObstacleKind.BUS_STATION] == 10.0
    assert t[ObstacleKind.BUILDING] == 10.0
    assert set(t) == set(ObstacleKind)


def test_setting_1_values():
    d = base()
    d["severity_table"] = {"preset": "setting_1"}
    t = parse_scenario(d).severity_table
    assert [t[k] for k in ("pedestrian", "bus", "car", "bus_station", "building")] == [40, 30, 20, 10, 10]


def test_preset_override_changes_one_value():
    d = base()
    d["severity_table"] = {"preset": "setting_1", "pedestrian": 99}
    t = parse_scenario(d).severity_table
    assert t[ObstacleKind.PEDESTRIAN] == 99.0
    for k in ObstacleKind:
        if k is not ObstacleKind.PEDESTRIAN:
            assert t[k] == SEVERITY_PRESETS["setting_1"][k.value]
    # the shared preset table is not mutated by the override
    assert SEVERITY_PRESETS["setting_1"]["pedestrian"] == 40.0


def test_full_mapping_without_preset_accepted():
    d = base()
    d["severity_table"] = {k: 7.0 for k in ALL_KINDS}
    assert set(parse_scenario(d).severity_table.values()) == {7.0}


def test_mapping_missing_kinds_rejected():
    d = base()
    d["severity_table"] = {"pedestrian": 40, "car": 20}
    err = assert_rejected(d, "severity_table")
    assert "bus" in str(err)


def test_unknown_preset_rejected():
    d = base()
    d["severity_table"] = "setting_3"
    err = assert_rejected(d, "severity_table")
    assert "setting_3" in str(err)
    d["severity_table"] = {"preset": "nope", "car": 1}
    assert_rejected(d, "severity_table")


def test_preset_function_returns_a_copy():
    p = preset("setting_2")
    p["pedestrian"] = 0.0
    assert preset("setting_2")["pedestrian"] == 200.0
    with pytest.raises(KeyError, match="setting_1"):
        preset("missing")


# --------------------------------------------------------------------------- bad inputs


def test_negative_obstacle_length():
    d = base()
    d["obstacles"][1]["length"] = -4.5
    d2 = base()
    d2["obstacles"][0] = {"id": "box", "kind": "car", "position": [1, 1], "length": -1.0, "width": 2.0}
    assert_rejected(d, "obstacles.1.length")
    assert_rejected(d2, "obstacles.0.length")


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize(
    ("where", "path"),
    [
        (lambda d, v: d["ego"].update(position=[v, 0.0]), "ego.position.0"),
        (lambda d, v: d["ego"].update(speed=v), "ego.speed"),
        (lambda d, v: d["ego"].update(accel_limits=[-1.0, v]), "ego.accel_limits.1"),
        (lambda d, v: d["obstacles"][0].update(fuzziness=v), "obstacles.0.fuzziness"),
        (lambda d, v: d["obstacles"][1].update(position=[1.0, v]), "obstacles.1.position.1"),
        (lambda d, v: d.update(epsilon=v), "epsilon"),
    ],
)
def test_non_finite_numbers_in_dict_rejected(where, path, bad):
    d = base()
    where(d, bad)
    assert_rejected(d, path)


def test_nan_in_trajectory_time_rejected():
    d = base()
    d["obstacles"][0]["trajectory"] = [[float("nan"), 0, 0, 0], [1, 1, 0, 0]]
    err = problems_of(d)
    assert any(p.startswith("obstacles.0.trajectory") for p, _ in err.problems)


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_json_constant_rejected(tmp_path, token):
    text = json.dumps(base()).replace('"speed": 10.0', f'"speed": {token}', 1)
    assert token in text
    f = tmp_path / "bad.json"
    f.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    assert token.lstrip("-") in str(info.value)
    assert str(f) in str(info.value)


def test_overflowing_json_number_rejected_with_path(tmp_path):
    text = json.dumps(base()).replace('"speed": 10.0', '"speed": 1e999', 1)
    f = tmp_path / "big.json"
    f.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    assert "ego.speed" in [p for p, _ in info.value.problems]


def test_duplicate_obstacle_ids():
    d = base()
    d["obstacles"][1]["id"] = "ped"
    err = assert_rejected(d, "obstacles.1.id")
    assert "ped" in str(err)


def test_accel_limits_reversed():
    d = base()
    d["ego"]["accel_limits"] = [2, 1]
    assert_rejected(d, "ego.accel_limits")


def test_steering_limits_equal():
    d = base()
    d["ego"]["steering_limits"] = [0.3, 0.3]
    assert_rejected(d, "ego.steering_limits")


def test_initial_steering_outside_limits():
    d = base()
    d["ego"]["steering"] = 0.6
    assert_rejected(d, "ego")


def test_unknown_kind():
    d = base()
    d["obstacles"][1]["kind"] = "dragon"
    assert_rejected(d, "obstacles.1.kind")


@pytest.mark.parametrize(
    ("mutate", "path"),
    [
        (lambda d: d.update(colour="red"), "colour"),
        (lambda d: d["ego"].update(mass=1500), "ego.mass"),
        (lambda d: d["obstacles"][0].update(velocity=3.0), "obstacles.0.velocity"),
        (lambda d: d.update(horizon={"duration": 3.0, "steps": 30, "dt": 0.1}), "horizon.dt"),
    ],
)
def test_extra_fields_forbidden(mutate, path):
    d = base()
    mutate(d)
    assert_rejected(d, path)


def test_circle_needs_equal_length_and_width():
    d = base()
    d["obstacles"][0].update(shape="circle", length=0.6, width=0.8)
    err = assert_rejected(d, "obstacles.0")
    assert "circle" in str(err)
    d["obstacles"][0].update(shape="ellipse")
    assert parse_scenario(d).obstacles[0].semi_axes == (0.3, 0.4)


@pytest.mark.parametrize("times", [[0.0, 1.0, 1.0], [0.0, 2.0, 1.0], [1.0, 0.0, 2.0]])
def test_trajectory_times_must_increase(times):
    d = base()
    d["obstacles"][0]["trajectory"] = [[t, float(i), 0.0, 0.0] for i, t in enumerate(times)]
    err = assert_rejected(d, "obstacles.0")
    assert "increasing" in str(err)


def test_trajectory_and_speed_together_rejected():
    d = base()
    d["obstacles"][0].update(speed=1.0, trajectory=[[0, 0, 0, 0], [1, 1, 0, 0]])
    assert_rejected(d, "obstacles.0")


def test_invalid_json_file_names_line_and_column(tmp_path):
    f = tmp_path / "broken.json"
    f.write_text('{\n  "ego": {"position": [0, 0]},\n  "severity_table": "setting_1",,\n}\n', encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    msg = str(info.value)
    assert "line 3" in msg and "column" in msg
    assert str(f) in msg


def test_missing_file(tmp_path):
    f = tmp_path / "nowhere.json"
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    assert str(f) in str(info.value)
    assert "cannot read" in str(info.value)


def test_error_message_names_every_field():
    d = base()
    d["obstacles"][0]["length"] = 0.0
    d["ego"]["speed"] = -1.0
    err = problems_of(d)
    assert {"obstacles.0.length", "ego.speed"} <= {p for p, _ in err.problems}
    assert "obstacles.0.length" in str(err) and "ego.speed" in str(err)


def test_scenario_error_is_a_value_error():
    d = base()
    d["ego"]["speed"] = -1.0
    with pytest.raises(ValueError):
        parse_scenario(d)


# Inputs of the wrong JSON type must be reported as ScenarioError like any other bad input (they once
# escaped from the "before" validators as TypeError).


def test_non_string_preset_name_is_a_scenario_error():
    d = base()
    d["severity_table"] = {"preset": ["setting_1"]}
    assert_rejected(d, "severity_table")


def test_non_string_kind_is_a_scenario_error():
    d = base()
    d["obstacles"][0]["kind"] = ["car"]
    assert_rejected(d, "obstacles.0.kind")


def test_trajectory_of_numbers_is_a_scenario_error():
    d = base()
    del d["obstacles"][0]["position"]
    d["obstacles"][0]["trajectory"] = [1, 2]
    err = problems_of(d)
    assert any(p.startswith("obstacles.0") for p, _ in err.problems)


def test_non_utf8_file_is_a_scenario_error(tmp_path):
    f = tmp_path / "latin1.json"
    f.write_bytes(b'{"name": "Stra\xdfe"}')
    with pytest.raises(ScenarioError):
        load_scenario(f)


# --------------------------------------------------------------------------- obstacle motion


def _obstacle(**kw) -> Obstacle:
    return Obstacle.model_validate({"id": "o", "kind": "car", **kw})


def test_states_constant_velocity():
    h = 0.7
    o = _obstacle(position=[1.0, -2.0], heading=h, speed=4.0)
    t = np.array([0.0, 0.5, 1.0, 2.5])
    x, y, hh, vx, vy = o.states(t)
    assert x == pytest.approx(1.0 + 4.0 * t * math.cos(h), abs=1e-12)
    assert y == pytest.approx(-2.0 + 4.0 * t * math.sin(h), abs=1e-12)
    assert np.all(hh == h)
    assert vx == pytest.approx(np.full(4, 4.0 * math.cos(h)), abs=1e-12)
    assert vy == pytest.approx(np.full(4, 4.0 * math.sin(h)), abs=1e-12)
    assert x.shape == t.shape


def test_states_static_obstacle():
    o = _obstacle(position=[5.0, 6.0], heading=1.0)
    x, y, h, vx, vy = o.states(np.array([0.0, 3.0]))
    assert np.all(x == 5.0) and np.all(y == 6.0) and np.all(vx == 0.0) and np.all(vy == 0.0)


def test_states_scalar_time():
    o = _obstacle(position=[0.0, 0.0], heading=0.0, speed=2.0)
    x, y, *_ = o.states(1.5)
    assert float(x) == pytest.approx(3.0)
    assert float(y) == 0.0


TRAJ = [[1.0, 0.0, 0.0, 0.0], [3.0, 4.0, 2.0, 0.4], [4.0, 4.0, 5.0, 1.0]]


def test_trajectory_interpolation_and_segment_velocity():
    o = _obstacle(trajectory=TRAJ)
    t = np.array([1.0, 2.0, 2.5, 3.0, 3.5])
    x, y, h, vx, vy = o.states(t)
    assert x == pytest.approx([0.0, 2.0, 3.0, 4.0, 4.0], abs=1e-12)
    assert y == pytest.approx([0.0, 1.0, 1.5, 2.0, 3.5], abs=1e-12)
    assert h == pytest.approx([0.0, 0.2, 0.3, 0.4, 0.7], abs=1e-12)
    # segment 1: (4, 2) in 2 s; segment 2: (0, 3) in 1 s
    assert vx == pytest.approx([2.0, 2.0, 2.0, 0.0, 0.0], abs=1e-12)
    assert vy == pytest.approx([1.0, 1.0, 1.0, 3.0, 3.0], abs=1e-12)


def test_trajectory_rests_before_first_and_after_last_time():
    o = _obstacle(trajectory=TRAJ)
    x, y, h, vx, vy = o.states(np.array([-5.0, 0.0, 0.999]))
    assert np.all(x == 0.0) and np.all(y == 0.0) and np.all(h == 0.0)
    assert np.all(vx == 0.0) and np.all(vy == 0.0)
    x, y, h, vx, vy = o.states(np.array([4.0, 4.5, 100.0]))
    assert x == pytest.approx([4.0] * 3) and y == pytest.approx([5.0] * 3) and h == pytest.approx([1.0] * 3)
    assert np.all(vx == 0.0) and np.all(vy == 0.0)


def test_trajectory_heading_takes_the_short_way_round():
    o = _obstacle(trajectory=[[0.0, 0.0, 0.0, 3.0], [1.0, 1.0, 0.0, -3.0]])
    _, _, h, _, _ = o.states(np.array([0.5]))
    # halfway between 3.0 and -3.0 through pi, not through 0
    assert math.cos(h[0]) == pytest.approx(-1.0, abs=1e-3)


def test_trajectory_velocity_integrates_to_position():
    o = _obstacle(trajectory=TRAJ)
    t = np.linspace(0.0, 5.0, 5001)
    x, y, _, vx, vy = o.states(t)
    dt = t[1] - t[0]
    assert x[0] + np.sum(vx[:-1]) * dt == pytest.approx(x[-1], abs=1e-2)
    assert y[0] + np.sum(vy[:-1]) * dt == pytest.approx(y[-1], abs=1e-2)


# --------------------------------------------------------------------------- severity values


def test_severity_value_override_and_table():
    d = base()
    d["obstacles"][0]["severity"] = 200.0
    d["obstacles"].append({"id": "zero", "kind": "car", "position": [0, 9], "severity": 0.0})
    s = parse_scenario(d)
    assert s.severity_value(s.obstacle("ped")) == 200.0
    assert s.severity_value(s.obstacle("car")) == 20.0
    assert s.severity_value(s.obstacle("zero")) == 0.0  # 0 is an override, not "absent"
    d["severity_table"] = "setting_2"
    s2 = parse_scenario(d)
    assert s2.severity_value(s2.obstacle("ped")) == 200.0
    del d["obstacles"][0]["severity"]
    s3 = parse_scenario(d)
    assert s3.severity_value(s3.obstacle("ped")) == 200.0  # setting_2 pedestrians
    d["severity_table"] = "setting_1"
    assert parse_scenario(d).severity_value(parse_scenario(d).obstacle("ped")) == 40.0


def test_negative_severity_override_rejected():
    d = base()
    d["obstacles"][0]["severity"] = -1.0
    assert_rejected(d, "obstacles.0.severity")


def test_kind_defaults_fill_shape_and_size():
    s = parse_scenario(base())
    ped, car = s.obstacles
    assert (ped.shape, ped.length, ped.width) == ("circle", 0.6, 0.6)
    assert (car.shape, car.length, car.width) == ("rectangle", 4.5, 1.8)
    assert car.semi_axes == (2.25, 0.9)


def test_base_is_not_mutated_by_parsing():
    d = base()
    before = copy.deepcopy(d)
    parse_scenario(d)
    assert d == before
