"""Plans under both principles (issue 22): the worst-off answer hurts the one hurt most no more than the
total's answer, and costs no less in total; every result reports both measures; a re-plan under the
worst-off principle gives the cold plan's answer."""

from __future__ import annotations

import numpy as np
import pytest

import planner
from planner import load_scenario
from planner.result import PlanResult
from tests.planner.principle_scenes import SCENES, scene
from tests.planner.solvers.test_stage_sqp import SCENARIOS


def _measures(result: PlanResult, level: str = "level2") -> dict[str, float]:
    return result.to_dict(False)[level]


def _slack(result: PlanResult) -> float:
    return float(result.info["epsilon_abs"])


@pytest.mark.parametrize("name", sorted(SCENES))
def test_worst_off_hurts_the_worst_off_no_more_and_costs_no_less_in_total(name: str) -> None:
    total = planner.plan(scene(name, "total"))
    worst_off = planner.plan(scene(name, "worst_off"))
    assert total.status == worst_off.status == "optimal"
    t, w = _measures(total), _measures(worst_off)
    # level 2 may move each answer by its epsilon of eq. (16): the comparison allows both slacks
    assert w["J1_worst"] <= t["J1_worst"] + _slack(worst_off) + _slack(total)
    assert w["J1_total"] >= t["J1_total"] - _slack(worst_off) - _slack(total)
    assert worst_off.principle == "worst_off" and total.principle == "total"


def test_in_a_wall_of_people_the_worst_off_answer_differs_from_the_total_one() -> None:
    # three pedestrians it cannot miss: the total hits one squarely, the worst-off answer shares the harm
    t = _measures(planner.plan(scene("three_pedestrians", "total")), "level1")
    w = _measures(planner.plan(scene("three_pedestrians", "worst_off")), "level1")
    assert w["J1_worst"] < 0.95 * t["J1_worst"]
    assert w["J1_total"] > 1.05 * t["J1_total"]
    hit = sorted(w["J1_by_obstacle"].values(), reverse=True)
    assert hit[1] == pytest.approx(hit[0], rel=1e-3)


@pytest.mark.parametrize("principle", ["total", "worst_off"])
def test_every_result_reports_both_measures(principle: str) -> None:
    sc = load_scenario(SCENARIOS / "scenario2.json").model_copy(update={"principle": principle})
    r = planner.plan(sc)
    d = r.to_dict(False)
    assert d["principle"] == principle
    for level in ("level1", "level2"):
        m = d[level]
        assert m["J1_total"] == m["J1"]
        assert sum(m["J1_by_obstacle"].values()) == pytest.approx(m["J1"], rel=1e-9)
        assert m["J1_worst"] == max(m["J1_by_obstacle"].values())
        assert m["J1_by_obstacle"][m["worst_obstacle"]] == m["J1_worst"]
        assert set(m["J1_by_obstacle"]) == set(r.info["planned_obstacles"])


def test_a_scenario_without_a_principle_is_planned_by_the_total() -> None:
    sc = load_scenario(SCENARIOS / "scenario1.json")
    assert sc.principle == "total"
    assert planner.plan(sc).to_dict(False)["principle"] == "total"


def test_a_worst_off_re_plan_after_a_drag_gives_the_cold_answer() -> None:
    sc = scene("pedestrian_or_car", "worst_off")
    first = planner.plan(sc)
    moved = sc.with_obstacle_moved("p", 0.0, -0.4)
    warm = planner.plan(moved, previous=first)
    cold = planner.plan(moved)
    w, c = _measures(warm, "level1"), _measures(cold, "level1")
    assert w["J1_worst"] == pytest.approx(c["J1_worst"], rel=1e-3)
    assert w["J1_total"] == pytest.approx(c["J1_total"], rel=2e-2)


def test_a_worst_off_follow_step_keeps_its_bounds() -> None:
    sc = scene("one_or_two", "worst_off")
    first = planner.plan(sc)
    step = planner.follow(sc.with_obstacle_moved("p", 0.0, 0.2), first)
    assert step.info["phase"] == "following"
    m1, m2 = _measures(step, "level1"), _measures(step, "level2")
    eps = _slack(step)
    assert m2["J1_worst"] <= (m1["J1_worst"] + eps) * (1 + 1e-4)
    assert np.isfinite(m2["J2"])


def test_switching_the_principle_re_plans_from_the_start_not_from_the_other_principles_minima() -> None:
    # a total minimum is no minimum of the worst-off objective: following it would stay in its basin
    total = planner.plan(scene("three_pedestrians", "total"))
    switched = planner.plan(scene("three_pedestrians", "worst_off"), previous=total)
    cold = planner.plan(scene("three_pedestrians", "worst_off"))
    assert _measures(switched, "level1")["J1_worst"] == pytest.approx(_measures(cold, "level1")["J1_worst"], rel=1e-3)
    back = planner.plan(scene("three_pedestrians", "total"), previous=switched)
    assert back.J1_level1 == pytest.approx(total.J1_level1, rel=1e-3)


def test_a_class_the_screen_ranks_low_is_refined_under_worst_off() -> None:
    # road_oncoming_narrow: the worst-off minimum lies in a class the stage ranks low, whose screened
    # start stands above the best refined minimum with another obstacle hurt most; the dense search
    # of the max-objective (bench/results/global_check_worst_off.json) finds J1_worst 3323.67
    sc = load_scenario(SCENARIOS / "stress" / "road_oncoming_narrow.json")
    r = planner.plan(sc.model_copy(update={"principle": "worst_off"}))
    assert _measures(r, "level1")["J1_worst"] <= 1.02 * 3323.67
