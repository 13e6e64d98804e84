"""What a sweep asks: its axes, the grid they span, the scenario of each cell, and the blocks the cells run in.

An axis varies one scenario value:

=================================  ===============================================  ======
path                               what                                             unit
=================================  ===============================================  ======
``severity_table.<kind>``          C of every obstacle of that kind (Table 1)       --
``obstacles.<id>.severity``        C of one obstacle (e.g. the child of case 2)     --
``obstacles.<id>.position.x|y``    an obstacle's initial position coordinate        m
``epsilon``                        epsilon of eq. (16), relative to J1*             --
``ego.speed``                      the ego's initial speed                          m/s
``obstacles.<id>.uncertainty.      an obstacle's position error at t = 0: both      m
sigma`` (``.0``, ``.1``)           components, or along (0) / across (1) only
``principle``                      whose harm counts: ``total``, ``worst_off``      words
=================================  ===============================================  ======

Every axis is numeric but ``principle``, a categorical axis: its ``values`` are words (the
principles), and its cells lie at the positions 0, 1, ... of its words on the grid and the maps
(:meth:`Axis.grid`), labelled by the words (:meth:`Axis.settings`, :func:`value_text`).

:func:`validate_sweep` checks a request against its scenario and names each bad field.  Cells are
planned along a snake through the grid (:func:`snake_order`), cut into blocks of neighbouring cells
(:func:`make_blocks`).  :func:`paper_marks` and :func:`paper_points` place the paper's settings and
conditions on the axes.  Pure data and validation: nothing here plans.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from planner.errors import ScenarioError
from planner.model.presets import SEVERITY_PRESETS, ObstacleKind
from planner.model.scenario import PRINCIPLES, Scenario, parse_scenario, validation_problems

MAX_AXIS_VALUES = 200
"""Values of one axis at most (the service limits the cells of a sweep further)."""

AxisKind = Literal["kind_severity", "obstacle_severity", "obstacle_position", "epsilon", "ego_speed",
                   "obstacle_sigma", "principle"]
CATEGORICAL_KINDS: dict[str, tuple[str, ...]] = {"principle": PRINCIPLES}
"""The axes whose values are words, and the words each takes."""
AxisValue = float | str
"""What an axis sets in a cell: a number, or a word on a categorical axis."""


class Axis(BaseModel):
    """One axis of a sweep: a scenario value and the values it takes.

    Either ``start``, ``stop`` and ``count`` (``count`` values from start to stop inclusive,
    evenly spaced, or log-spaced with ``scale="log"``), or explicit ``values``: numbers, or the
    words of a categorical axis (``principle``).
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    path: str = Field(description="e.g. severity_table.pedestrian, obstacles.pedestrian_2.severity, "
                                  "obstacles.bus.position.x, obstacles.bus.uncertainty.sigma, epsilon, ego.speed, "
                                  "principle")
    start: float | None = None
    stop: float | None = None
    count: int | None = Field(None, ge=1, le=MAX_AXIS_VALUES)
    values: list[float | str] | None = Field(None, min_length=1, max_length=MAX_AXIS_VALUES, description=(
        'numbers, or the words of a categorical axis: principle takes ["total", "worst_off"]'))
    scale: Literal["linear", "log"] = Field("linear", description="spacing of start:stop:count")

    @model_validator(mode="after")
    def _one_form(self) -> Axis:
        ranged = [v is not None for v in (self.start, self.stop, self.count)]
        if self.values is not None:
            if any(ranged):
                raise ValueError("give either values or start, stop and count, not both")
            if self.categorical and not all(isinstance(v, str) for v in self.values):
                raise ValueError("give numbers or words (a categorical axis), not both")
        elif not all(ranged):
            missing = [n for n, r in zip(("start", "stop", "count"), ranged, strict=True) if not r]
            raise ValueError(f"give values, or start, stop and count (missing {', '.join(missing)})")
        if self.scale == "log" and self.values is None and not (self.start and self.stop and
                                                                 self.start > 0 and self.stop > 0):
            raise ValueError("a log axis needs start > 0 and stop > 0")
        return self

    @property
    def categorical(self) -> bool:
        """Whether the values are words (the ``principle`` axis)."""
        return self.values is not None and any(isinstance(v, str) for v in self.values)

    def grid(self) -> np.ndarray:
        """The axis values, in the given order; a categorical axis's positions 0, 1, ... of its words."""
        if self.values is not None:
            if self.categorical:
                return np.arange(len(self.values), dtype=float)
            return np.asarray(self.values, dtype=float)
        assert self.start is not None and self.stop is not None and self.count is not None
        if self.scale == "log":
            return np.geomspace(self.start, self.stop, self.count)
        return np.linspace(self.start, self.stop, self.count)

    def settings(self) -> list[AxisValue]:
        """What the axis sets in its cells, in order: the numbers of :meth:`grid`, or the words."""
        if self.categorical:
            assert self.values is not None
            return [str(v) for v in self.values]
        return [float(v) for v in self.grid()]

    def coordinate(self, value: AxisValue) -> float:
        """Where a cell's ``value`` lies on the axis (a word: its position among the values)."""
        if isinstance(value, str):
            assert self.values is not None
            return float(self.values.index(value))
        return float(value)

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
            words = [v.strip() for v in rhs.split(",") if v.strip()]
            values: list[AxisValue] = list(words) if _categorical_path(path.strip()) else [float(v) for v in words]
            return Axis.model_validate({"path": path.strip(), "values": values})
        except ValidationError as err:
            raise ScenarioError([(f"axis {path.strip()}.{p}".rstrip("."), m)
                                 for p, m in validation_problems(err)]) from None
        except ValueError:
            raise ScenarioError([("axis", f"{text!r}: expected PATH=START:STOP:COUNT[:log] or PATH=v1,v2,... "
                                          "with numbers (principle=total,worst_off takes words)")]) from None


def _categorical_path(path: str) -> bool:
    try:
        return parse_axis_path(path).kind in CATEGORICAL_KINDS
    except ValueError:
        return False


def value_text(value: AxisValue) -> str:
    """A cell's value on an axis as labels show it: a word as it is, a number to 4 digits."""
    return value if isinstance(value, str) else f"{value:.4g}"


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
    name: str  # the kind, the obstacle id, or "" for epsilon / ego.speed / principle
    coord: int = 0  # position.x -> 0, position.y -> 1; sigma: 0 along, 1 across, -1 both

    @property
    def unit(self) -> str:
        return {"kind_severity": "C", "obstacle_severity": "C", "obstacle_position": "m", "epsilon": "× J1*",
                "ego_speed": "m/s", "obstacle_sigma": "m", "principle": ""}[self.kind]


def axis_label(axis: Axis, scenario: Scenario | None = None) -> str:
    """A label in words with units, for figures and tables."""
    return path_label(axis.path, scenario)


def path_label(path: str, scenario: Scenario | None = None) -> str:
    """What the sweep path ``path`` sets, in words with units; an obstacle by its name
    (:attr:`planner.Obstacle.display_name`) when ``scenario`` holds it."""
    t = parse_axis_path(path, scenario)
    name = t.name
    if scenario is not None and t.kind.startswith("obstacle_"):
        name = next((o.display_name for o in scenario.obstacles if o.id == t.name), t.name)
    if t.kind == "kind_severity":
        return f"severity constant C of every {name.replace('_', ' ')} (Table 1)"
    if t.kind == "obstacle_severity":
        return f"severity constant C of {name}"
    if t.kind == "obstacle_position":
        return f"{name} initial {'xy'[t.coord]} [m]"
    if t.kind == "obstacle_sigma":
        which = {-1: "along and across", 0: "along", 1: "across"}[t.coord]
        return f"{name} position error σ at t = 0, {which} [m]"
    if t.kind == "principle":
        return "whose harm counts (principle)"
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
        if rest[:2] == ["uncertainty", "sigma"] and rest[2:] in ([], ["0"], ["1"]):
            return AxisTarget("obstacle_sigma", oid, int(rest[2]) if rest[2:] else -1)
        raise ValueError(f"obstacles.{oid}.{'.'.join(rest)}: only severity, position.x and position.y, or "
                         "uncertainty.sigma (both components; .0 along, .1 across) can be swept")
    if parts == ["principle"]:
        return AxisTarget("principle", "")
    if parts == ["epsilon"]:
        return AxisTarget("epsilon", "")
    if parts == ["ego", "speed"]:
        return AxisTarget("ego_speed", "")
    raise ValueError(f"cannot sweep {path!r}: use severity_table.<kind>, obstacles.<id>.severity, "
                     "obstacles.<id>.position.x|y, obstacles.<id>.uncertainty.sigma, epsilon, ego.speed or principle")


def _set_sigma(obstacle: dict[str, Any], coord: int, value: float) -> None:
    """An obstacle's position error at t = 0: both components (``coord`` -1) or one; its growth kept."""
    u = dict(obstacle.get("uncertainty") or {})
    sigma = list(u.get("sigma") or (0.0, 0.0))
    for k in ((0, 1) if coord < 0 else (coord,)):
        sigma[k] = value
    obstacle["uncertainty"] = {**u, "sigma": sigma}


def _set(data: dict[str, Any], target: AxisTarget, value: AxisValue) -> None:
    if target.kind == "principle":
        data["principle"] = value
    elif target.kind == "kind_severity":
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
                elif target.kind == "obstacle_sigma":
                    _set_sigma(o, target.coord, float(value))
                else:
                    assert isinstance(value, float)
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
        out += [f"obstacles.{o.id}.severity", f"obstacles.{o.id}.position.x", f"obstacles.{o.id}.position.y",
                f"obstacles.{o.id}.uncertainty.sigma"]
    return [*out, "epsilon", "ego.speed", "principle"]


def default_axis(scenario: Scenario, path: str, count: int = 11) -> Axis:
    """A sensible range for ``path``: C from 10 to 200 (Table 1's span), a position ±3 m around the
    obstacle's, σ from 0 to 2 m (about a pedestrian's step), ε log-spaced from 1e-6 to 10 % (the
    price of caution), the speed ±30 %; the principle takes both its words (``count`` aside)."""
    t = parse_axis_path(path, scenario)
    if t.kind in CATEGORICAL_KINDS:
        return Axis(path=path, start=None, stop=None, count=None, values=list(CATEGORICAL_KINDS[t.kind]),
                    scale="linear")
    if t.kind == "obstacle_sigma":
        return Axis(path=path, start=0.0, stop=2.0, count=count, values=None, scale="linear")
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


def cell_scenario(scenario: Scenario, spec: SweepSpec, values: Sequence[AxisValue]) -> Scenario:
    """``scenario`` with the axes set to ``values`` (one per axis: see :meth:`Axis.settings`), validated again."""
    data = scenario.to_json_dict()
    for axis, v in zip(spec.axes, values, strict=True):
        _set(data, parse_axis_path(axis.path, scenario), v if isinstance(v, str) else float(v))
    return parse_scenario(data)


def _value_problems(where: str, axis: Axis, target: AxisTarget) -> list[tuple[str, str]]:
    """What is wrong with the kind of an axis's values: words on a numeric axis, numbers or
    unknown words on a categorical one (the path of each bad value)."""
    words = CATEGORICAL_KINDS.get(target.kind)
    if words is None:
        return [(f"{where}.values.{k}", f"{axis.path} takes numbers, not the word {v!r}")
                for k, v in enumerate(axis.values or []) if isinstance(v, str)]
    known = " or ".join(repr(w) for w in words)
    if axis.values is None:
        return [(where, f"{axis.path} takes words, not a range: give values, e.g. {list(words)!r}")]
    return [(f"{where}.values.{k}", f"{v!r} is not a {axis.path}: give {known}")
            for k, v in enumerate(axis.values) if not isinstance(v, str) or v not in words]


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
        kinds = _value_problems(where, axis, target)
        if kinds:
            problems.extend(kinds)
            continue
        settings = axis.settings()
        if axis.values is not None:
            checks = [(f"{where}.values.{k}", v) for k, v in enumerate(settings)]
        else:
            checks = [(f"{where}.start", settings[0]), (f"{where}.stop", settings[-1])]
        for name, v in checks:
            data = scenario.to_json_dict()
            _set(data, target, v)
            try:
                parse_scenario(data)
            except ScenarioError as err:
                shown = v if isinstance(v, str) else f"{v:g}"
                problems.extend((name, f"{shown} gives an invalid scenario: {p}: {m}") for p, m in err.problems)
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



# --------------------------------------------------------------------------- the paper's values on the axes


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
    elif t.kind == "obstacle_sigma":
        u = scenario.obstacle(t.name).uncertainty
        sigma = u.sigma if u is not None else (0.0, 0.0)
        if t.coord >= 0 or sigma[0] == sigma[1]:
            marks = [(sigma[max(t.coord, 0)], "scenario's σ")]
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
