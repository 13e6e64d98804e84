"""Eqs. (12)–(16) as named pieces (planner.formulation.problem): the same numbers for numpy and CasADi."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from planner.formulation.problem import (
    control_bounds,
    initial_state,
    j1_quadrature,
    j2,
    reachable_speed,
    severity_bound,
    trapezoid_weights,
)
from tests.conftest import street


def test_trapezoid_weights_are_uniform_inside() -> None:
    w = trapezoid_weights(6)
    np.testing.assert_array_equal(w, [0.5, 1, 1, 1, 1, 0.5])
    with pytest.raises(ValueError):
        trapezoid_weights(1)


@pytest.mark.parametrize("rule", ["trapezoid", "simpson"])
def test_j1_quadrature_is_the_same_for_numpy_and_casadi(rule: str) -> None:
    values = np.random.default_rng(1).random(9)
    sym = ca.SX.sym("c", 1, 9)
    numeric = j1_quadrature(values, 0.1, rule)
    symbolic = float(ca.Function("q", [sym], [j1_quadrature(sym, 0.1, rule)])(values.reshape(1, -1)))
    assert numeric == pytest.approx(symbolic, rel=1e-14)


def test_quadratures_integrate_what_they_should_exactly() -> None:
    t = np.linspace(0.0, 2.0, 21)
    assert j1_quadrature(3.0 * t + 1.0, t[1] - t[0]) == pytest.approx(8.0, rel=1e-12)  # linear: trapezoid
    assert j1_quadrature(t**3, t[1] - t[0], "simpson") == pytest.approx(4.0, rel=1e-12)  # cubic: Simpson
    with pytest.raises(ValueError, match="odd"):
        j1_quadrature(np.ones(4), 0.1, "simpson")


def test_bounds_and_initial_state_come_from_the_ego() -> None:
    sc = street([], speed=7.0, heading=0.3, steering=0.1, accel_limits=(-3.0, 2.0), steering_limits=(-0.4, 0.5))
    lo, hi = control_bounds(sc.ego)
    np.testing.assert_array_equal(lo, [-3.0, -0.4])
    np.testing.assert_array_equal(hi, [2.0, 0.5])
    np.testing.assert_array_equal(initial_state(sc.ego), [0.0, 0.0, 0.3, 7.0, 0.1])
    assert reachable_speed(sc.ego, 2.0) == pytest.approx(11.0)
    braking_only = street([], accel_limits=(-3.0, -1.0))
    assert reachable_speed(braking_only.ego, 2.0) == pytest.approx(10.0)


def test_j2_of_a_piecewise_constant_command() -> None:
    cmd = np.array([0.1, -0.2, 0.0, 0.3])
    assert j2(cmd, 0.5) == pytest.approx(0.5 * (0.01 + 0.04 + 0.09))
    sym = ca.SX.sym("d", 4)
    assert float(ca.Function("j2", [sym], [j2(sym, 0.5)])(cmd)) == pytest.approx(j2(cmd, 0.5))


def test_severity_bound_is_relative_with_an_absolute_floor() -> None:
    assert severity_bound(100.0, 0.01, 1e-3) == pytest.approx((101.0, 1.0))
    assert severity_bound(0.0, 0.01, 1e-3) == pytest.approx((1e-3, 1e-3))  # J1* = 0 still leaves room
