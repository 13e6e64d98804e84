"""The drivable area inside the node-grid OCP (planner.solvers.node_grid, planner.solvers.node_solve): slots,
rows, derivatives."""

from __future__ import annotations

import dataclasses
import shutil
from typing import Any

import casadi as ca
import numpy as np
import pytest

import planner
from planner import PlannerOptions, ScenarioError, parse_scenario
from planner.formulation.evaluate import fine_states
from planner.formulation.layout import ConstraintLayout
from planner.formulation.transcription import transcribe
from planner.model.drivable import drivable_constraints, g_of_parameters
from planner.model.vehicle import NX
from planner.runtime.problem_cache import ProblemCache
from planner.solvers.node_grid import CompiledProblem
from planner.solvers.node_solve import local_solve, resimulate
from tests.conftest import GENEROUS, street

CAR = [{"id": "car", "kind": "car", "position": [14.0, 0.4], "heading": 0.0}]


def road(half_width: float = 2.5, obstacles: list[dict[str, Any]] | None = None, **ego: Any) -> planner.Scenario:
    """A short straight road ``|y| <= half_width`` with grass beside it, as the drivable area."""
    d = street(CAR if obstacles is None else obstacles, **ego).to_json_dict()
    d["horizon"] = {"duration": 1.5, "steps": 10}
    d["map"] = {"areas": [{"kind": "road", "polygon": [[-10.0, -half_width], [60.0, -half_width],
                                                        [60.0, half_width], [-10.0, half_width]]}]}
    d["drivable_area"] = "road"
    return parse_scenario(d)


def test_without_a_drivable_area_the_problem_is_todays() -> None:
    sc = street(CAR)
    tr = transcribe(sc, PlannerOptions())
    assert (tr.key.n_segments, tr.key.n_discs, tr.drivable) == (0, 0, None)
    nm = tr.key.n_nodes - 1
    layout = ConstraintLayout.for_key(tr.key)
    assert layout == ConstraintLayout.of(tr.key.n_nodes)
    assert layout.drivable == slice(NX * nm + nm, NX * nm + nm) and layout.j1 == NX * nm + nm
    assert tr.params.drivable.size == 0 and len(tr.ubg) == NX * nm + nm + 1


def test_segments_are_parameters_in_padded_slots() -> None:
    sc = road()
    tr = transcribe(sc, PlannerOptions())
    area = tr.drivable
    assert area is not None
    assert tr.key.n_segments == 8 > len(area.segments) and tr.key.n_discs == len(area.offsets)
    layout = ConstraintLayout.for_key(tr.key)
    nm = tr.key.n_nodes - 1
    assert layout.drivable.stop - layout.drivable.start == tr.key.n_discs * nm
    assert np.all(tr.ubg[layout.drivable] == 0.0) and np.all(tr.lbg[layout.drivable] == -np.inf)
    # the parameterised formula (CasADi parameters, padding switched off) is the numpy one
    x, y, h = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("h")
    block = ca.SX.sym("b", tr.params.drivable.size)
    f = ca.Function("g", [x, y, h, block],
                    [ca.vertcat(*g_of_parameters(x, y, h, block, tr.key.n_discs, tr.key.n_segments))])
    rng = np.random.default_rng(5)
    pts = np.column_stack([rng.uniform(-5, 50, 50), rng.uniform(-4, 4, 50), rng.uniform(-1, 1, 50)])
    num = np.array(area.g(pts[:, 0], pts[:, 1], pts[:, 2])).T
    for pt, gn in zip(pts, num, strict=True):
        assert np.asarray(f(*pt, tr.params.drivable)).ravel() == pytest.approx(gn, abs=1e-12)


def test_one_compiled_problem_serves_two_roads() -> None:
    """The road is data: a narrower road of the same structure reuses the compiled problem, and binds."""
    opts = PlannerOptions(kernel="sx")
    cache = ProblemCache()
    wide, narrow = transcribe(road(3.0), opts), transcribe(road(1.6), opts)
    assert wide.key == narrow.key
    prob = cache.get(wide.key, opts)
    assert cache.get(narrow.key, opts) is prob and len(cache) == 1
    u = np.zeros((wide.key.steps, 2))
    u[:, 1] = 0.01  # a gentle left turn: its last discs cross the narrow edge (centres stay on the road)
    for tr, steer, inside in ((wide, 0.0, True), (narrow, 1.0, False)):
        p = prob.pack(tr.params, (1.0, 1e-4, 1e-4))
        w = resimulate(prob, tr, u * steer)
        with prob.checkout(60) as solver:
            g = np.asarray(solver.get_function("nlp_g")(w, p)).ravel()
        rows = g[prob.layout.drivable]
        assert (rows.max() <= 0.0) == inside
        # IPOPT starts from the point (infeasible on the narrow road) and returns a path that keeps it
        sol = local_solve(prob, tr, p, w, tr.ubg, 120.0)
        assert sol.status in ("optimal", "acceptable"), sol.message
        assert tr.drivable is not None and tr.drivable.check(prob.split(sol.w)[0]) <= 0.01


@pytest.mark.skipif(not (shutil.which("cc") or shutil.which("gcc")), reason="no C compiler")
def test_compiled_nlp_functions_with_the_road_equal_the_sx_ones() -> None:
    sc = road()
    tr = transcribe(sc, PlannerOptions())
    compiled = CompiledProblem(tr.key, kernel="auto")
    symbolic = CompiledProblem(tr.key, kernel="sx")
    assert (compiled.kernel, symbolic.kernel) == ("c", "sx")
    p = compiled.pack(tr.params, (1.0, 0.3, 0.2), 0.7)
    rng = np.random.default_rng(4)
    u = np.zeros((tr.key.steps, 2))
    u[:, 1] = 0.25  # towards the road's edge, so the drivable rows have gradients
    w = resimulate(compiled, tr, u) + rng.normal(scale=0.05, size=compiled.n_w)
    lam_g = rng.normal(size=compiled.n_g)
    with compiled.checkout(60) as sc_c, symbolic.checkout(60) as sc_s:
        for name in ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l"):
            args: dict[str, Any] = {"x": w, "p": p}
            if name == "nlp_hess_l":
                args.update(lam_f=0.8, lam_g=lam_g)
            out_c = sc_c.get_function(name).call(args)
            out_s = sc_s.get_function(name).call(args)
            for k in out_s:
                a, b = ca.densify(out_c[k]).full(), ca.densify(out_s[k]).full()
                assert a.shape == b.shape, (name, k)
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(b).max()), err_msg=name)


def test_a_start_off_the_road_is_a_scenario_error() -> None:
    sc = road(position=[0.0, 4.0])
    assert drivable_constraints(sc) is not None
    with pytest.raises(ScenarioError, match=r"drivable_area: the ego starts off the drivable area: at \(0, 4\)"):
        planner.plan(sc, options=GENEROUS)


@pytest.mark.parametrize("half_width", [1.9, 3.0])
@pytest.mark.slow
def test_the_plan_keeps_the_road_and_says_which_solver_ran(half_width: float) -> None:
    """The stage solver plans a road-limited scene (the road binds on the 6 m road: the free plan
    swerves onto the grass) to the node-grid IPOPT's J1* (within 2 %), keeping the road."""
    sc = road(half_width, obstacles=[{"id": "car", "kind": "car", "position": [16.0, 0.0], "heading": 0.0}])
    res = planner.plan(sc, options=GENEROUS)
    assert res.status != "failed", res.message
    assert res.info["local_solver"] == "stages"
    area = drivable_constraints(sc)
    assert area is not None
    assert area.check(res.trajectory.states) <= 0.01 and area.check(res.level1.states) <= 0.01
    _, fine = fine_states(sc, res.trajectory.controls, 20)
    assert area.check(fine) <= 0.01
    node = planner.plan(sc, options=dataclasses.replace(GENEROUS, local_solver="ipopt"))
    assert node.info["local_solver"] == "ipopt" and node.status != "failed"
    assert res.J1_level1 <= 1.02 * node.J1_level1
    free = planner.plan(sc.model_copy(update={"drivable_area": "none"}), options=GENEROUS)
    assert free.info["local_solver"] == "stages"
    if half_width == 3.0:
        assert area.check(free.trajectory.states) > 1.0 and res.J1_level1 > free.J1_level1


def test_with_the_stage_solver_switched_off_for_the_road_ipopt_plans_it(monkeypatch: pytest.MonkeyPatch) -> None:
    import planner.solvers.stage_solver

    monkeypatch.setattr(planner.solvers.stage_solver, "TAKES_DRIVABLE_AREA", False)
    sc = road(1.9, obstacles=[{"id": "car", "kind": "car", "position": [16.0, 0.0], "heading": 0.0}])
    res = planner.plan(sc, options=GENEROUS)
    assert res.info["local_solver"].startswith("ipopt (the drivable area needs it")
