"""One browser connection of the designer: its session, re-planner, panels and threads.

Callbacks only change the model and mark what needs redrawing; one render thread per client asks
each panel to draw what changed (inside ``client.atomic()``), so a slow redraw never blocks
viser's callback pool and the newest state is what gets drawn.  Gizmo events are handled in order
on an input thread: while an obstacle is dragged each pointer event runs one cheap planner step
from the path shown (the path follows the pointer); on release the full plan runs and replaces it.

Latency first during a drag: pointer updates that queued up while one was handled are coalesced
to the newest pose (a move is relative to the drag's start, so skipping one loses nothing); the
follow steps are coalesced the same way by the re-planner; and the heat-map, the one costly
drawing (eq. (6) over a grid), is a render pass of its own that runs only when nothing
else waits to be drawn, and at most every ``HEAT_INTERVAL_DRAGGING_S`` while a drag goes on, so
the path and the obstacles go out first.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import viser

from app.designer import geometry as geo
from app.designer.heatmap import room_scale
from app.designer.layout import PanelPlacement
from app.designer.model import DesignSession, PlanState, Replanner
from app.designer.panels.base import Panel, PanelContext, PanelFactory, SessionPlans
from app.designer.panels.change import ChangePanel
from app.designer.panels.choose import CHOOSE_FIXED, ChoosePanel, SourceFactory
from app.designer.panels.editor import ObstacleEditorPanel
from app.designer.panels.library import LibraryPanel, WriteCheck
from app.designer.panels.results import HeaderPanel, ResultsPanel
from app.designer.panels.room import RevealPanel, RoomStartPanel, room_panels
from app.designer.panels.room_choose import RoomChoosePanel
from app.designer.panels.scene import ScenePanel
from app.designer.panels.severity import SeverityPanel
from app.designer.room_seat import FIXED_SCENARIO, PARTICIPANT_LIBRARY, ReadOnlyLibrary, RoomSeat
from app.designer.seams import FollowStep, LibraryItem, PlanSubmitter, ScenarioLibrary
from app.designer.text import md_text

if TYPE_CHECKING:
    from app.designer.room_link import RoomLinks
    from app.rooms.service import RoomService

    RoomStart = tuple[RoomService, RoomLinks]
    """The room service and the links: what the Library tab's "Start a room" needs."""

TAB_ORDER = ("Choose", "Room", "Scene", "Severity", "Results", "Library")
"""The tabs, first to last (a tab without panels is left out: "Room" is there in a room's tabs only,
"Choose" in a tab opened with ``?choose=`` and in a room participant's tab)."""
ROOM_TAB_ORDER = ("Room", "Choose", "Scene", "Severity", "Results", "Library")
"""The tabs of a room's tab: the Room tab first (a participant joins there; the line above the
tabs names the tab of the room's phase)."""
HEAT_INPUTS = frozenset({"plan", "scenario", "time"})
"""What the heat-map depends on: marking any of them also marks "heat"."""
HEAT_INTERVAL_DRAGGING_S = 0.5
"""While an obstacle is dragged the heat-map is redrawn at most this often (on release at once)."""


class ClientDesigner:
    """Everything one browser connection sees and does."""

    def __init__(
        self,
        client: viser.ClientHandle,
        submit: PlanSubmitter,
        library: ScenarioLibrary,
        initial: LibraryItem,
        heatmap_budget_s: float = 0.05,
        drag_replan_interval_s: float = 0.5,
        follow: FollowStep | None = None,
        panels: Sequence[PanelFactory] = (),
        write_check: WriteCheck | None = None,
        limits: Any = None,
        room: RoomSeat | None = None,
        rooms: RoomStart | None = None,
        notice: str = "",
        choose: SourceFactory | None = None,
    ) -> None:
        """``room``: the workshop room this tab is in (its scenario replaces ``initial``), or None;
        ``rooms``: the room service and the links, for the Library tab's "Start a room" (None: no
        rooms here); ``notice``: why the tab is not in the room its address asked for (plain text);
        ``choose``: the source of the Choose tab's pairs (None: no Choose tab), whose scene is
        ``initial``, fixed but for the weights."""
        from app.designer.model import RateLimiter

        self.client = client
        self.timeline: dict[str, float] = {"connect": time.perf_counter()}
        """Server-side time.perf_counter() of: connect, scene_sent, first_plan_sent (flushed to viser)."""
        self.room = room
        participant = room is not None and not room.facilitator
        self.library = ReadOnlyLibrary(library) if participant else library
        self.session = working_copy(initial, room)
        if choose is not None:
            self.session.fix_all_but_weights(CHOOSE_FIXED)
        self.replanner = Replanner(submit, self._on_plan_state, follow=follow)
        self.drag_limiter = RateLimiter(drag_replan_interval_s)
        self._closed = False
        self._dirty: set[str] = set()
        self._cv = threading.Condition()
        self._drag_start: dict[str, tuple[float, float, float]] = {}
        self.placement = PanelPlacement(client.gui)
        """Floats the control panel on a wide window, docks it beside the scene on a narrow one."""
        self._window_followed = False
        self._drag_end_at: dict[int, float] = {}
        self._heat_at = -math.inf  # time.monotonic() of the last heat-map pass
        self.render_passes = 0
        """Render passes without the heat-map (for tests and the benchmark)."""
        self.heat_passes = 0
        """Heat-map passes (for tests and the benchmark)."""
        self.plans = SessionPlans(submit)
        """This connection's plans beside its working copy's (cancelled when it closes)."""
        ctx = self.ctx = PanelContext(client, self.session, self.replanner, self.library, self._mark, self.plans)
        ctx.limits = limits
        self.header = HeaderPanel(ctx)
        self.change = ChangePanel(ctx)
        self.results = ResultsPanel(ctx)
        self.scene = ScenePanel(ctx, heatmap_budget_s, on_candidate=self.results.show_candidate)
        self.editor = ObstacleEditorPanel(ctx)
        self.severity = SeverityPanel(ctx)
        self.library_panel = LibraryPanel(ctx, write_check, writes_closed=PARTICIPANT_LIBRARY if participant else None)
        above, severity_top, room_tab = self._room_panels(room, rooms)
        self.choose = self._choose_panel(choose, room)
        self.panels: list[Panel] = [self.header, self.change, *above, self.scene,
                                    *([self.choose] if self.choose else []), self.editor, *severity_top,
                                    self.severity, self.results, self.library_panel, *room_tab,
                                    *(make(ctx) for make in panels)]
        self.session.on_change(lambda _s, _label: self._mark("scenario"))
        self._build_gui()
        self._wire_scene(room)
        self.library_panel.on_load.append(self._loaded)
        self._enter_room(notice)
        self._mark("scenario", "plan", "selection", "room", "seat")
        self._threads = [threading.Thread(target=fn, name=f"designer-{what}-{client.client_id}", daemon=True)
                         for what, fn in (("render", self._render_loop), ("play", self._play_loop),
                                          ("input", self._input_loop))]
        for th in self._threads:
            th.start()
        self.replanner.request(self.session.scenario)

    def _wire_scene(self, room: RoomSeat | None) -> None:
        """What the scene shows follows the Severity tab's switches, the Choose tab and the room."""
        self.scene.show_candidates = lambda: bool(self.severity.candidates.value)
        self.scene.show_heatmap = lambda: bool(self.severity.heat.value) and not self._choosing()
        self.scene.show_plan = self._own_plan_shown
        self.scene.show_ego = lambda: not self._choosing()
        if room is not None:  # every tab of a room draws the heat-map on the room's scale
            self.scene.room_scale = lambda: room_scale(room.heatmap_scale)

    def _room_panels(self, room: RoomSeat | None,
                     rooms: RoomStart | None) -> tuple[list[Panel], list[Panel], list[Panel]]:
        """The room's panels: above the tabs, in the Severity tab (before its own), and in the Room
        and Library tabs (after theirs)."""
        self.reveal: RevealPanel | None = None
        if room is not None:
            line, own, self.reveal, severity_top = room_panels(self.ctx, room)
            return [line], severity_top, [own, self.reveal]
        if rooms is not None:
            return [], [], [RoomStartPanel(self.ctx, rooms[0], self.library_panel, rooms[1])]
        return [], [], []

    def _choose_panel(self, choose: SourceFactory | None, room: RoomSeat | None) -> ChoosePanel | None:
        """The Choose tab: of ``choose``'s pairs, or a room participant's (the room's pairs in its
        phase ``choose``), or none."""
        if choose is not None:
            return ChoosePanel(self.ctx, choose, self.scene.set_time, self._aside)
        if room is not None and not room.facilitator:
            return RoomChoosePanel(self.ctx, room, self.scene.set_time, self._aside)
        return None

    def _enter_room(self, notice: str) -> None:
        """Follow the room this tab is in (its reveal hides the tab's own plan), or say why the
        tab is in none (``notice``)."""
        if notice:
            self.ctx.message(f"! {md_text(notice)}")
        if self.room is not None:
            self.room.follow(lambda: self._mark("room"))

    def _choosing(self) -> bool:
        """Whether the Choose tab's two paths are in the scene (the designer's own plan steps aside)."""
        return self.choose is not None and self.choose.active

    def _aside(self, choosing: bool) -> None:
        """The header's colour key and heat-map legend are about the designer's own plan: hidden
        while the Choose tab's pair is in the scene."""
        self.header.key.visible = self.header.legend.visible = not choosing

    def _own_plan_shown(self) -> bool:
        """The tab's own plan is hidden during a room's reveal (everyone's paths are shown) and
        while the Choose tab shows its pair."""
        return not (self.reveal is not None and self.reveal.active) and not self._choosing()

    # ================================================================== compatibility
    @property
    def t(self) -> float:
        return self.ctx.t

    @property
    def playing(self) -> bool:
        return self.ctx.playing

    @property
    def selected(self) -> str | None:
        return self.ctx.selected

    @property
    def latencies(self) -> list[float]:
        return self.ctx.latencies

    def select(self, oid: str) -> None:
        self.ctx.select(oid)

    # ================================================================== life cycle
    @property
    def closed(self) -> bool:
        """Whether the connection is gone and its session freed."""
        return self._closed

    def close(self) -> None:
        """The connection is gone: cancel its solves and sweeps and stop its threads (they end
        within :meth:`join`).  Nothing shared refers to the session afterwards; what is left is a
        web of references between it, its panels and viser's handle of the client, which the
        cyclic garbage collector frees (:class:`app.designer.server.SessionCollector`)."""
        if self._closed:
            return
        self._closed = True
        if self.room is not None:
            self.room.leave()  # what it submitted stays in the room
        self.replanner.close()
        self.plans.close()
        for p in self.panels:
            p.close()
        with self._cv:
            self._cv.notify_all()

    @property
    def threads(self) -> tuple[threading.Thread, ...]:
        """The threads of this connection (render, play, input, the re-planner's and the panels')."""
        return (*self._threads, *self.replanner.threads, *(th for p in self.panels for th in p.threads))

    def join(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for this closed connection's threads to end; whether they have."""
        deadline = time.monotonic() + timeout
        for th in self.threads:
            if th is not threading.current_thread():
                th.join(max(0.0, deadline - time.monotonic()))
        return not any(th.is_alive() for th in self.threads if th is not threading.current_thread())

    def _build_gui(self) -> None:
        gui = self.client.gui
        gui.configure_theme(show_share_button=False, control_width="large", dark_mode=False,
                            brand_color=(0, 140, 200), show_logo=False)
        for p in self.panels:
            if p.tab is None:
                p.build(gui)
        tabs = gui.add_tab_group()
        order = ROOM_TAB_ORDER if self.room is not None else TAB_ORDER
        names = [*order, *dict.fromkeys(p.tab for p in self.panels if p.tab and p.tab not in order)]
        for name in names:
            members = [p for p in self.panels if p.tab == name]
            if members:
                with tabs.add_tab(name):
                    for p in members:
                        p.build(gui)

    def _mark(self, *what: str) -> None:
        with self._cv:
            self._dirty.update(what)
            if HEAT_INPUTS.intersection(what):
                self._dirty.add("heat")
            self._cv.notify_all()

    def _next_dirty(self) -> set[str] | None:
        """What to draw next (None: closed), waiting until there is something.

        Everything but the heat-map first, in one pass; the heat-map alone, once nothing else is
        waiting, and during a drag only if its last pass is ``HEAT_INTERVAL_DRAGGING_S`` old."""
        with self._cv:
            while not self._closed:
                fast = self._dirty - {"heat"}
                if fast:
                    self._dirty -= fast
                    return fast
                if "heat" in self._dirty:
                    wait = 0.0
                    if self.ctx.dragging is not None:
                        wait = self._heat_at + HEAT_INTERVAL_DRAGGING_S - time.monotonic()
                    if wait <= 0:
                        self._dirty.discard("heat")
                        self._heat_at = time.monotonic()
                        return {"heat"}
                    self._cv.wait(wait)
                else:
                    self._cv.wait(0.5)
            return None

    def _render_loop(self) -> None:
        self._frame_camera(self.session.scenario)
        while not self._closed:
            dirty = self._next_dirty()
            if dirty is None or self._closed:
                return
            try:
                self._render(dirty)
            except Exception as err:  # a drawing bug must not kill the connection's renderer
                self.ctx.message(f"! drawing failed: {md_text(f'{type(err).__name__}: {err}')}")

    def _render(self, dirty: set[str]) -> None:
        state = self.replanner.state
        with self.client.atomic():
            for p in self.panels:  # the scene panel first: the scene goes out before the plan's numbers
                p.render(dirty)
            now = time.perf_counter()  # handed to viser (sent when the atomic block closes)
        self.client.flush()
        if dirty == {"heat"}:
            self.heat_passes += 1
            return
        self.render_passes += 1
        if "scenario" in dirty:
            self.timeline.setdefault("scene_sent", now)
        if state.current and state.result is not None:
            self.timeline.setdefault("first_plan_sent", now)
        if "plan" in dirty and state.current and state.generation in self._drag_end_at \
                and state.result is not None and state.result.info.get("phase", "converged") == "converged":
            self.ctx.latencies.append(now - self._drag_end_at.pop(state.generation))
            self._mark("latency")

    def _play_loop(self) -> None:
        last = time.monotonic()
        while not self._closed:
            time.sleep(0.1)
            now = time.monotonic()
            if self.ctx.playing:
                T = self.session.scenario.horizon.duration
                t = self.ctx.t + (now - last)
                self.scene.set_time(round(0.0 if t > T else t, 2))  # fires the slider's on_update
            last = now

    def _frame_camera(self, scenario: Any) -> None:
        for _ in range(50):  # the camera state arrives with the client's first message
            if self._closed:
                return
            try:
                self.scene.frame_camera(scenario)
                self._follow_window()
                return
            except AssertionError:
                time.sleep(0.1)

    def _follow_window(self) -> None:
        """Dock the panel beside the scene in a narrow window, now and whenever the window changes."""
        camera = self.client.camera
        self.placement.follow(int(camera.image_width))
        if not self._window_followed:
            self._window_followed = True
            camera.on_update(lambda cam: self.placement.follow(int(cam.image_width)))

    def _loaded(self, scenario: Any) -> None:
        self.ctx.focus("street")
        with self.ctx.quiet():
            self.scene.set_time(0.0)
        self._frame_camera(scenario)

    # ================================================================== dragging
    def _input_loop(self) -> None:
        import queue

        while not self._closed:
            try:
                items = [self.ctx.inputs.get(timeout=0.5)]
            except queue.Empty:
                continue
            while True:  # everything that queued up meanwhile
                try:
                    items.append(self.ctx.inputs.get_nowait())
                except queue.Empty:
                    break
            for item in coalesce_pointer_updates(items):
                try:
                    self._on_gizmo(*item)
                except Exception as err:
                    self.ctx.message(f"! drag failed: {md_text(f'{type(err).__name__}: {err}')}")

    def _on_gizmo(self, oid: str, g: Any, phase: str, x: float, y: float, yaw: float) -> None:
        ctx = self.ctx
        if phase == "start" or oid not in self._drag_start:
            self._drag_start[oid] = (x, y, yaw)
            ctx.dragging = oid
            self.drag_limiter.reset()
            self.drag_limiter.ready()
            if phase == "start":
                ctx.focus("drag")
                self.session.move_obstacle(oid, 0.0, 0.0, 0.0, "start")
                return
        x0, y0, yaw0 = self._drag_start[oid]
        dyaw = math.atan2(math.sin(yaw - yaw0), math.cos(yaw - yaw0))
        out = self.session.move_obstacle(oid, x - x0, y - y0, dyaw, "end" if phase == "end" else "update")
        if phase == "end":
            self._drag_start.pop(oid, None)
            g.wxyz = geo.yaw_wxyz(yaw)  # keep only the yaw of whatever the ring did
            if not out.ok:
                ctx.dragging = None
                ctx.message("! **Move refused** – " + "; ".join(md_text(e) for e in out.errors))
                self._mark("scenario", "time")
                return
            gen = self.replanner.request(self.session.scenario)  # the full plan replaces the steps
            self._drag_end_at[gen] = time.perf_counter()
            ctx.dragging = None
            ctx.message(f"✓ moved {md_text(oid)}")
            ctx.select(oid)
        elif out.ok:
            if self.replanner.can_follow:
                self.replanner.follow(self.session.scenario)  # one cheap step per pointer event
            elif self.drag_limiter.ready():
                self.replanner.request(self.session.scenario)

    def _on_plan_state(self, _state: PlanState) -> None:
        self._mark("plan")


def working_copy(initial: LibraryItem, room: RoomSeat | None) -> DesignSession:
    """A tab's working copy: the library's ``initial`` scenario, or the room's, whose weights alone can change."""
    if room is None:
        return DesignSession(initial.scenario, (initial.id, initial.revision, initial.builtin))
    session = DesignSession(room.scenario, None)
    session.fix_all_but_weights(FIXED_SCENARIO)
    return session


def coalesce_pointer_updates(items: Sequence[tuple[Any, ...]]) -> list[tuple[Any, ...]]:
    """Gizmo events ``(oid, gizmo, phase, x, y, yaw)`` with each run of "update"s of one obstacle cut
    to its newest: a drag's pose is absolute (relative to its start), so only the newest counts;
    "start" and "end" events are all kept, in order."""
    out: list[tuple[Any, ...]] = []
    for item in items:
        if out and item[2] == "update" and out[-1][2] == "update" and out[-1][0] == item[0]:
            out[-1] = item
        else:
            out.append(item)
    return out
