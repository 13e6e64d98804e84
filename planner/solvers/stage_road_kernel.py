"""The stage SQP's road rows as compiled C: per sample and body disc ``g`` and its pose gradient.

The rows are :func:`planner.model.drivable.disc_constraint_of`, the smooth maximum of the sum of the
boundary segments' terms.  :class:`RoadKernel` evaluates them in one C call for all the samples a
point or a linearisation needs, with the route of :mod:`planner.search.road_kernel`: the term
:func:`planner.model.drivable.segment_term_of` (with its gradient in the disc centre) and the smooth
maximum :func:`planner.model.drivable.smooth_max_of` (with its slope) are SX graphs turned into C by
:func:`planner.codegen.block_source`, and the pruning is a C loop:

* on a road of more segments than :data:`planner.solvers.stage_kernel.ROAD_NEAR_SLOTS`, a disc
  centre sums only the segments whose box grown by :func:`planner.model.drivable.segment_reach`
  (margin :data:`planner.solvers.stage_road.ROAD_MARGIN`) holds it: the others lower a row by under
  ``smoothing * exp(-NEAR_FAR)`` where it is above ``-ROAD_MARGIN``, the rule of the near-road
  functions of :class:`planner.solvers.stage_road.RoadCall`, per disc centre instead of per group of
  samples; a centre no segment reaches has ``g = -FLOOR``;
* a sample with a disc off the road (``whole``) sums every segment, so that a disc far off the road
  is still pulled back, and so does every sample on a road of few segments (the formula exactly).

The terms are added in the segments' order, as the SX formula does.  The Jacobians of the QP's road
rows (:func:`planner.solvers.stage_road.qp_road_selection`) in ``(x_k, u_k)`` are the pose gradients
times the samples' pose sensitivities, compiled with the stage functions
(:attr:`planner.solvers.stage_kernel.StageFunctions.road_sensitivity`).  Without a C compiler, or
with ``kernel="sx"``, :func:`road_rows_kernel` gives ``None`` and the stage SQP uses
:class:`planner.solvers.stage_road.RoadCall`, the reference of the tests.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from planner import native as _kernel
from planner.codegen import road_block_sources
from planner.formulation.layout import ProblemKey
from planner.model.drivable import grown_boxes, segment_reach
from planner.model.vehicle import NX
from planner.solvers._buffers import BlockCall
from planner.solvers.stage_kernel import NPOSE, NZ, ROAD_NEAR_SLOTS
from planner.solvers.stage_road import ROAD_MARGIN, RoadGeometry, qp_road_selection

_VEC = 256
"""(disc centre, segment) items per block of the vectorised term (its work arrays stay in the L1 cache)."""
NGRAD = 3
"""The pose gradient's entries the rows depend on: x, y and the heading (not the speed)."""


# For each listed sample and body disc: the disc centre, the segments that take part (all, or those
# whose grown box holds the centre), their terms a block of items at a time added to the disc's sums
# in the segments' order; then the smooth maximum of each sum and, with the gradient, its slope
# times the summed term gradients, carried to the pose by the disc's offset.
_ROWS_C = """
static void rr_flush(int64_t nb, const double* cx, const double* cy, const int64_t* gi, const int64_t* bj,
    const double* seg, double radius, double tau, int64_t grad, double* acc, double* ax, double* ay) {{
  double val[3 * {vec}];
  int64_t k;
  if (grad) {{
    rr_vtermg(nb, cx, cy, gi, seg, radius, tau, val);
    for (k = 0; k < nb; ++k) {{ acc[bj[k]] += val[k]; ax[bj[k]] += val[{vec} + k]; ay[bj[k]] += val[2 * {vec} + k]; }}
  }} else {{
    rr_vterm(nb, cx, cy, gi, seg, radius, tau, val);
    for (k = 0; k < nb; ++k) acc[bj[k]] += val[k];
  }}
}}

void rr_rows(int64_t n, const int64_t* idx, const double* pose, const uint8_t* whole, int64_t n_d,
    const double* offs, int64_t n_g, const double* seg, const double* box, int64_t prune, double radius,
    double tau, int64_t grad, double* acc, double* ax, double* ay, double* g, double* dg) {{
  double cx[{vec}], cy[{vec}], sm[2 * {vec}];
  int64_t gi[{vec}], bj[{vec}];
  const double *lo_x = box, *hi_x = box + n_g, *lo_y = box + 2 * n_g, *hi_y = box + 3 * n_g;
  int64_t p, d, s, j, nb = 0, mb, k;
  for (p = 0; p < n; ++p) {{
    const double* q = pose + {npose} * idx[p];
    const double c = cos(q[2]), sn = sin(q[2]);
    const int every = !prune || (whole && whole[p]);
    for (d = 0; d < n_d; ++d) {{
      const double x = q[0] + offs[d] * c, y = q[1] + offs[d] * sn;
      /* a centre that is not finite sums every segment, so that its row is not finite either */
      const int all = every || !(x - x == 0.0 && y - y == 0.0);
      j = p * n_d + d;
      acc[j] = 0.0; ax[j] = 0.0; ay[j] = 0.0;
      for (s = 0; s < n_g; ++s) {{
        if (!all && !(x >= lo_x[s] && x <= hi_x[s] && y >= lo_y[s] && y <= hi_y[s])) continue;
        cx[nb] = x; cy[nb] = y; gi[nb] = s; bj[nb] = j;
        if (++nb == {vec}) {{ rr_flush(nb, cx, cy, gi, bj, seg, radius, tau, grad, acc, ax, ay); nb = 0; }}
      }}
    }}
  }}
  if (nb) rr_flush(nb, cx, cy, gi, bj, seg, radius, tau, grad, acc, ax, ay);
  for (j = 0; j < n * n_d; j += {vec}) {{
    mb = n * n_d - j < {vec} ? n * n_d - j : {vec};
    rr_vsmooth(mb, acc + j, tau, sm);
    for (k = 0; k < mb; ++k) g[j + k] = sm[k];
    if (!grad) continue;
    for (k = 0; k < mb; ++k) {{
      const int64_t jk = j + k, pk = jk / n_d;
      const double* q = pose + {npose} * idx[pk];
      const double o = offs[jk % n_d], slope = sm[{vec} + k];
      dg[{ngrad} * jk] = slope * ax[jk];
      dg[{ngrad} * jk + 1] = slope * ay[jk];
      dg[{ngrad} * jk + 2] = slope * (ax[jk] * (-o * sin(q[2])) + ay[jk] * (o * cos(q[2])));
    }}
  }}
}}
"""


def _source() -> str:
    head = "#include <stdint.h>\n#include <math.h>\n"
    return head + road_block_sources("rr", _VEC, gradient=True) + _ROWS_C.format(vec=_VEC, npose=NPOSE, ngrad=NGRAD)


@functools.cache
def _cached_source() -> str:
    return _source()


def road_rows_kernel(kernel: str = "auto", root: str | Path | None = None) -> Any:
    """The compiled road rows (ctypes, called by :class:`RoadKernel`), or ``None`` (the SX functions).

    ``kernel`` as :class:`planner.solvers.stage_sqp.StageProblem`'s: "auto" compiles when a C
    compiler works, "sx" never; ``root``: the cache root of :func:`planner.native.cache_dir`."""
    if not _kernel.wants_compiled(kernel):
        return None
    i64, ptr, f64 = ctypes.c_int64, ctypes.c_void_p, ctypes.c_double
    return _kernel.c_function(_cached_source(), "rr_rows",
                              [i64, ptr, ptr, ptr, i64, ptr, i64, ptr, ptr, i64, f64, f64, i64, *([ptr] * 5)],
                              "the stage SQP's road rows", root, flags=("-O3", "-ffp-contract=off"))


class RoadKernel:
    """The road rows of the stage SQP by the compiled C (:func:`road_rows_kernel`), as
    :class:`planner.solvers.stage_road.RoadRows` (``drivable`` is not read: ``geometry`` is its form).

    ``sensitivity``: the samples' pose sensitivities of a stage (``road_sensitivity`` of the stage
    functions), mapped over a block of stages."""

    def __init__(self, fn: Any, sensitivity: ca.Function, key: ProblemKey) -> None:
        n, m, k = key.steps, key.substeps, key.n_discs
        self.fn, self.n, self.m, self.k = fn, n, m, k
        self.glob = np.zeros(sensitivity.size1_in(1))
        self.sens = BlockCall((sensitivity,), n, (self.glob,))
        self._geometry: tuple[RoadGeometry, tuple[np.ndarray, np.ndarray, np.ndarray, int]] | None = None

    def _prepared(self, geometry: RoadGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Contiguous offsets, segments (S', 4), their boxes grown by the reach (4, S'), and whether to
        prune; for the geometry of the last call (a solve evaluates one road many times)."""
        last = self._geometry
        if last is not None and last[0] is geometry:
            return last[1]
        radius, smoothing, offsets, segments = geometry
        seg = np.ascontiguousarray(segments, dtype=np.float64).reshape(-1, 4)
        box = np.ascontiguousarray(grown_boxes(seg, segment_reach(radius, smoothing, seg.shape[0], ROAD_MARGIN)))
        prune = int(seg.shape[0] > ROAD_NEAR_SLOTS)
        prepared = (np.ascontiguousarray(offsets, dtype=np.float64), seg, box, prune)
        self._geometry = (geometry, prepared)
        return prepared

    def rows(self, geometry: RoadGeometry, poses: np.ndarray, idx: np.ndarray, whole: np.ndarray | None,
             gradient: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """``g`` (P, K) at the samples ``idx`` (P,) of ``poses`` (NM + 1, 4) and, with ``gradient``, its
        gradient in (x, y, heading) (P, K, 3); ``whole`` (NM + 1,): the samples that sum every segment."""
        inside = not idx.size or 0 <= int(idx.min()) <= int(idx.max()) < poses.shape[0]
        if poses.ndim != 2 or poses.shape[1] != NPOSE or not inside:
            raise ValueError(f"road rows at {idx.size} samples of poses {poses.shape}: want poses (S, {NPOSE}) "
                             f"and samples in 0..S-1")
        offsets, seg, box, prune = self._prepared(geometry)
        radius, smoothing = geometry[0], geometry[1]
        nk = idx.size * self.k
        idx_c = np.ascontiguousarray(idx, dtype=np.int64)
        pose_c = np.ascontiguousarray(poses, dtype=np.float64)
        every = None if whole is None else np.ascontiguousarray(whole[idx], dtype=np.uint8)
        work = np.empty((3, max(nk, 1)))
        g = np.empty(max(nk, 1))
        dg = np.empty((max(nk, 1), NGRAD)) if gradient else None
        self.fn(idx.size, idx_c.ctypes.data, pose_c.ctypes.data, None if every is None else every.ctypes.data,
                self.k, offsets.ctypes.data, seg.shape[0], seg.ctypes.data, box.ctypes.data, prune, float(radius),
                float(smoothing), int(gradient), *(work[i].ctypes.data for i in range(3)), g.ctypes.data,
                None if dg is None else dg.ctypes.data)
        return g[:nk].reshape(idx.size, self.k), None if dg is None else dg[:nk].reshape(idx.size, self.k, NGRAD)

    def values(self, drivable: np.ndarray, geometry: RoadGeometry, poses: np.ndarray,
               whole: np.ndarray | None = None) -> np.ndarray:
        """(NM + 1, K) rows at every sample of ``poses``; ``whole`` (NM + 1,) as in :meth:`rows`."""
        g, _ = self.rows(geometry, poses, np.arange(poses.shape[0]), whole, False)
        return g

    def jacobians(self, drivable: np.ndarray, geometry: RoadGeometry, glob: np.ndarray, X: np.ndarray,
                  U: np.ndarray, poses: np.ndarray | None, road: np.ndarray, whole: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
        """``JR`` (N, M K, 7) and ``JRN`` (K, 4) as :meth:`planner.solvers.stage_road.RoadCall.jacobians`
        gives them, at the rows the QP takes (:func:`planner.solvers.stage_road.qp_road_selection`;
        zero elsewhere)."""
        n, m, k = self.n, self.m, self.k
        jr = np.zeros((n, m * k, NZ))
        jrn = np.zeros((k, NPOSE))
        sel = qp_road_selection(road, n, m, k)
        if not sel.size:
            return jr, jrn
        assert poses is not None
        sample = 1 + sel // k  # samples 1..NM, sample-major rows
        disc = sel % k
        samples, at = np.unique(sample, return_inverse=True)
        _, dg = self.rows(geometry, poses, samples, whole, True)
        assert dg is not None
        grad = dg[at, disc]  # (R, 3)
        last = sample == n * m
        if last.any():
            jrn[disc[last], :NGRAD] = grad[last]
        inner = ~last
        if inner.any():
            stage, sub = np.divmod(sample[inner], m)
            stages, s_at = np.unique(stage, return_inverse=True)
            self.glob[:] = glob
            self.sens.stage[: stages.size, :NX] = X[stages]
            self.sens.stage[: stages.size, NX:] = U[stages]
            p = self.sens.run(0, stages.size).reshape(stages.size, NZ, m, NPOSE)  # column-major (4M x 7)
            p_rows = p[s_at, :, sub, :NGRAD]  # (R, 7, 3): d pose_q / d z of each row's sample
            jr[stage, sub * k + disc[inner]] = np.einsum("rq,rzq->rz", grad[inner], p_rows)
        return jr, jrn
