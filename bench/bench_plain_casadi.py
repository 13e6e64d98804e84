"""Baseline: the plain CasADi SX + IPOPT script a competent user would write from the paper.

The comparison: ``planner.plan`` against a plain CasADi SX + IPOPT script (5 starts + level 2,
node quadrature) in the same run, paper-literal mode, the target ours <= 0.2x.  This file is that script,
written from the paper's equations (1)–(16) without importing any of ``planner``'s OCP code: only
``planner.model.scenario`` loads the JSON (and gives each obstacle's pose at a time), and
``planner.formulation.evaluate.fine_j1`` scores both answers on the same fine quadrature afterwards.

The plain script (class :class:`PlainOCP`):

* the model of eqs. (1)–(11) in CasADi SX: shape functions (1)–(4), the obstacle frame (5),
  ``cs = C * V_r * f_d`` (6) with ``V_r`` the magnitude of the velocity difference (the scenario
  format's definition), the kinematic bicycle with steering lag (7)–(11); the scenario's footprint
  (the paper's point, or K discs covering the body with the obstacles grown by the disc radius, as
  the scenario format defines it); obstacles that cannot come within reach of the ego in the
  horizon are left out;
* multiple shooting: states at the N + 1 control nodes, one RK4 step per control interval,
  controls piecewise constant; bounds (13), initial state (14), v >= 0, the lateral-acceleration
  limit at the nodes when the scenario has one;
* J1 of eq. (12) by the trapezoid rule **at the nodes** (node quadrature: 1 m apart at 10 m/s, so
  a small obstacle can fall between two nodes, "tunnelling");
* level 1 from 5 starts (straight, swerve left, swerve right, brake, accelerate), each a rollout of
  its control profile, IPOPT with the exact Hessian; the best is J1*;
* level 2: min J2 (15) subject to J1 <= J1* + eps (16), eps = epsilon J1* (at least 1e-6 of
  C_max^2 v0^2 dt), warm-started from the best level-1 solution;
* both ``nlpsol`` objects are built once per scenario and reused (build time reported apart).

Agreement check: before timing, the script's J1 on a fine grid (its own formulas, 20 RK4 steps
per interval, trapezoid at every one) of two control profiles (straight ahead, and planner's
level-1 controls) is compared with ``planner.formulation.evaluate.fine_j1``; they must agree within 1 %, so
both solve the same problem.

Timing: per scenario, after one untimed warm-up of each, ``--repeats`` runs alternating plain and
``planner.plan(scenario, options=PlannerOptions())``; medians, ratio ours / plain, and J1* of both
on the fine quadrature (``fine_j1`` of each answer's level-1 controls) and of the final (level-2)
paths.  Writes ``bench/results/plain_casadi_results.json``.

    nice -n 5 .venv/bin/python bench/bench_plain_casadi.py [--repeats 5] [scenario.json ...]

Measured results and what they show: docs/performance.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner import PlannerOptions, Scenario, load_scenario, plan  # noqa: E402
from planner.formulation.evaluate import fine_j1  # noqa: E402
from planner.runtime.memory import keep_freed_memory  # noqa: E402
from planner.runtime.problem_cache import DEFAULT_CACHE  # noqa: E402

SCENARIOS = [
    "scenarios/scenario1.json",
    "scenarios/scenario2.json",
    "scenarios/scenario2_child.json",
    "scenarios/stress/gap_chicane.json",
    "scenarios/stress/gap_chicane_mirrored.json",
    "scenarios/stress/gap_parked_row.json",
    "scenarios/stress/slalom.json",
]
IPOPT = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 1000}


# --------------------------------------------------------------------------- the paper's model


def f_circle(x: Any, y: Any, d: float) -> Any:
    """Eq. (1): 1 inside the unit circle, exp(-((r - 1)/d)^4) outside."""
    r = ca.sqrt(ca.fmax(x**2 + y**2, 1.0))
    return ca.exp(-(((r - 1.0) / d) ** 4))


def f_rect(x: Any, y: Any, d: float) -> Any:
    """Eq. (3): 1 inside the unit square, exp(-(dist/d)^4) outside (dist to the square)."""
    dx = ca.fmax(ca.fabs(x) - 1.0, 0.0)
    dy = ca.fmax(ca.fabs(y) - 1.0, 0.0)
    return ca.exp(-(((dx**2 + dy**2) / d**2) ** 2))


def bicycle(z: Any, u: Any, wheelbase: float, lag: float) -> Any:
    """Eqs. (7)–(11)."""
    phi, v, delta = z[2], z[3], z[4]
    return ca.vertcat(v * ca.cos(phi), v * ca.sin(phi), v * ca.tan(delta) / wheelbase, u[0], (u[1] - delta) / lag)


def rk4(z: Any, u: Any, h: float, wheelbase: float, lag: float) -> Any:
    k1 = bicycle(z, u, wheelbase, lag)
    k2 = bicycle(z + h / 2 * k1, u, wheelbase, lag)
    k3 = bicycle(z + h / 2 * k2, u, wheelbase, lag)
    k4 = bicycle(z + h * k3, u, wheelbase, lag)
    return z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class Model:
    """The scenario's obstacles as data for eqs. (1)–(6), and the ego footprint."""

    def __init__(self, sc: Scenario) -> None:
        ego, hz = sc.ego, sc.horizon
        self.sc = sc
        self.L, self.lag = ego.wheelbase, ego.steering_lag
        if ego.footprint == "point":
            self.offsets, self.radius = [0.0], 0.0
        else:  # K discs covering the length x width body centred L/2 ahead of the rear axle
            k = ego.footprint_discs
            sl = ego.length / k
            self.offsets = [ego.wheelbase / 2 - ego.length / 2 + sl * (i + 0.5) for i in range(k)]
            self.radius = math.hypot(sl / 2, ego.width / 2)
        vmax = ego.speed + max(ego.accel_limits[1], 0.0) * hz.duration
        reach = vmax * hz.duration + max(abs(o) for o in self.offsets) + self.radius + 1.0
        t = np.linspace(0.0, hz.duration, 4 * hz.steps + 1)
        self.obstacles = []
        for o in sc.obstacles:
            c = sc.severity_value(o)
            if c == 0.0:
                continue
            a, b = o.length / 2 + self.radius, o.width / 2 + self.radius
            # fuzziness d is relative to the semi-axes: keep the band's width in metres when grown
            d = o.fuzziness * min(o.length, o.width) / 2 / min(a, b)
            x, y, *_ = o.states(t)
            far = max(a, b) * (1.0 + 2.5 * d) + 1.0  # exp(-(2.5)^4) ~ 1e-17
            if np.min(np.hypot(x - ego.position[0], y - ego.position[1])) <= reach + far:
                self.obstacles.append((o, c, a, b, d))

    def cs_sq(self, z: Any, t: float) -> Any:
        """sum_i cs_i^2 of eq. (6) for an ego state z at time t."""
        total = 0
        for o, c, a, b, d in self.obstacles:
            xo, yo, ho, vxo, vyo = (float(np.asarray(q)) for q in o.states(np.asarray(t)))
            ch, sh = math.cos(ho), math.sin(ho)
            miss = 1
            for off in self.offsets:
                px = z[0] + off * ca.cos(z[2]) - xo
                py = z[1] + off * ca.sin(z[2]) - yo
                u, w = (px * ch + py * sh) / a, (-px * sh + py * ch) / b  # eq. (5)
                f = f_rect(u, w, d) if o.shape == "rectangle" else f_circle(u, w, d)
                miss = miss * (1 - f)
            f_body = 1 - miss
            vr_sq = (z[3] * ca.cos(z[2]) - vxo) ** 2 + (z[3] * ca.sin(z[2]) - vyo) ** 2
            total = total + c**2 * vr_sq * f_body**2
        return total

    def j1_fine(self, controls: np.ndarray, per_interval: int = 20) -> float:
        """J1 of a control profile on a fine grid (trapezoid at every RK4 step): the agreement check."""
        hz = self.sc.horizon
        h = hz.dt / per_interval
        z = ca.DM(x0_of(self.sc))
        samples = [float(self.cs_sq(z, 0.0))]
        for k in range(hz.steps):
            for m in range(per_interval):
                z = rk4(z, ca.DM(controls[k]), h, self.L, self.lag)
                samples.append(float(self.cs_sq(z, (k * per_interval + m + 1) * h)))
        s = np.asarray(samples)
        return float(h * (s.sum() - 0.5 * (s[0] + s[-1])))


def x0_of(sc: Scenario) -> list[float]:
    e = sc.ego
    return [e.position[0], e.position[1], e.heading, e.speed, e.steering]


class PlainOCP:
    """Levels 1 and 2 of one scenario as two nlpsol objects built once (multiple shooting, SX)."""

    def __init__(self, sc: Scenario) -> None:
        t0 = time.perf_counter()
        self.sc, ego, hz = sc, sc.ego, sc.horizon
        self.model = m = Model(sc)
        n, dt = hz.steps, hz.dt
        self.n, self.dt = n, dt
        X = ca.SX.sym("X", 5, n + 1)
        U = ca.SX.sym("U", 2, n)
        g, lbg, ubg = [X[:, 0] - ca.DM(x0_of(sc))], [0.0] * 5, [0.0] * 5  # eq. (14)
        for k in range(n):
            g.append(X[:, k + 1] - rk4(X[:, k], U[:, k], dt, ego.wheelbase, ego.steering_lag))
            lbg += [0.0] * 5
            ubg += [0.0] * 5
        if ego.lateral_accel_limit is not None:
            for k in range(1, n + 1):
                g.append(X[3, k] ** 2 * ca.tan(X[4, k]) / ego.wheelbase)
                lbg.append(-ego.lateral_accel_limit)
                ubg.append(ego.lateral_accel_limit)
        # eq. (12), trapezoid at the nodes
        cs = [m.cs_sq(X[:, k], k * dt) for k in range(n + 1)]
        j1 = dt * (sum(cs[1:-1]) + 0.5 * (cs[0] + cs[-1]))
        j2 = dt * ca.sumsqr(U[1, :])  # eq. (15)
        w = ca.veccat(X, U)
        inf = float("inf")
        lbx = np.concatenate([np.tile([-inf, -inf, -inf, 0.0, -inf], n + 1),
                              np.tile([ego.accel_limits[0], ego.steering_limits[0]], n)])  # eq. (13), v >= 0
        ubx = np.concatenate([np.tile([inf] * 5, n + 1), np.tile([ego.accel_limits[1], ego.steering_limits[1]], n)])
        self.lbx, self.ubx = lbx, ubx
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        gv = ca.vertcat(*g)
        self.level1 = ca.nlpsol("level1", "ipopt", {"x": w, "f": j1, "g": gv}, IPOPT)
        self.level2 = ca.nlpsol("level2", "ipopt", {"x": w, "f": j2, "g": ca.vertcat(gv, j1)}, IPOPT)  # eq. (16)
        zk, uk = ca.SX.sym("z", 5), ca.SX.sym("u", 2)
        self.roll = ca.Function("step", [zk, uk], [rk4(zk, uk, dt, ego.wheelbase, ego.steering_lag)]).mapaccum(n)
        self.j1_of = ca.Function("j1", [w], [j1])
        cmax = max(c for _, c, *_ in m.obstacles) if m.obstacles else 1.0
        self.eps_floor = 1e-6 * cmax**2 * ego.speed**2 * dt
        self.build_s = time.perf_counter() - t0

    def starts(self) -> list[tuple[str, np.ndarray]]:
        """Five control profiles (N, 2): straight, swerve left / right (full lock for a third of the
        horizon, then straight), brake, accelerate."""
        ego, n = self.sc.ego, self.n
        (amin, amax), (dmin, dmax) = ego.accel_limits, ego.steering_limits
        third = max(1, n // 3)
        out = []
        for name, a, s in [("straight", 0.0, 0.0), ("left", 0.0, dmax), ("right", 0.0, dmin),
                           ("brake", amin, 0.0), ("accelerate", amax, 0.0)]:
            u = np.zeros((n, 2))
            u[:, 0] = a
            u[:third, 1] = s
            out.append((name, u))
        return out

    def guess(self, controls: np.ndarray) -> np.ndarray:
        xs = np.asarray(self.roll(ca.DM(x0_of(self.sc)), ca.DM(controls.T)))
        X = np.column_stack([np.asarray(x0_of(self.sc)), xs])
        return np.concatenate([X.T.reshape(-1), controls.reshape(-1)])

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.n
        return w[: 5 * (n + 1)].reshape(n + 1, 5), w[5 * (n + 1):].reshape(n, 2)

    def solve(self) -> dict[str, Any]:
        """5 starts of level 1, then level 2 from the best."""
        t0 = time.perf_counter()
        best: dict[str, Any] | None = None
        starts = []
        for name, u in self.starts():
            sol = self.level1(x0=self.guess(u), lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
            j1 = float(sol["f"])
            ok = self.level1.stats()["success"]
            starts.append({"start": name, "J1": j1, "success": bool(ok), "iter": self.level1.stats()["iter_count"]})
            if best is None or j1 < best["J1"]:
                best = {"J1": j1, "w": np.asarray(sol["x"]).ravel(), "lam_g": np.asarray(sol["lam_g"]).ravel(),
                        "start": name}
        assert best is not None
        t1 = time.perf_counter()
        eps = max(self.sc.epsilon * best["J1"], self.eps_floor)
        sol2 = self.level2(x0=best["w"], lbx=self.lbx, ubx=self.ubx, lbg=np.append(self.lbg, -np.inf),
                           ubg=np.append(self.ubg, best["J1"] + eps), lam_g0=np.append(best["lam_g"], 0.0))
        w2 = np.asarray(sol2["x"]).ravel()
        t2 = time.perf_counter()
        return {
            "J1_star": best["J1"], "best_start": best["start"], "starts": starts,
            "controls1": self.split(best["w"])[1], "controls2": self.split(w2)[1],
            "J2": float(sol2["f"]), "J1_level2": float(self.j1_of(w2)),
            "level2_success": bool(self.level2.stats()["success"]),
            "level1_s": t1 - t0, "level2_s": t2 - t1, "solve_s": t2 - t0,
        }


# --------------------------------------------------------------------------- the benchmark


def _med(xs: list[float]) -> float:
    return 1000 * statistics.median(xs)


def bench_scenario(path: str, repeats: int, opts: PlannerOptions) -> dict[str, Any]:
    sc = load_scenario(ROOT / path)
    ocp = PlainOCP(sc)
    ours0 = plan(sc, options=opts)  # warm-up (compiles planner's kernels once)
    plain0 = ocp.solve()  # warm-up
    # agreement: the script's model against planner's on the same control profiles
    straight = ocp.starts()[0][1]
    agree = []
    for name, u in [("straight", straight), ("planner_level1", ours0.level1.controls)]:
        a, b = ocp.model.j1_fine(u), fine_j1(sc, u)
        agree.append({"profile": name, "plain_J1": a, "planner_fine_J1": b,
                      "rel_diff": abs(a - b) / max(abs(b), 1e-9)})
    t_plain, t_ours = [], []
    plain_res, ours_res = plain0, ours0
    for _ in range(repeats):
        t = time.perf_counter()
        plain_res = ocp.solve()
        t_plain.append(time.perf_counter() - t)
        DEFAULT_CACHE.forget_global_stages()  # a cold plan: no global stage of this scene kept
        t = time.perf_counter()
        ours_res = plan(sc, options=opts)
        t_ours.append(time.perf_counter() - t)
    mp, mo = _med(t_plain), _med(t_ours)
    out = {
        "scenario": path,
        "obstacles_in_plain_model": len(ocp.model.obstacles),
        "plain_build_ms": 1000 * ocp.build_s,
        "plain_solve_ms": {"median": mp, "min": 1000 * min(t_plain), "max": 1000 * max(t_plain), "n": repeats},
        "ours_plan_ms": {"median": mo, "min": 1000 * min(t_ours), "max": 1000 * max(t_ours), "n": repeats},
        "ratio_ours_over_plain": mo / mp,
        "plain_level1_ms_median_last": 1000 * plain_res["level1_s"],
        "plain_level2_ms_last": 1000 * plain_res["level2_s"],
        "plain_J1_star_node": plain_res["J1_star"],
        "plain_best_start": plain_res["best_start"],
        "plain_starts": plain_res["starts"],
        "plain_J1_star_fine": fine_j1(sc, plain_res["controls1"]),
        "plain_level2_J1_fine": fine_j1(sc, plain_res["controls2"]),
        "plain_J2": plain_res["J2"],
        "plain_level2_success": plain_res["level2_success"],
        "ours_status": ours_res.status,
        "ours_J1_star": ours_res.J1_level1,
        "ours_J1_star_fine": fine_j1(sc, ours_res.level1.controls),
        "ours_level2_J1_fine": fine_j1(sc, ours_res.level2.controls),
        "ours_J2": ours_res.J2_level2,
        "agreement": agree,
        "agreement_within_1pct": all(a["rel_diff"] <= 0.01 for a in agree),
    }
    return out


def main() -> None:
    keep_freed_memory()  # as the service and the command line do (planner.runtime.memory)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenarios", nargs="*", default=SCENARIOS)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "plain_casadi_results.json"))
    args = ap.parse_args()
    opts = PlannerOptions()
    load0 = os.getloadavg()
    rows = []
    for p in args.scenarios:
        r = bench_scenario(p, args.repeats, opts)
        rows.append(r)
        print(f"{Path(p).stem:22s} plain {r['plain_solve_ms']['median']:8.1f} ms (build {r['plain_build_ms']:.0f})"
              f"  ours {r['ours_plan_ms']['median']:8.1f} ms  ratio {r['ratio_ours_over_plain']:.2f}"
              f"  J1* fine: plain {r['plain_J1_star_fine']:.4g} ours {r['ours_J1_star_fine']:.4g}"
              f"  agree {max(a['rel_diff'] for a in r['agreement']):.2e}", flush=True)
    out = {
        "what": "planner.plan(scenario, PlannerOptions()) against the plain CasADi SX + IPOPT script of "
                "bench/bench_plain_casadi.py (5 starts + level 2, node quadrature), alternating, same run",
        "repeats": args.repeats,
        "machine": {"python": platform.python_version(), "casadi": ca.__version__, "cpus": os.cpu_count(),
                    "loadavg_start": load0, "loadavg_end": os.getloadavg(), "nice": os.nice(0)},
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "median_ratio_over_scenarios": statistics.median(r["ratio_ours_over_plain"] for r in rows),
        "scenarios": rows,
    }
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"median ratio ours/plain over scenarios: {out['median_ratio_over_scenarios']:.2f}; wrote {args.out}")


if __name__ == "__main__":
    main()
