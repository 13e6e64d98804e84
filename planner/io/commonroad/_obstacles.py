"""CommonRoad obstacles as scenario obstacles: shapes, trajectory and set-based predictions, the ego's own copy.

Shapes: rectangle -> rectangle, circle -> circle, polygon -> its minimum-area enclosing rectangle.
A trajectory prediction becomes our timed ``trajectory`` over the horizon.  A dynamic obstacle's
set-based prediction becomes its own body moving with the centre of each step's occupancy (its
enclosing rectangle), and the occupancy's growth beyond the body an uncertain position
(:func:`set_uncertainty`); a phantom's (no body of its own) the rectangle (or circle) that covers
every step's occupancy, at the centre of that step's enclosing rectangle (conservative).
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


def _occupancy_rows(occupancies: dict[Any, Any], t0: int, t_end: int) -> list[tuple[Any, ...]]:
    """(step, shape, cx, cy, heading, length, width) of each step's occupancy within the horizon, in
    step order, the headings unwrapped (an enclosing rectangle's heading is defined modulo pi)."""
    rows = []
    prev: float | None = None
    for ts, occ in sorted(occupancies.items(), key=lambda kv: _time_step(kv[0])):
        k = _time_step(ts)
        if t0 <= k <= t_end:
            shape, cx, cy, h, length, width = occupancy_rect(occ)
            h = _unwrap_step(prev, h, math.pi)
            prev = h
            rows.append((k, shape, cx, cy, h, length, width))
    return rows


def _set_based(rows: list[tuple[Any, ...]], t0: int, dt: float) -> tuple[str, float, float, list[tuple[float, ...]]]:
    """Shape, length, width and poses covering each step's occupancy (rectangles: the largest sides)."""
    if not rows:
        return "rectangle", 1.0, 1.0, []
    circles = all(r[1] == "circle" for r in rows)
    length = max(r[5] for r in rows)
    width = max(r[6] for r in rows)
    poses = _poses(rows, t0, dt)
    return ("circle" if circles else "rectangle"), float(length), float(length if circles else width), poses


def _poses(rows: list[tuple[Any, ...]], t0: int, dt: float) -> list[tuple[float, ...]]:
    """(t, x, y, heading) of each row of :func:`_occupancy_rows`."""
    return [(float((k - t0) * dt), float(cx), float(cy), float(h)) for k, _shape, cx, cy, h, _ln, _wd in rows]


UNIFORM_SIGMA = 1.0 / math.sqrt(3.0)
"""The standard deviation of a position spread evenly over [-h, h], per metre of h."""


def set_uncertainty(body: _Body, rows: list[tuple[Any, ...]], dt: float, t0: int
                    ) -> tuple[dict[str, list[float]] | None, float]:
    """The position uncertainty of a set-based prediction of an obstacle of ``body``: per step of
    ``rows`` (step, shape, cx, cy, heading, length, width; the occupancy's enclosing rectangle), the
    set's half-growth beyond the body along and across its long side, ``h = (side - body side) / 2``,
    read as a position spread evenly over ``[-h, h]`` (standard deviation ``h / sqrt(3)``), fitted
    by ``sigma + growth * t`` (least squares, both >= 0) over the steps' times.  Returns the
    :class:`planner.model.scenario.Uncertainty` fields (None when the set never outgrows the body)
    and the fit's largest misfit [m]."""
    long_body, short_body = max(body.length, body.width), min(body.length, body.width)
    t = np.array([(r[0] - t0) * dt for r in rows], dtype=float)
    spread = np.array([[max(r[5] - long_body, 0.0), max(r[6] - short_body, 0.0)] for r in rows]) * 0.5 * UNIFORM_SIGMA
    if not spread.any():
        return None, 0.0
    fit = np.zeros((2, 2))  # (dimension, (sigma, growth))
    for dim in range(2):
        fit[dim] = _line_fit(t, spread[:, dim])
    misfit = float(np.max(np.abs(fit[:, 0][None, :] + t[:, None] * fit[:, 1][None, :] - spread)))
    return {"sigma": [float(v) for v in fit[:, 0]], "growth": [float(v) for v in fit[:, 1]]}, misfit


def _line_fit(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(intercept, slope) >= 0 of the least-squares line through (t, y)."""
    if t.size < 2 or np.ptp(t) == 0.0:
        return float(max(y.mean(), 0.0)), 0.0
    slope, intercept = np.polyfit(t, y, 1)
    if slope < 0.0:
        return float(max(y.mean(), 0.0)), 0.0
    if intercept < 0.0:  # through the origin
        return 0.0, float(np.dot(t, y) / np.dot(t, t))
    return float(intercept), float(slope)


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
    item: dict[str, Any] = {"id": oid, "label": f"{ctype} {oid}"[:60], "kind": kind.value, "source_type": ctype}
    if role == "environment":
        shape, cx, cy, h, length, width = occupancy_rect(o.occupancy)
        item.update(shape=shape, position=[cx, cy], heading=h, length=length, width=width)
    elif role == "phantom":
        shape, length, width, poses = _set_based(_occupancy_rows(o.prediction.occupancies, t0, t_end), t0, dt)
        if not poses:
            notes.append(f"skipped {where}: no occupancy within the horizon")
            return None
        item.update(shape=shape, length=length, width=width, position=list(poses[0][1:3]), heading=poses[0][3])
        if len(poses) > 1:
            item["trajectory"] = [list(p) for p in poses]
        notes.append(f"{where}: set-based prediction as the {shape} covering each step's occupancy")
    elif type(getattr(o, "prediction", None)).__name__ == "SetBasedPrediction":
        return _uncertain_item(item, o, t0, t_end, dt, where, notes)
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


def _uncertain_item(item: dict[str, Any], o: Any, t0: int, t_end: int, dt: float, where: str,
                    notes: list[str]) -> dict[str, Any] | None:
    """``item`` of a dynamic obstacle ``o`` with a set-based prediction: its body, moving with the
    centre of each step's occupancy, and the occupancy's growth beyond the body as its position's
    uncertainty (:func:`set_uncertainty`)."""
    body = _body(o.obstacle_shape, where)
    rows = _occupancy_rows(o.prediction.occupancies, t0, t_end)
    if not rows:
        notes.append(f"skipped {where}: no occupancy within the horizon")
        return None
    poses = _poses(rows, t0, dt)
    item.update(shape=body.shape, length=body.length, width=body.width, position=list(poses[0][1:3]),
                heading=poses[0][3])
    if len(poses) > 1:
        item["trajectory"] = [list(p) for p in poses]
    unc, misfit = set_uncertainty(body, rows, dt, t0)
    if unc is None:
        notes.append(f"{where}: set-based prediction as its {body.shape} at each step's occupancy (no larger)")
        return item
    item["uncertainty"] = unc
    notes.append(f"{where}: set-based prediction as an uncertain position: its {body.shape} at the centre of each "
                 f"step's occupancy, the occupancy's growth beyond it a Gaussian error of sigma "
                 f"[{unc['sigma'][0]:.3g}, {unc['sigma'][1]:.3g}] m + [{unc['growth'][0]:.3g}, "
                 f"{unc['growth'][1]:.3g}] m/s along and across (a position spread evenly over the set; "
                 f"the fit is within {misfit:.2g} m)")
    return item
