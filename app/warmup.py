"""``csplan serve`` compiles the built-in scenarios' kernels in the background at start, so that the
first participant's plan is not the one that compiles them; ``/api/health`` says ``warming`` until
they are ready (:func:`warmup_lifespan`, :class:`Warmup`)."""

from __future__ import annotations

import logging
import threading
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import asynccontextmanager
from typing import Any

from planner.model.scenario import Scenario
from planner.runtime.warmup import PlanFn, WarmedScenario, default_scenarios, warm_up

log = logging.getLogger(__name__)


class Warmup:
    """The background warm-up of ``scenarios`` (``(name, scenario)`` pairs) by ``plan_fn``.

    ``state``: ``"warming"`` until every plan has ended, then ``"ready"``; ``"failed"`` where a plan
    raised (the service still serves: the next plan compiles what is missing)."""

    def __init__(self, scenarios: Sequence[tuple[str, Scenario]], plan_fn: PlanFn) -> None:
        self.scenarios = list(scenarios)
        self._plan_fn = plan_fn
        self._lock = threading.Lock()
        self.done: list[WarmedScenario] = []
        self.state = "warming" if self.scenarios else "ready"
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="csplan-warmup", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def _note(self, done: WarmedScenario) -> None:
        with self._lock:
            self.done.append(done)
        log.info("warm-up: %s planned in %.1f s (%s)", done.name, done.seconds, done.status)

    def _run(self) -> None:
        try:
            warm_up(self.scenarios, on_done=self._note, plan_fn=self._plan_fn)
            self.state = "ready"
        except Exception as err:  # noqa: BLE001 - a failed warm-up must not stop the service
            log.warning("warm-up failed: %s: %s", type(err).__name__, err)
            self.error = f"{type(err).__name__}: {err}"
            self.state = "failed"

    def describe(self) -> str:
        """One line for ``/api/health``: ``warming (1 of 3 scenarios ready)``, ``ready`` or why it failed."""
        with self._lock:
            n = len(self.done)
        if self.state == "warming":
            return f"warming ({n} of {len(self.scenarios)} scenarios ready)"
        if self.state == "failed":
            return f"failed after {n} of {len(self.scenarios)} scenarios ({self.error}); plans compile on first use"
        return "ready"


def warmup_lifespan(app: Any, plan_fn: Callable[[Any], PlanFn] | None = None) -> Any:
    """An ``extra_lifespans`` entry for :func:`app.main.create_app`: warms the built-in scenarios
    (``settings.scenarios_dir``) with the solve pool's options in the background, unless
    ``CSPLAN_WARMUP=false``; the :class:`Warmup` lands on ``app.state.warmup``.  ``plan_fn(app)``
    gives the plan to run (tests); by default :func:`planner.plan` with the pool's options."""

    @asynccontextmanager
    async def run() -> AsyncIterator[None]:
        settings = app.state.settings
        if not settings.warmup:
            yield
            return
        if plan_fn is not None:
            fn = plan_fn(app)
        else:
            from planner import plan

            options = app.state.pool.options

            def fn(sc: Scenario) -> Any:
                return plan(sc, options=options)

        warmup = Warmup(default_scenarios(settings.scenarios_dir), fn)
        app.state.warmup = warmup
        warmup.start()
        yield

    return run()
