"""``POST /api/scenarios/import`` and ``POST /api/commonroad/export`` over HTTP (in-process)."""

from __future__ import annotations

from pathlib import Path

import httpx
import numpy as np
import pytest

pytest.importorskip("commonroad", reason="CommonRoad tests need the extra csplan[commonroad]")

from planner.result import Trajectory  # noqa: E402

pytestmark = pytest.mark.anyio
DATA = Path(__file__).resolve().parents[2] / "data" / "commonroad"
TUTORIAL = DATA / "ZAM_Tutorial-1_2_T-1.xml"


async def test_import_xml_body_saves_a_library_scenario(client: httpx.AsyncClient) -> None:
    r = await client.post("/api/scenarios/import?duration=1.5", content=TUTORIAL.read_bytes(),
                          headers={"content-type": "application/xml"})
    assert r.status_code == 201, r.text
    rec = r.json()
    assert r.headers["location"] == f"/api/scenarios/{rec['id']}"
    sc = rec["scenario"]
    assert sc["source"]["benchmark_id"] == "ZAM_Tutorial-1_1_T-1" and sc["source"]["planning_problem_id"] == 100
    assert sorted(o["source_type"] for o in sc["obstacles"]) == ["car", "car", "parkedVehicle"]
    assert sc["horizon"] == {"duration": 1.5, "steps": 15}
    stored = (await client.get(f"/api/scenarios/{rec['id']}")).json()
    assert stored["scenario"] == sc and stored["revision"] == 1


async def test_import_multipart_with_a_problem_id(client: httpx.AsyncClient) -> None:
    bay = DATA / "ZAM_Loading_Bay-1_1_T.xml"
    r = await client.post("/api/scenarios/import", params={"problem": 104, "keep_road_boundaries": "true"},
                          files={"file": (bay.name, bay.read_bytes(), "application/xml")})
    assert r.status_code == 201, r.text
    sc = r.json()["scenario"]
    assert sc["source"]["planning_problem_id"] == 104 and sc["source"]["file"] == bay.name
    assert len(sc["obstacles"]) == 67
    assert sc["horizon"]["duration"] == pytest.approx(15.0)  # capped by the service limit


async def test_import_errors_are_422_naming_file_and_element(client: httpx.AsyncClient) -> None:
    r = await client.post("/api/scenarios/import", params={"problem": 7},
                          files={"file": (TUTORIAL.name, TUTORIAL.read_bytes(), "application/xml")})
    assert r.status_code == 422
    item = r.json()["detail"][0]
    assert item["path"] == "planningProblem" and item["msg"].startswith(f"{TUTORIAL.name}: no planning problem")
    r = await client.post("/api/scenarios/import", files={"file": ("notes.txt", b"hello", "text/plain")})
    assert r.status_code == 422 and "notes.txt: not XML" in r.json()["detail"][0]["msg"]
    old = (DATA / "ZAM_Zip-1_56_T-1.xml").read_bytes().replace(b'"2018b"', b'"2017a"')
    r = await client.post("/api/scenarios/import", content=old, headers={"content-type": "text/xml"})
    assert r.status_code == 422 and r.json()["detail"][0]["path"] == "commonRoad.commonRoadVersion"
    r = await client.post("/api/scenarios/import", content=b"{}", headers={"content-type": "application/json"})
    assert r.status_code == 415
    r = await client.post("/api/scenarios/import", files={"other": ("a.xml", b"<x/>", "application/xml")})
    assert r.status_code == 422 and r.json()["detail"][0]["path"] == "file"
    broken = {"content-type": "multipart/form-data; boundary=b"}
    r = await client.post("/api/scenarios/import", content=b"--b\r\nNone--b--\r\n", headers=broken)
    assert r.status_code == 422 and r.json()["detail"][0]["path"] == "file"
    xxe = (b'<?xml version="1.0"?><!DOCTYPE c [<!ENTITY e SYSTEM "file:///etc/hostname">]>'
           b'<commonRoad commonRoadVersion="2020a">&e;</commonRoad>')
    r = await client.post("/api/scenarios/import", content=xxe, headers={"content-type": "application/xml"})
    assert r.status_code == 422 and "may not declare a DTD or entities (<!DOCTYPE c ...> found at line 1)" in r.text


async def test_export_a_posted_result_as_a_solution(client: httpx.AsyncClient, tmp_path: Path) -> None:
    from commonroad.common.solution import CommonRoadSolutionReader

    rec = (await client.post("/api/scenarios/import?duration=1.0", content=TUTORIAL.read_bytes(),
                             headers={"content-type": "application/xml"})).json()
    sc = rec["scenario"]
    e = sc["ego"]
    n = sc["horizon"]["steps"]
    t = np.linspace(0.0, sc["horizon"]["duration"], n + 1)
    states = np.column_stack([e["position"][0] + e["speed"] * t, np.full(n + 1, e["position"][1]),
                              np.zeros(n + 1), np.full(n + 1, e["speed"]), np.zeros(n + 1)])
    result = {"level2": {"trajectory": Trajectory(t, states, np.zeros((n, 2))).to_dict()}, "timing": {"total_s": 1}}
    r = await client.post("/api/commonroad/export", json={"scenario_id": rec["id"], "result": result})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/xml")
    assert 'filename="solution_ZAM_Tutorial-1_1_T-1.xml"' in r.headers["content-disposition"]
    (tmp_path / "solution.xml").write_text(r.text, encoding="utf-8")
    sol = CommonRoadSolutionReader.open(str(tmp_path / "solution.xml"))
    states_back = sol.planning_problem_solutions[0].trajectory.state_list
    assert states_back[-1].position == pytest.approx(states[-1, :2], abs=1e-9)
    r = await client.post("/api/commonroad/export?format=scenario", json={"scenario": sc, "result": result})
    assert r.status_code == 200 and "<commonRoad" in r.text and "dynamicObstacle" in r.text


async def test_export_plans_a_library_scenario_when_no_result_is_given(client: httpx.AsyncClient) -> None:
    rec = (await client.post("/api/scenarios/import?duration=1.0", content=TUTORIAL.read_bytes(),
                             headers={"content-type": "application/xml"})).json()
    r = await client.post("/api/commonroad/export", json={"scenario_id": rec["id"]})
    assert r.status_code == 200, r.text
    assert 'planningProblem="100"' in r.text and r.text.count("<ksState>") == 11
    r = await client.post("/api/commonroad/export", json={"scenario_id": rec["id"], "scenario": rec["scenario"]})
    assert r.status_code == 422
    r = await client.post("/api/commonroad/export", json={"scenario_id": "nope"})
    assert r.status_code == 404
    r = await client.post("/api/commonroad/export", json={"scenario_id": rec["id"], "result": {"level2": {}}})
    assert r.status_code == 422 and r.json()["detail"][0]["path"] == "result.level2.trajectory"
    far = Trajectory(np.array([0.0, 1e9]), np.zeros((2, 5)), np.zeros((1, 2))).to_dict()
    r = await client.post("/api/commonroad/export", json={"scenario_id": rec["id"], "result": {"level2": {
        "trajectory": far}}})
    assert r.status_code == 422 and "after the scenario's horizon" in r.json()["detail"][0]["msg"]


async def test_openapi_documents_the_commonroad_operations(client: httpx.AsyncClient) -> None:
    schema = (await client.get("/api/openapi.json")).json()
    imp = schema["paths"]["/api/scenarios/import"]["post"]
    assert imp["operationId"] == "import_commonroad"
    assert {"application/xml", "multipart/form-data"} <= set(imp["requestBody"]["content"])
    exp = schema["paths"]["/api/commonroad/export"]["post"]
    assert exp["operationId"] == "export_commonroad" and "application/xml" in exp["responses"]["200"]["content"]


async def test_import_needs_the_write_token_when_the_server_sets_one(tmp_path: Path) -> None:
    pytest.importorskip("app.security", reason="the service has no write token (CSPLAN_API_TOKEN) yet")
    from tests.app.api.conftest import Client, make_settings

    async with Client(make_settings(tmp_path, api_token="s3cret")) as c:
        body, xml = TUTORIAL.read_bytes(), {"content-type": "application/xml"}
        assert (await c.post("/api/scenarios/import", content=body, headers=xml)).status_code == 401
        wrong = {**xml, "authorization": "Bearer nope"}
        assert (await c.post("/api/scenarios/import", content=body, headers=wrong)).status_code == 403
        right = {**xml, "authorization": "Bearer s3cret"}
        assert (await c.post("/api/scenarios/import?duration=1", content=body, headers=right)).status_code == 201
