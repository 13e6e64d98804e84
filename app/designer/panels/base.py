"""What every panel of the designer sees (:class:`PanelContext`) and is (:class:`Panel`).

A panel owns its widgets and scene nodes: it builds them once in :meth:`Panel.build` and keeps
them current in :meth:`Panel.render`, which the connection's render thread calls inside
``client.atomic()`` with the set of things that changed (``"scenario"``, ``"plan"``, ``"time"``,
``"selection"``).  Callbacks never draw: they edit the session through the context and mark what
changed.  New panels (Sweep, Compare, CommonRoad import) subclass :class:`Panel`, name their
``tab`` and are passed to :class:`app.designer.server.DesignerServer` as ``panels=[...]``.
"""

from __future__ import annotations

import queue
import secrets
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from app.designer.model import DesignSession, EditOutcome, Replanner
from app.designer.seams import PlanSubmitter, ScenarioLibrary
from app.designer.text import md_text
from planner import PlanResult, Scenario

if TYPE_CHECKING:
    import viser


def set_value(handle: Any, value: Any) -> None:
    """Assign a GUI handle's value (viser's typing marks the setter read-only on some handles)."""
    handle.value = value


class Quiet:
    """"The widgets are being filled from the model": per thread, so that the ``on_update`` that
    viser fires synchronously when this thread sets a value is ignored, while a participant's
    edit arriving on another thread of viser's pool meanwhile is not."""

    def __init__(self) -> None:
        self._local = threading.local()

    @property
    def active(self) -> bool:
        return bool(getattr(self._local, "depth", 0))

    @contextmanager
    def __call__(self) -> Iterator[None]:
        self._local.depth = getattr(self._local, "depth", 0) + 1
        try:
            yield
        finally:
            self._local.depth -= 1


class SessionPlans:
    """A :class:`PlanSubmitter` for one connection's own plans beside its working copy's (the
    Compare panel's): :meth:`close` cancels every solve it handed out that has not ended, so a tab
    that leaves takes its queued plans with it, and refuses new ones."""

    def __init__(self, submit: PlanSubmitter) -> None:
        self._submit = submit
        self._lock = threading.Lock()
        self._pending: set[Future[PlanResult]] = set()
        self._closed = False

    def __call__(self, scenario: Scenario, previous: PlanResult | None = None) -> Future[PlanResult]:
        if self._closed:
            raise RuntimeError("this designer tab has closed: it plans nothing more")
        fut = self._submit(scenario, previous)
        with self._lock:
            closed = self._closed
            if not closed:
                self._pending.add(fut)
        if closed:
            fut.cancel()
        else:
            fut.add_done_callback(self._ended)
        return fut

    def _ended(self, fut: Future[PlanResult]) -> None:
        with self._lock:
            self._pending.discard(fut)

    @property
    def pending(self) -> int:
        """Solves handed out that have not ended."""
        with self._lock:
            return len(self._pending)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            pending, self._pending = list(self._pending), set()
        for fut in pending:
            fut.cancel()


class PanelContext:
    """The participant's state and actions, shared by its panels."""

    def __init__(self, client: viser.ClientHandle, session: DesignSession, replanner: Replanner,
                 library: ScenarioLibrary, mark: Callable[..., None], submit: PlanSubmitter | None = None) -> None:
        self.client = client
        self.session = session
        self.replanner = replanner
        self.submit = submit
        """The planner seam for plans other than the working copy's (the Compare panel's B); None: none."""
        self.library = library
        self.owner_key = secrets.token_hex(16)
        """This tab's key: the scenarios it saves are its own, and it may save over them (nobody else,
        but with the facilitator's token). Never shown; gone with the tab."""
        self.mark = mark
        """``mark("scenario", "plan", ...)``: ask the render thread to redraw those things."""
        self.quiet = Quiet()
        self.t = 0.0
        """The time shown [s]."""
        self.selected: str | None = None
        self.dragging: str | None = None
        self.playing = False
        self.inputs: queue.Queue[tuple[Any, ...]] = queue.Queue()
        """Gizmo events in the order viser delivered them (handled on the input thread)."""
        self.latencies: list[float] = []
        """Seconds from a drag's end to its new path drawn (sent to the browser)."""
        self.message_fn: Callable[[str], None] = lambda _text: None
        self.expert = False
        """Show what only experts need: timings, J2, and table rows near zero (the Results tab's switch)."""
        self.focus_listeners: list[Callable[[str], None]] = []
        """Called with the part that takes the scene (:meth:`focus`)."""
        self.legend_fn: Callable[[str], None] = lambda _html: None
        """Show the heat-map's colour legend (HTML) in the header."""
        self.limits: Any = None
        """The service's input limits (``app.settings.Limits``: ``max_steps``, ``max_duration_s``,
        ``max_obstacles``, ``max_body_bytes``), or None outside the service (the planner's defaults)."""

    def focus(self, part: str) -> None:
        """Say which part now uses the scene ("street": a load; "drag": a drag, which keeps the
        camera where it is; "sweep", "compare"): the others put away what they drew beside the
        street (:attr:`focus_listeners`)."""
        for fn in list(self.focus_listeners):
            fn(part)

    def message(self, text: str) -> None:
        """One line under the title: what the last action did (markdown: user strings in it go
        through :func:`app.designer.text.md_text`)."""
        self.message_fn(text)

    def after_edit(self, out: EditOutcome, what: str) -> None:
        """Report an edit (``what``: plain text) and re-plan, or say why it was refused and restore the widgets."""
        if not out.ok:
            self.message("! **Not applied** – " + "; ".join(md_text(e) for e in out.errors))
            self.mark("scenario")
            return
        self.message(f"✓ {md_text(what)}")
        self.replanner.request(self.session.scenario)

    def select(self, oid: str | None) -> None:
        self.selected = oid
        self.mark("selection")


class Panel:
    """One part of the page: its widgets (in ``tab``; None = above the tabs) and scene nodes."""

    tab: str | None = None

    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx

    def build(self, gui: Any) -> None:
        """Create the widgets (called once, inside this panel's tab)."""

    def render(self, dirty: set[str]) -> None:
        """Bring widgets and nodes up to date with the session (render thread, inside atomic)."""

    def close(self) -> None:
        """The connection is gone: stop whatever this panel runs or waits for (its threads, its
        sweeps), so that nothing outlives the session."""

    @property
    def threads(self) -> tuple[threading.Thread, ...]:
        """The threads this panel runs for its whole life (they end after :meth:`close`)."""
        return ()


PanelFactory = Callable[[PanelContext], Panel]
