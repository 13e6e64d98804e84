"""CommonRoad scenarios in and out: a thin mapping between CommonRoad XML and :class:`planner.Scenario`.

Needs the optional extra ``csplan[commonroad]`` (``commonroad-io`` 2026.1), imported lazily, so the
core planner runs without it.  Conventions of the mapping:

* **Ego**: the planning problem's initial state (position, orientation, velocity).  CommonRoad's
  reference point is the vehicle centre; ours is the rear-axle midpoint, ``wheelbase / 2`` behind
  the centre.  CommonRoad files carry no ego vehicle parameters: the size comes from the ego's own
  copy among the obstacles when the file has one, else from :data:`DEFAULT_VEHICLE` (CommonRoad
  vehicle type 2, BMW 320i: 4.508 x 1.610 m, wheelbase 2.578 m); the wheelbase scales with the length.
* **Obstacles**: dynamic, static and environment obstacles (road boundaries and phantoms only on
  request), kinds from :data:`TYPE_TO_KIND`, shapes: rectangle -> rectangle, circle -> circle,
  polygon -> its minimum-area enclosing rectangle.  Trajectory predictions become our timed
  ``trajectory`` over the horizon; set-based predictions the rectangle (or circle) that covers
  every time step's occupancy, at the centre of that step's enclosing rectangle (conservative).
  Outside the times a file gives, an obstacle rests at its first or last pose (CommonRoad: absent).
  The ego's own copy (same id as the planning problem, or at the ego's start at t = 0) is dropped.
* **Map**: each lanelet -> a map area (road, sidewalk, crosswalk by lanelet type) and a lane;
  lanelet borders -> markings (dashed or solid as the file says; "unknown" between two lanelets:
  dashed beside one of the same direction, solid beside the opposite direction) or road edges
  (borders without a neighbour).
* **Horizon**: the file's time step; up to the planning problem's latest goal time or ``duration``,
  capped by ``max_duration`` and ``max_steps`` (the service limits).

Errors (not XML, not CommonRoad, a format version commonroad-io cannot read, no planning problem,
an unknown problem id) raise :class:`planner.errors.ScenarioError` naming the file and element.
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
import tempfile
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import ScenarioError
from planner.model.presets import ObstacleKind
from planner.model.scenario import MAX_SPEED, ImportSource, Scenario, parse_scenario
from planner.result import Trajectory

COMMONROAD_IO_VERSION = "2026.1"

TYPE_TO_KIND: dict[str, ObstacleKind] = {
    "car": ObstacleKind.CAR,
    "taxi": ObstacleKind.CAR,
    "priorityVehicle": ObstacleKind.CAR,
    "parkedVehicle": ObstacleKind.CAR,
    "truck": ObstacleKind.TRUCK,
    "train": ObstacleKind.TRUCK,
    "bus": ObstacleKind.BUS,
    "bicycle": ObstacleKind.BICYCLE,
    "motorcycle": ObstacleKind.BICYCLE,
    "pedestrian": ObstacleKind.PEDESTRIAN,
    "building": ObstacleKind.BUILDING,
    "constructionZone": ObstacleKind.BUILDING,
    "median_strip": ObstacleKind.BUILDING,
    "roadBoundary": ObstacleKind.BUILDING,
    "pillar": ObstacleKind.TREE,
    "unknown": ObstacleKind.UNKNOWN,
    "phantom": ObstacleKind.UNKNOWN,
}
"""CommonRoad ``ObstacleType`` value -> our kind (whose severity C the preset gives).

A parked vehicle is a car (C of a car, standing still); a motorcycle is a two-wheeler with an
unprotected rider like a bicycle; taxis and priority vehicles are cars; trains are heavy like
trucks; a pillar is a rigid post like a tree; buildings, construction zones, median strips and
road boundaries are rigid like buildings; phantoms (occluded, maybe nothing) are unknown.  The
CommonRoad type itself is kept in ``Obstacle.source_type`` for the export."""

KIND_TO_TYPE: dict[ObstacleKind, str] = {
    ObstacleKind.CAR: "car",
    ObstacleKind.TRUCK: "truck",
    ObstacleKind.BUS: "bus",
    ObstacleKind.BICYCLE: "bicycle",
    ObstacleKind.PEDESTRIAN: "pedestrian",
    ObstacleKind.BUILDING: "building",
    ObstacleKind.BUS_STATION: "building",
    ObstacleKind.TREE: "pillar",
    ObstacleKind.UNKNOWN: "unknown",
}
"""Our kind -> CommonRoad type, for obstacles that were not imported (no ``source_type``)."""


@dataclass(frozen=True)
class Vehicle:
    length: float
    width: float
    wheelbase: float


DEFAULT_VEHICLE = Vehicle(4.508, 1.610, 2.578)
"""CommonRoad vehicle type 2 (BMW 320i, ``vehiclemodels.parameters_vehicle2``): l, w, a + b [m]."""
SOLUTION_VEHICLE_TYPE = "BMW_320i"
EGO_COPY_DISTANCE = 0.5
EGO_COPY_HEADING = 0.35
"""An obstacle within this distance [m] and heading difference [rad] of the ego's start at t = 0 is
the ego's own copy (or one with the planning problem's id)."""
MIN_SIZE = 0.05
"""Smallest side [m] given to a degenerate (flat) shape."""


# --------------------------------------------------------------------------- reading


@contextlib.contextmanager
def _quiet() -> Iterator[list[str]]:
    """Collect commonroad-io's warnings and log lines instead of printing them."""
    notes: list[str] = []
    logger = logging.getLogger("commonroad")
    handler = logging.Handler(logging.WARNING)
    handler.emit = lambda record: notes.append(record.getMessage())  # type: ignore[method-assign]
    old_level, old_prop = logger.level, logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield notes
        notes.extend(str(w.message) for w in caught)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)
        logger.propagate = old_prop


def _header(data: bytes, name: str) -> dict[str, str]:
    if re.search(rb"<!\s*(DOCTYPE|ENTITY)", data[:1_000_000], flags=re.IGNORECASE):
        # CommonRoad files have no DTD; entities could pull local files into error messages (XXE)
        raise ScenarioError([("", "DOCTYPE and entity declarations are not allowed in a CommonRoad file")], name)
    try:
        root = ET.fromstring(data)
    except ET.ParseError as err:
        raise ScenarioError([("", f"not XML: {err}")], name) from None
    tag = root.tag.rsplit("}", 1)[-1]
    if tag != "commonRoad":
        raise ScenarioError([("", f"not CommonRoad XML: the root element is <{tag}>, not <commonRoad>")], name)
    if (bad := _unbounded_orientation(root)) is not None:
        raise ScenarioError([("commonRoad", f"an orientation of {bad} rad; at most {MAX_ORIENTATION:g} in magnitude")],
                            name)
    return dict(root.attrib)


MAX_ORIENTATION = 100.0
"""Largest |orientation| [rad] let through to commonroad-io: it normalises an angle by subtracting
2 pi in a loop, which never ends for infinity or 1e300 (a request that never answers, a core spinning)."""


def _unbounded_orientation(root: ET.Element) -> str | None:
    """The first ``<orientation>`` value commonroad-io could not normalise in reasonable time, or None."""
    for element in root.iter():
        if not isinstance(element.tag, str) or element.tag.rsplit("}", 1)[-1] != "orientation":
            continue
        for value in element.iter():
            text = (value.text or "").strip()
            try:
                angle = float(text)
            except ValueError:
                continue
            if not math.isfinite(angle) or abs(angle) > MAX_ORIENTATION:
                return text[:40]
    return None


def read_commonroad(source: str | Path | bytes, name: str | None = None) -> tuple[Any, Any, dict[str, str]]:
    """commonroad-io's ``(Scenario, PlanningProblemSet)`` and the ``<commonRoad>`` header attributes.

    ``source``: a path or the file's bytes (then ``name`` names it in messages).
    """
    if isinstance(source, bytes):
        data, label = source, name or "<upload>"
    else:
        label = name or str(source)
        try:
            data = Path(source).read_bytes()
        except OSError as err:
            raise ScenarioError([("", f"cannot read file: {err.strerror or err}")], label) from None
    header = _header(data, label)
    try:
        import commonroad
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError:
        raise ScenarioError([("", "CommonRoad import needs the extra: pip install 'csplan[commonroad]'")],
                            label) from None
    version = header.get("commonRoadVersion", "")
    supported = sorted(commonroad.SUPPORTED_COMMONROAD_VERSIONS)
    if version not in supported:
        raise ScenarioError([("commonRoad.commonRoadVersion", (
            f"format version {version or '(none)'!r} cannot be read by commonroad-io {COMMONROAD_IO_VERSION} "
            f"(it reads {', '.join(supported)})"))], label)
    with tempfile.TemporaryDirectory(prefix="csplan-cr-") as tmp:
        path = Path(tmp) / "scenario.xml"
        path.write_bytes(data)
        try:
            with _quiet():
                scenario, problems = CommonRoadFileReader(str(path)).open()
        except Exception as err:  # commonroad-io signals bad content by assert, KeyError, ValueError, ...
            msg = str(err).replace(str(path), label).strip() or type(err).__name__
            raise ScenarioError([("commonRoad", f"commonroad-io {COMMONROAD_IO_VERSION} cannot read it "
                                                f"({type(err).__name__}): {msg[:500]}")], label) from None
    return scenario, problems, header


# --------------------------------------------------------------------------- geometry helpers


def _min_rect(points: np.ndarray) -> tuple[float, float, float, float, float]:
    """Minimum-area enclosing rectangle of points: ``(cx, cy, angle, length, width)``, length >= width."""
    import shapely

    pts = np.asarray(points, dtype=float)
    rect = shapely.MultiPoint([tuple(p) for p in pts]).minimum_rotated_rectangle
    if rect.geom_type != "Polygon":  # collinear or a single point
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        d = hi - lo
        angle = math.atan2(d[1], d[0]) if np.hypot(*d) > 0 else 0.0
        c = (lo + hi) / 2.0
        return float(c[0]), float(c[1]), angle, max(float(np.hypot(*d)), MIN_SIZE), MIN_SIZE
    corners = np.asarray(rect.exterior.coords)[:4]
    e1, e2 = corners[1] - corners[0], corners[2] - corners[1]
    l1, l2 = float(np.hypot(*e1)), float(np.hypot(*e2))
    if l2 > l1:
        e1, l1, l2 = e2, l2, l1
    c = corners.mean(axis=0)
    return float(c[0]), float(c[1]), math.atan2(e1[1], e1[0]), max(l1, MIN_SIZE), max(l2, MIN_SIZE)


@dataclass(frozen=True)
class _Body:
    """A CommonRoad shape in its obstacle's frame: our shape, size and the centre's offset."""

    shape: str  # circle or rectangle
    length: float
    width: float
    dx: float = 0.0  # centre in the obstacle frame [m]
    dy: float = 0.0
    dheading: float = 0.0

    def pose(self, x: float, y: float, heading: float) -> tuple[float, float, float]:
        c, s = math.cos(heading), math.sin(heading)
        return x + c * self.dx - s * self.dy, y + s * self.dx + c * self.dy, heading + self.dheading


def _body(shape: Any, label: str) -> _Body:
    name = type(shape).__name__
    if hasattr(shape, "radius"):
        d = 2.0 * float(shape.radius)
        return _Body("circle", d, d)
    if hasattr(shape, "vertices") and not hasattr(shape, "length"):
        cx, cy, ang, length, width = _min_rect(np.asarray(shape.vertices, dtype=float))
        return _Body("rectangle", length, width, cx, cy, ang)
    if hasattr(shape, "length") and hasattr(shape, "width"):
        shift = float(getattr(shape, "origin_x_shift", 0.0) or 0.0)
        length = float(getattr(shape, "total_length", shape.length))
        return _Body("rectangle", length, float(shape.width), -shift)
    raise ScenarioError([(label, f"shape {name} is not supported")])


def _occupancy_rect(occ: Any) -> tuple[str, float, float, float, float, float]:
    """(shape, cx, cy, heading, length, width) of one occupancy's enclosing rectangle (or circle)."""
    if hasattr(occ, "radius") and hasattr(occ, "circle_center"):
        d = 2.0 * float(occ.radius)
        return "circle", float(occ.circle_center.x), float(occ.circle_center.y), 0.0, d, d
    if hasattr(occ, "rect_center"):
        return ("rectangle", float(occ.rect_center.x), float(occ.rect_center.y), float(occ.orientation),
                float(occ.length), float(occ.width))
    geom = occ.shapely_object
    pts = np.asarray(geom.convex_hull.exterior.coords) if geom.geom_type != "Point" else np.asarray(geom.coords)
    cx, cy, ang, length, width = _min_rect(pts)
    return "rectangle", cx, cy, ang, length, width


def _time_step(ts: Any) -> int:
    """A time step given as an int or an Interval: its start (set-based occupancies) as int."""
    return int(getattr(ts, "start", ts))


def _goal_end(problem: Any) -> int | None:
    ends = []
    for st in problem.goal.state_list:
        ts = getattr(st, "time_step", None)
        if ts is not None:
            ends.append(int(math.floor(float(getattr(ts, "end", ts)))))
    return max(ends) if ends else None


def _unwrap_step(prev: float | None, angle: float, period: float) -> float:
    if prev is None:
        return angle
    return angle + period * round((prev - angle) / period)


# --------------------------------------------------------------------------- import


def _obstacle_type(o: Any) -> str:
    t = getattr(o, "obstacle_type", None)
    return str(getattr(t, "value", t or "unknown"))


def _trajectory_obstacle(o: Any, body: _Body, t0: int, t_end: int, dt: float) -> list[tuple[float, ...]]:
    states = [o.initial_state]
    pred = getattr(o, "prediction", None)
    if pred is not None and hasattr(pred, "trajectory"):
        states += list(pred.trajectory.state_list)
    out: list[tuple[float, ...]] = []
    prev: float | None = None
    for st in sorted(states, key=lambda s: int(s.time_step)):
        k = int(st.time_step)
        if t0 <= k <= t_end:
            x, y, h = body.pose(float(st.position[0]), float(st.position[1]), float(getattr(st, "orientation", 0.0)))
            h = _unwrap_step(prev, h, 2.0 * math.pi)
            prev = h
            out.append(((k - t0) * dt, x, y, h))
    return out


def _set_based(occupancies: dict[Any, Any], t0: int, t_end: int, dt: float
               ) -> tuple[str, float, float, list[tuple[float, ...]]]:
    """Shape, length, width and poses covering each step's occupancy (rectangles: the largest sides)."""
    rows = []
    for ts, occ in sorted(occupancies.items(), key=lambda kv: _time_step(kv[0])):
        k = _time_step(ts)
        if t0 <= k <= t_end:
            rows.append((k, *_occupancy_rect(occ)))
    if not rows:
        return "rectangle", 1.0, 1.0, []
    circles = all(r[1] == "circle" for r in rows)
    length = max(r[5] for r in rows)
    width = max(r[6] for r in rows)
    poses: list[tuple[float, ...]] = []
    prev: float | None = None
    for k, _shape, cx, cy, h, _ln, _wd in rows:
        h = _unwrap_step(prev, h, math.pi)  # an enclosing rectangle's heading is defined modulo pi
        prev = h
        poses.append(((k - t0) * dt, cx, cy, h))
    return ("circle" if circles else "rectangle"), length, (length if circles else width), poses


def _ego_copy_reason(o: Any, problem_id: int, init: Any) -> str | None:
    """Why ``o`` is the ego's own copy: its id, or a trajectory starting at the ego's initial state."""
    if int(o.obstacle_id) == int(problem_id):
        return "same id as the planning problem"
    if type(getattr(o, "prediction", None)).__name__ == "SetBasedPrediction":
        return None  # a set-based prediction is somebody else's reachable set
    st = o.initial_state
    gap = np.hypot(*(np.asarray(st.position, dtype=float) - np.asarray(init.position, dtype=float)))
    dh = abs(math.remainder(float(getattr(st, "orientation", 0.0)) - float(getattr(init, "orientation", 0.0)),
                            2.0 * math.pi))
    if int(st.time_step) == int(init.time_step) and gap < EGO_COPY_DISTANCE and dh < EGO_COPY_HEADING:
        return f"at the ego's start at t = 0 (within {EGO_COPY_DISTANCE} m and {EGO_COPY_HEADING} rad)"
    return None


def _marking_style(marking: Any, adjacent: Any, same_direction: Any) -> str | None:
    value = str(getattr(marking, "value", marking or "unknown"))
    if value in ("dashed", "broad_dashed", "dashed_dashed"):
        return "dashed"
    if value in ("solid", "broad_solid", "solid_solid", "solid_dashed", "dashed_solid", "curb"):
        return "solid"
    if value in ("no_marking", "lowered_curb"):
        return None
    if adjacent is None:  # unknown, at the road's edge: drawn as a road edge only
        return None
    return "dashed" if same_direction else "solid"


def _decimate(points: np.ndarray, limit: int) -> np.ndarray:
    if len(points) <= limit:
        return points
    idx = np.unique(np.linspace(0, len(points) - 1, limit).round().astype(int))
    return np.asarray(points[idx], dtype=float)


def _road_map(network: Any, notes: list[str]) -> dict[str, Any]:
    areas: list[dict[str, Any]] = []
    lanes: list[dict[str, Any]] = []
    markings: list[dict[str, Any]] = []
    edges: list[list[list[float]]] = []
    seen: set[tuple[float, ...]] = set()

    def key(pts: np.ndarray) -> tuple[float, ...]:
        a, b = tuple(np.round(pts[0], 2)), tuple(np.round(pts[-1], 2))
        return (*min(a, b), *max(a, b), float(len(pts)))

    for ll in network.lanelets:
        left = np.asarray(ll.left_vertices, dtype=float)
        right = np.asarray(ll.right_vertices, dtype=float)
        types = {str(getattr(t, "value", t)) for t in (ll.lanelet_type or set())}
        kind = "sidewalk" if "sidewalk" in types else "crosswalk" if "crosswalk" in types else "road"
        half = 500
        poly = np.vstack([_decimate(left, half), _decimate(right, half)[::-1]])
        areas.append({"kind": kind, "polygon": poly.tolist()})
        centre = np.asarray(ll.center_vertices, dtype=float)
        width = float(np.mean(np.hypot(*(left - right).T))) if len(left) == len(right) else 3.5
        lanes.append({"id": f"lanelet{ll.lanelet_id}", "centerline": _decimate(centre, 1000).tolist(),
                      "width": min(max(width, 0.1), 200.0)})
        for pts, marking, adj, same in (
            (left, ll.line_marking_left_vertices, ll.adj_left, ll.adj_left_same_direction),
            (right, ll.line_marking_right_vertices, ll.adj_right, ll.adj_right_same_direction),
        ):
            k = key(pts)
            if k in seen:
                continue
            seen.add(k)
            line = _decimate(pts, 1000).tolist()
            style = _marking_style(marking, adj, same)
            if style is not None:
                markings.append({"points": line, "style": style})
            if adj is None:
                edges.append(line)
    limits: list[tuple[str, list[Any], int]] = [("areas", areas, 500), ("lanes", lanes, 200),
                                                ("markings", markings, 500), ("road_edges", edges, 200)]
    for what, items, cap in limits:
        if len(items) > cap:
            notes.append(f"map: kept the first {cap} of {len(items)} {what} (the model's limit)")
            del items[cap:]
    return {"areas": areas, "lanes": lanes, "markings": markings, "road_edges": edges}


def import_commonroad(
    source: str | Path | bytes,
    *,
    problem_id: int | None = None,
    preset: str = "setting_1",
    duration: float | None = None,
    max_duration: float = 15.0,
    max_steps: int = 400,
    keep_road_boundaries: bool = False,
    keep_phantoms: bool = False,
    drivable_area: str = "none",
    name: str | None = None,
) -> Scenario:
    """A CommonRoad XML file as a :class:`Scenario` (see the module docstring for the mapping).

    ``source``: a path or the file's bytes (``name`` names it in messages); ``problem_id``: the
    planning problem (default: the first, by file order); ``preset``: the severity preset;
    ``duration`` [s]: the time window from the problem's initial time (default: up to its latest
    goal time), capped by ``max_duration`` [s] and ``max_steps`` steps of the file's time step;
    road boundaries and phantoms are skipped unless kept; ``drivable_area`` is the scenario's.
    ``source.notes`` of the result lists what was dropped or approximated and which problem was used.
    Anything commonroad-io reads but the mapping cannot handle is a :class:`ScenarioError` too.
    """
    label = name or (Path(source).name if not isinstance(source, bytes) else "<upload>")
    try:
        return _import(source, problem_id=problem_id, preset=preset, duration=duration, max_duration=max_duration,
                       max_steps=max_steps, keep_road_boundaries=keep_road_boundaries, keep_phantoms=keep_phantoms,
                       drivable_area=drivable_area, label=label)
    except ScenarioError:
        raise
    except (AttributeError, TypeError, ValueError, IndexError, KeyError, AssertionError) as err:
        raise ScenarioError([("commonRoad", f"cannot be mapped onto a scenario ({type(err).__name__}): "
                                            f"{str(err)[:300]}")], label) from None


def _import(
    source: str | Path | bytes,
    *,
    problem_id: int | None = None,
    preset: str = "setting_1",
    duration: float | None = None,
    max_duration: float = 15.0,
    max_steps: int = 400,
    keep_road_boundaries: bool = False,
    keep_phantoms: bool = False,
    drivable_area: str = "none",
    label: str,
) -> Scenario:
    """The mapping behind :func:`import_commonroad`."""
    cr, problems, header = read_commonroad(source, label)
    notes: list[str] = []
    pp_dict = problems.planning_problem_dict
    if not pp_dict:
        raise ScenarioError([("planningProblem", "the file has no planning problem")], label)
    ids = list(pp_dict)
    if problem_id is None:
        problem_id = ids[0]
        if len(ids) > 1:
            notes.append(f"planning problem {problem_id}, the first of {len(ids)} ({', '.join(map(str, ids))})")
    elif problem_id not in pp_dict:
        raise ScenarioError([("planningProblem", (
            f"no planning problem with id {problem_id}; the file has {', '.join(map(str, ids))}"))], label)
    problem = pp_dict[problem_id]
    init = problem.initial_state
    dt = float(cr.dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ScenarioError([("timeStepSize", f"must be a positive number of seconds; the file has {dt:g}")], label)
    t0 = int(init.time_step)

    # horizon
    goal = _goal_end(problem)
    if duration is None:
        steps = (goal - t0) if goal is not None else round(3.0 / dt)
        why = "to the goal time" if goal is not None else "3 s (no goal time)"
    else:
        if not math.isfinite(duration) or duration <= 0.0:
            raise ScenarioError([("duration", f"must be a positive number of seconds; got {duration}")], label)
        steps, why = round(min(duration, max_duration + dt) / dt), "as asked"
    cap = min(max_steps, int(math.floor(max_duration / dt + 1e-9)))
    if steps > cap:
        notes.append(f"horizon: {steps * dt:g} s ({why}) capped at {cap * dt:g} s")
        steps = cap
    steps = max(steps, 2)
    t_end = t0 + steps

    # ego: the copy among the obstacles gives the size when the file has one
    centre = np.asarray(init.position, dtype=float)
    heading = float(getattr(init, "orientation", 0.0))
    vehicle = DEFAULT_VEHICLE
    kept: list[tuple[str, Any]] = []
    for o in cr.dynamic_obstacles:
        reason = _ego_copy_reason(o, problem_id, init)
        if reason is not None:
            notes.append(f"dropped obstacle {o.obstacle_id}: the ego's own copy ({reason})")
            shape = o.obstacle_shape
            if hasattr(shape, "length") and hasattr(shape, "width"):
                length = float(shape.length)
                vehicle = Vehicle(length, float(shape.width), min(DEFAULT_VEHICLE.wheelbase * length
                                                                  / DEFAULT_VEHICLE.length, length))
            continue
        kept.append(("dynamic", o))
    if vehicle is DEFAULT_VEHICLE:
        notes.append("ego size: the default vehicle (CommonRoad type 2, BMW 320i)")
    rear = centre - vehicle.wheelbase / 2.0 * np.array([math.cos(heading), math.sin(heading)])
    speed = float(getattr(init, "velocity", 0.0) or 0.0)
    if speed < 0.0:
        notes.append(f"ego speed {speed:g} m/s (reversing) taken as 0")
    elif speed > MAX_SPEED:
        notes.append(f"ego speed {speed:g} m/s above the model's {MAX_SPEED:g} m/s: taken as {MAX_SPEED:g}")
    ego = {"position": rear.tolist(), "heading": heading, "speed": min(max(speed, 0.0), MAX_SPEED),
           "length": vehicle.length, "width": vehicle.width, "wheelbase": vehicle.wheelbase}

    for o in cr.static_obstacles:
        if _obstacle_type(o) == "roadBoundary" and not keep_road_boundaries:
            continue
        kept.append(("static", o))
    for o in getattr(cr, "environment_obstacle", []):
        kept.append(("environment", o))
    if keep_phantoms:
        kept += [("phantom", o) for o in getattr(cr, "phantom_obstacle", [])]
    skipped_rb = sum(1 for o in cr.static_obstacles if _obstacle_type(o) == "roadBoundary")
    if skipped_rb and not keep_road_boundaries:
        notes.append(f"skipped {skipped_rb} road-boundary obstacles (keep_road_boundaries to keep them)")
    n_ph = len(getattr(cr, "phantom_obstacle", []))
    if n_ph and not keep_phantoms:
        notes.append(f"skipped {n_ph} phantom obstacles (keep_phantoms to keep them)")

    obstacles: list[dict[str, Any]] = []
    for role, o in kept:
        oid = str(o.obstacle_id)
        ctype = "phantom" if role == "phantom" else _obstacle_type(o)
        kind = TYPE_TO_KIND.get(ctype, ObstacleKind.UNKNOWN)
        where = f"{role}Obstacle {oid}"
        item: dict[str, Any] = {"id": oid, "kind": kind.value, "source_type": ctype}
        if role == "environment":
            shape, cx, cy, h, length, width = _occupancy_rect(o.occupancy)
            item.update(shape=shape, position=[cx, cy], heading=h, length=length, width=width)
        elif role == "phantom" or type(getattr(o, "prediction", None)).__name__ == "SetBasedPrediction":
            shape, length, width, poses = _set_based(o.prediction.occupancies, t0, t_end, dt)
            if not poses:
                notes.append(f"skipped {where}: no occupancy within the horizon")
                continue
            item.update(shape=shape, length=length, width=width, position=list(poses[0][1:3]), heading=poses[0][3])
            if len(poses) > 1:
                item["trajectory"] = [list(p) for p in poses]
            notes.append(f"{where}: set-based prediction as the {shape} covering each step's occupancy")
        else:
            body = _body(o.obstacle_shape, where)
            if type(o.obstacle_shape).__name__.startswith("Polygon"):
                notes.append(f"{where}: polygon as its minimum-area enclosing rectangle")
            item.update(shape=body.shape, length=body.length, width=body.width)
            if role == "static":
                st = o.initial_state
                x, y, h = body.pose(float(st.position[0]), float(st.position[1]),
                                    float(getattr(st, "orientation", 0.0)))
                item.update(position=[x, y], heading=h)
            else:
                poses = _trajectory_obstacle(o, body, t0, t_end, dt)
                if not poses:
                    notes.append(f"skipped {where}: not present within the horizon")
                    continue
                item.update(position=list(poses[0][1:3]), heading=poses[0][3])
                if len(poses) > 1:
                    item["trajectory"] = [list(p) for p in poses]
        obstacles.append(item)

    road_map = _road_map(cr.lanelet_network, notes)
    benchmark = header.get("benchmarkID") or str(cr.scenario_id)
    attribution = "; ".join(f"{k}: {header[k]}" for k in ("author", "affiliation", "source") if header.get(k))
    data = {
        "name": f"{benchmark} (planning problem {problem_id})"[:200],
        "description": (f"Imported from the CommonRoad file {label} ({attribution}). " + " ".join(
            f"{n}." for n in notes))[:20000],
        "horizon": {"duration": steps * dt, "steps": steps},
        "ego": ego,
        "severity_table": preset,
        "obstacles": obstacles,
        "map": road_map,
        "drivable_area": drivable_area,
        "source": ImportSource(file=label[:500], benchmark_id=benchmark[:200], planning_problem_id=int(problem_id),
                               time_step_size=dt, initial_time_step=t0, attribution=attribution[:2000],
                               notes=notes[:2000]).model_dump(),
    }
    scenario = parse_scenario(data, label)
    if drivable_area != "none":
        from planner.formulation.transcription import scenario_drivable_area

        try:  # a start off the road would fail every plan: say so here, where the choice is made
            scenario_drivable_area(scenario)
        except ScenarioError as err:
            raise ScenarioError([(path, f"{msg} (import with drivable_area 'none' to plan without the road limit)")
                                 for path, msg in err.problems], label) from None
    return scenario


# --------------------------------------------------------------------------- export


def _cr_ids(scenario: Scenario, reserved: set[int]) -> dict[str, int]:
    """Integer CommonRoad ids: imported (numeric) ids kept, the others numbered after the largest."""
    out: dict[str, int] = {}
    used = set(reserved)
    for o in scenario.obstacles:
        if o.id.isdigit() and int(o.id) not in used:
            out[o.id] = int(o.id)
            used.add(int(o.id))
    nxt = max(used, default=0) + 1
    for o in scenario.obstacles:
        if o.id not in out:
            out[o.id] = nxt
            used.add(nxt)
            nxt += 1
    return out


def _meta(scenario: Scenario) -> tuple[str, int, float, int]:
    """(benchmark id, planning problem id, time step [s], initial time step) of the export."""
    src = scenario.source
    if src is not None:
        return src.benchmark_id, src.planning_problem_id, src.time_step_size, src.initial_time_step
    return "ZAM_Csplan-1_1_T-1", 1, scenario.horizon.dt, 0


def _scenario_id(benchmark: str) -> Any:
    from commonroad.common.common_scenario import ScenarioID

    with _quiet():
        return ScenarioID.from_benchmark_id(benchmark, "2020a")


def _wrap(angle: float) -> float:
    """An angle in [-pi, pi] (CommonRoad checks orientations)."""
    return math.remainder(float(angle), 2.0 * math.pi)


def check_trajectory(traj: Trajectory, scenario: Scenario, path: str = "trajectory") -> None:
    """A plan's trajectory fit for export: finite, times from 0 increasing, within the horizon (one step slack)."""
    t, s = traj.t, traj.states
    problem = None
    if t.ndim != 1 or len(t) < 2 or s.shape != (len(t), 5):
        problem = f"needs at least 2 times and one state row per time; got {t.shape} times, {s.shape} states"
    elif not (np.all(np.isfinite(t)) and np.all(np.isfinite(s))):
        problem = "times and states must be finite"
    elif abs(t[0]) > 1e-9 or np.any(np.diff(t) <= 0.0):
        problem = "times must start at 0 and increase"
    elif t[-1] > scenario.horizon.duration + scenario.horizon.dt + 1e-9:
        problem = f"ends at {t[-1]:g} s, after the scenario's horizon of {scenario.horizon.duration:g} s"
    if problem:
        raise ScenarioError([(path, problem)])


def _resample(traj: Trajectory, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The plan's states on the file's time grid: times [s] and rows [x, y, heading, speed, steering]."""
    t_end = float(traj.t[-1])
    n = max(1, int(math.floor(t_end / dt + 1e-6)))
    t = np.arange(n + 1) * dt
    if len(traj.t) == n + 1 and np.allclose(traj.t, t, atol=1e-9):
        return t, traj.states
    cols = [np.interp(t, traj.t, traj.states[:, j]) for j in range(traj.states.shape[1])]
    return t, np.column_stack(cols)


def _writing(what: str, fn: Any, *args: Any) -> str:
    """Run a commonroad-io writer; its asserts and value errors become a ScenarioError naming ``what``."""
    try:
        return str(fn(*args))
    except ScenarioError:
        raise
    except (AssertionError, ValueError, TypeError, KeyError, AttributeError) as err:
        raise ScenarioError([("scenario", f"cannot be written as a CommonRoad {what} by commonroad-io "
                                          f"{COMMONROAD_IO_VERSION} ({type(err).__name__}): {str(err)[:300]}")]
                            ) from None


def solution_xml(scenario: Scenario, trajectory: Trajectory, computation_time: float | None = None) -> str:
    """The plan as a CommonRoad solution file: kinematic single-track model (KS), vehicle type 2,
    cost function SM1, the file's benchmark and planning problem ids (see :func:`_solution_xml`)."""
    return _writing("solution file", _solution_xml, scenario, trajectory, computation_time)


def _solution_xml(scenario: Scenario, trajectory: Trajectory, computation_time: float | None) -> str:
    """The plan as a CommonRoad solution file: kinematic single-track model (KS), vehicle type 2,
    cost function SM1, the file's benchmark and planning problem ids.

    KS states are at the rear axle (CommonRoad's vehicle models), which is our reference point, so
    ``x, y`` go out unchanged; time steps are the file's, from the problem's initial time step.
    """
    from commonroad.common.solution import (
        CommonRoadSolutionWriter,
        CostFunction,
        PlanningProblemSolution,
        Solution,
        VehicleModel,
        VehicleType,
    )
    from commonroad.scenario.state import KSState
    from commonroad.scenario.trajectory import Trajectory as CrTrajectory

    check_trajectory(trajectory, scenario)
    benchmark, pp_id, dt, t0 = _meta(scenario)
    t, s = _resample(trajectory, dt)
    states = [KSState(time_step=t0 + k, position=np.array([s[k, 0], s[k, 1]]), steering_angle=float(s[k, 4]),
                      velocity=float(s[k, 3]), orientation=_wrap(s[k, 2])) for k in range(len(t))]
    pps = PlanningProblemSolution(planning_problem_id=pp_id, vehicle_model=VehicleModel.KS,
                                  vehicle_type=VehicleType[SOLUTION_VEHICLE_TYPE], cost_function=CostFunction.SM1,
                                  trajectory=CrTrajectory(t0, states))
    with _quiet():
        sol = Solution(_scenario_id(benchmark), [pps], computation_time=computation_time)
        return str(CommonRoadSolutionWriter(sol).dump(pretty=True))


def _cr_shape(o_shape: str, length: float, width: float) -> Any:
    from commonroad.geometry.obstacle_shapes.circle_obstacle_shape import CircleObstacleShape
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape

    if o_shape == "circle":
        return CircleObstacleShape(radius=length / 2.0)
    return RectObstacleShape(width=width, length=length)  # an ellipse goes out as its bounding rectangle


def scenario_xml(scenario: Scenario, trajectory: Trajectory | None = None) -> str:
    """The scenario as CommonRoad 2020a XML, the planned ego (if given) as a dynamic car obstacle
    (see :func:`_scenario_xml`)."""
    return _writing("scenario", _scenario_xml, scenario, trajectory)


def _scenario_xml(scenario: Scenario, trajectory: Trajectory | None) -> str:
    """The scenario as CommonRoad 2020a XML, the planned ego (if given) as a dynamic car obstacle.

    Obstacles keep their ids (numeric ones; others are numbered) and CommonRoad types
    (``source_type``, else :data:`KIND_TO_TYPE`); moving ones get a trajectory prediction on the
    file's time steps over the horizon; map areas that came from lanelets go back as lanelets.
    """
    from commonroad.common.file_writer import CommonRoadFileWriter
    from commonroad.common.util import FileFormat, Interval
    from commonroad.common.writer.file_writer_interface import OverwriteExistingFile
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.lanelet import Lanelet
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType, StaticObstacle
    from commonroad.scenario.scenario import Scenario as CrScenario
    from commonroad.scenario.state import CustomState, InitialState
    from commonroad.scenario.trajectory import Trajectory as CrTrajectory

    if trajectory is not None:
        check_trajectory(trajectory, scenario)
    benchmark, pp_id, dt, t0 = _meta(scenario)
    n = max(1, round(scenario.horizon.duration / dt))
    times = np.arange(n + 1) * dt
    with _quiet():
        cr = CrScenario(dt, _scenario_id(benchmark))
    ids = _cr_ids(scenario, {pp_id})
    next_id = max([*ids.values(), pp_id], default=0) + 1
    types = {t.value for t in ObstacleType}

    def initial(x: float, y: float, h: float, v: float, k: int = t0) -> Any:
        return InitialState(time_step=k, position=np.array([x, y]), orientation=_wrap(h), velocity=v,
                            acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)

    def prediction(xs: np.ndarray, ys: np.ndarray, hs: np.ndarray, vs: np.ndarray, shape: Any) -> Any:
        states = [CustomState(time_step=t0 + k, position=np.array([xs[k], ys[k]]), orientation=_wrap(hs[k]),
                              velocity=float(vs[k])) for k in range(1, len(xs))]
        return TrajectoryPrediction(CrTrajectory(t0 + 1, states), shape)

    for o in scenario.obstacles:
        ctype = o.source_type if o.source_type in types and o.source_type != "phantom" else KIND_TO_TYPE[o.kind]
        shape = _cr_shape(o.shape, o.length, o.width)
        x, y, h, vx, vy = o.states(times)
        v = np.hypot(vx, vy)
        moving = o.trajectory is not None or o.speed > 0.0
        if moving:
            obs: Any = DynamicObstacle(ids[o.id], ObstacleType(ctype), shape,
                                       initial(float(x[0]), float(y[0]), float(h[0]), float(v[0])),
                                       prediction(x, y, h, v, shape))
        else:
            obs = StaticObstacle(ids[o.id], ObstacleType(ctype), shape,
                                 initial(float(x[0]), float(y[0]), float(h[0]), 0.0))
        cr.add_objects(obs)

    ego = scenario.ego
    half = ego.wheelbase / 2.0
    if trajectory is not None:
        t, s = _resample(trajectory, dt)
        cx = s[:, 0] + half * np.cos(s[:, 2])
        cy = s[:, 1] + half * np.sin(s[:, 2])
        shape = _cr_shape("rectangle", ego.length, ego.width)
        cr.add_objects(DynamicObstacle(next_id, ObstacleType.CAR, shape,
                                       initial(float(cx[0]), float(cy[0]), float(s[0, 2]), float(s[0, 3])),
                                       prediction(cx, cy, s[:, 2], s[:, 3], shape)))
        next_id += 1

    for area in scenario.map.areas:
        pts = np.asarray(area.polygon, dtype=float)
        if area.kind not in ("road", "sidewalk", "crosswalk") or len(pts) % 2 or len(pts) < 4:
            continue
        m = len(pts) // 2
        left, right = pts[:m], pts[m:][::-1]
        cr.add_objects(Lanelet(left, (left + right) / 2.0, right, next_id))
        next_id += 1

    x0, y0 = ego.position
    cx0, cy0 = x0 + half * math.cos(ego.heading), y0 + half * math.sin(ego.heading)
    goal = GoalRegion([CustomState(time_step=Interval(t0 + n, t0 + n))])
    pp = PlanningProblem(pp_id, initial(cx0, cy0, ego.heading, ego.speed), goal)
    src = scenario.source
    author, affiliation, origin = "csplan", "", "csplan export"
    if src is not None and src.attribution:
        parts = dict(p.split(": ", 1) for p in src.attribution.split("; ") if ": " in p)
        author = parts.get("author", author)
        affiliation = parts.get("affiliation", affiliation)
        origin = f"{parts.get('source', 'CommonRoad')}; planned with csplan"
    with tempfile.TemporaryDirectory(prefix="csplan-cr-") as tmp, _quiet():
        path = Path(tmp) / "scenario.xml"
        writer = CommonRoadFileWriter(cr, PlanningProblemSet([pp]), author=author, affiliation=affiliation,
                                      source=origin, tags=set(), file_format=FileFormat.XML)
        writer.write_to_file(str(path), OverwriteExistingFile.ALWAYS)
        return path.read_text(encoding="utf-8")


def export_commonroad(scenario: Scenario, trajectory: Trajectory, out_dir: str | Path,
                      computation_time: float | None = None) -> tuple[Path, Path]:
    """Write ``solution_<benchmark>.xml`` and ``<benchmark>_planned.xml`` into ``out_dir``; their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    benchmark = _meta(scenario)[0]
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in benchmark)
    sol = out / f"solution_{safe}.xml"
    sol.write_text(solution_xml(scenario, trajectory, computation_time), encoding="utf-8")
    scn = out / f"{safe}_planned.xml"
    scn.write_text(scenario_xml(scenario, trajectory), encoding="utf-8")
    return sol, scn
