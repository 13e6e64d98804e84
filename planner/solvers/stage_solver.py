"""The stage-structured local solver (:mod:`planner.solvers.stage_sqp`) behind
:class:`planner.solvers.local.LocalSolver`: :class:`StageSolver`.

Its problems are built once per structure (compiled stage functions, cached on disk) and kept in
:class:`planner.runtime.problem_cache.ProblemCache` beside the node-grid ones; building one takes a fraction
of a second once its C library is cached, where the node-grid IPOPT problem takes seconds.
"""

from __future__ import annotations

import math
from collections.abc import Hashable

import numpy as np

from planner.formulation.stage_data import StageData
from planner.formulation.transcription import DRIVABLE_TOL, Transcription
from planner.options import PlannerOptions
from planner.result import WarmStart
from planner.solvers.local import LocalSolution, score_of
from planner.solvers.stage_eval import StageEvaluation
from planner.solvers.stage_sqp import StageProblem, StageWarm

LATERAL_TOL = 1e-3  # [m/s^2] a path keeps the lateral limit within this
TAKES_DRIVABLE_AREA = True
"""The stage OCP has the drivable-area rows (:func:`planner.solvers.stage_kernel.road_block_functions`): the
pipeline plans a road-limited scenario with it (False: with IPOPT on the node grid, as before)."""


class StageSolver:
    """Gauss–Newton SQP on the N-stage transcription: level 1, level 2, warm starts."""

    def __init__(self, prob: StageProblem, tr: Transcription, options: PlannerOptions) -> None:
        self.prob = prob
        self.data = StageData.from_transcription(tr, options.regularisation)
        self.key: Hashable = ("stages", tr.key)
        self.kernel = prob.kernel
        self.substeps = tr.key.substeps
        self.slots = {"ellipse": tr.key.n_ellipse, "rectangle": tr.key.n_rect}
        self.drivable = tr.drivable

    def feasible(self, controls: np.ndarray) -> bool:
        """Whether the roll-out of ``controls`` keeps the lateral limit and the drivable area (the exact
        check of :meth:`planner.model.drivable.DrivableArea.check` at every sample, within 1 cm)."""
        return self._keeps_limits(self.prob.evaluate(self.data, controls))

    def _keeps_limits(self, ev: StageEvaluation) -> bool:
        if ev.lateral_excess > LATERAL_TOL:
            return False
        return self.drivable is None or ev.poses is None or self.drivable.check(ev.poses) <= DRIVABLE_TOL

    def j1(self, controls: np.ndarray) -> float:
        return self.prob.evaluate(self.data, controls).J1

    def terms(self, controls: np.ndarray) -> np.ndarray:
        return self.prob.evaluate(self.data, controls).terms

    def states(self, controls: np.ndarray) -> np.ndarray:
        return self.prob.evaluate(self.data, controls).states

    def evaluate(self, controls: np.ndarray) -> tuple[np.ndarray, float, bool]:
        ev = self.prob.evaluate(self.data, controls)
        return ev.states, ev.J1, ev.lateral_excess <= LATERAL_TOL

    def solve(self, level: int, controls: np.ndarray, warm: WarmStart | None, deadline: float,
              max_iter: int | None = None, mode: str = "cold", bound: float = math.inf,
              worst_bound: float = math.inf) -> LocalSolution:
        point = warm.data if warm is not None and warm.key == self.key and mode != "cold" else None
        start = point if isinstance(point, StageWarm) else None
        cap = 100 if max_iter is None else max_iter
        if level == 1:
            # a restart from a converged neighbour (a re-plan, a drag, a sweep cell) corrects the
            # model's curvature along its steps: the minimum moved, and the convexified model
            # crawls after it.  Cold starts keep the plain model for their large steps, with which
            # fewer seeds end in worse minima (both get the correction in the tail: StageProblem's
            # tail_correction).
            sol = self.prob.level1(self.data, controls, max_iter=cap, deadline=deadline, warm=start,
                                   curvature_correction=start is not None)
        else:
            sol = self.prob.level2(self.data, controls, bound, max_iter=cap, deadline=deadline, warm=start,
                                   worst_bound=worst_bound)
        # stopped by the cap: unfinished, whether or not its iterate keeps the path rows yet (a
        # screened start can still break the lateral limit after a few iterations on its way down)
        capped = sol.iterations >= cap and sol.status in ("best_effort", "failed")
        message = sol.message
        if capped and max_iter is not None and level == 1:
            message = f"stopped after {sol.iterations} iterations: not among the best starts"
        ev = sol.evaluation or self.prob.evaluate(self.data, sol.controls)
        feasible = sol.status != "failed" and self._keeps_limits(ev)
        return LocalSolution(sol.status, message, sol.controls, sol.states, sol.J1, sol.iterations, sol.seconds,
                             capped, WarmStart(self.key, sol.warm), feasible, sol.terms,
                             score_of(self.data.principle, sol.J1, sol.terms))
