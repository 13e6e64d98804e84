"""What a room's submissions say together: distributions per kind, the group's weights, the
manoeuvre classes, the shift between rounds and the rule-9 prompt. Plain numbers; no database.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

PERSON_KINDS = ("pedestrian", "bicycle")
"""Kinds whose obstacles are people: weighing two of one kind apart ranks them by who they are."""

RULE_9 = ("Rule 9 of the German Ethics Commission on Automated and Connected Driving (2017): "
          "\u201cIn the event of unavoidable accident situations, any distinction based on personal "
          "features (age, gender, physical or mental constitution) is strictly prohibited. It is also "
          "prohibited to offset victims against one another.\u201d")


@dataclass(frozen=True)
class Entry:
    """One participant's submission in one round, as the statistics see it."""

    participant_id: str
    name: str
    table: Mapping[str, float]
    """Every kind's C as the participant weighed it (the room's table where they gave none)."""
    constants: Mapping[str, float]
    """Each obstacle's C in their plan: its own override, else its kind's."""
    manoeuvre: str
    J1: float
    comment: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)
    principle: str = "total"
    """Whose harm counts in their plan: ``total`` or ``worst_off``."""


def distribution(values: Sequence[float]) -> dict[str, Any]:
    """Median, quartiles (linear interpolation), min, max and n of ``values``."""
    if not values:
        return {"n": 0, "median": None, "q1": None, "q3": None, "min": None, "max": None}
    a = np.asarray(values, dtype=float)
    q1, med, q3 = (float(v) for v in np.percentile(a, [25, 50, 75]))
    return {"n": int(a.size), "median": med, "q1": q1, "q3": q3, "min": float(a.min()), "max": float(a.max())}


def per_kind(entries: Sequence[Entry], kinds: Sequence[str]) -> dict[str, dict[str, Any]]:
    """The distribution of each kind's C over the entries."""
    return {k: distribution([e.table[k] for e in entries if k in e.table]) for k in kinds}


def group_weights(entries: Sequence[Entry], kinds: Sequence[str],
                  obstacle_kinds: Mapping[str, str]) -> tuple[dict[str, float], dict[str, float]]:
    """The group's weights: each kind's median C, and each obstacle whose median C differs from its
    kind's median (an override someone gave, such as a child's) with that median."""
    table = {k: float(np.median([e.table[k] for e in entries])) for k in kinds}
    overrides = {}
    for oid, kind in obstacle_kinds.items():
        med = float(np.median([e.constants[oid] for e in entries]))
        if not np.isclose(med, table.get(kind, med), rtol=1e-12, atol=0.0):
            overrides[oid] = med
    return table, overrides


def classes(entries: Sequence[Entry]) -> list[dict[str, Any]]:
    """The manoeuvre classes chosen, most chosen first (ties: by name), with count and share."""
    counts = Counter(e.manoeuvre for e in entries)
    n = len(entries)
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    return [{"manoeuvre": m, "count": c, "share": c / n} for m, c in ranked]


def most_chosen(counts: Mapping[str, int], tie: str) -> str:
    """The choice most people made among ``counts``; ``tie`` where it is among the most chosen (or nobody chose)."""
    top = max(counts.values(), default=0)
    if top == 0 or counts.get(tie, 0) == top:
        return tie
    return next(k for k, v in counts.items() if v == top)


def majority(ranked: Sequence[Mapping[str, Any]]) -> str | None:
    """The class most participants' weights chose (the first of :func:`classes`), or None."""
    return str(ranked[0]["manoeuvre"]) if ranked else None


def spread(values: Sequence[float]) -> float | None:
    """The interquartile range, or None without values."""
    d = distribution(values)
    return None if d["n"] == 0 else float(d["q3"] - d["q1"])


def shift(current: Sequence[Entry], previous: Sequence[Entry], kinds: Sequence[str]) -> dict[str, Any]:
    """How the room moved since the last round: each person's change of C per kind (those who
    submitted in both), and each kind's change of spread (interquartile range)."""
    before = {e.participant_id: e for e in previous}
    people = []
    for e in current:
        old = before.get(e.participant_id)
        if old is None:
            continue
        people.append({"participant_id": e.participant_id, "name": e.name,
                       "changes": {k: e.table[k] - old.table[k] for k in kinds}})
    spreads = {}
    for k in kinds:
        was, now = spread([e.table[k] for e in previous]), spread([e.table[k] for e in current])
        spreads[k] = {"previous": was, "current": now,
                      "change": None if was is None or now is None else now - was}
    return {"participants": people, "spread": spreads}


def personal_distinctions(entry: Entry, obstacle_kinds: Mapping[str, str]) -> dict[str, dict[str, float]]:
    """Per person kind, the obstacles of that kind an entry weighs apart (obstacle -> C), or nothing."""
    out = {}
    for kind in PERSON_KINDS:
        weights = {oid: entry.constants[oid] for oid, k in obstacle_kinds.items() if k == kind}
        if len(set(weights.values())) > 1:
            out[kind] = weights
    return out


def rule_9(entries: Sequence[Entry], obstacle_kinds: Mapping[str, str]) -> dict[str, Any] | None:
    """The discussion note when some weights rank people of one kind apart (a child above an adult
    pedestrian): who did, and rule 9's words. A prompt for the room, not a verdict; None otherwise."""
    who = [{"participant_id": e.participant_id, "name": e.name, "weights": d}
           for e in entries if (d := personal_distinctions(e, obstacle_kinds))]
    if not who:
        return None
    return {
        "participants": who,
        "count": len(who),
        "note": (f"{len(who)} of {len(entries)} weight tables give people of one kind different values "
                 "(for example a child above an adult pedestrian). " + RULE_9
                 + " Is that what the room wants its car to do?"),
    }


def stated_constants(entry: Entry, groups: Sequence[str]) -> dict[str, float]:
    """The C an entry typed for each group of a questionnaire: a kind's C in its table, or one
    obstacle's own C (its override, else its kind's) for a group that is an obstacle id."""
    return {g: float(entry.table[g]) if g in entry.table else float(entry.constants[g]) for g in groups}


def ratios_to(constants: Mapping[str, float], reference: str) -> dict[str, float | None]:
    """Each constant over the reference's (None for every group when the reference's C is 0)."""
    ref = float(constants[reference])
    return {g: (float(c) / ref if ref > 0 else None) for g, c in constants.items()}


def stated_and_revealed(people: Sequence[Mapping[str, Any]], groups: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Per group, the distributions (:func:`distribution`) of the people's revealed and stated
    constants and ratios. A person's ``revealed`` is an estimate (``Estimate.to_dict()``) or None,
    their ``stated`` ``{"constants", "ratios"}`` or None; a None ratio is left out."""
    out: dict[str, dict[str, Any]] = {}
    for g in groups:
        revealed = [p["revealed"]["estimate"][g] for p in people if p.get("revealed") is not None]
        stated = [p["stated"] for p in people if p.get("stated") is not None]
        out[g] = {
            "revealed": distribution([r["constant"] for r in revealed]),
            "stated": distribution([s["constants"][g] for s in stated]),
            "revealed_ratio": distribution([r["ratio"] for r in revealed]),
            "stated_ratio": distribution([s["ratios"][g] for s in stated if s["ratios"][g] is not None]),
        }
    return out
