"""Where sweep blocks run: one interface, a local process pool and Dask distributed.

An executor takes the blocks of a sweep (:class:`planner.studies.sweep_spec.Block`: neighbouring cells
in snake order), plans each with :func:`planner.studies.sweep_cells.plan_block` and reports every
finished cell through ``on_cell(record)``; a block whose worker died is retried (``on_cell(None)``
tells of the retry) up to ``max_attempts`` times, and only its cells not reported yet are planned
again.  Cancelling (:class:`CancelToken`) stops the sweep: running local workers are terminated;
Dask tasks stop after their current cell.

* :class:`LocalExecutor`: ``workers`` processes on this machine (default: every core); each keeps
  its compiled problems (``planner.runtime.problem_cache.DEFAULT_CACHE``) between blocks and between sweeps, and
  streams its cells one by one.
* :class:`DaskExecutor`: a ``distributed`` cluster (``tcp://host:8786``, or the
  ``CSPLAN_DASK_SCHEDULER`` variable through :func:`executor_from`); one task per block; the
  workers need csplan installed and compile once (kernels cached on disk, problems kept in the
  worker process).  A worker that dies has its task rescheduled by the Dask scheduler.

No web or database imports here.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import threading
import traceback
import uuid
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection, wait
from typing import Any, Protocol

from planner.model.scenario import Scenario, parse_scenario
from planner.options import PlannerOptions
from planner.studies.sweep_cells import plan_block
from planner.studies.sweep_result import CellRecord
from planner.studies.sweep_spec import Block, SweepSpec

OnCell = Callable[[CellRecord | None], None]
DASK_ENV = "CSPLAN_DASK_SCHEDULER"


class CancelToken:
    """Set once to cancel a sweep; thread-safe (a ``threading.Event`` with a name)."""

    def __init__(self) -> None:
        self._event = threading.Event()

    def set(self) -> None:
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._event.wait(timeout)


class SweepAborted(RuntimeError):
    """A block failed ``max_attempts`` times (its worker died, or planning raised each time)."""


class Executor(Protocol):
    """What :func:`planner.studies.sweep.run_sweep` needs of an executor."""

    name: str
    workers: int

    def run(self, scenario: Scenario, spec: SweepSpec, blocks: Sequence[Block], options: PlannerOptions,
            on_cell: OnCell, cancel: CancelToken) -> None: ...

    def close(self) -> None: ...


# --------------------------------------------------------------------------- local process pool


def _worker_main(conn: Connection) -> None:
    """A local worker: plan blocks sent over ``conn``, one message per finished cell."""
    from planner.runtime import parallel
    from planner.runtime.memory import keep_freed_memory

    parallel.disable()  # the sweep's processes use the cores already
    keep_freed_memory()
    me = f"local:{os.getpid()}"
    jobs: dict[str, tuple[Scenario, SweepSpec]] = {}
    while True:
        try:
            msg = conn.recv()
        except (EOFError, KeyboardInterrupt):
            return
        if msg is None:
            return
        job, scenario_json, spec_json, options, block = msg
        try:
            if job not in jobs:
                jobs.clear()
                jobs[job] = (parse_scenario(scenario_json), SweepSpec.model_validate(spec_json))
            sc, spec = jobs[job]
            for rec in plan_block(sc, spec, block, options, worker=me):
                conn.send(("cell", block.id, rec))
            conn.send(("done", block.id, None))
        except Exception:  # noqa: BLE001 - reported to the parent, which retries the block
            conn.send(("error", block.id, traceback.format_exc()))


@dataclass
class _Worker:
    process: Any
    conn: Connection
    block: Block | None = None
    done: set[tuple[int, ...]] | None = None

    @property
    def pid(self) -> int:
        return int(self.process.pid)


class LocalExecutor:
    """A pool of ``workers`` processes on this machine (started on first use, kept until :meth:`close`)."""

    name = "local"

    def __init__(self, workers: int | None = None, max_attempts: int = 3, start_method: str = "spawn") -> None:
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.max_attempts = max_attempts
        self._ctx: Any = mp.get_context(start_method)
        self._pool: list[_Worker] = []
        self._lock = threading.Lock()  # one sweep at a time
        self.on_assign: Callable[[int, Block], None] | None = None
        """Called with (worker pid, block) when a block is sent to a worker (for tests and logs)."""

    def _spawn(self) -> _Worker:
        parent, child = self._ctx.Pipe(duplex=True)
        p = self._ctx.Process(target=_worker_main, args=(child,), daemon=True, name="csplan-sweep-worker")
        p.start()
        child.close()
        return _Worker(p, parent)

    def pids(self) -> list[int]:
        return [w.pid for w in self._pool if w.process.is_alive()]

    def run(self, scenario: Scenario, spec: SweepSpec, blocks: Sequence[Block], options: PlannerOptions,
            on_cell: OnCell, cancel: CancelToken) -> None:
        with self._lock:
            try:
                self._run(scenario, spec, blocks, options, on_cell, cancel)
            except BaseException:  # a busy worker would send stale cells into the next run
                for w in self._pool:
                    if w.block is not None:
                        w.process.terminate()
                        w.process.join(5)
                self._pool = [w for w in self._pool if w.block is None and w.process.is_alive()]
                raise

    def _run(self, scenario: Scenario, spec: SweepSpec, blocks: Sequence[Block], options: PlannerOptions,
             on_cell: OnCell, cancel: CancelToken) -> None:
        job = uuid.uuid4().hex
        payload = (scenario.to_json_dict(), spec.model_dump(mode="json"), options)
        pending = deque(blocks)
        self._pool = [w for w in self._pool if w.process.is_alive()]
        while len(self._pool) < min(self.workers, max(1, len(pending))):
            self._pool.append(self._spawn())

        while pending or any(w.block is not None for w in self._pool):
            if cancel.is_set():
                busy = [w for w in self._pool if w.block is not None]
                for w in busy:
                    w.process.terminate()
                for w in busy:
                    w.process.join(5)
                    w.conn.close()
                self._pool = [w for w in self._pool if w.block is None and w.process.is_alive()]
                return
            for w in list(self._pool):
                if w.block is None and not w.process.is_alive():  # died idle: replace it
                    self._pool.remove(w)
                    self._pool.append(self._spawn())
            for w in self._pool:
                if w.block is None and pending:
                    b = pending.popleft()
                    w.block, w.done = b, set()
                    w.conn.send((job, *payload, b))
                    if self.on_assign is not None:
                        self.on_assign(w.pid, b)
            busy = [w for w in self._pool if w.block is not None]
            ready = wait([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout=0.25)
            for w in busy:
                dead = w.process.sentinel in ready
                failed = ""
                if w.conn in ready or dead:
                    try:
                        while w.block is not None and w.conn.poll():
                            kind, _, body = w.conn.recv()
                            if kind == "cell":
                                assert w.done is not None
                                w.done.add(body.index)
                                on_cell(body)
                            elif kind == "done":
                                w.block, w.done = None, None
                            else:
                                failed = f"planning raised in worker {w.pid}:\n{body}"
                                break
                    except (EOFError, OSError):
                        dead = True
                if (dead or failed) and w.block is not None:
                    block, done = w.block, w.done or set()
                    w.block, w.done = None, None
                    rest = tuple(c for c in block.cells if c not in done)
                    if rest:
                        if block.attempt >= self.max_attempts:
                            raise SweepAborted(f"block {block.id} failed {block.attempt} times: "
                                               f"{failed or f'its worker died (exit code {w.process.exitcode})'}")
                        pending.appendleft(replace(block, cells=rest, attempt=block.attempt + 1))
                        on_cell(None)
                if dead:
                    w.process.join(5)
                    w.conn.close()
                    self._pool.remove(w)
                    if pending:
                        self._pool.append(self._spawn())

    def close(self) -> None:
        for w in self._pool:
            with contextlib.suppress(OSError, BrokenPipeError):
                w.conn.send(None)
        for w in self._pool:
            w.process.join(5)
            if w.process.is_alive():
                w.process.terminate()
                w.process.join(5)
            w.conn.close()
        self._pool = []

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- Dask distributed


def _dask_block(scenario_json: dict[str, Any], spec_json: dict[str, Any], options: PlannerOptions,
                block: Block, cancel_name: str) -> list[CellRecord]:
    """A Dask task: plan one block on a worker (its process keeps the compiled problems)."""
    from distributed import Event, get_worker

    from planner.runtime import parallel
    from planner.runtime.memory import keep_freed_memory

    parallel.disable()  # the cluster's workers are the sweep's parallelism
    keep_freed_memory()  # (once per worker process)
    me = get_worker().address
    event = Event(cancel_name)
    sc, spec = parse_scenario(scenario_json), SweepSpec.model_validate(spec_json)
    return list(plan_block(sc, spec, block, options, worker=me, cancelled=event.is_set))


class DaskExecutor:
    """Blocks as tasks on a Dask distributed cluster.

    ``address``: the scheduler (``tcp://host:8786``); or pass a ``distributed.Client``.  The
    scheduler reschedules the task of a worker that dies (up to its ``allowed-failures``); a task
    that still fails is resubmitted here up to ``max_attempts`` times.
    """

    name = "dask"

    def __init__(self, address: str | None = None, client: Any | None = None, max_attempts: int = 3,
                 timeout_s: float = 30.0) -> None:
        from distributed import Client

        if client is None and not address:
            raise ValueError("DaskExecutor needs a scheduler address (tcp://host:8786) or a client")
        self._own = client is None
        self.client = client if client is not None else Client(address, timeout=timeout_s)
        self.max_attempts = max_attempts
        threads = self.client.nthreads()
        self.workers = max(1, sum(threads.values()))
        self.address = self.client.scheduler.address

    def run(self, scenario: Scenario, spec: SweepSpec, blocks: Sequence[Block], options: PlannerOptions,
            on_cell: OnCell, cancel: CancelToken) -> None:
        from distributed import Event

        job = uuid.uuid4().hex[:12]
        cancel_name = f"csplan-sweep-cancel-{job}"
        event = Event(cancel_name, client=self.client)
        sj, pj = scenario.to_json_dict(), spec.model_dump(mode="json")
        # the inputs travel inside each task (a few kB): scattered data would live on one worker only,
        # and a worker that dies would take it along, cancelling every block that needs it
        done_q: queue.Queue[Any] = queue.Queue()
        live: dict[str, tuple[Any, Block]] = {}

        def submit(b: Block) -> None:
            key = f"csplan-sweep-{job}-{b.id}-{b.attempt}"
            fut = self.client.submit(_dask_block, sj, pj, options, b, cancel_name, key=key, pure=False)
            live[key] = (fut, b)
            fut.add_done_callback(lambda f: done_q.put(f.key))

        for b in blocks:
            submit(b)
        try:
            while live:
                if cancel.is_set():
                    event.set()
                    self.client.cancel([f for f, _ in live.values()])
                    return
                try:
                    key = done_q.get(timeout=0.25)
                except queue.Empty:
                    continue
                if key not in live:
                    continue
                fut, b = live.pop(key)
                if fut.status == "finished":
                    for rec in fut.result():
                        on_cell(rec)
                    continue
                if cancel.is_set():
                    continue
                err = fut.exception() if fut.status == "error" else f"task {fut.status}"
                if b.attempt >= self.max_attempts:
                    raise SweepAborted(f"block {b.id} failed {b.attempt} times on the cluster: {err!r}")
                on_cell(None)
                submit(replace(b, attempt=b.attempt + 1))
        finally:
            if live:
                self.client.cancel([f for f, _ in live.values()])

    def close(self) -> None:
        if self._own:
            self.client.close()


def executor_from(scheduler: str | None = None, workers: int | None = None) -> LocalExecutor | DaskExecutor:
    """Dask when ``scheduler`` (or ``CSPLAN_DASK_SCHEDULER``) names one, else a local process pool."""
    address = scheduler or os.environ.get(DASK_ENV) or None
    if address:
        return DaskExecutor(address)
    return LocalExecutor(workers)
