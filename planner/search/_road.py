"""The drivable area as a limit in the global stage: which profiles keep the road, and the ranking that puts them first.

Every partial path of the beam, seed, extra profile and polish neighbour is tested at the stage's
quadrature samples with the planner's own road constraint (``g <= 0`` per body disc,
:func:`planner.model.drivable.disc_constraint_of`, pruned to the boundary segments near each
interval's box: :class:`Road`).  A partial path that leaves the road is dropped from the beam (no
continuation of it is an answer, and the room goes to paths that keep it), the polish moves only
to road-keeping neighbours, and the ranking puts every road-keeping profile first
(:func:`road_rank`): the stage returns road-keeping profiles of the best classes, and only where
none keeps the road the least bad ones.  A filter, not a penalty on J1: an off-road profile is no
answer however low its J1, and a local solve started off the road seldom finds its way back
(``g`` cannot tell inside from far outside).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.model.drivable import (
    FLOOR,
    DrivableArea,
    disc_centres_of,
    drivable_constraints,
    grown_boxes,
    segment_reach,
    segment_term_of,
    smooth_max_of,
)
from planner.model.scenario import Scenario
from planner.search import road_kernel
from planner.search._rollout import Samples


class Road:
    """The drivable area at the stage's quadrature samples: the largest ``g`` of the road's body discs.

    ``g`` is the planner's own road constraint (:func:`planner.model.drivable.disc_constraint_of`, the
    formula the OCP and the stage SQP impose, ``g <= 0`` per body disc), evaluated on the stage's
    samples (the Hermite states between the RK4 nodes, at most ``sample_spacing`` of travel apart,
    far less than a disc's radius): a profile *keeps the road* when ``g <= 0`` at all of them.
    ``g`` is blind to the side of the boundary (a disc far outside reads as inside), which is why
    the test is made on every sample from the start, which is inside: a disc centre cannot cross
    the boundary without a sample within ``radius`` of it.  Since ``g`` over-estimates the distance
    term by at most ``smoothing * ln(segments near)``, a road-keeping profile keeps the exact test
    of :meth:`planner.model.drivable.DrivableArea.check` (the planner's acceptance) and is a feasible
    start for the local solvers' road rows.

    Pruning: for each body disc, the box of its centres over each run of ``chunk`` samples of a
    path (an interval) is tested against each segment's box grown by
    :func:`planner.model.drivable.segment_reach`; only the pairs that meet are evaluated (the others change
    ``g`` by under 0.3 mm, far inside the planner's 1 cm acceptance).

    ``kernel``, ``root``: the compiled test of :mod:`planner.search.road_kernel` ("auto", where a C
    compiler works) or this numpy code (:meth:`g_max_numpy`, "numpy" or "sx"), the same numbers.
    """

    def __init__(self, area: DrivableArea, centre: float, kernel: str = "auto", root: str | Path | None = None) -> None:
        self.area = area
        self.compiled = road_kernel.road_function(kernel, root)
        """The compiled :meth:`g_max` (:func:`planner.search.road_kernel.road_function`), None: numpy."""
        segs = np.asarray(area.segments, dtype=float).reshape(-1, 4)
        self.segments = segs
        self.offsets = np.asarray(area.offsets, dtype=float)
        self.grow = segment_reach(area.radius, area.smoothing, len(segs))
        self.spread = float(np.max(np.abs(self.offsets - centre), initial=0.0)) + 1e-3  # (+ float32 rounding)
        self.key = (segs.tobytes(), self.offsets.tobytes(), float(area.radius), float(area.smoothing), centre)
        """What :meth:`g_max` depends on besides the paths (the cache keeps its results by it)."""
        self.lo_x, self.hi_x, self.lo_y, self.hi_y = grown_boxes(segs, self.grow)

    @staticmethod
    def of(scenario: Scenario, centre: float, kernel: str = "auto", root: str | Path | None = None) -> Road | None:
        """The road of ``scenario`` (None without a drivable area or without a boundary in reach)."""
        area = drivable_constraints(scenario)
        return None if area is None or not len(area.segments) else Road(area, centre, kernel, root)

    def g_max(self, smp: Samples, chunk: int) -> np.ndarray:
        """(P,) the largest ``g`` [m] over the body discs at every sample of ``smp`` (-FLOOR where
        no segment is near): <= 0 keeps the road.  Compiled where :attr:`compiled` is, else
        :meth:`g_max_numpy`; the rule is the latter's."""
        if self.compiled is None or smp.box.shape[0] == 0:
            return self.g_max_numpy(smp, chunk)
        return road_kernel.g_max(self.compiled, smp.box, smp.rows, smp.p, chunk, self.offsets, self.spread,
                                 self.segments, (self.lo_x, self.hi_x, self.lo_y, self.hi_y),
                                 self.area.radius, self.area.smoothing, FLOOR)

    def g_max_numpy(self, smp: Samples, chunk: int) -> np.ndarray:
        """:meth:`g_max` in numpy (the fallback without a C compiler, and the reference).

        Disc by disc, vectorised over the (run, segment) pairs whose boxes meet (the run's box of
        that disc's centres, the segment's grown by ``radius`` and the margin): each pair's terms
        (:func:`planner.model.drivable.segment_term_of`) at the run's samples, summed per sample over the
        run's segments, then :func:`planner.model.drivable.smooth_max_of`."""
        n_p, _, n_c = smp.box.shape
        out = np.full(n_p, -FLOOR)
        if n_p == 0 or not len(self.segments):
            return out
        # first the paths whose severity pruning boxes (free: prepare_samples made them), grown by the
        # discs' spread around the pruning point, meet a segment's grown box
        # (each path's box over all its intervals: looser than interval by interval, and the runs
        # below test exactly, so the same numbers come out, at 1 / C of the comparisons)
        sp = self.spread
        b = np.stack([smp.box[:, 0].min(axis=1), smp.box[:, 1].max(axis=1),
                      smp.box[:, 2].min(axis=1), smp.box[:, 3].max(axis=1)], axis=1)  # (P, 4)
        paths = np.flatnonzero(np.any(
            (b[:, 0, None] - sp <= self.hi_x) & (b[:, 1, None] + sp >= self.lo_x)
            & (b[:, 2, None] - sp <= self.hi_y) & (b[:, 3, None] + sp >= self.lo_y), axis=1))
        if paths.size == 0:
            return out
        rows = paths if smp.rows is None else smp.rows[paths]
        p = smp.p[rows, : n_c * chunk].astype(float)  # (P', S, 6)
        n_q = paths.size
        radius, tau = self.area.radius, self.area.smoothing
        for cx, cy in disc_centres_of(p[..., 0], p[..., 1], p[..., 2], [float(o) for o in self.offsets]):
            rx, ry = cx.reshape(n_q, n_c, chunk), cy.reshape(n_q, n_c, chunk)
            lo_x, hi_x, lo_y, hi_y = (rx[..., 0].copy(), rx[..., 0].copy(), ry[..., 0].copy(), ry[..., 0].copy())
            for j in range(1, chunk):  # (P, C): elementwise over the short run axis (a reduction over
                np.minimum(lo_x, rx[..., j], out=lo_x)  # an axis of 4 is several times slower)
                np.maximum(hi_x, rx[..., j], out=hi_x)
                np.minimum(lo_y, ry[..., j], out=lo_y)
                np.maximum(hi_y, ry[..., j], out=hi_y)
            # the segments near the box around all runs, then each run against those
            cand = np.flatnonzero((lo_x.min() <= self.hi_x) & (hi_x.max() >= self.lo_x)
                                  & (lo_y.min() <= self.hi_y) & (hi_y.max() >= self.lo_y))
            if cand.size == 0:
                continue
            near = ((lo_x[..., None] <= self.hi_x[cand]) & (hi_x[..., None] >= self.lo_x[cand])
                    & (lo_y[..., None] <= self.hi_y[cand]) & (hi_y[..., None] >= self.lo_y[cand]))
            pi, ci, sj = np.nonzero(near)  # (P, C, S'): grouped by run (p, c), in order
            if pi.size == 0:
                continue
            si = cand[sj]
            first = np.ones(pi.size, dtype=bool)
            first[1:] = (pi[1:] != pi[:-1]) | (ci[1:] != ci[:-1])
            starts = np.flatnonzero(first)
            seg = [self.segments[si, j][:, None] for j in range(4)]
            terms = segment_term_of(rx[pi, ci], ry[pi, ci], seg, radius, tau)  # (pairs, chunk)
            g = smooth_max_of(np.add.reduceat(terms, starts, axis=0), tau).max(axis=1)  # per run
            np.maximum.at(out, paths[pi[starts]], g)
        return out


def road_rank(j1: np.ndarray, road_g: np.ndarray) -> np.ndarray:
    """The stage's ranking of profiles: J1 among those that keep the drivable area (road constraint
    ``road_g <= 0``), all of them before any that leaves it (those by how far they leave it, then J1).

    A filter rather than a penalty on J1: a profile that leaves the road is no answer however low
    its J1, and a local solve started from it seldom comes back (``g`` does not see which side of
    the boundary a disc is on); the polish and the beam only ever move to road-keeping profiles, so
    a road-keeping start of each good class is what the local solvers get.
    """
    off = road_g > 0.0
    if not off.any():
        return j1
    order = np.lexsort((j1, np.where(off, road_g, 0.0)))  # road-keeping (0) first, then by g; J1 within
    rank = np.empty(j1.shape, dtype=float)
    rank[order] = np.arange(j1.size, dtype=float)
    return rank
