"""Workshop rooms as the routes and the designer use them: making rooms, joining, phases, rounds,
submissions planned on the solve pool, the pairs of the ``choose`` phase and each person's
estimate (:mod:`app.rooms.choose`), and the room's results.

A submission's plan is the planner's answer for that person's weights and principle (whose harm
counts: ``total`` or ``worst_off``) on the room's fixed scenario. Plans are keyed by each
obstacle's C and the principle (:func:`weights_hash`), so identical weights under one principle,
in one room, share one solve and one stored plan. Room solves wait their turn in a queue of
their own (at most ``workers`` of them in the solve pool at once), so a room that submits at once
is answered in turn instead of filling the pool's queue.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

from app.pool import PoolFull
from app.rooms import stats
from app.rooms.choose import (
    MakePairs,
    RoomPairs,
    check_choosable,
    check_pair_ids,
    make_room_questionnaire,
    revealed_block,
    stated_of,
)
from app.rooms.store import PHASES, Room, RoomConflict, RoomStore, Submission
from planner import PlanResult, Scenario, ScenarioError, parse_scenario
from planner.choices.design import Questionnaire
from planner.choices.model import Estimate
from planner.formulation.manoeuvre import classify
from planner.model.presets import ObstacleKind
from planner.model.scenario import PRINCIPLES
from planner.result import principle_measures

log = logging.getLogger(__name__)

Listener = Callable[[str, str], None]
"""``listener(code, what)``: something in room ``code`` changed (``what``: phase, round, join,
submission, pairs (the round's pairs are made, or could not be), answer)."""
Submit = Callable[[Scenario], "Future[PlanResult]"]
PATH_KEYS = ("t", "x", "y", "heading")
RETRY_AFTER_S = 2


def effective_scenario(scenario: Scenario, table: Mapping[str, float], severity: Mapping[str, float],
                       principle: str | None = None) -> Scenario:
    """The room's scenario under one person's weights: ``table`` over the room's table, and
    ``severity`` (obstacle id -> C) as those obstacles' own constants; under ``principle`` where
    given (else the room's)."""
    data = scenario.to_json_dict()
    if principle is not None:
        data["principle"] = principle
    data["severity_table"] = {**data["severity_table"], **{str(k): float(v) for k, v in table.items()}}
    for o in data["obstacles"]:
        if o["id"] in severity:
            o["severity"] = float(severity[o["id"]])
    return parse_scenario(data)


def constants(scenario: Scenario) -> dict[str, float]:
    """Each obstacle's C in ``scenario`` (its own, else its kind's)."""
    return {o.id: float(scenario.severity_value(o)) for o in scenario.obstacles}


def weights_hash(scenario: Scenario) -> str:
    """What a plan of the room depends on among the weights: each obstacle's C, and the principle.
    Under ``total`` the hash is that of the constants alone, as it was before rooms had principles,
    so the plans stored then are found again."""
    pairs = sorted(constants(scenario).items())
    key: Any = pairs if scenario.principle == "total" else {"constants": pairs, "principle": scenario.principle}
    text = json.dumps(key, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def principle_counts(principles: Sequence[str]) -> dict[str, int]:
    """How many chose each principle (every principle named, 0 where nobody chose it)."""
    return {p: sum(1 for q in principles if q == p) for p in PRINCIPLES}


def plan_summary(scenario: Scenario, result: PlanResult) -> dict[str, Any]:
    """The part of a plan a room keeps: status, the principle, J1 of the path (and J1* of level 1),
    its largest single obstacle's term J1_worst and that obstacle, the manoeuvre class, the path,
    and each obstacle's share of J1."""
    traj = result.level2
    shares = result.severity.integral_sq()
    total = sum(shares.values())
    measures = principle_measures(result.J1_level2, result.terms_level2)
    return {
        "status": result.status,
        "principle": result.principle,
        "J1": float(result.J1_level2),
        "J1_star": float(result.J1_level1),
        "J1_worst": float(measures["J1_worst"]),
        "worst_obstacle": measures["worst_obstacle"],
        "manoeuvre": classify(scenario, traj.t, traj.states, obstacles=scenario.obstacles).label,
        "trajectory": traj.to_dict(),
        "shares": {k: (v / total if total > 0 else 0.0) for k, v in shares.items()},
        "message": result.message,
    }


def room_kinds(scenario: Scenario, given: Sequence[Mapping[str, float]] = ()) -> list[str]:
    """The kinds a room weighs: those of its obstacles and any a submission named, in table order."""
    present = {o.kind.value for o in scenario.obstacles} | {str(k) for t in given for k in t}
    return [k.value for k in ObstacleKind if k.value in present]


class RoomService:
    """Rooms over a :class:`RoomStore`, planning through ``submit`` (the solve pool's)."""

    def __init__(self, store: RoomStore, submit: Submit, workers: int = 2, queue_limit: int = 500,
                 make_pairs: MakePairs = make_room_questionnaire) -> None:
        self.store = store
        self.submit_plan = submit
        self.queue_limit = queue_limit
        self._solver = ThreadPoolExecutor(workers, thread_name_prefix="csplan-room-solve")
        # the group's plan after a reveal waits for a room solve, so it must not hold a solver thread
        self._warmer = ThreadPoolExecutor(1, thread_name_prefix="csplan-room-warm")
        self._lock = threading.Lock()
        self._inflight: dict[tuple[str, str], Future[dict[str, Any]]] = {}
        self._listeners: dict[str, list[Listener]] = {}
        self.pairs = RoomPairs(store, make_pairs, lambda code: self._changed(code, "pairs"))

    def close(self) -> None:
        self.pairs.close()
        self._warmer.shutdown(wait=False, cancel_futures=True)
        self._solver.shutdown(wait=False, cancel_futures=True)

    # ---------------------------------------------------------------- listeners

    def subscribe(self, code: str, listener: Listener) -> Callable[[], None]:
        """Call ``listener`` after every change of room ``code``; returns the unsubscribe function."""
        with self._lock:
            self._listeners.setdefault(code, []).append(listener)

        def unsubscribe() -> None:
            with self._lock:
                items = self._listeners.get(code, [])
                if listener in items:
                    items.remove(listener)
                if not items:
                    self._listeners.pop(code, None)

        return unsubscribe

    def _changed(self, code: str, what: str) -> None:
        with self._lock:
            listeners = list(self._listeners.get(code, ()))
        for fn in listeners:
            try:
                fn(code, what)
            except Exception:
                log.exception("room listener failed")

    # ---------------------------------------------------------------- rooms

    def create(self, scenario: Scenario, title: str, source: str,
               heatmap_scale: float | None = None) -> tuple[str, str]:
        return self.store.create(scenario.to_json_dict(), title or scenario.name, source, heatmap_scale)

    def room(self, code: str) -> Room:
        return self.store.get(code)

    def scenario(self, room: Room) -> Scenario:
        return parse_scenario(room.scenario)

    def set_phase(self, code: str, phase: str) -> Room:
        if phase not in PHASES:
            raise ValueError(f"phase must be one of {', '.join(PHASES)}")
        if phase == "choose":
            current = self.room(code)
            scenario = self.scenario(current)
            check_choosable(code, scenario)
            # the pairs are started (in the background: a few seconds) before the phase is stored: a
            # tab that then sees 'choose' finds them being made, or why they could not be, and does
            # not start them again (which would hide that failure behind a second attempt)
            self.pairs.prepare(code, current.round, scenario)
        room = self.store.set_phase(code, phase)
        if phase == "reveal":
            self._warmer.submit(self._warm_group, code, room.round)  # the results are ready when asked for
        self._changed(code, "phase")
        return room

    def set_heatmap_scale(self, code: str, top: float | None) -> Room:
        """The top of every tab's heat-map colour scale [C·m/s], None: the severity preset's."""
        room = self.store.set_heatmap_scale(code, top)
        self._changed(code, "heatmap_scale")
        return room

    def next_round(self, code: str) -> Room:
        room = self.store.next_round(code)
        self._changed(code, "round")
        return room

    def join(self, code: str, name: str) -> tuple[str, str]:
        out = self.store.join(code, name)
        self._changed(code, "join")
        return out

    # ---------------------------------------------------------------- plans

    def plan_of(self, code: str, scenario: Scenario) -> Future[dict[str, Any]]:
        """The room's plan of ``scenario`` (the room's scenario under some weights): stored, being
        solved (shared), or queued now."""
        key = (code, weights_hash(scenario))
        with self._lock:
            running = self._inflight.get(key)
            if running is not None:
                return running
            if len(self._inflight) >= self.queue_limit:
                raise PoolFull(len(self._inflight), RETRY_AFTER_S)
            fut: Future[dict[str, Any]] = Future()
            self._inflight[key] = fut
        stored = self.store.plan(code, key[1])
        if stored is not None and stored.get("status") != "failed":  # a failed plan is tried again
            self._finish(key, fut, stored, None)
        else:
            self._solver.submit(self._solve, key, fut, scenario)
        return fut

    def _solve(self, key: tuple[str, str], fut: Future[dict[str, Any]], scenario: Scenario) -> None:
        """Solve and store the plan before it leaves ``_inflight``, so that an identical table
        asked for at any moment afterwards finds it stored (not solving, not solved twice)."""
        try:
            result = self.submit_plan(scenario).result()
            plan = plan_summary(scenario, result)
            self.store.put_plan(key[0], key[1], plan)
            self._finish(key, fut, plan, None)
        except BaseException as err:  # the waiting request answers with it
            self._finish(key, fut, None, err)

    def _finish(self, key: tuple[str, str], fut: Future[dict[str, Any]], plan: dict[str, Any] | None,
                err: BaseException | None) -> None:
        with self._lock:
            self._inflight.pop(key, None)
        if err is not None:
            fut.set_exception(err)
        else:
            fut.set_result(plan or {})

    # ---------------------------------------------------------------- submissions

    def weigh(self, room: Room, table: Mapping[str, float], severity: Mapping[str, float],
              principle: str | None = None) -> Scenario:
        """The room's scenario under these weights and ``principle`` (None: the room's); a
        :class:`ScenarioError` names an unknown obstacle or principle."""
        scenario = self.scenario(room)
        ids = {o.id for o in scenario.obstacles}
        unknown = [(f"severity.{k}", f"the room's scenario has no obstacle {k!r}") for k in severity if k not in ids]
        if principle is not None and principle not in PRINCIPLES:
            known = " or ".join(map(repr, PRINCIPLES))
            unknown.append(("principle", f"{principle!r} is not a principle: give {known}"))
        if unknown:
            raise ScenarioError(unknown)
        return effective_scenario(scenario, table, severity, principle)

    def check_open(self, room: Room) -> None:
        if room.phase != "weigh":
            raise RoomConflict(f"room {room.code} is in phase {room.phase!r}: submissions are taken only while "
                               "it is in 'weigh'")

    def record(self, code: str, participant_id: str, table: Mapping[str, float], severity: Mapping[str, float],
               comment: str, scenario: Scenario, plan: dict[str, Any]) -> int:
        """Store a planned submission (one transaction); its round."""
        round_ = self.store.submit(code, participant_id, {str(k): float(v) for k, v in table.items()},
                                   {str(k): float(v) for k, v in severity.items()}, comment,
                                   weights_hash(scenario), plan, scenario.principle)
        self._changed(code, "submission")
        return round_

    def submit(self, code: str, participant_id: str, table: Mapping[str, float], severity: Mapping[str, float],
               comment: str = "", principle: str | None = None) -> tuple[int, dict[str, Any]]:
        """Plan and store one submission (blocking; ``principle`` None: the room's): its round and plan."""
        room = self.room(code)
        self.check_open(room)
        scenario = self.weigh(room, table, severity, principle)
        plan = self.plan_of(code, scenario).result()
        return self.record(code, participant_id, table, severity, comment, scenario, plan), plan

    # ---------------------------------------------------------------- pairs and answers

    def questionnaire(self, code: str, round_: int | None = None) -> Questionnaire | None:
        """The pairs of a round (default: the current one), or None before ``choose`` made them."""
        return self.pairs.questionnaire(code, self.room(code).round if round_ is None else round_)

    def room_pairs(self, code: str, participant_id: str) -> dict[str, Any]:
        """The current round's pairs with the participant's answers so far: ``{"round", "pairs",
        "answers", "reference", "groups"}``. :class:`~app.rooms.choose.PairsPending` while they are
        made; :class:`RoomConflict` in a round without pairs."""
        room = self.room(code)
        q = self.pairs.require(room, self.scenario(room))
        return {"round": room.round, "pairs": [q.pair_dict(p) for p in q.issued],
                "answers": self.store.answers(code, room.round).get(participant_id, {}),
                "reference": q.reference, "groups": list(q.grouping.groups)}

    def answer(self, code: str, participant_id: str, choices: Sequence[tuple[str, str]]) -> Estimate:
        """Store answers ``(pair_id, choice)`` (choice a, b or either) of the current round, each
        replacing an earlier one to its pair, and return the participant's estimate from all their
        answers. :class:`RoomConflict` outside ``choose``, :class:`ScenarioError` naming
        ``answers.<i>.pair_id`` for a pair the room does not have."""
        room = self.room(code)
        if room.phase != "choose":
            raise RoomConflict(f"room {code} is in phase {room.phase!r}: answers are taken only while it is "
                               "in 'choose'")
        q = self.pairs.require(room, self.scenario(room))
        check_pair_ids(q, choices)
        round_ = self.store.answer(code, participant_id, choices)
        self._changed(code, "answer")
        estimate = self.estimate(code, participant_id, round_)
        assert estimate is not None  # the round has its pairs
        return estimate

    def estimate(self, code: str, participant_id: str, round_: int | None = None) -> Estimate | None:
        """The participant's estimate in a round (default: the current one) from their answers (the
        prior's with none), or None in a round without pairs. Fitted once per set of answers."""
        r = self.room(code).round if round_ is None else round_
        q = self.pairs.questionnaire(code, r)
        if q is None:
            return None
        return self.pairs.estimate(code, r, participant_id, q, self.store.answers(code, r).get(participant_id, {}))

    def estimates(self, code: str, round_: int) -> dict[str, Estimate]:
        """The estimates of everyone who answered in the round."""
        return self.pairs.estimates(code, round_)

    # ---------------------------------------------------------------- results

    def entries(self, room: Room, scenario: Scenario, subs: Sequence[Submission]) -> list[stats.Entry]:
        out = []
        for s in subs:
            eff = effective_scenario(scenario, s.severity_table, s.severity)
            out.append(stats.Entry(s.participant_id, s.name, {k.value: float(v) for k, v in
                                                              eff.severity_table.items()},
                                   constants(eff), str(s.plan.get("manoeuvre", "")), float(s.plan.get("J1", 0.0)),
                                   s.comment, principle=s.principle))
        return out

    def group_scenario(self, scenario: Scenario, entries: Sequence[stats.Entry],
                       kinds: Sequence[str]) -> tuple[Scenario, dict[str, float], dict[str, float]]:
        """The group's scenario: the median weights, under the principle most chose (a tie keeps
        the room's own principle)."""
        obstacle_kinds = {o.id: o.kind.value for o in scenario.obstacles}
        table, overrides = stats.group_weights(entries, kinds, obstacle_kinds)
        cleared = scenario.model_copy(deep=True)
        for o in cleared.obstacles:
            o.severity = None  # the group's constants are its medians, overrides included
        full = {k.value: float(v) for k, v in scenario.severity_table.items()}
        principle = stats.most_chosen(principle_counts([e.principle for e in entries]), scenario.principle)
        return effective_scenario(cleared, {**full, **table}, overrides, principle), table, overrides

    def _warm_group(self, code: str, round_: int) -> None:
        try:
            self.results(code, round_)
        except Exception:
            log.exception("planning the group's weights of room %s failed", code)

    def results(self, code: str, round_: int | None = None) -> dict[str, Any]:
        """What the room's weights decide in one round (default: the current one)."""
        room = self.room(code)
        r = room.round if round_ is None else round_
        scenario = self.scenario(room)
        subs = self.store.submissions(code, r)
        kinds = room_kinds(scenario, [s.severity_table for s in subs])
        entries = self.entries(room, scenario, subs)
        obstacle_kinds = {o.id: o.kind.value for o in scenario.obstacles}
        ranked = stats.classes(entries)
        out: dict[str, Any] = {
            "code": code, "round": r, "phase": room.phase, "n": len(entries), "kinds": kinds,
            "per_kind": stats.per_kind(entries, kinds), "classes": ranked, "majority": stats.majority(ranked),
            "group": None, "group_matches_majority": None, "group_chosen_by": 0, "notes": [],
            "rule_9": stats.rule_9(entries, obstacle_kinds),
            "principles": principle_counts([e.principle for e in entries]),
            "submissions": [_public(s, e) for s, e in zip(subs, entries, strict=True)],
        }
        if entries:
            group, table, overrides = self.group_scenario(scenario, entries, kinds)
            plan = self.plan_of(code, group).result()
            chosen_by = sum(1 for e in entries if e.manoeuvre == plan["manoeuvre"])
            out["group"] = {"severity_table": table, "severity": overrides, "principle": group.principle,
                            "plan": plan_out(plan)}
            out["group_matches_majority"] = plan["manoeuvre"] == out["majority"]
            out["group_chosen_by"] = chosen_by
            if chosen_by == 0:
                out["notes"].append(f"The path of the median weights ({plan['manoeuvre']}) is a manoeuvre "
                                    "nobody's own weights chose.")
        if out["rule_9"] is not None:
            out["notes"].append(out["rule_9"]["note"])
        if r >= 2:
            previous = self.entries(room, scenario, self.store.submissions(code, r - 1))
            out["shift"] = stats.shift(entries, previous, kinds)
        out["revealed"] = self._revealed(code, r, out["submissions"], entries)
        return out

    def _revealed(self, code: str, round_: int, public: Sequence[dict[str, Any]],
                  entries: Sequence[stats.Entry]) -> dict[str, Any] | None:
        """The round's stated and revealed constants (None in a round without pairs); each public
        submission gains its ``stated`` and ``revealed``."""
        q = self.pairs.questionnaire(code, round_)
        estimates = self.estimates(code, round_) if q is not None else {}
        for sub, entry in zip(public, entries, strict=True):
            sub["stated"] = None if q is None else stated_of(q, entry)
            found = estimates.get(entry.participant_id)
            sub["revealed"] = None if found is None else found.to_dict()
        if q is None:
            return None
        by_id = {e.participant_id: e for e in entries}
        return revealed_block(q, self.store.participant_names(code), by_id, estimates)


PLAN_OUT = ("status", "principle", "J1", "J1_star", "J1_worst", "worst_obstacle", "manoeuvre", "trajectory", "shares")
"""What a room answers of a stored plan (plans stored before rooms had principles lack principle,
J1_worst and worst_obstacle)."""


def plan_out(plan: Mapping[str, Any]) -> dict[str, Any]:
    return {k: plan[k] for k in PLAN_OUT if k in plan}


def _public(sub: Submission, entry: stats.Entry) -> dict[str, Any]:
    """One submission as the results show it: who, their weights, and their plan's class and path."""
    traj = sub.plan.get("trajectory", {})
    return {
        "participant_id": sub.participant_id, "name": sub.name, "severity_table": dict(entry.table),
        "severity": sub.severity, "comment": sub.comment, "principle": sub.principle,
        "plan": {"status": sub.plan.get("status"), "J1": sub.plan.get("J1"), "J1_worst": sub.plan.get("J1_worst"),
                 "worst_obstacle": sub.plan.get("worst_obstacle"), "manoeuvre": sub.plan.get("manoeuvre"),
                 "path": {k: traj.get(k, []) for k in PATH_KEYS}},
    }
