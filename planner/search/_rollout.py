"""Roll-outs of control profiles and their terms of J1 (eq. 12): the global stage's quadrature.

* **Roll-out**: eqs. (7)–(11) (:func:`planner.model.vehicle.bicycle_rhs`, one RK4 step per control
  interval, :func:`planner.model.vehicle.rk4_step`) over batches of profiles, compiled C
  (:mod:`planner.search.global_kernel`) or vectorised over the profiles in numpy.  States between
  the RK4 nodes come from cubic Hermite interpolation with the model's derivatives at the nodes
  (error O(h^4), millimetres).
* **J1 of eq. (12)**: the trapezoidal rule on M samples per control interval, M chosen like the
  planner's quadrature (:func:`quadrature_substeps`: samples at most ``sample_spacing`` of travel
  apart and at least ``samples_per_feature`` across the narrowest obstacle, no tunnelling).  The
  integrand is :func:`planner.model.severity.obstacle_severity` on numpy, evaluated only on
  (profile, sample, obstacle) triples that an exact bounding box of the obstacle's support (where
  its shape value exceeds 1e-16, grown by the footprint) does not rule out; a first test of each
  obstacle against the box around all profiles at each sample time skips whole time slices, so
  the cost grows with the obstacles actually near the paths.  All obstacles are tested and
  evaluated in one vectorised pass (:func:`_severity_sums`), and each (path, obstacle) term is
  kept apart: J1 is their sum.
* **Compiled kernels** (``GlobalStageOptions.kernel="auto"``, when a C compiler works): the
  roll-outs (RK4 chained in C over chunks of intervals, with the Hermite samples, their pruning
  points and boxes) and the severity sums (the pruning's tests and ``cs^2`` of eq. (6) in single
  precision like the numpy code, the same triples in the same order, the weighted values added in
  that order), both generated from the formulas above.  numpy pays some 60 array operations per
  RK4 step and per pruning pass whatever the batch; in C the work follows the batch.  The numpy
  code stays (``kernel="numpy"``, or no compiler): the terms agree to about 1e-6 relative with the
  same exact zeros, so both give the same best profile (with ``kernel="numpy"`` the stage is bit
  for bit the numpy-only one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.formulation.evaluate import (
    footprint_of,
    obstacle_geometry,
    shape_code,
)
from planner.formulation.evaluate import (
    quadrature_substeps as substeps_rule,
)
from planner.formulation.problem import initial_state, trapezoid_weights
from planner.formulation.uncertainty import obstacle_parts, part_count
from planner.model.scenario import Obstacle, Scenario
from planner.model.severity import obstacle_severity
from planner.model.vehicle import NX, rk4_step, stacked_rhs
from planner.options import GlobalStageOptions
from planner.search import global_kernel as _gk

# exp(-(e/d)^4) < 1e-8 once e > d * (ln 1e8)^(1/4): there cs^2 < 1e-16 C^2 V_r^2, nothing J1 can see
PRUNE_REACH = float(np.log(1e8) ** 0.25)


def quadrature_substeps(scenario: Scenario, obstacles: list[Obstacle], options: GlobalStageOptions) -> int:
    """M samples per control interval: :func:`planner.formulation.evaluate.quadrature_substeps` (the one rule of
    every transcription: relative travel of the ego and each obstacle against its width) with ``options``."""
    return substeps_rule(scenario, obstacles, options.sample_spacing, options.samples_per_feature,
                         options.max_substeps).m


ObstacleKey = tuple[object, ...]


def obstacle_key(scenario: Scenario, obstacle: Obstacle) -> ObstacleKey:
    """Everything of ``obstacle`` that its term of J1 (eq. 12) and its manoeuvre side depend on.

    Shape, extents, fuzziness, motion, its severity constant C and its position's uncertainty
    (None when certain: no uncertainty and zero sigma alike); not its id (two obstacles that differ
    only in their ids contribute alike).
    """
    traj = None if obstacle.trajectory is None else tuple(tuple(p) for p in obstacle.trajectory)
    unc = obstacle.uncertainty
    spread = None if unc is None or unc.certain else (tuple(unc.sigma), tuple(unc.growth))
    return (obstacle.shape, tuple(obstacle.position), obstacle.heading, obstacle.speed, traj, obstacle.length,
            obstacle.width, obstacle.fuzziness, scenario.severity_value(obstacle), spread)


def part_keys(key: ObstacleKey, parts: int) -> list[ObstacleKey]:
    """The keys of the ``parts`` rows of an obstacle of ``key``
    (:func:`planner.formulation.uncertainty.obstacle_parts`): the obstacle's own key for its one
    part when certain, ``(key, k, parts)`` for part k otherwise.  The parts follow from the key,
    their number, the ego and the horizon (which name the stage cache), so a part's term is never
    taken for another's or another sigma's."""
    return [key] if parts == 1 else [(key, k, parts) for k in range(parts)]


@dataclass(frozen=True)
class ObstacleData:
    """One obstacle part at the stage's quadrature samples: its poses and its support box (pruning)."""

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


def _obstacle_data(scenario: Scenario, obstacle: Obstacle, t: np.ndarray, reach_fp: float) -> list[ObstacleData]:
    """The rows of ``obstacle``: one per part (:func:`planner.formulation.uncertainty.obstacle_parts`)."""
    g = obstacle_geometry(obstacle, footprint_of(scenario.ego))
    ra = g.a * (1.0 + PRUNE_REACH * g.d) + reach_fp
    rb = g.b * (1.0 + PRUNE_REACH * g.d) + reach_fp
    rows = []
    for c, s in obstacle_parts(scenario, obstacle, t):
        hx = np.abs(s[:, 2]) * ra + np.abs(s[:, 3]) * rb
        hy = np.abs(s[:, 3]) * ra + np.abs(s[:, 2]) * rb
        rows.append(ObstacleData(shape_code(obstacle), g.a, g.b, g.d, c, ra, rb,
                                 s.astype(np.float32), hx.astype(np.float32), hy.astype(np.float32)))
    return rows


class _ObstacleTable:
    """The obstacles of one call stacked for :func:`_severity_sums` (O obstacles)."""

    def __init__(self, items: list[ObstacleData], n_t: int) -> None:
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
class Samples:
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


def prepare_samples(xs: np.ndarray, centre: float, chunk: int) -> Samples:
    """:class:`Samples` of states ``xs`` (P, S, >=4), the pruning point ``centre`` [m] ahead of the rear axle."""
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
    return Samples(x, y, p, box)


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
    tab: _ObstacleTable, smp: Samples, ti: np.ndarray, weights: np.ndarray, chunk: int, offsets: tuple[float, ...],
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
    code: int, tab: _ObstacleTable, smp: Samples, ti: np.ndarray, weights: np.ndarray, chunk: int,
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
    tab: _ObstacleTable, smp: Samples, ti: np.ndarray, chunk: int, live: tuple[np.ndarray, np.ndarray],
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


class Roller:
    """Rolls batches of paths over stretches of control intervals and integrates J1 there.

    One RK4 step of eqs. (7)–(11) per control interval (vectorised over the batch), cubic Hermite
    states at the M quadrature samples of each interval, the trapezoidal rule of eq. (12).
    """

    def __init__(self, scenario: Scenario, obstacles: list[Obstacle], substeps: int,
                 memo: tuple[list[ObstacleKey], dict[ObstacleKey, ObstacleData]] | None = None,
                 kernels: _gk.GlobalKernels | None = None) -> None:
        """``memo``: the obstacles' keys and a store of their poses at the samples by key (a
        :class:`planner.search.stage_cache.StageCache`'s), looked up before they are computed and filled after."""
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
        data: list[ObstacleData] = []
        groups: list[int] = []
        self.keys: list[ObstacleKey] = []
        """The key of each row of :attr:`table` (:func:`part_keys`; with a memo only)."""
        for i, o in enumerate(obstacles):
            if memo is None:
                rows = _obstacle_data(scenario, o, self.t, self.reach_fp)
            else:
                rows = self._memoised(scenario, o, memo[0][i], memo[1])
            data += rows
            groups += [i] * len(rows)
        self.table = _ObstacleTable(data, self.t.size)
        self.groups = np.asarray(groups, dtype=np.int64)
        """(R,) the obstacle of ``obstacles`` each row of :attr:`table` belongs to (one row per part of
        an obstacle, :func:`planner.formulation.uncertainty.obstacle_parts`): an obstacle's term of
        J1 is the sum of its rows' terms (:meth:`by_obstacle`)."""
        self.n_obstacles = len(obstacles)
        self.par = (float(ego.wheelbase), float(ego.steering_lag))
        self.x0 = initial_state(ego)  # eq. (14)
        # eq. (12) by the trapezoidal rule over all N M + 1 samples (planner.formulation.problem), times the sample step
        self.weights = trapezoid_weights(self.n * substeps + 1) * self.hs
        th = np.arange(1, substeps + 1) / substeps  # sample positions inside an interval (its end included)
        # cubic Hermite basis (m, 4) for (start, dt * start slope, end, dt * end slope)
        self.hermite = np.stack([2 * th**3 - 3 * th**2 + 1, (th**3 - 2 * th**2 + th) * hz.dt,
                                 -2 * th**3 + 3 * th**2, (th**3 - th**2) * hz.dt], axis=1)
        start = prepare_samples(self.x0[None, None, :], self.centre, 1)
        self.start_terms = self.sums(start, np.array([0]), 1)[0]  # (O,)
        self.j1_start = float(self.start_terms.sum())

    def _memoised(self, scenario: Scenario, obstacle: Obstacle, key: ObstacleKey,
                  store: dict[ObstacleKey, ObstacleData]) -> list[ObstacleData]:
        """``obstacle``'s rows from ``store`` by their :func:`part_keys`, computed and stored where missing;
        their keys are appended to :attr:`keys`."""
        keys = part_keys(key, part_count(scenario, obstacle))
        if any(k not in store for k in keys):
            store.update(zip(keys, _obstacle_data(scenario, obstacle, self.t, self.reach_fp), strict=True))
        self.keys += keys
        return [store[k] for k in keys]

    def by_obstacle(self, terms: np.ndarray) -> np.ndarray:
        """(..., O) terms per row of :attr:`table` summed per obstacle: (..., number of obstacles)."""
        if terms.shape[-1] == self.n_obstacles and np.array_equal(self.groups, np.arange(self.n_obstacles)):
            return terms
        out = np.zeros(terms.shape[:-1] + (self.n_obstacles,))
        for row, i in enumerate(self.groups):
            out[..., i] += terms[..., row]
        return out

    def sums(self, smp: Samples, ti: np.ndarray, chunk: int, table: _ObstacleTable | None = None) -> np.ndarray:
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

    def prepared(self, start: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, Samples]:
        """Node states (Q, L + 1, 5) and the :class:`Samples` (:func:`prepare_samples`) of :meth:`rollout`;
        compiled, the samples are made in one call (:func:`planner.search.global_kernel.samples`)."""
        if self.kernels is None:
            xs, smp = self.rollout_numpy(start, u)
            return xs, prepare_samples(smp, self.centre, self.m)
        xs, fa, fb = _gk.roll(self.kernels, start, u, self.par, self.dt)
        x, y, p, box = _gk.samples(self.kernels, xs, fa, fb, self.hermite, self.centre)
        _heading_trig(p)
        return xs, Samples(x, y, p, box)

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
