"""Geometric clearance between the ego body and obstacles (planner.evaluate.clearance)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.evaluate import clearance
from tests.conftest import street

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
