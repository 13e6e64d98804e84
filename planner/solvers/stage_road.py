"""The road rows of the stage problem: every body disc keeps ``g <= 0`` (:mod:`planner.model.drivable`)
at the samples 1..NM, and their condensed rows in the QP.

The rows are compiled with the stage functions (:func:`planner.solvers.stage_kernel.road_block_functions`,
evaluated by :class:`RoadCall`) or, where a C compiler works, by the C loop of
:mod:`planner.solvers.stage_road_kernel`, and signed by each disc's side (:func:`signed_rows`).
They count in the merit's violation (a trial step that leaves the road is backtracked) and, where
a step can make them bind (above ``-ROAD_MARGIN``), in the QP (:mod:`planner.solvers.stage_qp`):
per stage and disc the sample with the largest row (:func:`qp_road_selection`, :func:`road_rows`).
"""

from __future__ import annotations

from typing import Protocol

import casadi as ca
import numpy as np

from planner.formulation.layout import ProblemKey
from planner.model.drivable import SEGMENT_FIELDS, g_upper_bound, grown_boxes, segment_reach
from planner.model.vehicle import NX
from planner.solvers._buffers import BlockCall
from planner.solvers.stage_kernel import NGLOB, NPOSE, NZ

ROAD_MARGIN = 1.5
"""A road row whose g (about the disc's clearance to the road's edge, negated [m]) is above this can
bind after one step and is passed to the QP; one that a step moves further makes the trial point's
violation grow, so the line search backtracks and the next QP has the row."""
ROAD_ACTIVE = 0.1
"""A road row above ``-ROAD_ACTIVE`` [m] goes to the QP whether or not it is its stage's largest: where
the path runs along the edge, several samples of a stage bind at once."""
ROAD_FAR = -1e3
"""The value a road row is given where it is certainly below ``-ROAD_MARGIN`` (not evaluated)."""

OUTSIDE_FLOOR = 1e-3
"""The least distance [m] a row outside the road is taken to be from the edge (its slope's scale)."""


def signed_rows(g: np.ndarray, outside: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The road rows signed by their disc's side, and the factors that turn the Jacobians of ``g``
    into theirs: inside the road a row is ``g`` (factor 1); outside it is ``r + d``, ``d`` the
    distance to the edge recovered from ``g = (r^2 - d^2) / (2 r)`` (the formula's nearest-segment
    term), with the factor ``dd/dg = -r / d``.

    ``g`` alone peaks at the edge and falls beyond it (a disc wholly off the road looks as good as
    one on it, and the step that reduces ``g`` outside moves the disc further out).  Signed, a row
    outside grows with the distance, so a start or a trial point off the road is pulled back.  It
    jumps from ``r / 2`` to ``r`` across the edge (the merit only ever penalises leaving).  Beyond a
    few metres ``g`` reaches its floor ``-F`` and the recovered distance stops growing."""
    d = np.sqrt(np.maximum(radius * radius - 2.0 * radius * g, OUTSIDE_FLOOR ** 2))
    return np.where(outside, radius + d, g), np.where(outside, -radius / d, 1.0)


RoadGeometry = tuple[float, float, np.ndarray, np.ndarray]
""":func:`planner.model.drivable.block_geometry` of a drivable-area block: disc radius, smoothing,
disc offsets (K,), the switched-on segments (S', 4)."""


class RoadRows(Protocol):
    """What the stage SQP's evaluation (:class:`planner.solvers.stage_eval.Evaluator`) asks of its road
    rows: :class:`RoadCall` (the stage functions) or :class:`planner.solvers.stage_road_kernel.RoadKernel`
    (compiled C), of one drivable-area block given as ``drivable`` and as its ``geometry``."""

    def values(self, drivable: np.ndarray, geometry: RoadGeometry, poses: np.ndarray,
               whole: np.ndarray | None = None) -> np.ndarray:
        """(NM + 1, K) the rows at the sample ``poses``; where every row of a sample is below
        ``-ROAD_MARGIN`` any value below it; ``whole`` (NM + 1,): the samples with a disc off the
        road, whose rows take every segment."""
        ...

    def jacobians(self, drivable: np.ndarray, geometry: RoadGeometry, glob: np.ndarray, X: np.ndarray,
                  U: np.ndarray, poses: np.ndarray | None, road: np.ndarray, whole: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
        """``JR`` (N, M K, 7) and ``JRN`` (K, 4): the Jacobians of the rows ``road`` (NM + 1, K) in the
        stage variables and the end pose, at least at the rows the QP takes (:func:`qp_road_selection`)."""
        ...


def near_road(geometry: RoadGeometry, poses: np.ndarray) -> np.ndarray:
    """The samples (of ``poses`` (NM + 1, 4)) where a disc's road row may be above ``-ROAD_MARGIN``
    (:func:`planner.model.drivable.g_upper_bound`); elsewhere every row is below it."""
    radius, smoothing, offsets, segments = geometry
    bound = g_upper_bound(poses[:, 0], poses[:, 1], poses[:, 2], radius, smoothing, offsets, segments)
    return np.asarray(bound > -ROAD_MARGIN)


def _with_all_slots(size: int, no_near: bool, whole: np.ndarray | None) -> np.ndarray:
    """Which of ``size`` samples (or stages) are evaluated with all segment slots: every one without
    near functions (``no_near``), else those ``whole`` marks (none without it)."""
    if no_near:
        return np.ones(size, dtype=bool)
    return np.zeros(size, dtype=bool) if whole is None else np.asarray(whole, dtype=bool)


class RoadCall:
    """The road rows by the stage functions (:class:`RoadRows`), at the samples and stages near the
    road's edge only: far from every boundary segment a row is certainly below ``-ROAD_MARGIN`` (it
    never enters the QP, and adds nothing to the violation), and reads :data:`ROAD_FAR`.

    With ``near`` functions (fewer segment slots, :data:`planner.solvers.stage_kernel.ROAD_NEAR_SLOTS`), a
    few samples (or stages) at a time are evaluated with only the segments within
    :func:`planner.model.drivable.segment_reach` (with the margin ``ROAD_MARGIN``) of their disc centres:
    leaving the others out lowers a row by under ``smoothing * exp(-NEAR_FAR)`` where it is above
    ``-ROAD_MARGIN`` (:data:`planner.model.drivable.NEAR_FAR`), and keeps the others below it; where more
    segments are in reach, with all of them."""

    def __init__(self, sample: ca.Function, stage: ca.Function, pose: ca.Function, key: ProblemKey,
                 near: tuple[ca.Function, ...] = ()) -> None:
        n, m = key.steps, key.substeps
        self.k, self.m, self.n = key.n_discs, m, n
        self.ns = key.n_segments
        block = np.zeros(sample.size1_in(1))
        self.block = block
        self.glob = np.zeros(NGLOB)
        self.sample = BlockCall((sample,), n * m + 1, (block,))
        self.stage = BlockCall((stage,), n, (self.glob, block))
        self.pose = BlockCall((pose,), 1, (block,))
        self.near: tuple[BlockCall, BlockCall] | None = None
        if near:
            self.near_block = np.zeros(near[0].size1_in(1))
            self.near_slots = (self.near_block.size - 2 - self.k) // SEGMENT_FIELDS
            self.near = (BlockCall((near[0],), 1, (self.near_block,)),
                         BlockCall((near[1],), 1, (self.glob, self.near_block)))

    def _geometry(self, drivable: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The switched-on slots (S', 5), their boxes grown by the reach (4, S'), the disc offsets."""
        k = self.k
        slots = drivable[2 + k:].reshape(self.ns, SEGMENT_FIELDS)
        slots = slots[slots[:, 4] > 0.0]
        boxes = grown_boxes(slots, segment_reach(float(drivable[0]), float(drivable[1]), slots.shape[0], ROAD_MARGIN))
        return slots, boxes, drivable[2: 2 + k]

    def _near(self, geo: tuple[np.ndarray, np.ndarray, np.ndarray], poses: np.ndarray) -> np.ndarray:
        """(G, S') the segments in reach of the disc centres of each group of poses (G, P, >= 3)."""
        slots, boxes, offsets = geo
        c, sn = np.cos(poses[..., 2]), np.sin(poses[..., 2])
        cx = (poses[..., 0, None] + offsets * c[..., None]).reshape(poses.shape[0], -1)
        cy = (poses[..., 1, None] + offsets * sn[..., None]).reshape(poses.shape[0], -1)
        return np.asarray((cx.min(axis=1)[:, None] <= boxes[1]) & (cx.max(axis=1)[:, None] >= boxes[0])
                          & (cy.min(axis=1)[:, None] <= boxes[3]) & (cy.max(axis=1)[:, None] >= boxes[2]))

    def _fill(self, drivable: np.ndarray, slots: np.ndarray, hit: np.ndarray) -> bool:
        """Fill the near block with the segments ``hit`` (S',) of ``slots``; False when they do not fit."""
        idx = np.flatnonzero(hit)
        if idx.size > self.near_slots:
            return False
        head = 2 + self.k
        self.near_block[:head] = drivable[:head]
        out = self.near_block[head:].reshape(self.near_slots, SEGMENT_FIELDS)
        out[: idx.size] = slots[idx]
        pad = slots[idx[0], :4] if idx.size else slots[0, :4] if slots.shape[0] else np.zeros(4)
        out[idx.size:, :4] = (pad[0], pad[1], pad[0] + 1.0, pad[1])
        out[idx.size:, 4] = 0.0
        return True

    @staticmethod
    def _groups(idx: np.ndarray, width: int) -> np.ndarray:
        """``idx`` in groups of ``width`` (G, width), the last padded with its last entry."""
        g = -(-idx.size // width)
        return np.concatenate([idx, np.full(g * width - idx.size, idx[-1])]).reshape(g, width)

    def values(self, drivable: np.ndarray, geometry: RoadGeometry, poses: np.ndarray,
               whole: np.ndarray | None = None) -> np.ndarray:
        """(NM + 1, K) rows at ``poses``: evaluated where :func:`near_road` or ``whole`` (a sample with a
        disc off the road, with all segments), :data:`ROAD_FAR` elsewhere."""
        near = near_road(geometry, poses)
        return self.samples(drivable, poses, near if whole is None else near | whole, whole)

    def samples(self, drivable: np.ndarray, poses: np.ndarray, near: np.ndarray,
                whole: np.ndarray | None = None) -> np.ndarray:
        """(NM + 1, K) rows at ``poses`` of the block ``drivable``: evaluated where ``near``,
        :data:`ROAD_FAR` elsewhere; with all segments where ``whole`` (a disc off the road may be
        beyond the reach of the segments the near functions take)."""
        out = np.full((poses.shape[0], self.k), ROAD_FAR)
        idx = np.flatnonzero(near)
        self.block[:] = drivable
        every = _with_all_slots(idx.size, self.near is None, None if whole is None else whole[idx])
        if every.any():
            full = idx[every]
            self.sample.stage[: full.size] = poses[full]
            out[full] = self.sample.run(0, full.size)
        idx = idx[~every]
        if not idx.size or self.near is None:
            return out
        geo = self._geometry(drivable)
        call = self.near[0]
        groups = self._groups(idx, call.width)
        hits = self._near(geo, poses[groups])
        for part, hit in zip(groups, hits, strict=True):
            use = call if self._fill(drivable, geo[0], hit) else self.sample
            use.stage[: part.size] = poses[part]
            out[part] = use.run(0, part.size)
        return out

    def jacobians(self, drivable: np.ndarray, geometry: RoadGeometry, glob: np.ndarray, X: np.ndarray,
                  U: np.ndarray, poses: np.ndarray | None, road: np.ndarray, whole: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
        """The Jacobians of the formula's rows where ``road`` (NM + 1, K) is above ``-ROAD_MARGIN``,
        of the roll-out ``X`` (N + 1, 5), ``U`` (N, 2) with sample poses ``poses``: ``JR`` (N, M K, 7)
        and ``JRN`` (K, 4) of :class:`planner.solvers.stage_eval.Linearisation`, zero at stages with
        no such row (their rows are not passed to the QP); with all segments at the stages with a
        sample where ``whole`` (NM + 1,)."""
        n, m, k = self.n, self.m, self.k
        live = road > -ROAD_MARGIN
        live[0] = False  # the fixed start
        jr = np.zeros((n, m * k, NZ))
        jrn = np.zeros((k, NPOSE))
        self.block[:] = drivable
        stages = np.flatnonzero(live[:-1].reshape(n, m * k).any(axis=1))
        if stages.size:
            self.glob[:] = glob
            every = _with_all_slots(stages.size, self.near is None or poses is None,
                                    None if whole is None else np.asarray(whole[:-1].reshape(n, m).any(axis=1))[stages])
            if every.any():
                self._stages(self.stage, X, U, stages[every], jr)
            stages = stages[~every]
            if stages.size and self.near is not None and poses is not None:
                geo = self._geometry(drivable)
                call = self.near[1]
                groups = self._groups(stages, call.width)
                sub = poses[groups[..., None] * m + np.arange(m)]  # (G, width, M, 4): the sub-step starts
                hits = self._near(geo, sub.reshape(groups.shape[0], -1, NPOSE))
                for part, hit in zip(groups, hits, strict=True):
                    use = call if self._fill(drivable, geo[0], hit) else self.stage
                    self._stages(use, X, U, part, jr)
        if live[-1].any():
            self.pose.stage[0] = X[n, :NPOSE]
            jrn[:] = self.pose.run(0, 1)[0, k:].reshape(NPOSE, k).T
        return jr, jrn

    def _stages(self, call: BlockCall, X: np.ndarray, U: np.ndarray, stages: np.ndarray, jr: np.ndarray) -> None:
        mk = self.m * self.k
        call.stage[: stages.size, :NX] = X[stages]
        call.stage[: stages.size, NX:] = U[stages]
        out = call.run(0, stages.size)
        jr[stages] = out[:, mk:].reshape(stages.size, NZ, mk).transpose(0, 2, 1)


def _worst_samples(road: np.ndarray, n: int, m: int) -> np.ndarray:
    """The rows the QP takes of ``road`` (NM + 1, K) besides those about to bind (:data:`ROAD_ACTIVE`):
    per stage and disc the sample of the largest ``g`` (of samples 1..NM, as indices into
    ``road[1:]``, sample-major), and the end pose's rows.

    A stage's sub-step samples lie centimetres apart, so their rows for one disc are nearly
    parallel: passing them all makes the QP degenerate (DAQP cycles through rows that swap in and
    out of its working set).  The others still count in the merit's violation, and they are at most
    the passed row, so a step that keeps the passed rows keeps them to first order; a trial point
    that breaks one is backtracked like any violation."""
    k = road.shape[1]
    body = road[: n * m].reshape(n, m, k).copy()
    body[0, 0] = -np.inf  # sample 0 is the fixed start
    sub = np.argmax(body, axis=1)  # (N, K)
    samples = np.arange(n)[:, None] * m + sub  # sample index, 0..NM - 1
    inner = ((samples - 1) * k + np.arange(k))[samples > 0]
    end = (n * m - 1) * k + np.arange(k)
    return np.concatenate([np.sort(inner), end])


def qp_road_selection(road: np.ndarray, n: int, m: int, k: int) -> np.ndarray:
    """The road rows the QP takes of ``road`` (NM + 1, K), as sorted indices into ``road[1:]``
    (sample-major): the rows above ``-ROAD_ACTIVE``, and per stage and disc its largest row and the
    end pose's rows where they are above ``-ROAD_MARGIN`` (:func:`_worst_samples`)."""
    vals = road[1:].reshape(-1)
    sel = _worst_samples(road, n, m)
    return np.union1d(sel[vals[sel] > -ROAD_MARGIN], np.flatnonzero(vals > -ROAD_ACTIVE))


def road_rows(JR: np.ndarray, JRN: np.ndarray, road: np.ndarray, Gz: np.ndarray, GxN: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The road rows ``g <= 0`` of samples 1..NM that the QP takes (:func:`qp_road_selection`),
    condensed: their Jacobians in the 2N controls (R, 2N) through the sensitivities ``Gz`` (N, 7, 2N)
    of the stage variables and ``GxN`` (5, 2N) of ``x_N``, their values (R,) and indices into the road
    block (sample-major); ``None`` where none can bind."""
    vals = road[1:].reshape(-1)
    k = JRN.shape[0]
    sel = qp_road_selection(road, JR.shape[0], JR.shape[1] // k, k)
    if sel.size == 0:
        return None
    n_stage = vals.size - k  # rows at the sub-step starts of the stages (sample 0's left out)
    J = np.empty((sel.size, Gz.shape[2]))
    inner = sel < n_stage
    if inner.any():
        full = sel[inner] + k  # index among the stage rows, sample 0 included
        per = JR.shape[1]
        stage, row = np.divmod(full, per)
        J[inner] = np.einsum("rz,rzn->rn", JR[stage, row], Gz[stage])
    if (~inner).any():
        J[~inner] = JRN[sel[~inner] - n_stage] @ GxN[:NPOSE]
    return J, vals[sel], sel
