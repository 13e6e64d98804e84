"""Every error -> HTTP status mapping of the service, in one place (:data:`HANDLERS`)."""

from __future__ import annotations

import logging
import re
from collections.abc import Awaitable, Callable
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.imports import ImportsBusy
from app.jobs import SweepNotFound, SweepsBusy
from app.plans import UnknownPlan
from app.pool import NonFiniteResult, PoolClosed, PoolFull
from app.questionnaires.service import AllAnswered
from app.questionnaires.store import AnswersRejected, QuestionnaireNotFound
from app.rooms.store import RoomConflict, RoomNotFound
from app.schemas import PLAN_TAG, REF_TAG, SCENARIO_TAG, WRAPPED_TAG
from app.security import TooManyGuesses
from app.service import LimitExceeded
from app.store import BuiltinReadOnly, NotDeleted, NotFound, RevisionConflict, StoreCorrupt
from planner import CapacityError, MissingExtra, ScenarioError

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


async def _http(request: Request, exc: StarletteHTTPException) -> Response:
    """FastAPI's own HTTP errors, with what was wrong with an undecodable body (400) and every
    method of the path in ``Allow`` (405)."""
    if exc.status_code == 400 and exc.detail == PARSE_FAILED:
        return JSONResponse({"detail": body_parse_problem(request, exc.__cause__)}, status_code=400,
                            headers=dict(exc.headers or {}))
    headers = dict(exc.headers or {})
    if exc.status_code == 405:
        headers["Allow"] = ", ".join(allowed_methods(request.app, request.url.path)) or headers.get("Allow", "")
    return await http_exception_handler(request, StarletteHTTPException(exc.status_code, exc.detail, headers))


async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
    """Invalid input: 422 with one item per problem; 415 when a body was not sent as JSON."""
    content_type = request.headers.get("content-type")
    if (request.method in ("POST", "PUT", "PATCH") and not _is_json(content_type)
            and any(tuple(e.get("loc", ()))[:1] == ("body",) for e in exc.errors())):
        said = f"this request said {content_type!r}" if content_type else "this request had no Content-Type"
        return JSONResponse({"detail": f"send the body as JSON with 'Content-Type: application/json' ({said})"},
                            status_code=415)
    return JSONResponse({"detail": validation_items(list(exc.errors()))}, status_code=422)


async def _not_found(_: Request, exc: Exception) -> JSONResponse:
    """An unknown scenario, revision, plan id or sweep."""
    return JSONResponse({"detail": str(exc)}, status_code=404)


async def _room_conflict(_: Request, exc: RoomConflict) -> JSONResponse:
    """A room whose phase (or state) does not allow the request, or a name taken in it."""
    return JSONResponse({"detail": str(exc)}, status_code=409)


async def _all_answered(_: Request, exc: AllAnswered) -> JSONResponse:
    """A questionnaire with no pair left to answer."""
    return JSONResponse({"detail": str(exc)}, status_code=409)


async def _answers(_: Request, exc: AnswersRejected) -> JSONResponse:
    """Answers to pairs a questionnaire never issued, or a scenario whose paths offer no trade between the groups."""
    return JSONResponse({"detail": _problems(exc.problems, "questionnaire")}, status_code=422)


async def _read_only(_: Request, exc: BuiltinReadOnly) -> JSONResponse:
    """A write to one of the paper's built-in scenarios."""
    return JSONResponse({"detail": str(exc)}, status_code=403)


async def _conflict(_: Request, exc: RevisionConflict) -> JSONResponse:
    """A write based on a revision that is no longer the head: both revisions in the body."""
    return JSONResponse({"detail": str(exc), "head_revision": exc.head_revision,
                         "base_revision": exc.base_revision}, status_code=409)


async def _not_deleted(_: Request, exc: NotDeleted) -> JSONResponse:
    """Undelete of a live scenario."""
    return JSONResponse({"detail": str(exc)}, status_code=409)


async def _scenario(_: Request, exc: ScenarioError) -> JSONResponse:
    """A scenario the planner refuses: one item per problem."""
    return JSONResponse({"detail": _problems(exc.problems, "scenario")}, status_code=422)


async def _limit(_: Request, exc: LimitExceeded) -> JSONResponse:
    """Input beyond a service limit (``Settings.limits``)."""
    return JSONResponse({"detail": _problems(exc.problems, "limit")}, status_code=422)


async def _capacity(_: Request, exc: CapacityError) -> JSONResponse:
    """More obstacles than the planner's compiled problems hold."""
    return JSONResponse({"detail": _problems([("obstacles", str(exc))], "capacity")}, status_code=422)


async def _non_finite(_: Request, exc: NonFiniteResult) -> JSONResponse:
    """A plan whose result holds NaN or infinity (logged: the planner should not return one)."""
    log.error("non-finite plan result at %s", exc.path)
    return JSONResponse({"detail": _problems([("", str(exc))], "non_finite")}, status_code=422)


async def _busy(_: Request, exc: PoolFull | SweepsBusy | ImportsBusy) -> JSONResponse:
    """The solve queue, the sweeps or the imports are full: try again after the error's ``retry_after_s``."""
    return JSONResponse({"detail": str(exc)}, status_code=503, headers={"Retry-After": str(exc.retry_after_s)})


async def _too_many_guesses(_: Request, exc: TooManyGuesses) -> JSONResponse:
    """Too many wrong tokens or keys from one address: wait ``Retry-After`` seconds (it doubles)."""
    return JSONResponse({"detail": str(exc)}, status_code=429, headers={"Retry-After": str(exc.retry_after_s)})


async def _closed(_: Request, exc: PoolClosed) -> JSONResponse:
    """The solve pool is shutting down."""
    return JSONResponse({"detail": str(exc)}, status_code=503, headers={"Retry-After": "5"})


async def _db_down(_: Request, exc: DBAPIError) -> JSONResponse:
    """The database did not answer (503; plans of a scenario in the body still work); any other
    database error is a 500."""
    if not (isinstance(exc, (OperationalError, InterfaceError)) or exc.connection_invalidated):
        log.exception("database error", exc_info=exc)
        return JSONResponse({"detail": f"database error ({type(exc.orig).__name__})"}, status_code=500)
    log.error("database unavailable: %s", db_error_text(exc))
    return JSONResponse({"detail": f"the scenario library's database is unavailable ({db_error_text(exc)}); "
                                   f"plans of a scenario sent in the body still work; try again shortly"},
                        status_code=503, headers={"Retry-After": str(DB_RETRY_AFTER_S)})


async def _db_busy(_: Request, exc: PoolTimeout) -> JSONResponse:
    """No database connection came free in time."""
    log.error("no database connection free: %s", exc)
    return JSONResponse({"detail": "the scenario library's database did not answer in time; try again shortly"},
                        status_code=503, headers={"Retry-After": str(DB_RETRY_AFTER_S)})


async def _corrupt(_: Request, exc: StoreCorrupt) -> JSONResponse:
    """A stored revision that no longer reads as a scenario."""
    log.error("corrupt revision: %s", exc)
    return JSONResponse({"detail": str(exc)}, status_code=500)


async def _missing_extra(_: Request, exc: MissingExtra) -> JSONResponse:
    return JSONResponse({"detail": str(exc), "extra": exc.extra}, status_code=501)


Handler = Callable[[Request, Any], Awaitable[Response]]

HANDLERS: tuple[tuple[type[Exception], Handler], ...] = (
    (StarletteHTTPException, _http),  # 400 undecodable body, 405 with Allow, the rest as FastAPI answers them
    (RequestValidationError, _validation),  # 415, 422
    (UnknownPlan, _not_found),  # 404
    (NonFiniteResult, _non_finite),  # 422
    (ScenarioError, _scenario),  # 422
    (LimitExceeded, _limit),  # 422
    (CapacityError, _capacity),  # 422
    (MissingExtra, _missing_extra),  # 501
    (NotFound, _not_found),  # 404
    (RevisionConflict, _conflict),  # 409
    (NotDeleted, _not_deleted),  # 409
    (BuiltinReadOnly, _read_only),  # 403
    (PoolFull, _busy),  # 503
    (SweepsBusy, _busy),  # 503
    (ImportsBusy, _busy),  # 503
    (SweepNotFound, _not_found),  # 404
    (PoolClosed, _closed),  # 503
    (TooManyGuesses, _too_many_guesses),  # 429
    (RoomNotFound, _not_found),  # 404
    (RoomConflict, _room_conflict),  # 409
    (QuestionnaireNotFound, _not_found),  # 404
    (AllAnswered, _all_answered),  # 409
    (AnswersRejected, _answers),  # 422
    (DBAPIError, _db_down),  # 503 or 500
    (PoolTimeout, _db_busy),  # 503
    (StoreCorrupt, _corrupt),  # 500
)
"""Which handler answers which error, with the status it answers."""


def install_error_handlers(app: FastAPI) -> None:
    """Register every handler of :data:`HANDLERS` on ``app``."""
    for error, handler in HANDLERS:
        app.add_exception_handler(error, handler)
