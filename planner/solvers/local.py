"""Local solvers of OCP1 and OCP2 behind one interface: the pipeline does not know which one runs.

A local solver refines one start (controls ``(N, 2)``, optionally a primal-dual point of an earlier
solve of the same structure) into a local minimum of level 1, eq. (12) subject to (7)–(11), (13),
(14), or of level 2, eq. (15) subject to (16).  Two implementations:

* ``NodeSolver`` (:mod:`planner.solvers.node_solve`): the first planner's transcription
  (:mod:`planner.solvers.node_grid`: multiple shooting on every quadrature sample, IPOPT with compiled
  severity kernels);
* ``StageSolver`` (:mod:`planner.solvers.stage_solver`): the N-stage transcription with a structure-
  exploiting Gauss–Newton SQP.

Each implementation imports this interface; neither imports the other.

Every solution's states are the roll-out of its controls, and its J1 is the solver's own
no-tunnelling quadrature.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from planner.formulation.problem import principle_objective
from planner.result import Status, WarmStart


@dataclass(frozen=True)
class LocalSolution:
    """Where a local solve ended: controls (N, 2), states (N + 1, 5) at the control nodes, J1 of
    eq. (12), the solver's iterations and wall time [s], and a warm start for the next solve."""

    status: Status
    message: str
    controls: np.ndarray
    states: np.ndarray
    J1: float
    iterations: int
    seconds: float
    capped: bool = False
    """Stopped by the iteration cap, not converged: worth continuing if it is promising."""
    warm: WarmStart | None = None
    feasible: bool = True
    """The path keeps the path constraints (the lateral-acceleration limit, the drivable area)."""
    terms: np.ndarray | None = None
    """Each obstacle's term of J1 (eq. 12), ``J1_i``, in the order of the transcription's obstacles
    (their sum is :attr:`J1`); None where the solver did not give them."""
    score: float | None = None
    """The principle's level-1 objective (:func:`planner.formulation.problem.principle_objective`),
    where the principle is not ``total`` (None: it is J1)."""
    carried: bool = False
    """A previous minimum a follow step carried along without solving it in this scene
    (:func:`planner.runtime.pipeline.follow`): a later plan solves it again before trusting it."""

    @property
    def objective(self) -> float:
        """What level 1 minimises under the transcription's principle: J1 (eq. 12) under ``total``."""
        return self.J1 if self.score is None else self.score


def score_of(principle: str, j1: float, terms: np.ndarray | None) -> float | None:
    """:attr:`LocalSolution.score` of a path with J1 ``j1`` and the terms ``terms`` per obstacle: the
    principle's objective, None under ``total``."""
    if principle == "total":
        return None
    worst = float(np.max(terms, initial=0.0)) if terms is not None else j1
    return float(principle_objective(j1, worst, principle))


class LocalSolver(Protocol):
    """What :mod:`planner.runtime.pipeline` needs of a local solver."""

    key: Hashable
    kernel: str
    substeps: int
    slots: dict[str, int]

    def j1(self, controls: np.ndarray) -> float:
        """J1 of eq. (12), on this solver's quadrature, of the path that ``controls`` drive."""
        ...

    def terms(self, controls: np.ndarray) -> np.ndarray:
        """Each obstacle's term ``J1_i`` of eq. (12) (the transcription's obstacles, in order) on this
        solver's quadrature; they sum to :meth:`j1`."""
        ...

    def states(self, controls: np.ndarray) -> np.ndarray:
        """The roll-out (N + 1, 5) of ``controls`` at the control nodes."""
        ...

    def evaluate(self, controls: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """:meth:`states`, :meth:`j1` and whether the path keeps the lateral-acceleration limit
        (within the solver's tolerance), from one roll-out."""
        ...

    def solve(self, level: int, controls: np.ndarray, warm: WarmStart | None, deadline: float,
              max_iter: int | None = None, mode: str = "cold", bound: float = math.inf,
              worst_bound: float = math.inf) -> LocalSolution:
        """Level 1 or 2 from ``controls`` (and ``warm``), until ``deadline`` (a ``time.perf_counter()``
        value) or ``max_iter`` iterations.  ``mode``: "cold", "warm" (from a converged point), "resume"
        (from a stopped one).

        Level 1 minimises the transcription's principle (:func:`planner.formulation.problem.principle_objective`);
        level 2 the steering (15) subject to ``J1 <= bound`` and, under ``worst_off``, every obstacle's
        ``J1_i <= worst_bound`` (:func:`planner.formulation.problem.principle_bounds`)."""
        ...
