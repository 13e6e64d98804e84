"""The stage-structured Gauss–Newton SQP (:mod:`planner.solvers.stage_sqp`) against IPOPT on the same NLP.

Each test proves a property the lead's planner relies on: the same J1* and path as IPOPT from the
same start (eqs. (12)–(14)), states that are the re-simulated controls, J1 by the old planner's
quadrature, level 2 keeping the bound (16) while lowering J2 (15), cheap warm re-solves, a real-time
step that decreases the merit, honest statuses and thread safety.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner import Scenario, load_scenario
from planner.formulation.stage_data import StageData
from planner.formulation.transcription import transcribe
from planner.model.vehicle import simulate
from planner.options import PlannerOptions
from planner.search.seeds import make_seeds
from planner.solvers.node_grid import sample_cost_function
from planner.solvers.stage_eval import Iterate
from planner.solvers.stage_qp import CondensedQP
from planner.solvers.stage_reference import IpoptReference
from planner.solvers.stage_sqp import StageProblem, StageSolution

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"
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
    """J1 exactly as planner.solvers.node_grid's j1_function: trapezoid over the NM + 1 single-RK4-step nodes."""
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
@pytest.mark.slow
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
    assert float(gap.max()) < 0.25  # [m], planner.solvers.node_solve's "same path"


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


@pytest.mark.slow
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
    for a, b in zip(seq, par, strict=True):  # to rounding: concurrent BLAS calls may round differently
        assert b is not None
        assert b.J1 == pytest.approx(a.J1, rel=1e-9, abs=1e-12) and b.iterations == a.iterations
        np.testing.assert_allclose(b.controls, a.controls, rtol=0, atol=1e-9)


def test_the_diagnostics_count_the_qp_work_of_the_solves() -> None:
    """A new problem has one workspace and no QP work; a level-1 solve solves at least one QP an
    iteration, each by at least one DAQP call, and the counters only grow."""
    c = case("scenario1.json")
    prob = StageProblem(c.tr.key)
    fresh = prob.diagnostics
    assert fresh.workspaces == 1 and fresh.qp_solves == fresh.daqp_calls == fresh.daqp_iterations == 0
    sol = prob.level1(c.data, c.seeds[SEED], max_iter=100, deadline=None)
    once = prob.diagnostics
    assert once.qp_solves >= sol.iterations > 0
    assert once.daqp_calls >= once.qp_solves and once.daqp_iterations > 0
    prob.level1(c.data, c.seeds[SEED], max_iter=100, deadline=None)
    twice = prob.diagnostics
    assert twice.qp_solves == 2 * once.qp_solves and twice.daqp_iterations == 2 * once.daqp_iterations


def test_level2_rejects_a_non_positive_bound() -> None:
    c = case("scenario1.json")
    with pytest.raises(ValueError):
        c.prob.level2(c.data, c.seeds[SEED], 0.0, max_iter=5, deadline=None)
    assert math.isinf(c.data.lateral_limit) is False


# --------------------------------------------------------------------------- the QP of one iteration


def _qp_at(c: Case, controls: np.ndarray, level: int = 1, bound: float = math.inf,
           lam_j1: float = 1.0) -> tuple[CondensedQP, Iterate]:
    """The condensed QP of one iteration at ``controls`` (after setup), and the point."""
    return c.prob.qp_at(c.data, controls, level, bound, lam_j1)


def _full_qp(qp: CondensedQP, pt: Iterate, data: StageData, level: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every path row of the layout at ``pt``: the lateral rows (zero rows with infinite bounds when
    the limit is infinite), all N speed rows ``v_k >= 0``, and the J1 row (infinite at level 1)."""
    n, m, nu_ = qp.n, qp.m, qp.n_u
    nlat = n * m
    rows = np.zeros((nlat + n + 1, nu_))
    lo = np.full(nlat + n + 1, -np.inf)
    hi = np.full(nlat + n + 1, np.inf)
    if math.isfinite(data.lateral_limit):
        rows[:nlat] = qp.C[:nlat]
        lo[:nlat] = -data.lateral_limit - pt.lat.reshape(-1)
        hi[:nlat] = data.lateral_limit - pt.lat.reshape(-1)
    rows[nlat: nlat + n] = qp.state_sensitivities[1:, 3]  # dv_k/du
    lo[nlat: nlat + n] = -pt.X[1:, 3]
    if level == 2:
        rows[-1] = qp.C[-1]
        hi[-1] = qp.hi[-1]
    return rows, lo, hi


@pytest.mark.parametrize("name, level", [("scenario1.json", 1), ("scenario1.json", 2),
                                         ("stress/gap_chicane.json", 1)])
def test_the_qp_with_only_the_rows_that_can_bind_gives_the_step_of_the_full_qp(name: str, level: int) -> None:
    c = case(name)
    start = c.seeds[SEED] if SEED in c.seeds else next(iter(c.seeds.values()))
    sol = c.prob.level1(c.data, start, max_iter=3, deadline=None)  # an iterate on the way, rows binding
    bound = sol.J1 * 1.01 if level == 2 else math.inf
    qp, pt = _qp_at(c, sol.controls, level, bound)
    n_layout = qp.n_rows
    if not math.isfinite(c.data.lateral_limit):
        assert qp.C.shape[0] < n_layout - qp.n * qp.m  # no lateral rows passed
    dscale = 1.0 / (0.5 * (c.data.u_upper - c.data.u_lower)) ** 2
    step = qp.solve(1e-6, dscale, False)
    assert step.ok and step.lam_rows.shape == (n_layout,)
    # the reduced QP is a relaxation of the full one: its step is optimal for the full QP when it
    # satisfies every row of it; and DAQP on the full QP (through CasADi) finds no lower objective
    rows, lo, hi = _full_qp(qp, pt, c.data, level)
    r = rows @ step.du
    assert np.all(r >= lo - 1e-7) and np.all(r <= hi + 1e-7)
    import casadi as ca

    H = qp.H + np.diag(1e-6 * np.tile(dscale, qp.n))
    rn = np.linalg.norm(rows, axis=1)
    rn = np.where(rn > 0, rn, 1.0)  # rows normalised, as the solver does (DAQP's tolerance is absolute)
    solver = ca.conic("full", "daqp", {"h": ca.Sparsity.dense(*H.shape), "a": ca.Sparsity.dense(*rows.shape)},
                      {"error_on_fail": False, "daqp": {"primal_tol": 1e-9}})
    out = solver(h=H, g=qp.g, a=rows / rn[:, None], lba=np.clip(lo / rn, -1e20, 1e20),
                 uba=np.clip(hi / rn, -1e20, 1e20), lbx=qp.lbx, ubx=qp.ubx)
    assert solver.stats()["success"]
    full = np.asarray(out["x"]).reshape(-1)

    def model(d: np.ndarray) -> float:
        return float(qp.g @ d + 0.5 * d @ H @ d)

    # (H is ill-conditioned, eigenvalues from 1e-5: DAQP through CasADi stops at a point about 1e-6
    # higher and up to 1e-2 away; the reduced QP's step is at least as good and feasible for all rows)
    assert model(step.du) <= model(full) + 1e-8 * abs(model(full))


@pytest.mark.parametrize("name", ["scenario1.json", "stress/child_between_cars.json"])
def test_the_screened_qp_gives_the_full_qps_step_on_random_points(name: str) -> None:
    """Row screening (the settled tail of a solve) passes DAQP only some rows and adds the omitted
    ones its step violates: the answer is the step and multipliers of the QP with every row, also
    when the working set it starts from is another point's (so that rows must be added)."""
    c = case(name)
    rng = np.random.default_rng(7)
    lo, hi = c.data.u_lower, c.data.u_upper
    start = c.seeds[SEED] if SEED in c.seeds else next(iter(c.seeds.values()))
    dscale = 1.0 / (0.5 * (hi - lo)) ** 2
    passed, added = [], 0
    previous = None
    for _ in range(6):
        u = np.clip(start + rng.normal(scale=0.1, size=start.shape) * (hi - lo), lo, hi)
        qp, _ = _qp_at(c, u)
        qp.screen = False
        full = qp.solve(1e-4, dscale, False)
        for warm in ((full.lam_u, full.lam_rows), previous):
            if warm is None:
                continue
            qp.screen, qp.settled = True, True
            rounds = qp.diagnostics.screen_rounds
            step = qp.solve(1e-4, dscale, False, *warm)
            added += qp.diagnostics.screen_rounds - rounds
            passed.append(qp.diagnostics.rows_passed / qp.rows.size)
            assert step.ok and full.ok
            assert float(np.max(np.abs(step.du - full.du))) < 1e-7
            scale = 1.0 + float(np.max(np.abs(full.lam_rows)))
            assert float(np.max(np.abs(step.lam_rows - full.lam_rows))) < 1e-6 * scale
        previous = (full.lam_u, full.lam_rows)
    assert min(passed) < 1.0  # rows were left out
    if math.isinf(c.data.lateral_limit) or c.data.lateral_limit > 5.0:
        assert added > 0  # (dry: few rows near their bounds) and some had to be added back


def test_a_warm_started_qp_gives_the_cold_step_in_fewer_active_set_iterations() -> None:
    c = case("scenario1.json")
    sol = c.prob.level1(c.data, c.seeds[SEED], max_iter=4, deadline=None)
    qp, _ = _qp_at(c, sol.controls)
    dscale = 1.0 / (0.5 * (c.data.u_upper - c.data.u_lower)) ** 2
    cold = qp.solve(1e-6, dscale, False)
    cold_iterations = qp.diagnostics.daqp_iterations
    warm = qp.solve(1e-6, dscale, False, cold.lam_u, cold.lam_rows)
    assert warm.ok and cold.ok
    assert float(np.max(np.abs(warm.du - cold.du))) < 1e-8
    assert qp.diagnostics.daqp_iterations < cold_iterations
    # a wrong working set (every bound active at its upper end) is still solved, to the same step
    wrong = qp.solve(1e-6, dscale, False, np.ones_like(cold.lam_u), np.zeros_like(cold.lam_rows))
    assert wrong.ok and float(np.max(np.abs(wrong.du - cold.du))) < 1e-8


def test_a_level1_solve_stops_where_the_model_no_longer_resolves_the_decrease(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """scenario2_child from its straight seed: the last iterations of the tight test (a predicted
    decrease of 1e-8 of 1 + |f|) take half steps at poor ratios for changes of J1 below 1e-5 of it.
    The solve ends there, at a feasible point as good within that share, and sooner."""
    import planner.solvers.stage_sqp as so

    c = case("scenario2_child.json")
    u0 = c.seeds["straight"]
    stopped = c.prob.level1(c.data, u0, max_iter=100, deadline=None)
    monkeypatch.setattr(so, "STALL_PRED", 0.0)
    tight = c.prob.level1(c.data, u0, max_iter=100, deadline=None)
    assert stopped.status == tight.status == "optimal", (stopped.message, tight.message)
    assert "below what the model resolves" in stopped.message
    assert stopped.iterations < tight.iterations
    assert abs(stopped.J1 - tight.J1) <= 1e-5 * tight.J1
    assert c.prob.evaluate(c.data, stopped.controls).lateral_excess <= 1e-6


def test_a_re_solve_with_shifted_bounds_continues_in_daqps_workspace_to_the_fresh_step() -> None:
    """A second-order correction re-solves the QP of its iteration with the rows' bounds shifted: in
    the workspace DAQP kept (same H, gradient and rows, the working set of the step it corrects),
    updating only the bounds, and to the step a fresh set-up of the same QP gives."""
    c = case("scenario2_child.json")
    sol = c.prob.level1(c.data, c.seeds[SEED], max_iter=3, deadline=None)
    qp, _ = _qp_at(c, sol.controls)
    dscale = 1.0 / (0.5 * (c.data.u_upper - c.data.u_lower)) ** 2
    first = qp.solve(1e-6, dscale, False)
    assert first.ok
    shift = 0.02 * np.random.default_rng(5).standard_normal(qp.lo.shape)
    qp.lo, qp.hi = qp.lo - np.abs(shift), qp.hi - shift
    reused = qp.diagnostics.reused
    again = qp.solve(1e-6, dscale, False, first.lam_u, first.lam_rows)
    assert qp.diagnostics.reused == reused + 1
    qp.forget_workspace()  # nothing kept: a fresh set-up
    ref = qp.solve(1e-6, dscale, False, first.lam_u, first.lam_rows)
    assert qp.diagnostics.reused == reused + 1
    assert again.ok and ref.ok
    assert float(np.max(np.abs(again.du - ref.du))) < 1e-8
    assert float(np.max(np.abs(again.du - first.du))) > 1e-6  # (the shift changed the step)
    # another mu is another H: set up anew
    qp.solve(1e-3, dscale, False, ref.lam_u, ref.lam_rows)
    assert qp.diagnostics.reused == reused + 1


def test_the_curvature_correction_takes_out_only_the_curvature_the_gradients_do_not_show() -> None:
    c = case("scenario1.json")
    qp, _ = _qp_at(c, c.seeds[SEED])
    B = qp.H.copy()
    rng = np.random.default_rng(3)
    s = rng.normal(size=B.shape[0])
    sbs = float(s @ B @ s)
    qp.secant(s, 0.3 * (B @ s))  # the gradients show 30 % of the model's curvature
    H = qp.H
    assert float(s @ H @ s) == pytest.approx(0.3 * sbs, rel=1e-9)
    assert float(np.min(np.linalg.eigvalsh(0.5 * (H + H.T)))) > -1e-9 * float(np.max(np.abs(B)))
    t = rng.normal(size=B.shape[0])
    t -= (t @ B @ s) / sbs * s  # B-conjugate to s: untouched
    assert float(t @ H @ t) == pytest.approx(float(t @ B @ t), rel=1e-9)
    qp.H = B.copy()
    qp.secant(s, 2.0 * (B @ s))  # more curvature than the model: no change
    assert np.array_equal(qp.H, B)


def test_the_curvature_correction_cuts_the_crawl_of_a_warm_re_solve_to_the_same_minimum() -> None:
    c = case("scenario1.json")
    corrected = StageProblem(c.tr.key, curvature_correction=True)
    sol = c.prob.level1(c.data, c.seeds[SEED], max_iter=100, deadline=None)
    # the bench's case: the obstacle hit at the minimum moved 1 m across the road opens a gap
    moved = [o.model_copy(update={"position": (o.position[0], o.position[1] + 1.0)}) if o.id == "static_car_3"
             else o for o in c.scenario.obstacles]
    tr2 = transcribe(c.scenario.model_copy(update={"obstacles": moved}), PlannerOptions())
    data2 = StageData.from_transcription(tr2)
    uncorrected = StageProblem(c.tr.key, tail_correction=False)
    plain = uncorrected.level1(data2, sol.controls, max_iter=100, deadline=None, warm=sol.warm)
    fast = corrected.level1(data2, sol.controls, max_iter=100, deadline=None, warm=sol.warm)
    tail = c.prob.level1(data2, sol.controls, max_iter=100, deadline=None, warm=sol.warm)  # the default
    assert plain.status == fast.status == tail.status == "optimal"
    assert fast.J1 == pytest.approx(plain.J1, rel=1e-4)
    assert tail.J1 == pytest.approx(plain.J1, rel=1e-4)
    assert fast.iterations < plain.iterations / 2
    assert tail.iterations < plain.iterations / 2


@pytest.mark.parametrize("name, seeds", [
    ("stress/slalom.json", ["swerve_right_1.75m", "swerve_left_3.5m", "swerve_right_3.5m", "swerve_left_5m"]),
    ("stress/gap_parked_row.json", ["straight", "pass_parked_0_left", "pass_building_right_a_right"]),
])
def test_the_tail_correction_cuts_the_crawl_of_cold_solves_to_the_same_minimum(name: str, seeds: list[str]) -> None:
    """Cold solves whose plain model crawls to the minimum (full steps that do better than predicted,
    the active set settled) reach the same minimum in far fewer iterations with the tail correction."""
    c = case(name)
    plain_prob = StageProblem(c.tr.key, tail_correction=False)
    plain_its = tail_its = 0
    for seed in seeds:
        plain = plain_prob.level1(c.data, c.seeds[seed], max_iter=100, deadline=None)
        tail = c.prob.level1(c.data, c.seeds[seed], max_iter=100, deadline=None)
        assert plain.status == tail.status == "optimal", seed
        assert tail.J1 == pytest.approx(plain.J1, rel=1e-3, abs=1e-5), seed
        plain_its += plain.iterations
        tail_its += tail.iterations
    assert tail_its < 0.6 * plain_its


def test_level1_corrects_full_steps_that_break_the_lateral_rows_instead_of_crawling_at_half_steps() -> None:
    """Dry stress scenarios (lateral limit 8 m/s^2): without the second-order correction the full
    steps keep leaving the lateral rows' linearisation and the solves crawl at half steps."""
    c = case("stress/crossing_groups.json")
    plain_prob = StageProblem(c.tr.key, second_order_correction=False)
    plain_its = its = 0
    for seed in ("straight", "swerve_right_1.75m", "pass_tree_left", "brake"):
        plain = plain_prob.level1(c.data, c.seeds[seed], max_iter=100, deadline=None)
        sol = c.prob.level1(c.data, c.seeds[seed], max_iter=100, deadline=None)
        assert plain.status == sol.status == "optimal", seed
        assert c.prob.evaluate(c.data, sol.controls).lateral_excess <= 1e-6
        assert sol.J1 == pytest.approx(plain.J1, abs=1e-3), seed  # (J1 about 0.007: both avoid contact)
        plain_its += plain.iterations
        its += sol.iterations
    assert its < 0.75 * plain_its


def test_level2_corrects_a_full_step_that_breaks_the_j1_row_to_second_order() -> None:
    c = case("stress/gap_chicane.json")
    sol1 = c.prob.level1(c.data, c.seeds[SEED], max_iter=100, deadline=None)
    bound = sol1.J1 * (1 + 1e-3)
    qp, pt = _qp_at(c, sol1.controls, 2, bound, lam_j1=0.0)  # a cold level 2: no multiplier yet
    dscale = 1.0 / (0.5 * (c.data.u_upper - c.data.u_lower)) ** 2
    step = qp.solve(1e-3, dscale, False)
    n = c.tr.key.steps

    def at(d: np.ndarray) -> Iterate:
        return c.prob.iterate(c.data, np.clip(sol1.controls + d.reshape(n, 2), c.data.u_lower, c.data.u_upper),
                              2, bound)

    trial = at(step.du)
    # the least-squares multiplier gives the first model J1's curvature: the full step stays near
    # the bound (without it, J1 of this step is 1e7 times the bound)
    assert 0.0 < trial.viol < 0.1
    soc = qp.corrected(trial, step.du, bound, 1e-3, dscale, step.lam_u, step.lam_rows)
    assert soc is not None
    assert at(soc).viol < 0.01 * trial.viol


def test_level2_converges_where_the_step_slides_along_the_j1_bound() -> None:
    c = case("stress/gap_parked_row.json")
    sol1 = c.prob.level1(c.data, c.seeds["swerve_left_1.75m"], max_iter=100, deadline=None)
    bound = sol1.J1 * (1 + 1e-3)
    sol2 = c.prob.level2(c.data, sol1.controls, bound, max_iter=100, deadline=None)
    assert sol2.status == "optimal", sol2.message
    assert sol2.iterations < 60
    assert sol2.J1 <= bound * (1 + 1e-6)
    assert sol2.J2 <= sol1.J2


def test_the_planner_corrects_the_curvature_of_warm_restarts_only() -> None:
    """StageSolver: a restart from a solver point (a re-plan) takes the corrected model, a cold start the plain one."""
    from planner.result import WarmStart
    from planner.solvers.stage_solver import StageSolver

    c = case("scenario1.json")
    sol = c.prob.level1(c.data, c.seeds[SEED], max_iter=100, deadline=None)
    moved = [o.model_copy(update={"position": (o.position[0], o.position[1] + 1.0)}) if o.id == "static_car_3"
             else o for o in c.scenario.obstacles]
    opts = PlannerOptions()
    tr2 = transcribe(c.scenario.model_copy(update={"obstacles": moved}), opts)
    solver = StageSolver(c.prob, tr2, opts)
    data2 = solver.data
    warm = solver.solve(1, sol.controls, WarmStart(solver.key, sol.warm), math.inf, mode="warm")
    cold = solver.solve(1, sol.controls, None, math.inf, mode="cold")
    corrected = c.prob.level1(data2, sol.controls, max_iter=100, warm=sol.warm, curvature_correction=True)
    plain = c.prob.level1(data2, sol.controls, max_iter=100, curvature_correction=False)
    assert warm.iterations == corrected.iterations and warm.J1 == corrected.J1
    assert cold.iterations == plain.iterations and cold.J1 == plain.J1
    assert warm.iterations < cold.iterations


def test_the_log_j1_row_is_the_bound_of_eq16_and_its_slope() -> None:
    from planner.formulation.stage_data import j1_row

    c = case("scenario1.json")
    bound = 2.0
    for j1 in (1e-9, 0.5, 2.0, 7.0):
        value, slope = j1_row(j1, bound, c.data)
        assert (value <= 0.0) == (j1 <= bound)  # the same feasible set
        assert slope == pytest.approx(1.0 / j1)
    value, slope = j1_row(bound, bound, c.data)
    assert value == 0.0 and slope * bound == pytest.approx(1.0)  # at the bound: the row J1 / bound - 1
    assert math.isfinite(j1_row(0.0, bound, c.data)[0])  # J1 = 0 (no pair within reach) is floored


@pytest.mark.slow
def test_level2_at_the_floor_finishes_on_the_sqp_near_ipopts_j2() -> None:
    """slalom: J1* is about 0 and the bound is eq. (16)'s floor; J1 rises by orders of magnitude within
    a short step (debris on both sides).  Without the box it stops at the cap; level 2's second
    attempt, with the box, must converge, keep the bound (16) and come within 5 % of IPOPT's J2."""
    from planner import plan

    c = case("stress/slalom.json")
    # a level-1 path at the floor from the global stage's three best classes (the plan's default
    # screens more and ends on another path at the floor, from which the SQP's level 2 stops at
    # its cap "acceptable" and the plan's level 2 is retried with the trust region)
    start = plan(c.scenario, options=PlannerOptions(screen_classes=3)).level1.controls
    best = c.prob.evaluate(c.data, start)
    bound = best.J1 + PlannerOptions().epsilon_floor * c.tr.j1_ref
    sol2 = c.prob.level2(c.data, start, bound, max_iter=PlannerOptions().level2_iterations, deadline=None)
    assert sol2.status == "optimal", sol2.message
    assert sol2.J1 <= bound * (1 + 1e-6)
    assert sol2.J2 < c.data.dt * float(np.sum(start[:, 1] ** 2))
    ref = reference(c).solve(c.prob, c.data, start, level=2, j1_bound=bound)
    assert ref.J1 <= bound * (1 + 1e-6)
    assert sol2.J2 <= ref.J2 * 1.05  # a non-convex level 2: IPOPT's minimum may differ a little


@pytest.mark.parametrize("name", ["red_tiny_obstacle.json", "red_vip_child.json"])
def test_level2_converges_where_the_trust_region_would_stop_it(name: str) -> None:
    """A speck of an obstacle beside the path (J1* = 0), and a child among adults beside a wall:
    scenes where the box trust region from the start stops level 2 at its cap or fails its QP.
    Level 2 must finish on the SQP, keep the bound (16) and lower J2."""
    from planner import plan

    sc = load_scenario(Path(__file__).resolve().parents[2] / "data" / name)
    r = plan(sc)
    assert r.status == "optimal", r.message
    assert r.info["level2_solver"] == "stages"
    assert r.J1_level2 <= (r.J1_level1 + r.info["epsilon_abs"]) * (1 + 1e-6)
    j2_level1 = sc.horizon.dt * float(np.sum(r.level1.controls[:, 1] ** 2))
    assert r.J2_level2 < j2_level1


def test_level2_needs_a_finite_bound_and_a_short_solve_is_not_retried() -> None:
    """The log row of eq. (16) has no value for an infinite bound: refused with a message.  A level 2
    of a follow step's few iterations stops at them (no second attempt with the trust region)."""
    c = case("scenario1.json")
    u = make_seeds(c.scenario, c.tr.obstacles)[0].controls
    with pytest.raises(ValueError, match="finite"):
        c.prob.level2(c.data, u, math.inf)
    j1 = c.prob.evaluate(c.data, u).J1
    short = c.prob.level2(c.data, u, 0.5 * j1, max_iter=3)  # far below the start: not finished in 3
    assert short.iterations <= 3 and not short.trust_region


def test_a_degenerate_qp_is_given_up_at_the_iteration_cap(monkeypatch: pytest.MonkeyPatch) -> None:
    """crossing_groups, its largest contributor dragged 1 m (as bench/bench_planner.py does): the
    follow step's QPs cycle in DAQP.  Every DAQP call that reaches DAQP_ITER_LIMIT is given up there
    (DAQP's exit flag -4, the iteration limit, never taken as a solution), and the step still returns
    a path.  DAQP may count a few iterations past the cap, and how many depends on the CPU's
    rounding, so the count is bounded, not pinned."""
    from planner import follow, plan
    from planner.solvers.stage_qp import DAQP_ITER_LIMIT, DaqpResult

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[3] / "bench"))
    from bench_planner import _dragged

    sc = case("stress/crossing_groups.json").scenario
    base = plan(sc)
    moved = _dragged(sc, [oid for oid, _, _ in base.top_contributors(len(sc.obstacles))])
    seen: list[tuple[int, int]] = []
    inner = CondensedQP._daqp

    def counted(qp: CondensedQP, *args: Any) -> DaqpResult:
        out = inner(qp, *args)
        seen.append((out.iterations, out.flag))
        return out

    monkeypatch.setattr(CondensedQP, "_daqp", counted)
    step = follow(moved, base)
    assert seen
    capped = [(n, flag) for n, flag in seen if n >= DAQP_ITER_LIMIT]
    assert all(flag == -4 for _, flag in capped), capped
    assert all(n <= 1.01 * DAQP_ITER_LIMIT for n, _ in seen), seen
    assert step.info["phase"] == "following" and np.isfinite(step.J1_level1)
