"""Stage-structured local solver of the two-level OCP, eqs. (12)–(16): Gauss–Newton SQP over N stages.

The problem is the chain of :mod:`planner.solvers.stage_kernel`: N stages ``x_{k+1} = F(x_k, u_k)`` (M RK4
sub-steps of eqs. (7)–(11) inside F), the J1 quadrature of eq. (12) at the sub-step starts inside the
stage cost (as residuals, ``cs^2 = |r|^2``), the lateral limit ``|v^2 tan(delta) / L| <= a_lat`` at
the M sub-step ends as stage rows, no reversing ``v_k >= 0`` at the nodes, the control bounds (13),
the initial state (14) and, at level 2, the J1 bound (16).  With a drivable area (the road as a
limit, :mod:`planner.model.drivable`) every body disc keeps ``g <= 0`` at the samples 1..NM (the sub-step
starts and x_N; sample 0 is the fixed start): rows of their own, compiled with the stage functions
(:func:`planner.solvers.stage_kernel.road_block_functions`), in the merit's violation (a trial step that leaves
the road is backtracked) and, where a step can make them bind (``g > -ROAD_MARGIN``), in the QP.
The row layout is [lateral NM; speed N; road K NM (only with a drivable area); J1 1].
Objectives as in :mod:`planner.solvers.node_grid`:

* level 1: ``s1 J1 + r (s2 J2 + s_a J_a)`` (J2 of eq. (15), ``J_a = int a^2``, tiny ``r``);
* level 2: ``s2 J2 + r s_a J_a`` subject to ``log(J1 / bound) <= 0`` (:func:`j1_row`: the bound (16)
  in the form a linear model follows).

The method is a sequential (generalised) Gauss–Newton SQP in the controls: the states of every
iterate are the roll-out of its controls, so the multiple-shooting gaps are always closed and the
returned states *are* the re-simulated controls.  Per iteration:

1. the stage derivatives: the compiled pair kernels of :mod:`planner.solvers.stage_kernel` on the (sample,
   slot) pairs within reach of the iterate's roll-out (the same pruning test as every evaluation of
   the line search, each on its own roll-out; the pairs left out add less than 1e-30 C^2 V_r^2 to a
   sample), summed per sample, and one compiled call for the stage Jacobians ``A_k``, the pose
   sensitivities ``P_j`` of the samples and the stage Hessians.  ``hessian="pose"`` (the
   default) takes the exact 4 x 4 pose Hessian of ``w |r|^2`` with its negative eigenvalues clipped
   (the severity's curvature is kept, only the dynamics' second derivatives are dropped: the tail
   converges about quadratically); ``hessian="gn"`` the Gauss–Newton ``2 w R^T R`` (linear tail,
   since J1* > 0 when a collision is unavoidable).  The stage Hessian is ``sum_j P_j^T H_j P_j``;
2. condensing along the chain, ``G_{k+1} = A^x_k G_k + A^u_k E_k`` (the forward Riccati-free
   recursion: N small products), which gives the dense Gauss–Newton QP in the 2N controls;
3. one dense QP (DAQP, a dual active-set solver, called directly; 2N = 72 variables, only the path
   rows that can bind) with an adaptive Levenberg–Marquardt term ``mu D`` that keeps the step
   bounded where J1 is flat; its working set starts from the previous QP's multipliers;
4. a backtracking line search on the l1 merit ``phi = f + nu * violation``; ``mu`` shrinks after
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

Condensing is the structure-exploiting choice here: with nx = 5, nu = 2, N = 36 it costs
O(N^2 nx^2 nu) (well under a millisecond), and the condensed QP is small enough for a dense solver.
"""

from __future__ import annotations

import ctypes
import glob as _glob
import math
import os
import threading
import time
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import casadi as ca
import daqp  # untyped (no stubs): its results are Any here
import numpy as np

from planner.model.drivable import SEGMENT_FIELDS, block_geometry, g_upper_bound, segment_reach
from planner.model.vehicle import NU, NX
from planner.result import STATUS_ORDER
from planner.solvers.node_grid import IPOPT_DEFAULTS, SLOT_DYNAMIC, SLOT_STATIC, ConstraintLayout, ProblemKey
from planner.solvers.stage_kernel import (
    NGLOB,
    NPOSE,
    NZ,
    PAIR_IN,
    StageFunctions,
    dynamics_functions,
    sample_function,
    stage_functions,
)

Status = Literal["optimal", "acceptable", "best_effort", "failed"]

# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class StageData:
    """All numbers of one solve besides the start (the parameters of one :class:`StageProblem`).

    ``x0`` (5,) initial state of eq. (14); ``glob`` (3,) = (h [s], L [m], Delta T [s]);
    ``offsets`` (K,) footprint offsets [m]; ``static`` (S, 4) slot rows a, b, d, C;
    ``dynamic`` (NM + 1, S, 6) slot poses/velocities at the sample times; ``u_lower``/``u_upper``
    (2,) bounds of eq. (13) on (a [m/s^2], delta_s [rad]); ``lateral_limit`` [m/s^2] (inf: none);
    ``j1_scale`` = 1 / the objective's J1 scale (:func:`planner.solvers.node_solve.objective_ref`), ``j2_scale``,
    ``accel_scale`` the objective scales of :mod:`planner.solvers.node_grid`; ``regularisation`` the tie-breaking
    weight r; ``drivable`` the drivable-area block (:meth:`planner.model.drivable.DrivableArea.parameters`
    with ``key.n_segments`` slots; empty without one).
    """

    key: ProblemKey
    x0: np.ndarray
    glob: np.ndarray
    offsets: np.ndarray
    static: np.ndarray
    dynamic: np.ndarray
    u_lower: np.ndarray
    u_upper: np.ndarray
    lateral_limit: float
    j1_scale: float
    j2_scale: float
    accel_scale: float
    regularisation: float = 1e-4
    drivable: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @staticmethod
    def from_transcription(tr: Any, regularisation: float = 1e-4) -> StageData:
        """From a :class:`planner.solvers.node_solve.Transcription` (its key, parameters, x0 and bounds)."""
        key: ProblemKey = tr.key
        p = tr.params
        n = key.steps
        lbu = np.asarray(tr.lbw[-NU * n:], dtype=float).reshape(n, NU)
        ubu = np.asarray(tr.ubw[-NU * n:], dtype=float).reshape(n, NU)
        lateral = np.asarray(tr.ubg)[ConstraintLayout.of(key.n_nodes).lateral]
        lat = float(lateral[0]) if lateral.size else math.inf
        return StageData(
            key=key,
            x0=np.asarray(tr.x0, dtype=float).copy(),
            glob=np.array([p.dt, p.wheelbase, p.steering_lag], dtype=float),
            offsets=np.asarray(p.offsets, dtype=float).copy(),
            static=np.asarray(p.slots.static, dtype=float).copy(),
            dynamic=np.asarray(p.slots.dynamic, dtype=float).copy(),
            u_lower=lbu[0].copy(),
            u_upper=ubu[0].copy(),
            lateral_limit=lat,
            j1_scale=float(p.j1_scale),
            j2_scale=float(p.j2_scale),
            accel_scale=float(p.accel_scale),
            regularisation=regularisation,
            drivable=np.asarray(p.drivable, dtype=float).copy(),
        )

    @property
    def dt(self) -> float:
        return float(self.glob[0])

    def weights(self) -> np.ndarray:
        """Quadrature weights [s] of the NM + 1 samples of eq. (12): ``h/M`` times the trapezoid rule."""
        nm = self.key.steps * self.key.substeps
        w = np.full(nm + 1, self.dt / self.key.substeps)
        w[[0, -1]] *= 0.5
        return w


@dataclass(frozen=True)
class StageWarm:
    """A primal-dual point to start from: controls (N, 2), the QP multipliers of the path rows
    (lateral NM, speed N, road K NM with a drivable area, J1 1) and of the control bounds (2N), and
    the method's state (the Levenberg–Marquardt weight ``mu`` and the merit's penalty ``nu``)."""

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
def _single_threaded_blas() -> Iterator[None]:
    """This thread's BLAS calls on one thread for the duration (other threads keep their setting).

    The products of one iteration are small (72 x 252 x 72); OpenBLAS parallelises them anyway and,
    on a loaded machine, the thread hand-offs cost 8 times the work (measured: 3 ms against 24 ms an
    iteration on the 2-core machine).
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
# about 0.1: the certifying QP saved; measured on every seed of the paper and stress scenarios, 2705 ->
# 2635 iterations with every J1 the same within 0.1 %; 1e-6 of 1 + |f| instead ended 22 seeds early)
FINAL_REL = 1e-6
# At level 1, a step the model no longer predicts (the line search cut it, or it achieved less than
# RATIO_LOW of the prediction) from a point whose model predicts less than this share of the
# objective's J1 term ends the solve at the step's feasible end point: the model's remaining decrease
# is below what it resolves there.  (Relative to J1, not to 1 + |f|: near J1 = 0 the tie-breaking
# terms are most of f, and a test on f stopped seeds at 2-18 times their J1.)
# (scenario2_child from its first seed: 15 -> 11 iterations, 35 -> 24 ms; its last 5 had taken f from
# 0.544982 to 0.544979 at ratios 0.12-0.37 and half steps.  Every seed of every paper and stress
# scenario: 3024 -> 2952 iterations, each J1 within 4e-5.)
STALL_PRED = 1e-5
ACC_VIOL = 1e-4
MU_MIN, MU_MAX, MU_INIT = 1e-10, 1e8, 1e-3
ARMIJO = 1e-4
# mu grows after a step that achieved less than this share of the model's predicted decrease (the
# trust-region rule; at 0.1, solves crawled for tens of full steps at 13-18 % of the prediction)
RATIO_LOW = 0.25
MAX_BACKTRACK = 12
# the trust region (level 2's second attempt; StageProblem's trust_region levels), in half control
# ranges: its smallest radius (below it a failed line search grows mu instead), the radius beyond
# which it is dropped, and the share of the radius at which a step counts as cut by it
TR_MIN, TR_MAX, TR_BINDING = 1e-6, 4.0, 0.999
TR_GROW = 4.0  # the radius grows by this after a full step that it cut and the model predicted well
RETRY_MIN_ITER = 20  # a level 2 given fewer iterations is not solved again with the trust region
# the merit's first penalty at level 2 (it grows to 1.1 times the J1 row's multiplier): a violation of
# the log row (16) by 1, J1 e times the bound, costs 0.5 of the scaled J2.  Measured on level 2 of every
# paper and stress plan: 1.0 took 233 iterations in all (trust region and log row), 0.3-0.5 168-170
# with the same J2 (slalom's 1 % above IPOPT's), 0.1 leaves car_pulling_out for a J2 six times larger
NU_LEVEL2 = 0.5
THETA_MIN = 0.05  # the curvature correction keeps at least this share of the model's curvature along a step
# the tail correction: after a full step that did better than predicted from a QP whose warm-started
# active set needed at most this many DAQP iterations (the active set has settled)
TAIL_QP_ITERATIONS = 20
HESSIAN = "pose"
QP_SOLVER = "daqp"


@dataclass(frozen=True)
class StageEvaluation:
    """:meth:`StageProblem.evaluate`: states (N + 1, 5), J1 [C^2 m^2/s^2 s], lateral excess [m/s^2];
    ``poses`` (NM + 1, 4) the sample poses, ``road_excess`` the largest smooth drivable-area row
    ``g`` (:mod:`planner.model.drivable`, > 0 where a body disc leaves the road; -inf without a road,
    :data:`ROAD_FAR` where every row is below ``-ROAD_MARGIN``)."""

    states: np.ndarray
    J1: float
    lateral_excess: float
    poses: np.ndarray | None = None
    road_excess: float = -math.inf


@dataclass
class _Point:
    """An iterate with its roll-out: U (N, 2), X (N + 1, 5), sample costs (NM + 1,), lat (N, M);
    ``poses`` (NM + 1, 4) the poses of the samples and ``pairs`` the (sample, slot) pairs of each
    shape that can contribute there (:meth:`_Inputs.pairs`); ``road`` (NM + 1, K) the drivable-area
    rows ``g`` at the samples (``None`` without a drivable area; sample 0 is the fixed start)."""

    U: np.ndarray
    X: np.ndarray
    c: np.ndarray
    lat: np.ndarray
    J1: float
    f: float
    viol: float
    poses: np.ndarray | None = None
    pairs: tuple[_PairSet, ...] = ()
    road: np.ndarray | None = None

    def merit(self, nu: float) -> float:
        return self.f + nu * self.viol


# exp(-(e/d)^4) < 2.4e-16 once e > d * 36^(1/4): beyond that reach a slot adds cs^2 < 6e-32 C^2 V_r^2
# to a sample (K footprint points: less than K^2 times that), far below the rounding of any sum J1 sees
PRUNE_REACH = 36.0 ** 0.25


@dataclass(frozen=True)
class _PairSet:
    """The pairs of one shape at one point: sample index (sorted) and row of :attr:`_Inputs.slots`."""

    sample: np.ndarray
    row: np.ndarray

    @property
    def size(self) -> int:
        return int(self.sample.size)


class _Inputs:
    """The numbers of one :class:`StageData` in the form the evaluation needs (built once a solve).

    Only slots with C != 0 take part (the others add exactly 0).  ``slots`` (NM + 1, S', 11): per
    sample and used slot the pair columns after the pose (a, b, d, C, xc, yc, cos, sin, vx, vy, w),
    flattened to rows ``j S' + s``; ``ne`` the used ellipse slots (they come first).  The pruning
    test (:meth:`pairs`) is the support box of each slot in its own frame, grown by the reach
    :data:`PRUNE_REACH` of the fuzzy band and by the spread of the footprint points about their
    centre, against that centre: outside it, every footprint point has ``e > PRUNE_REACH d``.
    """

    def __init__(self, data: StageData) -> None:
        key = data.key
        st = np.asarray(data.static, dtype=float).reshape(key.n_slots, 4)
        dyn = np.asarray(data.dynamic, dtype=float).reshape(key.steps * key.substeps + 1, key.n_slots, 6)
        used = np.flatnonzero(st[:, 3] != 0.0)
        self.key = key
        self.glob = np.asarray(data.glob, dtype=float)
        self.drivable = np.asarray(data.drivable, dtype=float)
        self.road_geometry = None
        if key.n_segments > 0:
            self.road_geometry = block_geometry(self.drivable, key.n_discs, key.n_segments)
        self.offsets = np.asarray(data.offsets, dtype=float)
        self.nm1 = dyn.shape[0]
        self.ne = int(np.searchsorted(used, key.n_ellipse))
        self.n_used = int(used.size)
        w = data.weights()
        su, du = st[used], dyn[:, used]
        slots = np.empty((self.nm1, used.size, PAIR_IN - NPOSE))
        slots[:, :, :4] = su[None]
        slots[:, :, 4:10] = du
        slots[:, :, 10] = w[:, None]
        self.slots = slots.reshape(-1, PAIR_IN - NPOSE)
        off = self.offsets
        self.centre = 0.5 * float(off.min() + off.max())
        spread = 0.5 * float(off.max() - off.min())
        grow = 1.0 + PRUNE_REACH * su[:, 2]
        self.reach_a = su[:, 0] * grow + spread
        self.reach_b = su[:, 1] * grow + spread
        self.ox, self.oy = np.ascontiguousarray(du[:, :, 0]), np.ascontiguousarray(du[:, :, 1])
        self.oc, self.os = np.ascontiguousarray(du[:, :, 2]), np.ascontiguousarray(du[:, :, 3])

    def near_road(self, poses: np.ndarray) -> np.ndarray:
        """The samples (of ``poses`` (NM + 1, 4)) where a disc's drivable-area row may be above
        ``-ROAD_MARGIN`` (:func:`planner.model.drivable.g_upper_bound`); elsewhere every row is below it."""
        assert self.road_geometry is not None
        radius, smoothing, offsets, segments = self.road_geometry
        bound = g_upper_bound(poses[:, 0], poses[:, 1], poses[:, 2], radius, smoothing, offsets, segments)
        return np.asarray(bound > -ROAD_MARGIN)

    def pairs(self, poses: np.ndarray) -> tuple[_PairSet, _PairSet]:
        """The (sample, slot) pairs of each shape (ellipses, rectangles) that can contribute at the
        samples ``poses`` (NM + 1, 4): every other pair adds less than 1e-30 C^2 V_r^2 w."""
        px = poses[:, 0] + self.centre * np.cos(poses[:, 2])
        py = poses[:, 1] + self.centre * np.sin(poses[:, 2])
        dx = px[:, None] - self.ox
        dy = py[:, None] - self.oy
        along = np.abs(dx * self.oc + dy * self.os) <= self.reach_a
        across = np.abs(dy * self.oc - dx * self.os) <= self.reach_b
        j, s = np.nonzero(along & across)  # sorted by sample
        rows = j * self.n_used + s
        ell = s < self.ne
        rect = ~ell
        return _PairSet(j[ell], rows[ell]), _PairSet(j[rect], rows[rect])


class _BlockCall:
    """Functions mapped over :data:`BLOCK` columns evaluated on any number of columns, a block at a
    time, straight from one staging array into one result array per function (a buffer per block,
    no copies).  ``consts``: the further arguments, the same for every block."""

    def __init__(self, fs: tuple[ca.Function, ...], capacity: int, consts: tuple[np.ndarray, ...] = ()) -> None:
        self.fs = fs
        self.width = width = fs[0].size2_in(0)  # the columns of one call (BLOCK, or ROAD_BLOCK)
        nb = max(1, -(-capacity // width))
        self.stage = np.zeros((nb * width, fs[0].size1_in(0)))
        self.consts = consts
        self.out = [np.zeros((nb * width, f.size1_out(0))) for f in fs]
        self._blocks: list[list[Any]] = [[] for _ in fs]
        self._keep: list[Any] = []

    def _trigger(self, which: int, block: int) -> Any:
        blocks = self._blocks[which]
        while len(blocks) <= block:
            b = len(blocks)
            buf, trig = self.fs[which].buffer()
            rows = slice(b * self.width, (b + 1) * self.width)
            arrays = [self.stage[rows].reshape(-1), *self.consts, self.out[which][rows].reshape(-1)]
            views = [memoryview(a) for a in arrays]  # type: ignore[arg-type]  # (numpy stub != runtime)
            for i, view in enumerate(views[:-1]):
                buf.set_arg(i, view)  # type: ignore[call-arg]  # (stub != runtime)
            buf.set_res(0, views[-1])  # type: ignore[call-arg]
            self._keep.append((buf, views))
            blocks.append(trig)
        return blocks[block]

    def run(self, which: int, n: int) -> np.ndarray:
        """Function ``which`` on the first ``n`` staged columns: its outputs (n, width)."""
        for b in range(-(-n // self.width)):
            self._trigger(which, b)()
        return self.out[which][:n]


class _PairCall(_BlockCall):
    """The pair functions of one shape (value, exact, Gauss–Newton) on the pairs of a point."""

    def __init__(self, fs: tuple[ca.Function, ca.Function, ca.Function], n_points: int, capacity: int) -> None:
        super().__init__(fs, capacity, (np.zeros(n_points),))
        self.stage[:, NPOSE: NPOSE + 3] = 1.0  # padding columns stay finite: a = b = d = 1, C = 0, w = 0

    def __call__(self, which: int, inputs: _Inputs, poses: np.ndarray, pairs: _PairSet) -> np.ndarray:
        """Outputs (P, width) of function ``which`` (0 value, 1 exact, 2 Gauss–Newton) at ``pairs``."""
        n = pairs.size
        if n == 0:
            return self.out[which][:0]
        self.consts[0][:] = inputs.offsets
        self.stage[:n, :NPOSE] = poses[pairs.sample]
        self.stage[:n, NPOSE:] = inputs.slots[pairs.row]
        return self.run(which, n)


def _per_sample(nm1: int, parts: list[tuple[_PairSet, np.ndarray]], width: int) -> np.ndarray:
    """Sums per sample (NM + 1, width) of per-pair rows (one bincount over the flattened entries)."""
    parts = [(ps, rows) for ps, rows in parts if ps.size]
    if not parts:
        return np.zeros((nm1, width))
    j = np.concatenate([ps.sample for ps, _ in parts])
    rows = np.concatenate([r.reshape(-1, width) for _, r in parts])
    flat = (j[:, None] * width + np.arange(width)).reshape(-1)
    return np.bincount(flat, weights=rows.reshape(-1), minlength=nm1 * width).reshape(nm1, width)


class _Workspace:
    """One thread's memory: buffers of the compiled functions and a QP solver instance."""

    def __init__(self, prob: StageProblem) -> None:
        fs = prob.functions
        key = prob.key
        self.roll = _Call(fs.roll)
        self.linearise = _Call(fs.linearise)
        nm1 = key.steps * key.substeps + 1
        self.pairs = tuple(
            _PairCall((fs.pair_value[i], fs.pair_exact[i], fs.pair_gn[i]), key.n_points, nm1 * count)
            for i, count in enumerate((key.n_ellipse, key.n_rect))
        )
        self.psd = _BlockCall((fs.psd,), nm1)
        self.road: _RoadCall | None = None
        if fs.road_sample is not None and fs.road_stage is not None and fs.road_pose is not None:
            self.road = _RoadCall(fs.road_sample, fs.road_stage, fs.road_pose, key, fs.road_near)
        self.qp = _CondensedQP(prob.key, prob.qp_solver)

    def clip(self, h: np.ndarray) -> np.ndarray:
        """(n, 16) symmetric 4 x 4 blocks with their negative eigenvalues set to 0 (compiled Jacobi)."""
        self.psd.stage[: h.shape[0]] = h
        return self.psd.run(0, h.shape[0])


ROAD_FAR = -1e3
"""The value a drivable-area row is given where it is certainly below ``-ROAD_MARGIN`` (not evaluated)."""


class _RoadCall:
    """The drivable-area rows (:func:`planner.solvers.stage_kernel.road_block_functions`) at the samples and
    stages near the road's edge only: far from every boundary segment a row is certainly below
    ``-ROAD_MARGIN`` (it never enters the QP, and adds nothing to the violation).

    With ``near`` functions (fewer segment slots, :data:`planner.solvers.stage_kernel.ROAD_NEAR_SLOTS`), a
    few samples (or stages) at a time are evaluated with only the segments within
    :func:`planner.model.drivable.segment_reach` (with the margin ``ROAD_MARGIN``) of their disc centres:
    leaving the others out lowers a row by under ``smoothing * exp(-NEAR_FAR)`` where it is above
    ``-ROAD_MARGIN`` (:data:`planner.model.drivable.NEAR_FAR`), and keeps the others below it; where more
    segments are in reach, with all of them."""

    def __init__(self, sample: ca.Function, stage: ca.Function, pose: ca.Function, key: ProblemKey,
                 near: tuple[ca.Function, ...] = ()) -> None:
        n, m = key.steps, key.substeps
        self.k, self.m, self.n = key.n_discs, m, n
        self.ns = key.n_segments
        block = np.zeros(sample.size1_in(1))
        self.block = block
        self.glob = np.zeros(NGLOB)
        self.sample = _BlockCall((sample,), n * m + 1, (block,))
        self.stage = _BlockCall((stage,), n, (self.glob, block))
        self.pose = _BlockCall((pose,), 1, (block,))
        self.near: tuple[_BlockCall, _BlockCall] | None = None
        if near:
            self.near_block = np.zeros(near[0].size1_in(1))
            self.near_slots = (self.near_block.size - 2 - self.k) // SEGMENT_FIELDS
            self.near = (_BlockCall((near[0],), 1, (self.near_block,)),
                         _BlockCall((near[1],), 1, (self.glob, self.near_block)))

    def _geometry(self, drivable: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The switched-on slots (S', 5), their boxes grown by the reach (4, S'), the disc offsets."""
        k = self.k
        slots = drivable[2 + k:].reshape(self.ns, SEGMENT_FIELDS)
        slots = slots[slots[:, 4] > 0.0]
        reach = segment_reach(float(drivable[0]), float(drivable[1]), slots.shape[0], ROAD_MARGIN)
        boxes = np.stack([np.minimum(slots[:, 0], slots[:, 2]) - reach, np.maximum(slots[:, 0], slots[:, 2]) + reach,
                          np.minimum(slots[:, 1], slots[:, 3]) - reach, np.maximum(slots[:, 1], slots[:, 3]) + reach])
        return slots, boxes, drivable[2: 2 + k]

    def _near(self, geo: tuple[np.ndarray, np.ndarray, np.ndarray], poses: np.ndarray) -> np.ndarray:
        """(G, S') the segments in reach of the disc centres of each group of poses (G, P, >= 3)."""
        slots, boxes, offsets = geo
        c, sn = np.cos(poses[..., 2]), np.sin(poses[..., 2])
        cx = (poses[..., 0, None] + offsets * c[..., None]).reshape(poses.shape[0], -1)
        cy = (poses[..., 1, None] + offsets * sn[..., None]).reshape(poses.shape[0], -1)
        return np.asarray((cx.min(axis=1)[:, None] <= boxes[1]) & (cx.max(axis=1)[:, None] >= boxes[0])
                          & (cy.min(axis=1)[:, None] <= boxes[3]) & (cy.max(axis=1)[:, None] >= boxes[2]))

    def _fill(self, drivable: np.ndarray, slots: np.ndarray, hit: np.ndarray) -> bool:
        """Fill the near block with the segments ``hit`` (S',) of ``slots``; False when they do not fit."""
        idx = np.flatnonzero(hit)
        if idx.size > self.near_slots:
            return False
        head = 2 + self.k
        self.near_block[:head] = drivable[:head]
        out = self.near_block[head:].reshape(self.near_slots, SEGMENT_FIELDS)
        out[: idx.size] = slots[idx]
        pad = slots[idx[0], :4] if idx.size else slots[0, :4] if slots.shape[0] else np.zeros(4)
        out[idx.size:, :4] = (pad[0], pad[1], pad[0] + 1.0, pad[1])
        out[idx.size:, 4] = 0.0
        return True

    @staticmethod
    def _groups(idx: np.ndarray, width: int) -> np.ndarray:
        """``idx`` in groups of ``width`` (G, width), the last padded with its last entry."""
        g = -(-idx.size // width)
        return np.concatenate([idx, np.full(g * width - idx.size, idx[-1])]).reshape(g, width)

    def samples(self, inputs: _Inputs, poses: np.ndarray, near: np.ndarray) -> np.ndarray:
        """(NM + 1, K) rows at ``poses``: evaluated where ``near``, :data:`ROAD_FAR` elsewhere."""
        out = np.full((poses.shape[0], self.k), ROAD_FAR)
        idx = np.flatnonzero(near)
        if not idx.size:
            return out
        self.block[:] = inputs.drivable
        if self.near is None:
            self.sample.stage[: idx.size] = poses[idx]
            out[idx] = self.sample.run(0, idx.size)
            return out
        geo = self._geometry(inputs.drivable)
        call = self.near[0]
        groups = self._groups(idx, call.width)
        hits = self._near(geo, poses[groups])
        for part, hit in zip(groups, hits, strict=True):
            use = call if self._fill(inputs.drivable, geo[0], hit) else self.sample
            use.stage[: part.size] = poses[part]
            out[part] = use.run(0, part.size)
        return out

    def jacobians(self, inputs: _Inputs, pt: _Point) -> tuple[np.ndarray, np.ndarray]:
        """``JR`` (N, M K, 7) and ``JRN`` (K, 4) of :class:`_Lin`, zero at stages with no row above
        ``-ROAD_MARGIN`` (their rows are not passed to the QP)."""
        n, m, k = self.n, self.m, self.k
        assert pt.road is not None
        live = pt.road > -ROAD_MARGIN
        live[0] = False  # the fixed start
        jr = np.zeros((n, m * k, NZ))
        jrn = np.zeros((k, NPOSE))
        self.block[:] = inputs.drivable
        stages = np.flatnonzero(live[:-1].reshape(n, m * k).any(axis=1))
        if stages.size:
            self.glob[:] = inputs.glob
            if self.near is None or pt.poses is None:
                self._stages(self.stage, pt, stages, jr)
            else:
                geo = self._geometry(inputs.drivable)
                call = self.near[1]
                groups = self._groups(stages, call.width)
                sub = pt.poses[groups[..., None] * m + np.arange(m)]  # (G, width, M, 4): the sub-step starts
                hits = self._near(geo, sub.reshape(groups.shape[0], -1, NPOSE))
                for part, hit in zip(groups, hits, strict=True):
                    use = call if self._fill(inputs.drivable, geo[0], hit) else self.stage
                    self._stages(use, pt, part, jr)
        if live[-1].any():
            self.pose.stage[0] = pt.X[n, :NPOSE]
            jrn[:] = self.pose.run(0, 1)[0, k:].reshape(NPOSE, k).T
        return jr, jrn

    def _stages(self, call: _BlockCall, pt: _Point, stages: np.ndarray, jr: np.ndarray) -> None:
        mk = self.m * self.k
        call.stage[: stages.size, :NX] = pt.X[stages]
        call.stage[: stages.size, NX:] = pt.U[stages]
        out = call.run(0, stages.size)
        jr[stages] = out[:, mk:].reshape(stages.size, NZ, mk).transpose(0, 2, 1)


@dataclass
class _Step:
    """A QP solution: control step (2N,), multipliers of the path rows (the layout of :class:`StageWarm`)
    and of the control bounds (2N,), and the model's value ``g^T d + d^T H d / 2`` (no LM term)."""

    du: np.ndarray
    lam_rows: np.ndarray
    lam_u: np.ndarray
    ok: bool
    quad: float


@dataclass
class _Lin:
    """Per-stage derivative data at an iterate (shapes for N stages, M sub-steps, 7 = nx + nu):
    ``A`` (N, 5, 7), ``H1`` (N, 7, 7) and ``g1`` (N, 7) the Gauss–Newton Hessian and gradient of J1
    per stage, ``HN`` (4, 4) and ``gN`` (4,) of the terminal sample, ``JL`` (N, M, 7) the lateral rows;
    ``JR`` (N, M K, 7) the drivable-area rows at the sub-step starts (sample-major, disc inner) and
    ``JRN`` (K, 4) those at ``x_N`` in its pose (``None`` without a drivable area)."""

    A: np.ndarray
    H1: np.ndarray
    g1: np.ndarray
    HN: np.ndarray
    gN: np.ndarray
    JL: np.ndarray
    JR: np.ndarray | None = None
    JRN: np.ndarray | None = None


class _Call:
    """A CasADi function evaluated through ``Function.buffer`` (no per-call argument conversion).

    Inputs and outputs are flat float64 arrays in CasADi's column-major order of the nonzeros.
    """

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self.buf, self.trigger = f.buffer()
        self.args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]  # (stub != runtime)
        for i, r in enumerate(self.res):
            self.buf.set_res(i, memoryview(r))  # type: ignore[call-arg, arg-type]

    def __call__(self, *args: np.ndarray | float | None) -> list[np.ndarray]:
        for i, a in enumerate(args):
            if a is not None:
                self.args[i][:] = np.asarray(a, dtype=float).reshape(-1)
        self.trigger()
        return self.res

    def succeeded(self) -> bool:
        """Whether the last evaluation succeeded (a QP solver's ``success`` flag, else the return code)."""
        stats = dict(self.buf.stats())
        return bool(stats.get("success", int(self.buf.ret()) == 0))

    def return_status(self) -> str:
        return str(dict(self.buf.stats()).get("return_status", ""))


class StageProblem:
    """The stage-structured local solver for one structure ``key`` (build once, reuse).

    ``kernel``: "auto" evaluates the stage functions as compiled C when a compiler is available,
    "sx" with CasADi's SX machine (same numbers); ``kernel_cache`` the cache root
    (``PlannerOptions.kernel_cache``).  ``hessian``: "pose" (default) or "gn", see the module
    docstring.  ``curvature_correction`` (off by default): at level 1, scale the model's curvature
    along the last step down to what the change of the exact gradient shows
    (:meth:`_CondensedQP.secant`); it cuts the iterations where the convexified model crawls (the
    warm re-solve of scenario 1 after a 1 m move: 54 -> 10) but, measured on every seed of the paper
    and stress scenarios, it also changes which local minimum some seeds reach, worse on 15-22 of
    155 seeds, so it is not the default.  ``tail_correction`` (on by default): the same correction,
    but only along a full step that decreased the merit more than the model predicted, from a QP
    whose warm-started active set needed at most :data:`TAIL_QP_ITERATIONS` DAQP iterations (the
    active set has settled, the model over-estimates the curvature: the tail converges linearly, at
    the ratio of the model's curvature to the true one).  The early, large steps keep the plain
    model, so which minimum a seed reaches changes little: measured on every seed of the paper and
    stress scenarios (155 solves) it cut the iterations by 20 % (3967 -> 3171), 8 seeds ended
    worse and 7 better, and the plans' J1* (``bench/global_check.py --stored``) did not change.
    ``second_order_correction`` (on by default; level 2 always corrects): at level 1 too, a full step
    that breaks lateral rows is corrected to second order before it is halved (without it, solves on
    the dry stress scenarios crawl at half steps for tens of iterations: the full step keeps leaving
    the lateral rows' linearisation).  Both corrections and :data:`RATIO_LOW` = 0.25 (was 0.1),
    against neither, on every seed of the paper and stress scenarios: 3967 -> 2747 iterations, 9
    seeds worse (6 of them by less than 0.002 in a J1 about 0) and 11 better, the plans' J1*
    (``bench/global_check.py --stored``) unchanged; CPU time of all seeds' solves 0.6-0.9 times,
    except the icy ``icy_choice`` (about 1.06: many lateral rows bind, the correction's extra QP
    costs more than it saves).
    ``trust_region`` (the levels whose every solve uses it; none by default): the box trust region
    of the module docstring, which a level 2 that does not converge without it gets in a second
    attempt from the same start (:meth:`level2`).  At level 2 with the log row of :func:`j1_row`, on
    the level 2 of every paper and stress plan: with the box always, 168 SQP iterations, the same J2
    within 0.2 % except slalom's, 1 % above IPOPT's (a non-convex level 2: another local minimum);
    without it, 218 with slalom capped at 80 (it then needs the box: 19-47 more).  But with the box
    always, scenes with a pedestrian group beside a wall or a speck of an obstacle capped or failed
    at level 2 where without it they converge in 14-40 (``tests/data/red_vip_child.json``,
    ``red_tiny_obstacle.json``).  At level 1 it cost 16 % more iterations on every seed.
    Several threads may solve at once: each takes its own workspace (function buffers and QP solver)
    from a pool.
    """

    def __init__(self, key: ProblemKey, *, kernel: str = "auto", hessian: str = HESSIAN,
                 kernel_cache: str | None = None, qp: str = QP_SOLVER, curvature_correction: bool = False,
                 tail_correction: bool = True, second_order_correction: bool = True,
                 trust_region: tuple[int, ...] = ()) -> None:
        if hessian not in ("gn", "pose"):
            raise ValueError(f"hessian must be 'gn' or 'pose', not {hessian!r}")
        if qp != "daqp":
            raise ValueError(f"qp must be 'daqp', not {qp!r}")
        self.qp_solver = qp
        self.curvature_correction = curvature_correction
        self.tail_correction = tail_correction
        self.second_order_correction = second_order_correction
        self.trust_region = trust_region
        self.key = key
        self.hessian = hessian
        self.functions: StageFunctions = stage_functions(key, kernel, kernel_cache)
        self.kernel = "c" if self.functions.compiled else "sx"
        n, m = key.steps, key.substeps
        self.n_u = NU * n
        self.n_lat = n * m
        self.n_road = key.n_drivable * n * m  # drivable area (K per sample 1..NM)
        self.n_rows = self.n_lat + n + self.n_road + 1  # lateral (NM), speed (N), road (K NM), J1 (1)
        self._idle: list[_Workspace] = []
        self._lock = threading.Lock()
        self._idle.append(_Workspace(self))

    @contextmanager
    def _checkout(self) -> Iterator[_Workspace]:
        with self._lock:
            ws = self._idle.pop() if self._idle else None
        if ws is None:
            ws = _Workspace(self)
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
        return self._solve(data, controls0, 1, math.inf, max_iter, deadline, warm, correct=correct)

    def level2(self, data: StageData, controls0: np.ndarray, j1_bound: float, *, max_iter: int = 100,
               deadline: float | None = None, warm: StageWarm | None = None) -> StageSolution:
        """Minimise ``s2 J2 + r s_a J_a`` subject to ``J1 <= j1_bound`` (OCP_2, eqs. (15)–(16)).

        Where the solve does not converge (stopped at ``max_iter``, or failed) without the box trust
        region, it is solved again from the same start with it (up to ``max_iter`` more iterations);
        the better of the two is returned, with both attempts' iterations.  (Switching the box on
        where a full step lands far above the bound does not tell the two kinds apart: slalom's steps
        land at 1e6 times the bound, and so do those of ``red_tiny_obstacle.json``, which the box
        stops.)"""
        if not (j1_bound > 0 and math.isfinite(j1_bound)):
            raise ValueError(f"j1_bound must be positive and finite, not {j1_bound}")
        first = self._solve(data, controls0, 2, j1_bound, max_iter, deadline, warm)
        if first.status in ("optimal", "acceptable") or first.trust_region or max_iter < RETRY_MIN_ITER:
            return first  # a short solve (a follow step's few iterations) is not retried: its cap is the point
        again = self._solve(data, controls0, 2, j1_bound, max_iter, deadline, warm, trust=True)
        keeps = [s.J1 <= j1_bound * (1.0 + 1e-6) for s in (first, again)]
        better = again if (STATUS_ORDER[again.status] < STATUS_ORDER[first.status] or keeps[1] > keeps[0] or (
            again.status == first.status and keeps[1] == keeps[0] and again.J2 <= first.J2)) else first
        if better is again:
            message = f"{again.message} (with the trust region, after {first.iterations} without: {first.message})"
        else:
            message = f"{first.message} (with the trust region: {again.message})"
        return replace(better, iterations=first.iterations + again.iterations,
                       seconds=first.seconds + again.seconds, message=message)

    def step(self, data: StageData, warm: StageWarm, level: int, j1_bound: float = math.inf) -> StageSolution:
        """One real-time iteration (one Gauss–Newton QP and its line search) from ``warm``.

        ``data`` may differ from the data ``warm`` was computed on (a moved obstacle): the warm
        controls are re-simulated from ``data.x0``.  Level 2 needs ``j1_bound``.
        """
        if level == 2 and not (j1_bound > 0 and math.isfinite(j1_bound)):
            raise ValueError(f"level 2 needs a positive, finite j1_bound, not {j1_bound}")
        return self._solve(data, warm.controls, level, j1_bound, 1, None, warm, real_time=True)

    def evaluate(self, data: StageData, controls: np.ndarray) -> StageEvaluation:
        """The roll-out of ``controls`` (N, 2) with J1 of eq. (12) on this problem's quadrature and
        the largest violation of the lateral limit [m/s^2] at the sub-step ends."""
        inputs = self._inputs(data)
        with self._checkout() as ws:
            pt = self._point(ws, data, inputs, np.asarray(controls, dtype=float), 1, math.inf)
        return _evaluation(pt, data)

    def profile_iteration(self, data: StageData, controls: np.ndarray, runs: int = 7) -> dict[str, float]:
        """Median wall time [ms] of the parts of one level-1 iteration at ``controls`` (N, 2): the
        roll-out with the sample costs (``value``), the stage derivatives (``derivative``), the
        condensing (``setup``) and one QP solve, cold (``qp``) and warm-started with the working set
        of that solve (``qp_warm``, as near convergence); ``pairs`` the (sample, slot) pairs evaluated
        there, ``all_pairs`` samples x slots.  For the benchmark."""
        inputs = self._inputs(data)
        parts: dict[str, list[float]] = {"value": [], "derivative": [], "setup": [], "qp": [], "qp_warm": []}
        dscale = 1.0 / (0.5 * (data.u_upper - data.u_lower)) ** 2
        with self._checkout() as ws, _single_threaded_blas():
            for _ in range(runs):
                t0 = time.perf_counter()
                pt = self._point(ws, data, inputs, np.asarray(controls, dtype=float), 1, math.inf)
                t1 = time.perf_counter()
                lin = self._linearise(ws, inputs, pt)
                t2 = time.perf_counter()
                ws.qp.setup(lin, pt, data, 1, math.inf, self._control_weights(data, 1), 0.0)
                t3 = time.perf_counter()
                cold = ws.qp.solve(1e-6, dscale, relax=False)
                t4 = time.perf_counter()
                ws.qp.solve(1e-6, dscale, False, cold.lam_u, cold.lam_rows)  # the working set known
                t5 = time.perf_counter()
                for name, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                    parts[name].append(1e3 * dt)
        out = {name: float(np.median(v)) for name, v in parts.items()}
        out["pairs"] = float(sum(ps.size for ps in pt.pairs))
        out["all_pairs"] = float(inputs.nm1 * self.key.n_slots)
        return out

    # ------------------------------------------------------------------ evaluation
    def _inputs(self, data: StageData) -> _Inputs:
        """The evaluation's form of ``data``; the last one is kept (a solver re-solves, and a real-time
        step runs, on the same data object many times; 60-300 us to build)."""
        if data.key != self.key:
            raise ValueError(f"data of {data.key} on a problem of {self.key}")
        last: tuple[weakref.ref[StageData], _Inputs] | None = getattr(self, "_last_inputs", None)
        if last is not None and last[0]() is data:
            return last[1]
        inputs = _Inputs(data)
        self._last_inputs = (weakref.ref(data), inputs)
        return inputs

    def _objective(self, data: StageData, level: int, J1: float, U: np.ndarray) -> float:
        h, r = data.dt, data.regularisation
        steer = h * float(np.sum(U[:, 1] ** 2))
        acc = h * float(np.sum(U[:, 0] ** 2))
        if level == 1:
            return data.j1_scale * J1 + r * (data.j2_scale * steer + data.accel_scale * acc)
        return data.j2_scale * steer + r * data.accel_scale * acc

    def _control_weights(self, data: StageData, level: int) -> np.ndarray:
        """(2,) weights (a, delta_s) of ``sum_k h (w_a a_k^2 + w_s delta_k^2)`` in the objective."""
        r = data.regularisation
        if level == 1:
            return np.array([r * data.accel_scale * data.dt, r * data.j2_scale * data.dt])
        return np.array([r * data.accel_scale * data.dt, data.j2_scale * data.dt])

    def _point(self, ws: _Workspace, data: StageData, inputs: _Inputs, U: np.ndarray,
               level: int, bound: float) -> _Point:
        """The roll-out of ``U`` with the sample costs of the pairs that can contribute there."""
        n, m = self.key.steps, self.key.substeps
        xs, poses, lat = ws.roll(data.x0, U, inputs.glob)
        X = xs.reshape(n + 1, NX).copy()
        P = poses.reshape(-1, NPOSE).copy()
        latm = lat.reshape(n, m).copy()
        pairs = inputs.pairs(P)
        c = np.zeros(inputs.nm1)
        for call, ps in zip(ws.pairs, pairs, strict=True):
            if ps.size:
                c += np.bincount(ps.sample, weights=call(0, inputs, P, ps)[:, 0], minlength=inputs.nm1)
        j1 = float(np.sum(c))
        f = self._objective(data, level, j1, U)
        viol = float(np.sum(np.maximum(np.abs(latm) - data.lateral_limit, 0.0)))
        viol += float(np.sum(np.maximum(-X[1:, 3], 0.0)))
        road = None
        if ws.road is not None:
            # the drivable-area rows at the samples near the road's edge (the others are below
            # -ROAD_MARGIN: they bind nowhere and are kept as ROAD_FAR); sample 0 is the fixed start
            road = ws.road.samples(inputs, P, inputs.near_road(P))
            viol += float(np.sum(np.maximum(road[1:], 0.0)))
        if level == 2:
            viol += max(j1_row(j1, bound, data)[0], 0.0)
        return _Point(U.copy(), X, c, latm, j1, f, viol, P, pairs, road)

    # ------------------------------------------------------------------ the method
    def _linearise(self, ws: _Workspace, inputs: _Inputs, pt: _Point) -> _Lin:
        """The compiled stage Jacobians and the pair derivatives at ``pt``'s pairs, per stage."""
        n, m = self.key.steps, self.key.substeps
        nm1 = n * m + 1
        assert pt.poses is not None
        which = 2 if self.hessian == "gn" else 1
        parts = [(ps, call(which, inputs, pt.poses, ps)) for call, ps in zip(ws.pairs, pt.pairs, strict=True)]
        total = _per_sample(nm1, parts, 1 + NPOSE + NPOSE * NPOSE)
        if which == 1:
            live = np.flatnonzero(np.bincount(np.concatenate([ps.sample for ps in pt.pairs]), minlength=nm1))
            total[live, 1 + NPOSE:] = ws.clip(total[live, 1 + NPOSE:])
        a_m, h_m, q_m, jlat = ws.linearise(pt.X, pt.U, inputs.glob, total[:-1, 1: 1 + NPOSE], total[:-1, 1 + NPOSE:])
        A = a_m.reshape(n, NZ, NX).transpose(0, 2, 1).copy()
        H1 = h_m.reshape(n, NZ, NZ).transpose(0, 2, 1).copy()
        g1 = q_m.reshape(n, NZ).copy()
        JL = jlat.reshape(n, NZ, m).transpose(0, 2, 1).copy()
        JR = JRN = None
        if ws.road is not None and pt.road is not None:
            JR, JRN = ws.road.jacobians(inputs, pt)
        return _Lin(A, H1, g1, total[-1, 1 + NPOSE:].reshape(NPOSE, NPOSE).copy(), total[-1, 1: 1 + NPOSE].copy(), JL,
                    JR, JRN)

    def _solve(self, data: StageData, controls0: np.ndarray, level: int, bound: float, max_iter: int,
               deadline: float | None, warm: StageWarm | None, real_time: bool = False,
               correct: bool = False, trust: bool = False) -> StageSolution:
        t0 = time.perf_counter()
        n = self.key.steps
        U0 = np.clip(np.asarray(controls0, dtype=float).reshape(n, NU), data.u_lower, data.u_upper)
        inputs = self._inputs(data)
        usable = warm is not None and warm.key == self.key and warm.level == level
        mu = warm.mu if usable and warm is not None else MU_INIT
        nu = warm.nu if usable and warm is not None else (1.0 if level == 1 else NU_LEVEL2)
        lam_rows = warm.lam_rows.copy() if usable and warm is not None else np.zeros(self.n_rows)
        lam_u = warm.lam_u.copy() if usable and warm is not None else np.zeros(self.n_u)
        scale_u = 0.5 * (data.u_upper - data.u_lower)
        scale_u = np.where(scale_u > 0, scale_u, 1.0)
        dscale = 1.0 / scale_u**2  # LM metric: steps measured in half control ranges
        wu = self._control_weights(data, level)
        history: list[float] = []
        status: Status = "best_effort"
        message = ""
        it = 0
        kkt = math.inf
        last: tuple[np.ndarray, np.ndarray] | None = None  # the last step and the gradient before it
        # the trust region (levels in self.trust_region): |d_i| <= radius half control ranges
        radius = math.inf
        box_unit = np.tile(scale_u, n)
        with self._checkout() as ws, _single_threaded_blas():
            ws.qp.settled = False  # (no row screening before this solve's QPs have settled)
            ws.qp.box = None
            pt = self._point(ws, data, inputs, U0, level, bound)
            history.append(pt.merit(nu))
            while True:
                if it >= max_iter:
                    message = f"iteration limit ({max_iter}) reached"
                    break
                if deadline is not None and time.perf_counter() > deadline:
                    message = f"deadline reached after {it} iterations"
                    break
                lin = self._linearise(ws, inputs, pt)
                ws.qp.setup(lin, pt, data, level, bound, wu, float(lam_rows[-1]))
                if last is not None:
                    ws.qp.secant(last[0], ws.qp.lagrangian_gradient(float(lam_rows[-1])) - last[1])
                ws.qp.box = radius * box_unit if math.isfinite(radius) else None
                step: _Step | None = None
                for _ in range(6):  # LM: grow mu until the QP solves
                    step = ws.qp.solve(mu, dscale, False, lam_u, lam_rows)
                    if not step.ok:
                        step = ws.qp.solve(mu, dscale, True, lam_u, lam_rows)
                    if step.ok:
                        break
                    mu = min(mu * 100.0, MU_MAX)
                if step is None or not step.ok:
                    message = f"QP failed after {it} iterations"
                    break
                it += 1
                d = step.du
                lam_rows, lam_u = step.lam_rows, step.lam_u
                nu = max(nu, 1.1 * float(np.max(np.abs(lam_rows), initial=0.0)) + 1e-6)
                quad = step.quad
                pred = -quad + nu * pt.viol  # the QP's linearisation has no violation
                fscale = 1.0 + abs(pt.f)
                kkt = max(-quad / fscale, pt.viol)
                d_norm = float(np.max(np.abs(d) / box_unit, initial=0.0))
                boxed = d_norm >= TR_BINDING * radius  # the trust region cut the step: not a certificate
                if boxed:
                    kkt = max(kkt, ACC_PRED * 10.0)
                if pt.viol <= TOL_VIOL and -quad <= TOL_PRED * fscale and not real_time and not boxed:
                    it -= 1  # this QP only certified the point
                    status, message = "optimal", f"converged in {it} iterations"
                    break
                # line search on phi = f + nu * viol
                phi0 = pt.merit(nu)
                dphi = quad - nu * pt.viol
                alpha = 1.0
                accepted = None
                for _ in range(MAX_BACKTRACK):
                    trial = self._point(ws, data, inputs, np.clip(pt.U + alpha * d.reshape(n, NU),
                                                                 data.u_lower, data.u_upper), level, bound)
                    if trial.merit(nu) <= phi0 + ARMIJO * alpha * min(dphi, 0.0) or \
                            (trial.merit(nu) < phi0 and alpha < 1.0):
                        accepted = trial
                        break
                    if alpha == 1.0 and (level == 2 or self.second_order_correction) and trial.viol > pt.viol:
                        # the full step broke path rows the QP had linearised (the Maratos effect:
                        # level 2 slides along the J1 row (16) = bound, level 1 along the lateral
                        # rows): the same QP with the rows shifted by their second-order error at the
                        # trial point, one more QP solve
                        soc = ws.qp.corrected(trial, d, bound, mu, dscale, lam_u, lam_rows)
                        if soc is not None:
                            t2 = self._point(ws, data, inputs, np.clip(pt.U + soc.reshape(n, NU), data.u_lower,
                                                                       data.u_upper), level, bound)
                            if t2.merit(nu) <= phi0 + ARMIJO * min(dphi, 0.0):
                                accepted = t2
                                break
                    alpha *= 0.5
                trusting = trust or level in self.trust_region
                if accepted is None:
                    if pt.viol <= ACC_VIOL and -quad <= ACC_PRED * fscale and not boxed:
                        status, message = "acceptable", f"no further decrease after {it} iterations"
                        break
                    if trusting and d_norm > TR_MIN:
                        radius = 0.25 * d_norm
                        continue
                    mu = min(mu * 16.0, MU_MAX)
                    if mu >= MU_MAX:
                        message = f"line search failed after {it} iterations"
                        break
                    continue
                ared = phi0 - accepted.merit(nu)
                ratio = ared / pred if pred > 0 else 0.0
                if trusting:
                    # the radius follows the line search: where it had to cut the step, the next step
                    # is no longer than the accepted one; a full step that the region cut and the
                    # model predicted well grows it by TR_GROW
                    if alpha < 1.0:
                        radius = max(alpha * d_norm, TR_MIN)
                    elif boxed and ratio > 0.5:
                        radius = TR_GROW * radius
                    if radius >= TR_MAX:
                        radius = math.inf
                if alpha == 1.0 and ratio > 0.5:
                    mu = max(mu / 4.0, MU_MIN)
                elif (alpha < 0.5 or ratio < RATIO_LOW) and not trusting:
                    mu = min(mu * 4.0, MU_MAX)
                if (level == 1 and correct) or (self.tail_correction and alpha == 1.0 and ratio > 1.0
                                                and ws.qp.daqp_iterations <= TAIL_QP_ITERATIONS):
                    last = ((accepted.U - pt.U).reshape(-1), ws.qp.lagrangian_gradient(float(lam_rows[-1])))
                else:
                    last = None
                pt = accepted
                history.append(pt.merit(nu))
                if real_time:
                    status, message = "best_effort", "one real-time iteration"
                    break
                tiny = -quad <= max(FINAL_PRED * fscale, FINAL_REL * abs(pt.f))
                if alpha == 1.0 and 0.5 <= ratio <= 2.0 and tiny and pt.viol <= TOL_VIOL and not boxed:
                    # a full step the model predicted well and that was already tiny: the next one
                    # (superlinear tail) would only certify the point, so save its QP
                    kkt = max(-quad / fscale, pt.viol)
                    status, message = "optimal", f"converged in {it} iterations"
                    break
                j1_part = data.j1_scale * pt.J1  # (level 1: the objective's J1 term)
                if level == 1 and (alpha < 1.0 or ratio < RATIO_LOW) and -quad <= STALL_PRED * j1_part \
                        and pt.viol <= TOL_VIOL and not boxed:
                    kkt = max(-quad / fscale, pt.viol)
                    status = "optimal"
                    message = (f"converged in {it} iterations (predicted decrease {-quad / j1_part:.1e} of J1, "
                               "below what the model resolves)")
                    break
        if status == "best_effort" and not real_time and pt.viol <= ACC_VIOL and kkt <= ACC_PRED:
            status = "acceptable"
        if pt.viol > ACC_VIOL and status != "optimal":
            status = "failed" if pt.viol > 1e-2 else status
            message += f"; path rows violated by {pt.viol:.3g}"
        warm_out = StageWarm(self.key, level, pt.U.copy(), lam_rows, lam_u, mu, nu)
        return StageSolution(
            status=status, message=message, controls=pt.U.copy(), states=pt.X.copy(), J1=pt.J1,
            J2=data.dt * float(np.sum(pt.U[:, 1] ** 2)), iterations=it, seconds=time.perf_counter() - t0,
            warm=warm_out, kkt=kkt, merit=pt.merit(nu), history=history, evaluation=_evaluation(pt, data),
            trust_region=trust or level in self.trust_region,
        )


def _evaluation(pt: _Point, data: StageData) -> StageEvaluation:
    """The :class:`StageEvaluation` of an iterate (its roll-out, J1 and path rows do not depend on the
    level or the J1 bound it was evaluated for)."""
    excess = float(np.max(np.abs(pt.lat) - data.lateral_limit, initial=0.0))
    road = -math.inf if pt.road is None else float(np.max(pt.road[1:], initial=-math.inf))
    return StageEvaluation(pt.X, pt.J1, max(excess, 0.0), pt.poses, road)


# --------------------------------------------------------------------------- the QP of one iteration

_BIG = 1e30  # DAQP's infinity
_DAQP_ACTIVE, _DAQP_LOWER = 1, 2  # DAQP's working-set flags (its "sense" bits)
DAQP_PRIMAL_TOL = 1e-9  # DAQP's primal tolerance on the normalised rows (an omitted row violated by more is added)
# DAQP's iteration cap: a sound QP of ours takes up to about 1 100 iterations from a cold start
# (crossing_groups, 161 rows), but a degenerate one can cycle to DAQP's default cap of 10 000
# (155 ms a call: a follow step of crossing_groups took 700 ms in four such calls); past the
# cap the step is refused and the line search's Levenberg-Marquardt term grows, as for any failed QP
DAQP_ITER_LIMIT = 2000
SCREEN_SETTLED = 3  # row screening after a QP solve of at most this many DAQP iterations (the active set settled)
SCREEN_SLACK = 0.05  # rows this close to a bound at d = 0 (normalised units) are passed from the start


def _relaxed(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of an inconsistent linearisation relaxed to ask only half of each violation to go."""
    return np.minimum(lo, np.where(lo > 0, 0.5 * lo, lo)), np.maximum(hi, np.where(hi < 0, 0.5 * hi, hi))


# J1 below this share of 1 / j1_scale (the objective's J1 scale) counts as this much in the log row
# of eq. (16)
# (far above the pruned pairs' < 1e-30 a sample, so the log's slope is still the sum's own)
J1_LOG_FLOOR = 1e-20


def j1_row(j1: float, bound: float, data: StageData) -> tuple[float, float]:
    """The J1 bound of eq. (16), ``J1 <= bound``, as the row ``log(J1 / bound) <= 0`` (the same set):
    its value and the factor ``1 / J1`` that turns J1's derivatives into the row's.

    J1 is a sum of exponential bumps (eq. (3)'s ``exp(-(e/d)^4)`` per sample): linearised as it is,
    it has no slope where J1 is tiny and a wall where it is not, so that a step chosen on the linear
    row lands orders of magnitude above the bound (slalom's level 2 at the floor crawled for hundreds
    of iterations); its logarithm is the exponent's polynomial, which a linear model follows.  At
    ``J1 = bound`` the row and its slope are those of ``J1 / bound - 1``.  J1 is floored at
    :data:`J1_LOG_FLOOR` / ``j1_scale``."""
    j = max(j1, J1_LOG_FLOOR / data.j1_scale)
    return math.log(j / bound), 1.0 / j


def _speed_rows(pt: _Point, data: StageData) -> np.ndarray:
    """Stages k = 1..N whose ``v_k >= 0`` a control step can reach (v is linear in the accelerations)."""
    n = pt.U.shape[0]
    t_k = data.dt * np.arange(1, n + 1)
    return np.asarray(pt.X[1:, 3] - (data.u_upper[0] - data.u_lower[0]) * t_k <= 0.0)


# a drivable-area row whose g (about the disc's clearance to the road's edge, negated [m]) is above
# this can bind after one step and is passed to the QP; one that a step moves further makes the
# trial point's violation grow, so the line search backtracks and the next QP has the row
ROAD_MARGIN = 1.5


def _road_rows(lin: _Lin, pt: _Point, Gz: np.ndarray, GxN: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The drivable-area rows ``g <= 0`` of samples 1..NM that can bind (``g > -ROAD_MARGIN``):
    their condensed Jacobians (R, 2N), values (R,) and indices into the road block (sample-major)."""
    if lin.JR is None or lin.JRN is None or pt.road is None:
        return None
    vals = pt.road[1:].reshape(-1)
    sel = np.flatnonzero(vals > -ROAD_MARGIN)
    if sel.size == 0:
        return None
    k = lin.JRN.shape[0]
    n_stage = vals.size - k  # rows at the sub-step starts of the stages (sample 0's left out)
    J = np.empty((sel.size, Gz.shape[2]))
    inner = sel < n_stage
    if inner.any():
        full = sel[inner] + k  # index among the stage rows, sample 0 included
        per = lin.JR.shape[1]
        stage, row = np.divmod(full, per)
        J[inner] = np.einsum("rz,rzn->rn", lin.JR[stage, row], Gz[stage])
    if (~inner).any():
        J[~inner] = lin.JRN[sel[~inner] - n_stage] @ GxN[:NPOSE]
    return J, vals[sel], sel


class _CondensedQP:
    """The same QP condensed onto the 2N controls (``G_{k+1} = A^x_k G_k + A^u_k E_k``) and solved by
    DAQP, a dense dual active-set method, called directly (the ``daqp`` package).

    Only the rows that can bind are passed: the lateral rows when the limit is finite, the speed rows
    ``v_k >= 0`` that a step can reach, the J1 row at level 2; the others are infinite or zero rows
    and would only cost work.  The working set is warm-started from the multipliers of the previous
    QP (the previous iteration, or the :class:`StageWarm` of a previous solve): near convergence the
    active set no longer changes and DAQP needs one or two iterations; a warm start that DAQP rejects
    is retried cold.

    (Through ``casadi.conic`` the same DAQP costs about 1.7 ms more per call in argument conversion
    and checks, more than the solve itself near convergence.  qpOASES through CasADi, dense, reported
    failure on these QPs from the first iteration on.  CasADi's HPIPM interface on the
    multiple-shooting form of the same QP, with the accumulated-J1 state, solved the first QP but
    returned points violating its own bounds from the second on, at tens of ms a solve; condensing is
    also the cheaper choice at nx = 5, nu = 2, N = 36.)"""

    def __init__(self, key: ProblemKey, solver: str = "daqp") -> None:
        if solver != "daqp":
            raise ValueError(f"qp must be 'daqp', not {solver!r}")
        n, m = key.steps, key.substeps
        self.n, self.m = n, m
        self.n_u = NU * n
        self.n_road = key.n_drivable * n * m  # the drivable-area rows of samples 1..NM, K each
        self.n_rows = n * m + n + self.n_road + 1
        # the sensitivities dx_k/du (n + 1, 5, 2N) and dz_k/du of z_k = (x_k, u_k), reused by every setup
        self._gx = np.zeros((n + 1, NX, self.n_u))
        self._gz = np.zeros((n, NZ, self.n_u))
        self._gz[np.arange(n), NX, NU * np.arange(n)] = 1.0
        self._gz[np.arange(n), NX + 1, NU * np.arange(n) + 1] = 1.0
        # views of the recursion G_{k+1} = A^x_k G_k + A^u_k E_k: the columns of u_0..u_{k-1} at k and
        # k + 1, and G_{1..n} by stage and control block (its [k, :, k] are the blocks dx_{k+1}/du_k)
        self._gx_src = [self._gx[k, :, :NU * k] for k in range(n)]
        self._gx_dst = [self._gx[k + 1, :, :NU * k] for k in range(n)]
        self._gx_blocks = self._gx[1:].reshape(n, NX, n, NU)
        self._ar = np.arange(n)
        self.cold_solves = 0  # warm starts DAQP rejected (then solved cold); for tests and profiling
        self.screen = True  # row screening in the tail (:meth:`solve`); off: DAQP gets every row
        self.screen_rounds = 0  # re-solves with rows the screen had left out; for tests and profiling
        self.rows_passed = 0  # rows DAQP got in the last solve
        self.settled = False  # the last solve took at most SCREEN_SETTLED DAQP iterations (reset a solve)
        self.daqp_iterations = 0  # DAQP iterations of the last solve
        self.data: StageData | None = None  # the data of the last setup
        self.box: np.ndarray | None = None  # a trust region |d_i| <= box_i on the step (None: none)
        self.cj: np.ndarray | None = None  # the J1 row's gradient at the last setup (level 2; else None)
        self.j1_value = 0.0  # the J1 row's value (:func:`j1_row`) at the last setup's point (level 2)
        # DAQP's workspace, kept between calls: a QP with the Hessian, gradient and rows of the last
        # call and other bounds (a second-order correction, a relaxed retry) only updates its bounds
        # and starts from the working set DAQP ended with (its factorisation kept): on gap_chicane's
        # level 2, 0.045 against 0.165 ms a call, most of which is DAQP's set-up of H and the rows
        # (:meth:`_daqp`); 20 of its 74 calls
        self._model = daqp.Model()
        self._model.settings = {"primal_tol": DAQP_PRIMAL_TOL, "iter_limit": DAQP_ITER_LIMIT}
        self._model_key: tuple[Any, ...] | None = None  # what the workspace holds; None: nothing reusable
        self._model_sense: np.ndarray | None = None  # the working set it ended with
        self.reused = 0  # solves that only updated the kept workspace's bounds; for tests and profiling
        self._version = 0  # bumped whenever H or g change (setup, secant)

    def setup(self, lin: _Lin, pt: _Point, data: StageData, level: int, bound: float, wu: np.ndarray,
              lam_j1: float) -> None:
        """The condensed QP at ``pt``: ``min g^T d + d^T H d / 2`` s.t. ``lo <= C d <= hi`` (the rows
        that can bind, their indices into the layout [lateral NM; speed N; road; J1] in ``rows``) and
        ``lbx <= d <= ubx`` (the control bounds (13) shifted by the iterate)."""
        n, m, nu_ = self.n, self.m, self.n_u
        Gx, Gz = self._gx, self._gz
        ax = lin.A[:, :, :NX]
        self._gx_blocks[self._ar, :, self._ar, :] = lin.A[:, :, NX:]  # dx_{k+1}/du_k, all k at once
        for a, src, dst in zip(ax, self._gx_src, self._gx_dst, strict=True):
            # causal: x_{k+1} depends on u_0..u_k only, the other columns stay 0
            np.matmul(a, src, out=dst)
        Gz[:, :NX] = Gx[:n]
        g1 = np.einsum("kin,ki->n", Gz, lin.g1) + Gx[n, :NPOSE].T @ lin.gN
        W = np.matmul(lin.H1, Gz)
        H1 = Gz.reshape(n * NZ, nu_).T @ W.reshape(n * NZ, nu_) + Gx[n, :NPOSE].T @ lin.HN @ Gx[n, :NPOSE]
        ucol = pt.U.reshape(-1)
        wdiag = np.tile(wu, n)
        self.cj = None
        if level == 1:
            g = data.j1_scale * g1 + 2.0 * wdiag * ucol
            H = data.j1_scale * H1
            H.flat[:: nu_ + 1] += 2.0 * wdiag
        else:
            g = 2.0 * wdiag * ucol
            self.j1_value, j1_slope = j1_row(pt.J1, bound, data)
            cj = g1 * j1_slope
            self.cj = cj
            if not lam_j1 > 0.0 and float(cj @ cj) > 0.0:
                # no multiplier of the J1 row yet (a cold start): the least-squares one of the
                # Lagrangian's stationarity g + lam cj = 0, so that the first model has J1's curvature
                # (without it the first step of level 2 leaves J1's valley by orders of magnitude)
                lam_j1 = max(-float(g @ cj) / float(cj @ cj), 0.0)
            H = np.diag(2.0 * wdiag) + max(lam_j1, 0.0) * H1 * j1_slope
        blocks: list[np.ndarray] = []
        los: list[np.ndarray] = []
        his: list[np.ndarray] = []
        idx: list[np.ndarray] = []
        nlat = n * m
        if math.isfinite(data.lateral_limit):
            blocks.append(np.matmul(lin.JL, Gz).reshape(nlat, nu_))
            lat_v = pt.lat.reshape(-1)
            los.append(-data.lateral_limit - lat_v)
            his.append(data.lateral_limit - lat_v)
            idx.append(np.arange(nlat))
        reach = _speed_rows(pt, data)
        if reach.any():
            blocks.append(Gx[1:, 3][reach])
            los.append(-pt.X[1:, 3][reach])
            his.append(np.full(int(reach.sum()), np.inf))
            idx.append(nlat + np.flatnonzero(reach))
        road = _road_rows(lin, pt, Gz, Gx[n])
        if road is not None:
            blocks.append(road[0])
            los.append(np.full(road[0].shape[0], -np.inf))
            his.append(-road[1])
            idx.append(nlat + n + road[2])
        if level == 2:
            blocks.append(cj[None, :])
            los.append(np.array([-np.inf]))
            his.append(np.array([-self.j1_value]))
            idx.append(np.array([self.n_rows - 1]))
        if blocks:
            C = np.concatenate(blocks)
            lo, hi, rows = np.concatenate(los), np.concatenate(his), np.concatenate(idx)
        else:
            C, lo, hi, rows = np.zeros((0, nu_)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=int)
        rn = np.sqrt(np.einsum("ij,ij->i", C, C))
        self.rn = np.where(rn > 1e-12, rn, 1.0)  # rows normalised: the QP's tolerances act on distances
        self.Cn = C / self.rn[:, None]
        self.Hm, self.gv, self.C, self.lo, self.hi, self.rows = H, g, C, lo, hi, rows
        self.data = data
        self._version += 1
        self.r0 = self._row_values(pt, bound)
        self.lbx = np.tile(data.u_lower, n) - ucol
        self.ubx = np.tile(data.u_upper, n) - ucol

    def _row_values(self, pt: _Point, bound: float) -> np.ndarray:
        """The passed rows' values at ``pt`` (lateral acceleration, speed, drivable area, the J1 row
        of :func:`j1_row`)."""
        road = pt.road[1:].reshape(-1) if pt.road is not None else np.zeros(0)
        assert self.data is not None
        j1 = j1_row(pt.J1, bound, self.data)[0] if math.isfinite(bound) else 0.0
        full = np.concatenate([pt.lat.reshape(-1), pt.X[1:, 3], road, [j1]])
        return np.asarray(full[self.rows])

    def corrected(self, trial: _Point, d: np.ndarray, bound: float, mu: float, dscale: np.ndarray,
                  lam_u: np.ndarray, lam_rows: np.ndarray) -> np.ndarray | None:
        """Second-order correction of the step ``d`` whose end point ``trial`` violates rows: the QP
        with each row's bounds shifted by ``e = r(x + d) - r(x) - C d`` (its error beyond the
        linearisation), so that its step meets the rows to second order; ``None`` if it fails."""
        if self.rows.size == 0:
            return None
        e = self._row_values(trial, bound) - self.r0 - self.C @ d
        lo, hi = self.lo, self.hi
        self.lo, self.hi = lo - e, hi - e
        try:
            step = self.solve(mu, dscale, False, lam_u, lam_rows)
        finally:
            self.lo, self.hi = lo, hi
        return step.du if step.ok else None

    def lagrangian_gradient(self, lam_j1: float) -> np.ndarray:
        """The gradient of the objective, and at level 2 of ``lam_j1`` times the J1 row, at the last
        setup's point (the curvature corrections compare it across a step with one multiplier)."""
        if self.cj is None:
            return np.array(self.gv)
        return np.asarray(self.gv + max(lam_j1, 0.0) * self.cj)

    def secant(self, s: np.ndarray, y: np.ndarray) -> None:
        """Take out of the model the curvature along the last step ``s`` that the gradients do not
        show: with ``theta = s^T y / s^T B s`` (``y`` the change of the exact gradient over ``s``,
        ``B`` this model's Hessian) below 1, ``B <- B - (1 - theta) B s s^T B / s^T B s``, so that
        ``s^T B s`` becomes ``s^T y`` (at least ``THETA_MIN`` of it; B stays PSD)."""
        Bs = self.Hm @ s
        sbs = float(s @ Bs)
        if not sbs > 1e-300:
            return
        theta = max(float(s @ y) / sbs, THETA_MIN)
        if theta < 1.0:
            self.Hm = self.Hm - ((1.0 - theta) / sbs) * np.outer(Bs, Bs)
            self._version += 1

    def solve(self, mu: float, dscale: np.ndarray, relax: bool, lam_u: np.ndarray | None = None,
              lam_rows: np.ndarray | None = None) -> _Step:
        """The step with the LM term ``mu diag(dscale)``; ``relax`` asks only half of each violated
        row's violation to go; ``lam_u``/``lam_rows`` (full layouts) warm-start the working set.

        Row screening (once the active set has settled: the previous solve took at most
        :data:`SCREEN_SETTLED` DAQP iterations, and with a warm start): DAQP's set-up costs a
        triangular solve per row and its iterations a product per row, and in the tail of a solve
        few rows bind.  DAQP then gets only the rows active in the warm start and those within
        :data:`SCREEN_SLACK` (in the rows' normalised units) of a bound; the omitted rows are checked
        at DAQP's step, and those it violates by more than DAQP's own tolerance are added for
        another, warm-started, solve, until none is.  The answer is the solution of the full QP: the
        last reduced QP is a relaxation of it whose minimiser meets every row of it, so it is
        feasible, hence optimal, for the full QP (unique: ``H`` is positive definite with mu > 0)."""
        lo, hi = (self.lo, self.hi) if not relax else _relaxed(self.lo, self.hi)
        H = self.Hm.copy()
        H.flat[:: self.n_u + 1] += mu * np.tile(dscale, self.n)
        rn = self.rn
        ru = np.clip(hi / rn, -_BIG, _BIG)
        rl = np.clip(lo / rn, -_BIG, _BIG)
        warm = lam_u is not None and lam_rows is not None
        lam_b = np.asarray(lam_u, dtype=float) if warm else np.zeros(self.n_u)
        lam_r = np.asarray(lam_rows, dtype=float)[self.rows] if warm else np.zeros(self.rows.size)
        sel = None
        if self.screen and self.settled and self.rows.size and (lam_r.any() or lam_b.any()):
            sel = (lam_r != 0.0) | (np.minimum(ru, -rl) < SCREEN_SLACK)
        iterations = 0
        cold = not warm
        while True:
            idx = slice(None) if sel is None else np.flatnonzero(sel)
            d, flag, lam = self._daqp(H, ru[idx], rl[idx], idx, _sense(lam_b, lam_r[idx]), (self._version, mu))
            iterations += self.daqp_iterations
            if flag < 1 and not cold:
                self.cold_solves += 1
                cold = True
                d, flag, lam = self._daqp(H, ru[idx], rl[idx], idx, None, None)
                iterations += self.daqp_iterations
            lam_b = lam[:self.n_u]
            lam_r = np.zeros(self.rows.size)
            lam_r[idx] = lam[self.n_u:]
            if flag < 1 or sel is None:
                break
            rv = self.Cn @ d
            miss = ~sel & ((rv > ru + DAQP_PRIMAL_TOL) | (rv < rl - DAQP_PRIMAL_TOL))
            if not miss.any():
                break
            self.screen_rounds += 1
            sel |= miss
        self.daqp_iterations = iterations
        self.rows_passed = self.rows.size if sel is None else int(sel.sum())
        self.settled = iterations <= SCREEN_SETTLED
        r = self.C @ d
        tol = 1e-6
        ok = flag >= 1 and bool(np.isfinite(d).all()) and bool((r >= lo - tol * rn).all()) and \
            bool((r <= hi + tol * rn).all()) and bool((d >= self._lbx() - tol).all()) and \
            bool((d <= self._ubx() + tol).all())
        quad = float(self.gv @ d + 0.5 * d @ (self.Hm @ d))
        lam_full = np.zeros(self.n_rows)
        lam_full[self.rows] = lam_r / rn
        return _Step(d, lam_full, lam_b.copy(), ok, quad)

    def _lbx(self) -> np.ndarray:
        """The step's lower bounds: the control bounds (13), within the trust region :attr:`box`."""
        return self.lbx if self.box is None else np.asarray(np.maximum(self.lbx, -self.box))

    def _ubx(self) -> np.ndarray:
        return self.ubx if self.box is None else np.asarray(np.minimum(self.ubx, self.box))

    def _daqp(self, H: np.ndarray, ru: np.ndarray, rl: np.ndarray, idx: slice | np.ndarray,
              sense: np.ndarray | None, h_key: tuple[int, float] | None) -> tuple[np.ndarray, int, np.ndarray]:
        """DAQP on the control bounds and the rows ``idx`` of :attr:`Cn` (normalised bounds).

        ``h_key`` names ``H`` and :attr:`gv` (the setup's version and mu).  Where the workspace holds
        the same ``H``, gradient and rows from a successful solve and ``sense`` is that solve's
        working set (the warm start every re-solve of one iteration passes: the multipliers of the
        step it corrects), only the bounds are updated and DAQP goes on from that working set;
        otherwise the QP is set up anew (``h_key`` ``None``: a cold solve, never reused)."""
        bu = np.concatenate([self._ubx(), ru])
        bl = np.concatenate([self._lbx(), rl])
        rows = None if isinstance(idx, slice) else idx.tobytes()
        key = None if h_key is None else (h_key, rows)
        model = self._model
        kept = self._model_sense
        if key is not None and key == self._model_key and sense is not None and kept is not None and \
                np.array_equal(sense, kept):
            model.update(bupper=bu, blower=bl)
            self.reused += 1
        else:
            if sense is None:
                sense = np.zeros(bu.size, dtype=np.int32)
            A = self.Cn if isinstance(idx, slice) else self.Cn[idx]
            failed, _ = model.setup(H, self.gv, A, bu, bl, sense)
            if failed < 0:  # (H not positive definite, bounds crossed): no workspace to solve or keep
                self._model_key = self._model_sense = None
                self.daqp_iterations = 0
                return np.zeros(self.n_u), int(failed), np.zeros(bu.size)
        x, _fval, flag, info = model.solve()
        self.daqp_iterations = int(info["iterations"])
        lam = np.asarray(info["lam"], dtype=float)
        # the working set DAQP ended with (a re-solve that starts from it may reuse the workspace)
        ok = flag >= 1 and key is not None
        self._model_key = key if ok else None
        self._model_sense = _sense(lam[:self.n_u], lam[self.n_u:]) if ok else None
        return np.asarray(x, dtype=float), int(flag), lam


def _sense(lam_b: np.ndarray, lam_r: np.ndarray) -> np.ndarray | None:
    """DAQP's working-set flags from the multipliers (> 0 upper bound active, < 0 lower bound) of the
    control bounds and the rows passed; ``None`` when none is active (a cold start)."""
    lam = np.concatenate([lam_b, lam_r])
    if not lam.any():
        return None
    return np.asarray((lam != 0.0) * _DAQP_ACTIVE + (lam < 0.0) * _DAQP_LOWER, dtype=np.int32)


# --------------------------------------------------------------------------- IPOPT on the same NLP


@dataclass(frozen=True)
class ReferenceSolution:
    """IPOPT's answer on the multiple-shooting form of the same NLP: controls (N, 2), states
    (N + 1, 5) re-simulated from them, J1 and J2 as in :class:`StageSolution`, IPOPT's status."""

    status: str
    controls: np.ndarray
    states: np.ndarray
    J1: float
    J2: float
    iterations: int
    seconds: float


class IpoptReference:
    """The same two-level NLP as :class:`StageProblem`, in multiple-shooting form with exact
    Hessians (SX, expanded), solved by IPOPT: the reference a test and the benchmark compare with.

    Variables ``(x_0, u_0, x_1, ..., x_N)``; rows: the gaps ``x_{k+1} - F(x_k, u_k)`` (5 per stage),
    the M lateral rows per stage, the scaled J1 row ``J1 / bound``; bounds: ``x_0`` fixed (14),
    ``v_k >= 0``, the control bounds (13).  The stage map, the residuals of eq. (6) and the
    quadrature of eq. (12) are the functions of :mod:`planner.solvers.stage_kernel`.
    """

    def __init__(self, key: ProblemKey, ipopt: dict[str, Any] | None = None) -> None:
        self.key = key
        n, m = key.steps, key.substeps
        nm1 = n * m + 1
        d0, _ = dynamics_functions(m)
        s0, _ = sample_function(key)
        s = key.n_slots
        x0 = ca.SX.sym("x0", NX)
        glob = ca.SX.sym("glob", NGLOB)
        offs = ca.SX.sym("offs", key.n_points)
        static = ca.SX.sym("static", SLOT_STATIC * s)
        dyn = ca.SX.sym("dyn", SLOT_DYNAMIC * s, nm1)
        wq = ca.SX.sym("w", nm1)
        wts = ca.SX.sym("wts", 4)  # J1 weight, a weight, delta_s weight (each times h), 1 / bound
        xs = [ca.SX.sym(f"x{k}", NX) for k in range(n + 1)]
        us = [ca.SX.sym(f"u{k}", NU) for k in range(n)]
        wvars: list[Any] = []
        gaps: list[Any] = []
        j1: Any = 0
        ctl: Any = 0
        for k in range(n):
            xn, poses, lat = d0(xs[k], us[k], glob)
            for i in range(m):
                j = k * m + i
                j1 = j1 + s0(poses[:, i], offs, static, dyn[:, j], wq[j])
            wvars += [xs[k], us[k]]
            gaps += [xs[k + 1] - xn, lat]
            ctl = ctl + wts[1] * us[k][0] ** 2 + wts[2] * us[k][1] ** 2
        j1 = j1 + s0(xs[n][:NPOSE], offs, static, dyn[:, nm1 - 1], wq[nm1 - 1])
        wvars.append(xs[n])
        p = ca.vertcat(x0, glob, offs, static, ca.vec(dyn), wq, wts)
        nlp = {"x": ca.vertcat(*wvars), "p": p, "f": wts[0] * j1 + ctl, "g": ca.vertcat(*gaps, wts[3] * j1)}
        opts = {**IPOPT_DEFAULTS, "tol": 1e-9, "constr_viol_tol": 1e-9, "max_iter": 500, **(ipopt or {})}
        self._solver = ca.nlpsol("stage_reference", "ipopt", nlp, {"print_time": False, "error_on_fail": False,
                                                                    "ipopt": opts})
        self._lock = threading.Lock()

    def solve(self, prob: StageProblem, data: StageData, controls0: np.ndarray, level: int = 1,
              j1_bound: float = math.inf) -> ReferenceSolution:
        """IPOPT from the roll-out of ``controls0`` (N, 2); ``prob`` re-simulates and evaluates J1."""
        t0 = time.perf_counter()
        key = self.key
        n, m = key.steps, key.substeps
        u0 = np.clip(np.asarray(controls0, dtype=float).reshape(n, NU), data.u_lower, data.u_upper)
        inputs = prob._inputs(data)
        with prob._checkout() as ws:
            start = prob._point(ws, data, inputs, u0, level, j1_bound)
        wu = prob._control_weights(data, level)
        wf = data.j1_scale if level == 1 else 0.0
        gscale = 1.0 / j1_bound if level == 2 else 0.0
        p = np.concatenate([data.x0, data.glob, data.offsets, np.asarray(data.static).reshape(-1),
                            np.ascontiguousarray(data.dynamic).reshape(-1), data.weights(),
                            [wf, wu[0], wu[1], gscale]])
        nz = NX + NU
        w0 = np.concatenate([np.concatenate([start.X[k], u0[k]]) for k in range(n)] + [start.X[n]])
        lbw = np.full(w0.size, -np.inf)
        ubw = np.full(w0.size, np.inf)
        for k in range(n + 1):
            lbw[k * nz + 3] = 0.0
            if k < n:
                lbw[k * nz + NX: k * nz + nz] = data.u_lower
                ubw[k * nz + NX: k * nz + nz] = data.u_upper
        lbw[:NX] = ubw[:NX] = data.x0
        lat = data.lateral_limit if math.isfinite(data.lateral_limit) else np.inf
        lbg = np.concatenate([np.concatenate([np.zeros(NX), np.full(m, -lat)]) for _ in range(n)] + [[-np.inf]])
        ubg = np.concatenate([np.concatenate([np.zeros(NX), np.full(m, lat)]) for _ in range(n)] +
                             [[1.0 if level == 2 else np.inf]])
        with self._lock:  # one nlpsol must not run in two threads at once
            res = self._solver(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
            stats = self._solver.stats()
        w = np.asarray(res["x"]).reshape(-1)
        controls = np.array([w[k * nz + NX: k * nz + nz] for k in range(n)])
        with prob._checkout() as ws:
            pt = prob._point(ws, data, inputs, controls, level, j1_bound)
        return ReferenceSolution(str(stats.get("return_status")), controls, pt.X, pt.J1,
                                 data.dt * float(np.sum(controls[:, 1] ** 2)), int(stats.get("iter_count", -1)),
                                 time.perf_counter() - t0)
