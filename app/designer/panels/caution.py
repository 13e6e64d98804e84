"""The price of caution, in the Results tab: J1 and J2 of the chosen path against ε (log axis).

ε is the only knob of the lexicographic problem that trades severity for smoothness (eq. 16:
level 2 may raise J1 by at most ε·J1* to steer less).  On request a one-axis sweep over ε (a few
log-spaced values from 1e-6 to 10 %, plus the scene's own ε) runs in the background
(:class:`app.designer.sweeping.SweepRunner`, sharing the tab's one sweep with the Sweep panel) and
fills a small uPlot; the scene's current ε is marked.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser.uplot

from app.designer.panels.base import Panel, PanelContext
from app.designer.sweeping import SweepBusyError, SweepJob, SweepRunner
from app.designer.text import md_problems, md_text
from planner import ScenarioError
from planner.studies.sweep_spec import validate_sweep

EPS_LO, EPS_HI = 1e-6, 0.1
DEFAULT_VALUES = 5


def epsilon_values(current: float, count: int = DEFAULT_VALUES) -> list[float]:
    """``count`` log-spaced values from 1e-6 to 0.1, and ``current`` (sorted, no near-duplicates)."""
    vals = [float(v) for v in np.geomspace(EPS_LO, EPS_HI, count)]
    if all(abs(np.log10(v) - np.log10(current)) > 0.05 for v in vals if current > 0):
        vals.append(float(current))
    return sorted(vals)


class CautionPanel(Panel):
    tab = "Results"

    def __init__(self, ctx: PanelContext, runner: SweepRunner | None = None) -> None:
        super().__init__(ctx)
        self.runner = runner or SweepRunner()
        self.job: SweepJob | None = None
        self.points = 0
        """ε values plotted (tests wait on it)."""

    def build(self, gui: Any) -> None:
        with gui.add_folder("The price of caution (ε)", expand_by_default=True):
            gui.add_markdown("How much severity (J1 above J1\\*) level 2 may spend for a smoother path "
                             "(less steering, J2), for ε from 10⁻⁶ to 10 % of J1\\*. One plan per ε, in the "
                             "background.")
            self.run = gui.add_button("Plan J1 and J2 against ε")
            self.note = gui.add_markdown(" ")
            x = np.array([EPS_LO, EPS_HI])
            z = np.zeros(2)
            series: tuple[viser.uplot.Series, ...] = (
                {"label": "ε"},
                {"label": "J1 (chosen path)", "stroke": "#d62728", "width": 2, "scale": "y"},
                {"label": "J1* (level 1)", "stroke": "#888", "width": 1, "dash": (4.0, 4.0), "scale": "y"},
                {"label": "J2 (steering)", "stroke": "#1f77b4", "width": 2, "scale": "j2"},
                {"label": "current ε", "stroke": "#000", "width": 0, "scale": "y",
                 "points": {"show": True, "size": 11, "fill": "#ffd700", "stroke": "#000"}},
            )
            self.plot = gui.add_uplot(
                (x, z, z, z, z), series, title="J1 and J2 against ε (log axis)",
                scales={"x": viser.uplot.Scale(time=False, distr=3, auto=True),
                        "y": viser.uplot.Scale(auto=True), "j2": viser.uplot.Scale(auto=True)},
                axes=({"label": "ε (× J1*)"}, {"scale": "y", "label": "J1 [C²m²/s]"},
                      {"scale": "j2", "side": 1, "label": "J2 [rad²s]", "grid": {"show": False}}),
                legend={"show": True, "live": False}, aspect=1.5, visible=False)
        self.run.on_click(lambda _e: self.start())

    def start(self, count: int = DEFAULT_VALUES) -> SweepJob | None:
        ctx = self.ctx
        scenario = ctx.session.scenario
        try:
            spec = validate_sweep(scenario, {"axes": [{"path": "epsilon",
                                                       "values": epsilon_values(scenario.epsilon, count)}]})
            job = self.runner.start(ctx, scenario, spec, "caution", self._on_cell, self._on_cell)
        except ScenarioError as err:
            self.note.content = "! " + md_problems(err.problems)
            return None
        except SweepBusyError as err:
            self.note.content = f"! **Not started** – {md_text(err)}"
            return None
        self.job = job
        self.points = 0
        self.run.disabled = True
        self.note.content = f"Planning {spec.n_cells} values of ε …"
        return job

    def close(self) -> None:
        if self.job is not None:
            self.job.cancel()  # a tab that leaves frees its sweep slot (the server runs few at once)

    def _on_cell(self, job: SweepJob) -> None:
        if job is self.job:
            self.ctx.mark("caution")

    def render(self, dirty: set[str]) -> None:
        job = self.job
        if job is None or not dirty & {"caution", "scenario"}:
            return
        axis = job.spec.axes[0]  # epsilon: a number per cell
        with job.lock:
            cells = sorted(job.cells.values(), key=lambda r: axis.coordinate(r.values[0]))
        current = self.ctx.session.scenario.epsilon
        planned_at = job.scenario.epsilon
        if cells:
            x = np.array([axis.coordinate(r.values[0]) for r in cells])
            mark = np.array([r.J1 if abs(xi - planned_at) <= 1e-12 * max(1.0, planned_at) else np.nan
                             for r, xi in zip(cells, x, strict=True)])
            self.plot.data = (x, np.array([r.J1 for r in cells]), np.array([r.J1_star for r in cells]),
                              np.array([r.J2 for r in cells]), mark)
            self.plot.visible = True
            self.points = len(cells)
        n = job.spec.n_cells
        if job.running:
            self.note.content = f"Planning: {len(cells)} / {n} values of ε …"
            return
        self.run.disabled = False
        if job.error:
            self.note.content = f"! **Failed** – {md_text(job.error)}"
            return
        moved = "" if current == planned_at else \
            f" The scene's ε is now {current:g}: plan again to mark it."
        self.note.content = (f"{len(cells)} values of ε planned; the gold dot is the scene's ε = {planned_at:g}. "
                             "Left: J1 rises by at most ε·J1\\* as ε grows; right: J2 falls." + moved)
