"""What every stage of one plan shares: the :class:`Run` (scenario, compiled problem, local solver,
clock, evaluated profiles) and the :class:`Start` of a local solve; how a run is built and rebuilt."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from planner.formulation.problem import principle_bounds
from planner.formulation.transcription import DRIVABLE_TOL, Transcription, transcribe
from planner.model.scenario import Scenario
from planner.options import PlannerOptions
from planner.result import Status, WarmStart
from planner.runtime.parallel import DEFAULT_POOL, new_token
from planner.runtime.problem_cache import DEFAULT_CACHE, ProblemCache
from planner.solvers import stage_solver
from planner.solvers.local import LocalSolution, LocalSolver, score_of
from planner.solvers.node_solve import NodeSolver

SAME_PATH_M = 0.25  # [m] two local minima closer than this everywhere are one path


@dataclass(frozen=True, eq=False)
class Start:
    """One start of the level-1 search: controls (N, 2), with a solver point when warm.

    ``classes``: the global stage's classes (manoeuvre labels, or a seed's name) the start stands
    for: a stage start its own; a warm start those of every start of the previous plans that
    ended on its path.  ``previous_j1``, ``previous_status``: a warm start's J1 and its solve's
    status in the previous plan's scene; ``hint``: a stage start's score under the principle (its
    J1 under ``total``) on the stage's quadrature.
    """

    name: str
    controls: np.ndarray
    warm: WarmStart | None = None
    mode: str = "cold"  # "cold", "warm" (from a converged point) or "resume" (from a stopped one)
    classes: frozenset[str] = frozenset()
    previous_j1: float | None = None
    hint: float = math.inf
    previous_status: Status | None = None


Solved = tuple[Start, LocalSolution | None]
"""A start and where its local solve ended (``None``: not solved, the time budget was spent)."""


@dataclass(frozen=True)
class RunSpec:
    """What a helper process needs to rebuild a plan's run exactly (:func:`rebuild_run`): the
    scenario, the options, the local solves' objective scale (``params.j1_scale``, see
    :func:`planner.formulation.transcription.objective_ref`) and the plan's deadline; ``token`` names it."""

    token: int
    scenario: Scenario
    options: PlannerOptions
    j1_scale: float
    deadline: float


@dataclass(frozen=True)
class Run:
    """What every stage of one :func:`planner.runtime.pipeline.plan` call needs: the problem, its
    solver, the clock."""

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
    evaluated_terms: dict[bytes, np.ndarray] = field(default_factory=dict)
    """Each obstacle's term of J1 of the control profiles scored under the worst-off principle."""
    token: int = field(default_factory=new_token, init=False)
    """This problem's name for the helper processes (:mod:`planner.runtime.parallel`); a rescaled run is
    another problem and gets another."""

    def spec(self) -> RunSpec:
        """What a helper process needs to rebuild this run (:func:`rebuild_run`)."""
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
              bounds: Bounds | None = None) -> LocalSolution | None:
        """A local solve within the remaining budget, or ``None`` when the budget is spent (level 2
        needs its ``bounds``)."""
        if self.remaining() <= 0.01:
            return None
        b = bounds or Bounds(math.inf)
        return self.solver.solve(level, start.controls, start.warm, self.deadline, max_iter, start.mode, b.total,
                                 b.worst)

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

    def terms(self, controls: np.ndarray) -> np.ndarray:
        """Each obstacle's term of J1 of ``controls`` (the transcription's obstacles, in order)."""
        key = np.ascontiguousarray(controls, dtype=float).tobytes()
        got = self.evaluated_terms.get(key)
        if got is None:
            got = self.evaluated_terms[key] = self.solver.terms(controls)
        return got

    @property
    def worst_off(self) -> bool:
        return self.tr.principle == "worst_off"

    def score(self, controls: np.ndarray) -> float:
        """The level-1 objective of ``controls`` under the scenario's principle (J1 under ``total``)."""
        if not self.worst_off:
            return self.j1(controls)
        got = score_of(self.tr.principle, self.j1(controls), self.terms(controls))
        assert got is not None
        return got

    def bounds(self, best: LocalSolution) -> tuple[Bounds, float]:
        """Level 2's bounds of eq. (16) under the principle from the level-1 answer ``best``, and the
        slack of the principle's own measure (:func:`planner.formulation.problem.principle_bounds`)."""
        worst = float(np.max(best.terms, initial=0.0)) if best.terms is not None else best.J1
        total, worst_bound, eps = principle_bounds(self.tr.principle, best.J1, worst, self.scenario.epsilon,
                                                   self.floor)
        return Bounds(total, worst_bound), eps

    def keeps_bounds(self, sol: LocalSolution, bounds: Bounds) -> bool:
        """Whether ``sol`` keeps level 2's bounds (within the SQP's 1e-4)."""
        return bounds.keeps(sol.J1, sol.terms if sol.terms is not None else self.terms(sol.controls))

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

    def ends_search(self, sol: LocalSolution | None) -> bool:
        """Whether the level-1 solve ``sol`` ends the search: it converged, feasible, at J1 below the
        floor of eq. (16)'s epsilon, a global minimiser of J1 >= 0 (under either principle: every
        term is then below the floor).  Another start could only tie with it (by J1 and by the
        principle's objective), so ties at J1 = 0 go to the start the stage ranks first."""
        return (sol is not None and sol.feasible and not sol.capped and sol.status in ("optimal", "acceptable")
                and sol.J1 <= self.floor)

    @property
    def floor(self) -> float:
        """The absolute floor of eq. (16)'s epsilon [J1]: J1 below it is no contact (a tie with 0)."""
        return self.options.epsilon_floor * self.tr.j1_ref

    def kept(self, start: Start, status: Status, message: str, j1: float | None = None,
             iterations: int = 0, seconds: float = 0.0) -> LocalSolution:
        """``start`` itself as a solution (its path; a solver point only if the start had one)."""
        states = self.states(start.controls)
        j1 = self.j1(start.controls) if j1 is None else j1
        terms = self.terms(start.controls) if self.worst_off else None
        return LocalSolution(status, message, start.controls, states, j1, iterations, seconds,
                             warm=start.warm or WarmStart(self.solver.key, None),
                             feasible=self.feasible(start.controls), terms=terms,
                             score=score_of(self.tr.principle, j1, terms))

    def on_road(self, states: np.ndarray) -> bool:
        """Whether ``states`` keep the drivable area (always, without one)."""
        area = self.tr.drivable
        return area is None or area.check(states) <= DRIVABLE_TOL


def same_path(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two roll-outs (N + 1, 5) are one path: closer than ``SAME_PATH_M`` everywhere."""
    return bool(np.max(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])) < SAME_PATH_M)


def keeps_bound(j1: float, bound: float) -> bool:
    """Whether J1 keeps the level-2 bound of eq. (16), ``J1 <= J1* + eps``, within the SQP's 1e-4."""
    return j1 <= bound * (1 + 1e-4)


@dataclass(frozen=True)
class Bounds:
    """Level 2's bounds of eq. (16) under the scenario's principle: ``J1 <= total`` and every
    obstacle's ``J1_i <= worst`` (inf under ``total``)."""

    total: float
    worst: float = math.inf

    def keeps(self, j1: float, terms: np.ndarray | None = None) -> bool:
        """Whether a path of J1 ``j1`` and terms ``terms`` keeps both (within the SQP's 1e-4)."""
        if not keeps_bound(j1, self.total):
            return False
        return terms is None or not math.isfinite(self.worst) or keeps_bound(float(np.max(terms, initial=0.0)),
                                                                            self.worst)

    def describe(self, j1: float, terms: np.ndarray | None) -> str:
        """The bounds against a path's J1 and terms, in words, for messages (an open parenthesis)."""
        said = f"J1 <= J1* + eps (J1 = {j1:.6g} > {self.total:.6g}"
        if math.isfinite(self.worst):
            worst = float(np.max(terms, initial=0.0)) if terms is not None else math.nan
            said = (f"J1 <= J1* + eps and every J1_i <= J1_worst* + eps (J1 = {j1:.6g}, bound {self.total:.6g}; "
                    f"largest J1_i = {worst:.6g}, bound {self.worst:.6g}")
        return said


def make_solver(tr: Transcription, options: PlannerOptions, cache: ProblemCache) -> tuple[LocalSolver, str]:
    """The local solver of ``tr`` (built once per compiled problem in ``cache``) and its name."""
    if options.method == "global" and options.local_solver == "stages" and (
            tr.drivable is None or stage_solver.TAKES_DRIVABLE_AREA):
        return stage_solver.StageSolver(cache.stage(tr.key, options), tr, options), "stages"
    # with the stage solver's road rows switched off, the drivable area needs the node-grid OCP
    name = "ipopt"
    if tr.drivable is not None and options.local_solver == "stages" and options.method == "global":
        name = "ipopt (the drivable area needs it; the stage solver does not take it)"
    return NodeSolver(cache.get(tr.key, options), tr, options), name


def begin(scenario: Scenario, options: PlannerOptions, cache: ProblemCache) -> Run:
    """A plan's run: ``scenario`` transcribed onto its compiled problem, its local solver, the clock
    (the deadline leaves out the one-time cost of building the solver)."""
    t_start = time.perf_counter()
    tr = transcribe(scenario, options)
    t_build = time.perf_counter()
    solver, name = make_solver(tr, options, cache)
    build_s = time.perf_counter() - t_build  # building is a one-time cost, not the plan's
    return Run(scenario, options, tr, solver, t_start, t_start + options.time_budget_s + build_s, build_s, cache,
               name)


def rescaled(run: Run, j1_objective: float) -> Run:
    """``run`` with its local solves' J1 divided by ``j1_objective``
    (:func:`planner.formulation.transcription.objective_ref`)."""
    if j1_objective == run.tr.objective_ref:
        return run
    tr = run.tr.with_objective_ref(j1_objective)
    solver, _ = make_solver(tr, run.options, run.cache)
    return dataclasses.replace(run, tr=tr, solver=solver)


def rebuild_run(spec: RunSpec) -> Run:
    """A helper process's copy of a plan's run (:mod:`planner.runtime.parallel`): the same problem on the
    same objective scale, with the plan's deadline."""
    run = begin(spec.scenario, spec.options, DEFAULT_CACHE)
    if spec.j1_scale != run.tr.params.j1_scale:
        tr = dataclasses.replace(run.tr, params=dataclasses.replace(run.tr.params, j1_scale=spec.j1_scale))
        run = dataclasses.replace(run, tr=tr, solver=make_solver(tr, run.options, run.cache)[0])
    return dataclasses.replace(run, deadline=spec.deadline)
