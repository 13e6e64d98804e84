"""Sweeps started from the designer: one per tab at a time, a few per server, in a background thread.

:class:`SweepRunner` is shared by every tab of a :class:`app.designer.server.DesignerServer`: it
makes the executor of each sweep (default: a :class:`planner.studies.executor.LocalExecutor` of
``workers`` processes, closed when the sweep ends), bounds the cells of one sweep and the sweeps
running at once on the server, and keeps one job per tab (the Sweep panel and the price-of-caution
plot of the Results tab share it).  :class:`InlineExecutor` plans in the calling thread instead
(tests, or a machine where spawning processes costs more than it saves).
The panels that use it are listed by :func:`app.designer.panels.sweep_panels`.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from app.designer.clients import peer_address
from planner import PlannerOptions, Scenario
from planner.studies.executor import CancelToken, LocalExecutor
from planner.studies.sweep import Progress, run_sweep
from planner.studies.sweep_cells import plan_block
from planner.studies.sweep_result import CellRecord, SweepResult
from planner.studies.sweep_spec import Block, SweepSpec


class InlineExecutor:
    """An :class:`planner.studies.executor.Executor` that plans every block in the calling thread."""

    name = "inline"
    workers = 1

    def run(self, scenario: Scenario, spec: SweepSpec, blocks: Sequence[Block], options: PlannerOptions,
            on_cell: Callable[[CellRecord | None], None], cancel: CancelToken) -> None:
        for block in blocks:
            for rec in plan_block(scenario, spec, block, options, worker="inline", cancelled=cancel.is_set):
                on_cell(rec)
            if cancel.is_set():
                return

    def close(self) -> None:
        pass


@dataclass
class SweepJob:
    """One running (or ended) sweep of one tab."""

    scenario: Scenario
    spec: SweepSpec
    owner: str
    """Which panel started it ("sweep", "caution")."""
    token: CancelToken = field(default_factory=CancelToken)
    cells: dict[tuple[int, ...], CellRecord] = field(default_factory=dict)
    progress: Progress | None = None
    result: SweepResult | None = None
    error: str | None = None
    done: threading.Event = field(default_factory=threading.Event)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def snapshot(self) -> SweepResult:
        """The cells finished so far as a (partial) :class:`SweepResult`."""
        with self.lock:
            cells = dict(self.cells)
        return SweepResult(self.scenario, self.spec, cells)

    def cancel(self) -> None:
        self.token.set()

    @property
    def running(self) -> bool:
        return not self.done.is_set()


class SweepBusyError(RuntimeError):
    """This tab already runs a sweep, or the server runs as many as it allows."""


ExecutorFactory = Callable[[], Any]


class SweepRunner:
    """Starts the designer's sweeps (see the module's docstring)."""

    def __init__(self, executor_factory: ExecutorFactory | None = None, *, workers: int = 1,
                 max_cells: int = 81, max_running: int = 2, max_per_address: int = 1,
                 options: PlannerOptions | None = None) -> None:
        self.executor_factory: ExecutorFactory = executor_factory or (lambda: LocalExecutor(workers))
        self.max_cells = max_cells
        self.max_running = max_running
        self.max_per_address = max_per_address
        """Sweeps one machine (the tabs of one address) may run at once: one participant cannot take
        every slot of the server."""
        self.options = options
        self._lock = threading.Lock()
        self._running = 0
        self._by_address: dict[str, int] = {}
        self._jobs: weakref.WeakKeyDictionary[Any, SweepJob] = weakref.WeakKeyDictionary()

    def job(self, tab: Any) -> SweepJob | None:
        """The newest job of ``tab`` (a panel context), running or ended."""
        with self._lock:
            return self._jobs.get(tab)

    def start(self, tab: Any, scenario: Scenario, spec: SweepSpec, owner: str,
              on_cell: Callable[[SweepJob], None], on_end: Callable[[SweepJob], None]) -> SweepJob:
        """Run ``spec`` over ``scenario`` in a thread; ``on_cell`` after each finished cell and
        ``on_end`` once (from that thread).  :class:`SweepBusyError` if the tab, its machine (the
        address of ``tab.client``) or the server is busy."""
        if spec.n_cells > self.max_cells:
            raise SweepBusyError(f"{spec.n_cells} cells: at most {self.max_cells} from the designer "
                                 "(use `csplan sweep` or POST /api/sweeps for bigger grids)")
        with self._lock:
            old = self._jobs.get(tab)
            if old is not None and old.running:
                where = "Sweep tab" if old.owner == "sweep" else "price-of-caution plot (Results tab)"
                raise SweepBusyError(f"this tab already runs a sweep (from the {where}): cancel it or wait")
            address = peer_address(getattr(tab, "client", None))
            if self._by_address.get(address, 0) >= self.max_per_address:
                raise SweepBusyError(f"another tab of this machine runs a sweep already (at most "
                                     f"{self.max_per_address} at once per machine): cancel it or wait")
            if self._running >= self.max_running:
                raise SweepBusyError(f"{self._running} sweeps run on this server already; try again shortly")
            self._running += 1
            self._by_address[address] = self._by_address.get(address, 0) + 1
            job = SweepJob(scenario, spec, owner)
            self._jobs[tab] = job

        def progress(p: Progress, rec: CellRecord | None) -> None:
            with job.lock:
                if rec is not None:
                    job.cells[rec.index] = rec
                job.progress = p
            on_cell(job)

        def run() -> None:
            ex = None
            try:
                ex = self.executor_factory()
                job.result = run_sweep(scenario, spec, ex, self.options, progress=progress, cancel=job.token)
            except Exception as err:  # reported in the panel
                job.error = f"{type(err).__name__}: {err}"
            finally:
                if ex is not None:
                    try:
                        ex.close()
                    except Exception:  # noqa: BLE001 - closing must not hide the sweep's outcome
                        pass
                with self._lock:
                    self._running -= 1
                    left = self._by_address.pop(address) - 1
                    if left > 0:
                        self._by_address[address] = left
                job.done.set()
                on_end(job)

        threading.Thread(target=run, name=f"designer-sweep-{owner}", daemon=True).start()
        return job
