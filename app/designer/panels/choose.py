"""The Choose tab: pairs of planned paths, A and B, in the scene; the participant picks the less bad
one (or either), and at the end sees the severity values their choices imply beside the table
they would have typed.

The pairs come from a :class:`app.designer.choosing.ChoiceSource` (planned in this process, or a
room's); its calls take seconds, so they run on a thread of the panel's own, one at a time, and
the render thread draws what they left behind.  While the view is on (:attr:`ChoosePanel.active`)
the designer's own path, ego and heat-map are hidden; the "Show A and B" switch brings them back.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.designer import geometry as geo
from app.designer.choose_words import estimate_markdown, hurt, hurt_html, shares_html
from app.designer.choosing import ChoicePair, ChoicesClosed, ChoiceSource
from app.designer.panels.base import Panel, PanelContext, set_value
from app.designer.text import md_problems, md_text
from planner.choices.groups import resolve_groups, unit_severity_integrals
from planner.choices.model import Choice, Estimate
from planner.errors import ScenarioError

CHOOSE_TAB = "Choose"
PATH_COLOURS = {"a": geo.PATH_PAIR_COLORS[0], "b": geo.PATH_PAIR_COLORS[1]}
"""Orange and dark wine (``geo.PATH_PAIR_COLORS``): apart from each other and from every obstacle
kind's colour under the common colour blindnesses (tests/app/designer/test_palette.py)."""
PLANNING = "Planning the paths to choose between…"
INTRO = ("**Which path is less bad?** The car cannot avoid every collision. Each pair shows two paths "
         "it could take, **A** and **B**, in the scene. Pick the one you find less bad, or *Either*. "
         "At the end you see the severity values your choices imply, beside the Severity tab's.")
CHOOSE_FIXED = ("the scene is fixed while you choose between its paths: only the severity values C can change "
                "here (open the designer without ?choose= to edit the scene)")
PLAY_OPTIONS = ("play A", "play B", "play both", "pause")
SourceFactory = Callable[[Callable[[], bool]], ChoiceSource]
"""Makes the tab's source; its argument says whether the tab has closed (planning then stops)."""


def swatch(side: str) -> str:
    r, g, b = PATH_COLOURS[side]
    letter = "#000" if 0.299 * r + 0.587 * g + 0.114 * b > 128 else "#fff"  # dark on a light colour
    return (f'<span style="display:inline-block;width:1.6em;text-align:center;color:{letter};font-weight:bold;'
            f'background:rgb({r},{g},{b});border-radius:3px">{side.upper()}</span>')


@dataclass(frozen=True)
class PairView:
    """A pair as shown: the pair and, per side, whom its path hurts (HTML) and its shares (HTML)."""

    pair: ChoicePair
    hurts: dict[str, str]
    shares: dict[str, str]


class ChoosePanel(Panel):
    tab = CHOOSE_TAB
    starts_at_once = True
    """Whether the first pair is asked for as the tab is built (a room's waits for its phase)."""

    def __init__(self, ctx: PanelContext, make_source: SourceFactory, set_time: Callable[[float], None],
                 aside: Callable[[bool], None] = lambda _active: None, intro: str = "") -> None:
        """``set_time``: move the designer's time (its slider); ``aside(active)``: put the parts of
        the page that do not belong to choosing aside while :attr:`active` (the header's key)."""
        super().__init__(ctx)
        self.make_source = make_source
        self.set_time = set_time
        self.aside = aside
        self.intro = intro
        self.source: ChoiceSource | None = None
        self.view: PairView | None = None
        self.estimate: Estimate | None = None
        self.status = PLANNING
        self.fraction = 0.0
        self.focus = "both"
        self.answered = 0
        self._busy = False
        self._closed = False
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._nodes: dict[str, Any] = {}
        self._drawn: tuple[Any, ...] | None = None

    @property
    def active(self) -> bool:
        """Whether the scene shows A and B instead of the designer's own path and heat-map: until
        every pair is answered, unless the participant switched it off."""
        return self.estimate is None and bool(getattr(self, "on", None) is None or self.on.value)

    # ------------------------------------------------------------------ widgets
    def build(self, gui: Any) -> None:
        gui.add_markdown(INTRO + (f"\n\n{self.intro}" if self.intro else ""))
        self.state = gui.add_markdown(PLANNING)
        self.bar = gui.add_progress_bar(0.0, animated=True)
        self.line = gui.add_markdown(" ")
        self.paths = gui.add_html(" ")
        answers: tuple[tuple[Choice, str, str], ...] = (
            ("a", "A", "Path A is less bad"), ("b", "B", "Path B is less bad"),
            ("either", "Either", "I cannot choose between them"))
        self.buttons: dict[Choice, Any] = {c: gui.add_button(label, disabled=True, hint=hint)
                                           for c, label, hint in answers}
        self.numbers = gui.add_checkbox("Show numbers", False, hint="Each group's share of a path's harm, "
                                                                    "under the scenario's severity values")
        self.play = gui.add_button_group("Play", PLAY_OPTIONS, hint="Drive the car along path A, B or both")
        self.time = gui.add_slider("Time on both paths [s]", 0.0, self.ctx.session.scenario.horizon.duration,
                                   0.05, 0.0)
        self.on = gui.add_checkbox("Show A and B in the scene", True,
                                   hint="Off: the scene shows the designer's own path and heat-map again")
        self.result = gui.add_markdown(" ", visible=False)
        for choice, button in self.buttons.items():
            button.on_click(self._answer_cb(choice))
        self.numbers.on_update(lambda _e: self.ctx.mark("choose"))
        self.play.on_click(lambda e: self._play(str(e.target.value)))
        self.time.on_update(self._time_cb)
        self.on.on_update(lambda _e: self.ctx.mark("choose", "plan", "time", "reveal"))
        if self.starts_at_once:
            self._start(self._first)

    def _answer_cb(self, choice: Choice) -> Callable[[Any], None]:
        def cb(_e: Any) -> None:
            self.choose(choice)

        return cb

    def _time_cb(self, _e: Any) -> None:
        if not self.ctx.quiet.active:
            self.set_time(float(self.time.value))

    def _play(self, option: str) -> None:
        ctx = self.ctx
        if option == "pause":
            ctx.playing = False
        else:
            self.focus = option.removeprefix("play ").lower()
            self.set_time(0.0)
            ctx.playing = True
        ctx.mark("choose", "time")

    # ------------------------------------------------------------------ the source, off the callback pool
    def _start(self, job: Callable[[], None]) -> bool:
        """Run ``job`` on the panel's thread; False while another job runs (an answer clicked twice)."""
        with self._lock:
            if self._busy or self._closed:
                return False
            self._busy = True
            self._thread = threading.Thread(target=self._run, args=(job,), daemon=True,
                                            name=f"designer-choose-{self.ctx.client.client_id}")
            self._thread.start()
        self.ctx.mark("choose")
        return True

    def _run(self, job: Callable[[], None]) -> None:
        try:
            job()
        except ChoicesClosed:
            return
        except ScenarioError as err:
            self.status = f"! The questionnaire cannot be made: {md_problems(err.problems)}"
        except Exception as err:  # no trade in the scenario, the planner failed: say what
            self.status = f"! The questionnaire stopped: {md_text(str(err) or type(err).__name__)}"
        finally:
            with self._lock:
                self._busy = False
            self.ctx.mark("choose")

    def _progress(self, done: int, total: int) -> None:
        self.fraction = done / max(total, 1)
        self.status = f"{PLANNING} {done} of {total} plans"
        self.ctx.mark("choose")

    def _first(self) -> None:
        source = self.make_source(lambda: self._closed)
        self.source = source
        self._show(source.first_pair(self._progress))

    def choose(self, choice: Choice) -> bool:
        """Answer the pair shown with ``choice``; False if there is none to answer now."""
        view, source = self.view, self.source
        if view is None or source is None:
            return False

        def job() -> None:
            self.status = "Finding the next pair…"
            nxt = source.answer(view.pair.pair_id, choice)
            self.answered += 1
            if nxt is None:
                self.status = "Estimating your severity values…"
                self.ctx.mark("choose")
                self.estimate = source.estimate()
            self._show(nxt)

        return self._start(job)

    def _show(self, pair: ChoicePair | None) -> None:
        self.view = None if pair is None else self._describe(pair)
        if pair is not None:
            self.status = " "
        elif self.estimate is not None:
            self.status = f"✓ All {self.answered} pairs answered."
        else:
            self.status = "! This scenario offers no pair of paths to choose between."
        self.focus = "both"
        self.set_time(0.0)
        self.ctx.mark("choose", "time", "plan")

    def _describe(self, pair: ChoicePair) -> PairView:
        scenario = self.ctx.session.scenario
        assert self.source is not None
        grouping = self.source.grouping
        per = {s: unit_severity_integrals(scenario, getattr(pair, s).trajectory) for s in ("a", "b")}
        scale = max((v for p in per.values() for v in p.values()), default=0.0)
        hurts = {s: hurt_html(scenario, grouping, hurt(per[s], scale)) for s in per}
        shares = {s: shares_html(scenario, getattr(pair, s), grouping) for s in per}
        return PairView(pair, hurts, shares)

    # ------------------------------------------------------------------ drawing
    def render(self, dirty: set[str]) -> None:
        if dirty & {"choose", "scenario"}:
            self._widgets()
        if dirty & {"choose", "scenario"}:
            self._draw_paths()
        if dirty & {"choose", "time"}:
            self._place_egos()
            with self.ctx.quiet():
                set_value(self.time, self.ctx.t)

    def _widgets(self) -> None:
        view, busy = self.view, self._busy
        self.state.content = self.status
        self.bar.visible = busy
        self.bar.value = 100.0 * self.fraction if view is None and self.answered == 0 else 100.0
        for button in self.buttons.values():
            button.disabled = busy or view is None
            button.visible = self.estimate is None
        self.play.visible = self.time.visible = self.on.visible = self.numbers.visible = view is not None
        self.aside(self.active)
        if view is None:
            self.line.content = " "
            self.paths.content = " "
        else:
            p = view.pair
            self.line.content = f"**Pair {p.number} of {p.total}**"
            numbers = bool(self.numbers.value)
            rows = [f"<p style='margin:0.3em 0'>{swatch(s)} <b>Path {s.upper()}</b> {view.hurts[s]}."
                    + (f"<br><small>{view.shares[s]}</small>" if numbers else "") + "</p>" for s in ("a", "b")]
            self.paths.content = "<div style='line-height:1.45'>" + "".join(rows) + "</div>"
        self.result.visible = self.estimate is not None
        if self.estimate is not None and self.source is not None:
            self.result.content = estimate_markdown(self.ctx.session.scenario, self.source.grouping,
                                                    self.estimate, self._typed())

    def _typed(self) -> dict[str, float]:
        """The severity value per group that the Severity tab holds now (what one would have typed)."""
        assert self.source is not None
        try:
            return dict(resolve_groups(self.ctx.session.scenario, self.source.grouping.groups).stated)
        except ScenarioError:
            return dict(self.source.grouping.stated)

    def _draw_paths(self) -> None:
        view, shown = self.view, self.active
        key = (id(view), shown, self.focus)
        if key == self._drawn:
            return
        self._drawn = key
        if view is None or not shown:
            for node in self._nodes.values():
                node.visible = False
            return
        sc = self.ctx.client.scene
        for i, side in enumerate(("a", "b")):
            states = getattr(view.pair, side).trajectory.states
            v, f = geo.ribbon(states[:, 0], states[:, 1], 0.6, 0.13 + 0.01 * i)
            colour = PATH_COLOURS[side]
            faded = self.focus not in ("both", side)
            path = self._nodes.get(f"/choose/{side}/path")
            if path is None:
                path = self._nodes[f"/choose/{side}/path"] = sc.add_mesh_simple(
                    f"/choose/{side}/path", v, f, color=colour, side="double", cast_shadow=False,
                    receive_shadow=False)
            else:
                path.vertices, path.faces = v, f
            path.opacity = 0.3 if faded else 1.0
            path.visible = True
            end = states[-1]
            label = self._nodes.get(f"/choose/{side}/label")
            if label is None:
                label = self._nodes[f"/choose/{side}/label"] = sc.add_label(
                    f"/choose/{side}/label", side.upper(), position=(0.0, 0.0, 0.0), anchor="bottom-center",
                    font_screen_scale=1.4)
            label.position = (float(end[0]), float(end[1]), 0.8 + 1.2 * i)
            label.visible = True
        self._place_egos()

    def _place_egos(self) -> None:
        view = self.view
        if view is None or not self.active:
            return
        e = self.ctx.session.scenario.ego
        for side in ("a", "b"):
            tr = getattr(view.pair, side).trajectory
            t = min(max(self.ctx.t, float(tr.t[0])), float(tr.t[-1]))
            x, y = (float(np.interp(t, tr.t, tr.states[:, k])) for k in (0, 1))
            h = float(np.interp(t, tr.t, np.unwrap(tr.states[:, 2])))
            cx, cy = geo.body_center(x, y, h, e.wheelbase)
            ego = self._nodes.get(f"/choose/{side}/ego")
            if ego is None:
                ego = self._nodes[f"/choose/{side}/ego"] = self._add_ego(side, e.length, e.width)
            ego.position = (cx, cy, 0.75)
            ego.wxyz = geo.yaw_wxyz(h)
            ego.visible = self.focus in ("both", side)

    def _add_ego(self, side: str, length: float, width: float) -> Any:
        sc = self.ctx.client.scene
        node = sc.add_box(f"/choose/{side}/ego", color=PATH_COLOURS[side], dimensions=(length, width, 1.5),
                          opacity=0.9)
        height = 2.0 if side == "a" else 3.0  # both cars start in one place: their labels one above the other
        sc.add_label(f"/choose/{side}/ego/label", f"car on {side.upper()}", position=(0.0, 0.0, height),
                     anchor="bottom-center", font_screen_scale=0.9)
        return node

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        with self._lock:
            self._closed = True

    @property
    def threads(self) -> tuple[threading.Thread, ...]:
        return (self._thread,) if self._thread is not None else ()
