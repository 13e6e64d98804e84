"""Every error -> HTTP status mapping of the service, in one place, plus the body-size limit."""

from __future__ import annotations

import logging
import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.jobs import SweepNotFound, SweepsBusy
from app.plans import UnknownPlan
from app.pool import NonFiniteResult, PoolClosed, PoolFull
from app.schemas import PLAN_TAG, REF_TAG, SCENARIO_TAG, WRAPPED_TAG
from app.service import LimitExceeded
from app.store import BuiltinReadOnly, NotDeleted, NotFound, RevisionConflict, StoreCorrupt
from planner import CapacityError, ScenarioError

log = logging.getLogger(__name__)
_TAGS = {SCENARIO_TAG, REF_TAG, WRAPPED_TAG, PLAN_TAG}
DB_RETRY_AFTER_S = 5


def db_error_text(err: BaseException) -> str:
    """One line saying why the database did not answer (the driver's first line, no SQL)."""
    orig = getattr(err, "orig", None) or err
    first = str(orig).strip().splitlines()[0] if str(orig).strip() else ""
    return f"{type(orig).__name__}: {first}"[:300]


def _is_json(content_type: str | None) -> bool:
    if not content_type:
        return False  # FastAPI (strict_content_type) does not read a body without a content type as JSON
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


def _clean_loc(loc: tuple[Any, ...] | list[Any]) -> list[str | int]:
    out: list[str | int] = []
    for i, part in enumerate(loc):
        if i == 0 and part in ("body", "query", "path", "header"):
            continue
        if isinstance(part, str) and (part in _TAGS or part.startswith(("function-", "tuple["))):
            continue
        out.append(part)
    return out


def validation_items(errors: list[dict[str, Any]], where: str = "body") -> list[dict[str, Any]]:
    """pydantic errors -> ``[{path, msg, type, loc}]`` with paths like ``obstacles.2.length``."""
    items: list[dict[str, Any]] = []
    for e in errors:
        if e.get("type") == "json_invalid":  # loc is (body, character offset)
            pos = e.get("loc", ("", 0))[-1]
            error = (e.get("ctx") or {}).get("error", "")
            items.append({"path": "", "msg": f"invalid JSON at character {pos}: {error}".rstrip(": "),
                          "type": "json_invalid", "loc": []})
            continue
        loc = _clean_loc(list(e.get("loc", ())))
        msg = str(e.get("msg", "")).removeprefix("Value error, ")
        head = msg.split(":", 1)[0]
        if ":" in msg and " " not in head and "." in head:  # a model validator naming a sub-path
            sub, msg = msg.split(":", 1)
            parts: list[str | int] = [int(p) if p.isdigit() else p for p in sub.split(".")]
            loc = loc + parts if not loc or str(loc[-1]) != str(parts[0]) else loc[:-1] + parts
            msg = msg.strip()
        if e.get("loc", ("",))[0] == "query":
            loc = ["query", *loc]
        items.append({"path": ".".join(str(p) for p in loc), "msg": msg, "type": str(e.get("type", "")),
                      "loc": loc})
    return items


def _problems(problems: list[tuple[str, str]], kind: str) -> list[dict[str, Any]]:
    return [{"path": p, "msg": m, "type": kind, "loc": [int(s) if s.isdigit() else s for s in p.split(".") if s]}
            for p, m in problems]


def allowed_methods(app: FastAPI, path: str) -> list[str]:
    """Every method the published schema documents at ``path`` (one route per method, so the
    route that answered 405 only knows its own)."""
    paths = app.openapi().get("paths", {})
    for template, item in sorted(paths.items(), key=lambda kv: "{" in kv[0]):  # literal paths first
        pattern = "^" + re.sub(r"\\{[^/]+?\\}", "[^/]+", re.escape(template)) + "$"
        if re.match(pattern, path):
            return sorted(m.upper() for m in item if m in HTTP_METHODS)
    return []


HTTP_METHODS = ("get", "put", "post", "delete", "options", "head", "patch", "trace")


PARSE_FAILED = "There was an error parsing the body"  # FastAPI's 400 where decoding the JSON body raised


def body_parse_problem(request: Request, cause: BaseException | None) -> str:
    """What was wrong with a JSON body that FastAPI could not decode (its ``PARSE_FAILED`` 400
    says only that): a content encoding, bytes that are not UTF-8, nesting too deep for the
    decoder, an integer too long to convert."""
    encoding = request.headers.get("content-encoding", "").strip().lower()
    if encoding and encoding != "identity":
        return f"Content-Encoding {encoding!r} is not supported: send the JSON body uncompressed"
    if isinstance(cause, RecursionError):
        return "the JSON body is nested too deeply to decode"
    if isinstance(cause, UnicodeDecodeError):
        return f"the body is not UTF-8 text (byte {cause.start}): send it as UTF-8 JSON"
    if isinstance(cause, ValueError) and "digits" in str(cause):
        return f"a number in the JSON body has too many digits ({cause})"
    return f"the JSON body could not be decoded ({type(cause).__name__}: {cause})" if cause else PARSE_FAILED


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 400 and exc.detail == PARSE_FAILED:
            return JSONResponse({"detail": body_parse_problem(request, exc.__cause__)}, status_code=400,
                                headers=dict(exc.headers or {}))
        headers = dict(exc.headers or {})
        if exc.status_code == 405:
            headers["Allow"] = ", ".join(allowed_methods(app, request.url.path)) or headers.get("Allow", "")
        return await http_exception_handler(request, StarletteHTTPException(exc.status_code, exc.detail, headers))

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        content_type = request.headers.get("content-type")
        if (request.method in ("POST", "PUT", "PATCH") and not _is_json(content_type)
                and any(tuple(e.get("loc", ()))[:1] == ("body",) for e in exc.errors())):
            return JSONResponse({"detail": f"send the body as JSON with 'Content-Type: application/json' "
                                           f"(this request said {content_type!r})" if content_type else
                                           "send the body as JSON with 'Content-Type: application/json' "
                                           "(this request had no Content-Type)"}, status_code=415)
        return JSONResponse({"detail": validation_items(list(exc.errors()))}, status_code=422)

    @app.exception_handler(UnknownPlan)
    async def _unknown_plan(_: Request, exc: UnknownPlan) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(NonFiniteResult)
    async def _non_finite(_: Request, exc: NonFiniteResult) -> JSONResponse:
        log.error("non-finite plan result at %s", exc.path)
        return JSONResponse({"detail": _problems([("", str(exc))], "non_finite")}, status_code=422)

    @app.exception_handler(ScenarioError)
    async def _scenario(_: Request, exc: ScenarioError) -> JSONResponse:
        return JSONResponse({"detail": _problems(exc.problems, "scenario")}, status_code=422)

    @app.exception_handler(LimitExceeded)
    async def _limit(_: Request, exc: LimitExceeded) -> JSONResponse:
        return JSONResponse({"detail": _problems(exc.problems, "limit")}, status_code=422)

    @app.exception_handler(CapacityError)
    async def _capacity(_: Request, exc: CapacityError) -> JSONResponse:
        return JSONResponse({"detail": _problems([("obstacles", str(exc))], "capacity")}, status_code=422)

    @app.exception_handler(NotFound)
    async def _not_found(_: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(RevisionConflict)
    async def _conflict(_: Request, exc: RevisionConflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc), "head_revision": exc.head_revision,
                             "base_revision": exc.base_revision}, status_code=409)

    @app.exception_handler(NotDeleted)
    async def _not_deleted(_: Request, exc: NotDeleted) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(BuiltinReadOnly)
    async def _read_only(_: Request, exc: BuiltinReadOnly) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=403)

    @app.exception_handler(PoolFull)
    async def _full(_: Request, exc: PoolFull) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=503, headers={"Retry-After": str(exc.retry_after_s)})

    @app.exception_handler(SweepsBusy)
    async def _sweeps_busy(_: Request, exc: SweepsBusy) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=503, headers={"Retry-After": str(exc.retry_after_s)})

    @app.exception_handler(SweepNotFound)
    async def _sweep_not_found(_: Request, exc: SweepNotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(PoolClosed)
    async def _closed(_: Request, exc: PoolClosed) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=503, headers={"Retry-After": "5"})

    @app.exception_handler(DBAPIError)
    async def _db_down(_: Request, exc: DBAPIError) -> JSONResponse:
        if not (isinstance(exc, (OperationalError, InterfaceError)) or exc.connection_invalidated):
            log.exception("database error", exc_info=exc)
            return JSONResponse({"detail": f"database error ({type(exc.orig).__name__})"}, status_code=500)
        log.error("database unavailable: %s", db_error_text(exc))
        return JSONResponse({"detail": f"the scenario library's database is unavailable ({db_error_text(exc)}); "
                                       f"plans of a scenario sent in the body still work; try again shortly"},
                            status_code=503, headers={"Retry-After": str(DB_RETRY_AFTER_S)})

    @app.exception_handler(PoolTimeout)
    async def _db_busy(_: Request, exc: PoolTimeout) -> JSONResponse:
        log.error("no database connection free: %s", exc)
        return JSONResponse({"detail": "the scenario library's database did not answer in time; try again shortly"},
                            status_code=503, headers={"Retry-After": str(DB_RETRY_AFTER_S)})

    @app.exception_handler(StoreCorrupt)
    async def _corrupt(_: Request, exc: StoreCorrupt) -> JSONResponse:
        log.error("corrupt revision: %s", exc)
        return JSONResponse({"detail": str(exc)}, status_code=500)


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
