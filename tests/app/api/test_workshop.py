"""A workshop server: the write token, warm re-plans by plan_id, and the pool sharing the cores."""

from __future__ import annotations

import asyncio
import threading
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.plans import PlanRegistry, UnknownPlan
from app.pool import SolvePool
from app.security import check_token
from planner import PlannerOptions, PlanResult, Scenario, parse_scenario, plan
from tests.app.api.conftest import Client, make_settings, street, without_timing
from tests.conftest import GENEROUS

pytestmark = pytest.mark.anyio
TOKEN = "facilitator-secret-1"


# ------------------------------------------------------------------ the write token


async def test_without_a_token_setting_the_library_is_open(client: httpx.AsyncClient) -> None:
    assert (await client.post("/api/scenarios", json=street())).status_code == 201


async def test_every_library_write_needs_the_token(tmp_path: Path) -> None:
    async with Client(make_settings(tmp_path, api_token=TOKEN)) as c:
        good = {"Authorization": f"Bearer {TOKEN}"}
        bad = {"Authorization": "Bearer guess"}
        r = await c.post("/api/scenarios", json=street())
        assert r.status_code == 401 and "Bearer" in r.headers["www-authenticate"]
        assert "Authorization: Bearer" in r.json()["detail"]
        assert (await c.post("/api/scenarios", json=street(), headers=bad)).status_code == 403
        assert (await c.post("/api/scenarios", json=street(),
                             headers={"Authorization": f"Basic {TOKEN}"})).status_code == 401
        saved = await c.post("/api/scenarios", json=street(), headers=good)
        assert saved.status_code == 201
        sid = saved.json()["id"]
        put = {"scenario": street(y=0.5), "base_revision": 1}
        writes = [("PUT", f"/api/scenarios/{sid}", put), ("DELETE", f"/api/scenarios/{sid}", None),
                  ("POST", f"/api/scenarios/{sid}/undelete", None)]
        for method, url, body in writes:
            assert (await c.request(method, url, json=body)).status_code == 401, (method, url)
            assert (await c.request(method, url, json=body, headers=bad)).status_code == 403, (method, url)
        for (method, url, body), want in zip(writes, (200, 200, 200), strict=True):
            assert (await c.request(method, url, json=body, headers=good)).status_code == want, (method, url)
        # reads, plans and maps stay open
        assert (await c.get(f"/api/scenarios/{sid}")).json()["revision"] == 2
        assert (await c.get("/api/scenarios")).status_code == 200
        assert (await c.post("/api/plan", json={"scenario_id": sid})).status_code == 200
        grid = {"x": [0.0, 10.0], "y": [-2.0, 2.0], "resolution": 1.0}
        mapped = await c.post("/api/severity-map", json={"scenario": street(), "t": 0.0, "grid": grid})
        assert mapped.status_code == 200
        schema = (await c.get("/api/openapi.json")).json()
        assert "401" in schema["paths"]["/api/scenarios"]["post"]["responses"]


def test_check_token_is_the_designers_helper(tmp_path: Path) -> None:
    locked = make_settings(tmp_path, api_token=TOKEN)
    assert check_token(locked, TOKEN) and not check_token(locked, "x") and not check_token(locked, None)
    assert not check_token(locked, TOKEN + " ") and not check_token(locked, "")
    assert check_token(make_settings(tmp_path), None)  # no token set: everybody may write


# ------------------------------------------------------------------ warm re-plans by plan_id


async def test_a_plan_id_warm_starts_the_next_plan_like_the_library(client: httpx.AsyncClient) -> None:
    first_body, moved_body = street(y=0.3), street(y=0.6)
    first = await client.post("/api/plan", json=first_body)
    assert first.status_code == 200
    plan_id = first.json()["plan_id"]
    assert len(plan_id) == 32
    solve = float(first.headers["server-timing"].split("solve;dur=")[1].split(";")[0])
    assert 1000 * first.json()["timing"]["total_s"] <= solve + 1  # the server's own time includes the plan
    warm = await client.post("/api/plan", json={"scenario": moved_body, "previous_plan_id": plan_id})
    assert warm.status_code == 200, warm.text
    options = PlannerOptions(time_budget_s=120.0)
    lib_first = plan(parse_scenario(first_body), options=options)
    lib_warm = plan(parse_scenario(moved_body), previous=lib_first, options=options)
    assert without_timing(warm.json()) == without_timing(lib_warm.to_dict())
    cold = plan(parse_scenario(moved_body), options=options)
    assert [c["seed"] for c in warm.json()["candidates"]] != [c.seed for c in cold.candidates]  # really warm
    # the query parameter works for a bare scenario body, and the same id serves again
    again = await client.post("/api/plan", json=moved_body, params={"previous_plan_id": plan_id})
    assert again.status_code == 200 and without_timing(again.json()) == without_timing(warm.json())
    saved = (await client.post("/api/scenarios", json=moved_body)).json()
    by_ref = await client.post("/api/plan", json={"scenario_id": saved["id"], "previous_plan_id": plan_id})
    assert by_ref.status_code == 200 and without_timing(by_ref.json()) == without_timing(warm.json())


async def test_an_unknown_plan_id_is_404_not_a_cold_plan(client: httpx.AsyncClient) -> None:
    r = await client.post("/api/plan", json={"scenario": street(), "previous_plan_id": "0" * 32})
    assert r.status_code == 404 and "expire" in r.json()["detail"]
    r = await client.post("/api/plan", json={"scenario": street(), "previous_plan_id": "not-an-id"})
    assert r.status_code == 422 and r.json()["detail"][0]["path"] == "previous_plan_id"


def result_of(body: dict[str, Any]) -> PlanResult:
    return plan(parse_scenario(body), options=PlannerOptions(time_budget_s=120.0))


def test_plan_registry_is_lru_with_a_ttl() -> None:
    now = [0.0]
    reg = PlanRegistry(size=2, ttl_s=10.0, clock=lambda: now[0])
    res = result_of(street(y=2.0))
    a, b = reg.add(res), reg.add(res)
    assert reg.get(a) is res  # a is now the most recent
    c = reg.add(res)  # drops b, the least recently used
    with pytest.raises(UnknownPlan):
        reg.get(b)
    now[0] = 9.0
    assert reg.get(c) is res  # a use renews it
    now[0] = 15.0
    with pytest.raises(UnknownPlan, match="expire 10 s after"):
        reg.get(a)  # last used at 0 s
    assert reg.get(c) is res and len(reg) == 1


def test_a_warm_replan_leaves_the_previous_result_unchanged() -> None:
    first = result_of(street(y=0.3))
    before = first.to_dict()
    pool = SolvePool(workers=1, queue_limit=2, options=PlannerOptions(time_budget_s=120.0))
    try:
        pool.submit(parse_scenario(street(y=0.7)), first).result()
    finally:
        pool.shutdown()
    assert first.to_dict() == before


# ------------------------------------------------------------------ the pool shares the cores


def test_plan_threads_are_the_cores_shared_by_the_running_plans() -> None:
    pool = SolvePool(workers=4, queue_limit=0, cores=4)
    assert [pool.threads_for(k) for k in (1, 2, 3, 4)] == [4, 2, 1, 1]
    fixed = SolvePool(workers=4, queue_limit=0, cores=4, planner_workers=3)
    assert fixed.threads_for(4) == 3
    pool.shutdown()
    fixed.shutdown()


def test_a_plan_alone_gets_every_core_and_two_at_once_share_them() -> None:
    seen: list[int] = []
    both_running = threading.Barrier(2, timeout=60)
    gate = threading.Event()

    def plan_fn(scenario: Scenario, previous: PlanResult | None, options: PlannerOptions) -> PlanResult:
        seen.append(options.workers)
        if gate.is_set():
            both_running.wait()
        return plan(scenario, previous=previous, options=options)

    pool = SolvePool(workers=2, queue_limit=0, cores=2, options=GENEROUS, plan_fn=plan_fn, cache_ttl_s=0)
    try:
        pool.submit(parse_scenario(street(y=3.0))).result()
        assert seen == [2]
        gate.set()
        futures: list[Future[PlanResult]] = [pool.submit(parse_scenario(street(y=3.0 + 0.1 * i))) for i in (1, 2)]
        for f in futures:
            assert f.result().status in ("optimal", "acceptable")
        assert sorted(seen[1:]) == [1, 2]  # the first of the two started alone; the second shares
    finally:
        pool.shutdown()


def test_a_solver_that_raises_gives_a_failed_plan_and_the_pool_keeps_its_workers() -> None:
    # IPOPT refuses the option inside the worker thread
    broken = PlannerOptions(time_budget_s=120.0, local_solver="ipopt", ipopt={"max_iter": "many"})
    pool = SolvePool(workers=2, queue_limit=4, options=broken, cache_ttl_s=0)
    try:
        results = [pool.submit(parse_scenario(street(y=1.0 + 0.1 * i))).result() for i in range(3)]
        for r in results:
            assert r.status == "failed" and "solver raised RuntimeError" in r.message and "type mismatch" in r.message
            assert r.level2.states.shape == (11, 5) and r.to_dict()["level2"]["J1"] >= 0
        stats = pool.stats()
        assert stats.workers == 2 and stats.running == 0 and stats.queued == 0
        pool.options = PlannerOptions(time_budget_s=120.0)  # the same workers plan again
        ok = [pool.submit(parse_scenario(street(y=1.0 + 0.1 * i))) for i in range(4)]
        assert all(f.result().status in ("optimal", "acceptable") for f in ok)
    finally:
        pool.shutdown()


async def test_a_solver_error_over_http_is_a_failed_200(tmp_path: Path) -> None:
    async with Client(make_settings(tmp_path)) as c:
        broken = PlannerOptions(local_solver="ipopt", ipopt={"max_iter": "many"})
        c._transport.app.state.pool.options = broken  # type: ignore[attr-defined]
        answers = await asyncio.gather(*(c.post("/api/plan", json=street(y=0.2 * i)) for i in range(3)))
        assert [a.status_code for a in answers] == [200, 200, 200]
        assert all(a.json()["status"] == "failed" and "solver raised" in a.json()["message"] for a in answers)
        assert (await c.get("/api/health")).json()["pool"]["workers"] == 2


async def test_the_commonroad_import_is_a_library_write_too(tmp_path: Path) -> None:
    pytest.importorskip("commonroad", reason="needs the extra csplan[commonroad]")
    xml = (Path(__file__).resolve().parents[2] / "data" / "commonroad" / "ZAM_Tutorial-1_2_T-1.xml").read_bytes()
    async with Client(make_settings(tmp_path, api_token=TOKEN)) as c:
        url, xml_type = "/api/scenarios/import?duration=1.5", {"content-type": "application/xml"}
        assert (await c.post(url, content=xml, headers=xml_type)).status_code == 401
        assert (await c.post(url, content=xml, headers={**xml_type, "Authorization": "Bearer no"})).status_code == 403
        ok = await c.post(url, content=xml, headers={**xml_type, "Authorization": f"Bearer {TOKEN}"})
        assert ok.status_code == 201, ok.text
