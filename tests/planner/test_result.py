"""Plan results are immutable once returned and serialise to plain JSON."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from planner import PlanResult
from planner.result import Trajectory


def test_results_cannot_be_changed(plan1: PlanResult) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan1.status = "failed"  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        plan1.level2.states[0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        next(iter(plan1.severity.by_obstacle.values()))[0] = 1.0
    assert plan1.warm_level2 is not None
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan1.warm_level2.data.level = 3
    with pytest.raises(ValueError, match="read-only"):
        plan1.warm_level2.data.controls[0, 0] = 1.0


def test_to_dict_is_json_and_a_copy(plan1: PlanResult) -> None:
    d = plan1.to_dict()
    text = json.dumps(d, allow_nan=False)
    assert json.loads(text)["status"] == plan1.status
    d["info"]["phase"] = "changed"
    assert plan1.info["phase"] == "converged"


def test_trajectory_round_trip(plan1: PlanResult) -> None:
    back = Trajectory.from_dict(plan1.level2.to_dict())
    np.testing.assert_array_equal(back.states, plan1.level2.states)
    np.testing.assert_array_equal(back.controls, plan1.level2.controls)
    np.testing.assert_array_equal(back.t, plan1.level2.t)


def test_top_contributors_share_sums_to_one(plan1: PlanResult) -> None:
    top = plan1.top_contributors(100)
    assert top and sum(share for _, _, share in top) == pytest.approx(1.0, abs=0.01)
    assert [s for _, _, s in top] == sorted((s for _, _, s in top), reverse=True)
