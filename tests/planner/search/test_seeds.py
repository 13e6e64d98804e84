"""The manoeuvre seeds of the first planner: feasible, distinct, one braking."""

from __future__ import annotations

import numpy as np
import pytest

from planner.formulation.evaluate import footprint_of, relevant_obstacles
from planner.formulation.problem import control_bounds, initial_state
from planner.model.scenario import Scenario
from planner.model.vehicle import lateral_acceleration, simulate
from planner.search.seeds import MERGE_DISTANCE, make_seeds, seed_offsets, track_offsets, tracking_kernel


def test_seeds_are_feasible_trajectories(scenario1: Scenario) -> None:
    ego = scenario1.ego
    seeds = make_seeds(scenario1, relevant_obstacles(scenario1, footprint_of(ego)))
    lo, hi = control_bounds(ego)
    for sd in seeds:
        assert sd.controls.shape == (scenario1.horizon.steps, 2)
        assert np.all(sd.controls >= lo - 1e-12) and np.all(sd.controls <= hi + 1e-12)
        xs = simulate(initial_state(ego), sd.controls, scenario1.horizon.dt, ego.wheelbase, ego.steering_lag, 2)
        np.testing.assert_allclose(xs, sd.states, atol=1e-9)
        lat = lateral_acceleration(xs[:, 3], xs[:, 4], ego.wheelbase)
        assert ego.lateral_accel_limit is not None
        assert np.all(np.abs(lat) <= ego.lateral_accel_limit + 1e-9)
    assert seeds[-1].name == "brake" and np.all(seeds[-1].controls[:, 0] == ego.accel_limits[0])


def test_seed_offsets_are_distinct(scenario1: Scenario) -> None:
    offs = [o for _, o in seed_offsets(scenario1, scenario1.obstacles)]
    gaps = np.abs(np.subtract.outer(offs, offs)) + np.eye(len(offs)) * 1e9
    assert gaps.min() >= MERGE_DISTANCE


def test_compiled_tracking_runs_are_the_numpy_runs(scenario1: Scenario) -> None:
    """The compiled tracking loop (``kernel="auto"``) drives the numpy runs: straight, swerves both
    ways, braking and accelerating past the bounds (clipped), to rounding (tan and atan of the C
    library against numpy's own)."""
    if tracking_kernel() is None:
        pytest.skip("no working C compiler")
    offsets = np.linspace(-6.0, 6.0, 13)
    accels = np.tile([0.0, -9.0, 0.4, 9.0], 4)[:13]
    u_np, x_np = track_offsets(scenario1, offsets, accels, kernel="numpy")
    u_c, x_c = track_offsets(scenario1, offsets, accels)
    np.testing.assert_allclose(u_c, u_np, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x_c, x_np, rtol=0, atol=1e-12)
    assert np.ptp(u_np[:, :, 1]) > 0.05 and np.ptp(u_np[:, :, 0]) > 0.5  # steering and accelerations vary
