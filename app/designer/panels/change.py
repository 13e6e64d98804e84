"""The "What changed" line under the header, and the old path as a dashed line in the scene.

Every converged plan of an edit of the same scene is set beside the one shown before
(:mod:`app.designer.explain`), on a thread of the panel's own, so that the path is drawn first.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any

import numpy as np

from app.designer import explain
from app.designer import geometry as geo
from app.designer.panels.base import Panel, PanelContext
from app.designer.panels.results import phase_of
from app.designer.text import md_text
from planner import PlanResult, Scenario

GHOST_COLOR = (40, 40, 40)
"""The path before the edit: a dark dashed line (no colour of the palette's: it is only a trace)."""
GHOST_Z = 0.13
"""Height [m] of the dashed line: over the paths, so it shows where the new path runs over the old."""
RANGE_TIMEOUT_S = 120.0
"""The longest wait for one plan of the walk along an edited constant (the pool may be busy)."""
WALKS = threading.BoundedSemaphore(2)
"""Walks along an edited constant under way at once, over every tab of this process: a room's
edits come in bursts, and the walks' plans must leave the solve pool to everyone's own re-plans.
A tab that finds none free says what changed without the range."""
WALK_AFTER_S = 2.0
"""A walk starts only once the edit has stood this long (read, not followed at once by another):
an edit that is one of a quick run costs no plans."""
POLL_S = 0.1
"""How often a walk's wait for its plan looks whether a newer edit has made it useless."""
CHECKING = " *Checking how far that value may go …*"


class Superseded(Exception):
    """A newer edit came (or the tab closed) while a walk waited for its plan."""


class ChangePanel(Panel):
    """Above the tabs: what the last edit changed in the plan, and why, in plain words."""

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        self._seen: PlanResult | None = None
        self._shown: explain.Shown | None = None
        """The plan the next one is set beside (the worker thread's)."""
        self._todo: tuple[Scenario, PlanResult] | None = None
        self._walking: Scenario | None = None
        """The scenario whose constant is being walked (a job that only renames it does not stop the walk)."""
        self.explained = 0
        """Plans the worker has set beside the one before, or found nothing to say about (for tests)."""
        self._text = " "
        self._ghost: PlanResult | None = None
        self._ghost_node: Any = None
        self._drawn: tuple[str, PlanResult | None] | None = None
        self._wake = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="designer-change", daemon=True)
        self._thread.start()

    def build(self, gui: Any) -> None:
        self.line = gui.add_markdown(" ")

    @property
    def threads(self) -> tuple[threading.Thread, ...]:
        return (self._thread,)

    def close(self) -> None:
        with self._wake:
            self._closed = True
            self._wake.notify_all()

    # ------------------------------------------------------------------ render thread
    def render(self, dirty: set[str]) -> None:
        if "plan" in dirty:
            state = self.ctx.replanner.state
            r = state.result
            if r is not None and state.scenario is not None and state.current and r is not self._seen \
                    and phase_of(state) == "converged" and state.status not in ("failed", "error"):
                self._seen = r
                with self._wake:
                    self._todo = (state.scenario, r)
                    self._wake.notify_all()
        if dirty & {"change", "scenario"}:
            self._draw()

    def _draw(self) -> None:
        with self._wake:
            text, ghost = self._text, self._ghost
        if self._drawn == (text, ghost):
            return
        self._drawn = (text, ghost)
        self.line.content = text
        if ghost is None:
            if self._ghost_node is not None:
                self._ghost_node.visible = False
            return
        segs = ghost_points(ghost)
        if self._ghost_node is None:
            self._ghost_node = self.ctx.client.scene.add_line_segments("/plan/before", segs, GHOST_COLOR,
                                                                       thickness=0.12)
        else:
            self._ghost_node.points = segs
            self._ghost_node.visible = True

    # ------------------------------------------------------------------ worker thread
    def _say(self, text: str, ghost: PlanResult | None) -> None:
        with self._wake:
            self._text, self._ghost = text, ghost
        self.ctx.mark("change")

    def _next(self) -> tuple[Scenario, PlanResult] | None:
        with self._wake:
            while self._todo is None and not self._closed:
                self._wake.wait()
            job, self._todo = self._todo, None
            return None if self._closed else job

    def _run(self) -> None:
        while (job := self._next()) is not None:
            try:
                self._explain(*job)
            except Exception as err:  # an explanation that fails must not end the panel
                self._say(f"! could not say what changed ({md_text(f'{type(err).__name__}: {err}')})", None)
            self.explained += 1

    def _explain(self, scenario: Scenario, result: PlanResult) -> None:
        now = explain.shown(scenario, result)
        before, self._shown = self._shown, now
        if before is None or not explain.same_scene(before.scenario, scenario):
            self._say(" ", None)  # a first plan, or another scene: nothing to set it beside
            return
        if explain.same_problem(before.scenario, scenario):
            return  # renamed or relabelled only: the same problem, the same answer
        sentence = "**What changed:** " + md_text(explain.change_sentence(before, now))
        moved = explain.path_shift(before.result, result) >= explain.MOVED_M
        self._say(sentence, before.result if moved else None)
        path = explain.edited_constant(before.scenario, scenario)
        if not moved and path is not None and self.ctx.submit is not None:
            self._say_range(sentence, now, path)

    def _say_range(self, sentence: str, now: explain.Shown, path: str) -> None:
        """Add over which values of the edited constant the answer stays, if a walk is free (:data:`WALKS`)."""
        self._walking = now.scenario
        with self._wake:
            self._wake.wait_for(lambda: self._todo is not None or self._closed, timeout=WALK_AFTER_S)
        if self._superseded() or not WALKS.acquire(blocking=False):
            self._walking = None
            return
        tried: list[tuple[float, str]] = []
        try:
            self._say(sentence + CHECKING, None)
            tried = explain.walk(now, path, self._plan_near, self._superseded)
        except Superseded:
            pass
        except Exception:  # the pool is full, or a plan failed: what changed stands without the range
            tried = []
        finally:
            stale = self._superseded()  # (asked while the walked scenario is still known)
            self._walking = None
            WALKS.release()
        if not stale:  # else the next edit's line replaces this one
            self._say(sentence + (" " + md_text(explain.range_sentence(now, path, tried)) if tried else ""), None)

    def _superseded(self) -> bool:
        """The tab closed, or an edit of the problem came after the one being walked."""
        with self._wake:
            todo, walking, closed = self._todo, self._walking, self._closed
        if closed:
            return True
        return todo is not None and (walking is None or not explain.same_problem(walking, todo[0]))

    def _plan_near(self, scenario: Scenario, previous: PlanResult) -> PlanResult:
        """One plan of the walk; :class:`Superseded` (its solve cancelled) once a newer edit makes it useless."""
        assert self.ctx.submit is not None
        fut = self.ctx.submit(scenario, previous)
        deadline = time.monotonic() + RANGE_TIMEOUT_S
        while True:
            try:
                return fut.result(timeout=POLL_S)
            except FutureTimeout:
                if self._superseded():
                    fut.cancel()
                    raise Superseded from None
                if time.monotonic() > deadline:
                    fut.cancel()
                    raise


def ghost_points(result: PlanResult) -> np.ndarray:
    """The dashed line's segments along ``result``'s chosen path."""
    return geo.lift(geo.dashes(result.level2.states[:, :2], dash=1.2, gap=0.9), GHOST_Z)
