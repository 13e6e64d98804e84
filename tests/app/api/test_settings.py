"""The settings class: defaults, CSPLAN_* variables, and limits taking effect in the app."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.settings import Settings
from tests.app.api.conftest import Client, make_settings, street


def test_defaults_listen_on_loopback_only(monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("CSPLAN_HOST", "CSPLAN_PORT", "CSPLAN_DATABASE_URL"):
        monkeypatch.delenv(var, raising=False)
    s = Settings(_env_file=None)  # type: ignore[call-arg]
    assert s.host == "127.0.0.1" and s.port == 8000 and s.database_url.startswith("sqlite:///")
    assert s.limits.max_obstacles == 100 and s.limits.max_grid_cells == 250_000
    assert s.limits.max_body_bytes == 1_000_000 and s.limits.max_steps == 400 and s.limits.max_duration_s == 15
    assert s.viser_port is None


def test_environment_variables(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CSPLAN_HOST", "0.0.0.0")
    monkeypatch.setenv("CSPLAN_PORT", "9123")
    monkeypatch.setenv("CSPLAN_WORKERS", "3")
    monkeypatch.setenv("CSPLAN_QUEUE_LIMIT", "7")
    monkeypatch.setenv("CSPLAN_PLAN_BUDGET_S", "2.5")
    monkeypatch.setenv("CSPLAN_LIMITS__MAX_OBSTACLES", "5")
    s = Settings(_env_file=None)  # type: ignore[call-arg]
    assert (s.host, s.port, s.workers, s.queue_limit, s.plan_budget_s) == ("0.0.0.0", 9123, 3, 7, 2.5)
    assert s.limits.max_obstacles == 5


def test_bad_settings_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CSPLAN_WORKERS", "0")
    with pytest.raises(ValueError, match="workers"):
        Settings(_env_file=None)  # type: ignore[call-arg]


@pytest.mark.anyio
async def test_limits_from_settings_apply(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    settings.limits.max_obstacles = 1
    settings.limits.max_body_bytes = 2048
    async with Client(settings) as c:
        two = street()
        two["obstacles"].append({"id": "ped2", "kind": "pedestrian", "position": [12.0, 1.0]})
        r = await c.post("/api/plan", json=two)
        assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith("at most 1 obstacles")
        big = street()
        big["description"] = "x" * 3000
        assert (await c.post("/api/scenarios", json=big)).status_code == 413


@pytest.mark.anyio
async def test_cors_only_when_configured(tmp_path: Path) -> None:
    origin = {"origin": "http://localhost:5173"}
    async with Client(make_settings(tmp_path)) as c:
        r = await c.get("/api/health", headers=origin)
        assert "access-control-allow-origin" not in r.headers
    async with Client(make_settings(tmp_path, cors_origins=["http://localhost:5173"])) as c:
        r = await c.get("/api/health", headers=origin)
        assert r.headers["access-control-allow-origin"] == "http://localhost:5173"
