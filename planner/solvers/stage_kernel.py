"""The stage functions of the 36-stage OCP, eqs. (6)–(12), as CasADi functions compiled once.

The local solver (:mod:`planner.solvers.stage_sqp`) sees the problem as a chain of N stages.  Stage k maps
``(x_k, u_k)`` by M classical RK4 sub-steps of eqs. (7)–(11) to ``x_{k+1} = F(x_k, u_k)``; the
quadrature of eq. (12) samples the integrand at the start of every sub-step (sample ``j = kM + i``)
and once more at ``x_N`` (trapezoid weights, exactly the samples and weights of the old planner's
``j1_function``).  The integrand at a sample is written as a *residual*: with the relative velocity
``(rx, ry) = v (cos phi, sin phi) - v_o`` the pair ``r_i = C_i f_i (rx, ry)`` of obstacle i
satisfies ``cs_i^2 = |r_i|^2`` (eq. (6) squared), so J1 is a sum of squares and Gauss–Newton applies.

The integrand is a sum over obstacles, and an obstacle is felt only within a short reach of its
body (``exp(-(e/d)^4)``), so the severity is evaluated per *(sample, slot) pair*, on the pairs the
solver finds within reach (:class:`planner.solvers.stage_eval.StageInputs`): the work grows with the obstacles
near the path, not with the slots of the problem.  The functions:

* ``roll``: the roll-out ``x0, U -> X`` (N + 1 states), the poses of the NM + 1 samples and the
  lateral accelerations at the sub-step ends;
* ``pair_value`` / ``pair_exact`` / ``pair_gn`` (per shape): :func:`pair_functions` mapped over a
  block of :data:`BLOCK` pairs: one obstacle's cost at one sample, with its pose gradient and exact
  (or Gauss–Newton) pose Hessian; the solver adds them up per sample;
* ``psd``: :func:`psd_function` mapped over a block: the pose Hessians with negative eigenvalues
  clipped;
* ``linearise``: at given ``X, U`` and per-sample pose gradients and Hessians, the stage Jacobians
  ``A_k = dF/d(x_k, u_k)``, the stage Hessians ``sum_i P_i^T H_i P_i`` and gradients with the pose
  sensitivities ``P_i`` of the samples, and the lateral rows' Jacobians (:func:`stage_linearisation`);
* ``road_sample`` / ``road_stage`` / ``road_pose`` (only when the key has drivable-area segment
  slots; :func:`road_block_functions`, mapped over a block like the pair functions, so the solver
  evaluates them only at the samples and stages near the road's edge): the road rows ``g <= 0`` of
  :func:`planner.model.drivable.g_of_parameters` (one per body disc) at sample poses, and their
  Jacobians in ``(x_k, u_k)`` through the pose sensitivities (:func:`road_functions` are the same
  rows for a whole roll-out at once, the reference of the tests); and ``road_sensitivity``, the
  samples' pose sensitivities of a stage, with which the compiled road rows of
  :mod:`planner.solvers.stage_road_kernel` get their Jacobians.

None depends on the obstacles' count: one library per (N, M, footprint points).
:func:`stage_functions` compiles them with :func:`planner.native._build` (cached on disk by source
hash) and falls back to the SX functions (same numbers).  :func:`full_functions` are the unpruned
functions (every slot at every sample), the reference of the tests; :func:`sample_function` the
all-slot sample kernel of the IPOPT reference.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca

from planner import native as _kernel
from planner.formulation.layout import SLOT_DYNAMIC, SLOT_STATIC, ProblemKey
from planner.model.drivable import (
    SEGMENT_FIELDS,
    disc_centres_of,
    g_of_parameters,
    parameter_size,
    segment_term_of,
    smooth_max_of,
)
from planner.model.severity import SHAPE_ELLIPSE, SHAPE_RECTANGLE, body_shape_value
from planner.model.vehicle import NU, NX, dynamics, lateral_acceleration, rk4_step

NPOSE = 4  # the integrand depends on x, y, heading, speed
NZ = NX + NU  # stage variables z_k = (x_k, u_k)
NGLOB = 3  # h [s], wheelbase L [m], steering lag Delta T [s]


def _slot_factors(shape: int, pose: Any, offs: Any, static: Any, dyn: Any) -> tuple[Any, Any, Any]:
    """``(C, f, (rx, ry))`` of one slot at one sample: severity constant, shape value of the whole
    footprint (eqs. (1)–(5)) and relative velocity; see :func:`slot_residual`."""
    a, b, d, c_val = (static[j] for j in range(SLOT_STATIC))
    xc, yc, ch, sh, vx, vy = (dyn[j] for j in range(SLOT_DYNAMIC))
    f = body_shape_value(shape, pose[0], pose[1], pose[2], [offs[m] for m in range(offs.numel())],
                         xc, yc, ch, sh, a, b, d)
    rel = ca.vertcat(pose[3] * ca.cos(pose[2]) - vx, pose[3] * ca.sin(pose[2]) - vy)
    return c_val, f, rel


def slot_residual(shape: int, pose: Any, offs: Any, static: Any, dyn: Any) -> list[Any]:
    """Residual form of eq. (6) of one obstacle slot at one sample: ``[C f rx, C f ry]``.

    ``pose`` = (x [m], y [m], phi [rad], v [m/s]); ``offs`` (K) the footprint offsets; ``static``
    the slot's a, b, d, C; ``dyn`` its xc, yc, cos, sin, vx, vy.  ``|r|^2 = cs^2``, with the relative
    *vector* velocity ``(rx, ry) = v (cos phi, sin phi) - v_o`` of
    :func:`planner.model.severity.relative_speed_sq`.
    """
    c_val, f, rel = _slot_factors(shape, pose, offs, static, dyn)
    return [c_val * f * rel[0], c_val * f * rel[1]]


def slot_shape(key: ProblemKey, slot: int) -> int:
    """The shape code of a slot: the ellipse slots come first, then the rectangles."""
    return SHAPE_ELLIPSE if slot < key.n_ellipse else SHAPE_RECTANGLE


def severity_residual(pose: Any, offs: Any, static: Any, dyn: Any, key: ProblemKey) -> list[Any]:
    """:func:`slot_residual` of every slot at one sample, ``2 S`` entries.

    ``static`` (4 S) slot-major a, b, d, C; ``dyn`` (6 S) slot-major xc, yc, cos, sin, vx, vy.  The
    sum of squares is ``sum_i cs_i^2``, the integrand of eq. (12).
    """
    out: list[Any] = []
    for i in range(key.n_slots):
        out += slot_residual(slot_shape(key, i), pose, offs, static[SLOT_STATIC * i: SLOT_STATIC * (i + 1)],
                             dyn[SLOT_DYNAMIC * i: SLOT_DYNAMIC * (i + 1)])
    return out


def sample_function(key: ProblemKey) -> tuple[ca.Function, ca.Function]:
    """``(pose[4], offs[K], static[4S], dyn[6S], w) -> c`` and ``-> (c, grad[4], hess_gn[4x4], hess[4x4])``.

    ``c = w |r|^2`` (``w`` the quadrature weight [s]), ``grad = 2 w R^T r``, the Gauss–Newton
    Hessian ``2 w R^T R`` with ``R = dr/dpose`` and the exact pose Hessian.  Every slot at once: the
    IPOPT reference and the unpruned :func:`full_functions`.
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


# One (sample, slot) pair: its inputs and outputs as one column each, so that a block of pairs is
# one matrix and the solver gathers and scatters whole rows.
PAIR_IN = NPOSE + SLOT_STATIC + SLOT_DYNAMIC + 1  # pose, (a, b, d, C), (xc, yc, cos, sin, vx, vy), w
PAIR_OUT = 1 + NPOSE + NPOSE * NPOSE  # c, grad, pose Hessian (column-major)
BLOCK = 32  # pairs (or samples) per call of a mapped pair (or clipping) function


def pair_functions(shape: int, n_points: int) -> tuple[ca.Function, ca.Function, ca.Function]:
    """The sample cost of one obstacle of ``shape`` at one sample, and its pose derivatives.

    ``value: (pair[15], offs[K]) -> c``; ``exact: -> [c; grad[4]; vec(hess[4x4])]`` with the exact
    pose Hessian; ``gn: ->`` the same with the Gauss–Newton Hessian ``2 w R^T R``.  ``pair`` =
    (pose, a, b, d, C, xc, yc, cos, sin, vx, vy, w), ``c = w |r|^2`` of :func:`slot_residual`.  The
    cost of a sample is the sum over its slots (eq. (12)'s integrand is a sum over obstacles), and so
    are its gradient and both Hessians (``R^T R`` sums over the stacked residuals).
    """
    z = ca.SX.sym("pair", PAIR_IN)
    offs = ca.SX.sym("offs", n_points)
    pose = z[:NPOSE]
    static = z[NPOSE: NPOSE + SLOT_STATIC]
    dyn = z[NPOSE + SLOT_STATIC: PAIR_IN - 1]
    w = z[PAIR_IN - 1]
    r = ca.vertcat(*slot_residual(shape, pose, offs, static, dyn))
    jac = ca.jacobian(r, pose)
    c = w * ca.sumsqr(r)
    grad = 2 * w * ca.mtimes(jac.T, r)
    gn = 2 * w * ca.mtimes(jac.T, jac)
    # the exact Hessian by the product rule on c = w C^2 f^2 q, q = |rel|^2 (f depends on x, y, phi
    # only, q on phi, v only): a quarter fewer operations than differentiating c as a whole
    c_val, f, rel = _slot_factors(shape, pose, offs, static, dyn)
    q = ca.sumsqr(rel)
    hf, gf = ca.hessian(f, pose)
    hq, gq = ca.hessian(q, pose)
    s = w * c_val * c_val
    g_ex = s * (2 * f * q * gf + f * f * gq)
    exact = s * (2 * q * (ca.mtimes(gf, gf.T) + f * hf) + 2 * f * (ca.mtimes(gf, gq.T) + ca.mtimes(gq, gf.T))
                 + f * f * hq)
    tag = "e" if shape == SHAPE_ELLIPSE else "r"
    # ca.cse merges repeated subexpressions (the same operations, so the same numbers): less work
    return (ca.Function(f"stg_p{tag}0", [z, offs], [ca.cse(c)]),
            ca.Function(f"stg_p{tag}x", [z, offs], [ca.cse(ca.vertcat(s * f * f * q, g_ex, ca.vec(exact)))]),
            ca.Function(f"stg_p{tag}g", [z, offs], [ca.cse(ca.vertcat(c, grad, ca.vec(gn)))]))


# cyclic Jacobi sweeps: the method converges quadratically, and 5 sweeps reach rounding on the pose
# Hessians the solver sees; an unconverged sweep would still give a symmetric, nearly clipped matrix
PSD_SWEEPS = 5


def psd_function(sweeps: int = PSD_SWEEPS) -> ca.Function:
    """``h[16] -> h+[16]``: a symmetric 4 x 4 matrix (column-major; its symmetric part) with its
    negative eigenvalues set to 0, ``V max(Lambda, 0) V^T``, by ``sweeps`` cyclic Jacobi sweeps.

    Straight-line code: compiled, it is cheaper a matrix than LAPACK's ``syevd`` through numpy's
    batched ``eigh`` (whose per-matrix overhead comes before the reconstruction).
    """
    n = NPOSE
    h = ca.SX.sym("h", n * n)
    a = [[0.5 * (h[n * c + r] + h[n * r + c]) for c in range(n)] for r in range(n)]
    v = [[ca.SX(1.0 if r == c else 0.0) for c in range(n)] for r in range(n)]
    for _ in range(sweeps):
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p][q]
                zero = apq == 0
                # the rotation that zeroes a_pq: t = tan(angle), the smaller root (stable)
                tau = (a[q][q] - a[p][p]) / (2 * ca.if_else(zero, 1.0, apq))
                t = ca.if_else(tau == 0, 1.0, ca.sign(tau) / (ca.fabs(tau) + ca.sqrt(1 + tau * tau)))
                t = ca.if_else(zero, 0.0, t)
                c = 1 / ca.sqrt(1 + t * t)
                s = t * c
                app, aqq = a[p][p] - t * apq, a[q][q] + t * apq
                for r in range(n):
                    if r not in (p, q):
                        arp, arq = a[r][p], a[r][q]
                        a[r][p] = a[p][r] = c * arp - s * arq
                        a[r][q] = a[q][r] = s * arp + c * arq
                    vrp, vrq = v[r][p], v[r][q]
                    v[r][p] = c * vrp - s * vrq
                    v[r][q] = s * vrp + c * vrq
                a[p][p], a[q][q] = app, aqq
                a[p][q] = a[q][p] = ca.SX(0.0)
    lam = [ca.fmax(a[k][k], 0.0) for k in range(n)]
    out = [sum(v[r][k] * lam[k] * v[c][k] for k in range(n)) for c in range(n) for r in range(n)]
    return ca.Function("stg_psd", [h], [ca.cse(ca.vertcat(*out))])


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


def stage_linearisation(substeps: int) -> ca.Function:
    """``(x[5], u[2], glob[3], g[4 x M], h[16 x M]) -> (A[5 x 7], H[7 x 7], q[7], Jlat[M x 7])``.

    At one stage: the Jacobian ``A = dF/d(x, u)`` of the stage map, and, given each sample's pose
    gradient ``g_i`` and pose Hessian ``h_i`` (column-major 4 x 4) of its cost, the stage's
    Hessian ``H = sum_i P_i^T h_i P_i`` and gradient ``q = sum_i P_i^T g_i`` in ``(x, u)``, with
    ``P_i`` the pose sensitivity of sample i (the dynamics' second derivatives are dropped, as in
    Gauss–Newton); ``Jlat`` the Jacobian of the lateral rows.
    """
    _, d1 = dynamics_functions(substeps)
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    glob = ca.SX.sym("glob", NGLOB)
    g = ca.SX.sym("g", NPOSE, substeps)
    h = ca.SX.sym("h", NPOSE * NPOSE, substeps)
    _, a, _, p, _, jlat = d1(x, u, glob)
    hess = ca.SX.zeros(NZ, NZ)
    grad = ca.SX.zeros(NZ, 1)
    for i in range(substeps):
        pi = p[NPOSE * i: NPOSE * (i + 1), :]
        hp = ca.mtimes(ca.reshape(h[:, i], NPOSE, NPOSE), pi)
        hess += ca.mtimes(pi.T, hp)
        grad += ca.mtimes(pi.T, g[:, i])
    return ca.Function("stg_lin1", [x, u, glob, g, h], [a, hess, grad, jlat])


def road_functions(key: ProblemKey) -> tuple[ca.Function, ca.Function]:
    """The drivable-area rows of the stage OCP: the constraint of :func:`planner.model.drivable.g_of_parameters`
    (``g <= 0`` per body disc, K = ``key.n_discs``) at the samples, given the area's parameter block
    (:meth:`planner.model.drivable.DrivableArea.parameters` with ``key.n_segments`` slots).

    ``value: (poses[4 x (NM+1)], block) -> g[K x (NM+1)]`` at the poses of a roll-out (the line
    search); ``derivative: (X[5 x (N+1)], U[2 x N], glob[3], block) -> (g[K x (NM+1)],
    J[KM x 7N], JN[K x 4])``: the rows at the M sub-step starts of every stage (``J`` their Jacobians
    in ``(x_k, u_k)``, sample-major, ``J_i = dg/dpose_i P_i`` with the pose sensitivities ``P_i`` of
    :func:`dynamics_functions`) and at ``x_N`` (``JN`` in its pose).  The pose function is called,
    not inlined, so the library grows with the segment slots once, not once per sample.
    """
    n, m, nd, ns = key.steps, key.substeps, key.n_discs, key.n_segments
    size = parameter_size(nd, ns)
    pose = ca.SX.sym("pose", NPOSE)
    block = ca.SX.sym("block", size)
    g = ca.vertcat(*g_of_parameters(pose[0], pose[1], pose[2], block, nd, ns))
    g0 = ca.Function("stg_rd0", [pose, block], [ca.cse(g)])
    g1 = ca.Function("stg_rd1", [pose, block], [ca.cse(g), ca.cse(ca.jacobian(g, pose))])
    # one stage: the rows at its M sub-step starts and their Jacobians in z = (x, u)
    _, d1 = dynamics_functions(m)
    x, u = ca.MX.sym("x", NX), ca.MX.sym("u", NU)
    glob, blk = ca.MX.sym("glob", NGLOB), ca.MX.sym("block", size)
    _, _, poses, p_m, _, _ = d1(x, u, glob)
    gv, jp = g1.map("stg_rdm", "serial", m, [1], [])(poses, blk)  # (K x M), (K x 4M)
    rows = [ca.mtimes(jp[:, NPOSE * i: NPOSE * (i + 1)], p_m[NPOSE * i: NPOSE * (i + 1), :]) for i in range(m)]
    stage = ca.Function("stg_rds", [x, u, glob, blk], [gv, ca.vertcat(*rows)])
    pm = ca.MX.sym("poses", NPOSE, n * m + 1)
    value = ca.Function("stg_road", [pm, blk], [g0.map("stg_rdv", "serial", n * m + 1, [1], [])(pm, blk)],
                        ["poses", "block"], ["g"])
    xs, us = ca.MX.sym("X", NX, n + 1), ca.MX.sym("U", NU, n)
    gs, js = stage.map("stg_rdsm", "serial", n, [2, 3], [])(xs[:, :n], us, glob, blk)
    gn, jn = g1(xs[:NPOSE, n], blk)
    deriv = ca.Function("stg_road_lin", [xs, us, glob, blk],
                        [ca.densify(e) for e in (ca.horzcat(gs, gn), js, jn)],
                        ["X", "U", "glob", "block"], ["g", "J", "JN"])
    return value, deriv




def _road_rows_mapped(pose: Any, block: Any, n_discs: int, n_segments: int) -> Any:
    """:func:`planner.model.drivable.g_of_parameters` at ``pose`` (MX) with the segment terms
    (:func:`planner.model.drivable.segment_term_of`) as one function mapped over the segment slots: the
    generated code is a loop over the slots, so its size (and the compile time, which inlined terms
    make grow with the slots) does not grow with them."""
    c, seg, rt = ca.SX.sym("c", 2), ca.SX.sym("seg", SEGMENT_FIELDS), ca.SX.sym("rt", 2)
    term = ca.Function("stg_rseg", [c, seg, rt],
                       [seg[4] * segment_term_of(c[0], c[1], [seg[j] for j in range(4)], rt[0], rt[1])])
    terms = term.map("stg_rsegm", "serial", n_segments, [0, 2], [])
    radius, smoothing = block[0], block[1]
    slots = ca.reshape(block[2 + n_discs:], SEGMENT_FIELDS, n_segments)
    offsets = [block[2 + k] for k in range(n_discs)]
    rows = [smooth_max_of(ca.sum2(terms(ca.vertcat(cx, cy), slots, ca.vertcat(radius, smoothing))), smoothing)
            for cx, cy in disc_centres_of(pose[0], pose[1], pose[2], offsets)]
    return ca.vertcat(*rows)


def pose_sensitivity_function(substeps: int, block: int = BLOCK) -> ca.Function:
    """``(z[7 x B], glob[3]) -> P[28 M x B]``: the pose sensitivities ``d pose_i / d z`` of a stage's M
    sub-step starts (:func:`dynamics_functions`, a (4 M) x 7 matrix, column-major), mapped over
    ``block`` stages; the compiled road rows' Jacobians (:mod:`planner.solvers.stage_road_kernel`)
    are the rows' pose gradients times them."""
    _, d1 = dynamics_functions(substeps)
    z = ca.SX.sym("z", NZ)
    glob = ca.SX.sym("glob", NGLOB)
    _, _, _, p, _, _ = d1(z[:NX], z[NX:], glob)
    one = ca.Function("stg_psens", [z, glob], [ca.densify(ca.vec(p))])
    return one.map("stg_psens_map", "serial", block, [1], [])


ROAD_NEAR_SLOTS = 24
"""Segment slots of the near-road functions (:attr:`StageFunctions.road_near`): the rows of a few
samples or stages are evaluated with only the boundary segments within reach of them."""
ROAD_BLOCK = 4
"""Columns (samples or stages) per call of a near-road function."""


def road_block_functions(key: ProblemKey, n_segments: int | None = None, block: int = BLOCK,
                         suffix: str = "") -> tuple[ca.Function, ca.Function, ca.Function]:
    """The road rows of :func:`road_functions` one sample or one stage at a time, mapped over
    ``block`` columns (the block of parameters the same for all), with ``n_segments`` segment
    slots (default: the key's; fewer for the near-road functions, named with ``suffix``):

    ``sample: (pose[4 x B], block) -> g[K x B]``; ``stage: (z[7 x B], glob[3], block) -> out[8KM x B]``
    with ``z = (x_k, u_k)`` and ``out = [g (K M, sample-major); vec(J) (K M x 7, column-major)]`` at
    the stage's M sub-step starts; ``pose: (pose[4 x 1], block) -> [g (K); vec(dg/dpose) (K x 4)]``
    (one column: the solver calls it at ``x_N`` alone).
    """
    m, nd = key.substeps, key.n_discs
    ns = key.n_segments if n_segments is None else n_segments
    size = parameter_size(nd, ns)
    pose = ca.MX.sym("pose", NPOSE)
    par = ca.MX.sym("block", size)
    g = _road_rows_mapped(pose, par, nd, ns)
    # dense outputs: the solver reads them as full columns (dg/dv is a structural zero, and so are
    # parts of the pose sensitivities)
    g0 = ca.Function("stg_rb0" + suffix, [pose, par], [ca.densify(g)])
    g1 = ca.Function("stg_rb1" + suffix, [pose, par], [ca.densify(ca.vertcat(g, ca.vec(ca.jacobian(g, pose))))])
    _, d1 = dynamics_functions(m)
    z = ca.MX.sym("z", NZ)
    glob, blk = ca.MX.sym("glob", NGLOB), ca.MX.sym("block", size)
    _, _, poses, p_m, _, _ = d1(z[:NX], z[NX:], glob)
    out = g1.map("stg_rbm", "serial", m, [1], [])(poses, blk)  # (K + 4K) x M
    gv = ca.vec(out[:nd, :])
    rows = [ca.mtimes(ca.reshape(out[nd:, i], nd, NPOSE), p_m[NPOSE * i: NPOSE * (i + 1), :]) for i in range(m)]
    stage = ca.Function("stg_rbs" + suffix, [z, glob, blk], [ca.densify(ca.vertcat(gv, ca.vec(ca.vertcat(*rows))))])
    return (g0.map("stg_rb0_map" + suffix, "serial", block, [1], []),
            stage.map("stg_rbs_map" + suffix, "serial", block, [1, 2], []),
            g1.map("stg_rb1_map" + suffix, "serial", 1, [1], []))  # the terminal pose only


@dataclass(frozen=True)
class StageFunctions:
    """The compiled functions of one structure (see the module docstring).

    ``roll(x0[5], U[2 x N], glob[3]) -> (X[5 x (N+1)], poses[4 x (NM+1)], lat[M x N])``: the
    roll-out, the poses of the NM + 1 samples and the lateral accelerations at the sub-step ends;
    ``linearise(X[5 x (N+1)], U, glob, g[4 x NM], h[16 x NM]) -> (A[5 x 7N], H[7 x 7N], q[7 x N],
    Jlat[M x 7N])``: :func:`stage_linearisation` of every stage, given the pose gradients and pose
    Hessians of the samples' costs (but the last);
    ``pair_value[shape]``, ``pair_exact[shape]``, ``pair_gn[shape]``: the :func:`pair_functions` of
    each shape code mapped over :data:`BLOCK` pairs, ``(pairs[15 x B], offs[K]) -> c[1 x B]``
    or ``-> out[21 x B]``; ``psd``: :func:`psd_function` mapped over B matrices (16 x B);
    ``road_sample``, ``road_stage``, ``road_pose``: :func:`road_block_functions` when the key has
    drivable-area segment slots, else ``None``.
    """

    roll: ca.Function
    linearise: ca.Function
    pair_value: tuple[ca.Function, ca.Function]
    pair_exact: tuple[ca.Function, ca.Function]
    pair_gn: tuple[ca.Function, ca.Function]
    psd: ca.Function
    compiled: bool
    road_sample: ca.Function | None = None
    road_stage: ca.Function | None = None
    road_pose: ca.Function | None = None
    road_near: tuple[ca.Function, ...] = ()
    """``(sample, stage)`` of :func:`road_block_functions` with :data:`ROAD_NEAR_SLOTS` slots over
    :data:`ROAD_BLOCK` columns, when the key has more slots than that (else empty)."""
    road_sensitivity: ca.Function | None = None
    """:func:`pose_sensitivity_function` when the key has drivable-area segment slots."""

    def all(self) -> list[ca.Function]:
        road = [f for f in (self.road_sample, self.road_stage, self.road_pose, *self.road_near,
                            self.road_sensitivity) if f is not None]
        return [self.roll, self.linearise, *self.pair_value, *self.pair_exact, *self.pair_gn, self.psd, *road]


_SHAPES = (SHAPE_ELLIPSE, SHAPE_RECTANGLE)


def _assemble(key: ProblemKey) -> StageFunctions:
    n, m = key.steps, key.substeps
    d0, _ = dynamics_functions(m)
    x0 = ca.MX.sym("x0", NX)
    xs = ca.MX.sym("X", NX, n + 1)
    us = ca.MX.sym("U", NU, n)
    glob = ca.MX.sym("glob", NGLOB)
    x_next, poses, lat = d0.mapaccum("stg_mroll", n)(x0, us, ca.repmat(glob, 1, n))
    poses_all = ca.horzcat(ca.reshape(poses, NPOSE, n * m), x_next[:NPOSE, -1])
    roll = ca.Function("stg_roll", [x0, us, glob], [ca.densify(e) for e in (ca.horzcat(x0, x_next), poses_all, lat)],
                       ["x0", "U", "glob"], ["X", "poses", "lat"])
    g = ca.MX.sym("g", NPOSE, n * m)
    h = ca.MX.sym("h", NPOSE * NPOSE, n * m)
    a_m, h_m, q_m, jlat = stage_linearisation(m).map("stg_mlin", "serial", n, [2], [])(xs[:, :n], us, glob, g, h)
    lin = ca.Function("stg_linearise", [xs, us, glob, g, h], [ca.densify(e) for e in (a_m, h_m, q_m, jlat)],
                      ["X", "U", "glob", "g", "h"], ["A", "H", "q", "Jlat"])
    per_shape = [pair_functions(shape, key.n_points) for shape in _SHAPES]

    def mapped(i: int) -> tuple[ca.Function, ca.Function]:
        fs = [per_shape[s][i] for s in range(len(_SHAPES))]
        return (fs[0].map(fs[0].name() + "_map", "serial", BLOCK, [1], []),
                fs[1].map(fs[1].name() + "_map", "serial", BLOCK, [1], []))

    psd = psd_function().map("stg_psd_map", "serial", BLOCK, [], [])
    road = road_block_functions(key) if key.n_segments > 0 else (None, None, None)
    near: tuple[ca.Function, ...] = ()
    if key.n_segments > ROAD_NEAR_SLOTS:
        near = road_block_functions(key, ROAD_NEAR_SLOTS, ROAD_BLOCK, "_near")[:2]
    sens = pose_sensitivity_function(m) if key.n_segments > 0 else None
    return StageFunctions(roll, lin, mapped(0), mapped(1), mapped(2), psd, compiled=False, road_sample=road[0],
                          road_stage=road[1], road_pose=road[2], road_near=near, road_sensitivity=sens)


def full_functions(key: ProblemKey) -> tuple[ca.Function, ca.Function]:
    """The unpruned stage functions (every slot at every sample, SX), the reference of the tests.

    ``value(x0, U, glob, offs, static[4S], dyn[6S x (NM+1)], w[1 x (NM+1)]) -> (X, c[1 x (NM+1)], lat)``;
    ``derivative(X, U, glob, offs, static, dyn, w) -> (A, P, lat, Jlat, c, grad[4 x (NM+1)],
    hess_gn[4 x 4(NM+1)], hess_exact[4 x 4(NM+1)])``.
    """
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
    x_next, poses, lat = d0.mapaccum("full_roll", n)(x0, us, ca.repmat(glob, 1, n))
    poses_all = ca.horzcat(ca.reshape(poses, NPOSE, n * m), x_next[:NPOSE, -1])
    c = s0.map(nm1)(poses_all, offs, static, dyn, w)
    value = ca.Function("full_value", [x0, us, glob, offs, static, dyn, w],
                        [ca.densify(e) for e in (ca.horzcat(x0, x_next), c, lat)])
    _, a_m, poses_d, p_m, lat_d, jlat = d1.map(n)(xs[:, :n], us, ca.repmat(glob, 1, n))
    poses_all_d = ca.horzcat(ca.reshape(poses_d, NPOSE, n * m), xs[:NPOSE, n])
    cd, grad, hess, exact = s1.map(nm1)(poses_all_d, offs, static, dyn, w)
    derivative = ca.Function("full_derivative", [xs, us, glob, offs, static, dyn, w],
                             [ca.densify(e) for e in (a_m, p_m, lat_d, jlat, cd, grad, hess, exact)])
    return value, derivative


_lock = threading.Lock()
_loaded: dict[tuple[ProblemKey, str, str], StageFunctions] = {}


def stage_functions(key: ProblemKey, kernel: str = "auto", root: str | Path | None = None) -> StageFunctions:
    """The stage functions of ``key``: compiled C (``kernel="auto"``, when a compiler works) or SX.

    The C library is built by :func:`planner.native._build` (named by the SHA-256 of its source,
    cached under :func:`planner.native.cache_dir` of ``root``, the planner's ``kernel_cache``);
    compiling takes a few seconds once per structure, loading a cached one milliseconds.  Any
    failure (no compiler, a library that does not load) gives the SX functions, same numbers.
    """
    compiled = _kernel.wants_compiled(kernel)
    with _lock:
        ck = (key, kernel, str(_kernel.cache_dir(root)))
        if ck in _loaded:
            return _loaded[ck]
        sym = _assemble(key)
        out = sym
        if compiled:
            try:
                path = _kernel._build(sym.all(), _kernel.cache_dir(root))
                if path is not None:
                    lib = str(path)

                    def ext(f: ca.Function) -> ca.Function:
                        return ca.external(f.name(), lib)

                    out = StageFunctions(
                        ext(sym.roll), ext(sym.linearise),
                        (ext(sym.pair_value[0]), ext(sym.pair_value[1])),
                        (ext(sym.pair_exact[0]), ext(sym.pair_exact[1])),
                        (ext(sym.pair_gn[0]), ext(sym.pair_gn[1])),
                        ext(sym.psd),
                        compiled=True,
                        road_sample=None if sym.road_sample is None else ext(sym.road_sample),
                        road_stage=None if sym.road_stage is None else ext(sym.road_stage),
                        road_pose=None if sym.road_pose is None else ext(sym.road_pose),
                        road_near=tuple(ext(f) for f in sym.road_near),
                        road_sensitivity=None if sym.road_sensitivity is None else ext(sym.road_sensitivity),
                    )
            except Exception as err:  # noqa: BLE001 - a broken library or cache must not stop a solve
                _kernel.log.warning("stage kernel not compiled (%s): using CasADi's SX machine", str(err)[:200])
                out = sym
        _loaded[ck] = out
        return out
