"""A room's ``choose`` phase: every participant answers the same pairs of planned paths, and the
answers estimate the constants their choices imply (:mod:`planner.choices`).

A round's pairs are one fixed (non-adaptive) questionnaire: :data:`PAIRS` pairs, one group per kind
present (pedestrians the reference) and one per obstacle the scenario gives its own C (the child).
It is made when the facilitator opens ``choose`` (planning the pool takes a few seconds, on a
thread of its own) and stored with the round; until it is there, asking for the pairs raises
:class:`PairsPending`. A later round of the room reuses the pairs of the round before (the room's
scenario is fixed, so they would be the same).

Estimates are fitted once per participant and set of answers, and kept (:data:`ESTIMATES_KEPT`).
The choices fix only the ratios ``C_k / C_ref``; a revealed constant is that ratio times the
reference's C in the room's scenario.
"""

from __future__ import annotations

import json
import logging
import threading
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

from app.rooms import stats
from app.rooms.store import Room, RoomConflict, RoomStore
from planner import Scenario, ScenarioError
from planner.choices.design import Questionnaire, estimate, make_questionnaire
from planner.choices.groups import groups_as_typed, resolve_groups
from planner.choices.model import Estimate

log = logging.getLogger(__name__)

PAIRS = 12
RETRY_AFTER_S = 2
ESTIMATES_KEPT = 4096
QUESTIONNAIRES_KEPT = 64
MakePairs = Callable[[Scenario], Questionnaire]
"""Makes a round's questionnaire from the room's scenario."""
Ready = Callable[[str], None]
"""``ready(code)``: the pairs of room ``code`` are made (or could not be)."""


def make_room_questionnaire(scenario: Scenario) -> Questionnaire:
    """The pairs a room answers: :data:`PAIRS` fixed pairs, one group per kind present and one per
    obstacle with its own C (:func:`planner.choices.groups.groups_as_typed`)."""
    return make_questionnaire(scenario, pairs=PAIRS, groups=groups_as_typed(scenario), adaptive=False)


class PairsPending(RoomConflict):
    """The round's pairs are being made: ask again after :data:`RETRY_AFTER_S` (409)."""

    retry_after_s = RETRY_AFTER_S


def choice_groups(scenario: Scenario) -> list[str]:
    """The groups a room's pairs weigh against each other (the reference first), or none when the
    scenario has fewer than two kinds of obstacle."""
    try:
        return list(resolve_groups(scenario, groups_as_typed(scenario)).groups)
    except ScenarioError:
        return []


def check_choosable(code: str, scenario: Scenario) -> None:
    """:class:`RoomConflict` unless the room's scenario has two kinds to choose between."""
    try:
        resolve_groups(scenario, groups_as_typed(scenario))
    except ScenarioError as err:
        said = "; ".join(m for _, m in err.problems)
        raise RoomConflict(f"room {code} cannot open 'choose': {said}") from None


def _digest(answers: Mapping[str, str]) -> str:
    return json.dumps(sorted(answers.items()), separators=(",", ":"))


class RoomPairs:
    """The rounds' questionnaires (made in the background, stored) and the participants' estimates."""

    def __init__(self, store: RoomStore, make: MakePairs = make_room_questionnaire,
                 ready: Ready | None = None) -> None:
        self.store = store
        self.make = make
        self.ready = ready
        self._executor = ThreadPoolExecutor(1, thread_name_prefix="csplan-room-pairs")
        self._lock = threading.Lock()
        self._making: dict[tuple[str, int], Future[None]] = {}
        self._failed: dict[tuple[str, int], str] = {}
        self._parsed: OrderedDict[tuple[str, int], Questionnaire] = OrderedDict()
        self._estimates: OrderedDict[tuple[str, int, str], tuple[str, Estimate]] = OrderedDict()

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)

    # ---------------------------------------------------------------- questionnaires

    def prepare(self, code: str, round_: int, scenario: Scenario) -> Future[None] | None:
        """Start making the round's pairs unless they are stored or being made (a failure is tried
        again); the job, or None when the pairs are stored."""
        if self.questionnaire(code, round_) is not None:
            return None
        key = (code, round_)
        with self._lock:
            running = self._making.get(key)
            if running is not None:
                return running
            self._failed.pop(key, None)
            fut = self._executor.submit(self._make, code, round_, scenario)
            self._making[key] = fut
            return fut

    def _make(self, code: str, round_: int, scenario: Scenario) -> None:
        key = (code, round_)
        try:
            if self.store.questionnaire(code, round_) is not None:
                return  # made by a job that ended since the caller looked
            earlier = self.store.latest_questionnaire(code, round_)
            body = earlier if earlier is not None else self.make(scenario).to_dict()
            self.store.put_questionnaire(code, round_, body)
        except Exception as err:  # the pair requests say why
            log.exception("making the pairs of room %s round %d failed", code, round_)
            with self._lock:
                self._failed[key] = str(err) if isinstance(err, ValueError) else f"{type(err).__name__}: {err}"
        finally:
            with self._lock:
                self._making.pop(key, None)
        if self.ready is not None:
            self.ready(code)

    def questionnaire(self, code: str, round_: int) -> Questionnaire | None:
        """The round's stored pairs, or None."""
        key = (code, round_)
        with self._lock:
            if key in self._parsed:
                return self._parsed[key]
        body = self.store.questionnaire(code, round_)
        if body is None:
            return None
        q = Questionnaire.from_dict(body)
        with self._lock:
            self._parsed[key] = q
            while len(self._parsed) > QUESTIONNAIRES_KEPT:
                self._parsed.popitem(last=False)
        return q

    def require(self, room: Room, scenario: Scenario) -> Questionnaire:
        """The current round's pairs; :class:`PairsPending` while they are made (in ``choose``,
        which starts them if nothing is making them, as after a restart), else :class:`RoomConflict`."""
        q = self.questionnaire(room.code, room.round)
        if q is not None:
            return q
        with self._lock:
            failed = self._failed.get((room.code, room.round))
        if failed is not None:
            raise RoomConflict(f"the pairs of room {room.code} could not be made ({failed}); the facilitator "
                               "can try again by opening 'choose' again")
        if room.phase == "choose":
            self.prepare(room.code, room.round, scenario)
            raise PairsPending(f"the pairs of room {room.code} are being prepared (planning the paths takes a few "
                               f"seconds): ask again in {RETRY_AFTER_S} s")
        raise RoomConflict(f"room {room.code} has no pairs in round {room.round}: they come when the facilitator "
                           "opens phase 'choose'")

    # ---------------------------------------------------------------- estimates

    def estimate(self, code: str, round_: int, participant_id: str, q: Questionnaire,
                 answers: Mapping[str, str]) -> Estimate:
        """The participant's estimate from ``answers``: fitted once per set of answers."""
        key, digest = (code, round_, participant_id), _digest(answers)
        with self._lock:
            kept = self._estimates.get(key)
            if kept is not None and kept[0] == digest:
                self._estimates.move_to_end(key)
                return kept[1]
        fitted, _ = estimate(q, answers)
        with self._lock:
            self._estimates[key] = (digest, fitted)
            while len(self._estimates) > ESTIMATES_KEPT:
                self._estimates.popitem(last=False)
        return fitted

    def estimates(self, code: str, round_: int) -> dict[str, Estimate]:
        """The estimates of everyone who answered in the round (none without pairs)."""
        q = self.questionnaire(code, round_)
        if q is None:
            return {}
        return {pid: self.estimate(code, round_, pid, q, given)
                for pid, given in self.store.answers(code, round_).items() if given}


def check_pair_ids(q: Questionnaire, choices: Sequence[tuple[str, str]]) -> None:
    """:class:`ScenarioError` naming ``answers.<i>.pair_id`` for each pair the room does not have."""
    ids = [p.pair_id for p in q.issued]
    unknown = [(f"answers.{i}.pair_id", f"the room's pairs have no {pid!r} (they are {ids[0]} .. {ids[-1]})")
               for i, (pid, _) in enumerate(choices) if pid not in ids]
    if unknown:
        raise ScenarioError(unknown)


def stated_of(q: Questionnaire, entry: stats.Entry | None) -> dict[str, Any] | None:
    """What a submission typed for the pairs' groups: constants and their ratios to the reference's."""
    if entry is None:
        return None
    constants = stats.stated_constants(entry, q.grouping.groups)
    return {"reference": q.reference, "constants": constants, "ratios": stats.ratios_to(constants, q.reference)}


def revealed_block(q: Questionnaire, names: Sequence[tuple[str, str]], entries: Mapping[str, stats.Entry],
                   estimates: Mapping[str, Estimate]) -> dict[str, Any]:
    """The results' ``revealed``: everyone who submitted or answered (in the order they joined)
    with their stated and revealed constants, and per group the distributions of both."""
    people = [{"participant_id": pid, "name": name, "submitted": pid in entries,
               "stated": stated_of(q, entries.get(pid)),
               "revealed": estimates[pid].to_dict() if pid in estimates else None}
              for pid, name in names if pid in entries or pid in estimates]
    return {"reference": q.reference, "reference_constant": q.c_ref, "groups": list(q.grouping.groups),
            "pairs": len(q.issued), "n": len(estimates), "participants": people,
            "distribution": stats.stated_and_revealed(people, q.grouping.groups)}
