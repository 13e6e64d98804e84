"""Concurrent plans of one ego: eight different plans at once against the same eight in sequence.

Eight variants of scenario 2 (its last obstacle shifted 0.2 m at a time, as ``bench_api.py``) are
planned by eight threads at once and then one after another, in one process, with the global
stage's cache of the ego warm from a plan before (as on a server where participants plan the same
street). Each plan runs on its own thread only (``workers=1``), so the process's CPU time is every
plan's. Compared: a stage that waits for the ego's cache held by another plan
(``GlobalStageOptions.cache_wait_s``, the default) against one that runs without it
(``cache_wait_s=0``), in turn, ``--repeats`` times. Target: at once <= 1.2x the CPU
of in sequence. Writes ``bench/results/concurrent_results.json``.

    .venv/bin/python bench/bench_concurrent.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_api import variants  # noqa: E402
from planner import PlannerOptions, Scenario, plan  # noqa: E402
from planner.options import GlobalStageOptions  # noqa: E402


def _cpu(fn: Any) -> float:
    c = time.process_time()
    fn()
    return time.process_time() - c


def at_once(scenarios: list[Scenario], opts: PlannerOptions) -> float:
    def run() -> None:
        threads = [threading.Thread(target=plan, args=(sc,), kwargs={"options": opts}) for sc in scenarios]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    return _cpu(run)


def in_sequence(scenarios: list[Scenario], opts: PlannerOptions) -> float:
    return _cpu(lambda: [plan(sc, options=opts) for sc in scenarios])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "concurrent_results.json"))
    args = ap.parse_args()
    scenarios = variants(args.n)
    modes = {"wait": 5.0, "no wait": 0.0}
    options = {k: PlannerOptions(workers=1, global_stage=GlobalStageOptions(cache_wait_s=w)) for k, w in modes.items()}
    for opts in options.values():
        for sc in scenarios:
            plan(sc, options=opts)  # every problem built, the ego's stage cache warm
    ratios: dict[str, list[float]] = {k: [] for k in modes}
    cpu: dict[str, dict[str, list[float]]] = {k: {"at_once": [], "in_sequence": []} for k in modes}
    for _ in range(args.repeats):
        for k, opts in options.items():
            seq = in_sequence(scenarios, opts)
            once = at_once(scenarios, opts)
            cpu[k]["in_sequence"].append(seq)
            cpu[k]["at_once"].append(once)
            ratios[k].append(once / seq)
    out = {
        "what": __doc__.split("\n")[0],
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "load": os.getloadavg()},
        "target": "at once <= 1.2x the CPU of in sequence",
        "plans": args.n,
        "median_ratio_at_once_over_in_sequence": {k: statistics.median(v) for k, v in ratios.items()},
        "cpu_s": {k: {m: statistics.median(v) for m, v in d.items()} for k, d in cpu.items()},
        "ratios": ratios,
    }
    for k in modes:
        c = out["cpu_s"][k]
        print(f"{k}: at once {c['at_once']:.2f} s CPU, in sequence {c['in_sequence']:.2f} s, "
              f"ratio {out['median_ratio_at_once_over_in_sequence'][k]:.2f}")
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
