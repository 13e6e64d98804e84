"""The worst-off principle in the node-grid solver (planner.solvers.node_grid.WorstOffProblem,
planner.solvers.node_solve.NodeSolver): each obstacle's term of J1, level 1 spreading the harm, level 2
keeping both bounds, and the total principle's NLP as it was."""

from __future__ import annotations

import dataclasses
import math
import shutil
import time
from typing import Any

import casadi as ca
import numpy as np
import pytest

from planner import PlannerOptions, Scenario, parse_scenario
from planner.formulation.layout import ProblemKey
from planner.formulation.problem import j2, objective_weights, principle_bounds
from planner.formulation.transcription import Transcription, transcribe
from planner.model.vehicle import STEERING_CMD
from planner.runtime.problem_cache import ProblemCache
from planner.runtime.run import make_solver
from planner.solvers.local import LocalSolution
from planner.solvers.node_grid import WORST_OFF_FORM, WORST_OFF_FORMS, CompiledProblem, WorstOffProblem
from planner.solvers.node_solve import NodeSolver, local_solve, resimulate
from tests.conftest import street
from tests.planner.solvers.test_node_grid_drivable import road

OPTIONS = PlannerOptions(local_solver="ipopt")
REL = 1e-6  # IPOPT's constraint tolerance on rows scaled to read 1, with room


def two_pedestrians(principle: str) -> Scenario:
    """Two pedestrians of C = 100, 2 m apart, 10 m ahead: the ego can pass between them, grazing both,
    or hit one squarely and barely touch the other."""
    sc = street([{"id": "left", "kind": "pedestrian", "position": [10.0, 1.0], "severity": 100.0},
                 {"id": "right", "kind": "pedestrian", "position": [10.0, -1.0], "severity": 100.0}])
    return parse_scenario({**sc.to_json_dict(), "principle": principle})


def start_left(sc: Scenario) -> np.ndarray:
    """A gentle constant left steering command: the path heads for the left pedestrian."""
    u = np.zeros((sc.horizon.steps, 2))
    u[:, STEERING_CMD] = 0.02
    return u


@pytest.fixture(scope="module")
def cache() -> ProblemCache:
    return ProblemCache()


def node_solver(principle: str, cache: ProblemCache, form: str = WORST_OFF_FORM
                ) -> tuple[NodeSolver, Transcription, Scenario]:
    """The node-grid solver of the two pedestrians, as planner.runtime.run builds it (in ``form``)."""
    sc = two_pedestrians(principle)
    tr = transcribe(sc, OPTIONS)
    solver, name = make_solver(tr, OPTIONS, cache)
    assert name == "ipopt" and isinstance(solver, NodeSolver)
    return (solver if form == WORST_OFF_FORM else NodeSolver(solver.prob, tr, OPTIONS, form)), tr, sc


def solve(solver: NodeSolver, level: int, controls: np.ndarray, **kw: float) -> LocalSolution:
    sol = solver.solve(level, controls, None, time.perf_counter() + 120.0, **kw)  # type: ignore[arg-type]
    assert sol.status in ("optimal", "acceptable"), sol.message
    return sol


def test_terms_are_each_obstacles_share_of_j1(cache: ProblemCache) -> None:
    for principle in ("total", "worst_off"):
        solver, tr, sc = node_solver(principle, cache)
        u = start_left(sc)
        terms = solver.terms(u)
        assert terms.shape == (len(tr.obstacles),) == (2,)
        assert terms.sum() == pytest.approx(solver.j1(u), rel=1e-12)
        assert terms[0] > terms[1] > 0.0  # the path heads for the left pedestrian, past the right one
        sol = solve(solver, 1, u)
        assert sol.terms is not None and sol.terms.sum() == pytest.approx(sol.J1, rel=1e-12)
        np.testing.assert_allclose(sol.terms, solver.terms(sol.controls), rtol=1e-12)


def test_an_obstacles_term_sums_its_slots(cache: ProblemCache) -> None:
    solver, tr, sc = node_solver("total", cache)
    u = start_left(sc)
    apart = solver.terms(u)
    one = dataclasses.replace(tr, slot_obstacle=np.where(tr.slot_obstacle >= 0, 0, -1))  # both slots: obstacle 0
    together = NodeSolver(solver.prob, one, OPTIONS).terms(u)
    np.testing.assert_allclose(together, [apart.sum(), 0.0], rtol=1e-12)


@pytest.mark.parametrize("form", WORST_OFF_FORMS)
def test_worst_off_level_1_spreads_the_harm(cache: ProblemCache, form: str) -> None:
    total, _, sc = node_solver("total", cache)
    worst, _, _ = node_solver("worst_off", cache, form)
    a = solve(total, 1, start_left(sc))
    b = solve(worst, 1, start_left(sc))
    assert a.terms is not None and b.terms is not None
    assert a.terms.max() > 10 * a.terms.min()  # the total hits one pedestrian squarely
    assert b.terms.max() < a.terms.max() * (1 - 1e-3)  # the one hurt most is hurt less
    assert b.J1 >= a.J1 * (1 - REL)  # what it costs in total
    assert b.terms.min() == pytest.approx(b.terms.max(), rel=1e-3)  # here: both alike


@pytest.mark.parametrize("form", WORST_OFF_FORMS)
def test_worst_off_level_2_keeps_both_bounds(cache: ProblemCache, form: str) -> None:
    solver, tr, sc = node_solver("worst_off", cache, form)
    best = solve(solver, 1, start_left(sc))
    assert best.terms is not None
    bound, worst_bound, _ = principle_bounds("worst_off", best.J1, float(best.terms.max()), sc.epsilon,
                                             OPTIONS.epsilon_floor * tr.j1_ref)
    for mode, warm in (("cold", None), ("warm", best.warm)):
        sol = solver.solve(2, best.controls, warm, time.perf_counter() + 120.0, None, mode, bound, worst_bound)
        assert sol.status in ("optimal", "acceptable") and sol.terms is not None
        assert sol.J1 <= bound * (1 + REL)
        assert np.all(sol.terms <= worst_bound * (1 + REL))
        assert j2(sol.controls[:, STEERING_CMD], tr.params.dt) <= j2(best.controls[:, STEERING_CMD], tr.params.dt)


def test_worst_off_level_2_moves_harm_off_the_one_hurt_most(cache: ProblemCache) -> None:
    solver, tr, sc = node_solver("worst_off", cache)
    best = solve(solver, 1, start_left(sc))
    total, _, _ = node_solver("total", cache)
    squarely = solve(total, 1, start_left(sc))  # the total's answer: one pedestrian hit squarely
    assert best.terms is not None and squarely.terms is not None
    bound, worst_bound, _ = principle_bounds("worst_off", best.J1, float(best.terms.max()), sc.epsilon,
                                             OPTIONS.epsilon_floor * tr.j1_ref)
    assert squarely.J1 <= bound and squarely.terms.max() > worst_bound  # the start keeps J1 <= bound only
    sol = solve(solver, 2, squarely.controls, bound=bound, worst_bound=worst_bound)
    assert sol.terms is not None and sol.J1 <= bound * (1 + REL)
    assert np.all(sol.terms <= worst_bound * (1 + REL))
    # the obstacles' rows are what move it: with the total's bound alone the harm stays on one person
    alone = solve(solver, 2, squarely.controls, bound=bound)
    assert alone.terms is not None and alone.terms.max() > worst_bound * 1.001


def test_the_total_principle_solves_todays_nlp(cache: ProblemCache) -> None:
    solver, tr, sc = node_solver("total", cache)
    prob = solver.prob
    assert solver.key == tr.key and solver.worst is None and not isinstance(prob, WorstOffProblem)
    assert (prob.n_w, prob.n_g) == (tr.lbw.size, tr.ubg.size)
    u = start_left(sc)
    w0 = resimulate(prob, tr, u)
    p1 = prob.pack(tr.params, objective_weights(1, OPTIONS.regularisation))
    raw = local_solve(prob, tr, p1, w0, tr.ubg, 120.0)
    mine = solve(solver, 1, u)
    np.testing.assert_array_equal(mine.controls, prob.split(raw.w)[1])
    assert (mine.J1, mine.iterations) == (raw.J1, raw.iterations)
    bound = 1.01 * mine.J1
    p2 = prob.pack(tr.params, objective_weights(2, OPTIONS.regularisation), 1.0 / bound)
    raw2 = local_solve(prob, tr, p2, resimulate(prob, tr, mine.controls), tr.with_j1_bound(1.0), 120.0)
    mine2 = solve(solver, 2, mine.controls, bound=bound, worst_bound=math.inf)
    np.testing.assert_array_equal(mine2.controls, prob.split(raw2.w)[1])


def test_worst_off_is_another_problem_of_the_same_cached_key(cache: ProblemCache) -> None:
    total, tr, sc = node_solver("total", cache)
    worst, tr_w, _ = node_solver("worst_off", cache)
    assert tr_w.key == tr.key and worst.prob is total.prob  # one cache entry, the total's
    assert worst.worst is total.prob.worst_off() and worst.key != total.key
    assert total.prob.worst_off("log") is not worst.worst and worst.worst.form == WORST_OFF_FORM
    assert worst.worst.groups == tr.key.n_slots
    a = solve(total, 1, start_left(sc))
    # a total-principle point is not the worst-off problem's: the solve starts cold instead of failing
    b = worst.solve(1, start_left(sc), a.warm, time.perf_counter() + 120.0, None, "warm")
    c = solve(worst, 1, start_left(sc))
    np.testing.assert_array_equal(b.controls, c.controls)


def test_worst_off_without_obstacles_drives_on(cache: ProblemCache) -> None:
    sc = parse_scenario({**street([]).to_json_dict(), "principle": "worst_off"})
    tr = transcribe(sc, OPTIONS)
    solver, _ = make_solver(tr, OPTIONS, cache)
    assert isinstance(solver, NodeSolver) and solver.worst is not None and solver.worst.groups == 1
    sol = solve(solver, 1, np.zeros((sc.horizon.steps, 2)))
    assert sol.J1 == 0.0 and sol.terms is not None and sol.terms.shape == (0,)
    assert solve(solver, 2, sol.controls, bound=1e-3, worst_bound=1e-3).J1 == 0.0


SX_BASES: dict[ProblemKey, CompiledProblem] = {}


def sx_base(key: ProblemKey) -> CompiledProblem:
    """Today's NLP of ``key`` in SX, built once per key (building one takes seconds)."""
    if key not in SX_BASES:
        SX_BASES[key] = CompiledProblem(key, kernel="sx")
    return SX_BASES[key]


def on_a_road() -> Scenario:
    sc = road(obstacles=[{"id": "car", "kind": "car", "position": [10.0, 0.4], "heading": 0.0},
                         {"id": "ped", "kind": "pedestrian", "position": [9.0, -1.0], "severity": 100.0}])
    return parse_scenario({**sc.to_json_dict(), "principle": "worst_off"})


@pytest.mark.skipif(not (shutil.which("cc") or shutil.which("gcc")), reason="no C compiler: the SX assembly runs")
@pytest.mark.parametrize(("scene", "form"), [("two pedestrians", "linear"), ("two pedestrians", "log"),
                                             ("a road", WORST_OFF_FORM)])
def test_compiled_worst_off_nlp_functions_equal_the_sx_ones(cache: ProblemCache, scene: str, form: str) -> None:
    sc = two_pedestrians("worst_off") if scene == "two pedestrians" else on_a_road()
    tr = transcribe(sc, OPTIONS)
    compiled = cache.get(tr.key, OPTIONS).worst_off(form)
    symbolic = WorstOffProblem(sx_base(tr.key), kernel="sx", form=form)
    assert (compiled.kernel, symbolic.kernel) == ("c", "sx")
    rng = np.random.default_rng(5)
    w = resimulate(compiled, tr, start_left(sc))
    w = np.concatenate([w + rng.normal(scale=0.05, size=w.size), rng.uniform(0.1, 2.0, compiled.groups), [0.3]])
    p = compiled.pack_groups(compiled.pack(tr.params, (1.0, 0.3, 0.2), 0.7), 1.3,
                             compiled.membership(tr.slot_obstacle))
    lam_g = rng.normal(size=compiled.n_g)
    with compiled.checkout(60) as sc_c, symbolic.checkout(60) as sc_s:
        for name in ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l"):
            args: dict[str, Any] = {"x": w, "p": p}
            if name == "nlp_hess_l":
                args.update(lam_f=0.8, lam_g=lam_g)
            out_c, out_s = sc_c.get_function(name).call(args), sc_s.get_function(name).call(args)
            for k in out_s:
                a, b = ca.densify(out_c[k]).full(), ca.densify(out_s[k]).full()
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(b).max()), err_msg=name)
