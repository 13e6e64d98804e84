"""Initial guesses for the level-1 global search: one per manoeuvre class.

J1 is non-convex: a local solver started driving straight stays behind the obstacle ahead, one
started swerving left ends on the left.  Each seed is a feasible trajectory (controls within
their bounds, states from integrating them) that follows a lateral offset from the ego's initial
line: straight on, braking, swerves left and right at several amplitudes, and passing each side
of the nearest obstacles ahead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.scenario import Obstacle, Scenario
from planner.vehicle import simulate

SWERVE_AMPLITUDES = (1.75, 3.5, 5.0)  # [m] lateral offsets, about half, one and 1.4 lanes
PASS_MARGIN = 0.4  # [m] clearance aimed for when passing beside an obstacle
MERGE_DISTANCE = 0.7  # [m] offsets closer than this give the same manoeuvre class


@dataclass(frozen=True)
class Seed:
    name: str
    controls: np.ndarray  # (N, 2)
    states: np.ndarray  # (N + 1, 5)


def _steering_bound(scenario: Scenario, speed: float) -> tuple[float, float]:
    ego = scenario.ego
    lo, hi = ego.steering_limits
    if ego.lateral_accel_limit is not None and speed > 0.1:
        cap = math.atan(ego.lateral_accel_limit * ego.wheelbase / (speed * speed)) * 0.95
        lo, hi = max(lo, -cap), min(hi, cap)
    return lo, hi


def track_offset(
    scenario: Scenario, offset: float, accel: float = 0.0, substeps: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Controls and states that steer onto a line ``offset`` [m] left of the initial heading line.

    A pure-pursuit law on the ego's rear axle with a speed-dependent look-ahead, clipped to the
    steering and lateral-acceleration limits; ``accel`` is held (clipped to its bounds).
    """
    ego = scenario.ego
    n, h = scenario.horizon.steps, scenario.horizon.dt
    phi0 = ego.heading
    p0 = np.asarray(ego.position)
    left = np.array([-math.sin(phi0), math.cos(phi0)])
    a = float(np.clip(accel, *ego.accel_limits))
    x = np.array([*ego.position, ego.heading, ego.speed, ego.steering], dtype=float)
    states = [x]
    controls = []
    for _ in range(n):
        v = max(x[3], 0.5)
        look = max(1.2 * v, 5.0)
        err = float((x[:2] - p0) @ left) - offset
        theta = math.atan2(-err, look) - (x[2] - phi0)
        delta = math.atan(2.0 * ego.wheelbase * math.sin(theta) / look)
        lo, hi = _steering_bound(scenario, x[3])
        u = np.array([a, float(np.clip(delta, lo, hi))])
        x = simulate(x, u[None, :], h, ego.wheelbase, ego.steering_lag, substeps)[-1]
        controls.append(u)
        states.append(x)
    return np.array(controls), np.array(states)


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


def make_seeds(scenario: Scenario, obstacles: list[Obstacle], max_seeds: int = 12) -> list[Seed]:
    """Seeds for the global search, the braking one included, at most ``max_seeds``."""
    seeds = []
    for name, off in seed_offsets(scenario, obstacles)[: max_seeds - 1]:
        u, x = track_offset(scenario, off)
        seeds.append(Seed(name, u, x))
    u, x = track_offset(scenario, 0.0, accel=scenario.ego.accel_limits[0])
    seeds.append(Seed("brake", u, x))
    return seeds
