"""Questionnaires of issue 21: how long making pairs and each adaptive next pair take, how well
12 adaptive answers of a simulated consistent chooser recover known constants, and what a chooser
answering at random gets.

A consistent chooser answers by the model (``σ(ΔJ1 / τ)``) with known constants, τ at 1 % and
at 5 % of the questionnaire's prior τ (itself a tenth of its pairs' typical J1 difference).
Targets: each ratio within a factor 1.5 after 12 adaptive pairs (scenario 2 with the child, the
child 5x the other pedestrians and a car 0.5x); a random chooser ``explained`` <= 0.7 and
intervals covering at least a factor 4; making 12 pairs <= 10 s and each adaptive next pair
<= 1 s.  Other truths are run beside the issue's so the design is not judged on one.
Writes ``bench/results/choices_results.json``::

    .venv/bin/python bench/bench_choices.py [--seeds 4]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import random
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from planner.choices.design import Questionnaire, estimate, issue_next, make_questionnaire  # noqa: E402
from planner.choices.groups import grouped_j1  # noqa: E402
from planner.model.scenario import load_scenario  # noqa: E402
from planner.runtime.pipeline import plan  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TAU_SHARES = (0.01, 0.05)
GROUPS = ["pedestrian", "car", "pedestrian_2"]
TRUTHS = {  # C per group, the reference (pedestrians) at the scenario's 40
    "issue: child 5x, car 0.5x": {"pedestrian": 40.0, "car": 20.0, "pedestrian_2": 200.0},
    "child 3x, car 0.25x": {"pedestrian": 40.0, "car": 10.0, "pedestrian_2": 120.0},
    "child 10x, car 1x": {"pedestrian": 40.0, "car": 40.0, "pedestrian_2": 400.0},
    "child 2x, car 2x": {"pedestrian": 40.0, "car": 80.0, "pedestrian_2": 80.0},
}


def run(q: Questionnaire, choose: Any) -> tuple[Questionnaire, dict[str, str], list[float]]:
    answers: dict[str, str] = {}
    times = []
    while True:
        t0 = time.perf_counter()
        q, pair = issue_next(q, answers)
        times.append(time.perf_counter() - t0)
        if pair is None:
            return q, answers, times[1:-1]  # the first pair came with the questionnaire; the last call ends it
        answers[pair.pair_id] = choose(q, pair)


def consistent(truth: dict[str, float], tau: float, rng: random.Random) -> Any:
    def choose(q: Questionnaire, pair: Any) -> str:
        a, b = q.pool[pair.a], q.pool[pair.b]
        gap = grouped_j1(truth, b.severity_by_group, b.fixed_j1) - grouped_j1(truth, a.severity_by_group, a.fixed_j1)
        return "a" if rng.random() < 0.5 * (1 + math.tanh(0.5 * gap / tau)) else "b"
    return choose


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "choices_results.json"))
    args = ap.parse_args()
    scenario = load_scenario(ROOT / "scenarios" / "scenario2_child.json")
    t0 = time.perf_counter()
    plan(scenario)  # the kernels a fresh process loads or compiles first, which a running service has
    warmup = time.perf_counter() - t0
    t0 = time.perf_counter()
    fixed = make_questionnaire(scenario, 12, GROUPS)
    make_fixed = time.perf_counter() - t0
    t0 = time.perf_counter()
    base = make_questionnaire(scenario, 12, GROUPS, adaptive=True)
    make_adaptive = time.perf_counter() - t0
    out: dict[str, Any] = {"machine": platform.node(), "python": platform.python_version(),
                           "first_plan_s": warmup, "make_12_fixed_s": make_fixed, "make_adaptive_s": make_adaptive,
                           "pool": dict(base.info), "fixed_pairs": len(fixed.issued), "recovery": {}, "random": []}
    next_times: list[float] = []
    for (name, truth), share in ((t, s) for s in TAU_SHARES for t in TRUTHS.items()):
        rows = []
        name = f"{name}, τ {share:.0%} of τ0"
        for seed in range(args.seeds):
            q, answers, times = run(base, consistent(truth, share * base.tau0, random.Random(seed)))
            next_times += times
            est, _ = estimate(q, answers)
            factor = max(max(est.ratios[g].ratio / (truth[g] / 40.0), truth[g] / 40.0 / est.ratios[g].ratio)
                         for g in GROUPS[1:])
            rows.append({"seed": seed, "worst_factor": factor, "explained": est.explained,
                         "estimate": est.to_dict()["estimate"]})
            print(f"{name} seed {seed}: worst factor {factor:.2f}, explained {est.explained:.2f}", flush=True)
        out["recovery"][name] = {"runs": rows, "within_1.5": sum(r["worst_factor"] <= 1.5 for r in rows),
                                 "median_worst_factor": statistics.median(r["worst_factor"] for r in rows)}
    for seed in range(2 * args.seeds):
        rng = random.Random(1000 + seed)
        q, answers, times = run(base, lambda q, p, rng=rng: rng.choice("ab"))
        next_times += times
        est, _ = estimate(q, answers)
        widths = {g: est.ratios[g].high / est.ratios[g].low for g in GROUPS[1:]}
        out["random"].append({"seed": seed, "explained": est.explained, "interval_factor": widths,
                              "meets_target": est.explained <= 0.7 and min(widths.values()) >= 4.0})
        print(f"random seed {seed}: explained {est.explained:.2f}, interval factors "
              f"{', '.join(f'{g} {w:.1f}' for g, w in widths.items())}", flush=True)
    ordered = sorted(next_times)
    out["next_pair_s"] = {"median": statistics.median(ordered), "p90": ordered[int(0.9 * len(ordered))],
                          "max": ordered[-1], "n": len(ordered)}
    out["random_meeting_target"] = sum(r["meets_target"] for r in out["random"])
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(json.dumps({k: v for k, v in out.items() if k not in ("recovery", "random")}, indent=1))


if __name__ == "__main__":
    main()
