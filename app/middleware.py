"""The service's ASGI middleware, outermost last: the last-resort 500, the body-size limit, the
security headers, gzip and CORS."""

from __future__ import annotations

import logging

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.settings import Settings

log = logging.getLogger(__name__)
EXPOSED_HEADERS = ["Retry-After", "X-Csplan-Cache", "Server-Timing", "X-Colour-Scale", "X-Colour-Scale-Min",
                   "X-Colour-Scale-Max"]
"""Response headers a browser client on another origin may read."""
SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),  # a CSV or JSON answer is never run as a page or script
    (b"referrer-policy", b"no-referrer"),
    (b"x-frame-options", b"DENY"),  # no other site frames the API, /docs or the start page
]
"""Headers of every answer of the service (the designer's own port is viser's)."""


def install_middleware(app: FastAPI, settings: Settings) -> None:
    """Each request passes CORS (when ``settings.cors_origins`` names any), gzip, the security
    headers, the body limit and the last-resort 500, in this order (``add_middleware`` puts each
    new one outside the last)."""
    app.add_middleware(InternalErrors)
    app.add_middleware(BodyLimit, max_bytes=settings.limits.max_body_bytes)
    app.add_middleware(SecurityHeaders)
    # plan results with candidates are large: level 1 compresses their JSON about as well as level 9
    # for a fraction of the time (see docs/performance.md, 'gzip level of the service')
    app.add_middleware(GZipMiddleware, minimum_size=2048, compresslevel=1)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["*"], expose_headers=EXPOSED_HEADERS)


class SecurityHeaders:
    """ASGI middleware: :data:`SECURITY_HEADERS` on every HTTP answer."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), *SECURITY_HEADERS]
            await send(message)

        await self.app(scope, receive, with_headers)


class InternalErrors:
    """ASGI middleware: an unexpected exception answers 500 with a JSON body and is logged, without
    re-raising, so the server keeps the client's keep-alive connection (Starlette's own handler
    re-raises, and the next request on that connection is reset)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        except Exception as err:
            log.exception("unhandled error on %s %s", scope.get("method"), scope.get("path"))
            if started:
                raise
            resp = JSONResponse({"detail": f"internal server error ({type(err).__name__}); it is logged"},
                                status_code=500)
            await resp(scope, receive, send)


class BodyLimit:
    """ASGI middleware: a request body over ``max_bytes`` answers 413 before the app reads it.

    Bodies are small (at most ``max_bytes``), so it buffers the body and replays it to the app.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS", "DELETE"):
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > self.max_bytes:
                    await self._too_large(scope, receive, send)
                    return
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            body = message.get("body", b"")
            size += len(body)
            if size > self.max_bytes:
                await self._too_large(scope, receive, send)
                return
            chunks.append(body)
            more = message.get("more_body", False)
        whole = b"".join(chunks)
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": whole, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _too_large(self, scope: Scope, receive: Receive, send: Send) -> None:
        resp = JSONResponse({"detail": f"request body larger than {self.max_bytes} bytes (service limit)"},
                            status_code=413)
        await resp(scope, receive, send)
