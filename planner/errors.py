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


class MissingExtra(PlannerError, RuntimeError):
    """A feature needs an optional extra of csplan that is not installed.

    ``extra`` is the extra's name in ``pyproject.toml`` (``pip install 'csplan[extra]'``) and
    ``feature`` what needs it; ``str(err)`` says both and how to install it."""

    def __init__(self, extra: str, feature: str) -> None:
        self.extra = extra
        self.feature = feature
        super().__init__(f"{feature} needs the optional extra '{extra}', which is not installed: "
                         f"pip install 'csplan[{extra}]'")

    def __reduce__(self) -> tuple[type[MissingExtra], tuple[str, str]]:  # it crosses process pools
        return MissingExtra, (self.extra, self.feature)


EXTRA_MODULES = {"commonroad": "commonroad", "dask": "distributed"}
"""The top-level module each optional extra provides (pyproject.toml's optional dependencies)."""


def require_extra(extra: str, feature: str) -> None:
    """Raise :class:`MissingExtra` unless the optional extra ``extra`` can be imported."""
    import importlib

    try:
        importlib.import_module(EXTRA_MODULES[extra])
    except ImportError:
        raise MissingExtra(extra, feature) from None
