"""The global stage of level 1: thousands of control profiles rolled out and scored before any local solve.

J1 of eq. (12) has one local minimum per manoeuvre class, and a gap that only a sharp, well-timed
steering profile threads is a narrow basin a handful of seeds can miss.  This stage evaluates a
large structured set of feasible control profiles at once and keeps the best few of each distinct
manoeuvre class (:mod:`planner.manoeuvre`) for the local solver to refine:

* **Profiles** (controls ``(N, 2)``, piecewise constant per control interval of the scenario's
  horizon): the steering command constant on each of ``segments`` equal stretches of the horizon,
  taking each of ``levels`` values evenly spread over its admissible range (all combinations),
  with zero acceleration; the same with the largest braking and the largest acceleration on a
  coarser steering grid (``accel_levels`` values); and the manoeuvre seeds of
  :mod:`planner.seeds`.  Every profile respects the bounds of eq. (13) and the
  lateral-acceleration limit: the steering command is capped at ``atan(a_lat L / v_max^2)`` for
  the profile's largest speed, and since the steering state of eq. (11) is a running average of
  past commands (and of ``delta_0``), it stays within that cap too.  Braking stops at v = 0.
* **Rollout**: eqs. (7)–(11) (:func:`planner.vehicle.bicycle_rhs`, one RK4 step per control
  interval, :func:`planner.vehicle.rk4_step`) vectorised over profiles in numpy.  Profiles that
  share their first segments share that part of the rollout and of the J1 sum (a prefix tree),
  so the grid costs about a third of independent rollouts.
* **J1 of eq. (12)**: the trapezoidal rule on M samples per control interval, M chosen like the
  planner's quadrature (samples at most ``sample_spacing`` of travel apart and at least
  ``samples_per_feature`` across the narrowest obstacle: no tunnelling).  States between the RK4
  nodes come from cubic Hermite interpolation with the model's derivatives at the nodes (error
  O(h^4), millimetres).  The integrand is :func:`planner.severity.obstacle_severity` on numpy,
  evaluated only on (profile, sample, obstacle) triples that an exact bounding box of the
  obstacle's support (where its shape value exceeds 1e-16, grown by the footprint) does not rule
  out; a first test of each obstacle against the box around all profiles at each sample time
  skips whole time slices, so the cost grows with the obstacles actually near the paths.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from planner.evaluate import (
    footprint_of,
    obstacle_geometry,
    obstacle_samples,
    relevant_obstacles,
    shape_code,
)
from planner.manoeuvre import Manoeuvre, class_codes
from planner.problem import initial_state, reachable_speed, trapezoid_weights
from planner.scenario import Obstacle, Scenario
from planner.seeds import make_seeds
from planner.severity import obstacle_severity
from planner.vehicle import NU, NX, bicycle_rhs, rk4_step

# exp(-(e/d)^4) < 1e-8 once e > d * (ln 1e8)^(1/4): there cs^2 < 1e-16 C^2 V_r^2, nothing J1 can see
PRUNE_REACH = float(np.log(1e8) ** 0.25)


@dataclass(frozen=True)
class GlobalStageOptions:
    """Settings of :func:`global_stage`."""

    beam_segments: int = 9
    """Stretches of the horizon with their own steering command (:func:`beam_search`)."""
    beam_levels: int = 5
    """Steering commands per stretch, evenly spread over the admissible range."""
    accel_fractions: tuple[float, ...] = (1.0,)
    """Acceleration families: these fractions of a_min and of a_max (eq. 13), and zero."""
    beam_width: int = 100
    """Paths kept per acceleration family after each stretch (distinct state cells)."""
    bin_lateral: float = 0.5
    """[m] cell size of the lateral offset from the initial line (paths in one cell are merged)."""
    bin_heading: float = 0.08
    """[rad] cell size of the heading."""
    bin_steering: float = 0.1
    """[rad] cell size of the steering angle."""
    segments: int = 5
    """Stretches shared in the prefix tree of the seeds and extra profiles."""
    polish_rounds: int = 2
    """Rounds of the local pattern search on the best distinct profiles (:func:`polish`)."""
    polish_profiles: int = 4
    """Distinct best profiles polished."""
    polish_random: int = 4
    """Random neighbours per profile and round (besides the 12 structured ones)."""
    seeds: bool = True
    """Include the manoeuvre seeds of :mod:`planner.seeds`."""
    keep_per_class: int = 2
    """Best profiles kept of each manoeuvre class."""
    max_classes: int = 8
    """Classes returned (the best ones by their best J1)."""
    classify_top: int = 160
    """Only the best this many profiles are classified (the classes of worse ones cannot make the cut)."""
    min_separation: float = 0.5
    """[m] a profile is kept only if its path leaves every kept one by more than this somewhere
    (classes that differ only in whether a far obstacle counts as passed are then not kept twice)."""
    sample_spacing: float = 0.35
    """Largest ego travel [m] between two samples of the J1 quadrature."""
    samples_per_feature: float = 8.0
    """At least this many samples across the narrowest obstacle."""
    max_substeps: int = 12
    extra_profiles: np.ndarray | None = field(default=None, compare=False)
    """Optional (P, N, 2) controls evaluated as well (e.g. the previous plan's)."""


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


# --------------------------------------------------------------------------- quadrature


def quadrature_substeps(scenario: Scenario, obstacles: list[Obstacle], options: GlobalStageOptions) -> int:
    """M samples per control interval: at most ``sample_spacing`` of travel apart, and at least
    ``samples_per_feature`` across the narrowest obstacle (core plus fuzzy band, grown by the footprint)."""
    ego = scenario.ego
    fp = footprint_of(ego)
    spacing = options.sample_spacing
    for o in obstacles:
        g = obstacle_geometry(o, fp)
        spacing = min(spacing, 2.0 * min(g.a, g.b) * (1.0 + g.d) / options.samples_per_feature)
    vmax = reachable_speed(ego, scenario.horizon.duration)
    return int(min(options.max_substeps, max(1, math.ceil(vmax * scenario.horizon.dt / spacing - 1e-9))))


def _rhs(x: np.ndarray, u: np.ndarray, p: tuple[float, float]) -> np.ndarray:
    """Eqs. (7)–(11) on stacked arrays: ``x`` (5, ...), ``u`` (2, ...) -> (5, ...)."""
    return np.stack(bicycle_rhs(x, u, p[0], p[1]))


class _Integrand:
    """Sum over obstacles of cs_i^2 (eq. 12's integrand) at batches of samples, with pruning."""

    def __init__(self, scenario: Scenario, obstacles: list[Obstacle], t: np.ndarray) -> None:
        fp = footprint_of(scenario.ego)
        self.offsets = tuple(float(o) for o in fp.offsets)
        # the pruning test is made at the middle of the footprint points, grown by their spread
        self.centre = 0.5 * (min(self.offsets) + max(self.offsets))
        reach_fp = 0.5 * (max(self.offsets) - min(self.offsets))
        self.items = []
        for o in obstacles:
            g = obstacle_geometry(o, fp)
            c = scenario.severity_value(o)
            ra = g.a * (1.0 + PRUNE_REACH * g.d) + reach_fp  # support box in the obstacle's frame
            rb = g.b * (1.0 + PRUNE_REACH * g.d) + reach_fp
            s = obstacle_samples(o, t)  # (T, 6)
            # world-axis half extents of the rotated support box at each time
            hx = np.abs(s[:, 2]) * ra + np.abs(s[:, 3]) * rb
            hy = np.abs(s[:, 3]) * ra + np.abs(s[:, 2]) * rb
            self.items.append((shape_code(o), g, c, ra, rb, s, hx, hy))

    def __call__(self, xs: np.ndarray, ti: np.ndarray, weights: np.ndarray, chunk: int = 1) -> np.ndarray:
        """Quadrature sums ``sum_j weights_j sum_i cs_i^2(sample j)`` of P paths, shape (P,).

        ``xs`` (P, S, >=4) states at the sample times of indices ``ti`` (S,), ``weights`` (S,) [s].
        Pruning in two levels: each run of ``chunk`` consecutive samples of a path (S a multiple of
        it) is boxed and tested against the obstacle's support box over those times; only the
        samples of runs that pass are tested one by one, in the obstacle's frame.  The tests run in
        single precision with a 1 cm margin, and so does the severity of the pairs that pass (positions
        within 10 um, relative errors of 1e-6, far below the quadrature's); the sums are double.
        """
        n_p, n_s = xs.shape[:2]
        n_c = n_s // chunk
        ch, sh = np.cos(xs[..., 2]), np.sin(xs[..., 2])
        x = (xs[..., 0] + self.centre * ch).astype(np.float32)
        y = (xs[..., 1] + self.centre * sh).astype(np.float32)
        xs32 = xs[..., :4].astype(np.float32)
        xr, yr = x.reshape(n_p, n_c, chunk), y.reshape(n_p, n_c, chunk)
        bx_lo, bx_hi = xr.min(axis=2), xr.max(axis=2)  # (P, C) box of each run of each path
        by_lo, by_hi = yr.min(axis=2), yr.max(axis=2)
        gx_lo, gx_hi = bx_lo.min(axis=0), bx_hi.max(axis=0)  # (C,) box of all paths
        gy_lo, gy_hi = by_lo.min(axis=0), by_hi.max(axis=0)
        tc = ti.reshape(n_c, chunk)
        rows: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        for shape, g, c, ra, rb, s, hx, hy in self.items:
            ox, oy = s[tc, 0], s[tc, 1]  # (C, chunk)
            ox_lo, ox_hi = (ox - hx[tc]).min(axis=1), (ox + hx[tc]).max(axis=1)
            oy_lo, oy_hi = (oy - hy[tc]).min(axis=1), (oy + hy[tc]).max(axis=1)
            live = np.flatnonzero((gx_lo <= ox_hi) & (gx_hi >= ox_lo) & (gy_lo <= oy_hi) & (gy_hi >= oy_lo))
            if live.size == 0:
                continue
            hit = ((bx_lo[:, live] <= ox_hi[live]) & (bx_hi[:, live] >= ox_lo[live])
                   & (by_lo[:, live] <= oy_hi[live]) & (by_hi[:, live] >= oy_lo[live]))
            pq, pc = np.nonzero(hit)
            if pq.size == 0:
                continue
            pi = np.repeat(pq, chunk)
            sj = (live[pc][:, None] * chunk + np.arange(chunk)).reshape(-1)
            st = s[ti[sj]]
            dx = x[pi, sj] - st[:, 0].astype(np.float32)
            dy = y[pi, sj] - st[:, 1].astype(np.float32)
            cs, sn = st[:, 2].astype(np.float32), st[:, 3].astype(np.float32)
            keep = (np.abs(dx * cs + dy * sn) <= ra + 0.01) & (np.abs(dy * cs - dx * sn) <= rb + 0.01)
            pi, sj = pi[keep], sj[keep]
            if pi.size == 0:
                continue
            p = xs32[pi, sj]
            q = st[keep].astype(np.float32)
            val = obstacle_severity(
                shape, p[:, 0], p[:, 1], p[:, 2], p[:, 3], self.offsets,
                q[:, 0], q[:, 1], q[:, 2], q[:, 3], q[:, 4], q[:, 5], g.a, g.b, g.d, c, squared=True,
            )
            rows.append(pi)
            vals.append(val * weights[sj])
        if not rows:
            return np.zeros(n_p)
        return np.bincount(np.concatenate(rows), weights=np.concatenate(vals), minlength=n_p)


# --------------------------------------------------------------------------- profiles


def _steering_cap(scenario: Scenario, vmax: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Admissible steering command range (lo, hi) per profile of largest speed ``vmax`` [m/s].

    Eq. (13) bounds, tightened so that ``|v^2 tan(delta) / L|`` stays within the lateral limit.
    """
    ego = scenario.ego
    lo = np.full(vmax.shape, float(ego.steering_limits[0]))
    hi = np.full(vmax.shape, float(ego.steering_limits[1]))
    if ego.lateral_accel_limit is not None:
        cap = np.arctan(ego.lateral_accel_limit * ego.wheelbase / np.maximum(vmax, 1e-3) ** 2) * 0.999
        lo, hi = np.maximum(lo, -cap), np.minimum(hi, cap)
    return lo, hi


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
    return scenario.ego.speed + np.concatenate([[0.0], np.cumsum(accel) * scenario.horizon.dt])


def segment_bounds(steps: int, segments: int) -> np.ndarray:
    """Control-interval indices where the steering stretches begin and end, (segments + 1,)."""
    return np.unique(np.linspace(0, steps, min(segments, steps) + 1).round().astype(int))


def _feasible(scenario: Scenario, controls: np.ndarray) -> np.ndarray:
    """Controls clipped to eq. (13), with no reversing and the lateral cap of :func:`_steering_cap`."""
    ego, dt = scenario.ego, scenario.horizon.dt
    u = np.array(controls, dtype=float)
    u[..., 0] = np.clip(u[..., 0], *ego.accel_limits)
    v = np.full(u.shape[0], float(ego.speed))
    vmax = v.copy()
    for k in range(u.shape[1]):
        u[:, k, 0] = np.maximum(u[:, k, 0], -v / dt)
        v = v + u[:, k, 0] * dt
        vmax = np.maximum(vmax, v)
    lo, hi = _steering_cap(scenario, vmax)
    u[..., 1] = np.clip(u[..., 1], lo[:, None], hi[:, None])
    return u


# --------------------------------------------------------------------------- evaluation


def _unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first index, inverse) of the distinct rows of a 2-D float array (exact, by bytes)."""
    rows = np.ascontiguousarray(rows + 0.0)  # -0.0 -> 0.0
    view = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).reshape(-1)
    _, first, inverse = np.unique(view, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


@dataclass
class _Evaluation:
    j1: np.ndarray  # (P,)
    node_of: list[np.ndarray]  # per level: (P,) node index of each profile
    level_states: list[np.ndarray]  # per level: (n_nodes, seg + 1, 5) states at its interval boundaries


class _Roller:
    """Rolls batches of paths over stretches of control intervals and integrates J1 there.

    One RK4 step of eqs. (7)–(11) per control interval (vectorised over the batch), cubic Hermite
    states at the M quadrature samples of each interval, the trapezoidal rule of eq. (12).
    """

    def __init__(self, scenario: Scenario, obstacles: list[Obstacle], substeps: int) -> None:
        ego, hz = scenario.ego, scenario.horizon
        self.n, self.m, self.dt = hz.steps, substeps, hz.dt
        self.hs = hz.dt / substeps
        self.integrand = _Integrand(scenario, obstacles, np.linspace(0.0, hz.duration, self.n * substeps + 1))
        self.par = (float(ego.wheelbase), float(ego.steering_lag))
        self.x0 = initial_state(ego)  # eq. (14)
        # eq. (12) by the trapezoidal rule over all N M + 1 samples (planner.problem), times the sample step
        self.weights = trapezoid_weights(self.n * substeps + 1) * self.hs
        th = np.arange(1, substeps + 1) / substeps  # sample positions inside an interval (its end included)
        self.hermite = (2 * th**3 - 3 * th**2 + 1, th**3 - 2 * th**2 + th, -2 * th**3 + 3 * th**2, th**3 - th**2)
        self.j1_start = float(self.integrand(self.x0[None, None, :], np.array([0]), self.weights[:1])[0])

    def advance(self, start: np.ndarray, u: np.ndarray, k0: int) -> tuple[np.ndarray, np.ndarray]:
        """Paths from states ``start`` (Q, 5) under controls ``u`` (Q, L, 2) on intervals k0..k0+L-1.

        Returns the states at the L + 1 interval boundaries (Q, L + 1, 5) and the J1 of eq. (12)
        accumulated over those intervals (Q,) (the sample at the start is the previous stretch's).
        """
        q, n_l = u.shape[:2]
        dt, m = self.dt, self.m
        xs = np.empty((q, n_l + 1, NX))
        xs[:, 0] = start
        x = start.T
        for j in range(n_l):
            x = rk4_step(_rhs, x, u[:, j].T, self.par, dt)
            xs[:, j + 1] = x.T
        # cubic Hermite between the nodes of each interval, with the derivatives under its control
        ut = u.transpose(2, 0, 1)
        fa = _rhs(xs[:, :-1].transpose(2, 0, 1), ut, self.par).transpose(1, 2, 0)[:, :, None, :4]
        fb = _rhs(xs[:, 1:].transpose(2, 0, 1), ut, self.par).transpose(1, 2, 0)[:, :, None, :4]
        a, b = xs[:, :-1, None, :4], xs[:, 1:, None, :4]
        h00, h10, h01, h11 = (h[:, None] for h in self.hermite)
        samples = (h00 * a + h10 * dt * fa + h01 * b + h11 * dt * fb).reshape(q, n_l * m, 4)
        ti = np.arange(k0 * m + 1, (k0 + n_l) * m + 1)
        return xs, self.integrand(samples, ti, self.weights[ti], chunk=m)


def evaluate_profiles(
    scenario: Scenario, controls: np.ndarray, substeps: int, obstacles: list[Obstacle], bounds: np.ndarray,
    roller: _Roller | None = None,
) -> _Evaluation:
    """J1 (eq. 12) of every profile in ``controls`` (P, N, 2), sharing common prefixes.

    The horizon is cut at the control-interval indices ``bounds``; profiles equal up to a cut share
    the rollout and the J1 sum up to there.
    """
    n_p = controls.shape[0]
    roller = roller or _Roller(scenario, obstacles, substeps)
    j1_nodes = np.array([roller.j1_start])
    parent = np.zeros(n_p, dtype=np.int64)
    states_start = roller.x0[None, :]
    node_of: list[np.ndarray] = []
    level_states: list[np.ndarray] = []
    for k0, k1 in zip(bounds[:-1], bounds[1:], strict=True):
        seg = controls[:, k0:k1, :].reshape(n_p, -1)
        first, inverse = _unique_rows(np.concatenate([parent[:, None].astype(float), seg], axis=1))
        xs, dj1 = roller.advance(states_start[parent[first]], controls[first, k0:k1, :], int(k0))
        j1_nodes = j1_nodes[parent[first]] + dj1
        node_of.append(inverse)
        level_states.append(xs)
        parent = inverse
        states_start = xs[:, -1]
    return _Evaluation(j1_nodes[parent], node_of, level_states)


@dataclass(frozen=True)
class _Leaves:
    controls: np.ndarray  # (B, N, 2)
    states: np.ndarray  # (B, N + 1, 5)
    j1: np.ndarray  # (B,)
    sources: list[str]
    nodes: int


def _truncate(cells: np.ndarray, j1: np.ndarray, width: int, rng: np.random.Generator) -> np.ndarray:
    """At most ``width`` of ``cells``: the better half by J1 so far, the rest drawn evenly from the others.

    Many paths have J1 = 0 so far; ranking those by J1 alone would keep an arbitrary subset of them,
    the draw keeps the survivors spread over the reachable states.
    """
    if cells.size <= width:
        return cells
    order = cells[np.argsort(j1[cells], kind="stable")]
    half = width // 2
    rest = order[half:]
    pick = rng.choice(rest.size, size=width - half, replace=False)
    return np.concatenate([order[:half], rest[np.sort(pick)]])


def beam_search(scenario: Scenario, roller: _Roller, options: GlobalStageOptions) -> _Leaves:
    """Dynamic programming over the steering grid: the stage's main profile family.

    The horizon is cut into ``beam_segments`` stretches; on each, every kept path branches into
    ``beam_levels`` steering commands spread over the admissible range (eq. 13 and the lateral
    limit), under each of the acceleration families (zero, and ``accel_fractions`` of full braking
    and of full acceleration, each held until the ego would stop).  After
    each stretch, paths that end in the same cell of (family, lateral offset, heading, steering
    angle) have the same future, so only the one with the least J1 so far is kept; at most
    ``beam_width`` cells per family survive (least J1 first).  The grid thus covers
    ``beam_levels ** beam_segments`` profiles per family with the work of ``beam_width * beam_levels``
    per stretch; the last stretch's children are all complete profiles.
    """
    ego, hz = scenario.ego, scenario.horizon
    n = hz.steps
    bounds = segment_bounds(n, options.beam_segments)
    fams: list[tuple[float, np.ndarray, np.ndarray]] = []
    accels = [a * f for a in ego.accel_limits for f in options.accel_fractions] + [0.0]
    accels = [a for a in accels if a == 0.0 or abs(a) > 1e-9]
    for a in dict.fromkeys(accels):
        acc = _accel_profile(scenario, a)
        lo, hi = _steering_cap(scenario, np.array([_speeds(scenario, acc).max()]))
        frac = np.linspace(-1.0, 1.0, options.beam_levels) if options.beam_levels > 1 else np.zeros(1)
        fams.append((a, acc, np.where(frac < 0, -frac * lo[0], frac * hi[0]) + 0.0))
    n_f, n_v = len(fams), options.beam_levels
    acc_table = np.stack([f[1] for f in fams])  # (F, N)
    val_table = np.stack([f[2] for f in fams])  # (F, V)
    left = np.array([-math.sin(ego.heading), math.cos(ego.heading)])
    p0 = np.asarray(ego.position, dtype=float)
    rng = np.random.default_rng(0)  # deterministic: the same scenario gives the same profiles
    fam = np.arange(n_f)
    start = np.repeat(roller.x0[None, :], n_f, axis=0)
    j1 = np.full(n_f, roller.j1_start)
    history: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per stretch: parent, value index, states
    nodes = 0
    for s_i, (k0, k1) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        q = fam.size
        par = np.repeat(np.arange(q), n_v)
        vi = np.tile(np.arange(n_v), q)
        cf = fam[par]
        u = np.empty((q * n_v, k1 - k0, NU))
        u[..., 0] = acc_table[cf, k0:k1]
        u[..., 1] = val_table[cf, vi][:, None]
        xs, dj1 = roller.advance(start[par], u, int(k0))
        cj1 = j1[par] + dj1
        nodes += q * n_v
        keep = np.arange(q * n_v)
        if s_i < len(bounds) - 2:  # merge paths that end in the same cell; the last stretch keeps all
            end = xs[:, -1]
            lat = np.round((end[:, :2] - p0) @ left / options.bin_lateral)
            hdg = np.round((end[:, 2] - ego.heading) / options.bin_heading)
            st = np.round(end[:, 4] / options.bin_steering)
            cell = np.stack([cf, lat, hdg, st], axis=1)
            order = np.lexsort((cj1, *cell.T[::-1]))
            cs = cell[order]
            first = np.ones(order.size, dtype=bool)
            first[1:] = np.any(cs[1:] != cs[:-1], axis=1)
            keep = order[first]
            kept = []
            for f in range(n_f):  # at most beam_width cells per family
                kept.append(_truncate(keep[cf[keep] == f], cj1, options.beam_width, rng))
            keep = np.concatenate(kept)
        history.append((par[keep], vi[keep], xs[keep]))
        fam, start, j1 = cf[keep], xs[keep, -1], cj1[keep]
    # backtrack the leaves
    b = fam.size
    states = np.empty((b, n + 1, NX))
    controls = np.empty((b, n, NU))
    states[:, 0] = roller.x0
    idx = np.arange(b)
    for (par_k, vi_k, xs_k), k0, k1 in zip(history[::-1], bounds[-2::-1], bounds[:0:-1], strict=True):
        states[:, k0 + 1 : k1 + 1] = xs_k[idx, 1:]
        controls[:, k0:k1, 1] = val_table[fam, vi_k[idx]][:, None]
        idx = par_k[idx]
    controls[..., 0] = acc_table[fam]
    sources = [f"beam a={fams[f][0]:+g}" for f in fam]
    return _Leaves(controls, states, j1, sources, nodes)


def _variants(scenario: Scenario, u: np.ndarray, rng: np.random.Generator, count: int) -> np.ndarray:
    """(count + 12, N, 2) neighbours of the controls ``u`` (N, 2) for the pattern search.

    Its acceleration held at 8 levels across [a_min, a_max] (the steering kept), its steering
    scaled by 0.85 and 1.15 and shifted one interval earlier and later, and ``count`` random smooth
    perturbations (steering through 7 knots, 15 % of its range, and the acceleration by 15 %).
    """
    ego, n = scenario.ego, u.shape[0]
    lo_a, hi_a = ego.accel_limits
    lo_s, hi_s = ego.steering_limits
    out = [np.stack([np.full(n, a), u[:, 1]], axis=1) for a in np.linspace(lo_a, hi_a, 8)]
    for f in (0.85, 1.15):
        out.append(np.stack([u[:, 0], u[:, 1] * f], axis=1))
    out.append(np.stack([u[:, 0], np.concatenate([u[1:, 1], u[-1:, 1]])], axis=1))
    out.append(np.stack([u[:, 0], np.concatenate([u[:1, 1], u[:-1, 1]])], axis=1))
    t = (np.arange(n) + 0.5) / n
    knots = np.linspace(0.0, 1.0, 7)
    for _ in range(count):
        ds = np.interp(t, knots, rng.normal(0.0, 0.15 * (hi_s - lo_s), size=knots.size))
        da = rng.normal(0.0, 0.15 * (hi_a - lo_a))
        out.append(np.stack([u[:, 0] + da, u[:, 1] + ds], axis=1))
    return np.stack(out)


def polish(
    scenario: Scenario, controls: np.ndarray, j1: np.ndarray, roller: _Roller, obstacles: list[Obstacle],
    options: GlobalStageOptions,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """A few rounds of pattern search around the profiles ``controls`` (K, N, 2) of J1 ``j1`` (K,).

    J1 is continuous in the controls, and the grid's discrete levels (a handful of accelerations and
    steering commands) leave a little on the table; every round evaluates the neighbours of
    :func:`_variants` of each profile (made feasible) and moves to the best one when it is better.
    Returns the improved controls, their states (K, N + 1, 5), J1 and the profiles evaluated.
    """
    rng = np.random.default_rng(1)
    hz = scenario.horizon
    x0 = initial_state(scenario.ego)
    cur, cur_j1 = controls.copy(), j1.copy()
    evaluated = 0
    bounds = segment_bounds(hz.steps, options.segments)
    for _ in range(options.polish_rounds):
        cand = np.concatenate([_variants(scenario, u, rng, options.polish_random) for u in cur])
        per = cand.shape[0] // cur.shape[0]
        cand = _feasible(scenario, cand)
        ev = evaluate_profiles(scenario, cand, roller.m, obstacles, bounds, roller)
        evaluated += cand.shape[0]
        best = ev.j1.reshape(cur.shape[0], per).argmin(axis=1)
        for k, b in enumerate(best):
            if ev.j1[k * per + b] < cur_j1[k]:
                cur[k], cur_j1[k] = cand[k * per + b], ev.j1[k * per + b]
    ev = evaluate_profiles(scenario, cur, roller.m, obstacles, bounds, roller)
    return cur, _states_of(ev, x0, np.arange(cur.shape[0])), ev.j1, evaluated


def _states_of(ev: _Evaluation, x0: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(len(idx), N + 1, 5) node states of the profiles ``idx`` from the prefix tree."""
    parts = [np.broadcast_to(x0, (idx.size, 1, NX))]
    for nodes, xs in zip(ev.node_of, ev.level_states, strict=True):
        parts.append(xs[nodes[idx], 1:])
    return np.concatenate(parts, axis=1)


def _same_path(a: np.ndarray, b: np.ndarray, tol: float = 0.25) -> bool:
    """Whether two (N + 1, 5) node-state paths stay within ``tol`` [m] of each other."""
    return bool(np.max(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])) < tol)


def global_stage(scenario: Scenario, options: GlobalStageOptions | None = None) -> GlobalStageResult:
    """Evaluate the structured profile set of ``scenario`` and keep the best few of each class.

    Uses the scenario's horizon (N intervals of ``dt``); returns controls (N, 2) per profile.
    See the module docstring for the families, the quadrature and the pruning.
    """
    options = options or GlobalStageOptions()
    t_start = time.perf_counter()
    ego, hz = scenario.ego, scenario.horizon
    fp = footprint_of(ego)
    obstacles = relevant_obstacles(scenario, fp)
    m = quadrature_substeps(scenario, obstacles, options)
    roller = _Roller(scenario, obstacles, m)
    leaves = beam_search(scenario, roller, options)
    extra: list[np.ndarray] = []
    sources: list[str] = []
    if options.seeds:
        for sd in make_seeds(scenario, obstacles):
            extra.append(sd.controls)
            sources.append(f"seed {sd.name}")
    if options.extra_profiles is not None:
        ex = np.asarray(options.extra_profiles, dtype=float).reshape(-1, hz.steps, NU)
        extra += list(ex)
        sources += ["extra"] * ex.shape[0]
    controls, j1, all_states = leaves.controls, leaves.j1, leaves.states
    if extra:
        ctrl_x = _feasible(scenario, np.stack(extra))
        ev = evaluate_profiles(scenario, ctrl_x, m, obstacles, segment_bounds(hz.steps, options.segments), roller)
        states_x = _states_of(ev, roller.x0, np.arange(ctrl_x.shape[0]))
        controls = np.concatenate([controls, ctrl_x])
        j1 = np.concatenate([j1, ev.j1])
        all_states = np.concatenate([all_states, states_x])
    sources = leaves.sources + sources
    if options.polish_rounds > 0 and options.polish_profiles > 0:
        # the best distinct profiles, polished, join the pool (their originals stay)
        order = np.argsort(j1, kind="stable")
        chosen: list[int] = []
        for i in order:
            if len(chosen) >= options.polish_profiles:
                break
            if all(not _same_path(all_states[i], all_states[c], options.min_separation) for c in chosen):
                chosen.append(int(i))
        pc, ps, pj, n_polish = polish(scenario, controls[chosen], j1[chosen], roller, obstacles, options)
        controls = np.concatenate([controls, pc])
        all_states = np.concatenate([all_states, ps])
        j1 = np.concatenate([j1, pj])
        sources += [f"polished {sources[c]}" for c in chosen]
        evaluated_extra = n_polish
    else:
        evaluated_extra = 0
    n_p = controls.shape[0]
    top = min(options.classify_top, n_p)
    idx = np.argpartition(j1, top - 1)[:top] if top < n_p else np.arange(n_p)
    idx = idx[np.argsort(j1[idx], kind="stable")]
    states = all_states[idx]
    t_nodes = np.arange(hz.steps + 1) * hz.dt
    codes = class_codes(scenario, t_nodes, states, obstacles)
    keys = codes.keys()
    kept: list[Profile] = []
    per_class: dict[int, int] = {}
    for r, p in enumerate(idx):
        c = int(keys[r])
        if c not in per_class and len(per_class) >= options.max_classes:
            continue
        if per_class.get(c, 0) >= options.keep_per_class:
            continue
        if any(_same_path(k.states, states[r], options.min_separation) for k in kept):
            continue  # another profile kept already follows (almost) the same path
        per_class[c] = per_class.get(c, 0) + 1
        kept.append(Profile(controls[p].copy(), states[r].copy(), float(j1[p]), codes.manoeuvre(r), sources[p]))
    return GlobalStageResult(kept, n_p + evaluated_extra, time.perf_counter() - t_start, m, int(np.unique(keys).size),
                             leaves.nodes)
