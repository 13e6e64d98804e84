"""The two-level planner of Wang & Gerdts: :func:`plan`, and :func:`follow` for live drags.

:func:`plan` runs the stages a reader expects, each one small function below:

1. **set-up** (:func:`_begin`): the scenario is transcribed onto its compiled problem (built once
   per structure, then only its parameters change);
2. **level-1 starts**: method "global" evaluates thousands of control profiles in one batched
   global stage (:mod:`planner.search.global_stage`) and keeps the best profile of each distinct manoeuvre
   class (:mod:`planner.formulation.manoeuvre`); method "multistart" (the first planner) takes the manoeuvre
   seeds of :mod:`planner.search.seeds`.  A previous plan of the same structure adds its distinct minima
   as primal-dual warm starts;
3. **level-1 refinement**: local solves of OCP1, eq. (12) subject to (7)–(11), (13), (14);
4. **level 2**: the least steering effort, eq. (15), among paths with J1 <= J1* + eps, eq. (16),
   from the best level-1 path;
5. **the result**: an immutable :class:`planner.result.PlanResult` with the severity report.

Neither function raises for numerical trouble: a local solver failure or the end of the wall-time
budget still returns the best feasible path found (status ``best_effort``), and ``failed`` only
when nothing feasible exists.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.formulation.evaluate import fine_states, severity_along
from planner.formulation.manoeuvre import Manoeuvre
from planner.formulation.problem import j2, severity_bound
from planner.formulation.transcription import DRIVABLE_TOL, Transcription, objective_ref, quadrature_message, transcribe
from planner.model.scenario import Scenario
from planner.model.vehicle import lateral_acceleration, lateral_steering_cap
from planner.options import PlannerOptions
from planner.result import STATUS_ORDER, Candidate, PlanResult, SeverityProfile, Status, Trajectory, WarmStart
from planner.runtime.parallel import DEFAULT_POOL, Ahead, RunSpec, new_token
from planner.runtime.problem_cache import DEFAULT_CACHE, ProblemCache
from planner.search.global_stage import GlobalStageResult
from planner.search.seeds import Seed, make_seeds
from planner.solvers.local import LocalSolution, LocalSolver
from planner.solvers.node_solve import NodeSolver, ProgressFn, map_threads

PHASE_CONVERGED = "converged"
PHASE_FOLLOWING = "following"
SAME_PATH_M = 0.25  # [m] two local minima closer than this everywhere are one path
FAR = 4.0  # a previous minimum this many times above the best one of a re-plan is beaten by far ...
WORSENED = 0.05  # ... unless the drag raised its J1 by more than this fraction (then it may slide far) ...
FAR_WORSENED = 20.0  # ... and is still less than this many times above the best one
SCREEN_ITERATIONS = 5  # a screened start gets this many iterations, and goes on where it then beats
# the best minimum (a stopped start below the best finished one would otherwise be the answer, unfinished)
REFINE_BATCH = 2  # screened starts below the best minimum are refined this many at a time (lowest first),
# whatever ``options.workers`` is: the plan must not depend on the cores it ran on
SCREEN_HINT_RATIO = 3.0  # a cold plan screens the classes whose best profile is within this of the best one
UNTOUCHED = 1e-9  # a path whose J1 changed by less than this fraction is one the change did not touch
TIE_J1 = 1e-4  # level-1 minima within this fraction of the least J1 are one tie (_best)


@dataclass(frozen=True, eq=False)
class Start:
    """One start of the level-1 search: controls (N, 2), with a solver point when warm.

    ``classes``: the global stage's classes (manoeuvre labels, or a seed's name) the start stands
    for: a stage start its own; a warm start those of every start of the previous plans that
    ended on its path.  ``previous_j1``, ``previous_status``: a warm start's J1 and its solve's
    status in the previous plan's scene; ``hint``: a stage start's J1 on the stage's quadrature.
    """

    name: str
    controls: np.ndarray
    warm: WarmStart | None = None
    mode: str = "cold"  # "cold", "warm" (from a converged point) or "resume" (from a stopped one)
    classes: frozenset[str] = frozenset()
    previous_j1: float | None = None
    hint: float = math.inf
    previous_status: Status | None = None


@dataclass(frozen=True)
class _Run:
    """What every stage of one :func:`plan` call needs: the problem, its solver, the clock."""

    scenario: Scenario
    options: PlannerOptions
    tr: Transcription
    solver: LocalSolver
    t_start: float
    deadline: float
    build_s: float
    cache: ProblemCache
    local_solver: str = "ipopt"  # which local solver runs ("stages" or "ipopt"), for info["local_solver"]
    evaluated: dict[bytes, tuple[np.ndarray, float, bool, bool]] = field(default_factory=dict)
    """The roll-out, J1, lateral check and road check of every control profile evaluated in this
    plan, by its bytes (each once)."""
    token: int = field(default_factory=new_token, init=False)
    """This problem's name for the helper processes (:mod:`planner.runtime.parallel`); a rescaled run is
    another problem and gets another."""

    def spec(self) -> RunSpec:
        """What a helper process needs to rebuild this run (:func:`helper_run`)."""
        return RunSpec(self.token, self.scenario, self.options, self.tr.params.j1_scale, self.deadline)

    def fallback(self) -> LocalSolver | None:
        """IPOPT on the node grid, where the default solver is another one (else ``None``)."""
        if isinstance(self.solver, NodeSolver):
            return None
        return NodeSolver(self.cache.get(self.tr.key, self.options), self.tr, self.options)

    def remaining(self) -> float:
        return self.deadline - time.perf_counter()

    @property
    def helpers(self) -> bool:
        """Whether this plan may use helper processes (:mod:`planner.runtime.parallel`)."""
        return self.options.workers > 1 and DEFAULT_POOL.enabled

    def solve(self, start: Start, max_iter: int | None = None, level: int = 1,
              bound: float = math.inf) -> LocalSolution | None:
        """A local solve within the remaining budget, or ``None`` when the budget is spent."""
        if self.remaining() <= 0.01:
            return None
        return self.solver.solve(level, start.controls, start.warm, self.deadline, max_iter, start.mode, bound)

    def _point(self, controls: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        key = np.ascontiguousarray(controls, dtype=float).tobytes()
        got = self.evaluated.get(key)
        if got is None:
            states, j1, lateral_ok = self.solver.evaluate(controls)
            got = self.evaluated[key] = (states, j1, lateral_ok, self.on_road(states))
        return got

    def states(self, controls: np.ndarray) -> np.ndarray:
        """The solver's roll-out (N + 1, 5) of ``controls``."""
        return self._point(controls)[0]

    def j1(self, controls: np.ndarray) -> float:
        """J1 of eq. (12) of ``controls`` on the solver's quadrature."""
        return self._point(controls)[1]

    def feasible(self, controls: np.ndarray) -> bool:
        """Whether ``controls`` keep the path constraints: the lateral-acceleration limit and the road."""
        _, _, lateral_ok, road_ok = self._point(controls)
        return lateral_ok and road_ok

    def keeps_road(self, controls: np.ndarray) -> bool:
        """Whether the roll-out of ``controls`` keeps the drivable area (always, without one)."""
        return self._point(controls)[3]

    def at_floor(self, start: Start) -> bool:
        """Whether ``start`` is already a global minimiser: J1 below the absolute floor of eq. (16)'s
        epsilon (J1 >= 0 everywhere), and feasible."""
        return self.j1(start.controls) <= self.floor and self.feasible(start.controls)

    @property
    def floor(self) -> float:
        """The absolute floor of eq. (16)'s epsilon [J1]: J1 below it is no contact (a tie with 0)."""
        return self.options.epsilon_floor * self.tr.j1_ref

    def kept(self, start: Start, status: Status, message: str, j1: float | None = None,
             iterations: int = 0, seconds: float = 0.0) -> LocalSolution:
        """``start`` itself as a solution (its path; a solver point only if the start had one)."""
        states = self.states(start.controls)
        return LocalSolution(status, message, start.controls, states,
                             self.j1(start.controls) if j1 is None else j1, iterations, seconds,
                             warm=start.warm or WarmStart(self.solver.key, None),
                             feasible=self.feasible(start.controls))

    def on_road(self, states: np.ndarray) -> bool:
        """Whether ``states`` keep the drivable area (always, without one)."""
        area = self.tr.drivable
        return area is None or area.check(states) <= DRIVABLE_TOL


def _same_path(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.max(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])) < SAME_PATH_M)


def _keeps_bound(j1: float, bound: float) -> bool:
    """Whether J1 keeps the level-2 bound of eq. (16), ``J1 <= J1* + eps``, within the SQP's 1e-4."""
    return j1 <= bound * (1 + 1e-4)


# --------------------------------------------------------------------------- 1. set-up


def _solver(tr: Transcription, options: PlannerOptions, cache: ProblemCache) -> tuple[LocalSolver, str]:
    """The local solver of ``tr`` (built once per compiled problem in ``cache``) and its name."""
    from planner.solvers import stage_solver

    if options.method == "global" and options.local_solver == "stages" and (
            tr.drivable is None or stage_solver.TAKES_DRIVABLE_AREA):
        return stage_solver.StageSolver(cache.stage(tr.key, options), tr, options), "stages"
    # with the stage solver's road rows switched off, the drivable area needs the node-grid OCP
    name = "ipopt"
    if tr.drivable is not None and options.local_solver == "stages" and options.method == "global":
        name = "ipopt (the drivable area needs it; the stage solver does not take it)"
    return NodeSolver(cache.get(tr.key, options), tr, options), name


def _begin(scenario: Scenario, options: PlannerOptions, cache: ProblemCache) -> _Run:
    t_start = time.perf_counter()
    tr = transcribe(scenario, options)
    t_build = time.perf_counter()
    solver, name = _solver(tr, options, cache)
    build_s = time.perf_counter() - t_build  # building is a one-time cost, not the plan's
    return _Run(scenario, options, tr, solver, t_start, t_start + options.time_budget_s + build_s, build_s, cache,
                name)


def _previous_scale(run: _Run, previous: PlanResult | None) -> _Run:
    """``run`` on the objective scale of ``previous`` (its warm points were found on it), where
    ``previous`` came from the same method (a global stage sets its own scale after)."""
    ref = previous.info.get("objective_ref") if previous is not None else None
    if ref is None or previous is None or previous.info.get("method") != run.options.method:
        return run
    return _rescaled(run, float(ref))


def _rescaled(run: _Run, j1_objective: float) -> _Run:
    """``run`` with its local solves' J1 divided by ``j1_objective`` (:func:`planner.solvers.node_solve.objective_ref`)."""
    if j1_objective == run.tr.objective_ref:
        return run
    tr = run.tr.with_objective_ref(j1_objective)
    solver, _ = _solver(tr, run.options, run.cache)
    return dataclasses.replace(run, tr=tr, solver=solver)


def helper_run(spec: RunSpec) -> _Run:
    """A helper process's copy of a plan's run (:mod:`planner.runtime.parallel`): the same problem on the
    same objective scale, with the plan's deadline."""
    run = _begin(spec.scenario, spec.options, DEFAULT_CACHE)
    if spec.j1_scale != run.tr.params.j1_scale:
        tr = dataclasses.replace(run.tr, params=dataclasses.replace(run.tr.params, j1_scale=spec.j1_scale))
        run = dataclasses.replace(run, tr=tr, solver=_solver(tr, run.options, run.cache)[0])
    return dataclasses.replace(run, deadline=spec.deadline)


def _parallel(run: _Run, task: str, items: list[Any], progress: ProgressFn | None = None,
              label: str = "") -> list[Any]:
    """``[TASKS[task](run, x) for x in items]``, on the calling thread and up to
    ``options.workers - 1`` helper processes (:mod:`planner.runtime.parallel`), in item order."""
    fn = TASKS[task]
    if run.helpers and len(items) > 1:
        return DEFAULT_POOL.map(run.spec(), task, fn, run, items, run.options.workers, progress, label)
    return map_threads(lambda x: fn(run, x), items, 1, progress, label)


def _ahead(run: _Run, warm: list[Start]) -> Ahead | None:
    """A re-plan's first warm solve (the previous minimum of least J1 in the new scene, the first
    that :func:`_search_global` solves), started on a helper process while the global stage runs."""
    if not run.helpers or not warm:
        return None
    first = min(warm, key=lambda s: run.j1(s.controls))
    if _untouched(run, first):
        return None
    return DEFAULT_POOL.submit(run.spec(), "solve", _task_solve, run, first)


@dataclass(eq=False)
class _Level2Ahead:
    """Level 2's solve from the best level-1 minimum so far (:func:`_best`), on a helper process
    while the plan's thread runs the last level-1 solves, one start at a time (:func:`_search_global`,
    step 3); where that minimum stays the best, its level 2 is the plan's (:func:`_conclude`): the
    same computation on the same problem, done meanwhile."""

    basis: Level2Basis | None
    best: LocalSolution | None = None
    job: Ahead | None = None

    def start(self, run: _Run, best: LocalSolution) -> None:
        if not run.helpers:
            return
        self.job = DEFAULT_POOL.submit(run.spec(), "level2", _task_level2, run, (best, self.basis))
        self.best = best if self.job is not None else None

    def take(self, best: LocalSolution) -> _Level2SQP | None:
        """The helper's level-2 solve where it started from ``best`` (waits for it), else ``None``."""
        if self.job is None or best is not self.best:
            return None
        got = self.job.result()
        return got if isinstance(got, _Level2SQP) else None

    def drop(self) -> None:
        if self.job is not None:
            self.job.drop()


# --------------------------------------------------------------------------- 2. level-1 starts


def _warm_starts(run: _Run, previous: PlanResult | None) -> list[Start]:
    """The distinct local minima of ``previous``, best first, as primal-dual warm starts.

    Only a plan of the same solver and compiled problem qualifies (same horizon, sub-steps and
    slot counts); starts that ended on the same path (within 25 cm) are one manoeuvre class and
    give one start.  The re-plan thus follows every class the previous search found, from where it
    ended; the ego's initial state may have changed, so each start's states are re-simulated.
    Each start remembers its J1 in the previous scene (``previous_j1``).
    """
    if previous is None:
        return []
    usable = sorted((c for c in previous.candidates if c.warm is not None and c.warm.key == run.solver.key),
                    key=lambda c: c.J1)
    # the minima the previous search finished; the starts it stopped early were judged unpromising
    finished = [c for c in usable if c.status in ("optimal", "acceptable")]
    usable = finished or usable
    kept: list[tuple[Candidate, set[str]]] = []
    for c in usable:
        same = next((k for k in kept if _same_path(c.trajectory.states, k[0].trajectory.states)), None)
        if same is None:
            kept.append((c, set(c.classes)))
        else:
            same[1].update(c.classes)  # one path: the classes of every start that ended there
    out = []
    for c, classes in kept[: run.options.warm_starts]:
        name = _previous_name(c)
        mode = "warm" if c.status in ("optimal", "acceptable") else "resume"  # a stopped start resumes
        has_point = c.warm is not None and c.warm.data is not None  # a start kept unsolved has none
        out.append(Start(name, c.trajectory.controls, c.warm, mode if has_point else "cold",
                         frozenset(classes), previous_j1=c.J1, previous_status=c.status))
    return out


def _previous_name(c: Candidate) -> str:
    """The name of a start that restarts ``c`` of a previous plan (one ``previous_`` prefix)."""
    return c.seed if c.seed.startswith("previous_") else f"previous_{c.seed}"


def _screened_starts(run: _Run, previous: PlanResult | None) -> list[Start]:
    """The starts ``previous`` screened and did not refine (:func:`_screen_and_refine`), to resume
    from their stopped points (same solver and compiled problem only)."""
    if previous is None:
        return []
    return [Start(_previous_name(c), c.trajectory.controls, c.warm, "resume", c.classes,
                  previous_j1=c.J1, previous_status=c.status)
            for c in previous.candidates
            if c.screened and c.warm is not None and c.warm.key == run.solver.key and c.warm.data is not None]


def _previous_paths(run: _Run, previous: PlanResult | None) -> list[Seed]:
    """A plan of another structure (e.g. one obstacle more): its two paths are still good guesses."""
    if previous is None or len(previous.level1.controls) != run.tr.key.steps:
        return []
    return [Seed("previous_level1", previous.level1.controls, previous.level1.states),
            Seed("previous_level2", previous.level2.controls, previous.level2.states)]


def _seed_starts(run: _Run, previous: PlanResult | None) -> list[Start]:
    """Method "multistart": the manoeuvre seeds (and a previous plan's paths) as cold starts."""
    seeds = _previous_paths(run, previous) + make_seeds(run.scenario, run.tr.obstacles, run.options.max_seeds,
                                                        run.options.kernel, run.options.kernel_cache)
    return [Start(sd.name, sd.controls) for sd in seeds]


def _stage(run: _Run, extra: list[Seed]) -> tuple[GlobalStageResult, dict[str, Any]]:
    """Method "global": the global stage of ``run``'s scenario (with the stage cache of its ego).

    ``extra``: paths evaluated beside the stage's own profiles (a previous plan of another
    structure).  A re-plan of the same structure passes none: its previous minima are followed as
    warm starts anyway, and the stage is then exactly a cold plan's (its cached roll-outs reused).
    """
    from planner.options import GlobalStageOptions
    from planner.search.global_stage import global_stage

    # the planner's kernel setting and cache folder hold for the stage's compiled kernels too
    stage_opts = dataclasses.replace(run.options.global_stage or GlobalStageOptions(),
                                     kernel=run.options.kernel, kernel_cache=run.options.kernel_cache,
                                     extra_profiles=np.asarray([sd.controls for sd in extra]) if extra else None)
    stage = global_stage(run.scenario, stage_opts, cache=run.cache.global_stage_cache(run.scenario))
    # "seconds" and "reused" go to the result's timing: how the answer was computed, not what it is
    # (a plan of the same scene gives the same answer with or without the stage cache)
    info: dict[str, Any] = {"profiles_evaluated": stage.profiles_evaluated, "partial_paths": stage.nodes,
                            "classes": stage.classes, "seconds": stage.seconds, "reused": stage.reused}
    return stage, info


def _global_starts(run: _Run, stage: GlobalStageResult, info: dict[str, Any]) -> list[Start]:
    """The starts of a cold plan: the best profile of each of the ``screen_classes`` most promising
    classes (:func:`_screen_and_refine` screens them and refines the best).

    The global stage ranks every profile by J1 on its own no-tunnelling quadrature, among those
    that keep the drivable area when the scenario has one (the stage knows it: its best profiles
    keep it, so the starts of the best classes do); each start keeps that J1 (``hint``) and its
    class.  Beyond the first ``refine_classes`` only classes within ``SCREEN_HINT_RATIO`` of the
    best profile's J1 are taken: the global minima that came from a lower-ranked class were at
    1.9-2.0 times the best profile (the two road scenes of ``screen_classes``; on the paper and
    stress scenarios every class at 2.8 or more ended at a minimum another class found too).
    Where the stage found fewer classes than there are starts to refine (not screen), further distinct
    paths of the chosen classes follow (one class can hold several local minima of J1, e.g.
    braking with the wheel turned either way).
    """
    seen: list[np.ndarray] = []
    starts: list[Start] = []
    classes: list[Manoeuvre] = []
    ranked = list(enumerate(stage.best))
    top = max(stage.best[0].J1, run.floor) if stage.best else math.inf
    for second_pass in (False, True):
        count = run.options.refine_classes if second_pass else max(run.options.screen_classes,
                                                                    run.options.refine_classes)
        for rank, prof in ranked:
            if len(starts) >= count:
                break
            if (prof.manoeuvre in classes) != second_pass or any(_same_path(prof.states, o) for o in seen):
                continue
            if len(starts) >= run.options.refine_classes and prof.J1 > SCREEN_HINT_RATIO * top:
                continue
            seen.append(prof.states)
            classes.append(prof.manoeuvre)
            starts.append(Start(f"global_{rank + 1}: {prof.manoeuvre.label} ({prof.source})", prof.controls,
                                classes=frozenset({prof.manoeuvre.label}), hint=prof.J1))
        if not second_pass:
            info["start_classes"] = len(starts)  # starts of distinct classes
    return starts


# --------------------------------------------------------------------------- 3. level-1 refinement


Solved = tuple[Start, LocalSolution | None]


def _rank_distinct(results: list[Solved]) -> list[int]:
    """Indices of the solved results, lowest J1 first, one per path (the best of those within 25 cm)."""
    solved = [(i, sol) for i, (_, sol) in enumerate(results) if sol is not None]
    solved.sort(key=lambda item: item[1].J1)
    kept: list[tuple[int, np.ndarray]] = []
    for i, sol in solved:
        if all(not _same_path(sol.states, other) for _, other in kept):
            kept.append((i, sol.states))
    return [i for i, _ in kept]


def _refine(run: _Run, start: Start, sol: LocalSolution) -> LocalSolution:
    """Continue a solve stopped by its iteration cap; a full solve from the start if resuming fails."""
    more = run.solve(Start(start.name, sol.controls, sol.warm, "resume"))
    if more is None:
        return sol
    spent = sol.iterations + more.iterations
    if more.status not in ("optimal", "acceptable"):
        # resuming can fail where the stopped point is poor; a full solve from the start cannot do worse
        again = run.solve(start)
        if again is not None:
            spent += again.iterations
            if again.status in ("optimal", "acceptable") or again.J1 < more.J1:
                more = again
    return dataclasses.replace(more, iterations=spent)


def _solve_or_keep(run: _Run, start: Start, max_iter: int | None = None) -> LocalSolution | None:
    """A local solve from ``start``, never ending above the start's own J1.

    A start with J1 = 0 (below the absolute floor of eq. (16)'s epsilon) is already a global
    minimiser of J1 >= 0: it is kept as it is, since on that plateau only the tie-breaking terms
    have a gradient and a solver could step off it.  Otherwise, where the local solve ended above
    the start (a barrier method can leave the basin it started in), the start is kept, so J1* is
    never worse than the best start the global stage found (up to what the tie-breaking terms
    may trade for smoother controls, about ``regularisation`` times the objective's J1 scale).
    """
    j1_start = run.j1(start.controls)
    if run.at_floor(start):
        return run.kept(start, "optimal", "the start has J1 = 0: nothing to improve", j1_start)
    on_road = run.keeps_road(start.controls)  # a start off the drivable area is no answer
    sol = run.solve(start, max_iter)
    if sol is None or not on_road or sol.J1 <= j1_start + 10.0 * run.options.regularisation * run.tr.objective_ref:
        return sol
    return run.kept(start, "best_effort", f"the local solve ended above its start ({sol.message}); the start is kept",
                    j1_start, sol.iterations, sol.seconds)


def _search_multistart(run: _Run, starts: list[Start], progress: ProgressFn | None) -> list[Solved]:
    """Two phases: every start a few iterations, then the best distinct unfinished ones to the end."""
    opts = run.options

    def screen(start: Start) -> Solved:
        cap = opts.warm_iterations if start.warm is not None else opts.screen_iterations
        return start, run.solve(start, cap)

    results: list[Solved] = map_threads(screen, starts, opts.workers, progress, "level 1: {}/{} starts")
    best = _rank_distinct(results)[: opts.refine_best]
    unfinished = [i for i in best if results[i][1] is not None and results[i][1].capped]  # type: ignore[union-attr]

    def finish(i: int) -> LocalSolution:
        start, sol = results[i]
        assert sol is not None
        return _refine(run, start, sol)

    for i, sol in zip(unfinished, map_threads(finish, unfinished, opts.workers), strict=True):
        results[i] = (results[i][0], sol)
    return results


def _solve_start(run: _Run, start: Start) -> Solved:
    """One start to convergence (a warm start first gets ``warm_iterations``, then resumes)."""
    if start.warm is None:
        return start, _solve_or_keep(run, start)
    sol = _solve_or_keep(run, start, run.options.warm_iterations)
    return start, (_refine(run, start, sol) if sol is not None and sol.capped else sol)


def _beaten_by_far(run: _Run, start: Start, bar: float) -> bool:
    """Whether a previous minimum need not be followed: ``FAR`` times above the best minimum of
    this re-plan (``bar``), and the drag has not made it worse (it is still about the minimum it
    was, so refining it would not bring it down to ``bar``); or ``FAR_WORSENED`` times above it
    however the drag changed it (the drag moved an obstacle toward it; a path that slides away
    from there into a gap the obstacle left is the global stage's to find)."""
    j1 = run.j1(start.controls)
    if start.previous_j1 is None:
        return False
    return j1 > FAR_WORSENED * bar or (j1 > FAR * bar and j1 <= (1.0 + WORSENED) * start.previous_j1)


def _untouched(run: _Run, start: Start) -> bool:
    """Whether a warm start is a minimum the change did not touch: converged in the previous plan,
    and its J1 in the new scene is its J1 there (within ``UNTOUCHED``, relative).  The terms of J1
    along it are then the previous ones (each is >= 0, so an obstacle that moved added and took
    nothing there), it is still that local minimum, and solving it again would take its one or two
    iterations back to the same point."""
    if start.mode != "warm" or start.previous_j1 is None or start.previous_status not in ("optimal", "acceptable"):
        return False
    return abs(run.j1(start.controls) - start.previous_j1) <= UNTOUCHED * max(start.previous_j1, run.floor)


def _search_global(run: _Run, warm: list[Start], fresh: list[Start], info: dict[str, Any],
                   progress: ProgressFn | None, screened_before: list[Start] | None = None,
                   ahead: Ahead | None = None, lead: _Level2Ahead | None = None) -> list[Solved]:
    """Method "global": one ranked list of a re-plan's warm starts and the global stage's starts.

    1. A start with J1 = 0 (below the floor of eq. (16)'s epsilon) and on the road is a global
       minimiser of J1 >= 0: the starts at the floor are kept as they are and nothing else is
       solved (every other local minimum could at best tie with them).
    2. The warm starts (a re-plan's previous minima), lowest J1 in the new scene first: the first
       to its minimum, each further one screened against the best minimum so far (:func:`_screen`:
       a few iterations, and on to its minimum where it then beats that; on
       ``road_oncoming_narrow`` after a 1 m drag two previous minima slid 14 and 32 iterations into
       a third's: its re-plan 680-772 -> 500-516 ms, ``road_bus_stop_gap`` 301-403 -> 222-286 ms in
       three alternating runs, the same J1* on every scenario); one that
       the best minimum so far beats by far and that the drag did not make worse
       (:func:`_beaten_by_far`), or that the change did not touch (:func:`_untouched`), is kept as
       it is, not solved again.
    3. The global stage's starts (:func:`_global_starts`): in a cold plan all of them, screened
       and the best refined (:func:`_screen_and_refine`); in a re-plan (:func:`_worth_refining`)
       those on another path than the previous minima whose profile beats every minimum of step 2
       (by its J1 on the stage's quadrature) are refined, and those of a class no start of the
       previous plans had (and the stage's best start, where the change raised the best previous
       minimum) screened by a few iterations: a drag that opens a new gap is found, one that does
       not costs a few iterations.  A start off the drivable area has no J1 to compare; a re-plan
       refines it only where step 2 found no feasible path.
    4. A re-plan's ``screened_before`` (the starts the previous plan screened and left): those the
       change brought below the best minimum of step 2 are resumed to their minima (the cold plan
       of the new scene would refine them); the others are carried on as they are, so the next
       re-plan of a drag still knows them.

    ``ahead``: step 2's first solve, started on a helper process during the global stage (:func:`_ahead`).
    ``lead``: where step 3 solves at most one start of each kind (so on this thread, one at a time),
    level 2 from the best minimum so far starts on a helper meanwhile (:class:`_Level2Ahead`).
    """
    at_floor = [s for s in warm + fresh if run.at_floor(s)]
    if at_floor:
        if ahead is not None:
            ahead.drop()
        info["refined_starts"] = sum(1 for s in at_floor if s in fresh)
        return [(s, _solve_or_keep(run, s)) for s in at_floor]
    results: list[Solved] = []
    bar = math.inf
    for start in sorted(warm, key=lambda s: run.j1(s.controls)):
        if results and _beaten_by_far(run, start, bar):
            why = f"not solved again: its J1 ({run.j1(start.controls):.6g}) is far above the best, and not raised"
            results.append((start, run.kept(start, "acceptable", why)))
            continue
        if _untouched(run, start):
            assert start.previous_status is not None
            kept = run.kept(start, start.previous_status, "not solved again: the change left its J1 as it was")
            results.append((start, kept))
            if kept.feasible:
                bar = min(bar, kept.J1)
            continue
        if ahead is not None and start is ahead.item:
            sol = ahead.result()
        elif math.isinf(bar):
            sol = _task_solve(run, start)
        else:  # below the best minimum so far after a few iterations, or left there (_screen)
            sol = _screen(run, start, bar)
        results.append((start, sol))
        if sol is not None and sol.feasible:
            bar = min(bar, sol.J1)
        if progress:
            progress(f"level 1: {len(results)} warm starts")
    results += _resume_screened(run, screened_before or [], results, bar)
    bar = min(bar, _best_finished(results))
    if not results and len(fresh) > run.options.refine_classes:
        return _screen_and_refine(run, fresh, info, progress)
    screen: list[Start] = []
    if results:
        fresh, screen = _worth_refining(run, results, fresh, bar)
    if lead is not None and 0 < len(fresh) + len(screen) and len(fresh) <= 1 and len(screen) <= 1:
        # the last solves run here, one at a time (_parallel of one item): the helper is free for level 2
        found = [sol for _, sol in results if sol is not None and sol.feasible]
        if found:
            lead.start(run, _best(run, found))
    info["refined_starts"] = len(fresh) + len(screen)
    results += zip(fresh, _parallel(run, "solve", fresh, progress, "level 1: {}/{} starts"), strict=True)
    bar = min((m.J1 for m in _minima(results) if m.feasible), default=math.inf)
    results += zip(screen, _parallel(run, "screen", [(s, bar) for s in screen]), strict=True)
    return results


def _screen_and_refine(run: _Run, starts: list[Start], info: dict[str, Any],
                       progress: ProgressFn | None) -> list[Solved]:
    """A cold plan's level-1 search over more classes than it refines: the first
    ``refine_classes`` starts (the stage's best classes) to their minima, every further start
    ``SCREEN_ITERATIONS`` iterations, and those of them that then beat the best minimum on to
    theirs, lowest first, until none is left below the best minimum
    (so the answer is always a finished solve, never a stopped one that happened to be lower).

    The global stage's J1 ranks its coarse profiles only roughly (a profile often refines 20-140x
    below its J1, some classes far more than others); a few iterations tell where a start is going
    at a fraction of a full solve (the two road scenes of ``PlannerOptions.screen_classes``: after 5
    iterations their lower-ranked winners were already 12-14 % below the others' minima)."""
    head, tail = starts[: run.options.refine_classes], starts[run.options.refine_classes:]
    both = [(s, None) for s in head] + [(s, SCREEN_ITERATIONS) for s in tail]
    results: list[Solved] = list(zip(starts, _parallel(run, "solve_capped", both, progress, "level 1: {}/{} starts"),
                                     strict=True))
    info["screened_starts"] = len(tail)
    refined = len(head)
    while True:
        best = _best_finished(results)
        todo = [i for i in _rank_distinct(results) if (sol := results[i][1]) is not None and sol.capped
                and sol.J1 < best][:REFINE_BATCH]
        if not todo:
            break
        for i, sol in zip(todo, _parallel(run, "finish", [results[i] for i in todo]), strict=True):
            results[i] = (results[i][0], sol)
        refined += len(todo)
    info["refined_starts"] = refined
    return results


def _best_finished(results: list[Solved]) -> float:
    """The least J1 among the feasible solves that were not stopped by their cap (inf: none)."""
    return min((sol.J1 for _, sol in results if sol is not None and sol.feasible and not sol.capped),
               default=math.inf)


def _resume_screened(run: _Run, starts: list[Start], results: list[Solved], bar: float) -> list[Solved]:
    """Step 4 of :func:`_search_global`: the previous plan's screened starts, resumed where their J1
    in the new scene is below ``bar`` (at most ``refine_classes`` of them, lowest first) and on
    another path than the minima found; the others kept where they stopped (the ``screen_classes``
    lowest: a long drag's re-plans do not pile them up), as starts for the next re-plan, never as
    this plan's answer (unsolved here, they count as not feasible)."""
    seen = [sol.states for sol in _minima(results)]
    out: list[Solved] = []
    resumed = 0
    for start in sorted(starts, key=lambda s: run.j1(s.controls))[: run.options.screen_classes]:
        if (resumed < run.options.refine_classes and run.j1(start.controls) < bar
                and not any(_same_path(run.states(start.controls), o) for o in seen)):
            resumed += 1
            out.append(_solve_start(run, start))
        else:
            kept = run.kept(start, "best_effort", "screened in an earlier plan, not resumed")
            out.append((start, dataclasses.replace(kept, capped=True, feasible=False)))
    return out


def _worsened(results: list[Solved]) -> bool:
    """Whether the change raised the best previous minimum (by more than ``WORSENED``): only then
    can the stage's best start, refined by the previous plan into one of its minima, now end
    elsewhere and lower."""
    followed = [(start, sol) for start, sol in results if sol is not None and sol.feasible]
    if not followed:
        return True
    start, sol = min(followed, key=lambda item: item[1].J1)
    return start.previous_j1 is None or sol.J1 > (1.0 + WORSENED) * start.previous_j1


def _minima(results: list[Solved]) -> list[LocalSolution]:
    return [sol for _, sol in results if sol is not None and sol.status in ("optimal", "acceptable")]


def _worth_refining(run: _Run, results: list[Solved], fresh: list[Start],
                    bar: float) -> tuple[list[Start], list[Start]]:
    """The global stage's starts a re-plan refines beside the previous minima (step 3 of
    :func:`_search_global`), and those it screens.

    ``results``: the previous minima, followed or left; ``bar``: the best feasible J1 among them.
    Only starts on another path than every previous minimum count.  Refined: those whose profile
    beats ``bar``.  Screened (:func:`_screen`): those of a new class (no start of the previous plans
    had it: the change reordered the classes the stage ranks first, as a new gap does; a cold plan
    would screen them too), and the stage's best profile where the change raised the best previous
    minimum (:func:`_worsened`), since a coarse profile often refines far below its J1 (20-140x on
    the paper scenarios).  An off-road start has no J1 to compare: it is refined only where no
    previous minimum is feasible.
    """
    minima = _minima(results)
    seen = [sol.states for sol in minima]
    feasible = any(sol.feasible for sol in minima)
    known = frozenset().union(*(start.classes for start, _ in results))
    on_road = [s for s in fresh if run.keeps_road(s.controls)]
    best = min(on_road, key=lambda s: s.hint) if on_road and _worsened(results) else None
    refine: list[Start] = []
    screen: list[Start] = []
    for s in fresh:
        states = run.states(s.controls)
        if any(_same_path(states, o) for o in seen):
            continue
        if s not in on_road:
            if not feasible:
                refine.append(s)
        elif s.hint < bar:
            refine.append(s)
        elif s is best or not s.classes <= known:
            screen.append(s)
    return refine, screen


def _screen(run: _Run, start: Start, bar: float) -> LocalSolution | None:
    """``SCREEN_ITERATIONS`` iterations from ``start``, continued to its minimum where it then beats
    ``bar``, the best feasible minimum so far (else it is on its way to one of them, or behind)."""
    sol = _solve_or_keep(run, start, SCREEN_ITERATIONS)
    if sol is None or not sol.capped:  # (a stopped iterate may still break the lateral limit)
        return sol
    return _refine(run, start, sol) if sol.J1 < bar else sol


# the level-1 solves that run on helper processes (planner.runtime.parallel): fn(run, item) -> LocalSolution | None


def _task_solve(run: _Run, start: Start) -> LocalSolution | None:
    """:func:`_solve_start`'s solution."""
    return _solve_start(run, start)[1]


def _task_level2(run: _Run, item: tuple[LocalSolution, Level2Basis | None]) -> _Level2SQP:
    """:class:`_Level2Ahead`'s job: level 2's solve (:func:`_level2_sqp`) from the level-1 solution
    ``item[0]``, with the bound of eq. (16) from its J1, as :func:`_conclude` runs it.  What IPOPT
    may have to finish is left to the plan (its node-grid problem is built where the plan runs)."""
    best, basis = item
    bound, _ = severity_bound(best.J1, run.scenario.epsilon, run.floor)
    return _level2_sqp(run, best, bound, basis)


def _task_solve_capped(run: _Run, item: tuple[Start, int | None]) -> LocalSolution | None:
    """A start to its minimum (cap ``None``), or ``cap`` iterations of it (a screen)."""
    start, cap = item
    return _task_solve(run, start) if cap is None else _solve_or_keep(run, start, cap)


def _task_screen(run: _Run, item: tuple[Start, float]) -> LocalSolution | None:
    """:func:`_screen` against the bar ``item[1]``."""
    return _screen(run, *item)


def _task_finish(run: _Run, item: Solved) -> LocalSolution | None:
    """A screened start's solve continued to its minimum where its cap stopped it."""
    start, sol = item
    return _refine(run, start, sol) if sol is not None and sol.capped else sol


TASKS: dict[str, Any] = {"solve": _task_solve, "solve_capped": _task_solve_capped, "screen": _task_screen,
                         "finish": _task_finish, "level2": _task_level2}
"""The tasks :func:`_parallel` may give a helper process, by name."""


def _candidates(run: _Run, results: list[Solved]) -> tuple[list[Candidate], list[tuple[Candidate, LocalSolution]]]:
    """Every start as a candidate (skipped ones at their start point); the feasible ones with their solutions."""
    candidates: list[Candidate] = []
    feasible: list[tuple[Candidate, LocalSolution]] = []
    for start, sol in results:
        if sol is None:
            sol = run.kept(start, "best_effort", "not solved: time budget spent")
            sol = dataclasses.replace(sol, feasible=False)  # its limits were never checked
        cand = Candidate(start.name, sol.J1, sol.status, sol.iterations, sol.message,
                         _trajectory(run, sol), sol.warm, start.classes, sol.capped)
        candidates.append(cand)
        if sol.feasible:
            feasible.append((cand, sol))
    return candidates, feasible


def _trajectory(run: _Run, sol: LocalSolution) -> Trajectory:
    return Trajectory(np.arange(run.tr.key.steps + 1) * run.tr.params.dt, sol.states, sol.controls)


# --------------------------------------------------------------------------- 4. level 2


@dataclass(frozen=True)
class _Level2:
    sol: LocalSolution
    status: Status
    note: str
    warm: WarmStart | None
    solver: str  # which local solver(s) gave level 2 ("" when none ran), for info["level2_solver"]


@dataclass(frozen=True, eq=False)
class Level2Basis:
    """What level 2 of a re-plan takes from the previous plan (:func:`_level2_start`,
    :func:`_level2_untouched`): its level-2 controls and primal-dual point, its status and its J1
    at both levels; small enough to send a helper process with a level-2 solve."""

    controls: np.ndarray
    warm: WarmStart | None
    status: Status
    J1_level1: float
    J1_level2: float

    @staticmethod
    def of(previous: PlanResult | None) -> Level2Basis | None:
        if previous is None:
            return None
        return Level2Basis(previous.level2.controls, previous.warm_level2, previous.status,
                           previous.J1_level1, previous.J1_level2)


def _level2_start(run: _Run, best: LocalSolution, bound: float, previous: Level2Basis | None) -> Start:
    """Level 2's start: the best level-1 path, or the previous plan's level-2 path where that is the better one.

    Both are feasible points of OCP2 when the previous level-2 path keeps the new bound (and the
    drivable area); then the one with the lower J2 (eq. 15, level 2's objective) is the better
    start, whichever manoeuvre class the level-1 path took (at J1* = 0 every contact-free path is
    a level-1 minimiser).  The previous primal-dual point is used where it is this solver's (a
    level 2 finished by IPOPT gives the stage solver none: its path then starts cold).  A level-1
    point that was kept without a solve has no dual point either: level 2 then starts cold.

    Where the level-1 path is the start, the stage SQP takes the previous level-2 multipliers with
    it (its warm start is the multipliers only; those of the J1 row and the active limits of OCP2
    are a far better guess than level 1's, which has no J1 row: on the paper scenarios and
    dense_60 after a 1 m drag, 3-10 -> 1-6 iterations, the same J2 to 1e-4).
    """
    start = Start("level 2", best.controls, best.warm, "warm" if best.iterations > 0 else "cold")
    if previous is None or previous.controls.shape != best.controls.shape:
        return start
    prev2 = previous.warm
    usable = prev2 is not None and prev2.key == run.solver.key and prev2.data is not None
    u = previous.controls
    dt = run.tr.params.dt
    if (not _keeps_bound(run.j1(u), bound) or not run.feasible(u)
            or j2(u[:, 1], dt) > j2(best.controls[:, 1], dt) * (1 + 1e-6) + 1e-12):  # a tie: its duals help
        if usable and not isinstance(run.solver, NodeSolver):  # (IPOPT's warm mode also keeps a tiny barrier)
            return Start("level 2", best.controls, prev2, "warm")
        return start
    if usable:
        return Start("level 2", u, prev2, "warm")
    return Start("level 2", u)


def _level2_untouched(run: _Run, start: Start, bound: float, previous: Level2Basis) -> bool:
    """Whether level 2's start is the previous plan's converged level-2 point and the change did not
    touch it: the same bound of eq. (16) (J1* as it was) and its J1 as it was (within
    ``UNTOUCHED``); then it is still that minimiser of OCP2 (J2 of eq. 15 does not depend on the
    obstacles), and it is kept as it is."""
    if start.mode != "warm" or start.controls is not previous.controls:
        return False
    if previous.status not in ("optimal", "acceptable"):
        return False
    before, _ = severity_bound(previous.J1_level1, run.scenario.epsilon, run.floor)
    same_j1 = abs(run.j1(start.controls) - previous.J1_level2) <= UNTOUCHED * max(previous.J1_level2, run.floor)
    return same_j1 and abs(bound - before) <= UNTOUCHED * max(before, run.floor)


@dataclass(frozen=True)
class _Level2SQP:
    """Level 2's solve by the default solver (:func:`_level2_sqp`): its start and solution, or
    ``done``, the previous level 2 kept (:func:`_level2_untouched`)."""

    start: Start
    sol: LocalSolution | None
    done: _Level2 | None = None


def _level2_sqp(run: _Run, best: LocalSolution, bound: float, previous: Level2Basis | None,
                max_iter: int | None = None) -> _Level2SQP:
    """The first part of :func:`_level2`: from :func:`_level2_start`, the default solver's solve
    (within ``level2_iterations`` where IPOPT may finish it, else ``max_iter``)."""
    start = _level2_start(run, best, bound, previous)
    if previous is not None and _level2_untouched(run, start, bound, previous):
        kept = run.kept(start, previous.status, "level 2 not solved again: its path, J1 and bound are as they were")
        return _Level2SQP(start, kept, _accept_level2(best, kept, bound, ""))
    cap = run.options.level2_iterations if _can_fall_back(run, max_iter) else max_iter
    return _Level2SQP(start, run.solve(start, cap, level=2, bound=bound))


def _can_fall_back(run: _Run, max_iter: int | None) -> bool:
    """Whether IPOPT on the node grid may finish level 2: in a full plan (not a follow step, which
    caps its iterations) whose default solver is another one."""
    return max_iter is None and not isinstance(run.solver, NodeSolver)


def _level2(run: _Run, best: LocalSolution, bound: float, previous: Level2Basis | None,
            max_iter: int | None = None, sqp: _Level2SQP | None = None) -> _Level2:
    """OCP2: minimise J2 of eq. (15) subject to eq. (16), ``J1 <= bound``, from :func:`_level2_start`.

    A full plan's level 2 that the default solver does not finish within its iterations is
    finished by IPOPT on the node grid (:meth:`_Run.fallback`); ``info["level2_solver"]`` says
    which solver(s) gave level 2.  (With its second-order correction the SQP converges also where
    J1* is at the floor and the bound is the floor itself, in 15-40 iterations, 2-8x faster than
    IPOPT from the same start.)  ``sqp``: the default solver's part, already done
    (:func:`_level2_sqp` with the same arguments, on a helper process: :class:`_Level2Ahead`).
    """
    spent = "time budget spent before level 2, the level-1 path is used"
    can_fall_back = _can_fall_back(run, max_iter)
    part = sqp if sqp is not None else _level2_sqp(run, best, bound, previous, max_iter)
    if part.done is not None:
        return part.done
    start, sol = part.start, part.sol
    unfinished = sol is not None and (sol.capped or not _keeps_bound(sol.J1, bound) or not sol.feasible)
    fallback = run.fallback() if unfinished and can_fall_back else None
    solver = run.local_solver
    if fallback is not None and sol is not None and run.remaining() > 0.01:
        # the SQP's iterations ran out, or it ended off the bound (16) or the path limits: IPOPT on the
        # node grid finishes what it began, from its last iterate where that keeps the bound, else
        # from level 2's own start (a feasible point: an iterate far above the bound can leave IPOPT
        # in the restoration phase, "infeasible problem detected")
        keeps = _keeps_bound(sol.J1, bound) and sol.feasible
        again = fallback.solve(2, sol.controls if keeps else start.controls, None, run.deadline, None, "cold", bound)
        if not keeps or (_keeps_bound(again.J1, bound) and again.feasible):  # else the SQP's iterate stays
            how = "after" if keeps else "from level 2's start, the SQP's last iterate off the bound after"
            sol = dataclasses.replace(again, iterations=sol.iterations + again.iterations,
                                      message=f"{again.message} (IPOPT {how} {sol.iterations} SQP iterations)")
            solver = f"{run.local_solver}, then ipopt"
    if sol is None:
        return _Level2(best, "best_effort", spent, None, "")
    return _accept_level2(best, sol, bound, solver)


def _accept_level2(best: LocalSolution, sol: LocalSolution, bound: float, solver: str) -> _Level2:
    """Level 2's solution where it keeps eq. (16) and the path limits, else the level-1 path."""
    if _keeps_bound(sol.J1, bound) and sol.feasible:
        note = ""
        if sol.status == "best_effort":
            note = f"level 2 stopped early ({sol.message}), its last feasible iterate is used"
        return _Level2(sol, sol.status, note, sol.warm, solver)
    return _Level2(best, "best_effort",
                   f"level 2 did not keep J1 <= J1* + eps (J1 = {sol.J1:.6g} > {bound:.6g}, {sol.message}), "
                   "the level-1 path is used", sol.warm, solver)


# --------------------------------------------------------------------------- 5. the result


def _worse(a: Status, b: Status) -> Status:
    return a if STATUS_ORDER[a] >= STATUS_ORDER[b] else b


def _result(run: _Run, status: Status, message: str, best: LocalSolution, lvl2: _Level2,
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
            "epsilon_abs": epsilon_abs,  # the slack of eq. (16) used: J1 <= J1* + epsilon_abs
            "objective_ref": run.tr.objective_ref,  # the local solves divide J1 by this (solve.objective_ref)
            **({"global_stage": {k: v for k, v in search.items() if k not in ("seconds", "reused")}}
               if search else {}),
        },
        warm_level2=lvl2.warm,
    )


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


def _best(run: _Run, sols: list[LocalSolution]) -> LocalSolution:
    """The level-1 answer among feasible solutions: the least J1, where J1 within ``TIE_J1`` of the
    least (and all J1 below the absolute floor of eq. (16)'s epsilon: no contact) are one tie; among
    ties a converged solution first, then the least J1, then the least control effort (the
    objective's tie-breaker); the first of equals.

    (A solve its iteration cap stopped can end a hair below a converged one on the same path: a
    crowd scene of a red-team run answered "best_effort" for a stopped start 8e-6 below a
    converged one, giving no reason.)"""
    floor = run.floor
    least = max(min(sol.J1 for sol in sols), floor)

    def rank(sol: LocalSolution) -> tuple[bool, int, float, float]:
        effort = j2(sol.controls[:, 1], 1.0) + run.options.regularisation * j2(sol.controls[:, 0], 1.0)
        tied = sol.J1 <= least * (1 + TIE_J1)
        return not tied, STATUS_ORDER[sol.status] if tied else 0, max(sol.J1, floor), effort

    return min(sols, key=rank)


def _conclude(run: _Run, results: list[Solved], previous: PlanResult | None, level1_s: float,
              search: dict[str, Any], phase: str, level2_iterations: int | None = None,
              lead: _Level2Ahead | None = None) -> PlanResult:
    """Stages 4 and 5: the best feasible level-1 minimum (:func:`_best`), level 2 from it, the result.

    ``lead``: level 2's solve started on a helper from the best minimum before the last level-1
    solves (:class:`_Level2Ahead`); taken where that minimum is still the best."""
    candidates, feasible = _candidates(run, results)
    t2 = time.perf_counter()
    if not feasible:
        best_c = min(candidates, key=lambda c: c.J1)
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
                       best, _Level2(best, "failed", "", None, ""), candidates, level1_s, 0.0, 0.0, phase, search)
    best = _best(run, [sol for _, sol in feasible])
    best_c = next(c for c, sol in feasible if sol is best)
    bound, eps = severity_bound(best.J1, run.scenario.epsilon, run.floor)
    sqp = lead.take(best) if lead is not None else None
    lvl2 = _level2(run, best, bound, Level2Basis.of(previous), level2_iterations, sqp)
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
    run = _previous_scale(_begin(scenario, options, DEFAULT_CACHE if cache is None else cache), previous)
    t1 = time.perf_counter()
    warm = _warm_starts(run, previous)
    search: dict[str, Any] = {}
    if options.method == "multistart":
        results = _search_multistart(run, warm or _seed_starts(run, previous), progress)
    elif any(run.at_floor(s) for s in warm):
        # a previous minimum has J1 = 0 in the new scene: a global minimiser of J1 >= 0, which ends
        # the level-1 search (_search_global); the global stage's starts could at best tie with it
        search = {"profiles_evaluated": 0, "skipped": "a previous minimum has J1 = 0: a global minimiser"}
        results = _search_global(run, warm, [], search, progress)
    else:
        # the global stage first: its starts and the previous minima are one ranked list; a re-plan's
        # first warm solve runs beside it on a helper process
        ahead = _ahead(run, warm)
        lead = _Level2Ahead(Level2Basis.of(previous)) if warm else None
        try:
            stage, search = _stage(run, [] if warm else _previous_paths(run, previous))
            # the local solves' objective scale: the stage's best J1 (see planner.solvers.node_solve.objective_ref);
            # a re-plan that follows previous minima keeps the scale their primal-dual points are on
            if not warm:
                run = _rescaled(run, objective_ref(run.tr.j1_ref, stage.best[0].J1 if stage.best else 0.0, run.floor))
            fresh = _global_starts(run, stage, search)
            if not warm and not fresh:  # nothing to refine (cannot happen with the seeds in the stage)
                fresh = _seed_starts(run, previous)
            screened = _screened_starts(run, previous) if warm else []
            results = _search_global(run, warm, fresh, search, progress, screened, ahead, lead)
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

    Level 1 restarts from the best minimum of ``previous`` (primal-dual warm start, at most
    ``options.follow_iterations`` iterations), level 2 likewise from ``previous``'s level 2; there
    is no global search, so the path follows the pointer within its manoeuvre class.  The result
    says ``info["phase"] == "following"``; when the pointer is released, :func:`plan` gives the
    converged, global answer.  A ``previous`` of another structure (an obstacle added or removed)
    has nothing to follow: the full :func:`plan` runs.
    """
    options = options or PlannerOptions()
    run = _previous_scale(_begin(scenario, options, DEFAULT_CACHE if cache is None else cache), previous)
    warm = _warm_starts(run, previous)[:1]
    if not warm:
        return plan(scenario, previous, options, cache=cache)
    t1 = time.perf_counter()
    start = warm[0]
    results: list[Solved] = [(start, _solve_or_keep(run, start, options.follow_iterations))]
    return _conclude(run, results, previous, time.perf_counter() - t1, {}, PHASE_FOLLOWING,
                     level2_iterations=options.follow_iterations)
