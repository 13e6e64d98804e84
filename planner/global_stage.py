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
from planner.scenario import Obstacle, Scenario
from planner.seeds import make_seeds
from planner.severity import obstacle_severity
from planner.vehicle import NU, NX, bicycle_rhs, rk4_step

# exp(-(e/d)^4) < 1e-8 once e > d * (ln 1e8)^(1/4): there cs^2 < 1e-16 C^2 V_r^2, nothing J1 can see
PRUNE_REACH = float(np.log(1e8) ** 0.25)


@dataclass(frozen=True)
class GlobalStageOptions:
    """Settings of :func:`global_stage`."""

    segments: int = 5
    """Stretches of the horizon with their own steering command in the grid families."""
    levels: int = 5
    """Steering values per stretch at zero acceleration (``levels ** segments`` profiles)."""
    accel_levels: int = 3
    """Steering values per stretch with full braking and with full acceleration."""
    seeds: bool = True
    """Include the manoeuvre seeds of :mod:`planner.seeds`."""
    keep_per_class: int = 2
    """Best profiles kept of each manoeuvre class."""
    max_classes: int = 8
    """Classes returned (the best ones by their best J1)."""
    classify_top: int = 256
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
    vmax = ego.speed + max(ego.accel_limits[1], 0.0) * scenario.horizon.duration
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

    def __call__(self, xs: np.ndarray, ti: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Quadrature sums ``sum_j weights_j sum_i cs_i^2(sample j)`` of P paths, shape (P,).

        ``xs`` (P, S, >=4) states at the sample times of indices ``ti`` (S,), ``weights`` (S,) [s].
        The bounding tests run in single precision with a 1 cm margin; the severity of the pairs
        that pass is evaluated in double precision.
        """
        n_p = xs.shape[0]
        ch, sh = np.cos(xs[..., 2]), np.sin(xs[..., 2])
        x = (xs[..., 0] + self.centre * ch).astype(np.float32)
        y = (xs[..., 1] + self.centre * sh).astype(np.float32)
        xlo, xhi = x.min(axis=0), x.max(axis=0)  # (S,) box around all profiles at each time
        ylo, yhi = y.min(axis=0), y.max(axis=0)
        rows: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        for shape, g, c, ra, rb, s, hx, hy in self.items:
            st = s[ti]
            live = ((xlo <= st[:, 0] + hx[ti]) & (xhi >= st[:, 0] - hx[ti])
                    & (ylo <= st[:, 1] + hy[ti]) & (yhi >= st[:, 1] - hy[ti]))
            cols = np.flatnonzero(live)
            if cols.size == 0:
                continue
            sc = st[cols]
            sc32 = sc.astype(np.float32)
            dx = x[:, cols] - sc32[:, 0]
            dy = y[:, cols] - sc32[:, 1]
            u = dx * sc32[:, 2] + dy * sc32[:, 3]
            w = dy * sc32[:, 2] - dx * sc32[:, 3]
            pi, ci = np.nonzero((np.abs(u) <= ra + 0.01) & (np.abs(w) <= rb + 0.01))
            if pi.size == 0:
                continue
            sj = cols[ci]
            q = sc[ci]
            val = obstacle_severity(
                shape, xs[pi, sj, 0], xs[pi, sj, 1], xs[pi, sj, 2], xs[pi, sj, 3], self.offsets,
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


def grid_profiles(scenario: Scenario, options: GlobalStageOptions) -> tuple[np.ndarray, list[str]]:
    """The structured families: (P, N, 2) controls and one source label per family block."""
    ego, n = scenario.ego, scenario.horizon.steps
    bounds = segment_bounds(n, options.segments)
    n_seg = len(bounds) - 1
    blocks, labels = [], []
    accels = [(0.0, options.levels)]
    for a_ext in (ego.accel_limits[0], ego.accel_limits[1]):
        if abs(a_ext) > 1e-9 and options.accel_levels > 0:
            accels.append((a_ext, options.accel_levels))
    for a, lv in accels:
        acc = _accel_profile(scenario, a)
        lo, hi = _steering_cap(scenario, np.array([_speeds(scenario, acc).max()]))
        frac = np.linspace(-1.0, 1.0, lv) if lv > 1 else np.zeros(1)
        values = np.where(frac < 0, -frac * lo[0], frac * hi[0]) + 0.0
        combos = np.stack(np.meshgrid(*([values] * n_seg), indexing="ij"), axis=-1).reshape(-1, n_seg)
        steer = np.repeat(combos, np.diff(bounds), axis=1)  # (P, N)
        u = np.empty((steer.shape[0], n, NU))
        u[..., 0] = acc
        u[..., 1] = steer
        blocks.append(u)
        labels += [f"grid a={a:+g}"] * steer.shape[0]
    return np.concatenate(blocks), labels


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


def evaluate_profiles(
    scenario: Scenario, controls: np.ndarray, substeps: int, obstacles: list[Obstacle], bounds: np.ndarray
) -> _Evaluation:
    """J1 (eq. 12) of every profile in ``controls`` (P, N, 2), sharing common prefixes.

    The horizon is cut at the control-interval indices ``bounds``; profiles equal up to a cut share
    the rollout and the J1 sum up to there.
    """
    ego, hz = scenario.ego, scenario.horizon
    n_p, n = controls.shape[:2]
    m, dt = substeps, hz.dt
    hs = dt / m
    t = np.linspace(0.0, hz.duration, n * m + 1)
    integrand = _Integrand(scenario, obstacles, t)
    par = (float(ego.wheelbase), float(ego.steering_lag))
    x0 = np.array([*ego.position, ego.heading, ego.speed, ego.steering], dtype=float)
    theta = np.arange(1, m + 1) / m  # sample positions inside an interval (its end included)
    h00 = 2 * theta**3 - 3 * theta**2 + 1
    h10 = theta**3 - 2 * theta**2 + theta
    h01 = -2 * theta**3 + 3 * theta**2
    h11 = theta**3 - theta**2
    j1_nodes = integrand(x0[None, None, :], np.array([0]), np.array([0.5 * hs]))
    parent = np.zeros(n_p, dtype=np.int64)
    states_start = x0[None, :]
    node_of: list[np.ndarray] = []
    level_states: list[np.ndarray] = []
    for k0, k1 in zip(bounds[:-1], bounds[1:], strict=True):
        seg = controls[:, k0:k1, :].reshape(n_p, -1)
        first, inverse = _unique_rows(np.concatenate([parent[:, None].astype(float), seg], axis=1))
        u = controls[first, k0:k1, :]  # (Q, L, 2)
        xs = np.empty((first.size, k1 - k0 + 1, NX))
        xs[:, 0] = states_start[parent[first]]
        x = xs[:, 0].T
        for j in range(k1 - k0):
            x = rk4_step(_rhs, x, u[:, j].T, par, dt)
            xs[:, j + 1] = x.T
        # cubic Hermite between the nodes of each interval, with the derivatives under its control
        ut = u.transpose(2, 0, 1)
        fa = _rhs(xs[:, :-1].transpose(2, 0, 1), ut, par).transpose(1, 2, 0)[:, :, None, :4]
        fb = _rhs(xs[:, 1:].transpose(2, 0, 1), ut, par).transpose(1, 2, 0)[:, :, None, :4]
        a, b = xs[:, :-1, None, :4], xs[:, 1:, None, :4]
        samples = (h00[:, None] * a + h10[:, None] * dt * fa + h01[:, None] * b + h11[:, None] * dt * fb)
        samples = samples.reshape(first.size, (k1 - k0) * m, 4)
        ti = np.arange(k0 * m + 1, k1 * m + 1)
        w = np.full(ti.size, hs)  # trapezoidal weights
        if k1 == n:
            w[-1] = 0.5 * hs
        j1_nodes = j1_nodes[parent[first]] + integrand(samples, ti, w)
        node_of.append(inverse)
        level_states.append(xs)
        parent = inverse
        states_start = xs[:, -1]
    return _Evaluation(j1_nodes[parent], node_of, level_states)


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
    controls, sources = grid_profiles(scenario, options)
    extra = []
    if options.seeds:
        for sd in make_seeds(scenario, obstacles):
            extra.append(sd.controls)
            sources.append(f"seed {sd.name}")
    if options.extra_profiles is not None:
        ex = np.asarray(options.extra_profiles, dtype=float).reshape(-1, hz.steps, NU)
        extra += list(ex)
        sources += ["extra"] * ex.shape[0]
    if extra:
        controls = np.concatenate([controls, np.stack(extra)])
    controls = _feasible(scenario, controls)
    bounds = segment_bounds(hz.steps, options.segments)
    ev = evaluate_profiles(scenario, controls, m, obstacles, bounds)
    n_p = controls.shape[0]
    top = min(options.classify_top, n_p)
    idx = np.argpartition(ev.j1, top - 1)[:top] if top < n_p else np.arange(n_p)
    idx = idx[np.argsort(ev.j1[idx], kind="stable")]
    x0 = np.array([*ego.position, ego.heading, ego.speed, ego.steering], dtype=float)
    states = _states_of(ev, x0, idx)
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
        kept.append(Profile(controls[p].copy(), states[r].copy(), float(ev.j1[p]), codes.manoeuvre(r), sources[p]))
    return GlobalStageResult(kept, n_p, time.perf_counter() - t_start, m, int(np.unique(keys).size))
