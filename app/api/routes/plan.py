"""``POST /api/plan``: plan a scenario (given, or from the library) on the solve pool."""

from __future__ import annotations

import asyncio
import json
import time
from typing import Annotated, Any

from fastapi import APIRouter, Body, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from app.api.deps import PoolDep, SettingsDep, StoreDep
from app.plans import PlanRegistry
from app.schemas import (
    BODY_ERRORS,
    PLAN_ID_PATTERN,
    ErrorOut,
    PlanBody,
    PlanRequest,
    PlanResultOut,
    ScenarioRef,
)
from app.service import LimitExceeded, check_scenario, resolve_ref
from planner import PlanResult

router = APIRouter(tags=["planning"])


def render(result: PlanResult, plan_id: str) -> bytes:
    """The answer's JSON: the planner's result unchanged, plus ``plan_id`` (the result is not touched)."""
    body = {**result.to_dict(), "plan_id": plan_id}
    return json.dumps(body, allow_nan=False, separators=(",", ":")).encode()


@router.post(
    "/plan",
    operation_id="plan",
    summary="Plan the minimum-collision-severity path",
    response_model=PlanResultOut,
    responses={
        **BODY_ERRORS,
        404: {"model": ErrorOut, "description": "unknown scenario_id, revision or previous_plan_id"},
        503: {"model": ErrorOut, "description": "the solve queue is full (see Retry-After), or the database is down"},
    },
)
async def plan_route(
    body: Annotated[PlanBody, Body()], request: Request, settings: SettingsDep, store: StoreDep, pool: PoolDep,
    previous_plan_id: str | None = Query(None, pattern=PLAN_ID_PATTERN, description=(
        "plan_id of an earlier answer: warm-start from it (as the body field of the same name)")),
) -> Any:
    """Body: a scenario (the file format); or ``{"scenario": ..., "previous_plan_id"?}``; or
    ``{"scenario_id", "revision"?}`` with optional overrides of ``severity_table``, ``epsilon``,
    ``horizon`` and ``principle``, and ``previous_plan_id``. The answer is the planner's result JSON
    unchanged, plus its ``plan_id``; its ``status`` is ``best_effort`` when the wall-time budget
    (``CSPLAN_PLAN_BUDGET_S``) ran out.

    **Principle**: the scenario's ``principle`` ("total", the paper's eq. 12, or "worst_off")
    says what level 1 minimises; the answer's ``principle`` repeats it, and ``level1`` and
    ``level2`` report both measures of their path whatever the principle: ``J1_total``,
    ``J1_worst`` with its ``worst_obstacle``, and every obstacle's term in ``J1_by_obstacle``.

    **Warm re-plans**: pass an earlier answer's ``plan_id`` as ``previous_plan_id`` (body or query)
    and the planner restarts from that plan's local minima (``planner.plan(scenario,
    previous=...)``), as the designer does after a drag. Plans are kept for
    ``CSPLAN_PLAN_IDS_TTL_S`` after their last use (at most ``CSPLAN_PLAN_IDS_SIZE``); an unknown or
    expired id is a 404, never a silent cold plan.

    Identical requests within ``CSPLAN_PLAN_CACHE_TTL_S`` are answered from a cache (header
    ``X-Csplan-Cache: hit``)."""
    prefix = ""
    body_prev: str | None = None
    if isinstance(body, ScenarioRef):
        scenario = await run_in_threadpool(resolve_ref, body, store)
        body_prev = body.previous_plan_id
    elif isinstance(body, PlanRequest):
        scenario, body_prev, prefix = body.scenario, body.previous_plan_id, "scenario."
    else:
        scenario = body
    if body_prev is not None and previous_plan_id is not None and body_prev != previous_plan_id:
        raise LimitExceeded([("query.previous_plan_id", "differs from the body's previous_plan_id; give one")])
    prev_id = body_prev or previous_plan_id
    plans: PlanRegistry = request.app.state.plans
    previous = plans.get(prev_id) if prev_id is not None else None
    check_scenario(scenario, settings.limits, prefix)
    t0 = time.perf_counter()
    future, hit = pool.submit_with_info(scenario, previous)
    result = await asyncio.wrap_future(future)
    t1 = time.perf_counter()
    plan_id = plans.add(result)
    content = await run_in_threadpool(render, result, plan_id)  # large results: off the event loop
    t2 = time.perf_counter()
    timing = f"solve;dur={1000 * (t1 - t0):.1f};desc=\"queue and plan\", render;dur={1000 * (t2 - t1):.1f}"
    return Response(content, media_type="application/json",
                    headers={"X-Csplan-Cache": "hit" if hit else "miss", "Server-Timing": timing})
