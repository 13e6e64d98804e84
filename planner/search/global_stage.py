"""The global stage of level 1: thousands of control profiles rolled out and scored before any local solve.

J1 of eq. (12) has one local minimum per manoeuvre class, and a gap that only a sharp, well-timed
steering profile threads is a narrow basin a handful of seeds can miss.  This stage evaluates a
large structured set of feasible control profiles at once and keeps the best few of each distinct
manoeuvre class (:mod:`planner.formulation.manoeuvre`) for the local solver to refine:

* **Profiles** (controls ``(N, 2)``, piecewise constant per control interval of the scenario's
  horizon): on each of ``beam_segments`` stretches of the horizon the steering command is one of
  ``beam_levels`` fractions (evenly spread from full right to full left) of its admissible range,
  under zero acceleration, full braking and full acceleration (:func:`beam_search`); and the
  manoeuvre seeds of :mod:`planner.search.seeds`.  Every profile respects the bounds of eq. (13) and the
  lateral-acceleration limit: on each control interval the steering command is capped at
  ``atan(a_lat L / v^2)`` for the largest speed from there on (:func:`_steering_caps`), and since
  the steering state of eq. (11) is a running average of past commands (and of ``delta_0``), it
  stays within that cap too; a braking profile may steer harder as it slows.  Braking stops at v = 0.
* **Rollout**: eqs. (7)–(11) (:func:`planner.model.vehicle.bicycle_rhs`, one RK4 step per control
  interval, :func:`planner.model.vehicle.rk4_step`) over blocks of profiles, compiled C (below) or
  vectorised over the profiles in numpy.  The dynamic
  programming of :func:`beam_search` rolls out one stretch per partial path (children share their
  parent's roll-out and J1 so far); the seeds, extra profiles and the polish's neighbours are
  rolled out whole.
* **J1 of eq. (12)**: the trapezoidal rule on M samples per control interval, M chosen like the
  planner's quadrature (samples at most ``sample_spacing`` of travel apart and at least
  ``samples_per_feature`` across the narrowest obstacle: no tunnelling).  States between the RK4
  nodes come from cubic Hermite interpolation with the model's derivatives at the nodes (error
  O(h^4), millimetres).  The integrand is :func:`planner.model.severity.obstacle_severity` on numpy,
  evaluated only on (profile, sample, obstacle) triples that an exact bounding box of the
  obstacle's support (where its shape value exceeds 1e-16, grown by the footprint) does not rule
  out; a first test of each obstacle against the box around all profiles at each sample time
  skips whole time slices, so the cost grows with the obstacles actually near the paths.  All
  obstacles are tested and evaluated in one vectorised pass (:func:`_severity_sums`), and each
  (path, obstacle) term is kept apart: J1 is their sum.
* **The drivable area** (``Scenario.drivable_area``, :class:`_Road`): every partial path of the
  dynamic programming, seed, extra profile and polish neighbour is tested at the same quadrature
  samples with the planner's own road constraint (``g <= 0`` per body disc,
  :func:`planner.model.drivable.disc_constraint_of`, pruned to the boundary segments near each
  interval's box).  A partial path that leaves the road is dropped from the beam (no continuation
  of it is an answer, and the room goes to paths that keep it), the polish moves only to
  road-keeping neighbours, and the ranking puts every road-keeping profile first
  (:func:`_road_rank`): the stage returns road-keeping profiles of the best classes
  (:attr:`Profile.keeps_road`), and only where none keeps the road the least bad ones.  A filter,
  not a penalty on J1: an off-road profile is no answer however low its J1, and a local solve
  started off the road seldom finds its way back (``g`` cannot tell inside from far outside).
* **Reuse between calls** (:class:`StageCache`, optional): everything but the obstacles' terms
  depends on the ego, the horizon and the options only.  A cache passed to successive calls keeps
  the partial paths of the dynamic programming (named by their choices), the other profiles (by
  their controls), their samples and their term per obstacle (by :func:`obstacle_key`), and the
  seeds' tracking runs; a re-plan after a drag re-evaluates only the moved obstacle's terms and
  the paths it has not seen, and redoes every decision of the search from those numbers, so it
  returns exactly what a call without the cache returns.  The beam's survivors depend only on
  the paths and their J1, not on the order they were found in (ties and the random half are
  decided by a fixed hash of each path's code), so a small change keeps most of the same paths.
* **Compiled kernels** (:mod:`planner.search.global_kernel`, ``GlobalStageOptions.kernel="auto"``, when
  a C compiler works): the roll-outs (RK4 chained in C over chunks of intervals, with the Hermite
  samples, their pruning points and boxes) and the severity sums (the pruning's tests and ``cs^2``
  of eq. (6) in single precision like the numpy code, the same triples in the same order, the
  weighted values added in that order), both generated from the formulas above.  numpy pays some
  60 array operations per RK4 step and per pruning pass whatever the batch, which made the
  roll-outs of a handful of profiles cost as much as those of hundreds; in C the work follows the
  batch.  The numpy code stays (``kernel="numpy"``, or no compiler): the terms agree to about
  1e-6 relative with the same exact zeros, so both give the same best profile (J1* to 1e-8 on the
  paper and stress scenarios; with ``kernel="numpy"`` the stage is bit for bit the numpy-only
  one).  Measured on the shared, loaded 2-core machine (CPU-time medians of 9, the numpy-only stage
  and this one alternating in one process), cold: scenario 1 36 -> 22 ms, scenario 2 37 -> 22 ms,
  gap_chicane 70 -> 47 ms, dense_60 69 -> 44 ms, crossing_groups 92 -> 53 ms, oncoming_gap
  91 -> 52 ms; a re-plan with the cache after a 1 m move: 23 -> 14, 18 -> 12, 70 -> 51, 56 -> 31,
  89 -> 52, 80 -> 46 ms.  The seeds' tracking runs (:func:`planner.search.seeds.track_offsets`, 4-5 ms
  in numpy) and the manoeuvre classes' closest approaches (:func:`planner.formulation.manoeuvre.class_codes`,
  2-3 ms on scenario 1, 12-15 ms cold on dense_60) are compiled C too (0.2 ms and 1-3 ms); what
  remains is mostly numpy bookkeeping: the beam's per-interval steering commands, the cached
  terms' gathers, :func:`_feasible` and the polish (1-5 ms each).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from planner.formulation.evaluate import (
    footprint_of,
    obstacle_geometry,
    obstacle_samples,
    relevant_obstacles,
    shape_code,
)
from planner.formulation.manoeuvre import ClassCodes, Manoeuvre, class_codes, obstacle_poses
from planner.formulation.problem import initial_state, trapezoid_weights
from planner.model.drivable import (
    FLOOR,
    DrivableArea,
    disc_centres_of,
    drivable_constraints,
    segment_reach,
    segment_term_of,
    smooth_max_of,
)
from planner.model.scenario import Obstacle, Scenario
from planner.model.severity import obstacle_severity
from planner.model.vehicle import NU, NX, lateral_steering_cap, rk4_step, stacked_rhs
from planner.options import GlobalStageOptions
from planner.search import global_kernel as _gk
from planner.search.seeds import Seed, make_seeds, seed_runs, track_offsets

# exp(-(e/d)^4) < 1e-8 once e > d * (ln 1e8)^(1/4): there cs^2 < 1e-16 C^2 V_r^2, nothing J1 can see
PRUNE_REACH = float(np.log(1e8) ** 0.25)


@dataclass(frozen=True)
class Profile:
    """One evaluated control profile.

    ``controls`` (N, 2): acceleration [m/s^2] and steering command [rad] per control interval;
    ``states`` (N + 1, 5) at the interval boundaries; ``J1`` of eq. (12) by the stage's quadrature
    [C^2 m^2/s]; ``manoeuvre`` its class; ``source`` the family it came from.
    """

    controls: np.ndarray
    states: np.ndarray
    J1: float
    manoeuvre: Manoeuvre
    source: str
    keeps_road: bool = True
    """Whether its roll-out keeps the scenario's drivable area (:class:`_Road`; always without one)."""


@dataclass(frozen=True)
class GlobalStageResult:
    """``best``: at most ``keep_per_class`` profiles per class, lowest J1 first.

    ``profiles_evaluated``: profiles scored; ``seconds``: wall time of the stage; ``substeps``: M,
    the quadrature samples per control interval; ``classes``: distinct classes among the
    classified profiles.
    """

    best: list[Profile]
    profiles_evaluated: int
    seconds: float
    substeps: int
    classes: int
    nodes: int = 0
    """Partial paths (one stretch each) the dynamic programming rolled out and scored."""
    reused: int = 0
    """Of those, the partial paths taken from the :class:`StageCache` (not rolled out again)."""


# --------------------------------------------------------------------------- quadrature


def quadrature_substeps(scenario: Scenario, obstacles: list[Obstacle], options: GlobalStageOptions) -> int:
    """M samples per control interval: :func:`planner.formulation.evaluate.quadrature_substeps` (the one rule of
    every transcription: relative travel of the ego and each obstacle against its width) with ``options``."""
    from planner.formulation.evaluate import quadrature_substeps as rule

    return rule(scenario, obstacles, options.sample_spacing, options.samples_per_feature, options.max_substeps).m


ObstacleKey = tuple[object, ...]


def obstacle_key(scenario: Scenario, obstacle: Obstacle) -> ObstacleKey:
    """Everything of ``obstacle`` that its term of J1 (eq. 12) and its manoeuvre side depend on.

    Shape, extents, fuzziness, motion and its severity constant C; not its id (two obstacles
    that differ only in their ids contribute alike).
    """
    traj = None if obstacle.trajectory is None else tuple(tuple(p) for p in obstacle.trajectory)
    return (obstacle.shape, tuple(obstacle.position), obstacle.heading, obstacle.speed, traj, obstacle.length,
            obstacle.width, obstacle.fuzziness, scenario.severity_value(obstacle))


@dataclass(frozen=True)
class _ObstacleData:
    """One obstacle at the stage's quadrature samples: its poses and its support box (pruning)."""

    shape: int
    a: float
    b: float
    d: float
    c: float
    ra: float  # half extents of the support box in the obstacle's frame (grown by the footprint's spread)
    rb: float
    s: np.ndarray  # (T, 6) float32: x, y, cos, sin of the heading, vx, vy at the T sample times
    hx: np.ndarray  # (T,) float32 world-axis half extents of the rotated support box
    hy: np.ndarray


def _obstacle_data(scenario: Scenario, obstacle: Obstacle, t: np.ndarray, reach_fp: float) -> _ObstacleData:
    g = obstacle_geometry(obstacle, footprint_of(scenario.ego))
    ra = g.a * (1.0 + PRUNE_REACH * g.d) + reach_fp
    rb = g.b * (1.0 + PRUNE_REACH * g.d) + reach_fp
    s = obstacle_samples(obstacle, t)
    hx = np.abs(s[:, 2]) * ra + np.abs(s[:, 3]) * rb
    hy = np.abs(s[:, 3]) * ra + np.abs(s[:, 2]) * rb
    return _ObstacleData(shape_code(obstacle), g.a, g.b, g.d, scenario.severity_value(obstacle), ra, rb,
                         s.astype(np.float32), hx.astype(np.float32), hy.astype(np.float32))


class _ObstacleTable:
    """The obstacles of one call stacked for :func:`_severity_sums` (O obstacles)."""

    def __init__(self, items: list[_ObstacleData], n_t: int) -> None:
        self.items = items
        self.n = len(items)
        f32 = np.float32
        self.shape = np.array([it.shape for it in items], dtype=np.int8)
        self.a = np.array([it.a for it in items], dtype=f32)
        self.b = np.array([it.b for it in items], dtype=f32)
        self.d = np.array([it.d for it in items], dtype=f32)
        self.c = np.array([it.c for it in items], dtype=f32)
        self.abdc = np.stack([self.a, self.b, self.d, self.c], axis=1) if items else np.zeros((0, 4), dtype=f32)
        self.ra = np.array([it.ra for it in items], dtype=f32) + f32(0.01)  # the 1 cm margin of the fine test
        self.rb = np.array([it.rb for it in items], dtype=f32) + f32(0.01)
        self.s = np.stack([it.s for it in items]) if items else np.zeros((0, n_t, 6), dtype=f32)
        hx = np.stack([it.hx for it in items]) if items else np.zeros((0, n_t), dtype=f32)
        hy = np.stack([it.hy for it in items]) if items else np.zeros((0, n_t), dtype=f32)
        self.lo_x, self.hi_x = self.s[..., 0] - hx, self.s[..., 0] + hx  # (O, T) world box of the support
        self.lo_y, self.hi_y = self.s[..., 1] - hy, self.s[..., 1] + hy
        self._groups: list[tuple[int, np.ndarray, _ObstacleTable]] | None = None
        self._subsets: dict[bytes, _ObstacleTable] = {}

    def subset(self, which: np.ndarray) -> _ObstacleTable:
        """The table of the obstacles ``which`` (made once per index set: a re-plan asks for the
        moved obstacle's at every stretch)."""
        key = np.asarray(which, dtype=np.int64).tobytes()
        got = self._subsets.get(key)
        if got is None:
            got = self._subsets[key] = _ObstacleTable([self.items[int(i)] for i in which], self.s.shape[1])
        return got

    def by_shape(self) -> list[tuple[int, np.ndarray, _ObstacleTable]]:
        """(shape code, obstacle indices, their table) per shape present (built once)."""
        if self._groups is None:
            codes = np.unique(self.shape)
            self._groups = [(int(c), np.flatnonzero(self.shape == c), self) for c in codes] if codes.size == 1 else [
                (int(c), idx, self.subset(idx)) for c in codes for idx in [np.flatnonzero(self.shape == c)]]
        return self._groups


@dataclass(frozen=True)
class _Samples:
    """Ego samples prepared for :func:`_severity_sums`: P paths at S sample times (single precision).

    ``x``, ``y`` (R, S): the middle of the footprint points (where the pruning boxes are tested);
    ``p`` (R, S, 6): x, y, heading and speed of the rear axle, cos and sin of the heading; ``box``
    (P, 4, C): the bounding box (x lo, x hi, y lo, y hi) of each path's run of ``chunk`` samples;
    ``rows`` (P,): the rows of x, y, p that are the paths (None: all R, in order), so a table's
    samples need no copy.
    """

    x: np.ndarray
    y: np.ndarray
    p: np.ndarray
    box: np.ndarray
    rows: np.ndarray | None = None


def _prepare(xs: np.ndarray, centre: float, chunk: int) -> _Samples:
    """:class:`_Samples` of states ``xs`` (P, S, >=4), the pruning point ``centre`` [m] ahead of the rear axle."""
    if centre == 0.0:
        x, y = xs[..., 0].astype(np.float32), xs[..., 1].astype(np.float32)
    else:
        x = (xs[..., 0] + centre * np.cos(xs[..., 2])).astype(np.float32)
        y = (xs[..., 1] + centre * np.sin(xs[..., 2])).astype(np.float32)
    n_p, n_s = x.shape
    xr, yr = x.reshape(n_p, n_s // chunk, chunk), y.reshape(n_p, n_s // chunk, chunk)
    box = np.stack([_runs(np.minimum, xr), _runs(np.maximum, xr), _runs(np.minimum, yr), _runs(np.maximum, yr)], axis=1)
    p = np.empty((n_p, n_s, _gk.NPOSE), dtype=np.float32)
    p[..., :4] = xs[..., :4]
    _heading_trig(p)
    return _Samples(x, y, p, box)


def _heading_trig(p: np.ndarray) -> None:
    """Columns 4 and 5 of the poses ``p`` (..., 6): the cosine and sine of the heading (column 2),
    numpy's single precision (the severity kernels use them)."""
    heading = np.ascontiguousarray(p[..., 2])  # (numpy's trigonometry is several times slower on strided arrays)
    p[..., 4] = np.cos(heading)
    p[..., 5] = np.sin(heading)


def _runs(op: np.ufunc, a: np.ndarray) -> np.ndarray:
    """``op`` (np.minimum or np.maximum) reduced over the short last axis of ``a``, one slice at a time
    (numpy's reduction along a short contiguous axis is tens of times slower)."""
    out = a[..., 0].copy()
    for j in range(1, a.shape[-1]):
        op(out, a[..., j], out=out)
    return out


def _severity_sums(
    tab: _ObstacleTable, smp: _Samples, ti: np.ndarray, weights: np.ndarray, chunk: int, offsets: tuple[float, ...],
    kernels: _gk.GlobalKernels | None = None,
) -> np.ndarray:
    """Quadrature sums ``sum_j weights_j cs_i^2(sample j)`` per path and obstacle, shape (P, O).

    ``smp``: P paths at the sample times of indices ``ti`` (S,), ``weights`` (T,) [s] of all
    samples.  The integrand is :func:`planner.model.severity.obstacle_severity` (``cs_i^2`` of eq. 6).
    Pruning in three levels, all obstacles at once: each run of ``chunk`` consecutive samples of
    a path (S a multiple of it) is boxed, the box around all paths is tested against each
    obstacle's support box over those times (where its shape value exceeds 1e-16, grown by the
    footprint), then each path's box, and only the samples of runs that pass are tested one by one
    in the obstacle's frame.  The tests run in single precision with a 1 cm margin, and so does the
    severity of the pairs that pass (positions within 10 um, relative errors of 1e-6, far below
    the quadrature's); the sums are double.  Each (path, obstacle) sum depends on that path and
    that obstacle only, never on the rest of the batch.  With ``kernels``, each shape's pruning,
    severity and sums are one compiled call (:func:`planner.search.global_kernel.shape_sums`: the same
    tests and the same single-precision severity, up to rounding in ``exp``), else numpy.
    """
    n_p, n_o = smp.box.shape[0], tab.n
    groups = tab.by_shape() if n_o and n_p else []
    if len(groups) == 1:
        return _shape_sums(groups[0][0], tab, smp, ti, weights, chunk, offsets, kernels)
    out = np.zeros((n_p, n_o))
    for code, idx, sub in groups:
        out[:, idx] = _shape_sums(code, sub, smp, ti, weights, chunk, offsets, kernels)
    return out


def _shape_sums(
    code: int, tab: _ObstacleTable, smp: _Samples, ti: np.ndarray, weights: np.ndarray, chunk: int,
    offsets: tuple[float, ...], kernels: _gk.GlobalKernels | None = None,
) -> np.ndarray:
    """:func:`_severity_sums` for obstacles of one shape ``code``."""
    n_p, n_c = smp.box.shape[0], smp.box.shape[2]
    n_o = tab.n
    if kernels is not None:  # the same triples, in the same order, in one compiled loop
        return _gk.shape_sums(kernels, code, smp.box, (tab.lo_x, tab.hi_x, tab.lo_y, tab.hi_y), chunk, ti, smp.rows,
                              smp.x, smp.y, smp.p, tab.s, (tab.ra, tab.rb), tab.abdc, offsets, weights)
    bx_lo, bx_hi, by_lo, by_hi = (smp.box[:, i] for i in range(4))  # (P, C) box of each run of each path
    ox_lo = _runs(np.minimum, tab.lo_x[:, ti].reshape(n_o, n_c, chunk))  # (O, C) support box over each run
    ox_hi = _runs(np.maximum, tab.hi_x[:, ti].reshape(n_o, n_c, chunk))
    oy_lo = _runs(np.minimum, tab.lo_y[:, ti].reshape(n_o, n_c, chunk))
    oy_hi = _runs(np.maximum, tab.hi_y[:, ti].reshape(n_o, n_c, chunk))
    live_o, live_c = np.nonzero((bx_lo.min(axis=0) <= ox_hi) & (bx_hi.max(axis=0) >= ox_lo)
                                & (by_lo.min(axis=0) <= oy_hi) & (by_hi.max(axis=0) >= oy_lo))
    if live_o.size == 0:
        return np.zeros((n_p, n_o))
    pi, oi, tj, q, r = _triples_numpy(tab, smp, ti, chunk, (live_o, live_c), (ox_lo, ox_hi, oy_lo, oy_hi))
    if pi.size == 0:
        return np.zeros((n_p, n_o))
    val = obstacle_severity(
        code, r[:, 0], r[:, 1], r[:, 2], r[:, 3], offsets,
        q[:, 0], q[:, 1], q[:, 2], q[:, 3], q[:, 4], q[:, 5], tab.a[oi], tab.b[oi], tab.d[oi], tab.c[oi], squared=True,
    )
    sums = np.bincount(pi * n_o + oi, weights=val * weights[tj], minlength=n_p * n_o)
    return sums.reshape(n_p, n_o)


def _triples_numpy(
    tab: _ObstacleTable, smp: _Samples, ti: np.ndarray, chunk: int, live: tuple[np.ndarray, np.ndarray],
    obox: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The triples of :func:`_shape_sums` in numpy (compiled: :func:`planner.search.global_kernel.shape_sums`):
    path, obstacle and time index of each, the obstacle's pose (K, 6) and the ego's (K, 4) there."""
    live_o, live_c = live
    ox_lo, ox_hi, oy_lo, oy_hi = obox
    bx_lo, bx_hi, by_lo, by_hi = (smp.box[:, i] for i in range(4))
    empty = np.empty(0, dtype=np.int64)
    hit = ((bx_lo[:, live_c] <= ox_hi[live_o, live_c]) & (bx_hi[:, live_c] >= ox_lo[live_o, live_c])
           & (by_lo[:, live_c] <= oy_hi[live_o, live_c]) & (by_hi[:, live_c] >= oy_lo[live_o, live_c]))
    pq, pl = np.nonzero(hit)
    if pq.size == 0:
        return empty, empty, empty, np.empty((0, 6), dtype=np.float32), np.empty((0, 4), dtype=np.float32)
    n_s, n_t = smp.x.shape[1], tab.s.shape[1]
    pi = np.repeat(pq, chunk)
    oi = np.repeat(live_o[pl], chunk)
    sj = (live_c[pl][:, None] * chunk + np.arange(chunk)).reshape(-1)
    tj = ti[sj]
    flat = (pi if smp.rows is None else smp.rows[pi]) * n_s + sj  # flat sample index (rows of the storage)
    st = tab.s.reshape(-1, 6).take(oi * n_t + tj, axis=0)  # (K, 6)
    dx = smp.x.reshape(-1).take(flat) - st[:, 0]
    dy = smp.y.reshape(-1).take(flat) - st[:, 1]
    cs, sn = st[:, 2], st[:, 3]
    keep = np.flatnonzero((np.abs(dx * cs + dy * sn) <= tab.ra[oi]) & (np.abs(dy * cs - dx * sn) <= tab.rb[oi]))
    if keep.size == 0:
        return empty, empty, empty, np.empty((0, 6), dtype=np.float32), np.empty((0, 4), dtype=np.float32)
    pi, oi, tj, st = pi[keep], oi[keep], tj[keep], st.take(keep, axis=0)
    return pi, oi, tj, st, smp.p.reshape(-1, _gk.NPOSE).take(flat[keep], axis=0)[:, :4]


class _Roller:
    """Rolls batches of paths over stretches of control intervals and integrates J1 there.

    One RK4 step of eqs. (7)–(11) per control interval (vectorised over the batch), cubic Hermite
    states at the M quadrature samples of each interval, the trapezoidal rule of eq. (12).
    """

    def __init__(self, scenario: Scenario, obstacles: list[Obstacle], substeps: int,
                 memo: tuple[list[ObstacleKey], dict[ObstacleKey, _ObstacleData]] | None = None,
                 kernels: _gk.GlobalKernels | None = None) -> None:
        """``memo``: the obstacles' keys and a store of their poses at the samples by key (a
        :class:`StageCache`'s), looked up before they are computed and filled after."""
        ego, hz = scenario.ego, scenario.horizon
        self.kernels = kernels
        self.n, self.m, self.dt = hz.steps, substeps, hz.dt
        self.hs = hz.dt / substeps
        fp = footprint_of(ego)
        self.offsets = tuple(float(o) for o in fp.offsets)
        # the pruning test is made at the middle of the footprint points, grown by their spread
        self.centre = 0.5 * (min(self.offsets) + max(self.offsets))
        self.reach_fp = 0.5 * (max(self.offsets) - min(self.offsets))
        self.t = np.linspace(0.0, hz.duration, self.n * substeps + 1)
        if memo is None:
            data = [_obstacle_data(scenario, o, self.t, self.reach_fp) for o in obstacles]
        else:
            keys, store = memo
            data = []
            for o, k in zip(obstacles, keys, strict=True):
                if k not in store:
                    store[k] = _obstacle_data(scenario, o, self.t, self.reach_fp)
                data.append(store[k])
        self.table = _ObstacleTable(data, self.t.size)
        self.par = (float(ego.wheelbase), float(ego.steering_lag))
        self.x0 = initial_state(ego)  # eq. (14)
        # eq. (12) by the trapezoidal rule over all N M + 1 samples (planner.formulation.problem), times the sample step
        self.weights = trapezoid_weights(self.n * substeps + 1) * self.hs
        th = np.arange(1, substeps + 1) / substeps  # sample positions inside an interval (its end included)
        # cubic Hermite basis (m, 4) for (start, dt * start slope, end, dt * end slope)
        self.hermite = np.stack([2 * th**3 - 3 * th**2 + 1, (th**3 - 2 * th**2 + th) * hz.dt,
                                 -2 * th**3 + 3 * th**2, (th**3 - th**2) * hz.dt], axis=1)
        self.start_terms = self.sums(_prepare(self.x0[None, None, :], self.centre, 1), np.array([0]), 1)[0]  # (O,)
        self.j1_start = float(self.start_terms.sum())

    def sums(self, smp: _Samples, ti: np.ndarray, chunk: int, table: _ObstacleTable | None = None) -> np.ndarray:
        """(P, O) terms of J1 per path and obstacle of ``table`` (default: all) at samples ``ti``."""
        return _severity_sums(self.table if table is None else table, smp, ti, self.weights, chunk, self.offsets,
                              self.kernels)

    def rollout(self, start: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Node states (Q, L + 1, 5) from ``start`` (Q, 5) under controls ``u`` (Q, L, 2), and the
        quadrature samples (x, y, heading, speed) inside the L intervals (Q, L M, 4), from cubic Hermite interpolation
        with the model's derivatives at the nodes under each interval's control.

        Compiled (:func:`planner.search.global_kernel.roll`) when the roller has kernels, else numpy
        (:meth:`rollout_numpy`); the two agree to rounding."""
        if self.kernels is None:
            return self.rollout_numpy(start, u)
        q, n_l = u.shape[:2]
        xs, fa, fb = _gk.roll(self.kernels, start, u, self.par, self.dt)
        ends = np.empty((4, q, n_l, 4))  # start, start slope, end, end slope of each interval
        ends[0], ends[1], ends[2], ends[3] = xs[:, :-1, :4], fa[..., :4], xs[:, 1:, :4], fb[..., :4]
        samples = (self.hermite @ ends.reshape(4, -1)).reshape(self.m, q, n_l, 4)  # one matrix product
        return xs, np.ascontiguousarray(samples.transpose(1, 2, 0, 3)).reshape(q, n_l * self.m, 4)

    def prepared(self, start: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, _Samples]:
        """Node states (Q, L + 1, 5) and the :class:`_Samples` (:func:`_prepare`) of :meth:`rollout`;
        compiled, the samples are made in one call (:func:`planner.search.global_kernel.samples`)."""
        if self.kernels is None:
            xs, smp = self.rollout_numpy(start, u)
            return xs, _prepare(smp, self.centre, self.m)
        xs, fa, fb = _gk.roll(self.kernels, start, u, self.par, self.dt)
        x, y, p, box = _gk.samples(self.kernels, xs, fa, fb, self.hermite, self.centre)
        _heading_trig(p)
        return xs, _Samples(x, y, p, box)

    def rollout_numpy(self, start: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`rollout` in numpy: each RK4 step vectorised over the profiles."""
        q, n_l = u.shape[:2]
        xs = np.empty((n_l + 1, NX, q))  # step-major while rolling out: each step's states contiguous
        fa = np.empty((n_l, NX, q))
        xs[0] = start.T
        uk = np.ascontiguousarray(u.transpose(1, 2, 0))  # (L, 2, Q)
        first: list[np.ndarray] = []

        def f(z: np.ndarray, c: np.ndarray, p: tuple[float, float]) -> np.ndarray:
            out = stacked_rhs(z, c, p)
            if not first:
                first.append(out)  # RK4's first stage: the derivative at the node under this control
            return out

        for j in range(n_l):
            first.clear()
            xs[j + 1] = rk4_step(f, xs[j], uk[j], self.par, self.dt)
            fa[j] = first[0]
        fb = stacked_rhs(xs[1:].transpose(1, 0, 2), uk.transpose(1, 0, 2), self.par)  # (5, L, Q)
        ends = np.stack([xs[:-1, :4], fa[:, :4], xs[1:, :4], fb[:4].transpose(1, 0, 2)], axis=1)  # (L, 4, 4, Q)
        samples = np.tensordot(self.hermite, ends, axes=([1], [1]))  # (M, L, 4, Q)
        return (np.ascontiguousarray(xs.transpose(2, 0, 1)),
                np.ascontiguousarray(samples.transpose(3, 1, 0, 2)).reshape(q, n_l * self.m, 4))


# --------------------------------------------------------------------------- the drivable area


class _Road:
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
    """

    def __init__(self, area: DrivableArea, centre: float) -> None:
        self.area = area
        segs = np.asarray(area.segments, dtype=float).reshape(-1, 4)
        self.segments = segs
        self.offsets = np.asarray(area.offsets, dtype=float)
        self.grow = segment_reach(area.radius, area.smoothing, len(segs))
        self.spread = float(np.max(np.abs(self.offsets - centre), initial=0.0)) + 1e-3  # (+ float32 rounding)
        self.key = (segs.tobytes(), self.offsets.tobytes(), float(area.radius), float(area.smoothing), centre)
        """What :meth:`g_max` depends on besides the paths (the cache keeps its results by it)."""
        self.lo_x = np.minimum(segs[:, 0], segs[:, 2]) - self.grow
        self.hi_x = np.maximum(segs[:, 0], segs[:, 2]) + self.grow
        self.lo_y = np.minimum(segs[:, 1], segs[:, 3]) - self.grow
        self.hi_y = np.maximum(segs[:, 1], segs[:, 3]) + self.grow

    @staticmethod
    def of(scenario: Scenario, centre: float) -> _Road | None:
        """The road of ``scenario`` (None without a drivable area or without a boundary in reach)."""
        area = drivable_constraints(scenario)
        return None if area is None or not len(area.segments) else _Road(area, centre)

    def g_max(self, smp: _Samples, chunk: int) -> np.ndarray:
        """(P,) the largest ``g`` [m] over the body discs at every sample of ``smp`` (-FLOOR where
        no segment is near): <= 0 keeps the road.

        Disc by disc, vectorised over the (run, segment) pairs whose boxes meet (the run's box of
        that disc's centres, the segment's grown by ``radius`` and the margin): each pair's terms
        (:func:`planner.model.drivable.segment_term_of`) at the run's samples, summed per sample over the
        run's segments, then :func:`planner.model.drivable.smooth_max_of`."""
        n_p, _, n_c = smp.box.shape
        out = np.full(n_p, -FLOOR)
        if n_p == 0 or not len(self.segments):
            return out
        # first the paths whose severity pruning boxes (free: :func:`_prepare` made them), grown by the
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


# --------------------------------------------------------------------------- profiles


def _steering_caps(scenario: Scenario, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Admissible steering command range (lo, hi), each (..., N), per control interval of profiles
    with the speeds ``speeds`` (..., N + 1) [m/s] at the nodes.

    Eq. (13) bounds, tightened so that ``|v^2 tan(delta) / L|`` stays within the lateral limit: on
    interval k the cap is ``atan(a_lat L / v_k^2)`` for the largest speed ``v_k`` of that interval
    (the speed is monotone on it), and then the least of the caps from k to the end.  That suffix
    minimum never decreases along the horizon, and the steering state of eq. (11) is a running
    average of past commands (and of ``delta_0``), so it stays within the cap of every later
    interval too.  A braking profile may thus steer harder as it slows (the sharp, late turn that
    threads a gap or reaches a softer obstacle), where one cap for the profile's largest speed
    would forbid it; an accelerating one keeps the cap of its final speed.  These are caps on the
    steering *state*; :func:`_command_range` gives the commands that keep it within them.
    """
    ego = scenario.ego
    speeds = np.asarray(speeds, dtype=float)
    shape = speeds.shape[:-1] + (speeds.shape[-1] - 1,)
    lo = np.full(shape, float(ego.steering_limits[0]))
    hi = np.full(shape, float(ego.steering_limits[1]))
    if ego.lateral_accel_limit is not None:
        vmax = np.maximum(speeds[..., :-1], speeds[..., 1:])
        cap = lateral_steering_cap(ego.lateral_accel_limit, np.maximum(vmax, 1e-3), ego.wheelbase) * 0.999
        cap = np.flip(np.minimum.accumulate(np.flip(cap, axis=-1), axis=-1), axis=-1)
        lo, hi = np.maximum(lo, -cap), np.minimum(hi, cap)
    return lo, hi


def _command_range(scenario: Scenario, steering: np.ndarray, lo: np.ndarray,
                   hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steering commands (cmin, cmax) for one control interval from the steering state ``steering``
    that keep the state within its caps ``[lo, hi]`` (:func:`_steering_caps`) and eq. (13).

    Under a constant command ``c`` eq. (11) gives ``delta(t) = c + (delta_k - c) exp(-t / Delta T)``,
    monotone between ``delta_k`` and ``c``: the state stays within the caps on the whole interval
    when it is within them at its end, ``c + (delta_k - c) e <= hi`` with ``e = exp(-h / Delta T)``.
    So a command may exceed the cap while the wheels are still turning (a driver steering hard into
    a late turn), which a cap on the command itself would forbid.  (A state already beyond a cap,
    e.g. ``delta_0``, gets the commands that bring it back fastest.)
    """
    ego, h = scenario.ego, scenario.horizon.dt
    e = math.exp(-h / ego.steering_lag)
    s_lo, s_hi = float(ego.steering_limits[0]), float(ego.steering_limits[1])
    # np.clip's numbers by np.minimum(np.maximum()), at half its cost (this runs once per interval)
    cmax = np.minimum(np.maximum((hi - steering * e) / (1.0 - e), s_lo), s_hi)
    cmin = np.minimum(np.maximum((lo - steering * e) / (1.0 - e), s_lo), cmax)
    return cmin, cmax


def _lag_step(scenario: Scenario, steering: np.ndarray, command: np.ndarray) -> np.ndarray:
    """The steering state after one control interval under ``command``: eq. (11) solved exactly."""
    e = math.exp(-scenario.horizon.dt / scenario.ego.steering_lag)
    return np.asarray(command + (steering - command) * e)


def _accel_profile(scenario: Scenario, accel: float) -> np.ndarray:
    """(N,) acceleration held at ``accel`` (clipped to eq. 13) until the ego would stop, then what stops it at v = 0."""
    ego, hz = scenario.ego, scenario.horizon
    a = float(np.clip(accel, *ego.accel_limits))
    out = np.empty(hz.steps)
    v = ego.speed
    for k in range(hz.steps):
        ak = max(a, -v / hz.dt)
        out[k] = ak
        v += ak * hz.dt
    return out


def _speeds(scenario: Scenario, accel: np.ndarray) -> np.ndarray:
    """(N + 1,) speeds [m/s] under the acceleration profile ``accel`` (N,)."""
    return np.asarray(scenario.ego.speed + np.concatenate([[0.0], np.cumsum(accel) * scenario.horizon.dt]))


def segment_bounds(steps: int, segments: int) -> np.ndarray:
    """Control-interval indices where the steering stretches begin and end, (segments + 1,)."""
    return np.unique(np.linspace(0, steps, min(segments, steps) + 1).round().astype(int))


def _feasible(scenario: Scenario, controls: np.ndarray) -> np.ndarray:
    """Controls clipped to eq. (13), with no reversing, and steering commands clipped to the range
    of :func:`_command_range` (the steering state within the lateral caps of :func:`_steering_caps`)."""
    ego, dt = scenario.ego, scenario.horizon.dt
    u = np.array(controls, dtype=float)
    u[..., 0] = np.clip(u[..., 0], *ego.accel_limits)
    n_p, n = u.shape[:2]
    v = np.empty((n_p, n + 1))
    v[:, 0] = float(ego.speed)
    for k in range(n):
        u[:, k, 0] = np.maximum(u[:, k, 0], -v[:, k] / dt)
        v[:, k + 1] = v[:, k] + u[:, k, 0] * dt
    lo, hi = _steering_caps(scenario, v)
    d = np.full(n_p, float(ego.steering))
    for k in range(n):
        cmin, cmax = _command_range(scenario, d, lo[:, k], hi[:, k])
        u[:, k, 1] = np.minimum(np.maximum(u[:, k, 1], cmin), cmax)
        d = _lag_step(scenario, d, u[:, k, 1])
    return u


# --------------------------------------------------------------------------- reuse between calls


class _Table:
    """Partial paths kept between calls: their node states, prepared samples and per-obstacle terms.

    Rows are appended (capacity doubling) and found by an int64 code (:meth:`find`); ``terms``
    (rows, slots) holds each path's term of J1 over its samples for the obstacle of each slot
    (``slots``: obstacle key -> column), NaN where not computed yet.
    """

    def __init__(self) -> None:
        self.size = 0
        self.codes = np.empty(0, dtype=np.int64)
        self.xs = np.empty((0, 0, NX))
        self.sx = np.empty((0, 0), dtype=np.float32)
        self.sy = np.empty((0, 0), dtype=np.float32)
        self.sp = np.empty((0, 0, 4), dtype=np.float32)
        self.sb = np.empty((0, 4, 0), dtype=np.float32)
        self.steer = np.empty((0, 0))  # the steering commands of the rows' intervals (partial paths)
        self.terms = np.empty((0, 0))
        self.road = np.empty(0)  # each row's largest road g (:meth:`_Context.road_rows`), NaN: not yet
        self.road_key: object = None  # the road ``road`` was computed for
        self.slots: dict[ObstacleKey, int] = {}
        self._sorted = np.empty(0, dtype=np.int64)
        self._perm = np.empty(0, dtype=np.int64)

    def find(self, codes: np.ndarray) -> np.ndarray:
        """Row of each code, -1 where absent."""
        if self.size == 0:
            return np.full(codes.shape, -1, dtype=np.int64)
        pos = np.minimum(np.searchsorted(self._sorted, codes), self.size - 1)
        return np.where(self._sorted[pos] == codes, self._perm[pos], -1)

    def append(self, codes: np.ndarray, xs: np.ndarray, smp: _Samples, steer: np.ndarray | None = None) -> np.ndarray:
        """Rows of the new paths ``codes`` (not in the table yet); ``steer`` their steering commands.

        The arrays grow by half again their size (a re-plan's new paths then fit), allocated
        empty: only the rows written are touched (a cold call with a cache writes its paths once,
        no NaN fill of room it may never use)."""
        steer = np.zeros((codes.size, 0)) if steer is None else steer
        lo, hi = self.size, self.size + codes.size
        parts = {"codes": codes, "xs": xs, "sx": smp.x, "sy": smp.y, "sp": smp.p, "sb": smp.box, "steer": steer}
        if hi > self.codes.size:
            cap = max(2 * self.codes.size, (3 * hi) // 2, 256)  # room for a re-plan's new paths
            for name, part in parts.items():
                setattr(self, name, self._grown(getattr(self, name), cap, part))
            self.terms = self._grown(self.terms, cap, self.terms)
            self.road = self._grown(self.road, cap, self.road)
        for name, part in parts.items():
            getattr(self, name)[lo:hi] = part
        self.terms[lo:hi] = np.nan
        self.road[lo:hi] = np.nan
        self.size = hi
        rows = np.arange(lo, hi)
        new_order = np.argsort(codes, kind="stable")  # merged into the sorted index (the codes are new)
        at = np.searchsorted(self._sorted, codes[new_order])
        self._sorted = np.insert(self._sorted, at, codes[new_order])
        self._perm = np.insert(self._perm, at, rows[new_order])
        return rows

    def _grown(self, a: np.ndarray, cap: int, like: np.ndarray) -> np.ndarray:
        """``a``'s first ``size`` rows in an empty array of ``cap`` rows shaped and typed like ``like``'s."""
        out = np.empty((cap, *like.shape[1:]), dtype=like.dtype)
        if self.size:
            out[: self.size] = a[: self.size]
        return out

    def recode(self, codes: np.ndarray) -> None:
        """The codes of the rows (same order)."""
        self.codes[: codes.size] = codes
        self._perm = np.argsort(codes, kind="stable")
        self._sorted = codes[self._perm]

    def samples(self, rows: np.ndarray) -> _Samples:
        return _Samples(self.sx, self.sy, self.sp, self.sb[rows], rows)

    def columns(self, keys: list[ObstacleKey]) -> np.ndarray:
        """The term columns of the obstacles ``keys`` (new ones get a free or a new column, NaN)."""
        new = [k for k in dict.fromkeys(keys) if k not in self.slots]
        if new:
            free = sorted(set(range(self.terms.shape[1])) - set(self.slots.values()))
            n_cols = self.terms.shape[1]
            if len(new) > len(free):
                grow = max(len(new) - len(free) + 8, n_cols // 2)
                wider = np.empty((self.terms.shape[0], n_cols + grow))
                wider[: self.size, :n_cols] = self.terms[: self.size]
                self.terms = wider
                free += list(range(n_cols, n_cols + grow))
            slots = free[: len(new)]
            self.terms[: self.size, slots] = np.nan  # (the rows appended later are NaN from the start)
            self.slots.update(zip(new, slots, strict=True))
        return np.array([self.slots[k] for k in keys], dtype=np.int64)

    def keep_only(self, keys: set[ObstacleKey], rows: np.ndarray | None) -> None:
        """Forget the terms of obstacles not in ``keys`` and, if ``rows`` is given, every other row."""
        self.slots = {k: v for k, v in self.slots.items() if k in keys}
        if rows is None:
            return
        rows = np.unique(rows)
        self.codes = self.codes[rows]
        self.xs, self.sx, self.sy, self.sp, self.sb, self.steer = (
            a[rows] for a in (self.xs, self.sx, self.sy, self.sp, self.sb, self.steer))
        self.terms = self.terms[rows]
        self.road = self.road[rows]
        self.size = rows.size
        self.recode(self.codes)


def _miss_groups(miss: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(rows, columns) blocks that cover the True entries of ``miss`` (rows x obstacles): the rows
    missing every column with all of them, the other rows that miss some with the columns any of
    them misses (after a drag: the moved obstacle); so new paths and changed obstacles are each
    evaluated in one call, and a value depends on its row and column only."""
    every = miss.all(axis=1)
    groups = [(np.flatnonzero(every), np.arange(miss.shape[1]))] if every.any() else []
    seen = np.flatnonzero(miss.any(axis=1) & ~every)
    if seen.size:
        groups.append((seen, np.flatnonzero(miss[seen].any(axis=0))))
    return groups


class _ClassMemo:
    """Manoeuvre-class sides kept between calls: per path (by its node states, exact bytes) and
    obstacle (by :func:`obstacle_key`), the side of :func:`planner.formulation.manoeuvre.class_codes`, and the
    path's braking flag.  A side depends on the path and that obstacle only (and the ego, fixed by
    the cache's key), so a re-plan classifies the new paths and, for the others, only the obstacles
    that changed.  Holds the paths of the latest call only."""

    def __init__(self) -> None:
        self.rows: dict[bytes, int] = {}
        self.slots: dict[ObstacleKey, int] = {}
        self.sides = np.zeros((0, 0), dtype=np.int8)
        self.braking = np.zeros(0, dtype=bool)
        self.used: set[int] = set()
        self.poses: dict[ObstacleKey, np.ndarray] = {}
        self.t = b""

    def codes(self, scenario: Scenario, t: np.ndarray, states: np.ndarray, obstacles: list[Obstacle],
              keys: list[ObstacleKey], kernel: str = "auto", kernel_cache: str | None = None) -> ClassCodes:
        """:func:`planner.formulation.manoeuvre.class_codes` of ``states`` (P, N + 1, 5) at times ``t``, the same arrays
        (``kernel``, ``kernel_cache``: its compiled kernel's settings)."""
        rank = {o.id: i for i, o in enumerate(scenario.obstacles)}
        perm = sorted(range(len(obstacles)), key=lambda i: rank.get(obstacles[i].id, len(rank)))  # class_codes' order
        ids = tuple(obstacles[i].id for i in perm)
        if len(set(ids)) < len(ids) or states.shape[0] == 0:
            return class_codes(scenario, t, states, obstacles, kernel=kernel, kernel_cache=kernel_cache)
        if self.t != t.tobytes():  # the obstacles' poses at the times t, by key
            self.poses, self.t = {}, t.tobytes()
        for o, k in zip(obstacles, keys, strict=True):
            if k not in self.poses:
                self.poses[k] = obstacle_poses(o, t)
        for k in keys:
            if k not in self.slots:
                self.slots[k] = len(self.slots)
        if self.sides.shape[1] < len(self.slots):
            grown = np.full((self.sides.shape[0], len(self.slots) + 8), _UNKNOWN, dtype=np.int8)
            grown[:, : self.sides.shape[1]] = self.sides
            self.sides = grown
        cols = np.array([self.slots[keys[i]] for i in perm], dtype=np.int64)
        blobs = [np.ascontiguousarray(x).tobytes() for x in states]
        rows = np.array([self.rows.get(b, -1) for b in blobs], dtype=np.int64)
        new = rows < 0
        if new.any():  # the new paths get rows (duplicates among them share one)
            first: dict[bytes, int] = {}
            for i in np.flatnonzero(new):
                first.setdefault(blobs[i], len(self.rows) + len(first))
            self.sides = np.concatenate([self.sides, np.full((len(first), self.sides.shape[1]), _UNKNOWN, np.int8)])
            self.braking = np.concatenate([self.braking, np.zeros(len(first), dtype=bool)])
            self.rows.update(first)
            rows = np.array([self.rows[b] for b in blobs], dtype=np.int64)
        held = self.sides[rows][:, cols]
        miss = held == _UNKNOWN
        if miss.any():
            for which, which_o in _miss_groups(miss):
                got = class_codes(scenario, t, states[which], [obstacles[perm[j]] for j in which_o],
                                  poses=[self.poses[keys[perm[j]]] for j in which_o], kernel=kernel,
                                  kernel_cache=kernel_cache)
                got_sides = got.sides[:, [got.obstacle_ids.index(ids[j]) for j in which_o]]
                held[np.ix_(which, which_o)] = got_sides
                self.sides[np.ix_(rows[which], cols[which_o])] = got_sides
                self.braking[rows[which]] = got.braking
        self.used.update(int(r) for r in rows)
        return ClassCodes(ids, np.ascontiguousarray(held), self.braking[rows].copy())

    def keep_used(self, keys: list[ObstacleKey]) -> None:
        """Forget the paths the latest call did not classify and the obstacles not in ``keys``."""
        keep = sorted(self.used)
        remap = {old: new for new, old in enumerate(keep)}
        self.rows = {b: remap[r] for b, r in self.rows.items() if r in remap}
        live = [k for k in dict.fromkeys(keys) if k in self.slots]
        self.sides = self.sides[keep][:, [self.slots[k] for k in live]]
        self.braking = self.braking[keep]
        self.slots = {k: i for i, k in enumerate(live)}
        self.poses = {k: v for k, v in self.poses.items() if k in self.slots}
        self.used = set()


_UNKNOWN = np.int8(-128)  # a side not evaluated yet


class StageCache:
    """What :func:`global_stage` may reuse from its earlier calls: pass one object to every call.

    The stage's work splits into what depends on the ego, the horizon and the options only (the
    profiles, their roll-outs and quadrature samples, the manoeuvre seeds) and the terms of J1,
    which decompose over the obstacles (eq. 12 sums ``cs_i^2`` over i).  The cache keeps, for the
    ego, horizon, options and sample count M of the latest call, every partial path of the dynamic
    programming (by its sequence of choices) and every other profile evaluated (by its controls),
    with their samples and their term of J1 per obstacle (by :func:`obstacle_key`), and the
    obstacles' poses at the samples (and a partial path's steering commands).  A call with the same
    ego then rolls out only paths it has not seen (with every obstacle) and evaluates for the
    others only the terms of obstacles that changed: a re-plan after one obstacle
    moved re-evaluates that obstacle's term on the cached samples, and the search's decisions
    (which it redoes in full, from the same numbers) come out as in a cold call.

    Bounded: terms are kept only for the obstacles of the latest call; when the partial paths have
    grown past ``max_rows`` (about 1 kB each), or the whole profiles past ``max_rows / 20`` (about
    10 kB each), only the rows the latest call used are kept.  A new ego, horizon, option set or M
    clears it.  Thread-safe: a call that finds the cache in use by another runs without it.
    """

    def __init__(self, max_rows: int = 40000) -> None:
        self.max_rows = max_rows
        self._lock = threading.Lock()
        self.clear()

    def clear(self) -> None:
        """Forget everything (the next call is cold)."""
        self._key: object = None
        self.levels: list[_Table] = []
        self.profiles = _Table()
        self.profile_codes: dict[bytes, int] = {}
        self.seeds: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}
        self.obstacles: dict[ObstacleKey, _ObstacleData] = {}
        self.classes = _ClassMemo()

    def _enter(self, key: object, n_levels: int) -> None:
        if key != self._key:
            self.clear()
            self._key = key
        if len(self.levels) != n_levels:
            self.levels = [_Table() for _ in range(n_levels)]

    def _leave(self, keys: set[ObstacleKey], used: list[np.ndarray], used_profiles: list[np.ndarray]) -> None:
        big = sum(t.size for t in self.levels) > self.max_rows
        for t, rows in zip(self.levels, used, strict=False):
            t.keep_only(keys, rows if big else None)
        if self.profiles.size > self.max_rows // 20 and used_profiles:  # whole-horizon rows are ~10x larger
            keep = np.unique(np.concatenate(used_profiles))
            remap = np.full(self.profiles.size, -1, dtype=np.int64)
            remap[keep] = np.arange(keep.size)
            self.profiles.keep_only(keys, keep)
            self.profiles.recode(np.arange(keep.size, dtype=np.int64))  # profile rows are numbered
            self.profile_codes = {b: int(remap[r]) for b, r in self.profile_codes.items() if remap[r] >= 0}
        else:
            self.profiles.keep_only(keys, None)
        self.obstacles = {k: v for k, v in self.obstacles.items() if k in keys}
        if len(self.seeds) > 256:  # the seeds passing a dragged obstacle change with it
            self.seeds.clear()


Index = np.ndarray | slice


def _run_or(idx: np.ndarray) -> Index:
    """``idx`` as a slice where it is a run of consecutive indices (a cold call's rows and columns
    are): numpy copies a slice's block many times faster than it gathers or scatters an index array."""
    if idx.size and int(idx[-1]) - int(idx[0]) == idx.size - 1 and (idx.size < 3 or bool(np.all(np.diff(idx) == 1))):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


def _take(a: np.ndarray, rows: Index, cols: Index) -> np.ndarray:
    """``a[rows][:, cols]`` (each a slice or an index array)."""
    out: np.ndarray = a[rows, cols] if isinstance(rows, slice) or isinstance(cols, slice) else a[np.ix_(rows, cols)]
    return out


def _put(a: np.ndarray, rows: Index, cols: Index, vals: np.ndarray) -> None:
    """``a[rows][:, cols] = vals`` in place (each a slice or an index array)."""
    if isinstance(rows, slice) or isinstance(cols, slice):
        a[rows, cols] = vals
    else:
        a[np.ix_(rows, cols)] = vals


@dataclass
class _Context:
    """One call of :func:`global_stage`: the roller, the obstacles' keys, and the cache if any."""

    roller: _Roller
    keys: list[ObstacleKey]
    cache: StageCache | None
    used: list[np.ndarray] = field(default_factory=list)
    used_profiles: list[np.ndarray] = field(default_factory=list)
    road: _Road | None = None
    """The drivable area (None: the scenario has none): profiles that leave it are no answer."""

    def road_g(self, smp: _Samples, chunk: int) -> np.ndarray:
        """(P,) the largest road constraint ``g`` of the paths of ``smp`` (:meth:`_Road.g_max`;
        -FLOOR without a road)."""
        return np.full(smp.box.shape[0], -FLOOR) if self.road is None else self.road.g_max(smp, chunk)

    def road_rows(self, table: _Table, rows: np.ndarray, chunk: int) -> np.ndarray:
        """:meth:`road_g` of the paths ``rows`` of ``table``, kept in the table: the road is fixed
        while obstacles move, so a re-plan evaluates only the paths new to it (a path's ``g`` does
        not depend on the others evaluated with it)."""
        if self.road is None:
            return np.full(rows.size, -FLOOR)
        if table.road_key != self.road.key:
            table.road[:] = np.nan
            table.road_key = self.road.key
        held: np.ndarray = table.road[rows]
        miss = np.isnan(held)
        if miss.any():
            sub = rows[miss]
            held[miss] = self.road.g_max(table.samples(sub), chunk)
            table.road[sub] = held[miss]
        return held

    def terms(self, table: _Table, rows: np.ndarray, ti: np.ndarray, chunk: int) -> np.ndarray:
        """(len(rows), O) terms of J1 of the paths ``rows`` of ``table`` over the samples ``ti``.

        The terms the table holds are taken; the missing ones (paths new to the table, obstacles
        new or moved) are evaluated on the stored samples and stored.
        """
        roller = self.roller
        if not self.keys:
            return np.empty((rows.size, 0))
        cols = table.columns(self.keys)
        # (C order: sums as in a call without cache)
        held: np.ndarray = np.ascontiguousarray(_take(table.terms, _run_or(rows), _run_or(cols)))
        miss = np.isnan(held)
        if not miss.any():
            return held
        # the paths new to the table (every term missing) with every obstacle, the others with the
        # obstacles they miss (after a drag: the moved one); a term depends on its path and its
        # obstacle only, so the grouping changes no number
        for which, which_o in _miss_groups(miss):
            sub = roller.table if which_o.size == roller.table.n else roller.table.subset(which_o)
            vals = roller.sums(table.samples(rows[which]), ti, chunk, sub)
            _put(held, _run_or(which), _run_or(which_o), vals)
            _put(table.terms, _run_or(rows[which]), _run_or(cols[which_o]), vals)
        return held


def _evaluate(ctx: _Context, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """J1 (P,) of eq. (12) and node states (P, N + 1, 5) of whole profiles ``controls`` (P, N, 2)."""
    j1, xs, _ = _evaluate_road(ctx, controls)
    return j1, xs


def _evaluate_road(ctx: _Context, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """J1 (P,) of eq. (12), node states (P, N + 1, 5) and the largest road constraint ``g`` (P,)
    (:meth:`_Context.road_g`, <= 0: the profile keeps the drivable area) of whole profiles
    ``controls`` (P, N, 2).

    With a cache, profiles evaluated before (equal controls) are not rolled out again, and only
    the terms of obstacles new since then are evaluated.
    """
    roller, cache = ctx.roller, ctx.cache
    n_p, n = controls.shape[:2]
    ti = np.arange(1, n * roller.m + 1)
    if cache is None:
        xs, smp = roller.prepared(np.repeat(roller.x0[None], n_p, axis=0), controls)
        return roller.j1_start + roller.sums(smp, ti, roller.m).sum(axis=1), xs, ctx.road_g(smp, roller.m)
    table, codes = cache.profiles, cache.profile_codes
    blobs = [np.ascontiguousarray(c + 0.0).tobytes() for c in controls]  # -0.0 -> 0.0
    first: dict[bytes, int] = {}
    for i, blob in enumerate(blobs):
        if blob not in codes:
            first.setdefault(blob, i)
    if first:
        idx = np.array(list(first.values()))
        xs, smp = roller.prepared(np.repeat(roller.x0[None], idx.size, axis=0), controls[idx])
        rows = table.append(np.arange(table.size, table.size + idx.size, dtype=np.int64), xs, smp)
        codes.update(zip(first, (int(r) for r in rows), strict=True))
    rows = np.array([codes[b] for b in blobs], dtype=np.int64)
    ctx.used_profiles.append(rows)
    road = ctx.road_rows(table, rows, roller.m)
    return roller.j1_start + ctx.terms(table, rows, ti, roller.m).sum(axis=1), table.xs[rows], road


@dataclass(frozen=True)
class _Leaves:
    controls: np.ndarray  # (B, N, 2)
    states: np.ndarray  # (B, N + 1, 5)
    j1: np.ndarray  # (B,)
    sources: list[str]
    nodes: int
    reused: int = 0
    road: np.ndarray | None = None  # (B,) the largest road constraint g along each (None: no road)


def _mix(codes: np.ndarray) -> np.ndarray:
    """A pseudo-random uint64 of each int64 path code (splitmix64's finaliser): a fixed, uniform draw."""
    z = codes.astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return np.asarray(z ^ (z >> np.uint64(31)))


def _truncate(cells: np.ndarray, j1: np.ndarray, codes: np.ndarray, width: int) -> np.ndarray:
    """At most ``width`` of ``cells``: the better half by J1 so far, the rest drawn evenly from the others.

    Many paths have J1 = 0 so far; ranking those by J1 alone would keep an arbitrary subset of them,
    the draw keeps the survivors spread over the reachable states.  Ties of J1 go to the smaller
    path code, and the draw takes the paths of the smallest fixed random numbers (:func:`_mix` of
    their codes), so which paths survive depends only on the paths and their J1, not on the order
    they come in (a re-plan where few J1 changed keeps almost the same paths, and finds them in the
    cache).
    """
    if cells.size <= width:
        return cells
    order = cells[np.lexsort((codes[cells], j1[cells]))]
    draw = _mix(codes)
    half = width // 2
    rest = order[half:]
    pick = rest[np.argsort(draw[rest], kind="stable")[: width - half]]
    return np.concatenate([order[:half], np.sort(pick)])


def _cell_keys(*columns: np.ndarray) -> np.ndarray:
    """One int64 per row of the integer-valued ``columns`` that orders the rows as the columns do,
    lexicographically (the first column leading): one sort key instead of four."""
    ints = [col.astype(np.int64) for col in columns]
    if not ints[0].size:
        return np.zeros(0, dtype=np.int64)
    key = np.zeros(ints[0].size, dtype=np.int64)
    span = 1
    for c in ints:
        lo = int(c.min())
        width = int(c.max()) - lo + 1
        span *= width
        if span >= 2**62:  # (not with the stage's bins and horizons) the rank of each row's cell instead
            return np.asarray(np.unique(np.stack(ints, axis=1), axis=0, return_inverse=True)[1], dtype=np.int64)
        key = key * width + (c - lo)
    return key


def _families(scenario: Scenario, options: GlobalStageOptions) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The acceleration families of :func:`beam_search`: (its name, its profile (N,), the caps of
    the steering state (2, N): :func:`_steering_caps` of its speeds).  Constant accelerations
    (``accel_fractions``, and zero), then full braking switched at ``accel_switches`` of the
    horizon to zero or to full acceleration."""
    ego, n = scenario.ego, scenario.horizon.steps
    profiles: dict[str, np.ndarray] = {}
    accels = [a * f for a in ego.accel_limits for f in options.accel_fractions] + [0.0]
    for a in dict.fromkeys(a for a in accels if a == 0.0 or abs(a) > 1e-9):
        profiles[f"a={a:+g}"] = _accel_profile(scenario, a)
    brake = _accel_profile(scenario, ego.accel_limits[0])
    for frac in options.accel_switches:
        k = int(round(frac * n))
        if not 0 < k < n or brake[k - 1] > ego.accel_limits[0]:  # (stopped before the switch: no new family)
            continue
        for after in dict.fromkeys((0.0, ego.accel_limits[1])):
            acc = brake.copy()
            acc[k:] = after
            profiles[f"a={ego.accel_limits[0]:+g}, then {after:+g} from {k * scenario.horizon.dt:.2g} s"] = acc
    return [(name, acc, np.stack(_steering_caps(scenario, _speeds(scenario, acc)))) for name, acc in profiles.items()]


def _beam_commands(scenario: Scenario, steering: np.ndarray, frac: np.ndarray, caps: np.ndarray) -> np.ndarray:
    """The steering commands (Q, L) of the beam's children over a stretch of L intervals.

    ``steering`` (Q,): each child's steering state at the stretch's start (its parent's end);
    ``frac`` (Q,): its level, a fraction of the state's cap from -1 (full right) to 1 (full left);
    ``caps`` (Q, 2, L): the caps (lo, hi) of the steering state on each interval
    (:func:`_steering_caps`).  The command is that fraction of the cap, and for the two extreme
    levels the hardest command that keeps the steering state within its caps (eq. (11) solved
    exactly from the state, :func:`_command_range`).  A child's commands depend on its path only.
    """
    left_turn, full = frac >= 0, np.abs(frac) >= 1.0
    # within the state's caps for any state
    plain = np.where(left_turn[:, None], frac[:, None] * caps[:, 1], -frac[:, None] * caps[:, 0])
    out = np.empty(plain.shape)
    d = steering
    for j in range(plain.shape[1]):
        cmin, cmax = _command_range(scenario, d, caps[:, 0, j], caps[:, 1, j])
        bang = np.where(left_turn, cmax, cmin)  # full steering: as hard as the lag allows
        out[:, j] = np.minimum(np.maximum(np.where(full, bang, plain[:, j]), cmin), cmax) + 0.0
        d = _lag_step(scenario, d, out[:, j])
    return out


def beam_search(scenario: Scenario, roller: _Roller, options: GlobalStageOptions,
                ctx: _Context | None = None) -> _Leaves:
    """Dynamic programming over the steering grid: the stage's main profile family.

    The horizon is cut into ``beam_segments`` stretches; on each, every kept path branches into
    ``beam_levels`` steering levels from full right to full left: fractions of the cap of the
    steering state on each interval (eq. 13 and the lateral limit, :func:`_steering_caps`), and at
    the two extremes the hardest command the steering lag allows (:func:`_command_range`), under
    each of the acceleration families (:func:`_families`: zero, ``accel_fractions`` of full braking
    and of full acceleration, each held until the ego would stop, and full braking switched to zero
    or to full acceleration at ``accel_switches``).  After
    each stretch, paths that end in the same cell of (family, lateral offset, heading, steering
    angle) have the same future, so only the one with the least J1 so far is kept; at most
    ``beam_width`` cells per family survive (least J1 first).  The grid thus covers
    ``beam_levels ** beam_segments`` profiles per family with the work of ``beam_width * beam_levels``
    per stretch; the last stretch's children are all complete profiles.

    A partial path is named by its code (family, then one base-``beam_levels`` digit per stretch);
    with a cache in ``ctx`` (:class:`StageCache`), a path rolled out by an earlier call is taken
    from it with its terms of J1, and only missing terms are evaluated.
    """
    ego, hz = scenario.ego, scenario.horizon
    n = hz.steps
    bounds = segment_bounds(n, options.beam_segments)
    fams = _families(scenario, options)
    n_f, n_v = len(fams), options.beam_levels
    acc_table = np.stack([f[1] for f in fams])  # (F, N)
    cap_table = np.stack([f[2] for f in fams])  # (F, 2, N): caps of the steering state
    frac = np.linspace(-1.0, 1.0, n_v) if n_v > 1 else np.zeros(1)  # full right .. full left
    left = np.array([-math.sin(ego.heading), math.cos(ego.heading)])
    p0 = np.asarray(ego.position, dtype=float)
    fam = np.arange(n_f)
    code = np.arange(n_f, dtype=np.int64)
    start = np.repeat(roller.x0[None, :], n_f, axis=0)
    # the steering state of eq. (11) solved exactly (the roll-out's one RK4 step per interval is
    # 4e-4 rad off at dt = 0.15 s, lag 0.2 s: commands ranged from its state broke the lateral caps)
    delta = np.full(n_f, float(ego.steering))
    j1 = np.full(n_f, roller.j1_start)
    road_g = np.full(n_f, -FLOOR)  # the largest road constraint g so far (the start keeps the road)
    history: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per stretch: parent, value index, states
    nodes = reused = 0
    tables = ctx.cache.levels if ctx is not None and ctx.cache is not None else None
    m = roller.m
    for s_i, (k0, k1) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        q = fam.size
        par = np.repeat(np.arange(q), n_v)
        vi = np.tile(np.arange(n_v), q)
        cf = fam[par]
        child = code[par] * n_v + vi
        d, fr = delta[par], frac[vi]
        caps = cap_table[cf, :, k0:k1]  # (Q, 2, L)
        acc = acc_table[cf, k0:k1]
        ti = np.arange(int(k0) * m + 1, int(k1) * m + 1)
        if tables is None or ctx is None:
            steer = _beam_commands(scenario, d, fr, caps)
            xs, smp = roller.prepared(start[par], np.stack([acc, steer], axis=2))
            dj1 = roller.sums(smp, ti, m).sum(axis=1)
            dg = ctx.road_g(smp, m) if ctx is not None else np.full(q * n_v, -FLOOR)
        else:  # the paths in the table keep their commands, roll-outs and terms
            table = tables[s_i]
            rows = table.find(child)
            new = rows < 0
            reused += int(q * n_v - np.count_nonzero(new))
            if new.any():
                steer_new = _beam_commands(scenario, d[new], fr[new], caps[new])
                xs_new, smp = roller.prepared(start[par[new]], np.stack([acc[new], steer_new], axis=2))
                rows[new] = table.append(child[new], xs_new, smp, steer_new)
            steer = table.steer[rows]
            xs = table.xs[rows]
            dj1 = ctx.terms(table, rows, ti, m).sum(axis=1)
            dg = ctx.road_rows(table, rows, m)
            ctx.used.append(rows)
        cj1 = j1[par] + dj1
        cg = np.maximum(road_g[par], dg)
        cd = d
        for j in range(steer.shape[1]):
            cd = _lag_step(scenario, cd, steer[:, j])
        nodes += q * n_v
        # a path that has left the drivable area is no answer, nor is any continuation of it: only
        # the paths that keep it go on (all, where none does: the least bad are then found by J1)
        keep = np.flatnonzero(cg <= 0.0)
        if keep.size == 0:
            keep = np.arange(q * n_v)
        if s_i < len(bounds) - 2:  # merge paths that end in the same cell; the last stretch keeps all
            end = xs[:, -1]
            lat = np.round((end[:, :2] - p0) @ left / options.bin_lateral)
            hdg = np.round((end[:, 2] - ego.heading) / options.bin_heading)
            st = np.round(end[:, 4] / options.bin_steering)
            cell = _cell_keys(cf[keep], lat[keep], hdg[keep], st[keep])
            order = np.lexsort((child[keep], cj1[keep], cell))  # ties of J1: the smallest code
            cs = cell[order]
            first = np.ones(order.size, dtype=bool)
            first[1:] = cs[1:] != cs[:-1]
            keep = keep[order[first]]  # the best path of each cell, by family (the key's leading part)
            ends = np.searchsorted(cf[keep], np.arange(n_f + 1))
            keep = np.concatenate([_truncate(keep[a:b], cj1, child, options.beam_width)  # at most beam_width
                                   for a, b in zip(ends[:-1], ends[1:], strict=True)])  # cells per family
        history.append((par[keep], steer[keep], xs[keep]))
        fam, code, start, j1, road_g, delta = cf[keep], child[keep], xs[keep, -1], cj1[keep], cg[keep], cd[keep]
    # backtrack the leaves
    b = fam.size
    states = np.empty((b, n + 1, NX))
    controls = np.empty((b, n, NU))
    states[:, 0] = roller.x0
    idx = np.arange(b)
    for (par_k, steer_k, xs_k), k0, k1 in zip(history[::-1], bounds[-2::-1], bounds[:0:-1], strict=True):
        states[:, k0 + 1 : k1 + 1] = xs_k[idx, 1:]
        controls[:, k0:k1, 1] = steer_k[idx]
        idx = par_k[idx]
    controls[..., 0] = acc_table[fam]
    names = [f"beam {name}" for name, _, _ in fams]
    sources = [names[f] for f in fam.tolist()]
    has_road = ctx is not None and ctx.road is not None
    return _Leaves(controls, states, j1, sources, nodes, reused, road_g if has_road else None)


def _variants(scenario: Scenario, u: np.ndarray, rng: np.random.Generator, count: int) -> np.ndarray:
    """(K, count + 12, N, 2) neighbours of each of the controls ``u`` (K, N, 2) for the pattern search.

    Its acceleration held at 8 levels across [a_min, a_max] (the steering kept), its steering
    scaled by 0.85 and 1.15 and shifted one interval earlier and later, and ``count`` random smooth
    perturbations (steering through 7 knots, 15 % of its range, and the acceleration by 15 %).
    """
    ego = scenario.ego
    n_k, n = u.shape[:2]
    lo_a, hi_a = ego.accel_limits
    lo_s, hi_s = ego.steering_limits
    out = np.empty((n_k, 12 + count, n, NU))
    out[:, :8, :, 0] = np.linspace(lo_a, hi_a, 8)[None, :, None]
    out[:, :8, :, 1] = u[:, None, :, 1]
    out[:, 8:12, :, 0] = u[:, None, :, 0]
    out[:, 8, :, 1] = u[..., 1] * 0.85
    out[:, 9, :, 1] = u[..., 1] * 1.15
    out[:, 10, :, 1] = np.concatenate([u[:, 1:, 1], u[:, -1:, 1]], axis=1)
    out[:, 11, :, 1] = np.concatenate([u[:, :1, 1], u[:, :-1, 1]], axis=1)
    t = (np.arange(n) + 0.5) / n
    knots = np.linspace(0.0, 1.0, 7)
    # the random draws in a fixed order (profile by profile), then applied at once
    dk = np.empty((n_k, count, knots.size))
    da = np.empty((n_k, count))
    for k in range(n_k):
        for c in range(count):
            dk[k, c] = rng.normal(0.0, 0.15 * (hi_s - lo_s), size=knots.size)
            da[k, c] = rng.normal(0.0, 0.15 * (hi_a - lo_a))
    # piecewise-linear interpolation through the knots, as a (N, 7) matrix
    basis = np.stack([np.interp(t, knots, np.eye(knots.size)[j]) for j in range(knots.size)], axis=1)
    out[:, 12:, :, 0] = u[:, None, :, 0] + da[..., None]
    out[:, 12:, :, 1] = u[:, None, :, 1] + dk @ basis.T
    return out


def polish(
    scenario: Scenario, controls: np.ndarray, j1: np.ndarray, states: np.ndarray, ctx: _Context,
    options: GlobalStageOptions, road: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray]:
    """A few rounds of pattern search around the profiles ``controls`` (K, N, 2) of J1 ``j1`` (K,).

    J1 is continuous in the controls, and the grid's discrete levels (a handful of accelerations and
    steering commands) leave a little on the table; every round evaluates the neighbours of
    :func:`_variants` of each profile (made feasible) and moves to the best one when it is better.
    With a drivable area (``road``: the profiles' largest road constraint g, :class:`_Road`) "better"
    is lexicographic: keeping the road first, then J1; a neighbour that leaves the road never
    replaces one that keeps it.  Returns the improved controls, their states (K, N + 1, 5), J1, the
    profiles evaluated and their road constraint (K,).
    """
    rng = np.random.default_rng(1)
    cur, cur_j1, cur_x = controls.copy(), j1.copy(), states.copy()
    cur_g = np.full(cur.shape[0], -FLOOR) if road is None else road.copy()
    evaluated = 0
    for _ in range(options.polish_rounds):
        cand = _variants(scenario, cur, rng, options.polish_random)
        per = cand.shape[1]
        cand = _feasible(scenario, cand.reshape(-1, *cur.shape[1:]))
        cj, cx, cg = _evaluate_road(ctx, cand)
        evaluated += cand.shape[0]
        rank = np.where(cg <= 0.0, cj, np.inf)  # the best road-keeping neighbour
        best = rank.reshape(cur.shape[0], per).argmin(axis=1)
        for k, b in enumerate(best):
            i = k * per + b
            if cg[i] <= 0.0 and (cur_g[k] > 0.0 or cj[i] < cur_j1[k]):
                cur[k], cur_j1[k], cur_x[k], cur_g[k] = cand[i], cj[i], cx[i], cg[i]
    return cur, cur_x, cur_j1, evaluated, cur_g


class _Distinct:
    """Paths kept so far, to test whether another one follows (almost) the same path."""

    def __init__(self, tol: float, capacity: int) -> None:
        self.tol = tol
        self.xy: np.ndarray | None = None
        self.n = 0
        self.capacity = capacity

    def near(self, path: np.ndarray) -> bool:
        """Whether ``path`` (N + 1, 5) stays within ``tol`` [m] of a kept path all along."""
        if self.xy is None or self.n == 0:
            return False
        d = self.xy[: self.n] - path[:, :2]
        return bool(np.any(np.max(d[..., 0] ** 2 + d[..., 1] ** 2, axis=1) < self.tol**2))

    def add(self, path: np.ndarray) -> None:
        if self.xy is None or self.n == self.xy.shape[0]:
            grown = np.empty((max(self.capacity, 2 * self.n), path.shape[0], 2))
            if self.xy is not None:
                grown[: self.n] = self.xy[: self.n]
            self.xy = grown
        self.xy[self.n] = path[:, :2]
        self.n += 1


def _seeds(scenario: Scenario, obstacles: list[Obstacle], cache: StageCache | None, kernel: str = "auto",
           kernel_cache: str | None = None) -> list[Seed]:
    """The manoeuvre seeds of :func:`planner.search.seeds.make_seeds` (the same list, tested); with a
    cache, each seed's tracking run (:func:`planner.search.seeds.track_offsets`, which depends on the ego,
    the horizon, its lateral offset and its acceleration only) is made once."""
    if cache is None:
        return make_seeds(scenario, obstacles, kernel=kernel, kernel_cache=kernel_cache)
    runs = [(name, (off, acc)) for name, off, acc in seed_runs(scenario, obstacles)]
    missing = list(dict.fromkeys(r for _, r in runs if r not in cache.seeds))
    if missing:
        u, x = track_offsets(scenario, [r[0] for r in missing], [r[1] for r in missing], kernel=kernel,
                             kernel_cache=kernel_cache)
        cache.seeds.update({r: (u[i], x[i]) for i, r in enumerate(missing)})
    return [Seed(name, *cache.seeds[r]) for name, r in runs]


def _road_rank(j1: np.ndarray, road_g: np.ndarray) -> np.ndarray:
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


def global_stage(scenario: Scenario, options: GlobalStageOptions | None = None,
                 cache: StageCache | None = None) -> GlobalStageResult:
    """Evaluate the structured profile set of ``scenario`` and keep the best few of each class.

    Uses the scenario's horizon (N intervals of ``dt``); returns controls (N, 2) per profile.
    See the module docstring for the families, the quadrature and the pruning.  ``cache``: a
    :class:`StageCache` shared by successive calls (e.g. the re-plans of a drag); the result is
    the one a call without it gives, only faster when the ego, the horizon and the options are
    those of the previous call.
    """
    options = options or GlobalStageOptions()
    t_start = time.perf_counter()
    if cache is not None and not cache._lock.acquire(blocking=False):
        cache = None  # another call is using it: run without
    try:
        return _global_stage(scenario, options, cache, t_start)
    finally:
        if cache is not None:
            cache._lock.release()


def _global_stage(scenario: Scenario, options: GlobalStageOptions, cache: StageCache | None,
                  t_start: float) -> GlobalStageResult:
    ego, hz = scenario.ego, scenario.horizon
    fp = footprint_of(ego)
    obstacles = relevant_obstacles(scenario, fp)
    m = quadrature_substeps(scenario, obstacles, options)
    keys = [obstacle_key(scenario, o) for o in obstacles]
    if cache is not None:
        key = (ego.model_dump_json(), hz.model_dump_json(), dataclasses.replace(options, extra_profiles=None), m)
        cache._enter(key, segment_bounds(hz.steps, options.beam_segments).size - 1)
    kernels = _gk.global_kernels(len(fp.offsets), options.kernel, options.kernel_cache)
    roller = _Roller(scenario, obstacles, m, (keys, cache.obstacles) if cache is not None else None, kernels)
    ctx = _Context(roller, keys, cache, road=_Road.of(scenario, roller.centre))
    leaves = beam_search(scenario, roller, options, ctx)
    extra: list[np.ndarray] = []
    sources: list[str] = []
    if options.seeds:
        for sd in _seeds(scenario, obstacles, cache, options.kernel, options.kernel_cache):
            extra.append(sd.controls)
            sources.append(f"seed {sd.name}")
    if options.extra_profiles is not None:
        ex = np.asarray(options.extra_profiles, dtype=float).reshape(-1, hz.steps, NU)
        extra += list(ex)
        sources += ["extra"] * ex.shape[0]
    controls, j1, all_states = leaves.controls, leaves.j1, leaves.states
    road_g = leaves.road if leaves.road is not None else np.full(j1.size, -FLOOR)
    if extra:
        ctrl_x = _feasible(scenario, np.stack(extra))
        j1_x, states_x, g_x = _evaluate_road(ctx, ctrl_x)
        controls = np.concatenate([controls, ctrl_x])
        j1 = np.concatenate([j1, j1_x])
        all_states = np.concatenate([all_states, states_x])
        road_g = np.concatenate([road_g, g_x])
    sources = leaves.sources + sources
    evaluated_extra = 0
    t_nodes = np.arange(hz.steps + 1) * hz.dt
    # the classes of the best profiles; the memo (the cache's, or one for this call) remembers each
    # path's, so the final ranking classifies only the polished profiles and those new at the cut
    memo = cache.classes if cache is not None else _ClassMemo()
    order = np.argsort(_road_rank(j1, road_g), kind="stable")[: options.classify_top]
    codes = memo.codes(scenario, t_nodes, all_states[order], obstacles, keys, options.kernel, options.kernel_cache)
    if options.polish_rounds > 0 and options.polish_profiles > 0:
        # the best profile of each of the best classes, polished, joins the pool (the originals stay)
        pre = codes.keys()
        chosen: list[int] = []
        seen_classes: set[int] = set()
        distinct = _Distinct(options.min_separation, options.polish_profiles)
        for r_i, i in enumerate(order):
            if len(chosen) >= options.polish_profiles:
                break
            if int(pre[r_i]) not in seen_classes and not distinct.near(all_states[i]):
                seen_classes.add(int(pre[r_i]))
                chosen.append(int(i))
                distinct.add(all_states[i])
        pc, ps, pj, evaluated_extra, pg = polish(scenario, controls[chosen], j1[chosen], all_states[chosen], ctx,
                                                 options, road_g[chosen])
        controls = np.concatenate([controls, pc])
        all_states = np.concatenate([all_states, ps])
        j1 = np.concatenate([j1, pj])
        road_g = np.concatenate([road_g, pg])
        sources += [f"polished {sources[c]}" for c in chosen]
    if cache is not None:
        cache._leave(set(keys), ctx.used, ctx.used_profiles)
    n_p = controls.shape[0]
    top = min(options.classify_top, n_p)
    rank = _road_rank(j1, road_g)
    idx = np.argpartition(rank, top - 1)[:top] if top < n_p else np.arange(n_p)
    idx = idx[np.argsort(rank[idx], kind="stable")]
    if idx.size and road_g[idx[0]] <= 0.0:
        idx = idx[road_g[idx] <= 0.0]  # some profile keeps the road: only those are answers
    states = all_states[idx]
    codes = memo.codes(scenario, t_nodes, states, obstacles, keys, options.kernel, options.kernel_cache)
    class_keys = codes.keys()
    kept: list[Profile] = []
    kept_paths = _Distinct(options.min_separation, 16)
    per_class: dict[int, int] = {}
    for r, p in enumerate(idx):
        c = int(class_keys[r])
        if c not in per_class and len(per_class) >= options.max_classes:
            continue
        if per_class.get(c, 0) >= options.keep_per_class:
            continue
        if kept_paths.near(states[r]):
            continue  # another profile kept already follows (almost) the same path
        per_class[c] = per_class.get(c, 0) + 1
        kept_paths.add(states[r])
        kept.append(Profile(controls[p].copy(), states[r].copy(), float(j1[p]), codes.manoeuvre(r), sources[p],
                            bool(road_g[p] <= 0.0)))
    if cache is not None:
        cache.classes.keep_used(keys)
    return GlobalStageResult(kept, n_p + evaluated_extra, time.perf_counter() - t_start, m,
                             int(np.unique(class_keys).size), leaves.nodes, leaves.reused)

