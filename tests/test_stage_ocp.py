"""The stage-structured Gauss–Newton SQP (:mod:`planner.stage_ocp`) against IPOPT on the same NLP.

Each test proves a property the lead's planner relies on: the same J1* and path as IPOPT from the
same start (eqs. (12)–(14)), states that are the re-simulated controls, J1 by the old planner's
quadrature, level 2 keeping the bound (16) while lowering J2 (15), cheap warm re-solves, a real-time
step that decreases the merit, honest statuses and thread safety.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np
import pytest

from planner import Scenario, load_scenario
from planner.ocp import sample_cost_function
from planner.options import PlannerOptions
from planner.seeds import make_seeds
from planner.solve import transcribe
from planner.stage_ocp import IpoptReference, StageData, StageProblem, StageSolution
from planner.vehicle import simulate

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
SEED = "swerve_left_1.75m"  # a start from which both solvers reach the paper's minimum


class Case:
    def __init__(self, name: str) -> None:
        self.scenario: Scenario = load_scenario(SCENARIOS / name)
        tr = transcribe(self.scenario, PlannerOptions())
        self.tr = tr
        self.data = StageData.from_transcription(tr)
        self.prob = StageProblem(tr.key)
        self.seeds = {s.name: s.controls for s in make_seeds(self.scenario, tr.obstacles, 12)}


_cases: dict[str, Case] = {}
_refs: dict[object, IpoptReference] = {}


def case(name: str) -> Case:
    if name not in _cases:
        _cases[name] = Case(name)
    return _cases[name]


def reference(c: Case) -> IpoptReference:
    if c.tr.key not in _refs:
        _refs[c.tr.key] = IpoptReference(c.tr.key)
    return _refs[c.tr.key]


def old_quadrature_j1(c: Case, controls: np.ndarray) -> float:
    """J1 exactly as planner.ocp's j1_function: trapezoid over the NM + 1 single-RK4-step nodes."""
    key, p = c.tr.key, c.tr.params
    m = key.substeps
    xs = simulate(c.tr.x0, np.repeat(controls, m, axis=0), p.dt / m, p.wheelbase, p.steering_lag, 1)
    f = sample_cost_function(key)
    cost = np.array([float(f(xs[j], p.offsets, p.slots.static.reshape(-1), p.slots.dynamic[j].reshape(-1)))
                     for j in range(xs.shape[0])])
    w = np.ones(cost.size)
    w[[0, -1]] = 0.5
    return float(p.dt / m * w @ cost)


@pytest.mark.parametrize("name", ["scenario1.json", "scenario2.json"])
def test_level1_same_optimum_and_path_as_ipopt(name: str) -> None:
    c = case(name)
    start = c.seeds[SEED]
    sol = c.prob.level1(c.data, start, max_iter=100, deadline=None)
    ref = reference(c).solve(c.prob, c.data, start)
    assert sol.status == "optimal", sol.message
    assert ref.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert abs(sol.J1 - ref.J1) <= 1e-4 * ref.J1
    gap = np.hypot(sol.states[:, 0] - ref.states[:, 0], sol.states[:, 1] - ref.states[:, 1])
    # the same path; it may drift by centimetres at the end of the horizon, past every obstacle, where
    # only the 1e-4 regularisation shapes it and both solvers stop at their tolerances
    assert float(np.median(gap)) < 0.01  # [m]
    assert float(gap.max()) < 0.25  # [m], planner.solve's "same path"


def test_states_are_the_resimulated_controls_and_j1_is_the_old_quadrature() -> None:
    c = case("scenario1.json")
    sol = c.prob.level1(c.data, c.seeds[SEED], max_iter=100, deadline=None)
    key, p = c.tr.key, c.tr.params
    xs = simulate(c.tr.x0, np.repeat(sol.controls, key.substeps, axis=0), p.dt / key.substeps,
                  p.wheelbase, p.steering_lag, 1)[:: key.substeps]
    assert sol.states.shape == (key.steps + 1, 5) and sol.controls.shape == (key.steps, 2)
    assert float(np.max(np.hypot(*(sol.states[:, :2] - xs[:, :2]).T))) < 0.01
    assert sol.J1 == pytest.approx(old_quadrature_j1(c, sol.controls), rel=1e-9)
    assert sol.J2 == pytest.approx(p.dt * float(np.sum(sol.controls[:, 1] ** 2)))
    assert np.all(sol.controls >= c.data.u_lower - 1e-12) and np.all(sol.controls <= c.data.u_upper + 1e-12)
    lat = sol.states[1:, 3] ** 2 * np.tan(sol.states[1:, 4]) / p.wheelbase
    assert float(np.max(np.abs(lat))) <= c.data.lateral_limit + 1e-5


def test_level2_keeps_the_j1_bound_lowers_j2_and_matches_ipopt() -> None:
    c = case("scenario1.json")
    sol1 = c.prob.level1(c.data, c.seeds[SEED], max_iter=100, deadline=None)
    bound = sol1.J1 * (1 + 1e-3)
    sol2 = c.prob.level2(c.data, sol1.controls, bound, max_iter=100, deadline=None)
    assert sol2.status in ("optimal", "acceptable"), sol2.message
    assert sol2.J1 <= bound * (1 + 1e-6)
    assert sol2.J2 < sol1.J2
    ref = reference(c).solve(c.prob, c.data, sol1.controls, level=2, j1_bound=bound)
    assert sol2.J2 == pytest.approx(ref.J2, rel=1e-3)


def test_warm_resolve_after_moving_an_obstacle_one_metre_takes_few_iterations() -> None:
    c = case("scenario1.json")
    sol = c.prob.level1(c.data, c.seeds[SEED], max_iter=100, deadline=None)
    moved = [o.model_copy(update={"position": (o.position[0] + 1.0, o.position[1])}) if o.id == "static_car_1"
             else o for o in c.scenario.obstacles]
    tr2 = transcribe(c.scenario.model_copy(update={"obstacles": moved}), PlannerOptions())
    assert tr2.key == c.tr.key
    data2 = StageData.from_transcription(tr2)
    warm = c.prob.level1(data2, sol.controls, max_iter=100, deadline=None, warm=sol.warm)
    cold = c.prob.level1(data2, c.seeds[SEED], max_iter=100, deadline=None)
    assert warm.status == "optimal", warm.message
    assert warm.iterations <= 10
    assert warm.iterations < cold.iterations
    assert warm.J1 == pytest.approx(cold.J1, rel=1e-4)


def test_step_decreases_the_merit_and_the_kkt_residual() -> None:
    c = case("scenario1.json")
    first = c.prob.level1(c.data, c.seeds[SEED], max_iter=3, deadline=None)
    # stopped, and says so ("failed" while the iterate still violates a path row by more than 1e-2)
    assert first.status in ("best_effort", "failed") and first.iterations == 3
    assert "iteration limit" in first.message
    nxt = c.prob.step(c.data, first.warm, 1)
    assert nxt.iterations == 1
    assert nxt.merit < first.merit
    again = c.prob.step(c.data, nxt.warm, 1)
    assert again.merit < nxt.merit
    assert again.kkt < first.kkt


def test_deadline_in_the_past_returns_the_start_as_best_effort() -> None:
    c = case("scenario1.json")
    sol = c.prob.level1(c.data, c.seeds[SEED], max_iter=100, deadline=0.0)
    assert sol.status == "best_effort" and sol.iterations == 0
    assert "deadline" in sol.message


def test_parallel_solves_equal_sequential_ones() -> None:
    c = case("scenario1.json")
    names = ["swerve_left_3.5m", "swerve_right_3.5m", "pass_building_south_east_left"]
    seq = [c.prob.level1(c.data, c.seeds[n], max_iter=100, deadline=None) for n in names]
    par: list[StageSolution | None] = [None] * len(names)

    def run(i: int) -> None:
        par[i] = c.prob.level1(c.data, c.seeds[names[i]], max_iter=100, deadline=None)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(names))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b in zip(seq, par, strict=True):
        assert b is not None
        assert b.J1 == a.J1 and b.iterations == a.iterations
        assert np.array_equal(a.controls, b.controls)


def test_level2_rejects_a_non_positive_bound() -> None:
    c = case("scenario1.json")
    with pytest.raises(ValueError):
        c.prob.level2(c.data, c.seeds[SEED], 0.0, max_iter=5, deadline=None)
    assert math.isinf(c.data.lateral_limit) is False
