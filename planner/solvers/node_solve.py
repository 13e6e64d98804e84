"""The node-grid local solver (:mod:`planner.solvers.node_grid`, IPOPT) behind
:class:`planner.solvers.local.LocalSolver`: :class:`NodeSolver`.

:func:`local_solve` runs one IPOPT solve of a compiled problem on a
:class:`planner.formulation.transcription.Transcription` and always returns a trajectory that follows its
controls; :func:`resimulate`, :func:`lateral_ok`, :func:`drivable_ok`, :func:`trajectory_of` and
:func:`j1_of` read a node-grid decision vector.  The search that chooses the starts, level 2 and the
result are in :mod:`planner.runtime.pipeline`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Hashable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.formulation.layout import join_decision
from planner.formulation.problem import objective_weights
from planner.formulation.transcription import DRIVABLE_TOL, Transcription
from planner.model.vehicle import SPEED, STEERING, lateral_acceleration, simulate
from planner.options import PlannerOptions
from planner.result import Status, Trajectory, WarmStart
from planner.solvers.local import LocalSolution, score_of
from planner.solvers.node_grid import WORST_OFF_FORM, CompiledProblem, WorstOffProblem

ProgressFn = Callable[[str], None]

# --------------------------------------------------------------------------- local solves


def map_threads(fn: Callable[[Any], Any], items: list[Any], workers: int, progress: ProgressFn | None = None,
                label: str = "") -> list[Any]:
    """``[fn(x) for x in items]``, on ``workers`` threads (IPOPT runs without the GIL)."""
    out: list[Any] = []
    if workers > 1 and len(items) > 1:
        with ThreadPoolExecutor(min(workers, len(items))) as pool:
            for item in pool.map(fn, items):
                out.append(item)
                if progress:
                    progress(label.format(len(out), len(items)))
    else:
        for x in items:
            out.append(fn(x))
            if progress:
                progress(label.format(len(out), len(items)))
    return out


_IPOPT_STATUS: dict[str, Status] = {
    "Solve_Succeeded": "optimal",
    "Solved_To_Acceptable_Level": "acceptable",
}


@dataclass(frozen=True)
class IpoptSolution:
    """One IPOPT run (:func:`local_solve`): the decision vector ``w`` (re-simulated), IPOPT's
    multipliers of the rows and the bounds, J1 of eq. (12), iterations and wall time [s]."""

    status: Status
    message: str
    w: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    J1: float
    iterations: int
    seconds: float
    capped: bool = False
    """Stopped by the iteration cap, not converged: worth continuing if it is promising."""


@dataclass(frozen=True)
class Bounds:
    """The bounds of a problem's decision vector and rows (``lbx``, ``ubx``, ``lbg``), where they are
    not the transcription's (the worst-off problem's lifted variables and rows)."""

    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray


def local_solve(
    prob: CompiledProblem,
    tr: Transcription,
    p: np.ndarray,
    w0: np.ndarray,
    ubg: np.ndarray,
    wall: float,
    lam: tuple[np.ndarray, np.ndarray] | None = None,
    mode: str | None = None,
    max_iter: int | None = None,
    bounds: Bounds | None = None,
) -> IpoptSolution:
    """One IPOPT run; the result is always re-simulated so that its states follow its controls
    (``w`` is the node grid's decision vector without a worst-off problem's lifted variables).

    ``lam`` = (lam_g, lam_x) of a nearby point; ``mode`` (see :data:`planner.solvers.node_grid.START_MODES`)
    defaults to "warm" when ``lam`` is given, else "cold"; ``bounds``: the transcription's by default.
    """
    mode = mode or ("warm" if lam is not None else "cold")
    start = time.perf_counter()
    b = bounds or Bounds(tr.lbw, tr.ubw, tr.lbg)
    args: dict[str, Any] = {"x0": w0, "p": p, "lbx": b.lbw, "ubx": b.ubw, "lbg": b.lbg, "ubg": ubg}
    if lam is not None:
        args["lam_g0"], args["lam_x0"] = lam
    with prob.checkout(wall, mode, max_iter) as solver:
        res = solver(**args)
        stats = solver.stats()
    ret = str(stats.get("return_status", "unknown"))
    status = _IPOPT_STATUS.get(ret, "best_effort")
    w = resimulate(prob, tr, prob.split(np.asarray(res["x"]).reshape(-1))[1])
    j1 = float(prob.j1_function(w, p)[0])
    iterations = int(stats.get("iter_count", 0))
    capped = ret == "User_Requested_Stop" and max_iter is not None and iterations >= max_iter
    message = f"stopped after {iterations} iterations: not among the best starts" if capped else \
        ret.replace("_", " ").lower()
    return IpoptSolution(
        status, message, w, np.asarray(res["lam_g"]).reshape(-1), np.asarray(res["lam_x"]).reshape(-1),
        j1, iterations, time.perf_counter() - start, capped,
    )


def resimulate(prob: CompiledProblem, tr: Transcription, controls: np.ndarray) -> np.ndarray:
    """Decision vector whose node states integrate ``controls`` (clipped to their bounds) exactly."""
    nu = controls.size
    us = np.clip(controls, tr.lbw[-nu:].reshape(controls.shape), tr.ubw[-nu:].reshape(controls.shape))
    m = prob.key.substeps
    p = tr.params
    xs = simulate(tr.x0, np.repeat(us, m, axis=0), p.dt / m, p.wheelbase, p.steering_lag, 1)
    return join_decision(xs, us)


def lateral_ok(prob: CompiledProblem, tr: Transcription, w: np.ndarray, tol: float = 1e-3) -> bool:
    """Whether the path ``w`` keeps the lateral-acceleration limit at every node (within ``tol`` m/s^2)."""
    xs, _ = prob.split(w)
    lat = lateral_acceleration(xs[1:, SPEED], xs[1:, STEERING], tr.params.wheelbase)
    return bool(np.all(np.abs(lat) <= tr.ubg[prob.layout.lateral] + tol))


def drivable_ok(prob: CompiledProblem, tr: Transcription, w: np.ndarray, tol: float = DRIVABLE_TOL) -> bool:
    """Whether the path ``w`` keeps the drivable area at every node (exact check, within ``tol`` m)."""
    return tr.drivable is None or tr.drivable.check(prob.split(w)[0]) <= tol


def trajectory_of(prob: CompiledProblem, tr: Transcription, w: np.ndarray) -> Trajectory:
    """The path ``w`` at the N + 1 control nodes."""
    xs, us = prob.split(w)
    t = np.arange(prob.key.steps + 1) * tr.params.dt
    return Trajectory(t, xs[:: prob.key.substeps].copy(), us.copy())


def j1_of(prob: CompiledProblem, tr: Transcription, p: np.ndarray, controls: np.ndarray) -> float:
    """J1 of eq. (12) on the problem's own quadrature for the path that ``controls`` (N, 2) drive."""
    return float(prob.j1_function(resimulate(prob, tr, controls), p)[0])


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


@dataclass(frozen=True)
class NlpCall:
    """What one IPOPT run of :class:`NodeSolver` takes besides the start's multipliers."""

    prob: CompiledProblem
    p: np.ndarray
    w0: np.ndarray
    ubg: np.ndarray
    bounds: Bounds | None = None


class NodeSolver:
    """IPOPT on the node-grid transcription of :mod:`planner.solvers.node_grid` (the first planner's local solver).

    It takes the drivable area (``tr.drivable``) as a path constraint (so does the stage solver): a
    solution is feasible when it also keeps that (exact check,
    :data:`planner.formulation.transcription.DRIVABLE_TOL`).  Under the ``worst_off`` principle both
    levels run on the problem's :class:`planner.solvers.node_grid.WorstOffProblem` (its warm starts
    carry another key); under ``total`` on today's NLP."""

    def __init__(self, prob: CompiledProblem, tr: Transcription, options: PlannerOptions,
                 worst_off_form: str = WORST_OFF_FORM) -> None:
        """``worst_off_form``: the worst-off problem's form (:data:`planner.solvers.node_grid.WORST_OFF_FORMS`)."""
        self.prob, self.tr, self.options = prob, tr, options
        self.key: Hashable = tr.key
        self.kernel = prob.kernel
        self.substeps = prob.key.substeps
        self.slots = {"ellipse": prob.key.n_ellipse, "rectangle": prob.key.n_rect}
        self._p1 = prob.pack(tr.params, objective_weights(1, options.regularisation))
        self.worst: WorstOffProblem | None = None
        if tr.principle == "worst_off":
            self.worst = prob.worst_off(worst_off_form)
            self.key = (tr.key, "worst_off", worst_off_form)
            self._membership = self.worst.membership(tr.slot_obstacle)

    def j1(self, controls: np.ndarray) -> float:
        return j1_of(self.prob, self.tr, self._p1, controls)

    def terms(self, controls: np.ndarray) -> np.ndarray:
        return self._terms_of(resimulate(self.prob, self.tr, controls))

    def _terms_of(self, w: np.ndarray) -> np.ndarray:
        """Each obstacle's term of J1 (the sum of its slots' terms) of the decision vector ``w``."""
        slots = np.asarray(self.prob.terms_function(w, self._p1), dtype=float).reshape(-1)
        owner = self.tr.slot_obstacle
        used = owner >= 0
        return np.bincount(owner[used], weights=slots[used], minlength=len(self.tr.obstacles))

    def states(self, controls: np.ndarray) -> np.ndarray:
        return np.asarray(self.prob.split(resimulate(self.prob, self.tr, controls))[0][:: self.substeps])

    def evaluate(self, controls: np.ndarray) -> tuple[np.ndarray, float, bool]:
        w = resimulate(self.prob, self.tr, controls)
        states = np.asarray(self.prob.split(w)[0][:: self.substeps])
        return states, float(self.prob.j1_function(w, self._p1)[0]), lateral_ok(self.prob, self.tr, w)

    def solve(self, level: int, controls: np.ndarray, warm: WarmStart | None, deadline: float,
              max_iter: int | None = None, mode: str = "cold", bound: float = math.inf,
              worst_bound: float = math.inf) -> LocalSolution:
        tr, prob = self.tr, self.prob
        w0 = resimulate(prob, tr, controls)
        call = self._total_call(level, w0, bound) if self.worst is None else \
            self._worst_off_call(self.worst, level, w0, bound, worst_bound)
        point = warm.data if warm is not None and warm.key == self.key else None
        lam = (point.lam_g, point.lam_x) if isinstance(point, NodePoint) and mode != "cold" else None
        sol = local_solve(call.prob, tr, call.p, call.w0, call.ubg, max(deadline - time.perf_counter(), 0.0), lam,
                          mode if lam is not None else "cold", max_iter, call.bounds)
        traj = trajectory_of(prob, tr, sol.w)
        terms = self._terms_of(sol.w)
        return LocalSolution(sol.status, sol.message, traj.controls, traj.states, sol.J1, sol.iterations,
                             sol.seconds, sol.capped, WarmStart(self.key, NodePoint(sol.w, sol.lam_g, sol.lam_x)),
                             lateral_ok(prob, tr, sol.w) and drivable_ok(prob, tr, sol.w), terms,
                             score_of(tr.principle, sol.J1, terms))

    def _total_call(self, level: int, w0: np.ndarray, bound: float) -> NlpCall:
        """Today's NLP: level 1 minimises J1 (eq. 12), level 2 the steering subject to ``J1 <= bound``."""
        if level == 1:
            return NlpCall(self.prob, self._p1, w0, self.tr.ubg)
        # the J1 row is scaled by 1 / bound: the bound reads 1 and IPOPT's tolerance is relative
        p = self.prob.pack(self.tr.params, objective_weights(2, self.options.regularisation), 1.0 / bound)
        return NlpCall(self.prob, p, w0, self.tr.with_j1_bound(1.0))

    def _worst_off_call(self, worst: WorstOffProblem, level: int, w0: np.ndarray, bound: float,
                        worst_bound: float) -> NlpCall:
        """The worst-off NLP (:class:`planner.solvers.node_grid.WorstOffProblem`).  Level 1: ``z`` starts
        at the obstacles' scaled terms of the start, ``tau`` at the largest of its rows.  Level 2:
        ``J1 <= bound`` and every ``J1_i <= worst_bound``, both rows scaled so that the bound reads 1."""
        tr, n_z = self.tr, worst.groups
        lbg = np.concatenate([tr.lbg, np.full(2 * n_z, -np.inf)])
        if level == 1:
            s1 = tr.params.j1_scale
            z0 = s1 * (self._membership @ np.asarray(self.prob.terms_function(w0, self._p1)).reshape(-1))
            tau0 = worst.start_tau(z0)
            bounds = Bounds(np.concatenate([tr.lbw, np.zeros(n_z), [-np.inf]]),
                            np.concatenate([tr.ubw, np.full(n_z + 1, np.inf)]), lbg)
            return NlpCall(worst, worst.pack_groups(self._p1, s1, self._membership), np.concatenate([w0, z0, [tau0]]),
                           np.concatenate([tr.ubg, np.zeros(2 * n_z)]), bounds)
        fixed = np.concatenate([np.ones(n_z), [0.0]])  # z_i = 1, tau = 0: the group rows read J1_i / worst_bound <= 1
        bounds = Bounds(np.concatenate([tr.lbw, fixed]), np.concatenate([tr.ubw, fixed]), lbg)
        p = worst.pack(tr.params, objective_weights(2, self.options.regularisation), 1.0 / bound)
        return NlpCall(worst, worst.pack_groups(p, 1.0 / worst_bound, self._membership), np.concatenate([w0, fixed]),
                       np.concatenate([tr.with_j1_bound(1.0), np.zeros(n_z), np.full(n_z, np.inf)]), bounds)
