"""Collision severity, equations (1)–(6) of Wang & Gerdts, and the ego footprint.

Each formula is written once against :class:`planner.model._ops.Ops`, so it builds CasADi expressions
inside the optimal control problem and evaluates numpy arrays for heat-maps and reports alike.

Conventions: lengths in metres, angles in radians, speeds in m/s.  An obstacle of full length
``length`` and width ``width`` has the semi-extents ``a = length / 2`` and ``b = width / 2``
(the paper's unit shapes span [-1, 1], so its "length a" of eq. (4) is a semi-extent).  The
fuzziness ``d`` is dimensionless as in the paper: it acts in the normalised coordinates of
eq. (2)/(4), so the fuzzy band is about ``d * a`` wide along the heading and ``d * b`` across it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from planner.model._ops import Ops, ops_for

# --------------------------------------------------------------------------- shape functions


def f_circle(x: Any, y: Any, d: Any) -> Any:
    """Unit circular object, eq. (1): 1 inside the unit circle, ``exp(-((|p| - 1)/d)^4)`` outside.

    Written as ``exp(-(e/d)^4)`` with ``e = sqrt(max(x^2 + y^2, 1)) - 1``, which is eq. (1)
    piece by piece and has no square-root singularity at the centre (CasADi derivatives stay finite).
    """
    ops = ops_for(x, y, d)
    e = ops.sqrt(ops.fmax(x * x + y * y, 1.0)) - 1.0
    return _fuzzy(e * e, d, ops)


def f_ellipse(x: Any, y: Any, a: Any, b: Any, d: Any) -> Any:
    """Elliptic object with semi-axes ``a`` (along x) and ``b``, eq. (2): ``f_dc(x/a, y/b)``."""
    return f_circle(x / a, y / b, d)


def f_rectangle_unit(x: Any, y: Any, d: Any) -> Any:
    """Unit rectangular object, eq. (3), all six pieces in one expression.

    With ``dx = max(|x| - 1, 0)`` and ``dy = max(|y| - 1, 0)`` the Euclidean distance to the unit
    square is ``sqrt(dx^2 + dy^2)``: it is 0 inside (value 1), ``||p||_inf - 1`` beside an edge
    (|x| <= 1 or |y| <= 1) and ``||(|x| - 1, |y| - 1)||_2`` in the four corner regions, which are
    exactly the pieces of eq. (3).  Their values agree on the piece boundaries, so the function is
    continuous, and ``exp(-(dist/d)^4) = exp(-((dx^2 + dy^2)/d^2)^2)`` needs no square root.
    """
    ops = ops_for(x, y, d)
    dx = ops.fmax(ops.fabs(x) - 1.0, 0.0)
    dy = ops.fmax(ops.fabs(y) - 1.0, 0.0)
    return _fuzzy(dx * dx + dy * dy, d, ops)


def f_rectangle(x: Any, y: Any, a: Any, b: Any, d: Any) -> Any:
    """Rectangular object with semi-extents ``a`` (along x) and ``b``, eq. (4): ``f_dr(x/a, y/b)``."""
    return f_rectangle_unit(x / a, y / b, d)


def _fuzzy(dist_sq: Any, d: Any, ops: Ops) -> Any:
    """``exp(-(dist/d)^4)`` from the squared distance.

    The ratio is capped at 30 (``exp(-900)`` is 0 in double precision) so that a far-away trial
    point of the optimiser cannot overflow to ``0 * inf`` in a derivative.
    """
    r = ops.fmin(dist_sq / (d * d), 30.0)
    return ops.exp(-(r * r))


def to_obstacle_frame(x: Any, y: Any, xc: Any, yc: Any, cos_h: Any, sin_h: Any) -> tuple[Any, Any]:
    """Eq. (5): the point (x, y) in the frame of an obstacle at (xc, yc) rotated by its heading.

    The heading enters as its cosine and sine, so a time-dependent pose is a pair of samples.
    """
    dx = x - xc
    dy = y - yc
    return dx * cos_h + dy * sin_h, -dx * sin_h + dy * cos_h


def relative_speed_sq(speed: Any, heading: Any, vx_obs: Any, vy_obs: Any) -> Any:
    """Squared magnitude of the velocity difference between ego and obstacle [m^2/s^2].

    The paper writes ``V_r = v - v_o``; as a difference of speeds that would make a car driving
    beside the ego at equal speed (or a pedestrian crossing at the ego's speed) harmless.  We use
    the magnitude of the vector difference ``|v (cos phi, sin phi) - v_o|``, which equals the
    paper's value when both move along the same line in the same direction and is the closing
    speed of an impact otherwise.
    """
    ops = ops_for(speed, heading, vx_obs, vy_obs)
    rx = speed * ops.cos(heading) - vx_obs
    ry = speed * ops.sin(heading) - vy_obs
    return rx * rx + ry * ry


def relative_speed(speed: Any, heading: Any, vx_obs: Any, vy_obs: Any) -> Any:
    """``V_r`` of eq. (6): ``sqrt`` of :func:`relative_speed_sq` [m/s]."""
    ops = ops_for(speed, heading, vx_obs, vy_obs)
    return ops.sqrt(relative_speed_sq(speed, heading, vx_obs, vy_obs))


def collision_severity(severity_value: Any, v_rel: Any, f_d: Any) -> Any:
    """Eq. (6): ``cs = C * V_r * f_d`` — severity constant times relative speed times shape value."""
    return severity_value * v_rel * f_d


# --------------------------------------------------------------------------- footprint

SHAPE_ELLIPSE = 0  # circles are ellipses with a == b
SHAPE_RECTANGLE = 1


def shape_value(shape: int, x: Any, y: Any, a: Any, b: Any, d: Any) -> Any:
    """f_d of eq. (6) for a shape code (:data:`SHAPE_ELLIPSE` or :data:`SHAPE_RECTANGLE`)."""
    if shape == SHAPE_RECTANGLE:
        return f_rectangle(x, y, a, b, d)
    return f_ellipse(x, y, a, b, d)


@dataclass(frozen=True)
class Footprint:
    """Where severity is sampled on the ego body.

    ``offsets`` are distances [m] ahead of the rear-axle reference point along the heading;
    ``radius`` [m] is added to each obstacle's semi-extents.

    Construction for ``discs`` (K discs): the body is a ``length x width`` rectangle centred
    ``wheelbase / 2`` ahead of the rear axle (equal overhangs).  It is cut into K equal slices
    along its length; disc k is centred on slice k and has the radius of the circle through the
    slice corners, ``sqrt((length / 2K)^2 + (width / 2)^2)``, so the K discs cover the body.
    Testing "body point in obstacle" is then "disc centre in the obstacle grown by the radius";
    each shape is grown along both semi-extents (exact for circles, a slight over-cover at the
    corners of rectangles).  ``point`` is the paper's literal model: the rear-axle point, radius 0.
    """

    offsets: tuple[float, ...]
    radius: float

    @staticmethod
    def point() -> Footprint:
        return Footprint((0.0,), 0.0)

    @staticmethod
    def discs(length: float, width: float, wheelbase: float, count: int = 3) -> Footprint:
        if count < 1:
            raise ValueError("footprint needs at least one disc")
        centre = wheelbase / 2.0
        slice_len = length / count
        offsets = tuple(centre - length / 2.0 + slice_len * (k + 0.5) for k in range(count))
        return Footprint(offsets, math.hypot(slice_len / 2.0, width / 2.0))


def footprint_points(
    x: Any, y: Any, heading: Any, offsets: Sequence[Any]
) -> list[tuple[Any, Any]]:
    """World positions of the footprint sample points of an ego at (x, y, heading)."""
    ops = ops_for(x, y, heading, *offsets)
    c, s = ops.cos(heading), ops.sin(heading)
    return [(x + o * c, y + o * s) for o in offsets]


def union_probability(values: Sequence[Any]) -> Any:
    """``1 - prod(1 - f_k)``: the shape value of the whole body from its sample points.

    The paper reads f_d as a probability of the obstacle's presence; the body meets the obstacle
    if any of its points does.  The union is smooth, 1 when any point is inside, never above 1,
    and equals f_d itself for a single point (the paper's model).
    """
    if len(values) == 1:
        return values[0]
    miss = 1.0
    for f in values:
        miss = miss * (1.0 - f)
    return 1.0 - miss


def body_shape_value(
    shape: int,
    x: Any,
    y: Any,
    heading: Any,
    offsets: Sequence[Any],
    xc: Any,
    yc: Any,
    cos_h: Any,
    sin_h: Any,
    a: Any,
    b: Any,
    d: Any,
) -> Any:
    """Shape value (eqs. (1)–(5)) of one obstacle seen by the whole ego footprint.

    ``a`` and ``b`` must already include the footprint radius.
    """
    values = []
    for px, py in footprint_points(x, y, heading, offsets):
        xp, yp = to_obstacle_frame(px, py, xc, yc, cos_h, sin_h)
        values.append(shape_value(shape, xp, yp, a, b, d))
    return union_probability(values)


def obstacle_severity(
    shape: int,
    x: Any,
    y: Any,
    heading: Any,
    speed: Any,
    offsets: Sequence[Any],
    xc: Any,
    yc: Any,
    cos_h: Any,
    sin_h: Any,
    vx: Any,
    vy: Any,
    a: Any,
    b: Any,
    d: Any,
    severity_value: Any,
    squared: bool = False,
) -> Any:
    """cs_i of eq. (6) for one obstacle and an ego at (x, y, heading) with ``speed``.

    ``squared=True`` returns ``cs_i^2`` (the integrand of eq. (12)) without the square root of
    the relative speed, which keeps the CasADi expression smooth where ego and obstacle move alike.
    Works on CasADi symbols and on broadcastable numpy arrays alike.
    """
    f = body_shape_value(shape, x, y, heading, offsets, xc, yc, cos_h, sin_h, a, b, d)
    vr_sq = relative_speed_sq(speed, heading, vx, vy)
    if squared:
        return severity_value * severity_value * vr_sq * f * f
    ops = ops_for(vr_sq, f)
    return collision_severity(severity_value, ops.sqrt(vr_sq), f)
