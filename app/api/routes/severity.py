"""``POST /api/severity-map`` and ``GET /api/severity-presets``."""

from __future__ import annotations

from typing import Any, Literal

import anyio
from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response

from app.api.deps import SettingsDep
from app.pool import PoolFull
from app.schemas import BODY_ERRORS, ErrorOut, PresetOut, SeverityMap, SeverityMapRequest
from app.service import COLOUR_MAP, severity_grid, severity_png
from planner.model.presets import PRESET_DESCRIPTIONS, SEVERITY_PRESETS

router = APIRouter(tags=["severity"])


@router.post(
    "/severity-map",
    operation_id="severity_map",
    summary="Total collision severity on a grid (eq. 6 summed over obstacles)",
    response_model=SeverityMap,
    responses={
        200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
              "description": "JSON grid, or with ?format=png a colour image"},
        **BODY_ERRORS,
        503: {"model": ErrorOut, "description": "too many maps being computed (see Retry-After)"},
    },
)
async def severity_map_route(
    req: SeverityMapRequest,
    request: Request,
    settings: SettingsDep,
    format: Literal["json", "png"] = Query("json", description="json: numbers; png: a colour image"),
    vmax: float | None = Query(None, gt=0.0, le=1e9, description="top of the PNG colour scale (default: the max)"),
) -> Any:
    """The ego's reference point is placed at each grid point at time ``t`` with ``ego_speed``
    along ``ego_heading`` and its footprint, exactly as the planner samples it. PNG colour scale:
    viridis from 0 (dark blue) to ``vmax`` (yellow), stated in the colour bar and in the
    headers ``X-Colour-Scale``, ``X-Colour-Scale-Min`` and ``X-Colour-Scale-Max``.

    Maps are computed on worker threads, at most ``CSPLAN_WORKERS`` at once and
    ``CSPLAN_QUEUE_LIMIT`` waiting; past that: 503 with ``Retry-After``."""
    limiter: anyio.CapacityLimiter = request.app.state.map_limiter
    state = request.app.state
    # admission is check-and-count with no await in between, so it is atomic on the event loop
    # (a check of the limiter's statistics followed by acquiring it let two requests both pass)
    if state.maps_admitted >= settings.workers + settings.queue_limit:
        raise PoolFull(state.maps_admitted - settings.workers, settings.retry_after_s)
    state.maps_admitted += 1
    try:
        grid = await anyio.to_thread.run_sync(severity_grid, req, settings.limits, limiter=limiter)
        if format == "png":
            png, top = await anyio.to_thread.run_sync(severity_png, req, grid, vmax, limiter=limiter)
            return Response(png, media_type="image/png", headers={
                "X-Colour-Scale": COLOUR_MAP, "X-Colour-Scale-Min": "0", "X-Colour-Scale-Max": f"{top:g}"})
        return JSONResponse(grid)
    finally:
        state.maps_admitted -= 1


@router.get("/severity-presets", operation_id="severity_presets",
            summary="Table 1 of the paper: severity constants C, settings 1 and 2",
            response_model=dict[str, PresetOut])
def presets_route() -> dict[str, PresetOut]:
    """Kinds missing from Table 1 (bicycle, truck, tree, unknown) are completed by analogy,
    as documented in ``planner/model/presets.py``."""
    return {name: PresetOut(description=PRESET_DESCRIPTIONS.get(name, name), table=dict(table))
            for name, table in SEVERITY_PRESETS.items()}
