"""Numeric evaluation of the severity model on scenarios: obstacle data, profiles, J1, heat-maps.

The OCP (:mod:`planner.solvers.node_grid`) and this module share :func:`obstacle_geometry` and
:func:`obstacle_samples` (:mod:`planner.formulation.geometry`, re-exported here), and both evaluate
:func:`planner.model.severity.obstacle_severity`, so the planner and every report or heat-map see
the same numbers.  An uncertain obstacle is evaluated as its parts
(:func:`planner.formulation.uncertainty.obstacle_parts`): its severity here is the root of the
expected ``cs^2``, so J1 is the expected J1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.formulation.geometry import NEGLIGIBLE_REACH as NEGLIGIBLE_REACH
from planner.formulation.geometry import Geometry as Geometry
from planner.formulation.geometry import footprint_of as footprint_of
from planner.formulation.geometry import obstacle_geometry as obstacle_geometry
from planner.formulation.geometry import obstacle_samples as obstacle_samples
from planner.formulation.geometry import shape_code as shape_code
from planner.formulation.problem import initial_state, j1_quadrature, reachable_distance, reachable_speed
from planner.formulation.uncertainty import is_certain, obstacle_parts, part_spread
from planner.model.scenario import Ego, Obstacle, Scenario
from planner.model.severity import Footprint, obstacle_severity
from planner.model.vehicle import simulate
from planner.options import PlannerOptions


def obstacle_max_speed(obstacle: Obstacle) -> float:
    """The largest speed [m/s] of ``obstacle``: its constant speed, or its trajectory's fastest leg."""
    if obstacle.trajectory is None:
        return abs(float(obstacle.speed))
    tr = np.asarray(obstacle.trajectory, dtype=float)
    if len(tr) < 2:
        return 0.0
    return float(np.max(np.hypot(np.diff(tr[:, 1]), np.diff(tr[:, 2])) / np.diff(tr[:, 0])))


MIN_SUBSTEPS = 3
"""At least this many quadrature samples per control interval: fewer lets a short horizon's J1* drift
from a fine quadrature of its path by percents (``tests/data/red_short_horizon.json``)."""
SUBSTEP_BUCKETS = (16, 24, 32)
"""M above ``max_substeps`` is rounded up to one of these (each M is a compiled problem of its own)."""
SUBSTEP_BOUND = SUBSTEP_BUCKETS[-1]
"""Hard bound on M: the cost of every quadrature is linear in M, and building a problem grows faster
than that (``tests/data/red_point_cap.json`` asks for more; see docs/decisions.md, 'Quadrature bound')."""


@dataclass(frozen=True)
class Substeps:
    """M, the J1 quadrature's samples per control interval, and what the no-tunnelling rule asked for.

    ``m`` is used; ``wanted`` is the rule's M; ``capped``: even the hard bound is below it, so a
    sample spacing wider than ``1 / samples_per_feature`` of some obstacle's width remains;
    ``note`` says so for the plan's message.
    """

    m: int
    wanted: int
    tightest: str | None = None
    """The obstacle id that asked for the most samples (None: the ego's travel did)."""

    @property
    def capped(self) -> bool:
        return self.wanted > self.m

    @property
    def note(self) -> str:
        if not self.capped:
            return ""
        who = f"obstacle {self.tightest!r}" if self.tightest is not None else "the ego's travel"
        return (f"the J1 quadrature uses {self.m} samples per control interval, {who} asks for "
                f"{self.wanted}: samples are up to {self.wanted / self.m:.2g}x further apart than the "
                "no-tunnelling rule wants, so J1 may miss part of that obstacle")


def quadrature_substeps(scenario: Scenario, obstacles: list[Obstacle], sample_spacing: float,
                        samples_per_feature: float, max_substeps: int) -> Substeps:
    """M for the J1 quadrature of eq. (12): the one rule of every transcription (no tunnelling).

    At least :data:`MIN_SUBSTEPS`; consecutive samples at most ``sample_spacing`` [m] of ego travel
    apart, and every relevant obstacle crossed by at least ``samples_per_feature`` samples of the
    *relative* motion: the ego's reachable speed plus the obstacle's largest speed, per control interval, against that
    obstacle's width (core plus fuzzy band, grown by the footprint radius).  So a slow wide
    obstacle and a fast thin one each get enough samples.  Up to ``max_substeps`` the rule's M is
    used as is; above, it is raised to the next of :data:`SUBSTEP_BUCKETS`, at most
    :data:`SUBSTEP_BOUND` (``capped`` then says the rule is not met).
    """
    ego, dt = scenario.ego, scenario.horizon.dt
    fp = footprint_of(ego)
    v_ego = reachable_speed(ego, scenario.horizon.duration)
    wanted = max(MIN_SUBSTEPS, math.ceil(v_ego * dt / sample_spacing - 1e-9))
    tightest: str | None = None
    for o in obstacles:
        g = obstacle_geometry(o, fp)
        width = 2.0 * min(g.a, g.b) * (1.0 + g.d)
        need = math.ceil((v_ego + obstacle_max_speed(o)) * dt * samples_per_feature / width - 1e-9)
        if need > wanted:
            wanted, tightest = need, o.id
    if wanted <= max_substeps:
        return Substeps(wanted, wanted, tightest)
    bound = max(max_substeps, SUBSTEP_BOUND)
    m = next((b for b in SUBSTEP_BUCKETS if wanted <= b), bound)
    return Substeps(min(max(m, max_substeps), bound), wanted, tightest)


def relevant_obstacles(scenario: Scenario, footprint: Footprint, keep_zero_severity: bool = False) -> list[Obstacle]:
    """Obstacles that can contribute to J1 within the horizon (the others add < 1e-16 each).

    An obstacle is dropped when, at every quadrature time, its reach circle cannot meet the disc
    the ego footprint can reach from its start with its largest speed, or when its C is 0 (unless
    ``keep_zero_severity``: a sweep over C keeps such obstacles so the problem keeps its structure).
    An uncertain obstacle's reach grows by its parts' largest distance from its mean
    (:func:`planner.formulation.uncertainty.part_spread`).
    """
    ego = scenario.ego
    T = scenario.horizon.duration
    ego_reach = reachable_distance(ego, scenario.horizon) + max(abs(o) for o in footprint.offsets) + 1.0
    t = np.linspace(0.0, T, 4 * scenario.horizon.steps + 1)
    p0 = np.asarray(ego.position)
    keep = []
    for o in scenario.obstacles:
        if scenario.severity_value(o) == 0.0 and not keep_zero_severity:
            continue
        x, y, *_ = o.states(t)
        dist = np.hypot(x - p0[0], y - p0[1])
        if np.min(dist) <= ego_reach + obstacle_geometry(o, footprint).reach + part_spread(scenario, o):
            keep.append(o)
    return keep


def severity_along(
    scenario: Scenario, t: np.ndarray, states: np.ndarray, obstacles: list[Obstacle] | None = None
) -> dict[str, np.ndarray]:
    """cs_i(t) of eq. (6) per obstacle id for ego ``states`` (len(t), >= 4) at times ``t``.

    An uncertain obstacle's is the root of its expected ``cs^2``, ``sqrt(sum_k cs_k^2)`` over its
    parts (:func:`planner.formulation.uncertainty.obstacle_parts`, each ``cs_k^2`` already weighted),
    so ``int cs_i^2 dt`` is its expected term of J1; a certain obstacle's is its ``cs_i`` itself.
    The parts of one shape are evaluated in one call (rows of an (R, T) array; every value is the
    one a call per part gives: the same elementwise operations)."""
    fp = footprint_of(scenario.ego)
    obs = list(scenario.obstacles if obstacles is None else obstacles)
    parts = [(i, c, s) for i, o in enumerate(obs) for c, s in obstacle_parts(scenario, o, t)]
    owner = np.array([i for i, _, _ in parts], dtype=np.int64)
    codes = np.array([shape_code(obs[i]) for i in owner], dtype=np.int64)
    rows = np.empty((len(parts), np.size(t)))
    for code in np.unique(codes):
        idx = np.flatnonzero(codes == code)
        geo = [obstacle_geometry(obs[owner[k]], fp) for k in idx]
        s = np.stack([parts[k][2] for k in idx])  # (R, T, 6)
        a, b, d, c = (np.array(v, dtype=float)[:, None] for v in ([g.a for g in geo], [g.b for g in geo],
                                                                 [g.d for g in geo], [parts[k][1] for k in idx]))
        cs = obstacle_severity(
            int(code), states[:, 0], states[:, 1], states[:, 2], states[:, 3], fp.offsets,
            s[..., 0], s[..., 1], s[..., 2], s[..., 3], s[..., 4], s[..., 5], a, b, d, c,
        )
        rows[idx] = np.broadcast_to(cs, s.shape[:2])
    out: dict[str, np.ndarray] = {}
    for i, o in enumerate(obs):
        mine = rows[owner == i]
        out[o.id] = np.array(mine[0]) if len(mine) == 1 else np.sqrt(np.sum(mine * mine, axis=0))
    return out


def fine_states(
    scenario: Scenario, controls: np.ndarray, per_interval: int
) -> tuple[np.ndarray, np.ndarray]:
    """Times and states on a grid of ``per_interval`` points per control interval (RK4 re-simulation)."""
    ego = scenario.ego
    h = scenario.horizon.dt
    n = controls.shape[0]
    fine_u = np.repeat(controls, per_interval, axis=0)
    xs = simulate(initial_state(ego), fine_u, h / per_interval, ego.wheelbase, ego.steering_lag, substeps=1)
    t = np.linspace(0.0, n * h, n * per_interval + 1)
    return t, xs


FINE_BOUND = 100
"""Largest ``per_interval`` :func:`fine_j1` raises to (samples of all obstacles: 400 steps x 200
points x 100 obstacles, the service's limits, are 8 million values)."""


UNCERTAIN_FINE = 4
"""A scene with an uncertain obstacle is integrated on this many times the sub-points (at most
``2 * FINE_BOUND`` per interval): its parts' strata shift from sample to sample, and a near miss
whose expected J1 comes from the error's tail (a part rarely reaching the path) is averaged over
4x the shifts (docs/uncertainty.md, 'Where it is weaker')."""


def fine_j1_by_obstacle(scenario: Scenario, controls: np.ndarray, per_interval: int = 10) -> dict[str, float]:
    """Each obstacle's term of eq. (12), ``J1_i = ∫ cs_i^2 dt``, by the fine quadrature of :func:`fine_j1`.

    Obstacles that cannot reach the ego within the horizon (:func:`relevant_obstacles`) are 0; an
    uncertain obstacle's is its expected term (:func:`severity_along`), on :data:`UNCERTAIN_FINE`
    times the sub-points.
    """
    opts = PlannerOptions()
    rel = relevant_obstacles(scenario, footprint_of(scenario.ego))
    rule = quadrature_substeps(scenario, rel, opts.sample_spacing, opts.samples_per_feature, opts.max_substeps)
    points = 2 * max(per_interval, min(rule.wanted, FINE_BOUND))
    if not all(is_certain(o) for o in rel):
        points = min(UNCERTAIN_FINE * points, 2 * FINE_BOUND)
    t, xs = fine_states(scenario, controls, points)
    out = dict.fromkeys((o.id for o in scenario.obstacles), 0.0)
    if rel:
        for oid, cs in severity_along(scenario, t, xs, rel).items():
            out[oid] = float(j1_quadrature(cs * cs, t[1] - t[0], rule="simpson"))
    return out


def fine_j1(scenario: Scenario, controls: np.ndarray, per_interval: int = 10) -> float:
    """J1 of eq. (12) by a fine quadrature: composite Simpson on ``2 * per_interval`` sub-points.

    ``per_interval`` is raised to the M the no-tunnelling rule (:func:`quadrature_substeps` with
    the default settings, uncapped) asks for, so the ``2 * per_interval`` sub-points put at least
    twice the rule's samples across every obstacle, in its relative motion: a fast or thin obstacle
    cannot slip between the reference's samples either (a check that tunnels with the plan could
    not catch it).  Where the rule asks for at most 10 (every paper and stress scenario) this is the
    10-sub-step quadrature of the consistency checks.  At most :data:`FINE_BOUND` per interval: a
    tiny speck asks for millions, whose samples would not fit in memory (``tests/data/red_tiny_point.json``).
    """
    return float(sum(fine_j1_by_obstacle(scenario, controls, per_interval).values()))


FIELD_SHIFTS = 8
"""The heat-map evaluates an uncertain obstacle's parts at this many shifts of their strata (the
shifts successive samples of a path see, :func:`planner.formulation.uncertainty.strata`)."""


def severity_field(
    scenario: Scenario,
    t: float,
    xs: np.ndarray,
    ys: np.ndarray,
    ego_speed: float | None = None,
    ego_heading: float | None = None,
) -> np.ndarray:
    """Total severity sum_i cs_i (eq. 6) of an ego reference point placed at each (x, y) at time t.

    An uncertain obstacle adds the root of its expected ``cs^2`` (as :func:`severity_along`), its
    parts taken at :data:`FIELD_SHIFTS` shifts of their strata.

    ``xs``, ``ys`` broadcastable arrays [m]; the ego moves with ``ego_speed`` along
    ``ego_heading`` (default: its initial state) and carries its footprint.
    """
    ego = scenario.ego
    v = ego.speed if ego_speed is None else ego_speed
    h = ego.heading if ego_heading is None else ego_heading
    fp = footprint_of(ego)
    xs, ys = np.broadcast_arrays(np.asarray(xs, dtype=float), np.asarray(ys, dtype=float))
    total = np.zeros(xs.shape)
    for o in scenario.obstacles:
        g = obstacle_geometry(o, fp)
        if is_certain(o):
            s = obstacle_samples(o, np.asarray(t, dtype=float))
            total += obstacle_severity(shape_code(o), xs, ys, h, v, fp.offsets, s[0], s[1], s[2], s[3], s[4], s[5],
                                       g.a, g.b, g.d, scenario.severity_value(o))
            continue
        # the parts at FIELD_SHIFTS shifts of their strata (as at that many samples), all at time t
        sq = np.zeros(xs.shape)
        for c, s in obstacle_parts(scenario, o, np.full(FIELD_SHIFTS, float(t))):
            for j in range(FIELD_SHIFTS):
                q = s[j]
                cs = obstacle_severity(shape_code(o), xs, ys, h, v, fp.offsets, q[0], q[1], q[2], q[3], q[4], q[5],
                                       g.a, g.b, g.d, c)
                sq += cs * cs / FIELD_SHIFTS
        total += np.sqrt(sq)
    return total


def _outline(half_length: float, half_width: float, per_side: int = 12) -> np.ndarray:
    """(4 * per_side, 2) points on the boundary of a centred, axis-aligned rectangle."""
    s = np.linspace(-1.0, 1.0, per_side, endpoint=False)
    edges = [
        np.column_stack([s * half_length, np.full_like(s, -half_width)]),
        np.column_stack([np.full_like(s, half_length), s * half_width]),
        np.column_stack([-s * half_length, np.full_like(s, half_width)]),
        np.column_stack([np.full_like(s, -half_length), -s * half_width]),
    ]
    return np.vstack(edges)


def clearance(scenario: Scenario, t: np.ndarray, states: np.ndarray, obstacle: Obstacle) -> np.ndarray:
    """Geometric gap [m] between the ego body and ``obstacle``'s outline at each time (<= 0: overlap).

    Purely geometric (no fuzziness, no severity): the ego is its ``length x width`` rectangle
    centred ``wheelbase / 2`` ahead of the rear axle, as in the disc footprint; the obstacle is
    its circle, ellipse or rectangle at its pose at time t.  The gap is measured from points on
    the ego's outline to the obstacle (exact for circles and rectangles up to the outline sampling,
    about 2 % of the body length; ellipses are treated as their bounding rectangle's inscribed
    ellipse by scaling, a lower bound on the true gap).  Positive values are exact to the sampling.
    """
    ego = scenario.ego
    t = np.asarray(t, dtype=float)
    states = np.asarray(states, dtype=float)
    body = _outline(ego.length / 2.0, ego.width / 2.0) + np.array([ego.wheelbase / 2.0, 0.0])
    ch, sh = np.cos(states[:, 2])[:, None], np.sin(states[:, 2])[:, None]
    px = states[:, 0:1] + ch * body[None, :, 0] - sh * body[None, :, 1]
    py = states[:, 1:2] + sh * body[None, :, 0] + ch * body[None, :, 1]
    s = obstacle_samples(obstacle, t)
    dx, dy = px - s[:, 0:1], py - s[:, 1:2]
    u = dx * s[:, 2:3] + dy * s[:, 3:4]  # eq. (5): into the obstacle's frame
    w = -dx * s[:, 3:4] + dy * s[:, 2:3]
    a, b = obstacle.semi_axes
    if obstacle.shape == "rectangle":
        ex, ey = np.abs(u) - a, np.abs(w) - b
        outside = np.hypot(np.maximum(ex, 0.0), np.maximum(ey, 0.0))
        gap = np.where((ex <= 0) & (ey <= 0), np.maximum(ex, ey), outside)
    else:
        r = np.hypot(u / a, w / b)
        gap = (r - 1.0) * min(a, b)
    # the ego's outline can be inside a large obstacle while the obstacle is inside the ego's body
    inside_body = _obstacle_centre_in_body(states, s, ego)
    out = gap.min(axis=1)
    return np.asarray(np.where(inside_body, np.minimum(out, 0.0), out), dtype=float)


def _obstacle_centre_in_body(states: np.ndarray, s: np.ndarray, ego: Ego) -> np.ndarray:
    dx, dy = s[:, 0] - states[:, 0], s[:, 1] - states[:, 1]
    ch, sh = np.cos(states[:, 2]), np.sin(states[:, 2])
    along = dx * ch + dy * sh - ego.wheelbase / 2.0
    across = -dx * sh + dy * ch
    return np.asarray((np.abs(along) <= ego.length / 2.0) & (np.abs(across) <= ego.width / 2.0), dtype=bool)
