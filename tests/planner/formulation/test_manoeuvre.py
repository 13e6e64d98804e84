"""Manoeuvre classes (planner.formulation.manoeuvre): sides, braking, labels, and the vectorised form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.formulation.manoeuvre import LEFT, RIGHT, Manoeuvre, class_codes, classify, sides_kernel
from planner.model.scenario import Scenario
from planner.search.seeds import track_offset
from tests.conftest import street

CAR = {"id": "car", "kind": "car", "position": [20.0, 0.0], "length": 4.5, "width": 1.8}


def _path(sc: Scenario, offset: float, accel: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    u, x = track_offset(sc, offset, accel=accel)
    t = np.arange(x.shape[0]) * sc.horizon.dt
    return t, x


def test_swerving_left_passes_left_of_the_car_ahead() -> None:
    # the ego drives along +x, so its left is +y
    sc = street([CAR], accel_limits=(-6.0, 1.0))
    m = classify(sc, *_path(sc, 3.0))
    assert m.sides == {"car": "left"}
    assert not m.braking
    assert m.label == "left of car"
    assert classify(sc, *_path(sc, -3.0)).sides == {"car": "right"}


def test_far_obstacles_are_not_passed_and_a_path_without_any_is_straight() -> None:
    far = {**CAR, "id": "far", "position": [20.0, 9.0]}
    sc = street([far], accel_limits=(-6.0, 1.0))
    m = classify(sc, *_path(sc, 0.0))
    assert m.sides == {}
    assert m.label == "straight"


def test_braking_is_a_class_of_its_own() -> None:
    # at -3 m/s^2 the ego slows to 4 m/s in the 2 s horizon and still gets beside a car 15 m ahead
    sc = street([{**CAR, "position": [15.0, 0.0]}], accel_limits=(-6.0, 1.0))
    brake = classify(sc, *_path(sc, 3.0, accel=-3.0))
    keep = classify(sc, *_path(sc, 3.0))
    assert brake.braking and not keep.braking
    assert brake.label == "left of car, braking"
    assert brake != keep
    # gentle deceleration (a fifth of the possible reduction) is not braking
    assert not classify(sc, *_path(sc, 3.0, accel=-1.0)).braking


def test_passing_in_front_of_or_behind_a_crossing_pedestrian_differ() -> None:
    # the pedestrian walks from the ego's right (-y) to its left across the road at x = 15
    ped = {"id": "ped", "kind": "pedestrian", "position": [15.0, -3.0], "heading": math.pi / 2, "speed": 2.0}
    sc = street([ped], accel_limits=(-6.0, 1.0))
    # at 10 m/s the ego's body centre reaches x = 15 after about 1.4 s, when the pedestrian started at
    # y = -3 is at y = -0.2: head-on; started at -5 it is still on the right, at -1 already on the left
    early = street([{**ped, "position": [15.0, -5.0]}], accel_limits=(-6.0, 1.0))
    late = street([{**ped, "position": [15.0, -1.0]}], accel_limits=(-6.0, 1.0))
    assert classify(early, *_path(early, 0.0)).sides == {"ped": "left"}
    assert classify(late, *_path(late, 0.0)).sides == {"ped": "right"}
    assert set(classify(sc, *_path(sc, 0.0)).sides) == {"ped"}


def test_classes_are_values() -> None:
    a = Manoeuvre("left of x", {"x": "left", "y": "right"}, False)
    b = Manoeuvre("left of x", {"y": "right", "x": "left"}, False)
    assert a == b and hash(a) == hash(b)
    assert len({a, b, Manoeuvre("left of x", {"x": "left"}, True)}) == 2


def test_vectorised_codes_agree_with_classify() -> None:
    obstacles = [
        CAR,
        {"id": "ped", "kind": "pedestrian", "position": [14.0, 3.0]},
        {"id": "bus", "kind": "bus", "position": [34.0, -1.0]},
    ]
    sc = street(obstacles, accel_limits=(-6.0, 1.0))
    paths = [_path(sc, off, acc) for off in (-4.0, -2.0, 0.0, 1.5, 3.0, 5.0) for acc in (0.0, -6.0)]
    t = paths[0][0]
    states = np.stack([x for _, x in paths])
    codes = class_codes(sc, t, states)
    assert codes.sides.shape == (len(paths), 3) and codes.obstacle_ids == ("car", "ped", "bus")
    assert set(np.unique(codes.sides)) <= {LEFT, RIGHT, 0}
    single = [classify(sc, t, x) for _, x in paths]
    assert [codes.manoeuvre(p) for p in range(len(paths))] == single
    keys = codes.keys()
    for p in range(len(paths)):
        for q in range(len(paths)):
            assert (keys[p] == keys[q]) == (single[p] == single[q])
    assert len(set(single)) >= 4  # the offsets and braking give several distinct classes


def test_compiled_sides_are_the_numpy_sides() -> None:
    """The compiled side loop (``kernel="auto"``) gives exactly the numpy codes, near and far obstacles,
    rectangles and ellipses, moving and static, paths that swerve, brake and pass close."""
    obstacles = [
        CAR,
        {"id": "ped", "kind": "pedestrian", "position": [14.0, 3.0], "heading": -1.5708, "speed": 1.2},
        {"id": "bus", "kind": "bus", "position": [34.0, -1.0], "heading": 0.3},
        {"id": "far", "kind": "car", "position": [30.0, 25.0]},
    ]
    if sides_kernel() is None:
        pytest.skip("no working C compiler")
    sc = street(obstacles, accel_limits=(-6.0, 1.0))
    paths = [_path(sc, off, acc) for off in np.linspace(-5.0, 5.0, 41) for acc in (0.0, -6.0, 1.0)]
    t = paths[0][0]
    states = np.stack([x for _, x in paths])
    numpy_codes = class_codes(sc, t, states, sc.obstacles, kernel="numpy")
    compiled = class_codes(sc, t, states, sc.obstacles, kernel="auto")
    np.testing.assert_array_equal(compiled.sides, numpy_codes.sides)
    np.testing.assert_array_equal(compiled.braking, numpy_codes.braking)
    assert len(np.unique(numpy_codes.sides[:, :3], axis=0)) >= 6  # many distinct side patterns compared
    assert not numpy_codes.sides[:, 3].any()  # the far car is never passed
