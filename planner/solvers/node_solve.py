"""Local solves of the node-grid transcription (:mod:`planner.solvers.node_grid`): scenario -> compiled problem -> IPOPT.

:func:`transcribe` maps a scenario onto the slots, parameters and bounds of its compiled problem
(built once per structure, :class:`ProblemCache`); :func:`local_solve` runs one IPOPT solve from a
start and always returns a trajectory that follows its controls.  The search that chooses the
starts, level 2 and the result are in :mod:`planner.runtime.pipeline`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from planner.errors import CapacityError, ScenarioError
from planner.formulation.evaluate import (
    Substeps,
    footprint_of,
    obstacle_geometry,
    obstacle_samples,
    quadrature_substeps,
    relevant_obstacles,
    shape_code,
)
from planner.formulation.problem import control_bounds, initial_state
from planner.model.drivable import DrivableArea, drivable_constraints
from planner.model.scenario import Obstacle, Scenario
from planner.model.severity import SHAPE_RECTANGLE
from planner.model.vehicle import NX, SPEED, STEERING, lateral_acceleration, simulate
from planner.options import PlannerOptions
from planner.result import Status, Trajectory
from planner.solvers.node_grid import (
    SLOT_DYNAMIC,
    SLOT_STATIC,
    CompiledProblem,
    ConstraintLayout,
    ProblemKey,
    ProblemParams,
    SlotData,
)

ProgressFn = Callable[[str], None]

# --------------------------------------------------------------------------- compiled problems

SLOT_BUCKETS = (0, 1, 2, 4, 8, 12, 16, 24, 32, 48, 64, 96, 128)
SEGMENT_BUCKETS = (0, 8, 16, 32, 64, 128, 256)
"""Boundary-segment slots of the drivable area a compiled problem offers (padding slots never bind)."""
DRIVABLE_TOL = 0.01
"""A path keeps the drivable area when no body disc leaves it by more than this [m] (exact check)."""
START_TOL = 1e-6
"""A start whose body leaves the drivable area by more than this [m] is rejected."""


def slot_bucket(n: int) -> int:
    """The number of slots a compiled problem offers for ``n`` obstacles of one shape."""
    for b in SLOT_BUCKETS:
        if n <= b:
            return b
    raise CapacityError(
        f"{n} obstacles of one shape can reach the ego within the horizon; at most {SLOT_BUCKETS[-1]} are supported"
    )


def segment_bucket(n: int) -> int:
    """The number of segment slots a compiled problem offers for ``n`` drivable-area boundary segments."""
    for b in SEGMENT_BUCKETS:
        if n <= b:
            return b
    raise CapacityError(
        f"{n} drivable-area boundary segments lie within the ego's reach; at most {SEGMENT_BUCKETS[-1]} are supported"
    )


class ProblemCache:
    """Compiled problems by structure; building one takes seconds, so build each once per process."""

    def __init__(self, stage_caches: int = 4) -> None:
        self._problems: dict[tuple[Any, ...], Any] = {}
        self._lock = threading.Lock()
        self._stage_caches: dict[tuple[str, str], Any] = {}  # most recently used last
        self.max_stage_caches = stage_caches

    def get(self, key: ProblemKey, options: PlannerOptions) -> CompiledProblem:
        """The problem of ``key`` with the IPOPT and kernel settings of ``options``."""
        ck = (key, tuple(sorted(options.ipopt.items())), options.kernel, options.kernel_cache)
        with self._lock:
            prob = self._problems.get(ck)
            if prob is None:
                prob = CompiledProblem(key, options.ipopt, options.kernel, options.kernel_cache)
                self._problems[ck] = prob
            return prob

    def stage(self, key: ProblemKey, options: PlannerOptions) -> Any:
        """The stage-structured problem (:class:`planner.solvers.stage_sqp.StageProblem`) of ``key``."""
        from planner.solvers.stage_sqp import StageProblem

        ck = ("stages", key, options.kernel, options.kernel_cache)
        with self._lock:
            prob = self._problems.get(ck)
            if prob is None:
                prob = StageProblem(key, kernel=options.kernel, kernel_cache=options.kernel_cache)
                self._problems[ck] = prob
            return prob

    def global_stage_cache(self, scenario: Scenario) -> Any:
        """The :class:`planner.search.global_stage.StageCache` for ``scenario``'s ego and horizon.

        Re-plans of one ego (a drag, a sweep over severity values) reuse the global stage's
        roll-outs and its J1 terms of the obstacles that did not change; one cache per ego and
        horizon, for the ``max_stage_caches`` most recently planned (several participants of a
        workshop plan different scenes on one server), each bounded by itself.
        """
        from planner.search.stage_cache import StageCache

        key = (scenario.ego.model_dump_json(), scenario.horizon.model_dump_json())
        with self._lock:
            cache = self._stage_caches.pop(key, None)
            cache = StageCache() if cache is None else cache
            self._stage_caches[key] = cache
            while len(self._stage_caches) > self.max_stage_caches:
                self._stage_caches.pop(next(iter(self._stage_caches)))
            return cache

    def forget_global_stages(self) -> None:
        """Drop the global stage's caches (the next plan of every ego starts its stage cold)."""
        with self._lock:
            self._stage_caches.clear()

    def __len__(self) -> int:
        return len(self._problems)


DEFAULT_CACHE = ProblemCache()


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
    comes near: a C = 10 000 pedestrian behind the ego made J1 of every path it could take tiny
    against the tie-breaking terms (``regularisation``) and the solvers' tolerances, and J1* rose
    by up to 7x (``tests/data/red_*_probe.json``).  The stage's best J1 is what the solves
    actually trade, so the scaled objective starts near 1 whatever C the scene holds elsewhere.
    """
    ref = min(j1_ref, max(best_j1, floor))
    return ref if ref > 0.0 else j1_ref  # an epsilon floor of 0 and a stage at J1 = 0: the C scale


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
    key = ProblemKey(hz.steps, m, slot_bucket(len(ell)), slot_bucket(len(rect)), len(fp.offsets), n_seg, n_discs)
    n = hz.steps
    t = node_times(scenario, m)
    static = np.zeros((key.n_slots, SLOT_STATIC))
    static[:, :3] = 1.0  # harmless a, b, d for empty slots (C = 0)
    dynamic = np.zeros((key.n_nodes, key.n_slots, SLOT_DYNAMIC))
    dynamic[..., 0] = 1e4  # empty slots far away
    dynamic[..., 2] = 1.0
    slots = list(range(len(ell))) + list(range(key.n_ellipse, key.n_ellipse + len(rect)))
    ordered = ell + rect
    for slot, o in zip(slots, ordered, strict=True):
        g = obstacle_geometry(o, fp)
        static[slot] = (g.a, g.b, g.d, scenario.severity_value(o))
        dynamic[:, slot, :] = obstacle_samples(o, t)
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
        slots=SlotData(static, dynamic),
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
        CompiledProblem.join(lbx, np.tile(lo, (n, 1))), CompiledProblem.join(ubx, np.tile(hi, (n, 1))),
        lbg, ubg, j1_ref, area, quad,
    )


# --------------------------------------------------------------------------- local solves


def map_threads(fn: Callable[[Any], Any], items: list[Any], workers: int, progress: ProgressFn | None = None,
                label: str = "") -> list[Any]:
    """``[fn(x) for x in items]``, on ``workers`` threads (IPOPT runs without the GIL)."""
    out: list[Any] = []
    if workers > 1 and len(items) > 1:
        with ThreadPoolExecutor(min(workers, len(items))) as pool:
            for item in pool.map(fn, items):
                out.append(item)
                if progress:
                    progress(label.format(len(out), len(items)))
    else:
        for x in items:
            out.append(fn(x))
            if progress:
                progress(label.format(len(out), len(items)))
    return out


_IPOPT_STATUS: dict[str, Status] = {
    "Solve_Succeeded": "optimal",
    "Solved_To_Acceptable_Level": "acceptable",
}


@dataclass(frozen=True)
class LocalSolution:
    status: Status
    message: str
    w: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    J1: float
    iterations: int
    seconds: float
    capped: bool = False
    """Stopped by the iteration cap, not converged: worth continuing if it is promising."""


def local_solve(
    prob: CompiledProblem,
    tr: Transcription,
    p: np.ndarray,
    w0: np.ndarray,
    ubg: np.ndarray,
    wall: float,
    lam: tuple[np.ndarray, np.ndarray] | None = None,
    mode: str | None = None,
    max_iter: int | None = None,
) -> LocalSolution:
    """One IPOPT run; the result is always re-simulated so that its states follow its controls.

    ``lam`` = (lam_g, lam_x) of a nearby point; ``mode`` (see :data:`planner.solvers.node_grid.START_MODES`)
    defaults to "warm" when ``lam`` is given, else "cold".
    """
    mode = mode or ("warm" if lam is not None else "cold")
    start = time.perf_counter()
    args: dict[str, Any] = {"x0": w0, "p": p, "lbx": tr.lbw, "ubx": tr.ubw, "lbg": tr.lbg, "ubg": ubg}
    if lam is not None:
        args["lam_g0"], args["lam_x0"] = lam
    with prob.checkout(wall, mode, max_iter) as solver:
        res = solver(**args)
        stats = solver.stats()
    ret = str(stats.get("return_status", "unknown"))
    status = _IPOPT_STATUS.get(ret, "best_effort")
    w = resimulate(prob, tr, prob.split(np.asarray(res["x"]).reshape(-1))[1])
    j1 = float(prob.j1_function(w, p)[0])
    iterations = int(stats.get("iter_count", 0))
    capped = ret == "User_Requested_Stop" and max_iter is not None and iterations >= max_iter
    message = f"stopped after {iterations} iterations: not among the best starts" if capped else \
        ret.replace("_", " ").lower()
    return LocalSolution(
        status, message, w, np.asarray(res["lam_g"]).reshape(-1), np.asarray(res["lam_x"]).reshape(-1),
        j1, iterations, time.perf_counter() - start, capped,
    )


def resimulate(prob: CompiledProblem, tr: Transcription, controls: np.ndarray) -> np.ndarray:
    """Decision vector whose node states integrate ``controls`` (clipped to their bounds) exactly."""
    nu = controls.size
    us = np.clip(controls, tr.lbw[-nu:].reshape(controls.shape), tr.ubw[-nu:].reshape(controls.shape))
    m = prob.key.substeps
    p = tr.params
    xs = simulate(tr.x0, np.repeat(us, m, axis=0), p.dt / m, p.wheelbase, p.steering_lag, 1)
    return CompiledProblem.join(xs, us)


def lateral_ok(prob: CompiledProblem, tr: Transcription, w: np.ndarray, tol: float = 1e-3) -> bool:
    """Whether the path ``w`` keeps the lateral-acceleration limit at every node (within ``tol`` m/s^2)."""
    xs, _ = prob.split(w)
    lat = lateral_acceleration(xs[1:, SPEED], xs[1:, STEERING], tr.params.wheelbase)
    return bool(np.all(np.abs(lat) <= tr.ubg[prob.layout.lateral] + tol))


def drivable_ok(prob: CompiledProblem, tr: Transcription, w: np.ndarray, tol: float = DRIVABLE_TOL) -> bool:
    """Whether the path ``w`` keeps the drivable area at every node (exact check, within ``tol`` m)."""
    return tr.drivable is None or tr.drivable.check(prob.split(w)[0]) <= tol


def trajectory_of(prob: CompiledProblem, tr: Transcription, w: np.ndarray) -> Trajectory:
    """The path ``w`` at the N + 1 control nodes."""
    xs, us = prob.split(w)
    t = np.arange(prob.key.steps + 1) * tr.params.dt
    return Trajectory(t, xs[:: prob.key.substeps].copy(), us.copy())


def j1_of(prob: CompiledProblem, tr: Transcription, p: np.ndarray, controls: np.ndarray) -> float:
    """J1 of eq. (12) on the problem's own quadrature for the path that ``controls`` (N, 2) drive."""
    return float(prob.j1_function(resimulate(prob, tr, controls), p)[0])


