"""Where the Choose tab's pairs come from: the :class:`ChoiceSource` seam and its local
implementation over :mod:`planner.choices`.

A source issues pairs of planned paths one at a time, takes each answer and, once every pair is
answered, gives the estimate of the chooser's constants.  Its methods may take seconds (planning
the paths), so the Choose panel calls them on a thread of its own, never on viser's callback
pool.  :class:`LocalChoices` plans an adaptive questionnaire in this process; a workshop room's
pairs are :class:`app.designer.room_choices.RoomChoices`, with the same three methods.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

from planner.choices.design import Pair, PathOption, Questionnaire, estimate, issue_next, make_questionnaire
from planner.choices.groups import Grouping, groups_as_typed, resolve_groups
from planner.choices.model import Choice, Estimate
from planner.model.scenario import Scenario

Progress = Callable[[int, int], None]
"""``progress(done, total)``: paths planned so far of those to plan."""
PLANNING_AT_ONCE = 2
"""Questionnaires of one server planning paths at the same time, for their pool or their next pair
(the others wait their turn)."""
_planning = threading.BoundedSemaphore(PLANNING_AT_ONCE)


class ChoicesClosed(Exception):
    """The tab that asked for the pairs has gone: planning them stops."""


@dataclass(frozen=True)
class ChoicePair:
    """Pair ``number`` of ``total``: path ``a`` and path ``b`` (each its trajectory, manoeuvre and
    severity integral per group)."""

    pair_id: str
    number: int
    total: int
    a: PathOption
    b: PathOption


class ChoiceSource(Protocol):
    """The pairs a chooser answers, and what the answers imply."""

    @property
    def grouping(self) -> Grouping:
        """The groups whose constants are estimated (the reference first), their members and the
        constants the scenario states."""
        ...

    def first_pair(self, progress: Progress | None = None) -> ChoicePair | None:
        """The first pair to answer (planning the paths, ``progress`` told of each); None: none."""
        ...

    def answer(self, pair_id: str, choice: Choice) -> ChoicePair | None:
        """Record ``choice`` for ``pair_id`` (a second answer replaces the first); the next pair,
        or None when every pair is answered."""
        ...

    def estimate(self) -> Estimate:
        """The constants the answers so far imply (ratios to the reference, 80 % intervals)."""
        ...


def default_groups(scenario: Scenario) -> list[str]:
    """The groups a tab weighs: what the Severity tab lets one type (:func:`planner.choices.groups.groups_as_typed`)."""
    return groups_as_typed(scenario)


class LocalChoices:
    """An adaptive questionnaire of ``pairs`` pairs on ``scenario``, planned in this process.

    ``closed()`` is polled while the paths are planned: once it is true, planning stops with
    :class:`ChoicesClosed`.  Raises :class:`planner.errors.ScenarioError` at once for groups the
    scenario does not have."""

    def __init__(self, scenario: Scenario, pairs: int, groups: Sequence[str] | None = None,
                 closed: Callable[[], bool] = lambda: False) -> None:
        self.scenario = scenario
        self.pairs = pairs
        self._groups = list(groups) if groups is not None else default_groups(scenario)
        self._grouping = resolve_groups(scenario, self._groups)
        self._closed = closed
        self._q: Questionnaire | None = None
        self._answers: dict[str, Choice] = {}
        self._lock = threading.Lock()

    @property
    def grouping(self) -> Grouping:
        return self._grouping

    def _pair(self, q: Questionnaire, issued: Pair | None) -> ChoicePair | None:
        if issued is None:
            return None
        number = 1 + [p.pair_id for p in q.issued].index(issued.pair_id)
        return ChoicePair(issued.pair_id, number, q.size, q.pool[issued.a], q.pool[issued.b])

    def first_pair(self, progress: Progress | None = None) -> ChoicePair | None:
        def told(done: int, total: int) -> None:
            if self._closed():
                raise ChoicesClosed("the tab has closed")
            if progress is not None:
                progress(done, total)

        with _planning:
            if self._closed():
                raise ChoicesClosed("the tab has closed")
            q = make_questionnaire(self.scenario, pairs=self.pairs, groups=self._groups, adaptive=True,
                                   progress=told)
        with self._lock:
            self._q, self._answers = q, {}
            return self._pair(q, q.issued[0] if q.issued else None)

    def answer(self, pair_id: str, choice: Choice) -> ChoicePair | None:
        with self._lock:
            q = self._q
            if q is None:
                raise RuntimeError("answer: no pair has been issued yet (call first_pair)")
            q.pair(pair_id)  # KeyError for a pair never issued
            self._answers[pair_id] = choice
            with _planning:  # an adaptive next pair plans two more paths
                q, nxt = issue_next(q, dict(self._answers))
            self._q = q
            return self._pair(q, nxt)

    def estimate(self) -> Estimate:
        with self._lock:
            if self._q is None:
                raise RuntimeError("estimate: no pair has been issued yet (call first_pair)")
            return estimate(self._q, dict(self._answers))[0]

    @property
    def answered(self) -> int:
        return len(self._answers)
