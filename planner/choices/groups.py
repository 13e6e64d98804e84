"""Groups of obstacles that share one severity constant, and each group's share of eq. (12).

A group is a kind (every obstacle of that kind not named on its own) or one obstacle's id.  With
one constant per group, eq. (12) regroups as ``J1 = sum_k C_k^2 S_k + F``: ``S_k`` is the group's
severity integral per unit of C^2 and ``F`` the J1 of the obstacles outside every group, which keep
the scenario's constants.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from planner.errors import ScenarioError
from planner.formulation.evaluate import fine_j1_by_obstacle
from planner.model.presets import ObstacleKind
from planner.model.scenario import Scenario
from planner.result import Trajectory

DEFAULT_REFERENCE = ObstacleKind.PEDESTRIAN.value
MIN_GROUPS = 2


@dataclass(frozen=True)
class Grouping:
    """Which obstacles share each estimated constant, and the constants the scenario states.

    ``groups`` in order, the reference first; ``members[g]`` the obstacle ids of group ``g``;
    ``stated[g]`` the scenario's C of the group (an obstacle's own, or its kind's in the table);
    ``fixed`` the obstacles in no group, with the C they keep.
    """

    groups: tuple[str, ...]
    members: Mapping[str, tuple[str, ...]]
    stated: Mapping[str, float]
    fixed: Mapping[str, float]

    @property
    def reference(self) -> str:
        return self.groups[0]

    @property
    def estimated(self) -> tuple[str, ...]:
        """The groups whose ratio to the reference is estimated."""
        return self.groups[1:]

    def to_dict(self) -> dict[str, object]:
        return {"groups": list(self.groups), "members": {g: list(m) for g, m in self.members.items()},
                "stated": dict(self.stated), "fixed": dict(self.fixed)}

    @staticmethod
    def from_dict(d: Mapping[str, object]) -> Grouping:
        members = d["members"]
        assert isinstance(members, dict)
        return Grouping(tuple(d["groups"]), {g: tuple(m) for g, m in members.items()},  # type: ignore[arg-type]
                        dict(d["stated"]), dict(d["fixed"]))  # type: ignore[call-overload]


def _default_groups(scenario: Scenario) -> list[str]:
    present = {o.kind.value for o in scenario.obstacles}
    kinds: list[str] = [k.value for k in ObstacleKind if k.value in present]
    if DEFAULT_REFERENCE in kinds:
        kinds.remove(DEFAULT_REFERENCE)
        kinds.insert(0, DEFAULT_REFERENCE)
    return kinds


def groups_as_typed(scenario: Scenario) -> list[str]:
    """The groups a person typing the scenario's table weighs: one per kind present (pedestrians
    first), and one for each obstacle with a severity value of its own (the child of scenario 2 at
    C = 200).  A kind whose every obstacle has its own value is left out."""
    own = [o.id for o in scenario.obstacles if o.severity is not None]
    kinds = [k for k in _default_groups(scenario)
             if any(o.kind.value == k and o.id not in own for o in scenario.obstacles)]
    return [*kinds, *own]


def resolve_groups(scenario: Scenario, groups: Sequence[str] | None = None) -> Grouping:
    """The grouping ``groups`` asks for on ``scenario`` (default: one group per kind present,
    pedestrians first where there are any).  Raises :class:`ScenarioError` naming the entry
    ``groups.i`` that is neither a kind nor an obstacle id, repeats one, or has no obstacle."""
    names = list(groups) if groups is not None else _default_groups(scenario)
    ids = {o.id for o in scenario.obstacles}
    kinds = {k.value for k in ObstacleKind}
    problems: list[tuple[str, str]] = []
    for i, g in enumerate(names):
        if g in names[:i]:
            problems.append((f"groups.{i}", f"{g!r} is listed twice"))
        elif g not in ids and g not in kinds:
            problems.append((f"groups.{i}", f"{g!r} is neither an obstacle id of the scenario nor a kind "
                                            f"({', '.join(sorted(kinds))})"))
    if problems:
        raise ScenarioError(problems)
    named = {g for g in names if g in ids}
    members: dict[str, tuple[str, ...]] = {}
    for i, g in enumerate(names):
        if g in ids:
            members[g] = (g,)
        else:
            members[g] = tuple(o.id for o in scenario.obstacles if o.kind.value == g and o.id not in named)
            if not members[g]:
                problems.append((f"groups.{i}", f"the scenario has no obstacle of kind {g!r} outside the named ones"))
    if len(names) < MIN_GROUPS:
        problems.append(("groups", f"a choice between paths weighs one group against another: give at least "
                                   f"{MIN_GROUPS} groups (the scenario has {len(names)})"))
    if problems:
        raise ScenarioError(problems)
    grouped = {oid for m in members.values() for oid in m}
    stated = {g: float(scenario.severity_value(scenario.obstacle(m[0]))) for g, m in members.items()}
    for g, m in members.items():
        values = {scenario.severity_value(scenario.obstacle(oid)) for oid in m}
        if len(values) > 1:  # a kind whose obstacles carry overrides: its stated C is the most common one
            stated[g] = float(max(values, key=lambda c: sum(scenario.severity_value(scenario.obstacle(o)) == c
                                                            for o in m)))
    fixed = {o.id: float(scenario.severity_value(o)) for o in scenario.obstacles if o.id not in grouped}
    return Grouping(tuple(names), members, stated, fixed)


def unit_severity_integrals(scenario: Scenario, trajectory: Trajectory) -> dict[str, float]:
    """``∫ (V_r f_i)^2 dt`` per obstacle along ``trajectory``: its term of eq. (12) per unit of C_i^2
    (the fine quadrature of :func:`planner.formulation.evaluate.fine_j1`)."""
    unit = scenario.model_copy(deep=True)
    for o in unit.obstacles:
        o.severity = 1.0
    return fine_j1_by_obstacle(unit, np.asarray(trajectory.controls))


def severity_by_group(grouping: Grouping, per_obstacle: Mapping[str, float]) -> dict[str, float]:
    """``S_k = sum_{i in group k} ∫ (V_r f_i)^2 dt`` for every group (eq. 12 regrouped)."""
    return {g: float(sum(per_obstacle[oid] for oid in m)) for g, m in grouping.members.items()}


def fixed_j1(grouping: Grouping, per_obstacle: Mapping[str, float]) -> float:
    """``F``: the J1 of the obstacles outside every group, at the constants the scenario gives them."""
    return float(sum(c * c * per_obstacle[oid] for oid, c in grouping.fixed.items()))


def grouped_j1(constants: Mapping[str, float], severity: Mapping[str, float], fixed: float = 0.0) -> float:
    """Eq. (12) with one constant per group: ``J1 = sum_k C_k^2 S_k + F``."""
    return float(sum(constants[g] ** 2 * s for g, s in severity.items()) + fixed)
