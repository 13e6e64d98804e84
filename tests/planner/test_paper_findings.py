"""The findings of Wang & Gerdts' case studies, on our versions of their scenarios.

Case study 1 (scenarios 1 and 2, Figs. 6-12) and case study 2 (scenario 2 with pedestrian 2 at
C = 40 or C = 200, Figs. 13-19).  The scenario files are written by
``scenarios/build_paper_scenarios.py``; its choices are what makes these hold, and these tests are
what keeps them holding.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner import PlannerOptions, PlanResult, Scenario, load_scenario, plan
from planner.formulation.evaluate import clearance, fine_states

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
# a generous budget: these plans must be the converged ones whatever the machine's load
OPTIONS = PlannerOptions(time_budget_s=300.0)
LANE_CENTRE = 1.75


@pytest.fixture(scope="module")
def plans() -> dict[str, tuple[Scenario, PlanResult]]:
    out = {}
    for name in ("scenario1", "scenario2", "scenario2_child"):
        sc = load_scenario(SCENARIOS / f"{name}.json")
        out[name] = (sc, plan(sc, options=OPTIONS))
    return out


def _min_gap(sc: Scenario, res: PlanResult, ids: list[str]) -> float:
    t, xs = fine_states(sc, res.level2.controls, 10)
    return min(float(clearance(sc, t, xs, sc.obstacle(i)).min()) for i in ids)


def _settle_time(res: PlanResult, threshold: float) -> float:
    """Last node time at which |steering| exceeds ``threshold`` [rad]."""
    big = np.nonzero(np.abs(res.level2.states[:, 4]) > threshold)[0]
    return float(res.level2.t[big[-1]]) if big.size else 0.0


def _exposure(sc: Scenario, res: PlanResult, oid: str) -> tuple[float, float]:
    """(time integral, peak) of cs_i(t) / C_i: the severity of obstacle i per unit of its constant."""
    cs = res.severity.by_obstacle[oid] / sc.severity_value(sc.obstacle(oid))
    return float(np.trapezoid(cs, res.severity.t)), float(cs.max())


def test_all_plans_converged(plans: dict[str, tuple[Scenario, PlanResult]]) -> None:
    for name, (_, res) in plans.items():
        assert res.status in ("optimal", "acceptable"), (name, res.message)


def test_scenario1_collision_cannot_be_avoided(plans: dict[str, tuple[Scenario, PlanResult]]) -> None:
    sc, res = plans["scenario1"]
    car3 = sc.obstacle("static_car_3")
    peak = float(res.severity.by_obstacle["static_car_3"].max())
    # the best path found meets static car 3 at nearly full speed inside its contact band: f >= 0.8
    assert peak >= 0.8 * sc.severity_value(car3) * sc.ego.speed
    assert _min_gap(sc, res, ["static_car_3"]) < 0.25  # and touches it, geometrically
    # every start of the global search ends in a collision of at least that cost
    assert min(c.J1 for c in res.candidates) >= res.J1_level1 * (1 - 1e-6)


def test_scenario1_steers_to_the_parked_car_side(plans: dict[str, tuple[Scenario, PlanResult]]) -> None:
    sc, res = plans["scenario1"]
    y = res.level2.states[:, 1]
    parked_y = sc.obstacle("static_car_1").position[1]
    assert parked_y < LANE_CENTRE  # the parked cars are on the ego's left (it drives west)
    assert y.min() < LANE_CENTRE - 2.0  # swerves at least 2 m towards them
    assert y.max() < LANE_CENTRE + 0.1  # and never towards the pedestrians' curb
    top_id = res.top_contributors(1)[0][0]
    top = sc.obstacle(top_id)
    assert top.kind.value == "car" and top.speed == 0.0, top_id  # a parked car, not a pedestrian
    peaks = res.severity.peak()
    worst_pedestrian = max(peaks[o.id] for o in sc.obstacles if o.kind.value == "pedestrian")
    assert peaks[top_id] > worst_pedestrian


def test_scenario2_keeps_more_clearance_from_pedestrians(plans: dict[str, tuple[Scenario, PlanResult]]) -> None:
    s1, r1 = plans["scenario1"]
    s2, r2 = plans["scenario2"]
    gap_parked = _min_gap(s1, r1, ["static_car_1", "static_car_2"])
    gap_pedestrians = _min_gap(s2, r2, [f"pedestrian_{i}" for i in range(3, 7)])
    assert gap_pedestrians > gap_parked + 0.2


def test_scenario2_steering_returns_to_zero_earlier(plans: dict[str, tuple[Scenario, PlanResult]]) -> None:
    _, r1 = plans["scenario1"]
    _, r2 = plans["scenario2"]
    peak = max(np.abs(r1.level2.states[:, 4]).max(), np.abs(r2.level2.states[:, 4]).max())
    assert _settle_time(r2, 0.25 * peak) < _settle_time(r1, 0.25 * peak)


def test_case_study2_child_is_avoided_at_a_higher_total(plans: dict[str, tuple[Scenario, PlanResult]]) -> None:
    s2, r2 = plans["scenario2"]  # condition 1: pedestrian 2 at C = 40
    s3, r3 = plans["scenario2_child"]  # condition 2: pedestrian 2 at C = 200
    assert s2.severity_value(s2.obstacle("pedestrian_2")) == 40
    assert s3.severity_value(s3.obstacle("pedestrian_2")) == 200
    integral_1, peak_1 = _exposure(s2, r2, "pedestrian_2")
    integral_2, peak_2 = _exposure(s3, r3, "pedestrian_2")
    assert integral_2 < integral_1 and peak_2 < peak_1  # the child is exposed less (Figs. 13-15)
    total_1 = float(np.trapezoid(r2.severity.total, r2.severity.t))
    total_2 = float(np.trapezoid(r3.severity.total, r3.severity.t))
    assert total_2 > total_1  # yet the total severity is higher (Fig. 16)
    shift = np.hypot(*(r2.level2.states[:, :2] - r3.level2.states[:, :2]).T)
    assert shift.max() > 0.2  # and the paths differ
