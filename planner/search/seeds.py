"""Initial guesses for the level-1 global search: one per manoeuvre class.

J1 is non-convex: a local solver started driving straight stays behind the obstacle ahead, one
started swerving left ends on the left.  Each seed is a feasible trajectory (controls within
their bounds, states from integrating them) that follows a lateral offset from the ego's initial
line: straight on, braking, swerves left and right at several amplitudes, and passing each side
of the nearest obstacles ahead.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner import native as _kernel
from planner.model.scenario import Obstacle, Scenario
from planner.model.vehicle import NX, lateral_steering_cap, rk4_step, stacked_rhs

SWERVE_AMPLITUDES = (1.75, 3.5, 5.0)  # [m] lateral offsets, about half, one and 1.4 lanes
PASS_MARGIN = 0.4  # [m] clearance aimed for when passing beside an obstacle
MERGE_DISTANCE = 0.7  # [m] offsets closer than this give the same manoeuvre class


@dataclass(frozen=True)
class Seed:
    name: str
    controls: np.ndarray  # (N, 2)
    states: np.ndarray  # (N + 1, 5)


def _steering_bound(scenario: Scenario, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steering command bounds (lo, hi) at each ``speed``: eq. (13), and the lateral limit (95 %) above 0.1 m/s."""
    ego = scenario.ego
    lo = np.full(speed.shape, float(ego.steering_limits[0]))
    hi = np.full(speed.shape, float(ego.steering_limits[1]))
    if ego.lateral_accel_limit is not None:
        fast = speed > 0.1
        cap = lateral_steering_cap(ego.lateral_accel_limit, np.where(fast, speed, 1.0), ego.wheelbase) * 0.95
        lo = np.where(fast, np.maximum(lo, -cap), lo)
        hi = np.where(fast, np.minimum(hi, cap), hi)
    return lo, hi


def track_offsets(
    scenario: Scenario, offsets: Sequence[float], accels: Sequence[float], substeps: int = 2,
    kernel: str = "auto", kernel_cache: str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Controls (S, N, 2) and states (S, N + 1, 5) that steer onto lines ``offsets`` [m] left of the
    initial heading line, each holding its acceleration of ``accels`` (clipped to its bounds).

    A pure-pursuit law on the ego's rear axle with a speed-dependent look-ahead, clipped to the
    steering and lateral-acceleration limits; the S runs are integrated together (eqs. 7–11, RK4
    with ``substeps`` steps per control interval, as :func:`planner.model.vehicle.simulate`).
    ``kernel``: "auto" runs the loop as compiled C (:func:`tracking_kernel`, when a C compiler
    works: the same operations, with the C library's tan and atan where numpy has its own, so the
    runs agree to rounding, about 1e-15), "numpy" or "sx" in numpy (some 40 array operations per
    step whatever the batch).
    """
    ego = scenario.ego
    n, h = scenario.horizon.steps, scenario.horizon.dt
    phi0 = ego.heading
    p0 = np.asarray(ego.position, dtype=float)
    left = np.array([-math.sin(phi0), math.cos(phi0)])
    off = np.asarray(offsets, dtype=float).reshape(-1)
    a = np.clip(np.asarray(accels, dtype=float), *ego.accel_limits).reshape(-1)
    par = (float(ego.wheelbase), float(ego.steering_lag))
    fn = tracking_kernel(kernel_cache) if kernel == "auto" and off.size else None
    if fn is not None:
        return _track_c(fn, scenario, off, np.broadcast_to(a, off.shape), substeps)

    x = np.repeat(np.array([*ego.position, ego.heading, ego.speed, ego.steering], dtype=float)[:, None], off.size, 1)
    states = np.empty((off.size, n + 1, NX))
    controls = np.empty((off.size, n, 2))
    states[:, 0] = x.T
    for k in range(n):
        v = np.maximum(x[3], 0.5)
        look = np.maximum(1.2 * v, 5.0)
        err = (x[0] - p0[0]) * left[0] + (x[1] - p0[1]) * left[1] - off
        theta = np.arctan2(-err, look) - (x[2] - phi0)
        delta = np.arctan(2.0 * ego.wheelbase * np.sin(theta) / look)
        lo, hi = _steering_bound(scenario, x[3])
        u = np.stack([a, np.clip(delta, lo, hi)])
        for _ in range(substeps):
            x = rk4_step(stacked_rhs, x, u, par, h / substeps)
        controls[:, k] = u.T
        states[:, k + 1] = x.T
    return controls, states


# The loop of track_offsets in C, one run at a time: the same double-precision operations in the
# same order (no fused multiply-adds), eqs. (7)-(11) as planner.model.vehicle.bicycle_rhs and rk4_step.
_TRACK_SOURCE = r"""
#include <math.h>
#include <stdint.h>

static void rhs(const double *x, double a, double ds, double wb, double lag, double *f) {
  f[0] = x[3] * cos(x[2]);
  f[1] = x[3] * sin(x[2]);
  f[2] = x[3] * tan(x[4]) / wb;
  f[3] = a;
  f[4] = (ds - x[4]) / lag;
}

void sd_track(int64_t n_runs, int64_t n, int64_t substeps, const double *x0, const double *off, const double *acc,
              const double *geo, double *controls, double *states) {
  /* geo: p0 x, p0 y, left x, left y, phi0, wheelbase, lag, h, steering lo, hi, lateral limit (< 0: none) */
  const double p0x = geo[0], p0y = geo[1], lx = geo[2], ly = geo[3], phi0 = geo[4], wb = geo[5], lag = geo[6];
  const double h = geo[7], lo_s = geo[8], hi_s = geo[9], lat = geo[10], hs = h / (double)substeps;
  const double two_wb = 2.0 * wb, lat_wb = lat * wb;
  for (int64_t r = 0; r < n_runs; ++r) {
    double x[5], k1[5], k2[5], k3[5], k4[5], z[5];
    for (int i = 0; i < 5; ++i) x[i] = x0[i];
    double *st = states + r * (n + 1) * 5, *ct = controls + r * n * 2;
    for (int i = 0; i < 5; ++i) st[i] = x[i];
    for (int64_t k = 0; k < n; ++k) {
      const double v = x[3] > 0.5 ? x[3] : 0.5;
      const double look = 1.2 * v > 5.0 ? 1.2 * v : 5.0;
      const double err = (x[0] - p0x) * lx + (x[1] - p0y) * ly - off[r];
      const double theta = atan2(-err, look) - (x[2] - phi0);
      const double delta = atan(two_wb * sin(theta) / look);
      double lo = lo_s, hi = hi_s;
      if (lat >= 0.0 && x[3] > 0.1) {
        const double cap = atan(lat_wb / (x[3] * x[3])) * 0.95;  /* vehicle.lateral_steering_cap, as _steering_bound */
        lo = lo > -cap ? lo : -cap;
        hi = hi < cap ? hi : cap;
      }
      double ds = delta > lo ? delta : lo;
      ds = ds < hi ? ds : hi;
      const double a = acc[r];
      for (int64_t j = 0; j < substeps; ++j) {
        rhs(x, a, ds, wb, lag, k1);
        for (int i = 0; i < 5; ++i) z[i] = x[i] + hs / 2 * k1[i];
        rhs(z, a, ds, wb, lag, k2);
        for (int i = 0; i < 5; ++i) z[i] = x[i] + hs / 2 * k2[i];
        rhs(z, a, ds, wb, lag, k3);
        for (int i = 0; i < 5; ++i) z[i] = x[i] + hs * k3[i];
        rhs(z, a, ds, wb, lag, k4);
        for (int i = 0; i < 5; ++i) x[i] = x[i] + hs / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
      }
      ct[2 * k] = a;
      ct[2 * k + 1] = ds;
      for (int i = 0; i < 5; ++i) st[5 * (k + 1) + i] = x[i];
    }
  }
}
"""


def tracking_kernel(root: str | None = None) -> Any:
    """The compiled loop of :func:`track_offsets` (a ctypes function), or ``None`` (use numpy),
    by :func:`planner.native.c_function`."""
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    return _kernel.c_function(_TRACK_SOURCE, "sd_track", [i64, i64, i64, *([ptr] * 6)],
                              "the seeds' tracking kernel", root)


def _track_c(fn: Any, scenario: Scenario, off: np.ndarray, acc: np.ndarray,
             substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`track_offsets` by the compiled loop ``fn`` (:func:`tracking_kernel`)."""
    ego = scenario.ego
    n = scenario.horizon.steps
    phi0 = ego.heading
    lat = -1.0 if ego.lateral_accel_limit is None else float(ego.lateral_accel_limit)
    geo = np.array([*ego.position, -math.sin(phi0), math.cos(phi0), phi0, ego.wheelbase, ego.steering_lag,
                    scenario.horizon.dt, *ego.steering_limits, lat], dtype=np.float64)
    x0 = np.array([*ego.position, ego.heading, ego.speed, ego.steering], dtype=np.float64)
    off_c = np.ascontiguousarray(off, dtype=np.float64)
    acc_c = np.ascontiguousarray(acc, dtype=np.float64)
    controls = np.empty((off.size, n, 2))
    states = np.empty((off.size, n + 1, NX))
    fn(off.size, n, substeps, *(a.ctypes.data for a in (x0, off_c, acc_c, geo, controls, states)))
    return controls, states


def track_offset(
    scenario: Scenario, offset: float, accel: float = 0.0, substeps: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Controls (N, 2) and states (N + 1, 5) that steer onto a line ``offset`` [m] left of the initial
    heading line, ``accel`` held (:func:`track_offsets` for one line)."""
    u, x = track_offsets(scenario, [offset], [accel], substeps)
    return u[0], x[0]


def _lateral_extent(o: Obstacle, heading: float) -> float:
    """Half-extent of ``o`` across a line of direction ``heading`` [m]."""
    a, b = o.semi_axes
    rel = o.heading - heading
    return abs(a * math.sin(rel)) + abs(b * math.cos(rel))


def seed_offsets(scenario: Scenario, obstacles: list[Obstacle], nearest: int = 3) -> list[tuple[str, float]]:
    """Named lateral offsets: straight, swerves, and both sides of the ``nearest`` obstacles ahead."""
    ego = scenario.ego
    phi0 = ego.heading
    fwd = np.array([math.cos(phi0), math.sin(phi0)])
    left = np.array([-fwd[1], fwd[0]])
    p0 = np.asarray(ego.position)
    out: list[tuple[str, float]] = [("straight", 0.0)]
    for amp in SWERVE_AMPLITUDES:
        out += [(f"swerve_left_{amp:g}m", amp), (f"swerve_right_{amp:g}m", -amp)]
    ahead = []
    for o in obstacles:
        rel = np.asarray(o.position) - p0
        s = float(rel @ fwd)
        if s <= 0:
            continue
        t_meet = min(s / max(ego.speed, 1.0), scenario.horizon.duration)
        x, y, *_ = o.states(np.array(t_meet))
        lat = float((np.array([x, y]) - p0) @ left)
        ahead.append((s, o, lat))
    ahead.sort(key=lambda item: item[0])
    for _, o, lat in ahead[:nearest]:
        clear = _lateral_extent(o, phi0) + ego.width / 2 + PASS_MARGIN
        out += [(f"pass_{o.id}_left", lat + clear), (f"pass_{o.id}_right", lat - clear)]
    kept: list[tuple[str, float]] = []
    for name, off in out:
        if all(abs(off - k) >= MERGE_DISTANCE for _, k in kept):
            kept.append((name, off))
    return kept


MAX_SEEDS = 12
"""Seeds made at most (the braking one included)."""


def seed_runs(scenario: Scenario, obstacles: list[Obstacle],
              max_seeds: int = MAX_SEEDS) -> list[tuple[str, float, float]]:
    """The seeds to make, at most ``max_seeds``: (name, lateral offset [m], acceleration [m/s^2]) of
    each tracking run (:func:`track_offsets`), the braking one last."""
    named = seed_offsets(scenario, obstacles)[: max_seeds - 1]
    return [(name, float(off), 0.0) for name, off in named] + [("brake", 0.0, float(scenario.ego.accel_limits[0]))]


def make_seeds(scenario: Scenario, obstacles: list[Obstacle], max_seeds: int = MAX_SEEDS,
               kernel: str = "auto", kernel_cache: str | None = None) -> list[Seed]:
    """Seeds for the global search, the braking one included, at most ``max_seeds`` (tracked
    together; ``kernel``, ``kernel_cache``: as :func:`track_offsets`)."""
    runs = seed_runs(scenario, obstacles, max_seeds)
    u, x = track_offsets(scenario, [off for _, off, _ in runs], [acc for _, _, acc in runs],
                         kernel=kernel, kernel_cache=kernel_cache)
    return [Seed(name, u[i], x[i]) for i, (name, _, _) in enumerate(runs)]
