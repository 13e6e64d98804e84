"""Every request that once gave a server error (issue 11), and every place where the published
schema disagreed with the server: each now gives a result or a 4xx naming the field."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import jsonschema
import pytest

from app.schemas import MAX_DB_INT
from app.store import NotFound, ScenarioStore
from planner import CapacityError, parse_scenario, plan
from tests.app.api.conftest import SCENARIOS, Client, deep, make_settings, street

HUGE = 100000000000000000000  # 1e20: more than SQLite's or PostgreSQL's INTEGER holds
pytestmark = pytest.mark.anyio


def paths(r: httpx.Response) -> list[str]:
    assert r.status_code == 422, r.text
    return [item["path"] for item in r.json()["detail"]]


def severity_request(**grid: Any) -> dict[str, Any]:
    return {"scenario": street(), "t": 0.5, "grid": {"x": [0.0, 20.0], "y": [-5.0, 5.0], "resolution": 0.5, **grid}}


# ------------------------------------------------------------------ the eight 500s


async def test_subnormal_steering_lag_is_422_naming_it(client: httpx.AsyncClient) -> None:
    body = street()
    body["ego"]["steering_lag"] = 5e-324
    assert paths(await client.post("/api/plan", json=body)) == ["ego.steering_lag"]


async def test_steering_lag_too_short_for_the_control_interval_is_422(client: httpx.AsyncClient) -> None:
    body = street()  # 1.5 s in 10 steps: dt = 0.15 s
    body["ego"]["steering_lag"] = 0.02
    r = await client.post("/api/plan", json=body)
    assert paths(r) == ["ego.steering_lag"] and "more steps" in r.json()["detail"][0]["msg"]
    body["horizon"]["steps"] = 40  # dt = 0.0375 s <= 2.5 * 0.02 s: valid, and it plans
    ok = await client.post("/api/plan", json=body)
    assert ok.status_code == 200 and ok.json()["status"] in ("optimal", "acceptable", "best_effort")


@pytest.mark.parametrize("grid", [{"resolution": 5e-324}, {"resolution": 5e-324, "x": [0, 100000]},
                                  {"resolution": 1e-300, "y": [-100000, 100000]}])
async def test_subnormal_grid_resolution_is_422_naming_it(client: httpx.AsyncClient, grid: dict[str, Any]) -> None:
    r = await client.post("/api/severity-map", json=severity_request(**grid))
    assert paths(r) == ["grid.resolution"]


async def test_wide_grid_over_the_cell_limit_is_422(client: httpx.AsyncClient) -> None:
    r = await client.post("/api/severity-map", json=severity_request(x=[0, 100000]))
    assert paths(r) == ["grid.resolution"] and "service limit" in r.json()["detail"][0]["msg"]


NEAR_TELEPORT = [[0, 24, -4.5, 1.57], [1e-300, 24, 0, 1.57]]


async def test_trajectory_with_a_vanishing_time_step_is_422_for_plans_and_maps(client: httpx.AsyncClient) -> None:
    body = street()
    body["obstacles"].append({"id": "crosser", "kind": "pedestrian", "trajectory": NEAR_TELEPORT})
    assert paths(await client.post("/api/plan", json=body)) == ["obstacles.1"]
    req = severity_request()
    req["scenario"] = body
    assert paths(await client.post("/api/severity-map", json=req)) == ["scenario.obstacles.1"]


async def test_trajectory_implying_an_absurd_speed_is_422(client: httpx.AsyncClient) -> None:
    body = street()
    body["obstacles"].append({"id": "jumper", "kind": "car", "trajectory": [[0, 24, -4.5, 0], [0.01, 30, 0, 0]]})
    r = await client.post("/api/plan", json=body)
    assert paths(r) == ["obstacles.1"] and "m/s" in r.json()["detail"][0]["msg"]


async def test_a_crossing_trajectory_plans_to_a_finite_result(client: httpx.AsyncClient) -> None:
    body = street(y=5.0)
    body["obstacles"].append({"id": "crosser", "kind": "pedestrian",
                              "trajectory": [[0, 9, -4.5, 1.57], [1.5, 9, 1.5, 1.57]]})
    r = await client.post("/api/plan", json=body)  # the JSON encoder refuses NaN, so 200 means finite
    assert r.status_code == 200, r.text
    assert r.json()["level2"]["J1"] >= 0


async def test_huge_revisions_and_offsets_are_422_naming_the_field(client: httpx.AsyncClient) -> None:
    saved = (await client.post("/api/scenarios", json=street())).json()
    sid = saved["id"]
    assert paths(await client.get(f"/api/scenarios/{sid}", params={"revision": HUGE})) == ["query.revision"]
    assert paths(await client.post("/api/plan", json={"scenario_id": sid, "revision": HUGE})) == ["revision"]
    r = await client.put(f"/api/scenarios/{sid}", json={"scenario": street(), "base_revision": HUGE})
    assert paths(r) == ["base_revision"]
    assert paths(await client.get("/api/scenarios", params={"offset": HUGE})) == ["query.offset"]
    # the largest accepted values are answered, not overflowed
    assert (await client.get(f"/api/scenarios/{sid}", params={"revision": MAX_DB_INT})).status_code == 404
    r = await client.put(f"/api/scenarios/{sid}", json={"scenario": street(), "base_revision": MAX_DB_INT})
    assert r.status_code == 409 and r.json()["head_revision"] == 1
    listed = await client.get("/api/scenarios", params={"offset": MAX_DB_INT})
    assert listed.status_code == 200 and listed.json()["items"] == []


def test_the_store_itself_refuses_revisions_beyond_an_integer_column(tmp_path: Path) -> None:
    store = ScenarioStore.open(f"sqlite:///{tmp_path / 's.sqlite3'}", SCENARIOS)
    try:
        saved = store.save(parse_scenario(street()))
        with pytest.raises(NotFound, match="no revision"):
            store.get(saved.id, HUGE)
        assert store.list(offset=HUGE) == []
    finally:
        store.close()


def crowd(n: int) -> dict[str, Any]:
    body = street(y=30.0)
    body["obstacles"] = [{"id": f"p{i}", "kind": "pedestrian",
                          "position": [5.0 + 0.7 * (i % 20), -3.0 + 0.7 * (i // 20)]} for i in range(n)]
    return body


def test_more_than_128_obstacles_of_one_shape_is_a_capacity_error() -> None:
    with pytest.raises(CapacityError, match="129 obstacles of one shape"):
        plan(parse_scenario(crowd(129)))


async def test_the_service_limit_keeps_crowds_below_the_capacity(tmp_path: Path) -> None:
    async with Client(make_settings(tmp_path, limits={"max_obstacles": 128})) as c:
        r = await c.post("/api/plan", json=crowd(129))
        assert paths(r) == ["obstacles"] and "service limit" in r.json()["detail"][0]["msg"]


# ------------------------------------------------------------------ the schema says what the server does


@pytest.fixture
async def openapi(client: httpx.AsyncClient) -> dict[str, Any]:
    return (await client.get("/api/openapi.json")).json()  # type: ignore[no-any-return]


@pytest.mark.parametrize(("table", "valid"), [
    ("setting_1", True), ({"preset": "setting_1", "pedestrian": 200}, True),
    ({"truck": 30}, False), ({"preset": "setting_3"}, False), ({"preset": "setting_1", "dragon": 1}, False),
])
async def test_severity_table_schema_and_server_agree(client: httpx.AsyncClient, openapi: dict[str, Any],
                                                      table: Any, valid: bool) -> None:
    prop = openapi["components"]["schemas"]["Scenario"]["properties"]["severity_table"]
    schema_ok = jsonschema.Draft202012Validator(prop).is_valid(table)
    body = street()
    body["severity_table"] = table
    r = await client.post("/api/scenarios", json=body)
    assert schema_ok == valid and (r.status_code == 201) == valid, r.text
    full = {k: 10.0 for k in prop["anyOf"][2]["required"]}
    assert jsonschema.Draft202012Validator(prop).is_valid(full)


async def test_obstacle_limit_in_the_schema_is_the_service_limit(client: httpx.AsyncClient,
                                                                 openapi: dict[str, Any]) -> None:
    comps = openapi["components"]["schemas"]
    limits = make_settings(Path("/tmp")).limits
    assert comps["Scenario"]["properties"]["obstacles"]["maxItems"] == limits.max_obstacles == 100
    assert comps["Horizon"]["properties"]["steps"]["maximum"] == limits.max_steps
    r = await client.post("/api/plan", json=crowd(101))
    assert paths(r) == ["obstacles"]


async def test_severity_map_answers_its_documented_units(client: httpx.AsyncClient, openapi: dict[str, Any]) -> None:
    r = await client.post("/api/severity-map", json=severity_request())
    assert r.status_code == 200
    declared = openapi["components"]["schemas"]["SeverityMap"]
    assert "units" in declared["required"] and "C * m/s" in r.json()["units"]


async def test_unreadable_bodies_are_documented_400s(client: httpx.AsyncClient, openapi: dict[str, Any]) -> None:
    r = await client.post("/api/plan", content=b'{"name": "\xff\xfe"}', headers={"content-type": "application/json"})
    assert r.status_code == 400 and isinstance(r.json()["detail"], str)
    for path, method in (("/api/plan", "post"), ("/api/severity-map", "post"), ("/api/scenarios", "post"),
                         ("/api/scenarios/{scenario_id}", "put")):
        assert {"400", "413", "415", "422"} <= set(openapi["paths"][path][method]["responses"])


async def test_a_form_body_is_415_naming_the_content_type(client: httpx.AsyncClient) -> None:
    text = (SCENARIOS / "scenario1.json").read_text()
    r = await client.post("/api/plan", content=text, headers={"content-type": "application/x-www-form-urlencoded"})
    assert r.status_code == 415 and "application/json" in r.json()["detail"]
    assert "application/x-www-form-urlencoded" in r.json()["detail"]
    r = await client.post("/api/scenarios", content=text, headers={"content-type": "text/plain"})
    assert r.status_code == 415 and "text/plain" in r.json()["detail"]
    no_type = await client.post("/api/scenarios", content=text.encode())
    assert no_type.status_code == 415 and "no Content-Type" in no_type.json()["detail"]
    assert (await client.post("/api/scenarios", content=text, headers={"content-type": "application/json"})
            ).status_code == 201


def _street_with(where: tuple[Any, ...], value: Any) -> dict[str, Any]:
    """The test street's body with the item at the key path ``where`` set to ``value``."""
    body = deep(street())
    target: Any = body
    for key in where[:-1]:
        target = target[key]
    target[where[-1]] = value
    return body


@pytest.mark.parametrize(("where", "value", "path"), [
    (("ego", "speed"), True, "ego.speed"), (("horizon", "steps"), True, "horizon.steps"),
    (("epsilon",), False, "epsilon"), (("ego", "position"), [True, 0.0], "ego.position"),
    (("obstacles", 0, "speed"), True, "obstacles.0.speed"),
    (("severity_table",), {"preset": "setting_1", "car": True}, "severity_table"),
])
async def test_booleans_are_not_numbers(client: httpx.AsyncClient, where: tuple[Any, ...], value: Any,
                                        path: str) -> None:
    r = await client.post("/api/plan", json=_street_with(where, value))
    assert paths(r) == [path] and "boolean" in r.json()["detail"][0]["msg"]
    ref = await client.post("/api/plan", json={"scenario_id": "builtin-scenario1", "epsilon": True})
    assert paths(ref) == ["epsilon"]


async def test_operation_ids_are_stable_names(openapi: dict[str, Any]) -> None:
    ids = {op["operationId"] for item in openapi["paths"].values() for op in item.values() if "operationId" in op}
    assert {"plan", "severity_map", "severity_presets", "list_scenarios", "create_scenario", "get_scenario",
            "update_scenario", "delete_scenario", "undelete_scenario", "list_revisions", "health",
            "version"} <= ids


def test_a_result_with_a_nan_is_never_handed_out() -> None:
    """The backstop behind the scenario model: were the planner to return a NaN (a bug), the pool
    refuses the result (422 over HTTP) instead of serving it or failing in the JSON encoder."""
    import dataclasses

    import numpy as np

    from app.pool import NonFiniteResult, SolvePool, non_finite_in
    from planner import PlannerOptions, PlanResult, Scenario

    good = plan(parse_scenario(street()), options=PlannerOptions(time_budget_s=120.0))
    assert non_finite_in(good) is None
    states = good.level2.states.copy()
    states[2, 3] = np.nan
    broken = dataclasses.replace(good, level2=dataclasses.replace(good.level2, states=states))
    assert non_finite_in(broken) == "level2.trajectory"
    assert non_finite_in(dataclasses.replace(good, J1_level1=float("inf"))) == "level1.J1"

    def buggy_planner(scenario: Scenario, previous: PlanResult | None, options: PlannerOptions) -> PlanResult:
        return broken

    pool = SolvePool(workers=1, queue_limit=1, plan_fn=buggy_planner)
    try:
        with pytest.raises(NonFiniteResult, match="level2.trajectory"):
            pool.submit(parse_scenario(street())).result()
        assert pool.stats().cached == 0
    finally:
        pool.shutdown()


# ------------------------------------------------------------------ found by fuzzing the live service (csplan serve)


@pytest.mark.parametrize(("where", "value", "path"), [
    (("ego", "speed"), "8", "ego.speed"), (("horizon", "steps"), "10", "horizon.steps"),
    (("epsilon",), "0.1", "epsilon"), (("ego", "position"), ["1", 0.0], "ego.position"),
    (("obstacles", 0, "severity"), "200", "obstacles.0.severity"),
    (("severity_table",), {"preset": "setting_1", "car": "30"}, "severity_table"),
])
async def test_strings_are_not_numbers(client: httpx.AsyncClient, where: tuple[Any, ...], value: Any,
                                       path: str) -> None:
    """pydantic's lax mode read "8" as 8 where the schema says number: the server took what the schema rejects."""
    r = await client.post("/api/plan", json=_street_with(where, value))
    assert paths(r) == [path] and "not a string" in r.json()["detail"][0]["msg"]
    named = await client.post("/api/scenarios", json={**street(), "name": "5"})  # strings stay strings
    assert named.status_code == 201
    ref = await client.post("/api/plan", json={"scenario_id": "builtin-scenario1", "epsilon": "0.1"})
    assert paths(ref) == ["epsilon"]


@pytest.mark.parametrize("duration", [5e-324, 1e-300, 0.05])
async def test_a_vanishing_horizon_is_422_naming_it(client: httpx.AsyncClient, duration: float) -> None:
    """horizon.duration = 5e-324 gave a 'failed' plan (ZeroDivisionError in the planner's cost scale)."""
    body = street()
    body["horizon"]["duration"] = duration
    assert paths(await client.post("/api/plan", json=body)) == ["horizon.duration"]
    ref = await client.post("/api/plan", json={"scenario_id": "builtin-scenario1", "horizon": {"duration": duration}})
    assert paths(ref) == ["horizon.duration"]


async def test_export_and_sweep_bodies_refuse_huge_revisions_and_booleans(client: httpx.AsyncClient) -> None:
    """POST /api/commonroad/export with revision 1e20 was a 500 (an uncaught ValidationError); true was read as 1."""
    axes = {"axes": [{"path": "epsilon", "values": [0.1]}]}
    for url, extra in (("/api/commonroad/export", {}), ("/api/sweeps", axes)):
        for revision in (HUGE, True, "1"):
            r = await client.post(url, json={"scenario_id": "builtin-scenario1", "revision": revision, **extra})
            assert paths(r) == ["revision"], (url, revision)
    r = await client.post("/api/sweeps", json={"scenario_id": "builtin-scenario1",
                                               "axes": [{"path": "epsilon", "start": "0", "stop": 1, "count": 2}]})
    assert paths(r) == ["axes.0.start"]


async def test_scenario_or_scenario_id_is_in_the_schema(client: httpx.AsyncClient, openapi: dict[str, Any]) -> None:
    """{} passed the export and sweep schemas (both fields optional) and the server answered 422."""
    registry = openapi["components"]["schemas"]
    for name, extra in (("ExportBody", {}), ("SweepBody", {"axes": [{"path": "epsilon", "values": [0.1]}]})):
        one_of = registry[name]["oneOf"]
        for body, ok in (({}, False), ({"scenario_id": "builtin-scenario1"}, True), ({"scenario": {}}, True),
                         ({"scenario": {}, "scenario_id": "x"}, False), ({"scenario": None, "scenario_id": "x"}, True)):
            valid = jsonschema.Draft202012Validator({"oneOf": one_of}).is_valid({**body, **extra})
            assert valid == ok, (name, body)
    r = await client.post("/api/commonroad/export", json={})
    assert r.status_code == 422


async def test_the_import_example_imports(client: httpx.AsyncClient, openapi: dict[str, Any]) -> None:
    """The published example of the import body was '<commonRoad ...>...</commonRoad>': a 422."""
    example = openapi["paths"]["/api/scenarios/import"]["post"]["requestBody"]["content"]["application/xml"]["example"]
    r = await client.post("/api/scenarios/import", content=example, headers={"content-type": "application/xml"})
    assert r.status_code == 201, r.text


async def test_405_lists_every_method_of_the_path(client: httpx.AsyncClient) -> None:
    """Allow named only the first route's method (GET) on paths that also take POST, PUT or DELETE."""
    for path, allowed in (("/api/scenarios", "GET, POST"), ("/api/scenarios/builtin-scenario1", "DELETE, GET, PUT"),
                          ("/api/sweeps", "GET, POST"), ("/api/scenarios/import", "POST")):
        for method in ("OPTIONS", "PATCH"):
            r = await client.request(method, path)
            assert r.status_code == 405 and r.headers["allow"] == allowed, (method, path)


async def test_an_open_library_declares_no_security(client: httpx.AsyncClient, openapi: dict[str, Any],
                                                    tmp_path: Path) -> None:
    """Without CSPLAN_API_TOKEN the schema said writes need a bearer token; the server took them without."""
    ops = [op for item in openapi["paths"].values() for op in item.values()]
    assert not any("security" in op for op in ops) and "securitySchemes" not in openapi["components"]
    assert (await client.post("/api/scenarios", json=street())).status_code == 201
    async with Client(make_settings(tmp_path, api_token="s3cret")) as locked:
        schema = (await locked.get("/api/openapi.json")).json()
        assert schema["paths"]["/api/scenarios"]["post"]["security"] and "401" in schema["paths"]["/api/scenarios"][
            "post"]["responses"]


async def test_an_obstacle_with_a_trajectory_has_no_speed_in_the_schema_too(openapi: dict[str, Any]) -> None:
    obstacle = openapi["components"]["schemas"]["Obstacle"]
    check = jsonschema.Draft202012Validator({"if": obstacle["if"], "then": obstacle["then"]})
    trajectory = [[0, 1, 1, 0], [1, 2, 1, 0]]
    assert not check.is_valid({"speed": 1.0, "trajectory": trajectory})
    assert check.is_valid({"speed": 0.0, "trajectory": trajectory}) and check.is_valid({"speed": 1.0})
    assert check.is_valid({"speed": 1.0, "trajectory": None})


def _commonroad_example(client_schema: dict[str, Any]) -> str:
    content = client_schema["paths"]["/api/scenarios/import"]["post"]["requestBody"]["content"]
    return str(content["application/xml"]["example"])


@pytest.mark.parametrize("angle", ["1e300", "inf", "-1e300", "nan"])
async def test_an_unbounded_orientation_in_a_commonroad_file_is_422_not_a_hang(
        client: httpx.AsyncClient, openapi: dict[str, Any], angle: str) -> None:
    """commonroad-io normalises an orientation by subtracting 2 pi in a loop: 1e300 never answered
    and kept a core spinning. Checked before commonroad-io reads the file."""
    xml = _commonroad_example(openapi).replace("<orientation><exact>0.0</exact></orientation>",
                                               f"<orientation><exact>{angle}</exact></orientation>", 1)
    r = await client.post("/api/scenarios/import", content=xml, headers={"content-type": "application/xml"})
    assert paths(r) == ["commonRoad"] and "orientation" in r.json()["detail"][0]["msg"]


async def test_a_zero_time_step_in_a_commonroad_file_is_422(client: httpx.AsyncClient,
                                                            openapi: dict[str, Any]) -> None:
    """timeStepSize="0" was a 500 (ZeroDivisionError in the mapping), then a 422 that said
    "ZeroDivisionError"; now the 422 names the attribute and what it must be."""
    xml = _commonroad_example(openapi).replace('timeStepSize="0.1"', 'timeStepSize="0"')
    r = await client.post("/api/scenarios/import", content=xml, headers={"content-type": "application/xml"})
    assert r.status_code == 422
    assert paths(r) == ["timeStepSize"] and "must be a positive number" in r.json()["detail"][0]["msg"]


async def test_the_two_forms_of_a_sweep_axis_are_in_the_schema(openapi: dict[str, Any]) -> None:
    """{"path", "start", "count"} passed the schema; the server wants start, stop and count, or values."""
    one_of = jsonschema.Draft202012Validator({"oneOf": openapi["components"]["schemas"]["AxisBody"]["oneOf"]})
    for axis, ok in (({"start": 0, "count": 2}, False), ({"start": 0, "stop": 1, "count": 2}, True),
                     ({"values": [1.0]}, True), ({"values": [1.0], "start": 0, "stop": 1, "count": 2}, False),
                     ({}, False)):
        assert one_of.is_valid({"path": "epsilon", **axis}) == ok, axis


# ------------------------------------------------------------------ found by bench/red_team.py


async def test_a_speck_below_a_centimetre_is_422_naming_its_size(client: httpx.AsyncClient) -> None:
    """A 1e-200 m obstacle would give a NaN severity: the smallest size is 1 cm, checked with the rest
    of the scenario, and the 422 names the field."""
    body = street()
    body["obstacles"].append({"id": "dot", "kind": "unknown", "shape": "circle", "position": [15.0, 0.0],
                              "length": 1e-200, "width": 1e-200})
    assert paths(await client.post("/api/plan", json=body)) == ["obstacles.1.length", "obstacles.1.width"]
    body["obstacles"][1].update(length=0.01, width=0.01)  # the smallest size plans to a finite answer
    r = await client.post("/api/plan", json=body)
    assert r.status_code == 200, r.text


async def test_a_body_the_decoder_cannot_read_is_400_saying_why(client: httpx.AsyncClient) -> None:
    import gzip
    import json

    raw = json.dumps(street()).encode()
    headers = {"content-type": "application/json"}
    r = await client.post("/api/plan", content=gzip.compress(raw), headers={**headers, "content-encoding": "gzip"})
    assert r.status_code == 400 and "Content-Encoding 'gzip' is not supported" in r.json()["detail"]
    r = await client.post("/api/plan", content=b"[" * 5000 + b"]" * 5000, headers=headers)
    assert r.status_code == 400 and "nested too deeply" in r.json()["detail"]
    r = await client.post("/api/plan", content=b'{"epsilon": ' + b"9" * 5000 + b"}", headers=headers)
    assert r.status_code == 400 and "too many digits" in r.json()["detail"]
