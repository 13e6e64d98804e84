"""Stage-structured local solver of the two-level OCP, eqs. (12)–(16): Gauss–Newton SQP over N stages.

The problem is the chain of :mod:`planner.solvers.stage_kernel`: N stages ``x_{k+1} = F(x_k, u_k)`` (M RK4
sub-steps of eqs. (7)–(11) inside F), the J1 quadrature of eq. (12) at the sub-step starts inside the
stage cost (as residuals, ``cs^2 = |r|^2``), the lateral limit ``|v^2 tan(delta) / L| <= a_lat`` at
the M sub-step ends as stage rows, no reversing ``v_k >= 0`` at the nodes, the control bounds (13),
the initial state (14), with a drivable area the road rows of :mod:`planner.solvers.stage_road` and, at
level 2, the J1 bound (16).  The row layout is :class:`planner.formulation.layout.StageRows`; the
numbers of a solve, the objectives of both levels and the log form of the bound (16) are in
:mod:`planner.formulation.stage_data`:

* level 1: ``s1 J1 + r (s2 J2 + s_a J_a)`` (J2 of eq. (15), ``J_a = int a^2``, tiny ``r``);
* level 2: ``s2 J2 + r s_a J_a`` subject to ``log(J1 / bound) <= 0``.

The method is a sequential (generalised) Gauss–Newton SQP in the controls: the states of every
iterate are the roll-out of its controls, so the multiple-shooting gaps are always closed and the
returned states *are* the re-simulated controls.  Per iteration:

1. the stage derivatives (:class:`planner.solvers.stage_eval.Evaluator`): the compiled pair kernels on
   the (sample, slot) pairs within reach of the iterate's roll-out, summed per sample, and one
   compiled call for the stage Jacobians ``A_k``, the pose sensitivities ``P_j`` of the samples and
   the stage Hessians.  ``hessian="pose"`` (the default) takes the exact 4 x 4 pose Hessian of
   ``w |r|^2`` with its negative eigenvalues clipped (the severity's curvature is kept, only the
   dynamics' second derivatives are dropped: the tail converges about quadratically);
   ``hessian="gn"`` the Gauss–Newton ``2 w R^T R`` (linear tail, since J1* > 0 when a collision is
   unavoidable).  The stage Hessian is ``sum_j P_j^T H_j P_j``;
2. condensing along the chain into the dense QP in the 2N controls, solved by DAQP with an adaptive
   Levenberg–Marquardt term ``mu D`` that keeps the step bounded where J1 is flat; its working set
   starts from the previous QP's multipliers (:mod:`planner.solvers.stage_qp`);
3. a backtracking line search on the l1 merit ``phi = f + nu * violation``; ``mu`` shrinks after
   full steps that achieve what the model predicted and grows otherwise.  A full step that breaks
   path rows the QP had linearised (the J1 row (16) at level 2, the lateral rows at level 1) is
   first corrected to second order (one more QP with the rows shifted by their error at the trial
   point) before it is halved; a cold level 2 starts from the least-squares multiplier of that row,
   so that its first model has J1's curvature.  The model's curvature is corrected along the last
   step once the active set has settled (``tail_correction`` of :class:`StageProblem`).  A level 2
   that does not converge is solved again from the same start with the step kept within a box trust
   region that follows the line search (where it had to cut a step, the next one is no longer; a
   full step it cut that the model predicted well grows it): where J1* is at the floor among debris
   the J1 row's model does not see debris a step would run into, and the Levenberg–Marquardt weight
   alone shrinks the steps too slowly there; elsewhere the box slows level 2 down or stops it.

One solve is :meth:`StageProblem._solve`: a :class:`_Mode` says what it is, a :class:`_State` holds the
iterate and the method's state, and each iteration is a QP step, its acceptance or rejection by the
line search, and the update of the method's state and of the stopping tests.
"""

from __future__ import annotations

import ctypes
import glob as _glob
import math
import os
import threading
import time
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from planner.formulation.layout import ProblemKey, StageRows
from planner.formulation.problem import WORST_OFF_TIE
from planner.formulation.stage_data import J1_LOG_FLOOR, StageData, control_weights
from planner.model.vehicle import NU
from planner.result import STATUS_ORDER
from planner.solvers.condensing import condense_kernel
from planner.solvers.stage_eval import Evaluator, Iterate, Linearisation, StageEvaluation, StageInputs, evaluation_of
from planner.solvers.stage_kernel import StageFunctions, stage_functions
from planner.solvers.stage_qp import CondensedQP, QPStep
from planner.solvers.stage_road_kernel import road_rows_kernel

Status = Literal["optimal", "acceptable", "best_effort", "failed"]

# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class StageWarm:
    """A primal-dual point to start from: controls (N, 2), the QP multipliers of the path rows
    (:class:`planner.formulation.layout.StageRows`) and of the control bounds (2N), and the method's
    state (the Levenberg–Marquardt weight ``mu`` and the merit's penalty ``nu``)."""

    key: ProblemKey
    level: int
    controls: np.ndarray
    lam_rows: np.ndarray
    lam_u: np.ndarray
    mu: float
    nu: float

    def __post_init__(self) -> None:  # immutable: plan results hand it to every caller
        for name in ("controls", "lam_rows", "lam_u"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)


@dataclass(frozen=True)
class StageSolution:
    """The result of a local solve.

    ``controls`` (N, 2); ``states`` (N + 1, 5) the RK4 roll-out of the controls (M sub-steps per
    stage); ``J1`` eq. (12) by the planner's quadrature [C^2 m^2/s^2 s]; ``J2`` eq. (15) [rad^2 s];
    ``kkt`` the final KKT residual estimate (scaled); ``merit`` the final l1 merit.
    """

    status: Status
    message: str
    controls: np.ndarray
    states: np.ndarray
    J1: float
    J2: float
    iterations: int
    seconds: float
    warm: StageWarm
    kkt: float = math.nan
    merit: float = math.nan
    history: list[float] = field(default_factory=list, repr=False)
    evaluation: StageEvaluation | None = field(default=None, repr=False)
    """The final point's :meth:`StageProblem.evaluate` (from the solve's own roll-out)."""
    trust_region: bool = False
    """Whether the box trust region was on (:meth:`StageProblem.level2`)."""
    terms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Each obstacle's term J1_i of eq. (12) at the final point (they sum to ``J1``)."""


@dataclass(frozen=True)
class StageDiagnostics:
    """Counters of a :class:`StageProblem` since it was built, summed over its workspaces (one per
    thread that solved at once): the QP solves, DAQP calls and iterations, warm starts DAQP rejected
    (``cold_solves``), re-solves with screened-out rows added (``screen_rounds``) and DAQP calls that
    only updated a kept workspace's bounds (``reused``); see :class:`planner.solvers.stage_qp.QPDiagnostics`."""

    workspaces: int
    qp_solves: int
    daqp_calls: int
    daqp_iterations: int
    cold_solves: int
    screen_rounds: int
    reused: int


# --------------------------------------------------------------------------- BLAS threads


def _openblas_local() -> Any:
    """OpenBLAS's ``openblas_set_num_threads_local`` from numpy's bundled library, or ``None``."""
    libs = os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs")
    for path in _glob.glob(os.path.join(libs, "*openblas*.so*")):
        try:
            fn = ctypes.CDLL(path).openblas_set_num_threads_local
        except (OSError, AttributeError):
            continue
        fn.argtypes, fn.restype = [ctypes.c_int], ctypes.c_int
        return fn
    return None


_SET_LOCAL_THREADS = _openblas_local()


@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """This thread's BLAS calls on one thread for the duration (other threads keep their setting).

    The products of one iteration are small; OpenBLAS parallelises them anyway, and on a loaded
    machine the thread hand-offs cost several times the work.
    """
    if _SET_LOCAL_THREADS is None:
        yield
        return
    previous = int(_SET_LOCAL_THREADS(1))
    try:
        yield
    finally:
        _SET_LOCAL_THREADS(max(previous, 1))


# --------------------------------------------------------------------------- tolerances

# The test is on the model's predicted decrease of the objective, relative to 1 + |f| (for the plain
# Gauss–Newton model, whose tail contracts by about 0.7 an iteration, the objective is then within a
# few times that of its limit), and on the violation of the path rows.
TOL_PRED = 1e-8  # predicted objective decrease / (1 + |f|) for "optimal"
TOL_VIOL = 1e-6  # path-row violation [m/s^2, m/s, J1 / bound]
ACC_PRED = 1e-6  # the same for "acceptable"
FINAL_PRED = 1e-7  # a well-predicted full step this small ends the solve at its end point
# ... or one whose predicted decrease is below this share of the objective (for the objectives above
# about 0.1: the certifying QP is saved; see docs/decisions.md, 'Stage SQP stopping rules')
FINAL_REL = 1e-6
# At level 1, a step the model no longer predicts (the line search cut it, or it achieved less than
# RATIO_LOW of the prediction) from a point whose model predicts less than this share of the
# objective's J1 term ends the solve at the step's feasible end point: the model's remaining decrease
# is below what it resolves there.  (Relative to J1, not to 1 + |f|: near J1 = 0 the tie-breaking
# terms are most of f.  See docs/decisions.md, 'Stage SQP stopping rules'.)
STALL_PRED = 1e-5
ACC_VIOL = 1e-4
MU_MIN, MU_MAX, MU_INIT = 1e-10, 1e8, 1e-3
ARMIJO = 1e-4
# mu grows after a step that achieved less than this share of the model's predicted decrease (the
# trust-region rule; a lower share lets solves crawl at full steps the model over-predicts)
RATIO_LOW = 0.25
MAX_BACKTRACK = 12
# the trust region (level 2's second attempt; StageProblem's trust_region levels), in half control
# ranges: its smallest radius (below it a failed line search grows mu instead), the radius beyond
# which it is dropped, and the share of the radius at which a step counts as cut by it
TR_MIN, TR_MAX, TR_BINDING = 1e-6, 4.0, 0.999
TR_GROW = 4.0  # the radius grows by this after a full step that it cut and the model predicted well
RETRY_MIN_ITER = 20  # a level 2 given fewer iterations is not solved again with the trust region
# the merit's first penalty at level 2 (it grows to 1.1 times the J1 row's multiplier): a violation of
# the log row (16) by 1, J1 e times the bound, costs 0.5 of the scaled J2 (see docs/decisions.md,
# 'Stage SQP level 2')
NU_LEVEL2 = 0.5
# the tail correction: after a full step that did better than predicted from a QP whose warm-started
# active set needed at most this many DAQP iterations (the active set has settled)
TAIL_QP_ITERATIONS = 20
HESSIAN = "pose"
# the worst-off principle: obstacles whose term is below this share of the largest (level 1) or of
# level 2's bound on each have no row in a QP (a step cannot raise one by e^14 unseen: the line search
# evaluates every term), and at most this many rows
TERM_ROW_SHARE = 1e-6
MAX_TERM_ROWS = 8


# --------------------------------------------------------------------------- one solve


class _Workspace:
    """One thread's memory: buffers of the compiled functions and a QP solver instance."""

    def __init__(self, prob: StageProblem) -> None:
        self.evaluator = Evaluator(prob.functions, prob.key, prob.hessian, prob.road_kernel)
        self.qp = CondensedQP(prob.key, prob.condense)


@dataclass(frozen=True)
class _Mode:
    """What one solve is: its level and the J1 bound of level 2 (``bound_worst``: on every obstacle's
    term, under the worst-off principle), and how it runs.

    ``real_time``: one iteration from a warm start, never certified (:meth:`StageProblem.step`);
    ``correct``: the curvature correction along every accepted step (level 1); ``trust``: the box
    trust region (level 2's second attempt, or a level in ``StageProblem.trust_region``)."""

    level: int
    bound: float = math.inf
    bound_worst: float = math.inf
    real_time: bool = False
    correct: bool = False
    trust: bool = False


@dataclass(frozen=True)
class _Run:
    """The constants of one solve: its data in the evaluation's form, its mode, its workspace, its
    limits, the LM metric ``dscale`` (steps in half control ranges), the trust region's unit per
    control ``box_unit`` and the objective's control weights ``wu``."""

    data: StageData
    inputs: StageInputs
    mode: _Mode
    ws: _Workspace
    max_iter: int
    deadline: float | None
    dscale: np.ndarray
    box_unit: np.ndarray
    wu: np.ndarray


@dataclass
class _State:
    """The method's state between iterations: the iterate, the multipliers of the path rows and the
    control bounds, the LM weight ``mu``, the merit's penalty ``nu``, the trust region's radius, the
    iterations so far, the KKT estimate, the last step and gradient for the curvature correction, the
    merit history and, once ``done``, the status and message."""

    pt: Iterate
    lam_rows: np.ndarray
    lam_u: np.ndarray
    mu: float
    nu: float
    history: list[float]
    radius: float = math.inf
    iterations: int = 0
    kkt: float = math.inf
    secant: tuple[np.ndarray, np.ndarray] | None = None
    status: Status = "best_effort"
    message: str = ""
    done: bool = False

    def stop(self, status: Status, message: str) -> None:
        self.status, self.message, self.done = status, message, True


@dataclass(frozen=True)
class _Model:
    """What the QP of one iteration predicts: the step ``d`` (2N,), the model's change ``quad`` of the
    objective, the predicted decrease ``pred`` of the merit, the scale ``1 + |f|`` of the tests, the
    step's length in half control ranges and whether the trust region cut it (``boxed``)."""

    d: np.ndarray
    quad: float
    pred: float
    fscale: float
    d_norm: float
    boxed: bool


class StageProblem:
    """The stage-structured local solver for one structure ``key`` (build once, reuse).

    ``kernel``: "auto" evaluates the stage functions and condenses the QP as compiled C when a
    compiler is available, "sx" with CasADi's SX machine and numpy (the same numbers up to
    rounding); ``kernel_cache`` the cache root (``PlannerOptions.kernel_cache``). ``hessian``:
    "pose" (default) or "gn", see the module docstring. ``curvature_correction`` (off by default):
    at level 1, scale the model's curvature along every accepted step down to what the change of the
    exact gradient shows
    (:meth:`planner.solvers.stage_qp.CondensedQP.secant`); it cuts the iterations where the convexified
    model crawls (a warm re-solve after a small move), but from cold starts it also changes which
    local minimum some seeds reach, so it is not the default (the planner takes it for warm restarts:
    :class:`planner.solvers.stage_solver.StageSolver`).  ``tail_correction`` (on by default): the same
    correction, but only along a full step that decreased the merit more than the model predicted,
    from a QP whose warm-started active set needed at most :data:`TAIL_QP_ITERATIONS` DAQP iterations
    (the active set has settled, the model over-estimates the curvature: the tail converges linearly,
    at the ratio of the model's curvature to the true one); the early, large steps keep the plain
    model, so which minimum a seed reaches changes little.  ``second_order_correction`` (on by default;
    level 2 always corrects): at level 1 too, a full step that breaks lateral rows is corrected to
    second order before it is halved (without it, where many lateral rows bind, the full step keeps
    leaving their linearisation and the solve crawls at half steps).  ``trust_region`` (the levels
    whose every solve uses it; none by default): the box trust region of the module docstring, which a
    level 2 that does not converge without it gets in a second attempt from the same start
    (:meth:`level2`); with the box always on, some level-2 solves stop or fail that converge without
    it.  (See docs/decisions.md, 'Stage SQP corrections'.)
    Several threads may solve at once: each takes its own workspace (function buffers and QP solver)
    from a pool.
    """

    def __init__(self, key: ProblemKey, *, kernel: str = "auto", hessian: str = HESSIAN,
                 kernel_cache: str | None = None, curvature_correction: bool = False,
                 tail_correction: bool = True, second_order_correction: bool = True,
                 trust_region: tuple[int, ...] = ()) -> None:
        if hessian not in ("gn", "pose"):
            raise ValueError(f"hessian must be 'gn' or 'pose', not {hessian!r}")
        self.curvature_correction = curvature_correction
        self.tail_correction = tail_correction
        self.second_order_correction = second_order_correction
        self.trust_region = trust_region
        self.key = key
        self.hessian = hessian
        self.functions: StageFunctions = stage_functions(key, kernel, kernel_cache)
        self.kernel = "c" if self.functions.compiled else "sx"
        self.condense = condense_kernel(kernel, kernel_cache)
        """The compiled condensing of the QP (``None``: numpy; :mod:`planner.solvers.condensing`)."""
        self.road_kernel = road_rows_kernel(kernel, kernel_cache) if key.n_segments > 0 else None
        """The compiled road rows (``None``: the stage functions'; :mod:`planner.solvers.stage_road_kernel`)."""
        self.rows = StageRows.of(key)
        self.n_rows = self.rows.size
        self._lock = threading.Lock()
        self._last_inputs: tuple[weakref.ref[StageData], StageInputs] | None = None
        self._workspaces = [_Workspace(self)]
        self._idle = list(self._workspaces)

    @contextmanager
    def _checkout(self) -> Iterator[_Workspace]:
        with self._lock:
            ws = self._idle.pop() if self._idle else None
        if ws is None:
            ws = _Workspace(self)
            with self._lock:
                self._workspaces.append(ws)
        try:
            yield ws
        finally:
            with self._lock:
                self._idle.append(ws)

    # ------------------------------------------------------------------ public interface
    def level1(self, data: StageData, controls0: np.ndarray, *, max_iter: int = 100,
               deadline: float | None = None, warm: StageWarm | None = None,
               curvature_correction: bool | None = None) -> StageSolution:
        """Minimise ``s1 J1 + r (s2 J2 + s_a J_a)`` (OCP_1, eqs. (12)–(14)) from ``controls0`` (N, 2).

        ``curvature_correction``: this solve's choice (``None``: the problem's, see the class)."""
        correct = self.curvature_correction if curvature_correction is None else curvature_correction
        mode = _Mode(1, correct=correct, trust=1 in self.trust_region)
        return self._solve(data, controls0, mode, max_iter, deadline, warm)

    def level2(self, data: StageData, controls0: np.ndarray, j1_bound: float, *, max_iter: int = 100,
               deadline: float | None = None, warm: StageWarm | None = None,
               worst_bound: float = math.inf) -> StageSolution:
        """Minimise ``s2 J2 + r s_a J_a`` subject to ``J1 <= j1_bound`` (OCP_2, eqs. (15)–(16)) and, under
        the worst-off principle, every obstacle's ``J1_i <= worst_bound``.

        Where the solve does not converge (stopped at ``max_iter``, or failed) without the box trust
        region, it is solved again from the same start with it (up to ``max_iter`` more iterations);
        the better of the two is returned, with both attempts' iterations.  (Whether a full step
        lands far above the bound does not tell the level-2 solves that need the box from those it
        stops, so the box is not switched on by such a test.)"""
        if not (j1_bound > 0 and math.isfinite(j1_bound)):
            raise ValueError(f"j1_bound must be positive and finite, not {j1_bound}")
        first = self._solve(data, controls0, _Mode(2, j1_bound, worst_bound, trust=2 in self.trust_region),
                            max_iter, deadline, warm)
        if first.status in ("optimal", "acceptable") or first.trust_region or max_iter < RETRY_MIN_ITER:
            return first  # a short solve (a follow step's few iterations) is not retried: its cap is the point
        again = self._solve(data, controls0, _Mode(2, j1_bound, worst_bound, trust=True), max_iter, deadline, warm)
        keeps = [s.J1 <= j1_bound * (1.0 + 1e-6) and float(np.max(s.terms, initial=0.0)) <= worst_bound * (1.0 + 1e-6)
                 for s in (first, again)]
        better = again if (STATUS_ORDER[again.status] < STATUS_ORDER[first.status] or keeps[1] > keeps[0] or (
            again.status == first.status and keeps[1] == keeps[0] and again.J2 <= first.J2)) else first
        if better is again:
            message = f"{again.message} (with the trust region, after {first.iterations} without: {first.message})"
        else:
            message = f"{first.message} (with the trust region: {again.message})"
        return replace(better, iterations=first.iterations + again.iterations,
                       seconds=first.seconds + again.seconds, message=message)

    def step(self, data: StageData, warm: StageWarm, level: int, j1_bound: float = math.inf,
             worst_bound: float = math.inf) -> StageSolution:
        """One real-time iteration (one Gauss–Newton QP and its line search) from ``warm``.

        ``data`` may differ from the data ``warm`` was computed on (a moved obstacle): the warm
        controls are re-simulated from ``data.x0``.  Level 2 needs ``j1_bound``.
        """
        if level == 2 and not (j1_bound > 0 and math.isfinite(j1_bound)):
            raise ValueError(f"level 2 needs a positive, finite j1_bound, not {j1_bound}")
        mode = _Mode(level, j1_bound, worst_bound if level == 2 else math.inf, real_time=True,
                     trust=level in self.trust_region)
        return self._solve(data, warm.controls, mode, 1, None, warm)

    def evaluate(self, data: StageData, controls: np.ndarray, with_road: bool = False) -> StageEvaluation:
        """The roll-out of ``controls`` (N, 2) with J1 of eq. (12) on this problem's quadrature and
        the largest violation of the lateral limit [m/s^2] at the sub-step ends; the smooth road rows
        only ``with_road`` (the callers check the road exactly, on the poses)."""
        return evaluation_of(self.iterate(data, controls, with_road=with_road), data)

    def iterate(self, data: StageData, controls: np.ndarray, level: int = 1, bound: float = math.inf,
                with_road: bool = True) -> Iterate:
        """The iterate at ``controls`` (N, 2): its roll-out, J1, the objective of ``level`` and the
        path rows' violation (at level 2 with the J1 row of ``bound``; the road's only ``with_road``)."""
        inputs = self._inputs(data)
        with self._checkout() as ws:
            return ws.evaluator.point(data, inputs, np.asarray(controls, dtype=float), level, bound,
                                      with_road=with_road)

    def linearisation(self, data: StageData, controls: np.ndarray) -> tuple[Iterate, Linearisation]:
        """The level-1 iterate at ``controls`` (N, 2) and the stage derivatives one iteration condenses there."""
        inputs = self._inputs(data)
        with self._checkout() as ws:
            pt = ws.evaluator.point(data, inputs, np.asarray(controls, dtype=float), 1, math.inf)
            return pt, ws.evaluator.linearise(inputs, pt)

    def qp_at(self, data: StageData, controls: np.ndarray, level: int = 1, bound: float = math.inf,
              lam_j1: float = 1.0) -> tuple[CondensedQP, Iterate]:
        """A QP of its own, set up as an iteration at ``controls`` (N, 2) sets it up (``lam_j1`` the J1
        row's multiplier at level 2), and the iterate there."""
        inputs = self._inputs(data)
        with self._checkout() as ws:
            pt = ws.evaluator.point(data, inputs, np.asarray(controls, dtype=float), level, bound)
            lin = ws.evaluator.linearise(inputs, pt)
        qp = CondensedQP(self.key, self.condense)
        qp.setup(lin, pt, data, level, bound, control_weights(data, level), lam_j1)
        return qp, pt

    @property
    def diagnostics(self) -> StageDiagnostics:
        """The QP counters of every workspace, summed."""
        with self._lock:
            qps = [ws.qp.diagnostics for ws in self._workspaces]
        return StageDiagnostics(len(qps), sum(q.solves for q in qps), sum(q.daqp_calls for q in qps),
                                sum(q.total_daqp_iterations for q in qps), sum(q.cold_solves for q in qps),
                                sum(q.screen_rounds for q in qps), sum(q.reused for q in qps))

    @property
    def near_road_rows(self) -> bool:
        """Whether the stage functions' road rows (:class:`planner.solvers.stage_road.RoadCall`: with
        ``kernel="sx"``, or where the compiled road rows are not built) are evaluated, a few samples
        or stages at a time, with only the segments in reach (the key has more segment slots than
        :data:`planner.solvers.stage_kernel.ROAD_NEAR_SLOTS`; the compiled rows then prune per disc
        centre)."""
        fs = self.functions
        has_road = fs.road_sample is not None and fs.road_stage is not None and fs.road_pose is not None
        return has_road and bool(fs.road_near)

    def profile_iteration(self, data: StageData, controls: np.ndarray, runs: int = 7,
                          clock: Callable[[], float] = time.perf_counter) -> dict[str, float]:
        """Median time [ms] on ``clock`` of the parts of one level-1 iteration at ``controls`` (N, 2): the
        roll-out with the sample costs (``value``), the stage derivatives (``derivative``), the
        condensing (``setup``) and one QP solve, cold (``qp``) and warm-started with the working set
        of that solve (``qp_warm``, as near convergence); ``pairs`` the (sample, slot) pairs evaluated
        there, ``all_pairs`` samples x slots.  For the benchmark."""
        inputs = self._inputs(data)
        parts: dict[str, list[float]] = {"value": [], "derivative": [], "setup": [], "qp": [], "qp_warm": []}
        dscale = 1.0 / (0.5 * (data.u_upper - data.u_lower)) ** 2
        with self._checkout() as ws, single_threaded_blas():
            for _ in range(runs):
                t0 = clock()
                pt = ws.evaluator.point(data, inputs, np.asarray(controls, dtype=float), 1, math.inf)
                t1 = clock()
                lin = ws.evaluator.linearise(inputs, pt)
                t2 = clock()
                ws.qp.setup(lin, pt, data, 1, math.inf, control_weights(data, 1), 0.0)
                t3 = clock()
                cold = ws.qp.solve(1e-6, dscale, relax=False)
                t4 = clock()
                ws.qp.solve(1e-6, dscale, False, cold.lam_u, cold.lam_rows)  # the working set known
                t5 = clock()
                for name, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                    parts[name].append(1e3 * dt)
        out = {name: float(np.median(v)) for name, v in parts.items()}
        out["pairs"] = float(sum(ps.size for ps in pt.pairs))
        out["all_pairs"] = float(inputs.nm1 * self.key.n_slots)
        return out

    def _inputs(self, data: StageData) -> StageInputs:
        """The evaluation's form of ``data``; the last one is kept (a solver re-solves, and a real-time
        step runs, on the same data object many times)."""
        if data.key != self.key:
            raise ValueError(f"data of {data.key} on a problem of {self.key}")
        last = self._last_inputs
        if last is not None and last[0]() is data:
            return last[1]
        inputs = StageInputs(data)
        self._last_inputs = (weakref.ref(data), inputs)
        return inputs

    # ------------------------------------------------------------------ the method
    def _solve(self, data: StageData, controls0: np.ndarray, mode: _Mode, max_iter: int,
               deadline: float | None, warm: StageWarm | None) -> StageSolution:
        """One solve of ``mode`` from ``controls0`` (and ``warm``): iterations until a stopping test,
        ``max_iter`` or ``deadline`` (a ``time.perf_counter()`` value)."""
        t0 = time.perf_counter()
        n = self.key.steps
        U0 = np.clip(np.asarray(controls0, dtype=float).reshape(n, NU), data.u_lower, data.u_upper)
        inputs = self._inputs(data)
        with self._checkout() as ws, single_threaded_blas():
            run = self._run(ws, data, inputs, mode, max_iter, deadline)
            state = self._start(run, U0, warm)
            while not state.done:
                self._iterate(run, state)
        self._conclude(run, state)
        pt = state.pt
        warm_out = StageWarm(self.key, mode.level, pt.U.copy(), state.lam_rows, state.lam_u, state.mu, state.nu)
        return StageSolution(
            status=state.status, message=state.message, controls=pt.U.copy(), states=pt.X.copy(), J1=pt.J1,
            J2=data.dt * float(np.sum(pt.U[:, 1] ** 2)), iterations=state.iterations,
            seconds=time.perf_counter() - t0, warm=warm_out, kkt=state.kkt, merit=pt.merit(state.nu),
            history=state.history, evaluation=evaluation_of(pt, data), trust_region=mode.trust,
            terms=pt.terms.copy(),
        )

    def _run(self, ws: _Workspace, data: StageData, inputs: StageInputs, mode: _Mode, max_iter: int,
             deadline: float | None) -> _Run:
        scale_u = 0.5 * (data.u_upper - data.u_lower)
        scale_u = np.where(scale_u > 0, scale_u, 1.0)
        dscale = 1.0 / scale_u**2  # LM metric: steps measured in half control ranges
        box_unit = np.tile(scale_u, self.key.steps)
        return _Run(data, inputs, mode, ws, max_iter, deadline, dscale, box_unit, control_weights(data, mode.level))

    def _start(self, run: _Run, U0: np.ndarray, warm: StageWarm | None) -> _State:
        """The state at the start: the roll-out of ``U0``, and the multipliers, ``mu`` and ``nu`` of
        ``warm`` where it is a point of this structure and level (else a cold start)."""
        level = run.mode.level
        if warm is not None and warm.key == self.key and warm.level == level:
            mu, nu, lam_rows, lam_u = warm.mu, warm.nu, warm.lam_rows.copy(), warm.lam_u.copy()
        else:
            mu, nu = MU_INIT, (1.0 if level == 1 else NU_LEVEL2)
            lam_rows, lam_u = np.zeros(self.n_rows), np.zeros(NU * self.key.steps)
        run.ws.qp.settled = False  # (no row screening before this solve's QPs have settled)
        run.ws.qp.box = None
        pt = self._trial(run, U0)
        return _State(pt, lam_rows, lam_u, mu, nu, [pt.merit(nu)])

    def _trial(self, run: _Run, U: np.ndarray) -> Iterate:
        """The iterate at ``U`` (N, 2) clipped to the control bounds (13)."""
        data = run.data
        return run.ws.evaluator.point(data, run.inputs, np.clip(U, data.u_lower, data.u_upper), run.mode.level,
                                      run.mode.bound, run.mode.bound_worst)

    def _iterate(self, run: _Run, state: _State) -> None:
        """One iteration: the limits, a QP step, the line search, and the acceptance or rejection."""
        if state.iterations >= run.max_iter:
            state.stop("best_effort", f"iteration limit ({run.max_iter}) reached")
            return
        if run.deadline is not None and time.perf_counter() > run.deadline:
            state.stop("best_effort", f"deadline reached after {state.iterations} iterations")
            return
        step = self._qp_step(run, state)
        if step is None:
            state.stop("best_effort", f"QP failed after {state.iterations} iterations")
            return
        model = self._model(run, state, step)
        if state.pt.viol <= TOL_VIOL and -model.quad <= TOL_PRED * model.fscale and not run.mode.real_time \
                and not model.boxed:
            state.iterations -= 1  # this QP only certified the point
            state.stop("optimal", f"converged in {state.iterations} iterations")
            return
        found = self._line_search(run, state, model)
        if found is None:
            self._reject(run, state, model)
        else:
            self._accept(run, state, model, *found)

    def _qp_step(self, run: _Run, state: _State) -> QPStep | None:
        """The QP at the iterate (with the curvature correction along the last step, within the trust
        region) solved with LM weights growing until it solves; ``None`` if it never does."""
        qp = run.ws.qp
        weights, groups = self._severity_rows(run, state)
        lin = run.ws.evaluator.linearise(run.inputs, state.pt, weights, groups)
        qp.setup(lin, state.pt, run.data, run.mode.level, run.mode.bound, run.wu, float(state.lam_rows[-1]),
                 run.mode.bound_worst)
        if state.secant is not None:
            qp.secant(state.secant[0], self._lagrangian_gradient(qp, state) - state.secant[1])
        qp.box = state.radius * run.box_unit if math.isfinite(state.radius) else None
        for _ in range(6):  # LM: grow mu until the QP solves
            step = qp.solve(state.mu, run.dscale, False, state.lam_u, state.lam_rows)
            if not step.ok:
                step = qp.solve(state.mu, run.dscale, True, state.lam_u, state.lam_rows)
            if step.ok:
                return step
            state.mu = min(state.mu * 100.0, MU_MAX)
        return None

    def _severity_rows(self, run: _Run, state: _State) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Under the worst-off principle, the obstacles with rows in this QP (those within
        :data:`TERM_ROW_SHARE` of the largest term, or of level 2's bound on each, at most
        :data:`MAX_TERM_ROWS`) and the weights of the obstacles' Hessians in the Lagrangian's
        (:meth:`planner.solvers.stage_eval.Evaluator.linearise`): level 1
        ``rho / (J1 + fl) + lam_i / (J1_i + fl)`` (cold: ``1 - rho`` on the largest term), level 2
        ``lam_J1 / J1 + lam_i / J1_i`` once the obstacles' rows have multipliers.  ``(None, None)``
        under the total principle."""
        data, mode, pt = run.data, run.mode, state.pt
        level2 = mode.level == 2
        if not data.worst_off or (level2 and not math.isfinite(mode.bound_worst)) or pt.terms.size == 0:
            return None, None
        top = mode.bound_worst if level2 else max(float(np.max(pt.terms)), data.log_floor)
        order = np.argsort(-pt.terms, kind="stable")[:MAX_TERM_ROWS]
        groups = np.sort(order[pt.terms[order] >= TERM_ROW_SHARE * top])
        lam = np.maximum(state.lam_rows[self.rows.terms][: pt.terms.size], 0.0)
        if level2:
            if not lam.any():
                return None, groups
            floor = J1_LOG_FLOOR / data.j1_scale
            lam_j1 = max(float(state.lam_rows[self.rows.j1]), 0.0)
            return lam_j1 / max(pt.J1, floor) + lam / np.maximum(pt.terms, floor), groups
        if not lam.any():
            lam = np.zeros(pt.terms.size)
            lam[int(np.argmax(pt.terms))] = 1.0 - WORST_OFF_TIE
        fl = data.log_floor
        return WORST_OFF_TIE / (pt.J1 + fl) + lam / (pt.terms + fl), groups

    def _lagrangian_gradient(self, qp: CondensedQP, state: _State) -> np.ndarray:
        """The QP's Lagrangian gradient in the controls with the state's multipliers (the secant's)."""
        return qp.lagrangian_gradient(float(state.lam_rows[-1]), state.lam_rows[self.rows.terms])

    def _model(self, run: _Run, state: _State, step: QPStep) -> _Model:
        """Take the QP's multipliers (the merit's penalty follows them) and what its step predicts."""
        state.iterations += 1
        state.lam_rows, state.lam_u = step.lam_rows, step.lam_u
        state.nu = max(state.nu, 1.1 * float(np.max(np.abs(state.lam_rows), initial=0.0)) + 1e-6)
        pt, quad = state.pt, step.quad
        pred = -quad + state.nu * pt.viol  # the QP's linearisation has no violation
        fscale = 1.0 + abs(pt.f)
        state.kkt = max(-quad / fscale, pt.viol)
        d_norm = float(np.max(np.abs(step.du) / run.box_unit, initial=0.0))
        boxed = d_norm >= TR_BINDING * state.radius  # the trust region cut the step: not a certificate
        if boxed:
            state.kkt = max(state.kkt, ACC_PRED * 10.0)
        return _Model(step.du, quad, pred, fscale, d_norm, boxed)

    def _line_search(self, run: _Run, state: _State, model: _Model) -> tuple[Iterate, float] | None:
        """Backtracking on the merit ``phi = f + nu * viol``: the accepted point and its step share,
        or ``None``.  A full step that breaks path rows the QP had linearised (the Maratos effect:
        level 2 slides along the J1 row (16) = bound, level 1 along the lateral rows) is corrected
        to second order first: the same QP with the rows shifted by their error at the trial point."""
        pt, nu, n = state.pt, state.nu, self.key.steps
        phi0 = pt.merit(nu)
        dphi = model.quad - nu * pt.viol
        corrects = run.mode.level == 2 or self.second_order_correction
        alpha = 1.0
        for _ in range(MAX_BACKTRACK):
            trial = self._trial(run, pt.U + alpha * model.d.reshape(n, NU))
            if trial.merit(nu) <= phi0 + ARMIJO * alpha * min(dphi, 0.0) or \
                    (trial.merit(nu) < phi0 and alpha < 1.0):
                return trial, alpha
            if alpha == 1.0 and corrects and trial.viol > pt.viol:
                soc = run.ws.qp.corrected(trial, model.d, run.mode.bound, state.mu, run.dscale, state.lam_u,
                                          state.lam_rows)
                if soc is not None:
                    corrected = self._trial(run, pt.U + soc.reshape(n, NU))
                    if corrected.merit(nu) <= phi0 + ARMIJO * min(dphi, 0.0):
                        return corrected, alpha
            alpha *= 0.5
        return None

    def _reject(self, run: _Run, state: _State, model: _Model) -> None:
        """No step decreased the merit: "acceptable" where the point is, else a smaller trust region
        or a larger LM weight for the next iteration (the solve fails at the largest)."""
        pt = state.pt
        if pt.viol <= ACC_VIOL and -model.quad <= ACC_PRED * model.fscale and not model.boxed:
            state.stop("acceptable", f"no further decrease after {state.iterations} iterations")
            return
        if run.mode.trust and model.d_norm > TR_MIN:
            state.radius = 0.25 * model.d_norm
            return
        state.mu = min(state.mu * 16.0, MU_MAX)
        if state.mu >= MU_MAX:
            state.stop("best_effort", f"line search failed after {state.iterations} iterations")

    def _accept(self, run: _Run, state: _State, model: _Model, trial: Iterate, alpha: float) -> None:
        """Move to ``trial`` (reached with step share ``alpha``) and update the trust region, the LM
        weight and the curvature correction by how well the model predicted it; then the stopping tests."""
        pt, nu = state.pt, state.nu
        ared = pt.merit(nu) - trial.merit(nu)
        ratio = ared / model.pred if model.pred > 0 else 0.0
        trusting = run.mode.trust
        if trusting:
            # the radius follows the line search: where it had to cut the step, the next step is no
            # longer than the accepted one; a full step that the region cut and the model predicted
            # well grows it by TR_GROW
            if alpha < 1.0:
                state.radius = max(alpha * model.d_norm, TR_MIN)
            elif model.boxed and ratio > 0.5:
                state.radius = TR_GROW * state.radius
            if state.radius >= TR_MAX:
                state.radius = math.inf
        if alpha == 1.0 and ratio > 0.5:
            state.mu = max(state.mu / 4.0, MU_MIN)
        elif (alpha < 0.5 or ratio < RATIO_LOW) and not trusting:
            state.mu = min(state.mu * 4.0, MU_MAX)
        qp = run.ws.qp
        if (run.mode.level == 1 and run.mode.correct) or (
                self.tail_correction and alpha == 1.0 and ratio > 1.0
                and qp.daqp_iterations <= TAIL_QP_ITERATIONS):
            state.secant = ((trial.U - pt.U).reshape(-1), self._lagrangian_gradient(qp, state))
        else:
            state.secant = None
        state.pt = trial
        state.history.append(trial.merit(nu))
        self._stop_after(run, state, model, alpha, ratio)

    def _stop_after(self, run: _Run, state: _State, model: _Model, alpha: float, ratio: float) -> None:
        """The stopping tests after an accepted step: a real-time step ends; a full, well-predicted
        step that was already tiny ends the solve at its end point (the next QP would only certify
        it); at level 1, a step the model no longer predicts from a point whose predicted decrease is
        below what the model resolves (:data:`STALL_PRED`) ends it too."""
        pt, quad, fscale = state.pt, model.quad, model.fscale
        if run.mode.real_time:
            state.stop("best_effort", "one real-time iteration")
            return
        tiny = -quad <= max(FINAL_PRED * fscale, FINAL_REL * abs(pt.f))
        if alpha == 1.0 and 0.5 <= ratio <= 2.0 and tiny and pt.viol <= TOL_VIOL and not model.boxed:
            state.kkt = max(-quad / fscale, pt.viol)
            state.stop("optimal", f"converged in {state.iterations} iterations")
            return
        # (level 1: the objective's J1 term; under the worst-off principle the objective is a logarithm,
        # whose changes are already relative)
        j1_part = 1.0 if run.data.worst_off else run.data.j1_scale * pt.J1
        if run.mode.level == 1 and (alpha < 1.0 or ratio < RATIO_LOW) and -quad <= STALL_PRED * j1_part \
                and pt.viol <= TOL_VIOL and not model.boxed:
            state.kkt = max(-quad / fscale, pt.viol)
            state.stop("optimal", f"converged in {state.iterations} iterations (predicted decrease "
                                  f"{-quad / j1_part:.1e} of J1, below what the model resolves)")

    def _conclude(self, run: _Run, state: _State) -> None:
        """The final status: "acceptable" where a stopped solve's point passes the acceptable tests;
        "failed" where its path rows are violated by more than 1e-2 (and said so in the message)."""
        pt = state.pt
        if state.status == "best_effort" and not run.mode.real_time and pt.viol <= ACC_VIOL and state.kkt <= ACC_PRED:
            state.status = "acceptable"
        if pt.viol > ACC_VIOL and state.status != "optimal":
            state.status = "failed" if pt.viol > 1e-2 else state.status
            state.message += f"; path rows violated by {pt.viol:.3g}"
