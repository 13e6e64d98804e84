"""Planning the cells of a sweep: one cell (:func:`plan_cell`), a block of neighbours (:func:`plan_block`),
the record kept of each (:func:`cell_record`) and the planner's consistency checks (:func:`plan_problems`).

Inside a block every cell warm-starts from the cell before it (``plan(sc, previous=neighbour)``).
Zero-C obstacles keep their solver slots (``PlannerOptions.keep_zero_severity``), so the compiled
problem stays the same across the grid.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Iterator, Sequence

import numpy as np

from planner.formulation.evaluate import clearance, fine_j1, fine_states
from planner.formulation.manoeuvre import Manoeuvre, classify
from planner.formulation.problem import principle_bounds, principle_objective
from planner.model.scenario import Scenario
from planner.model.vehicle import simulate
from planner.options import PlannerOptions
from planner.result import STATUS_ORDER, PlanResult, principle_measures
from planner.runtime.pipeline import plan
from planner.studies.sweep_result import CellRecord
from planner.studies.sweep_spec import AxisValue, Block, SweepSpec, cell_scenario


def plan_problems(scenario: Scenario, result: PlanResult) -> list[str]:
    """The planner's consistency checks on one plan; empty when it passes them all.

    The properties ``tests/planner/test_planner.py`` proves for the paper scenarios, applied to any plan:
    finite numbers; states the re-integration of the controls (40 RK4 sub-steps, within 1 cm);
    controls within their bounds; the lateral-acceleration limit kept; level 2 keeps eq. (16) under
    the plan's principle (:func:`_bound_problems`); J2 is the steering integral of the level-2 controls; and the
    reported J1 agrees with a fine quadrature within 2 %.  A ``failed`` plan is only checked for
    finite numbers and re-integration (it has no J1* to keep).
    """
    out: list[str] = []
    ego, hz = scenario.ego, scenario.horizon
    nums = {"J1*": result.J1_level1, "J1": result.J1_level2, "J2": result.J2_level2}
    out += [f"{k} is not finite ({v})" for k, v in nums.items() if not math.isfinite(v)]
    x0 = np.array([*ego.position, ego.heading, ego.speed, ego.steering])
    for name, traj in (("level1", result.level1), ("level2", result.level2)):
        if traj.controls.shape != (hz.steps, 2) or traj.states.shape != (hz.steps + 1, 5):
            out.append(f"{name}: arrays of shape {traj.states.shape}/{traj.controls.shape} for {hz.steps} steps")
            continue
        fine = simulate(x0, traj.controls, hz.dt, ego.wheelbase, ego.steering_lag, substeps=40)
        gap = float(np.max(np.hypot(fine[:, 0] - traj.states[:, 0], fine[:, 1] - traj.states[:, 1])))
        if not gap < 0.01:
            out.append(f"{name}: states are {gap:.3g} m from the integrated controls")
        if result.status == "failed":
            continue
        for col, (lo, hi), what in ((0, ego.accel_limits, "acceleration"), (1, ego.steering_limits, "steering")):
            u = traj.controls[:, col]
            if np.any(u < lo - 1e-9) or np.any(u > hi + 1e-9):
                out.append(f"{name}: {what} command outside [{lo:g}, {hi:g}]")
        if ego.lateral_accel_limit is not None:
            lat = traj.states[:, 3] ** 2 * np.tan(traj.states[:, 4]) / ego.wheelbase
            if np.max(np.abs(lat)) > ego.lateral_accel_limit + 1e-3:
                out.append(f"{name}: lateral acceleration {np.max(np.abs(lat)):.3g} > {ego.lateral_accel_limit:g}")
    if result.status == "failed":
        return out
    out += _bound_problems(scenario, result)
    j2 = float(hz.dt * np.sum(result.level2.controls[:, 1] ** 2))
    if not math.isclose(j2, result.J2_level2, rel_tol=1e-6, abs_tol=1e-12):
        out.append(f"J2 = {result.J2_level2:.6g} is not the steering integral {j2:.6g}")
    floor = 1e-6 * max([scenario.severity_value(o) for o in scenario.obstacles] + [1.0]) ** 2 \
        * max(ego.speed, 1.0) ** 2 * hz.dt
    for name, traj, j1 in (("J1*", result.level1, result.J1_level1), ("J1", result.level2, result.J1_level2)):
        ref = fine_j1(scenario, traj.controls, per_interval=10)
        if not math.isclose(j1, ref, rel_tol=0.02, abs_tol=100 * floor):
            out.append(f"{name} = {j1:.6g} disagrees with the fine quadrature {ref:.6g} by more than 2 %")
    return out



def _bound_problems(scenario: Scenario, result: PlanResult) -> list[str]:
    """Eq. (16) under the plan's principle (:func:`planner.formulation.problem.principle_bounds`):
    level 2 keeps J1 <= J1* + eps, and under ``worst_off`` every obstacle's J1_i <= J1_worst* + eps.

    ``info["epsilon_abs"]`` is the slack of the principle's own measure, at least the absolute floor,
    so it stands for the floor here: exact under ``total``, and under ``worst_off`` the total's
    slack ``max(epsilon J1*, floor)`` is within it."""
    eps = float(result.info.get("epsilon_abs", 0.0))
    worst_star = max(result.terms_level1.values(), default=0.0)
    bound_total, bound_worst, _ = principle_bounds(result.principle, result.J1_level1, worst_star,
                                                   scenario.epsilon, eps)
    out = []
    if result.J1_level2 > bound_total * (1 + 1e-4) + 1e-12:
        out.append(f"level 2 breaks eq. (16): J1 = {result.J1_level2:.6g} > J1* + ε = {bound_total:.6g}")
    worst = max(result.terms_level2.values(), default=0.0)
    if worst > bound_worst * (1 + 1e-4) + 1e-12:
        out.append(f"level 2 breaks eq. (16) of the worst-off: J1_worst = {worst:.6g} > J1_worst* + ε = "
                   f"{bound_worst:.6g}")
    return out


def planner_options(options: PlannerOptions | None = None) -> PlannerOptions:
    """``options`` with zero-C obstacles kept in their slots, when this planner has that option."""
    options = options or PlannerOptions()
    return dataclasses.replace(options, keep_zero_severity=True)


def as_seed(previous: PlanResult) -> PlanResult:
    """``previous`` without its primal-dual points: ``plan()`` then runs its full global search with
    the neighbour's level-1 and level-2 paths joining the global stage's profiles (or the
    multi-start's seeds), and level 2 may still restart from the neighbour's level-2 point."""
    return dataclasses.replace(previous, candidates=[dataclasses.replace(c, warm=None) for c in previous.candidates])


def _same_problem(a: PlanResult, b: PlanResult) -> bool:
    keys = ("substeps", "slots")
    return all(a.info.get(k) == b.info.get(k) for k in keys) and a.level1.controls.shape == b.level1.controls.shape


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What a plan's chosen path does, in the terms of a sweep's cell: its manoeuvre class, each
    obstacle's share of its J1 and clearance [m] (negative: the bodies overlap), and the obstacle
    with the largest share ("none" when no severity arises)."""

    manoeuvre: Manoeuvre
    shares: dict[str, float]
    clearance: dict[str, float]
    dominant: str

    @property
    def contact(self) -> list[str]:
        """The obstacles the path touches (clearance at most 0)."""
        return [k for k, g in self.clearance.items() if g <= 0.0]


def outcome(scenario: Scenario, result: PlanResult) -> Outcome:
    """The :class:`Outcome` of ``result``'s chosen path (level 2) in ``scenario``."""
    traj = result.level2
    m = classify(scenario, traj.t, traj.states, obstacles=scenario.obstacles)
    shares_raw = result.severity.integral_sq()
    total = sum(shares_raw.values())
    shares = {k: (v / total if total > 0 else 0.0) for k, v in shares_raw.items()}
    peaks = result.severity.peak()
    dominant = max(shares, key=lambda k: shares[k]) if total > 0 and max(peaks.values(), default=0) > 1e-6 else "none"
    t, xs = fine_states(scenario, traj.controls, 4)
    gaps = {o.id: float(np.min(clearance(scenario, t, xs, o))) for o in scenario.obstacles}
    return Outcome(m, shares, gaps, dominant)


def cell_record(scenario: Scenario, result: PlanResult, index: tuple[int, ...], values: Sequence[AxisValue],
                warm: bool, attempt: int = 1, worker: str = "") -> CellRecord:
    """The record of one planned cell (see :class:`CellRecord`)."""
    out = outcome(scenario, result)
    m, shares, gaps, dominant = out.manoeuvre, out.shares, out.clearance, out.dominant
    traj, peaks = result.level2, result.severity.peak()
    measures = principle_measures(result.J1_level2, result.terms_level2)
    return CellRecord(
        index=tuple(int(i) for i in index), values=tuple(v if isinstance(v, str) else float(v) for v in values),
        status=result.status, message=result.message,
        J1_star=float(result.J1_level1), J1=float(result.J1_level2), J2=float(result.J2_level2),
        epsilon_abs=float(result.info.get("epsilon_abs", 0.0)),
        manoeuvre=m.label, sides=dict(m.sides), braking=bool(m.braking), dominant=dominant,
        shares=shares, peak_cs={k: float(v) for k, v in peaks.items()}, clearance=gaps,
        contact=out.contact,
        warm=warm, seconds=float(result.timing.get("total_s", 0.0)), build_s=float(result.timing.get("build_s", 0.0)),
        iterations=sum(c.iterations for c in result.candidates), problems=plan_problems(scenario, result),
        path_t=[float(v) for v in traj.t], path_x=[float(v) for v in traj.states[:, 0]],
        path_y=[float(v) for v in traj.states[:, 1]], attempt=attempt, worker=worker,
        principle=result.principle, J1_worst=float(measures["J1_worst"]), worst_obstacle=measures["worst_obstacle"],
    )


def plan_cell(
    scenario: Scenario, spec: SweepSpec, index: tuple[int, ...], previous: PlanResult | None = None,
    options: PlannerOptions | None = None, attempt: int = 1, worker: str = "",
) -> tuple[CellRecord, PlanResult]:
    """Plan one cell (warm from ``previous`` when given and planned under the same principle) and build its record."""
    values = [a.settings()[i] for a, i in zip(spec.axes, index, strict=True)]
    sc = cell_scenario(scenario, spec, values)
    opts = planner_options(options)
    # another principle is another objective, not a nearby scenario: its cell is planned from scratch
    nearby = previous is not None and previous.principle == sc.principle
    mode = spec.warm_start if nearby else "none"
    retried = False
    if mode == "seed":
        assert previous is not None
        res, warm = plan(sc, previous=as_seed(previous), options=opts), True
    elif mode == "warm":
        assert previous is not None
        res = plan(sc, previous=previous, options=opts)
        warm = _same_problem(previous, res)
        if res.status not in ("optimal", "acceptable"):
            # a warm start that did not converge (e.g. the neighbour's minimum vanished): the full global search
            cold = plan(sc, options=opts)
            if (STATUS_ORDER[cold.status], _level1_score(cold)) <= (STATUS_ORDER[res.status], _level1_score(res)):
                res, warm = cold, False
            retried = True
    else:
        res, warm = plan(sc, options=opts), False
    rec = cell_record(sc, res, index, values, warm, attempt, worker)
    rec.cold_retry = retried
    rec.problem = json.dumps({k: res.info.get(k) for k in ("substeps", "slots")}, sort_keys=True)
    return rec, res


def _level1_score(result: PlanResult) -> float:
    """What the plan's level 1 minimised, under its principle (J1 under ``total``)."""
    worst = max(result.terms_level1.values(), default=result.J1_level1)
    return float(principle_objective(result.J1_level1, worst, result.principle))


def plan_block(scenario: Scenario, spec: SweepSpec, block: Block, options: PlannerOptions | None = None,
               worker: str = "", cancelled: Callable[[], bool] | None = None) -> Iterator[CellRecord]:
    """Plan the cells of ``block`` in order, each warm-started from the one before (a generator)."""
    previous: PlanResult | None = None
    for index in block.cells:
        if cancelled is not None and cancelled():
            return
        rec, res = plan_cell(scenario, spec, index, previous if spec.warm_start != "none" else None, options,
                             block.attempt, worker)
        previous = res
        yield rec
