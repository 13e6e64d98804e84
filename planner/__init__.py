"""csplan's numerical core: the minimum-collision-severity planner of Wang & Gerdts.

Entry points: :func:`load_scenario`, :func:`plan` (:func:`follow` for live drags) and
:meth:`PlanResult.to_dict`.
No web, viser or database imports here.
"""

from planner.errors import CapacityError, PlannerError, ScenarioError
from planner.options import PlannerOptions
from planner.pipeline import follow, plan
from planner.result import Candidate, PlanResult, SeverityProfile, Trajectory
from planner.scenario import Obstacle, Scenario, load_scenario, parse_scenario, save_scenario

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
    "follow",
    "load_scenario",
    "parse_scenario",
    "plan",
    "save_scenario",
]
