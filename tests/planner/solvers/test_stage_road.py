"""The drivable area in the stage SQP (planner.solvers.stage_kernel.road_functions, planner.solvers.stage_sqp).

The road rows are the formula of :mod:`planner.model.drivable` (one ``g <= 0`` per body disc at the
samples 1..NM), their Jacobians are the derivatives of the roll-out's rows, a solve keeps the road
where the same solve without the rows leaves it, and a step that would leave the road is not taken.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

from planner import PlannerOptions, load_scenario
from planner.formulation.evaluate import fine_states
from planner.formulation.layout import ProblemKey
from planner.formulation.stage_data import StageData
from planner.formulation.transcription import DRIVABLE_TOL, transcribe
from planner.model.drivable import NEAR_FAR, SMOOTHING
from planner.search.seeds import make_seeds
from planner.solvers.stage_kernel import ROAD_NEAR_SLOTS, road_block_functions, road_functions, stage_functions
from planner.solvers.stage_road import ROAD_FAR, ROAD_MARGIN, signed_rows
from planner.solvers.stage_sqp import StageProblem
from tests.planner.solvers.test_node_grid_drivable import road

CAR = [{"id": "car", "kind": "car", "position": [16.0, 0.0], "heading": 0.0}]


def _case(half_width: float = 3.0, drivable: str = "road") -> tuple[object, StageData, StageProblem]:
    sc = road(half_width, obstacles=CAR)
    sc = sc.model_copy(update={"drivable_area": drivable})
    tr = transcribe(sc, PlannerOptions())
    return tr, StageData.from_transcription(tr), StageProblem(tr.key, kernel="sx")


def _signed(area: Any, poses: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows the solver should have from the formula's ``g`` at ``poses`` (NM + 1, 4): signed by
    each disc's side by the exact polygons (not at the fixed start), their Jacobian factors, and
    which discs are off the road."""
    off = np.zeros_like(g, dtype=bool)
    for j, (cx, cy) in enumerate(area.disc_centres(*poses[1:, :3].T)):
        off[1:, j] = ~area.contains(cx, cy)
    want, scale = signed_rows(g, off, area.radius)
    return want, scale, off


def _left(n: int, steer: float) -> np.ndarray:
    u = np.zeros((n, 2))
    u[:, 1] = steer
    return u


def test_the_road_rows_are_the_drivable_formula_and_their_jacobians_its_derivatives() -> None:
    tr, data, prob = _case()
    key, area = tr.key, tr.drivable  # type: ignore[attr-defined]
    assert key.n_segments > 0 and area is not None
    value, deriv = road_functions(key)
    fs = stage_functions(key, "sx")
    n, m, k = key.steps, key.substeps, key.n_discs
    rng = np.random.default_rng(3)
    u = np.column_stack([rng.uniform(-1.0, 1.0, n), rng.uniform(-0.2, 0.3, n)])
    glob = data.glob

    def rows(uu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, poses, _ = fs.roll(data.x0, uu.T, glob)
        return np.asarray(x), np.asarray(value(poses, data.drivable))

    x, g = rows(u)
    _, poses, _ = fs.roll(data.x0, u.T, glob)
    p = np.asarray(poses)
    np.testing.assert_allclose(g, np.array(area.g(p[0], p[1], p[2])), atol=1e-12)
    gd, jac, jn = (np.asarray(a) for a in deriv(x, u.T, glob, data.drivable))
    np.testing.assert_allclose(gd, g, atol=1e-12)
    assert jac.shape == (k * m, 7 * n) and jn.shape == (k, 4)
    # d(rows of stage s)/d(u_s): central differences through the roll-out
    for s, c in ((1, 0), (4, 1), (n - 1, 1)):
        e = np.zeros_like(u)
        e[s, c] = 1e-6
        fd = (rows(u + e)[1] - rows(u - e)[1]) / 2e-6
        np.testing.assert_allclose(jac[:, 7 * s + 5 + c], fd[:, s * m:(s + 1) * m].T.reshape(-1), atol=1e-6)
    # the terminal rows in x_N's pose
    for c in range(3):
        dx = np.zeros(3)
        dx[c] = 1e-6
        hi = np.array(area.g(*(x[:3, n] + dx)))
        lo = np.array(area.g(*(x[:3, n] - dx)))
        np.testing.assert_allclose(jn[:, c], (hi - lo) / 2e-6, atol=1e-6)


@pytest.mark.skipif(not (shutil.which("cc") or shutil.which("gcc")), reason="no C compiler")
def test_the_compiled_road_rows_equal_the_sx_ones() -> None:
    tr, data, _ = _case()
    key = tr.key  # type: ignore[attr-defined]
    c, s = stage_functions(key, "auto"), stage_functions(key, "sx")
    assert c.compiled
    rng = np.random.default_rng(8)
    for fc, fsx, rows in ((c.road_sample, s.road_sample, 4), (c.road_stage, s.road_stage, 7),
                          (c.road_pose, s.road_pose, 4)):
        assert fc is not None and fsx is not None
        assert fc.nnz_out(0) == fc.numel_out(0)  # dense: the solver reads whole columns
        z = rng.normal(size=(rows, fc.size2_in(0))) + np.array([10.0, 1.0, 0.1, 10.0, 0.0, 0.0, 0.0])[:rows, None]
        consts = [data.drivable] if rows == 4 else [data.glob, data.drivable]
        np.testing.assert_allclose(np.asarray(fc(z, *consts)), np.asarray(fsx(z, *consts)), atol=1e-12)


@pytest.mark.parametrize("steer", [0.0, 0.03, 0.1])
def test_the_rows_near_the_edge_are_the_full_rows_and_the_others_below_the_margin(steer: float) -> None:
    """The solver evaluates the road rows only at samples near a boundary segment (the bound of
    drivable.g_upper_bound); there they and their Jacobians are the whole roll-out's rows."""
    tr, data, prob = _case()
    key = tr.key  # type: ignore[attr-defined]
    n, m, k = key.steps, key.substeps, key.n_discs
    value, deriv = road_functions(key)
    u = _left(n, steer)
    u[:, 0] = -0.5
    pt, lin = prob.linearisation(data, u)
    assert pt.road is not None and lin.JR is not None and lin.JRN is not None
    g = np.asarray(value(pt.poses.T, data.drivable)).T  # type: ignore[union-attr]
    want, scale, off = _signed(tr.drivable, pt.poses, g)  # type: ignore[attr-defined, arg-type]
    near = pt.road != ROAD_FAR
    np.testing.assert_allclose(pt.road[near], want[near], atol=1e-12)
    assert np.all(g[~near] < -ROAD_MARGIN) and not off[~near].any()
    _, jac, jn = (np.asarray(a) for a in deriv(pt.X.T, u.T, data.glob, data.drivable))
    jr = jac.reshape(k * m, n, 7).transpose(1, 0, 2) * scale[:-1].reshape(n, m * k)[:, :, None]  # (stage, row, z)
    live = (pt.road > -ROAD_MARGIN)
    live[0] = False
    stage_live = live[:-1].reshape(n, m * k).any(axis=1)
    np.testing.assert_allclose(lin.JR[stage_live], jr[stage_live], atol=1e-12)
    if live[-1].any():
        np.testing.assert_allclose(lin.JRN[:, :3], jn[:, :3] * scale[-1][:, None], atol=1e-12)
    if steer == 0.1:
        assert near.any() and (~near).any()  # both kinds of samples occur
        assert off.any()  # and this path leaves the road


def test_a_road_row_off_the_road_grows_with_the_distance_to_its_edge() -> None:
    """Signed by its side, a disc's row is r + d off the road (d its distance to the edge): it keeps
    growing where the formula alone falls again, and its slope points back onto the road."""
    r = 0.9
    d = np.array([0.0, 0.3, 0.9, 2.0])
    g = (r * r - d * d) / (2.0 * r)  # the formula's nearest-segment term
    inside, _ = signed_rows(g, np.zeros(4, dtype=bool), r)
    outside, scale = signed_rows(g, np.ones(4, dtype=bool), r)
    np.testing.assert_allclose(inside, g)  # on the road nothing changes
    np.testing.assert_allclose(outside[1:], r + d[1:])
    assert np.all(np.diff(outside) > 0.0) and np.all(np.diff(g) < 0.0)
    dg_dd = -d[1:] / r
    np.testing.assert_allclose(scale[1:] * dg_dd, 1.0)  # d(row)/d(distance) = 1 off the road


@pytest.mark.parametrize("steer", [0.1, 0.15])
def test_a_start_off_the_road_is_pulled_back_onto_it(steer: float) -> None:
    """A start that turns off the road (2.6 and 4.7 m off by its end) ends on it: the signed rows
    point back. (Unsigned, both failed at once: ``g`` falls again beyond the edge.)"""
    tr, data, prob = _case()
    area = tr.drivable  # type: ignore[attr-defined]
    start = _left(tr.key.steps, steer)  # type: ignore[attr-defined]
    assert area.check(prob.evaluate(data, start).poses) > 2.0
    sol = prob.level1(data, start)
    assert sol.status in ("optimal", "acceptable"), sol.message
    assert area.check(prob.evaluate(data, sol.controls).poses) <= DRIVABLE_TOL


def test_without_a_drivable_area_there_are_no_road_rows() -> None:
    tr, data, prob = _case(drivable="none")
    assert prob.functions.road_sample is None and data.drivable.size == 0
    key = tr.key  # type: ignore[attr-defined]
    assert prob.n_rows == key.steps * key.substeps + key.steps + key.n_slots + 1  # (the obstacles' rows: worst-off)


def test_a_solve_keeps_the_road_where_the_same_solve_without_it_leaves_it() -> None:
    """A swerve past the car: without the road the minimum ends on the grass; with it the path
    keeps the road (exact check, within 1 cm, also between the samples) and its J1 is higher."""
    tr, data, prob = _case()
    tr0, data0, prob0 = _case(drivable="none")
    area = tr.drivable  # type: ignore[attr-defined]
    key = tr.key  # type: ignore[attr-defined]
    assert prob.n_rows == key.steps * key.substeps * (1 + key.n_discs) + key.steps + key.n_slots + 1
    start = next(s.controls for s in make_seeds(road(3.0, obstacles=CAR), tr.obstacles, 12)  # type: ignore[attr-defined]
                 if s.name == "swerve_left_1.75m")
    assert area.check(prob.evaluate(data, start).poses) <= DRIVABLE_TOL  # the start keeps the road
    free = prob0.level1(data0, start)
    held = prob.level1(data, start)
    assert free.status in ("optimal", "acceptable") and held.status in ("optimal", "acceptable"), held.message
    assert area.check(prob0.evaluate(data0, free.controls).poses) > 0.1
    ev = prob.evaluate(data, held.controls, with_road=True)
    assert ev.poses is not None and area.check(ev.poses) <= DRIVABLE_TOL
    _, fine = fine_states(road(3.0, obstacles=CAR), held.controls, 4 * key.substeps)
    assert area.check(fine) <= DRIVABLE_TOL
    assert held.J1 > free.J1
    assert ev.road_excess > -0.05  # the road binds: a disc ends at its edge
    # the road rows are part of the multiplier layout, and some carry a multiplier
    nm, n = key.steps * key.substeps, key.steps
    lam_road = held.warm.lam_rows[nm + n: nm + n + key.n_discs * nm]
    assert held.warm.lam_rows.shape == (prob.n_rows,) and np.any(lam_road != 0.0)


def test_a_trial_step_that_leaves_the_road_costs_in_the_merit() -> None:
    tr, data, prob = _case()
    key = tr.key  # type: ignore[attr-defined]
    on = prob.iterate(data, _left(key.steps, 0.02))
    off = prob.iterate(data, _left(key.steps, 0.1))
    assert on.road is not None and off.road is not None
    assert on.viol == 0.0
    # off the road: the violation is the rows' excess (the lateral limit of this scene is not hit)
    assert off.viol == pytest.approx(float(np.sum(np.maximum(off.road[1:], 0.0))), rel=1e-12)
    assert off.viol > 0.1 and off.merit(1.0) > off.f


def test_the_road_code_does_not_grow_with_the_segment_slots(tmp_path: Path) -> None:
    """The segment terms are one function mapped over the slots: the C source of 256 slots is less
    than twice that of 8 (inlined, it would grow with the slots, and so would the compile time)."""
    sizes = []
    for ns in (8, 256):
        gen = ca.CodeGenerator(f"road{ns}.c", {"with_header": False})
        for f in road_block_functions(ProblemKey(10, 5, 0, 1, 3, ns, 3)):
            gen.add(f)
        gen.generate(str(tmp_path) + "/")
        sizes.append((tmp_path / f"road{ns}.c").stat().st_size)
    assert sizes[1] < 2.0 * sizes[0]


ROAD_SCENES = ["road_bend", "road_bus_stop_gap", "road_oncoming_narrow"]


@pytest.mark.parametrize("name", ROAD_SCENES)
def test_on_a_road_scene_the_plan_is_within_2_percent_of_the_dense_search(name: str) -> None:
    """J1* of the planner on the road stress scenes against the dense independent search of
    bench/global_check.py (scenarios/stress/reference.json, road-keeping profiles only): within 2 %
    (or 1e-3 of one interval of full contact with the most severe obstacle where the reference is
    about zero), and the level-1 path keeps the drivable area (a global stage that does not know the
    road loses its best classes on such scenes)."""
    import json

    from planner import load_scenario, plan
    from planner.formulation.evaluate import fine_j1, footprint_of, relevant_obstacles
    from planner.model.drivable import drivable_constraints
    from tests.conftest import ROOT

    key = f"scenarios/stress/{name}.json"
    ref = json.loads((ROOT / "scenarios" / "stress" / "reference.json").read_text(encoding="utf-8"))["scenarios"][key]
    sc = load_scenario(ROOT / key)
    assert sc.drivable_area == "road"
    res = plan(sc, options=PlannerOptions(time_budget_s=120.0))
    area = drivable_constraints(sc)
    assert area is not None
    assert area.check(fine_states(sc, res.level1.controls, 8)[1]) <= DRIVABLE_TOL
    obstacles = relevant_obstacles(sc, footprint_of(sc.ego))
    scale = max([sc.severity_value(o) for o in obstacles] + [1.0]) ** 2 * max(sc.ego.speed, 1.0) ** 2 * sc.horizon.dt
    got = fine_j1(sc, res.level1.controls)
    assert got <= ref["J1"] + max(0.02 * ref["J1"], 1e-3 * scale), (name, got, ref["J1"])


@pytest.mark.parametrize("steer", [0.0, 0.05])
def test_with_many_segments_the_rows_use_the_near_ones_and_equal_the_full_rows(steer: float) -> None:
    """A road of more segments than ROAD_NEAR_SLOTS (the bend): a few samples or stages at a time
    are evaluated with only the segments in reach; the rows and their Jacobians are the full
    formula's within smoothing * exp(-NEAR_FAR) (the far segments' share) where they are above
    -ROAD_MARGIN (the rows the QP sees), and below it elsewhere."""
    sc = load_scenario(Path(__file__).resolve().parents[3] / "scenarios" / "stress" / "road_bend.json")
    tr = transcribe(sc, PlannerOptions())
    key = tr.key
    assert key.n_segments > ROAD_NEAR_SLOTS
    data, prob = StageData.from_transcription(tr), StageProblem(key, kernel="sx")
    assert len(prob.functions.road_near) == 2
    n, m, k = key.steps, key.substeps, key.n_discs
    value, deriv = road_functions(key)
    u = _left(n, steer)
    assert prob.near_road_rows
    pt, lin = prob.linearisation(data, u)
    assert pt.road is not None and lin.JR is not None
    g = np.asarray(value(pt.poses.T, data.drivable)).T  # type: ignore[union-attr]
    want, scale, _ = _signed(tr.drivable, pt.poses, g)  # type: ignore[arg-type]
    near = pt.road != ROAD_FAR
    tol = SMOOTHING * math.exp(-NEAR_FAR)
    live = want > -ROAD_MARGIN
    assert (near & live).sum() > 10
    np.testing.assert_allclose(pt.road[near & live], want[near & live], atol=tol)
    assert np.all(pt.road[near & ~live] < -ROAD_MARGIN)
    _, jac, _ = (np.asarray(a) for a in deriv(pt.X.T, u.T, data.glob, data.drivable))
    jr = jac.reshape(k * m, n, 7).transpose(1, 0, 2) * scale[:-1].reshape(n, m * k)[:, :, None]
    rows = live.copy()
    rows[0] = False
    rows = rows[:-1].reshape(n, m * k)  # the rows above -ROAD_MARGIN (the others bind nowhere)
    assert rows.any()
    np.testing.assert_allclose(lin.JR[rows], jr[rows], atol=1e-3)
