"""The stage SQP's road rows as compiled C (planner.solvers.stage_road_kernel) against the formula.

On a road of few segments the C is the formula of :mod:`planner.model.drivable` to rounding, values
and pose gradients; on a road of many it leaves out the segments out of reach of each disc centre,
which lowers a row by under ``smoothing * exp(-NEAR_FAR)`` where it can bind and never raises one;
a disc off the road sums every segment.  The QP's rows get the formula's Jacobians, and a solve
reaches the minimum the SX functions reach.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from planner import PlannerOptions, Scenario, load_scenario
from planner.formulation.layout import ProblemKey
from planner.formulation.stage_data import StageData
from planner.formulation.transcription import Transcription, transcribe
from planner.model.drivable import NEAR_FAR, SMOOTHING, g_of_parameters
from planner.search.global_stage import global_stage
from planner.solvers import stage_sqp
from planner.solvers.stage_eval import StageInputs
from planner.solvers.stage_kernel import ROAD_NEAR_SLOTS, road_functions
from planner.solvers.stage_road import ROAD_MARGIN, RoadCall, qp_road_selection
from planner.solvers.stage_road_kernel import RoadKernel
from planner.solvers.stage_sqp import StageProblem
from tests.planner.solvers.test_node_grid_drivable import road
from tests.planner.solvers.test_stage_road import CAR, _left, _signed

pytestmark = pytest.mark.skipif(not (shutil.which("cc") or shutil.which("gcc")), reason="no C compiler")

BEND = Path(__file__).resolve().parents[3] / "scenarios" / "stress" / "road_bend.json"
FAR_SHARE = SMOOTHING * math.exp(-NEAR_FAR)
"""What the segments out of reach add to a row near the edge, at most."""


def _straight() -> Scenario:
    return road(3.0, obstacles=CAR)


def _problem(sc: Scenario) -> tuple[Transcription, StageData, StageProblem]:
    tr = transcribe(sc, PlannerOptions())
    return tr, StageData.from_transcription(tr), StageProblem(tr.key)


def _kernel(prob: StageProblem) -> RoadKernel:
    with prob._checkout() as ws:
        road = ws.evaluator.road
    assert isinstance(road, RoadKernel), "the compiled road rows are not in use"
    return road


def _pose_gradient(key: ProblemKey) -> ca.Function:
    """The formula's rows at one pose and their gradient in (x, y, heading)."""
    pose = ca.SX.sym("pose", 3)
    block = ca.SX.sym("block", 2 + key.n_discs + 5 * key.n_segments)
    g = ca.vertcat(*g_of_parameters(pose[0], pose[1], pose[2], block, key.n_discs, key.n_segments))
    return ca.Function("g", [pose, block], [g, ca.jacobian(g, pose)])


def _formula(key: ProblemKey, data: StageData, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    f = _pose_gradient(key)
    gs, js = [], []
    for p in poses:
        g, j = f(p[:3], data.drivable)
        gs.append(np.asarray(g).ravel())
        js.append(np.asarray(j))
    return np.array(gs), np.array(js)


@pytest.mark.parametrize("steer", [0.0, 0.05, 0.12])
def test_on_a_road_of_few_segments_the_rows_and_gradients_are_the_formula(steer: float) -> None:
    tr, data, prob = _problem(_straight())
    key = tr.key
    assert 0 < key.n_segments <= ROAD_NEAR_SLOTS
    kernel = _kernel(prob)
    u = _left(key.steps, steer)
    u[:, 0] = -0.5
    pt, _ = prob.linearisation(data, u)
    inputs = StageInputs(data)
    assert inputs.road_geometry is not None
    want, jac = _formula(key, data, pt.poses)
    everywhere = np.arange(pt.poses.shape[0])
    g, dg = kernel.rows(inputs.road_geometry, pt.poses, everywhere, None, True)
    np.testing.assert_allclose(g, want, rtol=0, atol=1e-12)
    assert dg is not None
    np.testing.assert_allclose(dg, jac, rtol=1e-10, atol=1e-12)
    if steer == 0.12:
        assert (want > 0).any()  # this path leaves the road: rows of both signs were compared


@pytest.mark.parametrize("steer", [0.0, 0.05])
def test_on_a_road_of_many_segments_far_segments_are_left_out_and_discs_off_the_road_sum_all(steer: float) -> None:
    sc = load_scenario(BEND)
    tr, data, prob = _problem(sc)
    key = tr.key
    assert key.n_segments > ROAD_NEAR_SLOTS
    kernel = _kernel(prob)
    pt, _ = prob.linearisation(data, _left(key.steps, steer))
    inputs = StageInputs(data)
    assert inputs.road_geometry is not None
    want, jac = _formula(key, data, pt.poses)
    everywhere = np.arange(pt.poses.shape[0])
    g, dg = kernel.rows(inputs.road_geometry, pt.poses, everywhere, None, True)
    assert dg is not None
    assert np.all(g <= want + 1e-12)  # leaving positive terms out never raises a row
    near = want > -ROAD_MARGIN
    assert near.sum() > 10 and (~near).sum() > 10
    np.testing.assert_allclose(g[near], want[near], rtol=0, atol=FAR_SHARE)
    assert np.all(g[~near] < -ROAD_MARGIN + FAR_SHARE)
    rows = np.broadcast_to(near[:, :, None], dg.shape)
    np.testing.assert_allclose(dg[rows], jac[rows], rtol=0, atol=1e-3)
    # with every segment (a sample with a disc off the road) the rows and their gradients are the
    # formula's: on the bend's oblique segments every part of the gradient counts
    whole = np.ones(pt.poses.shape[0], dtype=bool)
    g_all, dg_all = kernel.rows(inputs.road_geometry, pt.poses, everywhere, whole, True)
    np.testing.assert_allclose(g_all, want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dg_all, jac, rtol=1e-10, atol=1e-12)
    assert np.abs(jac[..., 0]).max() > 0.1 and np.abs(jac[..., 1]).max() > 0.1
    assert np.abs(g_all - g).max() > 0  # the pruning left something out


@pytest.mark.parametrize("case", ["straight", "bend"])
def test_the_qp_rows_get_the_formulas_jacobians_and_the_others_none(case: str) -> None:
    sc = _straight() if case == "straight" else load_scenario(BEND)
    tr, data, prob = _problem(sc)
    key = tr.key
    n, m, k = key.steps, key.substeps, key.n_discs
    _kernel(prob)
    u = _left(n, 0.1 if case == "straight" else 0.03)
    pt, lin = prob.linearisation(data, u)
    assert pt.road is not None and lin.JR is not None and lin.JRN is not None
    _, deriv = road_functions(key)
    _, jac, jn = (np.asarray(a) for a in deriv(pt.X.T, u.T, data.glob, data.drivable))
    g_formula = np.asarray(road_functions(key)[0](pt.poses.T, data.drivable)).T
    _, scale, _ = _signed(tr.drivable, pt.poses, g_formula)
    full = jac.reshape(k * m, n, 7).transpose(1, 0, 2) * scale[:-1].reshape(n, m * k)[:, :, None]
    sel = qp_road_selection(pt.road, n, m, k)
    assert sel.size > 3
    inner = sel[sel < n * m * k - k] + k  # stage rows, sample 0 included
    stage, row = np.divmod(inner, m * k)
    tol = 1e-10 if case == "straight" else 1e-3
    np.testing.assert_allclose(lin.JR[stage, row], full[stage, row], rtol=0, atol=tol)
    taken = np.zeros((n, m * k), dtype=bool)
    taken[stage, row] = True
    assert not lin.JR[~taken].any()  # rows the QP does not take are not evaluated
    last = sel[sel >= n * m * k - k] - (n * m * k - k)
    np.testing.assert_allclose(lin.JRN[last, :3], (jn * scale[-1][:, None])[last, :3], rtol=0, atol=tol)


@pytest.mark.parametrize("case", ["straight", "bend"])
def test_a_solve_with_the_compiled_rows_reaches_the_minimum_of_the_sx_functions(case: str) -> None:
    sc = _straight() if case == "straight" else load_scenario(BEND)
    tr, data, prob = _problem(sc)
    _kernel(prob)
    reference = StageProblem(tr.key, kernel="sx")
    # starts on the road: the global stage's best profiles (the raw seeds leave the bend)
    starts = [p.controls for p in global_stage(sc).best[:3]]
    solved = 0
    for start in starts:
        got = prob.level1(data, start, max_iter=100, deadline=None)
        want = reference.level1(data, start, max_iter=100, deadline=None)
        assert got.status == want.status
        if want.status != "optimal":
            continue
        solved += 1
        assert got.J1 == pytest.approx(want.J1, rel=1e-6, abs=1e-6)
        np.testing.assert_allclose(got.controls, want.controls, atol=1e-3)
        assert got.evaluation.road_excess <= 1e-6  # the path keeps the road
    assert solved >= 1


def test_no_samples_no_segments_and_poses_that_are_not_finite() -> None:
    tr, data, prob = _problem(load_scenario(BEND))
    kernel = _kernel(prob)
    inputs = StageInputs(data)
    assert inputs.road_geometry is not None
    pt, _ = prob.linearisation(data, _left(tr.key.steps, 0.0))
    g, dg = kernel.rows(inputs.road_geometry, pt.poses, np.zeros(0, dtype=np.int64), None, True)
    assert g.shape == (0, tr.key.n_discs) and dg is not None and dg.shape == (0, tr.key.n_discs, 3)
    radius, smoothing, offsets, _ = inputs.road_geometry
    g, dg = kernel.rows((radius, smoothing, offsets, np.zeros((0, 4))), pt.poses, np.arange(5), None, True)
    assert np.all(g == g[0, 0]) and g[0, 0] < -ROAD_MARGIN and dg is not None and not dg.any()
    bad = pt.poses.copy()
    bad[3, 0] = np.nan
    g, _ = kernel.rows(inputs.road_geometry, bad, np.arange(5), None, False)
    assert np.isnan(g[3]).all() and np.isfinite(np.delete(g, 3, axis=0)).all()
    with pytest.raises(ValueError, match="samples in 0..S-1"):
        kernel.rows(inputs.road_geometry, pt.poses, np.array([pt.poses.shape[0]]), None, False)


def test_without_the_compiled_rows_the_stage_functions_rows_serve(monkeypatch: pytest.MonkeyPatch) -> None:
    tr = transcribe(_straight(), PlannerOptions())
    with StageProblem(tr.key, kernel="sx")._checkout() as ws:
        assert isinstance(ws.evaluator.road, RoadCall)
    monkeypatch.setattr(stage_sqp, "road_rows_kernel", lambda kernel, root: None)  # as where it does not build
    prob = StageProblem(tr.key)
    assert prob.functions.compiled
    with prob._checkout() as ws:
        assert isinstance(ws.evaluator.road, RoadCall)
