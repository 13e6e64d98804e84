"""Independent check of globality: a dense search of level 1 (eq. 12) against ``planner.plan``.

For each scenario, written independently of ``planner/solvers/node_grid.py`` and of the global stage:

1. **Screening**: about 3 700 feasible control profiles (N, 2), each J1 of eq. (12) evaluated by a
   single-shooting CasADi function (RK4 with 8 sub-steps per control interval, trapezoidal rule at
   every sub-step), mapped over the profiles on 2 threads: 1 500 random profiles (a random constant
   acceleration within eq. (13), the steering command through 7 random knots within its admissible
   range) and a grid of piecewise-constant steering on 6 stretches with 3 levels (-max, 0, +max)
   under full braking, zero and full acceleration (3 x 729).
2. **Refinement**: the best screened profile of each of the 20 best manoeuvre classes
   (``planner.formulation.manoeuvre``, among the 600 best screened) starts IPOPT
   on a plain multiple-shooting SX transcription: nodes at the control intervals, the 8 RK4
   sub-steps inside each interval, the severity at every sub-step, the control bounds of eq. (13),
   v >= 0 and the lateral-acceleration limit at every sub-step when the scenario has one; exact
   Hessian.  The formulas are the project's (``planner.model.severity.obstacle_severity``,
   ``planner.model.vehicle.bicycle_rhs``); the transcription, the quadrature and the search are not.
3. **Reference**: the best refined (or screened) profile, re-evaluated with ``planner.formulation.evaluate.fine_j1``
   (composite Simpson, 20 points per interval), whose J1 is the scenario's reference.

With a drivable area (``Scenario.drivable_area``), a profile counts only where its fine roll-out
(:data:`SUBSTEPS` RK4 sub-steps per interval) keeps it: the exact test
``planner.model.drivable.DrivableArea.check`` within
``planner.formulation.transcription.DRIVABLE_TOL``, the planner's own acceptance. Screened profiles
that leave it are dropped before the ranking, the refinement has the road's constraint ``g <= 0``
(``planner.model.drivable``, the formula the planner's OCP imposes) at every sub-step, and a refined
profile that still leaves it is discarded.

Then ``planner.plan(scenario)`` with both methods (``global``: the global stage then local solves;
``multistart``: the first planner): its ``J1_level1`` and the fine J1 of its level-1 controls are compared
with the reference (target: within 2 %, or within 1e-3 of one control interval of full contact
with the scenario's most severe obstacle when the reference is about zero).

``python bench/global_check.py [--write] [scenario.json ...]`` (default: the paper scenarios and
``scenarios/stress``); ``--write`` stores the references in ``scenarios/stress/reference.json``;
``--stage`` only times the global stage (median of 7: cold, a re-plan with its cache after the obstacle
nearest the best path moved 1 m, and the same scenario again);
``--stored`` compares the plans with the stored references instead of searching again (minutes instead
of hours), ``--methods global`` plans with the new method only.

``--principle worst_off`` checks the worst-off principle instead (issue 22): the same screened
profiles scored by each obstacle's term, ranked by the worst-off objective
``J1_worst^(1 - rho) J1_total^rho`` (``planner.formulation.problem.principle_objective``), the best
of each of the ``--refine`` best classes refined by IPOPT on the same transcription with an
epigraph variable (min tau, every J1_i <= tau, the total breaking ties); against it the worst-off
global stage's best profile and ``planner.plan`` under ``worst_off``, each by the fine J1_worst
(target: within 2 %). ``--write`` stores them in ``bench/results/global_check_worst_off.json``,
``--stored`` reuses the dense references stored there.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner import Scenario, load_scenario, plan  # noqa: E402
from planner.formulation.evaluate import (  # noqa: E402
    fine_j1,
    fine_j1_by_obstacle,
    fine_states,
    footprint_of,
    obstacle_geometry,
    obstacle_samples,
    relevant_obstacles,
    shape_code,
)
from planner.formulation.manoeuvre import class_codes  # noqa: E402
from planner.formulation.problem import WORST_OFF_TIE, principle_objective  # noqa: E402
from planner.formulation.transcription import DRIVABLE_TOL  # noqa: E402
from planner.model.drivable import DrivableArea, drivable_constraints  # noqa: E402
from planner.model.severity import obstacle_severity  # noqa: E402
from planner.model.vehicle import NU, NX, bicycle_rhs, lateral_acceleration, simulate  # noqa: E402
from planner.options import PlannerOptions  # noqa: E402

SUBSTEPS = 8
REFERENCE = ROOT / "scenarios" / "stress" / "reference.json"
METHOD = (
    "bench/global_check.py: 1500 random profiles (random constant acceleration, steering through 7 random "
    "knots) + 2187 grid profiles (piecewise-constant steering on 6 stretches x 3 levels x 3 accelerations), "
    "screened by a single-shooting CasADi J1 (RK4, 8 sub-steps per interval, trapezoid at every sub-step); "
    "the best of each of the 10 best manoeuvre classes refined by IPOPT (exact Hessian) on an independent "
    "multiple-shooting SX transcription (8 RK4 sub-steps inside each interval, severity and lateral limit at "
    "every sub-step); "
    "with a drivable area, only profiles whose fine roll-out (8 RK4 sub-steps per interval) keeps it "
    "(planner.model.drivable.DrivableArea.check <= planner.formulation.transcription.DRIVABLE_TOL) are screened, "
    "ranked and kept (up to 4 "
    "more batches of 1500 random profiles while fewer than 3000 keep it), and the "
    "refinement has the road constraint g <= 0 of planner.model.drivable at every sub-step; "
    "J1 of the best re-evaluated with planner.formulation.evaluate.fine_j1."
)


class Transcription:
    """Level 1 (eqs. 7–14) of one scenario as CasADi functions, written from the paper's equations."""

    def __init__(self, sc: Scenario) -> None:
        ego, hz = sc.ego, sc.horizon
        self.sc = sc
        self.n = hz.steps
        fp = footprint_of(ego)
        obstacles = relevant_obstacles(sc, fp)
        t = np.linspace(0.0, hz.duration, self.n * SUBSTEPS + 1)
        h = hz.dt / SUBSTEPS
        self.x0 = np.array([*ego.position, ego.heading, ego.speed, ego.steering], dtype=float)
        offsets = list(fp.offsets)

        def term(o: Any, x: Any, j: int) -> Any:
            g = obstacle_geometry(o, fp)
            s = obstacle_samples(o, t[j])
            return obstacle_severity(
                shape_code(o), x[0], x[1], x[2], x[3], offsets, float(s[0]), float(s[1]), float(s[2]),
                float(s[3]), float(s[4]), float(s[5]), g.a, g.b, g.d, sc.severity_value(o), squared=True)

        def integrand(x: Any, j: int, sink: list[tuple[int, list[Any]]]) -> Any:
            """The integrand of eq. (12) at sample ``j``; its terms per obstacle go to ``sink``."""
            terms = [term(o, x, j) for o in obstacles]
            sink.append((j, terms))
            total = 0
            for tm in terms:
                total = total + tm
            return total

        self._obstacles, self._h = obstacles, h
        self._single_terms: list[tuple[int, list[Any]]] = []  # (sample, terms per obstacle) of each sample
        self._multi_terms: list[tuple[int, list[Any]]] = []

        def rk4(x: Any, u: Any) -> Any:
            def f(z: Any) -> Any:
                return ca.vertcat(*bicycle_rhs(z, u, ego.wheelbase, ego.steering_lag))
            k1 = f(x)
            k2 = f(x + h / 2 * k1)
            k3 = f(x + h / 2 * k2)
            k4 = f(x + h * k3)
            return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

        # -- single shooting J1 of a control profile (screening)
        U = ca.SX.sym("U", NU, self.n)
        x = ca.DM(self.x0)
        j1 = 0.5 * h * integrand(x, 0, self._single_terms)
        for k in range(self.n):
            for m in range(SUBSTEPS):
                x = rk4(x, U[:, k])
                j = k * SUBSTEPS + m + 1
                j1 = j1 + (0.5 if j == self.n * SUBSTEPS else 1.0) * h * integrand(x, j, self._single_terms)
        self._j1_single = (U, j1)  # the screening function, built on first use (the worst-off check needs none)
        self._worst_off: tuple[Any, Any] | None = None  # (terms_single, solver): built on first use

        # -- multiple shooting NLP (refinement)
        X = ca.SX.sym("X", NX, self.n + 1)
        U2 = ca.SX.sym("U", NU, self.n)
        self.area: DrivableArea | None = drivable_constraints(sc)
        gaps, lat, road = [], [], []
        cost = 0.5 * h * integrand(X[:, 0], 0, self._multi_terms)
        for k in range(self.n):
            z = X[:, k]
            for m in range(SUBSTEPS):
                z = rk4(z, U2[:, k])
                j = k * SUBSTEPS + m + 1
                cost = cost + (0.5 if j == self.n * SUBSTEPS else 1.0) * h * integrand(z, j, self._multi_terms)
                lat.append(lateral_acceleration(z[3], z[4], ego.wheelbase))
                if self.area is not None:
                    road.extend(self.area.g(z[0], z[1], z[2]))
            gaps.append(z - X[:, k + 1])
        self.scale = j1_scale(sc, obstacles)
        w = ca.vertcat(ca.vec(X), ca.vec(U2))
        g = ca.vertcat(*gaps)
        self.n_gap = g.numel()
        if ego.lateral_accel_limit is not None:
            g = ca.vertcat(g, *lat)
        self.lat_limit = ego.lateral_accel_limit
        self.n_lat = g.numel() - self.n_gap
        g = ca.vertcat(g, *road)
        self.n_road = len(road)
        reg = 1e-6 * ca.sumsqr(U2)  # a tie-breaker where J1 is flat (e.g. zero)
        self.nlp_parts = (X, U2, w, g)
        self._nlp = {"x": w, "f": cost / self.scale + reg, "g": g}  # the refinement's, built on first use
        nx = NX * (self.n + 1)
        lbw, ubw = np.full(w.numel(), -np.inf), np.full(w.numel(), np.inf)
        lbw[3:nx:NX] = 0.0  # speed >= 0 at the nodes
        lbw[:NX], ubw[:NX] = self.x0, self.x0  # eq. (14)
        lbw[nx::2], ubw[nx::2] = ego.accel_limits
        lbw[nx + 1::2], ubw[nx + 1::2] = ego.steering_limits
        self.lbw, self.ubw = lbw, ubw
        self.nx = nx

    def screen(self, controls: np.ndarray) -> np.ndarray:
        """J1 of each profile in ``controls`` (P, N, 2), by the single-shooting function on 2 threads."""
        f = self.j1_single.map(controls.shape[0], "thread", 2)
        return np.asarray(f(np.concatenate([u.T for u in controls], axis=1))).reshape(-1)

    @functools.cached_property
    def j1_single(self) -> Any:
        """J1 of a control profile (N, 2) by single shooting (the screening)."""
        return ca.Function("j1", list(self._j1_single[:1]), list(self._j1_single[1:])).expand()

    @functools.cached_property
    def solver(self) -> Any:
        """IPOPT on the multiple-shooting NLP of level 1 (the refinement)."""
        return ca.nlpsol("check", "ipopt", self._nlp, {
            "print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "max_iter": 400, "tol": 1e-8}})

    def _worst_off_functions(self) -> tuple[Any, Any]:
        """The single-shooting terms per obstacle (screening) and the epigraph NLP of the worst-off
        level 1 (refinement), from the terms per obstacle of the same expressions as the total's."""
        if self._worst_off is not None:
            return self._worst_off
        n, h = self.n, self._h

        def accumulated(samples: list[tuple[int, list[Any]]]) -> Any:
            """Each obstacle's J1_i by the trapezoidal rule over the samples' terms."""
            acc: Any = ca.DM.zeros(max(len(self._obstacles), 1))
            for j, terms in samples:
                if terms:
                    acc = acc + (0.5 * h if j in (0, n * SUBSTEPS) else h) * ca.vertcat(*terms)
            return acc

        U = self._j1_single[0]
        terms_single = ca.Function("j1_terms", [U], [accumulated(self._single_terms)]).expand()
        # refinement: min tau + rho J1_total (scaled) s.t. J1_i <= tau, the epigraph of the worst term
        # (planner.formulation.problem.worst_off_rows without the log), on the total's node and control
        # symbols: its gaps, lateral and road rows are kept as they are
        _, U2, w, g = self.nlp_parts
        tau = ca.SX.sym("tau")
        acc = accumulated(self._multi_terms)
        f = tau + WORST_OFF_TIE * ca.sum1(acc) / self.scale + 1e-6 * ca.sumsqr(U2)
        nlp = {"x": ca.vertcat(w, tau), "f": f, "g": ca.vertcat(g, acc / self.scale - tau)}
        # a small initial barrier parameter: with IPOPT's default (0.1) the first steps leave the start's
        # basin (on dense_28 every start ended at J1_worst 79621, against 24588 from the first start)
        solver = ca.nlpsol("check_worst_off", "ipopt", nlp, {
            "print_time": False,
            "ipopt": {"print_level": 0, "sb": "yes", "max_iter": 400, "tol": 1e-8, "mu_init": 1e-4}})
        self._worst_off = (terms_single, solver)
        return self._worst_off

    def screen_terms(self, controls: np.ndarray) -> np.ndarray:
        """(P, obstacles) each obstacle's term of J1 of each profile ``controls`` (P, N, 2), by the
        single-shooting function on 2 threads."""
        f = self._worst_off_functions()[0].map(controls.shape[0], "thread", 2)
        out = np.asarray(f(np.concatenate([u.T for u in controls], axis=1)))
        return out.T.reshape(controls.shape[0], -1)

    def refine_worst_off(self, u0: np.ndarray) -> np.ndarray:
        """:meth:`refine` for the worst-off level 1 (the epigraph NLP of :meth:`_worst_off_functions`)."""
        solver = self._worst_off_functions()[1]
        ego = self.sc.ego
        xs = simulate(self.x0, u0, self.sc.horizon.dt, ego.wheelbase, ego.steering_lag, SUBSTEPS)
        t0 = float(np.max(self.screen_terms(u0[None])[0], initial=0.0)) / self.scale
        w0 = np.concatenate([xs.reshape(-1), u0.reshape(-1), [t0]])
        lat = math.inf if self.lat_limit is None else self.lat_limit
        n_o = max(len(self._obstacles), 1)
        lbg = np.concatenate([np.zeros(self.n_gap), np.full(self.n_lat, -lat), np.full(self.n_road, -np.inf),
                              np.full(n_o, -np.inf)])
        ubg = np.concatenate([np.zeros(self.n_gap), np.full(self.n_lat, lat), np.zeros(self.n_road), np.zeros(n_o)])
        res = solver(x0=w0, lbx=np.append(self.lbw, -np.inf), ubx=np.append(self.ubw, np.inf), lbg=lbg, ubg=ubg)
        return np.asarray(res["x"]).reshape(-1)[self.nx:-1].reshape(self.n, NU)

    def keeps_road(self, controls: np.ndarray) -> np.ndarray:
        """(P,) whether the fine roll-out (:data:`SUBSTEPS` RK4 sub-steps per interval) of each profile
        ``controls`` (P, N, 2) keeps the drivable area within ``DRIVABLE_TOL`` (all True without one)."""
        ok = np.ones(controls.shape[0], dtype=bool)
        if self.area is None:
            return ok
        for i, u in enumerate(controls):
            ok[i] = self.area.check(fine_states(self.sc, u, SUBSTEPS)[1]) <= DRIVABLE_TOL
        return ok

    def refine(self, u0: np.ndarray) -> np.ndarray:
        ego = self.sc.ego
        xs = simulate(self.x0, u0, self.sc.horizon.dt, ego.wheelbase, ego.steering_lag, SUBSTEPS)
        w0 = np.concatenate([xs.reshape(-1), u0.reshape(-1)])
        lat = math.inf if self.lat_limit is None else self.lat_limit
        lbg = np.concatenate([np.zeros(self.n_gap), np.full(self.n_lat, -lat), np.full(self.n_road, -np.inf)])
        ubg = np.concatenate([np.zeros(self.n_gap), np.full(self.n_lat, lat), np.zeros(self.n_road)])
        res = self.solver(x0=w0, lbx=self.lbw, ubx=self.ubw, lbg=lbg, ubg=ubg)
        return np.asarray(res["x"]).reshape(-1)[self.nx:].reshape(self.n, NU)


def _cap(sc: Scenario, vmax: float) -> tuple[float, float]:
    ego = sc.ego
    lo, hi = ego.steering_limits
    if ego.lateral_accel_limit is not None:
        c = math.atan(ego.lateral_accel_limit * ego.wheelbase / max(vmax, 1e-3) ** 2) * 0.99
        lo, hi = max(lo, -c), min(hi, c)
    return lo, hi


def _accel(sc: Scenario, a: float) -> np.ndarray:
    v, out = sc.ego.speed, []
    for _ in range(sc.horizon.steps):
        ak = max(a, -v / sc.horizon.dt)
        out.append(ak)
        v += ak * sc.horizon.dt
    return np.array(out)


def candidate_profiles(sc: Scenario, n_random: int = 1500, seed: int = 2024) -> np.ndarray:
    """Random and grid profiles (P, N, 2), all within eq. (13), v >= 0 and the lateral limit."""
    ego, n = sc.ego, sc.horizon.steps
    rng = np.random.default_rng(seed)
    t = (np.arange(n) + 0.5) / n
    knots = np.linspace(0.0, 1.0, 7)
    out = []
    for _ in range(n_random):
        acc = _accel(sc, rng.uniform(*ego.accel_limits))
        lo, hi = _cap(sc, float(ego.speed + max(acc.max(), 0.0) * sc.horizon.duration))
        out.append(np.stack([acc, np.interp(t, knots, rng.uniform(lo, hi, knots.size))], axis=1))
    stretches = np.array_split(np.arange(n), 6)
    # zero acceleration and steering only where eq. (13) allows them (limits such as [0.5, 2] m/s^2
    # exclude them: a red-team run found the reference built from such an infeasible profile)
    a_mid = float(np.clip(0.0, *ego.accel_limits))
    for a in sorted({ego.accel_limits[0], a_mid, ego.accel_limits[1]}):
        acc = _accel(sc, a)
        lo, hi = _cap(sc, float(ego.speed + max(acc.max(), 0.0) * sc.horizon.duration))
        mid = float(np.clip(0.0, lo, hi))
        for combo in np.ndindex(*([3] * len(stretches))):
            steer = np.empty(n)
            for idx, lv in zip(stretches, combo, strict=True):
                steer[idx] = (lo, mid, hi)[lv]
            out.append(np.stack([acc, steer], axis=1))
    return np.stack([_feasible_check(sc, u) for u in out])


def _feasible_check(sc: Scenario, u: np.ndarray) -> np.ndarray:
    """Clip to eq. (13) (IPOPT's bounds hold to its tolerance only)."""
    ego = sc.ego
    u = u.copy()
    u[:, 0] = np.clip(u[:, 0], *ego.accel_limits)
    u[:, 1] = np.clip(u[:, 1], *ego.steering_limits)
    return u


def _screened(sc: Scenario, tr: Transcription) -> np.ndarray:
    """The screened profiles (P, N, 2) of :func:`candidate_profiles`: with a drivable area only
    those that keep it, topped up with more random ones where the road rejects many."""
    cand = candidate_profiles(sc)
    cand = cand[tr.keeps_road(cand)]  # with a drivable area, only the profiles that keep it
    for extra_seed in range(2025, 2029):  # where the road rejects many, more random ones (as many kept as without)
        if cand.shape[0] >= 3000:
            break
        more = candidate_profiles(sc, seed=extra_seed)[:1500]
        cand = np.concatenate([cand, more[tr.keeps_road(more)]])
    if cand.shape[0] == 0:
        raise SystemExit(f"{sc.name}: no screened profile keeps the drivable area")
    return cand


def _class_starts(sc: Scenario, tr: Transcription, cand: np.ndarray, order: np.ndarray, refine: int) -> list[int]:
    """The best screened profile (of ``order``, best first) of each of the ``refine`` best manoeuvre
    classes (planner.formulation.manoeuvre)."""
    ego = sc.ego
    paths = np.stack([simulate(tr.x0, cand[i], sc.horizon.dt, ego.wheelbase, ego.steering_lag, 2) for i in order])
    keys = class_codes(sc, np.arange(sc.horizon.steps + 1) * sc.horizon.dt, paths).keys()
    chosen: list[int] = []
    seen: set[int] = set()
    for r, i in enumerate(order):
        if int(keys[r]) not in seen:
            seen.add(int(keys[r]))
            chosen.append(int(i))
        if len(chosen) >= refine:
            break
    return chosen


def _admissible(sc: Scenario, tr: Transcription, u: np.ndarray) -> bool:
    """Whether a refined profile ``u`` keeps v >= 0, the lateral limit and the drivable area."""
    ego = sc.ego
    xs = simulate(tr.x0, u, sc.horizon.dt, ego.wheelbase, ego.steering_lag, 4)
    if xs[:, 3].min() < -1e-6:
        return False
    if ego.lateral_accel_limit is not None:
        lat = np.abs(lateral_acceleration(xs[:, 3], xs[:, 4], ego.wheelbase))
        if lat.max() > ego.lateral_accel_limit * (1 + 1e-3):
            return False
    return bool(tr.keeps_road(u[None])[0])


def reference(sc: Scenario, refine: int = 20) -> dict[str, Any]:
    t0 = time.perf_counter()
    tr = Transcription(sc)
    cand = _screened(sc, tr)
    j1 = tr.screen(cand)
    order = np.argsort(j1)[:600]
    # starts: the best screened profile of each manoeuvre class (planner.formulation.manoeuvre), best classes first
    chosen = _class_starts(sc, tr, cand, order, refine)
    best_u, best_j, best_from = cand[order[0]], fine_j1(sc, cand[order[0]]), "screened"
    for i in chosen:
        u = _feasible_check(sc, tr.refine(cand[i]))
        if not _admissible(sc, tr, u):
            continue
        jf = fine_j1(sc, u)
        if jf < best_j:
            best_u, best_j, best_from = u, jf, "refined"
    return {"J1": float(best_j), "controls": best_u.tolist(), "found": best_from,
            "screened": int(cand.shape[0]), "refined": len(chosen), "seconds": time.perf_counter() - t0,
            "scale": tr.scale}


def worst_off_measures(sc: Scenario, controls: np.ndarray) -> dict[str, Any]:
    """J1_total, J1_worst (with its obstacle) and the worst-off objective
    (planner.formulation.problem.principle_objective) of ``controls`` by the fine quadrature
    (planner.formulation.evaluate.fine_j1_by_obstacle)."""
    terms = fine_j1_by_obstacle(sc, controls)
    total = float(sum(terms.values()))
    worst_id = max(terms, key=lambda k: terms[k]) if terms else ""
    worst = terms[worst_id] if terms else 0.0
    return {"J1_total": total, "J1_worst": float(worst), "worst_obstacle": worst_id,
            "objective": float(principle_objective(total, worst, "worst_off"))}


def reference_worst_off(sc: Scenario, refine: int = 20) -> dict[str, Any]:
    """The dense search of the worst-off level 1: the same screened profiles as :func:`reference`,
    ranked by the worst-off objective of their terms per obstacle; the best of each of the
    ``refine`` best classes refined by IPOPT on the epigraph NLP (min tau, every J1_i <= tau, the
    total breaking ties); the best by the fine worst-off objective is the reference."""
    t0 = time.perf_counter()
    tr = Transcription(sc)
    cand = _screened(sc, tr)
    terms = tr.screen_terms(cand)
    score = principle_objective(terms.sum(axis=1), terms.max(axis=1), "worst_off")
    order = np.argsort(score, kind="stable")[:600]
    chosen = _class_starts(sc, tr, cand, order, refine)
    best_u, best_from = cand[order[0]], "screened"
    best = worst_off_measures(sc, best_u)
    for i in chosen:
        u = _feasible_check(sc, tr.refine_worst_off(cand[i]))
        if not _admissible(sc, tr, u):
            continue
        m = worst_off_measures(sc, u)
        if m["objective"] < best["objective"]:
            best_u, best, best_from = u, m, "refined"
    return {**best, "controls": best_u.tolist(), "found": best_from, "screened": int(cand.shape[0]),
            "refined": len(chosen), "seconds": time.perf_counter() - t0, "scale": tr.scale, "ipopt_mu_init": 1e-4}


def j1_scale(sc: Scenario, obstacles: list[Any]) -> float:
    """One control interval of full contact with the most severe of ``obstacles``, C^2 v0^2 dt
    (as ``Transcription.scale``): the unit of the "about zero" tolerance."""
    return max([sc.severity_value(o) for o in obstacles] + [1.0]) ** 2 * max(sc.ego.speed, 1.0) ** 2 * sc.horizon.dt


def _nearest_moved(sc: Scenario, path: np.ndarray, dy: float = 1.0) -> tuple[Scenario, str]:
    """``sc`` with the movable obstacle nearest ``path`` (N + 1, 5) moved ``dy`` [m] across the road."""
    t = np.arange(sc.horizon.steps + 1) * sc.horizon.dt
    movable = [o for o in relevant_obstacles(sc, footprint_of(sc.ego))
               if o.kind.value not in ("building", "bus_station")]

    def gap(o: Any) -> float:
        x, y, *_ = o.states(t)
        return float(np.min(np.hypot(path[:, 0] - x, path[:, 1] - y)))

    target = min(movable, key=gap).id
    return sc.with_obstacle_moved(target, 0.0, dy), target


def stage_timing(files: list[Path], repeats: int = 7) -> None:
    """Median times of ``planner.search.global_stage.global_stage`` per scenario: cold (no cache), a re-plan
    after the movable obstacle nearest the best path moved 1 m (with a ``StageCache`` filled by
    the plan before the move), and the same scenario again with that cache; wall and CPU."""
    from planner.search.global_stage import global_stage
    from planner.search.stage_cache import StageCache

    print(f"{'scenario':24} {'profiles':>8} {'nodes':>6} {'cold ms':>8} {'cpu':>5} {'re-plan ms':>10} {'cpu':>5} "
          f"{'reused':>7} {'again ms':>8}  moved")
    for f in files:
        sc = load_scenario(f)
        base = global_stage(sc)
        moved, target = _nearest_moved(sc, base.best[0].states)
        times: dict[str, list[tuple[float, float]]] = {"cold": [], "replan": [], "again": []}
        reused = 0
        for _ in range(repeats):
            c, w = time.process_time(), time.perf_counter()
            global_stage(sc)
            times["cold"].append((time.perf_counter() - w, time.process_time() - c))
            cache = StageCache()
            global_stage(sc, cache=cache)
            c, w = time.process_time(), time.perf_counter()
            res = global_stage(moved, cache=cache)
            times["replan"].append((time.perf_counter() - w, time.process_time() - c))
            reused = res.reused
            c, w = time.process_time(), time.perf_counter()
            global_stage(moved, cache=cache)
            times["again"].append((time.perf_counter() - w, time.process_time() - c))
        med = {k: (float(np.median([a for a, _ in v])) * 1e3, float(np.median([b for _, b in v])) * 1e3)
               for k, v in times.items()}
        print(f"{f.stem:24} {base.profiles_evaluated:8d} {base.nodes:6d} {med['cold'][0]:8.0f} {med['cold'][1]:5.0f} "
              f"{med['replan'][0]:10.0f} {med['replan'][1]:5.0f} {reused / base.nodes:7.0%} {med['again'][0]:8.0f}  "
              f"{target}", flush=True)


WORST_OFF_RESULTS = ROOT / "bench" / "results" / "global_check_worst_off.json"
WORST_OFF_METHOD = (
    "bench/global_check.py --principle worst_off: the screened profiles of the total's check, each obstacle's "
    "term of J1 by a single-shooting CasADi function (RK4, 8 sub-steps, trapezoid at every sub-step), ranked by "
    "planner.formulation.problem.principle_objective(J1_total, J1_worst, 'worst_off'); the best of each of the "
    "best manoeuvre classes refined by IPOPT (exact Hessian) on the total's multiple-shooting transcription with "
    "an epigraph variable (min tau + rho J1_total, every J1_i <= tau; IPOPT's mu_init 1e-4, where a row's "
    "dense.ipopt_mu_init says so); the reference is the best by the fine "
    "worst-off objective (planner.formulation.evaluate.fine_j1_by_obstacle). 'stage': the best profile of "
    "planner.search.global_stage under worst_off; 'plan': planner.plan(worst_off), its level-1 controls; "
    "'total stage': the total-principle stage's best, measured the same way."
)


def _within(value: float, ref: float, scale: float) -> bool:
    """Within 2 % of ``ref`` (ratio <= 1.02), or where ``ref`` is about 0 (below 1e-3 of one interval
    of full contact) within that of it."""
    if ref > 1e-3 * scale:
        return value <= 1.02 * ref
    return value <= ref + 1e-3 * scale


def _ratio(value: float, ref: float, scale: float) -> float | None:
    """``value / ref``, None where ``ref`` is about 0 (below 1e-3 of one interval of full contact)."""
    return value / ref if ref > 1e-3 * scale else None


def _worst_off_row(sc: Scenario, dense: dict[str, Any], no_plan: bool) -> dict[str, Any]:
    """One scenario's row of :func:`worst_off_check`: the dense reference ``dense``, the worst-off
    stage's best, the total stage's best and (unless ``no_plan``) the worst-off plan, by the fine
    quadrature, with their J1_worst ratios to the reference."""
    from planner.search.global_stage import global_stage

    scale = j1_scale(sc, relevant_obstacles(sc, footprint_of(sc.ego)))
    ref = dense["J1_worst"]
    row: dict[str, Any] = {"dense": {k: v for k, v in dense.items() if k != "scale"}, "scale": scale}
    stage = worst_off_measures(sc, global_stage(sc).best[0].controls)
    row["stage"] = {**stage, "ratio": _ratio(stage["J1_worst"], ref, scale),
                    "within_2_percent": _within(stage["J1_worst"], ref, scale)}
    total_sc = sc.model_copy(update={"principle": "total"})
    row["total_stage"] = worst_off_measures(sc, global_stage(total_sc).best[0].controls)
    if not no_plan:
        res = plan(sc, options=PlannerOptions(method="global", time_budget_s=120.0))
        pm = worst_off_measures(sc, res.level1.controls)
        area = drivable_constraints(sc)
        on_road = area is None or area.check(fine_states(sc, res.level1.controls, SUBSTEPS)[1]) <= DRIVABLE_TOL
        row["plan"] = {**pm, "ratio": _ratio(pm["J1_worst"], ref, scale),
                       "within_2_percent": _within(pm["J1_worst"], ref, scale) and on_road, "status": res.status,
                       "J1_level1": float(res.J1_level1), **({} if area is None else {"keeps_road": bool(on_road)})}
    return row


def worst_off_check(files: list[Path], refine: int, stored_only: bool, write: bool, no_plan: bool) -> None:
    """The globality check of the worst-off principle: per scenario the dense search of the
    max-objective (:func:`reference_worst_off`), the worst-off stage's best profile and (unless
    ``no_plan``) the worst-off plan's level-1 controls, each by the fine J1_worst; the ratios
    stage/dense and plan/dense of J1_worst (target <= 1.02, or within 1e-3 of one interval of
    full contact where the reference is about 0).  Results in :data:`WORST_OFF_RESULTS`."""
    stored: dict[str, Any] = json.loads(WORST_OFF_RESULTS.read_text()) if WORST_OFF_RESULTS.exists() else {}
    rows = dict(stored.get("scenarios", {}))
    print(f"{'scenario':24} {'dense worst':>12} {'stage worst':>12} {'ratio':>6} {'plan worst':>12} {'ratio':>6} "
          f"{'ok':>3} | {'total stage worst':>17}")
    for f in files:
        sc = load_scenario(f).model_copy(update={"principle": "worst_off"})
        key = str(f.resolve().relative_to(ROOT)) if f.resolve().is_relative_to(ROOT) else str(f.resolve())
        if stored_only and "dense" not in rows.get(key, {}):
            print(f"{f.stem:24} (no stored worst-off reference)")
            continue
        dense = rows[key]["dense"] if stored_only else reference_worst_off(sc, refine)
        row = rows[key] = _worst_off_row(sc, dense, no_plan)
        st, pl = row["stage"], row.get("plan")
        line = f"{f.stem:24} {dense['J1_worst']:12.2f} {st['J1_worst']:12.2f} {_fmt(st['ratio']):>6}"
        line += (f" {pl['J1_worst']:12.2f} {_fmt(pl['ratio']):>6} {'yes' if pl['within_2_percent'] else 'NO':>3}"
                 if pl else f" {'':12} {'':6} {'':3}")
        found = f"({dense['found']}, {dense.get('seconds', 0.0):.0f} s)"
        print(line + f" | {row['total_stage']['J1_worst']:17.2f}   {found}", flush=True)
        if write:  # after every scenario: a long run stopped half-way keeps what it found
            WORST_OFF_RESULTS.write_text(json.dumps({"method": WORST_OFF_METHOD, "scenarios": rows}, indent=1) + "\n")


def _fmt(ratio: float | None) -> str:
    return "-" if ratio is None else f"{ratio:.3f}"


def print_table(path: Path) -> None:
    """The comparison table of a stored reference file (``--table``)."""
    data = json.loads(path.read_text(encoding="utf-8"))
    print("| scenario | reference J1 | plan J1* (global) | its fine J1 | within 2 % | plan J1* (multistart) "
          "| its fine J1 | within 2 % |")
    print("|---|---|---|---|---|---|---|---|")
    for key, r in data["scenarios"].items():
        cells = [Path(key).stem, f"{r['J1']:.2f}"]
        for method in ("global", "multistart"):
            m = r.get(f"plan_{method}")
            cells += [f"{m['J1_level1']:.2f}", f"{m['fine_J1']:.2f}", "yes" if m["within_2_percent"] else "**no**"] \
                if m else ["", "", ""]
        print("| " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*")
    ap.add_argument("--write", action="store_true", help="store the references in scenarios/stress/reference.json")
    ap.add_argument("--no-plan", action="store_true", help="only the reference search")
    ap.add_argument("--reference", type=Path, default=REFERENCE, help="where --write stores the references")
    ap.add_argument("--refine", type=int, default=20, help="manoeuvre classes refined by IPOPT per scenario")
    ap.add_argument("--stage", action="store_true", help="only time the global stage (planner.search.global_stage)")
    ap.add_argument("--table", action="store_true", help="print the table of the stored references and stop")
    ap.add_argument("--stored", action="store_true",
                    help="compare the plans with the stored references (no new reference search)")
    ap.add_argument("--methods", nargs="+", default=["global", "multistart"], help="planner methods compared")
    ap.add_argument("--principle", choices=["total", "worst_off"], default="total",
                    help="worst_off: the dense search of the max-objective against the worst-off stage and plan "
                         "(results in bench/results/global_check_worst_off.json with --write)")
    args = ap.parse_args()
    if args.table:
        print_table(args.reference)
        return
    files = [Path(f) for f in args.scenarios] or [
        *(ROOT / "scenarios" / n for n in ("scenario1.json", "scenario2.json", "scenario2_child.json")),
        *sorted(p for p in (ROOT / "scenarios" / "stress").glob("*.json") if p.name != REFERENCE.name),
    ]
    if args.stage:
        stage_timing(files)
        return
    if args.principle == "worst_off":
        worst_off_check(files, args.refine, args.stored, args.write, args.no_plan)
        return
    out: Path = args.reference
    stored: dict[str, Any] = json.loads(out.read_text()) if out.exists() else {}
    refs = dict(stored.get("scenarios", {}))
    print(f"{'scenario':24} {'reference J1':>13} | {'method':10} {'plan J1*':>12} {'plan fine':>12} {'ratio':>7} "
          f"within 2 % | ...")
    for f in files:
        sc = load_scenario(f)
        key = str(f.resolve().relative_to(ROOT)) if f.resolve().is_relative_to(ROOT) else str(f.resolve())
        if args.stored:
            if key not in refs:
                print(f"{f.stem:24} (no stored reference)")
                continue
            scale = j1_scale(sc, relevant_obstacles(sc, footprint_of(sc.ego)))
            ref = {**refs[key], "scale": scale, "seconds": 0.0, "found": "stored"}
        else:
            ref = reference(sc, args.refine)
        refs[key] = {k: ref[k] for k in ("J1", "found", "screened", "refined", "controls") if k in ref}
        line = f"{f.stem:24} {ref['J1']:13.2f}"
        for method in () if args.no_plan else args.methods:
            res = plan(sc, options=PlannerOptions(method=method, time_budget_s=120.0))
            pf = fine_j1(sc, res.level1.controls)
            tol = max(0.02 * ref["J1"], 1e-3 * ref["scale"])
            area = drivable_constraints(sc)
            on_road = area is None or area.check(fine_states(sc, res.level1.controls, SUBSTEPS)[1]) <= DRIVABLE_TOL
            ok = pf <= ref["J1"] + tol and on_road
            ratio = f"{pf / ref['J1']:7.3f}" if ref["J1"] > tol else "      -"
            line += f" | {method:10} {res.J1_level1:12.2f} {pf:12.2f} {ratio} {'yes' if ok else 'NO':>10}"
            refs[key][f"plan_{method}"] = {"J1_level1": float(res.J1_level1), "fine_J1": float(pf),
                                           "within_2_percent": bool(ok), "status": res.status,
                                           **({} if area is None else {"keeps_road": bool(on_road)})}
        print(line + f"   ({ref['found']}, {ref['seconds']:.0f} s)", flush=True)
        if args.write:  # after every scenario: a long run stopped half-way keeps what it found
            out.write_text(json.dumps({"method": METHOD, "scenarios": refs}, indent=1) + "\n")


if __name__ == "__main__":
    main()
