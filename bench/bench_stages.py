"""Benchmark of the stage-structured local solver (planner.solvers.stage_sqp) against IPOPT on the same NLP
and against today's local solve (planner.solvers.node_grid through planner.solvers.node_solve), in one run,
medians; and the same solver before and after a change, side by side.

    python bench/bench_stages.py [--runs 7] [--out bench/results/stages_results.json] [--before /path/to/old/tree]

Per scenario (the paper's two and the stress scenario gap_chicane): the one-time builds; a level-1
solve from a good start (the seed that reaches the paper's minimum) by each solver; every seed
(converged count, iterations); a warm re-solve after moving the obstacle hit at the minimum by 1 m;
one real-time step; a level-2 solve; the parts of one iteration.

With ``--before TREE`` every scenario is also measured with the planner of that source tree (a
checkout of main, say), in a subprocess with ``PYTHONPATH=TREE``, interleaved with this tree's
measurement scenario by scenario so that both see the same machine load; the IPOPT and old-planner
rows are measured for this tree only.  ``--sweep`` adds, for both trees, the iterations, status and
J1 of a level-1 solve from every seed of every paper and stress scenario, the warm re-solve after the
1 m move and a level-2 solve from the best seed (iterations are deterministic: one solve each).
With ``--before``, key ``evaluation``: the value and derivatives of one iteration on every paper and
stress scenario, both trees (``bench/stage_evaluation.py``).

``--paired TREE`` (key ``paired``) measures only what ``bench/bench_planner.py`` calls
``stage_level1_solve`` (a cold level-1 solve from the first seed, through ``StageSolver``; with its
DAQP iterations and calls, the noise-free measure of the QP work), the parts of one iteration and
the level-2 solve of the scenario's plan (from the plan's own start and bound, within the plan's
iteration cap: a capped one is what the plan hands to IPOPT), for this tree and TREE, pair by pair:
one long-lived worker process per tree, the two asked in turn (order alternating) for one solve at a
time, process CPU time; the ratio is the median of the per-pair ratios.  The parts of one iteration
(:func:`iteration_parts_cpu`) are taken by both at the same point: TREE's solution from that seed.
On every paper and stress scenario.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import stage_evaluation  # type: ignore[import-not-found]  # bench/, beside this file

ROOT = Path(__file__).resolve().parents[1]
GOOD_SEED = "swerve_left_1.75m"
TIMED = ("scenario1.json", "scenario2.json", "stress/gap_chicane.json")


CPU_MS: list[float] = []  # the process CPU time [ms] of the last median_ms call's median run


def median_ms(fn: Callable[[], Any], runs: int) -> tuple[float, Any]:
    """Median wall time [ms] of ``runs`` calls and the last result; the median process CPU time of
    the same calls goes to ``CPU_MS[-1]`` (on a shared machine the solves wait for a core: their CPU
    time is the steadier measure, and the solver is single-threaded)."""
    times, cpu, out = [], [], None
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    CPU_MS.append(1e3 * statistics.median(cpu))
    return 1e3 * statistics.median(times), out


def _moved(sc: Any, states: np.ndarray) -> tuple[str, Any] | None:
    """The scenario with the obstacle that contributes most to J1 along ``states`` moved 1 m (+y)."""
    from planner.formulation.evaluate import severity_along

    t = np.linspace(0.0, sc.horizon.duration, states.shape[0])
    sev = severity_along(sc, t, states)
    if not sev:
        return None
    hit = max(sev.items(), key=lambda kv: float(np.sum(kv[1] ** 2)))[0]
    moved = [o.model_copy(update={"position": (o.position[0], o.position[1] + 1.0)}) if o.id == hit else o
             for o in sc.obstacles]
    return hit, sc.model_copy(update={"obstacles": moved})


def _stage_modules() -> tuple[Any, Any, Any, Any, Any]:
    """``(transcribe, DEFAULT_CACHE, StageData, StageProblem, IpoptReference)`` of the planner on the path:
    this tree's modules, or those of a tree from before planner/ had subpackages."""
    try:
        from planner.formulation.stage_data import StageData
        from planner.formulation.transcription import transcribe
        from planner.runtime.problem_cache import DEFAULT_CACHE
        from planner.solvers.stage_reference import IpoptReference
        from planner.solvers.stage_sqp import StageProblem
    except ImportError:  # a tree from before the subpackages
        from planner.solve import DEFAULT_CACHE, transcribe  # type: ignore[import-not-found, no-redef]
        from planner.stage_ocp import (  # type: ignore[import-not-found, no-redef]
            IpoptReference,
            StageData,
            StageProblem,
        )
    return transcribe, DEFAULT_CACHE, StageData, StageProblem, IpoptReference


def iteration_parts_cpu(prob: Any, data: Any, controls: np.ndarray, runs: int) -> dict[str, float]:
    """:meth:`StageProblem.profile_iteration` in process CPU time [ms], medians: value, derivative,
    setup, a cold QP and (where the tree's QP takes multipliers) one warm-started by that QP's."""
    import inspect
    import math

    if "clock" in inspect.signature(prob.profile_iteration).parameters:
        out = prob.profile_iteration(data, controls, runs, clock=time.process_time)
        return {k: v for k, v in out.items() if k not in ("pairs", "all_pairs")}
    from planner.stage_ocp import _single_threaded_blas  # type: ignore[import-not-found]  # a tree from before the subpackages

    inputs = prob._inputs(data)
    parts: dict[str, list[float]] = {"value": [], "derivative": [], "setup": [], "qp": [], "qp_warm": []}
    dscale = 1.0 / (0.5 * (data.u_upper - data.u_lower)) ** 2
    warm = True
    with prob._checkout() as ws, _single_threaded_blas():
        for _ in range(runs):
            t = [time.process_time()]
            pt = prob._point(ws, data, inputs, np.asarray(controls, dtype=float), 1, math.inf)
            t.append(time.process_time())
            lin = prob._linearise(ws, inputs, pt)
            t.append(time.process_time())
            ws.qp.setup(lin, pt, data, 1, math.inf, prob._control_weights(data, 1), 0.0)
            t.append(time.process_time())
            cold = ws.qp.solve(1e-6, dscale, False)
            t.append(time.process_time())
            try:
                ws.qp.solve(1e-6, dscale, False, cold.lam_u, cold.lam_rows)
            except TypeError:  # a tree whose QP has no warm start
                warm = False
            t.append(time.process_time())
            for i, key in enumerate(parts):
                parts[key].append(1e3 * (t[i + 1] - t[i]))
    out = {k: float(np.median(v)) for k, v in parts.items()}
    if not warm:
        del out["qp_warm"]
    return out


def bench_scenario(name: str, runs: int, references: bool) -> dict[str, Any]:
    from planner import load_scenario
    from planner.options import PlannerOptions
    from planner.search.seeds import make_seeds
    from planner.solvers.node_solve import local_solve, resimulate

    transcribe, DEFAULT_CACHE, StageData, StageProblem, IpoptReference = _stage_modules()
    sc = load_scenario(ROOT / "scenarios" / name)
    opts = PlannerOptions()
    tr = transcribe(sc, opts)
    data = StageData.from_transcription(tr)
    row: dict[str, Any] = {"key": str(tr.key)}
    t0 = time.perf_counter()
    prob = StageProblem(tr.key)
    row["build_stage_s"] = time.perf_counter() - t0
    row["kernel"] = prob.kernel
    seeds = {s.name: s.controls for s in make_seeds(sc, tr.obstacles, 12)}
    good = seeds[GOOD_SEED]

    ms, sol = median_ms(lambda: prob.level1(data, good, max_iter=100, deadline=None), runs)
    row["stage_level1_good_start"] = {"ms": ms, "cpu_ms": CPU_MS[-1],
                                      "iterations": sol.iterations, "J1": sol.J1, "status": sol.status,
                                      "ms_per_iteration": ms / max(sol.iterations + 1, 1)}
    if references:
        t0 = time.perf_counter()
        ref = IpoptReference(tr.key)
        row["build_ipopt_reference_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        old = DEFAULT_CACHE.get(tr.key, opts)
        row["build_old_s"] = time.perf_counter() - t0
        ms, r = median_ms(lambda: ref.solve(prob, data, good), max(3, runs // 2))
        row["ipopt_same_nlp_good_start"] = {"ms": ms, "cpu_ms": CPU_MS[-1],
                                            "iterations": r.iterations, "J1": r.J1, "status": r.status}
        p1 = old.pack(tr.params, (1.0, opts.regularisation, opts.regularisation))
        w0 = resimulate(old, tr, good)
        ms, o = median_ms(lambda: local_solve(old, tr, p1, w0, tr.ubg, 60.0), runs)
        row["old_planner_local_solve_good_start"] = {"ms": ms, "cpu_ms": CPU_MS[-1],
                                                     "iterations": o.iterations, "J1": o.J1,
                                                     "status": o.status}
        row["J1_rel_diff_stage_vs_ipopt"] = abs(sol.J1 - r.J1) / r.J1

    per_seed = []
    for sname, u in seeds.items():
        def solve_seed(u: Any = u) -> Any:
            return prob.level1(data, u, max_iter=100, deadline=None)

        ms, s = median_ms(solve_seed, runs)
        per_seed.append({"seed": sname, "ms": ms, "cpu_ms": CPU_MS[-1],
                         "iterations": s.iterations, "status": s.status, "J1": s.J1})
    row["stage_all_seeds"] = per_seed
    row["stage_seeds_converged"] = sum(s["status"] == "optimal" for s in per_seed)
    row["stage_seed_median_ms"] = statistics.median(s["ms"] for s in per_seed)
    row["stage_seed_median_cpu_ms"] = statistics.median(s["cpu_ms"] for s in per_seed)
    row["stage_seed_median_iterations"] = statistics.median(s["iterations"] for s in per_seed)

    mv = _moved(sc, sol.states)
    if mv is not None:
        row["moved_obstacle"] = mv[0]
        tr2 = transcribe(mv[1], opts)
        if tr2.key == tr.key:
            data2 = StageData.from_transcription(tr2)
            ms, w = median_ms(lambda: prob.level1(data2, sol.controls, max_iter=100, deadline=None, warm=sol.warm),
                              runs)
            row["stage_warm_resolve_moved_1m"] = {"ms": ms, "cpu_ms": CPU_MS[-1],
                                                  "iterations": w.iterations, "status": w.status,
                                                  "J1": w.J1}
            try:
                corrected = StageProblem(tr.key, curvature_correction=True)
            except TypeError:  # a tree without the option
                corrected = None
            if corrected is not None:
                ms, wc = median_ms(lambda: corrected.level1(data2, sol.controls, max_iter=100, deadline=None,
                                                            warm=sol.warm), runs)
                row["stage_warm_resolve_moved_1m_curvature_correction"] = {
                    "ms": ms, "cpu_ms": CPU_MS[-1], "iterations": wc.iterations, "status": wc.status, "J1": wc.J1}
            ms, st = median_ms(lambda: prob.step(data2, sol.warm, 1), runs)
            row["stage_real_time_step"] = {"ms": ms, "cpu_ms": CPU_MS[-1],
                                           "merit_before": float(w.history[0]), "merit_after": st.merit}
    row["one_iteration_parts_ms"] = prob.profile_iteration(data, sol.controls, runs=max(runs, 7))
    row["one_iteration_parts_cpu_ms"] = iteration_parts_cpu(prob, data, sol.controls, max(3 * runs, 21))
    bound = sol.J1 * (1 + 1e-3)
    ms, s2 = median_ms(lambda: prob.level2(data, sol.controls, bound, max_iter=100, deadline=None), runs)
    row["stage_level2"] = {"ms": ms, "cpu_ms": CPU_MS[-1],
                           "iterations": s2.iterations, "status": s2.status, "J1": s2.J1,
                           "bound": bound, "J2": s2.J2, "J2_level1": sol.J2}
    return row


class _Server:
    """A worker process with the planner of ``tree`` that answers :func:`_serve` requests."""

    def __init__(self, tree: Path) -> None:
        env = {**os.environ, "PYTHONPATH": str(tree)}
        self.proc = subprocess.Popen([sys.executable, __file__, "--serve"], env=env, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)

    def ask(self, **request: Any) -> Any:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait()


class _QPCount:
    """DAQP iterations and calls of the stage QP (the tree's ``_CondensedQP._daqp`` wrapped): a
    noise-free measure of the QP work beside the CPU time."""

    def __init__(self) -> None:
        try:
            from planner.solvers.stage_qp import CondensedQP as QP
        except ImportError:  # a tree from before the subpackages
            from planner.stage_ocp import _CondensedQP as QP  # type: ignore[import-not-found, no-redef]

        self.iterations = self.calls = 0
        inner = QP._daqp
        count = self

        def counted(qp: Any, *args: Any) -> Any:
            out = inner(qp, *args)
            count.iterations += int(getattr(out, "iterations", getattr(qp, "daqp_iterations", 0)))
            count.calls += 1
            return out

        QP._daqp = counted  # type: ignore[method-assign]

    def reset(self) -> None:
        self.iterations = self.calls = 0


def _plan_level2(sc: Any, solver: Any) -> tuple[Any, ...]:
    """The arguments of the level-2 solve of ``planner.plan(sc)`` (its start, warm point, mode and
    bound: the level-1 minimum and J1* + eps), taken from the plan's call of ``StageSolver.solve``."""
    import planner
    import planner.solvers.stage_solver as ss

    seen: list[tuple[Any, ...]] = []
    inner = ss.StageSolver.solve

    def spy(self: Any, level: int, controls: Any, warm: Any, deadline: float, max_iter: Any = None,
            mode: str = "cold", bound: float = float("inf")) -> Any:
        if level == 2 and not seen:
            seen.append((np.array(controls), warm, max_iter, mode, bound))
        return inner(self, level, controls, warm, deadline, max_iter, mode, bound)

    ss.StageSolver.solve = spy  # type: ignore[method-assign]
    try:
        planner.plan(sc)
    finally:
        ss.StageSolver.solve = inner  # type: ignore[method-assign]
    return seen[0] if seen else ()


def _serve() -> None:
    """``--serve``: answer JSON requests, one per line on stdin: ``solve`` (one cold first-seed
    level-1 solve of scenario ``name`` through StageSolver: CPU ms, iterations, DAQP iterations and
    calls, J1, controls), ``level2`` (the level-2 solve of the scenario's plan, from the plan's own
    start and bound, within the plan's iteration cap: CPU ms, iterations, status, DAQP iterations, J2)
    and ``parts`` (:func:`iteration_parts_cpu` at ``controls``)."""
    from planner import load_scenario
    from planner.options import PlannerOptions
    from planner.search.seeds import make_seeds
    from planner.solvers.stage_solver import StageSolver

    transcribe, DEFAULT_CACHE, _, _, _ = _stage_modules()
    count = _QPCount()
    solvers: dict[str, tuple[Any, Any, Any]] = {}
    level2: dict[str, tuple[Any, ...]] = {}
    for line in sys.stdin:
        req = json.loads(line)
        name = req["name"]
        if name not in solvers:
            sc = load_scenario(ROOT / "scenarios" / name)
            opts = PlannerOptions()
            tr = transcribe(sc, opts)
            solvers[name] = (StageSolver(DEFAULT_CACHE.stage(tr.key, opts), tr, opts),
                             make_seeds(sc, tr.obstacles)[0].controls, sc)
        solver, seed, sc = solvers[name]
        count.reset()
        ans: Any
        if req["cmd"] == "solve":
            c0 = time.process_time()
            sol = solver.solve(1, seed, None, time.perf_counter() + 60.0)
            ans = {"cpu_ms": 1e3 * (time.process_time() - c0), "iterations": sol.iterations, "J1": sol.J1,
                   "status": sol.status, "controls": np.asarray(sol.controls).tolist(),
                   "daqp_iterations": count.iterations, "qp_calls": count.calls}
        elif req["cmd"] == "level2":
            if name not in level2:
                level2[name] = _plan_level2(sc, solver)
            if not level2[name]:
                ans = {}
            else:
                u, warm, cap, mode, bound = level2[name]
                count.reset()
                c0 = time.process_time()
                sol = solver.solve(2, u, warm, time.perf_counter() + 60.0, cap, mode, bound)
                ans = {"cpu_ms": 1e3 * (time.process_time() - c0), "iterations": sol.iterations,
                       "status": sol.status, "capped": sol.capped, "J1_over_bound": sol.J1 / bound,
                       "J2": float(solver.data.dt * np.sum(np.asarray(sol.controls)[:, 1] ** 2)),
                       "daqp_iterations": count.iterations, "qp_calls": count.calls}
        else:
            ans = iteration_parts_cpu(solver.prob, solver.data, np.asarray(req["controls"]), req["runs"])
        print(json.dumps(ans), flush=True)


def paired(before: Path, names: list[str], runs: int) -> dict[str, Any]:
    """This tree against ``before``: the first-seed cold level-1 solve pair by pair, and the parts of
    one iteration at the same point (see the module docstring)."""
    servers = {"before": _Server(before), "after": _Server(ROOT)}
    out: dict[str, Any] = {}
    try:
        for name in names:
            for s in servers.values():  # builds, caches, warms
                s.ask(cmd="solve", name=name)
            rows: dict[str, list[Any]] = {"before": [], "after": []}
            for r in range(runs):
                for label in (("before", "after") if r % 2 else ("after", "before")):
                    rows[label].append(servers[label].ask(cmd="solve", name=name))
            ratios = [a["cpu_ms"] / b["cpu_ms"] for a, b in zip(rows["after"], rows["before"], strict=True)]
            point = rows["before"][-1]["controls"]
            parts: dict[str, list[dict[str, float]]] = {"before": [], "after": []}
            for r in range(3):
                for label in (("before", "after") if r % 2 else ("after", "before")):
                    parts[label].append(servers[label].ask(cmd="parts", name=name, controls=point, runs=9))
            entry: dict[str, Any] = {"ratio_cpu": statistics.median(ratios)}
            for label in ("before", "after"):
                last = rows[label][-1]
                entry[label] = {"cpu_ms": statistics.median(x["cpu_ms"] for x in rows[label]),
                                "iterations": last["iterations"], "J1": last["J1"], "status": last["status"],
                                "parts_cpu_ms": {k: statistics.median(p[k] for p in parts[label])
                                                 for k in parts[label][0]}}
            pb, pa = entry["before"]["parts_cpu_ms"], entry["after"]["parts_cpu_ms"]
            entry["parts_ratio"] = {k: pa[k] / pb[k] for k in pa if k in pb and pb[k] > 0}
            for label in ("before", "after"):
                last = rows[label][-1]
                entry[label]["daqp_iterations"] = last.get("daqp_iterations")
                entry[label]["qp_calls"] = last.get("qp_calls")
            l2: dict[str, list[Any]] = {"before": [], "after": []}
            for r in range(runs):  # level 2 of the plan, from the plan's start and bound
                for label in (("before", "after") if r % 2 else ("after", "before")):
                    l2[label].append(servers[label].ask(cmd="level2", name=name))
            if all(l2[label][-1] for label in l2):
                entry["level2_ratio_cpu"] = statistics.median(
                    a["cpu_ms"] / b["cpu_ms"] for a, b in zip(l2["after"], l2["before"], strict=True))
                for label in ("before", "after"):
                    last = l2[label][-1]
                    entry[label]["level2"] = {**{k: v for k, v in last.items() if k != "cpu_ms"},
                                              "cpu_ms": statistics.median(x["cpu_ms"] for x in l2[label])}
            out[name] = entry
            b, a = entry["before"], entry["after"]
            line = (f"{name:34} before {b['cpu_ms']:6.1f} ms ({b['iterations']:3d} it, {b['daqp_iterations']} DAQP)  "
                    f"after {a['cpu_ms']:6.1f} ms ({a['iterations']:3d} it, {a['daqp_iterations']} DAQP)  "
                    f"ratio {entry['ratio_cpu']:.2f}  J1 {b['J1']:.6g} -> {a['J1']:.6g}")
            if "level2" in b and "level2" in a:
                b2, a2 = b["level2"], a["level2"]
                line += (f" | level 2 {b2['cpu_ms']:.1f} ms ({b2['iterations']} it{', capped' if b2['capped'] else ''})"
                         f" -> {a2['cpu_ms']:.1f} ms ({a2['iterations']} it{', capped' if a2['capped'] else ''}),"
                         f" J2 {b2['J2']:.5g} -> {a2['J2']:.5g}")
            print(line, flush=True)
    finally:
        for s in servers.values():
            s.close()
    return out


def sweep() -> dict[str, Any]:
    """Iterations, status and J1 from every seed of every paper and stress scenario (one solve each),
    the warm re-solve after the 1 m move, and level 2 (bound J1* (1 + 1e-3)) from the best seed."""
    from planner import load_scenario
    from planner.options import PlannerOptions
    from planner.search.seeds import make_seeds

    transcribe, _, StageData, StageProblem, _ = _stage_modules()
    names = ["scenario1.json", "scenario2.json", "scenario2_child.json"] + sorted(
        "stress/" + p.name for p in (ROOT / "scenarios" / "stress").glob("*.json") if p.name != "reference.json")
    out: dict[str, Any] = {}
    probs: dict[Any, Any] = {}
    opts = PlannerOptions()
    for name in names:
        sc = load_scenario(ROOT / "scenarios" / name)
        tr = transcribe(sc, opts)
        data = StageData.from_transcription(tr, opts.regularisation)
        prob = probs.setdefault(tr.key, StageProblem(tr.key))
        rows, best = [], None
        for s in make_seeds(sc, tr.obstacles, 12):
            sol = prob.level1(data, s.controls, max_iter=100, deadline=None)
            rows.append({"seed": s.name, "iterations": sol.iterations, "status": sol.status, "J1": sol.J1,
                         "ms": 1e3 * sol.seconds})
            if best is None or sol.J1 < best.J1:
                best = sol
        entry: dict[str, Any] = {"seeds": rows, "iterations": sum(r["iterations"] for r in rows),
                                 "ms": sum(r["ms"] for r in rows)}
        mv = _moved(sc, best.states) if best is not None else None
        if best is not None and mv is not None:
            tr2 = transcribe(mv[1], opts)
            if tr2.key == tr.key:
                d2 = StageData.from_transcription(tr2, opts.regularisation)
                w = prob.level1(d2, best.controls, max_iter=100, deadline=None, warm=best.warm)
                entry["warm_moved_1m"] = {"obstacle": mv[0], "iterations": w.iterations, "status": w.status,
                                          "J1": w.J1, "ms": 1e3 * w.seconds}
        if best is not None and best.J1 > 0:
            bound = best.J1 * (1 + 1e-3)
            s2 = prob.level2(data, best.controls, bound, max_iter=100, deadline=None)
            entry["level2"] = {"iterations": s2.iterations, "status": s2.status, "J1_over_bound": s2.J1 / bound,
                               "J2": s2.J2, "J2_level1": best.J2, "ms": 1e3 * s2.seconds}
        out[name] = entry
    return out


def _worker(tree: Path, args: list[str]) -> Any:
    """This file's ``--worker`` run with the planner of ``tree``; its JSON answer."""
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        path = f.name
    env = {**os.environ, "PYTHONPATH": str(tree)}
    subprocess.run([sys.executable, __file__, "--worker", *args, "--out", path], env=env, check=True)
    try:
        return json.loads(Path(path).read_text())
    finally:
        os.unlink(path)


def _ratios(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """after / before of the timed rows, and the iterations of both."""
    out: dict[str, Any] = {}
    for key in ("stage_level1_good_start", "stage_warm_resolve_moved_1m", "stage_real_time_step", "stage_level2"):
        if key in before and key in after:
            out[key] = {"ms_before": before[key]["ms"], "ms_after": after[key]["ms"],
                        "ratio": after[key]["ms"] / before[key]["ms"],
                        "cpu_ms_before": before[key]["cpu_ms"], "cpu_ms_after": after[key]["cpu_ms"],
                        "cpu_ratio": after[key]["cpu_ms"] / before[key]["cpu_ms"],
                        "iterations_before": before[key].get("iterations"),
                        "iterations_after": after[key].get("iterations")}
    out["stage_seed_median_ms"] = {"before": before["stage_seed_median_ms"], "after": after["stage_seed_median_ms"],
                                   "ratio": after["stage_seed_median_ms"] / before["stage_seed_median_ms"]}
    out["stage_seed_median_cpu_ms"] = {
        "before": before["stage_seed_median_cpu_ms"], "after": after["stage_seed_median_cpu_ms"],
        "ratio": after["stage_seed_median_cpu_ms"] / before["stage_seed_median_cpu_ms"]}
    for key in ("one_iteration_parts_ms", "one_iteration_parts_cpu_ms"):
        pb, pa = before[key], after[key]
        out[key] = {k: {"before": pb.get(k), "after": pa.get(k)} for k in sorted(set(pb) | set(pa))}
    return out


def _compare_sweeps(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """Seeds whose level-1 J1 got worse by more than 0.1 % or whose status got worse; level 2's J2."""
    rank = {"optimal": 0, "acceptable": 1, "best_effort": 2, "failed": 3}
    worse, level2 = [], {}
    for name, a in after.items():
        b = before.get(name)
        if b is None:
            continue
        for sb, sa in zip(b["seeds"], a["seeds"], strict=True):
            if sa["J1"] > sb["J1"] * (1 + 1e-3) + 1e-12 or rank[sa["status"]] > rank[sb["status"]]:
                worse.append({"scenario": name, "seed": sa["seed"], "before": sb, "after": sa})
        if "level2" in a and "level2" in b:
            level2[name] = {k: (b["level2"][k], a["level2"][k]) for k in ("iterations", "status", "J2")}
    summary = {"level1_iterations": (sum(e["iterations"] for e in before.values()),
                                     sum(e["iterations"] for e in after.values())),
               "level1_seeds_worse": len(worse),
               "level2_iterations": (sum(v["iterations"][0] for v in level2.values()),
                                     sum(v["iterations"][1] for v in level2.values())),
               "level2_optimal": (sum(v["status"][0] == "optimal" for v in level2.values()),
                                  sum(v["status"][1] == "optimal" for v in level2.values()))}
    return {"summary": summary, "level1_seeds_worse": worse, "level2": level2}


def main() -> None:
    from planner.runtime.memory import keep_freed_memory

    keep_freed_memory()  # as the service and the command line do (planner.runtime.memory)
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "stages_results.json"))
    ap.add_argument("--before", default=None, help="source tree of the planner to compare with (e.g. main)")
    ap.add_argument("--sweep", action="store_true", help="also every seed of every paper and stress scenario")
    ap.add_argument("--paired", default=None, help="source tree to compare the first-seed solve with, pair by pair")
    ap.add_argument("--worker", nargs="?", const="", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-references", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        _serve()
        return
    if args.paired:
        names = ["scenario1.json", "scenario2.json", "scenario2_child.json"] + sorted(
            "stress/" + p.name for p in (ROOT / "scenarios" / "stress").glob("*.json") if p.name != "reference.json")
        res = {"paired_with": args.paired, "runs": args.runs, "scenarios": paired(Path(args.paired), names, args.runs)}
        path = Path(args.out)
        stored = json.loads(path.read_text()) if path.exists() else {}
        stored["paired"] = res
        path.write_text(json.dumps(stored, indent=1, default=float))
        return
    if args.worker is not None:  # one measurement in this process's planner (PYTHONPATH)
        res = sweep() if args.worker == "sweep" else bench_scenario(args.worker, args.runs, not args.no_references)
        Path(args.out).write_text(json.dumps(res, indent=1, default=float))
        return
    here = ROOT
    out: dict[str, Any] = {"runs": args.runs, "before_tree": args.before, "scenarios": {}}
    if args.before:  # value + derivative of one iteration on every paper and stress scenario
        out["evaluation"] = stage_evaluation.compare(args.before, runs=max(args.runs, 9))
        stage_evaluation.report(out["evaluation"])
    for name in TIMED:
        row: dict[str, Any] = {}
        if args.before:
            row["before"] = _worker(Path(args.before), [name, "--runs", str(args.runs), "--no-references"])
        row["after"] = _worker(here, [name, "--runs", str(args.runs)])
        if args.before:
            row["after_over_before"] = _ratios(row["before"], row["after"])
        out["scenarios"][name] = row
        a = row["after"]
        g = a["stage_level1_good_start"]
        line = (f"{name}: stage {g['ms']:.1f} ms ({g['iterations']} it), seeds converged "
                f"{a['stage_seeds_converged']}/{len(a['stage_all_seeds'])}, median {a['stage_seed_median_ms']:.1f} ms")
        if "ipopt_same_nlp_good_start" in a:
            i = a["ipopt_same_nlp_good_start"]
            line += f" | IPOPT same NLP {i['ms']:.0f} ms ({i['iterations']} it)"
        if args.before:
            b = row["before"]["stage_level1_good_start"]
            line += f" | before {b['ms']:.1f} ms ({b['iterations']} it)"
        print(line)
        if "stage_warm_resolve_moved_1m" in a:
            w = a["stage_warm_resolve_moved_1m"]
            line = f"   warm re-solve {w['ms']:.1f} ms ({w['iterations']} it)"
            if args.before and "stage_warm_resolve_moved_1m" in row["before"]:
                wb = row["before"]["stage_warm_resolve_moved_1m"]
                line += f", before {wb['ms']:.1f} ms ({wb['iterations']} it)"
            print(line + f"; parts of one iteration (CPU ms) {a['one_iteration_parts_cpu_ms']}")
        Path(args.out).write_text(json.dumps(out, indent=1, default=float))
    if args.sweep:
        out["sweep"] = {}
        if args.before:
            out["sweep"]["before"] = _worker(Path(args.before), ["sweep"])
        out["sweep"]["after"] = _worker(here, ["sweep"])
        for label, sw in out["sweep"].items():
            l2 = [e["level2"] for e in sw.values() if "level2" in e]
            print(f"sweep {label}: level 1 {sum(e['iterations'] for e in sw.values())} iterations over all seeds, "
                  f"{sum(e['ms'] for e in sw.values()):.0f} ms; level 2 {sum(x['iterations'] for x in l2)} "
                  f"iterations, {sum(x['status'] == 'optimal' for x in l2)}/{len(l2)} optimal")
        if args.before:
            out["sweep"]["comparison"] = _compare_sweeps(out["sweep"]["before"], out["sweep"]["after"])
            print(json.dumps(out["sweep"]["comparison"]["summary"]))
    Path(args.out).write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
