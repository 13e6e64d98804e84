"""Questionnaires as the routes use them: making one (its pool of paths planned on the solve
pool), issuing the next pair, recording answers, and the estimate the answers give.

Making a questionnaire plans about 20 paths and issuing an adaptive one's new pair plans 2: both
run as one task of the solve pool (:meth:`app.pool.SolvePool.submit_call`), so they count against
its workers and queue like plans (503 when it is full). One server issues the pairs of one
questionnaire one at a time (a lock per questionnaire), and the store writes a new pair only on the
state it was planned from, so two ``next`` calls at once get the same pair, never two pairs under
one id.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future
from contextlib import contextmanager
from typing import Any

from app.questionnaires.store import AnswersRejected, QuestionnaireStore, StoredQuestionnaire
from planner import PlannerError, PlannerOptions, Scenario
from planner.choices.design import MAX_PAIRS, Pair, Questionnaire, estimate, issue_next, make_questionnaire
from planner.choices.groups import Grouping, resolve_groups

SubmitCall = Callable[[Callable[[PlannerOptions], Any]], "Future[Any]"]
"""The solve pool's :meth:`~app.pool.SolvePool.submit_call`."""
ISSUE_TRIES = 8
"""Times a new pair is planned again when another server issued one first (then theirs is given)."""


class NoChoice(AnswersRejected):
    """The scenario offers no choice between the groups (422, naming where the scenario came from)."""


class AllAnswered(Exception):
    """Every pair the questionnaire can give is answered (409)."""

    def __init__(self, questionnaire_id: str, answered: int) -> None:
        super().__init__(
            f"all {answered} pairs of questionnaire {questionnaire_id} are answered: POST "
            f"/api/questionnaires/{questionnaire_id}/answers (answers may be empty) gives the estimate")


def size_of(q: Questionnaire) -> int:
    """The pairs the questionnaire asks: a fixed one's issued pairs (fewer than asked for when the
    scenario offers fewer), an adaptive one's ``size`` (its ``next`` may go on past it)."""
    return q.size if q.adaptive else len(q.issued)


def first_unanswered(stored: StoredQuestionnaire) -> Pair | None:
    done = stored.choices()
    return next((p for p in stored.questionnaire.issued if p.pair_id not in done), None)


def pair_view(stored: StoredQuestionnaire, q: Questionnaire, pair: Pair) -> dict[str, Any]:
    """A pair to answer, with how many are answered and how many remain up to the size."""
    answered = len(stored.answers)
    return {**q.pair_dict(pair), "answered": answered, "remaining": max(0, size_of(q) - answered)}


def created_view(questionnaire_id: str, q: Questionnaire) -> dict[str, Any]:
    """What making a questionnaire answers: all pairs of a fixed one, the first of an adaptive one."""
    issued = q.issued if not q.adaptive else q.issued[:1]
    return {"id": questionnaire_id, "reference": q.reference, "groups": list(q.grouping.groups),
            "adaptive": q.adaptive, "size": size_of(q), "pairs": [q.pair_dict(p) for p in issued]}


def estimate_of(stored: StoredQuestionnaire) -> dict[str, Any]:
    """``Estimate.to_dict()`` over every stored answer."""
    return estimate(stored.questionnaire, stored.choices())[0].to_dict()


def state_view(stored: StoredQuestionnaire) -> dict[str, Any]:
    """The questionnaire's state: its pairs, the answers so far and, once there are any, the estimate."""
    q = stored.questionnaire
    answered = len(stored.answers)
    return {
        **created_view(stored.id, q), "pairs": [q.pair_dict(p) for p in q.issued],
        "scenario_source": stored.scenario_source, "scenario": dict(q.scenario),
        "created_at": stored.created_at.isoformat(), "updated_at": stored.updated_at.isoformat(),
        "answers": [{"pair_id": a.pair_id, "choice": a.choice, "answered_at": a.answered_at.isoformat()}
                    for a in stored.answers],
        "answered": answered, "remaining": max(0, size_of(q) - answered),
        "estimate": estimate_of(stored) if answered else None,
    }


class _Locks:
    """One lock per key, kept while someone holds or waits for it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._held: dict[str, tuple[threading.Lock, list[int]]] = {}

    @contextmanager
    def hold(self, key: str) -> Iterator[None]:
        with self._lock:
            lock, users = self._held.setdefault(key, (threading.Lock(), [0]))
            users[0] += 1
        try:
            with lock:
                yield
        finally:
            with self._lock:
                users[0] -= 1
                if not users[0]:
                    self._held.pop(key, None)


class QuestionnaireService:
    """Questionnaires over a :class:`QuestionnaireStore`, planning through ``submit_call`` (the solve pool's)."""

    def __init__(self, store: QuestionnaireStore, submit_call: SubmitCall) -> None:
        self.store = store
        self.submit_call = submit_call
        self._locks = _Locks()

    # ---------------------------------------------------------------- making

    @staticmethod
    def grouping(scenario: Scenario, groups: Sequence[str] | None) -> Grouping:
        """The groups on the scenario; :class:`planner.ScenarioError` names a bad ``groups.i`` (before any plan)."""
        return resolve_groups(scenario, groups)

    def make(self, scenario: Scenario, pairs: int, groups: Sequence[str] | None, adaptive: bool, source: str,
             options: PlannerOptions, field: str = "scenario") -> dict[str, Any]:
        """Plan and store a questionnaire (blocking: a pool task); what creation answers.
        :class:`NoChoice` names ``field`` when the scenario's paths offer no trade between the groups."""
        if not 1 <= pairs <= MAX_PAIRS:
            raise AnswersRejected([("pairs", f"{pairs} is not between 1 and {MAX_PAIRS}")])
        try:
            q = make_questionnaire(scenario, pairs, groups, adaptive, options)
        except PlannerError:
            raise  # ScenarioError (groups.i) and the planner's own refusals keep their fields
        except ValueError as err:  # the scenario offers no trade between the groups
            raise NoChoice([(field, str(err))]) from err
        return created_view(self.store.create(q, source), q)

    def create(self, scenario: Scenario, pairs: int, groups: Sequence[str] | None, adaptive: bool,
               source: str, field: str = "scenario") -> Future[dict[str, Any]]:
        """:meth:`make` on the solve pool (:class:`app.pool.PoolFull` when it is full)."""
        return self.submit_call(lambda options: self.make(scenario, pairs, groups, adaptive, source, options, field))

    # ---------------------------------------------------------------- pairs and answers

    def get(self, questionnaire_id: str) -> StoredQuestionnaire:
        return self.store.get(questionnaire_id)

    def waiting(self, stored: StoredQuestionnaire) -> dict[str, Any] | None:
        """The first issued pair without an answer, if any (nothing to plan); :class:`AllAnswered`
        when none is left and the questionnaire cannot issue more."""
        pair = first_unanswered(stored)
        if pair is not None:
            return pair_view(stored, stored.questionnaire, pair)
        if not stored.questionnaire.adaptive or len(stored.questionnaire.issued) >= MAX_PAIRS:
            raise AllAnswered(stored.id, len(stored.answers))
        return None

    def issue(self, questionnaire_id: str, options: PlannerOptions) -> dict[str, Any]:
        """The next pair of an adaptive questionnaire (blocking: a pool task): the first unanswered
        one, else a new one planned about the current estimate and stored before it is given."""
        with self._locks.hold(questionnaire_id):
            for _ in range(ISSUE_TRIES):
                stored = self.store.get(questionnaire_id)
                waiting = self.waiting(stored)
                if waiting is not None:
                    return waiting
                q, pair = issue_next(stored.questionnaire, stored.choices(), options, limit=MAX_PAIRS)
                if pair is None:
                    raise AllAnswered(questionnaire_id, len(stored.answers))
                if self.store.put_state(questionnaire_id, q, stored.revision):
                    return pair_view(stored, q, pair)
        raise RuntimeError(f"questionnaire {questionnaire_id}: other servers kept issuing pairs first "
                           f"({ISSUE_TRIES} tries)")

    def next_pair(self, questionnaire_id: str) -> dict[str, Any] | Future[dict[str, Any]]:
        """The pair waiting for an answer, or a future of the new pair planned on the solve pool."""
        waiting = self.waiting(self.store.get(questionnaire_id))
        if waiting is not None:
            return waiting
        return self.submit_call(lambda options: self.issue(questionnaire_id, options))

    def answer(self, questionnaire_id: str, given: Sequence[tuple[str, str]]) -> dict[str, Any]:
        """Store the answers (the last of a pair wins) and give the estimate over all stored ones."""
        return estimate_of(self.store.answer(questionnaire_id, given))
