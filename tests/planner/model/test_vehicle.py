"""Properties of the kinematic bicycle model with steering lag, eqs. (7)-(11) (planner/model/vehicle.py)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model._ops import NUMPY
from planner.model.vehicle import NU, NX, bicycle_rhs, dynamics, lateral_acceleration, simulate, stacked_rhs

L = 2.7
LAG = 0.2
FAST = settings(max_examples=60, deadline=None)


def _run(x0, control, duration, n=20, substeps=8, wheelbase=L, lag=LAG):
    controls = np.tile(np.asarray(control, dtype=float), (n, 1))
    xs = simulate(np.asarray(x0, dtype=float), controls, duration / n, wheelbase, lag, substeps=substeps)
    t = np.linspace(0.0, duration, n + 1)
    return t, xs


def test_simulate_shape_and_initial_state():
    x0 = np.array([1.0, 2.0, 0.3, 5.0, 0.1])
    t, xs = _run(x0, [0.0, 0.1], 1.0, n=7)
    assert xs.shape == (8, NX)
    assert np.array_equal(xs[0], x0)
    assert simulate(x0, np.zeros((0, NU)), 0.1, L, LAG).shape == (1, NX)


@pytest.mark.parametrize("v", [0.0, 1.0, 10.0, 27.5])
def test_straight_line(v):
    t, xs = _run([0.0, 0.0, 0.0, v, 0.0], [0.0, 0.0], 3.0, n=30)
    assert xs[:, 0] == pytest.approx(v * t, rel=1e-12, abs=1e-12)
    assert np.all(xs[:, 1] == 0.0)
    assert np.all(xs[:, 2] == 0.0)
    assert np.all(xs[:, 3] == v)
    assert np.all(xs[:, 4] == 0.0)


@pytest.mark.parametrize("heading", [0.5, -2.0, math.pi])
def test_straight_line_along_any_heading(heading):
    v = 8.0
    t, xs = _run([3.0, -1.0, heading, v, 0.0], [0.0, 0.0], 2.0)
    assert xs[:, 0] == pytest.approx(3.0 + v * t * math.cos(heading), abs=1e-10)
    assert xs[:, 1] == pytest.approx(-1.0 + v * t * math.sin(heading), abs=1e-10)
    assert np.all(xs[:, 2] == heading)


@pytest.mark.parametrize(("v", "delta"), [(10.0, 0.1), (5.0, 0.4), (12.0, -0.25)])
def test_constant_radius_turn(v, delta):
    """delta(0) = delta_s, so the lag does nothing: a circle of radius R = L / tan(delta) around (0, R)."""
    duration = 2.0
    t, xs = _run([0.0, 0.0, 0.0, v, delta], [0.0, delta], duration, n=40, substeps=10)
    R = L / math.tan(delta)
    assert xs[:, 4] == pytest.approx(np.full_like(t, delta), abs=1e-14)
    assert xs[:, 2] == pytest.approx(v * t / R, rel=1e-9, abs=1e-12)
    dist = np.hypot(xs[:, 0] - 0.0, xs[:, 1] - R)
    assert dist == pytest.approx(np.full_like(t, abs(R)), rel=1e-6)
    # and the point on the circle is the one reached after the arc length v t
    phi = v * t / R
    assert xs[:, 0] == pytest.approx(R * np.sin(phi), rel=1e-6, abs=1e-6 * abs(R))
    assert xs[:, 1] == pytest.approx(R * (1.0 - np.cos(phi)), rel=1e-6, abs=1e-6 * abs(R))


@pytest.mark.parametrize(("delta_s", "lag"), [(0.3, 0.2), (-0.5, 0.1), (0.55, 1.0)])
def test_steering_lag_first_order(delta_s, lag):
    """Eq. (11) with v = 0: delta(t) = delta_s (1 - exp(-t / DeltaT)); the car does not move."""
    t, xs = _run([0.0, 0.0, 0.0, 0.0, 0.0], [0.0, delta_s], 1.5, n=30, substeps=10, lag=lag)
    expected = delta_s * (1.0 - np.exp(-t / lag))
    assert xs[:, 4] == pytest.approx(expected, abs=1e-7)
    assert np.all(xs[:, :4] == 0.0)


def test_steering_lag_relaxes_from_any_start():
    t, xs = _run([0.0, 0.0, 0.0, 0.0, 0.4], [0.0, -0.2], 1.0, n=20, substeps=10)
    assert xs[:, 4] == pytest.approx(-0.2 + 0.6 * np.exp(-t / LAG), abs=1e-7)


@pytest.mark.parametrize(("v0", "a"), [(10.0, 1.0), (10.0, -0.5), (0.0, 3.0), (20.0, -2.0)])
def test_constant_acceleration(v0, a):
    t, xs = _run([0.0, 0.0, 0.0, v0, 0.0], [a, 0.0], 3.0, n=15)
    assert xs[:, 3] == pytest.approx(v0 + a * t, rel=1e-12, abs=1e-12)
    assert xs[:, 0] == pytest.approx(v0 * t + 0.5 * a * t * t, rel=1e-12, abs=1e-12)
    assert np.all(xs[:, 1] == 0.0)


def test_piecewise_constant_controls_change_per_interval():
    controls = np.array([[1.0, 0.0], [-1.0, 0.0], [2.0, 0.0]])
    xs = simulate(np.array([0.0, 0.0, 0.0, 5.0, 0.0]), controls, 0.5, L, LAG)
    assert xs[:, 3] == pytest.approx([5.0, 5.5, 5.0, 6.0], abs=1e-12)


@pytest.mark.parametrize(("v", "delta", "wb"), [(10.0, 0.1, 2.7), (5.0, -0.3, 3.0), (0.0, 0.5, 2.7), (20.0, 0.0, 2.7)])
def test_lateral_acceleration_hand_values(v, delta, wb):
    assert lateral_acceleration(v, delta, wb) == pytest.approx(v * v * math.tan(delta) / wb, rel=1e-14, abs=0.0)


def test_lateral_acceleration_is_centripetal_on_the_circle():
    """On the constant-radius turn a_lat = v^2 / R."""
    v, delta = 10.0, 0.2
    R = L / math.tan(delta)
    assert lateral_acceleration(v, delta, L) == pytest.approx(v * v / R, rel=1e-14)


_V = ca.SX.sym("v")
_D = ca.SX.sym("delta")
_W = ca.SX.sym("L")
_LAT = ca.Function("lat", [_V, _D, _W], [lateral_acceleration(_V, _D, _W)])


@FAST
@given(st.floats(0.0, 40.0), st.floats(-1.2, 1.2), st.floats(0.6, 20.0))
def test_lateral_acceleration_numpy_equals_casadi(v, delta, wb):
    ref = lateral_acceleration(np.float64(v), np.float64(delta), np.float64(wb))
    assert float(_LAT(v, delta, wb)) == pytest.approx(float(ref), rel=1e-12, abs=1e-12)


def test_lateral_acceleration_vectorised():
    v = np.array([0.0, 5.0, 10.0])
    d = np.array([0.1, -0.2, 0.3])
    assert lateral_acceleration(v, d, L) == pytest.approx(v * v * np.tan(d) / L, rel=1e-14)


states = st.tuples(st.floats(-100, 100), st.floats(-100, 100), st.floats(-4, 4), st.floats(0, 40), st.floats(-1.2, 1.2))
controls = st.tuples(st.floats(-15, 15), st.floats(-1.2, 1.2))


@FAST
@given(states, controls, st.floats(0.6, 20.0), st.floats(0.01, 2.0))
def test_dynamics_function_equals_numpy_rhs(state, control, wb, lag):
    x = np.array(state)
    u = np.array(control)
    ref = np.array([float(r) for r in bicycle_rhs(x, u, wb, lag)])
    got = np.asarray(dynamics()(x, u, np.array([wb, lag]))).ravel()
    assert got == pytest.approx(ref, rel=1e-12, abs=1e-12)
    # and the numpy rhs is eqs. (7)-(11) written out
    _, _, phi, v, delta = state
    a, delta_s = control
    expected = [v * math.cos(phi), v * math.sin(phi), v * math.tan(delta) / wb, a, (delta_s - delta) / lag]
    assert ref == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_dynamics_signature():
    f = dynamics()
    assert f.n_in() == 3
    assert f.size1_in(0) == NX and f.size1_in(1) == NU and f.size1_in(2) == 2
    assert f.size1_out(0) == NX


def test_stacked_rhs_is_the_rhs_row_by_row():
    """stacked_rhs (the numpy roll-outs' f) is eqs. (7)-(11) of bicycle_rhs on every column, also when
    the controls broadcast against the states."""
    rng = np.random.default_rng(5)
    x = rng.normal(size=(NX, 4, 3))
    u = rng.normal(size=(NU, 4, 3))
    got = stacked_rhs(x, u, (L, LAG))
    assert got.shape == (NX, 4, 3)
    for i in range(4):
        for j in range(3):
            want = bicycle_rhs(x[:, i, j], u[:, i, j], L, LAG)
            np.testing.assert_allclose(got[:, i, j], np.array(want, dtype=float), rtol=1e-15)
    one = stacked_rhs(x, u[:, :1, :1], (L, LAG))  # one control for every state
    np.testing.assert_allclose(one[3], np.broadcast_to(u[0, 0, 0], (4, 3)))
    np.testing.assert_array_equal(np.array(bicycle_rhs(x, u, L, LAG, NUMPY)), got)
