"""The designer's one watch per room: every tab of a room sees the same :class:`RoomView`.

A room's :class:`RoomWatch` subscribes to the room service once. The service calls it from
whatever thread made the change (a REST request, a tab's submit), so it only notes the change;
its own thread then reads the room (and, from ``reveal`` on, its results) and tells each tab,
which redraws on its own render thread. From ``reveal`` on the view comes in two steps: the phase
at once, then the results (the group's weights may need a plan). The watch ends with its last tab.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.rooms.service import RoomService
    from app.rooms.store import Room

log = logging.getLogger(__name__)

SHOWN_PHASES = ("reveal", "closed")
"""The phases in which the room sees its results."""


@dataclass(frozen=True)
class RoomView:
    """What the tabs of a room show: the room, and from ``reveal`` on its results."""

    room: Room | None
    results: dict[str, Any] | None = None
    """``RoomService.results`` of the current round, once planned (from ``reveal`` on), else None."""
    names: tuple[tuple[str, str], ...] = ()
    """(participant id, name) of everyone who joined, from ``reveal`` on (the facilitator's list)."""
    error: str = ""
    """Why the room could not be read (plain text), or ""."""
    version: int = 0
    pairs: int | None = None
    """In ``choose``: the round's pairs (None while they are being made)."""
    answered: tuple[int, ...] = ()
    """In ``choose``: how many pairs each participant who answered has answered (no choices, no names)."""
    pairs_error: str = ""
    """In ``choose``: why the round's pairs could not be made (plain text), or ""."""

    @property
    def shown(self) -> bool:
        """Whether the room is at ``reveal`` (or ``closed``): its results are for everyone to see."""
        return self.room is not None and self.room.phase in SHOWN_PHASES



@dataclass
class RoomWatch:
    """One room's subscription and the thread that reads it after each change."""

    rooms: RoomService
    code: str
    view: RoomView = field(default_factory=lambda: RoomView(None))
    listeners: list[Callable[[], None]] = field(default_factory=list)
    _pending: set[str] = field(default_factory=lambda: {"start"})
    _cv: threading.Condition = field(default_factory=threading.Condition)
    _closed: bool = False
    _unsubscribe: Callable[[], None] | None = None
    thread: threading.Thread | None = None

    def start(self) -> None:
        self._unsubscribe = self.rooms.subscribe(self.code, self.changed)
        self.thread = threading.Thread(target=self._run, name=f"designer-room-{self.code}", daemon=True)
        self.thread.start()

    def changed(self, _code: str, what: str) -> None:
        """The service's listener: note the change (the thread reads it)."""
        with self._cv:
            self._pending.add(what)
            self._cv.notify_all()

    def close(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
        with self._cv:
            self._closed = True
            self._cv.notify_all()

    def _next(self) -> set[str] | None:
        with self._cv:
            while not self._pending and not self._closed:
                self._cv.wait()
            if self._closed:
                return None
            what, self._pending = self._pending, set()
            return what

    def _run(self) -> None:
        while (what := self._next()) is not None:
            try:
                self._refresh(what)
            except Exception as err:  # the tabs say so; the next change tries again
                log.exception("reading room %s failed", self.code)
                self._publish(dataclasses.replace(
                    self.view, error=f"the room could not be read ({type(err).__name__}: {err})"))

    def _refresh(self, what: set[str]) -> None:
        room = self.rooms.room(self.code)
        if room.phase == "choose":
            self._publish(self._choosing(room))
            return
        if room.phase not in SHOWN_PHASES:
            self._publish(RoomView(room))
            return
        old = self.view
        same = old.results is not None and old.room is not None and old.room.round == room.round \
            and old.room.phase in SHOWN_PHASES and "submission" not in what and "start" not in what
        names = tuple(self.rooms.store.participant_names(self.code))
        if same:
            self._publish(RoomView(room, old.results, names))
            return
        self._publish(RoomView(room, None, names))  # the phase at once; the results follow
        self._publish(RoomView(room, self.rooms.results(self.code, room.round), names))

    def _choosing(self, room: Room) -> RoomView:
        """The view in ``choose``: the round's pairs (or why there are none) and the answers' counts."""
        from app.rooms.choose import PairsPending
        from app.rooms.store import RoomConflict

        q = self.rooms.questionnaire(self.code, room.round)
        failed = ""
        if q is None:
            try:
                self.rooms.room_pairs(self.code, "")  # pending, or why they could not be made
            except PairsPending:
                pass
            except RoomConflict as err:
                failed = str(err)
        answered = tuple(len(a) for a in self.rooms.store.answers(self.code, room.round).values() if a)
        return RoomView(room, pairs=None if q is None else len(q.issued), answered=answered, pairs_error=failed)

    def _publish(self, view: RoomView) -> None:
        with self._cv:
            if self._closed:
                return
            self.view = dataclasses.replace(view, version=self.view.version + 1)
            listeners = list(self.listeners)
        for fn in listeners:
            try:
                fn()
            except Exception:
                log.exception("a designer tab of room %s failed to take its view", self.code)


class RoomHub:
    """The watches of the rooms that designer tabs are in, one per room."""

    def __init__(self, rooms: RoomService) -> None:
        self.rooms = rooms
        self._lock = threading.Lock()
        self._watches: dict[str, RoomWatch] = {}

    def watch(self, code: str, listener: Callable[[], None]) -> tuple[RoomWatch, Callable[[], None]]:
        """Call ``listener()`` after each new view of room ``code``; the watch and the function that stops it."""
        with self._lock:
            w = self._watches.get(code)
            if w is None:
                w = self._watches[code] = RoomWatch(self.rooms, code)
                w.start()
            with w._cv:
                w.listeners.append(listener)

        def stop() -> None:
            with self._lock:
                with w._cv:
                    if listener in w.listeners:
                        w.listeners.remove(listener)
                    last = not w.listeners
                if last and self._watches.get(code) is w:
                    del self._watches[code]
                    w.close()

        return w, stop

    @property
    def watched(self) -> tuple[str, ...]:
        with self._lock:
            return tuple(self._watches)

    def close(self) -> None:
        with self._lock:
            watches, self._watches = list(self._watches.values()), {}
        for w in watches:
            w.close()
