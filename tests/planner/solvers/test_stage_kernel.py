"""The pruned stage evaluation (:mod:`planner.solvers.stage_eval`) over the kernels of
:mod:`planner.solvers.stage_kernel`.

The solver evaluates the severity of eq. (12) only on the (sample, slot) pairs whose obstacle can be
felt at that sample: every J1, gradient and Hessian it sees must equal the unpruned ones (every slot
at every sample) to rounding, on the paper and stress scenarios, at points off any optimum; the
pairs it leaves out must add nothing double precision can see; and the work must follow the
obstacles near the path, not the slots of the problem.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from planner import load_scenario
from planner.formulation.layout import ProblemKey
from planner.formulation.stage_data import StageData
from planner.formulation.transcription import transcribe
from planner.model.severity import SHAPE_ELLIPSE, SHAPE_RECTANGLE
from planner.options import PlannerOptions
from planner.search.seeds import make_seeds
from planner.solvers.stage_eval import PRUNE_REACH
from planner.solvers.stage_kernel import NPOSE, full_functions, pair_functions, psd_function, sample_function
from planner.solvers.stage_sqp import StageProblem
from tests.conftest import street


def _psd(h: np.ndarray) -> np.ndarray:
    """(n, 4, 4) symmetric blocks with their negative eigenvalues set to 0 (LAPACK, the reference)."""
    lam, vec = np.linalg.eigh(0.5 * (h + h.transpose(0, 2, 1)))
    return np.asarray(np.matmul(vec * np.maximum(lam, 0.0)[:, None, :], vec.transpose(0, 2, 1)))


SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"
CASES = ["scenario1.json", "scenario2_child.json", "stress/dense_28.json", "stress/gap_chicane.json",
         "stress/crossing_groups.json"]


def setup(name: str, hessian: str = "pose", kernel: str = "auto") -> tuple[StageProblem, StageData, list[np.ndarray]]:
    sc = load_scenario(SCENARIOS / name)
    tr = transcribe(sc, PlannerOptions())
    rng = np.random.default_rng(7)
    data = StageData.from_transcription(tr)
    starts = []
    for s in make_seeds(sc, tr.obstacles, 12)[:4]:  # and off the seeds: no point of any special structure
        u = s.controls + rng.normal(scale=[0.3, 0.03], size=s.controls.shape)
        starts.append(np.clip(u, data.u_lower, data.u_upper))
    return StageProblem(tr.key, hessian=hessian, kernel=kernel), data, starts


def unpruned(prob: StageProblem, data: StageData, u: np.ndarray, hessian: str) -> dict[str, np.ndarray]:
    """J1 per sample, A, H1, g1, HN, gN, JL from the full functions (every slot at every sample)."""
    key = prob.key
    n, m = key.steps, key.substeps
    nm1 = n * m + 1
    value, derivative = full_functions(key)
    args = [data.glob, data.offsets, data.static.reshape(-1), np.ascontiguousarray(data.dynamic).reshape(nm1, -1).T,
            data.weights()[None]]
    xs, c, lat = (np.asarray(e) for e in value(data.x0, u.T, *args))
    a_m, p_m, _, jlat, _, grad, h_gn, h_ex = (np.asarray(e) for e in derivative(xs, u.T, *args))
    hess = (h_gn if hessian == "gn" else h_ex).reshape(NPOSE, nm1, NPOSE).transpose(1, 0, 2)
    if hessian == "pose":
        hess = _psd(hess)
    P = p_m.T.reshape(n, 7, NPOSE * m).transpose(0, 2, 1).reshape(n, m, NPOSE, 7)
    hs = hess[:-1].reshape(n, m, NPOSE, NPOSE)
    return {
        "c": c.ravel(), "lat": lat.T, "X": xs.T,
        "A": a_m.T.reshape(n, 7, 5).transpose(0, 2, 1),
        "H1": np.matmul(P.transpose(0, 1, 3, 2), np.matmul(hs, P)).sum(axis=1),
        "g1": np.einsum("kmai,kma->ki", P, grad.T[:-1].reshape(n, m, NPOSE)),
        "HN": hess[-1], "gN": grad.T[-1], "JL": jlat.T.reshape(n, 7, m).transpose(0, 2, 1),
    }


def pruned(prob: StageProblem, data: StageData, u: np.ndarray) -> dict[str, np.ndarray]:
    pt, lin = prob.linearisation(data, u)
    return {"c": pt.c, "lat": pt.lat, "X": pt.X, "A": lin.A, "H1": lin.H1, "g1": lin.g1, "HN": lin.HN,
            "gN": lin.gN, "JL": lin.JL, "J1": np.array(pt.J1)}


# the terminal sample's Hessian and gradient are measured on the scale of all stages' (a sample
# where every obstacle is out of reach has values like 1e-75 in the full sum and exactly 0 pruned)
SCALE_OF = {"HN": ("H1", "HN"), "gN": ("g1", "gN"), "H1": ("H1", "HN"), "g1": ("g1", "gN")}


def assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray], rel: float = 1e-9) -> None:
    """Equal to ``rel``, besides entries below 1e-12 of their kind's largest (pruned contributions)."""
    for k in b:
        scale = max(max(float(np.max(np.abs(b[g]), initial=0.0)) for g in SCALE_OF.get(k, (k,))), 1e-300)
        np.testing.assert_allclose(a[k], b[k], rtol=rel, atol=1e-12 * scale, err_msg=k)


@pytest.mark.parametrize("name", CASES)
def test_pruned_values_and_derivatives_equal_the_unpruned_ones(name: str) -> None:
    prob, data, starts = setup(name)
    for u in starts:
        got, want = pruned(prob, data, u), unpruned(prob, data, u, "pose")
        assert float(got["J1"]) == pytest.approx(float(np.sum(want["c"])), rel=1e-12, abs=1e-300)
        assert_same(got, want)


def test_gauss_newton_hessians_equal_the_unpruned_ones() -> None:
    prob, data, starts = setup("scenario2.json", hessian="gn")
    for u in starts[:2]:
        assert_same(pruned(prob, data, u), unpruned(prob, data, u, "gn"))


def test_sx_functions_give_the_compiled_numbers() -> None:
    prob_c, data, starts = setup("scenario1.json")
    prob_s, _, _ = setup("scenario1.json", kernel="sx")
    assert prob_s.kernel == "sx"
    for u in starts[:2]:
        assert_same(pruned(prob_s, data, u), pruned(prob_c, data, u), rel=1e-12)


@pytest.mark.parametrize("shape", [SHAPE_ELLIPSE, SHAPE_RECTANGLE])
@pytest.mark.parametrize("offsets", [(0.0,), (-0.3, 1.35, 3.0)])
def test_pairs_outside_the_reach_add_nothing_double_precision_sees(shape: int, offsets: tuple[float, ...]) -> None:
    """A footprint whose centre is just outside the grown support box: cs^2 < 1e-30 C^2 V_r^2."""
    value, _, _ = pair_functions(shape, len(offsets))
    rng = np.random.default_rng(11)
    off = np.array(offsets)
    centre, spread = 0.5 * (off.min() + off.max()), 0.5 * (off.max() - off.min())
    worst = 0.0
    for _ in range(400):
        a, b = rng.uniform(0.3, 3.0, 2)
        d = rng.uniform(0.05, 1.0)
        h_o = rng.uniform(-math.pi, math.pi)
        ra, rb = a * (1 + PRUNE_REACH * d) + spread, b * (1 + PRUNE_REACH * d) + spread
        # a point on the boundary of the grown box (one coordinate at the limit, the other inside)
        side = rng.integers(2)
        lx = (ra if side == 0 else rng.uniform(-ra, ra)) * rng.choice([-1, 1]) * 1.000001
        ly = (rb if side == 1 else rng.uniform(-rb, rb)) * rng.choice([-1, 1]) * 1.000001
        cx, cy = 5.0 + lx * math.cos(h_o) - ly * math.sin(h_o), 2.0 + lx * math.sin(h_o) + ly * math.cos(h_o)
        phi = rng.uniform(-math.pi, math.pi)
        pose = [cx - centre * math.cos(phi), cy - centre * math.sin(phi), phi, 10.0]
        v_o = rng.normal(size=2)
        pair = [*pose, a, b, d, 1.0, 5.0, 2.0, math.cos(h_o), math.sin(h_o), *v_o, 1.0]
        vr2 = (10 * math.cos(phi) - v_o[0]) ** 2 + (10 * math.sin(phi) - v_o[1]) ** 2
        worst = max(worst, float(value(pair, off)) / vr2)
    assert worst < 1e-30


def test_pair_kernels_sum_to_the_sample_kernel_of_all_slots() -> None:
    """The building block: per-slot cost, gradient and both Hessians add up to the all-slot sample's."""
    prob, data, _ = setup("scenario1.json")
    key = prob.key
    _, s1 = sample_function(key)
    fns = [pair_functions(sh, key.n_points) for sh in (SHAPE_ELLIPSE, SHAPE_RECTANGLE)]
    rng = np.random.default_rng(5)
    st = data.static.reshape(key.n_slots, 4)
    for j in rng.choice(data.dynamic.shape[0], 6, replace=False):
        dyn = data.dynamic[j]
        pose = np.array([*dyn[rng.integers(key.n_slots), :2] + rng.normal(scale=1.5, size=2),
                         rng.normal(scale=0.3), 9.0])
        c, grad, gn, ex = (np.asarray(e) for e in s1(pose, data.offsets, st.reshape(-1), dyn.reshape(-1), 0.1))
        tot_x, tot_g = np.zeros(21), np.zeros(21)
        for i in range(key.n_slots):
            fs = fns[0 if i < key.n_ellipse else 1]
            z = np.concatenate([pose, st[i], dyn[i], [0.1]])
            tot_x += np.asarray(fs[1](z, data.offsets)).ravel()
            tot_g += np.asarray(fs[2](z, data.offsets)).ravel()
        scale = max(float(np.abs(ex).max()), float(np.abs(gn).max()), 1e-300)
        np.testing.assert_allclose(tot_g[0], c.item(), rtol=1e-12)
        np.testing.assert_allclose(tot_g[1:5], grad.ravel(), rtol=1e-10, atol=1e-12 * scale)
        np.testing.assert_allclose(tot_x[1:5], grad.ravel(), rtol=1e-10, atol=1e-12 * scale)
        np.testing.assert_allclose(tot_g[5:], gn.reshape(-1, order="F"), rtol=1e-10, atol=1e-12 * scale)
        np.testing.assert_allclose(tot_x[5:], ex.reshape(-1, order="F"), rtol=1e-10, atol=1e-12 * scale)


def evaluated(prob: StageProblem, data: StageData, u: np.ndarray) -> tuple[int, float]:
    pt = prob.iterate(data, u)
    return sum(ps.size for ps in pt.pairs), pt.J1


def test_the_work_follows_the_obstacles_near_the_path_not_the_slots() -> None:
    """Far-away obstacles in extra slots add no work and no J1; on the dense scenarios only a small
    part of all (sample, slot) pairs is evaluated."""
    prob, data, starts = setup("scenario1.json")
    key = prob.key
    extra = 12
    big = ProblemKey(key.steps, key.substeps, key.n_ellipse + extra, key.n_rect, key.n_points)
    far = data.dynamic[:, :1].repeat(extra, axis=1).copy()
    far[:, :, 0] += 1000.0 + 10.0 * np.arange(extra)  # 1 km down the road, every one with C > 0
    st = data.static.reshape(key.n_slots, 4)
    static = np.concatenate([st[: key.n_ellipse], np.tile(st[:1], (extra, 1)), st[key.n_ellipse:]])
    dynamic = np.concatenate([data.dynamic[:, : key.n_ellipse], far, data.dynamic[:, key.n_ellipse:]], axis=1)
    # (no slot -> obstacle map: slot i is obstacle i of the bigger layout)
    bigger = StageData(**{**data.__dict__, "key": big, "static": static, "dynamic": dynamic,
                          "groups": np.zeros(0, dtype=np.int64)})
    prob_big = StageProblem(big)
    for u in starts[:2]:
        n_small, j_small = evaluated(prob, data, u)
        n_big, j_big = evaluated(prob_big, bigger, u)
        assert n_big == n_small
        assert j_big == pytest.approx(j_small, rel=1e-14)
    for name, share in (("stress/dense_28.json", 0.2), ("stress/dense_60.json", 0.15)):
        p, d, us = setup(name)
        n_pairs, _ = evaluated(p, d, us[0])
        assert 0 < n_pairs < share * d.dynamic.shape[0] * p.key.n_slots


def test_zero_severity_slots_are_never_evaluated() -> None:
    prob, data, starts = setup("scenario1.json")
    static = data.static.copy()
    static[:, 3] = 0.0
    zero = StageData(**{**data.__dict__, "static": static})
    assert evaluated(prob, data, starts[0])[0] > 0  # the same problem on other data first: no stale pairs
    pt, lin = prob.linearisation(zero, starts[0])
    assert sum(ps.size for ps in pt.pairs) == 0
    assert pt.J1 == 0.0 and not np.any(lin.H1) and not np.any(lin.g1)
    assert np.all(np.isfinite(lin.A)) and np.all(np.isfinite(lin.JL))


def test_jacobi_clipping_equals_lapack_eigen_clipping() -> None:
    """Random symmetric matrices over twelve orders of magnitude of scaling, definite, semi-definite
    (rank 1, 2) and indefinite, and the zero matrix."""
    rng = np.random.default_rng(2)
    mats = []
    for _ in range(300):
        b = rng.normal(size=(4, 4)) * np.exp(rng.normal(size=(1, 4)) * 3.0)
        mats += [b + b.T, b @ b.T, np.outer(b[0], b[0]), np.outer(b[0], b[0]) + np.outer(b[1], b[1])]
    mats.append(np.zeros((4, 4)))
    h = np.array(mats)
    clip = psd_function().map(len(mats))
    got = np.asarray(clip(h.reshape(-1, 16).T)).T.reshape(-1, 4, 4)
    want = _psd(h)
    scale = np.maximum(np.abs(h).max(axis=(1, 2)), 1e-300)
    assert float(np.max(np.abs(got - want).max(axis=(1, 2)) / scale)) < 1e-12
    assert not np.any(got[-1])


def test_a_problem_without_obstacle_slots_solves() -> None:
    """No slots at all (an empty road): J1 = 0 everywhere, the solve still runs."""
    sc = street([])
    tr = transcribe(sc, PlannerOptions())
    assert tr.key.n_slots == 0
    data = StageData.from_transcription(tr)
    prob = StageProblem(tr.key)
    u = np.zeros((tr.key.steps, 2))
    assert prob.evaluate(data, u).J1 == 0.0
    sol = prob.level1(data, u, max_iter=20, deadline=None)
    assert sol.J1 == 0.0 and sol.status in ("optimal", "acceptable")
