"""Initial guesses for the level-1 global search: one per manoeuvre class.

J1 is non-convex: a local solver started driving straight stays behind the obstacle ahead, one
started swerving left ends on the left.  Each seed is a feasible trajectory (controls within
their bounds, states from integrating them) that follows a lateral offset from the ego's initial
line: straight on, braking, swerves left and right at several amplitudes, and passing each side
of the nearest obstacles ahead.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.scenario import Obstacle, Scenario
from planner.vehicle import NX, rk4_step, stacked_rhs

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
        cap = np.arctan(ego.lateral_accel_limit * ego.wheelbase / np.where(fast, speed * speed, 1.0)) * 0.95
        lo = np.where(fast, np.maximum(lo, -cap), lo)
        hi = np.where(fast, np.minimum(hi, cap), hi)
    return lo, hi


def track_offsets(
    scenario: Scenario, offsets: Sequence[float], accels: Sequence[float], substeps: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Controls (S, N, 2) and states (S, N + 1, 5) that steer onto lines ``offsets`` [m] left of the
    initial heading line, each holding its acceleration of ``accels`` (clipped to its bounds).

    A pure-pursuit law on the ego's rear axle with a speed-dependent look-ahead, clipped to the
    steering and lateral-acceleration limits; the S runs are integrated together (eqs. 7–11, RK4
    with ``substeps`` steps per control interval, as :func:`planner.vehicle.simulate`).
    """
    ego = scenario.ego
    n, h = scenario.horizon.steps, scenario.horizon.dt
    phi0 = ego.heading
    p0 = np.asarray(ego.position, dtype=float)
    left = np.array([-math.sin(phi0), math.cos(phi0)])
    off = np.asarray(offsets, dtype=float)
    a = np.clip(np.asarray(accels, dtype=float), *ego.accel_limits)
    par = (float(ego.wheelbase), float(ego.steering_lag))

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


def make_seeds(scenario: Scenario, obstacles: list[Obstacle], max_seeds: int = MAX_SEEDS) -> list[Seed]:
    """Seeds for the global search, the braking one included, at most ``max_seeds`` (tracked together)."""
    runs = seed_runs(scenario, obstacles, max_seeds)
    u, x = track_offsets(scenario, [off for _, off, _ in runs], [acc for _, _, acc in runs])
    return [Seed(name, u[i], x[i]) for i, (name, _, _) in enumerate(runs)]
