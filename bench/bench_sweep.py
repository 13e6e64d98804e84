"""Sweep benchmark: scenario 2 (pedestrian C x child C), local executor and a Dask LocalCluster.

``python bench/bench_sweep.py --n 21 --out bench/results/sweep_results.json`` plans an n x n grid of
``severity_table.pedestrian`` x ``obstacles.pedestrian_2.severity`` from 10 to 200 on
``scenarios/scenario2_child.json``: the local process pool (wall time, cells/s), a LocalCluster
with 1 and with 2 worker processes (speed-up), and a sample of cells planned cold against their
time inside the sweep (warm-start speed-up).  Targets: 21 x 21 in <= 60 s locally;
2 workers >= 1.7x faster than 1.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner import PlannerOptions, load_scenario, plan  # noqa: E402
from planner.runtime.memory import keep_freed_memory  # noqa: E402
from planner.studies.executor import DaskExecutor, LocalExecutor  # noqa: E402
from planner.studies.sweep import run_sweep  # noqa: E402
from planner.studies.sweep_result import SweepResult  # noqa: E402
from planner.studies.sweep_spec import cell_scenario  # noqa: E402


def spec(n: int, warm: str) -> dict[str, object]:
    return {"axes": [{"path": "severity_table.pedestrian", "start": 10, "stop": 200, "count": n},
                     {"path": "obstacles.pedestrian_2.severity", "start": 10, "stop": 200, "count": n}],
            "warm_start": warm}


def tick(label: str):  # type: ignore[no-untyped-def]
    def progress(p, rec):  # type: ignore[no-untyped-def]
        if rec is not None and (p.done % 10 == 0 or p.done == p.total):
            print(f"  {label}: {p.done}/{p.total} cells, {p.rate:.2f} cells/s", file=sys.stderr, flush=True)
    return progress


def summary(res: SweepResult) -> dict[str, object]:
    s = res.summary()
    return {k: s[k] for k in ("planned", "wall_s", "cells_per_s", "status", "failed_checks", "warm_cells",
                              "cold_cells", "warm_median_s", "cold_median_s", "manoeuvres")}


def main() -> int:
    keep_freed_memory()  # as the service and the command line do (planner.runtime.memory)
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=21)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--warm", default="warm", choices=["warm", "seed", "none"])
    ap.add_argument("--cold-sample", type=int, default=8)
    ap.add_argument("--skip-dask", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "sweep_results.json"))
    args = ap.parse_args()
    sc = load_scenario(ROOT / "scenarios" / "scenario2_child.json")
    opts = PlannerOptions(time_budget_s=60.0, workers=1)
    out: dict[str, object] = {"grid": f"{args.n} x {args.n}", "scenario": "scenarios/scenario2_child.json",
                              "warm_start": args.warm, "machine": {"cpus": os.cpu_count(), "load": os.getloadavg(),
                                                                   "python": platform.python_version()}}
    with LocalExecutor(args.workers) as ex:
        run_sweep(sc, {"axes": [{"path": "epsilon", "values": [1e-4, 1e-3]}]}, ex, opts)  # start + compile once
        t = time.perf_counter()
        local = run_sweep(sc, spec(args.n, args.warm), ex, opts, progress=tick("local"))
        out["local"] = {"workers": args.workers, "wall_s": time.perf_counter() - t, **summary(local)}
        print("local", out["local"], flush=True)
    cells = sorted(local.cells)
    step = max(1, len(cells) // args.cold_sample)
    sample = [local.cells[k] for k in cells[::step] if local.cells[k].warm][: args.cold_sample]
    cold_s = []
    for r in sample:
        t = time.perf_counter()
        plan(cell_scenario(sc, local.spec, r.values), options=opts)
        cold_s.append(time.perf_counter() - t)
    if sample:
        out["warm_vs_cold"] = {"cells": len(sample),
                               "warm_in_sweep_median_s": statistics.median(r.seconds for r in sample),
                               "same_cells_cold_median_s": statistics.median(cold_s)}
        print("warm_vs_cold", out["warm_vs_cold"], flush=True)
    if not args.skip_dask:
        import distributed

        dask: dict[str, object] = {}
        for n_workers in (1, 2):
            with distributed.LocalCluster(processes=True, n_workers=n_workers, threads_per_worker=1,
                                          dashboard_address=None) as cluster, distributed.Client(cluster) as client:
                ex2 = DaskExecutor(client=client)
                run_sweep(sc, {"axes": [{"path": "epsilon", "values": [1e-4] * n_workers * 2}]}, ex2, opts,
                          block_size=1)  # every worker imports and compiles once
                t = time.perf_counter()
                res = run_sweep(sc, spec(args.n, args.warm), ex2, opts, progress=tick(f"dask {n_workers}"))
                dask[f"{n_workers}_workers"] = {"wall_s": time.perf_counter() - t, **summary(res)}
                print("dask", n_workers, dask[f"{n_workers}_workers"], flush=True)
        w1 = dask["1_workers"]["wall_s"]  # type: ignore[index]
        w2 = dask["2_workers"]["wall_s"]  # type: ignore[index]
        dask["speedup_2_vs_1"] = w1 / w2
        out["dask_localcluster"] = dask
    Path(args.out).write_text(json.dumps(out, indent=1, default=str) + "\n", encoding="utf-8")
    print(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
