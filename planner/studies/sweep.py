"""Severity sweeps: one full two-level plan per cell of a grid over one or two scenario values.

A sweep is a scenario plus one or two :class:`Axis` objects.  An axis varies one value:

=================================  ===============================================  ======
path                               what                                             unit
=================================  ===============================================  ======
``severity_table.<kind>``          C of every obstacle of that kind (Table 1)       --
``obstacles.<id>.severity``        C of one obstacle (e.g. the child of case 2)     --
``obstacles.<id>.position.x|y``    an obstacle's initial position coordinate        m
``epsilon``                        epsilon of eq. (16), relative to J1*             --
``ego.speed``                      the ego's initial speed                          m/s
=================================  ===============================================  ======

Cells are planned along a snake through the grid (:func:`snake_order`), cut into blocks of
neighbouring cells (:func:`make_blocks`); inside a block every cell warm-starts from the cell
before it (``plan(sc, previous=neighbour)``).  Zero-C obstacles keep their solver slots when the
planner offers it (``PlannerOptions.keep_zero_severity``), so the compiled problem stays the
same across the grid.  Where the executors run blocks: :mod:`planner.studies.executor`.

Per cell (:func:`plan_cell`): status, J1*, J2, the manoeuvre class (:mod:`planner.formulation.manoeuvre`),
the obstacle with the largest share of J1, every obstacle's share, peak cs and minimum
clearance, and whether the plan passes :func:`plan_problems` (the planner's consistency checks).
No web, viser or database imports here.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from planner.errors import ScenarioError
from planner.formulation.evaluate import clearance, fine_j1, fine_states
from planner.formulation.manoeuvre import classify
from planner.model.presets import SEVERITY_PRESETS, ObstacleKind
from planner.model.scenario import Scenario, parse_scenario, validation_problems
from planner.model.vehicle import simulate
from planner.options import PlannerOptions
from planner.result import STATUS_ORDER, PlanResult
from planner.runtime.pipeline import plan

MAX_AXIS_VALUES = 200
"""Values of one axis at most (the service limits the cells of a sweep further)."""

AxisKind = Literal["kind_severity", "obstacle_severity", "obstacle_position", "epsilon", "ego_speed"]


class Axis(BaseModel):
    """One axis of a sweep: a scenario value and the values it takes.

    Either ``start``, ``stop`` and ``count`` (``count`` values from start to stop inclusive,
    evenly spaced, or log-spaced with ``scale="log"``), or explicit ``values``.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    path: str = Field(description="e.g. severity_table.pedestrian, obstacles.pedestrian_2.severity, "
                                  "obstacles.bus.position.x, epsilon, ego.speed")
    start: float | None = None
    stop: float | None = None
    count: int | None = Field(None, ge=1, le=MAX_AXIS_VALUES)
    values: list[float] | None = Field(None, min_length=1, max_length=MAX_AXIS_VALUES)
    scale: Literal["linear", "log"] = Field("linear", description="spacing of start:stop:count")

    @model_validator(mode="after")
    def _one_form(self) -> Axis:
        ranged = [v is not None for v in (self.start, self.stop, self.count)]
        if self.values is not None:
            if any(ranged):
                raise ValueError("give either values or start, stop and count, not both")
        elif not all(ranged):
            missing = [n for n, r in zip(("start", "stop", "count"), ranged, strict=True) if not r]
            raise ValueError(f"give values, or start, stop and count (missing {', '.join(missing)})")
        if self.scale == "log" and self.values is None and not (self.start and self.stop and
                                                                 self.start > 0 and self.stop > 0):
            raise ValueError("a log axis needs start > 0 and stop > 0")
        return self

    def grid(self) -> np.ndarray:
        """The axis values, in the given order."""
        if self.values is not None:
            return np.asarray(self.values, dtype=float)
        assert self.start is not None and self.stop is not None and self.count is not None
        if self.scale == "log":
            return np.geomspace(self.start, self.stop, self.count)
        return np.linspace(self.start, self.stop, self.count)

    @staticmethod
    def parse(text: str) -> Axis:
        """``PATH=START:STOP:COUNT``, ``PATH=START:STOP:COUNT:log`` or ``PATH=v1,v2,...`` (the CLI form)."""
        path, sep, rhs = text.partition("=")
        if not sep or not path.strip():
            raise ScenarioError([("axis", f"{text!r}: expected PATH=START:STOP:COUNT or PATH=v1,v2,...")])
        try:
            if ":" in rhs:
                parts = rhs.split(":")
                scale = "linear"
                if len(parts) == 4 and parts[3] in ("log", "linear"):
                    scale = parts.pop()
                if len(parts) != 3:
                    raise ValueError
                return Axis.model_validate({"path": path.strip(), "start": float(parts[0]), "stop": float(parts[1]),
                                            "count": int(parts[2]), "scale": scale})
            values = [float(v) for v in rhs.split(",") if v.strip()]
            return Axis.model_validate({"path": path.strip(), "values": values})
        except ValidationError as err:
            raise ScenarioError([(f"axis {path.strip()}.{p}".rstrip("."), m)
                                 for p, m in validation_problems(err)]) from None
        except ValueError:
            raise ScenarioError([("axis", f"{text!r}: expected PATH=START:STOP:COUNT[:log] or PATH=v1,v2,... "
                                          "with numbers")]) from None


class SweepSpec(BaseModel):
    """The axes of a sweep (one or two); the scenario travels beside it."""

    model_config = ConfigDict(extra="forbid")

    axes: list[Axis] = Field(min_length=1, max_length=2)
    warm_start: Literal["warm", "seed", "none"] = Field("warm", description=(
        "how a cell starts from its planned neighbour: 'warm' (default): plan(sc, previous=neighbour), the "
        "neighbour's minima restart from their primal-dual points and the global stage adds every class that "
        "beats them; 'seed': the neighbour's paths only join the global stage's profiles; 'none': every cell "
        "from scratch"))

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.grid()) for a in self.axes)

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.shape))


@dataclass(frozen=True)
class AxisTarget:
    """What an axis path refers to."""

    kind: AxisKind
    name: str  # the kind, the obstacle id, or "" for epsilon / ego.speed
    coord: int = 0  # position.x -> 0, position.y -> 1

    @property
    def unit(self) -> str:
        return {"kind_severity": "C", "obstacle_severity": "C", "obstacle_position": "m", "epsilon": "× J1*",
                "ego_speed": "m/s"}[self.kind]


def axis_label(axis: Axis, scenario: Scenario | None = None) -> str:
    """A label in words with units, for figures and tables."""
    t = parse_axis_path(axis.path, scenario)
    if t.kind == "kind_severity":
        return f"severity constant C of every {t.name.replace('_', ' ')} (Table 1)"
    if t.kind == "obstacle_severity":
        return f"severity constant C of {t.name}"
    if t.kind == "obstacle_position":
        return f"{t.name} initial {'xy'[t.coord]} [m]"
    if t.kind == "epsilon":
        return "ε of eq. (16), relative to J1*"
    return "ego initial speed [m/s]"


def parse_axis_path(path: str, scenario: Scenario | None = None) -> AxisTarget:
    """The target of ``path``; ``ValueError`` says what is wrong (unknown kind or obstacle, ...)."""
    parts = path.split(".")
    kinds = [k.value for k in ObstacleKind]
    if parts[0] == "severity_table":
        if len(parts) != 2 or parts[1] not in kinds:
            raise ValueError(f"unknown kind {'.'.join(parts[1:])!r}; known: {', '.join(kinds)}")
        return AxisTarget("kind_severity", parts[1])
    if parts[0] == "obstacles":
        if len(parts) < 3:
            raise ValueError("expected obstacles.<id>.severity or obstacles.<id>.position.x|y")
        oid, rest = parts[1], parts[2:]
        if scenario is not None and oid not in {o.id for o in scenario.obstacles}:
            raise ValueError(f"unknown obstacle {oid!r}")
        if rest == ["severity"]:
            return AxisTarget("obstacle_severity", oid)
        if rest in (["position", "x"], ["position", "y"]):
            return AxisTarget("obstacle_position", oid, 0 if rest[1] == "x" else 1)
        raise ValueError(f"obstacles.{oid}.{'.'.join(rest)}: only severity, position.x and position.y can be swept")
    if parts == ["epsilon"]:
        return AxisTarget("epsilon", "")
    if parts == ["ego", "speed"]:
        return AxisTarget("ego_speed", "")
    raise ValueError(f"cannot sweep {path!r}: use severity_table.<kind>, obstacles.<id>.severity, "
                     "obstacles.<id>.position.x|y, epsilon or ego.speed")


def _set(data: dict[str, Any], target: AxisTarget, value: float) -> None:
    if target.kind == "kind_severity":
        data["severity_table"][target.name] = value
    elif target.kind == "epsilon":
        data["epsilon"] = value
    elif target.kind == "ego_speed":
        data["ego"]["speed"] = value
    else:
        for o in data["obstacles"]:
            if o["id"] == target.name:
                if target.kind == "obstacle_severity":
                    o["severity"] = value
                else:
                    pos = list(o["position"])
                    pos[target.coord] = value
                    o["position"] = pos
                    if o.get("trajectory"):  # a timed trajectory moves with its start
                        d = value - o["trajectory"][0][1 + target.coord]
                        o["trajectory"] = [[p[0], *(p[k] + (d if k == 1 + target.coord else 0.0)
                                                   for k in (1, 2)), p[3]] for p in o["trajectory"]]


def axis_paths(scenario: Scenario) -> list[str]:
    """Every path a sweep of ``scenario`` can take (for the designer's lists)."""
    out = [f"severity_table.{k.value}" for k in ObstacleKind]
    for o in scenario.obstacles:
        out += [f"obstacles.{o.id}.severity", f"obstacles.{o.id}.position.x", f"obstacles.{o.id}.position.y"]
    return [*out, "epsilon", "ego.speed"]


def default_axis(scenario: Scenario, path: str, count: int = 11) -> Axis:
    """A sensible range for ``path``: C from 10 to 200 (Table 1's span), a position ±3 m around the
    obstacle's, ε log-spaced from 1e-6 to 10 % (the price of caution), the speed ±30 %."""
    t = parse_axis_path(path, scenario)
    if t.kind in ("kind_severity", "obstacle_severity"):
        return Axis(path=path, start=10.0, stop=200.0, count=count, values=None, scale="linear")
    if t.kind == "obstacle_position":
        c = scenario.obstacle(t.name).position[t.coord]
        return Axis(path=path, start=c - 3.0, stop=c + 3.0, count=count, values=None, scale="linear")
    if t.kind == "epsilon":
        return Axis(path=path, start=1e-6, stop=0.1, count=count, values=None, scale="log")
    v = scenario.ego.speed
    return Axis(path=path, start=max(0.0, 0.7 * v), stop=min(70.0, 1.3 * v), count=count, values=None,
                scale="linear")


def cell_scenario(scenario: Scenario, spec: SweepSpec, values: Sequence[float]) -> Scenario:
    """``scenario`` with the axes set to ``values`` (one per axis), validated again."""
    data = scenario.to_json_dict()
    for axis, v in zip(spec.axes, values, strict=True):
        _set(data, parse_axis_path(axis.path, scenario), float(v))
    return parse_scenario(data)


def validate_sweep(scenario: Scenario, spec: SweepSpec | dict[str, Any], prefix: str = "") -> SweepSpec:
    """Check the axes against ``scenario``; :class:`ScenarioError` names each bad field.

    Paths like ``axes.0.path: unknown obstacle 'pedestrian_9'`` or ``axes.1.stop: ... Input should
    be less than or equal to 10000`` (every value an axis takes must give a valid scenario).
    """
    if not isinstance(spec, SweepSpec):
        try:
            spec = SweepSpec.model_validate(spec)
        except ValidationError as err:
            raise ScenarioError([(prefix + p, m) for p, m in validation_problems(err)]) from None
    problems: list[tuple[str, str]] = []
    seen: dict[str, int] = {}
    for i, axis in enumerate(spec.axes):
        where = f"{prefix}axes.{i}"
        try:
            target = parse_axis_path(axis.path, scenario)
        except ValueError as err:
            problems.append((f"{where}.path", str(err)))
            continue
        if axis.path in seen:
            problems.append((f"{where}.path", f"{axis.path!r} is already axis {seen[axis.path]}"))
        seen[axis.path] = i
        grid = axis.grid()
        if axis.values is not None:
            checks = [(f"{where}.values.{k}", float(v)) for k, v in enumerate(grid)]
        else:
            checks = [(f"{where}.start", float(grid[0])), (f"{where}.stop", float(grid[-1]))]
        for name, v in checks:
            data = scenario.to_json_dict()
            _set(data, target, v)
            try:
                parse_scenario(data)
            except ScenarioError as err:
                problems.extend((name, f"{v:g} gives an invalid scenario: {p}: {m}") for p, m in err.problems)
    if problems:
        raise ScenarioError(problems)
    return spec


# --------------------------------------------------------------------------- order and blocks


def snake_order(shape: Sequence[int]) -> list[tuple[int, ...]]:
    """Grid indices in boustrophedon order: consecutive cells are neighbours on the grid.

    For (n0, n1): row i = 0 left to right, row 1 right to left, ... (the second axis runs fast).
    """
    if len(shape) == 1:
        return [(i,) for i in range(shape[0])]
    n0, n1 = shape
    out: list[tuple[int, ...]] = []
    for i in range(n0):
        cols = range(n1) if i % 2 == 0 else range(n1 - 1, -1, -1)
        out.extend((i, j) for j in cols)
    return out


def default_block_size(n_cells: int, workers: int) -> int:
    """Cells per block: about three blocks per worker (load balance), at most 32 (a lost block is cheap)."""
    return max(1, min(32, math.ceil(n_cells / (3 * max(1, workers)))))


@dataclass(frozen=True)
class Block:
    """A task: neighbouring cells in snake order; ``attempt`` counts retries after a lost worker."""

    id: int
    cells: tuple[tuple[int, ...], ...]
    attempt: int = 1


def make_blocks(shape: Sequence[int], block_size: int) -> list[Block]:
    order = snake_order(shape)
    return [Block(k, tuple(order[s: s + block_size])) for k, s in enumerate(range(0, len(order), block_size))]


# --------------------------------------------------------------------------- consistency checks


def plan_problems(scenario: Scenario, result: PlanResult) -> list[str]:
    """The planner's consistency checks on one plan; empty when it passes them all.

    The properties ``tests/planner/test_planner.py`` proves for the paper scenarios, applied to any plan:
    finite numbers; states the re-integration of the controls (40 RK4 sub-steps, within 1 cm);
    controls within their bounds; the lateral-acceleration limit kept; level 2 keeps
    J1 <= J1* + epsilon (eq. 16); J2 is the steering integral of the level-2 controls; and the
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
    eps = float(result.info.get("epsilon_abs", 0.0))
    if result.J1_level2 > (result.J1_level1 + eps) * (1 + 1e-4) + 1e-12:
        out.append(f"level 2 breaks eq. (16): J1 = {result.J1_level2:.6g} > J1* + ε = {result.J1_level1 + eps:.6g}")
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


# --------------------------------------------------------------------------- one cell


@dataclass
class CellRecord:
    """What a sweep keeps of one cell's plan (plain data: picklable and JSON-ready)."""

    index: tuple[int, ...]
    values: tuple[float, ...]
    status: str
    message: str
    J1_star: float
    J1: float
    J2: float
    epsilon_abs: float
    manoeuvre: str
    sides: dict[str, str]
    braking: bool
    dominant: str
    """Obstacle with the largest share of J1 ("none" when the plan touches no severity)."""
    shares: dict[str, float]
    peak_cs: dict[str, float]
    clearance: dict[str, float]
    contact: list[str]
    """Obstacles the body overlaps geometrically at some time (clearance <= 0)."""
    warm: bool
    """Started from its neighbour's plan (as seeds, or from its primal-dual point; see ``SweepSpec.warm_start``)."""
    seconds: float
    build_s: float
    iterations: int
    problems: list[str]
    path_t: list[float]
    path_x: list[float]
    path_y: list[float]
    attempt: int = 1
    worker: str = ""
    problem: str = ""
    """The compiled problem the cell was planned on (sub-steps and obstacle slots): equal across a grid
    whose cells can warm-start one another."""
    cold_retry: bool = False
    """The warm start did not converge, so the cell was also planned cold (the better plan is kept)."""

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["index"] = list(self.index)
        d["values"] = list(self.values)
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> CellRecord:
        d = dict(d)
        d["index"], d["values"] = tuple(d["index"]), tuple(d["values"])
        return CellRecord(**d)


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


def cell_record(scenario: Scenario, result: PlanResult, index: tuple[int, ...], values: Sequence[float],
                warm: bool, attempt: int = 1, worker: str = "") -> CellRecord:
    """The record of one planned cell (see :class:`CellRecord`)."""
    traj = result.level2
    m = classify(scenario, traj.t, traj.states, obstacles=scenario.obstacles)
    shares_raw = result.severity.integral_sq()
    total = sum(shares_raw.values())
    shares = {k: (v / total if total > 0 else 0.0) for k, v in shares_raw.items()}
    peaks = result.severity.peak()
    dominant = max(shares, key=lambda k: shares[k]) if total > 0 and max(peaks.values(), default=0) > 1e-6 else "none"
    t, xs = fine_states(scenario, traj.controls, 4)
    gaps = {o.id: float(np.min(clearance(scenario, t, xs, o))) for o in scenario.obstacles}
    return CellRecord(
        index=tuple(int(i) for i in index), values=tuple(float(v) for v in values),
        status=result.status, message=result.message,
        J1_star=float(result.J1_level1), J1=float(result.J1_level2), J2=float(result.J2_level2),
        epsilon_abs=float(result.info.get("epsilon_abs", 0.0)),
        manoeuvre=m.label, sides=dict(m.sides), braking=bool(m.braking), dominant=dominant,
        shares=shares, peak_cs={k: float(v) for k, v in peaks.items()}, clearance=gaps,
        contact=[k for k, g in gaps.items() if g <= 0.0],
        warm=warm, seconds=float(result.timing.get("total_s", 0.0)), build_s=float(result.timing.get("build_s", 0.0)),
        iterations=sum(c.iterations for c in result.candidates), problems=plan_problems(scenario, result),
        path_t=[float(v) for v in traj.t], path_x=[float(v) for v in traj.states[:, 0]],
        path_y=[float(v) for v in traj.states[:, 1]], attempt=attempt, worker=worker,
    )


def plan_cell(
    scenario: Scenario, spec: SweepSpec, index: tuple[int, ...], previous: PlanResult | None = None,
    options: PlannerOptions | None = None, attempt: int = 1, worker: str = "",
) -> tuple[CellRecord, PlanResult]:
    """Plan one cell (warm from ``previous`` when given) and build its record."""
    values = [float(a.grid()[i]) for a, i in zip(spec.axes, index, strict=True)]
    sc = cell_scenario(scenario, spec, values)
    opts = planner_options(options)
    mode = spec.warm_start if previous is not None else "none"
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
            if (STATUS_ORDER[cold.status], cold.J1_level1) <= (STATUS_ORDER[res.status], res.J1_level1):
                res, warm = cold, False
            retried = True
    else:
        res, warm = plan(sc, options=opts), False
    rec = cell_record(sc, res, index, values, warm, attempt, worker)
    rec.cold_retry = retried
    rec.problem = json.dumps({k: res.info.get(k) for k in ("substeps", "slots")}, sort_keys=True)
    return rec, res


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


# --------------------------------------------------------------------------- the sweep


@dataclass
class Progress:
    """Where a running sweep is: cells done of total, rate [cells/s], estimated time left [s]."""

    done: int
    total: int
    failed: int
    elapsed_s: float
    retried_blocks: int = 0

    @property
    def rate(self) -> float:
        return self.done / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def eta_s(self) -> float | None:
        return (self.total - self.done) / self.rate if self.rate > 0 else None

    def to_dict(self) -> dict[str, Any]:
        return {"done": self.done, "total": self.total, "failed": self.failed, "elapsed_s": self.elapsed_s,
                "rate_cells_per_s": self.rate, "eta_s": self.eta_s, "retried_blocks": self.retried_blocks}


@dataclass
class SweepResult:
    """A finished (or cancelled) sweep: its inputs and one record per planned cell."""

    scenario: Scenario
    spec: SweepSpec
    cells: dict[tuple[int, ...], CellRecord]
    wall_s: float = 0.0
    cancelled: bool = False
    executor: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return len(self.cells) == self.spec.n_cells

    def axis_values(self) -> list[np.ndarray]:
        return [a.grid() for a in self.spec.axes]

    def ordered(self) -> list[CellRecord]:
        return [self.cells[k] for k in sorted(self.cells)]

    def grid_of(self, fn: Callable[[CellRecord], float]) -> np.ndarray:
        """A float array of the grid's shape (NaN where a cell was not planned)."""
        out = np.full(self.spec.shape, np.nan)
        for k, r in self.cells.items():
            out[k] = fn(r)
        return out

    def summary(self) -> dict[str, Any]:
        recs = list(self.cells.values())
        warm = [r.seconds for r in recs if r.warm]
        cold = [r.seconds for r in recs if not r.warm]
        by_status: dict[str, int] = {}
        for r in recs:
            by_status[r.status] = by_status.get(r.status, 0) + 1
        classes: dict[str, int] = {}
        for r in recs:
            classes[r.manoeuvre] = classes.get(r.manoeuvre, 0) + 1
        return {
            "cells": self.spec.n_cells, "planned": len(recs), "cancelled": self.cancelled,
            "wall_s": self.wall_s, "cells_per_s": len(recs) / self.wall_s if self.wall_s > 0 else None,
            "executor": self.executor, "status": by_status, "manoeuvres": classes,
            "failed_checks": sum(1 for r in recs if r.problems),
            "warm_cells": len(warm), "cold_cells": len(cold),
            "warm_median_s": float(np.median(warm)) if warm else None,
            "cold_median_s": float(np.median(cold)) if cold else None,
            "retried_cells": sum(1 for r in recs if r.attempt > 1),
            "warm_not_converged": sum(1 for r in recs if r.cold_retry),
        }

    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario.to_json_dict(), "spec": self.spec.model_dump(mode="json"),
                "cells": [r.to_dict() for r in self.ordered()], "wall_s": self.wall_s,
                "cancelled": self.cancelled, "executor": self.executor, "info": self.info}

    @staticmethod
    def load(folder: str | Path) -> SweepResult:
        """A sweep written by :meth:`write` (its ``sweep.json``)."""
        return SweepResult.from_dict(json.loads((Path(folder) / "sweep.json").read_text(encoding="utf-8")))

    @staticmethod
    def from_dict(d: dict[str, Any]) -> SweepResult:
        cells = [CellRecord.from_dict(c) for c in d["cells"]]
        return SweepResult(parse_scenario(d["scenario"]), SweepSpec.model_validate(d["spec"]),
                           {c.index: c for c in cells}, d.get("wall_s", 0.0), d.get("cancelled", False),
                           d.get("executor", ""), d.get("info", {}))

    # ---------------------------------------------------------------- output

    def table_columns(self) -> dict[str, list[Any]]:
        """The table: one row per planned cell, columns named in words (see the README)."""
        ids = [o.id for o in self.scenario.obstacles]
        cols: dict[str, list[Any]] = {}

        def put(name: str, v: Any) -> None:
            cols.setdefault(name, []).append(v)

        for r in self.ordered():
            for k, (axis, i, v) in enumerate(zip(self.spec.axes, r.index, r.values, strict=True)):
                put(f"i{k}", i)
                put(axis.path, v)
            for name in ("status", "J1_star", "J1", "J2", "epsilon_abs", "manoeuvre", "braking", "dominant"):
                put(name, getattr(r, name))
            put("dominant_share", r.shares.get(r.dominant, 0.0))
            put("contact", ",".join(r.contact))
            put("sides", json.dumps(r.sides, sort_keys=True))
            for oid in ids:
                put(f"share.{oid}", r.shares.get(oid, 0.0))
                put(f"peak_cs.{oid}", r.peak_cs.get(oid, 0.0))
                put(f"clearance.{oid}", r.clearance.get(oid, math.nan))
            for name in ("warm", "cold_retry", "problem", "seconds", "build_s", "iterations", "attempt", "worker"):
                put(name, getattr(r, name))
            put("checks_ok", r.ok)
            put("problems", "; ".join(r.problems))
            put("message", r.message)
        return cols

    def write(self, out: str | Path, figures: bool = True) -> list[Path]:
        """Write ``cells.parquet``, ``cells.csv``, ``paths.json``, ``sweep.json`` (everything, for
        :meth:`load`) and the PNG maps."""
        import pyarrow as pa
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        table = pa.table(self.table_columns()) if self.cells else pa.table({})
        meta = {"csplan.sweep": json.dumps({"spec": self.spec.model_dump(mode="json"), "scenario": self.scenario.name,
                                            "summary": self.summary()})}
        table = table.replace_schema_metadata(meta)
        written = [out / "cells.parquet", out / "cells.csv", out / "paths.json", out / "sweep.json"]
        pq.write_table(table, written[0])
        pacsv.write_csv(table, written[1])
        paths = {"axes": [a.path for a in self.spec.axes], "t": self.ordered()[0].path_t if self.cells else [],
                 "cells": [{"index": list(r.index), "values": list(r.values), "x": r.path_x, "y": r.path_y}
                           for r in self.ordered()]}
        written[2].write_text(json.dumps(paths) + "\n", encoding="utf-8")
        written[3].write_text(json.dumps({**self.to_dict(), "summary": self.summary()}) + "\n", encoding="utf-8")
        if figures and self.cells:
            from planner.io.sweep_figures import write_sweep_figures

            written += write_sweep_figures(self, out)
        return written


def paper_marks(scenario: Scenario, axis: Axis) -> list[tuple[float, str]]:
    """Reference values of an axis to mark on the maps: the paper's settings and conditions.

    ``severity_table.<kind>``: Table 1's setting 1 and setting 2 values of that kind;
    ``obstacles.<id>.severity`` of a pedestrian: case study 2's condition 1 (every pedestrian 40)
    and condition 2 (a child, 200); any axis: the scenario's own value.
    """
    t = parse_axis_path(axis.path, scenario)
    marks: list[tuple[float, str]] = []
    if t.kind == "kind_severity":
        s1, s2 = SEVERITY_PRESETS["setting_1"][t.name], SEVERITY_PRESETS["setting_2"][t.name]
        marks = [(s1, "settings 1 and 2")] if s1 == s2 else [(s1, "setting 1"), (s2, "setting 2")]
    elif t.kind == "obstacle_severity" and scenario.obstacle(t.name).kind == ObstacleKind.PEDESTRIAN:
        marks = [(SEVERITY_PRESETS["setting_1"]["pedestrian"], "condition 1"), (200.0, "condition 2 (child)")]
    elif t.kind == "epsilon":
        marks = [(scenario.epsilon, "scenario's ε")]
    elif t.kind == "ego_speed":
        marks = [(scenario.ego.speed, "scenario's speed")]
    elif t.kind == "obstacle_position":
        marks = [(scenario.obstacle(t.name).position[t.coord], "scenario's position")]
    return marks


def paper_points(scenario: Scenario, spec: SweepSpec) -> list[tuple[float, float, str]]:
    """The paper's cases on a two-axis map, as (value of axis 0, value of axis 1, label).

    For the pedestrians' C x one pedestrian's C (case study 2): setting 1 condition 1 (40, 40),
    setting 1 condition 2 (40, 200: the child) and setting 2 (200, 200: every pedestrian, the
    child too).  Otherwise every pair of the axes' :func:`paper_marks`.
    """
    a0, a1 = spec.axes
    t0, t1 = parse_axis_path(a0.path, scenario), parse_axis_path(a1.path, scenario)
    pairs = [(a0, t0, a1, t1, False), (a1, t1, a0, t0, True)]
    for _, ta, _, tb, swapped in pairs:
        if (ta.kind == "kind_severity" and ta.name == "pedestrian" and tb.kind == "obstacle_severity"
                and scenario.obstacle(tb.name).kind == ObstacleKind.PEDESTRIAN):
            p1, p2 = SEVERITY_PRESETS["setting_1"]["pedestrian"], SEVERITY_PRESETS["setting_2"]["pedestrian"]
            pts = [(p1, p1, "setting 1 · condition 1"), (p1, 200.0, "setting 1 · condition 2 (child)"),
                   (p2, p2, "setting 2")]
            return [(b, a, lab) for a, b, lab in pts] if swapped else pts
    return [(a, b, f"{la} · {lb}") for a, la in paper_marks(scenario, a0) for b, lb in paper_marks(scenario, a1)]


ProgressFn = Callable[[Progress, CellRecord | None], None]


def run_sweep(
    scenario: Scenario,
    spec: SweepSpec | dict[str, Any],
    executor: Any | None = None,
    options: PlannerOptions | None = None,
    progress: ProgressFn | None = None,
    cancel: Any | None = None,
    block_size: int | None = None,
    skip: dict[tuple[int, ...], CellRecord] | None = None,
) -> SweepResult:
    """Plan every cell of the sweep on ``executor`` (default: a local process pool) and collect them.

    ``progress(p, record)`` is called once per finished cell (and with ``record=None`` when a
    block is retried); ``cancel`` is a :class:`planner.studies.executor.CancelToken` (or anything with
    ``is_set()``); ``skip``: cells already planned (a resumed sweep), not planned again.
    """
    from planner.studies.executor import CancelToken, LocalExecutor

    spec = validate_sweep(scenario, spec)
    own = executor is None
    ex = executor if executor is not None else LocalExecutor()
    token = cancel if cancel is not None else CancelToken()
    cells: dict[tuple[int, ...], CellRecord] = dict(skip or {})
    size = block_size or default_block_size(spec.n_cells, getattr(ex, "workers", 1))
    blocks = []
    for b in make_blocks(spec.shape, size):
        rest = tuple(c for c in b.cells if c not in cells)
        if rest:
            blocks.append(Block(b.id, rest))
    t0 = time.perf_counter()
    retried = 0

    def on_cell(rec: CellRecord | None) -> None:
        nonlocal retried
        if rec is None:
            retried += 1
        else:
            cells[rec.index] = rec
        if progress is not None:
            failed = sum(1 for r in cells.values() if r.status == "failed" or r.problems)
            progress(Progress(len(cells), spec.n_cells, failed, time.perf_counter() - t0, retried), rec)

    try:
        ex.run(scenario, spec, blocks, planner_options(options), on_cell, token)
    finally:
        if own:
            ex.close()
    return SweepResult(scenario, spec, cells, time.perf_counter() - t0, bool(token.is_set()), getattr(ex, "name", ""),
                       {"block_size": size, "blocks": len(blocks), "retried_blocks": retried})
