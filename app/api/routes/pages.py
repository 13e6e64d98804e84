"""The two pages outside the schema: ``/docs`` (Swagger UI, offline) and ``/`` (the designer's page)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, RedirectResponse

from app.start_page import start_page

router = APIRouter(include_in_schema=False)


@router.get("/docs")
def docs(request: Request) -> HTMLResponse:
    """Swagger UI from the vendored files: works offline."""
    return get_swagger_ui_html(
        openapi_url=request.app.openapi_url or "/api/openapi.json",
        title="csplan API",
        swagger_js_url="/static/swagger-ui/swagger-ui-bundle.js",
        swagger_css_url="/static/swagger-ui/swagger-ui.css",
        swagger_favicon_url="/static/swagger-ui/favicon-32x32.png",
        swagger_ui_parameters={"validatorUrl": None},  # no call to the online validator
    )


@router.get("/", response_model=None)
def root(request: Request) -> HTMLResponse | RedirectResponse:
    """The designer page (``static/index.html``) pointed at the designer's bound port; the API
    docs when the designer is off."""
    port = getattr(request.app.state, "designer_port", None)
    html = start_page(request.app.state.settings.static_dir, port) if port is not None else None
    if html is None:
        return RedirectResponse("/docs")
    return HTMLResponse(html, headers={"Cache-Control": "no-store"})
