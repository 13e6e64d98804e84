"""Shared fixtures: paper scenarios and their plans, planned once per test session."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from planner import PlannerOptions, PlanResult, Scenario, load_scenario, parse_scenario, plan

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


def street(obstacles: list[dict[str, Any]], **ego: Any) -> Scenario:
    """A straight road along +x with the ego at the origin at 10 m/s, plus ``obstacles``."""
    return parse_scenario(
        {
            "name": "test street",
            "horizon": {"duration": 2.0, "steps": 20},
            "ego": {"position": [0.0, 0.0], "heading": 0.0, "speed": 10.0, **ego},
            "severity_table": "setting_1",
            "obstacles": obstacles,
        }
    )


@pytest.fixture(scope="session")
def scenario1() -> Scenario:
    return load_scenario(SCENARIOS / "scenario1.json")


# tests assert what a converged plan must satisfy; on a loaded machine the product's 10 s budget
# could cut a plan short, so the shared plans get a generous one (budget overruns have their own test)
GENEROUS = PlannerOptions(time_budget_s=300.0)


@pytest.fixture(scope="session")
def plan1(scenario1: Scenario) -> PlanResult:
    return plan(scenario1, options=GENEROUS)
