"""Every error -> HTTP status mapping of the service, in one place, plus the body-size limit."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import OperationalError
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.jobs import SweepNotFound, SweepsBusy
from app.pool import PoolClosed, PoolFull
from app.schemas import REF_TAG, SCENARIO_TAG, WRAPPED_TAG
from app.service import LimitExceeded
from app.store import BuiltinReadOnly, NotFound, RevisionConflict, StoreCorrupt
from planner import CapacityError, ScenarioError

log = logging.getLogger(__name__)
_TAGS = {SCENARIO_TAG, REF_TAG, WRAPPED_TAG}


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


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": validation_items(list(exc.errors()))}, status_code=422)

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

    @app.exception_handler(OperationalError)
    async def _db_down(_: Request, exc: OperationalError) -> JSONResponse:
        log.error("database unavailable: %s", exc)
        return JSONResponse({"detail": "the database is unavailable; try again shortly"}, status_code=503,
                            headers={"Retry-After": "5"})

    @app.exception_handler(StoreCorrupt)
    async def _corrupt(_: Request, exc: StoreCorrupt) -> JSONResponse:
        log.error("corrupt revision: %s", exc)
        return JSONResponse({"detail": str(exc)}, status_code=500)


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
