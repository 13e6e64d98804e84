"""The bounded solve pool: plans run on worker threads, never on the event loop.

Threads are enough: CasADi releases the GIL while IPOPT runs, so a solve does not stall the other
Python threads (``tests/app/api/test_pool.py`` checks it). Inside a solve only two things take it
back: the planner's deadline callback (every ``planner.solvers.node_grid.CALLBACK_STEP`` iterations)
and CasADi's Ctrl-C check before every function evaluation, which it does on the main thread only,
so solves on these worker threads do not convoy behind busy Python threads. The Python parts of a
plan (seeds, transcription, re-simulation) hold it, so short plans overlap less than long ones.
At most ``workers`` plans run at once and ``queue_limit`` more wait; past that
:meth:`SolvePool.submit` raises :class:`PoolFull` at once (the route answers 503 with
``Retry-After``) instead of queueing without bound. Identical requests are coalesced while one
is running and answered from a small time-limited cache afterwards.

The processes of a plan and workers of the pool share the same cores: unless ``planner_workers``
fixes it, a plan that starts while ``k`` plans run (itself included) gets ``max(1, cores // k)``
workers for its level-1 search (``PlannerOptions.workers``: its own thread and that many less one
of the planner's helper processes, :mod:`planner.runtime.parallel`; the first planner, "multistart", uses
threads), so an idle server gives one plan every core and a busy one runs one plan per core
instead of oversubscribing them.

A worker never dies of a plan: a solver that raises gives a ``failed`` result with the error as
its message (input errors, :class:`planner.PlannerError`, still reach the caller), and a result
with a non-finite number is refused (:class:`NonFiniteResult`) rather than handed out.
Results are shared between callers (cache, coalescing), so nobody may change one.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from typing import Any, TypeVar

import numpy as np

from planner import PlannerError, PlannerOptions, PlanResult, Scenario, SeverityProfile, Trajectory, plan
from planner.formulation.evaluate import fine_j1_by_obstacle, fine_states, severity_along

log = logging.getLogger(__name__)

PlanFn = Callable[[Scenario, PlanResult | None, PlannerOptions], PlanResult]
T = TypeVar("T")


class PoolFull(RuntimeError):
    """Every worker is busy and the queue holds ``queue_limit`` plans; retry after ``retry_after_s``."""

    def __init__(self, queued: int, retry_after_s: int) -> None:
        self.queued = queued
        self.retry_after_s = retry_after_s
        super().__init__(f"the solve queue is full ({queued} plans waiting); retry in {retry_after_s} s")


class PoolClosed(RuntimeError):
    """The pool has been shut down (the service is stopping)."""


class NonFiniteResult(PlannerError):
    """The planner produced a NaN or infinity for this scenario (``path`` names where)."""

    def __init__(self, path: str) -> None:
        self.path = path
        super().__init__(f"the plan has a non-finite number at {path}; the scenario is numerically out of range")


def usable_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def first_non_finite(value: Any, path: str = "") -> str | None:
    """The path of the first NaN or infinity in a JSON-like value, or None."""
    if isinstance(value, float):
        return None if math.isfinite(value) else path or "<root>"
    if isinstance(value, dict):
        for k, v in value.items():
            found = first_non_finite(v, f"{path}.{k}" if path else str(k))
            if found:
                return found
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            found = first_non_finite(v, f"{path}.{i}" if path else str(i))
            if found:
                return found
    return None


def non_finite_in(result: PlanResult) -> str | None:
    """Where ``result`` holds a NaN or infinity (a path into its JSON), or None; vectorised over the arrays."""
    def arrays(prefix: str, traj: Trajectory) -> list[tuple[str, Any]]:
        return [(f"{prefix}.trajectory", traj.t), (f"{prefix}.trajectory", traj.states),
                (f"{prefix}.trajectory", traj.controls)]

    checks: list[tuple[str, Any]] = [
        ("level1.J1", result.J1_level1), ("level2.J1", result.J1_level2), ("level2.J2", result.J2_level2),
        *arrays("level1", result.level1), *arrays("level2", result.level2), ("severity.t", result.severity.t),
        *((f"severity.by_obstacle.{k}", v) for k, v in result.severity.by_obstacle.items()),
    ]
    for i, c in enumerate(result.candidates):
        checks += [(f"candidates.{i}.J1", c.J1), *arrays(f"candidates.{i}", c.trajectory)]
    for path, value in checks:
        if not np.all(np.isfinite(np.asarray(value, dtype=float))):
            return path
    return first_non_finite({"timing": result.timing, "info": result.info})


def failed_result(scenario: Scenario, message: str) -> PlanResult:
    """A ``failed`` plan: the ego keeps its speed and steering command 0 (no solver involved), with
    ``message``. What a caller gets when the solver itself raised."""
    n = scenario.horizon.steps
    controls = np.zeros((n, 2))
    t_fine, x_fine = fine_states(scenario, controls, 1)
    traj = Trajectory(t_fine, x_fine, controls)
    terms = fine_j1_by_obstacle(scenario, controls)
    j1 = float(sum(terms.values()))
    t_sev, x_sev = fine_states(scenario, controls, 4)
    profile = SeverityProfile(t_sev, severity_along(scenario, t_sev, x_sev))
    return PlanResult(status="failed", message=message, J1_level1=j1, level1=traj, J1_level2=j1, J2_level2=0.0,
                      level2=traj, severity=profile, candidates=[], timing={"total_s": 0.0},
                      info={"solver_error": message}, principle=scenario.principle, terms_level1=terms,
                      terms_level2=terms)


@dataclass(frozen=True)
class PoolStats:
    workers: int
    queue_limit: int
    running: int
    queued: int
    cached: int
    cache_hits: int
    solved: int


def _default_plan(scenario: Scenario, previous: PlanResult | None, options: PlannerOptions) -> PlanResult:
    return plan(scenario, previous=previous, options=options)


def request_key(scenario: Scenario, options: PlannerOptions, previous: PlanResult | None = None) -> str:
    """sha256 of the canonical scenario JSON and the planner options: equal keys, equal plans."""
    body = {
        "scenario": scenario.to_json_dict(),
        "options": asdict(options),
        "previous": None if previous is None else {
            "level2": previous.to_dict(with_candidate_trajectories=False)["level2"], "principle": previous.principle},
    }
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


class SolvePool:
    """A thread pool of ``workers`` with a bounded queue and a small result cache.

    Usable from plain Python (the designer submits here too)::

        pool = SolvePool(workers=2, queue_limit=8, options=PlannerOptions(time_budget_s=5))
        result = pool.submit(scenario).result()
    """

    def __init__(
        self,
        workers: int = 2,
        queue_limit: int = 16,
        options: PlannerOptions | None = None,
        cache_ttl_s: float = 30.0,
        cache_size: int = 64,
        retry_after_s: int = 2,
        plan_fn: PlanFn = _default_plan,
        planner_workers: int = 0,
        cores: int | None = None,
    ) -> None:
        """``planner_workers``: threads of one plan (0: ``cores`` shared among the running plans,
        see the module docstring); ``cores``: default :func:`usable_cores`."""
        if workers < 1 or queue_limit < 0 or planner_workers < 0:
            raise ValueError("workers must be >= 1, queue_limit and planner_workers >= 0")
        self.workers = workers
        self.planner_workers = planner_workers
        self.cores = cores or usable_cores()
        self.queue_limit = queue_limit
        self.options = options or PlannerOptions()
        self.cache_ttl_s = cache_ttl_s
        self.cache_size = cache_size
        self.retry_after_s = retry_after_s
        self.plan_fn = plan_fn  # replaceable, e.g. to gate solves in tests
        self._executor = ThreadPoolExecutor(workers, thread_name_prefix="csplan-solve")
        self._lock = threading.Lock()
        self._admitted = 0  # running + queued
        self._running = 0
        self._inflight: dict[str, Future[PlanResult]] = {}
        self._cache: OrderedDict[str, tuple[float, PlanResult]] = OrderedDict()
        self._hits = 0
        self._solved = 0
        self._closed = False

    # ------------------------------------------------------------------ public

    def submit(self, scenario: Scenario, previous: PlanResult | None = None) -> Future[PlanResult]:
        """Plan ``scenario`` on a worker; the future's result is the planner's :class:`PlanResult`.

        Raises :class:`PoolFull` when ``workers + queue_limit`` plans are already admitted.
        A request identical to a running one shares its future; one identical to a plan finished
        less than ``cache_ttl_s`` ago gets a done future at once.
        """
        return self.submit_with_info(scenario, previous)[0]

    def submit_with_info(self, scenario: Scenario,
                         previous: PlanResult | None = None) -> tuple[Future[PlanResult], bool]:
        """:meth:`submit`, and whether the answer came from the cache."""
        key = request_key(scenario, self.options, previous)
        with self._lock:
            if self._closed:
                raise PoolClosed("the solve pool is shut down")
            hit = self._cache_get(key)
            if hit is not None:
                self._hits += 1
                done: Future[PlanResult] = Future()
                done.set_result(hit)
                return done, True
            shared = self._inflight.get(key)
            if shared is not None:
                self._hits += 1
                return shared, False
            if self._admitted >= self.workers + self.queue_limit:
                raise PoolFull(self._admitted - self._running, self.retry_after_s)
            self._admitted += 1
            fut = self._executor.submit(self._run, key, scenario, previous)
            self._inflight[key] = fut
        return fut, False

    def submit_call(self, fn: Callable[[PlannerOptions], T]) -> Future[T]:
        """Run ``fn(options)`` on a worker, admitted like a plan (:class:`PoolFull` past
        ``workers + queue_limit``): work that plans several paths itself, such as a questionnaire's
        pool of paths. ``options`` are the pool's, with the workers a plan starting now would get;
        nothing is cached or shared, and what ``fn`` raises reaches the caller."""
        with self._lock:
            if self._closed:
                raise PoolClosed("the solve pool is shut down")
            if self._admitted >= self.workers + self.queue_limit:
                raise PoolFull(self._admitted - self._running, self.retry_after_s)
            self._admitted += 1
            try:
                return self._executor.submit(self._run_call, fn)
            except RuntimeError:  # the executor shut down meanwhile
                self._admitted -= 1
                raise PoolClosed("the solve pool is shut down") from None

    def was_cached(self, scenario: Scenario, previous: PlanResult | None = None) -> bool:
        """Whether an identical plan is in the cache now."""
        key = request_key(scenario, self.options, previous)
        with self._lock:
            return self._cache_get(key) is not None

    def stats(self) -> PoolStats:
        with self._lock:
            return PoolStats(self.workers, self.queue_limit, self._running, self._admitted - self._running,
                             len(self._cache), self._hits, self._solved)

    def shutdown(self, wait: bool = True) -> None:
        """Refuse new plans, drop queued ones, and (``wait``) let running ones finish."""
        with self._lock:
            self._closed = True
        self._executor.shutdown(wait=wait, cancel_futures=True)
        close = getattr(self.plan_fn, "close", None)  # a plan_fn with a connection of its own (Dask)
        if close is not None:
            close()

    def plans_where(self) -> str:
        """Where the plans run, for ``/api/health``: ``local``, or what the ``plan_fn`` says."""
        describe = getattr(self.plan_fn, "describe", None)
        return "local" if describe is None else str(describe())

    # ------------------------------------------------------------------ internals

    def threads_for(self, running: int) -> int:
        """Workers a plan gets when it starts with ``running`` plans running (itself included)."""
        if self.planner_workers > 0:
            return self.planner_workers
        return max(1, self.cores // max(1, running))

    def _run(self, key: str, scenario: Scenario, previous: PlanResult | None) -> PlanResult:
        with self._lock:
            self._running += 1
            options = replace(self.options, workers=self.threads_for(self._running))
        try:
            try:
                result = self.plan_fn(scenario, previous, options)
            except PlannerError:
                raise  # the input's fault (too large, invalid): the caller says which field
            except Exception as err:  # noqa: BLE001 - a solver error must not kill the worker or the request
                log.exception("the planner raised on %r", scenario.name)
                result = failed_result(scenario, f"the solver raised {type(err).__name__}: {err}"[:2000])
            bad = non_finite_in(result)
            if bad is not None:
                raise NonFiniteResult(bad)
            with self._lock:
                self._solved += 1
                if self.cache_ttl_s > 0 and self.cache_size > 0:
                    self._cache[key] = (time.monotonic(), result)
                    self._cache.move_to_end(key)
                    while len(self._cache) > self.cache_size:
                        self._cache.popitem(last=False)
            return result
        finally:
            with self._lock:
                self._running -= 1
                self._admitted -= 1
                self._inflight.pop(key, None)

    def _run_call(self, fn: Callable[[PlannerOptions], T]) -> T:
        with self._lock:
            self._running += 1
            options = replace(self.options, workers=self.threads_for(self._running))
        try:
            return fn(options)
        finally:
            with self._lock:
                self._running -= 1
                self._admitted -= 1

    def _cache_get(self, key: str) -> PlanResult | None:
        item = self._cache.get(key)
        if item is None:
            return None
        stamp, result = item
        if time.monotonic() - stamp > self.cache_ttl_s:
            del self._cache[key]
            return None
        return result

    def __repr__(self) -> str:
        s = self.stats()
        return f"SolvePool(workers={s.workers}, queue_limit={s.queue_limit}, running={s.running}, queued={s.queued})"


def options_from_settings(settings: Any) -> PlannerOptions:
    """The planner options of the service's plans, from :class:`app.settings.Settings`."""
    return PlannerOptions(time_budget_s=settings.plan_budget_s, kernel=settings.kernel,
                          kernel_cache=None if settings.cache_dir is None else str(settings.cache_dir))


def pool_from_settings(settings: Any) -> SolvePool:
    """The pool configured by :class:`app.settings.Settings`; with ``dask_scheduler`` set its plans
    run on that Dask cluster (:class:`app.dask_plans.DaskPlans`), as many at once as the cluster
    has worker threads (at least ``workers``)."""
    plan_fn: PlanFn = _default_plan
    workers = settings.workers
    if settings.dask_scheduler:
        from app.dask_plans import DaskPlans

        plans = DaskPlans(settings.dask_scheduler)
        plan_fn, workers = plans, max(workers, plans.threads())
    return SolvePool(
        plan_fn=plan_fn,
        workers=workers,
        queue_limit=settings.queue_limit,
        options=options_from_settings(settings),
        cache_ttl_s=settings.plan_cache_ttl_s,
        cache_size=settings.plan_cache_size,
        retry_after_s=settings.retry_after_s,
        planner_workers=settings.planner_workers,
    )
