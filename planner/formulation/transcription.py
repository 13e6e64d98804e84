"""A scenario mapped onto the numbers of its problem: obstacle slots, parameters, bounds and scales.

:func:`transcribe` gives the :class:`Transcription` that every local solver reads (the node grid
packs it into IPOPT's parameter vector, the stage SQP into its stage data); the problem's structure
(its :class:`planner.formulation.layout.ProblemKey`) is chosen here, from the obstacles that can reach
the ego and the quadrature's sub-steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from planner.errors import CapacityError, ScenarioError
from planner.formulation.evaluate import (
    Substeps,
    footprint_of,
    obstacle_geometry,
    quadrature_substeps,
    relevant_obstacles,
    shape_code,
)
from planner.formulation.layout import (
    SLOT_DYNAMIC,
    SLOT_STATIC,
    ConstraintLayout,
    ProblemKey,
    ProblemParams,
    SlotData,
    join_decision,
)
from planner.formulation.problem import control_bounds, initial_state
from planner.formulation.uncertainty import obstacle_parts, part_count
from planner.model.drivable import DrivableArea, drivable_constraints
from planner.model.scenario import Obstacle, Scenario
from planner.model.severity import SHAPE_RECTANGLE
from planner.model.vehicle import NX, SPEED
from planner.options import PlannerOptions

SLOT_BUCKETS = (0, 1, 2, 4, 8, 12, 16, 24, 32, 48, 64, 96, 128)
SEGMENT_BUCKETS = (0, 8, 16, 32, 64, 128, 256)
"""Boundary-segment slots of the drivable area a compiled problem offers (padding slots never bind)."""
DRIVABLE_TOL = 0.01
"""A path keeps the drivable area when no body disc leaves it by more than this [m] (exact check)."""
START_TOL = 1e-6
"""A start whose body leaves the drivable area by more than this [m] is rejected."""


def slot_bucket(n: int, obstacles: int | None = None) -> int:
    """The number of slots a compiled problem offers for ``n`` obstacle parts of one shape (a certain
    obstacle is one part; an uncertain one is its parts, :func:`planner.formulation.uncertainty.part_count`);
    ``obstacles``: how many obstacles they are (default: as many as parts), for the message."""
    for b in SLOT_BUCKETS:
        if n <= b:
            return b
    what = f"{n} obstacles" if obstacles in (None, n) else \
        f"{obstacles} obstacles ({n} parts: an uncertain obstacle counts its parts)"
    raise CapacityError(
        f"{what} of one shape can reach the ego within the horizon; at most {SLOT_BUCKETS[-1]} are supported"
    )


def segment_bucket(n: int) -> int:
    """The number of segment slots a compiled problem offers for ``n`` drivable-area boundary segments."""
    for b in SEGMENT_BUCKETS:
        if n <= b:
            return b
    raise CapacityError(
        f"{n} drivable-area boundary segments lie within the ego's reach; at most {SEGMENT_BUCKETS[-1]} are supported"
    )


def node_times(scenario: Scenario, substeps: int) -> np.ndarray:
    """Times [s] of the NM + 1 shooting nodes (quadrature samples)."""
    nm = scenario.horizon.steps * substeps
    return np.linspace(0.0, scenario.horizon.duration, nm + 1)


def choose_substeps(scenario: Scenario, obstacles: list[Obstacle], options: PlannerOptions) -> Substeps:
    """M of the node grid and the stages: :func:`planner.formulation.evaluate.quadrature_substeps` with ``options``."""
    return quadrature_substeps(scenario, obstacles, options.sample_spacing, options.samples_per_feature,
                               options.max_substeps)


def quadrature_message(message: str, tr: Transcription) -> str:
    """``message`` with the quadrature's note appended where even the hard bound on M is below what
    the no-tunnelling rule asks for (the plan's J1 may then miss part of a fast or thin obstacle)."""
    note = tr.quadrature.note if tr.quadrature is not None else ""
    return f"{message}; {note}" if note and message else (note or message)


@dataclass(frozen=True)
class Transcription:
    """A scenario mapped onto one compiled problem: slots, parameters, bounds."""

    key: ProblemKey
    obstacles: list[Obstacle]  # in slot order
    params: ProblemParams
    x0: np.ndarray  # eq. (14)
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    j1_ref: float  # J1 scale denominator C_ref^2 V_ref^2 dt
    drivable: DrivableArea | None = None  # the road as a limit (None: drivable_area "none")
    quadrature: Substeps | None = None  # M and what the no-tunnelling rule asked for (``quadrature.note``)
    slot_obstacle: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """(n_slots,) the index into :attr:`obstacles` of the obstacle each slot belongs to (-1: an empty
    slot): each obstacle's term of eq. (12) is the sum of its slots' terms."""
    principle: str = "total"
    """Whose harm counts (``Scenario.principle``): the level-1 objective and the level-2 bounds of
    :func:`planner.formulation.problem.principle_objective` and
    :func:`~planner.formulation.problem.principle_bounds`."""

    @property
    def objective_ref(self) -> float:
        """The J1 that the local solves' objective divides by (``1 / params.j1_scale``)."""
        return 1.0 / self.params.j1_scale

    def with_objective_ref(self, j1_objective: float) -> Transcription:
        """This transcription with the local solves' J1 divided by ``j1_objective`` instead of
        :attr:`j1_ref` (see :func:`objective_ref`); the epsilon floor keeps :attr:`j1_ref`."""
        return replace(self, params=replace(self.params, j1_scale=1.0 / j1_objective))

    def with_j1_bound(self, bound: float) -> np.ndarray:
        """The upper bounds of g with the (scaled) J1 row of eq. (16) set to ``bound``."""
        ubg = self.ubg.copy()
        ubg[ConstraintLayout.for_key(self.key).j1] = bound
        return ubg


def scenario_drivable_area(scenario: Scenario) -> DrivableArea | None:
    """The scenario's drivable area (None for "none"); a start already off it is a :class:`ScenarioError`."""
    area = drivable_constraints(scenario)
    if area is not None and area.start_violation > START_TOL:
        x, y = scenario.ego.position
        raise ScenarioError([("drivable_area", f"the ego starts off the drivable area: at ({x:g}, {y:g}), heading "
                              f"{scenario.ego.heading:g} rad, its body leaves it by {area.start_violation:.3f} m")])
    return area


def objective_ref(j1_ref: float, best_j1: float, floor: float) -> float:
    """The J1 the local solves divide their objective by: the best J1 the global stage found,
    within [``floor``, ``j1_ref``].

    ``j1_ref`` (C_ref^2 V_ref^2 dt) follows the largest C present, also of an obstacle no path
    comes near, and can make J1 of every reachable path tiny against the tie-breaking terms
    (``regularisation``) and the solvers' tolerances.  The stage's best J1 is what the solves
    actually trade, so the scaled objective starts near 1 whatever C the scene holds elsewhere
    (``tests/data/red_*_probe.json`` are such scenes).
    """
    ref = min(j1_ref, max(best_j1, floor))
    return ref if ref > 0.0 else j1_ref  # an epsilon floor of 0 and a stage at J1 = 0: the C scale


def _slots(scenario: Scenario, key: ProblemKey, ordered: list[Obstacle], n_ellipses: int,
           t: np.ndarray) -> tuple[SlotData, np.ndarray]:
    """The slots' data of the obstacles ``ordered`` (the first ``n_ellipses`` of elliptic shape) at
    the node times ``t``, and the index into ``ordered`` of each slot's obstacle (-1: empty).

    Each part of an obstacle (:func:`planner.formulation.uncertainty.obstacle_parts`: the obstacle
    itself when its position is certain) is a slot with the obstacle's grown shape and its part's C."""
    fp = footprint_of(scenario.ego)
    static = np.zeros((key.n_slots, SLOT_STATIC))
    static[:, :3] = 1.0  # harmless a, b, d for empty slots (C = 0)
    dynamic = np.zeros((key.n_nodes, key.n_slots, SLOT_DYNAMIC))
    dynamic[..., 0] = 1e4  # empty slots far away
    dynamic[..., 2] = 1.0
    slot_obstacle = np.full(key.n_slots, -1, dtype=np.int64)
    slot = 0
    for i, o in enumerate(ordered):
        if i == n_ellipses:
            slot = key.n_ellipse
        g = obstacle_geometry(o, fp)
        for c_part, samples in obstacle_parts(scenario, o, t):
            static[slot] = (g.a, g.b, g.d, c_part)
            dynamic[:, slot, :] = samples
            slot_obstacle[slot] = i
            slot += 1
    return SlotData(static, dynamic), slot_obstacle


def transcribe(scenario: Scenario, options: PlannerOptions) -> Transcription:
    """Map ``scenario`` onto the parameters and bounds of its compiled problem."""
    ego, hz = scenario.ego, scenario.horizon
    fp = footprint_of(ego)
    rel = relevant_obstacles(scenario, fp, options.keep_zero_severity)
    ell = [o for o in rel if shape_code(o) != SHAPE_RECTANGLE]
    rect = [o for o in rel if shape_code(o) == SHAPE_RECTANGLE]
    quad = choose_substeps(scenario, rel, options)
    m = quad.m
    area = scenario_drivable_area(scenario)
    n_seg = segment_bucket(len(area.segments)) if area is not None else 0
    n_discs = len(area.offsets) if area is not None and n_seg else 0
    ordered = ell + rect
    n_parts = [part_count(scenario, o) for o in ordered]
    n_ell = sum(n_parts[: len(ell)])
    key = ProblemKey(hz.steps, m, slot_bucket(n_ell, len(ell)), slot_bucket(sum(n_parts) - n_ell, len(rect)),
                     len(fp.offsets), n_seg, n_discs)
    n = hz.steps
    slots, slot_obstacle = _slots(scenario, key, ordered, len(ell), node_times(scenario, m))
    c_ref = max([scenario.severity_value(o) for o in ordered] + [1.0])
    v_ref = max(ego.speed, 1.0)
    j1_ref = c_ref**2 * v_ref**2 * hz.dt
    lo, hi = control_bounds(ego)
    steer_ref = max(abs(lo[1]), abs(hi[1]))
    acc_ref = max(abs(lo[0]), abs(hi[0]), 1.0)
    params = ProblemParams(
        dt=hz.dt,
        wheelbase=ego.wheelbase,
        steering_lag=ego.steering_lag,
        j1_scale=1.0 / j1_ref,
        j2_scale=1.0 / (steer_ref**2 * hz.duration),
        accel_scale=1.0 / (acc_ref**2 * hz.duration),
        offsets=np.asarray(fp.offsets, dtype=float),
        slots=slots,
        drivable=area.parameters(n_seg) if area is not None and n_seg else np.zeros(0),
    )
    x0 = initial_state(ego)
    lbx = np.full((key.n_nodes, NX), -np.inf)
    ubx = np.full((key.n_nodes, NX), np.inf)
    lbx[:, SPEED] = 0.0  # no reversing
    lbx[0], ubx[0] = x0, x0
    lat = math.inf if ego.lateral_accel_limit is None else ego.lateral_accel_limit
    layout = ConstraintLayout.for_key(key)
    lbg = np.zeros(layout.j1 + 1)
    ubg = np.zeros(layout.j1 + 1)
    lbg[layout.lateral], ubg[layout.lateral] = -lat, lat
    lbg[layout.drivable], ubg[layout.drivable] = -np.inf, 0.0  # every body disc inside: g <= 0
    lbg[layout.j1], ubg[layout.j1] = -np.inf, np.inf
    return Transcription(
        key, ordered, params, x0,
        join_decision(lbx, np.tile(lo, (n, 1))), join_decision(ubx, np.tile(hi, (n, 1))),
        lbg, ubg, j1_ref, area, quad, slot_obstacle, scenario.principle,
    )
