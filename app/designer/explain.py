"""What an edit changed in the plan, in plain sentences: the designer's "What changed" line.

After an edit is planned, its chosen path is set beside the one before: whether the path moved,
which obstacles it touches or passes close to, and how each one's share of the harm (its part of
J1, eq. 12) changed. When the path did not move and one severity constant C was edited, a short
walk along that constant, planned warm from value to value, tells how far it may go before the
answer (the obstacle hurt most) changes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner import PlanResult, Scenario
from planner.studies.sweep_cells import Outcome, outcome
from planner.studies.sweep_spec import Axis, SweepSpec, cell_scenario, parse_axis_path

MOVED_M = 0.5
"""The chosen path moved when some point of it lies this far [m] from where it was at that time
(less is the solver's tolerance on a warm re-plan, not another path)."""
SHARE_SHOWN = 0.01
"""Obstacles with less of the harm than this, before and after, go unnamed."""
CLOSE_M = 1.0
"""An obstacle the path passes within this clearance [m] of, without touching, is passed close by."""
RANGE_VALUES = (0.0, 5.0, 10.0, 20.0, 40.0, 100.0, 200.0)
"""The severity constants C the walk along an edited constant may try (Table 1's span and beyond)."""


@dataclass(frozen=True)
class Shown:
    """A converged plan as shown, with what its chosen path does."""

    scenario: Scenario
    result: PlanResult
    outcome: Outcome

    @property
    def answer(self) -> str:
        """What a constant may change: the obstacle hurt most ("none": nobody is hurt)."""
        return self.outcome.dominant


def shown(scenario: Scenario, result: PlanResult) -> Shown:
    return Shown(scenario, result, outcome(scenario, result))


def path_shift(before: PlanResult, after: PlanResult) -> float:
    """How far [m] the chosen path moved: the largest distance between its points and the old
    path's at the same times (over the times both cover)."""
    ta, xa = before.level2.t, before.level2.states
    tb, xb = after.level2.t, after.level2.states
    t = tb[(tb >= ta[0]) & (tb <= ta[-1])]
    if len(t) == 0:
        return float("inf")
    dx = np.interp(t, ta, xa[:, 0]) - np.interp(t, tb, xb[:, 0])
    dy = np.interp(t, ta, xa[:, 1]) - np.interp(t, tb, xb[:, 1])
    return float(np.max(np.hypot(dx, dy)))


def same_scene(before: Scenario, after: Scenario) -> bool:
    """Whether ``after`` is an edit of ``before`` (the same obstacles on the same map), not another scene."""
    return before.map == after.map and [o.id for o in before.obstacles] == [o.id for o in after.obstacles]


def same_problem(before: Scenario, after: Scenario) -> bool:
    """Whether the two plan the same problem: they differ at most in names, description and labels."""
    def problem(s: Scenario) -> dict[str, Any]:
        d = s.to_json_dict()
        d.pop("name", None)
        d.pop("description", None)
        for o in d["obstacles"]:
            o.pop("label", None)
        return d

    return problem(before) == problem(after)


def edited_constant(before: Scenario, after: Scenario) -> str | None:
    """The sweep path of the one severity constant C the edit changed (``severity_table.KIND`` or
    ``obstacles.ID.severity``), or None when it changed more, or something else."""
    a, b = before.to_json_dict(), after.to_json_dict()
    changed = [f"severity_table.{k}" for k in sorted(set(a["severity_table"]) | set(b["severity_table"]))
               if a["severity_table"].get(k) != b["severity_table"].get(k)]
    changed += [f"obstacles.{oa['id']}.severity" for oa, ob in zip(a["obstacles"], b["obstacles"], strict=False)
                if oa.get("severity") != ob.get("severity")]
    for d in (a, b):
        d.pop("severity_table")
        for o in d["obstacles"]:
            o.pop("severity", None)
    return changed[0] if len(changed) == 1 and a == b else None


def constant_words(scenario: Scenario, path: str) -> str:
    """A severity constant's name in words: "the C of every pedestrian", "the child's C"."""
    t = parse_axis_path(path, scenario)
    if t.kind == "kind_severity":
        return f"the C of every {t.name.replace('_', ' ')}"
    return f"{scenario.obstacle(t.name).display_name}'s C"


def _names(scenario: Scenario) -> dict[str, str]:
    return {o.id: o.display_name for o in scenario.obstacles}


def _listing(items: Sequence[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _touch_words(s: Shown) -> str:
    """Which obstacles the chosen path touches or passes close to, in words."""
    names = _names(s.scenario)
    hit = [names[k] for k in s.outcome.contact]
    close = [names[k] for k, g in s.outcome.clearance.items() if 0.0 < g <= CLOSE_M
             and s.outcome.shares.get(k, 0.0) >= SHARE_SHOWN]
    if not hit and not close:
        return "touches nobody"
    out = f"hits {_listing(hit)}" if hit else ""
    if close:
        out += (" and " if hit else "") + f"passes close to {_listing(close)}"
    return out


def _share_changes(before: Shown, after: Shown) -> str:
    names = _names(after.scenario)
    a, b = before.outcome.shares, after.outcome.shares
    ids = [k for k in names if max(a.get(k, 0.0), b.get(k, 0.0)) >= SHARE_SHOWN
           and round(100 * a.get(k, 0.0)) != round(100 * b.get(k, 0.0))]
    ids.sort(key=lambda k: -abs(b.get(k, 0.0) - a.get(k, 0.0)))
    return "; ".join(f"{names[k]} {_pct(a.get(k, 0.0))} → {_pct(b.get(k, 0.0))}" for k in ids[:4])


def _pct(share: float) -> str:
    return f"{100 * share:.0f} %"


def change_sentence(before: Shown, after: Shown) -> str:
    """One plain paragraph: did the edit move the path, what it now hits, how the shares changed."""
    moved = path_shift(before.result, after.result)
    if moved < MOVED_M:
        top = after.outcome.dominant
        share = "" if top == "none" else (
            f"; {_names(after.scenario)[top]} takes {_pct(after.outcome.shares[top])} of the harm")
        return f"Your change did not move the path: it still {_touch_words(after)}{share}."
    changes = _share_changes(before, after)
    return (f"Your change moved the path by up to {moved:.1f} m (the dashed line is where it ran before). "
            f"Now it {_touch_words(after)}." + (f" Shares of the harm: {changes}." if changes else ""))


Planner = Callable[[Scenario, PlanResult], PlanResult]
"""Plans a scenario warm from a neighbouring plan (the tab's solve pool)."""


def walk(after: Shown, path: str, plan_near: Planner, stopped: Callable[[], bool]) -> list[tuple[float, str]]:
    """Along the constant at ``path``, from its value outwards (down, then up) over
    :data:`RANGE_VALUES`: each value tried and the obstacle hurt most there; each side stops at the
    first value where that is not ``after``'s (or when ``stopped()``)."""
    here = float(_value(after.scenario, path))
    tried: list[tuple[float, str]] = []
    for side in (sorted((v for v in RANGE_VALUES if v < here), reverse=True),
                 sorted(v for v in RANGE_VALUES if v > here)):
        previous = after.result
        for v in side:
            if stopped():
                return tried
            spec = SweepSpec.model_validate({"axes": [Axis.model_validate({"path": path, "values": [v]})]})
            sc = cell_scenario(after.scenario, spec, [v])
            previous = plan_near(sc, previous)
            tried.append((v, shown(sc, previous).answer))
            if tried[-1][1] != after.answer:
                break
    return tried


def _value(scenario: Scenario, path: str) -> float:
    t = parse_axis_path(path, scenario)
    if t.kind == "kind_severity":
        return float(scenario.severity_table[t.name])  # type: ignore[index]
    return float(scenario.severity_value(scenario.obstacle(t.name)))


def range_sentence(after: Shown, path: str, tried: list[tuple[float, str]]) -> str:
    """Over which values of the constant the obstacle hurt most stays, from :func:`walk`'s values."""
    here = _value(after.scenario, path)
    names = {**_names(after.scenario), "none": "nobody"}
    kept = [v for v, answer in tried if answer == after.answer] + [here]
    words = constant_words(after.scenario, path)
    what = "nobody is hurt" if after.answer == "none" else f"the car hurts {names[after.answer]} most"
    out = f"In this scene {what} at every value of {words} tried from {min(kept):g} to {max(kept):g}"
    flips = sorted((v, answer) for v, answer in tried if answer != after.answer)
    if flips:
        out += "; " + " and ".join(f"at {v:g} it hurts {names[answer]} most" if answer != "none"
                                   else f"at {v:g} nobody is hurt" for v, answer in flips)
    return out + "."
