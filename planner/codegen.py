"""CasADi SX graphs as C loops over blocks of items: the route of the hand-written C kernels.

A formula is written once (in :mod:`planner.model`) and built as an SX graph; its instructions
become C here, one loop per instruction over a block of items, so the compiler vectorises the
arithmetic and the kernel's own loops (pruning, sums) stay plain C around it.  The kernels are
compiled by :func:`planner.native.c_function`.  The road's term and smooth maximum
(:func:`road_block_sources`) serve both road kernels, the global stage's and the stage SQP's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import casadi as ca

from planner.model.drivable import segment_term_of, smooth_max_of


def c_operations(suffix: str) -> tuple[dict[int, str], dict[int, str]]:
    """The C of CasADi's SX operations (unary, binary; ``{0}``, ``{1}`` their operands) in one
    precision: ``suffix`` "f" single (``expf``, ``1.0f``), "" double (``exp``, ``1.0``)."""
    one = f"1.0{suffix}"
    unary = {ca.OP_NEG: "-{0}", ca.OP_SQ: "{0} * {0}", ca.OP_TWICE: "{0} + {0}", ca.OP_ASSIGN: "{0}",
             ca.OP_INV: one + " / {0}",
             **{op: f"{fn}{suffix}({{0}})" for op, fn in ((ca.OP_EXP, "exp"), (ca.OP_LOG, "log"),
                                                           (ca.OP_SQRT, "sqrt"), (ca.OP_SIN, "sin"),
                                                           (ca.OP_COS, "cos"), (ca.OP_TAN, "tan"),
                                                           (ca.OP_FABS, "fabs"))}}
    binary = {ca.OP_ADD: "{0} + {1}", ca.OP_SUB: "{0} - {1}", ca.OP_MUL: "{0} * {1}", ca.OP_DIV: "{0} / {1}",
              # numpy's maximum and minimum (NaN first), as selections the compiler vectorises (fmax is a call)
              ca.OP_FMAX: "({0} >= {1} || {0} != {0}) ? {0} : {1}",
              ca.OP_FMIN: "({0} <= {1} || {0} != {0}) ? {0} : {1}",
              # comparisons as numbers (the derivatives of fmin and fmax select by them)
              ca.OP_LE: f"({{0}} <= {{1}}) ? {one} : 0.0{suffix}",
              ca.OP_LT: f"({{0}} < {{1}}) ? {one} : 0.0{suffix}"}
    return unary, binary


def vector_operation(f: ca.Function, op: int, arg: Sequence[int], unary: dict[int, str],
                     binary: dict[int, str]) -> str:
    """The C of ``f``'s unary or binary SX operation ``op`` (the tables of :func:`c_operations`) on
    the work slots ``arg`` of a block's item ``i``; an operation neither table has is refused."""
    if op in unary:
        return unary[op].format(f"w{arg[0]}[i]")
    if op in binary:
        return binary[op].format(f"w{arg[0]}[i]", f"w{arg[1]}[i]")
    raise ValueError(f"operation {op} of {f.name()} has no vector form")


_DOUBLE = c_operations("")


def block_source(f: ca.Function, name: str, params: str, inputs: Callable[[int, int], str], vec: int) -> str:
    """C of the SX function ``f`` on a block of ``m <= vec`` items in double precision: each
    instruction a loop over the block.  ``inputs(j, nz)`` is the C expression of entry ``nz`` of
    input ``j`` for item ``i``; ``params`` the C parameters those expressions read (after
    ``int64_t m``).  The result is ``out``: item ``i``'s value where ``f`` has one scalar output,
    else its output entry ``k`` (outputs in order, each dense) at ``out[k * vec + i]``."""
    unary, binary = _DOUBLE
    start = [0]
    for j in range(f.n_out()):
        start.append(start[-1] + f.nnz_out(j))
    single = start[-1] == 1
    lines = []
    for k in range(f.n_instructions()):
        op, out, arg = f.instruction_id(k), f.instruction_output(k), f.instruction_input(k)
        if op == ca.OP_OUTPUT:
            at = "i" if single else f"{start[out[0]] + out[1]} * {vec} + i"
            lines.append(f"for (i = 0; i < m; ++i) out[{at}] = w{arg[0]}[i];")
            continue
        if op == ca.OP_INPUT:
            expr = inputs(arg[0], arg[1])
        elif op == ca.OP_CONST:
            expr = repr(float(f.instruction_constant(k)))
        else:
            expr = vector_operation(f, op, arg, unary, binary)
        lines.append(f"for (i = 0; i < m; ++i) w{out[0]}[i] = {expr};")
    work = ", ".join(f"w{j}[{vec}]" for j in range(f.sz_w()))
    body = "\n  ".join(lines)
    return f"""
static void {name}(int64_t m, {params}, double* out) {{
  double {work};
  int64_t i;
  {body}
}}
"""


ROAD_TERM_PARAMS = "const double* cx, const double* cy, const int64_t* gi, const double* seg, double radius, double tau"
"""The C parameters of the road's term blocks: item ``i`` is the disc centre ``(cx[i], cy[i])`` and the
segment ``gi[i]`` of ``seg`` (rows ``ax, ay, bx, by``)."""


def road_term_function(gradient: bool = False) -> ca.Function:
    """:func:`planner.model.drivable.segment_term_of` of one (disc centre, segment) pair: inputs the
    centre (cx, cy), the segment (ax, ay, bx, by) and (radius, smoothing); with ``gradient`` the
    output is ``[term, d term / d cx, d term / d cy]``."""
    c, s, q = ca.SX.sym("c", 2), ca.SX.sym("s", 4), ca.SX.sym("q", 2)
    term = segment_term_of(c[0], c[1], [s[k] for k in range(4)], q[0], q[1])
    if gradient:
        return ca.Function("road_term_gradient", [c, s, q], [ca.cse(ca.vertcat(term, ca.jacobian(term, c).T))])
    return ca.Function("road_term", [c, s, q], [ca.cse(term)])


def road_smooth_function(slope: bool = False) -> ca.Function:
    """:func:`planner.model.drivable.smooth_max_of` of one sum of terms: inputs the sum and the
    smoothing; with ``slope`` the output is ``[g, dg / d sum]``."""
    t, tau = ca.SX.sym("t"), ca.SX.sym("tau")
    g = smooth_max_of(t, tau)
    if slope:
        return ca.Function("road_smooth_slope", [t, tau], [ca.cse(ca.vertcat(g, ca.jacobian(g, t)))])
    return ca.Function("road_smooth", [t, tau], [ca.cse(g)])


def _road_term_input(i: int, nz: int) -> str:
    return ("cx[i]", "cy[i]")[nz] if i == 0 else f"seg[4 * gi[i] + {nz}]" if i == 1 else ("radius", "tau")[nz]


def road_block_sources(prefix: str, vec: int, gradient: bool = False) -> str:
    """C of the road's blocks (:func:`block_source`, ``vec`` items): ``{prefix}_vterm`` the terms
    (:data:`ROAD_TERM_PARAMS`), with ``gradient`` also ``{prefix}_vtermg`` the terms and their
    gradients, and ``{prefix}_vsmooth`` (``const double* t, double tau``) the smooth maximum of sums
    ``t[i]``, with ``gradient`` also its slope."""
    term = block_source(road_term_function(), f"{prefix}_vterm", ROAD_TERM_PARAMS, _road_term_input, vec)
    if gradient:
        term += block_source(road_term_function(True), f"{prefix}_vtermg", ROAD_TERM_PARAMS, _road_term_input, vec)
    smooth = block_source(road_smooth_function(gradient), f"{prefix}_vsmooth", "const double* t, double tau",
                          lambda i, nz: "t[i]" if i == 0 else "tau", vec)
    return term + smooth
