"""The solve pool on a Dask cluster: a burst of 30 different plans with 1 and with 2 worker processes.

A ``distributed.LocalCluster`` of ``n`` single-threaded worker processes; a :class:`app.pool.SolvePool`
whose plans go to it (:class:`app.dask_plans.DaskPlans`, ``n`` pool threads, no result cache). Each
cluster first plans every scenario once (each worker builds its problems and loads its kernels: a
worker keeps them), then the burst is timed: 30 variants of scenario 2 (its last obstacle shifted
2 cm at a time, so no two are one request) submitted at once, wall time until the last answer.
1 and 2 workers alternate, ``--repeats`` times; target: 2 workers >= 1.6x as fast. Writes
``bench/results/dask_plans_results.json``.

    .venv/bin/python bench/bench_dask_plans.py [--repeats 3]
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
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import distributed  # noqa: E402

from app.dask_plans import DaskPlans  # noqa: E402
from app.pool import SolvePool  # noqa: E402
from bench.bench_api import variants  # noqa: E402
from planner import PlannerOptions, Scenario  # noqa: E402


class Cluster:
    def __init__(self, n: int) -> None:
        self.cluster = distributed.LocalCluster(processes=True, n_workers=n, threads_per_worker=1,
                                                dashboard_address=None, worker_dashboard_address=None)
        self.client = distributed.Client(self.cluster)
        self.pool = SolvePool(workers=n, queue_limit=64, options=PlannerOptions(time_budget_s=60.0), cache_ttl_s=0,
                              plan_fn=DaskPlans(self.cluster.scheduler_address, client=self.client))

    def burst(self, scenarios: list[Scenario]) -> float:
        t = time.perf_counter()
        futures = [self.pool.submit(sc) for sc in scenarios]
        for f in futures:
            assert f.result(timeout=600).status != "failed"
        return time.perf_counter() - t

    def close(self) -> None:
        self.pool.shutdown()
        self.client.close()
        self.cluster.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--plans", type=int, default=30)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "dask_plans_results.json"))
    args = ap.parse_args()
    scenarios = variants(args.plans, step_m=0.02)
    clusters = {n: Cluster(n) for n in (1, 2)}
    times: dict[int, list[float]] = {1: [], 2: []}
    try:
        for c in clusters.values():
            c.burst(scenarios)  # every worker builds its problems once
        for _ in range(args.repeats):
            for n, c in clusters.items():
                times[n].append(c.burst(scenarios))
    finally:
        for c in clusters.values():
            c.close()
    speedups = [a / b for a, b in zip(times[1], times[2], strict=True)]
    out: dict[str, Any] = {
        "what": __doc__.split("\n")[0],
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "load": os.getloadavg()},
        "plans": args.plans,
        "target": "2 workers >= 1.6x as fast as 1",
        "burst_s": {str(n): v for n, v in times.items()},
        "median_burst_s": {str(n): statistics.median(v) for n, v in times.items()},
        "median_speedup_2_over_1": statistics.median(speedups),
    }
    print(f"{args.plans} plans: 1 worker {out['median_burst_s']['1']:.2f} s, 2 workers "
          f"{out['median_burst_s']['2']:.2f} s, speed-up {out['median_speedup_2_over_1']:.2f}")
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
