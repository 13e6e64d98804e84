"""``GET /api/health`` and ``GET /api/version``."""

from __future__ import annotations

import platform
from dataclasses import asdict
from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from app.api.deps import PoolDep, StoreDep
from app.errors import db_error_text
from app.schemas import ErrorOut, HealthOut, VersionOut
from app.store.db import current_revision
from planner.model.scenario import SCHEMA_VERSION
from planner.native import kernel_status

router = APIRouter(tags=["meta"])
API_VERSION = "1"


def _version(dist: str) -> str:
    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"


def solver_status() -> str:
    """'ok' when CasADi loads and has its IPOPT plugin."""
    try:
        import casadi

        return "ok" if casadi.has_nlpsol("ipopt") else "casadi without the ipopt plugin"
    except Exception as err:  # noqa: BLE001 - health must report, not raise
        return f"unavailable: {err}"


@router.get("/health", operation_id="health", summary="Liveness: which part is up and which is down",
            response_model=HealthOut,
            responses={503: {"model": HealthOut, "description": "the database or the solver is unavailable"}})
async def health(request: Request, store: StoreDep, pool: PoolDep) -> JSONResponse:
    """``database``, ``solver``: ``ok`` or what is wrong (503 then); ``kernel``: how the severity is
    evaluated (``c ...`` compiled kernels, or ``sx (reason)``: CasADi's SX fallback, slower but equal);
    ``pool``: plans running, queued and cached; ``warmup``: the start's background compile of the
    built-in scenarios (:mod:`app.warmup`), ``status`` ``warming`` until it is ready."""
    try:
        await run_in_threadpool(store.ping)
        db = "ok"
    except Exception as err:  # noqa: BLE001 - health must report, not raise
        db = f"unreachable: {db_error_text(err)}"
    solver = solver_status()
    ok = db == "ok" and solver == "ok"
    stats = asdict(pool.stats())
    kernel = kernel_status(pool.options.kernel, pool.options.kernel_cache)
    warmup = getattr(request.app.state, "warmup", None)
    warming = warmup is not None and warmup.state == "warming"
    body = HealthOut(status=("warming" if warming else "ok") if ok else "degraded", database=db, solver=solver,
                     kernel=kernel, pool=stats, plans=await run_in_threadpool(pool.plans_where),
                     warmup="off" if warmup is None else warmup.describe())
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)


@router.get("/version", operation_id="version", summary="Versions of the service, API, schema and solver",
            response_model=VersionOut, responses={503: {"model": ErrorOut, "description": "the database is down"}})
def version_route(store: StoreDep) -> VersionOut:
    return VersionOut(
        name="csplan", version=_version("csplan"), api_version=API_VERSION, scenario_schema_version=SCHEMA_VERSION,
        database_schema=current_revision(store.engine), python=platform.python_version(),
        casadi=_version("casadi"), fastapi=_version("fastapi"),
    )
