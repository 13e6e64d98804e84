"""Typed errors of the planner core; the service maps them to HTTP statuses in one place."""

from __future__ import annotations


class PlannerError(Exception):
    """Base class of every error the planner raises on purpose."""


class ScenarioError(PlannerError, ValueError):
    """A scenario file or body is invalid.

    ``problems`` holds ``(field_path, message)`` pairs, e.g. ``("obstacles.2.length", "must be > 0")``;
    ``str(err)`` is a one-line summary naming every field.
    """

    def __init__(self, problems: list[tuple[str, str]], source: str | None = None) -> None:
        self.problems = problems
        self.source = source
        parts = [f"{path or '<root>'}: {msg}" for path, msg in problems]
        prefix = f"{source}: " if source else ""
        super().__init__(prefix + "; ".join(parts))


class CapacityError(PlannerError, ValueError):
    """The scenario is larger than any compiled problem can hold (too many obstacles or steps)."""
