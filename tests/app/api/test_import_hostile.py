"""Issue 24's hostile CommonRoad upload against a real ``csplan serve``: the service's memory grows
by less than 100 MB for it, whatever its encoding (it held about 0.7 GB more), each answered 422
naming the DTD; four at once leave ``/api/health`` answering, and a real file still imports.

The service's peak resident memory is read from ``/proc/PID/status`` (``VmHWM``) of the server
process, set back to its resident memory before each upload, after one real import has loaded
everything an import needs."""

from __future__ import annotations

import asyncio
import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from app.api.routes.commonroad import EXAMPLE_XML
from tests.app.api.test_server import serve
from tests.planner.io.hostile_xml import ENCODINGS, billion_laughs, encoded

pytest.importorskip("commonroad", reason="CommonRoad tests need the extra csplan[commonroad]")
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/PID/status")

DATA = Path(__file__).resolve().parents[2] / "data" / "commonroad"
LARGEST = max(DATA.glob("*.xml"), key=lambda p: p.stat().st_size)
XML = {"content-type": "application/xml"}
REFUSED = "<upload>: a CommonRoad file may not declare a DTD or entities (<!DOCTYPE commonRoad ...> found at line 3)"
MAX_GROWTH_MB = 100
HOSTILE = {name: encoded(EXAMPLE_XML, name) for name in ENCODINGS}
HOSTILE["UTF-8, the DTD after 1.2 MB of comment"] = billion_laughs(EXAMPLE_XML, "UTF-8", 1_200_000).encode()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, int]]:
    """A ``csplan serve`` whose body limit lets the 1.2 MB comment through; (base URL, pid)."""
    tmp = tmp_path_factory.mktemp("hostile")
    with serve(tmp, tmp / "db.sqlite3", CSPLAN_LIMITS__MAX_BODY_BYTES="4000000") as (base, proc):
        r = httpx.post(f"{base}/api/scenarios/import", content=LARGEST.read_bytes(), headers=XML, timeout=120)
        assert r.status_code == 201, r.text
        yield base, proc.pid


def peak_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM:")) / 1024


def reset_peak_mb(pid: int) -> float:
    """The peak after setting it back to the resident memory now (``clear_refs`` 5, Linux 4.0+; where
    that is refused, the peak so far, which only makes a growth harder to see)."""
    with contextlib.suppress(OSError), open(f"/proc/{pid}/clear_refs", "w", encoding="ascii") as f:
        f.write("5")
    return peak_mb(pid)


@pytest.mark.parametrize("encoding", list(HOSTILE))
def test_the_hostile_file_is_refused_naming_the_dtd_and_the_service_memory_stays_bounded(
        server: tuple[str, int], encoding: str) -> None:
    base, pid = server
    before = reset_peak_mb(pid)
    r = httpx.post(f"{base}/api/scenarios/import", content=HOSTILE[encoding], headers=XML, timeout=120)
    grown = peak_mb(pid) - before
    assert grown < MAX_GROWTH_MB, f"the service's peak memory grew by {grown:.0f} MB: {r.text[:300]}"
    assert r.status_code == 422, r.text
    assert r.json()["detail"] == [{"path": "", "msg": REFUSED, "type": "scenario", "loc": []}]


def test_four_hostile_uploads_at_once_leave_health_answering(server: tuple[str, int]) -> None:
    base, pid = server
    before = reset_peak_mb(pid)

    async def run() -> tuple[list[httpx.Response], list[httpx.Response]]:
        async with httpx.AsyncClient(base_url=base, timeout=120) as client:
            uploads = [asyncio.create_task(client.post("/api/scenarios/import", content=HOSTILE["UTF-16"],
                                                       headers=XML)) for _ in range(4)]
            health = []
            while not all(u.done() for u in uploads) or not health:
                health.append(await client.get("/api/health"))
            return list(await asyncio.gather(*uploads)), health

    uploads, health = asyncio.run(run())
    assert [r.status_code for r in uploads] == [422] * 4
    assert all(r.json()["detail"][0]["msg"] == REFUSED for r in uploads)
    assert {r.status_code for r in health} == {200}
    assert peak_mb(pid) - before < MAX_GROWTH_MB
    r = httpx.post(f"{base}/api/scenarios/import", content=LARGEST.read_bytes(), headers=XML, timeout=120)
    assert r.status_code == 201, r.text  # the largest real file still imports
