"""What a sweep gives back: one :class:`CellRecord` per planned cell and the :class:`SweepResult` that holds them.

Plain data (picklable, JSON-ready): :meth:`SweepResult.table_columns` is the results table,
:meth:`SweepResult.write` writes it (Parquet, CSV, the paths and the JSON that :meth:`SweepResult.load`
reads).  The figures of a sweep are drawn by :mod:`planner.io.sweep_figures`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.model.scenario import Scenario, parse_scenario
from planner.studies.sweep_spec import SweepSpec


@dataclass
class CellRecord:
    """What a sweep keeps of one cell's plan (plain data: picklable and JSON-ready)."""

    index: tuple[int, ...]
    values: tuple[float | str, ...]
    """What each axis set in this cell: a number, or a word on a categorical axis (the principle)."""
    status: str
    message: str
    J1_star: float
    J1: float
    J2: float
    epsilon_abs: float
    manoeuvre: str
    sides: dict[str, str]
    braking: bool
    dominant: str
    """Obstacle with the largest share of J1 ("none" when the plan touches no severity)."""
    shares: dict[str, float]
    peak_cs: dict[str, float]
    clearance: dict[str, float]
    contact: list[str]
    """Obstacles the body overlaps geometrically at some time (clearance <= 0)."""
    warm: bool
    """Started from its neighbour's plan (as seeds, or from its primal-dual point; see ``SweepSpec.warm_start``)."""
    seconds: float
    build_s: float
    iterations: int
    problems: list[str]
    path_t: list[float]
    path_x: list[float]
    path_y: list[float]
    attempt: int = 1
    worker: str = ""
    problem: str = ""
    """The compiled problem the cell was planned on (sub-steps and obstacle slots): equal across a grid
    whose cells can warm-start one another."""
    cold_retry: bool = False
    """The warm start did not converge, so the cell was also planned cold (the better plan is kept)."""
    principle: str = "total"
    """Whose harm counts in this cell's scenario: what its level 1 minimised."""
    J1_worst: float = 0.0
    """The chosen (level-2) path's largest single obstacle's term J1_i, whatever the principle."""
    worst_obstacle: str | None = None
    """The obstacle whose term is :attr:`J1_worst` (None when the path touches none)."""

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["index"] = list(self.index)
        d["values"] = list(self.values)
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> CellRecord:
        d = dict(d)
        d["index"], d["values"] = tuple(d["index"]), tuple(d["values"])
        return CellRecord(**d)


@dataclass
class SweepResult:
    """A finished (or cancelled) sweep: its inputs and one record per planned cell."""

    scenario: Scenario
    spec: SweepSpec
    cells: dict[tuple[int, ...], CellRecord]
    wall_s: float = 0.0
    cancelled: bool = False
    executor: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return len(self.cells) == self.spec.n_cells

    def axis_values(self) -> list[np.ndarray]:
        return [a.grid() for a in self.spec.axes]

    def ordered(self) -> list[CellRecord]:
        return [self.cells[k] for k in sorted(self.cells)]

    def grid_of(self, fn: Callable[[CellRecord], float]) -> np.ndarray:
        """A float array of the grid's shape (NaN where a cell was not planned)."""
        out = np.full(self.spec.shape, np.nan)
        for k, r in self.cells.items():
            out[k] = fn(r)
        return out

    def summary(self) -> dict[str, Any]:
        recs = list(self.cells.values())
        warm = [r.seconds for r in recs if r.warm]
        cold = [r.seconds for r in recs if not r.warm]
        by_status: dict[str, int] = {}
        for r in recs:
            by_status[r.status] = by_status.get(r.status, 0) + 1
        classes: dict[str, int] = {}
        for r in recs:
            classes[r.manoeuvre] = classes.get(r.manoeuvre, 0) + 1
        return {
            "cells": self.spec.n_cells, "planned": len(recs), "cancelled": self.cancelled,
            "wall_s": self.wall_s, "cells_per_s": len(recs) / self.wall_s if self.wall_s > 0 else None,
            "executor": self.executor, "status": by_status, "manoeuvres": classes,
            "failed_checks": sum(1 for r in recs if r.problems),
            "warm_cells": len(warm), "cold_cells": len(cold),
            "warm_median_s": float(np.median(warm)) if warm else None,
            "cold_median_s": float(np.median(cold)) if cold else None,
            "retried_cells": sum(1 for r in recs if r.attempt > 1),
            "warm_not_converged": sum(1 for r in recs if r.cold_retry),
        }

    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario.to_json_dict(), "spec": self.spec.model_dump(mode="json"),
                "cells": [r.to_dict() for r in self.ordered()], "wall_s": self.wall_s,
                "cancelled": self.cancelled, "executor": self.executor, "info": self.info}

    @staticmethod
    def load(folder: str | Path) -> SweepResult:
        """A sweep written by :meth:`write` (its ``sweep.json``)."""
        return SweepResult.from_dict(json.loads((Path(folder) / "sweep.json").read_text(encoding="utf-8")))

    @staticmethod
    def from_dict(d: dict[str, Any]) -> SweepResult:
        cells = [CellRecord.from_dict(c) for c in d["cells"]]
        return SweepResult(parse_scenario(d["scenario"]), SweepSpec.model_validate(d["spec"]),
                           {c.index: c for c in cells}, d.get("wall_s", 0.0), d.get("cancelled", False),
                           d.get("executor", ""), d.get("info", {}))

    # ---------------------------------------------------------------- output

    def table_columns(self) -> dict[str, list[Any]]:
        """The results table: one row per planned cell; columns ``i<k>`` and the axis paths (a categorical
        axis's column holds its words), then the record's fields, and ``share.<id>``, ``peak_cs.<id>``,
        ``clearance.<id>`` per obstacle."""
        ids = [o.id for o in self.scenario.obstacles]
        swept = {a.path for a in self.spec.axes}
        cols: dict[str, list[Any]] = {}

        def put(name: str, v: Any) -> None:
            cols.setdefault(name, []).append(v)

        for r in self.ordered():
            for k, (axis, i, v) in enumerate(zip(self.spec.axes, r.index, r.values, strict=True)):
                put(f"i{k}", i)
                put(axis.path, v)
            for name in ("status", "principle", "J1_star", "J1", "J1_worst", "J2", "epsilon_abs", "manoeuvre",
                         "braking", "dominant"):
                if name not in swept:  # a principle axis's column is the cell's principle already
                    put(name, getattr(r, name))
            put("worst_obstacle", r.worst_obstacle or "none")
            put("dominant_share", r.shares.get(r.dominant, 0.0))
            put("contact", ",".join(r.contact))
            put("sides", json.dumps(r.sides, sort_keys=True))
            for oid in ids:
                put(f"share.{oid}", r.shares.get(oid, 0.0))
                put(f"peak_cs.{oid}", r.peak_cs.get(oid, 0.0))
                put(f"clearance.{oid}", r.clearance.get(oid, math.nan))
            for name in ("warm", "cold_retry", "problem", "seconds", "build_s", "iterations", "attempt", "worker"):
                put(name, getattr(r, name))
            put("checks_ok", r.ok)
            put("problems", "; ".join(r.problems))
            put("message", r.message)
        return cols

    def write(self, out: str | Path) -> list[Path]:
        """Write ``cells.parquet``, ``cells.csv``, ``paths.json`` and ``sweep.json`` (everything, for
        :meth:`load`); :func:`planner.io.sweep_figures.write_sweep` writes these and the maps."""
        import pyarrow as pa
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        table = pa.table(self.table_columns()) if self.cells else pa.table({})
        meta = {"csplan.sweep": json.dumps({"spec": self.spec.model_dump(mode="json"), "scenario": self.scenario.name,
                                            "summary": self.summary()})}
        table = table.replace_schema_metadata(meta)
        written = [out / "cells.parquet", out / "cells.csv", out / "paths.json", out / "sweep.json"]
        pq.write_table(table, written[0])
        pacsv.write_csv(table, written[1])
        paths = {"axes": [a.path for a in self.spec.axes], "t": self.ordered()[0].path_t if self.cells else [],
                 "cells": [{"index": list(r.index), "values": list(r.values), "x": r.path_x, "y": r.path_y}
                           for r in self.ordered()]}
        written[2].write_text(json.dumps(paths) + "\n", encoding="utf-8")
        written[3].write_text(json.dumps({**self.to_dict(), "summary": self.summary()}) + "\n", encoding="utf-8")
        return written
