"""Warm re-plans against cold plans after many small drags: is a re-plan as global as a cold plan?

For every paper and stress scenario: plan it, take the 3 obstacles (not buildings) that come
nearest the planned path, and move each by 1 m in x and in y, both ways (12 drags per scenario).
Each moved scene is planned twice: as a re-plan from the first plan (``previous=``, the designer's
and ``previous_plan_id``'s way) and cold (a fresh :class:`planner.runtime.problem_cache.ProblemCache`). A drag
fails when the re-plan's J1* is above the cold plan's by more than 2 % (differences below the
epsilon floor of eq. (16) are ties).  Prints each failure and a summary and writes
``bench/results/drag_check_results.json`` (or ``--out``).

    .venv/bin/python bench/drag_check.py [--only scenario1.json ...] [--out /tmp/drags.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_planner import paths  # noqa: E402

from planner import PlannerOptions, Scenario, load_scenario, plan  # noqa: E402
from planner.formulation.transcription import transcribe  # noqa: E402
from planner.runtime.memory import keep_freed_memory  # noqa: E402
from planner.runtime.problem_cache import ProblemCache  # noqa: E402

MOVES = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))
TOLERANCE = 0.02


def nearest_obstacles(sc: Scenario, t: np.ndarray, states: np.ndarray, count: int = 3) -> list[str]:
    """The ``count`` obstacles (not buildings) whose closest approach to the path is smallest."""
    gaps = []
    for o in sc.obstacles:
        if o.kind.value == "building":
            continue
        x, y, *_ = o.states(t)
        gaps.append((float(np.min(np.hypot(states[:, 0] - x, states[:, 1] - y))), o.id))
    return [oid for _, oid in sorted(gaps)[:count]]


def check(path: Path, options: PlannerOptions) -> list[dict[str, Any]]:
    sc = load_scenario(path)
    first = plan(sc, options=options)
    rows = []
    for oid in nearest_obstacles(sc, first.level2.t, first.level2.states):
        for dx, dy in MOVES:
            sc2 = sc.with_obstacle_moved(oid, dx, dy)
            t0 = time.perf_counter()
            warm = plan(sc2, previous=first, options=options)
            t1 = time.perf_counter()
            cold = plan(sc2, options=options, cache=ProblemCache())
            t2 = time.perf_counter()
            floor = options.epsilon_floor * transcribe(sc2, options).j1_ref
            rows.append({"scenario": path.name, "obstacle": oid, "move": [dx, dy], "J1_warm": warm.J1_level1,
                         "J1_cold": cold.J1_level1, "ok": warm.J1_level1 <= cold.J1_level1 * (1 + TOLERANCE) + floor,
                         "ratio": max(warm.J1_level1, floor) / max(cold.J1_level1, floor),
                         "warm_s": t1 - t0, "cold_s": t2 - t1})
    return rows


def main() -> None:
    keep_freed_memory()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="scenario file names (default: the paper and stress scenarios)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "drag_check_results.json")
    args = ap.parse_args()
    options = PlannerOptions(time_budget_s=60.0)
    rows: list[dict[str, Any]] = []
    for path in paths(args.only):
        got = check(path, options)
        rows += got
        worst = max(got, key=lambda r: r["ratio"])
        print(f"{path.name:<30} {len(got)} drags, {sum(not r['ok'] for r in got)} above the cold plan, "
              f"worst warm/cold {worst['ratio']:.4f} ({worst['obstacle']} by {worst['move']})", flush=True)
        for r in got:
            if not r["ok"]:
                print(f"    {r['obstacle']} by {r['move']}: J1 warm {r['J1_warm']:.6g}, cold {r['J1_cold']:.6g}")
    failed = [r for r in rows if not r["ok"]]
    print(f"{len(rows)} drags, {len(failed)} with the re-plan more than {100 * TOLERANCE:g} % above the cold plan")
    if args.out:
        args.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d %H:%M"), "drags": len(rows),
                                        "failed": failed, "rows": rows}, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
