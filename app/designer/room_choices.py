"""A workshop room's pairs as the Choose tab's :class:`~app.designer.choosing.ChoiceSource`.

The room's pairs are fixed (:mod:`app.rooms.choose`): the same pairs, in the same order, for
everyone in the round. Each answer goes to :meth:`RoomService.answer` at once, so the facilitator's
count follows and a pair this participant answered already (in this round) is skipped. While the
pairs are being made the source waits: :meth:`RoomChoices.wake` (the room's "pairs" event, through
the tab's room view) lets it look again at once, else it looks every :data:`LOOK_AGAIN_S`.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

from app.designer.choosing import ChoicePair, ChoicesClosed, Progress
from planner.choices.design import Questionnaire
from planner.choices.groups import Grouping
from planner.choices.model import Choice, Estimate

if TYPE_CHECKING:
    from app.designer.room_seat import RoomSeat

PREPARING = "The facilitator's pairs are being prepared…"
NOT_CHOOSING = "Choosing opens when the facilitator starts it (phase choose); the pairs then appear here."
JOIN_FIRST = "Join the room under a name first (Room tab): your choices are kept under it."
LOOK_AGAIN_S = 2.0
"""How often a waiting source looks for the room's pairs when no event woke it (the pairs' maker
starts again after a restart only when someone asks)."""


class RoomChoices:
    """The current round's pairs of ``seat``'s room, answered as ``seat``'s participant.

    ``say(text)`` is told what the source waits for (markdown); ``closed()`` is polled while it
    waits, and stops it with :class:`ChoicesClosed`."""

    def __init__(self, seat: RoomSeat, closed: Callable[[], bool], say: Callable[[str], None]) -> None:
        self.seat, self._closed, self._say = seat, closed, say
        self._woken = threading.Event()
        self._q: Questionnaire | None = None
        self._answered: set[str] = set()
        self._before = 0
        self._estimate: Estimate | None = None
        self.round: int | None = None
        """The round whose pairs these are (None: not yet read)."""

    def wake(self) -> None:
        """Something changed in the room (the pairs may be there now): look again."""
        self._woken.set()

    @property
    def answered_before(self) -> int:
        """Pairs of the round this participant had answered when :meth:`first_pair` read them."""
        return self._before

    @property
    def grouping(self) -> Grouping:
        if self._q is None:
            raise RuntimeError("grouping: the room's pairs have not been read yet (call first_pair)")
        return self._q.grouping

    def _wait(self, why: str) -> None:
        self._say(why)
        self._woken.wait(LOOK_AGAIN_S)
        self._woken.clear()
        if self._closed():
            raise ChoicesClosed("the tab has closed")

    def first_pair(self, progress: Progress | None = None) -> ChoicePair | None:
        """The first pair this participant has not answered, once the room is in ``choose``, they
        have joined and the room's pairs are made (waiting till then, the tab's view of the room
        telling); None when every pair is answered."""
        from app.rooms.choose import PairsPending

        seat = self.seat
        while True:
            if self._closed():
                raise ChoicesClosed("the tab has closed")
            pid, room = seat.participant_id, seat.view.room
            if room is None or room.phase != "choose":
                self._wait(NOT_CHOOSING)
                continue
            if pid is None:
                self._wait(JOIN_FIRST)
                continue
            try:
                mine = seat.rooms.room_pairs(seat.code, pid)
            except PairsPending:
                self._wait(PREPARING)
                continue
            q = seat.rooms.questionnaire(seat.code, int(mine["round"]))
            if q is not None:
                break
            self._wait(PREPARING)
        self._q, self.round = q, int(mine["round"])
        self._answered = set(mine["answers"])
        self._before = len(self._answered)
        return self._next()

    def _next(self) -> ChoicePair | None:
        q = self._q
        assert q is not None
        for number, pair in enumerate(q.issued, start=1):
            if pair.pair_id not in self._answered:
                return ChoicePair(pair.pair_id, number, len(q.issued), q.pool[pair.a], q.pool[pair.b])
        return None

    def answer(self, pair_id: str, choice: Choice) -> ChoicePair | None:
        """Send ``choice`` to the room (the service's errors say why not: the phase moved on); the
        next unanswered pair, or None."""
        pid = self.seat.participant_id
        if self._q is None or pid is None:
            raise RuntimeError("answer: no pair has been issued yet (call first_pair)")
        self._estimate = self.seat.rooms.answer(self.seat.code, pid, [(pair_id, choice)])
        self._answered.add(pair_id)
        return self._next()

    def estimate(self) -> Estimate:
        """The participant's estimate from all their answers in the round."""
        pid = self.seat.participant_id
        if self._q is None or pid is None:
            raise RuntimeError("estimate: no pair has been issued yet (call first_pair)")
        if self._estimate is None:  # every pair was answered before this tab looked (its estimate is kept)
            self._estimate = self.seat.rooms.estimate(self.seat.code, pid, self.round)
        assert self._estimate is not None  # the round has its pairs
        return self._estimate
