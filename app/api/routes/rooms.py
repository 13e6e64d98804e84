"""``/api/rooms``: workshop rooms. A facilitator makes a room on one scenario, participants join
and submit their weights, and from ``reveal`` on the room sees what everyone's weights decide.

Who may do what:
- making a room needs the server's token where ``CSPLAN_API_TOKEN`` is set;
- the facilitator's key (header ``X-Facilitator-Key``, or ``?key=`` on the report links) changes
  the phase and the round, previews the results and downloads the reports;
- a participant's key (header ``X-Participant-Key``) submits that participant's weights, reads
  the room's pairs of paths and answers them (phase ``choose``).

A wrong key is a 403, an unknown code a 404, a request the phase does not allow a 409; repeated
wrong codes or keys from one address are a 429.
"""

from __future__ import annotations

import asyncio
import unicodedata
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Header, HTTPException, Path, Query, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, field_validator, model_validator

from app.api.deps import SettingsDep, StoreDep
from app.rooms.choose import PairsPending
from app.rooms.heatmap_scale import SCALE_UNITS, check_scale_top
from app.rooms.service import RoomService, plan_out
from app.rooms.store import NAME_MAX, RESULTS_HIDDEN, Room, RoomNotFound, normal_code, valid_code
from app.schemas import BODY_ERRORS, MAX_DB_INT, WRITE_ERRORS, ErrorOut, _Body, one_of
from app.security import WriteGuard, client_address, guess_limiter
from app.service import check_scenario
from planner import Scenario
from planner.choices.model import Choice
from planner.model.presets import ObstacleKind
from planner.model.scenario import Principle

router = APIRouter(prefix="/rooms", tags=["rooms"])
CodePath = Path(description="the room's 6-character code", max_length=12)
FACILITATOR_HEADER = "X-Facilitator-Key"
PARTICIPANT_HEADER = "X-Participant-Key"
C = Annotated[float, Field(ge=0.0, le=10000.0)]
Phase = Literal["lobby", "weigh", "choose", "reveal", "closed"]
MAX_ANSWERS = 200


def _scale_top(value: Any) -> Any:
    """A top is a JSON number (not a string: :func:`check_scale_top` says what else it is not); null: the preset's."""
    if value is None:
        return None
    if isinstance(value, str):
        raise ValueError(f"heatmap_scale: must be a JSON number of {SCALE_UNITS} or null, not a string")
    return check_scale_top(value, "heatmap_scale")


HeatmapScale = Annotated[float | None, BeforeValidator(_scale_top), Field(description=(
    f"the top of every tab's heat-map colour scale [{SCALE_UNITS}], the same for everyone in the room; null: the "
    "severity preset's (its largest C at the ego's top speed)"))]


class RoomBody(_Body):
    """A library scenario (``scenario_id`` and ``revision``?) or a scenario, and a title."""

    model_config = ConfigDict(json_schema_extra=one_of(("scenario", "object"), ("scenario_id", "string")))

    scenario: Scenario | None = Field(None, description="a scenario in the file format")
    scenario_id: str | None = Field(None, max_length=80, description="or a library scenario (builtin-scenario2 ...)")
    revision: int | None = Field(None, ge=1, le=MAX_DB_INT, description="default: the head revision")
    title: str | None = Field(None, max_length=200, description="default: the scenario's name")
    heatmap_scale: HeatmapScale = None

    @model_validator(mode="after")
    def _one_scenario(self) -> RoomBody:
        if (self.scenario is None) == (self.scenario_id is None):
            raise ValueError("give either scenario or scenario_id")
        return self


class RoomCreated(BaseModel):
    code: str = Field(description="6 characters; participants join with it")
    facilitator_key: str = Field(description="shown only here: phases, rounds, previews and reports need it")
    join_url: str = Field(description="the designer page participants open")
    facilitator_url: str = Field(description="the designer page of the facilitator (holds the key: keep it)")


class RoomOut(BaseModel):
    code: str
    title: str
    phase: Phase
    round: int
    scenario: dict[str, Any] = Field(description="the room's scenario (file format), fixed when the room was made")
    participants: int = Field(description="how many have joined")
    submitted: int = Field(description="how many have submitted in the current round")
    answered: int = Field(description="how many have answered at least one pair in the current round")
    pairs_ready: bool = Field(description="whether the current round's pairs are made (phase 'choose')")
    heatmap_scale: HeatmapScale


class HeatmapScaleBody(_Body):
    heatmap_scale: HeatmapScale


class JoinBody(_Body):
    name: str = Field(min_length=1, max_length=NAME_MAX, description=f"1-{NAME_MAX} characters, unique in the room")

    @field_validator("name")
    @classmethod
    def _printable(cls, v: str) -> str:
        v = " ".join(v.split())
        if not v:
            raise ValueError("a name needs at least one character that is not a space")
        if any(unicodedata.category(ch).startswith("C") for ch in v):
            raise ValueError("a name cannot hold control or invisible format characters")
        return v


class Joined(BaseModel):
    participant_id: str
    participant_key: str = Field(description="shown only here: submitting needs it (header X-Participant-Key)")


class PhaseBody(_Body):
    phase: Phase = Field(description=(
        "lobby: people join; weigh: they submit; choose: they answer the room's pairs of paths; reveal: everyone "
        "sees the results; closed: read only"))


class SubmissionBody(_Body):
    severity_table: dict[ObstacleKind, C] = Field(
        description="C per kind, e.g. {\"pedestrian\": 40, \"car\": 20}; kinds not given keep the room's value")
    severity: dict[Annotated[str, Field(max_length=64)], C] | None = Field(
        None, max_length=1000, description="C of single obstacles by id, e.g. {\"pedestrian_2\": 200} for a child")
    comment: str | None = Field(None, max_length=2000, description="why, in a sentence (goes into the report)")
    principle: Principle | None = Field(None, description=(
        "whose harm counts in your plan: 'total' (everyone's harm counts: the sum of every obstacle's severity, "
        "eq. 12) or 'worst_off' (spare the one hurt most: the largest single obstacle's term); default: the "
        "room's scenario's principle, 'total' unless the room was made otherwise"))

    @field_validator("severity_table", "severity", mode="before")
    @classmethod
    def _numbers_not_booleans(cls, v: Any) -> Any:
        """A C is a JSON number: ``false`` is not 0 (the published schema says so)."""
        if isinstance(v, dict):
            for k, c in v.items():
                if isinstance(c, bool):
                    raise ValueError(f"{k}: must be a number, not a boolean")
        return v


class AnswerItem(_Body):
    pair_id: str = Field(min_length=1, max_length=16, description="a pair of GET .../pairs, e.g. 'p3'")
    choice: Choice = Field(description="the path you would rather the car took, or either")


class AnswersBody(_Body):
    answers: list[AnswerItem] = Field(max_length=MAX_ANSWERS, description=(
        "answers to the room's pairs; they add to your earlier ones, and a pair answered again keeps the last"))


class PathOut(BaseModel):
    model_config = ConfigDict(extra="allow")

    trajectory: dict[str, Any]
    manoeuvre: str
    severity_by_group: dict[str, float] = Field(description="S_k of each group: its part of J1 per unit of C^2")


class PairOut(BaseModel):
    pair_id: str
    a: PathOut
    b: PathOut


class PairsOut(BaseModel):
    round: int
    pairs: list[PairOut] = Field(description="the round's pairs, the same for everyone in the room")
    answers: dict[str, Choice] = Field(description="your answers so far, by pair_id")
    reference: str = Field(description="the group the ratios are relative to (pedestrian where there is one)")
    groups: list[str] = Field(description="the groups the pairs weigh against each other, the reference first")


class RatioOut(BaseModel):
    ratio: float = Field(description="C of the group over C of the reference (posterior median)")
    low: float = Field(description="the ratio's 80 % interval, low end")
    high: float
    constant: float = Field(description="the ratio times the reference's C in the room's scenario")


class EstimateOut(BaseModel):
    model_config = ConfigDict(extra="allow")

    estimate: dict[str, RatioOut]
    reference: str
    tau: float = Field(description="how far your answers are from deterministic, in units of J1")
    explained: float = Field(description="share of your answers the constants fitted to the others reproduce")
    n: int = Field(description="answers")


class PlanOut(BaseModel):
    model_config = ConfigDict(extra="allow")

    status: str
    principle: Principle = Field(description="whose harm counts in this plan: what its level 1 minimised")
    J1: float = Field(description="total severity of the path, eq. (12) [C^2 m^2/s^2 s]")
    J1_worst: float | None = Field(None, description=(
        "the path's largest single obstacle's term J1_i: what 'worst_off' minimises (null for a plan a room "
        "kept before rooms had principles)"))
    worst_obstacle: str | None = Field(None, description="the obstacle whose term is J1_worst (null: none)")
    manoeuvre: str = Field(description="the path's manoeuvre class, e.g. 'right of static_car_3'")
    trajectory: dict[str, list[float]]


class SubmissionOut(BaseModel):
    round: int
    principle: Principle = Field(description="the principle the submission was planned under")
    plan: PlanOut


class ResultsOut(BaseModel):
    model_config = ConfigDict(extra="allow")

    code: str
    round: int
    phase: str
    n: int = Field(description="submissions of this round")
    per_kind: dict[str, dict[str, Any]] = Field(description="per kind: median, q1, q3, min, max, n")
    group: dict[str, Any] | None = Field(description="the median weights (severity_table, severity) and their plan")
    classes: list[dict[str, Any]] = Field(description="manoeuvre classes chosen: manoeuvre, count, share")
    majority: str | None
    group_matches_majority: bool | None
    principles: dict[Principle, int] = Field(description=(
        "how many of this round's submissions chose each principle: total (everyone's harm counts) and worst_off "
        "(spare the one hurt most); the group's plan takes the one most chose (a tie: the room's)"))
    shift: dict[str, Any] | None = Field(None, description="from round 2: each person's change and the spread's")
    revealed: dict[str, Any] | None = Field(None, description=(
        "in a round with pairs: reference, groups, everyone who submitted or answered with their stated and "
        "revealed constants (participants), and per group the distributions of both (distribution)"))


def _rooms(request: Request) -> RoomService:
    return request.app.state.rooms  # type: ignore[no-any-return]


def find_room(request: Request, code: str) -> Room:
    """The room, or a 404 that counts as one wrong guess of the client (429 when it guessed too often)."""
    limiter, who = guess_limiter(request), client_address(request)
    limiter.check(who)
    c = normal_code(code)
    if valid_code(c):
        try:
            return _rooms(request).room(c)
        except RoomNotFound:
            pass
    limiter.failed(who)
    raise RoomNotFound(code)


def _key_check(request: Request, right: bool | None, what: str) -> None:
    if not guess_limiter(request).guess(client_address(request), bool(right)):
        raise HTTPException(status.HTTP_403_FORBIDDEN, what)


def facilitator(request: Request, room: Room, key: str | None) -> None:
    """403 unless ``key`` is the room's facilitator key."""
    right = key is not None and _rooms(request).store.facilitator_is(room.code, key)
    if key is None:
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"this needs the room's facilitator key ({FACILITATOR_HEADER})")
    _key_check(request, right, f"wrong {FACILITATOR_HEADER} for room {room.code}")


def participant(request: Request, room: Room, participant_id: str, key: str | None, what: str) -> None:
    """403 unless ``key`` is the participant's key; 404 when the room has no such participant."""
    if key is None:
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"{what} needs your participant key ({PARTICIPANT_HEADER})")
    right = _rooms(request).store.participant_is(room.code, participant_id, key)
    if right is None:
        guess_limiter(request).failed(client_address(request))
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"room {room.code} has no participant {participant_id!r}")
    _key_check(request, right, f"wrong {PARTICIPANT_HEADER} for participant {participant_id}")


FacilitatorHeader = Annotated[str | None, Header(alias=FACILITATOR_HEADER, max_length=200,
                                                 description="the key POST /api/rooms answered")]
ParticipantHeader = Annotated[str | None, Header(alias=PARTICIPANT_HEADER, max_length=200, description=(
    "the key the join answered"))]
ParticipantPath = Annotated[str, Path(max_length=40)]
KeyQuery = Annotated[str | None, Query(alias="key", max_length=200, description=(
    "the facilitator key, for links (the header is preferred)"))]
_ROOM_ERRORS: dict[int | str, dict[str, Any]] = {
    403: {"model": ErrorOut, "description": "no key, or a wrong one"},
    404: {"model": ErrorOut, "description": "no room with this code"},
    409: {"model": ErrorOut, "description": "the room's phase does not allow this"},
    429: {"model": ErrorOut, "description": "too many wrong codes or keys from this address (see Retry-After)"},
}


def _view(room: Room) -> dict[str, Any]:
    return {"code": room.code, "title": room.title, "phase": room.phase, "round": room.round,
            "scenario": room.scenario, "participants": room.participants, "submitted": room.submitted,
            "answered": room.answered, "pairs_ready": room.pairs_ready, "heatmap_scale": room.heatmap_scale}


def _base(request: Request) -> str:
    return str(request.base_url)


@router.post("", status_code=status.HTTP_201_CREATED, summary="Make a room", dependencies=[WriteGuard],
             response_model=RoomCreated, responses={
    **BODY_ERRORS, **WRITE_ERRORS, 404: {"model": ErrorOut, "description": "unknown scenario_id or revision"}})
async def create_room(body: Annotated[RoomBody, Body()], request: Request, settings: SettingsDep,
                      store: StoreDep) -> JSONResponse:
    """A room in the ``lobby`` at round 1, on a scenario fixed now (a copy: later saves in the
    library do not change it). Answers the code, the facilitator's key (only here) and the links."""
    if body.scenario is not None:
        scenario, source = body.scenario, "body"
        check_scenario(scenario, settings.limits, "scenario.")
    else:
        assert body.scenario_id is not None
        stored = await run_in_threadpool(store.get, body.scenario_id, body.revision)
        assert stored.scenario is not None
        scenario, source = stored.scenario, f"{stored.id}@{stored.revision}"
    code, key = await run_in_threadpool(_rooms(request).create, scenario, body.title or "", source,
                                        body.heatmap_scale)
    base = _base(request)
    return JSONResponse({"code": code, "facilitator_key": key, "join_url": f"{base}?room={code}",
                         "facilitator_url": f"{base}?room={code}&key={key}"},
                        status_code=201, headers={"Cache-Control": "no-store"})


@router.get("/{code}", summary="A room's state", response_model=RoomOut, responses=_ROOM_ERRORS)
async def get_room(code: Annotated[str, CodePath], request: Request) -> dict[str, Any]:
    """Its title, phase, round, scenario, and how many have joined and submitted this round."""
    return _view(await run_in_threadpool(find_room, request, code))


@router.post("/{code}/participants", status_code=status.HTTP_201_CREATED, summary="Join a room",
             response_model=Joined, responses={**BODY_ERRORS, **_ROOM_ERRORS, 409: {
                 "model": ErrorOut, "description": "the name is taken in this room, or the room is closed"}})
async def join_room(code: Annotated[str, CodePath], body: Annotated[JoinBody, Body()],
                    request: Request) -> JSONResponse:
    """Join under a name (in any phase but ``closed``). The key is shown only here."""
    room = await run_in_threadpool(find_room, request, code)
    pid, key = await run_in_threadpool(_rooms(request).join, room.code, body.name)
    return JSONResponse({"participant_id": pid, "participant_key": key}, status_code=201,
                        headers={"Cache-Control": "no-store"})


@router.put("/{code}/phase", summary="Set the phase", response_model=RoomOut,
            responses={**BODY_ERRORS, **_ROOM_ERRORS})
async def set_phase(code: Annotated[str, CodePath], body: Annotated[PhaseBody, Body()], request: Request,
                    key: FacilitatorHeader = None) -> dict[str, Any]:
    """The facilitator moves the room: ``lobby`` → ``weigh`` (→ ``choose``) → ``reveal`` (→ ``closed``,
    for good). Opening ``choose`` starts making the round's pairs (a few seconds); a scenario with one
    kind of obstacle has nothing to choose between (409)."""
    room = await run_in_threadpool(find_room, request, code)
    await run_in_threadpool(facilitator, request, room, key)
    return _view(await run_in_threadpool(_rooms(request).set_phase, room.code, body.phase))


@router.put("/{code}/heatmap-scale", summary="Set the room's heat-map scale", response_model=RoomOut,
            responses={**BODY_ERRORS, **_ROOM_ERRORS})
async def set_heatmap_scale(code: Annotated[str, CodePath], body: Annotated[HeatmapScaleBody, Body()],
                            request: Request, key: FacilitatorHeader = None) -> dict[str, Any]:
    """The facilitator sets the top of the heat-map colour scale every tab of the room shows
    (``null``: the severity preset's), so that everyone's colours mean the same. In any phase
    but ``closed``."""
    room = await run_in_threadpool(find_room, request, code)
    await run_in_threadpool(facilitator, request, room, key)
    return _view(await run_in_threadpool(_rooms(request).set_heatmap_scale, room.code, body.heatmap_scale))


@router.post("/{code}/rounds", summary="Start the next round", response_model=RoomOut, responses=_ROOM_ERRORS)
async def next_round(code: Annotated[str, CodePath], request: Request, key: FacilitatorHeader = None) -> Any:
    """Round + 1, in phase ``weigh``: everyone weighs again (the earlier rounds are kept)."""
    room = await run_in_threadpool(find_room, request, code)
    await run_in_threadpool(facilitator, request, room, key)
    return _view(await run_in_threadpool(_rooms(request).next_round, room.code))


@router.put("/{code}/participants/{participant_id}/submission", summary="Submit your weights",
            response_model=SubmissionOut, responses={
                **BODY_ERRORS, **_ROOM_ERRORS,
                503: {"model": ErrorOut, "description": "too many plans are waiting (see Retry-After)"}})
async def submit(code: Annotated[str, CodePath], participant_id: ParticipantPath,
                 body: Annotated[SubmissionBody, Body()], request: Request,
                 key: ParticipantHeader = None) -> dict[str, Any]:
    """Plan the room's scenario under these weights and principle and keep them as this round's
    submission (a second one in the round replaces the first). Only in phase ``weigh``."""
    rooms = _rooms(request)
    room = await run_in_threadpool(find_room, request, code)
    await run_in_threadpool(participant, request, room, participant_id, key, "submitting")
    rooms.check_open(room)
    severity = body.severity or {}
    table = {k.value: v for k, v in body.severity_table.items()}
    scenario = await run_in_threadpool(rooms.weigh, room, table, severity, body.principle)
    plan = await asyncio.wrap_future(rooms.plan_of(room.code, scenario))
    round_ = await run_in_threadpool(rooms.record, room.code, participant_id, table, severity, body.comment or "",
                                     scenario, plan)
    principle = scenario.principle
    return {"round": round_, "principle": principle, "plan": {**plan_out(plan), "principle": principle}}


_PAIR_ERRORS: dict[int | str, dict[str, Any]] = {**_ROOM_ERRORS, 409: {"model": ErrorOut, "description": (
    "the room's phase does not allow this, or its pairs are being prepared (see Retry-After)")}}


def _pending(err: PairsPending) -> HTTPException:
    return HTTPException(status.HTTP_409_CONFLICT, str(err), headers={"Retry-After": str(err.retry_after_s)})


@router.get("/{code}/participants/{participant_id}/pairs", summary="The room's pairs of paths",
            response_model=PairsOut, responses=_PAIR_ERRORS)
async def get_pairs(code: Annotated[str, CodePath], participant_id: ParticipantPath, request: Request,
                    key: ParticipantHeader = None) -> dict[str, Any]:
    """The current round's pairs (the same for everyone) with your answers so far. They are made
    when the facilitator opens ``choose``, which takes a few seconds: until then a 409 with
    ``Retry-After``. A round without ``choose`` has no pairs (409)."""
    rooms = _rooms(request)
    room = await run_in_threadpool(find_room, request, code)
    await run_in_threadpool(participant, request, room, participant_id, key, "reading the pairs")
    try:
        return await run_in_threadpool(rooms.room_pairs, room.code, participant_id)
    except PairsPending as err:
        raise _pending(err) from None


@router.put("/{code}/participants/{participant_id}/answers", summary="Answer the room's pairs",
            response_model=EstimateOut, responses={**BODY_ERRORS, **_PAIR_ERRORS})
async def put_answers(code: Annotated[str, CodePath], participant_id: ParticipantPath,
                      body: Annotated[AnswersBody, Body()], request: Request,
                      key: ParticipantHeader = None) -> dict[str, Any]:
    """Keep your answers (they add to the earlier ones; a pair answered again keeps the last) and
    answer the constants all your answers imply, with 80 % intervals: your own estimate. Only in
    phase ``choose``; a pair the room does not have is a 422 naming ``answers.<i>.pair_id``."""
    rooms = _rooms(request)
    room = await run_in_threadpool(find_room, request, code)
    await run_in_threadpool(participant, request, room, participant_id, key, "answering")
    try:
        estimate = await run_in_threadpool(rooms.answer, room.code, participant_id,
                                           [(a.pair_id, a.choice) for a in body.answers])
    except PairsPending as err:
        raise _pending(err) from None
    return estimate.to_dict()


@router.get("/{code}/results", summary="What the room's weights decide", response_model=ResultsOut,
            responses=_ROOM_ERRORS)
async def results(code: Annotated[str, CodePath], request: Request, key: FacilitatorHeader = None,
                  round_: Annotated[int | None, Query(alias="round", ge=1, le=MAX_DB_INT, description=(
                      "an earlier round (default: the current one)"))] = None) -> dict[str, Any]:
    """From ``reveal`` on: per kind the distribution of C; how many chose each principle
    (``principles``); the group's (median) weights and their plan; the manoeuvre classes, the
    majority, and whether the group's path is the majority's; from
    round 2 the shift since the last round; in a round with pairs (``choose``) each person's stated
    and revealed constants and the distributions of both (``revealed``). Before the current round's ``reveal`` only the
    facilitator may preview it; earlier rounds (``?round=``) are open."""
    rooms = _rooms(request)
    room = await run_in_threadpool(find_room, request, code)
    if round_ is not None and round_ > room.round:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"room {room.code} is at round {room.round}; "
                                                       f"there is no round {round_} yet")
    current = round_ is None or round_ == room.round
    if current and room.phase in RESULTS_HIDDEN:  # an earlier round stays open: the room has moved on
        if key is None:
            raise _hidden(room)
        await run_in_threadpool(facilitator, request, room, key)
    return await run_in_threadpool(rooms.results, room.code, round_)


def _hidden(room: Room) -> HTTPException:
    return HTTPException(status.HTTP_409_CONFLICT, (
        f"room {room.code} is in phase {room.phase!r}: the results are hidden until the facilitator "
        "reveals them (phase 'reveal')"))


async def _report_room(request: Request, code: str, header: str | None, query: str | None) -> Room:
    room = await run_in_threadpool(find_room, request, code)
    await run_in_threadpool(facilitator, request, room, header or query)
    return room


# response_class=Response: the 200 is documented as the report's own type only, the errors as JSON
@router.get("/{code}/report.csv", summary="The room's report as CSV", response_class=Response, responses={
    200: {"content": {"text/csv": {}}, "description": "one row per participant and round"}, **_ROOM_ERRORS})
async def get_report_csv(code: Annotated[str, CodePath], request: Request, key: FacilitatorHeader = None,
                         key_query: KeyQuery = None) -> Response:
    """name, round, one column per kind, overrides, principle and the round's count of each, manoeuvre,
    J1, comment: every round's submissions."""
    room = await _report_room(request, code, key, key_query)
    from app.rooms.report import report_csv  # matplotlib: loaded when a report is asked for

    body = await run_in_threadpool(report_csv, _rooms(request), room.code)
    return Response(body, media_type="text/csv; charset=utf-8", headers={
        "Content-Disposition": f'attachment; filename="csplan-room-{room.code}.csv"', "Cache-Control": "no-store"})


@router.get("/{code}/report.html", summary="The room's report as a web page", response_class=Response,
            responses={200: {"content": {"text/html": {}}, "description": "self-contained, works offline"},
                       **_ROOM_ERRORS})
async def get_report_html(code: Annotated[str, CodePath], request: Request, key: FacilitatorHeader = None,
                          key_query: KeyQuery = None) -> Response:
    """The scenario's picture with every path and the group's, the distributions per kind, the
    classes and every round, in one page with no outside resources."""
    room = await _report_room(request, code, key, key_query)
    from app.rooms.report import report_html

    body = await run_in_threadpool(report_html, _rooms(request), room.code)
    return HTMLResponse(body, headers={"Cache-Control": "no-store",
                                       "Content-Security-Policy": "default-src 'none'; img-src data:; "
                                                                  "style-src 'unsafe-inline'"})

