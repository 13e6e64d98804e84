"""``POST /api/plan``: plan a scenario (given, or from the library) on the solve pool."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Body
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from app.api.deps import PoolDep, SettingsDep, StoreDep
from app.schemas import ErrorOut, PlanBody, PlanResultOut, ScenarioRef, ValidationErrorOut
from app.service import check_scenario, resolve_ref

router = APIRouter(tags=["planning"])


@router.post(
    "/plan",
    summary="Plan the minimum-collision-severity path",
    response_model=PlanResultOut,
    responses={
        404: {"model": ErrorOut, "description": "unknown scenario_id or revision"},
        413: {"model": ErrorOut, "description": "body larger than the limit"},
        422: {"model": ValidationErrorOut, "description": "invalid scenario or a service limit exceeded"},
        503: {"model": ErrorOut, "description": "the solve queue is full (see Retry-After)"},
    },
)
async def plan_route(
    body: Annotated[PlanBody, Body()], settings: SettingsDep, store: StoreDep, pool: PoolDep,
) -> Any:
    """Body: a scenario (the file format), or ``{"scenario_id", "revision"}`` with optional
    overrides of ``severity_table``, ``epsilon`` and ``horizon``. The answer is the planner's
    result JSON unchanged; its ``status`` is ``best_effort`` when the wall-time budget
    (``CSPLAN_PLAN_BUDGET_S``) ran out. Identical requests within ``CSPLAN_PLAN_CACHE_TTL_S``
    are answered from a cache (header ``X-Csplan-Cache: hit``)."""
    if isinstance(body, ScenarioRef):
        scenario = await run_in_threadpool(resolve_ref, body, store)
    else:
        scenario = body
    check_scenario(scenario, settings.limits)
    cached = pool.was_cached(scenario)
    future = pool.submit(scenario)
    result = await asyncio.wrap_future(future)
    return JSONResponse(result.to_dict(), headers={"X-Csplan-Cache": "hit" if cached else "miss"})
