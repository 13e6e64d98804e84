"""The optimal control problem of Wang & Gerdts, eqs. (12)–(16), as named pieces written once.

Every transcription (the node grid in :mod:`planner.solvers.node_grid`, the stage form in
:mod:`planner.formulation.stage_data`, the batched global stage, the reports and checks in
:mod:`planner.formulation.evaluate`) builds its problem from these functions,
so the objective, the bounds and the initial state mean the same everywhere.  Functions that take
arrays work on numpy arrays and on CasADi symbols alike (through :mod:`planner.model._ops` or plain
arithmetic).

Units: lengths m, time s, speeds m/s, accelerations m/s^2, angles rad; J1 in (C m/s)^2 s,
J2 in rad^2 s.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from planner.model.scenario import Ego, Horizon
from planner.model.vehicle import NX

# --------------------------------------------------------------------------- eq. (12)


def trapezoid_weights(n_samples: int) -> np.ndarray:
    """Weights of the J1 quadrature of eq. (12) over ``n_samples`` equidistant samples (per step).

    The trapezoidal rule: 1/2 at both ends, 1 inside.  The interior weights are uniform, so an
    optimiser cannot hide a severity peak between low-weight samples (which Simpson's alternating
    weights 4/3, 2/3 would invite).
    """
    if n_samples < 2:
        raise ValueError("the J1 quadrature needs at least two samples")
    w = np.ones(n_samples)
    w[[0, -1]] = 0.5
    return w


def j1_quadrature(integrand: Any, step: float | Any, rule: str = "trapezoid") -> Any:
    """J1 of eq. (12), ``sum_i int cs_i(t)^2 dt``, from the summed integrand at equidistant samples.

    ``integrand``: ``sum_i cs_i^2`` at the n samples (numpy (n,) or a CasADi row/column vector),
    ``step`` [s] the sample spacing.  ``rule``: "trapezoid" (what the optimiser sees: uniform
    interior weights) or "simpson" (composite Simpson, n odd: the reference quadrature of the
    consistency checks).
    """
    n = int(integrand.numel()) if hasattr(integrand, "numel") else int(np.size(integrand))
    if rule == "trapezoid":
        w = trapezoid_weights(n)
    elif rule == "simpson":
        if n % 2 == 0 or n < 3:
            raise ValueError("Simpson's rule needs an odd number (>= 3) of samples")
        w = np.ones(n)
        w[1:-1:2] = 4.0
        w[2:-1:2] = 2.0
        w = w / 3.0
    else:
        raise ValueError(f"unknown quadrature rule {rule!r}")
    if isinstance(integrand, np.ndarray):
        return float(step * np.dot(w, integrand.reshape(-1)))
    import casadi as ca

    return step * ca.dot(ca.DM(w), ca.vec(integrand))


# --------------------------------------------------------------------------- eqs. (13), (14)


def control_bounds(ego: Ego) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (13): ``([a_min, delta_min], [a_max, delta_max])`` of the control (accel, steering_cmd)."""
    lo = np.array([ego.accel_limits[0], ego.steering_limits[0]], dtype=float)
    hi = np.array([ego.accel_limits[1], ego.steering_limits[1]], dtype=float)
    return lo, hi


def initial_state(ego: Ego) -> np.ndarray:
    """Eq. (14): ``(x0, y0, phi0, v0, delta0)`` of the ego, shape (5,)."""
    x0 = np.array([ego.position[0], ego.position[1], ego.heading, ego.speed, ego.steering], dtype=float)
    assert x0.shape == (NX,)
    return x0


def reachable_speed(ego: Ego, duration: float) -> float:
    """The largest speed [m/s] the ego can reach within ``duration`` [s] under eq. (13)."""
    return float(ego.speed + max(ego.accel_limits[1], 0.0) * duration)


def reachable_distance(ego: Ego, horizon: Horizon) -> float:
    """An upper bound [m] on the distance the rear axle can travel within the horizon."""
    return reachable_speed(ego, horizon.duration) * horizon.duration


# --------------------------------------------------------------------------- eq. (15)


def j2(steering_cmd: Any, dt: float | Any) -> Any:
    """J2 of eq. (15), ``int delta_s(t)^2 dt``, for a piecewise-constant steering command [rad^2 s].

    ``steering_cmd``: the command of each control interval (numpy (N,) or a CasADi vector),
    ``dt`` [s] the interval length.
    """
    if isinstance(steering_cmd, np.ndarray):
        return float(dt * np.sum(steering_cmd.reshape(-1) ** 2))
    import casadi as ca

    return dt * ca.sumsqr(steering_cmd)


# --------------------------------------------------------------------------- the two levels


def objective_weights(level: int, regularisation: float) -> tuple[float, float, float]:
    """The weights ``(w_sev, w_steer, w_acc)`` of the objective ``w_sev s1 J1 + w_steer s2 J2 + w_acc s_a J_a``
    of each level (``s1``, ``s2``, ``s_a`` the transcription's scales, ``J_a = int a^2``).

    Level 1 (OCP_1, eqs. (12)-(14)): ``(1, r, r)``, J1 leads and the control terms only break ties
    where it is flat (``r`` the small ``regularisation``).  Level 2 (OCP_2, eqs. (15)-(16)):
    ``(0, 1, r)``, J2 leads and J1 enters only through the bound (16).
    """
    if level == 1:
        return 1.0, regularisation, regularisation
    return 0.0, 1.0, regularisation


# --------------------------------------------------------------------------- eq. (16)


def severity_bound(j1_star: float, epsilon: float, floor: float) -> tuple[float, float]:
    """Eq. (16): level 2 keeps ``J1 <= J1* + eps``; returns ``(J1* + eps, eps)``.

    ``epsilon`` is the scenario's relative slack (eps = epsilon * J1*), ``floor`` an absolute
    lower bound on eps [(C m/s)^2 s] so that J1* = 0 still leaves level 2 room to move.
    """
    eps = max(epsilon * j1_star, floor)
    return j1_star + eps, eps


# --------------------------------------------------------------------------- whose harm counts

WORST_OFF_TIE = 1e-3
"""rho of the worst-off objective ``J1_worst^(1 - rho) J1_total^rho``: the total's share, which only
breaks ties: a path whose worst term is lower by a share d wins unless its total is more than
about ``exp(d (1 - rho) / rho)`` times larger (2.7x for d = 0.1 %, 22 000x for d = 1 %)."""


def worst_term(terms: Any) -> tuple[Any, Any]:
    """``J1_worst = max_i J1_i`` over the last axis of ``terms`` (each obstacle's term of eq. (12),
    ``J1_i = C_i^2 int (V_r f_i)^2 dt``) and the index of that obstacle (0 with no obstacle)."""
    t = np.asarray(terms, dtype=float)
    if t.shape[-1] == 0:
        return np.zeros(t.shape[:-1]), np.zeros(t.shape[:-1], dtype=int)
    return t.max(axis=-1), t.argmax(axis=-1)


def principle_objective(j1_total: Any, j1_worst: Any, principle: str) -> Any:
    """The level-1 objective of a principle from the total J1 (eq. 12) and the largest term.

    ``"total"`` (the paper's eq. (12)): ``J1_total``.  ``"worst_off"``: the person hurt most is hurt
    as little as possible, the total breaking ties: ``J1_worst^(1 - rho) J1_total^rho`` with
    ``rho =`` :data:`WORST_OFF_TIE`, a monotone blend of both in the units of J1 that is 0 exactly where
    no one is hurt and lies within ``n^rho`` (0.3 % for 20 obstacles) of ``J1_worst``.  numpy arrays
    broadcast; the stage SQP minimises its logarithm, ``(1 - rho) tau + rho log J1_total`` subject to
    ``log J1_i <= tau`` (:func:`worst_off_rows`).
    """
    if principle == "total":
        return j1_total
    if principle != "worst_off":
        raise ValueError(f"unknown principle {principle!r}")
    total = np.asarray(j1_total, dtype=float)
    worst = np.asarray(j1_worst, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(worst > 0.0, worst ** (1.0 - WORST_OFF_TIE) * np.maximum(total, worst) ** WORST_OFF_TIE, 0.0)
    return float(out) if out.ndim == 0 else out


def worst_off_rows(log_terms: Any, tau: Any) -> Any:
    """The epigraph rows of the worst-off level 1, ``log J1_i - tau <= 0`` for every obstacle i: with
    ``tau`` minimised they make ``tau = log J1_worst`` a smooth problem (the log, as for the bound (16),
    is what a linear model of the exponential bumps of eq. (3) follows)."""
    return log_terms - tau


def principle_bounds(principle: str, j1_total: float, j1_worst: float, epsilon: float, floor: float
                     ) -> tuple[float, float, float]:
    """Eq. (16) under a principle: level 2 keeps ``J1_total <= bound_total`` and, under ``worst_off``,
    every obstacle's ``J1_i <= bound_worst`` (``math.inf`` under ``total``).  Returns
    ``(bound_total, bound_worst, eps)`` with ``eps`` the slack of the principle's own measure
    (:func:`severity_bound`)."""
    bound_total, eps_total = severity_bound(j1_total, epsilon, floor)
    if principle == "total":
        return bound_total, math.inf, eps_total
    bound_worst, eps_worst = severity_bound(j1_worst, epsilon, floor)
    return bound_total, bound_worst, eps_worst
