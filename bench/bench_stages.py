"""Benchmark of the stage-structured local solver (planner.stage_ocp) against IPOPT on the same NLP
and against today's local solve (planner.ocp through planner.solve), in one run, medians.

    python bench/bench_stages.py [--runs 7] [--out bench/stages_results.json]

Per paper scenario: the one-time builds; a level-1 solve from a good start (the seed that reaches
the paper's minimum) by each solver; every one of the 11 seeds (converged count, iterations); a warm
re-solve after moving the obstacle hit at the minimum by 1 m; one real-time step; a level-2 solve.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import stage_evaluation  # type: ignore[import-not-found]  # bench/, beside this file

from planner import load_scenario
from planner.evaluate import severity_along
from planner.options import PlannerOptions
from planner.seeds import make_seeds
from planner.solve import DEFAULT_CACHE, local_solve, resimulate, transcribe
from planner.stage_ocp import IpoptReference, StageData, StageProblem

ROOT = Path(__file__).resolve().parents[1]
GOOD_SEED = "swerve_left_1.75m"


def median_ms(fn: Callable[[], Any], runs: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), out


def bench_scenario(name: str, runs: int) -> dict[str, Any]:
    sc = load_scenario(ROOT / "scenarios" / name)
    opts = PlannerOptions()
    tr = transcribe(sc, opts)
    data = StageData.from_transcription(tr)
    row: dict[str, Any] = {"key": str(tr.key)}
    t0 = time.perf_counter()
    prob = StageProblem(tr.key)
    row["build_stage_s"] = time.perf_counter() - t0
    row["kernel"] = prob.kernel
    t0 = time.perf_counter()
    ref = IpoptReference(tr.key)
    row["build_ipopt_reference_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    old = DEFAULT_CACHE.get(tr.key, opts)
    row["build_old_s"] = time.perf_counter() - t0
    seeds = {s.name: s.controls for s in make_seeds(sc, tr.obstacles, 12)}
    good = seeds[GOOD_SEED]

    ms, sol = median_ms(lambda: prob.level1(data, good, max_iter=100, deadline=None), runs)
    row["stage_level1_good_start"] = {"ms": ms, "iterations": sol.iterations, "J1": sol.J1, "status": sol.status}
    def reference() -> Any:
        return ref.solve(prob, data, good)

    ms, r = median_ms(reference, max(3, runs // 2))
    row["ipopt_same_nlp_good_start"] = {"ms": ms, "iterations": r.iterations, "J1": r.J1, "status": r.status}
    p1 = old.pack(tr.params, (1.0, opts.regularisation, opts.regularisation))
    w0 = resimulate(old, tr, good)
    ms, o = median_ms(lambda: local_solve(old, tr, p1, w0, tr.ubg, 60.0), runs)
    row["old_planner_local_solve_good_start"] = {"ms": ms, "iterations": o.iterations, "J1": o.J1,
                                                 "status": o.status}
    row["J1_rel_diff_stage_vs_ipopt"] = abs(sol.J1 - r.J1) / r.J1

    per_seed = []
    for sname, u in seeds.items():
        def solve_seed(u: Any = u) -> Any:
            return prob.level1(data, u, max_iter=100, deadline=None)

        ms, s = median_ms(solve_seed, runs)
        per_seed.append({"seed": sname, "ms": ms, "iterations": s.iterations, "status": s.status, "J1": s.J1})
    row["stage_all_seeds"] = per_seed
    row["stage_seeds_converged"] = sum(s["status"] == "optimal" for s in per_seed)
    row["stage_seed_median_ms"] = statistics.median(s["ms"] for s in per_seed)
    row["stage_seed_median_iterations"] = statistics.median(s["iterations"] for s in per_seed)

    # move the obstacle that contributes most to J1 at the minimum by 1 m across the road (+y)
    t = np.linspace(0.0, sc.horizon.duration, sol.states.shape[0])
    hit = max(severity_along(sc, t, sol.states).items(), key=lambda kv: float(np.sum(kv[1] ** 2)))[0]
    row["moved_obstacle"] = hit
    moved = [o_.model_copy(update={"position": (o_.position[0], o_.position[1] + 1.0)}) if o_.id == hit else o_
             for o_ in sc.obstacles]
    tr2 = transcribe(sc.model_copy(update={"obstacles": moved}), opts)
    if tr2.key == tr.key:
        data2 = StageData.from_transcription(tr2)
        ms, w = median_ms(lambda: prob.level1(data2, sol.controls, max_iter=100, deadline=None, warm=sol.warm),
                          runs)
        row["stage_warm_resolve_moved_1m"] = {"ms": ms, "iterations": w.iterations, "status": w.status}
        ms, st = median_ms(lambda: prob.step(data2, sol.warm, 1), runs)
        row["stage_real_time_step"] = {"ms": ms, "merit_before": float(w.history[0]), "merit_after": st.merit}
    row["one_iteration_parts_ms"] = prob.profile_iteration(data, sol.controls, runs=max(runs, 7))
    bound = sol.J1 * (1 + 1e-3)
    ms, s2 = median_ms(lambda: prob.level2(data, sol.controls, bound, max_iter=100, deadline=None), runs)
    row["stage_level2"] = {"ms": ms, "iterations": s2.iterations, "status": s2.status, "J1": s2.J1,
                           "bound": bound, "J2": s2.J2, "J2_level1": sol.J2}
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--out", default=str(ROOT / "bench" / "stages_results.json"))
    ap.add_argument("--baseline", default="/work/main",
                    help="checkout whose planner the per-iteration evaluation is compared with ('' to skip)")
    args = ap.parse_args()
    out: dict[str, Any] = {"runs": args.runs, "scenarios": {}}
    if args.baseline:
        out["evaluation"] = stage_evaluation.compare(args.baseline, runs=max(args.runs, 9))
        stage_evaluation.report(out["evaluation"])
    for name in ("scenario1.json", "scenario2.json"):
        row = bench_scenario(name, args.runs)
        out["scenarios"][name] = row
        g, i, o = (row["stage_level1_good_start"], row["ipopt_same_nlp_good_start"],
                   row["old_planner_local_solve_good_start"])
        print(f"{name}: stage {g['ms']:.1f} ms ({g['iterations']} it) | IPOPT same NLP {i['ms']:.0f} ms "
              f"({i['iterations']} it) | old local solve {o['ms']:.0f} ms ({o['iterations']} it) | "
              f"seeds converged {row['stage_seeds_converged']}/{len(row['stage_all_seeds'])}, median "
              f"{row['stage_seed_median_ms']:.1f} ms, {row['stage_seed_median_iterations']} it")
        if "stage_warm_resolve_moved_1m" in row:
            lv2 = row["stage_level2"]
            print(f"   warm re-solve {row['stage_warm_resolve_moved_1m']}, "
                  f"step {row['stage_real_time_step']['ms']:.2f} ms, "
                  f"level 2 {lv2['ms']:.1f} ms ({lv2['iterations']} it)")
    Path(args.out).write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
