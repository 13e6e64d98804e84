"""Widget limits read from the scenario model's own schema, so a field's widget and its
validation cannot drift apart (no viser import)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import annotated_types as at
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from planner.model.scenario import Coord, Ego, Horizon, Obstacle, Scenario, Sigma


@dataclass(frozen=True)
class Limits:
    """The range the model accepts for one number: ``min`` / ``max`` and whether each end is excluded."""

    min: float | None
    max: float | None
    min_exclusive: bool = False
    max_exclusive: bool = False

    def widget(self, step: float, scale: float = 1.0) -> tuple[float, float]:
        """(min, max) for a number widget on a grid of ``step``: an excluded end moves one step in;
        ``scale`` converts the model's unit to the widget's (e.g. rad → degrees)."""
        lo = -1e9 if self.min is None else self.min * scale + (step if self.min_exclusive else 0.0)
        hi = 1e9 if self.max is None else self.max * scale - (step if self.max_exclusive else 0.0)
        return round(lo, 10), round(hi, 10)

    def accepts(self, value: float) -> bool:
        if self.min is not None and (value < self.min or (self.min_exclusive and value == self.min)):
            return False
        return not (self.max is not None and (value > self.max or (self.max_exclusive and value == self.max)))


def _from_metadata(metadata: list[Any]) -> Limits:
    lo = hi = None
    lo_x = hi_x = False
    flat: list[Any] = []
    for m in metadata:
        flat += list(m.metadata) if isinstance(m, FieldInfo) else [m]
    for m in flat:
        if isinstance(m, at.Gt):
            lo, lo_x = float(m.gt), True  # type: ignore[arg-type]
        elif isinstance(m, at.Ge):
            lo, lo_x = float(m.ge), False  # type: ignore[arg-type]
        elif isinstance(m, at.Lt):
            hi, hi_x = float(m.lt), True  # type: ignore[arg-type]
        elif isinstance(m, at.Le):
            hi, hi_x = float(m.le), False  # type: ignore[arg-type]
        elif isinstance(m, at.Interval):
            sub = _from_metadata([x for x in (at.Gt(m.gt) if m.gt is not None else None,
                                              at.Ge(m.ge) if m.ge is not None else None,
                                              at.Lt(m.lt) if m.lt is not None else None,
                                              at.Le(m.le) if m.le is not None else None) if x is not None])
            lo, lo_x, hi, hi_x = sub.min, sub.min_exclusive, sub.max, sub.max_exclusive
    return Limits(lo, hi, lo_x, hi_x)


def field_limits(model: type[BaseModel], name: str) -> Limits:
    """The numeric limits of ``model.name`` as pydantic enforces them (``Field(gt=...)`` or an
    ``Annotated`` type such as ``Size``)."""
    return _from_metadata(list(model.model_fields[name].metadata))


def severity_value_limits() -> Limits:
    """Limits of one value of ``Scenario.severity_table`` (C of eq. 6)."""
    ann = Scenario.model_fields["severity_table"].annotation
    value_type = ann.__args__[1]  # type: ignore[union-attr]
    return _from_metadata(list(getattr(value_type, "__metadata__", ())))


HORIZON_DURATION = field_limits(Horizon, "duration")
HORIZON_STEPS = field_limits(Horizon, "steps")
EPSILON = field_limits(Scenario, "epsilon")
SEVERITY_VALUE = severity_value_limits()
OBSTACLE_LENGTH = field_limits(Obstacle, "length")
OBSTACLE_WIDTH = field_limits(Obstacle, "width")
OBSTACLE_SPEED = field_limits(Obstacle, "speed")
OBSTACLE_HEADING = field_limits(Obstacle, "heading")
OBSTACLE_FUZZINESS = field_limits(Obstacle, "fuzziness")
OBSTACLE_SEVERITY = field_limits(Obstacle, "severity")
EGO_FOOTPRINT_DISCS = field_limits(Ego, "footprint_discs")
UNCERTAINTY_SIGMA = _from_metadata(list(getattr(Sigma, "__metadata__", ())))
"""Limits of each of ``Obstacle.uncertainty``'s sigma [m] and growth [m/s] (along, across)."""
COORDINATE = _from_metadata(list(getattr(Coord, "__metadata__", ())))
"""Limits of a position's x or y [m] (an obstacle's, typed into the editor)."""
