"""The severity heat-map layer: a grid of eq. (6) summed over obstacles, coloured, with adaptive cells.

The values come from :func:`planner.formulation.evaluate.severity_field` (the planner's own numbers); this
module only chooses the grid, keeps its update time under a budget and makes the colour image.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from matplotlib import colormaps

from app.designer.text import html_text
from app.rooms.heatmap_scale import SCALE_UNITS, check_scale_top
from planner import Scenario
from planner.formulation.evaluate import severity_field
from planner.formulation.geometry import footprint_of
from planner.model.presets import SEVERITY_PRESETS

CELL_LEVELS = (0.2, 0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.6, 8.0)
"""Cell sizes [m] the adaptation moves between (a few fixed levels, so it does not jitter)."""

COLORMAP = "YlOrRd"
UNITS = SCALE_UNITS
"""cs_i = C_i · |v_rel| · f_i (eq. 6): a severity constant times a speed."""
MIN_TOP = 1e-6
"""The smallest top [C·m/s]: a view without any severity still divides by something."""

FieldFn = Callable[..., np.ndarray]


@dataclass(frozen=True)
class Bounds:
    """Axis-aligned ground rectangle [m]."""

    x0: float
    x1: float
    y0: float
    y1: float

    @property
    def area(self) -> float:
        return (self.x1 - self.x0) * (self.y1 - self.y0)

    @property
    def center(self) -> tuple[float, float]:
        return (self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2


def scene_bounds(scenario: Scenario, margin: float = 15.0) -> Bounds:
    """The ground the ego can reach within the horizon (plus ``margin``), clipped to the map if drawn."""
    ego = scenario.ego
    T = scenario.horizon.duration
    reach = (ego.speed + max(ego.accel_limits[1], 0.0) * T) * T + ego.length + margin
    ex, ey = ego.position
    b = Bounds(ex - reach, ex + reach, ey - reach, ey + reach)
    pts = [p for a in scenario.map.areas for p in a.polygon]
    if pts:
        xs, ys = zip(*pts, strict=True)
        b = Bounds(max(b.x0, min(xs)), min(b.x1, max(xs)), max(b.y0, min(ys)), min(b.y1, max(ys)))
        if b.x1 - b.x0 < 1 or b.y1 - b.y0 < 1:  # map elsewhere: fall back to the reach square
            b = Bounds(ex - reach, ex + reach, ey - reach, ey + reach)
    return b


ScaleMode = Literal["preset", "automatic", "custom"]


@dataclass(frozen=True)
class ScaleChoice:
    """Which top the colour scale has (:func:`colour_scale` computes it).

    * ``preset`` (the default: two views, or two people, compare): fixed by the severity preset;
    * ``automatic``: this view's maximum, so it changes with every edit and time step;
    * ``custom``: ``top`` [C·m/s], checked by :func:`app.rooms.heatmap_scale.check_scale_top`.

    ``by_room``: a workshop room's facilitator chose it, for every tab of the room.
    """

    mode: ScaleMode = "preset"
    top: float | None = None
    by_room: bool = False

    def __post_init__(self) -> None:
        if self.mode == "custom":
            object.__setattr__(self, "top", check_scale_top(self.top))
        elif self.top is not None:
            raise ValueError(f"a {self.mode} scale takes no top of its own")


def room_scale(heatmap_scale: float | None) -> ScaleChoice:
    """A room's shared scale: its facilitator's top, or (None) the severity preset's."""
    if heatmap_scale is None:
        return ScaleChoice("preset", by_room=True)
    return ScaleChoice("custom", heatmap_scale, by_room=True)


@dataclass(frozen=True)
class ColourScale:
    """The colour scale in force: ``top`` [C·m/s] has the top colour; ``words`` say which scale
    it is and why (plain text); ``clips``: values above ``top`` are drawn at the top colour."""

    top: float
    words: str
    clips: bool


def scenario_preset(scenario: Scenario) -> str:
    """The severity preset the scenario's table is: the one it differs from in the fewest kinds
    (a table edited kind by kind keeps its preset; ties go to the first preset)."""
    table = {k.value: c for k, c in scenario.severity_table.items()}

    def changed(name: str) -> int:
        return sum(1 for k, c in SEVERITY_PRESETS[name].items() if table.get(k) != c)

    return min(SEVERITY_PRESETS, key=changed)


def ego_top_speed(scenario: Scenario) -> float:
    """The fastest the ego can go within the horizon [m/s]: its speed plus its largest
    acceleration over the whole horizon (the speed its reach, :func:`scene_bounds`, assumes)."""
    ego = scenario.ego
    return ego.speed + max(ego.accel_limits[1], 0.0) * scenario.horizon.duration


def colour_scale(choice: ScaleChoice, scenario: Scenario, values: np.ndarray,
                 preset_from: Scenario | None = None) -> ColourScale:
    """The colour scale ``choice`` gives for ``values`` [C·m/s] of ``scenario``: the one rule.

    The preset is that of ``preset_from`` (default ``scenario``): the scene as loaded, so that
    weights edited since, a room's participants' above all, never move another tab's scale away.

    The preset's top is the ego at its top speed (:func:`ego_top_speed`) running into a standing
    obstacle of the preset's most severe kind (its largest C of any kind, not only of the kinds in
    the scene) with every disc of its footprint (each adds its term, as in the planner). It depends
    on the preset and the ego alone, never on the obstacles' C or where they are, so the colours of
    two edits stay comparable. Faster closings (oncoming traffic), obstacles standing together and
    a C above the preset's reach above it: they show the top colour.
    """
    room = "the room (facilitator)"
    if choice.mode == "automatic":
        top = float(np.max(values)) if np.size(values) else 0.0
        return ColourScale(max(top, MIN_TOP), f"colour scale: automatic: this view's maximum {top:.0f} {UNITS}; "
                           "it changes with every edit and time step, so two views cannot be compared", False)
    if choice.mode == "custom":
        assert choice.top is not None
        who = room if choice.by_room else "you (Scene tab)"
        return ColourScale(choice.top, f"colour scale: fixed by {who} at {choice.top:g} {UNITS}", True)
    name = scenario_preset(preset_from or scenario)
    c_max, speed = max(SEVERITY_PRESETS[name].values()), max(ego_top_speed(scenario), 1.0)
    top = max(c_max * speed * len(footprint_of(scenario.ego).offsets), MIN_TOP)
    how = f"fixed by {room} to the severity preset" if choice.by_room else "fixed by the severity preset"
    return ColourScale(top, f"colour scale: {how} '{name}': 0–{top:.0f} {UNITS} (the ego at its top speed, "
                       f"{speed:.1f} m/s, into the preset's most severe kind, C = {c_max:g})", True)


@dataclass
class HeatmapFrame:
    """One computed layer: ``values`` (ny, nx) [C·m/s] on cells of ``cell`` metres from ``bounds``' corner."""

    bounds: Bounds
    cell: float
    values: np.ndarray
    scale: ColourScale
    elapsed_s: float

    @property
    def vmax(self) -> float:
        """The value with the top colour [C·m/s]."""
        return self.scale.top

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape


class AdaptiveHeatmap:
    """Computes heat-map frames and adapts the cell size so one update stays under ``budget_s``.

    After each frame the measured time decides the next cell size: above the budget it coarsens
    (to the level the measured cost per cell predicts), below ``refine_below`` times the budget it
    refines one level.  ``field_fn`` and ``clock`` are injectable for tests.
    """

    def __init__(
        self,
        budget_s: float = 0.05,
        min_cell: float = 0.25,
        max_cell: float = 8.0,
        max_cells: int = 250_000,
        refine_below: float = 0.4,
        field_fn: FieldFn = severity_field,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.budget_s = budget_s
        self.levels = [c for c in CELL_LEVELS if min_cell <= c <= max_cell] or [min_cell]
        self.max_cells = max_cells
        self.refine_below = refine_below
        self._field = field_fn
        self._clock = clock
        self._level = self.levels.index(min(self.levels, key=lambda c: abs(c - 0.5)))

    @property
    def cell(self) -> float:
        return self.levels[self._level]

    def _grid(self, b: Bounds, cell: float) -> tuple[np.ndarray, np.ndarray]:
        nx = max(2, math.ceil((b.x1 - b.x0) / cell))
        ny = max(2, math.ceil((b.y1 - b.y0) / cell))
        xs = b.x0 + (np.arange(nx) + 0.5) * cell
        ys = b.y0 + (np.arange(ny) + 0.5) * cell
        return xs, ys

    def compute(
        self,
        scenario: Scenario,
        t: float,
        ego_speed: float | None = None,
        ego_heading: float | None = None,
        bounds: Bounds | None = None,
        scale: ScaleChoice = ScaleChoice(),
        preset_from: Scenario | None = None,
    ) -> HeatmapFrame:
        """Total severity at time ``t`` [s] for an ego at each cell centre moving with the given
        velocity, on the colour scale ``scale`` picks (a preset's: that of ``preset_from``)."""
        b = bounds or scene_bounds(scenario)
        while self._level < len(self.levels) - 1 and b.area / self.cell**2 > self.max_cells:
            self._level += 1
        cell = self.cell
        start = self._clock()
        xs, ys = self._grid(b, cell)
        values = np.asarray(
            self._field(scenario, t, xs[None, :], ys[:, None], ego_speed=ego_speed, ego_heading=ego_heading),
            dtype=float,
        )
        elapsed = self._clock() - start
        self._adapt(elapsed, values.size)
        bx = Bounds(b.x0, b.x0 + len(xs) * cell, b.y0, b.y0 + len(ys) * cell)
        return HeatmapFrame(bx, cell, values, colour_scale(scale, scenario, values, preset_from), elapsed)

    def _adapt(self, elapsed: float, cells: int) -> None:
        if elapsed > self.budget_s and self._level < len(self.levels) - 1:
            per_cell = elapsed / max(cells, 1)
            target_cells = 0.7 * self.budget_s / per_cell
            want = self.cell * math.sqrt(cells / max(target_cells, 1.0))
            i = self._level + 1
            while i < len(self.levels) - 1 and self.levels[i] < want:
                i += 1
            self._level = i
        elif elapsed < self.refine_below * self.budget_s and self._level > 0:
            # one level finer costs about (c / c')^2 as much; refine only if that still fits
            ratio = (self.cell / self.levels[self._level - 1]) ** 2
            if elapsed * ratio < 0.8 * self.budget_s:
                self._level -= 1


def colorize(values: np.ndarray, vmax: float, floor: float = 1e-3) -> np.ndarray:
    """RGBA uint8 image (ny, nx, 4) of ``values``: transparent below ``floor * vmax``, then
    the colour map with opacity rising to 0.85 at ``vmax``.  Row 0 is the *lowest* y: viser lays an
    image's first row along the -y edge of its plane (checked in the browser, top-down)."""
    v = np.clip(np.asarray(values, dtype=float) / vmax, 0.0, 1.0)
    rgba = colormaps[COLORMAP](v)
    alpha = np.where(v > floor, 0.25 + 0.6 * np.sqrt(v), 0.0)
    rgba[..., 3] = alpha
    return np.asarray((rgba * 255).round(), dtype=np.uint8)


TEXTURE_MAX_PIXELS = 700
"""The long side of the heat-map's texture at most [px].  Every participant's scene keeps its
texture (viser holds the array of each image node) and each heat-map pass PNG-encodes it, so its
size is memory per participant and time per pass: 700 px is 1.4 MB for the 0.5 m cells of
scenario 1 (k = 4); 1400 px would be 5.6 MB and three times the encoding time."""


def sharp_texture(rgba: np.ndarray, max_pixels: int = TEXTURE_MAX_PIXELS) -> np.ndarray:
    """Repeat each cell into a k x k block (k <= 8, the long side within ``max_pixels``) so the
    browser's texture smoothing blurs only the outer texel of a cell, not the cells into each other."""
    ny, nx = rgba.shape[:2]
    k = max(1, min(8, max_pixels // max(nx, ny)))
    return np.repeat(np.repeat(rgba, k, axis=0), k, axis=1)


def legend_html(scale: ColourScale, cell: float, t: float) -> str:
    """A colour bar with tick values and units, and which colour scale is in force (plain HTML, no
    external resources); a scale that clips marks its top "≥"."""
    cmap = colormaps[COLORMAP]
    stops = ", ".join(
        f"rgba({int(r * 255)},{int(g * 255)},{int(b * 255)},{0.25 + 0.6 * math.sqrt(s):.2f}) {s * 100:.0f}%"
        for s in np.linspace(0.0, 1.0, 9)
        for r, g, b, _ in [cmap(s)]
    )
    ticks = "".join(
        f'<span style="position:absolute;left:{p * 100:.0f}%;transform:translateX(-{p * 100:.0f}%)">'
        f"{'≥' if p == 1.0 and scale.clips else ''}{scale.top * p:.0f}</span>"
        for p in (0.0, 0.25, 0.5, 0.75, 1.0)
    )
    return (
        '<div style="font-size:0.8em;line-height:1.3">'
        "<b>Heat-map:</b> total collision severity Σ cs<sub>i</sub> (eq. 6) an ego at that spot would suffer "
        f"at t = {t:.1f} s, in {UNITS} (severity value × closing speed). Transparent = 0."
        '<div style="height:12px;margin-top:4px;border:1px solid #888;'
        f'background:linear-gradient(to right, {stops})"></div>'
        f'<div style="position:relative;height:1.2em">{ticks}</div>'
        + (f"<div><b>{html_text(scale.words)}</b></div>" if scale.words else "")
        + f"<span style='color:#666'>cells {cell:g} m × {cell:g} m</span></div>"
    )
