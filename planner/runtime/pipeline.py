"""The two-level planner of Wang & Gerdts: :func:`plan`, and :func:`follow` for live drags.

:func:`plan` runs the stages a reader expects, each in a module of :mod:`planner.runtime`:

1. **set-up** (:func:`planner.runtime.run.begin`): the scenario is transcribed onto its compiled
   problem (built once per structure, then only its parameters change);
2. **level-1 starts** (:mod:`planner.runtime.level1`): method "global" evaluates thousands of
   control profiles in one batched global stage (:mod:`planner.search.global_stage`) and keeps the
   best profile of each distinct manoeuvre class (:mod:`planner.formulation.manoeuvre`); method
   "multistart" (the first planner) takes the manoeuvre seeds of :mod:`planner.search.seeds`.  A
   previous plan of the same structure adds its distinct minima as primal-dual warm starts
   (:mod:`planner.runtime.replan`);
3. **level-1 refinement** (:mod:`planner.runtime.level1`, :mod:`planner.runtime.local_solves`):
   local solves of OCP1, eq. (12) subject to (7)–(11), (13), (14), on this thread and on helper
   processes (:mod:`planner.runtime.tasks`); the answer is the least J1 with the tie rule of
   :func:`planner.runtime.answer.level1_answer`;
4. **level 2** (:mod:`planner.runtime.level2`): the least steering effort, eq. (15), among paths
   with J1 <= J1* + eps, eq. (16), from the best level-1 path;
5. **the result**: an immutable :class:`planner.result.PlanResult` with the severity report.

Neither function raises for numerical trouble: a local solver failure or the end of the wall-time
budget still returns the best feasible path found (status ``best_effort``), and ``failed`` only
when nothing feasible exists.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from planner.formulation.evaluate import fine_states, severity_along
from planner.formulation.problem import j2
from planner.formulation.transcription import objective_ref, quadrature_message
from planner.model.scenario import Scenario
from planner.model.vehicle import lateral_acceleration, lateral_steering_cap
from planner.options import PlannerOptions
from planner.result import STATUS_ORDER, Candidate, PlanResult, SeverityProfile, Status, Trajectory
from planner.runtime.answer import level1_answer
from planner.runtime.level1 import global_starts, run_global_stage, search_global, search_multistart, seed_starts
from planner.runtime.level2 import Level2, solve_level2
from planner.runtime.local_solves import solve_or_keep
from planner.runtime.problem_cache import DEFAULT_CACHE, ProblemCache
from planner.runtime.replan import Level2Basis, previous_paths, previous_scale, screened_starts, warm_starts
from planner.runtime.run import Run, Solved, Start, begin, rescaled
from planner.runtime.tasks import Level2Ahead, prepare_helpers, solve_ahead
from planner.solvers.local import LocalSolution
from planner.solvers.node_solve import ProgressFn

PHASE_CONVERGED = "converged"
PHASE_FOLLOWING = "following"


# --------------------------------------------------------------------------- the entry points


def plan(
    scenario: Scenario,
    previous: PlanResult | None = None,
    options: PlannerOptions | None = None,
    progress: ProgressFn | None = None,
    cache: ProblemCache | None = None,
) -> PlanResult:
    """Plan the minimum-collision-severity path of ``scenario`` (both levels).

    ``previous``: a plan of a nearby scenario.  When it was planned on the same compiled problem
    (same horizon and obstacle slots), its distinct finished minima restart from their primal-dual
    points; otherwise its paths join the starts as guesses.  See the module docstring for the stages.
    """
    options = options or PlannerOptions()
    run = previous_scale(begin(scenario, options, DEFAULT_CACHE if cache is None else cache), previous)
    prepare_helpers(run)
    t1 = time.perf_counter()
    warm = warm_starts(run, previous)
    search: dict[str, Any] = {}
    if options.method == "multistart":
        results = search_multistart(run, warm or seed_starts(run, previous), progress)
    elif any(run.at_floor(s) for s in warm):
        # a previous minimum has J1 = 0 in the new scene: a global minimiser of J1 >= 0, which ends
        # the level-1 search (search_global); the global stage's starts could at best tie with it
        search = {"profiles_evaluated": 0, "skipped": "a previous minimum has J1 = 0: a global minimiser"}
        results = search_global(run, warm, [], search, progress)
    else:
        # the global stage first: its starts and the previous minima are one ranked list; a re-plan's
        # first warm solve runs beside it on a helper process
        ahead = solve_ahead(run, warm)
        lead = Level2Ahead(Level2Basis.of(previous)) if warm else None
        try:
            stage, search = run_global_stage(run, [] if warm else previous_paths(run, previous))
            # the local solves' objective scale: the stage's best J1
            # (see planner.formulation.transcription.objective_ref);
            # a re-plan that follows previous minima keeps the scale their primal-dual points are on
            if not warm:
                run = rescaled(run, objective_ref(run.tr.j1_ref, stage.best[0].J1 if stage.best else 0.0, run.floor))
            fresh = global_starts(run, stage, search)
            if not warm and not fresh:  # nothing to refine (cannot happen with the seeds in the stage)
                fresh = seed_starts(run, previous)
            screened = screened_starts(run, previous) if warm else []
            results = search_global(run, warm, fresh, search, progress, screened, ahead, lead)
            return _conclude(run, results, previous, time.perf_counter() - t1, search, PHASE_CONVERGED,
                             lead=lead)
        finally:
            if ahead is not None:
                ahead.drop()  # (where the plan did not need it, or raised)
            if lead is not None:
                lead.drop()
    return _conclude(run, results, previous, time.perf_counter() - t1, search, PHASE_CONVERGED)


def follow(
    scenario: Scenario,
    previous: PlanResult,
    options: PlannerOptions | None = None,
    cache: ProblemCache | None = None,
) -> PlanResult:
    """One cheap step for a live drag: ``previous``'s path, moved a few iterations toward the new optimum.

    Level 1 restarts from the one of ``previous``'s minima that is best in the new scene (primal-dual
    warm start, at most ``options.follow_iterations`` iterations), level 2 likewise from
    ``previous``'s level 2; the other minima are carried along unsolved, so a drag that pushes an
    obstacle into the path shown switches to another class the plan had found.  There is no global
    search: the result says ``info["phase"] == "following"`` and ``info["path_moved"]`` (False: the
    step's optimum is the path already shown), and on release :func:`plan` gives the
    converged, global answer.  A ``previous`` of another structure (an obstacle added or removed)
    has nothing to follow: the full :func:`plan` runs.
    """
    options = options or PlannerOptions()
    run = previous_scale(begin(scenario, options, DEFAULT_CACHE if cache is None else cache), previous)
    warm = warm_starts(run, previous)
    if not warm:
        return plan(scenario, previous, options, cache=cache)
    t1 = time.perf_counter()
    start = min(warm, key=lambda s: run.score(s.controls))
    followed = solve_or_keep(run, start, options.follow_iterations)
    status: Status = followed.status if followed is not None else "best_effort"
    results: list[Solved] = [(start, followed)] + [(s, _carried(run, s, status)) for s in warm if s is not start]
    step = _conclude(run, results, previous, time.perf_counter() - t1, {}, PHASE_FOLLOWING,
                     level2_iterations=options.follow_iterations)
    # whether the step answers with a new path, or with the one shown because its optimum did not move
    moved = not np.array_equal(step.level2.states, previous.level2.states)
    return dataclasses.replace(step, info={**step.info, "path_moved": moved})


def _carried(run: Run, start: Start, status: Status) -> LocalSolution:
    """A previous minimum that a follow step does not solve: kept as it is, with its solver point,
    for the next step or the release's plan to take up where the drag makes it the best; never
    this step's answer (unsolved in the new scene).  It takes the ``status`` of the step's solve, so
    that the next step weighs every start alike (:func:`planner.runtime.replan.warm_starts` keeps
    the finished ones where there are any)."""
    kept = run.kept(start, status, "carried through the drag, not solved again")
    return dataclasses.replace(kept, feasible=False, carried=True)


# --------------------------------------------------------------------------- 4. level 2 and 5. the result


def _conclude(run: Run, results: list[Solved], previous: PlanResult | None, level1_s: float,
              search: dict[str, Any], phase: str, level2_iterations: int | None = None,
              lead: Level2Ahead | None = None) -> PlanResult:
    """Stages 4 and 5: the best feasible level-1 minimum (:func:`planner.runtime.answer.level1_answer`),
    level 2 from it, the result.

    ``lead``: level 2's solve started on a helper from the best minimum before the last level-1
    solves (:class:`planner.runtime.tasks.Level2Ahead`); taken where that minimum is still the best."""
    candidates, feasible = _candidates(run, results)
    t2 = time.perf_counter()
    if not feasible:
        best_c = min(candidates, key=lambda c: c.objective)
        best = run.kept(Start(best_c.seed, best_c.trajectory.controls), "failed", "", best_c.J1)
        if all(sol is None for _, sol in results):
            why = (f"the time budget ({run.options.time_budget_s:g} s) was spent before any start was solved; "
                   "the best start is shown, its limits unchecked")
        elif run.tr.drivable is None:
            why = "no start satisfies the lateral-acceleration limit" + _start_beyond_limit(run.scenario)
        else:
            why = ("no local solve found a path that keeps the lateral-acceleration limit and the drivable area"
                   + _start_beyond_limit(run.scenario))
        return _result(run, "failed", why,
                       best, Level2(best, "failed", "", None, ""), candidates, level1_s, 0.0, 0.0, phase, search)
    best = level1_answer([sol for _, sol in feasible], run.floor, run.options.regularisation)
    best_c = next(c for c, sol in feasible if sol is best)
    bounds, eps = run.bounds(best)
    sqp = lead.take(best) if lead is not None else None
    lvl2 = solve_level2(run, best, bounds, Level2Basis.of(previous), level2_iterations, sqp)
    status = _worse(best.status, lvl2.status)
    notes = [f"level 1 best of {len(candidates)} starts: {best_c.seed}"]
    if best.status == "best_effort":
        notes.append(f"its solve did not converge ({best.message})")
    notes += [lvl2.note] if lvl2.note else []
    if any(sol is None for _, sol in results):
        status = "best_effort"
        notes.append("some starts were skipped for the time budget")
    return _result(run, status, "; ".join(notes), best, lvl2, candidates, level1_s,
                   time.perf_counter() - t2, eps, phase, search, level2_ahead=sqp is not None)


def _candidates(run: Run, results: list[Solved]) -> tuple[list[Candidate], list[tuple[Candidate, LocalSolution]]]:
    """Every start as a candidate (skipped ones at their start point); the feasible ones with their solutions."""
    candidates: list[Candidate] = []
    feasible: list[tuple[Candidate, LocalSolution]] = []
    for start, sol in results:
        if sol is None:
            sol = run.kept(start, "best_effort", "not solved: time budget spent")
            sol = dataclasses.replace(sol, feasible=False)  # its limits were never checked
        cand = Candidate(start.name, sol.J1, sol.status, sol.iterations, sol.message,
                         _trajectory(run, sol), sol.warm, start.classes, sol.capped, sol.score, sol.carried)
        candidates.append(cand)
        if sol.feasible:
            feasible.append((cand, sol))
    return candidates, feasible


def _trajectory(run: Run, sol: LocalSolution) -> Trajectory:
    return Trajectory(np.arange(run.tr.key.steps + 1) * run.tr.params.dt, sol.states, sol.controls)


def _worse(a: Status, b: Status) -> Status:
    return a if STATUS_ORDER[a] >= STATUS_ORDER[b] else b


def _result(run: Run, status: Status, message: str, best: LocalSolution, lvl2: Level2,
            candidates: list[Candidate], level1_s: float, level2_s: float, epsilon_abs: float,
            phase: str, search: dict[str, Any], level2_ahead: bool = False) -> PlanResult:
    """``level2_ahead``: level 2's solve ran on a helper during level 1 (timing ``level2_ahead``)."""
    traj1, traj2 = _trajectory(run, best), _trajectory(run, lvl2.sol)
    # severity report on twice the quadrature's sample grid, all obstacles (pruned ones included)
    t, xs = fine_states(run.scenario, traj2.controls, 2 * run.solver.substeps)
    total_s = time.perf_counter() - run.t_start - run.build_s
    return PlanResult(
        status=status,
        message=quadrature_message(message, run.tr),
        J1_level1=best.J1,
        level1=traj1,
        J1_level2=lvl2.sol.J1,
        J2_level2=j2(traj2.controls[:, 1], run.tr.params.dt),
        level2=traj2,
        severity=SeverityProfile(t, severity_along(run.scenario, t, xs)),
        candidates=candidates,
        timing={"total_s": total_s, "level1_s": level1_s, "level2_s": level2_s, "build_s": run.build_s,
                **({"global_stage_s": search["seconds"], "global_stage_reused_paths": float(search["reused"])}
                   if "seconds" in search else {}),
                **({"level2_ahead": 1.0} if level2_ahead else {})},
        info={
            "method": run.options.method,
            "local_solver": run.local_solver,
            "level2_solver": lvl2.solver,
            "phase": phase,  # "converged": a full plan; "following": one cheap step of a live drag
            "substeps": run.solver.substeps,
            "kernel": run.solver.kernel,  # "c": compiled C kernels; "sx": CasADi's SX machine
            "slots": dict(run.solver.slots),
            "planned_obstacles": [o.id for o in run.tr.obstacles],
            # the slack of eq. (16) on the principle's measure: J1 <= J1* + epsilon_abs under "total",
            # every J1_i <= J1_worst* + epsilon_abs under "worst_off"
            "epsilon_abs": epsilon_abs,
            "objective_ref": run.tr.objective_ref,  # the local solves divide J1 by this (solve.objective_ref)
            **({"global_stage": {k: v for k, v in search.items() if k not in ("seconds", "reused")}}
               if search else {}),
        },
        warm_level2=lvl2.warm,
        principle=run.tr.principle,
        terms_level1=_terms(run, best),
        terms_level2=_terms(run, lvl2.sol),
    )


def _terms(run: Run, sol: LocalSolution) -> dict[str, float]:
    """Each planned obstacle's term of J1 along ``sol``'s path, by id (the solver's quadrature)."""
    terms = sol.terms if sol.terms is not None else run.terms(sol.controls)
    return {o.id: float(v) for o, v in zip(run.tr.obstacles, terms, strict=True)}


def _start_beyond_limit(scenario: Scenario) -> str:
    """Why no path keeps the lateral limit, where the initial state is already beyond it (else "")."""
    ego = scenario.ego
    limit = ego.lateral_accel_limit
    if limit is None:
        return ""
    a0 = abs(float(lateral_acceleration(ego.speed, ego.steering, ego.wheelbase)))
    if a0 <= limit:
        return ""
    within = float(lateral_steering_cap(limit, max(ego.speed, 1e-4), ego.wheelbase))
    return (f": the initial state is already beyond it (ego.steering {ego.steering:g} rad at ego.speed "
            f"{ego.speed:g} m/s is {a0:.3g} m/s^2 of lateral acceleration, ego.lateral_accel_limit "
            f"{limit:g} m/s^2); start with |steering| <= {within:.3g} rad, a lower speed, or a higher limit")
