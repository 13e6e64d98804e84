"""Property-based tests of the live OpenAPI schema (schemathesis): every operation, generated
requests (valid ones and, for the negative mode, invalid ones), and the checks that the server
never answers 5xx, that every status it answers is documented, and that every answer conforms to
the documented schema. Deterministic (derandomized, no example database), with bounded examples.

The server runs with small service limits (the schema publishes them, so the generated scenarios
respect them) and CasADi's SX severity functions on a private problem cache: plans stay cheap and
no C kernel is compiled per generated obstacle layout.
"""

from __future__ import annotations

import dataclasses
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
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    ignored_auth,
    negative_data_rejection,
    response_schema_conformance,
    status_code_conformance,
)

from app.main import create_app
from planner import PlannerOptions, PlanResult, Scenario, parse_scenario, plan
from planner.runtime.problem_cache import ProblemCache
from tests.app.api.conftest import make_settings, street

pytestmark = pytest.mark.slow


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
FUZZ_LIMITS = {"max_obstacles": 4, "max_steps": 24, "max_duration_s": 4.0, "max_grid_cells": 4000}


@asynccontextmanager
async def _cheap_planner(app: FastAPI) -> AsyncIterator[None]:
    """While the fuzzed app runs: SX severity functions and a problem cache of its own."""
    cache = ProblemCache()

    def plan_fn(scenario: Scenario, previous: PlanResult | None, options: PlannerOptions) -> PlanResult:
        return plan(scenario, previous=previous, options=dataclasses.replace(options, kernel="sx"), cache=cache)

    app.state.pool.plan_fn = plan_fn
    saved = app.state.store.save(parse_scenario(street(y=1.0, name="fuzz target")))
    LIBRARY_IDS[:] = [saved.id, "builtin-scenario1"]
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
    case.call_and_validate(checks=CHECKS)


def _aim_at_the_library(case: Any) -> None:
    """Random ids only reach the 404 branch: point generated scenario ids at real ones (a saved
    scenario or a built-in, chosen by the generated id) so that revisions, offsets and edits of
    existing scenarios are fuzzed too."""
    if not LIBRARY_IDS:  # the first request starts the app
        case.call()
    params = case.path_parameters or {}
    if "scenario_id" in params:
        params["scenario_id"] = LIBRARY_IDS[len(str(params["scenario_id"])) % 2]
    if isinstance(case.body, dict) and isinstance(case.body.get("scenario_id"), str):
        case.body["scenario_id"] = LIBRARY_IDS[len(case.body["scenario_id"]) % 2]
