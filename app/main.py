"""``create_app(settings)``: the FastAPI application; its lifespan owns the store and the solve pool.

The designer (:func:`app.designer.store_adapter.designer_lifespan`) joins in the same process: pass
its lifespan in ``extra_lifespans``; it finds the store and the pool on ``app.state``.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import AbstractAsyncContextManager, AsyncExitStack, asynccontextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import anyio
from fastapi import FastAPI
from fastapi.concurrency import run_in_threadpool
from fastapi.staticfiles import StaticFiles

from app.api.main import api_router
from app.api.openapi import DESCRIPTION, install_openapi
from app.api.routes import pages
from app.errors import install_error_handlers
from app.imports import IMPORTS, limits_from_settings
from app.jobs import sweeps_lifespan
from app.middleware import install_middleware
from app.plans import PlanRegistry
from app.pool import SolvePool, pool_from_settings
from app.questionnaires.service import QuestionnaireService
from app.questionnaires.store import QuestionnaireStore
from app.rooms.service import RoomService
from app.rooms.store import RoomStore
from app.security import GuessLimiter
from app.settings import Settings
from app.store import ScenarioStore
from planner.runtime.memory import keep_freed_memory
from planner.runtime.parallel import DEFAULT_POOL

STATIC = Path(__file__).resolve().parent / "static"
Lifespan = Callable[[FastAPI], AbstractAsyncContextManager[None]]


def create_app(settings: Settings | None = None, extra_lifespans: Sequence[Lifespan] = ()) -> FastAPI:
    """The service. Start-up migrates the database and starts the pool; shut-down stops both."""
    settings = settings or Settings()
    app = FastAPI(
        title="csplan",
        version=_app_version(),
        summary="Minimum-collision-severity path planner (Wang & Gerdts)",
        description=DESCRIPTION,
        lifespan=_lifespan(settings, extra_lifespans),
        docs_url=None,
        redoc_url=None,
        openapi_url="/api/openapi.json",
        generate_unique_id_function=lambda route: route.name,  # stable operation ids for generated clients
    )
    app.state.settings = settings
    app.state.guesses = GuessLimiter()
    install_middleware(app, settings)
    install_error_handlers(app)
    app.include_router(api_router, prefix="/api")
    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    app.include_router(pages.router)
    install_openapi(app, settings)
    return app


def _lifespan(settings: Settings, extra_lifespans: Sequence[Lifespan]) -> Lifespan:
    """Start-up opens the store and the pools and then enters the sweeps' and ``extra_lifespans``;
    shut-down leaves those and then stops the solve pool and closes the store."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = await run_in_threadpool(ScenarioStore.open, settings.database_url, Path(settings.scenarios_dir),
                                        True, settings.db_connect_timeout_s)
        pool = pool_from_settings(settings)
        IMPORTS.configure(limits_from_settings(settings))
        IMPORTS.start()  # in the background, not at the first import; they end with the process
        keep_freed_memory()  # freed arrays are reused by the next plan (no page faults on fresh memory)
        DEFAULT_POOL.start()  # the planner's helper processes start now, in the background, not at the first plan
        _put_state(app, settings, store, pool)
        try:
            async with AsyncExitStack() as stack:
                for extra in (sweeps_lifespan, *extra_lifespans):
                    await stack.enter_async_context(extra(app))
                yield
        finally:
            app.state.rooms.close()
            pool.shutdown(wait=True)
            store.close()

    return lifespan


def _put_state(app: FastAPI, settings: Settings, store: ScenarioStore, pool: SolvePool) -> None:
    """What the routes find on ``app.state`` (:mod:`app.api.deps`)."""
    app.state.settings, app.state.store, app.state.pool = settings, store, pool
    app.state.plans = PlanRegistry(settings.plan_ids_size, settings.plan_ids_ttl_s)
    app.state.map_limiter = anyio.CapacityLimiter(settings.workers)  # severity maps, beside the pool
    app.state.maps_admitted = 0  # maps running or waiting for the limiter
    app.state.rooms = RoomService(RoomStore(store.engine), pool.submit, workers=settings.workers)
    app.state.questionnaires = QuestionnaireService(QuestionnaireStore(store.engine), pool.submit_call)


def _app_version() -> str:
    try:
        return version("csplan")
    except PackageNotFoundError:
        return "0"
