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
from planner.formulation.problem import j1_quadrature, j2, trapezoid_weights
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


def sample_cost_function(key: ProblemKey) -> ca.Function:
    """``sum_i cs_i^2`` (integrand of eq. 12) at one sample: ``(x[5], offsets, static, dyn) -> c``.

    ``dyn`` holds the 6 sampled pose/velocity values of every slot at this sample's time.
    """
    x = ca.SX.sym("x", NX)
    offs = ca.SX.sym("offs", key.n_points)
    static = ca.SX.sym("static", SLOT_STATIC * key.n_slots)
    dyn = ca.SX.sym("dyn", SLOT_DYNAMIC * key.n_slots)
    total = 0
    for i in range(key.n_slots):
        shape = SHAPE_ELLIPSE if i < key.n_ellipse else SHAPE_RECTANGLE
        a, b, d, c_val = (static[SLOT_STATIC * i + j] for j in range(SLOT_STATIC))
        xc, yc, ch, sh, vx, vy = (dyn[SLOT_DYNAMIC * i + j] for j in range(SLOT_DYNAMIC))
        total = total + obstacle_severity(
            shape, x[0], x[1], x[2], x[3], [offs[k] for k in range(key.n_points)],
            xc, yc, ch, sh, vx, vy, a, b, d, c_val, squared=True,
        )
    return ca.Function("sample_cost", [x, offs, static, dyn], [total])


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
        sample_cost = sample_cost_function(key)
        layout = (key.n_ellipse, key.n_rect, key.n_points)
        kern = None if kernel == "sx" else compiled_kernels(layout, sample_cost, kernel_cache)
        self._derivatives: dict[str, ca.Function] = {}
        if kern is None:
            self._nlp, self.j1_function = self._assemble_sx(sample_cost)
        else:
            self._nlp, self.j1_function, self._derivatives = self._assemble_kernel(kern)
        self.kernel = "sx" if kern is None else "c"
        self._ipopt = {**IPOPT_DEFAULTS, **(ipopt_options or {})}
        self._idle: dict[str, list[_Instance]] = {mode: [] for mode in START_MODES}
        self._lock = threading.Lock()
        self._idle["cold"].append(self._new_instance("cold"))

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
        # -- SX part: dynamics and controls
        Xs = ca.SX.sym("X", NX, nn)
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
