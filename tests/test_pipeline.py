"""plan() and follow(): the stages of a plan, and one cheap step for live drags."""

from __future__ import annotations

import numpy as np

from planner import PlannerOptions, follow, plan
from planner.evaluate import fine_j1
from planner.problem import j2
from planner.solve import transcribe
from tests.conftest import GENEROUS, street

CAR_AND_PEDESTRIAN = [
    {"id": "car", "kind": "car", "position": [15.0, 0.0]},
    {"id": "ped", "kind": "pedestrian", "position": [14.0, 2.6], "heading": -1.5708, "speed": 1.0},
]


def test_follow_moves_the_previous_path_with_few_iterations() -> None:
    sc = street(CAR_AND_PEDESTRIAN)
    first = plan(sc, options=GENEROUS)
    moved = sc.model_copy(deep=True)
    moved.obstacles[0].position = (15.0, 0.6)  # the car, dragged 60 cm
    step = follow(moved, first, options=GENEROUS)
    assert step.info["phase"] == "following" and first.info["phase"] == "converged"
    assert len(step.candidates) == 1 and step.candidates[0].seed.startswith("previous_")
    assert step.candidates[0].iterations <= GENEROUS.follow_iterations
    assert step.status != "failed"
    # never worse than simply keeping the previous controls in the moved scene
    assert fine_j1(moved, step.level1.controls) <= fine_j1(moved, first.level1.controls) * 1.02 + 1e-6
    assert step.J1_level2 <= (step.J1_level1 + step.info["epsilon_abs"]) * (1 + 1e-4)


def test_follow_of_another_structure_is_a_full_plan() -> None:
    sc = street(CAR_AND_PEDESTRIAN)
    first = plan(sc, options=GENEROUS)
    more = street([*CAR_AND_PEDESTRIAN, *({"id": f"p{i}", "kind": "pedestrian", "position": [18.0 + i, -2.5]}
                                          for i in range(3))])
    res = follow(more, first, options=GENEROUS)
    assert res.info["phase"] == "converged"
    assert res.info["global_stage"]["profiles_evaluated"] > 0


def test_zero_severity_obstacles_keep_their_slots_when_asked() -> None:
    sc = street(CAR_AND_PEDESTRIAN)
    zero = sc.model_copy(deep=True)
    zero.obstacles[1].severity = 0.0
    pruned = plan(zero, options=GENEROUS)
    kept = plan(zero, options=PlannerOptions(time_budget_s=300.0, keep_zero_severity=True))
    assert pruned.info["planned_obstacles"] == ["car"]
    assert sorted(kept.info["planned_obstacles"]) == ["car", "ped"]
    assert kept.J1_level1 == np.float64(kept.J1_level1)  # a number, and the same problem size as C > 0
    full = plan(sc, options=PlannerOptions(time_budget_s=300.0, keep_zero_severity=True))
    assert kept.info["slots"] == full.info["slots"]


def test_level2_at_the_floor_is_ipopts_and_smooths_the_level1_path() -> None:
    """J1* = 0 (the car can be passed): level 2 minimises J2 among the contact-free paths by IPOPT.

    The Gauss-Newton SQP crosses the edge of a fuzzy band only in many small steps when the bound of
    eq. (16) is the absolute floor; a plan says which solver gave level 2, and level 2 is never
    rougher than level 1 nor above the bound.
    """
    sc = street([{"id": "car", "kind": "car", "position": [16.0, 0.0]}])
    res = plan(sc, options=GENEROUS)
    floor = GENEROUS.epsilon_floor * transcribe(sc, GENEROUS).j1_ref
    assert res.J1_level1 <= floor
    assert res.info["level2_solver"].startswith("ipopt")
    assert res.J1_level2 <= (res.J1_level1 + res.info["epsilon_abs"]) * (1 + 1e-4)
    assert j2(res.level2.controls[:, 1], sc.horizon.duration / sc.horizon.steps) <= \
        j2(res.level1.controls[:, 1], sc.horizon.duration / sc.horizon.steps) + 1e-9
    # where a collision is unavoidable (J1* well above the floor) the stage SQP does level 2
    wall = street([{"id": "bus", "kind": "bus", "position": [12.0, 0.0], "length": 12.0, "width": 9.0}])
    hit = plan(wall, options=GENEROUS)
    assert hit.J1_level1 > GENEROUS.epsilon_floor * transcribe(wall, GENEROUS).j1_ref
    assert hit.info["level2_solver"].startswith("stages")
