"""The stage functions of the 36-stage OCP, eqs. (6)–(12), as CasADi functions compiled once.

The local solver (:mod:`planner.stage_ocp`) sees the problem as a chain of N stages.  Stage k maps
``(x_k, u_k)`` by M classical RK4 sub-steps of eqs. (7)–(11) to ``x_{k+1} = F(x_k, u_k)``; the
quadrature of eq. (12) samples the integrand at the start of every sub-step (sample ``j = kM + i``)
and once more at ``x_N`` (trapezoid weights, exactly the samples and weights of the old planner's
``j1_function``).  The integrand at a sample is written as a *residual*: with the relative velocity
``(rx, ry) = v (cos phi, sin phi) - v_o`` the pair ``r_i = C_i f_i (rx, ry)`` of obstacle i
satisfies ``cs_i^2 = |r_i|^2`` (eq. (6) squared), so J1 is a sum of squares and Gauss–Newton applies.

Three functions, mapped over the horizon so that one call evaluates all stages:

* ``value``: the roll-out ``x0, U -> X`` (N + 1 states), the weighted sample costs, the lateral
  accelerations at the sub-step ends (the line search needs nothing else);
* ``derivative``: at given ``X, U`` the stage Jacobians ``A_k = dF/d(x_k, u_k)``, the pose
  sensitivities of the samples, the lateral rows with their Jacobians, and per sample the cost,
  its gradient and its Gauss–Newton Hessian with respect to the pose ``(x, y, phi, v)``;
* ``sample``: cost, pose gradient and Gauss–Newton pose Hessian of one sample (the building block).

The sample kernel is called (not inlined) by the mapped functions, so the generated C stays the size
of one sample's kernel plus one stage's dynamics.  :func:`stage_functions` compiles them with
:func:`planner.kernel._build` (cached on disk by source hash) and falls back to the SX functions.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca

from planner import kernel as _kernel
from planner.ocp import SLOT_DYNAMIC, SLOT_STATIC, ProblemKey
from planner.severity import SHAPE_ELLIPSE, SHAPE_RECTANGLE, body_shape_value
from planner.vehicle import NU, NX, dynamics, lateral_acceleration, rk4_step

NPOSE = 4  # the integrand depends on x, y, heading, speed
NZ = NX + NU  # stage variables z_k = (x_k, u_k)
NGLOB = 3  # h [s], wheelbase L [m], steering lag Delta T [s]


def severity_residual(pose: Any, offs: Any, static: Any, dyn: Any, key: ProblemKey) -> list[Any]:
    """Residual form of eq. (6) for every slot at one sample: ``[C f (rx), C f (ry)]`` per slot.

    ``pose`` = (x [m], y [m], phi [rad], v [m/s]); ``static`` (4 S) slot-major a, b, d, C; ``dyn``
    (6 S) slot-major xc, yc, cos, sin, vx, vy.  The sum of squares of the 2 S entries is
    ``sum_i cs_i^2``, the integrand of eq. (12), with the relative *vector* velocity of
    :func:`planner.severity.relative_speed_sq`.
    """
    out: list[Any] = []
    k = key.n_points
    for i in range(key.n_slots):
        shape = SHAPE_ELLIPSE if i < key.n_ellipse else SHAPE_RECTANGLE
        a, b, d, c_val = (static[SLOT_STATIC * i + j] for j in range(SLOT_STATIC))
        xc, yc, ch, sh, vx, vy = (dyn[SLOT_DYNAMIC * i + j] for j in range(SLOT_DYNAMIC))
        f = body_shape_value(shape, pose[0], pose[1], pose[2], [offs[m] for m in range(k)], xc, yc, ch, sh, a, b, d)
        rx = pose[3] * ca.cos(pose[2]) - vx
        ry = pose[3] * ca.sin(pose[2]) - vy
        out += [c_val * f * rx, c_val * f * ry]
    return out


def sample_function(key: ProblemKey) -> tuple[ca.Function, ca.Function]:
    """``(pose[4], offs[K], static[4S], dyn[6S], w) -> c`` and ``-> (c, grad[4], hess_gn[4x4])``.

    ``c = w |r|^2`` (``w`` the quadrature weight [s]), ``grad = 2 w R^T r`` and the Gauss–Newton
    Hessian ``2 w R^T R`` with ``R = dr/dpose``.
    """
    pose = ca.SX.sym("pose", NPOSE)
    offs = ca.SX.sym("offs", key.n_points)
    static = ca.SX.sym("static", SLOT_STATIC * key.n_slots)
    dyn = ca.SX.sym("dyn", SLOT_DYNAMIC * key.n_slots)
    w = ca.SX.sym("w")
    r = ca.vertcat(*severity_residual(pose, offs, static, dyn, key))
    jac = ca.jacobian(r, pose)
    c = w * ca.sumsqr(r)
    grad = 2 * w * ca.mtimes(jac.T, r)
    hess = 2 * w * ca.mtimes(jac.T, jac)
    exact = ca.hessian(c, pose)[0]
    args = [pose, offs, static, dyn, w]
    return ca.Function("stg_s0", args, [c]), ca.Function("stg_s1", args, [c, grad, hess, exact])


def dynamics_functions(substeps: int) -> tuple[ca.Function, ca.Function]:
    """The stage map F of eqs. (7)–(11) by ``substeps`` RK4 steps, and its derivatives.

    ``value``: ``(x[5], u[2], glob[3]) -> (x_next[5], poses[4 x M], lat[M])`` with the poses at the
    sub-step starts and the lateral acceleration ``v^2 tan(delta) / L`` at the sub-step ends;
    ``derivative``: ``-> (x_next, A[5 x 7], poses, P[4M x 7], lat, Jlat[M x 7])``.
    """
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    glob = ca.SX.sym("glob", NGLOB)
    f = dynamics()
    pp = ca.vertcat(glob[1], glob[2])
    hs = glob[0] / substeps
    xi = x
    poses, lat = [], []
    for _ in range(substeps):
        poses.append(xi[:NPOSE])
        xi = rk4_step(f, xi, u, pp, hs)
        lat.append(lateral_acceleration(xi[3], xi[4], glob[1]))
    z = ca.vertcat(x, u)
    pose_m = ca.horzcat(*poses)
    lat_v = ca.vertcat(*lat)
    value = ca.Function("stg_d0", [x, u, glob], [xi, pose_m, lat_v])
    deriv = ca.Function(
        "stg_d1", [x, u, glob],
        [xi, ca.jacobian(xi, z), pose_m, ca.jacobian(ca.vec(pose_m), z), lat_v, ca.jacobian(lat_v, z)],
    )
    return value, deriv


@dataclass(frozen=True)
class StageFunctions:
    """The mapped functions of one structure (see the module docstring).

    ``value(x0[5], U[2 x N], glob[3], offs[K], static[4S], dyn[6S x (NM+1)], w[1 x (NM+1)])``
    ``-> (X[5 x (N+1)], c[1 x (NM+1)], lat[M x N])``;
    ``derivative(X[5 x (N+1)], U, glob, offs, static, dyn, w)``
    ``-> (A[5 x 7N], P[4M x 7N], lat[M x N], Jlat[M x 7N], c[1 x (NM+1)], grad[4 x (NM+1)],``
    ``hess[4 x 4(NM+1)], hess_exact[4 x 4(NM+1)])``: ``hess`` the Gauss–Newton pose Hessian of each
    sample's cost, ``hess_exact`` its exact pose Hessian.
    """

    value: ca.Function
    derivative: ca.Function
    sample: ca.Function
    compiled: bool


def _assemble(key: ProblemKey) -> StageFunctions:
    n, m = key.steps, key.substeps
    nm1 = n * m + 1
    s0, s1 = sample_function(key)
    d0, d1 = dynamics_functions(m)
    x0 = ca.MX.sym("x0", NX)
    xs = ca.MX.sym("X", NX, n + 1)
    us = ca.MX.sym("U", NU, n)
    glob = ca.MX.sym("glob", NGLOB)
    offs = ca.MX.sym("offs", key.n_points)
    static = ca.MX.sym("static", SLOT_STATIC * key.n_slots)
    dyn = ca.MX.sym("dyn", SLOT_DYNAMIC * key.n_slots, nm1)
    w = ca.MX.sym("w", 1, nm1)

    roll = d0.mapaccum("stg_roll", n)
    x_next, poses, lat = roll(x0, us, ca.repmat(glob, 1, n))
    xs_all = ca.horzcat(x0, x_next)
    poses_all = ca.horzcat(ca.reshape(poses, NPOSE, n * m), x_next[:NPOSE, -1])
    c = s0.map(nm1)(poses_all, offs, static, dyn, w)
    value = ca.Function("stg_value", [x0, us, glob, offs, static, dyn, w],
                        [ca.densify(e) for e in (xs_all, c, lat)],
                        ["x0", "U", "glob", "offs", "static", "dyn", "w"], ["X", "c", "lat"])

    _, a_m, poses_d, p_m, lat_d, jlat = d1.map(n)(xs[:, :n], us, ca.repmat(glob, 1, n))
    poses_all_d = ca.horzcat(ca.reshape(poses_d, NPOSE, n * m), xs[:NPOSE, n])
    cd, grad, hess, exact = s1.map(nm1)(poses_all_d, offs, static, dyn, w)
    derivative = ca.Function(
        "stg_derivative", [xs, us, glob, offs, static, dyn, w],
        [ca.densify(e) for e in (a_m, p_m, lat_d, jlat, cd, grad, hess, exact)],
        ["X", "U", "glob", "offs", "static", "dyn", "w"], ["A", "P", "lat", "Jlat", "c", "grad", "hess", "hess_exact"],
    )
    return StageFunctions(value, derivative, s0, compiled=False)


_lock = threading.Lock()
_loaded: dict[tuple[ProblemKey, str, str], StageFunctions] = {}


def stage_functions(key: ProblemKey, kernel: str = "auto", root: str | Path | None = None) -> StageFunctions:
    """The stage functions of ``key``: compiled C (``kernel="auto"``, when a compiler works) or SX.

    The C library is built by :func:`planner.kernel._build` (named by the SHA-256 of its source,
    cached under :func:`planner.kernel.cache_dir` of ``root``, the planner's ``kernel_cache``);
    compiling takes a few seconds once per structure, loading a cached one milliseconds.  Any
    failure (no compiler, a library that does not load) gives the SX functions, same numbers.
    """
    if kernel not in ("auto", "sx"):
        raise ValueError(f"kernel must be 'auto' or 'sx', not {kernel!r}")
    with _lock:
        ck = (key, kernel, str(_kernel.cache_dir(root)))
        if ck in _loaded:
            return _loaded[ck]
        sym = _assemble(key)
        out = sym
        if kernel == "auto":
            try:
                kernels = _kernel.Kernels(sym.value, sym.derivative, sym.sample, False)
                path = _kernel._build(kernels, _kernel.cache_dir(root))
                if path is not None:
                    out = StageFunctions(
                        ca.external("stg_value", str(path)),
                        ca.external("stg_derivative", str(path)),
                        ca.external("stg_s0", str(path)),
                        compiled=True,
                    )
            except Exception as err:  # noqa: BLE001 - a broken library or cache must not stop a solve
                _kernel.log.warning("stage kernel not compiled (%s): using CasADi's SX machine", str(err)[:200])
                out = sym
        _loaded[ck] = out
        return out
