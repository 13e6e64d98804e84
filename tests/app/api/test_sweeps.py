"""``/api/sweeps``: 422 naming the field, the cell limit, 202 + id, progress and results with links,
503 + Retry-After past the jobs limit, cancel, and jobs that survive a restart as interrupted."""

from __future__ import annotations

import io
import threading
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest
from fastapi.concurrency import run_in_threadpool
from sqlalchemy import update

from app.jobs import sweeps
from tests.app.api.conftest import Client, make_settings, street

pytestmark = pytest.mark.anyio


class WaitingExecutor:
    """An executor that holds its job slot and plans nothing until the sweep is cancelled."""

    name = "waiting"
    workers = 1

    def __init__(self) -> None:
        self.started = threading.Event()

    def run(self, scenario: Any, spec: Any, blocks: Any, options: Any, on_cell: Any, cancel: Any) -> None:
        self.started.set()
        cancel.wait()

    def close(self) -> None:
        pass


def body(**extra: Any) -> dict[str, Any]:
    return {"scenario": street(), "axes": [{"path": "obstacles.ped.position.y", "values": [0.0, 0.5]}], **extra}


async def test_bad_axes_answer_422_naming_the_field(tmp_path: Path) -> None:
    async with Client(make_settings(tmp_path, sweep_max_cells=4)) as c:
        r = await c.post("/api/sweeps", json=body(axes=[{"path": "obstacles.pedestrian_9.severity", "values": [1]}]))
        assert r.status_code == 422
        assert r.json()["detail"][0]["path"] == "axes.0.path"
        assert r.json()["detail"][0]["msg"] == "unknown obstacle 'pedestrian_9'"
        r = await c.post("/api/sweeps", json=body(axes=[{"path": "epsilon", "start": 0.0}]))
        assert r.status_code == 422 and r.json()["detail"][0]["path"] == "axes.0"
        assert "missing stop, count" in r.json()["detail"][0]["msg"]
        r = await c.post("/api/sweeps", json=body(axes=[{"path": "epsilon", "values": [0.1, 0.2, 0.3]},
                                                        {"path": "ego.speed", "values": [8.0, 9.0]}]))
        assert r.status_code == 422
        assert r.json()["detail"] == [{"path": "axes", "msg": r.json()["detail"][0]["msg"], "type": "limit",
                                       "loc": ["axes"]}]
        assert "3 x 2 = 6 cells; at most 4" in r.json()["detail"][0]["msg"]
        r = await c.post("/api/sweeps", json={"scenario_id": "nope", "axes": [{"path": "epsilon", "values": [0.1]}]})
        assert r.status_code == 404
        assert (await c.get("/api/sweeps/0123456789abcdef")).status_code == 404


async def test_a_sweep_job_runs_and_gives_its_table_and_files(tmp_path: Path) -> None:
    client = Client(make_settings(tmp_path, sweep_workers=1))
    async with client as c:
        r = await c.post("/api/sweeps", json=body())
        assert r.status_code == 202
        sid = r.json()["id"]
        assert r.headers["location"].endswith(f"/api/sweeps/{sid}")
        assert r.json()["progress"]["total"] == 2
        state = await run_in_threadpool(client.app.state.sweeps.wait, sid)
        assert state == "done"
        got = (await c.get(f"/api/sweeps/{sid}")).json()
        assert got["state"] == "done" and got["progress"]["done"] == 2 and got["shape"] == [2]
        assert [row["values"] for row in got["table"]] == [[0.0], [0.5]]
        for row in got["table"]:
            assert row["status"] in ("optimal", "acceptable") and row["problems"] == [] and row["manoeuvre"]
            assert "path_x" not in row
        assert got["summary"]["planned"] == 2
        links = got["links"]
        assert {"sweep_curve.png", "cells.parquet", "cells.csv", "paths.json"} <= set(links)
        png = await c.get(links["sweep_curve.png"])
        assert png.status_code == 200 and png.headers["content-type"] == "image/png" and png.content[:4] == b"\x89PNG"
        table = pq.read_table(io.BytesIO((await c.get(links["cells.parquet"])).content)).to_pylist()
        assert [row["J1_star"] for row in table] == [row["J1_star"] for row in got["table"]]
        cells = (await c.get(links["cells"])).json()["cells"]
        assert len(cells) == 2 and len(cells[0]["path_x"]) == street()["horizon"]["steps"] + 1
        assert (await c.get(f"/api/sweeps/{sid}/files/nope.png")).status_code == 404
        listed = (await c.get("/api/sweeps")).json()["items"]
        assert [it["id"] for it in listed] == [sid]


async def test_jobs_limit_answers_503_and_delete_cancels(tmp_path: Path) -> None:
    client = Client(make_settings(tmp_path, sweep_max_jobs=1, retry_after_s=7))
    async with client as c:
        gate = WaitingExecutor()
        client.app.state.sweeps.executor_factory = lambda: gate
        first = await c.post("/api/sweeps", json=body())
        assert first.status_code == 202
        await run_in_threadpool(gate.started.wait)
        busy = await c.post("/api/sweeps", json=body())
        assert busy.status_code == 503 and busy.headers["retry-after"] == "7"
        sid = first.json()["id"]
        assert (await c.get(f"/api/sweeps/{sid}")).json()["state"] == "running"
        gone = await c.delete(f"/api/sweeps/{sid}", headers={"X-Sweep-Key": first.json()["key"]})
        assert gone.status_code == 200 and gone.json()["state"] == "cancelled"
        again = await c.post("/api/sweeps", json=body())  # the slot is free again
        assert again.status_code == 202
        await c.delete(f"/api/sweeps/{again.json()['id']}", headers={"X-Sweep-Key": again.json()["key"]})


async def test_jobs_survive_a_restart_as_interrupted_and_resume(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, sweep_workers=1)
    first = Client(settings)
    async with first as c:
        gate = WaitingExecutor()
        first.app.state.sweeps.executor_factory = lambda: gate
        started = (await c.post("/api/sweeps", json=body())).json()
        stopped, key = started["id"], started["key"]
        crashed = (await c.post("/api/sweeps", json=body(axes=[{"path": "epsilon", "values": [0.01]}])))
        assert crashed.status_code == 503  # one job at a time by default
        await run_in_threadpool(gate.started.wait)
    # the service stopped under the job; and a second job's row is left 'running' as by a crash
    second = Client(settings)
    async with second as c:
        got = (await c.get(f"/api/sweeps/{stopped}")).json()
        assert got["state"] == "interrupted" and "service stopped" in got["message"]
        engine = second.app.state.store.engine
        with engine.begin() as conn:
            conn.execute(update(sweeps).where(sweeps.c.id == stopped).values(state="running"))
    third = Client(settings)
    async with third as c:
        got = (await c.get(f"/api/sweeps/{stopped}")).json()
        assert got["state"] == "interrupted" and "stopped while this sweep ran" in got["message"]
        r = await c.post(f"/api/sweeps/{stopped}/resume", headers={"X-Sweep-Key": key})
        assert r.status_code == 202
        assert await run_in_threadpool(third.app.state.sweeps.wait, stopped) == "done"
        got = (await c.get(f"/api/sweeps/{stopped}")).json()
        assert got["progress"]["done"] == 2 and len(got["table"]) == 2


class Clock:
    """The job rows' clock, moved by hand."""

    def __init__(self) -> None:
        self.now = datetime(2026, 12, 24, 12, 0, 0, tzinfo=UTC)

    def __call__(self) -> datetime:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += timedelta(seconds=seconds)


class AdvancingExecutor:
    """A real executor that lets ``seconds`` pass on ``clock`` before it plans."""

    def __init__(self, clock: Clock, seconds: float) -> None:
        from planner.studies.executor import LocalExecutor

        self.inner, self.clock, self.seconds = LocalExecutor(1), clock, seconds
        self.name, self.workers = self.inner.name, self.inner.workers

    def run(self, *args: Any) -> None:
        self.clock.advance(self.seconds)
        self.inner.run(*args)

    def close(self) -> None:
        self.inner.close()


async def test_a_resumed_sweep_counts_the_time_of_its_runs_not_since_its_creation(tmp_path: Path) -> None:
    """10 s of a first run, 1000 s interrupted, a 17 s resume: 27 s elapsed, the resume's rate."""
    settings = make_settings(tmp_path, sweep_workers=1)
    clock = Clock()
    first = Client(settings)
    async with first as c:
        gate = WaitingExecutor()
        first.app.state.sweeps.clock = clock
        first.app.state.sweeps.executor_factory = lambda: gate
        started = (await c.post("/api/sweeps", json=body())).json()
        await run_in_threadpool(gate.started.wait)
        clock.advance(10.0)
    clock.advance(1000.0)
    second = Client(settings)
    async with second as c:
        jobs = second.app.state.sweeps
        jobs.clock = clock
        jobs.executor_factory = lambda: AdvancingExecutor(clock, 17.0)
        got = (await c.get(f"/api/sweeps/{started['id']}")).json()
        assert got["state"] == "interrupted" and got["progress"]["elapsed_s"] == pytest.approx(10.0)
        r = await c.post(f"/api/sweeps/{started['id']}/resume", headers={"X-Sweep-Key": started["key"]})
        assert r.status_code == 202
        assert await run_in_threadpool(jobs.wait, started["id"]) == "done"
        progress = (await c.get(f"/api/sweeps/{started['id']}")).json()["progress"]
    assert progress["done"] == 2 and progress["eta_s"] is None
    assert progress["elapsed_s"] == pytest.approx(27.0) and progress["run_elapsed_s"] == pytest.approx(17.0)
    assert progress["rate_cells_per_s"] == pytest.approx(2 / 17.0)


async def test_cancel_and_resume_need_the_key_of_the_job_or_the_token(tmp_path: Path) -> None:
    """A token server: starting needs the token; cancel and resume the job's key or the token."""
    token = {"Authorization": "Bearer workshop-secret"}
    client = Client(make_settings(tmp_path, api_token="workshop-secret"))
    async with client as c:
        gate = WaitingExecutor()
        client.app.state.sweeps.executor_factory = lambda: gate
        anonymous = await c.post("/api/sweeps", json=body())
        assert anonymous.status_code == 401 and "Bearer" in anonymous.json()["detail"]
        started = await c.post("/api/sweeps", json=body(), headers=token)
        assert started.status_code == 202 and started.headers["cache-control"] == "no-store"
        sid, key = started.json()["id"], started.json()["key"]
        await run_in_threadpool(gate.started.wait)
        assert "key" not in (await c.get(f"/api/sweeps/{sid}")).json()  # shown once, to its starter
        assert all("key" not in it for it in (await c.get("/api/sweeps")).json()["items"])
        nobody = await c.delete(f"/api/sweeps/{sid}")
        assert nobody.status_code == 401 and "X-Sweep-Key" in nobody.json()["detail"]
        wrong = await c.delete(f"/api/sweeps/{sid}", headers={"X-Sweep-Key": key[::-1]})
        assert wrong.status_code == 403 and "X-Sweep-Key" in wrong.json()["detail"]
        assert (await c.post(f"/api/sweeps/{sid}/resume")).status_code == 401
        assert (await c.get(f"/api/sweeps/{sid}")).json()["state"] == "running"  # untouched
        assert (await c.delete("/api/sweeps/0123456789abcdef", headers=token)).status_code == 404
        owner = await c.delete(f"/api/sweeps/{sid}", headers={"X-Sweep-Key": key})
        assert owner.status_code == 200 and owner.json()["state"] == "cancelled"
        client.app.state.sweeps.executor_factory = lambda: WaitingExecutor()
        resumed = await c.post(f"/api/sweeps/{sid}/resume", headers=token)  # the facilitator's token
        assert resumed.status_code == 202
        assert (await c.delete(f"/api/sweeps/{sid}", headers=token)).json()["state"] == "cancelled"


async def test_on_an_open_server_a_job_is_still_its_starters(tmp_path: Path) -> None:
    client = Client(make_settings(tmp_path))
    async with client as c:
        gate = WaitingExecutor()
        client.app.state.sweeps.executor_factory = lambda: gate
        started = (await c.post("/api/sweeps", json=body())).json()
        await run_in_threadpool(gate.started.wait)
        assert (await c.delete(f"/api/sweeps/{started['id']}")).status_code == 401
        assert (await c.delete(f"/api/sweeps/{started['id']}", headers={"Authorization": "Bearer x"})).status_code \
            == 401  # no token on this server: a bearer header is no key
        gone = await c.delete(f"/api/sweeps/{started['id']}", headers={"X-Sweep-Key": started["key"]})
        assert gone.json()["state"] == "cancelled"


async def test_a_job_from_before_keys_is_managed_by_the_token_or_on_an_open_server_by_anyone(tmp_path: Path) -> None:
    for token, want in ((None, 200), ("workshop-secret", 401)):
        client = Client(make_settings(tmp_path / str(bool(token)), api_token=token))
        async with client as c:
            gate = WaitingExecutor()
            client.app.state.sweeps.executor_factory = lambda gate=gate: gate
            auth = {"Authorization": f"Bearer {token}"} if token else {}
            sid = (await c.post("/api/sweeps", json=body(), headers=auth)).json()["id"]
            await run_in_threadpool(gate.started.wait)
            with client.app.state.store.engine.begin() as conn:  # as migration 0003 leaves an older job
                conn.execute(update(sweeps).where(sweeps.c.id == sid).values(key_hash=None))
            assert (await c.delete(f"/api/sweeps/{sid}")).status_code == want, token
            assert (await c.delete(f"/api/sweeps/{sid}", headers={"X-Sweep-Key": "any"})).status_code == want
            if token:
                assert (await c.delete(f"/api/sweeps/{sid}", headers=auth)).json()["state"] == "cancelled"
