"""The stress scenarios (scenarios/stress): up to date with their builder, as documented, and their references."""

from __future__ import annotations

import importlib.util
import json
import math
from types import ModuleType

import numpy as np
import pytest

from planner import load_scenario, parse_scenario
from planner.formulation.evaluate import fine_j1
from planner.model.vehicle import lateral_acceleration, simulate
from tests.conftest import ROOT

STRESS = ROOT / "scenarios" / "stress"


def _builder() -> ModuleType:
    spec = importlib.util.spec_from_file_location("build_stress_scenarios", STRESS / "build_stress_scenarios.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_files_are_what_the_builder_writes() -> None:
    builder = _builder()
    assert 8 <= len(builder.SCENARIOS) <= 16
    for filename, build in builder.SCENARIOS.items():
        on_disk = load_scenario(STRESS / filename).to_json_dict()
        assert parse_scenario(build()).to_json_dict() == on_disk, f"{filename}: rerun the builder"


@pytest.mark.parametrize("name", ["gap_chicane", "gap_chicane_mirrored", "gap_parked_row", "slalom"])
def test_paper_literal_scenarios_use_the_papers_model(name: str) -> None:
    ego = load_scenario(STRESS / f"{name}.json").ego
    assert ego.footprint == "point"
    assert ego.lateral_accel_limit is None
    assert tuple(ego.steering_limits) == (-0.2, 0.2)


def test_dense_scenarios_have_their_obstacle_counts() -> None:
    assert len(load_scenario(STRESS / "dense_28.json").obstacles) == 28
    dense = load_scenario(STRESS / "dense_60.json")
    assert len(dense.obstacles) == 60
    paper = load_scenario(ROOT / "scenarios" / "scenario2.json")
    assert {o.id for o in paper.obstacles} <= {o.id for o in dense.obstacles}


def test_the_mirrored_chicane_is_the_mirror_image() -> None:
    """J1 is invariant under the reflection: a profile and its steering-negated twin score the same."""
    a = load_scenario(STRESS / "gap_chicane.json")
    b = load_scenario(STRESS / "gap_chicane_mirrored.json")
    rng = np.random.default_rng(3)
    for _ in range(5):
        u = np.stack([np.full(36, rng.uniform(-1, 1)), rng.uniform(-0.2, 0.2, 36)], axis=1)
        w = u * np.array([1.0, -1.0])
        assert fine_j1(a, u, 4) == pytest.approx(fine_j1(b, w, 4), rel=1e-9, abs=1e-9)


def test_the_car_pulling_out_follows_its_timed_trajectory() -> None:
    car = load_scenario(STRESS / "car_pulling_out.json").obstacle("pulling_out")
    x, y, *_ = car.states(np.array([0.0, 1.6, 3.6, 5.0]))
    assert (x[0], y[0]) == (20.0, -4.75) and (x[1], y[1]) == (22.4, -3.0)
    assert (x[2], y[2]) == (31.4, -1.75) and (x[3], y[3]) == (31.4, -1.75)  # rests at its last pose


def test_every_stress_scenario_has_a_reproducible_feasible_reference() -> None:
    """scenarios/stress/reference.json (bench/global_check.py --write): each stored best path is
    feasible and its stored J1 is the fine quadrature of its controls (paper scenarios included)."""
    data = json.loads((STRESS / "reference.json").read_text(encoding="utf-8"))
    assert "IPOPT" in data["method"]
    refs = data["scenarios"]
    stress = [f"scenarios/stress/{name}" for name in _builder().SCENARIOS]
    assert sum(key in refs for key in stress) >= 4, "too few stress scenarios have a reference"
    assert "scenarios/stress/gap_chicane.json" in refs
    for key in refs:
        sc = load_scenario(ROOT / key)
        ego = sc.ego
        u = np.asarray(refs[key]["controls"], dtype=float)
        assert u.shape == (sc.horizon.steps, 2)
        assert np.all((u[:, 0] >= ego.accel_limits[0] - 1e-9) & (u[:, 0] <= ego.accel_limits[1] + 1e-9))
        assert np.all((u[:, 1] >= ego.steering_limits[0] - 1e-9) & (u[:, 1] <= ego.steering_limits[1] + 1e-9))
        xs = simulate(np.array([*ego.position, ego.heading, ego.speed, ego.steering]), u, sc.horizon.dt,
                      ego.wheelbase, ego.steering_lag, 4)
        assert xs[:, 3].min() >= -1e-6
        if ego.lateral_accel_limit is not None:
            assert np.abs(lateral_acceleration(xs[:, 3], xs[:, 4], ego.wheelbase)).max() <= \
                ego.lateral_accel_limit * (1 + 1e-3)
        assert fine_j1(sc, u) == pytest.approx(refs[key]["J1"], rel=1e-6, abs=1e-9)
        assert math.isfinite(refs[key]["J1"]) and refs[key]["J1"] >= 0.0
