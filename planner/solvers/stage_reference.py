"""IPOPT on the stage problem's NLP, in multiple-shooting form with exact Hessians: the reference the
tests and the benchmark compare the stage SQP (:mod:`planner.solvers.stage_sqp`) with.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Protocol

import casadi as ca
import numpy as np

from planner.formulation.layout import SLOT_DYNAMIC, SLOT_STATIC, ProblemKey
from planner.formulation.problem import WORST_OFF_TIE
from planner.formulation.stage_data import StageData, control_weights
from planner.model.vehicle import NU, NX
from planner.options import IPOPT_DEFAULTS
from planner.solvers.stage_kernel import NGLOB, NPOSE, dynamics_functions, sample_function, severity_residual


class Evaluation(Protocol):
    @property
    def states(self) -> np.ndarray: ...

    @property
    def J1(self) -> float: ...

    @property
    def terms(self) -> np.ndarray: ...


class RollOut(Protocol):
    """What the reference needs of the stage problem: the roll-out of controls (N + 1, 5) and its J1
    (:meth:`planner.solvers.stage_sqp.StageProblem.evaluate`)."""

    def evaluate(self, data: StageData, controls: np.ndarray) -> Evaluation: ...


@dataclass(frozen=True)
class ReferenceSolution:
    """IPOPT's answer on the multiple-shooting form of the same NLP: controls (N, 2), states
    (N + 1, 5) re-simulated from them, J1 [C^2 m^2/s^2 s] and J2 [rad^2 s] as in
    :class:`planner.solvers.stage_sqp.StageSolution`, IPOPT's status, iterations and wall time [s]."""

    status: str
    controls: np.ndarray
    states: np.ndarray
    J1: float
    J2: float
    iterations: int
    seconds: float


class IpoptReference:
    """The same two-level NLP as :class:`planner.solvers.stage_sqp.StageProblem`, in multiple-shooting
    form with exact Hessians (SX, expanded), solved by IPOPT.

    Variables ``(x_0, u_0, x_1, ..., x_N)``; rows: the gaps ``x_{k+1} - F(x_k, u_k)`` (5 per stage),
    the M lateral rows per stage, the scaled J1 row ``J1 / bound``; bounds: ``x_0`` fixed (14),
    ``v_k >= 0``, the control bounds (13).  The stage map, the residuals of eq. (6) and the
    quadrature of eq. (12) are the functions of :mod:`planner.solvers.stage_kernel`.
    """

    def __init__(self, key: ProblemKey, ipopt: dict[str, Any] | None = None,
                 groups: np.ndarray | None = None) -> None:
        """``groups`` (S,): the obstacle of each slot (-1 empty): level 1 is then the worst-off principle's,
        in epigraph form with exact Hessians (:meth:`_worst_off_level1`), the reference of that solve."""
        self.key = key
        self.groups = None if groups is None else np.asarray(groups, dtype=np.int64)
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
        f, rows = wts[0] * j1 + ctl, [wts[3] * j1]
        if self.groups is not None:
            samples = [d0(xs[k], us[k], glob)[1][:, i] for k in range(n) for i in range(m)] + [xs[n][:NPOSE]]
            tau = ca.SX.sym("tau", 2)
            f, rows = self._worst_off_level1(samples, offs, static, dyn, wq, wts, j1, tau)
            f = f + ctl
            wvars.append(tau)
        nlp = {"x": ca.vertcat(*wvars), "p": p, "f": f, "g": ca.vertcat(*gaps, *rows)}
        opts = {**IPOPT_DEFAULTS, "tol": 1e-9, "constr_viol_tol": 1e-9, "max_iter": 500, **(ipopt or {})}
        self._solver = ca.nlpsol("stage_reference", "ipopt", nlp, {"print_time": False, "error_on_fail": False,
                                                                    "ipopt": opts})
        self._lock = threading.Lock()

    def _worst_off_level1(self, samples: list[Any], offs: Any, static: Any, dyn: Any, wq: Any, wts: Any,
                          j1: Any, tau: Any) -> tuple[Any, list[Any]]:
        """The worst-off level 1 (:func:`planner.formulation.problem.principle_objective`) as IPOPT takes it:
        ``(1 - rho) log t + rho log s`` subject to ``s1 (J1_i + fl) - t <= 0`` for every obstacle i and
        ``s1 (J1 + fl) - s <= 0`` (``tau = (t, s)``, ``wts[0]`` = s1, ``wts[3]`` = fl), each J1_i the sum of
        its slots' costs: the rows stay sums over the samples, so their exact Hessians stay sparse (the
        stage SQP's logarithmic rows would make each dense)."""
        assert self.groups is not None
        key = self.key
        # one function of a sample: each obstacle's cost there, w |r_s|^2 summed over its slots
        pose, offs_s = ca.SX.sym("pose", NPOSE), ca.SX.sym("offs", key.n_points)
        st_s, dyn_s, w_s = (ca.SX.sym("static", SLOT_STATIC * key.n_slots),
                            ca.SX.sym("dyn", SLOT_DYNAMIC * key.n_slots), ca.SX.sym("w"))
        r = severity_residual(pose, offs_s, st_s, dyn_s, key)
        owners = sorted({int(g) for g in self.groups if g >= 0})
        costs = [w_s * sum(r[2 * s] ** 2 + r[2 * s + 1] ** 2 for s in np.flatnonzero(self.groups == g))
                 for g in owners]
        per_sample = ca.Function("stg_terms", [pose, offs_s, st_s, dyn_s, w_s], [ca.vertcat(*costs)])
        terms = ca.SX.zeros(len(owners))
        for j, p in enumerate(samples):
            terms += per_sample(p, offs, static, dyn[:, j], wq[j])
        s1, fl = wts[0], wts[3]
        rows = [s1 * (terms[i] + fl) - tau[0] for i in range(len(owners))] + [s1 * (j1 + fl) - tau[1]]
        return (1.0 - WORST_OFF_TIE) * ca.log(tau[0]) + WORST_OFF_TIE * ca.log(tau[1]), rows

    def solve(self, prob: RollOut, data: StageData, controls0: np.ndarray, level: int = 1,
              j1_bound: float = math.inf) -> ReferenceSolution:
        """IPOPT from the roll-out of ``controls0`` (N, 2); ``prob`` re-simulates and evaluates J1."""
        t0 = time.perf_counter()
        key = self.key
        n, m = key.steps, key.substeps
        u0 = np.clip(np.asarray(controls0, dtype=float).reshape(n, NU), data.u_lower, data.u_upper)
        start = prob.evaluate(data, u0).states
        wu = control_weights(data, level)
        wf = data.j1_scale if level == 1 else 0.0
        gscale = 1.0 / j1_bound if level == 2 else 0.0
        worst_off = self.groups is not None
        if worst_off:
            assert level == 1, "the worst-off reference is level 1's"
            gscale = data.log_floor
        p = np.concatenate([data.x0, data.glob, data.offsets, np.asarray(data.static).reshape(-1),
                            np.ascontiguousarray(data.dynamic).reshape(-1), data.weights(),
                            [wf, wu[0], wu[1], gscale]])
        nz = NX + NU
        w0 = np.concatenate([np.concatenate([start[k], u0[k]]) for k in range(n)] + [start[n]])
        n_rows = 1
        if worst_off:
            ev = prob.evaluate(data, u0)
            terms = np.asarray(ev.terms)
            w0 = np.append(w0, [data.j1_scale * (float(np.max(terms, initial=0.0)) + data.log_floor),
                                data.j1_scale * (ev.J1 + data.log_floor)])
            n_rows = len({int(g) for g in np.asarray(self.groups) if g >= 0}) + 1
        lbw = np.full(w0.size, -np.inf)
        ubw = np.full(w0.size, np.inf)
        for k in range(n + 1):
            lbw[k * nz + 3] = 0.0
            if k < n:
                lbw[k * nz + NX: k * nz + nz] = data.u_lower
                ubw[k * nz + NX: k * nz + nz] = data.u_upper
        lbw[:NX] = ubw[:NX] = data.x0
        if worst_off:
            lbw[-2:] = 1e-12  # t and s of the epigraph: positive (their logarithms are the objective)
        lat = data.lateral_limit if math.isfinite(data.lateral_limit) else np.inf
        lbg = np.concatenate([np.concatenate([np.zeros(NX), np.full(m, -lat)]) for _ in range(n)] +
                             [np.full(n_rows, -np.inf)])
        ubg = np.concatenate([np.concatenate([np.zeros(NX), np.full(m, lat)]) for _ in range(n)] +
                             [np.full(n_rows, 0.0 if worst_off else (1.0 if level == 2 else np.inf))])
        with self._lock:  # one nlpsol must not run in two threads at once
            res = self._solver(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
            stats = self._solver.stats()
        w = np.asarray(res["x"]).reshape(-1)
        controls = np.array([w[k * nz + NX: k * nz + nz] for k in range(n)])
        end = prob.evaluate(data, controls)
        return ReferenceSolution(str(stats.get("return_status")), controls, end.states, end.J1,
                                 data.dt * float(np.sum(controls[:, 1] ** 2)), int(stats.get("iter_count", -1)),
                                 time.perf_counter() - t0)
