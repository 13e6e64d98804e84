"""Plans on a Dask cluster: with ``CSPLAN_DASK_SCHEDULER`` set, the solve pool's plans (the REST
plans, the designer's, a room's submissions) run on the cluster's workers instead of in this process.

:class:`DaskPlans` is the pool's ``plan_fn``: the pool keeps its queue limit, its coalescing and its
cache, and each of its threads waits for one plan on the cluster.  A worker process keeps its
compiled problems, kernels and stage caches from plan to plan (the planner's module-level caches),
and plans with one process (``workers=1``: a Dask worker does not start the planner's helper
processes), which gives the same answer bit for bit (``PlannerOptions.workers``).  A worker that
dies mid-plan has its task rescheduled on another by the scheduler.  A cluster that cannot be
reached at start, or that is lost later, leaves the plans to this process, and ``/api/health``
says so (:meth:`DaskPlans.describe`).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from typing import Any

from planner import PlannerOptions, PlanResult, Scenario, parse_scenario, plan
from planner.errors import PlannerError, require_extra

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 5.0
"""How long the service waits for the scheduler at start before it plans locally."""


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
    (or on ``client``), and locally while the cluster cannot be reached."""

    def __init__(self, address: str, client: Any | None = None, connect_timeout_s: float = CONNECT_TIMEOUT_S,
                 hold: str | None = None) -> None:
        self.address = address
        self.hold = hold
        """:func:`plan_on_worker`'s ``hold`` (tests)."""
        self.client: Any | None = client
        self.error: str | None = None
        self._lock = threading.Lock()
        if client is None:
            try:
                require_extra("dask", "Plans on a Dask cluster (CSPLAN_DASK_SCHEDULER)")
                from distributed import Client

                self.client = Client(address, timeout=connect_timeout_s)
            except Exception as err:  # noqa: BLE001 - an unreachable cluster leaves the plans local
                self._lost(err)

    @property
    def connected(self) -> bool:
        return self.client is not None

    def threads(self) -> int:
        """The cluster's worker threads (0 without a cluster): plans it can run at once."""
        if self.client is None:
            return 0
        try:
            return int(sum(self.client.nthreads().values()))
        except Exception as err:  # noqa: BLE001
            self._lost(err)
            return 0

    def _lost(self, err: BaseException) -> None:
        with self._lock:
            self.error = f"{type(err).__name__}: {err}"[:300]
            client, self.client = self.client, None
        log.warning("Dask cluster %s unreachable (%s): plans run in this process", self.address, self.error)
        if client is not None:
            try:
                client.close(timeout=2)
            except Exception:  # noqa: BLE001, S110 - closing a lost client may fail too
                pass

    def __call__(self, scenario: Scenario, previous: PlanResult | None, options: PlannerOptions) -> PlanResult:
        client = self.client
        if client is not None:
            try:
                fut = client.submit(plan_on_worker, scenario.to_json_dict(), previous, options, self.hold, pure=False)
                return fut.result()  # type: ignore[no-any-return]
            except PlannerError:
                raise  # the input's fault, raised on the worker
            except (OSError, TimeoutError) as err:  # the cluster is gone: this plan and the next run here
                self._lost(err)
            except Exception as err:
                from distributed.comm.core import CommClosedError

                if not isinstance(err, CommClosedError):
                    raise
                self._lost(err)
        return plan(scenario, previous=previous, options=options)

    def describe(self) -> str:
        """One line for ``/api/health``."""
        if self.client is not None:
            return f"dask {self.address} ({self.threads()} worker threads)"
        return f"local: the Dask cluster {self.address} is unreachable ({self.error})"

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
