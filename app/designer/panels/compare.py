"""The Compare tab: "what would the car do under another setting?".

B is the working copy (A) under a preset (Table 1's settings), with one obstacle's C changed, or a
library scenario.  B is planned through the context's planner seam (warm from A's plan when both
have the same obstacles), drawn in the scene in orange beside A's chosen path, and the two are set
side by side in :func:`planner.studies.compare.comparison_table` (J1*, J2, each obstacle's share, peak cs
and clearance, and B - A).
"""

from __future__ import annotations

import threading
from concurrent.futures import Future
from typing import Any

import numpy as np

from app.designer import geometry as geo
from app.designer.panels.base import Panel, PanelContext, set_value
from app.designer.text import html_text, md_text
from planner import PlanResult, Scenario, ScenarioError, plan
from planner.model.presets import SEVERITY_PRESETS
from planner.studies.compare import Row, comparison_table, variant

B_COLOR = (255, 120, 0)
OBSTACLE_C = "one obstacle's C (below)"
LIBRARY = "library: "
PRESET = "preset: "
OK_STATUSES = ("optimal", "acceptable", "best_effort")


def _swatch(c: tuple[int, int, int]) -> str:
    return (f'<span style="display:inline-block;width:0.9em;height:0.9em;background:rgb({c[0]},{c[1]},{c[2]});'
            'border:1px solid #444;vertical-align:middle"></span>')


def _fmt(v: float | str | None) -> str:
    """A table cell's value as markdown (a string value is text)."""
    if v is None:
        return ""
    return md_text(v) if isinstance(v, str) else f"{v:.4g}"


def table_markdown(rows: list[Row]) -> str:
    """The rows as a markdown table; obstacles untouched in both plans are summed up in one line."""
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
    lines = ["| | A (working copy) | B | B − A |", "|---|---:|---:|---:|"]
    for r in shown:
        unit = f" [{r.unit}]" if r.unit else ""
        diff = _fmt(r.diff)
        if r.diff not in (None, 0.0):
            diff = f"**{diff}**"
        cells = [md_text(f"{r.metric}{unit}"), _fmt(r.a), _fmt(r.b), diff]  # md_text escapes | (e.g. |steering angle|)
        lines.append("| " + " | ".join(cells) + " |")
    out = "\n".join(lines)
    if quiet:
        names = ", ".join(md_text(q) for q in sorted(quiet))
        out += f"\n\n<small>Not touched and more than 2 m away in both plans: {names}.</small>"
    return out


class ComparePanel(Panel):
    tab = "Compare"

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        self.rows: list[Row] | None = None
        """The table of the newest comparison (None before one)."""
        self.b: tuple[str, Scenario, PlanResult] | None = None
        self.done = threading.Event()
        """Set when the newest comparison has ended (tests wait on it)."""
        self._seq = 0
        self._version = -1
        self._error: str | None = None
        self._node: Any = None
        self._label: Any = None

    def build(self, gui: Any) -> None:
        gui.add_markdown("**Compare with …** another setting of this scene: both paths in the scene, "
                         "and what changes in numbers.")
        self.choice = gui.add_dropdown("Compare with", self._choices())
        ids = tuple(o.id for o in self.ctx.session.scenario.obstacles) or ("(no obstacles)",)
        self.obstacle = gui.add_dropdown("Obstacle", ids)
        self.c = gui.add_number("its C in B", 200.0, min=0.0, max=10000.0, step=1.0)
        self.go = gui.add_button("Compare")
        self.clear = gui.add_button("Clear comparison", disabled=True)
        self.legend = gui.add_html(" ")
        self.table = gui.add_markdown("No comparison yet.")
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
            oid, c = str(self.obstacle.value), float(self.c.value)
            return f"{oid} C = {c:g}", variant(a, severity={oid: c}), True
        sid = choice.removeprefix(LIBRARY).split(" (r", 1)[0]
        rev = int(choice.split(" (r", 1)[1].split(")", 1)[0])
        item = self.ctx.library.get(sid, rev)
        return f"{sid} r{rev}", item.scenario, False

    def compare(self, choice: str | None = None) -> bool:
        """Plan B for ``choice`` (default: the dropdown's) in the background; False if refused."""
        ctx = self.ctx
        a = ctx.session.scenario
        version = ctx.session.version
        try:
            name, b, same = self._variant(a, str(self.choice.value) if choice is None else choice)
        except (ScenarioError, KeyError, ValueError) as err:
            ctx.message(f"! **Cannot compare** – {md_text(err)}")
            return False
        state = ctx.replanner.state
        ra = state.result if state.current and state.result is not None and state.status in OK_STATUSES else None
        self._seq += 1
        seq = self._seq
        self.done.clear()
        self.table.content = f"Planning B ({md_text(name)}) …"
        self._refresh_choices()
        threading.Thread(target=self._run, args=(seq, version, a, ra, name, b, same), daemon=True,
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

    def _run(self, seq: int, version: int, a: Scenario, ra: PlanResult | None, name: str, b: Scenario,
             same: bool) -> None:
        try:
            fa = self._submit(a, None) if ra is None else None
            fb = self._submit(b, ra if same else None)
            ra = fa.result() if fa is not None else ra
            rb = fb.result()
            assert ra is not None
            rows = comparison_table(a, ra, b, rb)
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
        self.rows, self.b, self._version = rows, (name, b, rb), version
        self.ctx.mark("compare")
        self.done.set()

    def clear_comparison(self) -> None:
        self._seq += 1
        self.rows, self.b, self._error = None, None, None
        self.done.set()
        self.ctx.mark("compare")

    # ------------------------------------------------------------------ drawing
    def render(self, dirty: set[str]) -> None:
        if "scenario" in dirty:
            ids = tuple(o.id for o in self.ctx.session.scenario.obstacles) or ("(no obstacles)",)
            if tuple(self.obstacle.options) != ids:
                self.obstacle.options = ids
        if not dirty & {"compare", "scenario"}:
            return
        if self._error is not None:
            self.table.content = f"! **Comparison failed** – {md_text(self._error)}"
        if self.b is None or self.rows is None:
            self.clear.disabled = self.b is None
            self.legend.content = " "
            if self._error is None and "compare" in dirty:
                self.table.content = "No comparison yet."
            for n in (self._node, self._label):
                if n is not None:
                    n.visible = False
            return
        name, _b, rb = self.b
        stale = self._version != self.ctx.session.version
        self.clear.disabled = False
        self.legend.content = (
            f'<div style="font-size:0.85em">{_swatch(geo.LEVEL2_COLOR)} A: the chosen path of the working copy'
            f"<br>{_swatch(B_COLOR)} B: {html_text(name)} ({html_text(rb.status)})"
            + ("<br><i>The working copy has changed since: compare again.</i>" if stale else "") + "</div>")
        self.table.content = table_markdown(self.rows)
        l2 = rb.level2.states
        v, f = geo.ribbon(np.asarray(l2[:, 0]), np.asarray(l2[:, 1]), 0.55, 0.12)
        sc = self.ctx.client.scene
        opacity = 0.35 if stale else 0.95
        if self._node is None:
            self._node = sc.add_mesh_simple("/compare/level2", v, f, color=B_COLOR, opacity=opacity, side="double",
                                            cast_shadow=False, receive_shadow=False)
            self._label = sc.add_label("/compare/end", f"B: {name}", position=(l2[-1, 0], l2[-1, 1], 1.2),
                                       anchor="bottom-center", font_screen_scale=0.8)
        else:
            self._node.vertices, self._node.faces, self._node.opacity = v, f, opacity
            self._node.visible = True
            self._label.text, self._label.position = f"B: {name}", (l2[-1, 0], l2[-1, 1], 1.2)
            self._label.visible = True
