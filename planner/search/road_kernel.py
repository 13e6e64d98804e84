"""The global stage's road test (:meth:`planner.search._road.Road.g_max`) as compiled C.

The stage tests every partial path, seed and polish neighbour against the drivable area at all of
its quadrature samples; in numpy the pruning and the terms cost a few dozen array operations per
body disc and call on arrays of every candidate (run, segment) pair.  So it is C, generated from the
formulas written once in :mod:`planner.model.drivable`, the route of the severity sums of
:mod:`planner.search.global_kernel`:

* the per-(sample, segment) term :func:`planner.model.drivable.segment_term_of` and the smooth
  maximum :func:`planner.model.drivable.smooth_max_of` are SX graphs, each turned into one loop per
  instruction over a block of items (:func:`planner.codegen.road_block_sources`), in double
  precision like the numpy code;
* the pruning is one C loop over the numpy code's tests: each run of ``chunk`` samples of a path
  whose box of the pruning point (single precision, grown by the discs' spread, the numpy code's
  test of the path's box run by run: it passes wherever a disc's run can meet a segment) meets a
  segment's grown box has the cosine and sine of its headings taken once, then for each body disc
  the run's box of the disc centres (double) is tested against the segments' grown boxes; the
  terms of the segments that meet are added per sample in the segments' order (as numpy's
  ``reduceat``), and the smooth maximum of the run's largest sum (the smooth maximum is
  increasing, so it is the run's largest ``g``) raises its path's ``g``.

With the same C library functions as numpy's (``exp``, ``log``, ``cos``, ``sin``) the values agree
with the numpy code's to the last bit or so.  Built by :func:`planner.native.c_function` (cached on
disk); without a C compiler, or with ``kernel="numpy"`` or ``"sx"``, :func:`road_function` returns
``None`` and :class:`planner.search._road.Road` runs its numpy code.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path
from typing import Any

import numpy as np

from planner import native as _kernel
from planner.codegen import road_block_sources
from planner.search.global_kernel import NPOSE

_VEC = 256
"""(sample, segment) items per block of the vectorised term (its work arrays stay in the L1 cache)."""


# The road test (see :func:`g_max`): paths, then their runs that can meet a segment, then body
# discs, then the segments that meet the disc's run box, then the run's samples; the items
# (segment, sample) are evaluated a block at a time and added to the run's per-sample sums in that
# order.
_GMAX_C = """
static void rk_flush(int64_t nb, const double* cx, const double* cy, const int64_t* gi, const int64_t* bj,
    const double* seg, double radius, double tau, double* acc) {{
  double val[{vec}];
  int64_t k;
  rk_vterm(nb, cx, cy, gi, seg, radius, tau, val);
  for (k = 0; k < nb; ++k) acc[bj[k]] += val[k];
}}

void rk_gmax(int64_t n_p, int64_t n_c, int64_t chunk, const float* box, const int64_t* rows, int64_t n_s,
    const float* pose, int64_t n_d, const double* offs, float spread, int64_t n_g, const double* seg,
    const double* lo_x, const double* hi_x, const double* lo_y, const double* hi_y, double radius, double tau,
    double* out, double* work, int64_t* near) {{
  double cx[{vec}], cy[{vec}], val[{vec}];
  int64_t gi[{vec}], bj[{vec}];
  double* ch = work;
  double* sh = work + chunk;
  double* rx = work + 2 * chunk;
  double* ry = work + 3 * chunk;
  double* acc = work + 4 * chunk;
  int64_t p, d, c, j, g, k, n_near, nb;
  for (p = 0; p < n_p; ++p) {{
    const float* bx = box + p * 4 * n_c;
    const float* pp = pose + (rows ? rows[p] : p) * n_s * {npose};
    for (c = 0; c < n_c; ++c) {{
      /* the run's box of the pruning point, grown by the discs' spread (single precision) */
      float a0 = bx[c] - spread, a1 = bx[n_c + c] + spread;
      float a2 = bx[2 * n_c + c] - spread, a3 = bx[3 * n_c + c] + spread;
      for (g = 0; g < n_g; ++g)
        if (a0 <= hi_x[g] && a1 >= lo_x[g] && a2 <= hi_y[g] && a3 >= lo_y[g]) break;
      if (g == n_g) continue;
      const float* pc = pp + c * chunk * {npose};
      for (j = 0; j < chunk; ++j) {{
        double h = (double)pc[{npose} * j + 2];
        ch[j] = cos(h); sh[j] = sin(h);
      }}
      for (d = 0; d < n_d; ++d) {{
        for (j = 0; j < chunk; ++j) {{
          rx[j] = (double)pc[{npose} * j] + offs[d] * ch[j];
          ry[j] = (double)pc[{npose} * j + 1] + offs[d] * sh[j];
        }}
        double l0 = rx[0], h0 = rx[0], l1 = ry[0], h1 = ry[0];
        for (j = 1; j < chunk; ++j) {{
          l0 = rx[j] < l0 ? rx[j] : l0; h0 = rx[j] > h0 ? rx[j] : h0;
          l1 = ry[j] < l1 ? ry[j] : l1; h1 = ry[j] > h1 ? ry[j] : h1;
        }}
        n_near = 0;
        for (g = 0; g < n_g; ++g)
          if (l0 <= hi_x[g] && h0 >= lo_x[g] && l1 <= hi_y[g] && h1 >= lo_y[g]) near[n_near++] = g;
        if (n_near == 0) continue;
        for (j = 0; j < chunk; ++j) acc[j] = 0.0;
        nb = 0;
        for (k = 0; k < n_near; ++k)
          for (j = 0; j < chunk; ++j) {{
            cx[nb] = rx[j]; cy[nb] = ry[j]; gi[nb] = near[k]; bj[nb] = j;
            if (++nb == {vec}) {{ rk_flush(nb, cx, cy, gi, bj, seg, radius, tau, acc); nb = 0; }}
          }}
        if (nb) rk_flush(nb, cx, cy, gi, bj, seg, radius, tau, acc);
        /* the smooth maximum is increasing: the run's largest g is that of its largest sum */
        for (j = 1; j < chunk; ++j) acc[0] = acc[j] > acc[0] ? acc[j] : acc[0];
        rk_vsmooth(1, acc, tau, val);
        out[p] = val[0] > out[p] ? val[0] : out[p];
      }}
    }}
  }}
}}
"""


def _source() -> str:
    head = "#include <stdint.h>\n#include <math.h>\n"
    return head + road_block_sources("rk", _VEC) + _GMAX_C.format(vec=_VEC, npose=NPOSE)


@functools.cache
def _cached_source() -> str:
    return _source()


def road_function(kernel: str = "auto", root: str | Path | None = None) -> Any:
    """The compiled road test (ctypes, called by :func:`g_max`), or ``None`` (use numpy).

    ``kernel`` as :func:`planner.search.global_kernel.global_kernels`: "auto" compiles when a C
    compiler works, "numpy" or "sx" never; ``root``: the cache root of :func:`planner.native.cache_dir`.
    """
    if not _kernel.wants_compiled(kernel, ("auto", "numpy", "sx")):
        return None
    i64, ptr, f32, f64 = ctypes.c_int64, ctypes.c_void_p, ctypes.c_float, ctypes.c_double
    return _kernel.c_function(_cached_source(), "rk_gmax", [i64, i64, i64, ptr, ptr, i64, ptr, i64, ptr, f32, i64,
                                                            *([ptr] * 5), f64, f64, *([ptr] * 3)],
                              "the global stage's road test", root)


def _ptr(a: np.ndarray) -> int:
    return int(a.ctypes.data)


def g_max(fn: Any, box: np.ndarray, rows: np.ndarray | None, pose: np.ndarray, chunk: int, offsets: np.ndarray,
          spread: float, segments: np.ndarray, grown: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
          radius: float, smoothing: float, floor: float) -> np.ndarray:
    """(P,) the largest road ``g`` [m] of each path's body discs (``-floor`` where no segment is near).

    ``fn``: :func:`road_function`; ``box`` (P, 4, C) each path's box of each run of ``chunk``
    samples (float32); ``rows`` (P,) the paths' rows of ``pose`` (R, S, :data:`NPOSE`) (None: in
    order); ``offsets`` the body discs' offsets ahead of the rear axle, ``spread`` [m] their
    largest distance from the boxes' pruning point; ``segments`` (G, 4) and their boxes ``grown``
    (x lo, x hi, y lo, y hi) by the segments' reach.  The rule of :meth:`planner.search._road.Road.g_max`.
    """
    n_p, _, n_c = box.shape
    out = np.full(n_p, -floor)
    box_c = np.ascontiguousarray(box, dtype=np.float32)
    pose_c = np.ascontiguousarray(pose, dtype=np.float32)
    rows_c = None if rows is None else np.ascontiguousarray(rows, dtype=np.int64)
    f64 = [np.ascontiguousarray(a, dtype=np.float64) for a in (offsets, segments, *grown)]
    n_g = f64[1].shape[0]
    work = np.empty(5 * chunk)
    near = np.empty(max(n_g, 1), dtype=np.int64)
    fn(n_p, n_c, chunk, _ptr(box_c), None if rows_c is None else _ptr(rows_c), pose_c.shape[1], _ptr(pose_c),
       f64[0].size, _ptr(f64[0]), float(spread), n_g, *(_ptr(a) for a in f64[1:]), float(radius), float(smoothing),
       _ptr(out), _ptr(work), _ptr(near))
    return out
