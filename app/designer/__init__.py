"""The interactive 3D designer (viser): drag obstacles, edit severity values, watch the plan update.

The service wires it with :class:`DesignerServer` over its solve pool and library (the
:class:`PlanSubmitter` and :class:`ScenarioLibrary` seams); ``python -m app.designer`` runs it alone.
Importing this package imports nothing heavy: the names below load on first use, so
``app.designer.model`` (no viser) imports without viser.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "DesignSession": "model", "PlanState": "model", "Replanner": "model",
    "FileLibrary": "seams", "LibraryConflictError": "seams", "LibraryEntry": "seams", "LibraryItem": "seams",
    "LibraryReadOnlyError": "seams", "LocalPlanner": "seams", "PlanSubmitter": "seams",
    "ScenarioLibrary": "seams", "SharedPlans": "seams", "FollowStep": "seams",
    "DesignerServer": "server",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"app.designer.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'app.designer' has no attribute {name!r}")
