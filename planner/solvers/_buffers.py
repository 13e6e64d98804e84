"""CasADi functions evaluated through their buffers: arguments and results in numpy arrays the
function reads and writes in place, without a conversion per call."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


class FunctionCall:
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


class BlockCall:
    """Functions mapped over a block of columns (:data:`planner.solvers.stage_kernel.BLOCK`) evaluated
    on any number of columns, a block at a time, straight from one staging array into one result
    array per function (a buffer per block, no copies).  ``consts``: the further arguments, the same
    for every block."""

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
