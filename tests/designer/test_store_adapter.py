"""The designer over the service's own store and pool: StoreLibrary and designer_lifespan."""

from __future__ import annotations

import asyncio
import urllib.request
from pathlib import Path

import pytest

from app.designer.seams import LibraryConflictError, LibraryReadOnlyError, ScenarioLibrary
from app.designer.store_adapter import StoreLibrary, designer_lifespan
from app.store.library import ScenarioStore
from planner import Scenario

from .conftest import SCENARIOS


def test_store_library_maps_the_store(tmp_path: Path, scn1: Scenario) -> None:
    store = ScenarioStore.open(f"sqlite:///{tmp_path / 'lib.sqlite3'}", builtins_dir=SCENARIOS)
    try:
        lib = StoreLibrary(store)
        assert isinstance(lib, ScenarioLibrary)
        ids = {e.id: e for e in lib.list_entries()}
        assert ids["builtin-scenario1"].builtin and ids["builtin-scenario1"].revision == 1
        assert lib.get("builtin-scenario1").scenario.name == scn1.name
        item = lib.save_new(scn1)
        assert (item.revision, item.builtin) == (1, False)
        item2 = lib.put(item.id, scn1.model_copy(update={"name": "edited"}), base_revision=1)
        assert item2.revision == 2 and lib.get(item.id).scenario.name == "edited"
        assert lib.get(item.id, 1).scenario.name == scn1.name
        with pytest.raises(LibraryConflictError):
            lib.put(item.id, scn1, base_revision=1)
        with pytest.raises(LibraryReadOnlyError):
            lib.put("builtin-scenario1", scn1, base_revision=1)
        with pytest.raises(KeyError):
            lib.get("no-such-id")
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
