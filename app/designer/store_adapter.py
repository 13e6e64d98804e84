"""The designer's seams over the service's own parts: :class:`StoreLibrary` and :func:`designer_lifespan`.

Kept apart from :mod:`app.designer.seams` so that the designer alone needs no database packages.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from app.designer.seams import LibraryConflictError, LibraryEntry, LibraryItem, LibraryReadOnlyError
from app.store.library import BuiltinReadOnly, RevisionConflict, ScenarioStore, StoredScenario
from planner import Scenario


class StoreLibrary:
    """A :class:`app.designer.seams.ScenarioLibrary` over the service's :class:`ScenarioStore`."""

    def __init__(self, store: ScenarioStore) -> None:
        self.store = store

    def list_entries(self) -> list[LibraryEntry]:
        return [LibraryEntry(s.id, s.head_revision, s.name, s.builtin) for s in self.store.list()]

    def get(self, scenario_id: str, revision: int | None = None) -> LibraryItem:
        return _item(self.store.get(scenario_id, revision))  # NotFound is a KeyError

    def save_new(self, scenario: Scenario, owner_key: str | None = None) -> LibraryItem:
        return _item(self.store.save(scenario, owner_key))

    def owns(self, scenario_id: str, owner_key: str) -> bool | None:
        return self.store.owns(scenario_id, owner_key)

    def put(self, scenario_id: str, scenario: Scenario, base_revision: int) -> LibraryItem:
        try:
            return _item(self.store.put(scenario_id, scenario, base_revision))
        except RevisionConflict as err:
            raise LibraryConflictError(str(err)) from err
        except BuiltinReadOnly as err:
            raise LibraryReadOnlyError(str(err)) from err


def _item(s: StoredScenario) -> LibraryItem:
    assert s.scenario is not None, "the store returns the scenario with get/save/put"
    return LibraryItem(s.id, s.revision, s.scenario, s.builtin)


def designer_lifespan(app: Any) -> Any:
    """An ``extra_lifespans`` entry for :func:`app.main.create_app`: the designer on
    :func:`app.settings.designer_port` (off with ``CSPLAN_DESIGNER=false``), planning through
    ``app.state.pool`` over ``app.state.store``.
    The bound port lands on ``app.state.designer_port``.  With ``CSPLAN_API_TOKEN`` set, saving in
    a designer tab needs the token once (:func:`app.security.check_token`); its wrong guesses count
    in the service's :class:`app.security.GuessLimiter`, with those of the REST routes.
    Workshop rooms are the service's (``app.state.rooms``): a tab at ``/room/CODE`` is in that room
    (:mod:`app.designer.room_seat`), its wrong codes and keys counting in the same limiter.
    Every tab gets the Sweep and Compare panels and the price-of-caution plot
    (:func:`app.designer.panels.sweep_panels`; a sweep from a tab uses at most 2 local processes)."""
    from app.designer.panels import sweep_panels
    from app.designer.server import DesignerServer
    from app.designer.sweeping import SweepRunner
    from app.security import check_token, service_limiter, token_required
    from app.settings import designer_port

    @asynccontextmanager
    async def run() -> AsyncIterator[None]:
        settings = app.state.settings
        port = designer_port(settings)
        if port is None:
            app.state.designer_port = None
            yield
            return
        guesses = service_limiter(app)

        def write_check(token: str, client: str) -> bool:
            return guesses.guess(client, check_token(settings, token))

        designer = DesignerServer(app.state.pool.submit, StoreLibrary(app.state.store), host=settings.host,
                                  port=port, default_scenario="builtin-scenario1",
                                  write_check=write_check if token_required(settings) else None,
                                  limits=settings.limits, max_tabs=settings.designer_max_tabs,
                                  max_tabs_per_address=settings.designer_tabs_per_address,
                                  rooms=app.state.rooms, guesses=guesses, page_port=settings.port or None,
                                  panels=sweep_panels(SweepRunner(workers=min(settings.sweep_workers, 2),
                                                                max_cells=min(81, settings.sweep_max_cells))))
        app.state.designer_port = designer.start()
        try:
            yield
        finally:
            designer.stop()

    return run()
