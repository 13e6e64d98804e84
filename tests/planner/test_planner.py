"""The two-level planner: level-2 contract, re-simulation, quadrature, scaling, budget, warm start."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from planner import PlannerOptions, PlanResult, Scenario, load_scenario, plan
from planner.formulation.evaluate import SUBSTEP_BOUND, fine_j1
from planner.formulation.transcription import quadrature_message, transcribe
from planner.model.vehicle import simulate
from planner.runtime.local_solves import SCREEN_ITERATIONS as PIPELINE_SCREEN
from planner.runtime.problem_cache import DEFAULT_CACHE
from planner.solvers.node_grid import CALLBACK_STEP
from planner.solvers.node_solve import local_solve, resimulate
from tests.conftest import GENEROUS, street

PEDESTRIAN_AHEAD = [{"id": "ped", "kind": "pedestrian", "position": [14.0, 0.3], "fuzziness": 0.5}]
CAR_AND_PEDESTRIAN = [
    {"id": "car", "kind": "car", "position": [15.0, 0.0]},
    {"id": "ped", "kind": "pedestrian", "position": [14.0, 2.6], "heading": -1.5708, "speed": 1.0},
]


def _j2(controls: np.ndarray, dt: float) -> float:
    return float(dt * np.sum(controls[:, 1] ** 2))


def test_level2_keeps_severity_bound_and_lowers_steering(scenario1: Scenario, plan1: PlanResult) -> None:
    eps = plan1.info["epsilon_abs"]
    assert plan1.status in ("optimal", "acceptable")
    assert eps >= scenario1.epsilon * plan1.J1_level1  # relative epsilon, or the absolute floor above it
    assert plan1.J1_level2 <= (plan1.J1_level1 + eps) * (1 + 1e-4)
    dt = scenario1.horizon.dt
    assert plan1.J2_level2 <= _j2(plan1.level1.controls, dt) * (1 + 1e-6)
    assert plan1.J2_level2 == pytest.approx(_j2(plan1.level2.controls, dt), rel=1e-9)


def test_best_candidate_is_level1(plan1: PlanResult) -> None:
    assert plan1.info["method"] == "global" and plan1.info["phase"] == "converged"
    assert min(c.J1 for c in plan1.candidates) == pytest.approx(plan1.J1_level1, rel=1e-9)
    stage = plan1.info["global_stage"]
    # hundreds of whole profiles from about a thousand scored partial paths, not eleven seeds
    assert stage["profiles_evaluated"] >= 300 and stage["partial_paths"] >= 700
    # the best profiles of up to screen_classes classes screened, the best refine_classes refined
    opts = PlannerOptions()
    assert 1 <= stage["start_classes"] <= len(plan1.candidates) <= opts.screen_classes
    assert len(plan1.candidates) == opts.refine_classes + stage["screened_starts"]
    assert opts.refine_classes <= stage["refined_starts"] < len(plan1.candidates)
    assert 1 <= sum(c.screened for c in plan1.candidates) <= stage["screened_starts"]
    assert all(c.iterations == PIPELINE_SCREEN for c in plan1.candidates if c.screened)
    assert all(c.seed.startswith("global_") for c in plan1.candidates)


def test_multistart_starts_every_manoeuvre_seed(scenario1: Scenario, plan1: PlanResult) -> None:
    """The first planner stays selectable and finds the same J1* on the paper's scenario 1."""
    first = plan(scenario1, options=dataclasses.replace(GENEROUS, method="multistart"))
    assert first.info["method"] == "multistart" and "global_stage" not in first.info
    assert len(first.candidates) >= 8
    seeds = {c.seed for c in first.candidates}
    assert {"straight", "brake"} <= seeds
    assert any(s.startswith("swerve_left") for s in seeds) and any(s.startswith("swerve_right") for s in seeds)
    assert min(c.J1 for c in first.candidates) == pytest.approx(first.J1_level1, rel=1e-9)
    assert plan1.J1_level1 <= first.J1_level1 * (1 + 1e-3)


@pytest.mark.parametrize("level", ["level1", "level2"])
def test_states_are_integrated_controls(scenario1: Scenario, plan1: PlanResult, level: str) -> None:
    traj = getattr(plan1, level)
    ego = scenario1.ego
    x0 = np.array([*ego.position, ego.heading, ego.speed, ego.steering])
    fine = simulate(x0, traj.controls, scenario1.horizon.dt, ego.wheelbase, ego.steering_lag, substeps=40)
    assert np.max(np.hypot(fine[:, 0] - traj.states[:, 0], fine[:, 1] - traj.states[:, 1])) < 0.01
    lo, hi = ego.steering_limits
    assert np.all(traj.controls[:, 1] >= lo - 1e-9) and np.all(traj.controls[:, 1] <= hi + 1e-9)
    lat = traj.states[:, 3] ** 2 * np.tan(traj.states[:, 4]) / ego.wheelbase
    assert np.all(np.abs(lat) <= ego.lateral_accel_limit + 1e-3)


def test_reported_j1_matches_fine_quadrature(scenario1: Scenario, plan1: PlanResult) -> None:
    for traj, j1 in ((plan1.level1, plan1.J1_level1), (plan1.level2, plan1.J1_level2)):
        assert j1 == pytest.approx(fine_j1(scenario1, traj.controls, per_interval=10), rel=0.02)


@pytest.mark.parametrize("x_ped", [14.0, 14.12, 14.25, 14.37])
def test_no_tunnelling_through_a_thin_pedestrian_with_point_footprint(x_ped: float) -> None:
    # 60 steps over 3 s at 10 m/s: 0.5 m per interval, wider than the 0.6 m pedestrian's core;
    # driving straight through it at any phase between samples, the compiled J1 must see it.
    sc = street([{**PEDESTRIAN_AHEAD[0], "position": [x_ped, 0.0]}], footprint="point")
    sc = sc.model_copy(update={"horizon": sc.horizon.model_copy(update={"duration": 3.0, "steps": 60})})
    opts = PlannerOptions()
    tr = transcribe(sc, opts)
    prob = DEFAULT_CACHE.get(tr.key, opts)
    controls = np.zeros((60, 2))
    w = resimulate(prob, tr, controls)
    j1 = float(prob.j1_function(w, prob.pack(tr.params, (1.0, 0.0, 0.0)))[0])
    fine = fine_j1(sc, controls, per_interval=10)
    assert fine > 1000.0  # a real hit: C^2 V^2 over the crossing time
    assert j1 == pytest.approx(fine, rel=0.02)


def test_planned_candidates_agree_with_fine_quadrature() -> None:
    sc = street(CAR_AND_PEDESTRIAN, footprint="point")
    res = plan(sc, options=GENEROUS)
    floor = 1e-6 * 40.0**2 * 10.0**2 * sc.horizon.dt
    for c in res.candidates:
        assert c.J1 == pytest.approx(fine_j1(sc, c.trajectory.controls, per_interval=10), rel=0.02, abs=floor)


def _scaled(sc: Scenario, factor: float) -> Scenario:
    return sc.model_copy(update={"severity_table": {k: factor * v for k, v in sc.severity_table.items()}})


def test_severity_scale_does_not_change_the_optimal_values() -> None:
    """Where no collision is needed (J1* ~ 0) many paths are optimal; J1 scales, J2 does not."""
    base = street(CAR_AND_PEDESTRIAN)
    r1, r10 = plan(base, options=GENEROUS), plan(_scaled(base, 10.0), options=GENEROUS)
    j1_ref = transcribe(base, PlannerOptions()).j1_ref
    assert r10.J1_level1 == pytest.approx(100.0 * r1.J1_level1, rel=0.02, abs=1e-6 * 100.0 * j1_ref)
    assert r10.J2_level2 == pytest.approx(r1.J2_level2, rel=1e-3)


def test_severity_scale_does_not_change_an_unavoidable_collision(scenario1: Scenario, plan1: PlanResult) -> None:
    """Where a collision is unavoidable the least-severity path is unique: scaling C keeps it."""
    r10 = plan(_scaled(scenario1, 10.0), options=GENEROUS)
    assert r10.J1_level1 == pytest.approx(100.0 * plan1.J1_level1, rel=0.02)
    assert np.max(np.abs(plan1.level1.states[:, :2] - r10.level1.states[:, :2])) < 0.05


def test_result_json_shape(scenario1: Scenario, plan1: PlanResult) -> None:
    d = json.loads(json.dumps(plan1.to_dict()))
    n = scenario1.horizon.steps
    for level in ("level1", "level2"):
        tr = d[level]["trajectory"]
        assert all(len(tr[k]) == n + 1 for k in ("t", "x", "y", "heading", "speed", "steering"))
        assert all(len(tr[k]) == n for k in ("accel", "steering_cmd"))
    assert set(d["severity"]["by_obstacle"]) == {o.id for o in scenario1.obstacles}
    total = np.sum([v for v in d["severity"]["by_obstacle"].values()], axis=0)
    assert np.allclose(total, d["severity"]["total"])
    assert {"seed", "J1", "status"} <= set(d["candidates"][0])
    assert {"total_s", "level1_s", "level2_s"} <= set(d["timing"])
    assert d["status"] in ("optimal", "acceptable", "best_effort", "failed")


class _TickingClock:
    """``time.perf_counter`` replaced by a clock 1 ms further at every reading: the same readings
    on every machine, so a time budget runs out at the same point however fast the machine is."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        import time

        self.start = time.perf_counter()
        self.readings = 0
        monkeypatch.setattr(time, "perf_counter", self)

    def __call__(self) -> float:
        self.readings += 1
        return self.start + 1e-3 * self.readings


def test_budget_overrun_returns_best_effort_with_a_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """A plan cut by its time budget returns a path and says so: failed where the budget was spent
    before any start was solved, best_effort once a start was solved (the time budget, or level 2's
    deadline, named in the message), optimal once the budget outlasts the plan, in that order as the
    budget grows; and some budget cuts it after level 1 with a path.  On a ticking clock, in one
    process (helper processes would read the real clock)."""
    sc = street(CAR_AND_PEDESTRIAN)
    plan(sc)  # build the problem outside the budget
    clock = _TickingClock(monkeypatch)
    assert plan(sc, options=PlannerOptions(workers=1)).status == "optimal"
    order = {"failed": 0, "best_effort": 1, "optimal": 2}
    seen: list[str] = []
    cut_messages = []
    for ms in range(1, clock.readings + 1):
        res = plan(sc, options=PlannerOptions(time_budget_s=ms * 1e-3, workers=1))
        seen.append(res.status)
        assert res.level2.states.shape == (sc.horizon.steps + 1, 5)
        if res.status != "optimal":
            assert "budget" in res.message or "deadline reached" in res.message, res.message
        if res.status == "best_effort":
            assert np.isfinite(res.J1_level2)
            cut_messages.append(res.message)
    assert [order[s] for s in seen] == sorted(order[s] for s in seen), seen
    assert seen[-1] == "optimal"
    assert any("budget" in m for m in cut_messages), seen


def test_warm_replan_after_moving_an_obstacle() -> None:
    sc = street(CAR_AND_PEDESTRIAN)
    first = plan(sc, options=GENEROUS)
    moved = sc.model_copy(deep=True)
    moved.obstacles[0].position = (16.0, 0.0)
    warm = plan(moved, previous=first, options=GENEROUS)
    cold = plan(moved, options=GENEROUS)
    assert any(c.seed.startswith("previous_") for c in warm.candidates)
    assert warm.status in ("optimal", "acceptable")
    # J1 ~ 0 on both: the tie-breaking regularisation may trade a tiny J1 (relative to its scale,
    # one interval of full contact) for smoother controls
    j1_ref = transcribe(moved, PlannerOptions()).j1_ref
    assert warm.J1_level1 <= cold.J1_level1 * 1.05 + 1e-6 * j1_ref


def test_warm_replan_restarts_from_distinct_minima_with_few_iterations() -> None:
    sc = street(CAR_AND_PEDESTRIAN)
    first = plan(sc, options=GENEROUS)
    moved = sc.model_copy(deep=True)
    moved.obstacles[1].position = (14.0, 2.3)  # the pedestrian, 30 cm closer to the road
    warm = plan(moved, previous=first, options=GENEROUS)
    # the previous minima restart warm; the global stage adds only classes that beat all of them
    names = [c.seed for c in warm.candidates if c.seed.startswith("previous_")]
    others = [c.seed for c in warm.candidates if not c.seed.startswith("previous_")]
    assert all(n.startswith("global_") for n in others), others
    assert len(others) <= PlannerOptions().refine_classes
    assert 1 <= len(names) <= PlannerOptions().warm_starts
    by_name = {c.seed: c for c in first.candidates}
    origins = [by_name[n.removeprefix("previous_")] for n in names]  # each restarts a first-plan minimum
    paths = [c.trajectory.states[:, :2] for c in origins]
    for i in range(len(paths)):  # one start per manoeuvre class (paths 25 cm apart or more)
        for j in range(i):
            assert np.max(np.linalg.norm(paths[i] - paths[j], axis=1)) >= 0.25
    assert all(c.iterations <= PlannerOptions().warm_iterations for c in warm.candidates if c.seed in names)
    assert warm.warm_level2 is not None
    assert warm.J1_level2 <= (warm.J1_level1 + warm.info["epsilon_abs"]) * (1 + 1e-4)


def test_parallel_starts_equal_sequential_ones() -> None:
    """Concurrent IPOPT instances share the compiled derivative functions: results must not mix."""
    sc = street(CAR_AND_PEDESTRIAN)
    seq = plan(sc, options=dataclasses.replace(GENEROUS, workers=1))
    par = plan(sc, options=dataclasses.replace(GENEROUS, workers=2))
    assert [c.seed for c in par.candidates] == [c.seed for c in seq.candidates]
    for a, b in zip(par.candidates, seq.candidates, strict=True):
        assert a.J1 == pytest.approx(b.J1, rel=1e-9, abs=1e-12)
        assert a.iterations == b.iterations
    np.testing.assert_allclose(par.level2.controls, seq.level2.controls, atol=1e-9)


def test_iteration_cap_stops_alocal_solve() -> None:
    sc = street(CAR_AND_PEDESTRIAN)
    opts = PlannerOptions()
    tr = transcribe(sc, opts)
    prob = DEFAULT_CACHE.get(tr.key, opts)
    p = prob.pack(tr.params, (1.0, opts.regularisation, opts.regularisation))
    w0 = resimulate(prob, tr, np.zeros((sc.horizon.steps, 2)))
    full = local_solve(prob, tr, p, w0, tr.ubg, 300.0)
    assert full.iterations > CALLBACK_STEP and full.status in ("optimal", "acceptable")
    sol = local_solve(prob, tr, p, w0, tr.ubg, 300.0, max_iter=CALLBACK_STEP)
    assert sol.iterations == CALLBACK_STEP  # caps are checked every CALLBACK_STEP iterations
    assert sol.status == "best_effort" and sol.capped


def test_previous_plan_of_another_structure_joins_the_seeds() -> None:
    multistart = dataclasses.replace(GENEROUS, method="multistart")
    sc = street(CAR_AND_PEDESTRIAN)
    first = plan(sc, options=multistart)
    more = street([*CAR_AND_PEDESTRIAN, {"id": "ped2", "kind": "pedestrian", "position": [18.0, -2.5]},
                   {"id": "ped3", "kind": "pedestrian", "position": [19.0, -2.5]}])
    res = plan(more, previous=first, options=multistart)
    names = {c.seed for c in res.candidates}
    assert {"previous_level1", "previous_level2", "straight", "brake"} <= names
    assert res.status in ("optimal", "acceptable")


def test_a_budget_spent_before_any_solve_says_so() -> None:
    """Nothing solved (the budget ends before the first local solve): "failed", and the message says why."""
    wall = street([{"id": "bus", "kind": "bus", "position": [12.0, 0.0], "length": 12.0, "width": 9.0}])
    plan(wall, options=GENEROUS)  # build the problem outside the budget
    res = plan(wall, options=dataclasses.replace(GENEROUS, time_budget_s=1e-6))
    assert res.status == "failed"
    assert "time budget" in res.message and "lateral" not in res.message
    assert all(c.message == "not solved: time budget spent" for c in res.candidates)


# --------------------------------------------------------------------------- fast and thin obstacles (no tunnelling)

RED = Path(__file__).resolve().parents[1] / "data"


def test_a_fast_crossing_car_is_not_stepped_over() -> None:
    """The ego stands; a car crosses just ahead at 30 m/s (3 m per control interval).  M follows the
    relative travel, so the plan's J1* is the J1 of a far finer quadrature of its own controls (M
    from the ego's travel alone would be 1 and step over the car)."""
    sc = load_scenario(RED / "red_fast_crossing.json")
    res = plan(sc, options=GENEROUS)
    car = next(o for o in sc.obstacles if o.id == "car")
    m = res.info["substeps"]
    # the car moves at most 1/8 of its (grown) width between two of the planner's samples
    tr = transcribe(sc, PlannerOptions())
    assert tr.key.substeps == m and not tr.quadrature.capped
    assert car.speed * sc.horizon.dt / m < car.width
    dense = fine_j1(sc, res.level1.controls, per_interval=100)
    assert res.J1_level1 == pytest.approx(dense, rel=0.02)
    assert res.J1_level2 == pytest.approx(fine_j1(sc, res.level2.controls, per_interval=100), rel=0.02)


def test_where_even_the_bound_on_m_is_too_few_the_plan_says_so() -> None:
    """Point footprint at 33.5 m/s past 0.3 m hard-edged pedestrians: the rule asks for 90 samples
    per interval; M is raised to the hard bound and the message says the rule is not met."""
    sc = load_scenario(RED / "red_point_cap.json")
    tr = transcribe(sc, PlannerOptions())
    assert tr.key.substeps == SUBSTEP_BOUND > PlannerOptions().max_substeps
    assert tr.quadrature is not None and tr.quadrature.wanted > SUBSTEP_BOUND
    msg = quadrature_message("level 1 best of 3 starts: x", tr)
    assert msg.startswith("level 1 best of 3 starts: x; ") and f"uses {SUBSTEP_BOUND} samples" in msg
    quiet = transcribe(load_scenario(RED / "red_fast_crossing.json"), PlannerOptions())
    assert quadrature_message("ok", quiet) == "ok"


@pytest.mark.parametrize("name", ["red_behind_beside", "red_symmetric", "red_road_squeeze"])
@pytest.mark.slow
def test_a_severe_obstacle_no_path_reaches_changes_nothing(name: str) -> None:
    """A C = 10 000 pedestrian 8 m behind the ego (its share of J1 is 0 on every plan): J1* must be
    that of the scene without it (an objective scale that followed the largest C present would let
    the tie-breaking terms and tolerances swamp J1)."""
    without = plan(load_scenario(RED / f"{name}.json"))
    with_probe = plan(load_scenario(RED / f"{name}_probe.json"))
    assert with_probe.severity.integral_sq().get("probe", 0.0) == pytest.approx(0.0, abs=1e-9)
    assert with_probe.J1_level1 == pytest.approx(without.J1_level1, rel=1e-3)


def test_a_start_beyond_the_tyre_limit_names_the_fields_and_the_fix() -> None:
    """0.4 rad of steering at 12 m/s is 22.5 m/s^2, above the 8 m/s^2 limit: no path can start there."""
    r = plan(load_scenario(RED / "red_steered_over_limit.json"))
    assert r.status == "failed"
    for name in ("ego.steering", "ego.speed", "ego.lateral_accel_limit", "22.5 m/s^2", "<= 0.149 rad"):
        assert name in r.message, r.message
