"""The stage QP's compiled condensing against numpy's, in one run: cold plans, warm re-plans and one
local level-1 solve of the paper scenarios, on one process (``workers=1``, so that both sides do the
same work in the same place).

The run alternates child processes, one with the compiled condensing (the default) and one with
numpy's (:func:`planner.solvers.condensing.condense_kernel` replaced by one that gives ``None``, as
on a machine without a C compiler), ``--rounds`` times; each child times ``--repeats`` of each
measurement and reports medians.  The ratios compiled / numpy are taken round by round (the
machine's speed drifts), and their median is reported.  Writes ``bench/results/condensing_results.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PAPER = ("scenario1.json", "scenario2.json", "scenario2_child.json")
MEASURES = ("cold_plan", "warm_replan", "local_solve")


def child(kind: str, repeats: int) -> dict[str, dict[str, float]]:
    """Medians [ms] of each measurement per scenario, with the condensing ``kind`` ("c" or "numpy")."""
    sys.path.insert(0, str(ROOT / "bench"))
    if kind == "numpy":  # every stage problem of this process condenses in numpy
        import planner.solvers.stage_sqp as stage_sqp

        stage_sqp.condense_kernel = lambda *a, **k: None  # type: ignore[assignment]
    from bench_planner import _dragged

    from planner import PlannerOptions, load_scenario, plan
    from planner.formulation.transcription import transcribe
    from planner.runtime.memory import keep_freed_memory
    from planner.runtime.problem_cache import DEFAULT_CACHE
    from planner.search.global_stage import global_stage
    from planner.search.seeds import make_seeds
    from planner.solvers.stage_solver import StageSolver

    keep_freed_memory()
    out: dict[str, dict[str, float]] = {}
    for name in PAPER:
        sc = load_scenario(ROOT / "scenarios" / name)
        opts = PlannerOptions(workers=1, time_budget_s=60.0)
        base = plan(sc, options=opts)
        moved = _dragged(sc, [oid for oid, _, _ in base.top_contributors(len(sc.obstacles))])
        plan(moved, previous=base, options=opts)
        tr = transcribe(sc, opts)
        solver = StageSolver(DEFAULT_CACHE.stage(tr.key, opts), tr, opts)
        seed = make_seeds(sc, tr.obstacles)[0].controls
        times: dict[str, list[float]] = {m: [] for m in MEASURES}
        for _ in range(repeats):
            DEFAULT_CACHE.forget_global_stages()
            t = time.perf_counter()
            plan(sc, options=opts)
            times["cold_plan"].append(time.perf_counter() - t)
            DEFAULT_CACHE.forget_global_stages()
            global_stage(sc, cache=DEFAULT_CACHE.global_stage_cache(sc))
            t = time.perf_counter()
            plan(moved, previous=base, options=opts)
            times["warm_replan"].append(time.perf_counter() - t)
            t = time.perf_counter()
            solver.solve(1, seed, None, time.perf_counter() + 60.0)
            times["local_solve"].append(time.perf_counter() - t)
        out[name] = {m: 1000 * statistics.median(v) for m, v in times.items()}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "condensing_results.json")
    ap.add_argument("--child", choices=["c", "numpy"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.repeats)))
        return
    runs: dict[str, list[dict[str, dict[str, float]]]] = {"c": [], "numpy": []}
    for r in range(args.rounds):
        for kind in ("c", "numpy") if r % 2 == 0 else ("numpy", "c"):
            got = subprocess.run([sys.executable, __file__, "--child", kind, "--repeats", str(args.repeats)],
                                 check=True, capture_output=True, text=True, cwd=ROOT)
            runs[kind].append(json.loads(got.stdout.strip().splitlines()[-1]))
    table: dict[str, Any] = {}
    print(f"{'scenario':<24}{'measure':<14}{'numpy ms':>10}{'compiled ms':>13}{'ratio':>8}")
    for name in PAPER:
        table[name] = {}
        for m in MEASURES:
            old = [run[name][m] for run in runs["numpy"]]
            new = [run[name][m] for run in runs["c"]]
            ratio = statistics.median(n / o for n, o in zip(new, old, strict=True))
            table[name][m] = {"numpy_ms": statistics.median(old), "compiled_ms": statistics.median(new),
                              "compiled_over_numpy": ratio}
            print(f"{name:<24}{m:<14}{statistics.median(old):>10.1f}{statistics.median(new):>13.1f}{ratio:>8.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"measured": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                                    "rounds": args.rounds, "repeats": args.repeats, "results": table,
                                    "runs": runs}, indent=2) + "\n")


if __name__ == "__main__":
    main()
