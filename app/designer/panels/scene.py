"""The 3D scene (map, obstacles with their gizmos and motion, the ego, the plan, the heat-map, the
camera) and the Scene tab's own controls (time, play, add, undo/redo).

Every node is created once and then updated by property (``.vertices``, ``.text``, ``.position``,
``.image``); a node is re-created only when its kind of geometry changes (a box becomes a cylinder).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from app.designer import geometry as geo
from app.designer.heatmap import (
    AdaptiveHeatmap,
    ScaleChoice,
    ScaleMode,
    colorize,
    legend_html,
    scene_bounds,
    sharp_texture,
)
from app.designer.panels.base import Panel, PanelContext, set_value
from app.designer.text import md_text
from planner import Obstacle, Scenario
from planner.model.presets import ObstacleKind

STATIC_KINDS = {"building", "bus_station"}


def frame_camera(cam: Any, scenario: Scenario, extra: list[tuple[float, float]] | None = None) -> None:
    """Point the camera ``cam`` at the ego, the ground it can reach and the movable obstacles
    within that reach, and at the ground points ``extra`` [m] (e.g. a sweep board beside the
    street: the view then reaches as far as they are)."""
    e = scenario.ego
    extra = extra or []
    reach = geo.reach_radius(e.speed, e.accel_limits[1], scenario.horizon.duration, e.length)
    reach = max([reach] + [math.hypot(x - e.position[0], y - e.position[1]) for x, y in extra])
    pts = extra + [(o.position[0], o.position[1]) for o in scenario.obstacles if o.kind.value not in STATIC_KINDS]
    position, look_at = geo.frame_view((e.position[0], e.position[1]), e.heading, reach, pts,
                                       fov=float(getattr(cam, "fov", 1.0)))
    cam.up_direction = (0.0, 0.0, 1.0)
    cam.position = position  # moves look_at along; set look_at after it
    cam.look_at = look_at
GROUP_LINES = 5
"""Members a shared label lists by name; the rest are counted."""


def obstacle_labels(scenario: Scenario) -> dict[str, str]:
    """The label text above each obstacle that carries one: obstacles standing close together
    (:func:`app.designer.geometry.label_groups`) share one label, over the one nearest their centre,
    so that no two labels pile up; each line a name and its severity value C ("(own)": the
    obstacle's own C, not its kind's)."""
    obs = scenario.obstacles
    points = [(o.position[0], o.position[1]) for o in obs]

    def c_text(o: Obstacle) -> str:
        return f"C = {scenario.severity_value(o):g}" + (" (own)" if o.severity is not None else "")

    out: dict[str, str] = {}
    for group in geo.label_groups(points):
        members = [obs[i] for i in group]
        if len(members) == 1:
            out[members[0].id] = f"{members[0].display_name}\n{c_text(members[0])}"
            continue
        lines = [f"{o.display_name} · {c_text(o)}" for o in members[:GROUP_LINES]]
        if len(members) > GROUP_LINES:
            lines.append(f"and {len(members) - GROUP_LINES} more")
        out[obs[geo.group_anchor(points, group)].id] = "\n".join(lines)
    return out


LEVEL2_WIDTH = 0.7
"""The chosen path's ribbon [m]."""
LEVEL2_EDGE = 0.15
"""The width [m] of its edge on each side: a wider ribbon under it, in ``geo.LEVEL2_OUTLINE_COLOR``."""
RING_COLOR = (255, 255, 255)
RING_CASING = (35, 35, 70)
"""The uncertainty rings: a white line on a wider dark one, readable on the ground, the road and
every colour of the heat-map (1 sigma solid, 2 sigma dashed: :func:`app.designer.geometry.uncertainty_rings`)."""
RING_Z = 0.07
"""Height [m] of the rings: above the heat-map (0.05 m), under the paths."""


SCALE_CHOICES: dict[str, ScaleMode] = {"fixed: the preset's": "preset", "automatic (this view's maximum)": "automatic",
                                       "fixed: my own top": "custom"}
"""The Scene tab's heat-map scale selector: its words, and the scale each picks (the first: the default)."""
ROOM_SCALE_WORDS = "fixed by the room (facilitator)"
ROOM_SCALE_NOTE = ("In a workshop room the facilitator sets the heat-map scale for every tab of the room, so "
                   "everyone's colours mean the same: it cannot be changed here.")


class ScenePanel(Panel):
    tab = "Scene"

    def __init__(self, ctx: PanelContext, heatmap_budget_s: float = 0.05,
                 on_candidate: Callable[[int, Any], None] | None = None) -> None:
        super().__init__(ctx)
        self.heatmap = AdaptiveHeatmap(budget_s=heatmap_budget_s)
        self.on_candidate = on_candidate
        self._obstacles: dict[str, dict[str, Any]] = {}
        self._motion: dict[str, tuple[Any, tuple[float, ...]]] = {}
        self._rings: dict[str, tuple[Any, Any, bytes]] = {}
        """Per uncertain obstacle: its rings' node, their casing (a child of it) and what they show."""
        self._map_key: str | None = None
        self._ego: Any = None
        self._ego_dims: tuple[float, float] | None = None
        self._plan: dict[str, Any] = {}
        self._candidates: list[Any] = []
        self._plan_key: tuple[Any, ...] | None = None
        self._heat: Any = None
        self._heat_key: tuple[float, ...] | None = None
        self._shown_candidates: list[Any] = []
        self._candidate_label: Any = None
        self.show_candidates: Callable[[], bool] = lambda: True
        self.show_heatmap: Callable[[], bool] = lambda: True
        self.show_plan: Callable[[], bool] = lambda: True
        """False while a room's reveal shows everyone's paths instead of this tab's own."""
        self.show_ego: Callable[[], bool] = lambda: True
        """False while the Choose tab drives a car of its own along each of its two paths."""
        self.room_scale: Callable[[], ScaleChoice | None] = lambda: None
        """The heat-map scale of the room this tab is in (it overrides the tab's own), None: in no room."""
        self._own_scale = ScaleChoice()
        self._scale_drawn: ScaleChoice | None = None

    # ------------------------------------------------------------------ the Scene tab's widgets
    def build(self, gui: Any) -> None:
        ctx = self.ctx
        T = ctx.session.scenario.horizon.duration
        self.time = gui.add_slider("Time t [s]", 0.0, T, 0.05, 0.0,
                                   hint="Moves the ego along the plan and the obstacles along their motion")
        self.play = gui.add_button("Play / pause")
        with gui.add_folder("Add obstacle"):
            self.add_kind = gui.add_dropdown("Kind ", tuple(k.value for k in ObstacleKind), initial_value="pedestrian")
            self.add = gui.add_button("Add ahead of the ego")
        self._build_scale(gui)
        self.undo = gui.add_button("Undo", disabled=True)
        self.redo = gui.add_button("Redo", disabled=True)

        def on_time(_e: Any) -> None:
            ctx.t = float(self.time.value)
            ctx.mark("time")
        self.time.on_update(on_time)

        def on_play(_e: Any) -> None:
            ctx.playing = not ctx.playing
        self.play.on_click(on_play)

        def on_add(_e: Any) -> None:
            e = ctx.session.scenario.ego
            d = max(10.0, e.speed * ctx.session.scenario.horizon.duration * 0.6)
            pos = (e.position[0] + d * math.cos(e.heading), e.position[1] + d * math.sin(e.heading))
            out, oid = ctx.session.add_obstacle(str(self.add_kind.value), pos, e.heading + math.pi)
            ctx.after_edit(out, f"added {oid} {d:.0f} m ahead of the ego — drag it where you want it")
            if out.ok:
                ctx.select(oid)
        self.add.on_click(on_add)

        if ctx.session.fixed is not None:  # a room's scenario: obstacles stay where they are
            self.add.disabled = self.add_kind.disabled = True
        self.undo.on_click(lambda _e: self._history(ctx.session.undo, "undid"))
        self.redo.on_click(lambda _e: self._history(ctx.session.redo, "redid"))

    def _history(self, fn: Callable[[], str | None], verb: str) -> None:
        label = fn()
        if label is None:
            self.ctx.message("nothing to " + verb[:-1])
            return
        self.ctx.message(f"✓ {verb} {md_text(label)}")
        self.ctx.replanner.request(self.ctx.session.scenario)

    def set_time(self, t: float) -> None:
        """Move the time slider (fires its update: the scene follows)."""
        set_value(self.time, t)

    # ------------------------------------------------------------------ rendering
    def render(self, dirty: set[str]) -> None:
        ctx = self.ctx
        scenario = ctx.session.scenario
        state = ctx.replanner.state
        if "scenario" in dirty:
            self._draw_map(scenario)
            self._draw_obstacles(scenario)
            self.time.max = scenario.horizon.duration
            self.undo.disabled = not ctx.session.can_undo
            self.redo.disabled = not ctx.session.can_redo
            self.undo.label = f"Undo {ctx.session.undo_label() or ''}".strip()[:40]
            self.redo.label = f"Redo {ctx.session.redo_label() or ''}".strip()[:40]
        if dirty & {"scenario", "selection"}:
            self._gizmo_visibility()
        if dirty & {"scenario", "time"}:
            self._place_obstacles(scenario)
        if dirty & {"plan", "scenario", "reveal"}:
            self._draw_plan(state)
            if self._candidate_label is not None and "scenario" in dirty:  # it was about the old scene
                self._candidate_label.remove()
                self._candidate_label = None
        if dirty & {"plan", "scenario", "time"}:
            self._place_ego(scenario, state)
        if "room" in dirty:
            self._show_scale_source()
        if "heat" in dirty:  # a pass of its own (ClientDesigner): it never holds up the path
            self._draw_heatmap(scenario, state)

    def _draw_map(self, scenario: Scenario) -> None:
        key = scenario.map.model_dump_json()
        if key == self._map_key:
            return
        self._map_key = key
        sc = self.ctx.client.scene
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
        for oid in list(self._obstacles):
            if oid not in present:
                self._obstacles.pop(oid)["gizmo"].remove()
        for oid in list(self._motion):
            if oid not in present:
                self._motion.pop(oid)[0].remove()
        for oid in list(self._rings):
            if oid not in present:
                self._rings.pop(oid)[0].remove()
        labels = obstacle_labels(scenario)
        for o in scenario.obstacles:
            nodes = self._obstacles.get(o.id)
            solid = "box" if o.shape == "rectangle" else "cylinder"
            if nodes is None or nodes["solid"] != solid or nodes["kind"] != o.kind.value:
                if nodes is not None:
                    nodes["gizmo"].remove()
                nodes = self._add_obstacle(o)
                self._obstacles[o.id] = nodes
            self._update_obstacle(nodes, o, labels.get(o.id))
            self._draw_motion(o, scenario.horizon.duration)
            self._draw_uncertainty(o, scenario.horizon.duration)

    def _add_obstacle(self, o: Obstacle) -> dict[str, Any]:
        sc = self.ctx.client.scene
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
            nose = sc.add_box(f"/obs/{o.id}/nose", color=(255, 255, 255), dimensions=(0.4, 0.6, 0.12),
                              position=(0.0, 0.0, h + 0.06))
        else:
            body = sc.add_cylinder(f"/obs/{o.id}/body", radius=0.5, height=h, color=color,
                                   scale=(o.length, o.width, 1.0), position=(0.0, 0.0, h / 2), opacity=opacity,
                                   wxyz=(math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0))
            nose = sc.add_box(f"/obs/{o.id}/nose", color=(255, 255, 255), dimensions=(0.35, 0.12, 0.12),
                              position=(0.0, 0.0, h * 0.8))
        label = sc.add_label(f"/obs/{o.id}/label", o.display_name, position=(0.0, 0.0, h + 0.4), anchor="bottom-center",
                             font_screen_scale=0.8)
        ctx = self.ctx

        def on_body_click(_event: Any, oid: str = o.id) -> None:
            ctx.select(oid)
        body.on_click(on_body_click)

        @gizmo.on_update
        async def _(event: viser.TransformControlsEvent, oid: str = o.id) -> None:
            # async: viser runs these in message order on its loop (plain callbacks may run out of
            # order on its pool); the pose is read here and handled in order on the input thread
            g = event.target
            ctx.inputs.put((oid, g, event.phase, float(g.position[0]), float(g.position[1]), geo.wxyz_yaw(g.wxyz)))

        return {"gizmo": gizmo, "body": body, "nose": nose, "label": label, "solid": "box" if o.shape == "rectangle"
                else "cylinder", "kind": kind, "look": None}

    def _update_obstacle(self, nodes: dict[str, Any], o: Obstacle, label: str | None) -> None:
        """Size the obstacle's body and show ``label`` above it (None: its group's label stands on another)."""
        h = geo.KIND_HEIGHTS[o.kind.value]
        look = (o.length, o.width, label)
        if nodes["look"] == look:
            return
        nodes["look"] = look
        if nodes["solid"] == "box":
            nodes["body"].dimensions = (o.length, o.width, h)
            nl = min(0.4, o.length * 0.15)
            nodes["nose"].dimensions = (nl, o.width * 0.6, 0.12)
            nodes["nose"].position = (o.length / 2 - nl / 2, 0.0, h + 0.06)
        else:
            nodes["body"].scale = (o.length, o.width, 1.0)
            nodes["nose"].position = (o.length / 2 + 0.1, 0.0, h * 0.8)
        nodes["label"].visible = label is not None
        if label is not None:
            nodes["label"].text = label
            nodes["label"].position = (0.0, 0.0, h + 0.4)

    def _draw_motion(self, o: Obstacle, duration: float) -> None:
        pts = geo.motion_points(o, duration)
        old = self._motion.get(o.id)
        if pts is None:
            if old is not None:
                self._motion.pop(o.id)[0].remove()
            return
        key = (float(pts[0][0]), float(pts[0][1]), float(pts[-1][0]), float(pts[-1][1]))
        if old is not None and old[1] == key:
            return
        seg = np.array([[[*pts[0], 0.25], [*pts[-1], 0.25]]], dtype=np.float32)
        if old is not None:
            old[0].points = seg
            self._motion[o.id] = (old[0], key)
            return
        # where the obstacle goes over the horizon: an arrow from its start to its end position
        node = self.ctx.client.scene.add_arrows(f"/motion/{o.id}", seg, geo.KIND_COLORS[o.kind.value],
                                                shaft_radius=0.08, head_radius=0.3, head_length=0.8)
        self._motion[o.id] = (node, key)

    def _draw_uncertainty(self, o: Obstacle, duration: float) -> None:
        """An uncertain obstacle's rings (1 and 2 sigma of its centre at a few times of the
        horizon, :func:`app.designer.geometry.uncertainty_rings`) as node ``/uncertainty/<id>`` over
        its casing; a certain one has none."""
        segs, _ks = geo.uncertainty_rings(o, duration)
        old = self._rings.get(o.id)
        if len(segs) == 0:
            if old is not None:
                self._rings.pop(o.id)[0].remove()  # and its casing, a child
            return
        points = geo.lift(segs, RING_Z + 0.005)
        key = points.tobytes()
        if old is not None and old[2] == key:
            return
        casing = geo.lift(segs, RING_Z)
        if old is not None:
            old[0].points, old[1].points = points, casing
            self._rings[o.id] = (old[0], old[1], key)
            return
        sc = self.ctx.client.scene
        node = sc.add_line_segments(f"/uncertainty/{o.id}", points, RING_COLOR, thickness=0.045)
        under = sc.add_line_segments(f"/uncertainty/{o.id}/casing", casing, RING_CASING, thickness=0.09)
        self._rings[o.id] = (node, under, key)

    def _gizmo_visibility(self) -> None:
        """Drag handles on the selected obstacle only (a click on an obstacle selects it); none in a
        room's scenario, where nothing moves."""
        fixed = self.ctx.session.fixed is not None
        for oid, nodes in self._obstacles.items():
            visible = not fixed and oid == self.ctx.selected
            nodes["gizmo"].disable_rotations = not visible
            nodes["gizmo"].disable_axes = not visible
            nodes["gizmo"].disable_sliders = not visible

    def _place_obstacles(self, scenario: Scenario) -> None:
        for o in scenario.obstacles:
            nodes = self._obstacles.get(o.id)
            if nodes is None or o.id == self.ctx.dragging:
                continue
            x, y, h = geo.obstacle_pose(o, self.ctx.t)
            nodes["gizmo"].position = (x, y, 0.0)
            nodes["gizmo"].wxyz = geo.yaw_wxyz(h)

    # ------------------------------------------------------------------ ego and plan
    def _place_ego(self, scenario: Scenario, state: Any) -> None:
        e = scenario.ego
        if state.result is not None and state.status != "failed":
            x, y, h, _v = geo.plan_pose(state.result, self.ctx.t)
        else:
            x, y, h = e.position[0], e.position[1], e.heading
        cx, cy = geo.body_center(x, y, h, e.wheelbase)
        sc = self.ctx.client.scene
        if self._ego is None or self._ego_dims != (e.length, e.width):
            self._ego_dims = (e.length, e.width)
            self._ego = sc.add_box("/ego", color=geo.EGO_COLOR, dimensions=(e.length, e.width, 1.5))
            sc.add_box("/ego/windscreen", color=(20, 40, 30), dimensions=(0.5, e.width * 0.9, 0.3),
                       position=(e.length * 0.15, 0.0, 0.7))
            sc.add_label("/ego/label", "ego", position=(0.0, 0.0, 2.0), anchor="bottom-center", font_screen_scale=0.9)
        self._ego.position = (cx, cy, 0.75)
        self._ego.wxyz = geo.yaw_wxyz(h)
        self._ego.visible = bool(self.show_ego())

    def _mesh(self, name: str, v: np.ndarray, f: np.ndarray, **props: Any) -> Any:
        """The ribbon node ``name``: created once, then its vertices, faces and look updated."""
        node = self._plan.get(name)
        if node is None:
            node = self.ctx.client.scene.add_mesh_simple(name, v, f, side="double", cast_shadow=False,
                                                         receive_shadow=False, **props)
            self._plan[name] = node
            return node
        node.vertices = v
        node.faces = f
        for k, val in props.items():
            setattr(node, k, val)
        node.visible = True
        return node

    def _draw_plan(self, state: Any) -> None:
        result = state.result
        show_cands = bool(self.show_candidates())
        shown = bool(self.show_plan())
        key = (state.result_generation, id(result), state.current, state.status, show_cands, shown)
        if key == self._plan_key:
            return
        self._plan_key = key
        if result is None or state.status in ("failed", "error") or not shown:
            for n in [*self._plan.values(), *self._candidates]:
                n.visible = False
            return
        stale = not state.current
        cands = result.candidates if show_cands else []
        for i, cand in enumerate(cands):
            tr = cand.trajectory
            v, f = geo.ribbon(tr.states[:, 0], tr.states[:, 1], 0.18, 0.06 + 0.002 * i)
            if i < len(self._candidates):
                node = self._candidates[i]
                node.vertices, node.faces, node.visible = v, f, True
            else:
                node = self.ctx.client.scene.add_mesh_simple(
                    f"/plan/candidate{i}", v, f, color=geo.CANDIDATE_COLOR, opacity=0.35, side="double",
                    cast_shadow=False, receive_shadow=False)
                node.on_click(self._candidate_cb(i))
                self._candidates.append(node)
        for node in self._candidates[len(cands):]:
            node.visible = False
        self._shown_candidates = list(cands)
        l1 = result.level1.states
        v, f = geo.ribbon(l1[:, 0], l1[:, 1], 0.3, 0.09)
        self._mesh("/plan/level1", v, f, color=geo.LEVEL1_COLOR, opacity=0.4 if stale else 0.9)
        l2 = result.level2.states
        opacity = 0.35 if stale else 1.0
        v, f = geo.ribbon(l2[:, 0], l2[:, 1], LEVEL2_WIDTH + 2 * LEVEL2_EDGE, 0.10)
        self._mesh("/plan/level2_outline", v, f, color=geo.LEVEL2_OUTLINE_COLOR, opacity=opacity)
        v, f = geo.ribbon(l2[:, 0], l2[:, 1], LEVEL2_WIDTH, 0.11)
        self._mesh("/plan/level2", v, f, color=geo.LEVEL2_COLOR, opacity=opacity)
        x, y = geo.clear_spot(l2[len(l2) // 2:, :2], [o.position for o in self.ctx.session.scenario.obstacles])
        following = result.info.get("phase") == "following"
        text = "re-planning…" if stale else ("following your drag" if following else "")
        label = self._plan.get("/plan/end")
        if label is None:
            self._plan["/plan/end"] = self.ctx.client.scene.add_label(
                "/plan/end", text, position=(x, y, 0.6), anchor="bottom-center", font_screen_scale=0.8)
        else:
            label.text, label.position, label.visible = text, (x, y, 0.6), bool(text)

    def _candidate_cb(self, i: int) -> Callable[[Any], None]:
        def cb(_e: Any) -> None:
            cands = self._shown_candidates
            if i < len(cands):
                self.show_candidate(i, cands[i])

        return cb

    def show_candidate(self, index: int, cand: Any) -> None:
        """Say a clicked start's J1 at its end, until the next edit or plan."""
        tr = cand.trajectory
        self._candidate_label = self.ctx.client.scene.add_label(
            "/plan/candidate_label", f"start '{cand.seed}': J1 = {cand.J1:.4g} ({cand.status})",
            position=(tr.states[-1, 0], tr.states[-1, 1], 0.8), anchor="bottom-center")
        if self.on_candidate is not None:
            self.on_candidate(index, cand)

    # ------------------------------------------------------------------ heat-map
    def _build_scale(self, gui: Any) -> None:
        """The heat-map's colour scale: the preset's (comparable across edits), automatic, or a top of
        one's own (:class:`app.designer.heatmap.ScaleChoice`)."""
        self.scale = gui.add_dropdown("Heat-map scale", tuple(SCALE_CHOICES), hint=(
            "Which value gets the top colour. Fixed: the same colour means the same severity after every edit"))
        self.scale_top = gui.add_number("Heat-map top [C·m/s]", 1000.0, min=1.0, step=10.0, visible=False,
                                        hint="The severity that gets the top colour; above it, the top colour")
        self.scale_note = gui.add_markdown(" ")
        self.scale.on_update(lambda _e: self._scale_chosen())
        self.scale_top.on_update(lambda _e: self._scale_chosen())

    def _scale_chosen(self) -> None:
        """The selector or the top changed: the tab's own scale takes them (a bad top is refused)."""
        mode = SCALE_CHOICES.get(str(self.scale.value))
        if mode is None or self.room_scale() is not None:
            return
        self.scale_top.visible = mode == "custom"
        try:
            self._own_scale = ScaleChoice(mode, self.scale_top.value if mode == "custom" else None)
        except ValueError as err:
            self.scale_note.content = f"! {md_text(err)}"
            return
        self.scale_note.content = " "
        self.ctx.mark("heat")

    def scale_choice(self) -> ScaleChoice:
        """The scale the heat-map is drawn on: the room's, else the tab's own."""
        return self.room_scale() or self._own_scale

    def _show_scale_source(self) -> None:
        """In a room the selector says the room's scale is in force (and the heat-map follows a change of it)."""
        if self.room_scale() is not None:
            self.scale.options = (ROOM_SCALE_WORDS,)
            self.scale.disabled, self.scale_top.visible = True, False
            self.scale_note.content = ROOM_SCALE_NOTE
        if self.scale_choice() != self._scale_drawn:
            self.ctx.mark("heat")

    def _draw_heatmap(self, scenario: Scenario, state: Any) -> None:
        if not self.show_heatmap():
            if self._heat is not None:
                self._heat.visible = False
            return
        if state.result is not None and state.status != "failed":
            _x, _y, h, v = geo.plan_pose(state.result, self.ctx.t)
        else:
            h, v = scenario.ego.heading, scenario.ego.speed
        self._scale_drawn = scale = self.scale_choice()
        frame = self.heatmap.compute(scenario, self.ctx.t, ego_speed=v, ego_heading=h, scale=scale,
                                     preset_from=self.ctx.session.origin)
        img = sharp_texture(colorize(frame.values, frame.vmax))
        b = frame.bounds
        key = (b.x0, b.x1, b.y0, b.y1)
        if self._heat is None or key != self._heat_key:
            self._heat_key = key
            cx, cy = b.center
            self._heat = self.ctx.client.scene.add_image(
                "/heatmap", img, render_width=b.x1 - b.x0, render_height=b.y1 - b.y0, format="png",
                position=(cx, cy, 0.05), cast_shadow=False, receive_shadow=False)
        else:
            self._heat.image = img
            self._heat.visible = True
        self.ctx.legend_fn(legend_html(frame.scale, frame.cell, self.ctx.t) + (
            f"<div style='font-size:0.75em;color:#666'>update {frame.elapsed_s * 1000:.0f} ms "
            f"({frame.values.size} cells)</div>"))

    # ------------------------------------------------------------------ camera
    def frame_camera(self, scenario: Scenario) -> None:
        """Point this participant's camera at the ego and the obstacles it can reach."""
        frame_camera(self.ctx.client.camera, scenario)
