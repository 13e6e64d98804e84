"""Compiled kernels of the global stage (:mod:`planner.search._rollout`): roll-outs and severity sums.

The global stage rolls out hundreds to thousands of control profiles stretch by stretch and
evaluates the severity of eq. (6) on every (profile, sample, obstacle) triple its pruning leaves.
In numpy an RK4 step of eqs. (7)–(11) costs about the same whatever the number of profiles (the
per-call overhead of some 60 array operations), and the pruning and the severity some 60 array
operations per shape and stretch on arrays of every candidate triple.  CasADi's SX machine mapped
over the profiles is slower still.  So both are C, generated from the formulas written once in
:mod:`planner.model.vehicle` and :mod:`planner.model.severity`:

* **Roll-outs** ``gk_mroll<L>`` (L in :data:`CHUNKS`, :func:`roll_function`): ``L`` chained RK4
  steps (:func:`planner.model.vehicle.rk4_step` of :func:`planner.model.vehicle.dynamics`, i.e.
  :func:`planner.model.vehicle.bicycle_rhs`) of one profile, with the model's derivatives at each
  interval's start and end under its control (the slopes of the stage's cubic Hermite samples),
  CasADi's C code mapped over :data:`BLOCK` profiles and called through ``Function.buffer`` on
  staging arrays bound once per thread (:class:`_Workspace`).  A stretch of any length is a few
  calls (greedy over :data:`CHUNKS`): one library serves every horizon.  Double precision; the
  states agree with numpy's to 1e-14.
* **Severity sums** ``gk_sums<shape>`` (:func:`shape_sums`): the stage's pruning (each path's box
  over a run of samples against each obstacle's support box, then each sample in the obstacle's
  frame) written as one C loop that performs the numpy pruning's single-precision operations one
  for one (the same triples pass, in the same order), and ``cs^2`` of the triples that pass
  (:func:`planner.model.severity.obstacle_severity`, ``squared=True``), a block of 256 at a time: its SX
  graph (:func:`severity_function`) is turned into one loop per instruction over the block
  (:func:`_vector_source`; the compiler vectorises the arithmetic), in single precision like the
  numpy code, with the heading's cosine and sine taken from the samples (numpy's, computed once
  per sample).  The weighted values are added to the (path, obstacle) sums in the triples' order,
  as numpy's ``bincount``.  The terms agree with numpy's to about 1e-6 relative (``expf`` and
  numpy's float32 ``exp`` differ in the last bit now and then) with the same exact zeros, so the
  beam's ties and decisions come out alike (the same best profile and J1* to 1e-8 on the paper
  and stress scenarios).

The libraries are built by :func:`planner.native._build` (CasADi's code generator and ``$CC``, cached
on disk under :func:`planner.native.cache_dir` by the SHA-256 of source and flags: compiled once per
footprint size, then loaded).  Without a C compiler, or with ``kernel="numpy"``,
:func:`global_kernels` returns ``None`` and the stage runs its numpy code.  The C roll-out is bound
by ``sin``, ``cos`` and ``tan`` (12 a step).
"""

from __future__ import annotations

import ctypes
import functools
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from planner import native as _kernel
from planner.codegen import c_operations, vector_operation
from planner.model.severity import SHAPE_ELLIPSE, SHAPE_RECTANGLE, obstacle_severity
from planner.model.vehicle import NU, NX, dynamics, rk4_step

BLOCK = 64
"""Profiles (or triples) per call of a mapped kernel."""
CHUNKS = (16, 4, 1)
"""Chained intervals per roll-out kernel; a stretch of L intervals takes L // 16 + (L % 16) // 4 + L % 4 calls."""
NZ_SEV = 14  # x, y, phi, v, xc, yc, cos, sin, vx, vy, a, b, d, C
NP_ROLL = 3  # wheelbase, steering lag, dt
SHAPES = (SHAPE_ELLIPSE, SHAPE_RECTANGLE)


def roll_function(length: int) -> ca.Function:
    """``length`` RK4 steps of eqs. (7)–(11) of one profile, and the model's derivatives at both ends
    of every interval (see the module docstring)."""
    f = dynamics()
    x0 = ca.SX.sym("x0", NX)
    u = ca.SX.sym("u", NU * length)
    p = ca.SX.sym("p", NP_ROLL)
    par = ca.vertcat(p[0], p[1])
    xs, fa, fb = [], [], []
    x = x0
    for j in range(length):
        uj = u[NU * j: NU * (j + 1)]
        fa.append(f(x, uj, par))
        x = rk4_step(f, x, uj, par, p[2])
        xs.append(x)
        fb.append(f(x, uj, par))
    # one common-subexpression pass over all outputs: an interval's end derivatives share their
    # cos, sin and tan with the next interval's start derivatives (12 instead of 23 per step)
    outs = ca.cse([ca.vertcat(*xs), ca.vertcat(*fa), ca.vertcat(*fb)])
    return ca.Function(f"gk_roll{length}", [x0, u, p], outs)


def severity_function(shape: int, n_points: int) -> ca.Function:
    """``cs^2`` of eq. (6) (:func:`planner.model.severity.obstacle_severity`) of one (sample, obstacle) triple."""
    z = ca.SX.sym("z", NZ_SEV)
    offs = ca.SX.sym("offs", n_points)
    val = obstacle_severity(shape, z[0], z[1], z[2], z[3], [offs[k] for k in range(n_points)],
                            z[4], z[5], z[6], z[7], z[8], z[9], z[10], z[11], z[12], z[13], squared=True)
    return ca.Function(f"gk_sev{shape}", [z, offs], [ca.cse(val)])


_VEC = 256  # triples per block of the vectorised severity (its work arrays stay in the L1 cache)
NPOSE = 6  # a sample's ego pose as stored for the kernels: x, y, heading, speed, cos and sin of the heading


_UNARY, _BINARY = c_operations("f")


def _vector_source(f: ca.Function, name: str) -> str:
    """C of the severity function ``f`` (:func:`severity_function`) on a block of triples, in single
    precision: each of its SX instructions becomes a loop over the block (the compiler vectorises
    the arithmetic), reading each triple's inputs where they are stored (ego pose ``pose[fi]``,
    obstacle pose ``s[oi, ti]``, ``abdc[oi]``), and the cosine and sine of the ego's heading from
    its stored pose (computed once per sample by numpy, not once per triple)."""
    lines = []
    heading: set[int] = set()  # work slots holding the heading input
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        out = f.instruction_output(k)
        arg = f.instruction_input(k)
        if op == ca.OP_OUTPUT:
            lines.append(f"for (i = 0; i < m; ++i) out[i] = w{arg[0]}[i];")
            continue
        if op == ca.OP_INPUT:
            i, nz = arg
            if i == 1:
                expr = f"offs[{nz}]"
            elif nz < 4:
                expr = f"pose[{NPOSE} * fi[i] + {nz}]"
            elif nz < 10:
                expr = f"s[(oi[i] * n_t + ti[i]) * 6 + {nz - 4}]"
            else:
                expr = f"abdc[4 * oi[i] + {nz - 10}]"
        elif op in (ca.OP_COS, ca.OP_SIN) and arg[0] in heading:
            expr = f"pose[{NPOSE} * fi[i] + {4 if op == ca.OP_COS else 5}]"
        elif op == ca.OP_CONST:
            expr = f"(float){f.instruction_constant(k)!r}"
        else:
            expr = vector_operation(f, op, arg, _UNARY, _BINARY)
        heading.discard(out[0])
        if op == ca.OP_INPUT and arg == [0, 2]:
            heading.add(out[0])
        lines.append(f"for (i = 0; i < m; ++i) w{out[0]}[i] = {expr};")
    work = ", ".join(f"w{j}[{_VEC}]" for j in range(f.sz_w()))
    body = "\n  ".join(lines)
    return f"""
static void {name}(int64_t m, const int64_t* fi, const int64_t* oi, const int64_t* ti, int64_t n_t,
    const float* pose, const float* s, const float* abdc, const float* offs, float* out) {{
  float {work};
  int64_t i;
  {body}
}}
"""


# The severity sums of one shape (see :func:`shape_sums`): for each path, each (obstacle, run) pair
# whose boxes overlap the path's box over that run, each sample of the run that lies in the
# obstacle's support box (in its frame) is a triple, in the order (path, pair, sample): the tests
# are the single-precision operations of the numpy pruning one for one, so the same triples pass.
# Their cs^2 is evaluated a block at a time and added to the (path, obstacle) sums times the
# sample's weight, in the triples' order (as numpy's bincount does).
_SUMS_C = """
static void gk_flush{shape}(int64_t nb, const int64_t* bp, const int64_t* bo, const int64_t* bf, const int64_t* bt,
    int64_t n_t, const float* pose, const float* s, const float* abdc, const float* offs, const double* weights,
    int64_t n_o, double* sums) {{
  float val[{vec}];
  int64_t k;
  gk_vsev{shape}(nb, bf, bo, bt, n_t, pose, s, abdc, offs, val);
  for (k = 0; k < nb; ++k) sums[bp[k] * n_o + bo[k]] += (double)val[k] * weights[bt[k]];
}}

int64_t gk_sums{shape}(int64_t n_p, int64_t n_c, const float* box, const float* lo_x, const float* hi_x,
    const float* lo_y, const float* hi_y, int64_t chunk, const int64_t* ti, const int64_t* rows, int64_t n_s,
    int64_t n_t, const float* x, const float* y, const float* s, const float* ra, const float* rb,
    const float* pose, const float* abdc, const float* offs, const double* weights, int64_t n_o, double* sums,
    float* work, int64_t* live) {{
  int64_t bp[{vec}], bo[{vec}], bf[{vec}], bt[{vec}];
  int64_t n = 0, nb = 0, n_live = 0, p, l, j, o, c;
  /* each obstacle's support box over each run (O, C), and the (obstacle, run) pairs that meet the box
     around all paths over that run, obstacle by obstacle (numpy's nonzero order) */
  float* ox_lo = work;
  float* ox_hi = work + n_o * n_c;
  float* oy_lo = work + 2 * n_o * n_c;
  float* oy_hi = work + 3 * n_o * n_c;
  int64_t* live_o = live;
  int64_t* live_c = live + n_o * n_c;
  for (c = 0; c < n_c; ++c) {{
    float alx = INFINITY, ahx = -INFINITY, aly = INFINITY, ahy = -INFINITY;
    for (p = 0; p < n_p; ++p) {{
      const float* bx = box + p * 4 * n_c;
      alx = bx[c] < alx ? bx[c] : alx; ahx = bx[n_c + c] > ahx ? bx[n_c + c] : ahx;
      aly = bx[2 * n_c + c] < aly ? bx[2 * n_c + c] : aly; ahy = bx[3 * n_c + c] > ahy ? bx[3 * n_c + c] : ahy;
    }}
    for (o = 0; o < n_o; ++o) {{
      const int64_t* tc = ti + c * chunk;
      int64_t t0 = o * n_t + tc[0];
      float l0 = lo_x[t0], h0 = hi_x[t0], l1 = lo_y[t0], h1 = hi_y[t0];
      for (j = 1; j < chunk; ++j) {{
        int64_t t = o * n_t + tc[j];
        l0 = lo_x[t] < l0 ? lo_x[t] : l0; h0 = hi_x[t] > h0 ? hi_x[t] : h0;
        l1 = lo_y[t] < l1 ? lo_y[t] : l1; h1 = hi_y[t] > h1 ? hi_y[t] : h1;
      }}
      ox_lo[o * n_c + c] = l0; ox_hi[o * n_c + c] = h0; oy_lo[o * n_c + c] = l1; oy_hi[o * n_c + c] = h1;
      work[4 * n_o * n_c + o * n_c + c] = (alx <= h0 && ahx >= l0 && aly <= h1 && ahy >= l1) ? 1.0f : 0.0f;
    }}
  }}
  for (o = 0; o < n_o; ++o)
    for (c = 0; c < n_c; ++c)
      if (work[4 * n_o * n_c + o * n_c + c] != 0.0f) {{ live_o[n_live] = o; live_c[n_live] = c; ++n_live; }}
  for (p = 0; p < n_p; ++p) {{
    const float* bx = box + p * 4 * n_c;
    int64_t row = rows ? rows[p] : p;
    for (l = 0; l < n_live; ++l) {{
      int64_t o = live_o[l], c = live_c[l], oc = o * n_c + c;
      if (!(bx[c] <= ox_hi[oc] && bx[n_c + c] >= ox_lo[oc] && bx[2 * n_c + c] <= oy_hi[oc]
            && bx[3 * n_c + c] >= oy_lo[oc])) continue;
      for (j = 0; j < chunk; ++j) {{
        int64_t sj = c * chunk + j, tj = ti[sj], f = row * n_s + sj;
        const float* st = s + (o * n_t + tj) * 6;
        float dx = x[f] - st[0], dy = y[f] - st[1];
        float cs = st[2], sn = st[3];
        float u = dx * cs + dy * sn, v = dy * cs - dx * sn;
        if (fabsf(u) <= ra[o] && fabsf(v) <= rb[o]) {{
          bp[nb] = p; bo[nb] = o; bf[nb] = f; bt[nb] = tj;
          ++n;
          if (++nb == {vec}) {{
            gk_flush{shape}(nb, bp, bo, bf, bt, n_t, pose, s, abdc, offs, weights, n_o, sums);
            nb = 0;
          }}
        }}
      }}
    }}
  }}
  if (nb) gk_flush{shape}(nb, bp, bo, bf, bt, n_t, pose, s, abdc, offs, weights, n_o, sums);
  return n;
}}
"""


# The stage's quadrature samples of rolled-out intervals (see :func:`samples`): cubic Hermite
# interpolation of x, y, heading and speed between each interval's ends with the model's slopes
# there, the pruning point ``centre`` ahead of the rear axle, and each interval's box of it.
_SAMPLES_C = """
#include <stdint.h>
#include <math.h>
void gk_samples(int64_t q, int64_t n_l, int64_t m, const double* xs, const double* fa, const double* fb,
    const double* h, double centre, float* x, float* y, float* pose, float* box) {
  int64_t a, j, i, c;
  for (a = 0; a < q; ++a) {
    for (j = 0; j < n_l; ++j) {
      const double* x0 = xs + (a * (n_l + 1) + j) * 5;
      const double* x1 = x0 + 5;
      const double* d0 = fa + (a * n_l + j) * 5;
      const double* d1 = fb + (a * n_l + j) * 5;
      float lx = INFINITY, hx = -INFINITY, ly = INFINITY, hy = -INFINITY;
      for (i = 0; i < m; ++i) {
        int64_t k = (a * n_l + j) * m + i;
        const double* hi = h + 4 * i;
        double v[4];
        for (c = 0; c < 4; ++c) v[c] = hi[0] * x0[c] + hi[1] * d0[c] + hi[2] * x1[c] + hi[3] * d1[c];
        float px = centre == 0.0 ? (float)v[0] : (float)(v[0] + centre * cos(v[2]));
        float py = centre == 0.0 ? (float)v[1] : (float)(v[1] + centre * sin(v[2]));
        x[k] = px; y[k] = py;
        for (c = 0; c < 4; ++c) pose[6 * k + c] = (float)v[c];
        lx = px < lx ? px : lx; hx = px > hx ? px : hx; ly = py < ly ? py : ly; hy = py > hy ? py : hy;
      }
      box[(a * 4 + 0) * n_l + j] = lx; box[(a * 4 + 1) * n_l + j] = hx;
      box[(a * 4 + 2) * n_l + j] = ly; box[(a * 4 + 3) * n_l + j] = hy;
    }
  }
}
"""


def _sums_source(n_points: int) -> str:
    out = _SAMPLES_C
    for shape in SHAPES:
        out += _vector_source(severity_function(shape, n_points), f"gk_vsev{shape}")
        out += _SUMS_C.format(shape=shape, vec=_VEC)
    return out


@dataclass(frozen=True)
class GlobalKernels:
    """The kernels of one footprint size: ``roll[L]`` per chunk length (CasADi externals mapped over
    :data:`BLOCK` profiles), ``sums[shape]`` the pruned severity sums (ctypes, :func:`shape_sums`)."""

    roll: dict[int, ca.Function]
    sums: dict[int, Any]
    samples: Any
    n_points: int


def _load(roll_path: Path, sums_path: Path, n_points: int) -> GlobalKernels:
    lib = ctypes.CDLL(str(sums_path))
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    sums = {}
    for shape in SHAPES:
        fn = getattr(lib, f"gk_sums{shape}")
        fn.restype = i64
        fn.argtypes = [i64, i64, *([ptr] * 5), i64, ptr, ptr, i64, i64, *([ptr] * 9), i64, ptr, ptr, ptr]
        sums[shape] = fn
    smp = lib.gk_samples
    smp.restype = None
    smp.argtypes = [i64, i64, i64, ptr, ptr, ptr, ptr, ctypes.c_double, ptr, ptr, ptr, ptr]
    roll = {c: ca.external(f"gk_mroll{c}", str(roll_path)) for c in CHUNKS}
    return GlobalKernels(roll, sums, smp, n_points)


_lock = threading.Lock()
_loaded: dict[tuple[int, str], GlobalKernels | None] = {}


def global_kernels(n_points: int, kernel: str = "auto", root: str | Path | None = None) -> GlobalKernels | None:
    """The compiled kernels for a footprint of ``n_points`` points, or ``None`` (use numpy).

    ``kernel``: "auto" compiles when a C compiler works (else ``None``), "numpy" (or "sx", the
    planner's setting for no compiled code, :attr:`planner.PlannerOptions.kernel`) always ``None``;
    ``root``: the cache root of :func:`planner.native.cache_dir`.  Built once per process and size
    (a second or two of gcc the first time, then loaded from the disk cache in milliseconds).
    """
    if not _kernel.wants_compiled(kernel, ("auto", "numpy", "sx")):
        return None
    with _lock:
        key = (n_points, str(_kernel.cache_dir(root)))
        if key in _loaded:
            return _loaded[key]
        out: GlobalKernels | None = None
        try:
            folder = _kernel.cache_dir(root)
            roll = [roll_function(c).map(f"gk_mroll{c}", "serial", BLOCK, [2], []) for c in CHUNKS]
            build = functools.partial(_kernel._build, directory=folder, prefix="csplan_gkernel",
                                      what="the global-stage kernels", fallback="numpy")
            roll_path = build(roll)
            # no contraction into fused multiply-adds: the single-precision operations of the numpy code
            sums_path = build([], extra=_sums_source(n_points), flags=("-O3", "-ffp-contract=off"))
            if roll_path is not None and sums_path is not None:
                out = _load(roll_path, sums_path, n_points)
        except Exception as err:  # noqa: BLE001 - a broken library or cache must not stop a plan
            _kernel.log.warning("global-stage kernels not available (%s): using numpy", str(err)[:200])
            out = None
        _loaded[key] = out
        return out


class _Bound:
    """One mapped function bound to staging arrays of ``capacity`` rows (a buffer per block)."""

    def __init__(self, f: ca.Function, capacity: int, row_in: tuple[int, ...], consts: tuple[np.ndarray, ...],
                 row_out: tuple[int, ...]) -> None:
        nb = max(1, -(-capacity // BLOCK))
        self.capacity = nb * BLOCK
        self.ins = [np.zeros((self.capacity, w)) for w in row_in]
        self.outs = [np.zeros((self.capacity, w)) for w in row_out]
        self.triggers: list[Any] = []
        self._keep: list[Any] = []
        for b in range(nb):
            buf, trig = f.buffer()
            rows = slice(b * BLOCK, (b + 1) * BLOCK)
            # argument order: the mapped inputs first, then the constants, as the functions declare them
            views = [memoryview(a) for a in (*(a[rows].reshape(-1) for a in self.ins), *consts)]  # type: ignore[arg-type]
            for i, v in enumerate(views):
                buf.set_arg(i, v)  # type: ignore[call-arg]  # (stub != runtime)
            res = [memoryview(o[rows].reshape(-1)) for o in self.outs]  # type: ignore[arg-type]
            for i, v in enumerate(res):
                buf.set_res(i, v)  # type: ignore[call-arg]
            self._keep.append((buf, views, res))
            self.triggers.append(trig)

    def run(self, n: int) -> None:
        for b in range(-(-n // BLOCK)):
            self.triggers[b]()


class _Workspace:
    """One thread's staging arrays for one set of kernels (grown on demand)."""

    def __init__(self, kernels: GlobalKernels) -> None:
        self.kernels = kernels
        self.p = np.zeros(NP_ROLL)
        self.roll: dict[int, _Bound] = {}

    def roll_call(self, c: int, n: int) -> _Bound:
        got = self.roll.get(c)
        if got is None or got.capacity < n:
            got = self.roll[c] = _Bound(self.kernels.roll[c], max(n, 2 * (got.capacity if got else 0)),
                                        (NX, NU * c), (self.p,), (NX * c, NX * c, NX * c))
        return got


_local = threading.local()


def _workspace(kernels: GlobalKernels) -> _Workspace:
    spaces: dict[int, _Workspace] = getattr(_local, "spaces", None) or {}
    _local.spaces = spaces
    ws = spaces.get(id(kernels))
    if ws is None or ws.kernels is not kernels:
        ws = spaces[id(kernels)] = _Workspace(kernels)
    return ws


def chunks_of(length: int) -> list[int]:
    """The chunk lengths (:data:`CHUNKS`, greedy) that add up to ``length`` intervals."""
    out: list[int] = []
    for c in CHUNKS:
        out += [c] * (length // c)
        length %= c
    return out


def roll(kernels: GlobalKernels, start: np.ndarray, u: np.ndarray, par: tuple[float, float],
         dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RK4 roll-outs of eqs. (7)–(11) from ``start`` (Q, 5) under ``u`` (Q, L, 2), one step per interval of ``dt``.

    Returns the node states (Q, L + 1, 5) and the model's derivatives at the start and at the end of
    every interval under its control, (Q, L, 5) each.
    """
    ws = _workspace(kernels)
    q, n_l = u.shape[:2]
    xs = np.empty((q, n_l + 1, NX))
    fa = np.empty((q, n_l, NX))
    fb = np.empty((q, n_l, NX))
    xs[:, 0] = start
    ws.p[:] = (par[0], par[1], dt)
    pos = 0
    for c in chunks_of(n_l):
        call = ws.roll_call(c, q)
        call.ins[0][:q] = xs[:, pos]
        call.ins[1][:q] = u[:, pos: pos + c].reshape(q, NU * c)
        call.run(q)
        xs[:, pos + 1: pos + c + 1] = call.outs[0][:q].reshape(q, c, NX)
        fa[:, pos: pos + c] = call.outs[1][:q].reshape(q, c, NX)
        fb[:, pos: pos + c] = call.outs[2][:q].reshape(q, c, NX)
        pos += c
    return xs, fa, fb


def _ptr(a: np.ndarray) -> int:
    return int(a.ctypes.data)


def shape_sums(kernels: GlobalKernels, shape: int, box: np.ndarray,
               support: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], chunk: int, ti: np.ndarray,
               rows: np.ndarray | None, x: np.ndarray, y: np.ndarray, pose: np.ndarray, obstacles: np.ndarray,
               half: tuple[np.ndarray, np.ndarray], abdc: np.ndarray, offsets: tuple[float, ...],
               weights: np.ndarray) -> np.ndarray:
    """Quadrature sums (P, O) of ``cs^2`` (eq. 6, :func:`severity_function`) over the pruned triples.

    ``box`` (P, 4, C): each path's box (x lo, x hi, y lo, y hi) over each run of ``chunk``
    consecutive samples, of sample indices ``ti``; ``support``: x lo, x hi, y lo, y hi (O, T) of
    each obstacle's support box at each sample time; ``rows`` (P,) the storage rows of the paths in
    ``x``, ``y`` (R, S) (the pruning points) and ``pose`` (R, S, :data:`NPOSE`), None: in order;
    ``obstacles`` (O, T, 6) the obstacles' poses, ``half`` the support boxes' half sides in their
    frames (O,) each, ``abdc`` (O, 4) extents, fuzziness and C; float32 all; ``weights`` (T,) [s].
    The (obstacle, run) pairs whose boxes meet the box around all paths are tested path by path;
    a triple (path, obstacle, sample of a pair's run that passed) counts where the sample's point
    lies in the obstacle's support box, in the obstacle's frame.
    """
    f32, i64 = np.float32, np.int64
    ti_c = np.ascontiguousarray(ti, dtype=i64)
    rows_c = None if rows is None else np.ascontiguousarray(rows, dtype=i64)
    fl = [np.ascontiguousarray(a, dtype=f32) for a in (box, *support, x, y, obstacles, *half, pose, abdc,
                                                        np.asarray(offsets))]
    w = np.ascontiguousarray(weights, dtype=np.float64)
    n_p, n_c, n_o = box.shape[0], box.shape[2], obstacles.shape[0]
    sums = np.zeros((n_p, n_o))
    work = np.empty(5 * n_o * n_c, dtype=f32)
    live = np.empty(2 * n_o * n_c, dtype=i64)
    kernels.sums[shape](n_p, n_c, *(_ptr(a) for a in fl[:5]), chunk, _ptr(ti_c),
                        None if rows_c is None else _ptr(rows_c), x.shape[1], obstacles.shape[1],
                        *(_ptr(a) for a in fl[5:]), _ptr(w), n_o, _ptr(sums), _ptr(work), _ptr(live))
    return sums


def samples(kernels: GlobalKernels, xs: np.ndarray, fa: np.ndarray, fb: np.ndarray, hermite: np.ndarray,
            centre: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The quadrature samples of roll-outs: node states ``xs`` (Q, L + 1, 5) and derivatives ``fa``,
    ``fb`` (Q, L, 5) at each interval's start and end (:func:`roll`), ``hermite`` (M, 4) the cubic
    Hermite basis at the M samples of an interval (slopes scaled by its length), ``centre`` [m] the
    pruning point ahead of the rear axle.  Returns its positions ``x``, ``y`` (Q, L M), the poses
    (Q, L M, :data:`NPOSE`) with x, y, heading and speed filled (the cosine and sine are the
    caller's), and each interval's box of the pruning points (Q, 4, L), float32 all."""
    q, n_l = fa.shape[:2]
    m = hermite.shape[0]
    x = np.empty((q, n_l * m), dtype=np.float32)
    y = np.empty((q, n_l * m), dtype=np.float32)
    pose = np.empty((q, n_l * m, NPOSE), dtype=np.float32)
    box = np.empty((q, 4, n_l), dtype=np.float32)
    arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in (xs, fa, fb, hermite)]
    kernels.samples(q, n_l, m, *(_ptr(a) for a in arrays), float(centre), _ptr(x), _ptr(y), _ptr(pose), _ptr(box))
    return x, y, pose, box
