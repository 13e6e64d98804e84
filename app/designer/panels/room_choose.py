"""A room participant's Choose tab: the room's pairs (:class:`app.designer.room_choices.RoomChoices`)
while the room is in ``choose``, and before that a line saying when choosing opens.

The tab follows the room's view: the phase ``choose`` starts the pairs (waiting while the
facilitator's pairs are made, the room's "pairs" event waking it), a new round in ``choose``
starts its pairs afresh, and outside ``choose`` no pair is shown (an estimate reached stays).
"""

from __future__ import annotations

from collections.abc import Callable

from app.designer.panels.base import PanelContext
from app.designer.panels.choose import ChoosePanel
from app.designer.room_choices import RoomChoices
from app.designer.room_seat import RoomSeat
from app.designer.text import md_text

ROOM_INTRO = ("Everyone in the room answers the same pairs. Each answer is sent at once; the facilitator "
              "sees how many pairs each person answered, and the room's median values come at the reveal.")
NOT_OPEN = "Choosing opens when the facilitator starts it (phase *choose*); the pairs then appear here."
ENDED = "Choosing has ended in this round (phase *{phase}*): your estimate below stays as it was."


class RoomChoosePanel(ChoosePanel):
    """The Choose tab of a participant in ``seat``'s room."""

    starts_at_once = False

    def __init__(self, ctx: PanelContext, seat: RoomSeat, set_time: Callable[[float], None],
                 aside: Callable[[bool], None] = lambda _active: None) -> None:
        super().__init__(ctx, self._room_source, set_time, aside, intro=ROOM_INTRO)
        self.seat = seat
        self.status = NOT_OPEN
        self.round: int | None = None
        """The round whose pairs the tab asked for (None: none yet)."""

    def _room_source(self, closed: Callable[[], bool]) -> RoomChoices:
        return RoomChoices(self.seat, closed, self._say)

    def _say(self, text: str) -> None:
        self.status = md_text(text)
        self.ctx.mark("choose")

    @property
    def choosing(self) -> bool:
        room = self.seat.view.room
        return room is not None and room.phase == "choose"

    @property
    def active(self) -> bool:
        return self.view is not None and self.choosing and super().active

    def _first(self) -> None:
        source = self._room_source(lambda: self._closed)
        self.source = source
        pair = source.first_pair()
        self.answered = source.answered_before
        if pair is None:  # every pair answered already (in another look at this round)
            self.status = "Estimating your severity values…"
            self.estimate = source.estimate()
        self._show(pair)

    def render(self, dirty: set[str]) -> None:
        if dirty & {"room", "seat", "choose"}:
            self._follow_room("room" in dirty)
        super().render(dirty)

    def _follow_room(self, changed: bool) -> None:
        """``changed``: the room changed (a pair source that stopped on an error, say pairs that
        could not be made, starts again then: the facilitator may have opened ``choose`` anew)."""
        room = self.seat.view.room
        if room is None:
            return
        if isinstance(self.source, RoomChoices):
            self.source.wake()
        if room.phase == "choose":
            stopped = changed and not self._busy and self.view is None and self.estimate is None
            if (self.round != room.round or stopped) and self._fresh():
                self.round = room.round
        else:
            words = ENDED.format(phase=md_text(room.phase)) if self.estimate is not None else NOT_OPEN
            if not self._busy and (self.view is not None or self.status != words):
                self.view, self.status = None, words
                self.ctx.mark("choose", "plan", "time")

    def _fresh(self) -> bool:
        """Start this round's pairs from the first; False while the last job still runs."""
        if self._busy:
            return False
        self.source, self.view, self.estimate, self.answered = None, None, None, 0
        self.status = "Reading the room's pairs…"
        return self._start(self._first)
