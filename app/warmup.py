"""``csplan serve`` compiles the built-in scenarios' kernels in the background at start, so that the
first participant's plan is not the one that compiles them; ``/api/health`` says ``warming`` until
they are ready (:func:`warmup_lifespan`, :class:`Warmup`)."""

from __future__ import annotations

import logging
import threading
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from planner.model.scenario import Scenario, load_scenario
from planner.runtime.warmup import PlanFn, WarmedScenario, warm_up

log = logging.getLogger(__name__)


class Warmup:
    """The background warm-up of the scenario files in ``folder`` by ``plan_fn``.

    ``state``: ``"warming"`` until every plan has ended, then ``"ready"``; ``"failed"`` where a plan
    raised or a file did not load (the service still serves: the next plan compiles what is
    missing).  :meth:`stop` ends it after the plan that runs."""

    def __init__(self, folder: Path, plan_fn: PlanFn) -> None:
        self.folder = folder
        self._plan_fn = plan_fn
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.files = sorted(Path(folder).glob("*.json"))
        self.done: list[WarmedScenario] = []
        self.state = "warming" if self.files else "ready"
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="csplan-warmup", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the warm-up to end; whether it has."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def stop(self, timeout: float | None = None) -> None:
        """No further plans; wait up to ``timeout`` for the one that runs."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _scenarios(self) -> Iterator[tuple[str, Scenario]]:
        for path in self.files:
            if self._stop.is_set():
                return
            yield path.stem, load_scenario(path)

    def _note(self, done: WarmedScenario) -> None:
        with self._lock:
            self.done.append(done)
        log.info("warm-up: %s planned in %.1f s (%s)", done.name, done.seconds, done.status)

    def _run(self) -> None:
        try:
            warm_up(self._scenarios(), on_done=self._note, plan_fn=self._plan_fn)
            self.state = "ready"
        except Exception as err:  # noqa: BLE001 - a failed warm-up must not stop the service
            log.warning("warm-up failed: %s: %s", type(err).__name__, err)
            self.error = f"{type(err).__name__}: {err}"[:300]
            self.state = "failed"

    def describe(self) -> str:
        """One line for ``/api/health``: ``warming (1 of 3 scenarios ready)``, ``ready`` or why it failed."""
        with self._lock:
            n = len(self.done)
        if self.state == "warming":
            return f"warming ({n} of {len(self.files)} scenarios ready)"
        if self.state == "failed":
            return f"failed after {n} of {len(self.files)} scenarios ({self.error}); plans compile on first use"
        return "ready"


STOP_WAIT_S = 30.0
"""At shut-down the service waits this long for a warm-up plan that runs (then leaves it: a daemon thread)."""


def warmup_lifespan(app: Any, plan_fn: Callable[[Any], PlanFn] | None = None) -> Any:
    """An ``extra_lifespans`` entry for :func:`app.main.create_app`: warms the built-in scenarios
    (``settings.scenarios_dir``) through the solve pool's ``plan_fn`` (so on the Dask workers where
    plans go there) with the pool's options, in the background, unless ``CSPLAN_WARMUP=false``; the
    :class:`Warmup` lands on ``app.state.warmup`` and is stopped at shut-down.  ``plan_fn(app)``
    gives the plan to run instead (tests)."""

    @asynccontextmanager
    async def run() -> AsyncIterator[None]:
        settings = app.state.settings
        if not settings.warmup:
            yield
            return
        if plan_fn is not None:
            fn = plan_fn(app)
        else:
            pool = app.state.pool

            def fn(sc: Scenario) -> Any:
                return pool.plan_fn(sc, None, pool.options)

        warmup = Warmup(Path(settings.scenarios_dir), fn)
        app.state.warmup = warmup
        warmup.start()
        try:
            yield
        finally:
            warmup.stop(STOP_WAIT_S)

    return run()
