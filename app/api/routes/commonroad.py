"""CommonRoad over HTTP: ``POST /api/scenarios/import`` (XML in, library scenario out) and
``POST /api/commonroad/export`` (a plan out as a CommonRoad solution or scenario XML).

Thin: the mapping is :mod:`planner.io.commonroad`; the library is the store; plans go to the pool.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, HTTPException, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from pydantic import ConfigDict, Field, model_validator
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api.deps import PoolDep, SettingsDep, StoreDep
from app.api.routes.scenarios import _record
from app.schemas import (
    BODY_ERRORS,
    MAX_DB_INT,
    SCENARIO_OR_ID,
    ErrorOut,
    ScenarioRecord,
    ScenarioRef,
    ValidationErrorOut,
    _Body,
    extra_errors,
)
from app.service import check_scenario, import_file, resolve_ref
from planner import Scenario, ScenarioError
from planner.errors import require_extra
from planner.model.scenario import MIN_DURATION
from planner.result import Trajectory

router = APIRouter(tags=["commonroad"])

# An import is a library write: it needs the write token (CSPLAN_API_TOKEN) where the service has one.
try:
    from app.schemas import WRITE_ERRORS  # type: ignore[attr-defined,unused-ignore]
    from app.security import WriteGuard  # type: ignore[import-not-found,unused-ignore]

    _WRITE_DEPS: list[Any] = [WriteGuard]
    _WRITE_RESPONSES: dict[int | str, dict[str, Any]] = dict(WRITE_ERRORS)
except ImportError:  # a service without the token (before app/security.py)
    _WRITE_DEPS, _WRITE_RESPONSES = [], {}

XML_TYPES = ("application/xml", "text/xml")
EXAMPLE_XML = """<?xml version="1.0" ?>
<commonRoad author="csplan" affiliation="csplan" source="example" benchmarkID="ZAM_Example-1_1_T-1"
 commonRoadVersion="2020a" date="2026-01-01" timeStepSize="0.1">
  <location><geoNameId>-999</geoNameId><gpsLatitude>999</gpsLatitude><gpsLongitude>999</gpsLongitude></location>
  <scenarioTags><urban/></scenarioTags>
  <lanelet id="1">
    <leftBound><point><x>0.0</x><y>3.5</y></point><point><x>60.0</x><y>3.5</y></point></leftBound>
    <rightBound><point><x>0.0</x><y>0.0</y></point><point><x>60.0</x><y>0.0</y></point></rightBound>
    <laneletType>urban</laneletType>
  </lanelet>
  <staticObstacle id="2">
    <type>parkedVehicle</type>
    <shape><rectangle><length>4.5</length><width>1.8</width></rectangle></shape>
    <initialState>
      <position><point><x>25.0</x><y>1.75</y></point></position>
      <orientation><exact>0.0</exact></orientation>
      <time><exact>0</exact></time>
    </initialState>
  </staticObstacle>
  <planningProblem id="3">
    <initialState>
      <position><point><x>5.0</x><y>1.75</y></point></position>
      <velocity><exact>8.0</exact></velocity>
      <orientation><exact>0.0</exact></orientation>
      <yawRate><exact>0.0</exact></yawRate>
      <slipAngle><exact>0.0</exact></slipAngle>
      <time><exact>0</exact></time>
    </initialState>
    <goalState>
      <time><intervalStart>20</intervalStart><intervalEnd>30</intervalEnd></time>
    </goalState>
  </planningProblem>
</commonRoad>
"""
"""A complete CommonRoad 2020a file (one lanelet, a parked car, one planning problem): the body's
example, so that a client trying the example imports a scenario instead of getting a 422."""
_XML_BODY = {
    "required": True,
    "content": {
        "application/xml": {"schema": {"type": "string", "format": "binary"},
                            "example": EXAMPLE_XML},
        "multipart/form-data": {"schema": {"type": "object", "required": ["file"],
                                           "properties": {"file": {"type": "string", "format": "binary",
                                                                   "description": "the CommonRoad XML file"}}}},
    },
}


async def _upload(request: Request) -> tuple[bytes, str]:
    """The XML bytes and a name for messages, from an ``application/xml`` or multipart body."""
    ctype = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if ctype in XML_TYPES:
        return await request.body(), "<upload>"
    if ctype == "multipart/form-data":
        try:
            form = await request.form()
        except AssertionError as err:  # starlette without python-multipart
            raise HTTPException(415, "multipart uploads need python-multipart (csplan[commonroad]); "
                                     "send the file as application/xml instead") from err
        except StarletteHTTPException as err:  # starlette's 400 for a malformed multipart body
            raise ScenarioError([("file", f"unreadable multipart body: {err.detail}")]) from None
        item = form.get("file")
        if item is None or isinstance(item, str):
            raise ScenarioError([("file", "the multipart body needs a file field named 'file'")])
        data = await item.read()
        return data, item.filename or "<upload>"
    raise HTTPException(status.HTTP_415_UNSUPPORTED_MEDIA_TYPE,
                        f"send the CommonRoad file as application/xml or multipart/form-data (got {ctype or 'none'})")


@router.post(
    "/scenarios/import",
    operation_id="import_commonroad",
    summary="Import a CommonRoad XML file as a new library scenario",
    status_code=status.HTTP_201_CREATED,
    response_model=ScenarioRecord,
    openapi_extra={"requestBody": _XML_BODY},
    dependencies=_WRITE_DEPS,
    responses={**_WRITE_RESPONSES, **extra_errors("commonroad"), 413: {"model": ErrorOut},
               400: {"model": ErrorOut, "description": "the body cannot be read (broken multipart, compressed)"},
               415: {"model": ErrorOut, "description": "not XML or multipart"},
               422: {"model": ValidationErrorOut, "description": "not CommonRoad XML (a DTD or entity declaration "
                     "included), an unreadable format version, no planning problem, an unknown problem id, a "
                     "service limit exceeded, or more memory or time than one import may take"},
               503: {"model": ErrorOut, "description": "the CommonRoad imports are busy: retry after Retry-After"}},
)
async def import_commonroad_route(
    request: Request, response: Response, store: StoreDep, settings: SettingsDep,
    problem: int | None = Query(None, description="planning problem id (default: the first in the file)"),
    setting: str = Query("setting_1", description="severity preset (Table 1)"),
    duration: float | None = Query(None, ge=MIN_DURATION, le=1000.0,
                                   description="time window [s] (default: to the goal time; capped by the limits)"),
    keep_road_boundaries: bool = Query(False, description="keep roadBoundary obstacles"),
    keep_phantoms: bool = Query(False, description="keep phantom obstacles"),
    drivable_area: Literal["none", "road", "road+sidewalk"] = Query("none", description="the road as a limit"),
) -> ScenarioRecord:
    """Body: the file, as ``application/xml`` or as the field ``file`` of a multipart form. The
    scenario is saved as revision 1 of a new library entry (like ``POST /api/scenarios``);
    ``scenario.source`` says which planning problem was used and what the import dropped or
    approximated. The horizon is capped by the service limits. The file is read in an import worker
    process, with the memory and time one import may take (``CSPLAN_IMPORT_MEMORY_MB``,
    ``CSPLAN_IMPORT_TIME_S``), at most ``CSPLAN_IMPORT_WORKERS`` at once."""
    require_extra("commonroad", "CommonRoad import")
    data, name = await _upload(request)

    def work() -> Any:
        sc = import_file(data, name, problem_id=problem, preset=setting, duration=duration,
                         max_duration=settings.limits.max_duration_s, max_steps=settings.limits.max_steps,
                         keep_road_boundaries=keep_road_boundaries, keep_phantoms=keep_phantoms,
                         drivable_area=drivable_area)
        check_scenario(sc, settings.limits)
        return store.save(sc)

    saved = await run_in_threadpool(work)
    response.headers["Location"] = f"/api/scenarios/{saved.id}"
    return _record(saved)


class ExportBody(_Body):
    """A scenario (given or from the library) and, optionally, its plan (a ``POST /api/plan`` answer)."""

    model_config = ConfigDict(json_schema_extra=SCENARIO_OR_ID)
    scenario: Scenario | None = Field(None, description="the scenario (file format); or give scenario_id")
    scenario_id: str | None = Field(None, max_length=80, description="a library scenario")
    revision: int | None = Field(None, ge=1, le=MAX_DB_INT, description="its revision (default: the head)")
    result: dict[str, Any] | None = Field(
        None, description="the plan (the answer of POST /api/plan; level2.trajectory is used); default: plan it now")

    @model_validator(mode="after")
    def _one_scenario(self) -> ExportBody:
        if (self.scenario is None) == (self.scenario_id is None):
            raise ValueError("give either scenario or scenario_id")
        return self


@router.post(
    "/commonroad/export",
    operation_id="export_commonroad",
    summary="A plan as a CommonRoad solution file (or the scenario XML with the planned ego)",
    response_class=Response,
    responses={**BODY_ERRORS, **extra_errors("commonroad"),
               200: {"content": {"application/xml": {}}, "description": "the XML file"},
               404: {"model": ErrorOut, "description": "unknown scenario_id or revision"},
               503: {"model": ErrorOut, "description": "the solve queue is full (see Retry-After)"}},
)
async def export_commonroad_route(
    body: Annotated[ExportBody, Body()], settings: SettingsDep, store: StoreDep, pool: PoolDep,
    format: Literal["solution", "scenario"] = Query(
        "solution", description="solution: CommonRoadSolution (KS model, the file's benchmark id); "
                                "scenario: CommonRoad XML with the planned ego as a dynamic obstacle"),
) -> Response:
    """Without ``result`` the scenario is planned first (as ``POST /api/plan`` would). The
    benchmark and planning problem ids are those of the imported file (``scenario.source``)."""
    require_extra("commonroad", "CommonRoad export")
    if body.scenario is not None:
        scenario = body.scenario
    else:
        assert body.scenario_id is not None
        scenario = await run_in_threadpool(resolve_ref, ScenarioRef(scenario_id=body.scenario_id,
                                                                    revision=body.revision), store)
    check_scenario(scenario, settings.limits)
    if body.result is not None:
        try:
            traj = Trajectory.from_dict(body.result["level2"]["trajectory"])
        except (KeyError, TypeError, ValueError) as err:
            raise ScenarioError([("result.level2.trajectory", f"not a plan result ({type(err).__name__}: {err})")]
                                ) from None
        from planner.io.commonroad import check_trajectory

        check_trajectory(traj, scenario, "result.level2.trajectory")
        timing = body.result.get("timing")
        seconds = timing.get("total_s") if isinstance(timing, dict) else None
    else:
        res = await asyncio.wrap_future(pool.submit(scenario))
        traj, seconds = res.trajectory, res.timing.get("total_s")

    def work() -> str:
        from planner.io.commonroad import scenario_xml, solution_xml

        if format == "scenario":
            return scenario_xml(scenario, traj)
        return solution_xml(scenario, traj, float(seconds) if isinstance(seconds, (int, float)) else None)

    xml = await run_in_threadpool(work)
    bench = scenario.source.benchmark_id if scenario.source else "ZAM_Csplan-1_1_T-1"
    fname = f"solution_{bench}.xml" if format == "solution" else f"{bench}_planned.xml"
    safe = "".join(c if c.isalnum() or c in "-_.:" else "_" for c in fname)
    return Response(xml, media_type="application/xml",
                    headers={"Content-Disposition": f'attachment; filename="{safe}"'})
