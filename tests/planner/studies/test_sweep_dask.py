"""The Dask executor on a real LocalCluster with two worker processes: the same cells as plan(), and a
worker killed while planning a block has that block planned again by another worker."""

from __future__ import annotations

import os
import signal
import threading
from typing import Any

import pytest

distributed = pytest.importorskip("distributed")

from planner import plan  # noqa: E402
from planner.studies.executor import DaskExecutor  # noqa: E402
from planner.studies.sweep import run_sweep  # noqa: E402
from planner.studies.sweep_result import SweepResult  # noqa: E402
from planner.studies.sweep_spec import cell_scenario  # noqa: E402
from tests.dask_workers import worker_running  # noqa: E402
from tests.planner.studies.test_sweep import OPTIONS, tiny  # noqa: E402


@pytest.fixture(scope="module")
def client() -> Any:
    cluster = distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1, dashboard_address=None,
                                       worker_dashboard_address=None)
    c = distributed.Client(cluster)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


def test_dask_sweep_equals_plan_and_survives_a_killed_worker(client: Any) -> None:
    ex = DaskExecutor(client=client)
    assert ex.workers == 2
    pids = client.run(os.getpid)  # worker address -> pid
    spec = {"axes": [{"path": "obstacles.ped.position.y", "values": [0.0, 0.4, 0.8, 1.2]}]}
    out: dict[str, SweepResult] = {}
    t = threading.Thread(target=lambda: out.setdefault("r", run_sweep(tiny(), spec, ex, OPTIONS, block_size=2)))
    t.start()
    victim = worker_running(client, "csplan-sweep")  # the condition: a block is on a worker
    assert victim is not None, "no block reached a worker"
    os.kill(pids[victim], signal.SIGKILL)
    t.join(600)
    res = out["r"]
    assert res.complete and res.executor == "dask"
    assert {r.worker for r in res.cells.values()} and victim not in {r.worker for r in res.cells.values()}
    for r in res.cells.values():
        assert r.problems == [] and r.status != "failed"
    first = res.cells[(0,)]  # the first cell of a block starts cold: exactly plan() of its scenario
    ref = plan(cell_scenario(res.scenario, res.spec, first.values), options=OPTIONS)
    assert (first.J1_star, first.J2) == (ref.J1_level1, ref.J2_level2)
