"""Property-based tests of the live OpenAPI schema (schemathesis): every operation, generated
requests (valid ones and, for the negative mode, invalid ones), and the checks that the server
never answers 5xx, that every status it answers is documented, and that every answer conforms to
the documented schema. Deterministic (derandomized, no example database), with bounded examples.

The server runs with small service limits (the schema publishes them, so the generated scenarios
respect them) and CasADi's SX severity functions on a private problem cache: plans stay cheap and
no C kernel is compiled per generated obstacle layout.
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import tempfile
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from fastapi import FastAPI
from hypothesis import HealthCheck
from hypothesis import settings as hyp_settings
from schemathesis.checks import not_a_server_error
from schemathesis.core.parameters import ParameterLocation
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    ignored_auth,
    negative_data_rejection,
    response_schema_conformance,
    status_code_conformance,
)

from app.main import create_app
from app.security import GuessLimiter
from planner import PlannerOptions, PlanResult, Scenario, parse_scenario, plan
from planner.runtime.problem_cache import ProblemCache
from tests.app.api.conftest import make_settings, street

pytestmark = [pytest.mark.slow, pytest.mark.alone]


def schema_violations_rejected(ctx: Any, response: Any, case: Any) -> bool | None:
    """What the schema rejects the server rejects too (it once took "10" for 10). A 413 is a
    rejection as well: the body limit refuses an oversized body (thousands of items) before it is read."""
    if response.status_code == 413:
        return None
    return negative_data_rejection(ctx, response, case)  # type: ignore[no-any-return]


# ignored_auth: the schema declares a token only where the server asks for one
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance,
          schema_violations_rejected, ignored_auth]
LIBRARY_IDS: list[str] = []  # a saved scenario and a built-in, filled when the app starts
ROOM: dict[str, str] = {}  # a room in phase weigh with one participant: code, key, participant_id, participant_key
QUESTIONNAIRE: dict[str, str] = {}  # an adaptive questionnaire of 2 pairs (id), and a library scene that trades (scene)
_CALLS = itertools.count()
PARTICIPANT_OPERATIONS = ("/submission", "/pairs", "/answers")
KEYED_ROOM_OPERATIONS = ("/phase", "/rounds", "/results", "/report.csv", "/report.html", *PARTICIPANT_OPERATIONS)
FUZZ_LIMITS = {"max_obstacles": 4, "max_steps": 24, "max_duration_s": 4.0, "max_grid_cells": 4000}


def choice_scene() -> dict[str, Any]:
    """1.2 s at 10 m/s towards a parked car flanked by two pedestrians: the paths trade the car
    against the pedestrians, and a questionnaire plans in a few seconds."""
    return {
        "name": "fuzz questionnaire scene",
        "horizon": {"duration": 1.2, "steps": 8},
        "ego": {"position": [0.0, 0.0], "heading": 0.0, "speed": 10.0},
        "severity_table": "setting_1",
        "obstacles": [
            {"id": "car", "kind": "car", "shape": "rectangle", "position": [9.0, 0.0], "length": 4.5, "width": 1.8},
            {"id": "adult", "kind": "pedestrian", "position": [9.0, 2.2]},
            {"id": "child", "kind": "pedestrian", "position": [9.0, -2.2]},
        ],
    }


@asynccontextmanager
async def _cheap_planner(app: FastAPI) -> AsyncIterator[None]:
    """While the fuzzed app runs: SX severity functions and a problem cache of its own."""
    cache = ProblemCache()

    def plan_fn(scenario: Scenario, previous: PlanResult | None, options: PlannerOptions) -> PlanResult:
        return plan(scenario, previous=previous, options=dataclasses.replace(options, kernel="sx"), cache=cache)

    app.state.pool.plan_fn = plan_fn
    pool = app.state.pool

    def quick(fn: Any) -> Any:  # a questionnaire's 12 or more plans: SX and a short budget each
        return pool.submit_call(lambda options: fn(dataclasses.replace(options, kernel="sx", time_budget_s=0.5)))

    app.state.questionnaires.submit_call = quick
    saved = app.state.store.save(parse_scenario(street(y=1.0, name="fuzz target")))
    LIBRARY_IDS[:] = [saved.id, "builtin-scenario1"]
    rooms = app.state.rooms
    code, key = rooms.create(parse_scenario(street(y=1.0, name="fuzz room")), "fuzz room", "body")
    pid, participant_key = rooms.join(code, "fuzz participant")
    rooms.set_phase(code, "weigh")
    ROOM.update(code=code, key=key, participant_id=pid, participant_key=participant_key)
    # one small questionnaire, made once: the fuzzed creations plan on the same small scene (seconds each)
    scene = app.state.store.save(parse_scenario(choice_scene()))
    made = await asyncio.wrap_future(quick(
        lambda options: app.state.questionnaires.make(scene.scenario, 2, None, True, "body", options)))
    QUESTIONNAIRE.update(id=made["id"], scene=scene.id)
    # the fuzzer is one client that sends wrong keys all the time: the guess limit (tests/app/api/
    # test_rooms.py) would answer it nothing but 429 after the first few
    app.state.guesses = GuessLimiter(free=1_000_000)
    yield


# schemathesis' lazy fixture loader does not run on pytest 9, so the app is built at import (cheap:
# no database or pool until the first request starts its lifespan, in a temporary folder)
_TMP = Path(tempfile.mkdtemp(prefix="csplan-fuzz-"))
APP = create_app(make_settings(_TMP, plan_budget_s=3.0, queue_limit=64, limits=FUZZ_LIMITS),
                 extra_lifespans=[_cheap_planner])
schema = schemathesis.openapi.from_asgi("/api/openapi.json", APP)


@schema.parametrize()
@hyp_settings(max_examples=12, derandomize=True, database=None, deadline=None,
              suppress_health_check=list(HealthCheck))
def test_every_operation_answers_as_documented(case: Any) -> None:
    _aim_at_the_library(case)
    _aim_at_the_room(case)
    _aim_at_the_questionnaire(case)
    case.call_and_validate(checks=CHECKS)


def _aim_at_the_library(case: Any) -> None:
    """Random ids only reach the 404 branch: point generated scenario ids at real ones (a saved
    scenario or a built-in, chosen by the generated id) so that revisions, offsets and edits of
    existing scenarios are fuzzed too."""
    if not LIBRARY_IDS:  # the first request starts the app
        case.call()
    params = case.path_parameters if aimable(case, ParameterLocation.PATH) else {}
    if "scenario_id" in params:
        params["scenario_id"] = LIBRARY_IDS[len(str(params["scenario_id"])) % 2]
    if (aimable(case, ParameterLocation.BODY) and isinstance(case.body, dict)
            and isinstance(case.body.get("scenario_id"), str)):
        case.body["scenario_id"] = LIBRARY_IDS[len(case.body["scenario_id"]) % 2]


def aimable(case: Any, where: ParameterLocation) -> bool:
    """Whether a part of the request was generated valid: only those are aimed at real objects (a
    part meant to break the schema, such as a too long id, must stay broken)."""
    return case.meta is None or not case.meta.is_negative_at(where)


def _aim_at_the_room(case: Any) -> None:
    """Random room codes, participant ids and keys only reach 404 and 403: three times in four
    the generated code, participant id and key (header, or a report's ``?key=``) become the real
    room's, its participant's and the right key, so that phases, rounds, submissions, results and
    reports of a real room are fuzzed too. Only parts generated valid are changed (:func:`aimable`)."""
    if not ROOM:
        case.call()
    params = case.path_parameters if aimable(case, ParameterLocation.PATH) else {}
    if "code" in params and _pick(4):
        params["code"] = ROOM["code"]
    if "participant_id" in params and _pick(4):
        params["participant_id"] = ROOM["participant_id"]
    path = str(case.operation.path)
    if path.endswith(PARTICIPANT_OPERATIONS):
        name, real = "X-Participant-Key", ROOM["participant_key"]
    else:
        name, real = "X-Facilitator-Key", ROOM["key"]
    if path.endswith(KEYED_ROOM_OPERATIONS) and aimable(case, ParameterLocation.HEADER) and case.headers is not None:
        if _pick(4):
            case.headers[name] = real
    query = case.query if aimable(case, ParameterLocation.QUERY) and case.query else {}
    if "key" in query and _pick(4):
        query["key"] = ROOM["key"]


def _aim_at_the_questionnaire(case: Any) -> None:
    """Random questionnaire ids only reach 404 and random pair ids 422: three times in four the
    generated id becomes the real questionnaire's and each answer's pair id its first pair's, so
    that next (planning new pairs), answers and the estimate are fuzzed too. A creation from the
    library always plans the small scene that trades (the library's others plan for minutes or
    offer no trade)."""
    if not QUESTIONNAIRE:
        case.call()
    params = case.path_parameters if aimable(case, ParameterLocation.PATH) else {}
    if "questionnaire_id" in params and _pick(4):
        params["questionnaire_id"] = QUESTIONNAIRE["id"]
    if not (aimable(case, ParameterLocation.BODY) and isinstance(case.body, dict)):
        return
    path = str(case.operation.path)
    if path == "/api/questionnaires" and isinstance(case.body.get("scenario_id"), str):
        case.body["scenario_id"] = QUESTIONNAIRE["scene"]
    if path.endswith("/answers") and isinstance(case.body.get("answers"), list):
        for item in case.body["answers"]:
            if isinstance(item, dict) and isinstance(item.get("pair_id"), str) and _pick(4):
                item["pair_id"] = "p1"


def _pick(one_in: int) -> bool:
    """True for all but one in ``one_in`` calls (counted, so that the same generated value is
    sent to the real room one time and to a random one another; the same every run)."""
    return next(_CALLS) % one_in != 0
