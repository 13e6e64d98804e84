"""CommonRoad obstacles as scenario obstacles: shapes, trajectory and set-based predictions, the ego's own copy.

Shapes: rectangle -> rectangle, circle -> circle, polygon -> its minimum-area enclosing rectangle.
A trajectory prediction becomes our timed ``trajectory`` over the horizon; a set-based prediction the
rectangle (or circle) that covers every time step's occupancy, at the centre of that step's
enclosing rectangle (conservative).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import ScenarioError
from planner.io.commonroad._vocabulary import EGO_COPY_DISTANCE, EGO_COPY_HEADING, MIN_SIZE, TYPE_TO_KIND
from planner.model.presets import ObstacleKind

# --------------------------------------------------------------------------- geometry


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


def occupancy_rect(occ: Any) -> tuple[str, float, float, float, float, float]:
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



def _unwrap_step(prev: float | None, angle: float, period: float) -> float:
    if prev is None:
        return angle
    return angle + period * round((prev - angle) / period)


# --------------------------------------------------------------------------- obstacles


def obstacle_type(o: Any) -> str:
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
            rows.append((k, *occupancy_rect(occ)))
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


def ego_copy_reason(o: Any, problem_id: int, init: Any) -> str | None:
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


def obstacle_item(role: str, o: Any, t0: int, t_end: int, dt: float, notes: list[str]) -> dict[str, Any] | None:
    """The scenario obstacle of CommonRoad obstacle ``o`` (None, with a note, when it is absent from the horizon).

    ``role``: dynamic, static, environment or phantom; ``t0``, ``t_end``: the horizon's first and
    last time step; ``dt`` [s]: the file's time step.  Approximations are noted in ``notes``.
    """
    oid = str(o.obstacle_id)
    ctype = "phantom" if role == "phantom" else obstacle_type(o)
    kind = TYPE_TO_KIND.get(ctype, ObstacleKind.UNKNOWN)
    where = f"{role}Obstacle {oid}"
    item: dict[str, Any] = {"id": oid, "kind": kind.value, "source_type": ctype}
    if role == "environment":
        shape, cx, cy, h, length, width = occupancy_rect(o.occupancy)
        item.update(shape=shape, position=[cx, cy], heading=h, length=length, width=width)
    elif role == "phantom" or type(getattr(o, "prediction", None)).__name__ == "SetBasedPrediction":
        shape, length, width, poses = _set_based(o.prediction.occupancies, t0, t_end, dt)
        if not poses:
            notes.append(f"skipped {where}: no occupancy within the horizon")
            return None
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
            x, y, h = body.pose(float(st.position[0]), float(st.position[1]), float(getattr(st, "orientation", 0.0)))
            item.update(position=[x, y], heading=h)
        else:
            poses = _trajectory_obstacle(o, body, t0, t_end, dt)
            if not poses:
                notes.append(f"skipped {where}: not present within the horizon")
                return None
            item.update(position=list(poses[0][1:3]), heading=poses[0][3])
            if len(poses) > 1:
                item["trajectory"] = [list(p) for p in poses]
    return item
