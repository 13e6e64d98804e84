"""The viser view of one browser connection: scene, gizmos and panels over a session and its re-planner.

Callbacks only change the model and mark what needs redrawing; one render thread per client
draws (inside ``client.atomic()``), so a slow redraw never blocks viser's callback pool and the
newest state is what gets drawn.
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser
import viser.uplot

from app.designer import geometry as geo
from app.designer.heatmap import AdaptiveHeatmap, colorize, legend_html, scene_bounds, sharp_texture
from app.designer.model import DesignSession, EditOutcome, PlanState, RateLimiter, Replanner
from app.designer.seams import (
    LibraryConflictError,
    LibraryItem,
    LibraryReadOnlyError,
    PlanSubmitter,
    ScenarioLibrary,
)
from planner import Obstacle, PlanResult, Scenario
from planner.presets import PRESET_DESCRIPTIONS, SEVERITY_PRESETS, ObstacleKind

STATIC_KINDS = {"building", "bus_station"}
PLOT_COLORS = ["#d62728", "#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2"]


def _set(handle: Any, value: Any) -> None:
    """Assign a GUI handle's value (viser's typing marks the setter read-only on some handles)."""
    handle.value = value


def _rgb_html(c: tuple[int, int, int]) -> str:
    return f"rgb({c[0]},{c[1]},{c[2]})"


def _swatch(c: tuple[int, int, int], text: str) -> str:
    return (
        f'<span style="white-space:nowrap"><span style="display:inline-block;width:0.9em;height:0.9em;'
        f'background:{_rgb_html(c)};border:1px solid #444;vertical-align:middle"></span> {text}</span>'
    )


KEY_HTML = (
    '<div style="font-size:0.85em;line-height:1.5">'
    "<b>Drag</b> the arrows of an obstacle's gizmo to move it, its blue ring to turn it; "
    "click an obstacle to edit it. The planner re-plans when you let go.<br>"
    + " ".join([
        _swatch(geo.LEVEL2_COLOR, "chosen path (level 2)"),
        _swatch(geo.LEVEL1_COLOR, "least-severity path (level 1)"),
        _swatch(geo.CANDIDATE_COLOR, "other starts (click)"),
        _swatch(geo.EGO_COLOR, "ego car"),
    ])
    + "<br>"
    + " ".join(_swatch(geo.KIND_COLORS[k.value], k.value.replace("_", " ")) for k in ObstacleKind)
    + "</div>"
)


class ClientDesigner:
    """Everything one browser connection sees and does."""

    def __init__(
        self,
        client: viser.ClientHandle,
        submit: PlanSubmitter,
        library: ScenarioLibrary,
        initial: LibraryItem,
        heatmap_budget_s: float = 0.05,
        drag_replan_interval_s: float = 0.5,
    ) -> None:
        self.client = client
        self.timeline: dict[str, float] = {"connect": time.perf_counter()}
        """Server-side time.perf_counter() of: connect, scene_sent, first_plan_sent (flushed to viser)."""
        self.library = library
        self.session = DesignSession(initial.scenario, (initial.id, initial.revision, initial.builtin))
        self.replanner = Replanner(submit, self._on_plan_state)
        self.heatmap = AdaptiveHeatmap(budget_s=heatmap_budget_s)
        self.drag_limiter = RateLimiter(drag_replan_interval_s)
        self.t = 0.0
        self.selected: str | None = None
        self.dragging: str | None = None
        self.playing = False
        self.latencies: list[float] = []
        """Seconds from a drag's end to its new path drawn (sent to the browser)."""
        self._drag_start: dict[str, tuple[float, float, float]] = {}
        self._inputs: queue.Queue[tuple[Any, ...]] = queue.Queue()
        self._drag_end_at: dict[int, float] = {}
        self._syncing = False
        self._closed = False
        self._dirty: set[str] = set()
        self._cv = threading.Condition()
        self._obstacle_nodes: dict[str, dict[str, Any]] = {}
        self._motion_nodes: dict[str, Any] = {}
        self._plan_nodes: list[Any] = []
        self._heat_node: Any = None
        self._heat_key: tuple[float, ...] | None = None
        self._drawn_plan_generation = -1
        self._plan_style: tuple[bool, str, bool] | None = None
        self._ego: Any = None
        self._ego_dims: tuple[float, float] | None = None
        self._map_key: str | None = None
        self.session.on_change(lambda _s, _label: self._mark("scenario"))
        self._build_gui()
        self._mark("scenario", "plan", "gui")
        self._render_thread = threading.Thread(target=self._render_loop, name=f"designer-render-{client.client_id}",
                                               daemon=True)
        self._render_thread.start()
        self._play_thread = threading.Thread(target=self._play_loop, daemon=True)
        self._play_thread.start()
        self._input_thread = threading.Thread(target=self._input_loop, daemon=True)
        self._input_thread.start()
        self.replanner.request(self.session.scenario)

    # ================================================================== life cycle
    @property
    def closed(self) -> bool:
        """Whether the connection is gone and its session freed."""
        return self._closed

    def close(self) -> None:
        self._closed = True
        self.replanner.close()
        with self._cv:
            self._cv.notify_all()

    def _mark(self, *what: str) -> None:
        with self._cv:
            self._dirty.update(what)
            self._cv.notify_all()

    def _render_loop(self) -> None:
        self._set_camera(self.session.scenario)
        while not self._closed:
            with self._cv:
                while not self._dirty and not self._closed:
                    self._cv.wait(0.5)
                dirty, self._dirty = self._dirty, set()
            if self._closed:
                return
            try:
                self._render(dirty)
            except Exception as err:  # a drawing bug must not kill the connection's renderer
                self._message(f"! drawing failed: {type(err).__name__}: {err}")

    def _play_loop(self) -> None:
        last = time.monotonic()
        while not self._closed:
            time.sleep(0.1)
            now = time.monotonic()
            if self.playing:
                T = self.session.scenario.horizon.duration
                t = self.t + (now - last)
                if t > T:
                    t = 0.0
                _set(self.gui_time, round(t, 2))  # fires the slider's on_update
            last = now

    # ================================================================== rendering
    def _render(self, dirty: set[str]) -> None:
        scenario = self.session.scenario
        state = self.replanner.state
        with self.client.atomic():
            if "scenario" in dirty:
                self._draw_map(scenario)
                self._draw_obstacles(scenario)
                self._sync_gui(scenario)
            if "scenario" in dirty or "time" in dirty:
                self._place_obstacles(scenario)
            if "plan" in dirty or "scenario" in dirty:
                self._draw_plan(scenario, state)
                self._draw_results(scenario, state)
            if dirty & {"plan", "scenario", "time"}:
                self._place_ego(scenario, state)
                self._draw_heatmap(scenario, state)
        self.client.flush()
        now = time.perf_counter()
        if "scenario" in dirty:
            self.timeline.setdefault("scene_sent", now)
        if state.current and state.result is not None:
            self.timeline.setdefault("first_plan_sent", now)
        if "plan" in dirty and state.current and state.generation in self._drag_end_at:
            self.latencies.append(time.perf_counter() - self._drag_end_at.pop(state.generation))
            self._draw_results(scenario, state)

    # ------------------------------------------------------------------ map
    def _draw_map(self, scenario: Scenario) -> None:
        key = scenario.map.model_dump_json()
        if key == self._map_key:
            return
        self._map_key = key
        sc = self.client.scene
        b = scene_bounds(scenario, margin=40.0)
        cx, cy = b.center
        sc.add_box("/map/ground", color=(205, 210, 195), dimensions=(b.x1 - b.x0 + 80, b.y1 - b.y0 + 80, 0.02),
                   position=(cx, cy, -0.03), cast_shadow=False)
        z_of = {"road": 0.0, "parking": 0.004, "grass": 0.002, "sidewalk": 0.008, "crosswalk": 0.012}
        for i, area in enumerate(scenario.map.areas):
            tris = geo.triangulate(area.polygon)
            verts = np.zeros((len(area.polygon), 3), dtype=np.float32)
            verts[:, :2] = np.asarray(area.polygon, dtype=float)
            verts[:, 2] = z_of[area.kind]
            sc.add_mesh_simple(f"/map/area{i}", verts, tris, color=geo.AREA_COLORS[area.kind], side="double",
                               cast_shadow=False, receive_shadow=0.3, flat_shading=True)
        segs = [geo.dashes(m.points) if m.style == "dashed" else geo.polyline_segments(m.points)
                for m in scenario.map.markings]
        if segs:
            sc.add_line_segments("/map/markings", geo.lift(np.concatenate(segs), 0.03), (250, 250, 250),
                                 thickness=0.15)
        edges = [geo.polyline_segments(e) for e in scenario.map.road_edges if len(e) >= 2]
        if edges:
            sc.add_line_segments("/map/edges", geo.lift(np.concatenate(edges), 0.03), (235, 235, 235),
                                 thickness=0.1)

    # ------------------------------------------------------------------ obstacles
    def _draw_obstacles(self, scenario: Scenario) -> None:
        present = {o.id for o in scenario.obstacles}
        for oid in list(self._obstacle_nodes):
            if oid not in present:
                self._obstacle_nodes.pop(oid)["gizmo"].remove()
                if oid in self._motion_nodes:
                    self._motion_nodes.pop(oid).remove()
        for o in scenario.obstacles:
            look = (o.kind.value, o.shape, o.length, o.width, scenario.severity_value(o), o.severity is not None)
            nodes = self._obstacle_nodes.get(o.id)
            if nodes is None or nodes["look"] != look:
                if nodes is not None:
                    nodes["gizmo"].remove()
                nodes = self._add_obstacle_nodes(o, scenario)
                nodes["look"] = look
                self._obstacle_nodes[o.id] = nodes
            self._draw_motion(o, scenario.horizon.duration)
        self._update_gizmo_visibility()

    def _add_obstacle_nodes(self, o: Obstacle, scenario: Scenario) -> dict[str, Any]:
        sc = self.client.scene
        kind = o.kind.value
        h = geo.KIND_HEIGHTS[kind]
        color = geo.KIND_COLORS[kind]
        gizmo = sc.add_transform_controls(
            f"/obs/{o.id}", scale=max(3.0, min(0.45 * max(o.length, o.width), 6.0)),
            active_axes=(True, True, False), disable_sliders=False, depth_test=False, line_width=3.0,
        )
        opacity = 0.85 if kind == "building" else None
        body: Any
        if o.shape == "rectangle":
            body = sc.add_box(f"/obs/{o.id}/body", color=color, dimensions=(o.length, o.width, h),
                              position=(0.0, 0.0, h / 2), opacity=opacity)
            nose = sc.add_box(f"/obs/{o.id}/nose", color=(255, 255, 255),
                              dimensions=(min(0.4, o.length * 0.15), o.width * 0.6, 0.12),
                              position=(o.length / 2 - min(0.4, o.length * 0.15) / 2, 0.0, h + 0.06))
        else:
            body = sc.add_cylinder(f"/obs/{o.id}/body", radius=0.5, height=h, color=color,
                                   scale=(o.length, o.width, 1.0), position=(0.0, 0.0, h / 2), opacity=opacity,
                                   wxyz=(math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0))
            nose = sc.add_box(f"/obs/{o.id}/nose", color=(255, 255, 255), dimensions=(0.35, 0.12, 0.12),
                              position=(o.length / 2 + 0.1, 0.0, h * 0.8))
        c = scenario.severity_value(o)
        tag = f"{o.id}\nC = {c:g}" + (" (own)" if o.severity is not None else "")
        label = sc.add_label(f"/obs/{o.id}/label", tag, position=(0.0, 0.0, h + 0.4), anchor="bottom-center",
                             font_screen_scale=0.8)

        @body.on_click
        def _(_event: Any, oid: str = o.id) -> None:
            self.select(oid)

        @gizmo.on_update
        async def _(event: viser.TransformControlsEvent, oid: str = o.id) -> None:
            # async: viser runs these in message order on its loop (plain callbacks may run out of
            # order on its pool); the pose is read here and handled in order on the input thread
            g = event.target
            self._inputs.put((oid, g, event.phase, float(g.position[0]), float(g.position[1]), geo.wxyz_yaw(g.wxyz)))

        return {"gizmo": gizmo, "body": body, "nose": nose, "label": label}

    def _draw_motion(self, o: Obstacle, duration: float) -> None:
        pts = geo.motion_points(o, duration)
        old = self._motion_nodes.pop(o.id, None)
        if pts is None:
            if old is not None:
                old.remove()
            return
        # where the obstacle goes over the horizon: an arrow from its start to its end position
        seg = np.array([[[*pts[0], 0.25], [*pts[-1], 0.25]]], dtype=np.float32)
        self._motion_nodes[o.id] = self.client.scene.add_arrows(
            f"/motion/{o.id}", seg, geo.KIND_COLORS[o.kind.value], shaft_radius=0.08, head_radius=0.3,
            head_length=0.8)

    def _update_gizmo_visibility(self) -> None:
        move_static = bool(self.gui_move_static.value)
        for oid, nodes in self._obstacle_nodes.items():
            kind = nodes["look"][0]
            nodes["gizmo"].disable_axes = False
            visible = move_static or kind not in STATIC_KINDS or oid == self.selected
            nodes["gizmo"].disable_rotations = not visible
            nodes["gizmo"].disable_axes = not visible
            nodes["gizmo"].disable_sliders = not visible

    def _place_obstacles(self, scenario: Scenario) -> None:
        for o in scenario.obstacles:
            nodes = self._obstacle_nodes.get(o.id)
            if nodes is None or o.id == self.dragging:
                continue
            x, y, h = geo.obstacle_pose(o, self.t)
            nodes["gizmo"].position = (x, y, 0.0)
            nodes["gizmo"].wxyz = geo.yaw_wxyz(h)

    # ------------------------------------------------------------------ ego and plan
    def _place_ego(self, scenario: Scenario, state: PlanState) -> None:
        e = scenario.ego
        if state.result is not None and state.status != "failed":
            x, y, h, _v = geo.plan_pose(state.result, self.t)
        else:
            x, y, h = e.position[0], e.position[1], e.heading
        cx, cy = geo.body_center(x, y, h, e.wheelbase)
        sc = self.client.scene
        if self._ego is None or self._ego_dims != (e.length, e.width):
            self._ego_dims = (e.length, e.width)
            self._ego = sc.add_box("/ego", color=geo.EGO_COLOR, dimensions=(e.length, e.width, 1.5))
            sc.add_box("/ego/windscreen", color=(20, 40, 30), dimensions=(0.5, e.width * 0.9, 0.3),
                       position=(e.length * 0.15, 0.0, 0.7))
            sc.add_label("/ego/label", "ego", position=(0.0, 0.0, 2.0), anchor="bottom-center",
                         font_screen_scale=0.9)
        self._ego.position = (cx, cy, 0.75)
        self._ego.wxyz = geo.yaw_wxyz(h)

    def _draw_plan(self, scenario: Scenario, state: PlanState) -> None:
        sc = self.client.scene
        result = state.result
        style = (state.current, state.status, bool(self.gui_candidates.value))
        if state.result_generation == self._drawn_plan_generation and self._plan_style == style:
            return
        self._plan_style = style
        self._drawn_plan_generation = state.result_generation
        for n in self._plan_nodes:
            n.remove()
        self._plan_nodes = []
        if result is None or state.status == "failed" or (state.status == "error"):
            return
        stale = not state.current
        if self.gui_candidates.value:
            for i, cand in enumerate(result.candidates):
                tr = cand.trajectory
                v, f = geo.ribbon(tr.states[:, 0], tr.states[:, 1], 0.18, 0.06 + 0.002 * i)
                node = sc.add_mesh_simple(f"/plan/candidate{i}", v, f, color=geo.CANDIDATE_COLOR, opacity=0.35,
                                          side="double", cast_shadow=False, receive_shadow=False)

                @node.on_click
                def _(_e: Any, c: Any = cand, i: int = i) -> None:
                    self.show_candidate(i, c)

                self._plan_nodes.append(node)
        l1 = result.level1.states
        v, f = geo.ribbon(l1[:, 0], l1[:, 1], 0.3, 0.09)
        self._plan_nodes.append(sc.add_mesh_simple("/plan/level1", v, f, color=geo.LEVEL1_COLOR, side="double",
                                                   opacity=0.4 if stale else 0.9, cast_shadow=False))
        l2 = result.level2.states
        v, f = geo.ribbon(l2[:, 0], l2[:, 1], 0.7, 0.11)
        self._plan_nodes.append(sc.add_mesh_simple("/plan/level2", v, f, color=geo.LEVEL2_COLOR, side="double",
                                                   opacity=0.35 if stale else 1.0, cast_shadow=False))
        end = l2[-1]
        self._plan_nodes.append(sc.add_label("/plan/end", "re-planning…" if stale else "chosen path",
                                             position=(end[0], end[1], 0.6), anchor="bottom-center",
                                             font_screen_scale=0.8))

    def show_candidate(self, index: int, cand: Any) -> None:
        tr = cand.trajectory
        self.client.scene.add_label("/plan/candidate_label", f"start '{cand.seed}': J1 = {cand.J1:.4g} ({cand.status})",
                                    position=(tr.states[-1, 0], tr.states[-1, 1], 0.8), anchor="bottom-center")
        self.gui_candidate_info.content = (
            f"**Clicked candidate {index + 1}** – start *{cand.seed}*: J1 = {cand.J1:.4g}, {cand.status}, "
            f"{cand.iterations} iterations. {cand.message}"
        )

    # ------------------------------------------------------------------ heat-map
    def _draw_heatmap(self, scenario: Scenario, state: PlanState) -> None:
        sc = self.client.scene
        if not self.gui_heat.value:
            if self._heat_node is not None:
                self._heat_node.visible = False
            return
        if state.result is not None and state.status != "failed":
            _x, _y, h, v = geo.plan_pose(state.result, self.t)
        else:
            h, v = scenario.ego.heading, scenario.ego.speed
        frame = self.heatmap.compute(scenario, self.t, ego_speed=v, ego_heading=h)
        img = sharp_texture(colorize(frame.values, frame.vmax))
        b = frame.bounds
        key = (b.x0, b.x1, b.y0, b.y1)
        if self._heat_node is None or key != self._heat_key:
            self._heat_key = key
            cx, cy = b.center
            self._heat_node = sc.add_image("/heatmap", img, render_width=b.x1 - b.x0, render_height=b.y1 - b.y0,
                                           format="png", position=(cx, cy, 0.05), cast_shadow=False,
                                           receive_shadow=False)
        else:
            self._heat_node.image = img
            self._heat_node.visible = True
        self.gui_legend.content = legend_html(frame.vmax, frame.cell, self.t) + (
            f"<div style='font-size:0.75em;color:#666'>update {frame.elapsed_s * 1000:.0f} ms "
            f"({frame.values.size} cells)</div>"
        )

    # ------------------------------------------------------------------ panels
    def _message(self, text: str) -> None:
        self.gui_message.content = text

    def _draw_results(self, scenario: Scenario, state: PlanState) -> None:
        busy = state.status == "busy"
        self.gui_busy.visible = busy
        r = state.result
        badge = {
            "optimal": "OPTIMAL", "acceptable": "ACCEPTABLE (solver tolerance)",
            "best_effort": "BEST EFFORT – the solver stopped early; the path is the best found, not proven optimal",
            "failed": "FAILED – no feasible path; nothing is drawn", "error": "ERROR", "busy": "RE-PLANNING…",
            "idle": "waiting",
        }[state.status]
        lines = [f"**Status:** {badge}"]
        if state.message and state.status not in ("optimal",):
            lines.append(f"<small>{state.message}</small>")
        if r is not None and state.status not in ("failed", "error"):
            if not state.current:
                lines.append("*The path shown (faded) belongs to an earlier edit.*")
            lines.append(f"**J1\\*** = {r.J1_level1:.4g} (level 1) · **J1** = {r.J1_level2:.4g}, "
                         f"**J2** = {r.J2_level2:.4g} (level 2, ε = {scenario.epsilon:g})")
            tm = r.timing
            parts = [f"{k.removesuffix('_s')} {v:.2f} s" for k, v in tm.items() if k != "total_s"]
            lines.append(f"**Timing:** solve {tm.get('total_s', float('nan')):.2f} s ({', '.join(parts)})"
                         + (f"; edit → result {state.solve_wall_s:.2f} s" if state.solve_wall_s else ""))
            top = [c for c in r.top_contributors(5) if c[2] >= 0.005]
            if top:
                lines.append("**Top severity contributors** (share of J1, peak cs):")
                lines += [f"- {oid}: {share * 100:.0f} %, peak {peak:.3g}" for oid, peak, share in top]
            else:
                lines.append("No obstacle is hit: J1 = 0.")
        if self.latencies:
            lat = sorted(self.latencies)
            lines.append(f"<small>drag end → new path drawn: last {lat[-1] * 1000:.0f} ms, "
                         f"median {lat[len(lat) // 2] * 1000:.0f} ms ({len(lat)} drags)</small>")
        lines.append(f"<small>plan #{state.generation} · stale results dropped: {state.discarded}</small>")
        self.gui_status.content = "\n\n".join(lines)
        self.gui_status_short.content = f"**Plan:** {badge.split(' – ')[0]}"
        if r is not None and state.status not in ("failed", "error"):
            self._draw_plots(r)

    def _draw_plots(self, r: PlanResult) -> None:
        sev = r.severity
        ids = [k for k, _p, _s in r.top_contributors(6)]
        t = np.asarray(sev.t, dtype=float)
        series_sev: list[viser.uplot.Series] = [{"label": "t [s]"}, {"label": "total", "stroke": "#000", "width": 2}]
        data_sev = [t, np.asarray(sev.total, dtype=float)]
        for i, k in enumerate(ids):
            series_sev.append({"label": k, "stroke": PLOT_COLORS[i % len(PLOT_COLORS)], "width": 1.5})
            data_sev.append(np.asarray(sev.by_obstacle[k], dtype=float))
        self.plot_sev.series = tuple(series_sev)
        self.plot_sev.data = tuple(data_sev)
        l2, l1 = r.level2, r.level1
        tu = l2.t[:-1]
        self.plot_steer.data = (l2.t, np.degrees(l2.states[:, 4]), np.degrees(np.r_[l2.controls[:, 1],
                                                                                   l2.controls[-1, 1]]))
        self.plot_speed.data = (l2.t, l2.states[:, 3], l1.states[:, 3])
        self.plot_accel.data = (tu, l2.controls[:, 0], l1.controls[:, 0])

    def _sync_gui(self, scenario: Scenario) -> None:
        """Show the working copy's values in the widgets without firing edits."""
        self._syncing = True
        try:
            for kind, h in self.gui_sev.items():
                _set(h, float(scenario.severity_table[ObstacleKind(kind)]))
            _set(self.gui_eps, scenario.epsilon)
            _set(self.gui_duration, scenario.horizon.duration)
            _set(self.gui_steps, scenario.horizon.steps)
            _set(self.gui_footprint, scenario.ego.footprint)
            self.gui_time.max = scenario.horizon.duration
            ids = [o.id for o in scenario.obstacles]
            self.gui_select.options = tuple(ids) or ("(none)",)
            if self.selected not in ids:
                self.selected = ids[0] if ids else None
            if self.selected is not None:
                _set(self.gui_select, self.selected)
                self._fill_editor(scenario.obstacle(self.selected))
            self.gui_undo.disabled = not self.session.can_undo
            self.gui_redo.disabled = not self.session.can_redo
            self.gui_undo.label = f"Undo {self.session.undo_label() or ''}".strip()[:40]
            self.gui_redo.label = f"Redo {self.session.redo_label() or ''}".strip()[:40]
            src = self.session.source
            self.gui_source.content = (f"**{scenario.name}** — from library `{src[0]}` rev {src[1]}"
                                       + (" (built-in)" if src[2] else "") if src else f"**{scenario.name}**")
        finally:
            self._syncing = False

    def _fill_editor(self, o: Obstacle) -> None:
        _set(self.gui_kind, o.kind.value)
        _set(self.gui_shape, o.shape)
        _set(self.gui_length, o.length)
        _set(self.gui_width, o.width)
        _set(self.gui_speed, o.speed)
        _set(self.gui_heading, round(math.degrees(o.heading), 1))
        _set(self.gui_fuzz, o.fuzziness)
        _set(self.gui_own, o.severity is not None)
        table = self.session.scenario.severity_table
        _set(self.gui_own_value, o.severity if o.severity is not None else table[o.kind])
        self.gui_own_value.disabled = o.severity is None
        self.gui_speed.disabled = o.trajectory is not None

    # ================================================================== interaction
    def _after_edit(self, out: EditOutcome, what: str) -> None:
        if not out.ok:
            self._message("! **Not applied** – " + "; ".join(out.errors))
            self._mark("scenario")  # restore the widgets to the working copy
            return
        self._message(f"✓ {what}")
        self.replanner.request(self.session.scenario)

    def select(self, oid: str) -> None:
        self.selected = oid
        self._syncing = True
        try:
            _set(self.gui_select, oid)
            self._fill_editor(self.session.scenario.obstacle(oid))
        finally:
            self._syncing = False
        self.gui_tabs_scene_hint.content = f"Selected **{oid}**"
        self._update_gizmo_visibility()

    def _input_loop(self) -> None:
        while not self._closed:
            try:
                item = self._inputs.get(timeout=0.5)
            except queue.Empty:
                continue
            try:
                self._on_gizmo(*item)
            except Exception as err:
                self._message(f"! drag failed: {type(err).__name__}: {err}")

    def _on_gizmo(self, oid: str, g: Any, phase: str, x: float, y: float, yaw: float) -> None:
        if phase == "start" or oid not in self._drag_start:
            self._drag_start[oid] = (x, y, yaw)
            self.dragging = oid
            self.drag_limiter.reset()
            self.drag_limiter.ready()
            if phase == "start":
                self.session.move_obstacle(oid, 0.0, 0.0, 0.0, "start")
                return
        x0, y0, yaw0 = self._drag_start[oid]
        dyaw = math.atan2(math.sin(yaw - yaw0), math.cos(yaw - yaw0))
        out = self.session.move_obstacle(oid, x - x0, y - y0, dyaw, "end" if phase == "end" else "update")
        if phase == "end":
            self._drag_start.pop(oid, None)
            g.wxyz = geo.yaw_wxyz(yaw)  # keep only the yaw of whatever the ring did
            if not out.ok:
                self.dragging = None
                self._message("! **Move refused** – " + "; ".join(out.errors))
                self._mark("scenario", "time")
                return
            gen = self.replanner.request(self.session.scenario)
            self._drag_end_at[gen] = time.perf_counter()
            self.dragging = None
            self._message(f"✓ moved {oid}")
            self.select(oid)
        elif out.ok and self.drag_limiter.ready():
            self.replanner.request(self.session.scenario)

    def _on_plan_state(self, _state: PlanState) -> None:
        self._mark("plan")

    def _edit_selected(self, **values: Any) -> None:
        if self._syncing or self.selected is None:
            return
        self._after_edit(self.session.set_obstacle(self.selected, **values), f"{self.selected}: {', '.join(values)}")

    # ================================================================== GUI
    def _build_gui(self) -> None:
        gui = self.client.gui
        gui.configure_theme(show_share_button=False, control_width="large", dark_mode=False,
                            brand_color=(0, 140, 200), show_logo=False)
        gui.add_markdown("### csplan designer — minimum-collision-severity paths")
        gui.add_html(KEY_HTML)
        self.gui_status_short = gui.add_markdown("waiting")
        self.gui_busy = gui.add_progress_bar(100.0, animated=True, visible=False)
        self.gui_message = gui.add_markdown(" ")
        self.gui_legend = gui.add_html(legend_html(1.0, 0.5, 0.0))
        tabs = gui.add_tab_group()

        # ---------------------------------------------------------- scene tab
        with tabs.add_tab("Scene"):
            self.gui_time = gui.add_slider("Time t [s]", 0.0, self.session.scenario.horizon.duration, 0.05, 0.0,
                                           hint="Moves the ego along the plan and the obstacles along their motion")
            self.gui_play = gui.add_button("Play / pause")
            self.gui_tabs_scene_hint = gui.add_markdown("Click an obstacle (or pick it below) to edit it.")
            with gui.add_folder("Obstacle editor"):
                self.gui_select = gui.add_dropdown("Obstacle", ("(none)",))
                self.gui_kind = gui.add_dropdown("Kind", tuple(k.value for k in ObstacleKind))
                self.gui_shape = gui.add_dropdown("Shape", ("circle", "ellipse", "rectangle"))
                self.gui_length = gui.add_number("Length [m]", 1.0, min=0.05, max=200.0, step=0.05)
                self.gui_width = gui.add_number("Width [m]", 1.0, min=0.05, max=200.0, step=0.05)
                self.gui_speed = gui.add_number("Speed [m/s]", 0.0, min=0.0, max=70.0, step=0.1)
                self.gui_heading = gui.add_number("Heading [°]", 0.0, min=-360.0, max=360.0, step=1.0)
                self.gui_fuzz = gui.add_number("Fuzziness d", 1.0, min=0.01, max=10.0, step=0.05)
                self.gui_own = gui.add_checkbox("Own severity value", False,
                                                hint="e.g. a child rated 200 among adults at 40")
                self.gui_own_value = gui.add_number("Own C", 40.0, min=0.0, max=10000.0, step=1.0)
                self.gui_delete = gui.add_button("Delete this obstacle", color="red")
            with gui.add_folder("Add obstacle"):
                self.gui_add_kind = gui.add_dropdown("Kind ", tuple(k.value for k in ObstacleKind),
                                                     initial_value="pedestrian")
                self.gui_add = gui.add_button("Add ahead of the ego")
            self.gui_move_static = gui.add_checkbox("Gizmos on buildings / bus stations", False)
            self.gui_undo = gui.add_button("Undo", disabled=True)
            self.gui_redo = gui.add_button("Redo", disabled=True)

        # ---------------------------------------------------------- severity tab
        with tabs.add_tab("Severity"):
            gui.add_markdown("Severity value **C** per kind (Table 1). Higher = worse to hit.")
            for name in SEVERITY_PRESETS:
                b = gui.add_button(f"Preset: {name.replace('_', ' ')}", hint=PRESET_DESCRIPTIONS.get(name))
                b.on_click(self._preset_cb(name))
            self.gui_sev: dict[str, Any] = {}
            for k in ObstacleKind:
                h = gui.add_number(f"C {k.value}", 0.0, min=0.0, max=10000.0, step=1.0)
                h.on_update(self._severity_cb(k.value, h))
                self.gui_sev[k.value] = h
            self.gui_eps = gui.add_number("ε (level-2 slack)", 0.01, min=0.0, max=10.0, step=0.005,
                                          hint="Level 2 may raise J1 by at most ε·J1* to steer less (eq. 16)")
            self.gui_duration = gui.add_number("Horizon [s]", 3.0, min=0.5, max=15.0, step=0.5)
            self.gui_steps = gui.add_number("Steps N", 30, min=2, max=400, step=1)
            self.gui_footprint = gui.add_dropdown("Ego footprint", ("discs", "point"),
                                                  hint="point: the paper's rear-axle point; discs: the body")
            self.gui_heat = gui.add_checkbox("Show heat-map", True)
            self.gui_candidates = gui.add_checkbox("Show other multi-start paths", True)

        # ---------------------------------------------------------- results tab
        with tabs.add_tab("Results"):
            self.gui_status = gui.add_markdown("waiting for the first plan…")
            self.gui_candidate_info = gui.add_markdown("Click a faint grey path to see its J1.")
            xs = {"x": viser.uplot.Scale(time=False, auto=True)}
            lg: viser.uplot.Legend = {"show": True, "live": False}
            z = np.zeros(2)
            self.plot_sev = gui.add_uplot((np.array([0.0, 1.0]), z), ({"label": "t [s]"}, {"label": "total"}),
                                          title="Severity cs_i(t) along the path [C·m/s]", scales=xs, legend=lg,
                                          aspect=1.4)
            self.plot_steer = gui.add_uplot(
                (np.array([0.0, 1.0]), z, z),
                ({"label": "t [s]"}, {"label": "steering δ [°]", "stroke": "#1f77b4", "width": 2},
                 {"label": "command [°]", "stroke": "#ff7f0e", "width": 1}),
                title="Steering angle [°]", scales=xs, legend=lg, aspect=1.6)
            self.plot_speed = gui.add_uplot(
                (np.array([0.0, 1.0]), z, z),
                ({"label": "t [s]"}, {"label": "level 2 [m/s]", "stroke": "#00a0d0", "width": 2},
                 {"label": "level 1 [m/s]", "stroke": "#2828c8", "width": 1}),
                title="Velocity [m/s]", scales=xs, legend=lg, aspect=1.6)
            self.plot_accel = gui.add_uplot(
                (np.array([0.0, 1.0]), z, z),
                ({"label": "t [s]"}, {"label": "level 2 [m/s²]", "stroke": "#00a0d0", "width": 2},
                 {"label": "level 1 [m/s²]", "stroke": "#2828c8", "width": 1}),
                title="Acceleration [m/s²]", scales=xs, legend=lg, aspect=1.6)

        # ---------------------------------------------------------- library tab
        with tabs.add_tab("Library"):
            self.gui_source = gui.add_markdown("")
            self.gui_library = gui.add_dropdown("Scenario", self._library_options())
            self.gui_load = gui.add_button("Load (replaces the working copy; undoable)")
            self.gui_refresh = gui.add_button("Refresh list")
            self.gui_save = gui.add_button("Save as new revision")
            self.gui_export_scn = gui.add_button("Export scenario JSON")
            self.gui_export_res = gui.add_button("Export result JSON")
            self.gui_library_msg = gui.add_markdown(" ")

        self._wire_gui()

    def _preset_cb(self, name: str) -> Callable[[Any], None]:
        def cb(_e: Any) -> None:
            self._after_edit(self.session.apply_preset(name), f"preset {name}")

        return cb

    def _severity_cb(self, kind: str, h: Any) -> Callable[[Any], None]:
        def cb(_e: Any) -> None:
            if not self._syncing:
                self._after_edit(self.session.set_severity(kind, float(h.value)), f"C {kind}")

        return cb

    def _field_cb(self, name: str, h: Any) -> Callable[[Any], None]:
        def cb(_e: Any) -> None:
            self._edit_selected(**{name: float(h.value)})

        return cb

    def _library_options(self) -> tuple[str, ...]:
        entries = self.library.list_entries()
        return tuple(f"{e.id} · rev {e.revision} · {e.name}"[:80] for e in entries) or ("(empty)",)

    def _wire_gui(self) -> None:
        @self.gui_time.on_update
        def _(_e: Any) -> None:
            self.t = float(self.gui_time.value)
            self._mark("time")

        @self.gui_play.on_click
        def _(_e: Any) -> None:
            self.playing = not self.playing

        @self.gui_select.on_update
        def _(_e: Any) -> None:
            if not self._syncing and self.gui_select.value in {o.id for o in self.session.scenario.obstacles}:
                self.select(self.gui_select.value)

        self.gui_kind.on_update(lambda _e: self._edit_kind())
        self.gui_shape.on_update(lambda _e: self._edit_shape())
        for h, name in ((self.gui_length, "length"), (self.gui_width, "width"), (self.gui_speed, "speed"),
                        (self.gui_fuzz, "fuzziness")):
            h.on_update(self._field_cb(name, h))
        self.gui_heading.on_update(lambda _e: self._edit_selected(heading=math.radians(float(self.gui_heading.value))))

        @self.gui_own.on_update
        def _(_e: Any) -> None:
            if self._syncing:
                return
            self.gui_own_value.disabled = not self.gui_own.value
            self._edit_selected(severity=float(self.gui_own_value.value) if self.gui_own.value else None)

        @self.gui_own_value.on_update
        def _(_e: Any) -> None:
            if self.gui_own.value:
                self._edit_selected(severity=float(self.gui_own_value.value))

        @self.gui_delete.on_click
        def _(_e: Any) -> None:
            if self.selected is not None:
                oid = self.selected
                self._after_edit(self.session.delete_obstacle(oid), f"deleted {oid}")

        @self.gui_add.on_click
        def _(_e: Any) -> None:
            e = self.session.scenario.ego
            d = max(10.0, e.speed * self.session.scenario.horizon.duration * 0.6)
            pos = (e.position[0] + d * math.cos(e.heading), e.position[1] + d * math.sin(e.heading))
            out, oid = self.session.add_obstacle(str(self.gui_add_kind.value), pos, e.heading + math.pi)
            self._after_edit(out, f"added {oid} {d:.0f} m ahead of the ego — drag it where you want it")
            if out.ok:
                self.selected = oid

        self.gui_move_static.on_update(lambda _e: self._update_gizmo_visibility())
        self.gui_undo.on_click(lambda _e: self._history(self.session.undo, "undid"))
        self.gui_redo.on_click(lambda _e: self._history(self.session.redo, "redid"))
        self.gui_eps.on_update(lambda _e: None if self._syncing else
                               self._after_edit(self.session.set_epsilon(float(self.gui_eps.value)), "ε"))
        self.gui_duration.on_update(lambda _e: None if self._syncing else self._after_edit(
            self.session.set_horizon(duration=float(self.gui_duration.value)), "horizon"))
        self.gui_steps.on_update(lambda _e: None if self._syncing else self._after_edit(
            self.session.set_horizon(steps=int(self.gui_steps.value)), "steps"))
        self.gui_footprint.on_update(lambda _e: None if self._syncing else self._after_edit(
            self.session.set_footprint(str(self.gui_footprint.value)), "footprint"))
        self.gui_heat.on_update(lambda _e: self._mark("time"))
        self.gui_candidates.on_update(lambda _e: self._mark("plan"))
        self.gui_load.on_click(lambda _e: self._load())
        self.gui_refresh.on_click(lambda _e: setattr(self.gui_library, "options", self._library_options()))
        self.gui_save.on_click(lambda _e: self._save())
        self.gui_export_scn.on_click(lambda _e: self._export_scenario())
        self.gui_export_res.on_click(lambda _e: self._export_result())

    def _edit_kind(self) -> None:
        if self._syncing or self.selected is None:
            return
        from planner.scenario import KIND_DEFAULTS

        kind = ObstacleKind(str(self.gui_kind.value))
        shape, length, width = KIND_DEFAULTS[kind]
        self._edit_selected(kind=kind.value, shape=shape, length=length, width=length if shape == "circle" else width)

    def _edit_shape(self) -> None:
        if self._syncing or self.selected is None:
            return
        o = self.session.scenario.obstacle(self.selected)
        shape = str(self.gui_shape.value)
        self._edit_selected(shape=shape, width=o.length if shape == "circle" else o.width)

    def _history(self, fn: Callable[[], str | None], verb: str) -> None:
        label = fn()
        if label is None:
            self._message("nothing to " + verb[:-1])
            return
        self._message(f"✓ {verb} {label}")
        self.replanner.request(self.session.scenario)

    def _load(self) -> None:
        sid = str(self.gui_library.value).split(" · ")[0]
        try:
            item = self.library.get(sid)
        except KeyError as err:
            self.gui_library_msg.content = f"! {err}"
            return
        self.session.load(item.scenario, (item.id, item.revision, item.builtin))
        self.t = 0.0
        self._syncing = True
        _set(self.gui_time, 0.0)
        self._syncing = False
        self._set_camera(item.scenario)
        self.gui_library_msg.content = f"✓ loaded {item.id} rev {item.revision}"
        self.replanner.request(self.session.scenario)

    def _save(self) -> None:
        src = self.session.source
        scenario = self.session.scenario
        try:
            if src is not None and not src[2]:
                item = self.library.put(src[0], scenario, base_revision=src[1])
            else:
                item = self.library.save_new(scenario)
        except LibraryConflictError as err:
            item = self.library.save_new(scenario)
            self.gui_library_msg.content = f"! {err}. Saved as a new scenario {item.id} instead."
        except LibraryReadOnlyError:
            item = self.library.save_new(scenario)
        else:
            self.gui_library_msg.content = f"✓ saved as {item.id} revision {item.revision}"
        self.session.source = (item.id, item.revision, item.builtin)
        self.gui_library.options = self._library_options()
        self._mark("scenario")

    def _export_scenario(self) -> None:
        data = json.dumps(self.session.scenario.to_json_dict(), indent=2).encode()
        self.client.send_file_download("scenario.json", data, save_immediately=True)

    def _export_result(self) -> None:
        st = self.replanner.state
        if st.result is None or not st.current:
            self.gui_library_msg.content = "! no result for the current working copy yet"
            return
        body = {"scenario": self.session.scenario.to_json_dict(), "result": st.result.to_dict()}
        self.client.send_file_download("result.json", json.dumps(body).encode(), save_immediately=True)

    def _set_camera(self, scenario: Scenario) -> None:
        e = scenario.ego
        reach = min(max(e.speed * scenario.horizon.duration, 10.0), 60.0)
        c, s = math.cos(e.heading), math.sin(e.heading)
        lx, ly = e.position[0] + c * reach * 0.5, e.position[1] + s * reach * 0.5
        # from behind-right of the ego's route, high enough to see the street
        px, py = lx - c * reach * 0.75 + s * reach * 0.55, ly - s * reach * 0.75 - c * reach * 0.55
        cam = self.client.camera
        for _ in range(50):  # the camera state arrives with the client's first message
            try:
                cam.up_direction = (0.0, 0.0, 1.0)
                cam.position = (px, py, reach * 0.8)  # moves look_at along; set look_at after it
                cam.look_at = (lx, ly, 0.0)
                return
            except AssertionError:
                time.sleep(0.1)
