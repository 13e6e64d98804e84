"""``/api/questionnaires``: choices between two planned paths, and the severity constants they imply
(``planner.choices``; docs/rest-api.md).

A questionnaire is made on one scenario (a library id, or a scenario in the body) for a list of
groups (kinds, or single obstacles by id): its pool of paths is planned under many severity tables,
and its pairs trade the groups against each other. Whoever has its id may answer it: making one
needs the server's token where ``CSPLAN_API_TOKEN`` is set; ``next``, ``answers`` and reading it need
only the id, and unknown ids count as wrong guesses of the client (429 when it guessed too often).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from datetime import datetime
from typing import Annotated, Any, TypeVar

from fastapi import APIRouter, Body, Path, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator, model_validator

from app.api.deps import SettingsDep, StoreDep
from app.questionnaires.service import QuestionnaireService, state_view
from app.questionnaires.store import QuestionnaireNotFound
from app.schemas import BODY_ERRORS, MAX_DB_INT, SCENARIO_OR_ID, WRITE_ERRORS, ErrorOut, TrajectoryOut
from app.security import WriteGuard, client_address, guess_limiter
from app.service import check_scenario
from planner import Scenario
from planner.choices.design import MAX_PAIRS
from planner.choices.model import Choice
from planner.model.scenario import json_numbers

router = APIRouter(prefix="/questionnaires", tags=["questionnaires"])
IdPath = Path(description="the id POST /api/questionnaires answered", max_length=40)
T = TypeVar("T")
GROUP_NAME_MAX = 64
MAX_ANSWERS = 1000


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class QuestionnaireBody(_Body):
    """A library scenario (``scenario_id`` and ``revision``?) or a scenario, and the questionnaire's design."""

    model_config = ConfigDict(json_schema_extra=SCENARIO_OR_ID)

    scenario: Scenario | None = Field(None, description="a scenario in the file format")
    scenario_id: str | None = Field(None, max_length=80, description="or a library scenario (builtin-scenario2 ...)")
    revision: int | None = Field(None, ge=1, le=MAX_DB_INT, description="default: the head revision")
    pairs: int = Field(12, ge=1, le=MAX_PAIRS, description=(
        "pairs to ask: a fixed questionnaire issues them all at once (fewer when the scenario offers fewer), "
        "an adaptive one one at a time"))
    groups: list[Annotated[str, Field(min_length=1, max_length=GROUP_NAME_MAX)]] | None = Field(
        None, max_length=64, description=(
            "the groups that share one constant each, the reference first: a kind (every obstacle of that kind not "
            "named on its own) or an obstacle id, e.g. [\"pedestrian\", \"car\", \"pedestrian_2\"] asks for the "
            "child of scenario 2 apart; default: one group per kind present, pedestrians first"))
    adaptive: StrictBool = Field(False, description=(
        "true: each next pair is the one the answers so far are least sure of (planned when asked for)"))

    _numbers = field_validator("pairs", "revision", mode="before")(json_numbers)

    @model_validator(mode="after")
    def _one_scenario(self) -> QuestionnaireBody:
        if (self.scenario is None) == (self.scenario_id is None):
            raise ValueError("give either scenario or scenario_id")
        return self


class AnswerIn(_Body):
    pair_id: str = Field(min_length=1, max_length=16, description="a pair the questionnaire issued (p1, p2, ...)")
    choice: Choice = Field(description="the path chosen, or either: both are equally bad")


class AnswersBody(_Body):
    answers: list[AnswerIn] = Field(max_length=MAX_ANSWERS, description=(
        "answers to issued pairs; a pair answered again (here or before) keeps the last answer; "
        "[] just gives the estimate"))


class PathOut(BaseModel):
    trajectory: TrajectoryOut
    manoeuvre: str = Field(description="the path's manoeuvre class, e.g. 'right of static_car_3'")
    severity_by_group: dict[str, float] = Field(description=(
        "S_k per group: sum over the group's obstacles of the integral of (V_r f_i)^2 dt, per unit of C^2, "
        "so J1 = sum_k C_k^2 S_k + fixed_j1 (eq. 12)"))
    fixed_j1: float = Field(description="J1 of the obstacles in no group, at the scenario's constants")


class PairOut(BaseModel):
    pair_id: str
    a: PathOut
    b: PathOut


class NextPairOut(PairOut):
    answered: int = Field(description="pairs answered so far")
    remaining: int = Field(description="pairs left up to the questionnaire's size, this one included (0 past it)")


class RatioOut(BaseModel):
    ratio: float = Field(description="posterior median of C_group / C_reference")
    low: float = Field(description="lower end of the central interval (level)")
    high: float = Field(description="upper end of the central interval (level)")
    constant: float = Field(description="ratio times the reference's constant in the scenario")


class EstimateOut(BaseModel):
    estimate: dict[str, RatioOut] = Field(description="per group; the reference's ratio is 1")
    reference: str
    tau: float = Field(description="the choice model's noise: J1 differences far below it are coin tosses")
    explained: float = Field(description="share of answers the constants fitted to the other answers reproduce")
    explained_in_sample: float = Field(description="share of answers the fit to all of them reproduces")
    n: int = Field(description="answers the estimate is based on")
    level: float = Field(description="probability inside [low, high]")


class QuestionnaireCreated(BaseModel):
    id: str = Field(description="the questionnaire's id (22 characters): whoever has it may answer")
    reference: str = Field(description="the group whose constant stays the scenario's; the others are ratios to it")
    groups: list[str]
    adaptive: bool
    size: int = Field(description="pairs it asks (an adaptive questionnaire's next may go on past it)")
    pairs: list[PairOut] = Field(description="a fixed questionnaire's pairs, or an adaptive one's first")


class AnswerOut(BaseModel):
    pair_id: str
    choice: Choice
    answered_at: datetime


class QuestionnaireOut(QuestionnaireCreated):
    pairs: list[PairOut] = Field(description="every pair issued so far")
    scenario_source: str = Field(description="library id@revision, or 'body'")
    scenario: dict[str, Any] = Field(description="the scenario (file format) the paths were planned on")
    created_at: datetime
    updated_at: datetime
    answers: list[AnswerOut] = Field(description="the last answer of each answered pair, in issue order")
    answered: int
    remaining: int
    estimate: EstimateOut | None = Field(description="the estimate over the answers (null before the first)")


_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorOut, "description": "no questionnaire with this id"},
    429: {"model": ErrorOut, "description": "too many unknown ids from this address (see Retry-After)"},
}
_BUSY: dict[int | str, dict[str, Any]] = {
    503: {"model": ErrorOut, "description": "the solve queue is full (see Retry-After), or the database is down"},
}


def _service(request: Request) -> QuestionnaireService:
    return request.app.state.questionnaires  # type: ignore[no-any-return]


def _guarded(request: Request, call: Callable[[], T]) -> T:
    """``call()``, where an unknown questionnaire counts as one wrong guess of the client."""
    limiter, who = guess_limiter(request), client_address(request)
    limiter.check(who)
    try:
        return call()
    except QuestionnaireNotFound:
        limiter.failed(who)
        raise


@router.post("", status_code=status.HTTP_201_CREATED, summary="Make a questionnaire", dependencies=[WriteGuard],
             response_model=QuestionnaireCreated, responses={
                 **BODY_ERRORS, **WRITE_ERRORS, **_BUSY,
                 404: {"model": ErrorOut, "description": "unknown scenario_id or revision"}})
async def create_questionnaire(body: Annotated[QuestionnaireBody, Body()], request: Request,
                               settings: SettingsDep, store: StoreDep) -> JSONResponse:
    """Plan the scenario's pool of paths (about 20 plans: seconds) and pick the pairs: a fixed
    questionnaire answers all of them, an adaptive one its first. 422 names a bad ``groups.i``, and
    the scenario field when its paths offer no trade between the groups."""
    if body.scenario is not None:
        scenario, source, field = body.scenario, "body", "scenario"
        check_scenario(scenario, settings.limits, "scenario.")
    else:
        assert body.scenario_id is not None
        stored = await run_in_threadpool(store.get, body.scenario_id, body.revision)
        assert stored.scenario is not None
        scenario, source, field = stored.scenario, f"{stored.id}@{stored.revision}", "scenario_id"
    service = _service(request)
    await run_in_threadpool(service.grouping, scenario, body.groups)  # a bad group: 422 before any plan
    made = await asyncio.wrap_future(service.create(scenario, body.pairs, body.groups, body.adaptive, source, field))
    return JSONResponse(made, status_code=201, headers={"Cache-Control": "no-store"})


@router.get("/{questionnaire_id}", summary="A questionnaire's state", response_model=QuestionnaireOut,
            responses=_ERRORS)
async def get_questionnaire(questionnaire_id: Annotated[str, IdPath], request: Request) -> JSONResponse:
    """Its groups, size, every pair issued, the answers so far and, once there are any, the estimate."""
    service = _service(request)
    view = await run_in_threadpool(lambda: state_view(_guarded(request, lambda: service.get(questionnaire_id))))
    return JSONResponse(view, headers={"Cache-Control": "no-store"})


@router.get("/{questionnaire_id}/next", summary="The next pair to answer", response_model=NextPairOut,
            responses={**_ERRORS, **_BUSY, 409: {"model": ErrorOut, "description": (
                "every pair is answered: POST .../answers gives the estimate")}})
async def next_pair(questionnaire_id: Annotated[str, IdPath], request: Request) -> JSONResponse:
    """The first issued pair without an answer; else, adaptive, a new pair planned about the current
    estimate (2 plans), up to 60 pairs: a participant may go on past the size (``remaining`` is 0
    there). 409 when no pair is left."""
    service = _service(request)
    got = await run_in_threadpool(_guarded, request, lambda: service.next_pair(questionnaire_id))
    pair = got if isinstance(got, dict) else await asyncio.wrap_future(got)
    return JSONResponse(pair, headers={"Cache-Control": "no-store"})


@router.post("/{questionnaire_id}/answers", summary="Answer pairs; the estimate", response_model=EstimateOut,
             responses={**BODY_ERRORS, **_ERRORS})
async def post_answers(questionnaire_id: Annotated[str, IdPath], body: Annotated[AnswersBody, Body()],
                       request: Request) -> JSONResponse:
    """Store the answers (they accumulate; a pair answered again keeps the last answer) and give the
    estimate of the constants over all of them. 422 names ``answers.i.pair_id`` for a pair that was
    never issued (then nothing is stored)."""
    given = [(a.pair_id, a.choice) for a in body.answers]
    service = _service(request)
    out = await run_in_threadpool(_guarded, request, lambda: service.answer(questionnaire_id, given))
    return JSONResponse(out, headers={"Cache-Control": "no-store"})
