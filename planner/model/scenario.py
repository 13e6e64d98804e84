"""The scenario model: the JSON file format, the REST body and the planner's input in one.

SI units throughout (m, s, m/s, m/s^2), angles in rad, headings counter-clockwise from +x.
Validation errors name the field path and the rule broken (:class:`planner.errors.ScenarioError`).
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, Literal, Self, Union, get_args, get_origin

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    WithJsonSchema,
    field_validator,
    model_validator,
)

from planner.errors import ScenarioError
from planner.model.presets import SEVERITY_PRESETS, ObstacleKind

SCHEMA_VERSION: Literal[1] = 1

Coord = Annotated[float, Field(ge=-1.0e5, le=1.0e5, description="[m]")]
Angle = Annotated[float, Field(ge=-100.0, le=100.0, description="[rad]")]
# 1 cm at least: below it a shape is no obstacle for a vehicle, and below about 1e-154 m the
# squared distance of eq. (1) in its normalised coordinates underflows (the severity is then NaN);
# the CommonRoad import grows shapes to 5 cm (planner.io.commonroad._vocabulary.MIN_SIZE)
MIN_SIZE = 0.01
Size = Annotated[float, Field(ge=MIN_SIZE, le=200.0, description="[m]")]
MAX_SPEED = 70.0
"""Largest speed [m/s] of the ego and of an obstacle's constant motion."""
Speed = Annotated[float, Field(ge=0.0, le=MAX_SPEED, description="[m/s]")]
Point = tuple[Coord, Coord]
Time = Annotated[float, Field(ge=-1000.0, le=1000.0, description="[s]")]

MIN_STEERING_LAG = 0.01
"""Shortest steering lag Delta T of eq. (11) [s]: a real steering actuator is slower than 10 ms."""
LAG_STEPS = 2.5
"""A control interval may be at most this many steering lags long: RK4 on eq. (11) with one
sub-step per interval is stable only for dt / Delta T < 2.78."""
MIN_FUZZINESS = 1e-3
"""Smallest d of eq. (1): (e/d)^4 overflows for a subnormal d, and below this the shape is a step."""
MIN_DURATION = 0.1
"""Shortest planning horizon [s]: with 400 intervals still 0.25 ms each; a subnormal horizon would make
the planner's cost scale (proportional to dt) zero and its divisions by dt overflow."""
MIN_TRAJECTORY_DT = 1e-3
"""Shortest time between two poses of an obstacle trajectory [s]."""
MAX_TRAJECTORY_SPEED = 70.0
"""Fastest motion a trajectory may imply between two poses [m/s] (the obstacle speed bound)."""
LABEL_PATTERN = r"^[\w][\w .,'()+/#:-]{0,59}$"
"""An obstacle's name for people ("child", "father with pram", "car 35"): letters in any script,
digits, spaces and plain punctuation, 1 to 60 characters, starting with a letter or digit; no
markup characters (``< > & [ ] *``, backquotes, ``$``), so a label reads the same everywhere."""
LABEL_RULE = ("a label is 1 to 60 letters, digits, spaces and the marks . , ' ( ) + / # : - _, "
              "starting with a letter or digit")
"""What :data:`LABEL_PATTERN` allows, in words (the message for a label that breaks it)."""


def _bool_in(v: Any, path: str = "") -> str | None:
    """The path of a boolean inside ``v`` (a number field given ``true``), or None."""
    if isinstance(v, bool):
        return path
    if isinstance(v, (list, tuple)):
        for i, item in enumerate(v):
            found = _bool_in(item, f"{path}.{i}" if path else str(i))
            if found is not None:
                return found
    return None


def no_booleans(v: Any) -> Any:
    """``v``, unless it is (or holds) a boolean: ``true`` is never taken as the number 1."""
    where = _bool_in(v)
    if where is not None:
        raise ValueError(f"must be a number, not a boolean{f' (item {where})' if where else ''}")
    return v


def _numeric(tp: Any) -> bool:
    return tp in (float, int)


def _string_for_number(tp: Any, v: Any, path: str = "") -> str | None:
    """The path of a string inside ``v`` where the annotation ``tp`` wants a number, or None.

    pydantic's lax mode reads ``"10"`` as the number 10; the published schema says ``number``."""
    while get_origin(tp) is Annotated:
        tp = get_args(tp)[0]
    origin, args = get_origin(tp), get_args(tp)
    if _numeric(tp):
        return path if isinstance(v, str) else None
    if origin in (Union, UnionType):
        members = [a for a in args if a is not type(None)]
        bare = [get_args(a)[0] if get_origin(a) is Annotated else a for a in members]
        if isinstance(v, str):
            return path if bare and all(_numeric(a) for a in bare) else None
        for a, b in zip(members, bare, strict=True):
            kind = get_origin(b)
            if (kind in (list, tuple) and isinstance(v, (list, tuple))) or (kind is dict and isinstance(v, dict)):
                return _string_for_number(a, v, path)
        return None

    def sub(i: object) -> str:
        return f"{path}.{i}" if path else str(i)

    if origin is tuple and isinstance(v, (list, tuple)):
        items = [args[0]] * len(v) if len(args) == 2 and args[1] is Ellipsis else list(args)
        for i, (a, item) in enumerate(zip(items, v, strict=False)):
            if (found := _string_for_number(a, item, sub(i))) is not None:
                return found
    elif origin is list and isinstance(v, (list, tuple)) and args:
        for i, item in enumerate(v):
            if (found := _string_for_number(args[0], item, sub(i))) is not None:
                return found
    elif origin is dict and isinstance(v, dict) and len(args) == 2:
        for k, item in v.items():
            if (found := _string_for_number(args[1], item, sub(k))) is not None:
                return found
    return None


def json_numbers(cls: type[BaseModel], v: Any, info: ValidationInfo) -> Any:
    """``v`` if its numbers are JSON numbers: never a boolean (``true`` is not 1) and never a
    string where the field wants a number (``"10"`` is not 10), as the published schema says.

    The scenario model and the service's request bodies validate every field with it."""
    no_booleans(v)
    field = cls.model_fields.get(info.field_name or "")
    if field is not None:
        where = _string_for_number(field.annotation, v)
        if where is not None:
            raise ValueError(f"must be a number, not a string{f' (item {where})' if where else ''}")
    return v


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_default=True)

    _json_numbers = field_validator("*", mode="before")(json_numbers)


class Horizon(_Model):
    """Planning horizon: ``steps`` uniform intervals over ``duration``; controls are constant on each."""

    duration: float = Field(3.0, ge=MIN_DURATION, le=15.0, description="t_f - t_0 [s]")
    steps: int = Field(30, ge=2, le=400, description="number of control intervals N")

    @property
    def dt(self) -> float:
        return self.duration / self.steps


class Ego(_Model):
    """The automated vehicle: initial state (eq. 14), geometry and bounds (eq. 13).

    Rules across fields (checked on every input; JSON Schema cannot state them): ``accel_limits``
    is ``[min, max]`` with min <= max, ``steering_limits`` with min < max, the initial ``steering``
    lies within ``steering_limits``, and ``wheelbase`` <= ``length``.
    """

    position: Point = Field(description="rear-axle midpoint [m]")
    heading: Angle = 0.0
    speed: Speed = 10.0
    steering: float = Field(0.0, ge=-1.2, le=1.2, description="initial front-wheel angle delta_0 [rad]")
    length: Size = 4.5
    width: Size = 1.8
    wheelbase: Annotated[float, Field(gt=0.5, le=20.0, description="L [m]")] = 2.7
    steering_lag: Annotated[float, Field(ge=MIN_STEERING_LAG, le=2.0, description="Delta T of eq. (11) [s]")] = 0.2
    accel_limits: tuple[float, float] = Field((-1.0, 1.0), description="[a_min, a_max] [m/s^2]")
    steering_limits: tuple[float, float] = Field(
        (-0.55, 0.55), description="[delta_min, delta_max] of the steering command [rad]"
    )
    lateral_accel_limit: float | None = Field(
        8.0,
        gt=0.0,
        le=30.0,
        description="tyre-friction bound on |v^2 tan(delta) / L| [m/s^2]; null = the paper's model without it",
    )
    footprint: Literal["point", "discs"] = Field(
        "discs", description="'point': severity at the rear-axle point (the paper); 'discs': covering discs"
    )
    footprint_discs: int = Field(3, ge=1, le=8, description="number of covering discs K")

    @field_validator("accel_limits")
    @classmethod
    def _accel(cls, v: tuple[float, float]) -> tuple[float, float]:
        lo, hi = v
        if not (-15.0 <= lo <= hi <= 15.0):
            raise ValueError("must be [min, max] with -15 <= min <= max <= 15 m/s^2")
        return v

    @field_validator("steering_limits")
    @classmethod
    def _steer(cls, v: tuple[float, float]) -> tuple[float, float]:
        lo, hi = v
        if not (-1.2 <= lo < hi <= 1.2):
            raise ValueError("must be [min, max] with -1.2 <= min < max <= 1.2 rad")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        lo, hi = self.steering_limits
        if not lo <= self.steering <= hi:
            raise ValueError(f"steering {self.steering} lies outside steering_limits [{lo}, {hi}]")
        if self.wheelbase > self.length:
            raise ValueError(f"wheelbase {self.wheelbase} m exceeds the body length {self.length} m")
        return self


# Default shape and size per kind, for obstacles given without them.
KIND_DEFAULTS: dict[ObstacleKind, tuple[str, float, float]] = {
    ObstacleKind.PEDESTRIAN: ("circle", 0.6, 0.6),
    ObstacleKind.BICYCLE: ("rectangle", 1.8, 0.6),
    ObstacleKind.CAR: ("rectangle", 4.5, 1.8),
    ObstacleKind.BUS: ("rectangle", 12.0, 2.5),
    ObstacleKind.TRUCK: ("rectangle", 10.0, 2.5),
    ObstacleKind.BUS_STATION: ("rectangle", 4.0, 1.5),
    ObstacleKind.BUILDING: ("rectangle", 10.0, 10.0),
    ObstacleKind.TREE: ("circle", 0.8, 0.8),
    ObstacleKind.UNKNOWN: ("circle", 1.0, 1.0),
}


MAX_SIGMA = 20.0
"""Largest standard deviation [m] and growth [m/s] of an obstacle's position error."""
Sigma = Annotated[float, Field(ge=0.0, le=MAX_SIGMA)]


class Uncertainty(_Model):
    """A Gaussian error of an obstacle's position in its own frame (along, across its heading),
    growing with time as a prediction does: ``sigma(t) = sigma + growth * t``.

    The planner minimises the expected severity under it (:mod:`planner.formulation.uncertainty`);
    zero everywhere (the default) is the paper's certain obstacle.
    """

    sigma: tuple[Sigma, Sigma] = Field(
        (0.0, 0.0), description="[along, across] standard deviation of the position at t = 0 [m]")
    growth: tuple[Sigma, Sigma] = Field(
        (0.0, 0.0), description="[along, across] growth of the standard deviation per second [m/s]")

    @property
    def certain(self) -> bool:
        """Whether the error is zero at every time (the obstacle is where its motion says)."""
        return not any(self.sigma) and not any(self.growth)

    def sigma_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(along, across) standard deviations [m] at times ``t`` [s] (t < 0 counts as 0)."""
        t = np.maximum(np.asarray(t, dtype=float), 0.0)
        return self.sigma[0] + self.growth[0] * t, self.sigma[1] + self.growth[1] * t


class Obstacle(_Model):
    """An object the ego may hit, with its shape function (eqs. 1–4) and motion (eq. 5).

    Motion: constant ``speed`` along ``heading`` from ``position`` (the paper), or a
    ``trajectory`` of timed poses ``[t, x, y, heading]`` interpolated linearly; before its first
    and after its last time the obstacle rests at the end pose.

    Rules across fields (checked on every input): a ``circle`` has ``length`` == ``width`` (its
    diameter), and ``speed`` is 0 when a ``trajectory`` is given (the schema states this one).
    """

    # the published schema says what _consistent checks of speed and trajectory
    model_config = ConfigDict(json_schema_extra={
        "if": {"required": ["trajectory"], "properties": {"trajectory": {"type": "array"}}},
        "then": {"properties": {"speed": {"const": 0}}},
    })

    id: str = Field(pattern=r"^[A-Za-z0-9_.\-]{1,64}$")
    label: str | None = Field(
        None, pattern=LABEL_PATTERN,
        description="a name for people (\"child\", \"father with pram\"), shown in the designer and its "
        "tables instead of the id; null: the id")
    kind: ObstacleKind
    shape: Literal["circle", "ellipse", "rectangle"]
    position: Point
    heading: Angle = 0.0
    speed: Speed = 0.0
    trajectory: list[tuple[Time, Coord, Coord, Angle]] | None = Field(
        None, min_length=2, max_length=2000,
        description=(f"[[t, x, y, heading], ...] with t [s] increasing, at least {MIN_TRAJECTORY_DT:g} s apart, "
                     f"at most {MAX_TRAJECTORY_SPEED:g} m/s between two poses"),
    )
    length: Size = Field(description="full extent along the heading [m]")
    width: Size = Field(description="full extent across the heading [m]")
    fuzziness: float = Field(0.5, ge=MIN_FUZZINESS, le=10.0, description="d of eq. (1), dimensionless")
    severity: float | None = Field(
        None, ge=0.0, le=10000.0, description="severity constant C overriding the table (e.g. a child at 200)"
    )
    uncertainty: Uncertainty | None = Field(
        None, description="a Gaussian error of the position, growing with time; null: the position is certain")
    source_type: str | None = Field(
        None, max_length=64,
        description="the object's type in the file it was imported from (e.g. CommonRoad 'motorcycle'), "
        "kept for the export",
    )

    @property
    def display_name(self) -> str:
        """The obstacle's name for people: its ``label``, or its id."""
        return self.label or self.id

    @model_validator(mode="before")
    @classmethod
    def _defaults_from_kind(cls, data: Any) -> Any:
        kind = data.get("kind") if isinstance(data, dict) else None
        if isinstance(kind, str) and kind in {k.value for k in ObstacleKind}:
            shape, length, width = KIND_DEFAULTS[ObstacleKind(data["kind"])]
            data = dict(data)
            data.setdefault("shape", shape)
            data.setdefault("length", length)
            data.setdefault("width", width if data["shape"] != "circle" else data["length"])
            traj = data.get("trajectory")
            if (traj and "position" not in data and isinstance(traj, list)
                    and isinstance(traj[0], (list, tuple)) and len(traj[0]) == 4):
                data["position"] = traj[0][1:3]
                data.setdefault("heading", traj[0][3])
        return data

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if self.shape == "circle" and not math.isclose(self.length, self.width, rel_tol=1e-9):
            raise ValueError(f"a circle needs length == width (its diameter); got {self.length} and {self.width}")
        if self.trajectory is not None:
            if self.speed != 0.0:
                raise ValueError("give either speed or trajectory, not both (the speed comes from the trajectory)")
            times = [p[0] for p in self.trajectory]
            if any(not math.isfinite(t) for t in times) or any(b <= a for a, b in itertools.pairwise(times)):
                raise ValueError("trajectory times must be finite and strictly increasing")
            for i, (p, q) in enumerate(itertools.pairwise(self.trajectory)):
                dt = q[0] - p[0]
                if dt < MIN_TRAJECTORY_DT:
                    raise ValueError(f"trajectory times {i} and {i + 1} are {dt:.3g} s apart; "
                                     f"at least {MIN_TRAJECTORY_DT:g} s")
                speed = math.hypot(q[1] - p[1], q[2] - p[2]) / dt
                if speed > MAX_TRAJECTORY_SPEED:
                    raise ValueError(f"trajectory poses {i} and {i + 1} imply {speed:.3g} m/s; "
                                     f"at most {MAX_TRAJECTORY_SPEED:g} m/s")
        return self

    @property
    def semi_axes(self) -> tuple[float, float]:
        """(a, b) of eqs. (2)/(4): half the length and half the width [m]."""
        return self.length / 2.0, self.width / 2.0

    def states(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Pose and velocity at times ``t`` [s]: arrays ``x, y, heading, vx, vy`` of t's shape."""
        t = np.asarray(t, dtype=float)
        if self.trajectory is None:
            c, s = math.cos(self.heading), math.sin(self.heading)
            vx, vy = self.speed * c, self.speed * s
            return (
                self.position[0] + vx * t,
                self.position[1] + vy * t,
                np.full_like(t, self.heading),
                np.full_like(t, vx),
                np.full_like(t, vy),
            )
        tr = np.asarray(self.trajectory, dtype=float)
        tt = tr[:, 0]
        heading = np.unwrap(tr[:, 3])
        x = np.interp(t, tt, tr[:, 1])
        y = np.interp(t, tt, tr[:, 2])
        h = np.interp(t, tt, heading)
        seg = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tt) - 2)
        dt = tt[seg + 1] - tt[seg]
        inside = (t >= tt[0]) & (t < tt[-1])
        vxs = np.where(inside, (tr[seg + 1, 1] - tr[seg, 1]) / dt, 0.0)
        vys = np.where(inside, (tr[seg + 1, 2] - tr[seg, 2]) / dt, 0.0)
        return np.asarray(x), np.asarray(y), np.asarray(h), vxs, vys


class MapArea(_Model):
    """A drawn ground area (road surface, sidewalk, crosswalk, grass) as a polygon."""

    kind: Literal["road", "sidewalk", "crosswalk", "grass", "parking"]
    polygon: list[Point] = Field(min_length=3, max_length=1000)


class LaneMarking(_Model):
    """A painted line along ``points``."""

    points: list[Point] = Field(min_length=2, max_length=1000)
    style: Literal["solid", "dashed"] = "dashed"


class Lane(_Model):
    """A lane by its centre line and width; ``direction`` +1 runs along the points, -1 against."""

    id: str = Field(pattern=r"^[A-Za-z0-9_.\-]{1,64}$")
    centerline: list[Point] = Field(min_length=2, max_length=1000)
    width: Size = 3.5
    direction: Literal[1, -1] = 1


class RoadMap(_Model):
    """Road layout used for drawing (the planner does not constrain the path to it)."""

    areas: list[MapArea] = Field(default_factory=list, max_length=500)
    lanes: list[Lane] = Field(default_factory=list, max_length=200)
    markings: list[LaneMarking] = Field(default_factory=list, max_length=500)
    road_edges: list[list[Point]] = Field(default_factory=list, max_length=200)


_KIND_C = {"type": "number", "minimum": 0.0, "maximum": 10000.0}
SEVERITY_TABLE_SCHEMA: dict[str, Any] = {
    "description": "severity constant C per kind: a preset name, {'preset': name, kind: C, ...}, or every kind",
    "anyOf": [
        {"type": "string", "enum": list(SEVERITY_PRESETS), "title": "Preset name"},
        {"type": "object", "title": "Preset with overrides",
         "properties": {"preset": {"type": "string", "enum": list(SEVERITY_PRESETS)},
                        **{k.value: _KIND_C for k in ObstacleKind}},
         "required": ["preset"], "additionalProperties": False},
        {"type": "object", "title": "Every kind",
         "properties": {k.value: _KIND_C for k in ObstacleKind},
         "required": [k.value for k in ObstacleKind], "additionalProperties": False},
    ],
}
"""What ``severity_table`` accepts, for the published schema (the validator below decides)."""
SeverityTable = Annotated[dict[ObstacleKind, Annotated[float, Field(ge=0.0, le=10000.0)]],
                          WithJsonSchema(SEVERITY_TABLE_SCHEMA, mode="validation")]
DrivableMode = Literal["none", "road", "road+sidewalk"]
Principle = Literal["total", "worst_off"]
PRINCIPLES: tuple[Principle, ...] = ("total", "worst_off")
"""Whose harm counts (:func:`planner.formulation.problem.principle_objective`): the sum of every
obstacle's term of eq. (12) (the paper), or the largest single term."""
DRIVABLE_KINDS: dict[str, frozenset[str]] = {
    "road": frozenset({"road", "crosswalk", "parking"}),
    "road+sidewalk": frozenset({"road", "crosswalk", "parking", "sidewalk"}),
}
"""Which ``map.areas`` kinds each ``drivable_area`` mode lets the ego body use."""


class ImportSource(_Model):
    """Where an imported scenario came from (``planner.io.commonroad``), so it can be exported back."""

    format: Literal["commonroad"] = "commonroad"
    file: str = Field("", max_length=500, description="file name it was imported from")
    benchmark_id: str = Field(max_length=200, description="the file's CommonRoad benchmark (scenario) id")
    planning_problem_id: int = Field(description="the planning problem the ego comes from")
    time_step_size: float = Field(gt=0.0, le=10.0, description="the file's time step [s]")
    initial_time_step: int = Field(0, ge=0, description="the file's time step that is t = 0 here")
    attribution: str = Field("", max_length=2000, description="author, affiliation and source from the file header")
    notes: list[str] = Field(default_factory=list, max_length=2000, description="what the import changed or dropped")


class Scenario(_Model):
    """A planning scenario (the file format, schema_version 1).

    Rules across fields (checked on every input; JSON Schema cannot state them): obstacle ids are
    unique, and ``ego.steering_lag`` >= ``horizon.duration / horizon.steps`` / 2.5 (eq. (11) must
    be integrable on the control grid); a ``drivable_area`` mode needs ``map.areas`` of its kinds.
    """

    schema_version: Literal[1] = SCHEMA_VERSION
    name: str = Field("untitled", max_length=200)
    description: str = Field("", max_length=20000)
    horizon: Horizon = Field(default_factory=Horizon)  # type: ignore[arg-type]
    ego: Ego
    severity_table: SeverityTable = Field(
        description="severity constant C per kind; a preset name, or {'preset': name, kind: C, ...}, fills it"
    )
    obstacles: list[Obstacle] = Field(default_factory=list, max_length=1000)
    epsilon: float = Field(0.01, ge=0.0, le=10.0, description="epsilon of eq. (16), relative to J1*")
    principle: Principle = Field(
        "total",
        description="whose harm counts: 'total' minimises the sum of every obstacle's severity J1 (eq. 12 of "
        "the paper); 'worst_off' minimises the largest single obstacle's term J1_i = C_i^2 int (V_r f_i)^2 dt, "
        "so that the one hurt most is hurt as little as possible (the total breaks ties)",
    )
    map: RoadMap = Field(default_factory=RoadMap)
    drivable_area: DrivableMode | list[Annotated[list[Point], Field(min_length=3, max_length=1000)]] = Field(
        "none",
        description="where the ego body must stay: 'none' (the paper: only obstacles count), 'road' (map areas "
        "road, crosswalk, parking; for CommonRoad files the lanelet network), 'road+sidewalk', or a list of polygons",
    )
    source: ImportSource | None = Field(None, description="set by an import (CommonRoad), kept for export")

    @field_validator("drivable_area")
    @classmethod
    def _drivable_has_areas(cls, v: Any, info: ValidationInfo) -> Any:
        road_map = info.data.get("map")
        if isinstance(v, str) and v != "none" and isinstance(road_map, RoadMap):
            kinds = DRIVABLE_KINDS[v]
            if not any(a.kind in kinds for a in road_map.areas):
                raise ValueError(f"{v!r} needs map.areas of kind {', '.join(sorted(kinds))}; the map has none")
        return v

    @field_validator("severity_table", mode="before")
    @classmethod
    def _expand_preset(cls, v: Any) -> Any:
        if isinstance(v, str):
            v = {"preset": v}
        if isinstance(v, dict) and "preset" in v:
            name = v["preset"]
            if not isinstance(name, str) or name not in SEVERITY_PRESETS:
                raise ValueError(f"unknown preset {name!r}; known: {', '.join(SEVERITY_PRESETS)}")
            v = {**SEVERITY_PRESETS[name], **{k: c for k, c in v.items() if k != "preset"}}
        if isinstance(v, dict):
            for k, c in v.items():
                if isinstance(c, bool):
                    raise ValueError(f"{k}: must be a number, not a boolean")
            missing = [k.value for k in ObstacleKind if k.value not in v and k not in v]
            if missing:
                raise ValueError(
                    f"missing kinds {', '.join(missing)}: give every kind "
                    "or start from a preset ({'preset': 'setting_1', ...})"
                )
        return v

    @model_validator(mode="after")
    def _lag_resolved(self) -> Self:
        """Eq. (11) must be integrable on the control grid (see :data:`LAG_STEPS`)."""
        dt = self.horizon.dt
        if dt > LAG_STEPS * self.ego.steering_lag:
            raise ValueError(
                f"ego.steering_lag: {self.ego.steering_lag:g} s is too short for control intervals of {dt:g} s "
                f"(horizon.duration / horizon.steps); at least dt / {LAG_STEPS:g} = {dt / LAG_STEPS:.3g} s, "
                "or use more steps")
        return self

    @model_validator(mode="after")
    def _unique_ids(self) -> Self:
        seen: set[str] = set()
        for i, o in enumerate(self.obstacles):
            if o.id in seen:
                raise ValueError(f"obstacles.{i}.id: duplicate id {o.id!r}")
            seen.add(o.id)
        return self

    def severity_value(self, obstacle: Obstacle) -> float:
        """C of eq. (6) for ``obstacle``: its own override, else the table's value for its kind."""
        return obstacle.severity if obstacle.severity is not None else self.severity_table[obstacle.kind]

    def obstacle(self, obstacle_id: str) -> Obstacle:
        for o in self.obstacles:
            if o.id == obstacle_id:
                return o
        raise KeyError(obstacle_id)

    def with_obstacle_moved(self, obstacle_id: str, dx: float, dy: float) -> Scenario:
        """A copy with obstacle ``obstacle_id`` (and its timed trajectory, if any) moved by
        ``(dx, dy)`` [m]: a drag in the designer."""
        out = self.model_copy(deep=True)
        o = out.obstacle(obstacle_id)
        o.position = (o.position[0] + dx, o.position[1] + dy)
        if o.trajectory is not None:
            o.trajectory = [(t, x + dx, y + dy, h) for t, x, y, h in o.trajectory]
        return out

    def to_json_dict(self) -> dict[str, Any]:
        """The JSON form, with the full severity mapping."""
        return self.model_dump(mode="json")


def _loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc if not (isinstance(p, str) and p.startswith(("function-", "tuple["))))


def validation_problems(err: ValidationError) -> list[tuple[str, str]]:
    """(field path, message) pairs of a pydantic error, paths like ``obstacles.2.length``."""
    out = []
    for e in err.errors(include_url=False):
        msg = e["msg"].removeprefix("Value error, ")
        path = _loc(tuple(e["loc"]))
        head = msg.split(":", 1)[0]
        if ":" in msg and " " not in head and "." in head:  # a path raised from a model validator
            sub, msg = msg.split(":", 1)
            path, msg = ".".join(p for p in (path, sub) if p), msg.strip()
        if e["type"] == "string_pattern_mismatch" and path.endswith(".label"):
            msg = LABEL_RULE
        out.append((path, msg))
    return out


def parse_scenario(data: Any, source: str | None = None) -> Scenario:
    """Validate a decoded JSON object; raises :class:`ScenarioError` naming each bad field."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(validation_problems(err), source) from None


def read_json_file(path: str | Path) -> Any:
    """A JSON file's decoded value; :class:`ScenarioError` saying why a file cannot be read or is no
    JSON (not UTF-8, invalid JSON with its line and column, a non-finite constant, nested too deeply)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ScenarioError([("", f"cannot read file: {err.strerror or err}")], str(p)) from None
    except UnicodeDecodeError as err:
        raise ScenarioError([("", f"not UTF-8 text (byte {err.start}): {err.reason}")], str(p)) from None
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as err:
        where = f"invalid JSON at line {err.lineno} column {err.colno}: {err.msg}"
        raise ScenarioError([("", where)], str(p)) from None
    except ValueError as err:
        raise ScenarioError([("", str(err))], str(p)) from None
    except RecursionError:
        raise ScenarioError([("", "invalid JSON: nested too deeply to decode")], str(p)) from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario JSON file."""
    return parse_scenario(read_json_file(path), str(Path(path)))


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name} is not allowed")


def save_scenario(scenario: Scenario, path: str | Path) -> None:
    """Write ``scenario`` as indented JSON (full severity mapping, schema_version included)."""
    Path(path).write_text(json.dumps(scenario.to_json_dict(), indent=2) + "\n", encoding="utf-8")
