"""Plans on a Dask cluster: with ``CSPLAN_DASK_SCHEDULER`` set, the solve pool's plans (the REST
plans, the designer's, a room's submissions) run on the cluster's workers instead of in this process.

:class:`DaskPlans` is the pool's ``plan_fn``: the pool keeps its queue limit, its coalescing and its
cache, and each of its threads waits for one plan on the cluster.  A worker process keeps its
compiled problems, kernels and stage caches from plan to plan (the planner's module-level caches),
and plans with one process (``workers=1``: a Dask worker does not start the planner's helper
processes), which gives the same answer bit for bit (``PlannerOptions.workers``).  A worker that
dies mid-plan has its task rescheduled on another by the scheduler.  A cluster that cannot be
reached at start, or that is lost later, leaves the plans to this process for good (no
reconnect: restart the service), and ``/api/health`` says so (:meth:`DaskPlans.describe`).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import logging
import threading
from typing import Any

from planner import PlannerOptions, PlanResult, Scenario, parse_scenario, plan
from planner.errors import PlannerError, require_extra

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 5.0
"""How long the service waits for the scheduler at start before it plans locally."""
RESULT_TIMEOUT_FACTOR, RESULT_TIMEOUT_MARGIN_S = 3.0, 60.0
"""A plan on the cluster not back within this many times its budget plus this margin [s] means
the cluster is gone (e.g. no worker left): it is planned here, and so are the later ones."""


def plan_on_worker(scenario: dict[str, Any], previous: PlanResult | None, options: PlannerOptions,
                   hold: str | None = None) -> PlanResult:
    """One plan, run on a Dask worker (the scenario travels as its JSON).  ``hold``: the name of a
    ``distributed.Event`` the worker waits for before it plans (a test holds a plan on a worker so)."""
    if hold is not None:
        from distributed import Event

        Event(hold).wait()
    return plan(parse_scenario(scenario), previous=previous, options=dataclasses.replace(options, workers=1))


class DaskPlans:
    """A :class:`app.pool.SolvePool` ``plan_fn`` that plans on the Dask cluster at ``address``
    (or on ``client``), and locally once the cluster cannot be reached (it does not reconnect:
    restart the service)."""

    def __init__(self, address: str, client: Any | None = None, connect_timeout_s: float = CONNECT_TIMEOUT_S,
                 hold: str | None = None) -> None:
        self.address = address
        self.hold = hold
        """:func:`plan_on_worker`'s ``hold`` (tests)."""
        self.client: Any | None = client
        self._own = client is None  # a client made here is closed here
        self.error: str | None = None
        self._lock = threading.Lock()
        if client is None:
            try:
                require_extra("dask", "Plans on a Dask cluster (CSPLAN_DASK_SCHEDULER)")
                from distributed import Client

                self.client = Client(address, timeout=connect_timeout_s, set_as_default=False)
            except Exception as err:  # noqa: BLE001 - an unreachable cluster leaves the plans local
                self._lost(None, err)

    @property
    def connected(self) -> bool:
        return self.client is not None

    def threads(self) -> int:
        """The cluster's worker threads (0 without a cluster, or when it does not answer now)."""
        client = self.client
        if client is None:
            return 0
        try:
            return int(sum(client.nthreads().values()))
        except Exception:  # noqa: BLE001 - a health probe must not decide that the cluster is gone
            return 0

    def _lost(self, client: Any | None, err: BaseException) -> None:
        """The cluster behind ``client`` is gone (``None``: it was never reached): plan locally."""
        with self._lock:
            if client is not self.client:
                return  # another thread has noted it already
            self.error = f"{type(err).__name__}: {err}"[:300]
            self.client = None
        log.warning("Dask cluster %s unreachable (%s): plans run in this process", self.address, self.error)
        if client is not None and self._own:
            try:
                client.close(timeout=2)
            except Exception:  # noqa: BLE001, S110 - closing a lost client may fail too
                pass

    def __call__(self, scenario: Scenario, previous: PlanResult | None, options: PlannerOptions) -> PlanResult:
        client = self.client
        if client is not None:
            try:
                fut = client.submit(plan_on_worker, scenario.to_json_dict(), previous, options, self.hold, pure=False)
                # a plan's budget bounds it on a worker: past a margin on it the cluster is taken as gone
                return fut.result(timeout=RESULT_TIMEOUT_FACTOR * options.time_budget_s + RESULT_TIMEOUT_MARGIN_S)  # type: ignore[no-any-return]
            except PlannerError:
                raise  # the input's fault, raised on the worker
            except (OSError, TimeoutError, asyncio.CancelledError, concurrent.futures.CancelledError) as err:
                # the connection is gone (a closed comm is an OSError), or another thread closed it
                self._lost(client, err)
        return plan(scenario, previous=previous, options=options)

    def describe(self) -> str:
        """One line for ``/api/health``."""
        if self.client is not None:
            return f"dask {self.address} ({self.threads()} worker threads)"
        return f"local: the Dask cluster {self.address} is unreachable ({self.error})"

    def close(self) -> None:
        client, self.client = self.client, None
        if client is not None and self._own:
            client.close()
