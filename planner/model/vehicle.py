"""Kinematic bicycle model with steering lag, equations (7)–(11) of Wang & Gerdts.

State ``(x, y, heading, speed, steering)``: rear-axle midpoint [m], yaw [rad], speed [m/s],
front-wheel steering angle [rad].  Control ``(accel, steering_cmd)``: [m/s^2] and the desired
steering angle delta_s [rad].  Parameters: wheelbase L [m] and steering lag Delta T [s].
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from planner.model._ops import NUMPY, Ops, ops_for

STATE_NAMES = ("x", "y", "heading", "speed", "steering")
CONTROL_NAMES = ("accel", "steering_cmd")
NX = len(STATE_NAMES)
NU = len(CONTROL_NAMES)
X, Y, HEADING, SPEED, STEERING = range(NX)  # state columns
ACCEL, STEERING_CMD = range(NU)  # control columns


def bicycle_rhs(state: Any, control: Any, wheelbase: Any, steering_lag: Any, ops: Ops | None = None) -> list[Any]:
    """Right-hand side of eqs. (7)–(11) as a list of five expressions.

    (7) x' = v cos(phi), (8) y' = v sin(phi), (9) phi' = v tan(delta) / L, (10) v' = a,
    (11) delta' = (delta_s - delta) / Delta T.  ``ops``: the backend when the caller knows it
    (default: :func:`planner.model._ops.ops_for` of the arguments).
    """
    phi, v, delta = state[HEADING], state[SPEED], state[STEERING]
    accel, delta_s = control[0], control[1]
    if ops is None:
        ops = ops_for(phi, v, delta, accel, delta_s, wheelbase, steering_lag)
    return [
        v * ops.cos(phi),
        v * ops.sin(phi),
        v * ops.tan(delta) / wheelbase,
        accel,
        (delta_s - delta) / steering_lag,
    ]


def lateral_acceleration(speed: Any, steering: Any, wheelbase: Any) -> Any:
    """Lateral (centripetal) acceleration of the kinematic model, ``v^2 tan(delta) / L`` [m/s^2].

    Bounding it by the tyre-friction limit keeps the kinematic model from "avoiding" collisions
    by turning at several g.
    """
    ops = ops_for(speed, steering, wheelbase)
    return speed * speed * ops.tan(steering) / wheelbase


def lateral_steering_cap(limit: Any, speed: Any, wheelbase: Any) -> Any:
    """The largest steering angle [rad] at ``speed`` within the lateral limit: :func:`lateral_acceleration`
    solved for ``delta``, ``atan(a_lat L / v^2)`` (numpy; ``speed`` > 0, the caller guards standstill)."""
    return np.arctan(limit * wheelbase / (speed * speed))


@lru_cache(maxsize=1)
def dynamics() -> ca.Function:
    """Eqs. (7)–(11) as one CasADi function ``f(x[5], u[2], p[2]=(L, DeltaT)) -> xdot[5]``.

    The OCP calls it symbolically, :func:`simulate` numerically.
    """
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", 2)
    xdot = ca.vertcat(*bicycle_rhs(x, u, p[0], p[1]))
    return ca.Function("bicycle", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])


def stacked_rhs(x: np.ndarray, u: np.ndarray, p: tuple[float, float]) -> np.ndarray:
    """Eqs. (7)–(11) on stacked numpy arrays: ``x`` (5, ...), ``u`` (2, ...), ``p`` = (L, Delta T)
    -> (5, ...); the ``f`` of :func:`rk4_step` for many roll-outs at once.

    The rows are written into one array (``np.stack`` costs 10 us a call, as much as the formulas
    on a few hundred roll-outs)."""
    rows = bicycle_rhs(x, u, p[0], p[1], NUMPY)
    shapes = [np.shape(r) for r in rows]
    shape = shapes[0] if all(sh == shapes[0] for sh in shapes) else np.broadcast_shapes(*shapes)
    out = np.empty((NX, *shape))
    for i, r in enumerate(rows):
        out[i] = r
    return out


def rk4_step(f: Any, x: Any, u: Any, p: Any, h: Any) -> Any:
    """One classical Runge–Kutta step of ``x' = f(x, u, p)`` with the control held constant."""
    k1 = f(x, u, p)
    k2 = f(x + h / 2 * k1, u, p)
    k3 = f(x + h / 2 * k2, u, p)
    k4 = f(x + h * k3, u, p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


@lru_cache(maxsize=8)
def rk4_function(substeps: int) -> ca.Function:
    """``(x, u, p=(L, DeltaT), h) -> x(t + h)`` by ``substeps`` RK4 steps of eqs. (7)–(11)."""
    f = dynamics()
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", 2)
    h = ca.SX.sym("h")
    xn = x
    for _ in range(substeps):
        xn = rk4_step(f, xn, u, p, h / substeps)
    return ca.Function("rk4", [x, u, p, h], [xn])


@lru_cache(maxsize=64)
def _rollout(substeps: int, n: int) -> ca.Function:
    """``n`` chained intervals of :func:`rk4_function` (building one costs about a millisecond)."""
    return rk4_function(substeps).mapaccum(n)


def simulate(
    x0: np.ndarray,
    controls: np.ndarray,
    dt: float,
    wheelbase: float,
    steering_lag: float,
    substeps: int = 4,
) -> np.ndarray:
    """Integrate eqs. (7)–(11) from ``x0`` (5,) under piecewise-constant ``controls`` (N, 2).

    Returns the states at the N + 1 interval boundaries, shape (N + 1, 5).  Each interval of
    length ``dt`` [s] takes ``substeps`` RK4 steps.
    """
    controls = np.asarray(controls, dtype=float).reshape(-1, NU)
    n = controls.shape[0]
    if n == 0:
        return np.asarray(x0, dtype=float).reshape(1, NX)
    roll = _rollout(substeps, n)
    p = np.array([wheelbase, steering_lag])
    xs = np.asarray(roll(np.asarray(x0, dtype=float), controls.T, p, dt))
    return np.vstack([np.asarray(x0, dtype=float).reshape(1, NX), xs.T])
