"""The designer over the service's own store and pool: StoreLibrary and designer_lifespan."""

from __future__ import annotations

import asyncio
import urllib.request
from pathlib import Path

import pytest

from app.designer.store_adapter import StoreLibrary, designer_lifespan
from app.store.library import ScenarioStore
from planner import Scenario

from .conftest import SCENARIOS, check_library_contract


def test_store_library_maps_the_store(tmp_path: Path, scn1: Scenario) -> None:
    store = ScenarioStore.open(f"sqlite:///{tmp_path / 'lib.sqlite3'}", builtins_dir=SCENARIOS)
    try:
        check_library_contract(StoreLibrary(store), "builtin-scenario1", scn1)
    finally:
        store.close()


def test_designer_lifespan_inside_the_service(tmp_path: Path) -> None:
    from app.main import create_app
    from app.settings import Settings

    settings = Settings(database_url=f"sqlite:///{tmp_path / 'svc.sqlite3'}", viser_port=0, workers=1)
    app = create_app(settings, extra_lifespans=[designer_lifespan])

    async def run() -> str:
        async with app.router.lifespan_context(app):
            port = app.state.designer_port
            assert isinstance(port, int) and port > 0
            return await asyncio.to_thread(
                lambda: urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).read().decode())

    html = asyncio.run(run())
    assert "<html" in html.lower()  # viser's client, served by the designer started in the lifespan


def test_the_service_token_locks_saving_in_designer_tabs(tmp_path: Path) -> None:
    """CSPLAN_API_TOKEN set: the designer's write check is the service's check_token, and its wrong
    guesses count in the service's guess limit (one address: the REST token is refused too)."""
    from app.main import create_app
    from app.settings import Settings

    settings = Settings(database_url=f"sqlite:///{tmp_path / 'svc.sqlite3'}", viser_port=0, workers=1,
                        api_token="workshop-secret")
    app = create_app(settings, extra_lifespans=[designer_lifespan])
    seen: dict[str, object] = {}

    async def run() -> None:
        from app.designer import server as server_mod

        original = server_mod.DesignerServer.start

        def spy(self: server_mod.DesignerServer) -> int:
            seen["check"] = self.write_check
            return original(self)

        server_mod.DesignerServer.start = spy  # type: ignore[method-assign]
        try:
            async with app.router.lifespan_context(app):
                pass
        finally:
            server_mod.DesignerServer.start = original  # type: ignore[method-assign]

    asyncio.run(run())
    check = seen["check"]
    assert callable(check)
    assert not check("wrong", "10.0.0.7") and check("workshop-secret", "10.0.0.7")
    from app.security import FREE_GUESSES, TooManyGuesses

    for _ in range(FREE_GUESSES + 1):
        assert not check("wrong", "10.0.0.8")
    with pytest.raises(TooManyGuesses):
        check("workshop-secret", "10.0.0.8")  # the right token too, while that address must wait
    with pytest.raises(TooManyGuesses):
        app.state.guesses.check("10.0.0.8")  # the same limiter as the REST routes'
    assert check("workshop-secret", "10.0.0.9")  # other addresses are not held up
