"""``/api/sweeps``: severity sweeps as background jobs (start, progress, results, files, cancel).

A job belongs to whoever started it: the start answers its ``key`` once, and cancelling or resuming
needs it (header ``X-Sweep-Key``) or the server's token. With ``CSPLAN_API_TOKEN`` set, starting a
sweep needs the token (a sweep holds one of the few sweep slots). Reading stays open.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends, Header, HTTPException, Path, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from pydantic import ConfigDict, Field, field_validator, model_validator

from app.api.deps import SettingsDep, StoreDep
from app.jobs import FILES, SweepJobs
from app.schemas import (
    BODY_ERRORS,
    MAX_DB_INT,
    SCENARIO_OR_ID,
    WRITE_ERRORS,
    ErrorOut,
    ValidationErrorOut,
    _Body,
    extra_errors,
)
from app.security import (
    BearerDep,
    WriteGuard,
    bearer_token,
    client_address,
    guess_limiter,
    token_is_right,
    token_required,
)
from app.service import check_scenario
from planner import Scenario
from planner.model.scenario import json_numbers
from planner.studies.sweep_spec import Axis

router = APIRouter(prefix="/sweeps", tags=["sweeps"])
IdPath = Path(description="sweep id (from POST /api/sweeps)", max_length=40)


class AxisBody(Axis):
    """:class:`planner.studies.sweep_spec.Axis` as the body gives it: JSON numbers only, one of its two forms."""

    model_config = ConfigDict(json_schema_extra={
        "oneOf": [{"required": ["values"], "properties": {"values": {"type": "array"}}},
                  {"required": ["start", "stop", "count"], "properties": {
                      "start": {"type": "number"}, "stop": {"type": "number"}, "count": {"type": "integer"}}}],
        "if": {"required": ["scale", "start"], "properties": {"scale": {"const": "log"}}},
        "then": {"properties": {"start": {"exclusiveMinimum": 0}, "stop": {"exclusiveMinimum": 0}}},
    })
    _json_numbers = field_validator("*", mode="before")(json_numbers)


class SweepBody(_Body):
    """A scenario (or a library reference) and one or two axes."""

    model_config = ConfigDict(json_schema_extra=SCENARIO_OR_ID)

    scenario: Scenario | None = Field(None, description="a scenario in the file format")
    scenario_id: str | None = Field(None, max_length=80, description="or a library scenario (builtin-scenario2 ...)")
    revision: int | None = Field(None, ge=1, le=MAX_DB_INT)
    axes: list[AxisBody] = Field(min_length=1, max_length=2, description=(
        'e.g. [{"path": "severity_table.pedestrian", "start": 10, "stop": 200, "count": 20}, '
        '{"path": "obstacles.pedestrian_2.severity", "values": [40, 200]}]'))
    warm_start: Literal["warm", "seed", "none"] = "warm"

    @model_validator(mode="after")
    def _one_scenario(self) -> SweepBody:
        if (self.scenario is None) == (self.scenario_id is None):
            raise ValueError("give either scenario or scenario_id")
        return self


def _jobs(request: Request) -> SweepJobs:
    return request.app.state.sweeps  # type: ignore[no-any-return]


def _links(request: Request, sweep_id: str, files: list[str]) -> dict[str, str]:
    base = str(request.url_for("get_sweep", sweep_id=sweep_id))
    return {"self": base, "cells": base + "/cells", **{n: f"{base}/files/{n}" for n in files}}


def _view(request: Request, jobs: SweepJobs, sweep_id: str, with_cells: bool) -> dict[str, Any]:
    st = jobs.status(sweep_id)
    st["links"] = _links(request, sweep_id, st["files"])
    if with_cells and st["state"] in ("done", "cancelled", "interrupted", "failed"):
        st["table"] = [_row(c.to_dict()) for c in jobs.cells(sweep_id)]
    return st


def _row(cell: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in cell.items() if not k.startswith("path_")}


KEY_HEADER = "X-Sweep-Key"


def require_owner(request: Request, sweep_id: Annotated[str, IdPath], credentials: BearerDep,
                  key: Annotated[str | None, Header(alias=KEY_HEADER, max_length=200, description=(
                      "the key that POST /api/sweeps answered for this sweep"))] = None) -> None:
    """Dependency of cancel and resume: the job's key or the server's token. 401 with neither,
    403 with a wrong one, 429 after too many wrong ones from one address; 404 for an unknown job."""
    owned = _jobs(request).owns(sweep_id, key or "")
    guarded = token_required(request.app.state.settings)
    token = bearer_token(credentials) if guarded else None  # a bearer header is no key on an open server
    if token is not None:
        if token_is_right(request, token):
            return
        raise HTTPException(status.HTTP_403_FORBIDDEN, "wrong token")
    if key is not None and owned is not None:
        if guess_limiter(request).guess(client_address(request), owned):
            return
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"wrong {KEY_HEADER} for sweep {sweep_id}")
    if owned is None and not guarded:
        return  # a job from before keys, on an open server
    raise HTTPException(status.HTTP_401_UNAUTHORIZED, (
        f"cancelling or resuming sweep {sweep_id} needs the key its start answered (header {KEY_HEADER})"
        + (" or the server's token (Authorization: Bearer)" if guarded else "")),
        headers={"WWW-Authenticate": 'Bearer realm="csplan sweeps"'})


_OWNER_DEPS = [Depends(require_owner)]
_OWNER_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorOut, "description": f"no {KEY_HEADER} (nor token)"},
    403: {"model": ErrorOut, "description": f"a wrong {KEY_HEADER} or token"},
    404: {"model": ErrorOut},
    429: {"model": ErrorOut, "description": "too many wrong keys or tokens from this address (see Retry-After)"},
}


@router.post("", status_code=status.HTTP_202_ACCEPTED, summary="Start a sweep", dependencies=[WriteGuard],
             responses={
    **BODY_ERRORS,
    **WRITE_ERRORS,
    **extra_errors("dask"),
    404: {"model": ErrorOut, "description": "unknown scenario_id or revision"},
    422: {"model": ValidationErrorOut, "description": "invalid axes (the field is named) or too many cells"},
    503: {"model": ErrorOut, "description": "as many sweeps as allowed are running (see Retry-After)"},
})
async def start_sweep(body: Annotated[SweepBody, Body()], request: Request, settings: SettingsDep,
                      store: StoreDep) -> JSONResponse:
    """Every cell of the grid is one full two-level plan. Answers 202 with the job's ``id`` and
    ``key`` (shown only here: cancelling or resuming the job needs it, as header ``X-Sweep-Key``);
    poll ``GET /api/sweeps/{id}`` for progress, the table and links to the maps."""
    if body.scenario is not None:
        scenario = body.scenario
        prefix = "scenario."
    else:
        assert body.scenario_id is not None
        stored = await run_in_threadpool(store.get, body.scenario_id, body.revision)
        assert stored.scenario is not None
        scenario, prefix = stored.scenario, ""
    check_scenario(scenario, settings.limits, prefix)
    jobs = _jobs(request)
    spec = {"axes": [a.model_dump(exclude_none=True) for a in body.axes], "warm_start": body.warm_start}
    sweep_id, key = await run_in_threadpool(jobs.submit, scenario, spec)
    view = await run_in_threadpool(_view, request, jobs, sweep_id, False)
    return JSONResponse({**view, "key": key}, status_code=202,
                        headers={"Location": view["links"]["self"], "Cache-Control": "no-store"})


@router.get("", summary="List sweeps, newest first")
def list_sweeps(request: Request) -> dict[str, Any]:
    jobs = _jobs(request)
    items = jobs.list_jobs()
    for it in items:
        it["links"] = _links(request, it["id"], it["files"])
    return {"items": items}


@router.get("/{sweep_id}", summary="Progress, and when ended the table and links", name="get_sweep",
            responses={404: {"model": ErrorOut}})
def get_sweep(request: Request, sweep_id: Annotated[str, IdPath]) -> dict[str, Any]:
    """``state``: queued, running, done, cancelled, failed, or interrupted (the service stopped
    under it; ``POST .../resume`` plans the missing cells). ``progress``: cells done of total,
    rate, time left. Once ended: ``table`` (one row per cell, without the paths) and ``links`` to
    the decision maps (PNG), ``cells.parquet``, ``cells.csv`` and ``paths.json``."""
    return _view(request, _jobs(request), sweep_id, True)


@router.get("/{sweep_id}/cells", summary="The finished cells so far, with their paths",
            responses={404: {"model": ErrorOut}})
def get_cells(request: Request, sweep_id: Annotated[str, IdPath]) -> dict[str, Any]:
    """Cells arrive one by one while the sweep runs (a map can fill in as they do)."""
    return {"cells": [c.to_dict() for c in _jobs(request).cells(sweep_id)]}


@router.get("/{sweep_id}/files/{name}", summary="A map (PNG), the table (Parquet, CSV) or the paths (JSON)",
            responses={404: {"model": ErrorOut}, 200: {"content": {t: {} for t in dict.fromkeys(FILES.values())}}})
def get_file(request: Request, sweep_id: Annotated[str, IdPath], name: str) -> Response:
    body, media = _jobs(request).file(sweep_id, name)
    return Response(body, media_type=media,
                    headers={"Content-Disposition": f'inline; filename="{sweep_id[:8]}-{name}"'})


@router.delete("/{sweep_id}", summary="Cancel a sweep", dependencies=_OWNER_DEPS, responses=_OWNER_RESPONSES)
async def cancel_sweep(request: Request, sweep_id: Annotated[str, IdPath]) -> dict[str, Any]:
    """Stops the sweep (running cells are abandoned); the finished cells and their maps are kept."""
    jobs = _jobs(request)
    await run_in_threadpool(jobs.cancel, sweep_id)
    return await run_in_threadpool(_view, request, jobs, sweep_id, False)


@router.post("/{sweep_id}/resume", status_code=status.HTTP_202_ACCEPTED, summary="Continue an interrupted sweep",
             dependencies=_OWNER_DEPS, responses={**_OWNER_RESPONSES, **extra_errors("dask"), 503: {"model": ErrorOut}})
async def resume_sweep(request: Request, sweep_id: Annotated[str, IdPath]) -> JSONResponse:
    """Plans only the cells not finished yet (an interrupted, cancelled or failed sweep)."""
    jobs = _jobs(request)
    await run_in_threadpool(jobs.resume, sweep_id)
    view = await run_in_threadpool(_view, request, jobs, sweep_id, False)
    return JSONResponse(view, status_code=202)
