"""What the designer needs from the service, as Protocols, and stand-alone adapters for them.

The REST service (``app/``) provides a bounded solve pool and the scenario library; the designer
only sees these two seams.  :class:`LocalPlanner` and :class:`FileLibrary` implement them without
the service, for tests and for ``python -m app.designer``.
"""

from __future__ import annotations

import copy
import dataclasses
import hmac
import itertools
import json
import threading
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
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


@runtime_checkable
class FollowStep(Protocol):
    """One cheap planner step from ``previous`` to a plan of ``scenario`` (while an obstacle is
    dragged), synchronous; the result's ``info["phase"]`` is ``"following"``."""

    def __call__(self, scenario: Scenario, previous: PlanResult) -> PlanResult: ...


FOLLOW_OPTIONS = PlannerOptions(time_budget_s=0.3, workers=1, max_seeds=1, warm_starts=1, warm_iterations=3,
                                screen_iterations=3, refine_best=1)
"""The stand-in follow step's budget: one warm start, a few iterations, cut at 0.3 s."""


def follow_step(scenario: Scenario, previous: PlanResult) -> PlanResult:
    """The designer's follow step during a drag: ``planner.follow`` (one real-time step) once the
    planner has it; until then a cheap warm plan from ``previous`` (:data:`FOLLOW_OPTIONS`)
    marked ``info["phase"] = "following"``."""
    import planner

    follow = getattr(planner, "follow", None)
    if follow is not None:
        return follow(scenario, previous)  # type: ignore[no-any-return]
    res = plan(scenario, previous=previous, options=FOLLOW_OPTIONS)
    return dataclasses.replace(res, info={**res.info, "phase": "following"})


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

    def save_new(self, scenario: Scenario, owner_key: str | None = None) -> LibraryItem:
        """Store ``scenario`` under a new generated id, revision 1, owned by ``owner_key`` (a tab's key) if given."""
        ...

    def put(self, scenario_id: str, scenario: Scenario, base_revision: int) -> LibraryItem:
        """A new revision of ``scenario_id``; :class:`LibraryConflictError` if ``base_revision`` is stale.
        Whether the caller may (owner or token) is the caller's check."""
        ...

    def owns(self, scenario_id: str, owner_key: str) -> bool | None:
        """Whether ``scenario_id`` was saved with ``owner_key``: None when it has no owner (a
        built-in, one saved without a key, an unknown id)."""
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


class SharedPlans:
    """A :class:`PlanSubmitter` over another one: identical cold plans are one solve, and every
    caller gets a future of its own.

    A workshop opens one scenario in many tabs at once: their first plans (no ``previous``) of the
    same scenario share one solve, and a finished one is kept (``keep`` scenarios, newest first) for
    the next tab.  Each caller's future is its own, so one tab cancelling a superseded plan never
    cancels another tab's (the service's pool hands identical callers the *same* future); the
    underlying solve is cancelled only when every caller waiting for it has cancelled.
    Warm re-plans (with ``previous``) are passed through, one solve each.
    """

    def __init__(self, submit: PlanSubmitter, keep: int = 16) -> None:
        self._submit = submit
        self._keep = keep
        self._lock = threading.RLock()  # cancelling a waiter runs its callbacks under it
        self._cache: OrderedDict[str, PlanResult] = OrderedDict()
        self._inflight: dict[str, _SharedSolve] = {}
        self.solves = 0
        """Solves submitted to the underlying submitter (for tests and the benchmark)."""
        self.shared = 0
        """Requests answered by a running or finished shared solve."""

    def __call__(self, scenario: Scenario, previous: PlanResult | None = None) -> Future[PlanResult]:
        key = scenario.model_dump_json() if previous is None else None
        mine = _Waiter(self)
        with self._lock:
            if key is not None and key in self._cache:
                self._cache.move_to_end(key)
                self.shared += 1
                mine.set_running_or_notify_cancel()
                mine.set_result(self._cache[key])
                return mine
            solve = self._inflight.get(key) if key is not None else None
            new = solve is None
            if solve is None:
                solve = _SharedSolve(self._submit(scenario, previous))  # may raise: pool full
                self.solves += 1
                if key is not None:
                    self._inflight[key] = solve
            else:
                self.shared += 1
            solve.waiters.append(mine)
            mine.solve, mine.key = solve, key
        if new:  # outside the lock: runs at once if the pool answered from its cache

            def done(f: Future[PlanResult], k: str | None = key, s: _SharedSolve = solve) -> None:
                self._finished(k, s, f)

            solve.future.add_done_callback(done)
        return mine

    def _finished(self, key: str | None, solve: _SharedSolve, fut: Future[PlanResult]) -> None:
        with self._lock:
            if key is not None and self._inflight.get(key) is solve:
                del self._inflight[key]
                if not fut.cancelled() and fut.exception() is None:
                    result = fut.result()
                    if result.status in ("optimal", "acceptable"):  # never keep a budget-cut answer
                        self._cache[key] = result
                        while len(self._cache) > self._keep:
                            self._cache.popitem(last=False)
            waiters, solve.waiters = solve.waiters, []
        for w in waiters:
            if not w.set_running_or_notify_cancel():
                continue  # that caller cancelled
            if fut.cancelled():
                w.set_exception(RuntimeError("the solve was cancelled (the planner is shutting down)"))
            elif fut.exception() is not None:
                w.set_exception(fut.exception())
            else:
                w.set_result(fut.result())

    def _cancel(self, mine: _Waiter) -> bool:
        """``mine.cancel()``: refused while its solve runs for it alone (the caller then waits for
        it, as it would for an unshared solve); otherwise it leaves the solve to the others, or
        cancels the queued solve if nobody else waits."""
        solve, key = mine.solve, mine.key
        with self._lock:
            if solve is None or mine not in solve.waiters:
                return Future.cancel(mine)
            others = len(solve.waiters) > 1
            if solve.future.running() and not others:
                return False
            if not Future.cancel(mine):
                return False
            solve.waiters.remove(mine)
            drop = not others and not solve.future.done()
            if drop and key is not None and self._inflight.get(key) is solve:
                del self._inflight[key]
        if drop:
            solve.future.cancel()  # still queued and nobody waits for it: free the pool
        return True


@dataclass
class _SharedSolve:
    future: Future[PlanResult]
    waiters: list[_Waiter] = field(default_factory=list)


class _Waiter(Future[PlanResult]):
    """One caller's future of a (possibly shared) solve."""

    def __init__(self, owner: SharedPlans) -> None:
        super().__init__()
        self.owner = owner
        self.solve: _SharedSolve | None = None
        self.key: str | None = None

    def cancel(self) -> bool:
        return self.owner._cancel(self)


class FileLibrary:
    """A :class:`ScenarioLibrary` over ``scenarios/*.json`` (read-only built-ins) plus in-memory saves."""

    def __init__(self, folder: str | Path) -> None:
        self._lock = threading.Lock()
        self._builtin: dict[str, Scenario] = {}
        for p in sorted(Path(folder).glob("*.json")):
            self._builtin[p.stem] = load_scenario(p)
        self._saved: dict[str, list[Scenario]] = {}
        self._owners: dict[str, str] = {}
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

    def save_new(self, scenario: Scenario, owner_key: str | None = None) -> LibraryItem:
        with self._lock:
            sid = f"user-{next(self._ids)}"
            self._saved[sid] = [_copy(scenario)]
            if owner_key:
                self._owners[sid] = owner_key
        return LibraryItem(sid, 1, _copy(scenario), False)

    def owns(self, scenario_id: str, owner_key: str) -> bool | None:
        with self._lock:
            owner = self._owners.get(scenario_id)
        return None if owner is None else hmac.compare_digest(owner, owner_key)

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
