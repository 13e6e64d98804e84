"""Faults a workshop server survives: the database going away and coming back, no C compiler, a
kernel cache that cannot be written or holds a broken library.

The PostgreSQL test starts a throw-away cluster of its own (as ``.ci/run`` does) so that it can stop
and start it; it is skipped where the server binaries are missing, and fails under ``CI=true``.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from planner.native import kernel_status
from tests.app.api.conftest import ROOT, Client, make_settings, street

pytestmark = pytest.mark.anyio


# ------------------------------------------------------------------ PostgreSQL stopped and started


def _pg_bin() -> Path | None:
    found = sorted(Path("/usr/lib/postgresql").glob("*/bin"), key=lambda p: [int(x) for x in p.parent.name.split(".")
                                                                             if x.isdigit()])
    return found[-1] if found and (found[-1] / "pg_ctl").exists() else None


class Cluster:
    """A PostgreSQL cluster in a temporary folder on a free loopback port, trust auth."""

    def __init__(self, bin_dir: Path, folder: Path) -> None:
        self.bin, self.folder = bin_dir, folder
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.as_root = os.geteuid() == 0
        if self.as_root:
            shutil.chown(folder, "postgres")
        self._run("initdb", "-D", str(folder / "data"), "-A", "trust", "-U", "postgres", "-E", "UTF8")

    @property
    def url(self) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/postgres"

    def _run(self, tool: str, *args: str) -> None:
        cmd = [str(self.bin / tool), *args]
        if self.as_root:
            cmd = ["runuser", "-u", "postgres", "--", *cmd]
        subprocess.run(cmd, check=True, capture_output=True, timeout=120)

    def start(self) -> None:  # -w: returns once the server accepts connections
        self._run("pg_ctl", "-D", str(self.folder / "data"), "-l", str(self.folder / "log"), "-w", "-t", "60", "-o",
                  f"-c listen_addresses=127.0.0.1 -p {self.port} -k {self.folder}", "start")

    def stop(self) -> None:  # -w: returns once the server is down
        self._run("pg_ctl", "-D", str(self.folder / "data"), "-m", "fast", "-w", "-t", "60", "stop")


@pytest.fixture
def cluster() -> Iterator[Cluster]:
    bin_dir = _pg_bin()
    if bin_dir is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("CI=true but no PostgreSQL server binaries in /usr/lib/postgresql/*/bin")
        pytest.skip("needs the PostgreSQL server binaries (apt-get install postgresql)")
    folder = Path(tempfile.mkdtemp(prefix="csplan-pg-test-"))  # not under pytest's 0700 folders: postgres reads it
    try:
        c = Cluster(bin_dir, folder)
        c.start()
        try:
            yield c
        finally:
            try:
                c.stop()
            except subprocess.CalledProcessError:
                pass  # already stopped
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@pytest.mark.db
async def test_database_down_is_503_health_says_so_and_the_service_recovers(tmp_path: Path, cluster: Cluster) -> None:
    async with Client(make_settings(tmp_path, database_url=cluster.url, db_connect_timeout_s=5)) as c:
        saved = await c.post("/api/scenarios", json=street())
        assert saved.status_code == 201
        sid = saved.json()["id"]
        assert (await c.get("/api/health")).json()["database"] == "ok"

        cluster.stop()
        needs_db: list[tuple[str, str, Any]] = [
            ("GET", f"/api/scenarios/{sid}", None), ("GET", "/api/scenarios", None),
            ("POST", "/api/scenarios", street()), ("PUT", f"/api/scenarios/{sid}", {"scenario": street(),
                                                                                    "base_revision": 1}),
            ("POST", "/api/plan", {"scenario_id": sid}),
        ]
        for method, url, body in needs_db:
            r = await c.request(method, url, json=body)
            assert r.status_code == 503, (method, url, r.text)
            assert "database is unavailable" in r.json()["detail"] and r.headers["retry-after"] == "5"
        health = await c.get("/api/health")
        assert health.status_code == 503
        assert health.json()["status"] == "degraded" and health.json()["database"].startswith("unreachable: ")
        assert health.json()["solver"] == "ok"
        # what does not need the database still works
        assert (await c.post("/api/plan", json=street())).status_code == 200
        assert (await c.get("/api/scenarios/builtin-scenario1")).status_code == 200

        cluster.start()  # the same service, not restarted
        assert (await c.get("/api/health")).json()["database"] == "ok"
        back = await c.get(f"/api/scenarios/{sid}")
        assert back.status_code == 200 and back.json()["scenario"]["name"] == street()["name"]
        assert (await c.put(f"/api/scenarios/{sid}", json={"scenario": street(y=1.0), "base_revision": 1})
                ).status_code == 200


# ------------------------------------------------------------------ severity kernels

PLANNED = ("optimal", "acceptable")  # a converged plan came out
PLAN_SCRIPT = """
import json, logging, sys
logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
from planner import parse_scenario, plan, PlannerOptions
from planner.native import kernel_status
sc = parse_scenario(json.loads(sys.argv[1]))
res = plan(sc, options=PlannerOptions(time_budget_s=120.0, kernel_cache=sys.argv[2]))
print(json.dumps({"status": res.status, "kernel": res.info["kernel"], "health": kernel_status("auto", sys.argv[2])}))
"""


def plan_in_subprocess(cache: Path, env: dict[str, str] | None = None) -> tuple[dict[str, Any], str]:
    """Plan the test street in a fresh interpreter (no kernels loaded yet), kernels cached in ``cache``."""
    full = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    out = subprocess.run([sys.executable, "-c", PLAN_SCRIPT, json.dumps(street(y=0.4)), str(cache)], env=full,
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


def test_without_a_c_compiler_the_sx_fallback_plans_and_says_so(tmp_path: Path) -> None:
    empty = tmp_path / "bin"
    empty.mkdir()
    got, err = plan_in_subprocess(tmp_path / "cache", {"PATH": str(empty), "CC": ""})
    assert got["status"] in PLANNED and got["kernel"] == "sx"
    assert got["health"].startswith("sx (no C compiler")


async def test_health_reports_the_sx_fallback_without_a_compiler(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    async with Client(make_settings(tmp_path)) as c:
        monkeypatch.setenv("PATH", str(tmp_path))
        monkeypatch.delenv("CC", raising=False)
        health = (await c.get("/api/health")).json()
    assert health["kernel"].startswith("sx (no C compiler") and health["status"] == "ok"


needs_cc = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                              reason="needs a C compiler")


@needs_cc
@pytest.mark.slow
def test_an_unwritable_kernel_cache_compiles_to_a_private_folder(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the cache folder should be\n")
    got, err = plan_in_subprocess(blocker / "cache")
    assert got["status"] in PLANNED and got["kernel"] == "c"
    assert "cannot be written" in err and "is not writable" in got["health"]


@needs_cc
@pytest.mark.slow
def test_a_broken_cached_kernel_is_rebuilt(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    first, _ = plan_in_subprocess(cache)
    assert first["kernel"] == "c"
    libraries = list((cache / "kernels").glob("*.so"))
    assert libraries
    for lib in libraries:
        lib.write_bytes(b"\x7fELF truncated by a full disk")
    got, err = plan_in_subprocess(cache)
    # the plan comes out: the node-grid kernels are rebuilt in a private folder (planner.native); the
    # stage solver's kernels (planner.solvers.stage_kernel) fall back to SX; either way a warning says so
    assert got["status"] in PLANNED and got["kernel"] in ("c", "sx")
    assert "did not load" in err or "not compiled" in err


def test_kernel_status_names_the_mode() -> None:
    status = kernel_status()
    assert status.startswith(("c (compiled with", "sx ("))


