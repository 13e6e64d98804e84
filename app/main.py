"""``create_app(settings)``: the FastAPI application; its lifespan owns the store and the solve pool.

The designer (``app.designer``, a later issue) joins in the same process: pass its lifespan in
``extra_lifespans``; it finds the store and the pool on ``app.state``.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import AbstractAsyncContextManager, AsyncExitStack, asynccontextmanager
from pathlib import Path
from typing import Any

import anyio
from fastapi import FastAPI
from fastapi.concurrency import run_in_threadpool
from fastapi.middleware.cors import CORSMiddleware
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

from app.api.routes import commonroad, meta, plan, scenarios, severity, sweeps
from app.errors import BodyLimit, InternalErrors, install_error_handlers
from app.jobs import sweeps_lifespan
from app.plans import PlanRegistry
from app.pool import pool_from_settings
from app.schemas import BODY_ERRORS
from app.security import token_required
from app.settings import Settings
from app.store import ScenarioStore
from planner import ScenarioError, load_scenario
from planner.runtime.memory import keep_freed_memory
from planner.runtime.parallel import DEFAULT_POOL

log = logging.getLogger(__name__)
STATIC = Path(__file__).resolve().parent / "static"
Lifespan = Callable[[FastAPI], AbstractAsyncContextManager[None]]

DESCRIPTION = """
Minimum-collision-severity path planning (Wang & Gerdts) over HTTP.

* **planning**: `POST /api/plan` with a scenario (the file format of `scenarios/*.json`) or a
  library reference; the answer is the planner's result JSON.
* **severity**: the severity map (eq. 6 summed over obstacles) as numbers or PNG; Table 1 presets.
* **scenarios**: a library with revisions (nothing is overwritten), optimistic locking (409) and
  soft delete with undo; the paper's scenarios are read-only built-ins.

Errors: 400 unreadable body, 401/403 library write without the right token (when the server sets
`CSPLAN_API_TOKEN`), 404 unknown id, revision or plan id, 409 stale revision (or undelete of a live
scenario), 413 body too large, 415 body not sent as `application/json`, 422 invalid input (each item
names the field `path` and the rule `msg`), 503 solve queue full or database down (with `Retry-After`).
"""


def _examples(settings: Settings) -> dict[str, Any]:
    """The paper scenarios (``scenarios/*.json``) as OpenAPI examples."""
    out: dict[str, Any] = {}
    for path in sorted(Path(settings.scenarios_dir).glob("*.json")):
        try:
            sc = load_scenario(path)
        except ScenarioError:
            continue
        out[path.stem] = {"summary": sc.name, "value": sc.to_json_dict()}
    return out


def _add_examples(schema: dict[str, Any], examples: dict[str, Any]) -> None:
    def body(path: str, method: str) -> dict[str, Any] | None:
        op = schema.get("paths", {}).get(path, {}).get(method)
        if not op or "requestBody" not in op:
            return None
        return op["requestBody"]["content"]["application/json"]  # type: ignore[no-any-return]

    if not examples:
        return
    first = next(iter(examples))
    if (b := body("/api/plan", "post")) is not None:
        b["examples"] = {
            **examples,
            "library_reference": {
                "summary": "a stored scenario with overrides (setting 2: pedestrians 200)",
                "value": {"scenario_id": f"builtin-{first}", "severity_table": "setting_2", "epsilon": 0.01},
            },
        }
    if (b := body("/api/scenarios", "post")) is not None:
        b["examples"] = examples
    if (b := body("/api/scenarios/{scenario_id}", "put")) is not None:
        b["examples"] = {k: {"summary": v["summary"], "value": {"scenario": v["value"], "base_revision": 1}}
                         for k, v in examples.items()}
    if (b := body("/api/severity-map", "post")) is not None:
        b["examples"] = {
            k: {"summary": f"{v['summary']}, t = 0.5 s, 0.5 m grid",
                "value": {"scenario": v["value"], "t": 0.5,
                          "grid": {"x": [-10.0, 60.0], "y": [-12.0, 12.0], "resolution": 0.5}}}
            for k, v in examples.items()
        }


def _apply_limits(schema: dict[str, Any], settings: Settings) -> None:
    """The service limits in the published schema: a client generated from it sends what is planned."""
    lim = settings.limits
    comps = schema.get("components", {}).get("schemas", {})
    if (obstacles := comps.get("Scenario", {}).get("properties", {}).get("obstacles")) is not None:
        obstacles["maxItems"] = min(obstacles.get("maxItems", lim.max_obstacles), lim.max_obstacles)
        obstacles["description"] = f"at most {lim.max_obstacles} (service limit CSPLAN_LIMITS__MAX_OBSTACLES)"
    for name in ("Horizon", "HorizonOverride"):
        props = comps.get(name, {}).get("properties", {})
        for field, top in (("steps", lim.max_steps), ("duration", lim.max_duration_s)):
            if field not in props:
                continue
            target = props[field]
            for alt in target.get("anyOf", [target]):
                if alt.get("type") in ("integer", "number"):
                    alt["maximum"] = min(alt.get("maximum", top), top)


def _document_body_errors(schema: dict[str, Any]) -> None:
    """Every operation with a JSON body can answer 400 (unreadable body), 413 (too large) and 415 (not JSON,
    see :func:`app.errors.install_error_handlers`): say so in each, routers of other areas included."""
    error = {"$ref": "#/components/schemas/ErrorOut"}
    if "ErrorOut" not in schema.get("components", {}).get("schemas", {}):
        return
    for item in schema.get("paths", {}).values():
        for op in item.values():
            content = op.get("requestBody", {}).get("content", {}) if isinstance(op, dict) else {}
            if "application/json" not in content:
                continue
            responses = op.setdefault("responses", {})
            for code, what in BODY_ERRORS.items():
                if code in (400, 413, 415) and str(code) not in responses:
                    responses[str(code)] = {"description": what["description"],
                                            "content": {"application/json": {"schema": error}}}


def _document_security(schema: dict[str, Any], settings: Settings) -> None:
    """Library writes need the bearer token only when the server sets one (``CSPLAN_API_TOKEN``):
    without it the schema declares no security, as the server asks for none."""
    if token_required(settings):
        return
    for item in schema.get("paths", {}).values():
        for op in item.values():
            if isinstance(op, dict):
                op.pop("security", None)
                for code in ("401",):
                    op.get("responses", {}).pop(code, None)
    schema.get("components", {}).pop("securitySchemes", None)


def create_app(settings: Settings | None = None, extra_lifespans: Sequence[Lifespan] = ()) -> FastAPI:
    """The service. Start-up migrates the database and starts the pool; shut-down stops both."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = await run_in_threadpool(ScenarioStore.open, settings.database_url, Path(settings.scenarios_dir),
                                        True, settings.db_connect_timeout_s)
        pool = pool_from_settings(settings)
        keep_freed_memory()  # freed arrays are reused by the next plan (no page faults on fresh memory)
        DEFAULT_POOL.start()  # the planner's helper processes start now, in the background, not at the first plan
        app.state.settings, app.state.store, app.state.pool = settings, store, pool
        app.state.plans = PlanRegistry(settings.plan_ids_size, settings.plan_ids_ttl_s)
        app.state.map_limiter = anyio.CapacityLimiter(settings.workers)  # severity maps, beside the pool
        app.state.maps_admitted = 0  # maps running or waiting for the limiter
        try:
            async with AsyncExitStack() as stack:
                for extra in (sweeps_lifespan, *extra_lifespans):
                    await stack.enter_async_context(extra(app))
                yield
        finally:
            pool.shutdown(wait=True)
            store.close()

    app = FastAPI(
        title="csplan",
        version=_app_version(),
        summary="Minimum-collision-severity path planner (Wang & Gerdts)",
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        openapi_url="/api/openapi.json",
        generate_unique_id_function=lambda route: route.name,  # stable operation ids for generated clients
    )
    app.state.settings = settings
    app.add_middleware(InternalErrors)
    app.add_middleware(BodyLimit, max_bytes=settings.limits.max_body_bytes)
    # plan results with candidates are large; level 1 compresses their JSON about as well as level 9 in a
    # fraction of the time (level 9 cost tens of ms per plan answer)
    app.add_middleware(GZipMiddleware, minimum_size=2048, compresslevel=1)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["*"],
                           expose_headers=["Retry-After", "X-Csplan-Cache", "Server-Timing", "X-Colour-Scale",
                                           "X-Colour-Scale-Min", "X-Colour-Scale-Max"])
    install_error_handlers(app)
    for r in (plan.router, severity.router, commonroad.router, scenarios.router, sweeps.router, meta.router):
        app.include_router(r, prefix="/api")

    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        """Swagger UI from the vendored files: works offline."""
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/api/openapi.json",
            title="csplan API",
            swagger_js_url="/static/swagger-ui/swagger-ui-bundle.js",
            swagger_css_url="/static/swagger-ui/swagger-ui.css",
            swagger_favicon_url="/static/swagger-ui/favicon-32x32.png",
            swagger_ui_parameters={"validatorUrl": None},  # no call to the online validator
        )

    @app.get("/", include_in_schema=False, response_model=None)
    def root() -> HTMLResponse | RedirectResponse:
        """The designer page (``static/index.html``) pointed at the designer's bound port; the API
        docs when the designer is off."""
        port = getattr(app.state, "designer_port", None)
        page = Path(settings.static_dir) / "index.html"
        if port is None or not page.is_file():
            return RedirectResponse("/docs")
        html = page.read_text(encoding="utf-8").replace(
            '<meta name="csplan-viser-port" content="">', f'<meta name="csplan-viser-port" content="{int(port)}">')
        return HTMLResponse(html, headers={"Cache-Control": "no-store"})

    examples = _examples(settings)
    base_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = base_openapi()
            _apply_limits(schema, settings)
            _document_body_errors(schema)
            _document_security(schema, settings)
            _add_examples(schema, examples)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


def _app_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("csplan")
    except PackageNotFoundError:
        return "0"
