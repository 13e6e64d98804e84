"""Pure-numpy geometry for the scene: polygons to triangles, ground ribbons, dashes, poses, colours.

Frames: world z-up, metres; headings counter-clockwise from +x [rad].
"""

from __future__ import annotations

import math

import numpy as np

from planner import Obstacle, PlanResult
from planner.model.presets import ObstacleKind

# Colours. The rule: every colour the scene shows at once stays apart under normal vision and under
# deuteranopia, protanopia and tritanopia, and the kinds that stand on the road stay apart from every
# colour of the heat-map under them (tests/app/designer/test_palette.py measures both). No kind on
# the road is warm (yellow to red: the heat-map's); they differ in hue and lightness among blues. Yellow is
# the chosen path's alone, with a black edge that stands out from the road's grey; the two paths set
# side by side are Okabe and Ito's orange and a dark wine.
KIND_COLORS: dict[str, tuple[int, int, int]] = {
    ObstacleKind.PEDESTRIAN.value: (51, 170, 204),  # cyan
    ObstacleKind.BICYCLE.value: (204, 204, 255),  # pale lavender
    ObstacleKind.CAR.value: (51, 102, 238),  # blue
    ObstacleKind.BUS.value: (51, 0, 170),  # indigo
    ObstacleKind.TRUCK.value: (0, 0, 51),  # night blue
    ObstacleKind.BUS_STATION.value: (204, 0, 51),  # crimson
    ObstacleKind.BUILDING.value: (150, 150, 150),  # grey
    ObstacleKind.TREE.value: (51, 136, 102),  # green
    ObstacleKind.UNKNOWN.value: (0, 51, 0),  # dark green
}
ROAD_KINDS = ("pedestrian", "bicycle", "car", "bus", "truck")
"""The kinds that move on the road, over the heat-map's strongest colours."""
KIND_HEIGHTS: dict[str, float] = {
    "pedestrian": 1.75, "bicycle": 1.5, "car": 1.5, "bus": 3.0, "truck": 3.2,
    "bus_station": 2.5, "building": 4.0, "tree": 4.0, "unknown": 1.5,
}
AREA_COLORS: dict[str, tuple[int, int, int]] = {
    "road": (110, 112, 118), "sidewalk": (190, 188, 180), "crosswalk": (200, 200, 195),
    "grass": (120, 170, 100), "parking": (120, 128, 150),
}
EGO_COLOR = (255, 255, 255)
LEVEL2_COLOR = (240, 228, 66)
"""The chosen path: Okabe and Ito's yellow."""
LEVEL2_OUTLINE_COLOR = (0, 0, 0)
"""The chosen path's edge: a wider ribbon under it (WCAG contrast against the road at least 3)."""
LEVEL1_COLOR = (153, 255, 187)
"""The least-severity path: light green, apart from the chosen path and from every kind."""
CANDIDATE_COLOR = (60, 60, 60)
PATH_PAIR_COLORS = ((230, 159, 0), (102, 34, 68))
"""The two paths set side by side (Compare's B and its total vs worst-off pair, Choose's A and B):
Okabe and Ito's orange, and a dark wine; apart from each other, the chosen path and every kind."""


def yaw_wxyz(heading: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``heading`` about +z."""
    return (math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2))


def wxyz_yaw(wxyz: np.ndarray | tuple[float, ...]) -> float:
    """The yaw [rad] of a quaternion (its rotation projected onto the ground plane)."""
    w, x, y, z = (float(v) for v in wxyz)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def triangulate(polygon: list[tuple[float, float]] | np.ndarray) -> np.ndarray:
    """Ear-clipping triangulation of a simple polygon: (T, 3) vertex indices into ``polygon``."""
    p = np.asarray(polygon, dtype=float)
    n = len(p)
    if n < 3:
        return np.zeros((0, 3), dtype=np.int32)
    area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    idx = list(range(n)) if area > 0 else list(range(n))[::-1]
    tris: list[tuple[int, int, int]] = []

    def cross(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    guard = 0
    while len(idx) > 3 and guard < 10 * n:
        guard += 1
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            a, b, c = p[i0], p[i1], p[i2]
            if cross(a, b, c) <= 1e-12:
                continue
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                q = p[j]
                if cross(a, b, q) >= 0 and cross(b, c, q) >= 0 and cross(c, a, q) >= 0:
                    inside = True
                    break
            if not inside:
                tris.append((i0, i1, i2))
                del idx[k]
                break
        else:  # degenerate remainder: fan it
            break
    for k in range(1, len(idx) - 1):
        tris.append((idx[0], idx[k], idx[k + 1]))
    return np.asarray(tris, dtype=np.int32)


def ribbon(xs: np.ndarray, ys: np.ndarray, width: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat strip of ``width`` [m] along the polyline (xs, ys) at height z: (vertices (2N, 3), faces)."""
    pts = np.column_stack([xs, ys]).astype(float)
    d = np.gradient(pts, axis=0) if len(pts) > 1 else np.array([[1.0, 0.0]])
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / np.where(norm > 1e-9, norm, 1.0)
    nrm = np.column_stack([-d[:, 1], d[:, 0]]) * (width / 2)
    left, right = pts + nrm, pts - nrm
    verts = np.empty((2 * len(pts), 3))
    verts[0::2, :2], verts[1::2, :2] = left, right
    verts[:, 2] = z
    a = 2 * np.arange(len(pts) - 1)[:, None]  # per segment the quad (a, a+1, a+2, a+3): two triangles
    faces = np.concatenate([a, a + 1, a + 2, a + 1, a + 3, a + 2], axis=1)
    return verts.astype(np.float32), faces.astype(np.int32).reshape(-1, 3)


def dashes(points: list[tuple[float, float]] | np.ndarray, dash: float = 3.0, gap: float = 3.0) -> np.ndarray:
    """Line segments (M, 2, 2) of a dashed line along ``points``."""
    p = np.asarray(points, dtype=float)
    out = []
    for a, b in zip(p[:-1], p[1:], strict=True):
        seg = b - a
        length = float(np.hypot(*seg))
        if length <= 0:
            continue
        u = seg / length
        s = 0.0
        while s < length:
            e = min(s + dash, length)
            out.append((a + u * s, a + u * e))
            s += dash + gap
    return np.asarray(out, dtype=float).reshape(-1, 2, 2)


def polyline_segments(points: list[tuple[float, float]] | np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    return np.stack([p[:-1], p[1:]], axis=1)


def lift(segments2d: np.ndarray, z: float) -> np.ndarray:
    """(M, 2, 2) ground segments to (M, 2, 3) at height z."""
    out = np.zeros((*segments2d.shape[:2], 3), dtype=np.float32)
    out[..., :2] = segments2d
    out[..., 2] = z
    return out


def obstacle_pose(obstacle: Obstacle, t: float) -> tuple[float, float, float]:
    """(x, y, heading) of the obstacle's centre at time t [s]."""
    x, y, h, _, _ = obstacle.states(np.asarray(float(t)))
    return float(x), float(y), float(h)


def motion_points(obstacle: Obstacle, duration: float, n: int = 16) -> np.ndarray | None:
    """(n, 2) centre positions over the horizon, or None for an obstacle that does not move."""
    t = np.linspace(0.0, duration, n)
    x, y, *_ = obstacle.states(t)
    if float(np.hypot(x[-1] - x[0], y[-1] - y[0])) < 0.05:
        return None
    return np.column_stack([x, y])


def plan_pose(result: PlanResult, t: float) -> tuple[float, float, float, float]:
    """(x, y, heading, speed) of the ego's rear-axle reference on the final plan at time t [s]."""
    tr = result.level2
    tt = tr.t
    s = tr.states
    tc = min(max(float(t), float(tt[0])), float(tt[-1]))
    heading = np.unwrap(s[:, 2])
    return (
        float(np.interp(tc, tt, s[:, 0])), float(np.interp(tc, tt, s[:, 1])),
        float(np.interp(tc, tt, heading)), float(np.interp(tc, tt, s[:, 3])),
    )


def body_center(x: float, y: float, heading: float, wheelbase: float) -> tuple[float, float]:
    """Centre of the ego body from its rear-axle reference (symmetric overhangs, as the footprint)."""
    return x + wheelbase / 2 * math.cos(heading), y + wheelbase / 2 * math.sin(heading)


LABEL_GROUP_RADIUS = 4.0
"""Obstacles closer than this [m] on the ground (through one another) share one label: at the
designer's first view two labels of obstacles this close would overlap."""


def label_groups(points: list[tuple[float, float]] | np.ndarray, radius: float = LABEL_GROUP_RADIUS) -> list[list[int]]:
    """Indices of ``points`` [m] grouped so that points closer than ``radius`` (directly or through
    others of the group) are in one group; each group in index order, the groups by their first index."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    parent = list(range(len(p)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(p)):
        near = np.nonzero(np.hypot(*(p[i + 1:] - p[i]).T) < radius)[0] + i + 1
        for j in near:
            parent[root(int(j))] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(len(p)):
        groups.setdefault(root(i), []).append(i)
    return sorted(groups.values(), key=lambda g: g[0])


def group_anchor(points: list[tuple[float, float]] | np.ndarray, group: list[int]) -> int:
    """The member of ``group`` nearest its centre: where the group's one label stands."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)[group]
    return group[int(np.argmin(np.hypot(*(p - p.mean(axis=0)).T)))]


def clear_spot(path_xy: np.ndarray, obstacles_xy: list[tuple[float, float]]) -> tuple[float, float]:
    """The point of ``path_xy`` (n, 2) [m] farthest from every obstacle: where a label of the path
    covers no obstacle's."""
    p = np.asarray(path_xy, dtype=float).reshape(-1, 2)
    if not obstacles_xy:
        return float(p[-1, 0]), float(p[-1, 1])
    o = np.asarray(obstacles_xy, dtype=float).reshape(-1, 2)
    nearest = np.min(np.hypot(p[:, None, 0] - o[None, :, 0], p[:, None, 1] - o[None, :, 1]), axis=1)
    k = int(np.argmax(nearest))
    return float(p[k, 0]), float(p[k, 1])


def reach_radius(speed: float, accel_max: float, duration: float, length: float) -> float:
    """How far [m] the ego can get within the horizon, plus its length."""
    return (speed + max(accel_max, 0.0) * duration) * duration + length


def frame_view(ego_xy: tuple[float, float], heading: float, reach: float,
               obstacles_xy: list[tuple[float, float]], fov: float = 1.0,
               ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """A first camera pose (position, look-at) [m] that shows the ego, the ground it can reach and
    the obstacles within that reach: looking along the ego's heading from behind and above it
    (about 40° down), far enough that the box of those points fits the vertical ``fov`` [rad]."""
    ex, ey = ego_xy
    c, s = math.cos(heading), math.sin(heading)
    pts = [(ex, ey), (ex + c * reach, ey + s * reach)]
    pts += [(x, y) for x, y in obstacles_xy if math.hypot(x - ex, y - ey) <= reach + 5.0]
    a = np.asarray(pts, dtype=float)
    # extents along and across the heading
    along = (a[:, 0] - ex) * c + (a[:, 1] - ey) * s
    across = -(a[:, 0] - ex) * s + (a[:, 1] - ey) * c
    mid_along = 0.5 * (along.min() + along.max())
    mid_across = 0.5 * (across.min() + across.max())
    lx, ly = ex + c * mid_along - s * mid_across, ey + s * mid_along + c * mid_across
    size = max(along.max() - along.min(), 1.6 * (across.max() - across.min()), 12.0)
    dist = 0.6 * size / math.tan(fov / 2)
    down = math.radians(40.0)
    px, py = lx - c * dist * math.cos(down), ly - s * dist * math.cos(down)
    return (float(px), float(py), float(dist * math.sin(down))), (float(lx), float(ly), 0.0)


UNCERTAINTY_TIMES = 4
"""How many times of the horizon an uncertain obstacle's rings are drawn at (t = 0 to T, evenly)."""
UNCERTAINTY_SIGMAS = (1.0, 2.0)
"""The rings drawn at each time: 1 sigma and 2 sigma of the centre's position error."""
MIN_RING = 0.01
"""A ring smaller than this [m] (both semi-axes) is not drawn (e.g. sigma 0 at t = 0, only growth)."""


def uncertainty_rings(obstacle: Obstacle, duration: float, times: int = UNCERTAINTY_TIMES,
                      sigmas: tuple[float, ...] = UNCERTAINTY_SIGMAS,
                      corners: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Where an uncertain obstacle's centre may be: at ``times`` times from 0 to ``duration`` [s],
    the ellipse of k sigma (each k of ``sigmas``) of its position error around its centre at that
    time, with semi-axes k * ``sigma_at(t)`` along and across its heading at that time.

    A ring of k > 1 is dashed (every other of its ``corners`` segments), so that 1 sigma (solid) and
    2 sigma (dashed) read apart on any ground.  Returns ((M, 2, 2) ground segments [m], (M,) the k
    of each segment); none for a certain obstacle."""
    u = obstacle.uncertainty
    if u is None or u.certain:
        return np.zeros((0, 2, 2)), np.zeros(0)
    t = np.linspace(0.0, duration, times)
    x, y, h, *_ = obstacle.states(t)
    along, across = u.sigma_at(t)
    a = np.linspace(0.0, 2.0 * np.pi, corners + 1)
    segs, ks = [], []
    for i in range(times):
        for k in sigmas:
            ea, ec = k * float(along[i]), k * float(across[i])
            if max(ea, ec) < MIN_RING:
                continue
            c, s = math.cos(float(h[i])), math.sin(float(h[i]))
            px = float(x[i]) + ea * np.cos(a) * c - ec * np.sin(a) * s
            py = float(y[i]) + ea * np.cos(a) * s + ec * np.sin(a) * c
            pts = np.column_stack([px, py])
            ring = np.stack([pts[:-1], pts[1:]], axis=1)
            if k > 1.0:
                ring = ring[::2]
            segs.append(ring)
            ks.append(np.full(len(ring), k))
    if not segs:
        return np.zeros((0, 2, 2)), np.zeros(0)
    return np.concatenate(segs), np.concatenate(ks)
