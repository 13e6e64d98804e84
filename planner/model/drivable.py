"""The road as a limit: "every body disc of the ego lies inside the drivable area" as smooth constraints.

The drivable area is a union of polygons (``Scenario.drivable_area``: the map's road areas, road and
sidewalks, explicit polygons; for a CommonRoad file the lanelets).  Its boundary is the set of
polygon edges that no other polygon covers (lanelets share their borders with their neighbours,
so only the outer borders of the road remain).  A disc of radius ``r`` centred at ``p`` lies
inside the union when ``p`` is inside and at least ``r`` from every boundary segment ``e``:

    g(p) = tau * log( exp(-F / tau) + sum_e exp(c_e(p) / tau) ) <= 0,
    c_e(p) = (r^2 - dist(p, e)^2) / (2 r)

``c_e`` is ``r - dist`` to first order at the boundary (metres, so the constraint is well scaled),
needs no square root and is C1 (the distance to a segment clamps the projection).  The log-sum-exp
with ``tau`` (5 cm) is a smooth maximum that over-estimates the true maximum by at most
``tau * log(number of segments within a few tau of it)``: the constraint errs on the safe side,
by about 3.5 cm in a lane exactly as wide as the disc.  The constant ``-F`` (F = 10 m) keeps the
log finite where no segment is near.

"Inside" itself is not part of ``g``: the start is inside (:attr:`DrivableArea.start_violation`
says by how much it is not), and a converged path moves its disc centres continuously (shooting
nodes a few decimetres apart, discs over a metre wide), so it cannot cross the boundary without
passing within ``r`` of it.  The stage SQP signs its rows by the exact side of each disc
(:func:`planner.solvers.stage_road.signed_rows`), so that an iterate off the road is pulled back.
:meth:`DrivableArea.check` tests the exact condition (point in polygon and true distances) for
the acceptance check "the path keeps it within 1 cm".

Cost: one term per boundary segment and disc at every sample.  Segments that the ego cannot reach
within the horizon (start distance beyond the largest travel plus the body) are pruned, so a
lanelet network with hundreds of segments costs only the few dozen near the ego.

The formula is written once (:func:`disc_constraint_of`) for numbers, numpy arrays and CasADi
expressions, segments included: :meth:`DrivableArea.g` passes the area's own segments as constants,
the compiled OCP (:mod:`planner.solvers.node_grid`) passes them as parameters (:func:`g_of_parameters`, the block
:meth:`DrivableArea.parameters`: fixed segment slots, a padding slot switched off by ``on = 0``).

The body discs are those of :meth:`planner.model.severity.Footprint.discs` (K = ``ego.footprint_discs``)
whatever ``ego.footprint`` says for severity: the road limit is about the whole body.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

from planner.errors import ScenarioError
from planner.model._ops import Ops, ops_for
from planner.model.scenario import DRIVABLE_KINDS, Scenario
from planner.model.severity import Footprint

SMOOTHING = 0.05
"""tau of the smooth maximum [m]."""
FLOOR = 10.0
"""F: the constraint value far from every boundary segment [m] (it is -F there)."""
COVER_TOL = 0.02
"""An edge within this distance of another polygon (or inside it) is not boundary [m]."""
MAX_SEGMENT = 2.0
"""Edges are split into pieces at most this long before the coverage test [m]."""
SIMPLIFY_TOL = 0.01
"""Nearly collinear boundary pieces are merged while no vertex moves more than this [m]."""

_LOG: dict[str, Callable[[Any], Any]] = {"numpy": np.log, "casadi": ca.log}


def _log(ops: Ops, v: Any) -> Any:
    return _LOG[ops.name](v)


# --------------------------------------------------------------------------- geometry (numpy)


def _closed_edges(poly: np.ndarray) -> np.ndarray:
    """(n, 4) edges ``[ax, ay, bx, by]`` of a closed polygon given by its n vertices."""
    return np.hstack([poly, np.roll(poly, -1, axis=0)])


def _split(edges: np.ndarray, max_len: float) -> tuple[np.ndarray, np.ndarray]:
    """Edges cut into pieces at most ``max_len`` long, and the index of the edge of each piece."""
    out: list[np.ndarray] = []
    owner: list[int] = []
    for k, (ax, ay, bx, by) in enumerate(edges):
        length = math.hypot(bx - ax, by - ay)
        if length < 1e-9:
            continue
        n = max(1, math.ceil(length / max_len))
        s = np.linspace(0.0, 1.0, n + 1)
        xs, ys = ax + (bx - ax) * s, ay + (by - ay) * s
        out.extend(list(np.column_stack([xs[:-1], ys[:-1], xs[1:], ys[1:]])))
        owner.extend([k] * n)
    return np.array(out, dtype=float).reshape(-1, 4), np.array(owner, dtype=int)


def _merge_runs(pieces: np.ndarray, owner: np.ndarray, keep: np.ndarray) -> list[np.ndarray]:
    """Consecutive kept pieces of one edge joined back into one segment (fewer, untied terms)."""
    out: list[np.ndarray] = []
    start = None
    for i in range(len(pieces)):
        if keep[i] and start is None:
            start = i
        last = i + 1 == len(pieces) or not keep[i + 1] or owner[i + 1] != owner[i]
        if start is not None and last:
            out.append(np.array([*pieces[start, :2], *pieces[i, 2:]]))
            start = None
    return out


_CHUNK = 1 << 18  # points x edges (or segments) per vectorised block, to bound the temporaries


def point_in_polygon(px: np.ndarray, py: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd test of points ``(px, py)`` (any equal shapes) against one polygon ``(n, 2)``.

    Only the points inside the polygon's bounding box are tested, against all edges at once."""
    px, py = np.asarray(px, dtype=float), np.asarray(py, dtype=float)
    inside = np.zeros(px.shape, dtype=bool)
    if not len(poly):
        return inside
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    box = np.flatnonzero(((px >= lo[0]) & (px <= hi[0]) & (py >= lo[1]) & (py <= hi[1])).reshape(-1))
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    flat = inside.reshape(-1)
    step = max(1, _CHUNK // len(poly))
    for i in range(0, box.size, step):
        idx = box[i: i + step]
        qx, qy = px.reshape(-1)[idx, None], py.reshape(-1)[idx, None]
        crosses = (y0 > qy) != (y1 > qy)
        with np.errstate(divide="ignore", invalid="ignore"):
            xint = x0 + (qy - y0) * (x1 - x0) / (y1 - y0)
        flat[idx] = np.count_nonzero(crosses & (qx < xint), axis=1) % 2 == 1
    return inside


def segment_distance_sq(px: Any, py: Any, seg: Sequence[Any]) -> Any:
    """Squared distance [m^2] from points ``(px, py)`` to the segment ``[ax, ay, bx, by]``.

    Points and segment ends may be numbers, numpy arrays or CasADi expressions (the OCP passes the
    segments as parameters).
    """
    ax, ay, bx, by = seg
    ops = ops_for(px, py, ax, ay, bx, by)
    ex, ey = bx - ax, by - ay
    ll = ops.fmax(ex * ex + ey * ey, 1e-18)
    dx, dy = px - ax, py - ay
    t = ops.fmin(ops.fmax((dx * ex + dy * ey) / ll, 0.0), 1.0)
    qx, qy = dx - t * ex, dy - t * ey
    return qx * qx + qy * qy


class _Union:
    """Point in a union of polygons, every polygon's edges at once (the even-odd rule per polygon)."""

    def __init__(self, polygons: Sequence[np.ndarray]) -> None:
        polys = [np.asarray(p, dtype=float).reshape(-1, 2) for p in polygons if len(p)]
        self.n_edges = sum(len(p) for p in polys)
        a = np.vstack(polys) if polys else np.zeros((0, 2))
        b = np.vstack([np.roll(p, -1, axis=0) for p in polys]) if polys else np.zeros((0, 2))
        self.x0, self.y0, self.x1, self.y1 = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
        self.polygon_of = np.repeat(np.arange(len(polys)), [len(p) for p in polys])
        self.lo = a.min(axis=0) if polys else np.zeros(2)
        self.hi = a.max(axis=0) if polys else np.zeros(2)

    def contains(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Whether each point (any equal shapes) lies inside at least one polygon."""
        inside = np.zeros(px.shape, dtype=bool)
        if not self.n_edges:
            return inside
        fx, fy = px.reshape(-1), py.reshape(-1)
        flat = inside.reshape(-1)
        box = np.flatnonzero((fx >= self.lo[0]) & (fx <= self.hi[0]) & (fy >= self.lo[1]) & (fy <= self.hi[1]))
        if not box.size:
            return inside
        # only edges that straddle a point's height to its right can be crossed by its ray
        x0, y0, x1, y1 = self.x0, self.y0, self.x1, self.y1
        ys = fy[box]
        edges = np.flatnonzero((np.maximum(y0, y1) >= ys.min()) & (np.minimum(y0, y1) <= ys.max())
                               & (np.maximum(x0, x1) >= fx[box].min()))
        if not edges.size:
            return inside
        x0, y0, x1, y1 = x0[edges], y0[edges], x1[edges], y1[edges]
        owner = self.polygon_of[edges]
        starts = np.flatnonzero(np.concatenate([[True], owner[1:] != owner[:-1]]))
        step = max(1, _CHUNK // edges.size)
        for i in range(0, box.size, step):
            idx = box[i: i + step]
            qx, qy = fx[idx, None], fy[idx, None]
            crosses = (y0 > qy) != (y1 > qy)
            with np.errstate(divide="ignore", invalid="ignore"):
                xint = x0 + (qy - y0) * (x1 - x0) / (y1 - y0)
            hits = (crosses & (qx < xint)).astype(np.int32)
            flat[idx] = np.any(np.add.reduceat(hits, starts, axis=1) % 2 == 1, axis=1)
        return inside


def _distance_to_segments(px: np.ndarray, py: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance [m] of each point to the nearest of ``segs`` (S, 4), all segments at once."""
    px, py = np.asarray(px, dtype=float), np.asarray(py, dtype=float)
    shape = np.broadcast(px, py).shape
    fx, fy = np.broadcast_to(px, shape).reshape(-1), np.broadcast_to(py, shape).reshape(-1)
    best = np.full(fx.shape, np.inf)
    if len(segs):
        cols = [segs[:, j] for j in range(4)]
        step = max(1, _CHUNK // len(segs))
        for i in range(0, fx.size, step):
            d = segment_distance_sq(fx[i: i + step, None], fy[i: i + step, None], cols)
            best[i: i + step] = np.min(d, axis=1)
    return np.asarray(np.sqrt(best)).reshape(shape)


def _distance_to_each(x: float, y: float, segs: np.ndarray) -> np.ndarray:
    """Distance [m] of the point ``(x, y)`` to each of ``segs`` (S, 4)."""
    return np.asarray(np.sqrt(segment_distance_sq(x, y, [segs[:, j] for j in range(4)])))


def _simplify(segs: list[np.ndarray], tol: float) -> list[np.ndarray]:
    """Chains of joined segments replaced by longer ones while every dropped vertex stays within ``tol``.

    Lanelet borders come with a vertex every few decimetres; merging nearly collinear pieces cuts
    the number of constraint terms several times over and changes the boundary by at most ``tol``.
    """
    out: list[np.ndarray] = []
    chain: list[np.ndarray] = []  # vertices of the current chain

    def flush() -> None:
        if len(chain) >= 2:
            out.append(np.array([*chain[0], *chain[-1]]))

    for seg in segs:
        a, b = seg[:2], seg[2:]
        if chain and np.allclose(chain[-1], a, atol=1e-9):
            trial = [*chain, b]
            start, end = trial[0], trial[-1]
            d = end - start
            norm = float(np.hypot(*d))
            inner = np.array(trial[1:-1])
            if norm > 1e-9:
                dev = np.abs(d[0] * (inner[:, 1] - start[1]) - d[1] * (inner[:, 0] - start[0])) / norm
                along = ((inner - start) @ d) / (norm * norm)
                if dev.max() <= tol and along.min() > 0.0 and along.max() < 1.0:
                    chain = trial
                    continue
            flush()
            chain = [a, b]
        else:
            flush()
            chain = [a, b]
    flush()
    return out


def boundary_segments(polygons: Sequence[np.ndarray], tol: float = COVER_TOL,
                      simplify: float = 0.0) -> np.ndarray:
    """(S, 4) segments of the union's boundary: edge pieces no other polygon covers (inside or within ``tol``),
    joined where collinear (or, with ``simplify`` [m] > 0, where no vertex moves more than that)."""
    out = []
    for i, poly in enumerate(polygons):
        pieces, owner = _split(_closed_edges(poly), MAX_SEGMENT)
        if not len(pieces):
            continue
        mx, my = (pieces[:, 0] + pieces[:, 2]) / 2.0, (pieces[:, 1] + pieces[:, 3]) / 2.0
        covered = np.zeros(len(pieces), dtype=bool)
        for j, other in enumerate(polygons):
            if j == i:
                continue
            lo, hi = other.min(axis=0) - tol, other.max(axis=0) + tol
            near = (mx >= lo[0]) & (mx <= hi[0]) & (my >= lo[1]) & (my <= hi[1]) & ~covered
            if not near.any():
                continue
            idx = np.flatnonzero(near)
            hit = point_in_polygon(mx[idx], my[idx], other)
            dist = _distance_to_segments(mx[idx], my[idx], _closed_edges(other))
            covered[idx] |= hit | (dist < tol)
        out.extend(_simplify(_merge_runs(pieces, owner, ~covered), max(simplify, 1e-9)))
    segs = np.vstack(out) if out else np.zeros((0, 4))
    return segs[np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]) > 1e-9]


# --------------------------------------------------------------------------- the constraint

SEGMENT_FIELDS = 5
"""A segment slot of the OCP's parameter vector: ``ax, ay, bx, by, on`` (``on`` = 0: a padding slot)."""


def segment_term_of(cx: Any, cy: Any, seg: Sequence[Any], radius: Any, smoothing: Any) -> Any:
    """``exp(c_e / tau)`` of one boundary segment ``[ax, ay, bx, by]`` at a disc centre: a term of the
    log-sum-exp of :func:`disc_constraint_of` (numbers, numpy or CasADi)."""
    ops = ops_for(cx, cy, radius, smoothing, *seg)
    c_e = (radius * radius - segment_distance_sq(cx, cy, seg)) / (2.0 * radius)
    return ops.exp(c_e / smoothing)


NEAR_FAR = 5.0
"""A boundary segment farther than :func:`segment_reach` from a disc centre adds less than
``exp(-NEAR_FAR) / (S + 1)`` to the sum of :func:`disc_constraint_of`: all such segments together
move ``g`` by under ``smoothing * exp(-NEAR_FAR)`` (0.3 mm) where the disc is near the edge."""


def segment_reach(radius: float, smoothing: float, n_segments: int, margin: float = 0.0) -> float:
    """``radius + margin + smoothing (ln(S + 1) + NEAR_FAR)`` [m]: beyond it from a disc centre, a
    segment's :func:`segment_term_of` is below ``exp(-(margin / smoothing + NEAR_FAR)) / (S + 1)``
    (``c_e <= -(d - radius)`` for a distance ``d >= radius``), so an evaluation that leaves all such
    segments out is below :func:`disc_constraint_of` by under ``smoothing * exp(-NEAR_FAR)`` wherever
    ``g >= -margin`` (and below it anywhere)."""
    return radius + margin + smoothing * (math.log(n_segments + 1.0) + NEAR_FAR)


def grown_boxes(segments: np.ndarray, grow: float) -> np.ndarray:
    """(4, S) the bounding boxes of ``segments`` (S, >= 4: ``ax, ay, bx, by`` first) grown by ``grow``
    [m] on every side, as rows x lo, x hi, y lo, y hi: a point outside a segment's box grown by
    :func:`segment_reach` is beyond that reach of the segment."""
    ax, ay, bx, by = segments[:, 0], segments[:, 1], segments[:, 2], segments[:, 3]
    return np.stack([np.minimum(ax, bx) - grow, np.maximum(ax, bx) + grow,
                     np.minimum(ay, by) - grow, np.maximum(ay, by) + grow])


def smooth_max_of(terms: Any, smoothing: Any) -> Any:
    """``tau log(exp(-F / tau) + terms)``: g of a disc from the sum of its segment terms."""
    ops = ops_for(terms, smoothing)
    return smoothing * _log(ops, ops.exp(-FLOOR / smoothing) + terms)


def disc_constraint_of(cx: Any, cy: Any, segments: Sequence[Sequence[Any]], radius: Any, smoothing: Any,
                       on: Sequence[Any] | None = None) -> Any:
    """g of one disc centre [m], the formula of the module docstring (numbers, numpy or CasADi):
    :func:`smooth_max_of` the sum of the :func:`segment_term_of` of the segments.

    ``segments``: ``[ax, ay, bx, by]`` each (numbers, or CasADi parameters of the OCP); ``on``: a
    weight per segment (1 a real segment, 0 a padding slot of the compiled OCP that never binds),
    None for all 1.  ``radius`` and ``smoothing`` [m] may be parameters too.
    """
    total: Any = 0.0
    for k, seg in enumerate(segments):
        term = segment_term_of(cx, cy, seg, radius, smoothing)
        total = total + (term if on is None else on[k] * term)
    return smooth_max_of(total, smoothing)


def disc_centres_of(x: Any, y: Any, heading: Any, offsets: Sequence[Any]) -> list[tuple[Any, Any]]:
    """Centres ``(cx, cy)`` [m] of body discs ``offsets`` [m] ahead of the rear axle, pose ``(x, y, heading)``."""
    ops = ops_for(x, y, heading)
    c, s = ops.cos(heading), ops.sin(heading)
    return [(x + o * c, y + o * s) for o in offsets]


def parameter_size(n_discs: int, n_segments: int) -> int:
    """Length of the OCP's drivable parameter block: radius, smoothing, disc offsets, segment slots."""
    return 0 if n_segments == 0 else 2 + n_discs + SEGMENT_FIELDS * n_segments


def g_of_parameters(x: Any, y: Any, heading: Any, block: Any, n_discs: int, n_segments: int) -> list[Any]:
    """The constraints of :meth:`DrivableArea.g` with the area given as a parameter block
    (:meth:`DrivableArea.parameters`, e.g. CasADi symbols of the compiled OCP): one per disc."""
    radius, smoothing = block[0], block[1]
    offsets = [block[2 + k] for k in range(n_discs)]
    base = 2 + n_discs
    slots = [[block[base + SEGMENT_FIELDS * i + j] for j in range(SEGMENT_FIELDS)] for i in range(n_segments)]
    segs, on = [s[:4] for s in slots], [s[4] for s in slots]
    return [disc_constraint_of(cx, cy, segs, radius, smoothing, on)
            for cx, cy in disc_centres_of(x, y, heading, offsets)]




def block_geometry(block: np.ndarray, n_discs: int, n_segments: int) -> tuple[float, float, np.ndarray, np.ndarray]:
    """``(radius, smoothing, offsets (K,), segments (S', 4))`` of a parameter block of
    :meth:`DrivableArea.parameters`: the segments are the slots that are switched on."""
    block = np.asarray(block, dtype=float)
    slots = block[2 + n_discs:].reshape(n_segments, SEGMENT_FIELDS)
    return float(block[0]), float(block[1]), block[2: 2 + n_discs].copy(), slots[slots[:, 4] > 0.0, :4].copy()


def g_upper_bound(x: np.ndarray, y: np.ndarray, heading: np.ndarray, radius: float, smoothing: float,
                  offsets: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """An upper bound of the largest g over the body discs (:func:`disc_constraint_of`, ``on`` <= 1)
    at poses of any equal shapes: the log-sum-exp is at most its largest term plus
    ``tau log(terms)``, and the largest term is that of the nearest segment."""
    x, y, heading = (np.asarray(v, dtype=float) for v in np.broadcast_arrays(x, y, heading))
    extra = smoothing * math.log(1.0 + len(segments))
    if not len(segments) or not len(offsets):
        return np.full(x.shape, -FLOOR + extra if len(offsets) else -np.inf)
    centres = disc_centres_of(x, y, heading, [float(o) for o in offsets])
    # every disc's centres in one call (its cost is per call, not per point, at a plan's sizes)
    d = _distance_to_segments(np.stack([c[0] for c in centres]), np.stack([c[1] for c in centres]), segments)
    top = np.maximum((radius * radius - d * d) / (2.0 * radius), -FLOOR)
    return np.asarray(top.max(axis=0) + extra)


@dataclass(frozen=True)
class DrivableArea:
    """The drivable area of one scenario as constraints on the ego pose.

    ``polygons``: the union's pieces, each ``(n, 2)`` [m]; ``boundary``: ``(S, 4)`` boundary
    segments ``[ax, ay, bx, by]`` [m] of the whole union, exact (for :meth:`check`);
    ``segments``: the ``(S', 4)`` the constraint uses: the boundary simplified (no vertex moved more
    than :data:`SIMPLIFY_TOL`) and pruned to the ego's reach; ``offsets``: body disc centres [m]
    ahead of the rear axle along the heading; ``radius``: disc radius [m].
    """

    polygons: tuple[np.ndarray, ...]
    boundary: np.ndarray
    segments: np.ndarray
    offsets: tuple[float, ...]
    radius: float
    start_violation: float
    smoothing: float = SMOOTHING
    near: tuple[float, float, float] = (0.0, 0.0, math.inf)
    """``(x, y, reach)``: :attr:`near_boundary` holds the boundary segments within ``reach`` [m] of the
    point ``(x, y)`` (the start; all segments by default)."""

    @cached_property
    def near_boundary(self) -> np.ndarray:
        """The segments of :attr:`boundary` within :attr:`near`'s reach of its point."""
        x, y, reach = self.near
        if not math.isfinite(reach) or not len(self.boundary):
            return self.boundary
        return self.boundary[_distance_to_each(x, y, self.boundary) <= reach]

    def distance(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Distance [m] of points (1-D) to the boundary: from the segments near the start where that is
        exact (a segment beyond the reach is at least ``reach - |p - start|`` away), else from all."""
        x, y, reach = self.near
        segs = self.near_boundary
        dist = _distance_to_segments(px, py, segs)
        if segs is self.boundary:
            return dist
        unsure = np.flatnonzero(dist > reach - np.hypot(px - x, py - y))
        if unsure.size:
            dist[unsure] = _distance_to_segments(px[unsure], py[unsure], self.boundary)
        return dist

    def disc_centres(self, x: Any, y: Any, heading: Any) -> list[tuple[Any, Any]]:
        """Centres ``(cx, cy)`` [m] of the body discs for rear-axle pose ``(x, y, heading)``."""
        return disc_centres_of(x, y, heading, self.offsets)

    def disc_constraint(self, cx: Any, cy: Any) -> Any:
        """g of one disc centre [m]: <= 0 when the disc keeps ``radius`` from every reachable boundary segment."""
        return disc_constraint_of(cx, cy, [tuple(float(v) for v in s) for s in self.segments], self.radius,
                                  self.smoothing)

    def g(self, x: Any, y: Any, heading: Any) -> list[Any]:
        """One smooth expression per body disc, each <= 0 meaning "the disc lies in the drivable area".

        ``x, y`` [m] rear-axle midpoint and ``heading`` [rad]: CasADi symbols (for the OCP's stage
        constraint) or numpy arrays of any equal shapes (evaluated elementwise).
        """
        return [self.disc_constraint(cx, cy) for cx, cy in self.disc_centres(x, y, heading)]

    def parameters(self, n_segments: int) -> np.ndarray:
        """The parameter block of :func:`g_of_parameters` with ``n_segments`` slots (>= len(segments)):
        radius, smoothing, disc offsets, then ``ax, ay, bx, by, on`` per slot; a padding slot is a
        1 m segment at the first real one (or the origin) with ``on`` = 0, so it never binds."""
        n = len(self.segments)
        if n_segments < n:
            raise ValueError(f"{n} segments do not fit into {n_segments} slots")
        slots = np.zeros((n_segments, SEGMENT_FIELDS))
        slots[:n, :4], slots[:n, 4] = self.segments, 1.0
        ax, ay = (self.segments[0, 0], self.segments[0, 1]) if n else (0.0, 0.0)
        slots[n:, :4] = (ax, ay, ax + 1.0, ay)
        return np.concatenate([[self.radius, self.smoothing], self.offsets, slots.reshape(-1)])

    def casadi_function(self) -> ca.Function:
        """``h(x, y, heading) -> K x 1`` as one SX function (build once, ``.map`` it over the nodes)."""
        x, y, h = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("heading")
        return ca.Function("drivable", [x, y, h], [ca.vertcat(*self.g(x, y, h))], ["x", "y", "heading"], ["g"])

    def signed_distance(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Exact signed distance [m] of points to the union's boundary: positive inside, negative outside."""
        px, py = np.asarray(px, dtype=float), np.asarray(py, dtype=float)
        inside = self._union.contains(px, py)
        dist = self.distance(px.reshape(-1), py.reshape(-1)).reshape(px.shape)
        return np.where(inside, dist, -dist)

    def contains(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Whether each point (any equal shapes) lies in the drivable area (the exact polygons)."""
        return self._union.contains(np.asarray(px, dtype=float), np.asarray(py, dtype=float))

    @cached_property
    def _union(self) -> _Union:
        return _Union(self.polygons)

    def violation(self, x: np.ndarray, y: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """How far [m] the body leaves the area at each pose (0 inside): max over discs of ``r - signed distance``."""
        x, y, heading = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, heading)))
        centres = self.disc_centres(x, y, heading)  # every disc in one call: its cost is per call
        sd = self.signed_distance(np.stack([c[0] for c in centres]), np.stack([c[1] for c in centres]))
        return np.asarray(np.maximum(np.max(self.radius - sd, axis=0), 0.0))

    def check(self, states: np.ndarray) -> float:
        """Largest violation [m] along ``states`` (rows ``[x, y, heading, ...]``, e.g. ``Trajectory.states``)."""
        s = np.atleast_2d(np.asarray(states, dtype=float))
        return float(np.max(self.violation(s[:, 0], s[:, 1], s[:, 2]), initial=0.0))


def drivable_polygons(scenario: Scenario) -> list[np.ndarray]:
    """The polygons ``scenario.drivable_area`` names (none for ``"none"``)."""
    mode = scenario.drivable_area
    if isinstance(mode, str):
        if mode == "none":
            return []
        kinds = DRIVABLE_KINDS[mode]
        return [np.asarray(a.polygon, dtype=float) for a in scenario.map.areas if a.kind in kinds]
    return [np.asarray(p, dtype=float) for p in mode]


def reach_radius(scenario: Scenario) -> float:
    """How far [m] any part of the body can get from the start within the horizon (plus 5 m)."""
    ego, hz = scenario.ego, scenario.horizon
    travel = (ego.speed + max(ego.accel_limits[1], 0.0) * hz.duration) * hz.duration
    return travel + ego.length + ego.width + 5.0


_BOUNDARIES: OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = OrderedDict()
_BOUNDARIES_LOCK = threading.Lock()
BOUNDARY_CACHE = 16
"""Maps whose boundaries are kept: a re-plan of the same map (a drag) does not recompute them."""


def _boundaries(polygons: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The exact and the simplified boundary of the union (:func:`boundary_segments`), cached by the
    polygons' coordinates (read-only arrays: every caller shares them)."""
    digest = hashlib.sha256()
    for poly in polygons:
        a = np.ascontiguousarray(poly, dtype=float)
        digest.update(np.int64(a.shape[0]).tobytes() + a.tobytes())
    key = digest.digest()
    with _BOUNDARIES_LOCK:
        hit = _BOUNDARIES.get(key)
        if hit is not None:
            _BOUNDARIES.move_to_end(key)
            return hit
    out = (boundary_segments(polygons), boundary_segments(polygons, simplify=SIMPLIFY_TOL))
    for a in out:
        a.setflags(write=False)
    with _BOUNDARIES_LOCK:
        _BOUNDARIES[key] = out
        while len(_BOUNDARIES) > BOUNDARY_CACHE:
            _BOUNDARIES.popitem(last=False)
    return out


def drivable_constraints(scenario: Scenario, smoothing: float = SMOOTHING) -> DrivableArea | None:
    """The scenario's drivable area as constraints, or None when ``drivable_area`` is ``"none"``.

    Raises :class:`ScenarioError` (field ``drivable_area``) when the polygons leave no boundary.
    """
    polygons = drivable_polygons(scenario)
    if not polygons:
        if scenario.drivable_area == "none":
            return None
        raise ScenarioError([("drivable_area", "names no polygon")])
    ego = scenario.ego
    fp = Footprint.discs(ego.length, ego.width, ego.wheelbase, ego.footprint_discs)
    boundary, simplified = _boundaries(polygons)
    if not len(boundary):
        raise ScenarioError([("drivable_area", "the polygons have no boundary (degenerate)")])
    x0, y0 = ego.position
    reach = reach_radius(scenario)
    segments = simplified[_distance_to_each(x0, y0, simplified) <= reach]
    near = (float(x0), float(y0), reach)
    area = DrivableArea(tuple(polygons), boundary, segments, fp.offsets, fp.radius, 0.0, smoothing, near)
    start = area.check(np.array([[x0, y0, ego.heading]]))
    return DrivableArea(tuple(polygons), boundary, segments, fp.offsets, fp.radius, start, smoothing, near)
