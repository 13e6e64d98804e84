"""The header (title, colour key, plan status, messages, heat-map legend) and the Results tab."""

from __future__ import annotations

from typing import Any

import numpy as np
import viser.uplot

from app.designer import geometry as geo
from app.designer.heatmap import ColourScale, legend_html
from app.designer.model import PlanState
from app.designer.panels.base import Panel, PanelContext
from app.designer.text import md_text
from planner import PlanResult
from planner.model.presets import ObstacleKind
from planner.result import principle_measures

J1_UNIT = "C²m²/s"
"""The unit of J1 and of one obstacle's term J1_i (eq. 12), as the Compare table writes it."""
LEVEL1_WORDS = {"total": "least total severity",
                "worst_off": "total severity of the path that spares the one hurt most"}
"""What J1* of level 1 is, per principle."""
MINIMISED = {"total": "the total J1 (everyone's harm counts)",
             "worst_off": "the worst-off term: the largest single obstacle's J1_i (spare the one hurt most)"}

PLOT_COLORS = ["#d62728", "#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2"]


def swatch(c: tuple[int, int, int], edge: tuple[int, int, int] | None = None) -> str:
    """A square of colour ``c`` (HTML); ``edge``: the colour of a path's edge, drawn as a wider border."""
    border = "1px solid #444" if edge is None else f"2px solid rgb({edge[0]},{edge[1]},{edge[2]})"
    return (f'<span style="display:inline-block;width:0.9em;height:0.9em;background:rgb({c[0]},{c[1]},{c[2]});'
            f'border:{border};vertical-align:middle"></span>')


def _swatch(c: tuple[int, int, int], text: str, edge: tuple[int, int, int] | None = None) -> str:
    """A :func:`swatch` and its ``text``, kept on one line."""
    return f'<span style="white-space:nowrap">{swatch(c, edge)} {text}</span>'


KEY_HTML = (
    '<div style="font-size:0.85em;line-height:1.5">'
    "The car (white) must react within 1–2 s; the planner finds the path whose collisions would do the "
    "least harm (<i>severity</i>), then the smoothest among those.<br>"
    "<b>Click</b> an obstacle to select and edit it; then <b>drag</b> its arrows to move it, its blue "
    "ring to turn it: the path follows while you drag and is re-planned in full when you let go.<br>"
    + " ".join([
        _swatch(geo.LEVEL2_COLOR, "chosen path", geo.LEVEL2_OUTLINE_COLOR),
        _swatch(geo.LEVEL1_COLOR, "least-severity path"),
        _swatch(geo.CANDIDATE_COLOR, "other starts (click)"),
        _swatch(geo.EGO_COLOR, "ego car"),
    ])
    + "<br>"
    + " ".join(_swatch(geo.KIND_COLORS[k.value], k.value.replace("_", " ")) for k in ObstacleKind)
    + "<br>Rings on the ground around an obstacle whose position is uncertain: where its centre may be "
    "(1 σ solid, 2 σ dashed) at a few times along its motion."
    + "</div>"
)

BADGES = {
    "optimal": "OPTIMAL", "acceptable": "ACCEPTABLE (solver tolerance)",
    "best_effort": "BEST EFFORT – the solver stopped early; the path is the best found, not proven optimal",
    "failed": "FAILED – no feasible path; nothing is drawn", "error": "ERROR", "busy": "RE-PLANNING…",
    "idle": "waiting",
}
PHASES = {
    "following": "FOLLOWING – one quick step from the last path while you drag; the full plan runs when you let go",
    "converged": "CONVERGED – the full plan of this layout",
}


DESCRIPTION_SHOWN = 200
"""Characters of a scenario's description shown under its name (the rest behind "…")."""


def scenario_title(name: str, description: str) -> str:
    """The scene's name in bold and its description under it (markdown; user text escaped)."""
    text = " ".join(description.split())
    if len(text) > DESCRIPTION_SHOWN:
        text = text[:DESCRIPTION_SHOWN].rsplit(" ", 1)[0] + " …"
    return f"**Scene: {md_text(name)}**" + (f"  \n{md_text(text)}" if text else "")


def phase_of(state: PlanState) -> str | None:
    """"following" or "converged" for the result shown, None without one."""
    if state.result is None:
        return None
    return str(state.result.info.get("phase", "converged"))


class HeaderPanel(Panel):
    """Above the tabs: what the page is, the colour key, the plan's status in one line, messages."""

    def build(self, gui: Any) -> None:
        gui.add_markdown("### csplan — least-harm paths when a crash may be unavoidable")
        self.scene_title = gui.add_markdown(" ")
        """The working copy's name and description: what this scene is about."""
        self.key = gui.add_html(KEY_HTML)
        self.status = gui.add_markdown("waiting")
        self.busy = gui.add_progress_bar(100.0, animated=True, visible=False)
        self.msg = gui.add_markdown(" ")
        self.legend = gui.add_html(legend_html(ColourScale(1.0, "", clips=False), 0.5, 0.0))
        self.ctx.message_fn = self._message
        self.ctx.legend_fn = self._legend

    def _legend(self, html: str) -> None:
        self.legend.content = html

    def _message(self, text: str) -> None:
        self.msg.content = text

    def render(self, dirty: set[str]) -> None:
        if "scenario" in dirty:
            title = scenario_title(self.ctx.session.scenario.name, self.ctx.session.scenario.description)
            if self.scene_title.content != title:
                self.scene_title.content = title
        if dirty & {"plan", "scenario"}:
            state = self.ctx.replanner.state
            self.busy.visible = state.status == "busy"
            phase = phase_of(state)
            short = BADGES[state.status].split(" – ")[0]
            if phase == "following" and state.current:
                short = "FOLLOWING your drag"
                if state.result is not None and state.result.info.get("path_moved") is False:
                    short += " – the path stays: the best path near it did not move"
            self.status.content = f"**Plan:** {short}"


def principle_lines(r: PlanResult, names: dict[str, str] | None = None) -> str:
    """Both principles' measures of both paths of ``r`` (whatever principle planned it) as markdown,
    and which one level 1 minimised; ``names`` the obstacles' names by id (:attr:`Obstacle.display_name`)."""
    names = names or {}
    minimised = "J1_worst" if r.principle == "worst_off" else "J1_total"
    head = {"J1_total": f"total J1 [{J1_UNIT}]", "J1_worst": f"worst-off term J1_i [{J1_UNIT}]"}
    head[minimised] = f"**{head[minimised]} (minimised)**"
    out = [f"**This plan minimised** {MINIMISED.get(r.principle, md_text(r.principle))}; both measures:", "",
           f"| path | {head['J1_total']} | {head['J1_worst']} | hurt most |", "|---|---:|---:|---|"]
    for name, j1, terms in (("least-severity (level 1)", r.J1_level1, r.terms_level1),
                            ("chosen (level 2)", r.J1_level2, r.terms_level2)):
        m = principle_measures(j1, terms)
        if not terms:  # a plan without its terms per obstacle (one of an older planner)
            out.append(f"| {name} | {m['J1_total']:.4g} | – | – |")
            continue
        who = m["worst_obstacle"]
        worst = md_text(names.get(who, who)) if who is not None else "nobody"
        out.append(f"| {name} | {m['J1_total']:.4g} | {m['J1_worst']:.4g} | {worst} |")
    return "\n".join(out)


class ResultsPanel(Panel):
    """Status in words, J1*, J2, timings, top contributors, and plots over time."""

    tab = "Results"

    def build(self, gui: Any) -> None:
        self.expert = gui.add_checkbox("Expert details", False,
                                       hint="Timings, J2 (the steering effort), ε and the rows near zero in Compare")

        def on_expert(_e: Any) -> None:
            self.ctx.expert = bool(self.expert.value)
            self.ctx.mark("expert")
        self.expert.on_update(on_expert)
        self.status = gui.add_markdown("waiting for the first plan…")
        self.candidate_info = gui.add_markdown("Click a faint grey path to see its J1.")
        xs = {"x": viser.uplot.Scale(time=False, auto=True)}
        lg: viser.uplot.Legend = {"show": True, "live": False}
        z = np.zeros(2)
        t = np.array([0.0, 1.0])
        self.plot_sev = gui.add_uplot((t, z), ({"label": "t [s]"}, {"label": "total"}),
                                      title="Severity cs_i(t) along the path [C·m/s]", scales=xs, legend=lg,
                                      aspect=1.4)
        self.plot_steer = gui.add_uplot(
            (t, z, z), ({"label": "t [s]"}, {"label": "steering δ [°]", "stroke": "#1f77b4", "width": 2},
                        {"label": "command [°]", "stroke": "#ff7f0e", "width": 1}),
            title="Steering angle [°]", scales=xs, legend=lg, aspect=1.6)
        self.plot_speed = gui.add_uplot(
            (t, z, z), ({"label": "t [s]"}, {"label": "chosen [m/s]", "stroke": "#00a0d0", "width": 2},
                        {"label": "least-severity [m/s]", "stroke": "#2828c8", "width": 1}),
            title="Velocity [m/s]", scales=xs, legend=lg, aspect=1.6)
        self.plot_accel = gui.add_uplot(
            (t, z, z), ({"label": "t [s]"}, {"label": "chosen [m/s²]", "stroke": "#00a0d0", "width": 2},
                        {"label": "least-severity [m/s²]", "stroke": "#2828c8", "width": 1}),
            title="Acceleration [m/s²]", scales=xs, legend=lg, aspect=1.6)
        self._plotted: int | None = None

    def show_candidate(self, index: int, cand: Any) -> None:
        self.candidate_info.content = (
            f"**Clicked candidate {index + 1}** – start *{md_text(cand.seed)}*: J1 = {cand.J1:.4g}, "
            f"{md_text(cand.status)}, {cand.iterations} iterations. {md_text(cand.message)}"
        )

    def render(self, dirty: set[str]) -> None:
        if not dirty & {"plan", "scenario", "latency", "expert"}:
            return
        scenario = self.ctx.session.scenario
        state = self.ctx.replanner.state
        r = state.result
        lines = [f"**Status:** {BADGES[state.status]}"]
        phase = phase_of(state)
        if phase is not None and state.status not in ("failed", "error"):
            lines.append(f"**Shown:** {PHASES.get(phase, phase)}")
        if state.message and state.status not in ("optimal",):
            lines.append(f"<small>{md_text(state.message)}</small>")
        if r is not None and state.status not in ("failed", "error"):
            if not state.current:
                lines.append("*The path shown (faded) belongs to an earlier edit.*")
            lines.append(j1_line(r, scenario.epsilon, self.ctx.expert))
            names = {o.id: o.display_name for o in scenario.obstacles}
            lines.append(principle_lines(r, names))
            if self.ctx.expert:
                lines.append(timing_line(r.timing, state.solve_wall_s))
            top = [c for c in r.top_contributors(5) if c[2] >= 0.005]
            if top:
                lines.append("**Top severity contributors** (share of J1, peak cs):")
                lines += [f"- {md_text(names.get(oid, oid))}: {share * 100:.0f} %, peak {peak:.3g}"
                          for oid, peak, share in top]
            else:
                lines.append("No obstacle is hit: J1 = 0.")
        lat = sorted(self.ctx.latencies)
        if lat and self.ctx.expert:
            lines.append(f"<small>drag end → new path drawn: last {self.ctx.latencies[-1] * 1000:.0f} ms, "
                         f"median {lat[len(lat) // 2] * 1000:.0f} ms ({len(lat)} drags)</small>")
        dropped = f" · stale results dropped: {state.discarded}" if self.ctx.expert else ""
        lines.append(f"<small>plan #{state.generation}{dropped}</small>")  # which plan this is, for every eye
        self.status.content = "\n\n".join(lines)
        if r is not None and state.status not in ("failed", "error") and self._plotted != id(r):
            self._plotted = id(r)
            self._plots(r)

    def _plots(self, r: PlanResult) -> None:
        sev = r.severity
        ids = [k for k, _p, _s in r.top_contributors(6)]
        t = np.asarray(sev.t, dtype=float)
        series: list[viser.uplot.Series] = [{"label": "t [s]"}, {"label": "total", "stroke": "#000", "width": 2}]
        data = [t, np.asarray(sev.total, dtype=float)]
        names = {o.id: o.display_name for o in self.ctx.session.scenario.obstacles}
        for i, k in enumerate(ids):
            series.append({"label": names.get(k, k), "stroke": PLOT_COLORS[i % len(PLOT_COLORS)], "width": 1.5})
            data.append(np.asarray(sev.by_obstacle[k], dtype=float))
        self.plot_sev.series = tuple(series)
        self.plot_sev.data = tuple(data)
        l2, l1 = r.level2, r.level1
        self.plot_steer.data = (l2.t, np.degrees(l2.states[:, 4]),
                                np.degrees(np.r_[l2.controls[:, 1], l2.controls[-1, 1]]))
        self.plot_speed.data = (l2.t, l2.states[:, 3], l1.states[:, 3])
        self.plot_accel.data = (l2.t[:-1], l2.controls[:, 0], l1.controls[:, 0])


def j1_line(r: PlanResult, epsilon: float, expert: bool) -> str:
    """J1* and the chosen path's J1 with their unit, said once in words; with ``expert``, J2 and ε too."""
    level1 = LEVEL1_WORDS.get(r.principle, LEVEL1_WORDS["total"])
    line = (f"**J1\\*** = {r.J1_level1:.4g} {J1_UNIT} ({level1}, level 1) · **J1** = {r.J1_level2:.4g} "
            f"{J1_UNIT} (the chosen path). <small>J1 adds up, over the seconds of the plan, the square of "
            "each obstacle's severity: its C times the closing speed, as far as the two meet.</small>")
    if expert:
        line += (f"  \n**J2** = {r.J2_level2:.4g} rad²s (steering effort of the chosen path, level 2), "
                 f"ε = {epsilon:.1e} (level 2 may raise J1 by ε·J1*)")
    return line


def timing_line(timing: dict[str, float], wall_s: float | None) -> str:
    """The plan's timing in words: its ``..._s`` entries in seconds, the others (counts, such as the
    global stage's reused paths) as counts, and the edit-to-result time of this tab."""
    parts = [f"{k.removesuffix('_s').replace('_', ' ')} {v:.2f} s" if k.endswith("_s") else
             f"{k.replace('_', ' ')} {v:.0f}" for k, v in timing.items() if k != "total_s"]
    return (f"**Timing:** solve {timing.get('total_s', float('nan')):.2f} s ({', '.join(parts)})"
            + (f"; edit → result {wall_s:.2f} s" if wall_s else ""))


def make_results(ctx: PanelContext) -> ResultsPanel:
    return ResultsPanel(ctx)
