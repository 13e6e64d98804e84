"""Level 2: the least steering effort, eq. (15), among paths with J1 <= J1* + eps, eq. (16), from the
best level-1 path; solved by the default local solver, finished by IPOPT on the node grid where needed."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from planner.result import Status, WarmStart
from planner.runtime.replan import Level2Basis, level2_start, level2_untouched
from planner.runtime.run import Bounds, Run, Start
from planner.solvers.local import LocalSolution
from planner.solvers.node_solve import NodeSolver


@dataclass(frozen=True)
class Level2:
    """What level 2 gave: its path (the level-1 path where level 2 failed), status, a note for the
    result's message, its primal-dual point, and which local solver(s) gave it."""

    sol: LocalSolution
    status: Status
    note: str
    warm: WarmStart | None
    solver: str  # which local solver(s) gave level 2 ("" when none ran), for info["level2_solver"]


@dataclass(frozen=True)
class Level2SQP:
    """Level 2's solve by the default solver (:func:`level2_sqp`): its start and solution, or
    ``done``, the previous level 2 kept (:func:`planner.runtime.replan.level2_untouched`)."""

    start: Start
    sol: LocalSolution | None
    done: Level2 | None = None


def ipopt_may_finish(run: Run, max_iter: int | None) -> bool:
    """Whether IPOPT on the node grid may finish level 2: in a full plan (not a follow step, which
    caps its iterations) whose default solver is another one."""
    return max_iter is None and not isinstance(run.solver, NodeSolver)


def level2_sqp(run: Run, best: LocalSolution, bounds: Bounds, previous: Level2Basis | None,
               max_iter: int | None = None) -> Level2SQP:
    """The first part of :func:`solve_level2`: from :func:`planner.runtime.replan.level2_start`, the
    default solver's solve (within ``level2_iterations`` where IPOPT may finish it, else ``max_iter``)."""
    start = level2_start(run, best, bounds, previous)
    if previous is not None and level2_untouched(run, start, bounds, previous):
        kept = run.kept(start, previous.status, "level 2 not solved again: its path, J1 and bound are as they were")
        return Level2SQP(start, kept, accept_level2(run, best, kept, bounds, ""))
    cap = run.options.level2_iterations if ipopt_may_finish(run, max_iter) else max_iter
    return Level2SQP(start, run.solve(start, cap, level=2, bounds=bounds))


def solve_level2(run: Run, best: LocalSolution, bounds: Bounds, previous: Level2Basis | None,
                 max_iter: int | None = None, sqp: Level2SQP | None = None) -> Level2:
    """OCP2: minimise J2 of eq. (15) subject to eq. (16), ``J1 <= bound`` (under the worst-off principle
    also every obstacle's ``J1_i <= bound_worst``: :class:`planner.runtime.run.Bounds`), from
    :func:`planner.runtime.replan.level2_start`.

    A full plan's level 2 that the default solver does not finish within its iterations is
    finished by IPOPT on the node grid (:meth:`planner.runtime.run.Run.fallback`);
    ``info["level2_solver"]`` says which solver(s) gave level 2.  (With its second-order
    correction the SQP converges also where J1* is at the floor and the bound is the floor itself.)
    ``sqp``: the default solver's part, already done (:func:`level2_sqp` with the same arguments,
    on a helper process: :class:`planner.runtime.tasks.Level2Ahead`).
    """
    spent = "time budget spent before level 2, the level-1 path is used"
    can_fall_back = ipopt_may_finish(run, max_iter)
    part = sqp if sqp is not None else level2_sqp(run, best, bounds, previous, max_iter)
    if part.done is not None:
        return part.done
    start, sol = part.start, part.sol
    unfinished = sol is not None and (sol.capped or not run.keeps_bounds(sol, bounds) or not sol.feasible)
    fallback = run.fallback() if unfinished and can_fall_back else None
    solver = run.local_solver
    if fallback is not None and sol is not None and run.remaining() > 0.01:
        # the SQP's iterations ran out, or it ended off the bound (16) or the path limits: IPOPT on the
        # node grid finishes what it began, from its last iterate where that keeps the bound, else
        # from level 2's own start (a feasible point: an iterate far above the bound can leave IPOPT
        # in the restoration phase, "infeasible problem detected")
        keeps = run.keeps_bounds(sol, bounds) and sol.feasible
        again = fallback.solve(2, sol.controls if keeps else start.controls, None, run.deadline, None, "cold",
                               bounds.total, bounds.worst)
        if not keeps or (run.keeps_bounds(again, bounds) and again.feasible):  # else the SQP's iterate stays
            how = "after" if keeps else "from level 2's start, the SQP's last iterate off the bound after"
            sol = dataclasses.replace(again, iterations=sol.iterations + again.iterations,
                                      message=f"{again.message} (IPOPT {how} {sol.iterations} SQP iterations)")
            solver = f"{run.local_solver}, then ipopt"
    if sol is None:
        return Level2(best, "best_effort", spent, None, "")
    return accept_level2(run, best, sol, bounds, solver)


def accept_level2(run: Run, best: LocalSolution, sol: LocalSolution, bounds: Bounds, solver: str) -> Level2:
    """Level 2's solution where it keeps eq. (16) and the path limits, else the level-1 path."""
    if run.keeps_bounds(sol, bounds) and sol.feasible:
        note = ""
        if sol.status == "best_effort":
            note = f"level 2 stopped early ({sol.message}), its last feasible iterate is used"
        return Level2(sol, sol.status, note, sol.warm, solver)
    return Level2(best, "best_effort",
                  f"level 2 did not keep {bounds.describe(sol.J1, sol.terms)}, {sol.message}), "
                  "the level-1 path is used", sol.warm, solver)
