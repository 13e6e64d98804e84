"""The Sweep tab: plan a small grid over one or two values of the working copy, watch the decision
map fill in cell by cell, and load a cell's scenario (and its path) into the scene.

The sweep runs in a background thread (:class:`app.designer.sweeping.SweepRunner`, one per tab at a
time, cancellable); a figure thread draws the newest map (``planner.sweep_figures.decision_map``,
or ``sweep_curve`` for one axis) so that drawing never holds up planning or the scene.
"""

from __future__ import annotations

import io
import threading
from typing import Any

import numpy as np

from app.designer import geometry as geo
from app.designer.panels.base import Panel, PanelContext, set_value
from app.designer.sweeping import SweepBusyError, SweepJob, SweepRunner
from planner import Scenario, ScenarioError
from planner.sweep import CellRecord, SweepResult, axis_paths, cell_scenario, default_axis, validate_sweep

NONE = "(none: one axis)"
DEFAULT_COUNT = 5
MAX_COUNT = 9
"""Values per axis at most from the designer (9 × 9 = 81 cells)."""
CELL_PATH_COLOR = (170, 60, 210)
COLOUR_BY = {"obstacle hit (largest share of J1)": "dominant", "manoeuvre (which way the car goes)": "manoeuvre"}


def png_to_array(png: bytes) -> np.ndarray:
    """RGB uint8 pixels of a PNG (for ``gui.add_image``)."""
    from PIL import Image

    with Image.open(io.BytesIO(png)) as im:
        return np.asarray(im.convert("RGB"))


def sweep_figure(result: SweepResult, by: str) -> bytes:
    """The decision map of a two-axis sweep (colour by ``by``), the curve of a one-axis sweep."""
    from planner.sweep_figures import decision_map, sweep_curve

    return decision_map(result, by) if len(result.spec.axes) == 2 else sweep_curve(result)


def short_path(path: str) -> str:
    return path.replace("severity_table.", "C ").replace("obstacles.", "").replace(".severity", " C")


def cell_label(spec_paths: list[str], rec: CellRecord) -> str:
    where = ", ".join(f"{short_path(p)} = {v:.4g}" for p, v in zip(spec_paths, rec.values, strict=True))
    hit = "clear" if rec.dominant == "none" else f"hits {rec.dominant}"
    return f"{where} → {hit}, {rec.manoeuvre} (J1* {rec.J1_star:.3g})"


class SweepPanel(Panel):
    tab = "Sweep"

    def __init__(self, ctx: PanelContext, runner: SweepRunner | None = None) -> None:
        super().__init__(ctx)
        self.runner = runner or SweepRunner()
        self.job: SweepJob | None = None
        self.map_cells = 0
        """Cells in the map shown (tests wait on it)."""
        self._image: np.ndarray | None = None
        self._cells: dict[str, CellRecord] = {}
        self._scale = ["linear", "linear"]
        self._loaded: tuple[int, CellRecord] | None = None
        self._path_node: Any = None
        self._fig_wake = threading.Event()
        self._closed = False
        self._fig_thread = threading.Thread(target=self._figure_loop, name="designer-sweep-figure", daemon=True)
        self._fig_thread.start()

    # ------------------------------------------------------------------ widgets
    def build(self, gui: Any) -> None:
        paths = axis_paths(self.ctx.session.scenario)
        gui.add_markdown("**At which values does the car change its mind?** Plan one full plan per cell of "
                         "a small grid over one or two values of this scene; the map fills in as cells finish. "
                         "Then pick a cell to load it.")
        self.axis: list[Any] = []
        self.start: list[Any] = []
        self.stop: list[Any] = []
        self.count: list[Any] = []
        for i, initial in enumerate(self._initial_axes()):
            with gui.add_folder(f"Axis {i + 1}"):
                options = tuple(paths) if i == 0 else (NONE, *paths)
                self.axis.append(gui.add_dropdown("Value ", options, initial_value=initial))
                self.start.append(gui.add_number("from", 10.0, step=0.001))
                self.stop.append(gui.add_number("to", 200.0, step=0.001))
                self.count.append(gui.add_number("values", DEFAULT_COUNT, min=1, max=MAX_COUNT, step=1))
            self.axis[i].on_update(self._axis_cb(i))
            self._defaults(i)
        self.colour = gui.add_dropdown("Colour by", tuple(COLOUR_BY))
        self.run = gui.add_button("Start sweep")
        self.cancel = gui.add_button("Cancel", disabled=True)
        self.bar = gui.add_progress_bar(0.0, visible=False)
        self.status = gui.add_markdown("No sweep yet.")
        self.image = gui.add_image(np.full((4, 4, 3), 255, dtype=np.uint8), label="map", format="png",
                                   visible=False)
        self.cell = gui.add_dropdown("Cell", ("(no cells yet)",), disabled=True)
        self.load = gui.add_button("Load this cell into the scene", disabled=True)
        self.run.on_click(lambda _e: self.start_sweep())
        self.cancel.on_click(lambda _e: self.cancel_sweep())
        self.load.on_click(lambda _e: self.load_cell())
        self.colour.on_update(lambda _e: self._fig_wake.set())

    def _initial_axes(self) -> tuple[str, str]:
        """C of every pedestrian × C of the last pedestrian (case study 2), or what the scene has."""
        sc = self.ctx.session.scenario
        paths = axis_paths(sc)
        first = "severity_table.pedestrian" if "severity_table.pedestrian" in paths else paths[0]
        peds = [f"obstacles.{o.id}.severity" for o in sc.obstacles if o.kind.value == "pedestrian"]
        return first, (peds[-1] if peds else NONE)

    def _axis_cb(self, i: int) -> Any:
        def cb(_e: Any) -> None:
            if not self.ctx.quiet.active:
                self._defaults(i)

        return cb

    def _defaults(self, i: int) -> None:
        """Fill axis ``i``'s range with :func:`planner.sweep.default_axis` for its value."""
        path = str(self.axis[i].value)
        if path == NONE:
            return
        try:
            ax = default_axis(self.ctx.session.scenario, path, int(self.count[i].value))
        except ValueError:
            return
        self._scale[i] = ax.scale
        set_value(self.start[i], float(ax.start or 0.0))
        set_value(self.stop[i], float(ax.stop or 0.0))

    def spec_dict(self) -> dict[str, Any]:
        axes = []
        for i in range(2):
            path = str(self.axis[i].value)
            if path == NONE:
                continue
            axes.append({"path": path, "start": float(self.start[i].value), "stop": float(self.stop[i].value),
                         "count": max(1, min(MAX_COUNT, int(self.count[i].value))), "scale": self._scale[i]})
        return {"axes": axes}

    # ------------------------------------------------------------------ actions
    def start_sweep(self) -> SweepJob | None:
        """Start a sweep of the working copy with the axes shown (returns the job, or None if refused)."""
        ctx = self.ctx
        scenario = ctx.session.scenario
        try:
            spec = validate_sweep(scenario, self.spec_dict())
            job = self.runner.start(ctx, scenario, spec, "sweep", self._on_cell, self._on_end)
        except ScenarioError as err:
            self.status.content = "! **Sweep refused** – " + "; ".join(f"{p}: {m}" for p, m in err.problems)
            return None
        except SweepBusyError as err:
            self.status.content = f"! **Not started** – {err}"
            return None
        self.job = job
        self._cells = {}
        self.map_cells = 0
        self._loaded = None
        self.status.content = f"Sweep started: {spec.n_cells} cells of *{scenario.name}* …"
        self.cancel.disabled = False
        self.run.disabled = True
        self.bar.value = 0.0
        self.bar.visible = True
        ctx.mark("sweep")
        return job

    def cancel_sweep(self) -> None:
        if self.job is not None and self.job.running:
            self.job.cancel()
            self.status.content = "Cancelling …"

    def _on_cell(self, job: SweepJob) -> None:
        if job is self.job:
            self._fig_wake.set()
            self.ctx.mark("sweep")

    def _on_end(self, job: SweepJob) -> None:
        self._on_cell(job)

    def load_cell(self, label: str | None = None) -> bool:
        """Load the chosen finished cell's scenario into the working copy (undoable) and re-plan."""
        job = self.job
        label = str(self.cell.value) if label is None else label
        rec = self._cells.get(label)
        if job is None or rec is None:
            self.ctx.message("! pick a finished cell first")
            return False
        sc: Scenario = cell_scenario(job.scenario, job.spec, rec.values)
        new = sc.to_json_dict()

        def mutate(d: dict[str, Any]) -> None:
            d.clear()
            d.update(new)

        what = "sweep cell " + ", ".join(f"{short_path(a.path)} = {v:.4g}"
                                         for a, v in zip(job.spec.axes, rec.values, strict=True))
        out = self.ctx.session.edit(what, mutate)
        if out.ok:
            self._loaded = (self.ctx.session.version, rec)
        self.ctx.after_edit(out, f"loaded {what} (its sweep path in purple; re-planning)")
        self.ctx.mark("sweep")
        return out.ok

    # ------------------------------------------------------------------ drawing
    def _figure_loop(self) -> None:
        while not self._closed:
            if not self._fig_wake.wait(0.5):
                continue
            self._fig_wake.clear()
            job = self.job
            if job is None or self._closed:
                continue
            snap = job.snapshot()
            if not snap.cells:
                continue
            try:
                img = png_to_array(sweep_figure(snap, COLOUR_BY.get(str(self.colour.value), "dominant")))
            except Exception as err:  # a figure bug must not end the thread
                self.ctx.message(f"! sweep map failed: {type(err).__name__}: {err}")
                continue
            if job is self.job:
                self._image = img
                self.map_cells = len(snap.cells)
                self.ctx.mark("sweep")

    def render(self, dirty: set[str]) -> None:
        if "scenario" in dirty:
            self._refresh_axes()
            self._draw_cell_path()
        if "sweep" not in dirty:
            return
        job = self.job
        if job is None:
            return
        if self._image is not None:
            self.image.image = self._image
            self.image.visible = True
        with job.lock:
            cells = sorted(job.cells.values(), key=lambda r: r.index)
            p = job.progress
        paths = [a.path for a in job.spec.axes]
        self._cells = {cell_label(paths, r): r for r in cells}
        if cells:
            labels = tuple(self._cells)
            current = str(self.cell.value)
            self.cell.options = labels
            if current in self._cells:
                set_value(self.cell, current)
            self.cell.disabled = False
            self.load.disabled = False
        total = job.spec.n_cells
        done = len(cells)
        self.bar.value = 100.0 * done / total
        if job.running:
            rate = f", {p.rate:.2f} cells/s, about {p.eta_s:.0f} s left" if p and p.eta_s is not None else ""
            self.status.content = f"Planning: **{done} / {total}** cells{rate}."
        else:
            self.bar.visible = False
            self.cancel.disabled = True
            self.run.disabled = False
            res = job.result
            if job.error:
                self.status.content = f"! **Sweep failed** after {done} cells – {job.error}"
            elif res is not None and res.cancelled:
                self.status.content = f"Cancelled: {done} of {total} cells planned (they stay on the map)."
            else:
                s = res.summary() if res is not None else {}
                bad = s.get("failed_checks", 0)
                self.status.content = (f"**Done:** {done} cells in {s.get('wall_s', 0.0):.1f} s"
                                       + (f"; {bad} fail a consistency check (red squares)" if bad else "")
                                       + ". Pick a cell below to load it.")
        self._draw_cell_path()

    def _refresh_axes(self) -> None:
        paths = tuple(axis_paths(self.ctx.session.scenario))
        initial = self._initial_axes()
        for i, h in enumerate(self.axis):
            options = paths if i == 0 else (NONE, *paths)
            if tuple(h.options) == options:
                continue
            value = str(h.value)
            with self.ctx.quiet():
                h.options = options
                set_value(h, value if value in options else initial[i])
            if value not in options:  # e.g. another scene was loaded: its own defaults
                self._defaults(i)

    def _draw_cell_path(self) -> None:
        loaded = self._loaded
        show = loaded is not None and loaded[0] == self.ctx.session.version
        if not show:
            if self._path_node is not None:
                self._path_node.visible = False
            return
        assert loaded is not None
        rec = loaded[1]
        v, f = geo.ribbon(np.asarray(rec.path_x), np.asarray(rec.path_y), 0.5, 0.13)
        if self._path_node is None:
            self._path_node = self.ctx.client.scene.add_mesh_simple(
                "/sweep/cell_path", v, f, color=CELL_PATH_COLOR, opacity=0.8, side="double", cast_shadow=False,
                receive_shadow=False)
        else:
            self._path_node.vertices, self._path_node.faces = v, f
            self._path_node.visible = True

    def close(self) -> None:
        self._closed = True
        self._fig_wake.set()
        if self.job is not None:
            self.job.cancel()
