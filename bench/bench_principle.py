"""The worst-off principle's cost in time (issue 22): a ``worst_off`` plan against the ``total`` plan of
the same scene, pair by pair in turn in one process.

Per scenario (the paper's three and the scenes of ``tests/planner/principle_scenes.py``, where the two
principles choose differently), medians over ``--repeats`` pairs:

* a cold plan (no global-stage cache of the ego), repeated in one process;
* a warm re-plan after the obstacle a participant would drag (the largest contributor that is not a
  building) moved 1 m across the road;
* one :func:`planner.follow` step after the same move (the live drag's step);
* the ratio worst_off / total of each, pair by pair (target: at most 1.5), and both principles'
  measures of each answer (J1_total, J1_worst and the worst obstacle).

Writes ``bench/results/principle_results.json`` (or ``--out``).  These machines are shared: quote
medians and ratios measured in one run.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner import PlannerOptions, PlanResult, Scenario, follow, load_scenario, plan  # noqa: E402
from planner.runtime.memory import keep_freed_memory  # noqa: E402
from planner.runtime.problem_cache import DEFAULT_CACHE  # noqa: E402
from planner.search.global_stage import global_stage  # noqa: E402
from tests.planner.principle_scenes import SCENES, scene  # noqa: E402

PAPER = ["scenario1.json", "scenario2.json", "scenario2_child.json"]
PRINCIPLES = ("total", "worst_off")


def _dragged(sc: Scenario, result: PlanResult) -> Scenario:
    """``sc`` with the obstacle a participant would drag moved 1 m across the road."""
    top = [oid for oid, _, _ in result.top_contributors(len(sc.obstacles))]
    movable = [o for o in sc.obstacles if o.kind.value not in ("building", "bus_station")]
    target = min(movable, key=lambda o: top.index(o.id) if o.id in top else len(top))
    return sc.with_obstacle_moved(target.id, 0.0, 1.0)


def _timed(fn: Any) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _measures(result: PlanResult) -> dict[str, Any]:
    d = result.to_dict(False)["level2"]
    return {k: d[k] for k in ("J1_total", "J1_worst", "worst_obstacle")} | {"status": result.status}


def bench(name: str, base: Scenario, repeats: int, opts: PlannerOptions) -> dict[str, Any]:
    forget = DEFAULT_CACHE.forget_global_stages
    scenes = {p: base.model_copy(update={"principle": p}) for p in PRINCIPLES}
    firsts = {p: plan(s, options=opts) for p, s in scenes.items()}  # builds and warms each problem
    moved = {p: _dragged(s, firsts["total"]) for p, s in scenes.items()}
    times: dict[str, dict[str, list[float]]] = {p: {"cold": [], "warm": [], "follow": []} for p in PRINCIPLES}
    for _ in range(repeats):
        for p in PRINCIPLES:
            forget()
            times[p]["cold"].append(_timed(lambda p=p: plan(scenes[p], options=opts)))
            forget()
            global_stage(scenes[p], cache=DEFAULT_CACHE.global_stage_cache(scenes[p]))  # as after the plan before
            times[p]["warm"].append(_timed(lambda p=p: plan(moved[p], previous=firsts[p], options=opts)))
            times[p]["follow"].append(_timed(lambda p=p: follow(moved[p], firsts[p], options=opts)))
    row: dict[str, Any] = {"scenario": name}
    for p in PRINCIPLES:
        row[p] = {k: 1000 * statistics.median(v) for k, v in times[p].items()} | _measures(firsts[p])
    row["ratio_worst_off_over_total"] = {
        k: statistics.median(a / b for a, b in zip(times["worst_off"][k], times["total"][k], strict=True))
        for k in ("cold", "warm", "follow")}
    return row


def main() -> None:
    keep_freed_memory()
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "principle_results.json")
    args = ap.parse_args()
    opts = PlannerOptions()
    cases = [(n, load_scenario(ROOT / "scenarios" / n)) for n in PAPER] + [(n, scene(n)) for n in sorted(SCENES)]
    print(f"{'scenario':<24}{'cold total':>11}{'cold w-o':>10}{'ratio':>7}{'warm total':>11}{'warm w-o':>10}"
          f"{'ratio':>7}{'follow':>8}{'w-o':>6}{'ratio':>7}   J1_worst total / worst-off")
    rows = []
    for name, sc in cases:
        r = bench(name, sc, args.repeats, opts)
        rows.append(r)
        t, w, q = r["total"], r["worst_off"], r["ratio_worst_off_over_total"]
        print(f"{name:<24}{t['cold']:>11.0f}{w['cold']:>10.0f}{q['cold']:>7.2f}{t['warm']:>11.0f}{w['warm']:>10.0f}"
              f"{q['warm']:>7.2f}{t['follow']:>8.0f}{w['follow']:>6.0f}{q['follow']:>7.2f}   "
              f"{t['J1_worst']:.4g} / {w['J1_worst']:.4g}", flush=True)
    summary = {k: statistics.median(r["ratio_worst_off_over_total"][k] for r in rows)
               for k in ("cold", "warm", "follow")}
    print("median ratio worst_off / total: " + ", ".join(f"{k} {v:.2f}" for k, v in summary.items()))
    meta = {"python": platform.python_version(), "machine": platform.machine(), "repeats": args.repeats,
            "date": time.strftime("%Y-%m-%d %H:%M"), "workers": opts.workers}
    args.out.write_text(json.dumps({"meta": meta, "summary_ratio_worst_off_over_total": summary, "results": rows},
                                   indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
