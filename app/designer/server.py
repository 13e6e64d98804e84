"""The designer's viser server: one :class:`ClientDesigner` per browser connection.

Built by the service's lifespan (``DesignerServer(submit, library, port=settings.viser_port).start()``,
``stop()`` on shutdown) or stand-alone by ``python -m app.designer``.

A connection's session lives exactly as long as its client: it is closed when the client leaves,
also when it leaves while its session is still being built, and the :class:`SessionCollector`
frees it once its threads have ended.
"""

from __future__ import annotations

import gc
import math
import threading
import time
import weakref
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import viser

from app.designer.choose_link import ChooseAsk, asked_choice
from app.designer.choosing import LocalChoices
from app.designer.client_page import viser_server
from app.designer.clients import limit_message_size, peer_address
from app.designer.library_news import WatchedLibrary
from app.designer.panels.base import PanelFactory
from app.designer.panels.choose import SourceFactory
from app.designer.panels.library import DEFAULT_MAX_UPLOAD_BYTES, WriteCheck
from app.designer.room_hub import RoomHub
from app.designer.room_link import RoomLinks, asked_room, request_of
from app.designer.room_seat import RoomSeat, open_seat
from app.designer.seams import FollowStep, LibraryItem, PlanSubmitter, ScenarioLibrary, SharedPlans, follow_step
from app.designer.view import ClientDesigner
from app.designer.wire_guard import guard_gui_updates, guard_uploads
from planner.runtime.memory import release_freed_memory

if TYPE_CHECKING:
    from app.rooms.service import RoomService
    from app.security import GuessLimiter


class SessionCollector:
    """Frees the sessions of clients that have left, as soon as their threads have ended.

    A session is a web of references (viser's handle of the client, its GUI and scene handles,
    their callbacks, the panels and their context refer to one another), so reference counting
    never frees it: only the cyclic garbage collector does, and its full pass runs only once the
    long-lived objects have grown by a quarter, which on a server that has been up a while may take
    many sessions.  Meanwhile every dropped session holds its widgets, scene and heat-map texture.
    Here each batch of sessions closed is followed by one full collection (on a thread of its own,
    once their threads have ended; at most one per ``min_interval_s``, so clients that come and go
    all the time cost a bounded share of the interpreter); a session that something still holds (a
    solve or a sweep that cannot be cancelled, winding down) is tried again after a pause that
    doubles each time, until ``patience_s`` have passed. Once sessions are freed, the free pages
    of the allocator go back to the system (:func:`planner.runtime.memory.release_freed_memory`),
    so the server's resident memory falls back after a room's tabs have left.
    """

    def __init__(self, join_timeout_s: float = 5.0, patience_s: float = 60.0, min_interval_s: float = 1.0) -> None:
        self.join_timeout_s = join_timeout_s
        self.patience_s = patience_s
        self.min_interval_s = min_interval_s
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._closed: list[ClientDesigner] = []
        self._thread: threading.Thread | None = None
        self._idle = threading.Event()
        self._idle.set()
        self.received = 0
        """Sessions handed over so far."""
        self.collections = 0
        """Full collections run for closed sessions."""
        self.given_up = 0
        """Sessions still alive after ``patience_s`` (left to Python's own collector)."""

    def add(self, session: ClientDesigner) -> None:
        """Free ``session`` (closed already) once its threads have ended."""
        with self._lock:
            self._closed.append(session)
            self.received += 1
            self._idle.clear()
            self._wake.notify_all()
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="designer-collect", daemon=True)
                self._thread.start()

    def wait_idle(self, timeout: float) -> bool:
        """Wait until every session handed over has been freed or given up; whether that happened."""
        return self._idle.wait(timeout)

    def _take(self) -> list[weakref.ref[ClientDesigner]]:
        """Join the threads of the sessions closed since the last call; weak references to them."""
        with self._lock:
            batch, self._closed = self._closed, []
        for session in batch:
            session.join(self.join_timeout_s)
        return [weakref.ref(s) for s in batch]

    def _run(self) -> None:
        waiting: list[weakref.ref[ClientDesigner]] = []
        pause = waited = 0.0
        last = -math.inf
        while True:
            # one pass per min_interval_s at most: sessions closed meanwhile make one batch
            time.sleep(max(0.0, last + self.min_interval_s - time.monotonic()))
            fresh = self._take()
            if fresh:  # patience starts again with every new batch
                pause, waited = self.min_interval_s, 0.0
            gc.collect()
            last = time.monotonic()
            self.collections += 1
            before = len(waiting) + len(fresh)
            waiting = [r for r in (*waiting, *fresh) if r() is not None]
            if len(waiting) < before:  # sessions were freed: their pages go back to the system
                release_freed_memory()
            with self._lock:
                if self._closed:
                    continue
                if not waiting or waited >= self.patience_s:
                    self.given_up += len(waiting)
                    self._thread = None
                    self._idle.set()
                    return
                self._wake.wait(pause)  # what still holds them (a solve, a sweep) is winding down
                waited += pause
                pause *= 2


MAX_TABS = 120
"""Designer tabs with a session, on one server (a room of 30 with a few tabs each)."""
MAX_TABS_PER_ADDRESS = 8
"""Designer tabs with a session from one machine."""
LOOPBACK = ("127.0.0.1", "::1")
"""The laptop that runs the server: its tabs count only towards :data:`MAX_TABS`."""


class DesignerServer:
    """A viser server whose every connection gets its own working copy of ``default_scenario``."""

    def __init__(
        self,
        submit: PlanSubmitter,
        library: ScenarioLibrary,
        *,
        host: str = "127.0.0.1",
        port: int = 8001,
        default_scenario: str = "scenario1",
        heatmap_budget_s: float = 0.05,
        drag_replan_interval_s: float = 0.5,
        follow: FollowStep | None = follow_step,
        panels: Sequence[PanelFactory] = (),
        write_check: WriteCheck | None = None,
        limits: Any = None,
        max_tabs: int = MAX_TABS,
        max_tabs_per_address: int = MAX_TABS_PER_ADDRESS,
        unlimited_addresses: Sequence[str] = LOOPBACK,
        rooms: RoomService | None = None,
        guesses: GuessLimiter | None = None,
        page_port: int | None = None,
    ) -> None:
        """``follow``: the cheap step run per pointer event while an obstacle is dragged (None: a
        full plan at most every ``drag_replan_interval_s`` instead); ``panels``: extra panels
        (Sweep, Compare, …) each participant gets, built from its :class:`PanelContext`.
        A tab past ``max_tabs`` on the server, or past ``max_tabs_per_address`` from one machine
        (but those of ``unlimited_addresses``: the laptop itself), gets a note instead of a session.
        ``rooms``: the service's workshop rooms (None: a tab's ``/room/CODE`` address gets a plain
        designer that says why); ``guesses`` counts a tab's wrong room codes and keys (the service's
        limiter); ``page_port``: the start page's port, for the links of a room."""
        self.max_tabs, self.max_tabs_per_address = max_tabs, max_tabs_per_address
        self.unlimited_addresses = frozenset(unlimited_addresses)
        self._addresses: dict[int, str] = {}
        """The address of each client that holds a session (or is getting one)."""
        self.follow = follow
        self.extra_panels = tuple(panels)
        self.write_check = write_check
        """None: the library is open; else ``check(token, client)`` (the service's ``CSPLAN_API_TOKEN``)."""
        self.limits = limits
        """The service's ``Limits`` (a CommonRoad import is capped by them), or None: the defaults."""
        self.plans = SharedPlans(submit)
        """Every participant plans through this: first plans of one scenario are one solve."""
        self.submit: PlanSubmitter = self.plans
        self.library = WatchedLibrary(library)
        """Every tab reads and saves through this: a save refreshes every tab's list."""
        self.host = host
        self.port = port
        self.default_scenario = default_scenario
        self.heatmap_budget_s = heatmap_budget_s
        self.drag_replan_interval_s = drag_replan_interval_s
        self.server: viser.ViserServer | None = None
        self.clients: dict[int, ClientDesigner] = {}
        self.collector = SessionCollector()
        """Frees the sessions of the clients that left."""
        self.rooms, self.guesses, self.page_port = rooms, guesses, page_port
        self.room_hub = RoomHub(rooms) if rooms is not None else None
        """One watch per room that tabs are in."""
        self._lock = threading.Lock()

    def start(self) -> int:
        """Start serving; returns the port actually bound (viser moves on if the port is busy)."""
        server = viser_server(host=self.host, port=self.port, label="csplan designer", verbose=False)
        server.gui.configure_theme(show_share_button=False, show_logo=False)
        server.scene.set_up_direction("+z")
        server.scene.world_axes.visible = False
        self.server = server
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        self.port = server.get_port()
        return self.port

    def _initial(self) -> LibraryItem:
        try:
            return self.library.get(self.default_scenario)
        except KeyError:
            entries = self.library.list_entries()
            if not entries:
                raise RuntimeError("the scenario library is empty: the designer has nothing to show") from None
            return self.library.get(entries[0].id)

    def _admit(self, client: viser.ClientHandle) -> str | None:
        """Reserve a session for ``client``; or why it gets none (too many tabs)."""
        address = peer_address(client)
        with self._lock:
            if len(self._addresses) >= self.max_tabs:
                return f"The designer has {len(self._addresses)} tabs open, its limit: close a tab and reload."
            mine = sum(1 for a in self._addresses.values() if a == address)
            if mine >= self.max_tabs_per_address and address not in self.unlimited_addresses:
                return (f"This machine has {mine} designer tabs open, the limit per machine: "
                        "close one and reload this page.")
            self._addresses[client.client_id] = address
        return None

    def _connect(self, client: viser.ClientHandle) -> None:
        limit_message_size(client)
        refusal = self._admit(client)
        if refusal is not None:
            client.gui.add_markdown(f"**No designer session.** {refusal}")
            return
        try:
            cd = self._session(client)
        except BaseException:
            with self._lock:
                self._addresses.pop(client.client_id, None)
            raise
        # viser runs the connect and disconnect callbacks on its thread pool, side by side, and
        # lists a client until just before its disconnect callbacks: a client that left while its
        # session was being built had its disconnect callback find nothing to close
        server = self.server
        with self._lock:
            gone = server is None or client.client_id not in server.get_clients()
            if not gone:
                self.clients[client.client_id] = cd
            else:
                self._addresses.pop(client.client_id, None)
        if gone:
            self._release(cd)

    def _session(self, client: viser.ClientHandle) -> ClientDesigner:
        guard_gui_updates(client)
        guard_uploads(client, int(getattr(self.limits, "max_body_bytes", DEFAULT_MAX_UPLOAD_BYTES)))
        path, host, origin = request_of(client)
        seat, notice, links = self._seat(client, path, host, origin)
        initial, choose, refusal = self._choice(asked_choice(path))
        return ClientDesigner(client, self.submit, self.library, initial,
                              heatmap_budget_s=self.heatmap_budget_s,
                              drag_replan_interval_s=self.drag_replan_interval_s, follow=self.follow,
                              panels=self.extra_panels, write_check=self.write_check, limits=self.limits,
                              room=seat, rooms=(self.rooms, links) if self.rooms is not None else None,
                              notice=notice or refusal, choose=choose)

    def _choice(self, ask: ChooseAsk | None) -> tuple[LibraryItem, SourceFactory | None, str]:
        """The scenario a tab starts with, the source of its Choose tab's pairs when its address
        asks for one (``/choose/NAME``), and why its address was not (fully) followed."""
        if ask is None:
            return self._initial(), None, ""
        try:
            item = self.library.get(ask.scenario)
        except KeyError:
            return self._initial(), None, (f"No Choose tab: the library has no scenario {ask.scenario!r} "
                                           "(choose=… names a built-in such as scenario2, or a saved id)")
        scenario, pairs, groups = item.scenario, ask.pairs, ask.groups

        def source(closed: Callable[[], bool]) -> LocalChoices:
            return LocalChoices(scenario, pairs, groups, closed)

        return item, source, ask.problem

    def _seat(self, client: viser.ClientHandle, path: str, host: str,
              origin: str) -> tuple[RoomSeat | None, str, RoomLinks]:
        """The room ``client``'s address asks for (its seat, or None and why not) and the room links
        as that tab sees them."""
        links = RoomLinks.of(host, origin, self.page_port, self.host)
        ask = asked_room(path)
        if ask is None:
            return None, "", links
        seat, notice = open_seat(self.rooms, self.room_hub, self.guesses, peer_address(client), ask, links)
        return seat, notice, links

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            cd = self.clients.pop(client.client_id, None)
            self._addresses.pop(client.client_id, None)
        if cd is not None:
            self._release(cd)

    def _release(self, cd: ClientDesigner) -> None:
        cd.close()
        self.collector.add(cd)

    def stop(self) -> None:
        with self._lock:
            clients, self.clients = list(self.clients.values()), {}
            self._addresses.clear()
        for cd in clients:
            cd.close()
        if self.room_hub is not None:
            self.room_hub.close()
        if self.server is not None:
            self.server.stop()
            self.server = None
