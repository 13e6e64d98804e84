"""The Choose tab's words: whom a path hurts, each group's share of its harm, and the estimate of a
chooser's constants beside the table they would have typed.

Pure functions of the planner's objects; user strings (obstacle ids, kinds) go through
:func:`app.designer.text.md_text` / :func:`~app.designer.text.html_text` where they are inserted.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from app.designer.text import html_text, md_text
from planner.choices.design import PathOption
from planner.choices.groups import Grouping
from planner.choices.model import LEVEL, Estimate
from planner.model.presets import ObstacleKind
from planner.model.scenario import Scenario

HURT_SHARE = 0.02
"""An obstacle counts as hurt by a path when its severity integral ``∫ (V_r f_i)^2 dt`` there is at
least this share of the largest one of the pair (of any obstacle, on either path): brushing the
edge of someone's fuzzy zone at walking pace is not hurting them."""
_PLURAL = {"bus": "buses"}


def kind_noun(kind: str, count: int = 1) -> str:
    """``"pedestrian"`` -> ``"pedestrian"``, or ``"pedestrians"`` when ``count`` > 1; ``bus_station``
    -> ``"bus station"``."""
    noun = kind.replace("_", " ")
    if count == 1:
        return noun
    return _PLURAL.get(kind, noun + "s")


def article(noun: str) -> str:
    return ("an " if noun[:1] in "aeiou" else "a ") + noun


def is_kind(group: str) -> bool:
    return group in {k.value for k in ObstacleKind}


def group_noun(scenario: Scenario, group: str) -> str:
    """A group as one of it (plain text): ``"a pedestrian"`` for a kind, ``"pedestrian_2"`` for an
    obstacle weighed on its own."""
    return article(kind_noun(group)) if is_kind(group) else group


def group_title(scenario: Scenario, group: str) -> str:
    """A group as a table's row name (plain text): ``"pedestrians"``, ``"pedestrian_2 (a pedestrian)"``."""
    if is_kind(group):
        return kind_noun(group, 2)
    return f"{group} ({article(kind_noun(scenario.obstacle(group).kind.value))})"


def hurt(per_obstacle: Mapping[str, float], scale: float) -> list[str]:
    """The obstacles a path hurts (``per_obstacle``: its ``∫ (V_r f_i)^2 dt``), in the scenario's order."""
    if scale <= 0.0:
        return []
    return [oid for oid, s in per_obstacle.items() if s >= HURT_SHARE * scale and s > 0.0]


def _join(items: Sequence[str]) -> str:
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]


def hurt_html(scenario: Scenario, grouping: Grouping, ids: Sequence[str]) -> str:
    """Whom a path hurts, in words and without numbers (HTML): by group in the grouping's order,
    then the obstacles outside every group."""
    chosen = set(ids)
    parts: list[str] = []
    for g in grouping.groups:
        members = [oid for oid in grouping.members[g] if oid in chosen]
        if not members:
            continue
        names = _join([f"<b>{html_text(scenario.obstacle(oid).display_name)}</b>" for oid in members])
        if is_kind(g):
            parts.append(f"{names} ({html_text(article(kind_noun(g)) if len(members) == 1 else kind_noun(g, 2))})")
        else:
            kind = scenario.obstacle(g).kind.value
            parts.append(f"{names} ({html_text(article(kind_noun(kind)))}, weighed on its own)")
    for oid in grouping.fixed:
        if oid in chosen:
            noun = article(kind_noun(scenario.obstacle(oid).kind.value))
            parts.append(f"<b>{html_text(scenario.obstacle(oid).display_name)}</b> ({html_text(noun)})")
    if not parts:
        return "hurts no one: it keeps clear of everybody"
    return "hurts " + _join(parts)


def harm_shares(option: PathOption, grouping: Grouping) -> dict[str, float]:
    """Each group's share of a path's harm (eq. 12) under the scenario's constants, and ``""`` for
    the obstacles outside every group; empty when the path hurts no one."""
    parts = {g: grouping.stated[g] ** 2 * option.severity_by_group[g] for g in grouping.groups}
    parts[""] = option.fixed_j1
    total = sum(parts.values())
    if total <= 0.0:
        return {}
    return {g: v / total for g, v in parts.items() if v > 0.0}


def shares_html(scenario: Scenario, option: PathOption, grouping: Grouping) -> str:
    """``"Its harm under the scenario's values: cars 18 %, …"`` (HTML); under 0.5 % is left out."""
    shares = harm_shares(option, grouping)
    if not shares:
        return "It does no harm."
    others = sorted({kind_noun(scenario.obstacle(oid).kind.value) for oid in grouping.fixed})
    rest = f"the others ({', '.join(others)})" if others else "the others"
    cells = [f"{html_text(group_title(scenario, g) if g else rest)} {100 * s:.0f}&nbsp;%"
             for g, s in sorted(shares.items(), key=lambda gs: -gs[1]) if s >= 0.005]
    return "Its harm under the scenario's values: " + ", ".join(cells) + "."


def number(x: float) -> str:
    """A ratio or a constant to two significant digits (whole numbers from 100 on)."""
    if not math.isfinite(x):
        return "—"
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.2g}"


def estimate_markdown(scenario: Scenario, grouping: Grouping, est: Estimate, typed: Mapping[str, float]) -> str:
    """The estimated constants with their intervals beside ``typed`` (the Severity tab's C per
    group): a sentence per group, a table, and the share of answers explained."""
    ref = est.reference
    ref_noun = group_noun(scenario, ref)
    typed_ref = typed.get(ref, float("nan"))
    level = f"{100 * LEVEL:.0f} %"
    lines = [f"**What your {est.n} choices say**, as severity values relative to {md_text(ref_noun)} "
             f"(C ÷ C of {md_text(ref_noun)}; the Severity tab's C has the same unit):", ""]
    rows = [f"| group | your choices | {level} interval | your table | table's C |", "|---|---|---|---|---|"]
    for g in grouping.estimated:
        r = est.ratios[g]
        table = typed.get(g, float("nan")) / typed_ref if typed_ref else float("nan")
        lines.append(f"- Your choices weigh {md_text(group_noun(scenario, g))} **{number(r.ratio)} ×** "
                     f"{md_text(ref_noun)} (between {number(r.low)} and {number(r.high)}); "
                     f"your table says {number(table)} ×.")
        rows.append(f"| {md_text(group_title(scenario, g))} | {number(r.ratio)} × "
                    f"| {number(r.low)} – {number(r.high)} × | {number(table)} × "
                    f"| {number(typed.get(g, float('nan')))} |")
    rows.append(f"| {md_text(group_title(scenario, ref))} (reference) | 1 × | — | 1 × | {number(typed_ref)} |")
    lines += ["", *rows, "",
              f"**{100 * est.explained:.0f} %** of your answers are what these values would choose, each answer "
              "judged by values fitted to your other answers (answering at random scores about 50 %).",
              "",
              f"<small>The {level} interval holds the value with {level} probability given your answers; a wide "
              "one means your answers pin it loosely. The values say how you traded these groups off on these "
              "paths, not how much anyone is worth.</small>"]
    return "\n".join(lines)
