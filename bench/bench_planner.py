"""Planner benchmark: build, cold plan, warm re-plan and one local level-1 solve per paper scenario.

Prints medians and spreads and writes them as JSON (``--out``).  Run ``make bench``; pin the run to
one core with ``taskset -c 0`` to report against the one-core targets (cold <= 100 ms, warm <= 20 ms).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from planner import PlannerOptions, load_scenario, plan
from planner.kernel import _build, symbolic_kernels
from planner.ocp import CompiledProblem, sample_cost_function
from planner.seeds import make_seeds
from planner.solve import DEFAULT_CACHE, local_solve, resimulate, transcribe

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ["scenario1.json", "scenario2.json", "scenario2_child.json"]


def _stats(samples: list[float]) -> dict[str, Any]:
    return {
        "median_ms": 1000 * statistics.median(samples),
        "min_ms": 1000 * min(samples),
        "max_ms": 1000 * max(samples),
        "n": len(samples),
    }


def _time(fn: Callable[[], object], repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def bench_scenario(name: str, repeats: int, build_repeats: int, workers: int) -> dict[str, Any]:
    sc = load_scenario(ROOT / "scenarios" / name)
    opts = PlannerOptions(workers=workers)
    tr = transcribe(sc, opts)
    sym = symbolic_kernels(sample_cost_function(tr.key))
    with tempfile.TemporaryDirectory() as tmp:  # what a fresh machine pays once per slot layout
        kernel_compile = _time(lambda: _build(sym, Path(tmp)), 1)
    build = _time(lambda: CompiledProblem(tr.key, opts.ipopt), build_repeats)
    build_sx = _time(lambda: CompiledProblem(tr.key, opts.ipopt, kernel="sx"), 1)
    prob = DEFAULT_CACHE.get(tr.key, opts.ipopt)
    base = plan(sc, options=opts)  # warms the solver instances
    cold = _time(lambda: plan(sc, options=opts), repeats)
    moved = sc.model_copy(deep=True)
    # the obstacle a workshop participant would drag: the largest contributor that is not a building
    ranked = [oid for oid, _, _ in base.top_contributors(len(sc.obstacles))]
    movable = [o for o in moved.obstacles if o.kind.value not in ("building", "bus_station")]
    target = min(movable, key=lambda o: ranked.index(o.id) if o.id in ranked else len(ranked))
    target.position = (target.position[0], target.position[1] + 1.0)  # 1 m across the road
    warm = _time(lambda: plan(moved, previous=base, options=opts), repeats)
    seed = make_seeds(sc, tr.obstacles)[0]
    p1 = prob.pack(tr.params, (1.0, opts.regularisation, opts.regularisation))
    w0 = resimulate(prob, tr, seed.controls)
    local = _time(lambda: local_solve(prob, tr, p1, w0, tr.ubg, 60.0), repeats)
    prob_sx = CompiledProblem(tr.key, opts.ipopt, kernel="sx")  # the same solve on CasADi's SX machine
    local_sx = _time(lambda: local_solve(prob_sx, tr, p1, w0, tr.ubg, 60.0), max(3, repeats // 2))
    return {
        "scenario": name,
        "key": tr.key.__dict__,
        "starts": len(base.candidates),
        "moved": target.id,
        "status": base.status,
        "kernel_compile_once": _stats(kernel_compile),
        "build": _stats(build),
        "build_sx": _stats(build_sx),
        "cold_plan": _stats(cold),
        "warm_replan": _stats(warm),
        "local_level1_solve": _stats(local),
        "local_level1_solve_sx": _stats(local_sx),
        "kernel_speedup": statistics.median(local_sx) / statistics.median(local),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--build-repeats", type=int, default=2)
    ap.add_argument("--workers", type=int, default=PlannerOptions().workers)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    rows = [bench_scenario(n, args.repeats, args.build_repeats, args.workers) for n in SCENARIOS]
    keys = ("kernel_compile_once", "build", "cold_plan", "warm_replan", "local_level1_solve", "local_level1_solve_sx")
    heads = ("kernel compile", "build", "cold plan", "warm re-plan", "local L1", "local L1 (SX)")
    print(f"{'scenario':<24}" + "".join(f"{h:>20}" for h in heads) + "   (median [min-max] ms)")
    for r in rows:
        cells = [f"{r[k]['median_ms']:.0f} [{r[k]['min_ms']:.0f}-{r[k]['max_ms']:.0f}]" for k in keys]
        print(f"{r['scenario']:<24}" + "".join(f"{c:>20}" for c in cells))
    if args.out:
        meta = {"python": platform.python_version(), "machine": platform.machine(), "workers": args.workers,
                "date": time.strftime("%Y-%m-%d %H:%M")}
        args.out.write_text(json.dumps({"meta": meta, "results": rows}, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
