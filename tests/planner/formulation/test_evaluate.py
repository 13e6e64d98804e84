"""Geometric clearance (planner.formulation.evaluate.clearance), the no-tunnelling rule for M, the fine quadrature."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import PlannerOptions, load_scenario
from planner.formulation.evaluate import (
    SUBSTEP_BOUND,
    Substeps,
    clearance,
    fine_j1,
    footprint_of,
    obstacle_geometry,
    obstacle_max_speed,
    quadrature_substeps,
    relevant_obstacles,
)
from planner.model.scenario import Scenario
from tests.conftest import ROOT, street

DATA = ROOT / "tests" / "data"

# default ego: 4.5 x 1.8 m, wheelbase 2.7 m, so its body spans x in [-0.9, 3.6] around the rear axle


def _gap(obstacle: dict, x: float = 0.0, y: float = 0.0, heading: float = 0.0) -> float:
    sc = street([obstacle])
    states = np.array([[x, y, heading, 10.0, 0.0]])
    return float(clearance(sc, np.array([0.0]), states, sc.obstacles[0])[0])


@pytest.mark.parametrize("dy", [0.5, 1.0, 2.5])
def test_gap_beside_a_rectangle(dy: float) -> None:
    car = {"id": "c", "kind": "car", "position": [1.35, 0.9 + 0.9 + dy], "length": 4.5, "width": 1.8}
    assert _gap(car) == pytest.approx(dy, abs=1e-9)


def test_gap_ahead_of_a_circle() -> None:
    ped = {"id": "p", "kind": "pedestrian", "shape": "circle", "position": [3.6 + 0.3 + 2.0, 0.0],
           "length": 0.6, "width": 0.6}
    assert _gap(ped) == pytest.approx(2.0, abs=1e-6)


def test_overlap_is_not_positive_even_with_the_obstacle_inside_the_body() -> None:
    ped = {"id": "p", "kind": "pedestrian", "shape": "circle", "position": [1.35, 0.0], "length": 0.6, "width": 0.6}
    assert _gap(ped) <= 0.0
    bus = {"id": "b", "kind": "bus", "position": [1.0, 0.5], "length": 12.0, "width": 2.5}
    assert _gap(bus) < 0.0


def test_gap_follows_the_ego_heading() -> None:
    car = {"id": "c", "kind": "car", "position": [0.0, 3.6 + 1.0 + 2.25], "heading": math.pi / 2,
           "length": 4.5, "width": 1.8}
    # ego pointing north: its front is 3.6 m up the y axis; the car's rear is 1.0 m beyond it
    assert _gap(car, heading=math.pi / 2) == pytest.approx(1.0, abs=1e-6)


# --------------------------------------------------------------------------- M, the quadrature's samples


def _m(sc: Scenario) -> Substeps:
    o = PlannerOptions()
    rel = relevant_obstacles(sc, footprint_of(sc.ego))
    return quadrature_substeps(sc, rel, o.sample_spacing, o.samples_per_feature, o.max_substeps)


def _crossing(speed: float, width: float = 0.6, ego_speed: float = 0.0) -> Scenario:
    """A pedestrian-sized obstacle crossing 6 m ahead of the ego at ``speed``."""
    return street([{"id": "x", "kind": "pedestrian", "position": [6.0, -2.0 - 2.0 * speed], "heading": math.pi / 2,
                    "speed": speed, "length": width, "width": width}], speed=ego_speed)


def test_m_grows_with_the_obstacle_speed() -> None:
    ms = [_m(_crossing(v)).m for v in (0.0, 5.0, 15.0, 30.0)]
    assert ms == sorted(ms) and ms[-1] > ms[0]
    # the relative travel per interval across the obstacle's width (grown by the footprint): >= 8 samples
    sc = _crossing(30.0)
    g = obstacle_geometry(sc.obstacles[0], footprint_of(sc.ego))
    g_width = 2.0 * min(g.a, g.b) * (1.0 + g.d)  # core plus fuzzy band, grown by the footprint
    v_rel = sc.ego.speed + sc.ego.accel_limits[1] * sc.horizon.duration + 30.0
    assert v_rel * sc.horizon.dt / _m(sc).m <= g_width / PlannerOptions().samples_per_feature * (1 + 1e-9)


def test_a_static_scene_keeps_the_ego_travel_rule() -> None:
    sc = street([{"id": "p", "kind": "pedestrian", "position": [15.0, 0.0]}])
    travel = (sc.ego.speed + sc.ego.accel_limits[1] * sc.horizon.duration) * sc.horizon.dt
    from planner.formulation.evaluate import MIN_SUBSTEPS

    # a standing pedestrian (4 m wide with the footprint) needs fewer samples than the ego's travel
    assert _m(sc).m == max(MIN_SUBSTEPS, math.ceil(travel / PlannerOptions().sample_spacing - 1e-9))
    assert _m(sc).tightest is None


def test_each_obstacle_against_its_own_width() -> None:
    """A slow wide obstacle does not hide a fast thin one (and the fast one is named)."""
    fast_thin = {"id": "thin", "kind": "bicycle", "position": [8.0, -30.0], "heading": math.pi / 2, "speed": 15.0,
                 "length": 0.4, "width": 0.4}
    slow_wide = {"id": "bus", "kind": "bus", "position": [20.0, 3.5], "speed": 1.0}
    both = _m(street([fast_thin, slow_wide], speed=2.0))
    assert both.m == _m(street([fast_thin], speed=2.0)).m > _m(street([slow_wide], speed=2.0)).m
    assert both.tightest == "thin"


def test_trajectory_obstacles_use_their_fastest_leg() -> None:
    sc = street([{"id": "t", "kind": "car", "trajectory": [[0.0, 10.0, -20.0, 1.57], [1.0, 10.0, -18.0, 1.57],
                                                           [1.5, 10.0, -8.0, 1.57]]}])
    assert obstacle_max_speed(sc.obstacles[0]) == pytest.approx(20.0)


def test_above_max_substeps_m_is_raised_up_to_the_bound_and_says_so() -> None:
    sc = load_scenario(DATA / "red_point_cap.json")  # 33.5 m/s past 0.3 m hard-edged pedestrians: ~90 wanted
    q = _m(sc)
    assert q.wanted > SUBSTEP_BOUND and q.m == SUBSTEP_BOUND and q.capped
    assert "samples per control interval" in q.note and repr(q.tightest) in q.note
    fast = _m(load_scenario(DATA / "red_fast_crossing.json"))  # the standing ego, a car at 30 m/s
    assert not fast.capped and fast.m > 1 and fast.tightest == "car"


@pytest.mark.parametrize(("name", "rel"), [("red_point_cap.json", 0.03), ("red_fast_crossing.json", 0.02)])
def test_fine_j1_follows_fast_and_thin_obstacles(name: str, rel: float) -> None:
    """The reference quadrature of the consistency checks samples by the same rule (uncapped):
    driving straight on, it agrees with a far finer one (a check that tunnels cannot catch tunnelling;
    on main, fine_j1 put 20 points per interval on point_cap: 5518 against 9380 at 200).  The
    pedestrians of point_cap have hard edges (d = 0.001), a step in the integrand that Simpson's
    rule resolves only to first order: 3 % there."""
    sc = load_scenario(DATA / name)
    controls = np.zeros((sc.horizon.steps, 2))
    reference = fine_j1(sc, controls, per_interval=400)
    assert reference > 0.0
    assert fine_j1(sc, controls) == pytest.approx(reference, rel=rel)


def test_a_short_coarse_horizon_gets_enough_samples_for_its_j1() -> None:
    """0.5 s in 10 steps at 12 m/s, two pedestrians met at the horizon's end: the travel rule alone
    gives M = 2; with MIN_SUBSTEPS the plan's J1* is within 2 % of a fine quadrature of its own path."""
    import planner
    from planner.formulation.evaluate import MIN_SUBSTEPS

    sc = load_scenario(DATA / "red_short_horizon.json")
    assert _m(sc).m == MIN_SUBSTEPS
    r = planner.plan(sc)
    assert r.status == "optimal", r.message
    assert r.J1_level1 == pytest.approx(fine_j1(sc, r.level1.controls), rel=0.02)
    assert r.J1_level2 == pytest.approx(fine_j1(sc, r.level2.controls), rel=0.02)


def test_fine_j1_of_a_speck_stays_bounded() -> None:
    """A speck with hard edges asks the rule for many samples per interval (1 200 at the smallest
    size a scenario may hold, 1 cm, millions for a smaller one); the reference quadrature takes at
    most FINE_BOUND and stays finite."""
    from planner.formulation.evaluate import FINE_BOUND

    sc = load_scenario(DATA / "red_tiny_point.json")
    assert _m(sc).wanted > 10 * FINE_BOUND
    controls = np.zeros((sc.horizon.steps, 2))
    assert math.isfinite(fine_j1(sc, controls))
