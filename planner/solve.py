"""The two-level planner: global search over manoeuvre seeds for level 1, then level 2.

``plan(scenario)`` never raises for numerical trouble: a local solver failure, or running out of
the wall-time budget, still returns the best feasible trajectory found (status ``best_effort``),
and ``failed`` only when nothing feasible exists.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.errors import CapacityError
from planner.evaluate import (
    footprint_of,
    obstacle_geometry,
    obstacle_samples,
    relevant_obstacles,
    severity_along,
    shape_code,
)
from planner.ocp import SLOT_DYNAMIC, SLOT_STATIC, CompiledProblem, ProblemKey, ProblemParams, SlotData
from planner.result import STATUS_ORDER, Candidate, PlanResult, SeverityProfile, Status, Trajectory, WarmStart
from planner.scenario import Obstacle, Scenario
from planner.seeds import Seed, make_seeds
from planner.severity import SHAPE_RECTANGLE
from planner.vehicle import NX, simulate

ProgressFn = Callable[[str], None]


@dataclass(frozen=True)
class PlannerOptions:
    """Numerical settings of :func:`plan` (not part of the scenario)."""

    time_budget_s: float = 10.0
    """Wall time for one plan [s]; past it the best plan found so far is returned (best_effort)."""
    workers: int = 2
    """Threads for the level-1 multi-start (CasADi releases the GIL while IPOPT runs)."""
    max_seeds: int = 12
    warm_starts: int = 4
    """A re-plan with ``previous`` restarts from this many of its distinct local minima."""
    warm_iterations: int = 15
    """Iterations a warm restart may take in the first phase of the search."""
    screen_iterations: int = 10
    """Iterations a cold start may take in the first phase of the search."""
    refine_best: int = 2
    """Second phase: this many of the best distinct unfinished starts are solved to convergence."""
    sample_spacing: float = 0.35
    """Largest ego travel [m] between two samples of the J1 quadrature (chooses M)."""
    samples_per_feature: float = 8.0
    """At least this many samples across the narrowest obstacle (no tunnelling)."""
    max_substeps: int = 12
    epsilon_floor: float = 1e-6
    """Absolute floor of epsilon in units of the J1 scale (C_ref^2 V_ref^2 dt)."""
    regularisation: float = 1e-4
    """Weight of the steering/acceleration terms that break ties where the leading cost is flat."""
    ipopt: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- compiled problems

_SLOT_BUCKETS = (0, 1, 2, 4, 8, 12, 16, 24, 32, 48, 64, 96, 128)


def _bucket(n: int) -> int:
    for b in _SLOT_BUCKETS:
        if n <= b:
            return b
    raise CapacityError(f"{n} obstacles of one shape exceed the largest compiled problem ({_SLOT_BUCKETS[-1]})")


class ProblemCache:
    """Compiled problems by structure; building one takes seconds, so build each once per process."""

    def __init__(self) -> None:
        self._problems: dict[tuple[ProblemKey, tuple[tuple[str, Any], ...]], CompiledProblem] = {}
        self._lock = threading.Lock()

    def get(self, key: ProblemKey, ipopt: dict[str, Any]) -> CompiledProblem:
        ck = (key, tuple(sorted(ipopt.items())))
        with self._lock:
            prob = self._problems.get(ck)
            if prob is None:
                prob = CompiledProblem(key, ipopt)
                self._problems[ck] = prob
            return prob

    def __len__(self) -> int:
        return len(self._problems)


DEFAULT_CACHE = ProblemCache()


def node_times(scenario: Scenario, substeps: int) -> np.ndarray:
    """Times [s] of the NM + 1 shooting nodes (quadrature samples)."""
    nm = scenario.horizon.steps * substeps
    return np.linspace(0.0, scenario.horizon.duration, nm + 1)


def choose_substeps(scenario: Scenario, obstacles: list[Obstacle], options: PlannerOptions) -> int:
    """M such that consecutive quadrature samples are at most ``spacing`` apart along the path.

    ``spacing`` is ``sample_spacing``, or less where a thin obstacle needs it: the narrowest
    relevant obstacle (core plus fuzzy band, grown by the footprint radius) is crossed by at
    least ``samples_per_feature`` samples, so the quadrature cannot step over it.
    """
    ego = scenario.ego
    fp = footprint_of(ego)
    spacing = options.sample_spacing
    for o in obstacles:
        g = obstacle_geometry(o, fp)
        width = 2.0 * min(g.a, g.b) * (1.0 + g.d)
        spacing = min(spacing, width / options.samples_per_feature)
    vmax = ego.speed + max(ego.accel_limits[1], 0.0) * scenario.horizon.duration
    travel = vmax * scenario.horizon.dt
    return int(min(options.max_substeps, max(1, math.ceil(travel / spacing - 1e-9))))


@dataclass
class Transcription:
    """A scenario mapped onto one compiled problem: slots, parameters, bounds."""

    key: ProblemKey
    obstacles: list[Obstacle]  # in slot order
    params: ProblemParams
    x0: np.ndarray
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    j1_ref: float  # J1 scale denominator C_ref^2 V_ref^2 dt


def transcribe(scenario: Scenario, options: PlannerOptions) -> Transcription:
    """Map ``scenario`` onto the parameters and bounds of its compiled problem."""
    ego, hz = scenario.ego, scenario.horizon
    fp = footprint_of(ego)
    rel = relevant_obstacles(scenario, fp)
    ell = [o for o in rel if shape_code(o) != SHAPE_RECTANGLE]
    rect = [o for o in rel if shape_code(o) == SHAPE_RECTANGLE]
    m = choose_substeps(scenario, rel, options)
    key = ProblemKey(hz.steps, m, _bucket(len(ell)), _bucket(len(rect)), len(fp.offsets))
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
    steer_ref = max(abs(ego.steering_limits[0]), abs(ego.steering_limits[1]))
    acc_ref = max(abs(ego.accel_limits[0]), abs(ego.accel_limits[1]), 1.0)
    params = ProblemParams(
        dt=hz.dt,
        wheelbase=ego.wheelbase,
        steering_lag=ego.steering_lag,
        j1_scale=1.0 / j1_ref,
        j2_scale=1.0 / (steer_ref**2 * hz.duration),
        accel_scale=1.0 / (acc_ref**2 * hz.duration),
        offsets=np.asarray(fp.offsets, dtype=float),
        slots=SlotData(static, dynamic),
    )
    x0 = np.array([*ego.position, ego.heading, ego.speed, ego.steering], dtype=float)
    lbx = np.full((key.n_nodes, NX), -np.inf)
    ubx = np.full((key.n_nodes, NX), np.inf)
    lbx[:, 3] = 0.0  # no reversing
    lbx[0], ubx[0] = x0, x0
    lbu = np.tile([ego.accel_limits[0], ego.steering_limits[0]], (n, 1))
    ubu = np.tile([ego.accel_limits[1], ego.steering_limits[1]], (n, 1))
    lat = math.inf if ego.lateral_accel_limit is None else ego.lateral_accel_limit
    nm = key.n_nodes - 1
    lbg = np.concatenate([np.zeros(NX * nm), np.full(nm, -lat), [-np.inf]])
    ubg = np.concatenate([np.zeros(NX * nm), np.full(nm, lat), [np.inf]])
    return Transcription(
        key, ordered, params, x0,
        CompiledProblem.join(lbx, lbu), CompiledProblem.join(ubx, ubu), lbg, ubg, j1_ref,
    )


# --------------------------------------------------------------------------- local solves


@dataclass(frozen=True)
class _Start:
    """One start of the level-1 search: an initial decision vector, with multipliers when warm."""

    name: str
    w0: np.ndarray
    lam: tuple[np.ndarray, np.ndarray] | None = None
    mode: str = "cold"  # see planner.ocp.START_MODES


def _map(fn: Callable[[Any], Any], items: list[Any], workers: int, progress: ProgressFn | None = None,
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


def _rank_distinct(prob: CompiledProblem, results: list[tuple[_Start, LocalSolution | None]]) -> list[int]:
    """Indices of the solved results, lowest J1 first, one per path (the best of those within 25 cm)."""
    solved = [(i, sol) for i, (_, sol) in enumerate(results) if sol is not None]
    solved.sort(key=lambda item: item[1].J1)
    kept: list[tuple[int, np.ndarray]] = []
    for i, sol in solved:
        states = prob.split(sol.w)[0]
        if all(not _same_path(states, other) for _, other in kept):
            kept.append((i, states))
    return [i for i, _ in kept]


def _same_path(a: np.ndarray, b: np.ndarray, tol: float = 0.25) -> bool:
    return bool(np.max(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])) < tol)


def _warm_starts(previous: PlanResult | None, prob: CompiledProblem, tr: Transcription, limit: int) -> list[_Start]:
    """The distinct local minima of ``previous``, best first, as primal-dual warm starts.

    Only a plan of the same compiled problem qualifies (same horizon, sub-steps and slot counts);
    starts that ended on the same path (within 25 cm) are one manoeuvre class and give one start.
    The re-plan thus follows every class the previous global search found, from where it ended.
    """
    if previous is None:
        return []
    usable = sorted((c for c in previous.candidates if c.warm is not None and c.warm.key == tr.key),
                    key=lambda c: c.J1)
    # the minima the previous search finished; the starts it stopped early were judged unpromising
    finished = [c for c in usable if c.status in ("optimal", "acceptable")]
    usable = finished or usable
    kept: list[Candidate] = []
    for c in usable:
        if all(not _same_path(c.trajectory.states, k.trajectory.states) for k in kept):
            kept.append(c)
    out = []
    for c in kept[:limit]:
        assert c.warm is not None
        name = c.seed if c.seed.startswith("previous_") else f"previous_{c.seed}"
        # the ego's initial state may have changed: re-simulate the controls, keep the multipliers
        w0 = _resimulate(prob, tr, prob.split(c.warm.w)[1])
        mode = "warm" if c.status in ("optimal", "acceptable") else "resume"  # a stopped start resumes
        out.append(_Start(name, w0, (c.warm.lam_g, c.warm.lam_x), mode))
    return out

_IPOPT_STATUS: dict[str, Status] = {
    "Solve_Succeeded": "optimal",
    "Solved_To_Acceptable_Level": "acceptable",
}


@dataclass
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


def _local_solve(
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

    ``lam`` = (lam_g, lam_x) of a nearby point; ``mode`` (see :data:`planner.ocp.START_MODES`)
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
    w = _resimulate(prob, tr, prob.split(np.asarray(res["x"]).reshape(-1))[1])
    j1 = float(prob.j1_function(w, p)[0])
    iterations = int(stats.get("iter_count", 0))
    capped = ret == "User_Requested_Stop" and max_iter is not None and iterations >= max_iter
    message = f"stopped after {iterations} iterations: not among the best starts" if capped else \
        ret.replace("_", " ").lower()
    return LocalSolution(
        status, message, w, np.asarray(res["lam_g"]).reshape(-1), np.asarray(res["lam_x"]).reshape(-1),
        j1, iterations, time.perf_counter() - start, capped,
    )


def _resimulate(prob: CompiledProblem, tr: Transcription, controls: np.ndarray) -> np.ndarray:
    """Decision vector whose node states integrate ``controls`` (clipped to their bounds) exactly."""
    nu = controls.size
    us = np.clip(controls, tr.lbw[-nu:].reshape(controls.shape), tr.ubw[-nu:].reshape(controls.shape))
    m = prob.key.substeps
    p = tr.params
    xs = simulate(tr.x0, np.repeat(us, m, axis=0), p.dt / m, p.wheelbase, p.steering_lag, 1)
    return CompiledProblem.join(xs, us)


def _lateral_ok(prob: CompiledProblem, tr: Transcription, w: np.ndarray, tol: float = 1e-3) -> bool:
    xs, _ = prob.split(w)
    lat = xs[1:, 3] ** 2 * np.tan(xs[1:, 4]) / tr.params.wheelbase
    nm = prob.n_nodes - 1
    return bool(np.all(np.abs(lat) <= tr.ubg[NX * nm : NX * nm + nm] + tol))


# --------------------------------------------------------------------------- plan

def _trajectory(prob: CompiledProblem, tr: Transcription, w: np.ndarray) -> Trajectory:
    """The plan at the N + 1 control nodes."""
    xs, us = prob.split(w)
    t = np.arange(prob.key.steps + 1) * tr.params.dt
    return Trajectory(t, xs[:: prob.key.substeps].copy(), us.copy())


def _worse(a: Status, b: Status) -> Status:
    return a if STATUS_ORDER[a] >= STATUS_ORDER[b] else b


def plan(
    scenario: Scenario,
    previous: PlanResult | None = None,
    options: PlannerOptions | None = None,
    progress: ProgressFn | None = None,
    cache: ProblemCache | None = None,
) -> PlanResult:
    """Plan the minimum-collision-severity path of ``scenario`` (both levels).

    Level 1 searches in two phases: every start (the manoeuvre seeds, or the warm starts) runs a
    few IPOPT iterations; the best distinct ones that have not converged are then solved to the
    end.  Level 2 starts from the best level-1 solution.

    ``previous``: a plan of a nearby scenario.  When it was planned on the same compiled problem
    (same horizon and obstacle slots), its distinct finished minima restart from their primal-dual
    points (a few iterations each) instead of the seeds; otherwise its paths join the seeds.
    """
    options = options or PlannerOptions()
    cache = cache or DEFAULT_CACHE
    t_start = time.perf_counter()
    deadline = t_start + options.time_budget_s
    tr = transcribe(scenario, options)
    t_build = time.perf_counter()
    prob = cache.get(tr.key, options.ipopt)
    build_s = time.perf_counter() - t_build
    deadline += build_s  # building is a one-time cost, not the plan's
    n = tr.key.steps

    p1 = prob.pack(tr.params, (1.0, options.regularisation, options.regularisation))
    starts = _warm_starts(previous, prob, tr, options.warm_starts)
    if not starts:
        seeds = make_seeds(scenario, tr.obstacles, options.max_seeds)
        if previous is not None and len(previous.level1.controls) == n:
            # a plan of another structure (e.g. one obstacle more): its paths are still good guesses
            seeds = [Seed("previous_level1", previous.level1.controls, previous.level1.states),
                     Seed("previous_level2", previous.level2.controls, previous.level2.states), *seeds]
        starts = [_Start(sd.name, _resimulate(prob, tr, sd.controls)) for sd in seeds]

    def screen(start: _Start) -> tuple[_Start, LocalSolution | None]:
        remaining = deadline - time.perf_counter()
        if remaining <= 0.01:
            return start, None
        cap = options.warm_iterations if start.lam is not None else options.screen_iterations
        return start, _local_solve(prob, tr, p1, start.w0, tr.ubg, remaining, start.lam, start.mode, cap)

    def refine(item: tuple[_Start, LocalSolution]) -> tuple[_Start, LocalSolution]:
        start, sol = item
        remaining = deadline - time.perf_counter()
        if remaining <= 0.01:
            return start, sol
        more = _local_solve(prob, tr, p1, sol.w, tr.ubg, remaining, (sol.lam_g, sol.lam_x), mode="resume")
        spent = sol.iterations + more.iterations
        if more.status not in ("optimal", "acceptable") and deadline - time.perf_counter() > 0.01:
            # resuming can fail where the stopped point is poor; a full solve from the start cannot do worse
            again = _local_solve(prob, tr, p1, start.w0, tr.ubg, deadline - time.perf_counter(), start.lam, start.mode)
            spent += again.iterations
            if again.status in ("optimal", "acceptable") or again.J1 < more.J1:
                more = again
        more.iterations = spent
        return start, more

    t1 = time.perf_counter()
    # phase 1: every start, a few iterations each; phase 2: the most promising distinct ones to the end
    results = _map(screen, starts, options.workers, progress, "level 1: {}/{} starts")
    best_distinct = _rank_distinct(prob, results)[: options.refine_best]
    unfinished = [i for i in best_distinct if results[i][1].capped]  # type: ignore[union-attr]
    for i, item in zip(unfinished, _map(refine, [results[i] for i in unfinished], options.workers), strict=True):
        results[i] = item
    level1_s = time.perf_counter() - t1

    candidates: list[Candidate] = []
    feasible: list[tuple[Candidate, LocalSolution]] = []
    for start, sol in results:
        if sol is None:
            w = start.w0
            j1 = float(prob.j1_function(w, p1)[0])
            sol = LocalSolution("best_effort", "not solved: time budget spent", w, np.zeros(tr.lbg.size),
                                np.zeros(tr.lbw.size), j1, 0, 0.0)
        cand = Candidate(start.name, sol.J1, sol.status, sol.iterations, sol.message, _trajectory(prob, tr, sol.w),
                         WarmStart(tr.key, sol.w, sol.lam_g, sol.lam_x))
        candidates.append(cand)
        if _lateral_ok(prob, tr, sol.w):
            feasible.append((cand, sol))

    t2 = time.perf_counter()
    if not feasible:
        best_c = min(candidates, key=lambda c: c.J1)
        w = _resimulate(prob, tr, best_c.trajectory.controls)
        return _finish(scenario, tr, prob, "failed",
                       "no start satisfies the lateral-acceleration limit: the initial state already exceeds it",
                       best_c.J1, w, best_c.J1, w, candidates, t_start, level1_s, 0.0, build_s)
    # best J1; among near-equal ones prefer a converged solution
    best_c, best = min(feasible, key=lambda cs: (cs[1].J1 * (1 + 1e-9), STATUS_ORDER[cs[1].status]))
    j1_star = best.J1
    eps = max(scenario.epsilon * j1_star, options.epsilon_floor * tr.j1_ref)
    ubg2 = tr.ubg.copy()
    ubg2[-1] = 1.0
    p2 = prob.pack(tr.params, (0.0, 1.0, options.regularisation), 1.0 / (j1_star + eps))
    status: Status = best.status
    message = f"level 1 best of {len(candidates)} starts: {best_c.seed}"
    remaining = deadline - time.perf_counter()
    w2 = best.w
    j1_2 = j1_star
    w2_warm: WarmStart | None = None
    if remaining > 0.01:
        w20, lam20 = best.w, (best.lam_g, best.lam_x)
        prev2 = previous.warm_level2 if previous is not None else None
        if (previous is not None and prev2 is not None and prev2.key == tr.key
                and _same_path(previous.level1.states, prob.split(best.w)[0][:: prob.key.substeps], 0.5)):
            # the same manoeuvre class as before: the previous level-2 point is the better start
            w20, lam20 = _resimulate(prob, tr, prob.split(prev2.w)[1]), (prev2.lam_g, prev2.lam_x)
        sol2 = _local_solve(prob, tr, p2, w20, ubg2, remaining, lam20, mode="warm")
        w2_warm = WarmStart(tr.key, sol2.w, sol2.lam_g, sol2.lam_x)
        ok = sol2.J1 <= (j1_star + eps) * (1 + 1e-4) and _lateral_ok(prob, tr, sol2.w)
        if ok:
            w2, j1_2 = sol2.w, sol2.J1
            status = _worse(status, sol2.status)
            if sol2.status == "best_effort":
                message += f"; level 2 stopped early ({sol2.message}), its last feasible iterate is used"
        else:
            status = "best_effort"
            message += (f"; level 2 did not keep J1 <= J1* + eps (J1 = {sol2.J1:.6g} > {j1_star + eps:.6g}, "
                        f"{sol2.message}), the level-1 path is used")
    else:
        status = "best_effort"
        message += "; time budget spent before level 2, the level-1 path is used"
    if any(sol is None for _, sol in results):
        status = "best_effort"
        message += "; some starts were skipped for the time budget"
    level2_s = time.perf_counter() - t2
    result = _finish(scenario, tr, prob, status, message, j1_star, best.w, j1_2, w2, candidates,
                     t_start, level1_s, level2_s, build_s, eps)
    result.warm_level2 = w2_warm
    return result


def _finish(
    scenario: Scenario, tr: Transcription, prob: CompiledProblem, status: Status, message: str,
    j1_1: float, w1: np.ndarray, j1_2: float, w2: np.ndarray, candidates: list[Candidate],
    t_start: float, level1_s: float, level2_s: float, build_s: float, epsilon_abs: float = 0.0,
) -> PlanResult:
    traj1 = _trajectory(prob, tr, w1)
    traj2 = _trajectory(prob, tr, w2)
    j2 = float(tr.params.dt * np.sum(traj2.controls[:, 1] ** 2))
    # severity report on the quadrature sample grid, all obstacles (pruned ones included)
    from planner.evaluate import fine_states

    t, xs = fine_states(scenario, traj2.controls, 2 * prob.key.substeps)
    by_obs = severity_along(scenario, t, xs)
    total_s = time.perf_counter() - t_start - build_s
    return PlanResult(
        status=status,
        message=message,
        J1_level1=j1_1,
        level1=traj1,
        J1_level2=j1_2,
        J2_level2=j2,
        level2=traj2,
        severity=SeverityProfile(t, by_obs),
        candidates=candidates,
        timing={"total_s": total_s, "level1_s": level1_s, "level2_s": level2_s, "build_s": build_s},
        info={
            "substeps": prob.key.substeps,
            "kernel": prob.kernel,  # "c": compiled severity kernels; "sx": CasADi's SX machine
            "slots": {"ellipse": prob.key.n_ellipse, "rectangle": prob.key.n_rect},
            "planned_obstacles": [o.id for o in tr.obstacles],
            "epsilon_abs": epsilon_abs,  # the slack of eq. (16) used: J1 <= J1* + epsilon_abs
        },
    )
