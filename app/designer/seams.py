"""What the designer needs from the service, as Protocols, and stand-alone adapters for them.

The REST service (``app/``) provides a bounded solve pool and the scenario library; the designer
only sees these two seams.  :class:`LocalPlanner` and :class:`FileLibrary` implement them without
the service, for tests and for ``python -m app.designer``.
"""

from __future__ import annotations

import copy
import itertools
import json
import threading
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

from planner import PlannerOptions, PlanResult, Scenario, load_scenario, plan


@runtime_checkable
class PlanSubmitter(Protocol):
    """Submit one solve; the future resolves to the planner's result.

    May raise (any exception) when the pool is full: the designer then says so and retries the
    newest edit after a short delay.  The future may also be cancelled while it is still queued.
    """

    def __call__(self, scenario: Scenario, previous: PlanResult | None = None) -> Future[PlanResult]: ...


@dataclass(frozen=True)
class LibraryEntry:
    """One scenario of the library as listed: its id, newest revision and display name."""

    id: str
    revision: int
    name: str
    builtin: bool


@dataclass(frozen=True)
class LibraryItem:
    """One revision of one scenario."""

    id: str
    revision: int
    scenario: Scenario
    builtin: bool


class LibraryConflictError(Exception):
    """``put`` was based on a revision that is no longer the newest (someone saved in between)."""


class LibraryReadOnlyError(Exception):
    """``put`` on a built-in scenario: save it as a new scenario instead."""


@runtime_checkable
class ScenarioLibrary(Protocol):
    """The shared scenario library (built-ins read-only; every save is a new revision)."""

    def list_entries(self) -> Sequence[LibraryEntry]: ...

    def get(self, scenario_id: str, revision: int | None = None) -> LibraryItem:
        """The given revision (newest when ``None``); ``KeyError`` for an unknown id or revision."""
        ...

    def save_new(self, scenario: Scenario) -> LibraryItem:
        """Store ``scenario`` under a new generated id, revision 1."""
        ...

    def put(self, scenario_id: str, scenario: Scenario, base_revision: int) -> LibraryItem:
        """A new revision of ``scenario_id``; :class:`LibraryConflictError` if ``base_revision`` is stale."""
        ...


class LocalPlanner:
    """A :class:`PlanSubmitter` over a small thread pool with a queue limit (stand-alone mode)."""

    def __init__(self, workers: int = 1, queue_limit: int = 8, time_budget_s: float = 8.0) -> None:
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="designer-plan")
        self._options = PlannerOptions(time_budget_s=time_budget_s)
        self._limit = queue_limit
        self._pending = 0
        self._lock = threading.Lock()

    def __call__(self, scenario: Scenario, previous: PlanResult | None = None) -> Future[PlanResult]:
        with self._lock:
            if self._pending >= self._limit:
                raise RuntimeError(f"planner queue full ({self._limit} solves waiting)")
            self._pending += 1
        fut = self._pool.submit(plan, scenario, previous, self._options)
        fut.add_done_callback(self._release)
        return fut

    def _release(self, _fut: Future[PlanResult]) -> None:
        with self._lock:
            self._pending -= 1

    def shutdown(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


class FileLibrary:
    """A :class:`ScenarioLibrary` over ``scenarios/*.json`` (read-only built-ins) plus in-memory saves."""

    def __init__(self, folder: str | Path) -> None:
        self._lock = threading.Lock()
        self._builtin: dict[str, Scenario] = {}
        for p in sorted(Path(folder).glob("*.json")):
            self._builtin[p.stem] = load_scenario(p)
        self._saved: dict[str, list[Scenario]] = {}
        self._ids = itertools.count(1)

    def list_entries(self) -> list[LibraryEntry]:
        with self._lock:
            out = [LibraryEntry(k, 1, s.name, True) for k, s in self._builtin.items()]
            out += [LibraryEntry(k, len(revs), revs[-1].name, False) for k, revs in self._saved.items()]
        return out

    def get(self, scenario_id: str, revision: int | None = None) -> LibraryItem:
        with self._lock:
            if scenario_id in self._builtin:
                if revision not in (None, 1):
                    raise KeyError(f"{scenario_id} has only revision 1")
                return LibraryItem(scenario_id, 1, _copy(self._builtin[scenario_id]), True)
            revs = self._saved.get(scenario_id)
            if revs is None:
                raise KeyError(f"unknown scenario {scenario_id!r}")
            r = len(revs) if revision is None else revision
            if not 1 <= r <= len(revs):
                raise KeyError(f"{scenario_id} has no revision {revision}")
            return LibraryItem(scenario_id, r, _copy(revs[r - 1]), False)

    def save_new(self, scenario: Scenario) -> LibraryItem:
        with self._lock:
            sid = f"user-{next(self._ids)}"
            self._saved[sid] = [_copy(scenario)]
        return LibraryItem(sid, 1, _copy(scenario), False)

    def put(self, scenario_id: str, scenario: Scenario, base_revision: int) -> LibraryItem:
        with self._lock:
            if scenario_id in self._builtin:
                raise LibraryReadOnlyError(f"{scenario_id} is a built-in scenario")
            revs = self._saved.get(scenario_id)
            if revs is None:
                raise KeyError(f"unknown scenario {scenario_id!r}")
            if base_revision != len(revs):
                raise LibraryConflictError(
                    f"{scenario_id} is at revision {len(revs)}, not {base_revision}: someone saved in between"
                )
            revs.append(_copy(scenario))
            return LibraryItem(scenario_id, len(revs), _copy(scenario), False)


def _copy(s: Scenario) -> Scenario:
    return Scenario.model_validate(copy.deepcopy(json.loads(s.model_dump_json())))
