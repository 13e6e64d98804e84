"""The solve pool on a Dask cluster (a real LocalCluster with two worker processes): the same answers
bit for bit as a local plan, a worker killed mid-plan has its plan planned by another, an unreachable
cluster leaves the plans local, and ``/api/health`` says where plans run."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path
from typing import Any

import pytest

distributed = pytest.importorskip("distributed")

from fastapi.testclient import TestClient  # noqa: E402

from app.dask_plans import DaskPlans  # noqa: E402
from app.main import create_app  # noqa: E402
from app.pool import SolvePool  # noqa: E402
from planner import PlannerOptions, Scenario, load_scenario, parse_scenario, plan  # noqa: E402
from tests.app.api.conftest import SCENARIOS, make_settings, street, without_timing  # noqa: E402
from tests.dask_workers import worker_running  # noqa: E402

OPTIONS = PlannerOptions(time_budget_s=120.0, workers=1)


@pytest.fixture(scope="module")
def cluster() -> Any:
    c = distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1, dashboard_address=None,
                                 worker_dashboard_address=None)
    try:
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def client(cluster: Any) -> Any:
    c = distributed.Client(cluster)
    try:
        yield c
    finally:
        c.close()


def _same(a: Any, b: Any) -> bool:
    return bool(without_timing(a.to_dict(False)) == without_timing(b.to_dict(False)))


def test_plans_on_the_cluster_are_the_local_plans_bit_for_bit(client: Any) -> None:
    plans = DaskPlans(client.scheduler.address, client=client)
    pool = SolvePool(workers=2, options=OPTIONS, cache_ttl_s=0, plan_fn=plans)
    try:
        scenes = [parse_scenario(street(y=0.3 * i)) for i in range(4)]
        got = [f.result(timeout=300) for f in [pool.submit(sc) for sc in scenes]]
        for sc, r in zip(scenes, got, strict=True):
            assert _same(r, plan(sc, options=OPTIONS))
        again = pool.submit(scenes[1], previous=got[0]).result(timeout=300)  # a warm re-plan travels too
        assert _same(again, plan(scenes[1], previous=got[0], options=OPTIONS))
        assert plans.connected and plans.describe().startswith("dask ")
    finally:
        pool.shutdown()


def test_a_worker_killed_mid_plan_has_its_plan_planned_elsewhere(cluster: Any) -> None:
    c = distributed.Client(cluster)
    try:
        hold = distributed.Event("csplan-test-hold", client=c)  # the plan waits on its worker for it
        plans = DaskPlans(c.scheduler.address, client=c, hold=hold.name)
        sc: Scenario = load_scenario(SCENARIOS / "scenario2_child.json")
        out: dict[str, Any] = {}
        t = threading.Thread(target=lambda: out.setdefault("r", plans(sc, None, OPTIONS)))
        t.start()
        pids = c.run(os.getpid)
        victim = worker_running(c, "plan_on_worker")  # the condition: the plan is on a worker
        assert victim is not None, "the plan never reached a worker"
        os.kill(pids[victim], signal.SIGKILL)
        hold.set()
        t.join(600)
        assert not t.is_alive() and "r" in out, "the plan did not come back"
        assert _same(out["r"], plan(sc, options=OPTIONS))
        c.wait_for_workers(2, timeout=300)  # the nanny has restarted the killed one
    finally:
        c.close()


def test_an_unreachable_cluster_leaves_the_plans_local() -> None:
    plans = DaskPlans("tcp://127.0.0.1:9", connect_timeout_s=0.5)
    assert not plans.connected
    assert plans.describe().startswith("local: the Dask cluster tcp://127.0.0.1:9 is unreachable")
    sc = parse_scenario(street())
    assert _same(plans(sc, None, OPTIONS), plan(sc, options=OPTIONS))


def test_health_says_where_plans_run(cluster: Any, tmp_path: Path) -> None:
    settings = make_settings(tmp_path, dask_scheduler=cluster.scheduler_address)
    with TestClient(create_app(settings)) as c:
        body = c.get("/api/health").json()
        assert body["plans"] == f"dask {cluster.scheduler_address} (2 worker threads)"
        assert c.app.state.pool.workers >= 2  # type: ignore[attr-defined]
        r = c.post("/api/plan", json={"scenario": street()})
        assert r.status_code == 200 and r.json()["status"] == "optimal"
    with TestClient(create_app(make_settings(tmp_path))) as c:
        assert c.get("/api/health").json()["plans"] == "local"
