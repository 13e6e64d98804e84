"""csplan's numerical core: the minimum-collision-severity planner of Wang & Gerdts.

Entry points: :func:`load_scenario`, :func:`plan` and :meth:`PlanResult.to_dict`.
No web, viser or database imports here.
"""

from planner.errors import CapacityError, PlannerError, ScenarioError
from planner.result import Candidate, PlanResult, SeverityProfile, Trajectory
from planner.scenario import Obstacle, Scenario, load_scenario, parse_scenario, save_scenario
from planner.solve import PlannerOptions, plan

__all__ = [
    "CapacityError",
    "Candidate",
    "Obstacle",
    "PlanResult",
    "PlannerError",
    "PlannerOptions",
    "Scenario",
    "ScenarioError",
    "SeverityProfile",
    "Trajectory",
    "load_scenario",
    "parse_scenario",
    "plan",
    "save_scenario",
]
