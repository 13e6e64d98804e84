"""Local solvers of OCP1 and OCP2 behind one interface: the pipeline does not know which one runs.

A local solver refines one start (controls ``(N, 2)``, optionally a primal-dual point of an earlier
solve of the same structure) into a local minimum of level 1, eq. (12) subject to (7)–(11), (13),
(14), or of level 2, eq. (15) subject to (16).  Two implementations:

* :class:`NodeSolver`: the first planner's transcription (:mod:`planner.solvers.node_grid`: multiple shooting on
  every quadrature sample, IPOPT with compiled severity kernels);
* ``StageSolver`` (:mod:`planner.solvers.stage_solver`): the 36-stage transcription with a structure-
  exploiting Gauss–Newton SQP.

Every solution's states are the roll-out of its controls, and its J1 is the solver's own
no-tunnelling quadrature.
"""

from __future__ import annotations

import math
import time
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from planner.options import PlannerOptions
from planner.result import Status, WarmStart
from planner.solvers.node_grid import CompiledProblem
from planner.solvers.node_solve import (
    Transcription,
    drivable_ok,
    j1_of,
    lateral_ok,
    local_solve,
    resimulate,
    trajectory_of,
)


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


class LocalSolver(Protocol):
    """What :mod:`planner.runtime.pipeline` needs of a local solver."""

    key: Hashable
    kernel: str
    substeps: int
    slots: dict[str, int]

    def j1(self, controls: np.ndarray) -> float:
        """J1 of eq. (12), on this solver's quadrature, of the path that ``controls`` drive."""
        ...

    def states(self, controls: np.ndarray) -> np.ndarray:
        """The roll-out (N + 1, 5) of ``controls`` at the control nodes."""
        ...

    def evaluate(self, controls: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """:meth:`states`, :meth:`j1` and whether the path keeps the lateral-acceleration limit
        (within the solver's tolerance), from one roll-out."""
        ...

    def solve(self, level: int, controls: np.ndarray, warm: WarmStart | None, deadline: float,
              max_iter: int | None = None, mode: str = "cold", bound: float = math.inf) -> LocalSolution:
        """Level 1 or 2 (with ``J1 <= bound``) from ``controls`` (and ``warm``), until ``deadline``
        (a ``time.perf_counter()`` value) or ``max_iter`` iterations.  ``mode``: "cold", "warm"
        (from a converged point), "resume" (from a stopped one)."""
        ...


@dataclass(frozen=True)
class NodePoint:
    """A primal-dual point of a :class:`planner.solvers.node_grid.CompiledProblem`: decision vector and multipliers."""

    w: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray

    def __post_init__(self) -> None:
        for name in ("w", "lam_g", "lam_x"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)


class NodeSolver:
    """IPOPT on the node-grid transcription of :mod:`planner.solvers.node_grid` (the first planner's local solver).

    It takes the drivable area (``tr.drivable``) as a path constraint (so does the stage solver): a
    solution is feasible when it also keeps that (exact check, :data:`planner.solvers.node_solve.DRIVABLE_TOL`)."""

    def __init__(self, prob: CompiledProblem, tr: Transcription, options: PlannerOptions) -> None:
        self.prob, self.tr, self.options = prob, tr, options
        self.key: Hashable = tr.key
        self.kernel = prob.kernel
        self.substeps = prob.key.substeps
        self.slots = {"ellipse": prob.key.n_ellipse, "rectangle": prob.key.n_rect}
        r = options.regularisation
        self._p1 = prob.pack(tr.params, (1.0, r, r))

    def j1(self, controls: np.ndarray) -> float:
        return j1_of(self.prob, self.tr, self._p1, controls)

    def states(self, controls: np.ndarray) -> np.ndarray:
        return np.asarray(self.prob.split(resimulate(self.prob, self.tr, controls))[0][:: self.substeps])

    def evaluate(self, controls: np.ndarray) -> tuple[np.ndarray, float, bool]:
        w = resimulate(self.prob, self.tr, controls)
        states = np.asarray(self.prob.split(w)[0][:: self.substeps])
        return states, float(self.prob.j1_function(w, self._p1)[0]), lateral_ok(self.prob, self.tr, w)

    def solve(self, level: int, controls: np.ndarray, warm: WarmStart | None, deadline: float,
              max_iter: int | None = None, mode: str = "cold", bound: float = math.inf) -> LocalSolution:
        tr, prob = self.tr, self.prob
        if level == 1:
            p, ubg = self._p1, tr.ubg
        else:
            # the J1 row is scaled by 1 / bound: the bound reads 1 and IPOPT's tolerance is relative
            p = prob.pack(tr.params, (0.0, 1.0, self.options.regularisation), 1.0 / bound)
            ubg = tr.with_j1_bound(1.0)
        point = warm.data if warm is not None and warm.key == self.key else None
        lam = (point.lam_g, point.lam_x) if isinstance(point, NodePoint) and mode != "cold" else None
        w0 = resimulate(prob, tr, controls)
        sol = local_solve(prob, tr, p, w0, ubg, max(deadline - time.perf_counter(), 0.0), lam,
                          mode if lam is not None else "cold", max_iter)
        traj = trajectory_of(prob, tr, sol.w)
        return LocalSolution(sol.status, sol.message, traj.controls, traj.states, sol.J1, sol.iterations,
                             sol.seconds, sol.capped, WarmStart(self.key, NodePoint(sol.w, sol.lam_g, sol.lam_x)),
                             lateral_ok(prob, tr, sol.w) and drivable_ok(prob, tr, sol.w))

