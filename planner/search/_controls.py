"""Admissible control profiles of the global stage: eq. (13), the lateral limit and the steering lag of eq. (11).

Every profile the stage evaluates respects the bounds of eq. (13) and the lateral-acceleration
limit: on each control interval the steering *state* is capped at ``atan(a_lat L / v^2)`` for the
largest speed from there on (:func:`steering_caps`), and the steering *command* is kept to what
holds the state of eq. (11) within that cap (:func:`command_range`); a braking profile may steer
harder as it slows.  Braking stops at v = 0 (no reversing).
"""

from __future__ import annotations

import math

import numpy as np

from planner.model.scenario import Scenario
from planner.model.vehicle import lateral_steering_cap


def steering_caps(scenario: Scenario, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Caps (lo, hi) of the steering state, each (..., N), per control interval of profiles
    with the speeds ``speeds`` (..., N + 1) [m/s] at the nodes.

    Eq. (13) bounds, tightened so that ``|v^2 tan(delta) / L|`` stays within the lateral limit: on
    interval k the cap is ``atan(a_lat L / v_k^2)`` for the largest speed ``v_k`` of that interval
    (the speed is monotone on it), and then the least of the caps from k to the end.  That suffix
    minimum never decreases along the horizon, and the steering state of eq. (11) is a running
    average of past commands (and of ``delta_0``), so it stays within the cap of every later
    interval too.  A braking profile may thus steer harder as it slows (the sharp, late turn that
    threads a gap or reaches a softer obstacle), where one cap for the profile's largest speed
    would forbid it; an accelerating one keeps the cap of its final speed.  These are caps on the
    steering *state*; :func:`command_range` gives the commands that keep it within them.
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


def command_range(scenario: Scenario, steering: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steering commands (cmin, cmax) for one control interval from the steering state ``steering``
    that keep the state within its caps ``[lo, hi]`` (:func:`steering_caps`) and eq. (13).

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


def lag_step(scenario: Scenario, steering: np.ndarray, command: np.ndarray) -> np.ndarray:
    """The steering state after one control interval under ``command``: eq. (11) solved exactly."""
    e = math.exp(-scenario.horizon.dt / scenario.ego.steering_lag)
    return np.asarray(command + (steering - command) * e)


def feasible_controls(scenario: Scenario, controls: np.ndarray) -> np.ndarray:
    """Controls clipped to eq. (13), with no reversing, and steering commands clipped to the range
    of :func:`command_range` (the steering state within the lateral caps of :func:`steering_caps`)."""
    ego, dt = scenario.ego, scenario.horizon.dt
    u = np.array(controls, dtype=float)
    u[..., 0] = np.clip(u[..., 0], *ego.accel_limits)
    n_p, n = u.shape[:2]
    v = np.empty((n_p, n + 1))
    v[:, 0] = float(ego.speed)
    for k in range(n):
        u[:, k, 0] = np.maximum(u[:, k, 0], -v[:, k] / dt)
        v[:, k + 1] = v[:, k] + u[:, k, 0] * dt
    lo, hi = steering_caps(scenario, v)
    d = np.full(n_p, float(ego.steering))
    for k in range(n):
        cmin, cmax = command_range(scenario, d, lo[:, k], hi[:, k])
        u[:, k, 1] = np.minimum(np.maximum(u[:, k, 1], cmin), cmax)
        d = lag_step(scenario, d, u[:, k, 1])
    return u
