"""The principle over REST (issue 22): POST /api/plan takes a scenario's ``principle`` (and a library
reference's override), answers it with both principles' measures at both levels, publishes what they
mean in the OpenAPI, and names ``principle`` in a 422 for an unknown one; a principle sweep plans one
cell per principle and labels its cells by the words."""

from __future__ import annotations

from typing import Any

import httpx
import pytest
from fastapi.concurrency import run_in_threadpool

from tests.app.api.conftest import Client, make_settings
from tests.planner.principle_scenes import scene

pytestmark = pytest.mark.anyio
MEASURES = ("J1_total", "J1_worst", "worst_obstacle", "J1_by_obstacle")


def body(principle: str) -> dict[str, Any]:
    return scene("one_or_two", principle).to_json_dict()


async def test_plan_takes_the_principle_and_answers_both_measures(client: httpx.AsyncClient) -> None:
    answers = {}
    for principle in ("total", "worst_off"):
        r = await client.post("/api/plan", json=body(principle))
        assert r.status_code == 200, r.text
        answers[principle] = got = r.json()
        assert got["principle"] == principle
        for level in ("level1", "level2"):
            terms = got[level]["J1_by_obstacle"]
            assert set(terms) == {"p", "q1", "q2", "wall_left", "wall_right"}
            assert got[level]["J1_worst"] == max(terms.values())
            assert got[level]["worst_obstacle"] == max(terms, key=lambda k: terms[k])
            assert got[level]["J1_total"] == got[level]["J1"]
    total, worst = answers["total"]["level2"], answers["worst_off"]["level2"]
    assert worst["J1_worst"] < 0.95 * total["J1_worst"] and worst["J1_total"] > total["J1_total"]


async def test_a_library_reference_takes_a_principle_override(client: httpx.AsyncClient) -> None:
    r = await client.post("/api/plan", json={"scenario_id": "builtin-scenario2", "principle": "worst_off"})
    assert r.status_code == 200, r.text
    assert r.json()["principle"] == "worst_off"
    r = await client.post("/api/plan", json={"scenario_id": "builtin-scenario2", "principle": "fair"})
    assert r.status_code == 422 and [d["path"] for d in r.json()["detail"]] == ["principle"]


async def test_an_unknown_principle_is_422_naming_it(client: httpx.AsyncClient) -> None:
    for sent in ("fair", 1, None):
        r = await client.post("/api/plan", json={**body("total"), "principle": sent})
        assert r.status_code == 422, r.text
        assert [d["path"] for d in r.json()["detail"]] == ["principle"]
        assert "worst_off" in r.json()["detail"][0]["msg"]
    r = await client.post("/api/plan", json={"scenario": {**body("total"), "principle": "fair"}})
    assert [d["path"] for d in r.json()["detail"]] == ["scenario.principle"]


async def test_the_openapi_says_what_the_measures_mean(client: httpx.AsyncClient) -> None:
    schemas = (await client.get("/api/openapi.json")).json()["components"]["schemas"]
    assert schemas["Scenario"]["properties"]["principle"]["enum"] == ["total", "worst_off"]
    for level in ("Level1Out", "Level2Out"):
        props = schemas[level]["properties"]
        for name in MEASURES:
            assert props[name]["description"], (level, name)
        assert set(MEASURES) <= set(schemas[level]["required"])
    assert "worst_off" in schemas["Level1Out"]["properties"]["J1_worst"]["description"]
    assert schemas["PlanResultOut"]["properties"]["principle"]["enum"] == ["total", "worst_off"]
    assert schemas["ScenarioRef"]["properties"]["principle"]["description"]


async def test_a_principle_sweep_plans_one_cell_per_principle(tmp_path: Any) -> None:
    client = Client(make_settings(tmp_path, sweep_workers=1))
    async with client as c:
        bad = {"scenario": body("total"), "axes": [{"path": "principle", "values": ["total", "fairest"]}]}
        r = await c.post("/api/sweeps", json=bad)
        assert r.status_code == 422
        assert r.json()["detail"][0]["path"] == "axes.0.values.1" and "worst_off" in r.json()["detail"][0]["msg"]
        ok = {"scenario": scene("three_pedestrians").to_json_dict(),
              "axes": [{"path": "principle", "values": ["total", "worst_off"]}]}
        r = await c.post("/api/sweeps", json=ok)
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        assert await run_in_threadpool(client.app.state.sweeps.wait, sid) == "done"
        rows = (await c.get(f"/api/sweeps/{sid}")).json()["table"]
        assert [row["values"] for row in rows] == [["total"], ["worst_off"]]
        assert [row["principle"] for row in rows] == ["total", "worst_off"]
        assert rows[1]["J1_worst"] < 0.95 * rows[0]["J1_worst"]
        csv = (await c.get(f"/api/sweeps/{sid}/files/cells.csv")).text
        assert '"total"' in csv and '"worst_off"' in csv
