"""A designer tab's place in a workshop room (:class:`RoomSeat`), and how a tab gets one (:func:`open_seat`).

A tab opened with a room's code is a participant: it joins under a name and submits the
severity values of its working copy. With the room's facilitator key it is the facilitator's:
it moves the room through its phases and rounds. A wrong code or key leaves the tab an ordinary
designer and counts as one wrong guess of its machine (the service's :class:`GuessLimiter`, shared
with the REST routes). Keys are never logged or shown but in the facilitator's own links.

Nothing here imports viser: the panels (:mod:`app.designer.panels.room`) show what a seat says.
"""

from __future__ import annotations

import threading
import unicodedata
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from app.designer.room_hub import RoomHub, RoomView, RoomWatch
from app.designer.room_link import RoomAsk, RoomLinks
from app.designer.seams import LibraryEntry, LibraryItem, LibraryReadOnlyError, ScenarioLibrary
from planner import Scenario

if TYPE_CHECKING:
    from app.rooms.service import RoomService
    from app.security import GuessLimiter

NAME_MAX = 40
"""A participant's name: 1 to this many characters (the service's limit)."""
COMMENT_MAX = 2000
PARTICIPANT_LIBRARY = ("This tab is in a workshop room: it weighs the room's scenario and never writes to "
                       "the library (Save, Load and Import are off).")
FIXED_SCENARIO = ("the room's scenario is fixed: only the severity values C and whose harm counts can change here "
                  "(to change the scenario, open the designer without the room link and start a new room)")


def clean_name(name: str) -> str:
    """``name`` as the room keeps it (inner spaces collapsed); ValueError saying what is wrong."""
    cleaned = " ".join(name.split())
    if not cleaned:
        raise ValueError("type a name first (1 to 40 characters)")
    if len(cleaned) > NAME_MAX:
        raise ValueError(f"a name is at most {NAME_MAX} characters; yours has {len(cleaned)}")
    if any(unicodedata.category(ch).startswith("C") for ch in cleaned):
        raise ValueError("a name cannot hold control or invisible format characters")
    return cleaned


def tab_weights(scenario: Scenario) -> tuple[dict[str, float], dict[str, float]]:
    """What a tab submits: the C of each kind in its scene (kind -> C; the others decide nothing)
    and its obstacles' own C (id -> C)."""
    kinds = {o.kind for o in scenario.obstacles}
    table = {k.value: float(v) for k, v in scenario.severity_table.items() if k in kinds}
    own = {o.id: float(o.severity) for o in scenario.obstacles if o.severity is not None}
    return table, own


class ReadOnlyLibrary:
    """The library as a room participant's tab sees it: it reads, and every write is refused."""

    def __init__(self, library: ScenarioLibrary) -> None:
        self._library = library

    def list_entries(self) -> Sequence[LibraryEntry]:
        return self._library.list_entries()

    def get(self, scenario_id: str, revision: int | None = None) -> LibraryItem:
        return self._library.get(scenario_id, revision)

    def save_new(self, scenario: Scenario, owner_key: str | None = None) -> LibraryItem:
        raise LibraryReadOnlyError(PARTICIPANT_LIBRARY)

    def put(self, scenario_id: str, scenario: Scenario, base_revision: int) -> LibraryItem:
        raise LibraryReadOnlyError(PARTICIPANT_LIBRARY)

    def owns(self, scenario_id: str, owner_key: str) -> bool | None:
        return self._library.owns(scenario_id, owner_key)


@dataclass(frozen=True)
class Submitted:
    """A participant's last answered submission: its round, the weights sent, its plan's class and
    the principle it was planned under."""

    round: int
    weights: tuple[dict[str, float], dict[str, float]]
    manoeuvre: str
    principle: str = "total"


class RoomSeat:
    """One tab in one room: its role, the room's shared view, and (a participant) who it is."""

    def __init__(self, rooms: RoomService, hub: RoomHub, code: str, scenario: Scenario, links: RoomLinks,
                 facilitator_key: str | None = None) -> None:
        self.rooms, self.hub, self.code, self.scenario, self.links = rooms, hub, code, scenario, links
        self.facilitator_key = facilitator_key
        self.participant_id: str | None = None
        self.name: str | None = None
        self.submitted: Submitted | None = None
        self._joining = threading.Lock()
        self._watch: RoomWatch | None = None
        self._stop: Callable[[], None] | None = None

    @property
    def facilitator(self) -> bool:
        return self.facilitator_key is not None

    @property
    def view(self) -> RoomView:
        return self._watch.view if self._watch is not None else RoomView(None)

    def follow(self, listener: Callable[[], None]) -> None:
        """Call ``listener()`` whenever the room's view changes (until :meth:`leave`)."""
        self._watch, self._stop = self.hub.watch(self.code, listener)

    def leave(self) -> None:
        """The tab is gone: stop following the room (what it submitted stays)."""
        if self._stop is not None:
            self._stop()
            self._stop = None

    # ---------------------------------------------------------------- a participant
    def join(self, name: str) -> str:
        """Join under ``name`` (once); the name kept. ValueError / the service's errors say why not."""
        cleaned = clean_name(name)
        with self._joining:
            if self.name is not None:
                raise ValueError(f"this tab has joined as {self.name!r} already")
            self.participant_id, _key = self.rooms.join(self.code, cleaned)  # the tab submits as itself: no key kept
            self.name = cleaned
        return cleaned

    def submit(self, scenario: Scenario, comment: str) -> Submitted:
        """Plan and keep the weights and the principle of ``scenario`` (the tab's working copy) as this
        round's submission (blocking: the plan is solved). The service's errors say why not."""
        if self.participant_id is None:
            raise ValueError("join the room under a name first (Room tab)")
        if len(comment) > COMMENT_MAX:
            raise ValueError(f"a comment is at most {COMMENT_MAX} characters; yours has {len(comment)}")
        weights = tab_weights(scenario)
        round_, plan = self.rooms.submit(self.code, self.participant_id, weights[0], weights[1], comment.strip(),
                                         scenario.principle)
        self.submitted = Submitted(round_, weights, str(plan.get("manoeuvre", "")), scenario.principle)
        return self.submitted

    # ---------------------------------------------------------------- the facilitator
    def set_phase(self, phase: str) -> None:
        self._need_key()
        self.rooms.set_phase(self.code, phase)

    def next_round(self) -> None:
        self._need_key()
        self.rooms.next_round(self.code)

    def set_heatmap_scale(self, top: float | None) -> None:
        """Set the top of every tab's heat-map colour scale [C·m/s] (None: the severity preset's)."""
        self._need_key()
        self.rooms.set_heatmap_scale(self.code, top)

    @property
    def heatmap_scale(self) -> float | None:
        """The room's heat-map top [C·m/s]; None: the severity preset's (also while the room is being read)."""
        room = self.view.room
        return None if room is None else room.heatmap_scale

    def _need_key(self) -> None:
        if self.facilitator_key is None or not self.rooms.store.facilitator_is(self.code, self.facilitator_key):
            raise PermissionError(f"only the facilitator of room {self.code} can do this")

    def report_links(self) -> Mapping[str, str]:
        """The facilitator's links: join, facilitator (holds the key), report.csv, report.html."""
        key = self.facilitator_key
        if key is None:
            return {"join": self.links.join(self.code)}
        return {"join": self.links.join(self.code), "facilitator": self.links.facilitator(self.code, key),
                "csv": self.links.report(self.code, key, "csv"), "html": self.links.report(self.code, key, "html")}


def open_seat(rooms: RoomService | None, hub: RoomHub | None, guesses: GuessLimiter | None, address: str,
              ask: RoomAsk, links: RoomLinks) -> tuple[RoomSeat | None, str]:
    """The seat ``ask`` names for a tab of the machine ``address``, or None and why not (plain text:
    the tab is then an ordinary designer)."""
    if rooms is None or hub is None:
        return None, "This designer runs without the service: workshop rooms need 'csplan serve'."
    from app.rooms.store import RoomNotFound, normal_code, valid_code
    from app.security import TooManyGuesses

    try:
        if guesses is not None:
            guesses.check(address)
        code = normal_code(ask.code)
        room = rooms.room(code) if valid_code(code) else None
    except TooManyGuesses as err:
        return None, f"{err}. This tab is an ordinary designer."
    except RoomNotFound:
        room = None
    if room is None:
        if guesses is not None:
            guesses.failed(address)
        return None, f"There is no room {ask.code[:12]!r}: check the code. This tab is an ordinary designer."
    return _seat(rooms, hub, guesses, address, room, ask.key, links)


def _seat(rooms: RoomService, hub: RoomHub, guesses: GuessLimiter | None, address: str, room: Any,
          key: str | None, links: RoomLinks) -> tuple[RoomSeat | None, str]:
    from app.security import TooManyGuesses

    scenario = rooms.scenario(room)
    if key is None:
        return RoomSeat(rooms, hub, room.code, scenario, links), ""
    right = rooms.store.facilitator_is(room.code, key)
    try:
        if guesses is not None:
            guesses.guess(address, right)
    except TooManyGuesses as err:
        return None, f"{err}. This tab is an ordinary designer."
    if not right:
        return None, (f"This is not the facilitator key of room {room.code}. This tab is an ordinary designer; "
                      f"to take part, open the room's link without the key.")
    return RoomSeat(rooms, hub, room.code, scenario, links, facilitator_key=key), ""
