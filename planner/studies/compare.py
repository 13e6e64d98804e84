"""Compare two plans: the same scene under two settings (a preset, a library revision, a changed object).

:func:`comparison_table` is what the designer's Compare panel and ``csplan compare`` show: the
principle, J1*, J1 and J1_worst of the chosen path and its worst-off obstacle, J2, the manoeuvre
class, and each obstacle's share of J1, peak cs and minimum clearance, for A and B side by side
with the difference B - A.  :func:`variant` builds B from A.
No web imports here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.formulation.evaluate import clearance, fine_states
from planner.formulation.manoeuvre import classify
from planner.model.scenario import Scenario, parse_scenario
from planner.result import PlanResult, principle_measures


@dataclass(frozen=True)
class Row:
    """One line of the comparison: ``a`` and ``b`` are numbers or words; ``diff`` is b - a for numbers."""

    metric: str
    unit: str
    a: float | str
    b: float | str
    diff: float | None
    obstacle: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"metric": self.metric, "unit": self.unit, "a": self.a, "b": self.b, "diff": self.diff,
                "obstacle": self.obstacle}


def variant(scenario: Scenario, severity_table: str | dict[str, float] | None = None,
            severity: dict[str, float | None] | None = None, epsilon: float | None = None,
            principle: str | None = None) -> Scenario:
    """``scenario`` with another severity table (a preset name or a mapping), per-obstacle C
    (``{"pedestrian_2": 200}``; None removes an override), ε or principle ("total" | "worst_off");
    validated again."""
    data = scenario.to_json_dict()
    if severity_table is not None:
        data["severity_table"] = severity_table if isinstance(severity_table, str) else \
            {**data["severity_table"], **severity_table}
    ids = {o["id"]: o for o in data["obstacles"]}
    for oid, c in (severity or {}).items():
        if oid not in ids:
            from planner.errors import ScenarioError

            raise ScenarioError([(f"severity.{oid}", f"unknown obstacle {oid!r}")])
        ids[oid]["severity"] = c
    if epsilon is not None:
        data["epsilon"] = epsilon
    if principle is not None:
        data["principle"] = principle
    return parse_scenario(data)


def _obstacle_numbers(scenario: Scenario, result: PlanResult) -> dict[str, dict[str, float]]:
    shares = result.severity.integral_sq()
    total = sum(shares.values()) or 1.0
    peaks = result.severity.peak()
    t, xs = fine_states(scenario, result.level2.controls, 4)
    out = {}
    for o in scenario.obstacles:
        out[o.id] = {"share": shares.get(o.id, 0.0) / total, "peak": peaks.get(o.id, 0.0),
                     "clearance": float(np.min(clearance(scenario, t, xs, o))), "C": scenario.severity_value(o)}
    return out


def comparison_table(a: Scenario, ra: PlanResult, b: Scenario, rb: PlanResult) -> list[Row]:
    """The side-by-side table of plan ``ra`` of scenario ``a`` and ``rb`` of ``b``.

    Obstacles present in only one scenario appear with "-" on the other side.  Obstacles are
    listed in A's order (then B's extra ones); an obstacle's rows are C, share of J1, peak cs
    and minimum clearance.
    """

    def num(metric: str, unit: str, x: float, y: float, obstacle: str | None = None) -> Row:
        return Row(metric, unit, float(x), float(y), float(y) - float(x), obstacle)

    ma = classify(a, ra.level2.t, ra.level2.states, obstacles=a.obstacles)
    mb = classify(b, rb.level2.t, rb.level2.states, obstacles=b.obstacles)
    wa, wb = (principle_measures(r.J1_level2, r.terms_level2) for r in (ra, rb))
    rows = [
        Row("status", "", ra.status, rb.status, None),
        Row("principle (whose harm counts)", "", ra.principle, rb.principle, None),
        num("J1 of the level-1 path (J1*, the least, under the total principle)", "C²m²/s", ra.J1_level1,
            rb.J1_level1),
        num("J1 of the chosen path (level 2)", "C²m²/s", ra.J1_level2, rb.J1_level2),
        num("J1_worst of the chosen path (the worst-off obstacle's term)", "C²m²/s", wa["J1_worst"],
            wb["J1_worst"]),
        Row("worst-off obstacle of the chosen path", "", wa["worst_obstacle"] or "-", wb["worst_obstacle"] or "-",
            None),
        num("J2 (steering effort, level 2)", "rad²s", ra.J2_level2, rb.J2_level2),
        Row("manoeuvre", "", ma.label, mb.label, None),
        num("largest |steering angle|", "rad", float(np.max(np.abs(ra.level2.states[:, 4]))),
            float(np.max(np.abs(rb.level2.states[:, 4])))),
        num("final speed", "m/s", ra.level2.states[-1, 3], rb.level2.states[-1, 3]),
    ]
    na, nb = _obstacle_numbers(a, ra), _obstacle_numbers(b, rb)
    ids = list(na) + [k for k in nb if k not in na]
    for oid in ids:
        for key, metric, unit in (("C", "C", ""), ("share", "share of J1", ""), ("peak", "peak cs", "C·m/s"),
                                  ("clearance", "minimum clearance", "m")):
            x, y = na.get(oid, {}).get(key), nb.get(oid, {}).get(key)
            if x is None or y is None:
                rows.append(Row(f"{oid}: {metric}", unit, "-" if x is None else float(x),
                                "-" if y is None else float(y), None, oid))
            else:
                rows.append(num(f"{oid}: {metric}", unit, x, y, oid))
    return rows


def format_table(rows: list[Row], name_a: str = "A", name_b: str = "B") -> str:
    """The table as aligned text (the CLI's output)."""

    def cell(v: float | str | None) -> str:
        if v is None:
            return ""
        return v if isinstance(v, str) else f"{v:.5g}"

    width = max(len(r.metric) for r in rows) + 2
    head = f"{'':<{width}}{name_a[:28]:>30}{name_b[:28]:>30}{'B - A':>14}"
    lines = [head]
    for r in rows:
        if r.obstacle is not None and r.metric.endswith(": C") is False and r.a == r.b == 0.0:
            continue  # untouched obstacle rows (share and peak 0 on both sides) say nothing
        unit = f" [{r.unit}]" if r.unit else ""
        if isinstance(r.a, str) and isinstance(r.b, str) and max(len(r.a), len(r.b)) > 29:
            lines += [f"{r.metric}:", f"  {name_a}: {r.a}", f"  {name_b}: {r.b}"]
            continue
        lines.append(f"{(r.metric + unit):<{width}}{cell(r.a)[:29]:>30}{cell(r.b)[:29]:>30}{cell(r.diff):>14}")
    return "\n".join(lines)
