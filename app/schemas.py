"""Request and response bodies of the REST API (the scenario itself is :class:`planner.Scenario`)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, WithJsonSchema, field_validator, model_validator

from planner import Scenario
from planner.model.scenario import MIN_DURATION, SEVERITY_TABLE_SCHEMA, Horizon, Principle, json_numbers

# Tags of the tagged unions; written so that they can never be a field name in an error path.
SCENARIO_TAG = "<scenario>"
REF_TAG = "<scenario_ref>"
WRAPPED_TAG = "<wrapped>"
PLAN_TAG = "<plan_request>"

MAX_DB_INT = 2**31 - 1
"""Largest revision or offset: what an INTEGER column holds on SQLite and PostgreSQL alike."""
PLAN_ID_PATTERN = r"^[0-9a-f]{32}$"


def one_of(first: tuple[str, str], second: tuple[str, str]) -> dict[str, Any]:
    """JSON schema: exactly one of two fields is given (not null); ``(name, JSON type)`` each."""
    return {"oneOf": [{"required": [name], "properties": {name: {"type": kind}}} for name, kind in (first, second)]}


SCENARIO_OR_ID = one_of(("scenario", "object"), ("scenario_id", "string"))
"""A body with ``scenario`` or ``scenario_id``, never both: what ``_one_scenario`` validators check."""


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    _json_numbers = field_validator("*", mode="before")(json_numbers)


_H = Horizon.model_fields


class HorizonOverride(_Body):
    """Replaces the stored horizon's fields that are given (the same bounds as the scenario's horizon)."""

    duration: float | None = Field(default=None, ge=MIN_DURATION, le=15.0, description=_H["duration"].description)
    steps: int | None = Field(default=None, ge=2, le=400, description=_H["steps"].description)


PreviousPlanId = Field(
    default=None, pattern=PLAN_ID_PATTERN,
    description="plan_id of an earlier answer of POST /api/plan (kept CSPLAN_PLAN_IDS_TTL_S): warm-start from it; "
                "404 if it is unknown or expired")


class ScenarioRef(_Body):
    """A library scenario by id (and revision), with optional overrides of the planning settings."""

    scenario_id: str = Field(max_length=80, description="id from /api/scenarios (built-ins: builtin-...)")
    revision: int | None = Field(default=None, ge=1, le=MAX_DB_INT, description="default: the head revision")
    severity_table: Annotated[str | dict[str, Any] | None,
                              WithJsonSchema({"anyOf": [SEVERITY_TABLE_SCHEMA, {"type": "null"}]})] = Field(
        default=None, description="a preset name ('setting_2'), a full mapping, or {'preset': name, kind: C, ...}")
    epsilon: float | None = Field(default=None, ge=0.0, le=10.0, description="epsilon of eq. (16), relative to J1*")
    horizon: HorizonOverride | None = None
    principle: Principle | None = Field(default=None, description=Scenario.model_fields["principle"].description)
    previous_plan_id: str | None = PreviousPlanId


class PlanRequest(_Body):
    """A scenario with planning options: ``{"scenario": ..., "previous_plan_id": ...}``."""

    scenario: Scenario
    previous_plan_id: str | None = PreviousPlanId


def _plan_kind(v: Any) -> str:
    if isinstance(v, ScenarioRef) or (isinstance(v, dict) and "scenario_id" in v):
        return REF_TAG
    if isinstance(v, PlanRequest) or (isinstance(v, dict) and "scenario" in v and "ego" not in v):
        return PLAN_TAG
    return SCENARIO_TAG


PlanBody = Annotated[
    Annotated[Scenario, Tag(SCENARIO_TAG)] | Annotated[ScenarioRef, Tag(REF_TAG)]
    | Annotated[PlanRequest, Tag(PLAN_TAG)],
    Discriminator(_plan_kind),
]
"""``POST /api/plan``: a scenario, a reference to a stored one, or ``{"scenario", "previous_plan_id"}``."""


MAX_GRID_AXIS = 1_000_000
"""Points along one axis of a severity map, before the service's cell limit (``max_grid_cells``)."""


class Grid(_Body):
    """A rectangular grid of sample points, ``resolution`` apart, bounds included."""

    x: tuple[float, float] = Field(description="[x_min, x_max] [m]")
    y: tuple[float, float] = Field(description="[y_min, y_max] [m]")
    resolution: float = Field(gt=0.0, le=1000.0, description="spacing of the points [m]")

    @model_validator(mode="after")
    def _ordered(self) -> Grid:
        for name, (lo, hi) in (("x", self.x), ("y", self.y)):
            if not (-1.0e5 <= lo < hi <= 1.0e5):
                raise ValueError(f"grid.{name}: must be [min, max] with -1e5 <= min < max <= 1e5 m")
            per_axis = (hi - lo) / self.resolution  # finite: resolution > 0 and the span is at most 2e5
            if not per_axis <= MAX_GRID_AXIS:
                raise ValueError(f"grid.resolution: {self.resolution:g} m gives {per_axis:.3g} points along {name}; "
                                 f"at most {MAX_GRID_AXIS} per axis: coarsen the resolution or shrink the bounds")
        return self

    def axes(self) -> tuple[int, int]:
        """(nx, ny): points along x and y."""
        nx = int((self.x[1] - self.x[0]) / self.resolution + 1e-9) + 1
        ny = int((self.y[1] - self.y[0]) / self.resolution + 1e-9) + 1
        return nx, ny


class SeverityMapRequest(_Body):
    """``POST /api/severity-map``."""

    scenario: Scenario
    t: float = Field(ge=0.0, le=60.0, description="time [s] at which the obstacles are placed")
    grid: Grid
    ego_speed: float | None = Field(default=None, ge=0.0, le=70.0, description="[m/s]; default: initial speed")
    ego_heading: float | None = Field(default=None, ge=-100.0, le=100.0,
                                      description="[rad]; default: the ego's initial heading")


class SeverityMap(BaseModel):
    """The total severity sum_i cs_i (eq. 6) at each grid point; ``severity[j][i]`` is at (x[i], y[j])."""

    t: float
    x: list[float]
    y: list[float]
    severity: list[list[float]]
    max: float
    ego_speed: float
    ego_heading: float
    units: str = Field(description="unit of ``severity`` and ``max``")


class WrappedScenario(_Body):
    scenario: Scenario


def _save_kind(v: Any) -> str:
    if isinstance(v, dict) and "scenario" in v and "ego" not in v:
        return WRAPPED_TAG
    return WRAPPED_TAG if isinstance(v, WrappedScenario) else SCENARIO_TAG


SaveBody = Annotated[
    Annotated[Scenario, Tag(SCENARIO_TAG)] | Annotated[WrappedScenario, Tag(WRAPPED_TAG)],
    Discriminator(_save_kind),
]
"""``POST /api/scenarios``: a scenario, or ``{"scenario": ...}``."""


class PutBody(_Body):
    """``PUT /api/scenarios/{id}``: the new content and the revision it was based on."""

    scenario: Scenario
    base_revision: int = Field(ge=1, le=MAX_DB_INT,
                               description="the revision this edit started from; 409 if it is not the head")


class ScenarioSummary(BaseModel):
    id: str
    name: str
    revision: int = Field(description="head revision")
    builtin: bool
    created_at: datetime
    updated_at: datetime
    deleted: bool
    deleted_at: datetime | None = None


class ScenarioRecord(ScenarioSummary):
    """One scenario at one revision; ``head_revision`` is the newest."""

    head_revision: int
    scenario: dict[str, Any] = Field(description="the scenario file format (schema_version 1)")


class ScenarioList(BaseModel):
    items: list[ScenarioSummary]
    total: int
    limit: int
    offset: int


class RevisionOut(BaseModel):
    revision: int
    created_at: datetime
    name: str
    sha256: str = Field(description="sha256 of the stored scenario JSON")


class RevisionList(BaseModel):
    id: str
    items: list[RevisionOut] = Field(description="newest first")


class PresetOut(BaseModel):
    description: str
    table: dict[str, float] = Field(description="severity constant C per kind")


class HealthOut(BaseModel):
    status: Literal["ok", "warming", "degraded"] = Field(
        description="'degraded' (503) when the database or the solver is down; else 'warming' while the "
                    "built-in scenarios' kernels compile in the background at start, then 'ok'")
    database: str = Field(description="'ok', or 'unreachable: ...' saying why")
    solver: str = Field(description="'ok' when CasADi and its IPOPT plugin load")
    kernel: str = Field(description="'c (...)': compiled severity kernels; 'sx (reason)': CasADi's SX fallback")
    pool: dict[str, int]
    plans: str = Field("local", description="where plans run: 'local', 'dask tcp://... (n worker threads)', or "
                                            "'local: the Dask cluster ... is unreachable (...)'")
    warmup: str = Field("off", description="the start's warm-up: 'warming (k of n scenarios ready)', 'ready', 'off' "
                                           "(none ran: CSPLAN_WARMUP=false, or not csplan serve) or why it failed")


class VersionOut(BaseModel):
    name: str
    version: str
    api_version: str
    scenario_schema_version: int
    database_schema: str | None
    python: str
    casadi: str
    fastapi: str


class ErrorItem(BaseModel):
    path: str = Field(description="dotted field path, e.g. obstacles.2.length ('' = the whole body)")
    msg: str = Field(description="the rule that was broken")
    type: str
    loc: list[str | int]


class ValidationErrorOut(BaseModel):
    detail: list[ErrorItem]


class ErrorOut(BaseModel):
    detail: str


class MissingExtraOut(BaseModel):
    detail: str = Field(description="what needs the extra, and the pip command that installs it")
    extra: str = Field(description="the optional extra of csplan to install, e.g. commonroad or dask")


Responses = dict[int | str, dict[str, Any]]

BODY_ERRORS: Responses = {
    400: {"model": ErrorOut, "description": "the body cannot be read (not UTF-8, compressed, truncated)"},
    413: {"model": ErrorOut, "description": "body larger than the limit (CSPLAN_LIMITS__MAX_BODY_BYTES)"},
    415: {"model": ErrorOut, "description": "the body is not sent as Content-Type: application/json"},
    422: {"model": ValidationErrorOut, "description": "invalid input: each item names the field (path) and the rule"},
}
"""Every operation with a JSON body can answer these."""
QUERY_ERRORS: Responses = {
    422: {"model": ValidationErrorOut, "description": "invalid parameter: each item names it (path) and the rule"},
}
WRITE_ERRORS: Responses = {
    401: {"model": ErrorOut, "description": "the server sets CSPLAN_API_TOKEN and no bearer token was sent"},
    403: {"model": ErrorOut, "description": "wrong token, or a built-in scenario (read-only)"},
    429: {"model": ErrorOut, "description": "too many wrong tokens or keys from this address: wait Retry-After s"},
}
"""Every library write can answer these."""


def extra_errors(extra: str) -> Responses:
    """The answer of an operation that needs the optional extra ``extra`` where it is not installed."""
    return {501: {"model": MissingExtraOut,
                  "description": f"the service lacks the optional extra: pip install 'csplan[{extra}]'"}}


class ConflictOut(BaseModel):
    detail: str
    head_revision: int
    base_revision: int


# ---------------------------------------------------------------- the planner result, for documentation


class TrajectoryOut(BaseModel):
    """States at the N + 1 nodes, controls per interval."""

    model_config = ConfigDict(extra="allow")
    t: list[float]
    x: list[float]
    y: list[float]
    heading: list[float]
    speed: list[float]
    steering: list[float]
    accel: list[float]
    steering_cmd: list[float]


class Level1Out(BaseModel):
    """A level's path and both principles' measures of it, whatever the principle planned it."""

    model_config = ConfigDict(extra="allow")
    J1: float = Field(description="J1 of eq. (12) on the planner's quadrature: the path's total squared severity")
    J1_total: float = Field(description="the sum of every obstacle's term J1_i: what the 'total' principle "
                                        "minimises (equal to J1)")
    J1_worst: float = Field(description="the largest single obstacle's term J1_i = C_i^2 int (V_r f_i)^2 dt: "
                                        "what the 'worst_off' principle minimises (0 when no obstacle is touched)")
    worst_obstacle: str | None = Field(description="id of the obstacle whose term is J1_worst: the one this path "
                                                   "hurts most; null when it touches none")
    J1_by_obstacle: dict[str, float] = Field(description="each planned obstacle's term J1_i, by obstacle id")
    trajectory: TrajectoryOut


class Level2Out(Level1Out):
    J2: float = Field(description="J2 of eq. (15): the steering effort of the final path [rad^2 s]")


class PlanResultOut(BaseModel):
    """The planner's result JSON (``PlanResult.to_dict()``), returned unchanged."""

    model_config = ConfigDict(extra="allow")
    status: Literal["optimal", "acceptable", "best_effort", "failed"]
    message: str
    principle: Principle = Field(description="whose harm counts: what level 1 minimised (the scenario's "
                                             "principle: 'total' or 'worst_off')")
    level1: Level1Out
    level2: Level2Out
    severity: dict[str, Any]
    candidates: list[dict[str, Any]]
    timing: dict[str, float]
    info: dict[str, Any]
    plan_id: str = Field(pattern=PLAN_ID_PATTERN,
                         description="pass it as previous_plan_id to warm-start a re-plan of a nearby scenario")
