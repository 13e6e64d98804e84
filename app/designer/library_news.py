"""The library as every tab of one designer server sees it: a save in one tab refreshes the lists
of all the others (their dropdowns would otherwise name revisions that are no longer the newest)."""

from __future__ import annotations

import logging
import threading
import weakref
from collections.abc import Callable, Sequence

from app.designer.seams import LibraryEntry, LibraryItem, ScenarioLibrary
from planner import Scenario

log = logging.getLogger(__name__)


class WatchedLibrary:
    """A :class:`app.designer.seams.ScenarioLibrary` that calls its subscribers after every save.

    Subscribers are bound methods held weakly: a tab that has gone stops hearing without saying so.
    They are called on the saving thread and must only mark their tab for a redraw."""

    def __init__(self, library: ScenarioLibrary) -> None:
        self._library = library
        self._lock = threading.Lock()
        self._subscribers: list[weakref.WeakMethod[Callable[[], None]]] = []

    def subscribe(self, on_saved: Callable[[], None]) -> None:
        """Call the bound method ``on_saved`` after each save in any tab."""
        with self._lock:
            self._subscribers.append(weakref.WeakMethod(on_saved))

    def _saved(self) -> None:
        with self._lock:
            self._subscribers = [ref for ref in self._subscribers if ref() is not None]
            alive = [ref() for ref in self._subscribers]
        for fn in alive:
            if fn is None:
                continue
            try:
                fn()
            except Exception:  # one tab that cannot hear of it must not fail the save itself
                log.exception("a designer tab's library refresh failed")

    def list_entries(self) -> Sequence[LibraryEntry]:
        return self._library.list_entries()

    def get(self, scenario_id: str, revision: int | None = None) -> LibraryItem:
        return self._library.get(scenario_id, revision)

    def owns(self, scenario_id: str, owner_key: str) -> bool | None:
        return self._library.owns(scenario_id, owner_key)

    def save_new(self, scenario: Scenario, owner_key: str | None = None) -> LibraryItem:
        item = self._library.save_new(scenario, owner_key)
        self._saved()
        return item

    def put(self, scenario_id: str, scenario: Scenario, base_revision: int) -> LibraryItem:
        item = self._library.put(scenario_id, scenario, base_revision)
        self._saved()
        return item
