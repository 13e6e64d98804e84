"""Properties of the collision severity model, eqs. (1)-(6) of Wang & Gerdts (planner/model/severity.py)
and of the severity heat-map built on it (planner/formulation/evaluate.py)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.formulation.evaluate import severity_field
from planner.model.scenario import parse_scenario
from planner.model.severity import (
    SHAPE_ELLIPSE,
    SHAPE_RECTANGLE,
    Footprint,
    body_shape_value,
    collision_severity,
    f_circle,
    f_ellipse,
    f_rectangle,
    f_rectangle_unit,
    obstacle_severity,
    relative_speed,
    relative_speed_sq,
    shape_value,
    to_obstacle_frame,
    union_probability,
)

E = math.exp
FAST = settings(max_examples=60, deadline=None)

coord = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False, allow_infinity=False)
semi = st.floats(0.2, 6.0, allow_nan=False, allow_infinity=False)
fuzz = st.floats(0.1, 2.0, allow_nan=False, allow_infinity=False)
speed = st.floats(0.0, 30.0, allow_nan=False, allow_infinity=False)
vel = st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False)
shapes = st.sampled_from([SHAPE_ELLIPSE, SHAPE_RECTANGLE])
unit_interval = st.floats(0.0, 1.0, allow_nan=False, allow_infinity=False)

DISCS = Footprint.discs(4.5, 1.8, 2.7, 3)


# --------------------------------------------------------------------------- hand-computed values


@pytest.mark.parametrize(
    ("x", "y", "d", "expected"),
    [
        (0.0, 0.0, 0.5, 1.0),  # centre
        (0.3, 0.4, 0.5, 1.0),  # inside
        (0.6, 0.8, 0.5, 1.0),  # on the unit circle
        (1.5, 0.0, 0.5, E(-1.0)),  # (|p| - 1) / d = 1
        (0.0, -1.5, 0.5, E(-1.0)),
        (1.5 / math.sqrt(2), 1.5 / math.sqrt(2), 0.5, E(-1.0)),
        (-1.2, 0.0, 0.4, E(-(0.5**4))),  # (0.2 / 0.4)^4 = 1/16
        (2.0, 0.0, 1.0, E(-1.0)),
        (3.0, 0.0, 1.0, E(-16.0)),
    ],
)
def test_f_circle_hand_values(x, y, d, expected):
    assert f_circle(x, y, d) == pytest.approx(expected, rel=1e-12, abs=1e-300)


@pytest.mark.parametrize(
    ("x", "y", "a", "b", "d", "expected"),
    [
        (1.0, 0.5, 2.0, 1.0, 0.5, 1.0),  # (0.5, 0.5) in unit coordinates: inside
        (2.0, 0.0, 2.0, 1.0, 0.5, 1.0),  # on the ellipse
        (3.0, 0.0, 2.0, 1.0, 0.5, E(-1.0)),  # x / a = 1.5
        (0.0, 1.5, 2.0, 1.0, 0.5, E(-1.0)),  # y / b = 1.5
        (0.0, -0.75, 2.0, 0.5, 0.5, E(-1.0)),  # y / b = -1.5
        (-4.0, 0.0, 1.0, 3.0, 1.0, E(-81.0)),  # (4 - 1)^4 = 81
    ],
)
def test_f_ellipse_hand_values(x, y, a, b, d, expected):
    assert f_ellipse(x, y, a, b, d) == pytest.approx(expected, rel=1e-12, abs=1e-300)


@pytest.mark.parametrize(
    ("x", "y", "d", "expected"),
    [
        (0.0, 0.0, 0.5, 1.0),
        (0.5, -0.9, 0.5, 1.0),  # inside
        (1.0, 1.0, 0.5, 1.0),  # corner of the square
        (-1.0, 0.3, 0.5, 1.0),  # on an edge
        (1.5, 0.3, 0.5, E(-1.0)),  # edge region: (||p||_inf - 1) / d = 1
        (-1.5, -0.99, 0.5, E(-1.0)),
        (0.2, -1.25, 0.5, E(-(0.5**4))),
        (0.0, 2.0, 1.0, E(-1.0)),
        (2.0, 2.0, 1.0, E(-4.0)),  # corner region: ||(1, 1)||_2 = sqrt(2), sqrt(2)^4 = 4
        (-2.0, 2.0, 1.0, E(-4.0)),
        (-2.0, -2.0, 1.0, E(-4.0)),
        (2.0, -2.0, 1.0, E(-4.0)),
        (1.3, 1.4, 0.5, E(-(((0.09 + 0.16) / 0.25) ** 2))),  # ||(0.3, 0.4)||_2 = 0.5 -> exp(-1)
    ],
)
def test_f_rectangle_unit_hand_values(x, y, d, expected):
    assert f_rectangle_unit(x, y, d) == pytest.approx(expected, rel=1e-12, abs=1e-300)


@pytest.mark.parametrize(
    ("x", "y", "a", "b", "d", "expected"),
    [
        (1.9, 0.45, 2.0, 0.5, 0.5, 1.0),  # inside the 4 x 1 rectangle
        (3.0, 0.1, 2.0, 0.5, 0.5, E(-1.0)),  # (1.5, 0.2) in unit coordinates
        (-1.0, 0.75, 2.0, 0.5, 0.5, E(-1.0)),  # (-0.5, 1.5)
        (4.0, 1.0, 2.0, 0.5, 1.0, E(-4.0)),  # (2, 2): corner region
        (-4.0, -1.0, 2.0, 0.5, 1.0, E(-4.0)),
    ],
)
def test_f_rectangle_hand_values(x, y, a, b, d, expected):
    assert f_rectangle(x, y, a, b, d) == pytest.approx(expected, rel=1e-12, abs=1e-300)


def test_far_away_is_zero_with_finite_casadi_gradient():
    """Far from the obstacle the value is 0 and the derivative stays finite (no 0 * inf)."""
    assert f_circle(1e3, 0.0, 0.1) == 0.0
    assert f_rectangle(0.0, -1e3, 1.0, 1.0, 0.1) == 0.0
    x = ca.SX.sym("x")
    y = ca.SX.sym("y")
    for expr in (f_rectangle(x, y, 2.0, 1.0, 0.2), f_ellipse(x, y, 2.0, 1.0, 0.2)):
        grad = ca.Function("g", [x, y], [ca.gradient(expr, ca.vertcat(x, y))])
        g = np.asarray(grad(1e3, -7e2)).ravel()
        assert np.all(np.isfinite(g))
        assert np.all(g == 0.0)


# --------------------------------------------------------------------------- eq. (3), piece by piece


def rect_eq3_literal(x: float, y: float, d: float) -> float:
    """Eq. (3) exactly as printed in the paper, case by case."""
    ninf = max(abs(x), abs(y))
    n2 = math.hypot(x, y)
    if ninf <= 1.0:
        return 1.0
    if abs(x) <= 1.0 or abs(y) <= 1.0:
        return math.exp(-(((ninf - 1.0) / d) ** 4))
    assert n2 > math.sqrt(2.0)
    if x > 1 and y > 1:
        r = math.hypot(x - 1, y - 1)
    elif x < -1 and y > 1:
        r = math.hypot(x + 1, y - 1)
    elif x < -1 and y < -1:
        r = math.hypot(x + 1, y + 1)
    else:
        assert x > 1 and y < -1
        r = math.hypot(x - 1, y + 1)
    return math.exp(-((r / d) ** 4))


@FAST
@given(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), fuzz)
def test_f_rectangle_unit_equals_literal_eq3(x, y, d):
    assert f_rectangle_unit(x, y, d) == pytest.approx(rect_eq3_literal(x, y, d), rel=1e-9, abs=1e-300)


EPS = 1e-9


@FAST
@given(st.floats(-0.999, 0.999), fuzz, st.sampled_from([-1.0, 1.0]), st.booleans())
def test_eq3_continuous_across_edges_of_the_square(t, d, side, vertical):
    """|x| = 1 (resp. |y| = 1) with the other coordinate inside [-1, 1]: inside piece vs edge piece."""
    if vertical:
        inner, outer = (side * (1 - EPS), t), (side * (1 + EPS), t)
    else:
        inner, outer = (t, side * (1 - EPS)), (t, side * (1 + EPS))
    fi = f_rectangle_unit(*inner, d)
    fo = f_rectangle_unit(*outer, d)
    assert fi == 1.0
    assert abs(fi - fo) < 1e-6


@FAST
@given(st.floats(1.001, 3.0), fuzz, st.sampled_from([-1.0, 1.0]), st.sampled_from([-1.0, 1.0]), st.booleans())
def test_eq3_continuous_between_edge_and_corner_regions(t, d, sx, sy, vertical):
    """|x| = 1 with |y| > 1 (and |y| = 1 with |x| > 1): edge piece vs corner piece."""
    if vertical:  # crossing x = sx, y fixed beyond the square
        p_edge, p_corner = (sx * (1 - EPS), sy * t), (sx * (1 + EPS), sy * t)
    else:
        p_edge, p_corner = (sx * t, sy * (1 - EPS)), (sx * t, sy * (1 + EPS))
    fe = f_rectangle_unit(*p_edge, d)
    fc = f_rectangle_unit(*p_corner, d)
    assert fe == pytest.approx(math.exp(-(((t - 1) / d) ** 4)), rel=1e-6, abs=1e-300)
    assert abs(fe - fc) < 1e-6


@pytest.mark.parametrize("d", [0.2, 0.5, 1.0])
def test_eq3_continuous_at_the_square_corners(d):
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            vals = [f_rectangle_unit(sx * (1 + ex), sy * (1 + ey), d) for ex in (-EPS, EPS) for ey in (-EPS, EPS)]
            assert max(vals) - min(vals) < 1e-6


# --------------------------------------------------------------------------- eq. (5) invariances


def _rigid(px, py, theta, tx, ty):
    c, s = math.cos(theta), math.sin(theta)
    return c * px - s * py + tx, s * px + c * py + ty


@FAST
@given(coord, coord, angle, coord, coord, angle, coord, coord, shapes, semi, semi, fuzz)
def test_shape_value_invariant_under_rigid_motion(xc, yc, h, px, py, theta, tx, ty, shape, a, b, d):
    xp, yp = to_obstacle_frame(px, py, xc, yc, math.cos(h), math.sin(h))
    f1 = shape_value(shape, xp, yp, a, b, d)
    qx, qy = _rigid(px, py, theta, tx, ty)
    xc2, yc2 = _rigid(xc, yc, theta, tx, ty)
    h2 = h + theta
    xp2, yp2 = to_obstacle_frame(qx, qy, xc2, yc2, math.cos(h2), math.sin(h2))
    assert xp2 == pytest.approx(xp, abs=1e-9)
    assert yp2 == pytest.approx(yp, abs=1e-9)
    f2 = shape_value(shape, xp2, yp2, a, b, d)
    assert f2 == pytest.approx(f1, abs=1e-7)


@FAST
@given(coord, coord, angle, coord, coord, angle, angle, coord, coord, shapes, semi, semi, fuzz)
def test_body_shape_value_invariant_under_rigid_motion(xc, yc, h, ex, ey, eh, theta, tx, ty, shape, a, b, d):
    offsets = DISCS.offsets
    f1 = body_shape_value(shape, ex, ey, eh, offsets, xc, yc, math.cos(h), math.sin(h), a, b, d)
    ex2, ey2 = _rigid(ex, ey, theta, tx, ty)
    xc2, yc2 = _rigid(xc, yc, theta, tx, ty)
    f2 = body_shape_value(
        shape, ex2, ey2, eh + theta, offsets, xc2, yc2, math.cos(h + theta), math.sin(h + theta), a, b, d
    )
    assert f2 == pytest.approx(f1, abs=1e-7)


def test_to_obstacle_frame_hand_values():
    """Eq. (5): a point 2 m ahead of an obstacle heading +y lies at (2, 0) in its frame."""
    xp, yp = to_obstacle_frame(3.0, 7.0, 3.0, 5.0, 0.0, 1.0)
    assert (xp, yp) == pytest.approx((2.0, 0.0), abs=1e-15)
    xp, yp = to_obstacle_frame(2.0, 5.0, 3.0, 5.0, 0.0, 1.0)  # 1 m to the right of it
    assert (xp, yp) == pytest.approx((0.0, 1.0), abs=1e-15)


@FAST
@given(coord, coord, angle, coord, coord, angle, speed, vel, vel, angle, coord, coord, shapes, semi, semi, fuzz)
def test_obstacle_severity_invariant_under_rigid_motion(
    xc, yc, h, ex, ey, eh, v, vx, vy, theta, tx, ty, shape, a, b, d
):
    c1 = obstacle_severity(shape, ex, ey, eh, v, DISCS.offsets, xc, yc, math.cos(h), math.sin(h), vx, vy, a, b, d, 40.0)
    ex2, ey2 = _rigid(ex, ey, theta, tx, ty)
    xc2, yc2 = _rigid(xc, yc, theta, tx, ty)
    vx2, vy2 = _rigid(vx, vy, theta, 0.0, 0.0)
    c2 = obstacle_severity(
        shape,
        ex2,
        ey2,
        eh + theta,
        v,
        DISCS.offsets,
        xc2,
        yc2,
        math.cos(h + theta),
        math.sin(h + theta),
        vx2,
        vy2,
        a,
        b,
        d,
        40.0,
    )
    assert c2 == pytest.approx(c1, rel=1e-6, abs=1e-5)


# --------------------------------------------------------------------------- monotonicity


@settings(max_examples=100, deadline=None)
@given(shapes, semi, semi, fuzz, angle, st.floats(0.0, 20.0), st.floats(0.0, 20.0))
def test_shape_value_non_increasing_along_rays(shape, a, b, d, alpha, r1, r2):
    r1, r2 = sorted((r1, r2))
    c, s = math.cos(alpha), math.sin(alpha)
    f1 = shape_value(shape, r1 * c, r1 * s, a, b, d)
    f2 = shape_value(shape, r2 * c, r2 * s, a, b, d)
    assert 0.0 <= f2 <= f1 + 1e-12 <= 1.0 + 1e-12


def test_shape_value_decreases_strictly_in_the_fuzzy_band():
    rs = np.linspace(1.0, 2.0, 50)
    for shape in (SHAPE_ELLIPSE, SHAPE_RECTANGLE):
        f = shape_value(shape, rs, 0.0 * rs, 1.0, 1.0, 0.5)
        assert f[0] == 1.0
        assert np.all(np.diff(f[1:]) < 0.0)


@FAST
@given(coord, coord, angle, shapes, semi, semi, fuzz, speed, speed, angle)
def test_obstacle_severity_non_decreasing_in_ego_speed_static_obstacle(ex, ey, eh, shape, a, b, d, v1, v2, h):
    v1, v2 = sorted((v1, v2))
    args = (DISCS.offsets, 1.0, -2.0, math.cos(h), math.sin(h), 0.0, 0.0, a, b, d, 40.0)
    # pull the ego close to the obstacle so that f is not 0
    ex, ey = 1.0 + ex / 20.0, -2.0 + ey / 20.0
    c1 = obstacle_severity(shape, ex, ey, eh, v1, *args)
    c2 = obstacle_severity(shape, ex, ey, eh, v2, *args)
    assert c1 <= c2 + 1e-12


@FAST
@given(
    st.floats(-3.0, 3.0),
    st.floats(-3.0, 3.0),
    angle,
    shapes,
    semi,
    semi,
    fuzz,
    angle,
    st.tuples(speed, vel, vel),
    st.tuples(speed, vel, vel),
)
def test_obstacle_severity_non_decreasing_in_relative_speed(ex, ey, eh, shape, a, b, d, h, m1, m2):
    def cs(m):
        v, vx, vy = m
        return obstacle_severity(
            shape, ex, ey, eh, v, DISCS.offsets, 0.0, 0.0, math.cos(h), math.sin(h), vx, vy, a, b, d, 40.0
        )

    vr1 = relative_speed(m1[0], eh, m1[1], m1[2])
    vr2 = relative_speed(m2[0], eh, m2[1], m2[2])
    if vr1 > vr2:
        m1, m2 = m2, m1
    assert cs(m1) <= cs(m2) + 1e-9


# --------------------------------------------------------------------------- eq. (6)


@FAST
@given(
    coord,
    coord,
    angle,
    speed,
    coord,
    coord,
    angle,
    vel,
    vel,
    shapes,
    semi,
    semi,
    fuzz,
    st.floats(0.0, 200.0),
    st.booleans(),
)
def test_obstacle_severity_is_c_times_vr_times_f(ex, ey, eh, v, xc, yc, h, vx, vy, shape, a, b, d, c, point):
    offsets = Footprint.point().offsets if point else DISCS.offsets
    ex, ey = xc + ex / 10.0, yc + ey / 10.0  # near the obstacle
    cos_h, sin_h = math.cos(h), math.sin(h)
    f = body_shape_value(shape, ex, ey, eh, offsets, xc, yc, cos_h, sin_h, a, b, d)
    vr = relative_speed(v, eh, vx, vy)
    expected = c * vr * f
    cs = obstacle_severity(shape, ex, ey, eh, v, offsets, xc, yc, cos_h, sin_h, vx, vy, a, b, d, c)
    assert collision_severity(c, vr, f) == pytest.approx(expected, rel=1e-12, abs=1e-12)
    assert cs == pytest.approx(expected, rel=1e-9, abs=1e-9)
    cs_sq = obstacle_severity(shape, ex, ey, eh, v, offsets, xc, yc, cos_h, sin_h, vx, vy, a, b, d, c, squared=True)
    assert cs_sq == pytest.approx(cs * cs, rel=1e-9, abs=1e-9)


def test_point_footprint_severity_equals_shape_value_at_reference_point():
    """With the point footprint, cs = C * V_r * f_d(x_p, y_p) exactly as in eq. (6)."""
    cs = obstacle_severity(
        SHAPE_ELLIPSE, 1.3, 0.0, 0.0, 10.0, (0.0,), 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.5, 40.0
    )
    assert cs == pytest.approx(40.0 * 10.0 * math.exp(-((0.3 / 0.5) ** 4)), rel=1e-12)


# --------------------------------------------------------------------------- relative speed


def test_relative_speed_car_beside_at_equal_velocity_is_zero():
    for h in (0.0, 0.7, -2.5, math.pi):
        assert relative_speed(10.0, h, 10.0 * math.cos(h), 10.0 * math.sin(h)) == pytest.approx(0.0, abs=1e-12)


def test_relative_speed_perpendicular_pedestrian():
    assert relative_speed(10.0, 0.0, 0.0, 1.0) == pytest.approx(math.sqrt(101.0), rel=1e-14)
    assert relative_speed(10.0, 0.0, 0.0, -1.0) == pytest.approx(math.sqrt(101.0), rel=1e-14)
    assert relative_speed_sq(10.0, math.pi / 2, 1.0, 0.0) == pytest.approx(101.0, rel=1e-14)


def test_relative_speed_head_on_and_same_direction():
    assert relative_speed(10.0, 0.0, -5.0, 0.0) == pytest.approx(15.0)
    assert relative_speed(10.0, 0.0, 4.0, 0.0) == pytest.approx(6.0)  # the paper's v - v_o
    assert relative_speed(10.0, 0.0, 0.0, 0.0) == pytest.approx(10.0)


# --------------------------------------------------------------------------- numpy == CasADi

_S = {n: ca.SX.sym(n) for n in "x y a b d h v xc yc oh vx vy C".split()}


def _cafun(expr, names):
    return ca.Function("f", [_S[n] for n in names], [expr])


_SHAPE_FUNS = {
    "rectangle": (f_rectangle, _cafun(f_rectangle(_S["x"], _S["y"], _S["a"], _S["b"], _S["d"]), "xyabd")),
    "ellipse": (f_ellipse, _cafun(f_ellipse(_S["x"], _S["y"], _S["a"], _S["b"], _S["d"]), "xyabd")),
    "rect_unit": (
        lambda x, y, a, b, d: f_rectangle_unit(x, y, d),
        _cafun(f_rectangle_unit(_S["x"], _S["y"], _S["d"]), "xyd"),
    ),
}


@pytest.mark.parametrize("name", sorted(_SHAPE_FUNS))
def test_shape_functions_numpy_equals_casadi(name):
    npf, caf = _SHAPE_FUNS[name]
    rng = np.random.default_rng(1)
    n = 300
    x, y = rng.uniform(-8, 8, n), rng.uniform(-8, 8, n)
    a, b, d = rng.uniform(0.3, 4, n), rng.uniform(0.3, 4, n), rng.uniform(0.1, 2, n)
    ref = npf(x, y, a, b, d)
    assert 0.1 < np.mean(ref > 1e-6) < 0.95  # the sample reaches inside, band and outside
    for i in range(n):
        args = (x[i], y[i], d[i]) if name == "rect_unit" else (x[i], y[i], a[i], b[i], d[i])
        assert float(caf(*args)) == pytest.approx(ref[i], rel=1e-12, abs=1e-15)


def _severity_of(v, cos, sin, footprint, shape, squared):
    """obstacle_severity with the arguments taken from the name -> value mapping ``v``."""
    return obstacle_severity(
        shape, v["x"], v["y"], v["h"], v["v"], footprint.offsets, v["xc"], v["yc"],
        cos(v["oh"]), sin(v["oh"]), v["vx"], v["vy"], v["a"], v["b"], v["d"], v["C"],
        squared=squared,
    )


@pytest.mark.parametrize("footprint", [Footprint.point(), DISCS])
@pytest.mark.parametrize("shape", [SHAPE_ELLIPSE, SHAPE_RECTANGLE])
@pytest.mark.parametrize("squared", [False, True])
def test_obstacle_severity_numpy_equals_casadi(footprint, shape, squared):
    expr = _severity_of(_S, ca.cos, ca.sin, footprint, shape, squared)
    names = ["x", "y", "h", "v", "xc", "yc", "oh", "vx", "vy", "a", "b", "d", "C"]
    fun = _cafun(expr, names)
    rng = np.random.default_rng(2)
    n = 200
    vals = {
        "x": rng.uniform(-6, 6, n),
        "y": rng.uniform(-6, 6, n),
        "h": rng.uniform(-3, 3, n),
        "v": rng.uniform(0, 20, n),
        "xc": rng.uniform(-1, 1, n),
        "yc": rng.uniform(-1, 1, n),
        "oh": rng.uniform(-3, 3, n),
        "vx": rng.uniform(-5, 5, n),
        "vy": rng.uniform(-5, 5, n),
        "a": rng.uniform(0.3, 3, n),
        "b": rng.uniform(0.3, 3, n),
        "d": rng.uniform(0.1, 1.5, n),
        "C": rng.uniform(0, 200, n),
    }
    ref = _severity_of(vals, np.cos, np.sin, footprint, shape, squared)
    assert np.count_nonzero(ref > 1e-3) > n // 10
    for i in range(n):
        got = float(fun(*[vals[k][i] for k in names]))
        assert got == pytest.approx(ref[i], rel=1e-10, abs=1e-10)


# --------------------------------------------------------------------------- footprint


@pytest.mark.parametrize("count", [1, 2, 3, 4, 8])
def test_footprint_discs_cover_the_body(count):
    length, width, wheelbase = 4.5, 1.8, 2.7
    fp = Footprint.discs(length=length, width=width, wheelbase=wheelbase, count=count)
    assert len(fp.offsets) == count
    centres = np.array(fp.offsets)
    xs = np.linspace(wheelbase / 2 - length / 2, wheelbase / 2 + length / 2, 91)
    ys = np.linspace(-width / 2, width / 2, 37)
    px, py = np.meshgrid(xs, ys)
    dist = np.hypot(px[..., None] - centres, py[..., None])
    assert np.all(dist.min(axis=-1) <= fp.radius + 1e-12)
    # and the cover is tight: the discs are those through the slice corners
    assert fp.radius == pytest.approx(math.hypot(length / (2 * count), width / 2), rel=1e-12)


@pytest.mark.parametrize("count", [1, 2, 3, 5])
def test_footprint_offsets_symmetric_about_half_wheelbase(count):
    wheelbase = 2.7
    offs = sorted(Footprint.discs(length=4.5, width=1.8, wheelbase=wheelbase, count=count).offsets)
    for lo, hi in zip(offs, reversed(offs), strict=True):
        assert lo + hi == pytest.approx(wheelbase, abs=1e-12)
    assert np.mean(offs) == pytest.approx(wheelbase / 2, abs=1e-12)


def test_footprint_discs_three_hand_values():
    fp = Footprint.discs(length=4.5, width=1.8, wheelbase=2.7, count=3)
    assert fp.offsets == pytest.approx((-0.15, 1.35, 2.85), abs=1e-12)
    assert fp.radius == pytest.approx(math.hypot(0.75, 0.9), rel=1e-12)


def test_footprint_point():
    fp = Footprint.point()
    assert fp.offsets == (0.0,)
    assert fp.radius == 0.0


def test_footprint_discs_rejects_zero_count():
    with pytest.raises(ValueError):
        Footprint.discs(4.5, 1.8, 2.7, 0)


# --------------------------------------------------------------------------- union probability


@FAST
@given(unit_interval)
def test_union_single_value_passthrough(f):
    assert union_probability([f]) == f


def test_union_single_array_passthrough():
    arr = np.array([0.1, 0.5, 0.9])
    assert union_probability([arr]) is arr


@FAST
@given(st.lists(unit_interval, min_size=1, max_size=6), st.integers(0, 5))
def test_union_is_one_when_any_value_is_one(values, pos):
    values.insert(pos % (len(values) + 1), 1.0)
    assert union_probability(values) == 1.0


@FAST
@given(st.lists(unit_interval, min_size=1, max_size=8))
def test_union_bounds(values):
    u = union_probability(values)
    assert u <= 1.0
    assert u >= max(values) - 1e-12
    assert u == pytest.approx(1.0 - math.prod(1.0 - f for f in values), abs=1e-12)


def test_union_of_two_halves():
    assert union_probability([0.5, 0.5]) == pytest.approx(0.75)
    assert union_probability([0.0, 0.0, 0.0]) == 0.0


# --------------------------------------------------------------------------- severity field


def _scenario(footprint: str, ped_speed: float = 0.0):
    return parse_scenario(
        {
            "ego": {"position": [0, 0], "heading": 0.0, "speed": 10.0, "footprint": footprint},
            "severity_table": "setting_1",
            "obstacles": [
                {"id": "ped", "kind": "pedestrian", "position": [12.0, 1.0], "heading": math.pi / 2, "speed": ped_speed}
            ],
        }
    )


@pytest.mark.parametrize("footprint", ["point", "discs"])
def test_severity_field_peaks_at_the_pedestrian(footprint):
    sc = _scenario(footprint)
    xs, ys = np.meshgrid(np.linspace(-10, 30, 161), np.linspace(-15, 15, 121))
    field = severity_field(sc, 0.0, xs, ys)
    at_ped = float(severity_field(sc, 0.0, 12.0, 1.0))
    assert at_ped == pytest.approx(40.0 * 10.0, rel=1e-12)  # f = 1 there, V_r = ego speed
    assert at_ped >= field.max() - 1e-9
    far = severity_field(sc, 0.0, np.array([-10.0, 30.0, 12.0]), np.array([-15.0, 15.0, 15.0]))
    assert np.all(far < 1e-9)
    assert np.all(field >= 0.0)


def test_severity_field_point_footprint_is_c_vr_f():
    sc = _scenario("point")
    # centre: C * V_r; 0.3 m (the radius) + 0.5 * 0.3 m outside: exp(-1) of it (d = 0.5 relative)
    assert float(severity_field(sc, 0.0, 12.0, 1.0)) == pytest.approx(400.0, rel=1e-12)
    assert float(severity_field(sc, 0.0, 12.45, 1.0)) == pytest.approx(400.0 * math.exp(-1.0), rel=1e-9)
    # an ego standing still next to a static pedestrian: V_r = 0, no severity
    assert float(severity_field(sc, 0.0, 12.0, 1.0, ego_speed=0.0)) == 0.0


def test_severity_field_moving_pedestrian_and_time():
    sc = _scenario("point", ped_speed=1.0)
    # at t = 2 s the pedestrian (heading +y, 1 m/s) is at (12, 3); V_r = |(10, 0) - (0, 1)|
    assert float(severity_field(sc, 2.0, 12.0, 3.0)) == pytest.approx(40.0 * math.sqrt(101.0), rel=1e-12)
    assert float(severity_field(sc, 2.0, 12.0, 1.0)) < 1e-6  # its start is left behind


def test_severity_field_discs_keep_the_fuzzy_band_width():
    """Grown by the disc radius r, the shape keeps its fuzzy band in metres (d_eff of evaluate.Geometry):
    a disc whose edge is d * a outside the pedestrian sees exp(-1), like the paper's point model."""
    sc = _scenario("discs")
    fp = Footprint.discs(4.5, 1.8, 2.7, 3)
    grown = 0.3 + fp.radius
    # front disc (offset 2.85) centred 0.3 + r + 0.5 * 0.3 m behind the pedestrian at (12, 1)
    x_ref = 12.0 - max(fp.offsets) - (grown + 0.5 * 0.3)
    assert float(severity_field(sc, 0.0, x_ref, 1.0)) == pytest.approx(400.0 * math.exp(-1.0), rel=1e-9)


def test_severity_field_discs_beside_a_rectangle():
    """Semi-extents along / across the heading are used the right way round, and grown by r."""
    sc = parse_scenario(
        {
            "ego": {"position": [0, 0], "heading": 0.0, "speed": 10.0},
            "severity_table": "setting_1",
            "obstacles": [{"id": "car", "kind": "car", "position": [20.0, 5.0], "heading": 0.0}],
        }
    )
    fp = Footprint.discs(4.5, 1.8, 2.7, 3)
    # all three disc centres lie beside the long side, 0.9 + r + 0.5 * 0.9 m below the car's axis
    y_ref = 5.0 - (0.9 + fp.radius + 0.5 * 0.9)
    val = float(severity_field(sc, 0.0, 20.0 - 1.35, y_ref))
    assert val == pytest.approx(20.0 * 10.0 * (1.0 - (1.0 - math.exp(-1.0)) ** 3), rel=1e-9)
    # with the front disc centred on the front edge of the car the body touches it: f = 1
    assert float(severity_field(sc, 0.0, 20.0 + 2.25 - 2.85, 5.0)) == pytest.approx(200.0, rel=1e-12)
