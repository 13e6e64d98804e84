"""The QP of one stage-SQP iteration: the stage derivatives condensed onto the 2N controls and
solved by DAQP, a dense dual active-set method, called directly (the ``daqp`` package).

Condensing along the chain (:mod:`planner.solvers.condensing`: the forward recursion
``G_{k+1} = A^x_k G_k + A^u_k E_k`` and a backward one for the Hessian, compiled) gives the dense
Gauss–Newton QP in the 2N controls, small enough for a dense solver (see docs/decisions.md,
'Stage QP').
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import daqp  # untyped (no stubs): its results are Any here
import numpy as np

from planner.formulation.layout import ProblemKey, StageRows
from planner.formulation.problem import WORST_OFF_TIE
from planner.formulation.stage_data import StageData, j1_row
from planner.model.vehicle import NU
from planner.solvers.condensing import Condenser
from planner.solvers.stage_eval import Iterate, Linearisation
from planner.solvers.stage_kernel import NPOSE
from planner.solvers.stage_road import road_rows

_BIG = 1e30  # DAQP's infinity
_DAQP_ACTIVE, _DAQP_LOWER = 1, 2  # DAQP's working-set flags (its "sense" bits)
DAQP_PRIMAL_TOL = 1e-9
"""DAQP's primal tolerance on the normalised rows (an omitted row violated by more is added)."""
DAQP_ITER_LIMIT = 2000
"""DAQP's iteration cap: well above what a sound QP of ours takes from a cold start, far below
DAQP's default, which a degenerate QP can cycle to; past the cap the step is refused and the line
search's Levenberg-Marquardt term grows, as for any failed QP."""
SCREEN_SETTLED = 3
"""Row screening after a QP solve of at most this many DAQP iterations (the active set settled)."""
SCREEN_SLACK = 0.05
"""Rows this close to a bound at d = 0 (normalised units) are passed from the start."""
THETA_MIN = 0.05
"""The curvature correction keeps at least this share of the model's curvature along a step."""


@dataclass
class QPStep:
    """A QP solution: control step ``du`` (2N,), multipliers of the path rows ``lam_rows`` (the layout
    of :class:`planner.formulation.layout.StageRows`) and of the control bounds ``lam_u`` (2N,), and
    the model's value ``quad = g^T d + d^T H d / 2`` (no LM term)."""

    du: np.ndarray
    lam_rows: np.ndarray
    lam_u: np.ndarray
    ok: bool
    quad: float


@dataclass(frozen=True)
class QPDiagnostics:
    """Counters of a :class:`CondensedQP`: of its last solve, and since it was built.

    ``daqp_iterations``: DAQP's iterations in the last :meth:`CondensedQP.solve` (all its DAQP calls);
    ``rows_passed``: the rows DAQP got in its last call; ``settled``: whether that solve took at most
    :data:`SCREEN_SETTLED` iterations (a warm-started next solve then screens rows).  Since built:
    ``solves``, ``daqp_calls``, ``total_daqp_iterations``; ``cold_solves`` warm starts DAQP rejected
    (then solved cold); ``screen_rounds`` re-solves with rows the screen had left out; ``reused``
    DAQP calls that only updated the kept workspace's bounds.
    """

    daqp_iterations: int
    rows_passed: int
    settled: bool
    solves: int
    daqp_calls: int
    total_daqp_iterations: int
    cold_solves: int
    screen_rounds: int
    reused: int


@dataclass(frozen=True)
class TermRows:
    """The obstacles' rows of one QP under the worst-off principle: the obstacles ``groups``, the rows'
    gradients in the controls ``grads`` (R, 2N), their values at the iterate ``rhs`` (the epigraph's
    ``log(s1 (J1_i + fl)) - tau``, or ``log(J1_i / bound)``) and ``values`` without ``tau``, whether they
    are level 1's epigraph (one more QP variable ``tau``) and level 2's ``bound`` on every J1_i."""

    groups: np.ndarray
    grads: np.ndarray
    rhs: np.ndarray
    values: np.ndarray
    epigraph: bool
    bound: float = math.inf


_NO_TERMS = TermRows(np.zeros(0, dtype=np.int64), np.zeros((0, 0)), np.zeros(0), np.zeros(0), False)
EPIGRAPH_PROX = 1e-3
"""The curvature of the QP in ``tau`` (a proximal term; the model is linear in it): it keeps the QP
strictly convex and changes a step only where the worst term is predicted to fall by a factor e^1000."""


class DaqpResult(NamedTuple):
    """One DAQP call: the step, DAQP's exit flag (>= 1 solved), the multipliers, its iterations."""

    x: np.ndarray
    flag: int
    lam: np.ndarray
    iterations: int


def _relaxed(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of an inconsistent linearisation relaxed to ask only half of each violation to go."""
    return np.minimum(lo, np.where(lo > 0, 0.5 * lo, lo)), np.maximum(hi, np.where(hi < 0, 0.5 * hi, hi))


def _speed_rows(pt: Iterate, data: StageData) -> np.ndarray:
    """Stages k = 1..N whose ``v_k >= 0`` a control step can reach (v is linear in the accelerations)."""
    n = pt.U.shape[0]
    t_k = data.dt * np.arange(1, n + 1)
    return np.asarray(pt.X[1:, 3] - (data.u_upper[0] - data.u_lower[0]) * t_k <= 0.0)


def _sense(lam_b: np.ndarray, lam_r: np.ndarray) -> np.ndarray | None:
    """DAQP's working-set flags from the multipliers (> 0 upper bound active, < 0 lower bound) of the
    control bounds and the rows passed; ``None`` when none is active (a cold start)."""
    lam = np.concatenate([lam_b, lam_r])
    if not lam.any():
        return None
    return np.asarray((lam != 0.0) * _DAQP_ACTIVE + (lam < 0.0) * _DAQP_LOWER, dtype=np.int32)


class CondensedQP:
    """The QP of one iteration condensed onto the 2N controls, ``min g^T d + d^T H d / 2`` subject to
    ``lo <= C d <= hi`` and ``lbx <= d <= ubx``, solved by DAQP.

    Only the rows that can bind are passed (``rows``: their indices into
    :class:`planner.formulation.layout.StageRows`): the lateral rows when the limit is finite, the
    speed rows ``v_k >= 0`` that a step can reach, the road rows near the road's edge, the J1 row at
    level 2; the others are infinite or zero rows and would only cost work.  The working set is
    warm-started from the multipliers of the previous QP (the previous iteration, or the warm start of
    a previous solve): near convergence the active set no longer changes and DAQP needs one or two
    iterations; a warm start that DAQP rejects is retried cold.  DAQP's workspace is kept between
    calls (:meth:`_daqp`).  ``screen`` switches row screening in the tail of a solve (:meth:`solve`);
    ``box`` is a trust region ``|d_i| <= box_i`` on the step (``None``: none).  ``condense``: the
    compiled condensing (:func:`planner.solvers.condensing.condense_kernel`; ``None``: numpy).
    """

    def __init__(self, key: ProblemKey, condense: Any = None) -> None:
        n, m = key.steps, key.substeps
        self.n, self.m = n, m
        self.n_u = NU * n
        self.layout = StageRows.of(key)
        self.n_rows = self.layout.size
        # the sensitivities dx_k/du, dz_k/du and the condensed model, rewritten by every setup
        self._condenser = Condenser(n, m, condense)
        self.screen = True
        self.settled = False  # the last solve took at most SCREEN_SETTLED DAQP iterations (reset a solve)
        self.box: np.ndarray | None = None
        self.data: StageData | None = None  # the data of the last setup
        self.cj: np.ndarray | None = None  # the J1 row's gradient at the last setup (level 2; else None)
        self.j1_value = 0.0  # the J1 row's value (:func:`j1_row`) at the last setup's point (level 2)
        self.terms = _NO_TERMS  # the obstacles' rows of the last setup (worst-off principle)
        self._daqp_iterations = 0  # of the last solve
        self._rows_passed = 0
        self._counts = {"solves": 0, "daqp_calls": 0, "total_daqp_iterations": 0, "cold_solves": 0,
                        "screen_rounds": 0, "reused": 0}
        self._model = daqp.Model()
        self._model.settings = {"primal_tol": DAQP_PRIMAL_TOL, "iter_limit": DAQP_ITER_LIMIT}
        self._model_key: tuple[Any, ...] | None = None  # what the workspace holds; None: nothing reusable
        self._model_sense: np.ndarray | None = None  # the working set it ended with
        self._version = 0  # bumped whenever H or g change (setup, secant)

    @property
    def daqp_iterations(self) -> int:
        """DAQP's iterations in the last :meth:`solve` (all its DAQP calls)."""
        return self._daqp_iterations

    @property
    def diagnostics(self) -> QPDiagnostics:
        """The counters of the last solve and since this QP was built."""
        return QPDiagnostics(self._daqp_iterations, self._rows_passed, self.settled, **self._counts)

    @property
    def state_sensitivities(self) -> np.ndarray:
        """``dx_k/du`` (N + 1, 5, 2N) at the last setup's point (the condensing's ``G_k``)."""
        return self._condenser.gx

    def forget_workspace(self) -> None:
        """Drop DAQP's kept workspace: the next solve sets its QP up anew."""
        self._model_key = None

    # ------------------------------------------------------------------ set-up
    def setup(self, lin: Linearisation, pt: Iterate, data: StageData, level: int, bound: float, wu: np.ndarray,
              lam_j1: float, bound_worst: float = math.inf) -> None:
        """The condensed QP at ``pt``: ``min g^T d + d^T H d / 2`` s.t. ``lo <= C d <= hi`` (the rows
        that can bind, their indices into the layout [lateral NM; speed N; road; terms; J1] in ``rows``)
        and ``lbx <= d <= ubx`` (the control bounds (13) shifted by the iterate).  ``wu`` (2,) the control
        weights of the objective (:func:`planner.formulation.stage_data.control_weights`), ``lam_j1``
        the J1 row's multiplier (level 2: the curvature of the Lagrangian).

        Under the worst-off principle the obstacles ``lin.row_groups`` have rows (:class:`TermRows`):
        at level 1 the epigraph ``log(s1 (J1_i + fl)) <= tau`` with ``tau`` one more variable of the QP
        (objective ``(1 - rho) d_tau``), at level 2 ``log(J1_i / bound_worst) <= 0``; ``lin``'s Hessian
        is then the Lagrangian's, weighted by the caller (:meth:`planner.solvers.stage_eval.Evaluator.linearise`)."""
        n = self.n
        g1, H1 = self._condense(lin)
        ucol = pt.U.reshape(-1)
        self.data = data
        self.terms = self._term_rows(lin, pt, data, level, bound_worst)
        g, H = self._objective(pt, data, level, bound, wu, lam_j1, g1, H1, lin.weighted)
        C, lo, hi, rows = self._rows(lin, pt, data, level)
        tcol = np.zeros(rows.size)
        if self.terms.epigraph:
            tcol[rows >= self.layout.terms.start] = -1.0
            tcol[rows == self.layout.j1] = 0.0
        rn = np.sqrt(np.einsum("ij,ij->i", C, C) + tcol * tcol)
        self.rn = np.where(rn > 1e-12, rn, 1.0)  # rows normalised: the QP's tolerances act on distances
        self.Cn = C / self.rn[:, None]
        self.H, self.g, self.C, self.lo, self.hi, self.rows = H, g, C, lo, hi, rows
        # the QP DAQP sees: with the epigraph, tau is one more variable, the last
        self._g_qp = np.append(g, 1.0 - WORST_OFF_TIE) if self.terms.epigraph else g
        self._cn_qp = np.hstack([self.Cn, (tcol / self.rn)[:, None]]) if self.terms.epigraph else self.Cn
        self._version += 1
        self.r0 = self._row_values(pt, bound)
        self.lbx = np.tile(data.u_lower, n) - ucol
        self.ubx = np.tile(data.u_upper, n) - ucol

    def _term_rows(self, lin: Linearisation, pt: Iterate, data: StageData, level: int, bound_worst: float
                   ) -> TermRows:
        """The obstacles' rows of this setup, condensed (none without ``lin.row_groups``)."""
        groups = lin.row_groups
        if lin.gT is None or lin.gTN is None or groups.size == 0 or (level == 2 and not math.isfinite(bound_worst)):
            return _NO_TERMS
        n = self.n
        cd = self._condenser
        grads = np.einsum("kin,rki->rn", cd.gz, lin.gT) + lin.gTN @ cd.gx[n, :NPOSE]
        j1_i = pt.terms[groups]
        if level == 1:
            fl = data.log_floor
            values = np.log(data.j1_scale * (j1_i + fl))
            slopes = 1.0 / (j1_i + fl)
            tau0 = float(np.log(data.j1_scale * (float(np.max(pt.terms, initial=0.0)) + fl)))
            return TermRows(groups, grads * slopes[:, None], values - tau0, values, True)
        rowed = [j1_row(float(v), bound_worst, data) for v in j1_i]
        values = np.array([r[0] for r in rowed])
        slopes = np.array([r[1] for r in rowed])
        return TermRows(groups, grads * slopes[:, None], values, values, False, bound_worst)

    def _condense(self, lin: Linearisation) -> tuple[np.ndarray, np.ndarray]:
        """The sensitivities along the chain, and J1's gradient (2N,) and Hessian model (2N, 2N) in
        the controls (:class:`planner.solvers.condensing.Condenser`; it keeps the lateral rows too)."""
        cd = self._condenser
        cd(lin.A, lin.H1, lin.g1, lin.gN, lin.HN, lin.JL)
        return cd.g, cd.h

    def _objective(self, pt: Iterate, data: StageData, level: int, bound: float, wu: np.ndarray, lam_j1: float,
                   g1: np.ndarray, H1: np.ndarray, weighted: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The model's gradient and Hessian: level 1 the objective's; level 2 the control terms' with
        ``lam_j1`` times the J1 row's curvature (and the J1 row's gradient kept in :attr:`cj`).
        ``weighted``: ``H1`` is already the Lagrangian's curvature of the severity (worst-off)."""
        nu_ = self.n_u
        ucol = pt.U.reshape(-1)
        wdiag = np.tile(wu, self.n)
        self.cj = None
        if level == 1:
            if data.worst_off:  # the total's share rho of the log objective; the rows carry the worst
                g = WORST_OFF_TIE * g1 / (pt.J1 + data.log_floor) + 2.0 * wdiag * ucol
                H = H1.copy()
            else:
                g = data.j1_scale * g1 + 2.0 * wdiag * ucol
                H = data.j1_scale * H1
            H.flat[:: nu_ + 1] += 2.0 * wdiag
            return g, H
        g = 2.0 * wdiag * ucol
        self.j1_value, j1_slope = j1_row(pt.J1, bound, data)
        cj = g1 * j1_slope
        self.cj = cj
        if weighted:
            H = H1.copy()
            H.flat[:: nu_ + 1] += 2.0 * wdiag
            return g, H
        if not lam_j1 > 0.0 and float(cj @ cj) > 0.0:
            # no multiplier of the J1 row yet (a cold start): the least-squares one of the
            # Lagrangian's stationarity g + lam cj = 0, so that the first model has J1's curvature
            # (without it the first step of level 2 leaves J1's valley by orders of magnitude)
            lam_j1 = max(-float(g @ cj) / float(cj @ cj), 0.0)
        H = np.diag(2.0 * wdiag) + max(lam_j1, 0.0) * H1 * j1_slope
        return g, H

    def _rows(self, lin: Linearisation, pt: Iterate, data: StageData, level: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The rows that can bind, condensed: ``C`` (R, 2N), ``lo``, ``hi`` (R,) and their indices."""
        n, nu_ = self.n, self.n_u
        Gx, Gz = self._condenser.gx, self._condenser.gz
        blocks: list[np.ndarray] = []
        los: list[np.ndarray] = []
        his: list[np.ndarray] = []
        idx: list[np.ndarray] = []
        rows = self.layout
        if math.isfinite(data.lateral_limit):
            blocks.append(self._condenser.lateral)
            lat_v = pt.lat.reshape(-1)
            los.append(-data.lateral_limit - lat_v)
            his.append(data.lateral_limit - lat_v)
            idx.append(np.arange(rows.lateral.start, rows.lateral.stop))
        reach = _speed_rows(pt, data)
        if reach.any():
            blocks.append(Gx[1:, 3][reach])
            los.append(-pt.X[1:, 3][reach])
            his.append(np.full(int(reach.sum()), np.inf))
            idx.append(rows.speed.start + np.flatnonzero(reach))
        road = None
        if lin.JR is not None and lin.JRN is not None and pt.road is not None:
            road = road_rows(lin.JR, lin.JRN, pt.road, Gz, Gx[n])
        if road is not None:
            blocks.append(road[0])
            los.append(np.full(road[0].shape[0], -np.inf))
            his.append(-road[1])
            idx.append(rows.road.start + road[2])
        terms = self.terms
        if terms.groups.size:
            blocks.append(terms.grads)
            los.append(np.full(terms.groups.size, -np.inf))
            his.append(-terms.rhs)
            idx.append(rows.terms.start + terms.groups)
        if level == 2:
            assert self.cj is not None
            blocks.append(self.cj[None, :])
            los.append(np.array([-np.inf]))
            his.append(np.array([-self.j1_value]))
            idx.append(np.array([rows.j1]))
        if blocks:
            return np.concatenate(blocks), np.concatenate(los), np.concatenate(his), np.concatenate(idx)
        return np.zeros((0, nu_)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=int)

    def _row_values(self, pt: Iterate, bound: float) -> np.ndarray:
        """The passed rows' values at ``pt`` (lateral acceleration, speed, drivable area, the J1 row
        of :func:`planner.formulation.stage_data.j1_row`)."""
        road = pt.road[1:].reshape(-1) if pt.road is not None else np.zeros(0)
        data = self.data
        assert data is not None
        j1 = j1_row(pt.J1, bound, data)[0] if math.isfinite(bound) else 0.0
        terms = np.zeros(self.layout.terms.stop - self.layout.terms.start)
        rows = self.terms
        if rows.groups.size:
            j1_i = pt.terms[rows.groups]
            if rows.epigraph:
                terms[rows.groups] = np.log(data.j1_scale * (j1_i + data.log_floor))
            else:
                terms[rows.groups] = [j1_row(float(v), rows.bound, data)[0] for v in j1_i]
        full = np.concatenate([pt.lat.reshape(-1), pt.X[1:, 3], road, terms, [j1]])
        return np.asarray(full[self.rows])

    # ------------------------------------------------------------------ corrections of the model
    def corrected(self, trial: Iterate, d: np.ndarray, bound: float, mu: float, dscale: np.ndarray,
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

    def lagrangian_gradient(self, lam_j1: float, lam_terms: np.ndarray | None = None) -> np.ndarray:
        """The gradient of the objective, and at level 2 of ``lam_j1`` times the J1 row, at the last
        setup's point (the curvature corrections compare it across a step with one multiplier);
        ``lam_terms`` (the layout's terms rows) adds the obstacles' rows under the worst-off principle."""
        g = np.array(self.g) if self.cj is None else np.asarray(self.g + max(lam_j1, 0.0) * self.cj)
        if lam_terms is not None and self.terms.groups.size:
            g = g + np.maximum(lam_terms[self.terms.groups], 0.0) @ self.terms.grads
        return g

    def secant(self, s: np.ndarray, y: np.ndarray) -> None:
        """Take out of the model the curvature along the last step ``s`` that the gradients do not
        show: with ``theta = s^T y / s^T B s`` (``y`` the change of the exact gradient over ``s``,
        ``B`` this model's Hessian) below 1, ``B <- B - (1 - theta) B s s^T B / s^T B s``, so that
        ``s^T B s`` becomes ``s^T y`` (at least ``THETA_MIN`` of it; B stays PSD)."""
        Bs = self.H @ s
        sbs = float(s @ Bs)
        if not sbs > 1e-300:
            return
        theta = max(float(s @ y) / sbs, THETA_MIN)
        if theta < 1.0:
            self.H = self.H - ((1.0 - theta) / sbs) * np.outer(Bs, Bs)
            self._version += 1

    # ------------------------------------------------------------------ the solve
    def solve(self, mu: float, dscale: np.ndarray, relax: bool, lam_u: np.ndarray | None = None,
              lam_rows: np.ndarray | None = None) -> QPStep:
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
        H = self.H.copy()
        H.flat[:: self.n_u + 1] += mu * np.tile(dscale, self.n)
        extra = 1 if self.terms.epigraph else 0
        if extra:
            H = np.block([[H, np.zeros((self.n_u, 1))], [np.zeros((1, self.n_u)), np.full((1, 1), EPIGRAPH_PROX)]])
        rn = self.rn
        ru = np.clip(hi / rn, -_BIG, _BIG)
        rl = np.clip(lo / rn, -_BIG, _BIG)
        warm = lam_u is not None and lam_rows is not None
        lam_b = np.asarray(lam_u, dtype=float) if warm else np.zeros(self.n_u)
        lam_b = np.append(lam_b, 0.0) if extra else lam_b  # tau is free
        lam_r = np.asarray(lam_rows, dtype=float)[self.rows] if warm else np.zeros(self.rows.size)
        sel = None
        if self.screen and self.settled and self.rows.size and (lam_r.any() or lam_b.any()):
            sel = (lam_r != 0.0) | (np.minimum(ru, -rl) < SCREEN_SLACK)
        iterations = 0
        cold = not warm
        while True:
            idx = slice(None) if sel is None else np.flatnonzero(sel)
            out = self._daqp(H, ru[idx], rl[idx], idx, _sense(lam_b, lam_r[idx]), (self._version, mu))
            iterations += out.iterations
            if out.flag < 1 and not cold:
                self._counts["cold_solves"] += 1
                cold = True
                out = self._daqp(H, ru[idx], rl[idx], idx, None, None)
                iterations += out.iterations
            d, flag, lam = out.x, out.flag, out.lam
            nb = self.n_u + extra
            lam_b = lam[:nb]
            lam_r = np.zeros(self.rows.size)
            lam_r[idx] = lam[nb:]
            if flag < 1 or sel is None:
                break
            rv = self._cn_qp @ d
            miss = ~sel & ((rv > ru + DAQP_PRIMAL_TOL) | (rv < rl - DAQP_PRIMAL_TOL))
            if not miss.any():
                break
            self._counts["screen_rounds"] += 1
            sel |= miss
        self._counts["solves"] += 1
        self._daqp_iterations = iterations
        self._rows_passed = self.rows.size if sel is None else int(sel.sum())
        self.settled = iterations <= SCREEN_SETTLED
        r = self._cn_qp @ d * rn
        d_tau = float(d[-1]) if extra else 0.0
        d = d[: self.n_u]
        tol = 1e-6
        ok = flag >= 1 and bool(np.isfinite(d).all()) and bool((r >= lo - tol * rn).all()) and \
            bool((r <= hi + tol * rn).all()) and bool((d >= self._lbx() - tol).all()) and \
            bool((d <= self._ubx() + tol).all())
        quad = float(self.g @ d + 0.5 * d @ (self.H @ d)) + (1.0 - WORST_OFF_TIE) * d_tau
        lam_full = np.zeros(self.n_rows)
        lam_full[self.rows] = lam_r / rn
        return QPStep(d, lam_full, lam_b[: self.n_u].copy(), ok, quad)

    def _lbx(self) -> np.ndarray:
        """The step's lower bounds: the control bounds (13), within the trust region :attr:`box`."""
        return self.lbx if self.box is None else np.asarray(np.maximum(self.lbx, -self.box))

    def _ubx(self) -> np.ndarray:
        return self.ubx if self.box is None else np.asarray(np.minimum(self.ubx, self.box))

    def _daqp(self, H: np.ndarray, ru: np.ndarray, rl: np.ndarray, idx: slice | np.ndarray,
              sense: np.ndarray | None, h_key: tuple[int, float] | None) -> DaqpResult:
        """DAQP on the control bounds and the rows ``idx`` of :attr:`Cn` (normalised bounds).

        ``h_key`` names ``H`` and :attr:`g` (the setup's version and mu).  Where the workspace holds
        the same ``H``, gradient and rows from a successful solve and ``sense`` is that solve's
        working set (the warm start every re-solve of one iteration passes: the multipliers of the
        step it corrects, as a second-order correction or a relaxed retry do), only the bounds are
        updated and DAQP goes on from that working set, its factorisation kept; otherwise the QP is
        set up anew (``h_key`` ``None``: a cold solve, never reused)."""
        free = [np.full(1, _BIG)] if self.terms.epigraph else []
        bu = np.concatenate([self._ubx(), *free, ru])
        bl = np.concatenate([self._lbx(), *[-f for f in free], rl])
        rows = None if isinstance(idx, slice) else idx.tobytes()
        key = None if h_key is None else (h_key, rows)
        model = self._model
        kept = self._model_sense
        self._counts["daqp_calls"] += 1
        if key is not None and key == self._model_key and sense is not None and kept is not None and \
                np.array_equal(sense, kept):
            model.update(bupper=bu, blower=bl)
            self._counts["reused"] += 1
        else:
            if sense is None:
                sense = np.zeros(bu.size, dtype=np.int32)
            A = self._cn_qp if isinstance(idx, slice) else self._cn_qp[idx]
            failed, _ = model.setup(H, self._g_qp, A, bu, bl, sense)
            if failed < 0:  # (H not positive definite, bounds crossed): no workspace to solve or keep
                self._model_key = self._model_sense = None
                return DaqpResult(np.zeros(H.shape[0]), int(failed), np.zeros(bu.size), 0)
        x, _fval, flag, info = model.solve()
        iterations = int(info["iterations"])
        self._counts["total_daqp_iterations"] += iterations
        lam = np.asarray(info["lam"], dtype=float)
        # the working set DAQP ended with (a re-solve that starts from it may reuse the workspace)
        ok = flag >= 1 and key is not None
        nb = H.shape[0]
        self._model_key = key if ok else None
        self._model_sense = _sense(lam[:nb], lam[nb:]) if ok else None
        return DaqpResult(np.asarray(x, dtype=float), int(flag), lam, iterations)
