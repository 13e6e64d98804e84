"""Planner benchmark: the first planner ("multistart") against the new one ("global"), in one run.

Per scenario (the paper's three and ``scenarios/stress/``), medians over ``--repeats`` runs:

* the global stage alone: its time and the number of control profiles it evaluates;
* a cold plan (both levels, the whole search) with each method;
* a warm re-plan after moving the obstacle a participant would drag (the largest contributor
  that is not a building) by 1 m across the road, with each method, and a cold plan of that moved
  scene (``cold_moved_plan``: what the re-plan saves; ``warm_over_cold`` is their ratio);
* one :func:`planner.follow` step (the live-drag step) after the same move;
* with ``--workers`` above 1, the new planner's cold plan and warm re-plan again, pair by pair with
  the same in one process (``workers=1``: no helper process, :mod:`planner.runtime.parallel`);
* one local level-1 solve from the first seed: IPOPT on the node grid (the first planner's unit
  of work) and the stage SQP (the new one's);
* the ratios new / old of the cold plan and the warm re-plan, and whether both found the same J1*.

Writes ``bench/results/results.json`` (or ``--out``), as ``make bench`` does.  These machines are
shared: quote medians and ratios measured in one run, never single timings.  Pin to one core with
``taskset -c 0`` for one-core numbers.
``--clock cpu`` times the process's CPU seconds (all its threads) instead of the wall clock: on a
machine loaded by others the wall time of a single-threaded plan grows with the load, its CPU time
much less.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from planner import PlannerOptions, PlanResult, Scenario, follow, load_scenario, plan
from planner.formulation.transcription import transcribe
from planner.runtime.memory import keep_freed_memory
from planner.runtime.parallel import DEFAULT_POOL
from planner.runtime.problem_cache import DEFAULT_CACHE
from planner.search.global_stage import global_stage
from planner.search.seeds import make_seeds
from planner.solvers.node_solve import local_solve, resimulate
from planner.solvers.stage_solver import StageSolver

ROOT = Path(__file__).resolve().parents[1]
PAPER = ["scenario1.json", "scenario2.json", "scenario2_child.json"]


def _stats(samples: list[float]) -> dict[str, Any]:
    return {
        "median_ms": 1000 * statistics.median(samples),
        "min_ms": 1000 * min(samples),
        "max_ms": 1000 * max(samples),
        "n": len(samples),
    }


CLOCK: Callable[[], float] = time.perf_counter
"""The clock :func:`_time` reads (``--clock``): the wall clock, or ``time.process_time``."""


def _time(fn: Callable[[], object], repeats: int, setup: Callable[[], object] | None = None,
          keep: list[Any] | None = None) -> list[float]:
    """Times (:data:`CLOCK`) of ``repeats`` calls of ``fn``, each after an untimed ``setup``; their
    results are appended to ``keep`` if given."""
    out = []
    for _ in range(repeats):
        if setup is not None:
            setup()
        t = CLOCK()
        got = fn()
        out.append(CLOCK() - t)
        if keep is not None:
            keep.append(got)
    return out


def _split(plans: list[PlanResult]) -> dict[str, float]:
    """Where a plan's wall time went, medians [ms]: the global stage, the level-1 search after it
    (warm starts and refinements), level 2, and the rest (set-up, the result's severity report)."""
    parts = {
        "global_stage_ms": [p.timing.get("global_stage_s", 0.0) for p in plans],
        "level1_search_ms": [p.timing["level1_s"] - p.timing.get("global_stage_s", 0.0) for p in plans],
        "level2_ms": [p.timing["level2_s"] for p in plans],
        "rest_ms": [p.timing["total_s"] - p.timing["level1_s"] - p.timing["level2_s"] for p in plans],
    }
    return {k: 1000 * statistics.median(v) for k, v in parts.items()}


def _dragged(sc: Scenario, base_top: list[str]) -> Scenario:
    """``sc`` with the obstacle a participant would drag moved 1 m across the road."""
    movable = [o for o in sc.obstacles if o.kind.value not in ("building", "bus_station")]
    target = min(movable, key=lambda o: base_top.index(o.id) if o.id in base_top else len(base_top))
    return sc.with_obstacle_moved(target.id, 0.0, 1.0)


def _one_process(sc: Scenario, moved: Scenario, base: PlanResult, opts: PlannerOptions, repeats: int,
                 before_drag: Callable[[], object]) -> dict[str, Any]:
    """The cold plan and the warm re-plan with ``opts`` against the same with ``workers=1`` (no
    helper process: :mod:`planner.runtime.parallel`), pair by pair in turn; ratios are medians of the pairs'."""
    one = dataclasses.replace(opts, workers=1)
    forget = DEFAULT_CACHE.forget_global_stages
    out: dict[str, list[float]] = {"cold_helpers": [], "cold_one": [], "warm_helpers": [], "warm_one": []}
    for _ in range(repeats):
        for label, o in (("helpers", opts), ("one", one)):
            out[f"cold_{label}"] += _time(lambda o=o: plan(sc, options=o), 1, forget)  # type: ignore[misc]
            out[f"warm_{label}"] += _time(lambda o=o: plan(moved, previous=base, options=o), 1,  # type: ignore[misc]
                                          before_drag)
    ratio = {k: statistics.median(a / b for a, b in zip(out[f"{k}_helpers"], out[f"{k}_one"], strict=True))
             for k in ("cold", "warm")}
    return {"cold_plan": _stats(out["cold_one"]), "warm_replan": _stats(out["warm_one"]),
            "cold_helpers_over_one": ratio["cold"], "warm_helpers_over_one": ratio["warm"]}


def bench_scenario(path: Path, repeats: int, workers: int,
                   methods: tuple[str, ...] = ("multistart", "global")) -> dict[str, Any]:
    sc = load_scenario(path)
    row: dict[str, Any] = {"scenario": str(path.relative_to(ROOT)), "obstacles": len(sc.obstacles)}
    stage = global_stage(sc)
    row["global_stage"] = {**_stats(_time(lambda: global_stage(sc), repeats)),
                           "profiles": stage.profiles_evaluated, "classes": stage.classes}
    results: dict[str, Any] = {}
    # cold: no global-stage cache of this ego (a new scene); warm: the cache holds the stage of
    # ``sc`` only, as after the plan before a drag (a repeat of the same re-plan would find
    # everything cached)
    forget = DEFAULT_CACHE.forget_global_stages

    def before_drag() -> None:
        forget()
        global_stage(sc, cache=DEFAULT_CACHE.global_stage_cache(sc))

    for method in methods:
        opts = PlannerOptions(method=method, workers=workers, time_budget_s=60.0)
        base = plan(sc, options=opts)  # builds the problem once, warms the solver instances
        moved = _dragged(sc, [oid for oid, _, _ in base.top_contributors(len(sc.obstacles))])
        j1_warm = plan(moved, previous=base, options=opts).J1_level1
        forget()
        j1_cold = plan(moved, options=opts).J1_level1
        floor = opts.epsilon_floor * transcribe(moved, opts).j1_ref
        cold = _time(lambda opts=opts: plan(sc, options=opts), repeats, forget)  # type: ignore[misc]
        warm_plans: list[PlanResult] = []
        warm = _time(lambda opts=opts, base=base, moved=moved: plan(moved, previous=base, options=opts),  # type: ignore[misc]
                     repeats, before_drag if method == "global" else None, warm_plans)
        cold_moved = _time(lambda opts=opts, moved=moved: plan(moved, options=opts), repeats,  # type: ignore[misc]
                           forget)
        results[method] = {"status": base.status, "J1": base.J1_level1, "J2": base.J2_level2,
                           "starts": len(base.candidates), "cold_plan": _stats(cold), "warm_replan": _stats(warm),
                           "cold_moved_plan": _stats(cold_moved), "warm_split": _split(warm_plans),
                           "warm_over_cold": statistics.median(warm) / statistics.median(cold_moved),
                           # J1 below the floor of eq. (16)'s epsilon is one tie (no contact)
                           "J1_warm_over_cold": max(j1_warm, floor) / max(j1_cold, floor)}
        if method == "global":
            step = _time(lambda base=base, moved=moved, opts=opts: follow(moved, base, options=opts), repeats)  # type: ignore[misc]
            results[method]["follow_step"] = _stats(step)
            if workers > 1:
                results[method]["one_process"] = _one_process(sc, moved, base, opts, repeats, before_drag)
    row.update(results)
    if "multistart" not in results:
        return row
    opts = PlannerOptions(workers=workers)
    tr = transcribe(sc, opts)
    stage_solver = StageSolver(DEFAULT_CACHE.stage(tr.key, opts), tr, opts)
    first_seed = make_seeds(sc, tr.obstacles)[0].controls
    row["stage_level1_solve"] = _stats(_time(
        lambda: stage_solver.solve(1, first_seed, None, time.perf_counter() + 60.0), repeats))
    prob = DEFAULT_CACHE.get(tr.key, opts)
    p1 = prob.pack(tr.params, (1.0, opts.regularisation, opts.regularisation))
    w0 = resimulate(prob, tr, first_seed)
    row["local_level1_solve"] = _stats(_time(lambda: local_solve(prob, tr, p1, w0, tr.ubg, 60.0), repeats))
    old, new = results["multistart"], results["global"]
    row["ratio_new_over_old"] = {
        "cold_plan": new["cold_plan"]["median_ms"] / old["cold_plan"]["median_ms"],
        "warm_replan": new["warm_replan"]["median_ms"] / old["warm_replan"]["median_ms"],
    }
    row["J1_new_over_old"] = new["J1"] / old["J1"] if old["J1"] > 0 else (1.0 if new["J1"] == 0 else float("inf"))
    return row


def paths(only: list[str] | None) -> list[Path]:
    """The paper scenarios and ``scenarios/stress``, or those named in ``only``."""
    found = [ROOT / "scenarios" / n for n in PAPER] + sorted((ROOT / "scenarios" / "stress").glob("*.json"))
    return [p for p in found if p.name != "reference.json" and (not only or p.name in only)]


def _global_only(found: list[Path], repeats: int, workers: int) -> None:
    print(f"{'scenario':<34}{'cold':>8}{'cold moved':>12}{'warm':>8}{'warm/cold':>11}{'follow':>8}{'J1 warm/cold':>14}"
          "   warm: stage / level 1 / level 2 / rest [ms, wall]")
    for p in found:
        r = bench_scenario(p, repeats, workers, ("global",))["global"]
        m = lambda d: f"{d['median_ms']:.0f}"  # noqa: E731
        print(f"{p.name:<34}{m(r['cold_plan']):>8}{m(r['cold_moved_plan']):>12}{m(r['warm_replan']):>8}"
              f"{r['warm_over_cold']:>11.2f}{m(r['follow_step']):>8}{r['J1_warm_over_cold']:>14.4f}   "
              + " / ".join(f"{v:.1f}" for v in r["warm_split"].values()), flush=True)


def main() -> None:
    keep_freed_memory()  # as the service and the command line do (planner.runtime.memory)
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--workers", type=int, default=PlannerOptions().workers)
    ap.add_argument("--only", nargs="*", help="scenario file names to run (default: all)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "results.json")
    ap.add_argument("--methods", nargs="+", default=["multistart", "global"], choices=["multistart", "global"],
                    help="'global' alone: only the new planner's cold plan, warm re-plan and follow step (no ratios)")
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                    help="'cpu': the process's CPU seconds instead of the wall clock (a loaded machine)")
    args = ap.parse_args()
    if args.workers > 1 and DEFAULT_POOL.enabled and not DEFAULT_POOL.start(wait_s=120.0):
        print("warning: the helper processes did not start within 120 s; plans run in one process")
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    if args.methods == ["global"]:
        _global_only(paths(args.only), args.repeats, args.workers)
        return
    rows = []
    head = (f"{'scenario':<34}{'obst':>5}{'stage ms':>10}{'profiles':>9}{'cold old':>10}{'cold new':>10}"
            f"{'warm old':>10}{'warm new':>10}{'follow':>8}{'local':>8}{'stage':>8}{'J1 new/old':>11}"
            f"{'helpers/1p cold, warm':>24}")
    print(head)
    for p in paths(args.only):
        r = bench_scenario(p, args.repeats, args.workers)
        rows.append(r)
        m = lambda d: f"{d['median_ms']:.0f}"  # noqa: E731
        print(f"{p.name:<34}{r['obstacles']:>5}{m(r['global_stage']):>10}{r['global_stage']['profiles']:>9}"
              f"{m(r['multistart']['cold_plan']):>10}{m(r['global']['cold_plan']):>10}"
              f"{m(r['multistart']['warm_replan']):>10}{m(r['global']['warm_replan']):>10}"
              f"{m(r['global']['follow_step']):>8}{m(r['local_level1_solve']):>8}"
              f"{m(r['stage_level1_solve']):>8}{r['J1_new_over_old']:>11.4f}"
              + (f"{one['cold_helpers_over_one']:>16.2f}, {one['warm_helpers_over_one']:.2f}"
                 if (one := r["global"].get("one_process")) else ""),
              flush=True)
    summary = {k: statistics.median(r["ratio_new_over_old"][k] for r in rows) for k in ("cold_plan", "warm_replan")}
    print(f"median ratio new/old: cold plan {summary['cold_plan']:.2f}, warm re-plan {summary['warm_replan']:.2f}")
    ones = [r["global"]["one_process"] for r in rows if "one_process" in r["global"]]
    if ones:
        summary.update({f"{k}_helpers_over_one_process": statistics.median(o[f"{k}_helpers_over_one"] for o in ones)
                        for k in ("cold", "warm")})
        print(f"median ratio with helpers / one process: cold plan {summary['cold_helpers_over_one_process']:.2f}, "
              f"warm re-plan {summary['warm_helpers_over_one_process']:.2f}")
    if args.out:
        meta = {"python": platform.python_version(), "machine": platform.machine(), "workers": args.workers,
                "clock": args.clock,
                "repeats": args.repeats, "date": time.strftime("%Y-%m-%d %H:%M"),
                "options": {k: v for k, v in dataclasses.asdict(PlannerOptions()).items() if k != "global_stage"}}
        args.out.write_text(json.dumps({"meta": meta, "summary_ratio_new_over_old": summary, "results": rows},
                                       indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
