"""The local solves of one level-1 start (OCP1, eq. (12) subject to (7)-(11), (13), (14)): to its
minimum, a few iterations (a screen), resumed where its cap stopped it; never above the start."""

from __future__ import annotations

import dataclasses

from planner.runtime.run import Run, Solved, Start
from planner.solvers.local import LocalSolution

SCREEN_ITERATIONS = 5  # a screened start gets this many iterations, and goes on where it then beats
# the best minimum (a stopped start below the best finished one would otherwise be the answer, unfinished)


def refine(run: Run, start: Start, sol: LocalSolution) -> LocalSolution:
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
            if again.status in ("optimal", "acceptable") or again.objective < more.objective:
                more = again
    return dataclasses.replace(more, iterations=spent)


def solve_or_keep(run: Run, start: Start, max_iter: int | None = None) -> LocalSolution | None:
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
    slack = 10.0 * run.options.regularisation * run.tr.objective_ref
    if sol is None or not on_road or sol.objective <= run.score(start.controls) + slack:
        return sol
    return run.kept(start, "best_effort", f"the local solve ended above its start ({sol.message}); the start is kept",
                    j1_start, sol.iterations, sol.seconds)


def solve_start(run: Run, start: Start) -> Solved:
    """One start to convergence (a warm start first gets ``warm_iterations``, then resumes)."""
    if start.warm is None:
        return start, solve_or_keep(run, start)
    sol = solve_or_keep(run, start, run.options.warm_iterations)
    return start, (refine(run, start, sol) if sol is not None and sol.capped else sol)


def solve_to_minimum(run: Run, start: Start) -> LocalSolution | None:
    """:func:`solve_start`'s solution (the task "solve" of :mod:`planner.runtime.tasks`)."""
    return solve_start(run, start)[1]


def screen(run: Run, start: Start, bar: float) -> LocalSolution | None:
    """``SCREEN_ITERATIONS`` iterations from ``start``, continued to its minimum where it then beats
    ``bar``, the best feasible minimum so far (else it is on its way to one of them, or behind)."""
    sol = solve_or_keep(run, start, SCREEN_ITERATIONS)
    if sol is None or not sol.capped:  # (a stopped iterate may still break the lateral limit)
        return sol
    return refine(run, start, sol) if sol.objective < bar else sol


def minima(results: list[Solved]) -> list[LocalSolution]:
    """The converged solutions among ``results`` (status optimal or acceptable)."""
    return [sol for _, sol in results if sol is not None and sol.status in ("optimal", "acceptable")]
