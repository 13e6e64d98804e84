"""No cold start for the first participant: ``csplan serve`` warms the built-in scenarios in
the background and ``/api/health`` says ``warming`` until they are ready; ``csplan warmup`` compiles
the kernels ahead of time into the kernel cache."""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.warmup import warmup_lifespan
from planner import Scenario, plan
from tests.app.api.conftest import make_settings, street

ROOT = Path(__file__).resolve().parents[2]


def _scenarios(folder: Path, n: int) -> Path:
    folder.mkdir()
    for i in range(n):
        (folder / f"street_{i}.json").write_text(json.dumps(street(x=8.0 + i, name=f"street {i}")))
    return folder


def test_health_says_warming_until_every_built_in_scenario_is_planned(tmp_path: Path) -> None:
    gate = threading.Event()
    planned: list[str] = []

    def gated(_app: Any) -> Any:
        def run(sc: Scenario) -> Any:
            gate.wait()  # the test, not a timer, says when the first plan may end
            planned.append(sc.name)
            return plan(sc)
        return run

    settings = make_settings(tmp_path, scenarios_dir=_scenarios(tmp_path / "builtin", 2))
    app = create_app(settings, extra_lifespans=[functools.partial(warmup_lifespan, plan_fn=gated)])
    with TestClient(app) as c:
        try:
            body = c.get("/api/health").json()
            assert body["status"] == "warming" and body["warmup"] == "warming (0 of 2 scenarios ready)"
            assert c.post("/api/plan", json={"scenario": street()}).status_code == 200  # it serves meanwhile
        finally:
            gate.set()  # a failed assertion above must not leave the warm-up waiting
        assert app.state.warmup.join(600), "the warm-up did not end"
        body = c.get("/api/health").json()
        assert body["status"] == "ok" and body["warmup"] == "ready"
    assert sorted(planned) == ["street 0", "street 1"]


def test_a_failed_warm_up_is_reported_and_the_service_still_plans(tmp_path: Path) -> None:
    def broken(_app: Any) -> Any:
        def run(sc: Scenario) -> Any:
            raise RuntimeError("no compiler today")
        return run

    settings = make_settings(tmp_path, scenarios_dir=_scenarios(tmp_path / "builtin", 1))
    app = create_app(settings, extra_lifespans=[functools.partial(warmup_lifespan, plan_fn=broken)])
    with TestClient(app) as c:
        assert app.state.warmup.join(600), "the warm-up did not end"
        body = c.get("/api/health").json()
        assert body["status"] == "ok"
        assert body["warmup"].startswith("failed after 0 of 1 scenarios (RuntimeError: no compiler today)")
        assert c.post("/api/plan", json={"scenario": street()}).status_code == 200


def test_a_built_in_file_that_does_not_load_fails_the_warm_up_not_the_service(tmp_path: Path) -> None:
    folder = _scenarios(tmp_path / "builtin", 1)
    (folder / "broken.json").write_text("{ not json")
    settings = make_settings(tmp_path, scenarios_dir=folder)
    app = create_app(settings, extra_lifespans=[warmup_lifespan])
    with TestClient(app) as c:
        assert app.state.warmup.join(600), "the warm-up did not end"
        assert c.get("/api/health").json()["warmup"].startswith("failed after 0 of 2 scenarios")
        assert c.post("/api/plan", json={"scenario": street()}).status_code == 200


def test_warm_up_off_and_without_serve_says_off(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, warmup=False)
    with TestClient(create_app(settings, extra_lifespans=[warmup_lifespan])) as c:
        assert c.get("/api/health").json()["warmup"] == "off"
    with TestClient(create_app(make_settings(tmp_path))) as c:
        body = c.get("/api/health").json()
        assert body["warmup"] == "off" and body["status"] == "ok"


@pytest.mark.slow
@pytest.mark.skipif(not any(shutil.which(c) for c in ("cc", "gcc")), reason="compiled kernels need a C compiler")
def test_csplan_warmup_fills_an_empty_kernel_cache(tmp_path: Path) -> None:
    scenario = tmp_path / "street.json"
    scenario.write_text(json.dumps(street()))
    cache = tmp_path / "cache"
    env = {**os.environ, "CSPLAN_CACHE_DIR": str(cache)}
    proc = subprocess.run([sys.executable, "-m", "app.cli", "warmup", str(scenario)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "street.json: optimal" in proc.stdout or "street.json: acceptable" in proc.stdout, proc.stdout
    assert list((cache / "kernels").glob("*.so")), sorted(p.name for p in cache.rglob("*"))
