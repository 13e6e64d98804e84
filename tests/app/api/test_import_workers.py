"""CommonRoad imports in worker processes (``app.imports``): the memory cap, the time cap, a worker
killed while it reads, and the limit of imports at once, each answered as a 422 or 503 that says
what happened, never a 500; and a file's time step outside what the model can plan, named.

A stopped worker (SIGSTOP) stands for one that does not answer: what happens next does not depend
on how fast the machine is."""

from __future__ import annotations

import asyncio
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from app.api.routes.commonroad import EXAMPLE_XML
from app.imports import ImportLimits, ImportWorkers
from app.main import create_app
from planner import ScenarioError
from tests.app.api.conftest import make_settings

pytest.importorskip("commonroad", reason="CommonRoad tests need the extra csplan[commonroad]")

pytestmark = pytest.mark.anyio
DATA = Path(__file__).resolve().parents[2] / "data" / "commonroad"
TUTORIAL = (DATA / "ZAM_Tutorial-1_2_T-1.xml").read_bytes()
XML = {"content-type": "application/xml"}


def lanelet_points(n: int) -> bytes:
    """EXAMPLE_XML with a lanelet of ``n`` points a side: a valid file of about 74 bytes a point."""
    left = "".join(f"<point><x>{i * 0.01:.2f}</x><y>3.5</y></point>" for i in range(n))
    right = "".join(f"<point><x>{i * 0.01:.2f}</x><y>0</y></point>" for i in range(n))
    xml = EXAMPLE_XML.replace(
        "<leftBound><point><x>0.0</x><y>3.5</y></point><point><x>60.0</x><y>3.5</y></point></leftBound>",
        f"<leftBound>{left}</leftBound>").replace(
        "<rightBound><point><x>0.0</x><y>0.0</y></point><point><x>60.0</x><y>0.0</y></point></rightBound>",
        f"<rightBound>{right}</rightBound>")
    return xml.encode()


@pytest.fixture
def workers() -> Iterator[ImportWorkers]:
    w = ImportWorkers(ImportLimits(workers=1, queue_limit=0, memory_mb=48, time_s=2.0))
    try:
        yield w
    finally:
        w.close()


def the_worker(w: ImportWorkers) -> int:
    """The one worker's pid, once it has read a file (started and idle)."""
    w.run(TUTORIAL, "warm.xml", {})
    (pid,) = w.pids()
    return pid


def test_a_file_that_needs_more_memory_than_the_cap_is_a_scenario_error(workers: ImportWorkers) -> None:
    big = lanelet_points(100_000)  # 7 MB of points: well over 48 MB to read
    with pytest.raises(ScenarioError) as err:
        workers.run(big, "big.xml", {})
    assert err.value.problems == [("", "big.xml: reading it needs more than the 48 MB one import may use "
                                       "(CSPLAN_IMPORT_MEMORY_MB)")]
    assert workers.run(TUTORIAL, "next.xml", {})["source"]["file"] == "next.xml"  # a fresh worker


def test_a_worker_that_does_not_answer_in_time_is_replaced(workers: ImportWorkers) -> None:
    pid = the_worker(workers)
    os.kill(pid, signal.SIGSTOP)
    with pytest.raises(ScenarioError) as err:
        workers.run(TUTORIAL, "slow.xml", {})
    assert err.value.problems == [("", "slow.xml: reading it takes longer than the 2 s one import may take "
                                       "(CSPLAN_IMPORT_TIME_S)")]
    assert pid not in workers.pids()
    assert workers.run(TUTORIAL, "next.xml", {})["source"]["file"] == "next.xml"


def test_a_worker_killed_while_it_reads_is_a_scenario_error_and_is_replaced() -> None:
    workers = ImportWorkers(ImportLimits(workers=1, queue_limit=0, time_s=600.0))
    try:
        pid = the_worker(workers)
        os.kill(pid, signal.SIGSTOP)
        said: list[BaseException] = []
        t = threading.Thread(target=lambda: said.extend(_raised(workers)))
        t.start()
        while workers.stats()["running"] == 0:
            t.join(0.01)
        os.kill(pid, signal.SIGKILL)
        t.join()
        (err,) = said
        assert isinstance(err, ScenarioError)
        assert err.problems == [("", "killed.xml: the import process ended while reading it (killed by SIGKILL); "
                                     "one import may use 256 MB and 600 s")]
        assert workers.run(TUTORIAL, "next.xml", {})["source"]["file"] == "next.xml"
    finally:
        workers.close()


def _raised(workers: ImportWorkers) -> list[BaseException]:
    try:
        workers.run(TUTORIAL, "killed.xml", {})
    except BaseException as err:  # noqa: BLE001 - the test looks at it
        return [err]
    return []


async def test_past_the_import_limit_the_route_answers_503_and_a_killed_worker_422(tmp_path: Path) -> None:
    from app.imports import IMPORTS

    settings = make_settings(tmp_path, import_workers=1, import_queue_limit=0, retry_after_s=3)
    app = create_app(settings)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test", timeout=600) as client:
            r = await client.post("/api/scenarios/import", content=TUTORIAL, headers=XML)
            assert r.status_code == 201, r.text
            (pid,) = IMPORTS.pids()
            os.kill(pid, signal.SIGSTOP)
            first = asyncio.create_task(client.post("/api/scenarios/import", content=TUTORIAL, headers=XML))
            while IMPORTS.stats()["running"] == 0:
                await asyncio.sleep(0.01)
            r = await client.post("/api/scenarios/import", content=TUTORIAL, headers=XML)
            assert r.status_code == 503 and r.headers["retry-after"] == "3"
            assert r.json()["detail"] == ("the CommonRoad imports are busy (1 running or waiting; at most 1 at "
                                          "once and 0 waiting); retry in 3 s")
            os.kill(pid, signal.SIGKILL)
            r = await first
            assert r.status_code == 422
            assert r.json()["detail"][0]["msg"].startswith(
                "<upload>: the import process ended while reading it (killed by SIGKILL)")
            r = await client.post("/api/scenarios/import", content=TUTORIAL, headers=XML)
            assert r.status_code == 201, r.text


@pytest.mark.parametrize("step", ["1e-9", "1e300"])
async def test_a_time_step_outside_the_model_is_a_422_naming_it(client: httpx.AsyncClient, step: str) -> None:
    xml = EXAMPLE_XML.replace('timeStepSize="0.1"', f'timeStepSize="{step}"')
    r = await client.post("/api/scenarios/import", content=xml, headers=XML)
    assert r.status_code == 422
    (item,) = r.json()["detail"]
    assert item["path"] == "timeStepSize"
    assert item["msg"].startswith(f"<upload>: a time step of {float(step):g} s; CommonRoad time steps here must "
                                  "be between 0.00025 and 0.5 s"), item
    assert "pydantic" not in r.text and "Input should" not in r.text
