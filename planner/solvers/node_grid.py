"""Transcription of the two-level optimal control problem, eqs. (12)–(16), compiled once.

Direct multiple shooting with RK4 on N uniform intervals with piecewise-constant controls; every
interval is split into M sub-steps, each a shooting node at which the severity integrand of
eq. (12) is sampled, so the quadrature samples the path every ``v T / (N M)`` metres (no
tunnelling through an obstacle thinner than one control interval).

Everything that changes between re-plans is a *parameter* of one compiled NLP: the ego's initial
state (as variable bounds), geometry and bounds, the step length, every obstacle's semi-axes,
fuzziness, severity constant and sampled pose and velocity, the cost weights and scales, and the
J1 bound of eq. (16).  Obstacles occupy fixed slots, separately for ellipses (circles included)
and rectangles; an unused slot has C = 0 and contributes nothing.  The drivable area (the road as
a limit, :mod:`planner.model.drivable`), when the scenario has one, is a path constraint ``g <= 0`` per
body disc at nodes 1..NM whose boundary segments are parameters in fixed slots too (a padding slot
is switched off); a problem without it has no such rows and no such parameters.  Level 1 and level 2 are the same
NLP with different weights and bounds:

* level 1: minimise ``s1 * J1 + r * (s2 * J2 + s_a * J_a)``, J1 row unbounded;
* level 2: minimise ``s2 * J2 + r * s_a * J_a`` subject to ``J1 / (J1* + eps) <= 1``

with J2 of eq. (15), ``J_a`` the integral of a^2 and a tiny ``r`` that only picks one solution
where the leading objective is flat (e.g. J1 = 0 on a whole family of paths).

That is the ``total`` principle (eq. 12).  The ``worst_off`` principle's levels run on a second NLP of
the same key, :class:`WorstOffProblem` (:meth:`CompiledProblem.worst_off`, built on first use): the
obstacles' terms of J1 lifted into variables, with the epigraph rows of
:func:`planner.formulation.problem.worst_off_rows` at level 1 and a bound on every term at level 2.

``s1 = 1 / (C_ref^2 V_ref^2 dt)`` (C_ref the largest severity constant present, V_ref the ego's
speed, dt one control interval: one interval of full contact is worth 1) makes IPOPT's
tolerances mean the same whatever the severity constants are, since J1 is proportional to C^2.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from planner.formulation.layout import SLOT_DYNAMIC, SLOT_STATIC, ConstraintLayout, ProblemKey, ProblemParams
from planner.formulation.problem import WORST_OFF_TIE, j1_quadrature, j2, trapezoid_weights, worst_off_rows
from planner.model.drivable import g_of_parameters, parameter_size
from planner.model.severity import SHAPE_ELLIPSE, SHAPE_RECTANGLE, obstacle_severity
from planner.model.vehicle import ACCEL, NU, NX, SPEED, STEERING, STEERING_CMD, lateral_acceleration, rk4_function
from planner.native import N_POSE, Kernels, compiled_kernels
from planner.options import IPOPT_DEFAULTS

# The deadline/iteration-cap callback runs in Python, so each call takes the GIL and, with another
# busy Python thread in the process, can wait for the interpreter's switch interval; calling it
# every few iterations bounds that (the deadline is then kept to within CALLBACK_STEP iterations).
# The rest of a solve runs without the GIL when it is called from a thread other than the main one:
# CasADi's Ctrl-C check (casadi::pythoncheckinterrupted, before every function evaluation) takes
# the GIL on the main thread only.
CALLBACK_STEP = 5


WORST_FLOOR = 1e-6
"""fl of the log form's rows ``log(J1_i + fl) - tau <= 0``, in units of the objective's J1 scale
(``1 / params.j1_scale``): the row of an obstacle no path touches stays finite."""
WORST_OFF_FORMS = ("linear", "log")
WORST_OFF_FORM = "linear"
"""The form of the worst-off level 1 that :class:`planner.solvers.node_solve.NodeSolver` solves
(:class:`WorstOffProblem`): linear in the epigraph variable.  The log form's slope
``1 / (J1_i + fl)`` grows to ``1 / fl`` where a term is tiny, so IPOPT keeps descending there; it is
kept for the tests that compare both forms' minima (docs/decisions.md, 'Worst-off on the node grid')."""


class Globals(NamedTuple):
    """The scalar parameters at the head of the parameter vector, by name (numbers or symbols).

    ``h`` control interval [s], ``wheelbase`` L [m], ``steering_lag`` Delta T [s]; the scales
    ``s1`` (J1), ``s2`` (J2) and ``s_a`` (integral of a^2); the objective weights ``w_sev``,
    ``w_steer``, ``w_acc``; ``g1`` the scale of the J1 constraint row of eq. (16).
    """

    h: Any
    wheelbase: Any
    steering_lag: Any
    s1: Any
    s2: Any
    s_a: Any
    w_sev: Any
    w_steer: Any
    w_acc: Any
    g1: Any

    @staticmethod
    def of(vector: Any) -> Globals:
        return Globals(*(vector[i] for i in range(N_GLOBAL)))


N_GLOBAL = len(Globals._fields)


def _sample_symbols(key: ProblemKey) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """The inputs ``(x[5], offsets, static, dyn)`` of one sample's severity."""
    return (ca.SX.sym("x", NX), ca.SX.sym("offs", key.n_points), ca.SX.sym("static", SLOT_STATIC * key.n_slots),
            ca.SX.sym("dyn", SLOT_DYNAMIC * key.n_slots))


def _slot_costs(key: ProblemKey, x: ca.SX, offs: ca.SX, static: ca.SX, dyn: ca.SX) -> list[ca.SX]:
    """``cs_i^2`` (integrand of eq. 12) of every slot at one sample, in slot order."""
    costs = []
    for i in range(key.n_slots):
        shape = SHAPE_ELLIPSE if i < key.n_ellipse else SHAPE_RECTANGLE
        a, b, d, c_val = (static[SLOT_STATIC * i + j] for j in range(SLOT_STATIC))
        xc, yc, ch, sh, vx, vy = (dyn[SLOT_DYNAMIC * i + j] for j in range(SLOT_DYNAMIC))
        costs.append(obstacle_severity(
            shape, x[0], x[1], x[2], x[3], [offs[k] for k in range(key.n_points)],
            xc, yc, ch, sh, vx, vy, a, b, d, c_val, squared=True,
        ))
    return costs


def sample_cost_function(key: ProblemKey) -> ca.Function:
    """``sum_i cs_i^2`` (integrand of eq. 12) at one sample: ``(x[5], offsets, static, dyn) -> c``.

    ``dyn`` holds the 6 sampled pose/velocity values of every slot at this sample's time.
    """
    x, offs, static, dyn = _sample_symbols(key)
    total: Any = 0
    for cost in _slot_costs(key, x, offs, static, dyn):
        total = total + cost
    return ca.Function("sample_cost", [x, offs, static, dyn], [total])


def slot_cost_function(key: ProblemKey) -> ca.Function:
    """Every slot's ``cs_i^2`` at one sample: ``(x[5], offsets, static, dyn) -> c (n_slots,)``."""
    x, offs, static, dyn = _sample_symbols(key)
    costs = _slot_costs(key, x, offs, static, dyn)
    return ca.Function("slot_costs", [x, offs, static, dyn], [ca.vertcat(*costs) if costs else ca.SX(0, 1)])


START_MODES: dict[str, dict[str, Any]] = {
    # from the interior, IPOPT's defaults: for seeds that are only rough guesses
    "cold": {},
    # from the given primal-dual point with a tiny barrier parameter instead of pushing the iterate
    # back into the interior: a re-plan after a small drag then takes a few iterations
    "warm": {
        "warm_start_init_point": "yes",
        "mu_init": 1e-6,
        "warm_start_bound_push": 1e-9,
        "warm_start_mult_bound_push": 1e-9,
        "warm_start_slack_bound_push": 1e-9,
    },
    # continuing a solve that was stopped early: its point is not yet near-optimal, so a moderate
    # barrier parameter (a cold restart could leave the basin the first iterations found)
    "resume": {
        "warm_start_init_point": "yes",
        "mu_init": 1e-3,
        "warm_start_bound_push": 1e-6,
        "warm_start_mult_bound_push": 1e-6,
        "warm_start_slack_bound_push": 1e-6,
    },
}


class CompiledProblem:
    """The parametric NLP of both levels for one :class:`ProblemKey`, built once.

    Shooting nodes sit at every quadrature sample: N intervals of M RK4 sub-steps each give
    ``NM + 1`` nodes, the controls constant over the M nodes of an interval.  The severity of
    eq. (12) is evaluated at the node states themselves (trapezoidal rule with uniform interior
    weights, which the optimiser cannot exploit by hiding a peak between low-weight samples), so
    its Hessian is block-diagonal and cheap.

    Decision vector ``w = [vec(X) (5 x (NM+1), column-major); vec(U) (2 x N)]``.
    Constraints ``g = [continuity (5NM); lateral acceleration at nodes 1..NM (NM);
    drivable area at nodes 1..NM (K NM, only with one); g1 * J1]`` (:class:`ConstraintLayout`).
    """

    def __init__(self, key: ProblemKey, ipopt_options: dict[str, Any] | None = None, kernel: str = "auto",
                 kernel_cache: str | None = None) -> None:
        """``kernel``: "auto" evaluates the severity with compiled C kernels when a compiler is
        available (:mod:`planner.native`), "sx" always with CasADi's SX functions."""
        self._sizes(key)
        sample_cost = sample_cost_function(key)
        layout = (key.n_ellipse, key.n_rect, key.n_points)
        kern = None if kernel == "sx" else compiled_kernels(layout, sample_cost, kernel_cache)
        self._derivatives: dict[str, ca.Function] = {}
        if kern is None:
            self._nlp, self.j1_function = self._assemble_sx(sample_cost)
        else:
            self._nlp, self.j1_function, self._derivatives = self._assemble_kernel(kern)
        self.kernel = "sx" if kern is None else "c"
        self.terms_function = self._slot_terms_function()
        self._settings = (ipopt_options, kernel, kernel_cache)
        self._worst_off: dict[str, WorstOffProblem] = {}
        self._worst_off_lock = threading.Lock()
        self._start(ipopt_options)

    def _sizes(self, key: ProblemKey) -> None:
        """The sizes of today's NLP of ``key``: decision vector, rows, parameters."""
        self.key = key
        nm = key.steps * key.substeps
        self.n_nodes = nm + 1
        self.n_w = NX * (nm + 1) + NU * key.steps
        self.n_g = NX * nm + nm + key.n_drivable * nm + 1
        self.n_drv = parameter_size(key.n_discs, key.n_segments)
        self.n_p = (N_GLOBAL + key.n_points + SLOT_STATIC * key.n_slots + SLOT_DYNAMIC * key.n_slots * (nm + 1)
                    + self.n_drv)
        self.layout = ConstraintLayout.for_key(key)
        self._weights = trapezoid_weights(nm + 1)  # of the J1 quadrature, eq. (12)

    def _start(self, ipopt_options: dict[str, Any] | None) -> None:
        """IPOPT's options and the pool of instances, with one cold instance built now."""
        self._ipopt = {**IPOPT_DEFAULTS, **(ipopt_options or {})}
        self._idle: dict[str, list[_Instance]] = {mode: [] for mode in START_MODES}
        self._lock = threading.Lock()
        self._idle["cold"].append(self._new_instance("cold"))

    def _slot_terms_function(self) -> ca.Function:
        """``(w, p) -> (n_slots,)``: every slot's term of J1 (eq. 12) on this grid's quadrature (they sum
        to :attr:`j1_function`'s J1 up to rounding)."""
        X = ca.SX.sym("X", NX, self.n_nodes)
        U = ca.SX.sym("U", NU, self.key.steps)
        p = ca.SX.sym("p", self.n_p)
        glob, offs, static, dyn, _ = self._split_p(p)
        hs = Globals.of(glob).h / self.key.substeps
        if self.key.n_slots:
            costs = slot_cost_function(self.key).map(self.n_nodes)(X, offs, static, dyn)  # (n_slots, nn)
            terms = hs * ca.mtimes(costs, ca.DM(self._weights))
        else:
            terms = ca.SX(0, 1)
        return ca.Function("slot_terms", [ca.vertcat(ca.vec(X), ca.vec(U)), p], [terms])

    def worst_off(self, form: str = WORST_OFF_FORM) -> WorstOffProblem:
        """The worst-off principle's NLP of this key in ``form`` (:class:`WorstOffProblem`), built on first
        use and kept with this problem, so the compiled problems of the total principle keep their cache key."""
        with self._worst_off_lock:
            if form not in self._worst_off:
                ipopt_options, kernel, kernel_cache = self._settings
                self._worst_off[form] = WorstOffProblem(self, ipopt_options, kernel, kernel_cache, form)
            return self._worst_off[form]

    def _dynamics(self, X: Any, U: Any, glob: Any, drv: Any = None) -> tuple[Any, Any]:
        """Path rows (continuity residuals, lateral accelerations, drivable area) and the control
        terms of the objective.

        The control terms are J2 of eq. (15) and the same integral of a^2, weighted and scaled.
        ``drv``: the drivable-area parameter block (only when the key has segment slots).
        """
        m, nm = self.key.substeps, self.n_nodes - 1
        g = Globals.of(glob)
        u_nodes = ca.repmat(U, m, 1).reshape((NU, nm))  # control of node j is U[:, j // m]
        xn = rk4_function(1).map(nm)(X[:, :nm], u_nodes, ca.vertcat(g.wheelbase, g.steering_lag), g.h / m)
        continuity = ca.vec(xn - X[:, 1:])
        lateral = ca.vec(lateral_acceleration(X[SPEED, 1:], X[STEERING, 1:], g.wheelbase))
        controls = g.w_steer * g.s2 * j2(U[STEERING_CMD, :], g.h) + g.w_acc * g.s_a * j2(U[ACCEL, :], g.h)
        rows = ca.vertcat(continuity, lateral)
        if self.key.n_drivable:
            rows = ca.vertcat(rows, self._drivable_rows(X, drv))
        return rows, controls

    def _drivable_rows(self, X: Any, drv: Any) -> Any:
        """``g <= 0`` of every body disc at nodes 1..NM, node-major (the formula of :mod:`planner.model.drivable`)."""
        k, nm = self.key, self.n_nodes - 1
        x, y, h = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("heading")
        block = ca.SX.sym("drivable", self.n_drv)
        one = ca.Function("drivable", [x, y, h, block],
                          [ca.vertcat(*g_of_parameters(x, y, h, block, k.n_discs, k.n_segments))])
        rows = one.map(nm)(X[0, 1:], X[1, 1:], X[2, 1:], drv)  # (K, NM): one column per node
        return ca.vec(rows)

    def _split_p(self, p: Any) -> tuple[Any, Any, Any, Any, Any]:
        """Globals, footprint offsets, static and dynamic slot data, drivable block (None without one)."""
        k = self.key
        i1 = N_GLOBAL + k.n_points
        i2 = i1 + SLOT_STATIC * k.n_slots
        i3 = i2 + SLOT_DYNAMIC * k.n_slots * self.n_nodes
        dyn = ca.reshape(p[i2:i3], SLOT_DYNAMIC * k.n_slots, self.n_nodes)
        return p[:N_GLOBAL], p[N_GLOBAL:i1], p[i1:i2], dyn, (p[i3:] if self.n_drv else None)

    def _assemble_sx(self, sample_cost: ca.Function) -> tuple[dict[str, Any], ca.Function]:
        """The whole NLP as one expanded SX graph; IPOPT's interface derives the rest."""
        X = ca.SX.sym("X", NX, self.n_nodes)
        U = ca.SX.sym("U", NU, self.key.steps)
        p = ca.SX.sym("p", self.n_p)
        glob, offs, static, dyn, drv = self._split_p(p)
        g = Globals.of(glob)
        hs = g.h / self.key.substeps
        s1, w_sev, g1 = g.s1, g.w_sev, g.g1
        cost = sample_cost.map(self.n_nodes)(X, offs, static, dyn)
        j1 = j1_quadrature(cost, hs)
        rows, controls = self._dynamics(X, U, glob, drv)
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        nlp = {"x": w, "p": p, "f": w_sev * s1 * j1 + controls, "g": ca.vertcat(rows, g1 * j1)}
        return nlp, ca.Function("j1", [w, p], [j1, cost])

    def _dynamics_functions(self) -> tuple[ca.Function, ca.Function, ca.Function, ca.Function]:
        """The SX part of the kernel assembly, in the base decision vector: ``dyn0`` the path rows,
        ``dyn1`` the control terms' gradient and the rows' Jacobian, ``dyn2`` their Hessian (upper
        triangle, weighted by ``lam_f`` and the rows' multipliers), ``ctl0`` the control terms."""
        Xs = ca.SX.sym("X", NX, self.n_nodes)
        Us = ca.SX.sym("U", NU, self.key.steps)
        gs = ca.SX.sym("glob", N_GLOBAL)
        ds = ca.SX.sym("drivable", self.n_drv)
        ws = ca.vertcat(ca.vec(Xs), ca.vec(Us))
        g_dyn, controls = self._dynamics(Xs, Us, gs, ds)
        ins = [ws, gs, ds] if self.n_drv else [ws, gs]  # without a drivable area: today's functions
        lam_fs = ca.SX.sym("lam_f")
        lam_ds = ca.SX.sym("lam_dyn", g_dyn.numel())
        hess_dyn = ca.triu(ca.hessian(lam_fs * controls + ca.dot(lam_ds, g_dyn), ws)[0])
        ctl0 = ca.Function("ctl0", [ws, gs], [controls])
        dyn0 = ca.Function("dyn0", ins, [g_dyn])
        dyn1 = ca.Function("dyn1", ins, [ca.gradient(controls, ws), ca.jacobian(g_dyn, ws)])
        dyn2 = ca.Function("dyn2", [*ins, lam_fs, lam_ds], [hess_dyn])
        return dyn0, dyn1, dyn2, ctl0

    def _assemble_kernel(self, kern: Kernels) -> tuple[dict[str, Any], ca.Function, dict[str, ca.Function]]:
        """The NLP over compiled severity kernels, with its derivatives written out.

        The dynamics, the lateral-acceleration rows, the drivable-area rows (when the key has any:
        they depend on x, y, heading only) and the control terms are small SX graphs differentiated
        by CasADi.  The severity part is ``J1 = hs * sum_j w_j c(x_j)``: its
        gradient places ``hs w_j dc/dx_j`` at node j's pose, and its Hessian is block-diagonal,
        ``kappa hs w_j d2c/dx_j2`` with ``kappa = lam_f w_sev s1 + lam_J1 g1`` (the objective's
        weight plus the J1 row's multiplier), laid out directly as the nonzeros of a fixed
        block-diagonal sparsity.  A test compares all of it with the SX assembly.
        """
        nn, n_u = self.n_nodes, NU * self.key.steps
        dyn0, dyn1, dyn2, ctl0 = self._dynamics_functions()
        # -- MX assembly around the mapped kernels
        w = ca.MX.sym("x", self.n_w)
        p = ca.MX.sym("p", self.n_p)
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", self.n_g)
        glob, offs, static, dyn, drv = self._split_p(p)
        dargs = (w, glob, drv) if self.n_drv else (w, glob)
        g = Globals.of(glob)
        hs = g.h / self.key.substeps
        s1, w_sev, g1 = g.s1, g.w_sev, g.g1
        X = ca.reshape(w[: NX * nn], NX, nn)
        args = (X, offs, static, dyn)
        wts = ca.DM(self._weights)

        def j1_of(c_row: ca.MX) -> ca.MX:
            j1: ca.MX = j1_quadrature(c_row, hs)
            return j1

        def dj1_dw(grad: ca.MX) -> ca.MX:  # (4, nn) pose gradients -> (n_w, 1)
            scaled = grad * ca.repmat(hs * wts.T, N_POSE, 1)
            return ca.vertcat(ca.vec(ca.vertcat(scaled, ca.MX(NX - N_POSE, nn))), ca.MX(n_u, 1))

        c0 = kern.value.map(nn)(*args)
        j1 = j1_of(c0)
        nlp = {"x": w, "p": p, "f": w_sev * s1 * j1 + ctl0(w, glob), "g": ca.vertcat(dyn0(*dargs), g1 * j1)}

        c1, grad1 = kern.gradient.map(nn)(*args)
        gc1, jac_dyn1 = dyn1(*dargs)
        controls1, g_dyn1 = ctl0(w, glob), dyn0(*dargs)
        j1_1, d1 = j1_of(c1), dj1_dw(grad1)
        grad_f = ca.Function("nlp_grad_f", [w, p], [w_sev * s1 * j1_1 + controls1, w_sev * s1 * d1 + gc1],
                             ["x", "p"], ["f", "grad_f_x"])
        jac_g = ca.Function("nlp_jac_g", [w, p], [ca.vertcat(g_dyn1, g1 * j1_1), ca.vertcat(jac_dyn1, g1 * d1.T)],
                            ["x", "p"], ["g", "jac_g_x"])

        _, _, hess2 = kern.hessian.map(nn)(*args)  # (4, 4 nn): block j in columns 4j..4j+3
        kappa = (lam_f * w_sev * s1 + lam_g[-1] * g1) * hs
        scale = ca.repmat(ca.DM(np.repeat(self._weights, N_POSE)).T, N_POSE, 1)
        block = ca.diagcat(ca.Sparsity.dense(N_POSE, N_POSE), ca.Sparsity(NX - N_POSE, NX - N_POSE))
        pattern = ca.diagcat(*([block] * nn), ca.Sparsity(n_u, n_u))
        hess_sev = ca.MX(pattern, ca.vec(kappa * hess2 * scale))
        hess = ca.triu(hess_sev) + dyn2(*dargs, lam_f, lam_g[:-1])
        hess_lag = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [hess],
                               ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        j1_function = ca.Function("j1", [w, p], [j1, c0])
        return nlp, j1_function, {"grad_f": grad_f, "jac_g": jac_g, "hess_lag": hess_lag}

    def _new_instance(self, mode: str) -> _Instance:
        """A fresh IPOPT instance.  The derivative functions (the costly part: building the exact
        Hessian takes seconds) are built by the first instance and shared by all later ones; CasADi
        evaluates a shared SX function re-entrantly (each caller brings its own work memory), which a
        test checks by comparing parallel with sequential solves."""
        callback = _DeadlineCallback(self.n_w, self.n_g, self.n_p)
        ipopt = {**self._ipopt, **START_MODES[mode]}
        opts: dict[str, Any] = {"print_time": False, "error_on_fail": False, "iteration_callback": callback,
                                "iteration_callback_step": CALLBACK_STEP,
                                "ipopt": ipopt, "calc_lam_p": False, "no_nlp_grad": True, **self._derivatives}
        solver = ca.nlpsol("csplan", "ipopt", self._nlp, opts)
        if not self._derivatives:
            self._derivatives = {opt: solver.get_function(name) for opt, name in
                                 (("grad_f", "nlp_grad_f"), ("jac_g", "nlp_jac_g"), ("hess_lag", "nlp_hess_l"))}
        return _Instance(solver, callback)

    @contextmanager
    def checkout(self, wall_s: float, mode: str = "cold", max_iter: int | None = None) -> Iterator[ca.Function]:
        """An IPOPT instance for this thread alone, stopping after ``wall_s`` seconds.

        One CasADi ``nlpsol`` must not run in two threads at once (it crashes), so concurrent
        solves each take their own instance; instances are created on demand and reused.
        ``mode``: how the instance starts (:data:`START_MODES`): "cold" from the interior, "warm"
        and "resume" from the given multipliers with a small or moderate barrier parameter.  ``max_iter``
        stops the solve after that many iterations (rounded up to a multiple of ``CALLBACK_STEP``).
        """
        with self._lock:
            idle = self._idle[mode]
            inst = idle.pop() if idle else None
            if inst is None:
                inst = self._new_instance(mode)  # under the lock: the first one publishes the derivatives
        inst.callback.arm(time.perf_counter() + wall_s, max_iter)
        try:
            yield inst.solver
        finally:
            inst.callback.arm(None, None)
            with self._lock:
                self._idle[mode].append(inst)

    # -- packing -------------------------------------------------------------------------------
    def pack(self, params: ProblemParams, weights: tuple[float, float, float], j1_row_scale: float = 1.0) -> np.ndarray:
        """The parameter vector in the order the NLP expects.

        ``weights`` = (w_sev, w_steer, w_acc); ``j1_row_scale`` multiplies the J1 row of g, so
        the bound of eq. (16) can be given as 1 and IPOPT's constraint tolerance is relative.
        """
        glob = list(Globals(params.dt, params.wheelbase, params.steering_lag, params.j1_scale, params.j2_scale,
                            params.accel_scale, *weights, j1_row_scale))
        static = params.slots.static.reshape(-1)  # slot-major: a, b, d, C per slot
        dyn = params.slots.dynamic.reshape(self.n_nodes, -1)  # node-major: (slot, field) per node
        drv = np.asarray(params.drivable, dtype=float).reshape(-1)
        if drv.size != self.n_drv:
            raise ValueError(f"the drivable-area block has {drv.size} values, the problem takes {self.n_drv}")
        return np.concatenate([glob, params.offsets, static, dyn.reshape(-1), drv])

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Node states (NM+1, 5) and controls (N, 2) from a decision vector
        (:func:`planner.formulation.layout.join_decision`)."""
        xs = w[: NX * self.n_nodes].reshape(self.n_nodes, NX)
        us = w[NX * self.n_nodes :].reshape(self.key.steps, NU)
        return xs, us


class WorstOffProblem(CompiledProblem):
    """Both levels of the worst-off principle (:func:`planner.formulation.problem.principle_objective`)
    on the node grid of ``base.key``: ``base``'s NLP with the obstacles' terms of J1 lifted into variables.

    Decision vector ``[w of base; z (G); tau]``; rows ``[base's rows; q J1_(i) - z_i <= 0 (G);
    the epigraph rows (G)]`` (:func:`~planner.formulation.problem.worst_off_rows`); parameters
    ``[base's; q; the membership (G x n_slots, column-major)]``, ``J1_(i) = sum_s m_is J1_s`` the term of
    group i, whose slots hold one obstacle.  ``G = max(n_slots, 1)``: an obstacle has at least one slot,
    so the groups of every scene of the key fit (unused groups are empty, their rows inactive) and
    the key alone fixes the structure.

    * Level 1, ``q = s1``, so that ``z_i = s1 J1_i`` at a solution, in one of two ``form`` s (plus the
      control terms of :meth:`_dynamics`):

      - "log": minimise ``w_sev ((1 - rho) tau + rho log(sum_i z_i + fl))`` subject to
        ``log(z_i + fl) - tau <= 0``: ``tau = log(s1 J1_worst + fl)``, the logarithm of
        :func:`~planner.formulation.problem.principle_objective` (floored) on the objective's scale;
      - "linear": minimise ``w_sev ((1 - rho) tau + rho sum_i z_i)`` subject to ``z_i - tau <= 0``:
        ``tau = s1 J1_worst``, the largest term with the total breaking ties, linear in the J1 scale.

      The lifting keeps the Hessian as sparse as ``base``'s (per-node severity blocks and a G x G block),
      where ``log J1_i`` of the node states would add a dense rank-one term over every node's pose.
    * Level 2 (either form): ``z`` fixed at 1, ``tau`` at 0, the epigraph rows unbounded,
      ``q = 1 / worst_bound``: the group rows read ``J1_i / worst_bound <= 1`` (a relative tolerance,
      as base's J1 row).
    """

    def __init__(self, base: CompiledProblem, ipopt_options: dict[str, Any] | None = None, kernel: str = "auto",
                 kernel_cache: str | None = None, form: str = WORST_OFF_FORM) -> None:
        if form not in WORST_OFF_FORMS:
            raise ValueError(f"unknown form {form!r} of the worst-off problem; known: {', '.join(WORST_OFF_FORMS)}")
        key = base.key
        self._sizes(key)
        self.base, self.form = base, form
        self.groups = max(key.n_slots, 1)
        self.n_base_w, self.n_base_g, self.n_base_p = self.n_w, self.n_g, self.n_p
        self.n_w += self.groups + 1
        self.n_g += 2 * self.groups
        self.n_p += 1 + self.groups * key.n_slots
        self.z = slice(self.n_base_w, self.n_base_w + self.groups)
        self.group_rows = slice(self.n_base_g, self.n_base_g + self.groups)
        self.epigraph_rows = slice(self.n_base_g + self.groups, self.n_g)
        kerns = None if kernel == "sx" or not key.n_slots else self._slot_kernels(kernel_cache)
        self._derivatives = {}
        if kerns is None:
            self._nlp = self._assemble_worst_sx()
        else:
            self._nlp, self._derivatives = self._assemble_worst_kernel(kerns)
        self.kernel = "sx" if kerns is None else "c"
        wb, pv = ca.MX.sym("w", self.n_base_w), ca.MX.sym("p", self.n_p)
        self.j1_function = ca.Function("j1", [wb, pv], base.j1_function.call([wb, pv[: self.n_base_p]]))
        self.terms_function = ca.Function("slot_terms", [wb, pv],
                                          base.terms_function.call([wb, pv[: self.n_base_p]]))
        self._settings = (ipopt_options, kernel, kernel_cache)
        self._worst_off = {form: self}
        self._worst_off_lock = threading.Lock()
        self._start(ipopt_options)

    def start_tau(self, z0: np.ndarray) -> float:
        """``tau`` on the largest epigraph row at a start whose lifted terms are ``z0``."""
        return float(np.max(np.log(z0 + WORST_FLOOR) if self.form == "log" else z0))

    def membership(self, slot_obstacle: np.ndarray) -> np.ndarray:
        """(G, n_slots): 1 where slot s belongs to obstacle i (``slot_obstacle[s] = i``; -1: an empty slot)."""
        owner = np.asarray(slot_obstacle, dtype=np.int64)
        if owner.shape != (self.key.n_slots,) or owner.max(initial=-1) >= self.groups:
            raise ValueError(f"the slot -> obstacle map has shape {owner.shape} and values up to "
                             f"{owner.max(initial=-1)}; the problem has {self.key.n_slots} slots, {self.groups} groups")
        m = np.zeros((self.groups, self.key.n_slots))
        used = owner >= 0
        m[owner[used], np.flatnonzero(used)] = 1.0
        return m

    def pack_groups(self, base_p: np.ndarray, group_row_scale: float, membership: np.ndarray) -> np.ndarray:
        """The parameter vector: ``base_p`` (:meth:`pack`), ``q`` and the membership (:meth:`membership`)."""
        return np.concatenate([base_p, [group_row_scale], np.asarray(membership, dtype=float).reshape(-1, order="F")])

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return super().split(w[: self.n_base_w])

    def _slot_kernels(self, kernel_cache: str | None) -> list[Kernels | None] | None:
        """The compiled kernels of one ellipse slot and of one rectangle slot (None for a shape
        without slots), or None where compiling fails (the SX assembly is used)."""
        out: list[Kernels | None] = []
        for n_e, n_r, count in ((1, 0, self.key.n_ellipse), (0, 1, self.key.n_rect)):
            one = ProblemKey(1, 1, n_e, n_r, self.key.n_points)
            kern = compiled_kernels((n_e, n_r, one.n_points), sample_cost_function(one), kernel_cache) \
                if count else None
            if count and kern is None:
                return None
            out.append(kern)
        return out

    def _unpack(self, w: Any, p: Any) -> tuple[Any, Any, Any, Any, Any, Any]:
        """Base decision vector, z, tau, base parameters, q, membership (G x n_slots)."""
        nb, g = self.n_base_w, self.groups
        membership = ca.reshape(p[self.n_base_p + 1:], g, self.key.n_slots)
        return w[:nb], w[nb:nb + g], w[nb + g], p[: self.n_base_p], p[self.n_base_p], membership

    def _lifted(self) -> tuple[ca.Function, ca.Function, ca.Function]:
        """The objective and the rows in ``(z, tau)``: ``(zt, w_sev) -> f``, ``(zt, terms, q) -> rows``
        and ``(zt, w_sev, lam_f, lam_rows) -> triu Hessian``, with their first derivatives."""
        zt = ca.SX.sym("zt", self.groups + 1)
        z, tau = zt[: self.groups], zt[self.groups]
        terms, q, w_sev = ca.SX.sym("terms", self.groups), ca.SX.sym("q"), ca.SX.sym("w_sev")
        lam_f, lam = ca.SX.sym("lam_f"), ca.SX.sym("lam", 2 * self.groups)
        if self.form == "log":
            f = w_sev * ((1.0 - WORST_OFF_TIE) * tau + WORST_OFF_TIE * ca.log(ca.sum1(z) + WORST_FLOOR))
            rows = ca.vertcat(q * terms - z, worst_off_rows(ca.log(z + WORST_FLOOR), tau))
        else:
            f = w_sev * ((1.0 - WORST_OFF_TIE) * tau + WORST_OFF_TIE * ca.sum1(z))
            rows = ca.vertcat(q * terms - z, worst_off_rows(z, tau))
        hess = ca.triu(ca.hessian(lam_f * f + ca.dot(lam, rows), zt)[0])
        return (ca.Function("lift_f", [zt, w_sev], [f, ca.gradient(f, zt)]),
                ca.Function("lift_g", [zt, terms, q], [rows, ca.jacobian(rows, zt)]),
                ca.Function("lift_h", [zt, w_sev, lam_f, lam], [hess]))

    def _assemble_worst_sx(self) -> dict[str, Any]:
        """The whole NLP as one SX graph; IPOPT's interface derives the rest."""
        X = ca.SX.sym("X", NX, self.n_nodes)
        U = ca.SX.sym("U", NU, self.key.steps)
        zt = ca.SX.sym("zt", self.groups + 1)
        p = ca.SX.sym("p", self.n_p)
        w = ca.vertcat(ca.vec(X), ca.vec(U), zt)
        _, _, _, pb, q, membership = self._unpack(w, p)
        glob, offs, static, dyn, drv = self._split_p(pb)
        g = Globals.of(glob)
        if self.key.n_slots:
            costs = slot_cost_function(self.key).map(self.n_nodes)(X, offs, static, dyn)
            j1_slots = g.h / self.key.substeps * ca.mtimes(costs, ca.DM(self._weights))
        else:
            j1_slots = ca.SX(0, 1)
        rows, controls = self._dynamics(X, U, glob, drv)
        lift_f, lift_g, _ = self._lifted()
        f = lift_f(zt, g.w_sev)[0] + controls
        lifted = lift_g(zt, ca.mtimes(membership, j1_slots), q)[0]
        # densified: without slots the J1 row is a structural zero, and IPOPT takes only dense rows
        return {"x": w, "p": p, "f": f, "g": ca.densify(ca.vertcat(rows, g.g1 * ca.sum1(j1_slots), lifted))}

    def _mapped(self, fn: ca.Function, lo: int, hi: int, X: Any, offs: Any, static: Any, dyn: Any) -> list[Any]:
        """``fn`` (a one-slot kernel) at every node of the slots ``lo..hi-1``, slot-major columns."""
        nn = self.n_nodes
        st = ca.horzcat(*[ca.repmat(static[SLOT_STATIC * s:SLOT_STATIC * (s + 1)], 1, nn) for s in range(lo, hi)])
        dy = ca.horzcat(*[dyn[SLOT_DYNAMIC * s:SLOT_DYNAMIC * (s + 1), :] for s in range(lo, hi)])
        out: list[Any] = fn.map((hi - lo) * nn)(ca.repmat(X, 1, hi - lo), offs, st, dy)
        return out if isinstance(out, (list, tuple)) else [out]

    def _shapes(self, kerns: list[Kernels | None]) -> list[tuple[Kernels, int, int]]:
        """Each present shape's kernel with its slot range."""
        ranges = ((0, self.key.n_ellipse), (self.key.n_ellipse, self.key.n_slots))
        return [(k, lo, hi) for k, (lo, hi) in zip(kerns, ranges, strict=True) if k is not None and hi > lo]

    def _slot_parts(self, kerns: list[Kernels | None], order: int, w: Any, p: Any) -> dict[str, Any]:
        """The slots' J1 terms (1, n_slots) and, for ``order`` >= 1, their gradients (n_base_w, n_slots)
        and, for ``order`` 2, their per-node pose Hessians: (16 nn, n_slots), column s the (4, 4 nn) blocks
        of slot s, unscaled by the quadrature weights."""
        nn, n_u = self.n_nodes, NU * self.key.steps
        _, _, _, pb, _, _ = self._unpack(w, p)
        glob, offs, static, dyn, _ = self._split_p(pb)
        hs = Globals.of(glob).h / self.key.substeps
        X = ca.reshape(w[: NX * nn], NX, nn)
        wts = ca.DM(self._weights)
        terms, grads, hessians = [], [], []
        for kern, lo, hi in self._shapes(kerns):
            fn = (kern.value, kern.gradient, kern.hessian)[order]
            out = self._mapped(fn, lo, hi, X, offs, static, dyn)
            n = hi - lo
            terms.append(hs * ca.mtimes(wts.T, ca.reshape(out[0], nn, n)))
            if order >= 1:
                scaled = out[1] * ca.repmat(hs * wts.T, N_POSE, n)
                grads.append(ca.reshape(ca.vertcat(scaled, ca.MX(NX - N_POSE, n * nn)), NX * nn, n))
            if order == 2:
                hessians.append(ca.reshape(out[2], N_POSE * N_POSE * nn, n))
        parts = {"terms": ca.horzcat(*terms)}
        if order >= 1:
            parts["grad"] = ca.vertcat(ca.horzcat(*grads), ca.MX(n_u, self.key.n_slots))
        if order == 2:
            parts["hess"] = ca.horzcat(*hessians)
        return parts

    def _assemble_worst_kernel(self, kerns: list[Kernels | None]) -> tuple[dict[str, Any], dict[str, ca.Function]]:
        """The NLP over the one-slot compiled kernels, with its derivatives written out (as
        :meth:`_assemble_kernel`; a test compares them with :meth:`_assemble_worst_sx`)."""
        nb, gl = self.n_base_w, self.groups
        dyn0, dyn1, dyn2, ctl0 = self._dynamics_functions()
        lift_f, lift_g, lift_h = self._lifted()
        w, p = ca.MX.sym("x", self.n_w), ca.MX.sym("p", self.n_p)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", self.n_g)
        wb, _, _, pb, q, membership = self._unpack(w, p)
        zt = w[nb:]
        glob, _, _, _, drv = self._split_p(pb)
        dargs = (wb, glob, drv) if self.n_drv else (wb, glob)
        g = Globals.of(glob)

        def rows(parts: dict[str, Any]) -> tuple[Any, Any]:
            j1 = ca.sum2(parts["terms"])
            lifted = lift_g(zt, ca.mtimes(membership, parts["terms"].T), q)
            return ca.vertcat(dyn0(*dargs), g.g1 * j1, lifted[0]), lifted[1]

        p0 = self._slot_parts(kerns, 0, w, p)
        nlp = {"x": w, "p": p, "f": lift_f(zt, g.w_sev)[0] + ctl0(wb, glob), "g": rows(p0)[0]}
        f1, df1 = lift_f(zt, g.w_sev)
        gc1, jac_dyn1 = dyn1(*dargs)
        grad_f = ca.Function("nlp_grad_f", [w, p], [f1 + ctl0(wb, glob), ca.vertcat(gc1, df1)],
                             ["x", "p"], ["f", "grad_f_x"])
        p1 = self._slot_parts(kerns, 1, w, p)
        g1_rows, jac_lift = rows(p1)
        jac_base = ca.vertcat(jac_dyn1, g.g1 * ca.sum2(p1["grad"]).T, q * ca.mtimes(membership, p1["grad"].T))
        jac = ca.horzcat(jac_base, ca.vertcat(ca.MX(self.n_base_g, gl + 1), jac_lift[:gl, :]))
        jac = ca.vertcat(jac, ca.horzcat(ca.MX(gl, nb), jac_lift[gl:, :]))
        jac_g = ca.Function("nlp_jac_g", [w, p], [g1_rows, jac], ["x", "p"], ["g", "jac_g_x"])
        hess = self._worst_hessian(kerns, w, p, lam_f, lam_g, dargs, dyn2, lift_h)
        hess_lag = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [hess],
                               ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        return nlp, {"grad_f": grad_f, "jac_g": jac_g, "hess_lag": hess_lag}

    def _worst_hessian(self, kerns: list[Kernels | None], w: Any, p: Any, lam_f: Any, lam_g: Any,
                       dargs: tuple[Any, ...], dyn2: ca.Function, lift_h: ca.Function) -> Any:
        """The Lagrangian's Hessian (upper triangle): the severity blocks of every node, weighted per
        slot by ``hs (lam_J1 g1 + q (M^T lam_groups)_s)``, base's dynamics and the lifted (z, tau) block."""
        nn, nb, gl, nbg = self.n_nodes, self.n_base_w, self.groups, self.n_base_g
        _, _, _, pb, q, membership = self._unpack(w, p)
        glob = self._split_p(pb)[0]
        g = Globals.of(glob)
        hs = g.h / self.key.substeps
        kappa = hs * (lam_g[nbg - 1] * g.g1 + q * ca.mtimes(membership.T, lam_g[self.group_rows]))
        parts = self._slot_parts(kerns, 2, w, p)
        blocks = ca.reshape(ca.mtimes(parts["hess"], kappa), N_POSE, N_POSE * nn)
        scale = ca.repmat(ca.DM(np.repeat(self._weights, N_POSE)).T, N_POSE, 1)
        block = ca.diagcat(ca.Sparsity.dense(N_POSE, N_POSE), ca.Sparsity(NX - N_POSE, NX - N_POSE))
        pattern = ca.diagcat(*([block] * nn), ca.Sparsity(nb - NX * nn, nb - NX * nn))
        hess_sev = ca.triu(ca.MX(pattern, ca.vec(blocks * scale)))
        base = hess_sev + dyn2(*dargs, lam_f, lam_g[: nbg - 1])
        lifted = lift_h(w[nb:], g.w_sev, lam_f, lam_g[nbg:])
        return ca.diagcat(base, lifted) if gl else base


@dataclass
class _Instance:
    solver: ca.Function
    callback: _DeadlineCallback


class _DeadlineCallback(ca.Callback):
    """IPOPT iteration callback that asks the solver to stop once ``deadline`` has passed or
    ``max_iter`` iterations are done (IPOPT then reports ``User_Requested_Stop``)."""

    def __init__(self, n_w: int, n_g: int, n_p: int) -> None:
        ca.Callback.__init__(self)
        self._sizes = {"x": n_w, "f": 1, "g": n_g, "lam_x": n_w, "lam_g": n_g, "lam_p": n_p}
        self.deadline: float | None = None
        self.max_iter: int | None = None
        self.calls = 0
        self.construct("deadline", {})

    def arm(self, deadline: float | None, max_iter: int | None) -> None:
        self.deadline, self.max_iter, self.calls = deadline, max_iter, 0

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        n = self._sizes[ca.nlpsol_out(i)]
        return ca.Sparsity.dense(n, 1)

    def eval(self, arg: Sequence[ca.DM]) -> list[Any]:
        # called at iterations 0, k, 2k, ... (k = CALLBACK_STEP)
        done = self.calls * CALLBACK_STEP
        self.calls += 1
        at, cap = self.deadline, self.max_iter
        late = at is not None and time.perf_counter() > at
        return [1 if late or (cap is not None and done >= cap) else 0]
