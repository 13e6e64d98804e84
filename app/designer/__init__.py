"""The interactive 3D designer (viser): drag obstacles, edit severity values, watch the plan update.

The service wires it with :class:`DesignerServer` over its solve pool and library (the
:class:`PlanSubmitter` and :class:`ScenarioLibrary` seams); ``python -m app.designer`` runs it alone.
"""

from app.designer.model import DesignSession, PlanState, Replanner
from app.designer.seams import (
    FileLibrary,
    LibraryConflictError,
    LibraryEntry,
    LibraryItem,
    LibraryReadOnlyError,
    LocalPlanner,
    PlanSubmitter,
    ScenarioLibrary,
)
from app.designer.server import DesignerServer

__all__ = [
    "DesignSession",
    "DesignerServer",
    "FileLibrary",
    "LibraryConflictError",
    "LibraryEntry",
    "LibraryItem",
    "LibraryReadOnlyError",
    "LocalPlanner",
    "PlanState",
    "PlanSubmitter",
    "Replanner",
    "ScenarioLibrary",
]
