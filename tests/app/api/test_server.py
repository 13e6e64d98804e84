"""Against real processes: ``csplan serve`` on a free loopback port, and kill -9 during saves."""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.store import ScenarioStore
from planner import PlannerOptions, load_scenario, parse_scenario, plan
from tests.app.api.conftest import ROOT, SCENARIOS, street, without_timing
from tests.app.api.save_worker import revision_body

CSPLAN = Path(sys.executable).parent / "csplan"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def serve(tmp_path: Path, db: Path, **env: str) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    """``csplan serve --port P`` as a child process; yields its base URL once /api/health answers."""
    port = free_port()
    cmd = [str(CSPLAN)] if CSPLAN.exists() else [sys.executable, "-m", "app.cli"]
    full_env = {**os.environ, "CSPLAN_DATABASE_URL": f"sqlite:///{db}", "CSPLAN_SCENARIOS_DIR": str(SCENARIOS),
                "CSPLAN_LOG_LEVEL": "warning", "CSPLAN_DESIGNER": "false", **env}  # the designer's own test turns it on
    log = open(tmp_path / f"serve-{port}.log", "wb")  # noqa: SIM115
    proc = subprocess.Popen([*cmd, "serve", "--host", "127.0.0.1", "--port", str(port)], cwd=ROOT, env=full_env,
                            stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"csplan serve exited: {(tmp_path / f'serve-{port}.log').read_text()}")
            try:
                if httpx.get(f"{base}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise AssertionError("csplan serve did not become healthy in 90 s")
            time.sleep(0.2)
        yield base, proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()


@pytest.mark.slow
def test_serve_plans_scenario1_like_the_library(tmp_path: Path) -> None:
    options = PlannerOptions(time_budget_s=300.0, workers=2)
    env = {"CSPLAN_PLAN_BUDGET_S": "300", "CSPLAN_PLANNER_WORKERS": "2", "CSPLAN_WORKERS": "1"}
    with serve(tmp_path, tmp_path / "db.sqlite3", **env) as (base, _):
        lib: dict[str, Any] = {}
        t = threading.Thread(target=lambda: lib.update(plan(load_scenario(SCENARIOS / "scenario1.json"),
                                                            options=options).to_dict()))
        t.start()  # the library call runs meanwhile, in this process
        body = json.loads((SCENARIOS / "scenario1.json").read_text())
        r = httpx.post(f"{base}/api/plan", json=body, timeout=600)
        t.join()
        assert r.status_code == 200, r.text
        assert r.json()["status"] in ("optimal", "acceptable")
        assert without_timing(r.json()) == without_timing(json.loads(json.dumps(lib)))
        by_ref = httpx.post(f"{base}/api/plan", json={"scenario_id": "builtin-scenario1"}, timeout=600)
        assert by_ref.status_code == 200 and by_ref.headers["x-csplan-cache"] == "hit"
        assert without_timing(by_ref.json()) == without_timing(r.json())
        docs = httpx.get(f"{base}/docs")
        assert docs.status_code == 200 and "https://" not in docs.text


def check_history(url: str, sid: str, low: int, high: int) -> int:
    """Every revision 1..head is whole and readable; low <= head <= high. Returns head."""
    store = ScenarioStore.open(url)
    try:
        head = store.get(sid)
        assert low <= head.revision <= high, (low, head.revision, high)
        revs = store.revisions(sid)
        assert [r.revision for r in revs] == list(range(head.revision, 0, -1))
        for r in revs:
            got = store.get(sid, r.revision)  # checks the sha256 and validates the body
            assert got.name == f"rev {r.revision}"
            assert got.scenario == parse_scenario(revision_body(r.revision)) if r.revision > 1 else True
        return head.revision
    finally:
        store.close()


@pytest.mark.slow
def test_kill_9_during_saves_leaves_old_or_new_revision(tmp_path: Path) -> None:
    db = tmp_path / "kill.sqlite3"
    url = f"sqlite:///{db}"
    store = ScenarioStore.open(url)
    sid = store.save(parse_scenario({**revision_body(1), "name": "rev 1"})).id
    store.close()
    rng = random.Random(7)
    committed = 1
    for _ in range(6):
        worker = subprocess.Popen([sys.executable, "-m", "tests.app.api.save_worker", url, sid], cwd=ROOT,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert worker.stdout is not None
        target = rng.randint(3, 25)
        seen = 0
        for line in worker.stdout:
            committed = int(line.split()[1])
            seen += 1
            if seen >= target:
                break
        assert seen >= target, worker.stderr.read() if worker.stderr else ""
        time.sleep(rng.uniform(0.0, 0.01))  # somewhere inside the next put
        os.kill(worker.pid, signal.SIGKILL)
        worker.wait()
        for line in worker.stdout:  # commits printed before the kill that we had not read yet
            committed = int(line.split()[1])
        worker.stdout.close()
        assert worker.returncode == -signal.SIGKILL
        rest = worker.stderr.read() if worker.stderr else ""
        assert "Traceback" not in rest, rest
        # the last printed commit is there; at most one more (committed, not yet printed)
        committed = check_history(url, sid, committed, committed + 1)
        with sqlite3.connect(db) as conn:
            assert conn.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    assert committed >= 1 + 6 * 3


@pytest.mark.slow
def test_kill_9_of_the_server_during_http_saves(tmp_path: Path) -> None:
    db = tmp_path / "http.sqlite3"
    with serve(tmp_path, db) as (base, proc):
        r = httpx.post(f"{base}/api/scenarios", json={**revision_body(1), "name": "rev 1"})
        sid = r.json()["id"]
        acked = 1
        stop = threading.Event()
        errors: list[str] = []

        def saver() -> None:
            nonlocal acked
            with httpx.Client(timeout=10) as c:
                while not stop.is_set():
                    try:
                        resp = c.put(f"{base}/api/scenarios/{sid}",
                                     json={"scenario": revision_body(acked + 1), "base_revision": acked})
                    except httpx.TransportError:
                        return
                    if resp.status_code != 200:
                        errors.append(f"{resp.status_code} {resp.text}")
                        return
                    acked = resp.json()["revision"]

        t = threading.Thread(target=saver)
        t.start()
        while acked < 12 and t.is_alive():
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        stop.set()
        t.join(30)
    assert not errors and acked >= 12, errors
    last_acked = acked
    with serve(tmp_path, db) as (base, _):
        head = httpx.get(f"{base}/api/scenarios/{sid}").json()
        assert last_acked <= head["revision"] <= last_acked + 1
        revs = httpx.get(f"{base}/api/scenarios/{sid}/revisions").json()["items"]
        assert [x["revision"] for x in revs] == list(range(head["revision"], 0, -1))
        for x in revs:
            got = httpx.get(f"{base}/api/scenarios/{sid}", params={"revision": x["revision"]})
            assert got.status_code == 200 and got.json()["name"] == f"rev {x['revision']}"
        nxt = httpx.put(f"{base}/api/scenarios/{sid}",
                        json={"scenario": revision_body(head["revision"] + 1), "base_revision": head["revision"]})
        assert nxt.status_code == 200 and nxt.json()["revision"] == head["revision"] + 1


def test_csplan_plan_still_works_through_the_service_cli(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from app.cli import build_parser, main

    f = tmp_path / "street.json"
    f.write_text(json.dumps(street(y=0.25)))
    assert main(["plan", str(f), "--json", "--quiet"]) == 0
    got = json.loads(capsys.readouterr().out)
    want = plan(parse_scenario(street(y=0.25)), options=PlannerOptions()).to_dict()
    assert without_timing(got) == without_timing(json.loads(json.dumps(want)))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**street(), "epsilon": -1}))
    assert main(["plan", str(bad), "--quiet"]) == 2
    assert "epsilon" in capsys.readouterr().err
    args = build_parser().parse_args(["serve", "--host", "0.0.0.0", "--port", "9001"])
    assert (args.host, args.port, args.command) == ("0.0.0.0", 9001, "serve")
