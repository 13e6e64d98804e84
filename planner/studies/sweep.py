"""Severity sweeps: one full two-level plan per cell of a grid over one or two scenario values.

:func:`run_sweep` validates the request, cuts the grid into blocks, runs them on an executor and
collects the cells.  The parts:

* :mod:`planner.studies.sweep_spec`: the axes, the grid, each cell's scenario, validation, the blocks;
* :mod:`planner.studies.sweep_cells`: planning one cell and one block, the record of a cell, the checks;
* :mod:`planner.studies.executor`: where blocks run (a local process pool, Dask distributed);
* :mod:`planner.studies.sweep_result`: the records and the results table.

Per cell: status, the principle, J1*, J2, the chosen path's J1_worst and its obstacle, the manoeuvre
class (:mod:`planner.formulation.manoeuvre`), the obstacle with the largest share of J1, every
obstacle's share, peak cs and minimum clearance, and whether the plan passes the planner's
consistency checks.  No web, viser or database imports here.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from planner.model.scenario import Scenario
from planner.options import PlannerOptions
from planner.studies.executor import CancelToken, LocalExecutor
from planner.studies.sweep_cells import planner_options
from planner.studies.sweep_result import CellRecord, SweepResult
from planner.studies.sweep_spec import Block, SweepSpec, default_block_size, make_blocks, validate_sweep


@dataclass
class Progress:
    """Where a running sweep is: cells done of total, rate [cells/s], estimated time left [s]."""

    done: int
    total: int
    failed: int
    elapsed_s: float
    retried_blocks: int = 0

    @property
    def rate(self) -> float:
        return self.done / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def eta_s(self) -> float | None:
        return (self.total - self.done) / self.rate if self.rate > 0 else None

    def to_dict(self) -> dict[str, Any]:
        return {"done": self.done, "total": self.total, "failed": self.failed, "elapsed_s": self.elapsed_s,
                "rate_cells_per_s": self.rate, "eta_s": self.eta_s, "retried_blocks": self.retried_blocks}


ProgressFn = Callable[[Progress, CellRecord | None], None]


def run_sweep(
    scenario: Scenario,
    spec: SweepSpec | dict[str, Any],
    executor: Any | None = None,
    options: PlannerOptions | None = None,
    progress: ProgressFn | None = None,
    cancel: Any | None = None,
    block_size: int | None = None,
    skip: dict[tuple[int, ...], CellRecord] | None = None,
) -> SweepResult:
    """Plan every cell of the sweep on ``executor`` (default: a local process pool) and collect them.

    ``progress(p, record)`` is called once per finished cell (and with ``record=None`` when a
    block is retried); ``cancel`` is a :class:`planner.studies.executor.CancelToken` (or anything with
    ``is_set()``); ``skip``: cells already planned (a resumed sweep), not planned again.
    """
    spec = validate_sweep(scenario, spec)
    own = executor is None
    ex = executor if executor is not None else LocalExecutor()
    token = cancel if cancel is not None else CancelToken()
    cells: dict[tuple[int, ...], CellRecord] = dict(skip or {})
    size = block_size or default_block_size(spec.n_cells, getattr(ex, "workers", 1))
    blocks = []
    for b in make_blocks(spec.shape, size):
        rest = tuple(c for c in b.cells if c not in cells)
        if rest:
            blocks.append(Block(b.id, rest))
    t0 = time.perf_counter()
    retried = 0

    def on_cell(rec: CellRecord | None) -> None:
        nonlocal retried
        if rec is None:
            retried += 1
        else:
            cells[rec.index] = rec
        if progress is not None:
            failed = sum(1 for r in cells.values() if r.status == "failed" or r.problems)
            progress(Progress(len(cells), spec.n_cells, failed, time.perf_counter() - t0, retried), rec)

    try:
        ex.run(scenario, spec, blocks, planner_options(options), on_cell, token)
    finally:
        if own:
            ex.close()
    return SweepResult(scenario, spec, cells, time.perf_counter() - t0, bool(token.is_set()), getattr(ex, "name", ""),
                       {"block_size": size, "blocks": len(blocks), "retried_blocks": retried})
