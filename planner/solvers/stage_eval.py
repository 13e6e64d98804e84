"""The stage problem at one iterate: the roll-out of its controls, the severity of eq. (12) on the
(sample, obstacle) pairs within reach, the objective and the path rows' violation; and the stage
derivatives one SQP iteration condenses (:mod:`planner.solvers.stage_qp`).

The integrand is a sum over obstacles, and an obstacle is felt only within a short reach of its
body (``exp(-(e/d)^4)``), so the pair kernels of :mod:`planner.solvers.stage_kernel` run only on
the pairs whose footprint centre lies within :data:`PRUNE_REACH` of a slot's support box: the work
grows with the obstacles near the path, not with the slots of the problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from planner.formulation.layout import ProblemKey
from planner.formulation.stage_data import StageData, j1_row, stage_objective
from planner.model.drivable import block_geometry
from planner.model.vehicle import NX
from planner.solvers._buffers import BlockCall, FunctionCall
from planner.solvers.stage_kernel import NPOSE, NZ, PAIR_IN, StageFunctions
from planner.solvers.stage_road import RoadCall, RoadGeometry, RoadRows, signed_rows
from planner.solvers.stage_road_kernel import RoadKernel

PRUNE_REACH = 36.0 ** 0.25
"""exp(-(e/d)^4) < 2.4e-16 once e > d * 36^(1/4): beyond that reach a slot adds cs^2 < 6e-32 C^2 V_r^2
to a sample (K footprint points: less than K^2 times that), far below the rounding of any sum J1 sees."""


@dataclass(frozen=True)
class PairSet:
    """The pairs of one shape at one point: sample index (sorted) and row of :attr:`StageInputs.slots`."""

    sample: np.ndarray
    row: np.ndarray

    @property
    def size(self) -> int:
        return int(self.sample.size)


@dataclass
class Iterate:
    """An iterate with its roll-out: ``U`` (N, 2), ``X`` (N + 1, 5), sample costs ``c`` (NM + 1,),
    lateral accelerations ``lat`` (N, M), J1 of eq. (12), the objective ``f`` of its level and the
    path rows' violation ``viol`` (l1; at level 2 with the J1 row of eq. (16)); ``poses`` (NM + 1, 4)
    the poses of the samples and ``pairs`` the (sample, slot) pairs of each shape that can contribute
    there (:meth:`StageInputs.pairs`); ``road`` (NM + 1, K) the road rows at the samples, signed by
    the discs' sides (``None`` without a drivable area; sample 0 is the fixed start); ``terms`` J1 per obstacle.  At
    level 2 under the worst-off principle the violation has each obstacle's row ``log(J1_i / bound_worst)``."""

    U: np.ndarray
    X: np.ndarray
    c: np.ndarray
    lat: np.ndarray
    J1: float
    f: float
    viol: float
    poses: np.ndarray | None = None
    pairs: tuple[PairSet, ...] = ()
    road: np.ndarray | None = None
    terms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(G,) each obstacle's term J1_i of eq. (12) (they sum to J1)."""
    road_scale: np.ndarray | None = None
    """(NM + 1, K) the factors from the Jacobians of the road formula to those of the signed rows
    ``road`` (:func:`planner.solvers.stage_road.signed_rows`)."""

    def merit(self, nu: float) -> float:
        """The l1 merit ``f + nu * viol``."""
        return self.f + nu * self.viol


@dataclass
class Linearisation:
    """Per-stage derivative data at an iterate (shapes for N stages, M sub-steps, 7 = nx + nu):
    ``A`` (N, 5, 7), ``H1`` (N, 7, 7) and ``g1`` (N, 7) the Hessian model and gradient of J1 per
    stage, ``HN`` (4, 4) and ``gN`` (4,) of the terminal sample, ``JL`` (N, M, 7) the lateral rows;
    ``JR`` (N, M K, 7) the road rows at the sub-step starts (sample-major, disc inner) and ``JRN``
    (K, 4) those at ``x_N`` in its pose (``None`` without a drivable area).  With weights
    (:meth:`Evaluator.linearise`), ``H1``/``HN`` are the weighted sum of the obstacles' Hessians, and
    ``gT`` (R, N, 7), ``gTN`` (R, 4) the gradients of the terms J1_i of the obstacles ``row_groups``."""

    A: np.ndarray
    H1: np.ndarray
    g1: np.ndarray
    HN: np.ndarray
    gN: np.ndarray
    JL: np.ndarray
    JR: np.ndarray | None = None
    JRN: np.ndarray | None = None
    row_groups: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    gT: np.ndarray | None = None
    gTN: np.ndarray | None = None
    weighted: bool = False


@dataclass(frozen=True)
class StageEvaluation:
    """:meth:`planner.solvers.stage_sqp.StageProblem.evaluate`: states (N + 1, 5), J1 [C^2 m^2/s^2 s],
    lateral excess [m/s^2]; ``poses`` (NM + 1, 4) the sample poses, ``road_excess`` the largest
    smooth road row ``g`` (:mod:`planner.model.drivable`, > 0 where a body disc leaves the road;
    -inf without a road or where the evaluation left the rows out; where every row is below
    ``-ROAD_MARGIN`` some value below it, :data:`planner.solvers.stage_road.ROAD_FAR` with the SX rows);
    ``terms`` each obstacle's J1_i."""

    states: np.ndarray
    J1: float
    lateral_excess: float
    poses: np.ndarray | None = None
    road_excess: float = -math.inf
    terms: np.ndarray = field(default_factory=lambda: np.zeros(0))


def evaluation_of(pt: Iterate, data: StageData) -> StageEvaluation:
    """The :class:`StageEvaluation` of an iterate (its roll-out, J1 and path rows do not depend on the
    level or the J1 bound it was evaluated for)."""
    excess = float(np.max(np.abs(pt.lat) - data.lateral_limit, initial=0.0))
    road = -math.inf if pt.road is None else float(np.max(pt.road[1:], initial=-math.inf))
    return StageEvaluation(pt.X, pt.J1, max(excess, 0.0), pt.poses, road, pt.terms)


class StageInputs:
    """The numbers of one :class:`planner.formulation.stage_data.StageData` in the form the evaluation
    needs (built once a solve).

    Only slots with C != 0 take part (the others add exactly 0).  ``slots`` (NM + 1, S', 11): per
    sample and used slot the pair columns after the pose (a, b, d, C, xc, yc, cos, sin, vx, vy, w),
    flattened to rows ``j S' + s``; ``ne`` the used ellipse slots (they come first).  The pruning
    test (:meth:`pairs`) is the support box of each slot in its own frame, grown by the reach
    :data:`PRUNE_REACH` of the fuzzy band and by the spread of the footprint points about their
    centre, against that centre: outside it, every footprint point has ``e > PRUNE_REACH d``.
    """

    def __init__(self, data: StageData) -> None:
        key = data.key
        st = np.asarray(data.static, dtype=float).reshape(key.n_slots, 4)
        dyn = np.asarray(data.dynamic, dtype=float).reshape(key.steps * key.substeps + 1, key.n_slots, 6)
        used = np.flatnonzero(st[:, 3] != 0.0)
        self.key = key
        self.glob = np.asarray(data.glob, dtype=float)
        self.drivable = np.asarray(data.drivable, dtype=float)
        self.area = data.area
        self.road_geometry: RoadGeometry | None = None
        if key.n_segments > 0:
            self.road_geometry = block_geometry(self.drivable, key.n_discs, key.n_segments)
        self.offsets = np.asarray(data.offsets, dtype=float)
        self.nm1 = dyn.shape[0]
        self.ne = int(np.searchsorted(used, key.n_ellipse))
        self.n_used = int(used.size)
        self.n_groups = data.n_groups
        self.used_group = np.asarray(data.slot_groups[used], dtype=np.int64)  # the obstacle of each used slot
        w = data.weights()
        su, du = st[used], dyn[:, used]
        slots = np.empty((self.nm1, used.size, PAIR_IN - NPOSE))
        slots[:, :, :4] = su[None]
        slots[:, :, 4:10] = du
        slots[:, :, 10] = w[:, None]
        self.slots = slots.reshape(-1, PAIR_IN - NPOSE)
        off = self.offsets
        self.centre = 0.5 * float(off.min() + off.max())
        spread = 0.5 * float(off.max() - off.min())
        grow = 1.0 + PRUNE_REACH * su[:, 2]
        self.reach_a = su[:, 0] * grow + spread
        self.reach_b = su[:, 1] * grow + spread
        self.ox, self.oy = np.ascontiguousarray(du[:, :, 0]), np.ascontiguousarray(du[:, :, 1])
        self.oc, self.os = np.ascontiguousarray(du[:, :, 2]), np.ascontiguousarray(du[:, :, 3])

    def pair_groups(self, pairs: PairSet) -> np.ndarray:
        """The obstacle of each pair of ``pairs``."""
        return np.asarray(self.used_group[pairs.row % max(self.n_used, 1)])

    def outside(self, poses: np.ndarray) -> np.ndarray:
        """(NM + 1, K) which body discs at the sample ``poses`` lie off the road (the exact polygons;
        none without them, and none at the fixed start)."""
        out = np.zeros((poses.shape[0], self.key.n_discs), dtype=bool)
        if self.area is None:
            return out
        centres = self.area.disc_centres(poses[1:, 0], poses[1:, 1], poses[1:, 2])
        inside = self.area.contains(np.stack([c[0] for c in centres]), np.stack([c[1] for c in centres]))
        out[1:] = ~inside.T
        return out

    def pairs(self, poses: np.ndarray) -> tuple[PairSet, PairSet]:
        """The (sample, slot) pairs of each shape (ellipses, rectangles) that can contribute at the
        samples ``poses`` (NM + 1, 4): every other pair adds less than 1e-30 C^2 V_r^2 w."""
        px = poses[:, 0] + self.centre * np.cos(poses[:, 2])
        py = poses[:, 1] + self.centre * np.sin(poses[:, 2])
        dx = px[:, None] - self.ox
        dy = py[:, None] - self.oy
        along = np.abs(dx * self.oc + dy * self.os) <= self.reach_a
        across = np.abs(dy * self.oc - dx * self.os) <= self.reach_b
        j, s = np.nonzero(along & across)  # sorted by sample
        rows = j * self.n_used + s
        ell = s < self.ne
        rect = ~ell
        return PairSet(j[ell], rows[ell]), PairSet(j[rect], rows[rect])


class PairCall(BlockCall):
    """The pair functions of one shape (value, exact, Gauss–Newton) on the pairs of a point."""

    def __init__(self, fs: tuple[ca.Function, ca.Function, ca.Function], n_points: int, capacity: int) -> None:
        super().__init__(fs, capacity, (np.zeros(n_points),))
        self.stage[:, NPOSE: NPOSE + 3] = 1.0  # padding columns stay finite: a = b = d = 1, C = 0, w = 0

    def __call__(self, which: int, inputs: StageInputs, poses: np.ndarray, pairs: PairSet) -> np.ndarray:
        """Outputs (P, width) of function ``which`` (0 value, 1 exact, 2 Gauss–Newton) at ``pairs``."""
        n = pairs.size
        if n == 0:
            return self.out[which][:0]
        self.consts[0][:] = inputs.offsets
        self.stage[:n, :NPOSE] = poses[pairs.sample]
        self.stage[:n, NPOSE:] = inputs.slots[pairs.row]
        return self.run(which, n)


def per_sample(nm1: int, parts: list[tuple[PairSet, np.ndarray]], width: int) -> np.ndarray:
    """Sums per sample (NM + 1, width) of per-pair rows (one bincount over the flattened entries)."""
    parts = [(ps, rows) for ps, rows in parts if ps.size]
    if not parts:
        return np.zeros((nm1, width))
    j = np.concatenate([ps.sample for ps, _ in parts])
    rows = np.concatenate([r.reshape(-1, width) for _, r in parts])
    flat = (j[:, None] * width + np.arange(width)).reshape(-1)
    return np.bincount(flat, weights=rows.reshape(-1), minlength=nm1 * width).reshape(nm1, width)


class Evaluator:
    """One thread's buffers of the compiled stage functions, and the evaluations of an iterate.

    ``hessian``: "pose" takes the exact 4 x 4 pose Hessian of each sample's cost with its negative
    eigenvalues clipped, "gn" the Gauss–Newton ``2 w R^T R`` (see :mod:`planner.solvers.stage_sqp`).
    ``road_kernel``: the compiled road rows (:func:`planner.solvers.stage_road_kernel.road_rows_kernel`);
    without it, or with the SX stage functions, the road rows are the stage functions'
    (:class:`planner.solvers.stage_road.RoadCall`).
    """

    def __init__(self, functions: StageFunctions, key: ProblemKey, hessian: str, road_kernel: Any = None) -> None:
        fs = functions
        self.key = key
        self.hessian = hessian
        self.roll = FunctionCall(fs.roll)
        self.stage_linearise = FunctionCall(fs.linearise)
        nm1 = key.steps * key.substeps + 1
        self.pairs = tuple(
            PairCall((fs.pair_value[i], fs.pair_exact[i], fs.pair_gn[i]), key.n_points, nm1 * count)
            for i, count in enumerate((key.n_ellipse, key.n_rect))
        )
        self.psd = BlockCall((fs.psd,), nm1)
        self.road: RoadRows | None = None
        if road_kernel is not None and fs.compiled and fs.road_sensitivity is not None:
            self.road = RoadKernel(road_kernel, fs.road_sensitivity, key)
        elif fs.road_sample is not None and fs.road_stage is not None and fs.road_pose is not None:
            self.road = RoadCall(fs.road_sample, fs.road_stage, fs.road_pose, key, fs.road_near)

    def clip(self, h: np.ndarray) -> np.ndarray:
        """(n, 16) symmetric 4 x 4 blocks with their negative eigenvalues set to 0 (compiled Jacobi)."""
        self.psd.stage[: h.shape[0]] = h
        return self.psd.run(0, h.shape[0])

    def point(self, data: StageData, inputs: StageInputs, U: np.ndarray, level: int, bound: float,
              bound_worst: float = math.inf, with_road: bool = True) -> Iterate:
        """The roll-out of ``U`` with the sample costs of the pairs that can contribute there, and each
        obstacle's term of J1 (``bound_worst``: level 2's bound on every term, the worst-off principle);
        ``with_road=False`` leaves the road rows out (an evaluation checks the road exactly instead)."""
        n, m = self.key.steps, self.key.substeps
        xs, poses, lat = self.roll(data.x0, U, inputs.glob)
        X = xs.reshape(n + 1, NX).copy()
        P = poses.reshape(-1, NPOSE).copy()
        latm = lat.reshape(n, m).copy()
        pairs = inputs.pairs(P)
        c = np.zeros(inputs.nm1)
        terms = np.zeros(inputs.n_groups)
        for call, ps in zip(self.pairs, pairs, strict=True):
            if ps.size:
                cost = call(0, inputs, P, ps)[:, 0]
                c += np.bincount(ps.sample, weights=cost, minlength=inputs.nm1)
                terms += np.bincount(inputs.pair_groups(ps), weights=cost, minlength=inputs.n_groups)
        j1 = float(np.sum(c))
        f = stage_objective(data, level, j1, U, terms)
        viol = float(np.sum(np.maximum(np.abs(latm) - data.lateral_limit, 0.0)))
        viol += float(np.sum(np.maximum(-X[1:, 3], 0.0)))
        road = scale = None
        if self.road is not None and with_road:
            # the road rows (where every row of a sample is below -ROAD_MARGIN it binds nowhere, and
            # its value may be any below it); a sample with a disc off the road sums every segment;
            # sample 0 is the fixed start
            off = inputs.outside(P)
            whole = np.asarray(off.any(axis=1))
            assert inputs.road_geometry is not None
            g = self.road.values(inputs.drivable, inputs.road_geometry, P, whole)
            road, scale = signed_rows(g, off, float(inputs.drivable[0]))
            viol += float(np.sum(np.maximum(road[1:], 0.0)))
        if level == 2:
            viol += max(j1_row(j1, bound, data)[0], 0.0)
            if math.isfinite(bound_worst):
                viol += sum(max(j1_row(float(t), bound_worst, data)[0], 0.0) for t in terms if t > bound_worst)
        return Iterate(U.copy(), X, c, latm, j1, f, viol, P, pairs, road, terms, scale)

    def linearise(self, inputs: StageInputs, pt: Iterate, weights: np.ndarray | None = None,
                  row_groups: np.ndarray | None = None) -> Linearisation:
        """The compiled stage Jacobians and the pair derivatives at ``pt``'s pairs, per stage.

        ``weights`` (G,): the Hessian model is ``sum_i weights_i H_i`` over the obstacles' Hessians of
        J1_i instead of J1's (a Lagrangian's, under the worst-off principle); ``row_groups``: the
        obstacles whose gradients of J1_i are wanted apart (their rows)."""
        n = self.key.steps
        nm1 = n * self.key.substeps + 1
        assert pt.poses is not None
        which = 2 if self.hessian == "gn" else 1
        width = 1 + NPOSE + NPOSE * NPOSE
        parts = [(ps, call(which, inputs, pt.poses, ps)) for call, ps in zip(self.pairs, pt.pairs, strict=True)]
        total = per_sample(nm1, parts, width)
        if weights is not None:
            scaled = [(ps, rows * weights[inputs.pair_groups(ps)][:, None]) for ps, rows in parts]
            total[:, 1 + NPOSE:] = per_sample(nm1, scaled, width)[:, 1 + NPOSE:]
        if which == 1:
            live = np.flatnonzero(np.bincount(np.concatenate([ps.sample for ps in pt.pairs]), minlength=nm1))
            total[live, 1 + NPOSE:] = self.clip(total[live, 1 + NPOSE:])
        a_m, h_m, q_m, jlat = self.stage_linearise(pt.X, pt.U, inputs.glob, total[:-1, 1: 1 + NPOSE],
                                                   total[:-1, 1 + NPOSE:])
        A = a_m.reshape(n, NZ, NX).transpose(0, 2, 1).copy()
        H1 = h_m.reshape(n, NZ, NZ).transpose(0, 2, 1).copy()
        g1 = q_m.reshape(n, NZ).copy()
        JL = jlat.reshape(n, NZ, self.key.substeps).transpose(0, 2, 1).copy()
        JR = JRN = None
        if self.road is not None and pt.road is not None:
            whole = None if pt.road_scale is None else np.asarray((pt.road_scale != 1.0).any(axis=1))
            assert inputs.road_geometry is not None
            JR, JRN = self.road.jacobians(inputs.drivable, inputs.road_geometry, inputs.glob, pt.X, pt.U,
                                          pt.poses, pt.road, whole)
            if pt.road_scale is not None:  # the signed rows' Jacobians (a row off the road pulls back)
                JR *= pt.road_scale[:-1].reshape(n, -1)[:, :, None]
                JRN *= pt.road_scale[-1][:, None]
        lin = Linearisation(A, H1, g1, total[-1, 1 + NPOSE:].reshape(NPOSE, NPOSE).copy(),
                            total[-1, 1: 1 + NPOSE].copy(), JL, JR, JRN, weighted=weights is not None)
        if row_groups is not None and row_groups.size:
            self._term_gradients(inputs, pt, parts, row_groups, lin)
        return lin

    def _term_gradients(self, inputs: StageInputs, pt: Iterate, parts: list[tuple[PairSet, np.ndarray]],
                        row_groups: np.ndarray, lin: Linearisation) -> None:
        """The stage gradients of each obstacle's J1_i of ``row_groups`` into ``lin`` (the stage map
        is linear in the samples' pose gradients: one compiled call per obstacle)."""
        n = self.key.steps
        nm1 = n * self.key.substeps + 1
        zeros = np.zeros((nm1 - 1, NPOSE * NPOSE))
        gT = np.zeros((row_groups.size, n, NZ))
        gTN = np.zeros((row_groups.size, NPOSE))
        for r, g in enumerate(row_groups):
            mine = []
            for ps, rows in parts:
                keep = inputs.pair_groups(ps) == g
                if keep.any():
                    mine.append((PairSet(ps.sample[keep], ps.row[keep]), rows[keep, : 1 + NPOSE]))
            grad = per_sample(nm1, mine, 1 + NPOSE)[:, 1:]
            _, _, q_m, _ = self.stage_linearise(pt.X, pt.U, inputs.glob, grad[:-1], zeros)
            gT[r] = q_m.reshape(n, NZ)
            gTN[r] = grad[-1]
        lin.row_groups, lin.gT, lin.gTN = np.asarray(row_groups, dtype=np.int64), gT, gTN
