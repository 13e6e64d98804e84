"""The level-1 answer among the local minima of eq. (12): the least J1 (under the worst-off principle
its objective, :func:`planner.formulation.problem.principle_objective`), with the rule for ties."""

from __future__ import annotations

from collections.abc import Sequence

from planner.formulation.problem import j2
from planner.result import STATUS_ORDER
from planner.solvers.local import LocalSolution

TIE_J1 = 1e-4  # level-1 minima within this fraction of the least J1 are one tie


def level1_answer(sols: Sequence[LocalSolution], floor: float, regularisation: float) -> LocalSolution:
    """The level-1 answer among feasible solutions: the least J1, where J1 within ``TIE_J1`` of the
    least (and all J1 below ``floor``, the absolute floor of eq. (16)'s epsilon: no contact) are one
    tie; among ties a converged solution first, then the least J1, then the least control effort
    (the objective's tie-breaker, steering plus ``regularisation`` times acceleration); the first
    of equals.  Under the worst-off principle "J1" here is that principle's objective.

    A solve its iteration cap stopped can end a hair below a converged one on the same path: the
    tie makes the converged one the answer (see docs/decisions.md, 'Level-1 ties')."""
    least = max(min(sol.objective for sol in sols), floor)

    def rank(sol: LocalSolution) -> tuple[bool, int, float, float]:
        effort = j2(sol.controls[:, 1], 1.0) + regularisation * j2(sol.controls[:, 0], 1.0)
        tied = sol.objective <= least * (1 + TIE_J1)
        return not tied, STATUS_ORDER[sol.status] if tied else 0, max(sol.objective, floor), effort

    return min(sols, key=rank)
