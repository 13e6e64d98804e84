"""The Sweep tab: plan a small grid over one or two values of the working copy, watch the decision
map fill in cell by cell, and click a cell to load its scenario (and its path) into the scene.

The sweep runs in a background thread (:class:`app.designer.sweeping.SweepRunner`, one per tab at a
time, cancellable); a figure thread draws the newest map (``planner.io.sweep_figures.decision_map``,
or ``sweep_curve`` for one axis) so that drawing never holds up planning or the scene.

A picture in viser's panel reports no click position, so the map is also drawn in the 3D scene as
a board of coloured squares beside the street (:class:`ClickableMap`: the same colours as the
picture, axis values and titles in words, a legend, the loaded cell framed; a click names the
square).  The picture stays in the tab for reading
(contours of J1*, the paper's cases); the "Cell" dropdown and its button are the keyboard path.
"""

from __future__ import annotations

import io
import math
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.designer import geometry as geo
from app.designer.panels.base import Panel, PanelContext, set_value
from app.designer.panels.scene import frame_camera
from app.designer.sweeping import SweepBusyError, SweepJob, SweepRunner
from app.designer.text import md_problems, md_text
from planner import Scenario, ScenarioError
from planner.studies.sweep_result import CellRecord, SweepResult
from planner.studies.sweep_spec import (
    SweepSpec,
    axis_label,
    axis_paths,
    cell_scenario,
    default_axis,
    path_label,
    validate_sweep,
    value_text,
)

NONE = "(none: one axis)"
DEFAULT_COUNT = 5
MAX_COUNT = 9
"""Values per axis at most from the designer (9 × 9 = 81 cells)."""
CELL_PATH_COLOR = (170, 60, 210)
COLOUR_BY = {"obstacle hit (largest share of J1)": "dominant", "manoeuvre (which way the car goes)": "manoeuvre"}


UNPLANNED = (222, 222, 222)
"""Colour of a square whose cell is not planned yet."""
BOARD_COLOR = (252, 252, 250)
PICK_COLOR = (15, 15, 15)
TILT = math.radians(40.0)
"""The board leans back so that it faces a camera looking 40° down (``geometry.frame_view``)."""
SQUARE_PX = 40
"""Texture pixels per cell (the browser smooths textures: big blocks stay sharp)."""
GAP_PX = 2
"""White pixels on each side of a square (the gaps show the grid)."""


def hex_rgb(colour: str) -> tuple[int, int, int]:
    h = colour.lstrip("#")
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)


def board_texture(colors: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The squares as an RGB image: cell (i, j) of ``colors`` (``np.ndindex`` order) in column i,
    row j counted from the image's first row (viser lays an image's first row along the -y edge)."""
    n0, n1 = shape
    img = np.empty((n1 * SQUARE_PX, n0 * SQUARE_PX, 3), dtype=np.uint8)
    img[:] = BOARD_COLOR
    for k, (i, j) in enumerate(np.ndindex(shape)):
        img[j * SQUARE_PX + GAP_PX:(j + 1) * SQUARE_PX - GAP_PX,
            i * SQUARE_PX + GAP_PX:(i + 1) * SQUARE_PX - GAP_PX] = colors[k]
    return img


def _swatch(rgb: tuple[int, int, int]) -> np.ndarray:
    return np.tile(np.array(rgb, dtype=np.uint8), (4, 4, 1))


def board_shape(spec: SweepSpec) -> tuple[int, int]:
    """Columns × rows of the board: axis 1's values across, axis 2's up (one row for one axis)."""
    shape = spec.shape
    return (shape[0], shape[1]) if len(shape) == 2 else (shape[0], 1)


@dataclass(frozen=True)
class BoardPose:
    """Where the clickable map stands: its local frame (x to the viewer's right, y up the board,
    z towards the viewer) in the world; the squares fill [0, columns·tile] × [0, rows·tile]."""

    position: tuple[float, float, float]
    rotation: np.ndarray
    """3 × 3: the local axes as columns, in world coordinates."""
    tile: float
    """Side of one cell [m]."""

    @property
    def wxyz(self) -> tuple[float, float, float, float]:
        import viser.transforms as vtf

        w, x, y, z = (float(v) for v in vtf.SO3.from_matrix(self.rotation).wxyz)
        return w, x, y, z

    def world(self, local: tuple[float, float, float]) -> np.ndarray:
        out: np.ndarray = np.asarray(self.position) + self.rotation @ np.asarray(local, dtype=float)
        return out

    def local(self, point: tuple[float, float, float]) -> np.ndarray:
        out: np.ndarray = self.rotation.T @ (np.asarray(point, dtype=float) - np.asarray(self.position))
        return out


def board_pose(scenario: Scenario, shape: tuple[int, int]) -> BoardPose:
    """The clickable map's place: left of the street (viser's panel covers the right of the view),
    beyond every obstacle within the ego's reach, from a third of that reach on, leaning back to
    face a camera behind the ego that looks along its heading (the designer's first view)."""
    e = scenario.ego
    c, s = math.cos(e.heading), math.sin(e.heading)
    reach = geo.reach_radius(e.speed, e.accel_limits[1], scenario.horizon.duration, e.length)
    n0, n1 = shape
    tile = float(np.clip(0.5 * reach / max(n0, n1), 1.5, 8.0))  # the board: about half the reach wide
    left = e.width / 2
    for o in scenario.obstacles:
        dx, dy = o.position[0] - e.position[0], o.position[1] - e.position[1]
        along, across = dx * c + dy * s, -dx * s + dy * c
        if -5.0 <= along <= reach + 5.0:
            left = max(left, across + math.hypot(o.length, o.width) / 2)
    x_axis = np.array([s, -c, 0.0])  # the viewer's right: towards the street
    up = np.array([c * math.sin(TILT), s * math.sin(TILT), math.cos(TILT)])
    rot = np.column_stack([x_axis, up, np.cross(x_axis, up)])
    right_edge = left + 3.0  # across the street's left side, where the squares end
    across0, along0 = right_edge + n0 * tile, max(reach / 3.0, 6.0)
    ground = np.array([e.position[0] + c * along0 - s * across0, e.position[1] + s * along0 + c * across0, 0.0])
    origin = ground + up * (1.6 * tile)  # room below the squares for the axis values and title
    return BoardPose((float(origin[0]), float(origin[1]), float(origin[2])), rot, tile)


class ClickableMap:
    """The decision map as a board of coloured squares in one participant's 3D scene.

    The squares are drawn as one image node (unlit, so its colours are the picture's; a mesh is
    shaded by the scene's lights, and viser tints a whole hovered node yellow) in front of an
    opaque backing; the pointer hits a see-through batched mesh of one plate per square in front
    of it, whose click names the square k (``instance_index``; else the click's ray does), cell
    ``np.unravel_index(k, spec.shape)``, and calls ``on_pick(k)``.  Axis values and titles are
    labels in words with units, the legend a swatch per colour, and the loaded cell is framed in
    black."""

    ROOT = "/sweep/map"

    def __init__(self, scene: Any, on_pick: Callable[[int | None], object]) -> None:
        self.scene = scene
        self.on_pick = on_pick
        self.pose: BoardPose | None = None
        self.shape: tuple[int, int] = (0, 0)
        self.squares: Any = None
        self.targets: Any = None
        self.header: Any = None
        self._nodes: list[Any] = []
        self._legend: list[tuple[Any, Any]] = []
        self._ring: Any = None
        self._colors: np.ndarray | None = None
        self._shown: tuple[Any, ...] | None = None
        self._backing: Any = None

    def build(self, scenario: Scenario, spec: SweepSpec) -> None:
        """(Re)draw an empty board for ``spec`` (every square grey)."""
        self.clear()
        shape = board_shape(spec)
        pose = board_pose(scenario, shape)
        self.shape, self.pose = shape, pose
        sc, a, root = self.scene, pose.tile, self.ROOT
        n0, n1 = shape
        add = self._nodes.append
        add(sc.add_frame(root, show_axes=False, position=pose.position, wxyz=pose.wxyz))
        width, height = n0 * a, n1 * a
        # an opaque backing: it writes depth before any see-through node (the squares, the heat-map on
        # the ground) is drawn, so the heat-map behind the board can never be drawn over the squares
        self._backing = sc.add_box(f"{root}/board", color=BOARD_COLOR, dimensions=(width + 2.4 * a, height + 2.6 * a,
                                   0.06), position=(width / 2 - 0.9 * a, height / 2 - 0.55 * a, -0.06),
                                   cast_shadow=False, receive_shadow=False)
        add(self._backing)
        self._colors = np.tile(np.array(UNPLANNED, dtype=np.uint8), (n0 * n1, 1))
        self.squares = sc.add_image(f"{root}/squares", board_texture(self._colors, shape), render_width=width,
                                    render_height=height, format="png", position=(width / 2, height / 2, 0.0),
                                    cast_shadow=False, receive_shadow=False)
        add(self.squares)
        # what the pointer hits: one see-through square per cell in front of the picture, so that
        # viser outlines only the square under the pointer (an outlined picture turns all yellow)
        # and names it in the click (instance_index)
        plate = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]], dtype=np.float32)
        cells = list(np.ndindex(shape))
        self.targets = sc.add_batched_meshes_simple(
            f"{root}/targets", plate, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32),
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (len(cells), 1)),
            batched_positions=np.array([((i + 0.5) * a, (j + 0.5) * a, 0.02) for i, j in cells], dtype=np.float32),
            batched_scales=np.full(len(cells), a * (1 - 2 * GAP_PX / SQUARE_PX)), batched_colors=(255, 255, 255),
            opacity=0.0, lod="off", side="double", cast_shadow=False, receive_shadow=False)
        add(self.targets)
        self.targets.on_click(self._clicked)
        ax = spec.axes
        for i, v in enumerate(ax[0].settings()):
            add(sc.add_label(f"{root}/x{i}", value_text(v), position=((i + 0.5) * a, -0.12 * a, 0.05),
                             anchor="top-center", font_screen_scale=0.7))
        add(sc.add_label(f"{root}/xtitle", f"{axis_label(ax[0], scenario)} →", position=(width / 2, -0.75 * a, 0.05),
                         anchor="top-center", font_screen_scale=0.8))
        if len(ax) == 2:
            for j, v in enumerate(ax[1].settings()):
                add(sc.add_label(f"{root}/y{j}", value_text(v), position=(-0.12 * a, (j + 0.5) * a, 0.05),
                                 anchor="center-right", font_screen_scale=0.7))
            add(sc.add_label(f"{root}/ytitle", f"↑ {axis_label(ax[1], scenario)}",
                             position=(0.0, height + 0.15 * a, 0.05), anchor="bottom-left", font_screen_scale=0.8))
        self.header = sc.add_label(f"{root}/header", "", position=(0.0, height + 1.1 * a, 0.05), anchor="bottom-left",
                                   font_screen_scale=0.9)
        add(self.header)
        ring = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5]]) * (a * 0.98)
        ring3 = np.zeros((4, 2, 3), dtype=np.float32)
        ring3[:, 0, :2], ring3[:, 1, :2] = ring[:-1], ring[1:]
        ring3[..., 2] = 0.04
        self._ring = sc.add_line_segments(f"{root}/picked", ring3, PICK_COLOR, thickness=0.08 * a, visible=False)
        add(self._ring)

    def _clicked(self, event: Any) -> None:
        k = event.instance_index
        if k is None:  # viser documents the index for batched axes only: then the ray names it
            k = self.index_at(event.ray_origin, event.ray_direction)
        self.on_pick(k)

    def index_at(self, origin: tuple[float, float, float], direction: tuple[float, float, float]) -> int | None:
        """The square a ray from ``origin`` along ``direction`` (world) goes through, or None."""
        if self.pose is None:
            return None
        o = self.pose.local(origin)
        d = self.pose.rotation.T @ np.asarray(direction, dtype=float)
        if abs(d[2]) < 1e-12:
            return None
        p = o - o[2] / d[2] * d
        i, j = int(math.floor(p[0] / self.pose.tile)), int(math.floor(p[1] / self.pose.tile))
        if not (0 <= i < self.shape[0] and 0 <= j < self.shape[1]):
            return None
        return i * self.shape[1] + j

    def square_center(self, k: int) -> np.ndarray:
        """World position of square ``k`` (for tests and the camera)."""
        assert self.pose is not None
        i, j = divmod(k, self.shape[1])
        return self.pose.world(((i + 0.5) * self.pose.tile, (j + 0.5) * self.pose.tile, 0.0))

    def corners(self) -> list[np.ndarray]:
        """World corners of the board with its labels' margins."""
        assert self.pose is not None
        a = self.pose.tile
        w, h = self.shape[0] * a, self.shape[1] * a
        return [self.pose.world((x, y, 0.0)) for x in (-2.0 * a, w) for y in (-1.6 * a, h + 2.0 * a)]

    def update(self, colors: np.ndarray | None, legend: list[tuple[str, tuple[int, int, int]]],
               picked: int | None, header: str) -> None:
        if self.squares is None or self.pose is None:
            return
        if colors is not None and self._colors is not None and colors.shape == self._colors.shape and \
                not np.array_equal(colors, self._colors):
            self._colors = colors
            self.squares.image = board_texture(colors, self.shape)
        shown = (tuple(legend), picked, header)
        if shown == self._shown:
            return
        self._shown = shown
        a, top = self.pose.tile, self.shape[1] * self.pose.tile + 1.1 * self.pose.tile
        for r, (text, rgb) in enumerate(legend):
            y = top + 0.65 * a * (len(legend) - r)
            if r >= len(self._legend):
                sw = self.scene.add_image(f"{self.ROOT}/legend{r}/swatch", _swatch(rgb), render_width=0.5 * a,
                                          render_height=0.5 * a, format="png", position=(0.25 * a, y, 0.0),
                                          cast_shadow=False, receive_shadow=False)
                lab = self.scene.add_label(f"{self.ROOT}/legend{r}/text", text, position=(0.65 * a, y, 0.05),
                                           anchor="center-left", font_screen_scale=0.75)
                self._legend.append((sw, lab))
            sw, lab = self._legend[r]
            sw.image, sw.position, sw.visible = _swatch(rgb), (0.25 * a, y, 0.0), True
            lab.text, lab.position, lab.visible = text, (0.65 * a, y, 0.05), True
        for sw, lab in self._legend[len(legend):]:
            sw.visible = lab.visible = False
        self.header.text = header
        self.header.position = (0.0, top + 0.65 * a * (len(legend) + 1) - 0.3 * a, 0.05)
        w, bottom, up = self.shape[0] * a, -1.85 * a, top + 0.65 * a * (len(legend) + 0.6)
        self._backing.dimensions = (w + 2.4 * a, up - bottom, 0.06)  # behind the legend's swatches too
        self._backing.position = (w / 2 - 0.9 * a, (up + bottom) / 2, -0.06)
        if picked is None:
            self._ring.visible = False
        else:
            i, j = divmod(picked, self.shape[1])
            self._ring.position = ((i + 0.5) * a, (j + 0.5) * a, 0.0)
            self._ring.visible = True

    def set_visible(self, visible: bool) -> None:
        """Show or hide the whole board (its frame carries every square, label and target)."""
        if self._nodes and self._nodes[0].visible != visible:
            self._nodes[0].visible = visible

    def clear(self) -> None:
        if self._nodes:  # the board's frame: viser removes its descendants with it
            try:
                self._nodes[0].remove()
            except Exception:  # noqa: BLE001 - already gone with its connection
                pass
        self._nodes, self._legend, self._shown = [], [], None
        self.squares = self.targets = self.header = self._ring = self.pose = self._colors = self._backing = None


def png_to_array(png: bytes) -> np.ndarray:
    """RGB uint8 pixels of a PNG (for ``gui.add_image``)."""
    from PIL import Image

    with Image.open(io.BytesIO(png)) as im:
        return np.asarray(im.convert("RGB"))


PANEL_FIGURE_SCALE = 0.62
"""The panel's figure is this much smaller than a saved one, its text as large: the panel shows
it about 370 px wide, where a full-size figure's text would be 3 px high."""


def sweep_figure(result: SweepResult, by: str) -> bytes:
    """The decision map of a two-axis sweep (colour by ``by``), the curve of a one-axis sweep."""
    from planner.io.sweep_figures import decision_map, sweep_curve

    if len(result.spec.axes) == 2:
        return decision_map(result, by, scale=PANEL_FIGURE_SCALE)
    return sweep_curve(result, scale=PANEL_FIGURE_SCALE)


def square_colors(result: SweepResult, by: str) -> tuple[np.ndarray, list[tuple[str, tuple[int, int, int]]]]:
    """The board's colours (one RGB row per cell, in ``np.ndindex`` order; grey where not planned)
    and its legend, exactly as :func:`planner.io.sweep_figures.decision_map` colours the picture."""
    from planner.io.sweep_figures import PALETTE, category_grid

    grid, labels = category_grid(result, by)
    rgb = [hex_rgb(PALETTE[i % len(PALETTE)]) for i in range(len(labels))]
    flat = grid.reshape(-1)
    out = np.tile(np.array(UNPLANNED, dtype=np.uint8), (flat.size, 1))
    for k, g in enumerate(flat):
        if np.isfinite(g):
            out[k] = rgb[int(g)]
    return out, list(zip(labels, rgb, strict=True))


def _categorical_default(scenario: Scenario, path: str) -> dict[str, Any] | None:
    """The axis of ``path`` with every word it takes when it is categorical (the principle), else None."""
    try:
        axis = default_axis(scenario, path)
    except ValueError:
        return None
    return axis.model_dump(exclude_none=True) if axis.categorical else None


def axis_choices(scenario: Scenario) -> dict[str, str]:
    """The paths a sweep of ``scenario`` can take, by their names in words (label → path, in
    :func:`planner.studies.sweep_spec.axis_paths` order); alike words carry the path too."""
    words = {p: _words(p, scenario) for p in axis_paths(scenario)}
    alike = Counter(words.values())
    return {(w if alike[w] == 1 else f"{w} ({p})"): p for p, w in words.items()}


def _words(path: str, scenario: Scenario) -> str:
    try:
        return path_label(path, scenario)
    except ValueError:  # an id the path cannot spell (a dot in it): the path as it is
        return path


def short_path(path: str, scenario: Scenario) -> str:
    """A sweep path in few words: "C pedestrian", "child C" (an obstacle by its name), else as it is."""
    if path.startswith("severity_table."):
        return "C " + path.removeprefix("severity_table.")
    oid = path.removeprefix("obstacles.").removesuffix(".severity")
    if path.startswith("obstacles.") and path.endswith(".severity") and oid in {o.id for o in scenario.obstacles}:
        return f"{scenario.obstacle(oid).display_name} C"
    return path.removeprefix("obstacles.")


def cell_label(scenario: Scenario, spec_paths: list[str], rec: CellRecord) -> str:
    """A planned cell in words: its values, whom it hurts most, its manoeuvre and J1*."""
    where = ", ".join(f"{short_path(p, scenario)} = {value_text(v)}"
                      for p, v in zip(spec_paths, rec.values, strict=True))
    names = {o.id: o.display_name for o in scenario.obstacles}
    hit = "clear" if rec.dominant == "none" else f"hits {names.get(rec.dominant, rec.dominant)}"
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
        self.board = ClickableMap(ctx.client.scene, self.click_cell)
        self._board_job: SweepJob | None = None
        self._tiles: tuple[SweepJob, np.ndarray, list[tuple[str, tuple[int, int, int]]]] | None = None
        """The squares' colours and the legend, from the same snapshot as the picture."""
        self._picked: tuple[SweepJob, int] | None = None
        """The square of the cell loaded last (framed on the board)."""
        self._frame_pending = False
        self._board_away = False
        """Another part took the scene (Compare, a drag, a load): the board is hidden until asked for."""
        self._camera_on_board = False
        """The camera was moved to show the board: it goes back to the street with the board."""
        self._keep_camera = False
        """A drag hid the board: the camera stays (it is under the pointer)."""
        ctx.focus_listeners.append(self._on_focus)
        self._fig_wake = threading.Event()
        self._closed = False
        self._fig_thread = threading.Thread(target=self._figure_loop, name="designer-sweep-figure", daemon=True)
        self._fig_thread.start()

    # ------------------------------------------------------------------ widgets
    def build(self, gui: Any) -> None:
        self._choices = axis_choices(self.ctx.session.scenario)
        labels = tuple(self._choices)
        gui.add_markdown("**At which values does the car change its mind?** Plan one full plan per cell of "
                         "a small grid over one or two values of this scene; the map fills in as cells finish, "
                         "here and as squares beside the street. Click a square to load that cell.")
        self.axis: list[Any] = []
        self.start: list[Any] = []
        self.stop: list[Any] = []
        self.count: list[Any] = []
        for i, initial in enumerate(self._initial_axes()):
            with gui.add_folder(f"Axis {i + 1}"):
                options = labels if i == 0 else (NONE, *labels)
                self.axis.append(gui.add_dropdown("Value ", options, initial_value=self._label(initial)))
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
        self.pick_note = gui.add_markdown("", visible=False)
        self.show_map = gui.add_button("Look at the clickable map and the street", disabled=True,
                                       hint="Moves the camera so that the squares and the street are in view")
        self.cell = gui.add_dropdown("Cell", ("(no cells yet)",), disabled=True)
        self.load = gui.add_button("Load this cell into the scene", disabled=True)
        self.show_map.on_click(lambda _e: self.look_at_map())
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

    def _label(self, path: str) -> str:
        """The dropdown's words for sweep path ``path`` (NONE as it is)."""
        return next((label for label, p in self._choices.items() if p == path), path)

    def axis_path(self, i: int) -> str:
        """The sweep path axis ``i``'s dropdown names (or NONE)."""
        value = str(self.axis[i].value)
        return self._choices.get(value, value)

    def set_axis(self, i: int, path: str) -> None:
        """Choose the value of axis ``i`` by its sweep path (fires the dropdown's update)."""
        set_value(self.axis[i], self._label(path))

    def _axis_cb(self, i: int) -> Any:
        def cb(_e: Any) -> None:
            if not self.ctx.quiet.active:
                self._defaults(i)

        return cb

    def _defaults(self, i: int) -> None:
        """Fill axis ``i``'s range with :func:`planner.studies.sweep_spec.default_axis` for its value."""
        path = self.axis_path(i)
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
            path = self.axis_path(i)
            if path == NONE:
                continue
            words = _categorical_default(self.ctx.session.scenario, path)
            if words is not None:  # a categorical axis (the principle): all its words, the range fields aside
                axes.append(words)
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
            self.status.content = "! **Sweep refused** – " + md_problems(err.problems)
            return None
        except SweepBusyError as err:
            self.status.content = f"! **Not started** – {md_text(err)}"
            return None
        self.job = job
        self._cells = {}
        self.map_cells = 0
        self._loaded = None
        ctx.focus("sweep")
        self._frame_pending = True  # the squares fill in beside the street: show them
        self.status.content = f"Sweep started: {spec.n_cells} cells of *{md_text(scenario.name)}* …"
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

    def look_at_map(self) -> None:
        """Show the clickable map and point this participant's camera at it and the street (at the next render)."""
        self.ctx.focus("sweep")
        self._frame_pending = True
        self.ctx.mark("sweep")

    def _on_focus(self, part: str) -> None:
        self._board_away = part != "sweep"
        if part == "drag":  # the camera stays under the pointer; it goes back with the next Compare or load
            self._keep_camera = True
        elif part != "sweep":
            self._keep_camera = False
        self.ctx.mark("sweep")

    def click_cell(self, k: int | None) -> bool:
        """A click on square ``k`` of the board: load that cell if it is planned, else say why not."""
        job = self.job
        if job is None or job is not self._board_job or k is None or not 0 <= k < job.spec.n_cells:
            self._say("! That is not a square of the current sweep's map.")
            return False
        index = tuple(int(i) for i in np.unravel_index(k, job.spec.shape))
        with job.lock:
            rec = job.cells.get(index)
        if rec is None:
            values = [a.settings()[i] for a, i in zip(job.spec.axes, index, strict=True)]
            where = ", ".join(f"{short_path(a.path, job.scenario)} = {value_text(v)}"
                              for a, v in zip(job.spec.axes, values, strict=True))
            state = "is not planned yet: wait until its square has a colour" if job.running else \
                "was not planned (the sweep ended before it)"
            self._say(f"! The cell {md_text(where)} {state}. Nothing was loaded.")
            return False
        return self._load(job, rec)

    def _say(self, text: str) -> None:
        """``text``: markdown (user strings in it through ``md_text``), under the map and as the message."""
        self.pick_note.content = text
        self.pick_note.visible = True
        self.ctx.message(text)

    def load_cell(self, label: str | None = None) -> bool:
        """Load the chosen finished cell's scenario into the working copy (undoable) and re-plan."""
        job = self.job
        label = str(self.cell.value) if label is None else label
        rec = self._cells.get(label)
        if job is None or rec is None:
            self.ctx.message("! pick a finished cell first")
            return False
        return self._load(job, rec)

    def _load(self, job: SweepJob, rec: CellRecord) -> bool:
        sc: Scenario = cell_scenario(job.scenario, job.spec, rec.values)
        new = sc.to_json_dict()

        def mutate(d: dict[str, Any]) -> None:
            d.clear()
            d.update(new)

        what = "sweep cell " + ", ".join(f"{short_path(a.path, job.scenario)} = {value_text(v)}"
                                         for a, v in zip(job.spec.axes, rec.values, strict=True))
        out = self.ctx.session.edit(what, mutate)
        if out.ok:
            self._loaded = (self.ctx.session.version, rec)
            self._picked = (job, int(np.ravel_multi_index(rec.index, job.spec.shape)))
            label = cell_label(job.scenario, [a.path for a in job.spec.axes], rec)
            self.pick_note.content = (f"Loaded **{md_text(label)}** (framed on "
                                      "the map; its sweep path in purple). Undo in the Scene tab.")
            self.pick_note.visible = True
            if label in self._cells:
                with self.ctx.quiet():
                    set_value(self.cell, label)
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
            by = COLOUR_BY.get(str(self.colour.value), "dominant")
            try:
                colors, legend = square_colors(snap, by)
                if job is self.job:
                    self._tiles = (job, colors, legend)
                    self.ctx.mark("sweep")
                img = png_to_array(sweep_figure(snap, by))
            except Exception as err:  # a figure bug must not end the thread
                self.ctx.message(f"! sweep map failed: {md_text(f'{type(err).__name__}: {err}')}")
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
        self._draw_board(job)
        if self._image is not None:
            self.image.image = self._image
            self.image.visible = True
        with job.lock:
            cells = sorted(job.cells.values(), key=lambda r: r.index)
            p = job.progress
        paths = [a.path for a in job.spec.axes]
        self._cells = {cell_label(job.scenario, paths, r): r for r in cells}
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
                self.status.content = f"! **Sweep failed** after {done} cells – {md_text(job.error)}"
            elif res is not None and res.cancelled:
                self.status.content = f"Cancelled: {done} of {total} cells planned (they stay on the map)."
            else:
                s = res.summary() if res is not None else {}
                bad = s.get("failed_checks", 0)
                self.status.content = (f"**Done:** {done} cells in {s.get('wall_s', 0.0):.1f} s"
                                       + (f"; {bad} fail a consistency check (red squares)" if bad else "")
                                       + ". Click a square of the map beside the street, or pick a cell "
                                         "below, to load it.")
        self._draw_cell_path()

    def _draw_board(self, job: SweepJob) -> None:
        if self._board_job is not job:
            self.board.build(job.scenario, job.spec)
            self._board_job = job
            self.show_map.disabled = False
        tiles = self._tiles if self._tiles is not None and self._tiles[0] is job else None
        picked = self._picked[1] if self._picked is not None and self._picked[0] is job else None
        with job.lock:
            done = len(job.cells)
        n = job.spec.n_cells
        by = COLOUR_BY.get(str(self.colour.value), "dominant")
        header = ("Sweep map: click a coloured square to load that cell into the scene"
                  + (f"\n{done} of {n} cells planned (grey: not yet)" if done < n else "")
                  + ("\ncolour: the obstacle with the largest share of the collision severity J1" if by == "dominant"
                     else "\ncolour: which way the car goes (manoeuvre of the chosen path)"))
        self.board.update(tiles[1] if tiles else None, tiles[2] if tiles else [], picked, header)
        self.board.set_visible(not self._board_away)
        if self._board_away and self._camera_on_board and not self._keep_camera:
            self._camera_on_board = False
            cam = getattr(self.ctx.client, "camera", None)
            if cam is not None:
                frame_camera(cam, self.ctx.session.scenario)  # back to the street
        if self._frame_pending and not self._board_away:
            self._frame_pending = False
            self._frame_camera(job)

    def _frame_camera(self, job: SweepJob) -> None:
        cam = getattr(self.ctx.client, "camera", None)
        if cam is None or self.board.pose is None:
            return
        frame_camera(cam, job.scenario, [(float(p[0]), float(p[1])) for p in self.board.corners()])
        self._camera_on_board = True

    def _refresh_axes(self) -> None:
        """The axes' lists for the working copy (obstacles added, removed or renamed), each keeping its value."""
        kept = [self.axis_path(i) for i in range(len(self.axis))]
        self._choices = axis_choices(self.ctx.session.scenario)
        labels = tuple(self._choices)
        initial = self._initial_axes()
        for i, h in enumerate(self.axis):
            options = labels if i == 0 else (NONE, *labels)
            if tuple(h.options) == options:
                continue
            known = kept[i] == NONE and i > 0 or kept[i] in self._choices.values()
            with self.ctx.quiet():
                h.options = options
                set_value(h, self._label(kept[i] if known else initial[i]))
            if not known:  # e.g. another scene was loaded: its own defaults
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
        self.board.clear()
        self._fig_wake.set()
        if self.job is not None:
            self.job.cancel()

    @property
    def threads(self) -> tuple[threading.Thread, ...]:
        return (self._fig_thread,)
