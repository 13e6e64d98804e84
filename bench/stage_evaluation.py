"""The evaluation side of one local-solver iteration (planner.solvers.stage_sqp): roll-out with the sample
costs (``value``, once per line-search trial) and the stage derivatives (``derivative``, once per
iteration), for this checkout and a baseline checkout, in one run.

    python bench/stage_evaluation.py [--baseline /work/main] [--runs 9] [--reps 3]

Used by ``bench/bench_stages.py --before TREE`` (key ``evaluation`` of ``bench/results/stages_results.json``).  The
baseline runs in a child process with ``PYTHONPATH`` set to its checkout (the same script, the
other planner); both time the same points (the controls are computed here and handed over), with
each thread's CPU time, not wall time (the machine is shared), alternating baseline and this
checkout ``reps`` times; the figure of each is the median over the reps of per-rep medians.

The points: per scenario the best level-1 solution from the first four manoeuvre seeds (where a
solve spends its iterations: near obstacles).  ``pairs`` is the number of (sample, slot) pairs the
pruned evaluation computes there, ``all_pairs`` samples x slots.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ["scenario1.json", "scenario2.json", "scenario2_child.json"] + sorted(
    "stress/" + p.name for p in (ROOT / "scenarios" / "stress").glob("*.json")
    if p.name not in ("reference.json", "offroad_escape.json")  # offroad: the node-grid solver (drivable area)
)


def _problem(name: str) -> tuple[Any, Any, Any, Any]:
    from planner import load_scenario
    from planner.options import PlannerOptions
    try:
        from planner.formulation.stage_data import StageData
        from planner.formulation.transcription import transcribe
        from planner.solvers.stage_sqp import StageProblem
    except ImportError:  # a tree from before the subpackages
        from planner.solve import transcribe  # type: ignore[import-not-found, no-redef]
        from planner.stage_ocp import StageData, StageProblem  # type: ignore[import-not-found, no-redef]

    sc = load_scenario(ROOT / "scenarios" / name)
    tr = transcribe(sc, PlannerOptions())
    return sc, tr, StageData.from_transcription(tr), StageProblem(tr.key)


def points(names: list[str]) -> dict[str, np.ndarray]:
    """The controls (N, 2) each scenario is timed at."""
    from planner.search.seeds import make_seeds

    out = {}
    for name in names:
        sc, tr, data, prob = _problem(name)
        seeds = make_seeds(sc, tr.obstacles, 12)[:4]
        sols = [prob.level1(data, s.controls, max_iter=100, deadline=None) for s in seeds]
        out[name] = min(sols, key=lambda s: s.J1).controls
    return out


def _evaluation(prob: Any, ws: Any) -> tuple[Any, Any]:
    """``(point(data, inputs, u), linearise(inputs, pt))`` of a checked-out workspace at level 1: its
    evaluator's, or the problem's own methods in a tree from before the evaluator."""
    ev = getattr(ws, "evaluator", None)
    if ev is not None:
        return (lambda data, inputs, u: ev.point(data, inputs, u, 1, math.inf)), ev.linearise
    return ((lambda data, inputs, u: prob._point(ws, data, inputs, u, 1, math.inf)),
            (lambda inputs, pt: prob._linearise(ws, inputs, pt)))


def measure(names: list[str], controls: dict[str, np.ndarray], runs: int) -> dict[str, dict[str, float]]:
    """Per scenario: median thread-CPU ms of ``value`` and ``derivative`` at its point."""
    import planner

    out: dict[str, dict[str, float]] = {}
    for name in names:
        _, tr, data, prob = _problem(name)
        u = np.asarray(controls[name], dtype=float)
        inputs = prob._inputs(data)
        tv, td = [], []
        with prob._checkout() as ws:
            point, linearise = _evaluation(prob, ws)
            pt = point(data, inputs, u)
            linearise(inputs, pt)
            for _ in range(runs):
                t0 = time.thread_time()
                for _ in range(10):
                    pt = point(data, inputs, u)
                t1 = time.thread_time()
                for _ in range(10):
                    linearise(inputs, pt)
                t2 = time.thread_time()
                tv.append(100.0 * (t1 - t0))
                td.append(100.0 * (t2 - t1))
        row = {"value_ms": statistics.median(tv), "derivative_ms": statistics.median(td)}
        pairs = getattr(pt, "pairs", None)
        if pairs:
            row["pairs"] = float(sum(ps.size for ps in pairs))
        row["all_pairs"] = float(data.dynamic.shape[0] * tr.key.n_slots)
        out[name] = row
    out["_planner"] = {"path": planner.__file__}  # type: ignore[dict-item]
    return out


def compare(baseline: str, runs: int = 9, reps: int = 3, names: list[str] | None = None) -> dict[str, Any]:
    """This checkout against ``baseline`` (a checkout's root), alternating ``reps`` times."""
    names = names or SCENARIOS
    controls = points(names)
    with tempfile.TemporaryDirectory() as tmp:
        np.savez(Path(tmp, "points.npz"), **{n.replace("/", "__"): u for n, u in controls.items()})
        env = {**os.environ, "PYTHONPATH": str(baseline)}
        per: dict[str, list[dict[str, Any]]] = {"baseline": [], "new": []}
        for _ in range(reps):
            child = subprocess.run([sys.executable, __file__, "--child", tmp, "--runs", str(runs), *names],
                                   env=env, capture_output=True, text=True, check=True)
            per["baseline"].append(json.loads(child.stdout.strip().splitlines()[-1]))
            per["new"].append(measure(names, controls, runs))
    result: dict[str, Any] = {"baseline": str(baseline), "runs": runs, "reps": reps, "scenarios": {}}
    for name in names:
        row: dict[str, float] = {}
        for side in ("baseline", "new"):
            for k in ("value_ms", "derivative_ms"):
                row[f"{side}_{k}"] = statistics.median(r[name][k] for r in per[side])
            row[f"{side}_sum_ms"] = row[f"{side}_value_ms"] + row[f"{side}_derivative_ms"]
        row["ratio_sum_new_over_baseline"] = row["new_sum_ms"] / row["baseline_sum_ms"]
        row["pairs"] = per["new"][0][name].get("pairs", math.nan)
        row["all_pairs"] = per["new"][0][name]["all_pairs"]
        result["scenarios"][name] = row
    return result


def report(result: dict[str, Any]) -> None:
    print(f"{'scenario':34s} {'baseline v+d ms':>16s} {'new v+d ms':>12s} {'ratio':>6s} {'pairs':>12s}")
    for name, r in result["scenarios"].items():
        print(f"{name:34s} {r['baseline_value_ms']:6.3f}+{r['baseline_derivative_ms']:6.3f}  "
              f"{r['new_value_ms']:5.3f}+{r['new_derivative_ms']:5.3f} {r['ratio_sum_new_over_baseline']:6.2f} "
              f"{int(r['pairs']):5d}/{int(r['all_pairs']):5d}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline", default="/work/main")
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("names", nargs="*")
    args = ap.parse_args()
    names = args.names or SCENARIOS
    if args.child:
        loaded = np.load(Path(args.child, "points.npz"))
        controls = {n: loaded[n.replace("/", "__")] for n in names}
        print(json.dumps(measure(names, controls, args.runs)))
        return
    report(compare(args.baseline, args.runs, args.reps, names))


if __name__ == "__main__":
    main()
