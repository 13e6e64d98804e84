"""The HTTP contract, in-process (httpx over ASGITransport): every endpoint and error status."""

from __future__ import annotations

import asyncio
import json
import re
import threading
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from openapi_spec_validator import validate

from app.pool import PoolFull
from planner import PlannerOptions, parse_scenario, plan
from planner.formulation.evaluate import severity_field
from planner.model.presets import SEVERITY_PRESETS
from tests.app.api.conftest import SCENARIOS, Client, deep, make_settings, street, without_timing

pytestmark = pytest.mark.anyio
APP_OPTIONS = PlannerOptions(time_budget_s=120.0, workers=1)  # what make_settings gives the app


def library_plan(body: dict[str, Any]) -> dict[str, Any]:
    return without_timing(plan(parse_scenario(body), options=APP_OPTIONS).to_dict())


def paths(resp: httpx.Response) -> list[str]:
    assert resp.status_code == 422, resp.text
    return [d["path"] for d in resp.json()["detail"]]


# ------------------------------------------------------------------ meta, docs, schema


async def test_health_and_version(client: httpx.AsyncClient) -> None:
    r = await client.get("/api/health")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok" and body["database"] == "ok" and body["solver"] == "ok"
    assert body["pool"]["workers"] == 2 and body["pool"]["queue_limit"] == 18
    v = (await client.get("/api/version")).json()
    assert v["name"] == "csplan" and v["api_version"] == "1" and v["scenario_schema_version"] == 1
    assert v["database_schema"] == "0009" and re.match(r"\d+\.\d+", v["casadi"])


async def test_health_reports_an_unreachable_database(client: httpx.AsyncClient) -> None:
    store = client._transport.app.state.store  # type: ignore[attr-defined]
    store.engine.dispose()
    real = store.ping

    def broken() -> None:
        raise OSError("disk gone")

    store.ping = broken
    try:
        r = await client.get("/api/health")
    finally:
        store.ping = real
    assert r.status_code == 503 and r.json()["status"] == "degraded" and "unreachable" in r.json()["database"]


async def test_openapi_schema_is_valid_and_documents_every_endpoint(client: httpx.AsyncClient) -> None:
    schema = (await client.get("/api/openapi.json")).json()
    validate(schema)
    expected = {
        ("/api/plan", "post"), ("/api/severity-map", "post"), ("/api/severity-presets", "get"),
        ("/api/scenarios", "get"), ("/api/scenarios", "post"), ("/api/scenarios/{scenario_id}", "get"),
        ("/api/scenarios/{scenario_id}", "put"), ("/api/scenarios/{scenario_id}", "delete"),
        ("/api/scenarios/{scenario_id}/undelete", "post"), ("/api/scenarios/{scenario_id}/revisions", "get"),
        ("/api/health", "get"), ("/api/version", "get"),
    }
    got = {(p, m) for p, ops in schema["paths"].items() for m in ops}
    assert expected <= got
    for p, m in expected:
        assert schema["paths"][p][m].get("summary"), (p, m)
    # request examples are the paper scenarios
    examples = schema["paths"]["/api/plan"]["post"]["requestBody"]["content"]["application/json"]["examples"]
    file1 = json.loads((SCENARIOS / "scenario1.json").read_text())
    assert examples["scenario1"]["value"]["obstacles"] == parse_scenario(file1).to_json_dict()["obstacles"]
    assert {"scenario2", "scenario2_child", "library_reference"} <= set(examples)
    sev = schema["paths"]["/api/severity-map"]["post"]["requestBody"]["content"]["application/json"]["examples"]
    assert sev["scenario1"]["value"]["grid"]["resolution"] > 0
    assert "409" in schema["paths"]["/api/scenarios/{scenario_id}"]["put"]["responses"]
    assert "503" in schema["paths"]["/api/plan"]["post"]["responses"]


async def test_docs_work_offline(client: httpx.AsyncClient) -> None:
    r = await client.get("/docs")
    assert r.status_code == 200 and "SwaggerUIBundle" in r.text
    refs = re.findall(r"""(?:src|href|url)\s*[:=]\s*["']([^"']+)["']""", r.text)
    assert refs and all(ref.startswith("/") for ref in refs), refs
    assert "http://" not in r.text and "https://" not in r.text
    for ref in refs:
        asset = await client.get(ref)
        assert asset.status_code == 200, ref
    bundle = await client.get("/static/swagger-ui/swagger-ui-bundle.js")
    assert len(bundle.content) > 500_000
    assert (await client.get("/", follow_redirects=False)).headers["location"] == "/docs"


async def test_severity_presets_are_table_1(client: httpx.AsyncClient) -> None:
    r = await client.get("/api/severity-presets")
    assert r.status_code == 200
    body = r.json()
    assert {k: v["table"] for k, v in body.items()} == SEVERITY_PRESETS
    assert body["setting_1"]["table"]["pedestrian"] == 40 and body["setting_2"]["table"]["pedestrian"] == 200
    assert body["setting_1"]["table"]["bus"] == 30 and body["setting_1"]["table"]["building"] == 10


# ------------------------------------------------------------------ planning


async def test_plan_a_scenario_body_equals_the_library_call(client: httpx.AsyncClient) -> None:
    body = street(y=0.2)
    r = await client.post("/api/plan", json=body)
    assert r.status_code == 200, r.text
    assert r.headers["x-csplan-cache"] == "miss"
    got = r.json()
    assert r.headers["content-encoding"] == "gzip"  # large results are compressed for clients that accept it
    assert set(got) == set(plan(parse_scenario(body), options=APP_OPTIONS).to_dict()) | {"plan_id"}
    assert without_timing(got) == library_plan(body)
    again = await client.post("/api/plan", json=body)
    assert again.headers["x-csplan-cache"] == "hit" and without_timing(again.json()) == without_timing(got)
    assert again.json()["timing"] == got["timing"] and again.json()["plan_id"] != got["plan_id"]


async def test_plan_a_library_reference_with_overrides(client: httpx.AsyncClient) -> None:
    saved = (await client.post("/api/scenarios", json=street(y=0.4))).json()
    ref = {"scenario_id": saved["id"], "revision": 1, "epsilon": 0.2, "severity_table": "setting_2",
           "horizon": {"duration": 1.2}}
    r = await client.post("/api/plan", json=ref)
    assert r.status_code == 200, r.text
    changed = deep(street(y=0.4))
    changed.update(epsilon=0.2, severity_table="setting_2", horizon={"duration": 1.2, "steps": 10})
    assert without_timing(r.json()) == library_plan(changed)
    assert r.json()["level2"]["trajectory"]["t"][-1] == pytest.approx(1.2)


async def test_plan_a_builtin_by_reference_is_accepted(client: httpx.AsyncClient) -> None:
    # planning scenario 1 itself is covered by the real-server test; here: the reference resolves
    r = await client.post("/api/plan", json={"scenario_id": "builtin-scenario1", "horizon": {"steps": 401}})
    assert paths(r) == ["horizon.steps"]


async def test_plan_errors(client: httpx.AsyncClient) -> None:
    # 404: unknown id and unknown revision
    assert (await client.post("/api/plan", json={"scenario_id": "nope"})).status_code == 404
    saved = (await client.post("/api/scenarios", json=street())).json()
    r = await client.post("/api/plan", json={"scenario_id": saved["id"], "revision": 7})
    assert r.status_code == 404 and "revision 7" in r.json()["detail"]
    # 422 names the field path and the rule
    bad = street()
    bad["obstacles"][0].update(shape="rectangle", length=-1.0, width=1.0)
    r = await client.post("/api/plan", json=bad)
    assert paths(r) == ["obstacles.0.length"] and "greater than or equal to 0.01" in r.json()["detail"][0]["msg"]
    bad = street()
    bad["obstacles"].append(deep(bad["obstacles"][0]))
    assert paths(await client.post("/api/plan", json=bad)) == ["obstacles.1.id"]
    bad = street()
    bad["horizon"]["duration"] = 16.0
    assert paths(await client.post("/api/plan", json=bad)) == ["horizon.duration"]
    bad = street()
    bad["horizon"]["steps"] = 401
    assert paths(await client.post("/api/plan", json=bad)) == ["horizon.steps"]
    bad = street()
    bad["obstacles"] = [{"id": f"p{i}", "kind": "pedestrian", "position": [10.0 + i, 5.0]} for i in range(101)]
    r = await client.post("/api/plan", json=bad)
    assert paths(r) == ["obstacles"] and "at most 100" in r.json()["detail"][0]["msg"]
    assert r.json()["detail"][0]["type"] == "limit"
    bad = street()
    bad["ego"]["speed"] = 700.0
    assert paths(await client.post("/api/plan", json=bad)) == ["ego.speed"]
    text = json.dumps(street()).replace('"speed": 8.0', '"speed": NaN')
    r = await client.post("/api/plan", content=text, headers={"content-type": "application/json"})
    assert paths(r) == ["ego.speed"] and "finite" in r.json()["detail"][0]["msg"]
    r = await client.post("/api/plan", json={"scenario_id": saved["id"], "epsilon": -1})
    assert paths(r) == ["epsilon"]
    r = await client.post("/api/plan", json={"scenario_id": saved["id"], "unknown": 1})
    assert paths(r) == ["unknown"]
    r = await client.post("/api/plan", content=b"{not json", headers={"content-type": "application/json"})
    assert paths(r) == [""] and r.json()["detail"][0]["msg"].startswith("invalid JSON at character 1")
    # 413: body over the limit, refused before it is parsed
    huge = street()
    huge["description"] = "x" * 1_100_000
    r = await client.post("/api/plan", json=huge)
    assert r.status_code == 413 and "1000000" in r.json()["detail"]


async def test_plan_out_of_time_is_best_effort_not_500(tmp_path: Path) -> None:
    async with Client(make_settings(tmp_path, plan_budget_s=0.001)) as c:
        r = await c.post("/api/plan", json=street(y=0.3))
    assert r.status_code == 200
    assert r.json()["status"] == "best_effort" and "budget" in r.json()["message"]


async def test_twenty_simultaneous_plans_answered_and_one_more_gets_503(tmp_path: Path) -> None:
    """workers 2 + queue 18 = 20 admitted; the 21st is refused with Retry-After, not left hanging.

    The solves wait until the refusal has happened (a gate around the real plan function), so
    no plan can finish and free a place before the 21st request arrives.
    """
    bodies = [street(y=5.0 + 0.05 * i) for i in range(21)]  # beside the path: quick plans
    want = [library_plan(b) for b in bodies]  # sequential, in this process
    async with Client(make_settings(tmp_path, workers=2, queue_limit=18, retry_after_s=3)) as c:
        pool = c._transport.app.state.pool  # type: ignore[attr-defined]
        refused = threading.Event()
        real_submit, real_plan = pool.submit_with_info, pool.plan_fn

        def submit(*args: Any, **kw: Any) -> Any:
            try:
                return real_submit(*args, **kw)
            except PoolFull:
                refused.set()
                raise

        waited_out: list[object] = []  # solves whose gate opened by its timeout, not by the refusal

        def gated_plan(*args: Any) -> Any:
            if not refused.wait(60):
                waited_out.append(args)
            return real_plan(*args)

        pool.submit_with_info, pool.plan_fn = submit, gated_plan
        responses = await asyncio.gather(*(c.post("/api/plan", json=b) for b in bodies))
        codes = [r.status_code for r in responses]
        assert codes.count(503) == 1 and codes.count(200) == 20, codes
        no = responses[codes.index(503)]
        assert no.headers["retry-after"] == "3" and "queue is full" in no.json()["detail"]
        got = {i: without_timing(r.json()) for i, r in enumerate(responses) if r.status_code == 200}
        assert len(got) == 20
        for i, result in got.items():
            assert result == want[i], f"plan {i} differs from the sequential one"
        stats = (await c.get("/api/health")).json()["pool"]
        assert stats["running"] == 0 and stats["queued"] == 0 and stats["solved"] == 20
    assert not waited_out  # the refusal came while the 20 waited: the 21st was not left hanging


async def test_planning_never_blocks_the_event_loop(tmp_path: Path) -> None:
    async with Client(make_settings(tmp_path, workers=1, queue_limit=4)) as c:
        pool = c._transport.app.state.pool  # type: ignore[attr-defined]
        answered, real_plan = threading.Event(), pool.plan_fn
        waited_out: list[object] = []  # solves whose gate opened by its timeout, not by health's answer

        def held_plan(*args: Any) -> Any:  # a solve that runs until health has answered
            if not answered.wait(60):
                waited_out.append(args)
            return real_plan(*args)

        pool.plan_fn = held_plan
        plans = [asyncio.create_task(c.post("/api/plan", json=street(y=0.1 * i))) for i in range(3)]
        await asyncio.sleep(0.05)
        r = await c.get("/api/health")
        answered.set()
        assert r.status_code == 200 and r.json()["pool"]["running"] + r.json()["pool"]["queued"] >= 1
        assert not waited_out, "health waited behind the solves"
        assert [p.status_code for p in await asyncio.gather(*plans)] == [200, 200, 200]


# ------------------------------------------------------------------ severity map


def grid_body(**kw: Any) -> dict[str, Any]:
    body = {"scenario": street(), "t": 0.0, "grid": {"x": [0.0, 20.0], "y": [-5.0, 5.0], "resolution": 0.5}}
    body.update(kw)
    return body


async def test_severity_map_numbers_are_the_planner_field(client: httpx.AsyncClient) -> None:
    body = grid_body(ego_speed=6.0, ego_heading=0.3)
    r = await client.post("/api/severity-map", json=body)
    assert r.status_code == 200, r.text
    m = r.json()
    assert len(m["x"]) == 41 and len(m["y"]) == 21 and len(m["severity"]) == 21 and len(m["severity"][0]) == 41
    gx, gy = np.meshgrid(m["x"], m["y"])
    want = severity_field(parse_scenario(street()), 0.0, gx, gy, 6.0, 0.3)
    np.testing.assert_allclose(m["severity"], want, rtol=1e-12)
    peak = np.unravel_index(np.argmax(want), want.shape)
    assert abs(m["x"][peak[1]] - 10.0) < 4.0 and m["max"] == pytest.approx(want.max())
    assert m["ego_speed"] == 6.0 and m["ego_heading"] == 0.3
    assert min(map(min, m["severity"])) >= 0.0


async def test_severity_map_png_has_a_stated_colour_scale(client: httpx.AsyncClient) -> None:
    r = await client.post("/api/severity-map?format=png&vmax=500", json=grid_body())
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert r.content[:8] == b"\x89PNG\r\n\x1a\n" and len(r.content) > 5000
    assert r.headers["x-colour-scale"] == "viridis"
    assert r.headers["x-colour-scale-min"] == "0" and r.headers["x-colour-scale-max"] == "500"
    default = await client.post("/api/severity-map?format=png", json=grid_body())
    top = float(default.headers["x-colour-scale-max"])
    numbers = (await client.post("/api/severity-map", json=grid_body())).json()
    assert top == pytest.approx(numbers["max"], rel=1e-5)


async def test_severity_map_errors(client: httpx.AsyncClient) -> None:
    r = await client.post("/api/severity-map", json=grid_body(grid={"x": [0, 1000], "y": [0, 1000], "resolution": 1}))
    assert paths(r) == ["grid.resolution"] and "250000" in r.json()["detail"][0]["msg"]
    assert paths(await client.post("/api/severity-map",
                                   json=grid_body(grid={"x": [5, 1], "y": [0, 1], "resolution": 1}))) == ["grid.x"]
    assert paths(await client.post("/api/severity-map",
                                   json=grid_body(grid={"x": [0, 1], "y": [0, 1], "resolution": 0}))) == [
        "grid.resolution"]
    assert paths(await client.post("/api/severity-map", json=grid_body(t=-1))) == ["t"]
    assert paths(await client.post("/api/severity-map", json=grid_body(ego_speed=1e9))) == ["ego_speed"]
    bad = street()
    bad["obstacles"][0]["fuzziness"] = 0
    assert paths(await client.post("/api/severity-map", json=grid_body(scenario=bad))) == [
        "scenario.obstacles.0.fuzziness"]
    r = await client.post("/api/severity-map?format=gif", json=grid_body())
    assert paths(r) == ["query.format"]


# ------------------------------------------------------------------ scenario library


async def test_library_lifecycle(client: httpx.AsyncClient) -> None:
    listing = (await client.get("/api/scenarios")).json()
    builtins = [i for i in listing["items"] if i["builtin"]]
    assert {b["id"] for b in builtins} == {f"builtin-{p.stem}" for p in SCENARIOS.glob("*.json")}
    assert listing["total"] == len(builtins)

    # create: 201, generated id, Location, both body forms
    body = street(name="../../etc/passwd")
    r = await client.post("/api/scenarios", json=body)
    assert r.status_code == 201, r.text
    rec = r.json()
    sid = rec["id"]
    assert re.fullmatch(r"[0-9a-f]{32}", sid) and r.headers["location"] == f"/api/scenarios/{sid}"
    assert rec["revision"] == 1 and rec["name"] == "../../etc/passwd" and rec["scenario"] == parse_scenario(
        body).to_json_dict()
    wrapped = await client.post("/api/scenarios", json={"scenario": street(name="wrapped")})
    assert wrapped.status_code == 201 and wrapped.json()["name"] == "wrapped"

    # put: a new revision on the head, 409 on a stale base
    v2 = street(y=1.0, name="v2")
    r = await client.put(f"/api/scenarios/{sid}", json={"scenario": v2, "base_revision": 1})
    assert r.status_code == 200 and r.json()["revision"] == 2
    r = await client.put(f"/api/scenarios/{sid}", json={"scenario": street(name="late"), "base_revision": 1})
    assert r.status_code == 409
    assert r.json()["head_revision"] == 2 and r.json()["base_revision"] == 1 and "in between" in r.json()["detail"]
    assert (await client.get(f"/api/scenarios/{sid}")).json()["name"] == "v2"

    # get: head and old revision
    head = (await client.get(f"/api/scenarios/{sid}")).json()
    assert head["revision"] == head["head_revision"] == 2 and head["scenario"]["obstacles"][0]["position"] == [10, 1]
    old = (await client.get(f"/api/scenarios/{sid}", params={"revision": 1})).json()
    assert old["revision"] == 1 and old["head_revision"] == 2 and old["name"] == "../../etc/passwd"
    revs = (await client.get(f"/api/scenarios/{sid}/revisions")).json()
    assert [x["revision"] for x in revs["items"]] == [2, 1] and revs["id"] == sid

    # delete: gone from the list, listed as deleted, 404 on get; undo brings every revision back
    r = await client.delete(f"/api/scenarios/{sid}")
    assert r.status_code == 200 and r.json()["deleted"] is True
    assert sid not in [i["id"] for i in (await client.get("/api/scenarios")).json()["items"]]
    deleted = (await client.get("/api/scenarios", params={"deleted": "true"})).json()
    assert [i["id"] for i in deleted["items"]] == [sid] and deleted["total"] == 1
    r = await client.get(f"/api/scenarios/{sid}")
    assert r.status_code == 404 and "undelete" in r.json()["detail"]
    assert (await client.delete(f"/api/scenarios/{sid}")).status_code == 404
    peek = await client.get(f"/api/scenarios/{sid}", params={"include_deleted": "true"})
    assert peek.status_code == 200 and peek.json()["deleted"] and peek.json()["name"] == "v2"
    r = await client.post(f"/api/scenarios/{sid}/undelete")
    assert r.status_code == 200 and r.json()["deleted"] is False and r.json()["revision"] == 2
    r = await client.post(f"/api/scenarios/{sid}/undelete")  # a live scenario: a conflict with its state
    assert r.status_code == 409 and "not deleted" in r.json()["detail"]
    assert len((await client.get(f"/api/scenarios/{sid}/revisions")).json()["items"]) == 2

    # listing: pagination
    page = (await client.get("/api/scenarios", params={"limit": 2, "offset": 1})).json()
    assert len(page["items"]) == 2 and page["total"] == len(builtins) + 2


async def test_library_errors(client: httpx.AsyncClient) -> None:
    for bad in ("nope", "..", "a%2F..%2Fb", "x" * 70):
        assert (await client.get(f"/api/scenarios/{bad}")).status_code in (404, 422), bad
        assert (await client.get(f"/api/scenarios/{bad}/revisions")).status_code in (404, 422), bad
    assert (await client.get("/api/scenarios/nope")).status_code == 404
    assert (await client.put("/api/scenarios/nope", json={"scenario": street(), "base_revision": 1})).status_code == 404
    assert (await client.delete("/api/scenarios/nope")).status_code == 404
    assert (await client.post("/api/scenarios/nope/undelete")).status_code == 404
    # built-ins are read-only
    r = await client.put("/api/scenarios/builtin-scenario1", json={"scenario": street(), "base_revision": 1})
    assert r.status_code == 403 and "read-only" in r.json()["detail"]
    assert (await client.delete("/api/scenarios/builtin-scenario1")).status_code == 403
    b = (await client.get("/api/scenarios/builtin-scenario1")).json()
    assert b["builtin"] and b["scenario"]["name"].startswith("Scenario 1")
    assert (await client.get("/api/scenarios/builtin-scenario1", params={"revision": 2})).status_code == 404
    # 422 with the path inside the body
    sid = (await client.post("/api/scenarios", json=street())).json()["id"]
    bad = street()
    bad["obstacles"][0]["kind"] = "dragon"
    r = await client.put(f"/api/scenarios/{sid}", json={"scenario": bad, "base_revision": 1})
    assert paths(r)[0] == "scenario.obstacles.0.kind"
    assert paths(await client.put(f"/api/scenarios/{sid}", json={"scenario": street()})) == ["base_revision"]
    assert paths(await client.post("/api/scenarios", json={"scenario": bad}))[0] == "scenario.obstacles.0.kind"
    assert paths(await client.post("/api/scenarios", json=bad))[0] == "obstacles.0.kind"
    many = street()
    many["obstacles"] = [{"id": f"p{i}", "kind": "tree", "position": [i, 9.0]} for i in range(101)]
    assert paths(await client.post("/api/scenarios", json=many)) == ["obstacles"]
    assert (await client.get(f"/api/scenarios/{sid}/revisions")).json()["items"][0]["revision"] == 1


async def test_database_down_answers_503_not_500(client: httpx.AsyncClient, tmp_path: Path) -> None:
    from sqlalchemy import create_engine

    store = client._transport.app.state.store  # type: ignore[attr-defined]
    good = store.engine
    store.engine = create_engine(f"sqlite:///{tmp_path / 'missing' / 'dir' / 'x.sqlite3'}")  # cannot open
    try:
        r = await client.get("/api/scenarios")
        assert r.status_code == 503 and r.headers["retry-after"] and "database" in r.json()["detail"]
        r = await client.post("/api/scenarios", json=street())
        assert r.status_code == 503
    finally:
        store.engine.dispose()
        store.engine = good
    assert (await client.get("/api/scenarios")).status_code == 200


async def test_extra_lifespans_share_the_store_and_pool(tmp_path: Path) -> None:
    """The seam for the designer: it runs inside the app's lifespan and finds store and pool there."""
    from contextlib import asynccontextmanager

    from fastapi import FastAPI

    events: list[str] = []

    @asynccontextmanager
    async def designer(app: FastAPI) -> Any:
        saved = app.state.store.save(parse_scenario(street(name="from the designer")))
        result = await asyncio.wrap_future(app.state.pool.submit(parse_scenario(street(y=0.35))))
        events.append(f"up {saved.id} {result.status}")
        yield
        events.append("down")

    from app.main import create_app

    app = create_app(make_settings(tmp_path), extra_lifespans=[designer])
    async with app.router.lifespan_context(app):
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t") as c:
            sid = events[0].split()[1]
            assert (await c.get(f"/api/scenarios/{sid}")).json()["name"] == "from the designer"
            r = await c.post("/api/plan", json=street(y=0.35))
            assert r.headers["x-csplan-cache"] == "hit"  # the designer's solve, cached
    assert events[0].endswith(("optimal", "acceptable")) and events[-1] == "down"


async def test_severity_maps_are_bounded_too(tmp_path: Path) -> None:
    # 801 x 241 = 193 041 points: a good fraction of a second on a worker thread
    big = grid_body(grid={"x": [-200.0, 200.0], "y": [-60.0, 60.0], "resolution": 0.5})
    async with Client(make_settings(tmp_path, workers=1, queue_limit=0, retry_after_s=4)) as c:
        a, b = await asyncio.gather(c.post("/api/severity-map", json=big), c.post("/api/severity-map", json=big))
        assert sorted([a.status_code, b.status_code]) == [200, 503]
        refused = a if a.status_code == 503 else b
        assert refused.headers["retry-after"] == "4"
        assert (await c.post("/api/severity-map", json=big)).status_code == 200  # free again
