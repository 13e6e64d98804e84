"""Fixtures of the service tests: settings on a temporary database, an in-process client, stores
on SQLite and on PostgreSQL (``CSPLAN_TEST_POSTGRES_URL``; skipped locally without it, a failure
under ``CI=true``)."""

from __future__ import annotations

import copy
import os
import uuid
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from app.main import create_app
from app.settings import Settings
from app.store import ScenarioStore

ROOT = Path(__file__).resolve().parents[3]
SCENARIOS = ROOT / "scenarios"
PG_ENV = "CSPLAN_TEST_POSTGRES_URL"


def street(y: float = 0.0, x: float = 10.0, name: str = "api test street") -> dict[str, Any]:
    """A short scenario (1.5 s, 10 steps, one pedestrian ahead at (x, y)): plans in well under a second."""
    return {
        "name": name,
        "horizon": {"duration": 1.5, "steps": 10},
        "ego": {"position": [0.0, 0.0], "heading": 0.0, "speed": 8.0},
        "severity_table": "setting_1",
        "obstacles": [{"id": "ped", "kind": "pedestrian", "position": [x, y]}],
    }


def deep(d: dict[str, Any]) -> dict[str, Any]:
    return copy.deepcopy(d)


def without_timing(result: dict[str, Any]) -> dict[str, Any]:
    """A plan result without its wall-clock timings and its plan_id (the only parts that differ between answers)."""
    out = deep(result)
    out.pop("timing", None)
    out.pop("plan_id", None)
    return out


def make_settings(tmp_path: Path, **overrides: Any) -> Settings:
    base: dict[str, Any] = {
        "database_url": f"sqlite:///{tmp_path / 'csplan.sqlite3'}",
        "scenarios_dir": SCENARIOS,
        "workers": 2,
        "queue_limit": 18,
        "plan_budget_s": 120.0,
    }
    base.update(overrides)
    return Settings(_env_file=None, **base)  # type: ignore[call-arg]


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


class Client:
    """An in-process client (httpx over ASGITransport) with the app's lifespan running."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.app = create_app(settings)

    async def __aenter__(self) -> httpx.AsyncClient:
        self._lifespan = self.app.router.lifespan_context(self.app)
        await self._lifespan.__aenter__()
        self._client = httpx.AsyncClient(transport=httpx.ASGITransport(app=self.app), base_url="http://csplan.test",
                                         timeout=120)
        return self._client

    async def __aexit__(self, *exc: Any) -> None:
        await self._client.aclose()
        await self._lifespan.__aexit__(*exc)


@pytest.fixture
async def client(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    async with Client(make_settings(tmp_path)) as c:
        yield c


# ------------------------------------------------------------------ stores on both databases


def postgres_url_or_skip() -> str:
    url = os.environ.get(PG_ENV, "")
    if not url:
        reason = (f"PostgreSQL store tests need {PG_ENV} (e.g. postgresql+psycopg://postgres@127.0.0.1:55432/postgres; "
                  ".ci/run starts one)")
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true but {reason}")
        pytest.skip(reason)
    return url


@pytest.fixture
def postgres_db() -> Iterator[str]:
    """A fresh database on the test PostgreSQL server, dropped afterwards."""
    url = make_url(postgres_url_or_skip())
    name = f"csplan_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(url, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
    except Exception as err:  # a configured but unreachable server is a failure, not a skip
        admin.dispose()
        pytest.fail(f"{PG_ENV} is set but the server does not answer: {err}")
    try:
        yield url.set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.db)])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'store.sqlite3'}"
    return request.getfixturevalue("postgres_db")  # type: ignore[no-any-return]


@pytest.fixture
def store(db_url: str) -> Iterator[ScenarioStore]:
    s = ScenarioStore.open(db_url, SCENARIOS)
    yield s
    s.close()
