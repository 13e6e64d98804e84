"""Every number at the edges the published schema allows: each answer is a result or a 422 naming
the field, never a server error.

Random fuzzing (``test_fuzz.py``) rarely lands on a bound, and scenarios whose other fields are
random are mostly rejected by rules across fields (wheelbase <= length, ordered limits), so this
walks the schema itself: starting from a valid request, it sets one number at a time to each
bound the schema publishes (``minimum``, the next float above an ``exclusiveMinimum`` such as
5e-324 above 0, ``maximum``, and 1e20 where no maximum is given) and sends it. It finds a
subnormal steering lag or grid resolution and a revision or offset past an INTEGER column.
"""

from __future__ import annotations

import math
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from planner import PlannerOptions, PlanResult, Scenario, plan
from planner.runtime.problem_cache import ProblemCache
from tests.app.api.conftest import Client, deep, make_settings, street

pytestmark = pytest.mark.anyio
UNBOUNDED_INT = 10**20
UNBOUNDED_FLOAT = 1e300


def resolve(schema: dict[str, Any], doc: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        schema = doc["components"]["schemas"][name]
    return schema


def numeric_branch(schema: dict[str, Any], doc: dict[str, Any]) -> dict[str, Any] | None:
    schema = resolve(schema, doc)
    if schema.get("type") in ("number", "integer"):
        return schema
    for alt in schema.get("anyOf", []) + schema.get("oneOf", []):
        found = numeric_branch(alt, doc)
        if found is not None:
            return found
    return None


def child(schema: dict[str, Any], key: str | int, doc: dict[str, Any]) -> dict[str, Any] | None:
    schema = resolve(schema, doc)
    for alt in [schema, *schema.get("anyOf", []), *schema.get("oneOf", [])]:
        alt = resolve(alt, doc)
        if isinstance(key, int):
            if "prefixItems" in alt and key < len(alt["prefixItems"]):
                return alt["prefixItems"][key]  # type: ignore[no-any-return]
            if "items" in alt:
                return alt["items"]  # type: ignore[no-any-return]
        elif key in alt.get("properties", {}):
            return alt["properties"][key]  # type: ignore[no-any-return]
    return None


def bounds(schema: dict[str, Any]) -> list[float | int]:
    """The edge values a schema allows for one number."""
    integer = schema.get("type") == "integer"
    out: list[float | int] = []
    if "minimum" in schema:
        out.append(schema["minimum"])
    if "exclusiveMinimum" in schema:
        m = schema["exclusiveMinimum"]
        out.append(m + 1 if integer else math.nextafter(m, math.inf))
    if "maximum" in schema:
        out.append(schema["maximum"])
    if "exclusiveMaximum" in schema:
        m = schema["exclusiveMaximum"]
        out.append(m - 1 if integer else math.nextafter(m, -math.inf))
    if "maximum" not in schema and "exclusiveMaximum" not in schema:
        out.append(UNBOUNDED_INT if integer else UNBOUNDED_FLOAT)
    if "minimum" not in schema and "exclusiveMinimum" not in schema:
        out.append(-UNBOUNDED_INT if integer else -UNBOUNDED_FLOAT)
    return out


def edges(value: Any, schema: dict[str, Any], doc: dict[str, Any], path: tuple[Any, ...] = ()
          ) -> Iterator[tuple[tuple[Any, ...], float | int]]:
    """(path, edge value) for every number inside ``value``, from its schema."""
    if isinstance(value, bool):
        return
    if isinstance(value, (int, float)):
        branch = numeric_branch(schema, doc)
        if branch is not None:
            for b in bounds(branch):
                yield path, b
        return
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, sub in items:
        sub_schema = child(schema, key, doc)
        if sub_schema is not None:
            yield from edges(sub, sub_schema, doc, (*path, key))


def with_value(body: Any, path: tuple[Any, ...], value: Any) -> Any:
    out = deep(body) if isinstance(body, dict) else list(body)
    target = out
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return out


def request_schema(doc: dict[str, Any], path: str, method: str) -> dict[str, Any]:
    return doc["paths"][path][method]["requestBody"]["content"]["application/json"]["schema"]  # type: ignore[no-any-return]


def full_scenario() -> dict[str, Any]:
    """The test street with every optional number given, so that each one is walked."""
    body = street(y=0.5)
    body.update(epsilon=0.01, horizon={"duration": 1.5, "steps": 10})
    body["ego"].update(heading=0.0, steering=0.0, length=4.5, width=1.8, wheelbase=2.7, steering_lag=0.2,
                       accel_limits=[-1.0, 1.0], steering_limits=[-0.55, 0.55], lateral_accel_limit=8.0,
                       footprint_discs=3)
    body["obstacles"][0].update(heading=0.0, speed=0.0, length=0.6, width=0.6, fuzziness=0.5, severity=40.0)
    body["obstacles"].append({"id": "walker", "kind": "pedestrian",
                              "trajectory": [[0, 12, -3, 1.57], [1, 12, -2, 1.57]]})
    return body


def assert_answered(r: httpx.Response, what: str) -> None:
    assert r.status_code < 500, f"{what}: {r.status_code} {r.text[:300]}"
    if r.status_code == 422:
        assert all(item["path"] or item["msg"] for item in r.json()["detail"]), what


@pytest.fixture
async def cheap(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    """The service with a short budget, SX severity functions and a problem cache of its own."""
    cache = ProblemCache()

    def plan_fn(scenario: Scenario, previous: PlanResult | None, options: PlannerOptions) -> PlanResult:
        return plan(scenario, previous=previous, options=options, cache=cache)

    async with Client(make_settings(tmp_path, plan_budget_s=2.0, queue_limit=64, kernel="sx")) as c:
        c._transport.app.state.pool.plan_fn = plan_fn  # type: ignore[attr-defined]
        yield c


@pytest.mark.slow
async def test_every_number_of_a_plan_at_its_schema_bounds(cheap: httpx.AsyncClient) -> None:
    doc = (await cheap.get("/api/openapi.json")).json()
    base = full_scenario()
    cases = list(edges(base, request_schema(doc, "/api/plan", "post"), doc))
    walked = {".".join(map(str, p)) for p, _ in cases}
    assert {"ego.steering_lag", "ego.speed", "horizon.steps", "obstacles.0.fuzziness", "severity_table",
            "obstacles.1.trajectory.0.0"} - walked <= {"severity_table"}  # a preset name is no number
    for path, value in cases:
        r = await cheap.post("/api/plan", json=with_value(base, path, value))
        assert_answered(r, f"plan with {'.'.join(map(str, path))} = {value!r}")


async def test_every_number_of_a_severity_map_at_its_schema_bounds(cheap: httpx.AsyncClient) -> None:
    doc = (await cheap.get("/api/openapi.json")).json()
    base = {"scenario": street(), "t": 0.5, "ego_speed": 8.0, "ego_heading": 0.0,
            "grid": {"x": [0.0, 20.0], "y": [-5.0, 5.0], "resolution": 0.5}}
    cases = list(edges(base, request_schema(doc, "/api/severity-map", "post"), doc))
    assert any(p == ("grid", "resolution") and v == 5e-324 for p, v in cases)
    for path, value in cases:
        r = await cheap.post("/api/severity-map", json=with_value(base, path, value))
        assert_answered(r, f"severity map with {'.'.join(map(str, path))} = {value!r}")


async def test_every_integer_parameter_of_the_library_at_its_schema_bounds(cheap: httpx.AsyncClient) -> None:
    doc = (await cheap.get("/api/openapi.json")).json()
    sid = (await cheap.post("/api/scenarios", json=street())).json()["id"]
    sent = 0
    for path, item in doc["paths"].items():
        for method, op in item.items():
            for param in op.get("parameters", []):
                if param["in"] != "query" or numeric_branch(param["schema"], doc) is None:
                    continue
                for value in bounds(numeric_branch(param["schema"], doc)):  # type: ignore[arg-type]
                    url = path.replace("{scenario_id}", sid)
                    body = street() if method in ("post", "put") and "requestBody" in op else None
                    r = await cheap.request(method.upper(), url, params={param["name"]: value}, json=body)
                    assert_answered(r, f"{method} {path}?{param['name']}={value}")
                    sent += 1
    for body in ({"scenario": street(), "base_revision": 0}, ):
        for value in bounds(numeric_branch(child(request_schema(doc, "/api/scenarios/{scenario_id}", "put"),
                                                 "base_revision", doc) or {}, doc) or {}):
            r = await cheap.put(f"/api/scenarios/{sid}", json={**body, "base_revision": value})
            assert_answered(r, f"put base_revision={value}")
            sent += 1
    ref_schema = request_schema(doc, "/api/plan", "post")
    for path, value in edges({"scenario_id": sid, "revision": 1, "epsilon": 0.01, "horizon": {"steps": 10}},
                             ref_schema, doc):
        r = await cheap.post("/api/plan", json=with_value({"scenario_id": sid, "revision": 1, "epsilon": 0.01,
                                                             "horizon": {"steps": 10}}, path, value))
        assert_answered(r, f"plan by reference with {'.'.join(map(str, path))} = {value!r}")
        sent += 1
    assert sent >= 10
