"""The Compare tab: "what would the car do under another setting?".

B is the working copy (A) under a preset (Table 1's settings), with one obstacle's C changed, or a
library scenario.  B is planned through the context's planner seam (warm from A's plan when both
have the same obstacles), drawn in the scene in orange beside A's chosen path, and the two are set
side by side in :func:`planner.studies.compare.comparison_table` (J1*, J2, each obstacle's share, peak cs
and clearance, and B - A).

"Total vs worst-off" is a one-click pair: the working copy under both principles (whose harm counts,
``Scenario.principle``), the plan shown reused for its own principle; both paths are drawn, each in
a colour of its own, and the table sets them side by side.
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.designer import geometry as geo
from app.designer.panels.base import Panel, PanelContext, set_value
from app.designer.panels.results import swatch
from app.designer.text import html_text, md_text
from planner import PlanResult, Scenario, ScenarioError, plan
from planner.model.presets import SEVERITY_PRESETS
from planner.studies.compare import Row, comparison_table, variant

B_COLOR = geo.PATH_PAIR_COLORS[0]
OBSTACLE_C = "one obstacle's C (below)"
LIBRARY = "library: "
PRESET = "preset: "
OK_STATUSES = ("optimal", "acceptable", "best_effort")
PAIR_COLORS = {"total": geo.PATH_PAIR_COLORS[1], "worst_off": B_COLOR}
"""The total vs worst-off pair's paths: total dark wine, worst-off orange, as B (``geo.PATH_PAIR_COLORS``)."""
PAIR_NAMES = {"total": "total (everyone's harm counts)", "worst_off": "worst-off (spare the one hurt most)"}
PAIR_HEADS = ("total", "worst-off", "worst-off − total")
PAIR_BUTTON = "Compare: total vs worst-off"


@dataclass(frozen=True)
class Ask:
    """One comparison to plan: A and B (each with its plan when one is at hand, else planned),
    B's warm start, their names, and whether A's path is drawn too (the principle pair)."""

    a: Scenario
    ra: PlanResult | None
    name_a: str
    b: Scenario
    rb: PlanResult | None
    warm_b: PlanResult | None
    name_b: str
    pair: bool = False


@dataclass(frozen=True)
class Shown:
    """The newest comparison's plans and names (``pair``: the total vs worst-off pair)."""

    name_a: str
    ra: PlanResult
    name_b: str
    rb: PlanResult
    pair: bool


def _fmt(v: float | str | None) -> str:
    """A table cell's value as markdown (a string value is text)."""
    if v is None:
        return ""
    return md_text(v) if isinstance(v, str) else f"{v:.4g}"


EXPERT_ROWS = ("J2 (steering effort", "J1_worst of", "worst-off obstacle of", ": peak cs", ": minimum clearance")
"""Rows the Compare table shows only with the expert switch on (and J1_worst's when a side is worst-off)."""
SIGNIFICANT = 1e-6
"""A difference smaller than this share of the larger value (or 1e-9) is the solver's rounding: not bold."""


def _plain(r: Row) -> Row:
    """A row in the units people read: shares in %, angles in degrees."""
    if r.metric.endswith(": share of J1"):
        k, unit = 100.0, "%"
    elif r.unit == "rad":
        k, unit = 180.0 / math.pi, "°"
    else:
        return r
    a, b = (v * k if isinstance(v, float) else v for v in (r.a, r.b))
    return Row(r.metric, unit, a, b, None if r.diff is None else r.diff * k, r.obstacle)


def _significant(r: Row) -> bool:
    if not isinstance(r.diff, float) or r.diff == 0.0:
        return False
    size = max(abs(v) for v in (r.a, r.b) if isinstance(v, float))
    return abs(r.diff) > max(1e-9, SIGNIFICANT * size)


def _wanted(r: Row, expert: bool, worst_off: bool) -> bool:
    """Whether a row goes into the table: every row for an expert; else not the expert's rows, nor
    the principle's when both sides share it."""
    if expert:
        return True
    if r.metric.startswith("principle") and r.a == r.b:
        return False
    if worst_off and (r.metric.startswith("J1_worst") or r.metric.startswith("worst-off obstacle")):
        return True
    return not any(key in r.metric for key in EXPERT_ROWS)


def table_markdown(rows: list[Row], heads: tuple[str, str, str] = ("A (working copy)", "B", "B − A"),
                   names: dict[str, str] | None = None, expert: bool = True) -> str:
    """The rows as a markdown table; obstacles untouched in both plans are summed up in one line.
    ``names``: the obstacles' names by id (:attr:`planner.Obstacle.display_name`); ids where missing.
    Without ``expert`` only the rows people read (:func:`_wanted`); shares are in %, angles in degrees,
    and only differences beyond rounding are bold."""
    named = names or {}

    def name(oid: str) -> str:
        return named.get(oid, oid)

    shown: list[Row] = []
    quiet: set[str] = set()
    by_obstacle: dict[str, list[Row]] = {}
    for r in rows:
        if r.obstacle is None:
            shown.append(r)
        else:
            by_obstacle.setdefault(r.obstacle, []).append(r)
    for oid, rs in by_obstacle.items():
        vals = {r.metric.split(": ", 1)[1]: r for r in rs}
        c, share, peak, gap = (vals.get(k) for k in ("C", "share of J1", "peak cs", "minimum clearance"))
        matters = (c is not None and c.diff not in (None, 0.0)) or any(
            r is not None and isinstance(r.a, float) and isinstance(r.b, float) and (r.a > 0 or r.b > 0)
            for r in (share, peak)) or (gap is not None and any(isinstance(x, float) and x < 2.0
                                                               for x in (gap.a, gap.b)))
        if matters or any(isinstance(r.a, str) or isinstance(r.b, str) for r in rs):
            shown += rs
        else:
            quiet.add(oid)
    worst_off = any(r.metric.startswith("principle") and "worst_off" in (r.a, r.b) for r in rows)
    lines = ["| | " + " | ".join(heads) + " |", "|---|---:|---:|---:|"]
    for r in (_plain(r) for r in shown if _wanted(r, expert, worst_off)):
        unit = f" [{r.unit}]" if r.unit else ""
        diff = _fmt(r.diff)
        if _significant(r):
            diff = f"**{diff}**"
        metric = r.metric if r.obstacle is None else f"{name(r.obstacle)}: {r.metric.split(': ', 1)[1]}"
        a, b = (name(v) if r.metric.startswith("worst-off obstacle") and isinstance(v, str) else v
                for v in (r.a, r.b))
        cells = [md_text(f"{metric}{unit}"), _fmt(a), _fmt(b), diff]  # md_text escapes | (e.g. |steering angle|)
        lines.append("| " + " | ".join(cells) + " |")
    out = "\n".join(lines)
    if quiet:
        listed = ", ".join(md_text(name(q)) for q in sorted(quiet))
        out += f"\n\n<small>Not touched and more than 2 m away in both plans: {listed}.</small>"
    if not expert:
        out += "\n\n<small>The expert switch (Results tab) shows every row: J2, peaks and clearances.</small>"
    return out


def obstacle_choices(scenario: Scenario) -> tuple[str, ...]:
    """The obstacles as a dropdown lists them: "label (id)", or the id alone without a label."""
    return tuple(f"{o.label} ({o.id})" if o.label else o.id for o in scenario.obstacles) or ("(no obstacles)",)


def chosen_obstacle(option: str) -> str:
    """The id of the obstacle :func:`obstacle_choices` listed as ``option``."""
    return option.rsplit(" (", 1)[1][:-1] if option.endswith(")") and " (" in option else option


class ComparePanel(Panel):
    tab = "Compare"

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        self.rows: list[Row] | None = None
        """The table of the newest comparison (None before one)."""
        self.shown: Shown | None = None
        """The newest comparison's two plans (None before one)."""
        self.done = threading.Event()
        """Set when the newest comparison has ended (tests wait on it)."""
        self._seq = 0
        self._version = -1
        self._error: str | None = None
        self._node: Any = None
        self._label: Any = None
        self._a_node: Any = None
        self._a_label: Any = None

    def build(self, gui: Any) -> None:
        gui.add_markdown("**Compare with …** another setting of this scene: both paths in the scene, "
                         "and what changes in numbers.")
        self.pair = gui.add_button(PAIR_BUTTON, hint="This scene planned twice: everyone's harm counts (total) "
                                   "and spare the one hurt most (worst-off)")
        self.choice = gui.add_dropdown("Compare with", self._choices())
        self.obstacle = gui.add_dropdown("Obstacle", obstacle_choices(self.ctx.session.scenario))
        self.c = gui.add_number("its C in B", 200.0, min=0.0, max=10000.0, step=1.0)
        self.go = gui.add_button("Compare")
        self.clear = gui.add_button("Clear comparison", disabled=True)
        self.legend = gui.add_html(" ")
        self.table = gui.add_markdown("No comparison yet.")
        self.pair.on_click(lambda _e: self.compare_principles())
        self.go.on_click(lambda _e: self.compare())
        self.clear.on_click(lambda _e: self.clear_comparison())

    def _choices(self) -> tuple[str, ...]:
        out = [PRESET + name for name in SEVERITY_PRESETS] + [OBSTACLE_C]
        try:
            out += [f"{LIBRARY}{e.id} (r{e.revision}): {e.name}"[:80] for e in self.ctx.library.list_entries()]
        except Exception:  # noqa: BLE001 - the library is optional here
            pass
        return tuple(out)

    def _refresh_choices(self) -> None:
        """List the library's newest revisions (others may have saved meanwhile), keeping the choice."""
        value, choices = str(self.choice.value), self._choices()
        if tuple(self.choice.options) != choices:
            self.choice.options = choices
            if value in choices:
                set_value(self.choice, value)

    def _variant(self, a: Scenario, choice: str) -> tuple[str, Scenario, bool]:
        """(B's name, B, whether B has A's obstacles)."""
        if choice.startswith(PRESET):
            name = choice.removeprefix(PRESET)
            return name.replace("_", " "), variant(a, severity_table=name), True
        if choice == OBSTACLE_C:
            oid, c = chosen_obstacle(str(self.obstacle.value)), float(self.c.value)
            return f"{a.obstacle(oid).display_name} C = {c:g}", variant(a, severity={oid: c}), True
        sid = choice.removeprefix(LIBRARY).split(" (r", 1)[0]
        rev = int(choice.split(" (r", 1)[1].split(")", 1)[0])
        item = self.ctx.library.get(sid, rev)
        return f"{sid} r{rev}", item.scenario, False

    def _shown_plan(self) -> PlanResult | None:
        """The working copy's plan, if it is the current one and usable."""
        state = self.ctx.replanner.state
        return state.result if state.current and state.result is not None and state.status in OK_STATUSES else None

    def compare(self, choice: str | None = None) -> bool:
        """Plan B for ``choice`` (default: the dropdown's) in the background; False if refused."""
        a = self.ctx.session.scenario
        try:
            name, b, same = self._variant(a, str(self.choice.value) if choice is None else choice)
        except (ScenarioError, KeyError, ValueError) as err:
            self.ctx.message(f"! **Cannot compare** – {md_text(err)}")
            return False
        ra = self._shown_plan()
        self._refresh_choices()
        return self._start(Ask(a, ra, "A", b, None, ra if same else None, name),
                           f"Planning B ({md_text(name)}) …")

    def compare_principles(self) -> bool:
        """Plan the working copy under both principles (total as A, worst-off as B) in the
        background, the plan shown standing for its own principle; False if refused."""
        w = self.ctx.session.scenario
        try:
            a, b = variant(w, principle="total"), variant(w, principle="worst_off")
        except ScenarioError as err:
            self.ctx.message(f"! **Cannot compare** – {md_text(err)}")
            return False
        shown = self._shown_plan()
        ra = shown if w.principle == "total" else None
        rb = shown if w.principle == "worst_off" else None
        # the other principle is planned afresh: a warm start under one principle is no start under the other
        return self._start(Ask(a, ra, PAIR_NAMES["total"], b, rb, None, PAIR_NAMES["worst_off"], pair=True),
                           "Planning this scene under both principles …")

    def _start(self, ask: Ask, note: str) -> bool:
        self.ctx.focus("compare")  # its two paths are the scene's now: a sweep's board goes away
        self._seq += 1
        self.done.clear()
        self.table.content = note
        threading.Thread(target=self._run, args=(self._seq, self.ctx.session.version, ask), daemon=True,
                         name="designer-compare").start()
        return True

    def _submit(self, sc: Scenario, previous: PlanResult | None) -> Future[PlanResult]:
        if self.ctx.submit is not None:
            return self.ctx.submit(sc, previous)
        fut: Future[PlanResult] = Future()
        fut.set_running_or_notify_cancel()
        try:
            fut.set_result(plan(sc, previous=previous))
        except Exception as err:  # noqa: BLE001 - reported like a failed submit
            fut.set_exception(err)
        return fut

    def _run(self, seq: int, version: int, ask: Ask) -> None:
        try:
            fa = self._submit(ask.a, None) if ask.ra is None else None
            fb = self._submit(ask.b, ask.warm_b) if ask.rb is None else None
            ra = fa.result() if fa is not None else ask.ra
            rb = fb.result() if fb is not None else ask.rb
            assert ra is not None and rb is not None
            rows = comparison_table(ask.a, ra, ask.b, rb)
        except Exception as err:  # noqa: BLE001 - shown in the panel
            if seq == self._seq:
                self._error = f"{type(err).__name__}: {err}"
                self.rows = None
                self.ctx.mark("compare")
                self.done.set()
            return
        if seq != self._seq:
            return  # a newer comparison was asked for meanwhile
        self._error = None
        self.rows, self._version = rows, version
        self.shown = Shown(ask.name_a, ra, ask.name_b, rb, ask.pair)
        self.ctx.mark("compare")
        self.done.set()

    def clear_comparison(self) -> None:
        self._seq += 1
        self.rows, self.shown, self._error = None, None, None
        self.done.set()
        self.ctx.mark("compare")

    # ------------------------------------------------------------------ drawing
    def render(self, dirty: set[str]) -> None:
        if "scenario" in dirty:
            options = obstacle_choices(self.ctx.session.scenario)
            if tuple(self.obstacle.options) != options:
                self.obstacle.options = options
        if not dirty & {"compare", "scenario", "expert"}:
            return
        if self._error is not None:
            self.table.content = f"! **Comparison failed** – {md_text(self._error)}"
        shown = self.shown
        if shown is None or self.rows is None:
            self.clear.disabled = shown is None
            self.legend.content = " "
            if self._error is None and "compare" in dirty:
                self.table.content = "No comparison yet."
            for n in (self._node, self._label, self._a_node, self._a_label):
                if n is not None:
                    n.visible = False
            return
        stale = self._version != self.ctx.session.version
        self.clear.disabled = False
        self.legend.content = self._legend_html(shown, stale)
        names = {o.id: o.display_name for o in self.ctx.session.scenario.obstacles}
        heads = PAIR_HEADS if shown.pair else ("A (working copy)", "B", "B − A")
        self.table.content = table_markdown(self.rows, heads, names, expert=self.ctx.expert)
        opacity = 0.35 if stale else 0.95
        b_anchor = "bottom-center"
        if shown.pair:
            a_anchor, b_anchor = self._apart(shown.ra, shown.rb)
            self._a_node, self._a_label = self._draw_path(
                ("/compare/a", "/compare/a_end"), self._a_node, self._a_label, shown.ra, PAIR_COLORS["total"],
                "total", opacity, (1.2, a_anchor))
            b_color, b_text = PAIR_COLORS["worst_off"], "worst-off"
        else:
            for n in (self._a_node, self._a_label):
                if n is not None:
                    n.visible = False
            b_color, b_text = B_COLOR, f"B: {shown.name_b}"
        self._node, self._label = self._draw_path(("/compare/level2", "/compare/end"), self._node, self._label,
                                                  shown.rb, b_color, b_text, opacity, (1.2, b_anchor))

    def _apart(self, ra: PlanResult, rb: PlanResult) -> tuple[str, str]:
        """The anchors of the pair's two end labels: the label of the path that ends further left
        (seen from the ego) reaches out to the left, the other to the right, so the two never overlap."""
        e = self.ctx.session.scenario.ego
        c, s = np.cos(e.heading), np.sin(e.heading)

        def left(r: PlanResult) -> float:
            x, y = r.level2.states[-1, :2]
            return float(-s * (x - e.position[0]) + c * (y - e.position[1]))

        return ("bottom-right", "bottom-left") if left(ra) > left(rb) else ("bottom-left", "bottom-right")

    def _legend_html(self, shown: Shown, stale: bool) -> str:
        again = "<br><i>The working copy has changed since: compare again.</i>" if stale else ""
        if shown.pair:
            return (f'<div style="font-size:0.85em">{swatch(PAIR_COLORS["total"])} {html_text(shown.name_a)} '
                    f"({html_text(shown.ra.status)})<br>{swatch(PAIR_COLORS['worst_off'])} "
                    f"{html_text(shown.name_b)} ({html_text(shown.rb.status)}){again}</div>")
        chosen = swatch(geo.LEVEL2_COLOR, geo.LEVEL2_OUTLINE_COLOR)
        return (f'<div style="font-size:0.85em">{chosen} A: the chosen path of the working copy'
                f"<br>{swatch(B_COLOR)} B: {html_text(shown.name_b)} ({html_text(shown.rb.status)}){again}</div>")

    def _draw_path(self, names: tuple[str, str], node: Any, label: Any, r: PlanResult, color: tuple[int, int, int],
                   text: str, opacity: float, place: tuple[float, Any]) -> tuple[Any, Any]:
        """The chosen path of ``r`` as a ribbon with ``text`` at its end (``place``: height [m] and
        the label's anchor; ``names``: the two nodes'; created once, then updated); returns (ribbon, label)."""
        name, label_name = names
        height, anchor = place
        l2 = r.level2.states
        v, f = geo.ribbon(np.asarray(l2[:, 0]), np.asarray(l2[:, 1]), 0.55, 0.12)
        end = (float(l2[-1, 0]), float(l2[-1, 1]), height)
        sc = self.ctx.client.scene
        if node is None:
            node = sc.add_mesh_simple(name, v, f, color=color, opacity=opacity, side="double", cast_shadow=False,
                                      receive_shadow=False)
            label = sc.add_label(label_name, text, position=end, anchor=anchor, font_screen_scale=0.8)
            return node, label
        node.vertices, node.faces, node.opacity, node.color, node.visible = v, f, opacity, color, True
        label.text, label.position, label.anchor, label.visible = text, end, anchor, True
        return node, label
