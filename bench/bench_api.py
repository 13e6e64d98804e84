"""API throughput benchmark: a plan over HTTP against the same plan in-process, and eight
different plans sent at once against eight plans' CPU time divided by the cores.

Runs ``csplan serve`` twice: with the old sizing (``CSPLAN_PLANNER_WORKERS=1``: every plan one
thread) and with the pool sharing the cores (``0``, the default). The result cache is off so every
request is solved. Writes ``bench/results/api_results.json``::

    .venv/bin/python bench/bench_api.py
"""

from __future__ import annotations

import argparse
import asyncio
import json
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from app.pool import usable_cores

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench._serve import ROOT, cpu_seconds, serve  # noqa: E402
from planner import PlannerOptions, Scenario, load_scenario, plan

SCENARIO = ROOT / "scenarios" / "scenario2.json"


def variants(n: int, step_m: float = 0.2) -> list[Scenario]:
    """``n`` different scenarios: scenario 2 with its last obstacle shifted ``step_m`` at a time."""
    base = load_scenario(SCENARIO)
    out = []
    for i in range(n):
        d = base.to_json_dict()
        o = d["obstacles"][-1]
        o["position"] = [o["position"][0], o["position"][1] + step_m * i]
        out.append(Scenario.model_validate(d))
    return out


def in_process(scenarios: list[Scenario], repeats: int) -> dict[str, Any]:
    opts = PlannerOptions(workers=usable_cores())
    plan(scenarios[0], options=opts)  # build once
    walls, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        plan(scenarios[0], options=opts)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    cpu_each = []
    for sc in scenarios:  # CPU of each of the concurrent batch's plans, one after another
        c = time.process_time()
        plan(sc, options=opts)
        cpu_each.append(time.process_time() - c)
    return {"plan_median_ms": 1000 * statistics.median(walls), "plan_cpu_median_ms": 1000 * statistics.median(cpus),
            "batch_cpu_s": sum(cpu_each), "repeats": repeats}


def solve_ms(r: httpx.Response) -> float:
    """The server's own time from submitting the plan to its result (header ``Server-Timing``)."""
    first = r.headers["server-timing"].split(",")[0]
    return float(first.split("dur=")[1].split(";")[0])


async def over_http(base: str, pid: int, scenarios: list[Scenario], repeats: int) -> dict[str, Any]:
    bodies = [sc.to_json_dict() for sc in scenarios]
    async with httpx.AsyncClient(base_url=base, timeout=600) as c:
        await c.post("/api/plan", json=bodies[0])  # build once
        walls, overheads = [], []
        for _ in range(repeats):
            t = time.perf_counter()
            r = await c.post("/api/plan", json=bodies[0])
            wall = time.perf_counter() - t
            assert r.status_code == 200, r.text
            walls.append(wall)
            overheads.append(1000 * wall - solve_ms(r))  # parsing, validation, rendering, HTTP, gzip
        cpu0, t = cpu_seconds(pid), time.perf_counter()
        answers = await asyncio.gather(*(c.post("/api/plan", json=b) for b in bodies))
        batch, server_cpu = time.perf_counter() - t, cpu_seconds(pid) - cpu0
        assert all(a.status_code == 200 for a in answers), [a.status_code for a in answers]
    return {"plan_median_ms": 1000 * statistics.median(walls), "http_overhead_median_ms": statistics.median(overheads),
            "http_overhead_max_ms": max(overheads), "batch_wall_s": batch, "batch_server_cpu_s": server_cpu,
            "batch_effective_cores": server_cpu / batch}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "api_results.json")
    args = ap.parse_args()
    cores = usable_cores()
    scenarios = variants(args.batch)
    local = in_process(scenarios, args.repeats)
    print(f"in-process: plan {local['plan_median_ms']:.0f} ms (CPU {local['plan_cpu_median_ms']:.0f} ms); "
          f"{args.batch} plans' CPU {local['batch_cpu_s']:.2f} s / {cores} cores "
          f"= {local['batch_cpu_s'] / cores:.2f} s")
    runs = {}
    for label, planner_workers in (("one_thread_per_plan", "1"), ("shared_cores", "0")):
        env = {"CSPLAN_WORKERS": str(cores), "CSPLAN_PLANNER_WORKERS": planner_workers, "CSPLAN_PLAN_CACHE_TTL_S": "0",
               "CSPLAN_QUEUE_LIMIT": "64"}
        with serve(**env) as (base, pid):
            got = asyncio.run(over_http(base, pid, scenarios, args.repeats))
        got["batch_vs_its_cpu_over_cores"] = got["batch_wall_s"] / (got["batch_server_cpu_s"] / cores)
        got["batch_vs_in_process_cpu_over_cores"] = got["batch_wall_s"] / (local["batch_cpu_s"] / cores)
        runs[label] = got
        print(f"{label}: plan over HTTP {got['plan_median_ms']:.0f} ms, of which HTTP etc. "
              f"{got['http_overhead_median_ms']:.1f} ms (median); {args.batch} at once {got['batch_wall_s']:.2f} s, "
              f"server CPU {got['batch_server_cpu_s']:.2f} s = {got['batch_effective_cores']:.2f} cores busy; "
              f"wall / (CPU/cores) = {got['batch_vs_its_cpu_over_cores']:.2f}")
    out = {"machine": {"cores": cores, "python": platform.python_version(), "load_avg_1m_at_end": _load()},
           "note": "a shared machine: wall times include other jobs' load; the overhead is client wall minus the "
                   "server's own Server-Timing solve time, the batch is compared with the server's own CPU time",
           "scenario": SCENARIO.name, "in_process": local, "http": runs}
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


def _load() -> float | None:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except OSError:
        return None


if __name__ == "__main__":
    main()
