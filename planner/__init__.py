"""csplan's numerical core: the minimum-collision-severity planner of Wang & Gerdts.

Entry points: :func:`load_scenario`, :func:`plan` (:func:`follow` for live drags) and
:meth:`PlanResult.to_dict`.  The names below are loaded on first use, so that importing one
part of the core (``planner.model.severity``, say) does not load the solvers.

The subpackages, from the bottom up: ``model`` (scenario, eqs. 1-11), ``formulation``
(eqs. 12-16), ``solvers`` (local solvers), ``search`` (the global stage), ``runtime``
(:func:`plan`), ``studies`` (sweeps, comparisons), ``io`` (CommonRoad, figures) and ``cli``.
No web, viser or database imports here.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from planner.errors import CapacityError, MissingExtra, PlannerError, ScenarioError
    from planner.model.scenario import Obstacle, Scenario, load_scenario, parse_scenario, save_scenario
    from planner.options import PlannerOptions
    from planner.result import Candidate, PlanResult, SeverityProfile, Trajectory
    from planner.runtime.pipeline import follow, plan

_WHERE = {
    "CapacityError": "planner.errors",
    "MissingExtra": "planner.errors",
    "PlannerError": "planner.errors",
    "ScenarioError": "planner.errors",
    "PlannerOptions": "planner.options",
    "follow": "planner.runtime.pipeline",
    "plan": "planner.runtime.pipeline",
    "Candidate": "planner.result",
    "PlanResult": "planner.result",
    "SeverityProfile": "planner.result",
    "Trajectory": "planner.result",
    "Obstacle": "planner.model.scenario",
    "Scenario": "planner.model.scenario",
    "load_scenario": "planner.model.scenario",
    "parse_scenario": "planner.model.scenario",
    "save_scenario": "planner.model.scenario",
}

__all__ = [
    "Candidate",
    "CapacityError",
    "MissingExtra",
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


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module 'planner' has no attribute {name!r}")
    value = getattr(importlib.import_module(where), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
