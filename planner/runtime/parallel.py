"""A pool of helper processes that run named tasks: the plan's second core for the stage SQP.

The stage SQP (:mod:`planner.solvers.stage_sqp`) spends about half of an iteration in Python and numpy
glue that holds the GIL (its compiled kernels and DAQP release it), so two threads solve two starts
no faster than one; helper processes do.

A :class:`HelperPool` keeps up to ``size`` helper processes, started in the background on first
use and kept for the life of the process (each builds its problems once, as the main process
does).  A caller lends the idle ones for one batch of tasks (:meth:`HelperPool.map`) or one task
ahead of time (:meth:`HelperPool.submit`); the caller's own thread works too, so a caller that
finds no idle helper (another has them, or they are still starting) runs as it would alone.
Nothing waits for a helper to start.

The pool knows no planner: its user hands it a task table (names to functions ``fn(run, item)``)
and a problem (anything picklable with a ``token``, :class:`Problem`).  A helper runs the pool's
``entry`` module, which serves the same table (:func:`serve`) on its copy of the problem, rebuilt
once per token; for the planner that is :mod:`planner.runtime._helper` with the table of
:mod:`planner.runtime.tasks` (``time.perf_counter`` is the system's monotonic clock, one for every
process, so a plan's deadline holds in its helpers).  Results come back in item order, so a
caller does not depend on which process ran what.  A helper that raises or dies costs nothing but
time: its item is run again in the calling thread (where the error, if it is one, surfaces), and
the helper is replaced.

Helpers are plain ``python -m ENTRY FD`` subprocesses talking over a socket pair with
:class:`multiprocessing.connection.Connection` (pickles): unlike ``multiprocessing``'s ``spawn``
they do not import the parent's ``__main__`` (a script without a ``__main__`` guard, a test
runner), and unlike ``fork`` they do not copy a parent's threads and locks (the web service runs
several).

No web or database imports here, and nothing of the planner.
"""

from __future__ import annotations

import atexit
import contextlib
import itertools
import os
import pickle
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any, Protocol

TaskFn = Callable[[Any, Any], Any]
"""A task, ``fn(run, item)``: ``run`` is the caller's problem (in a helper: the one it rebuilt)."""
ProgressFn = Callable[[str], None]


class Problem(Protocol):
    """What a helper is sent with its first task on a problem (picklable): it rebuilds its own copy
    from it, once per ``token`` (:func:`serve`)."""

    @property
    def token(self) -> int: ...


_tokens = itertools.count(1)


def new_token() -> int:
    """A token unique in this process, naming one plan's problem for the helpers."""
    return next(_tokens)


@dataclass(eq=False)
class _Helper:
    process: subprocess.Popen[bytes]
    conn: Connection
    sentinel: _PidSentinel
    ready: bool = False
    busy: bool = False  # lent to a plan
    job: int | None = None  # the outstanding job's id (its answer not read yet)
    answer: tuple[str, Any] | None = None
    run_token: int | None = None  # the last problem sent to it
    broken: bool = False
    kinds: set[Hashable] = field(default_factory=set)  # the kinds of problem it has built (prepare)

    @property
    def pid(self) -> int:
        return int(self.process.pid)

    def alive(self) -> bool:
        return not self.broken and self.process.poll() is None

    def send(self, job: int, spec: Problem, task: str, item: Any) -> bool:
        """Give the helper ``task`` on ``item`` (with the problem where it does not have it); False
        (and the job's answer an error) where the helper is gone."""
        payload = spec if spec.token != self.run_token else None
        self.job = job
        self.answer = None
        try:
            self.conn.send((job, payload, spec.token, task, item))
        except (OSError, ValueError):  # (a closed socket; ValueError: a closed Connection)
            self.broken = True
            self.answer = ("error", "the helper process is gone")
            return False
        self.run_token = spec.token
        return True

    def collect(self, timeout: float | None) -> bool:
        """Read the outstanding job's answer if it comes within ``timeout`` (None: wait); True when
        it is in (or the helper broke: then ``answer`` is an error)."""
        while self.job is not None and self.answer is None:
            if self.broken:
                self.answer = ("error", "the helper process is gone")
                return True
            try:
                got = wait([self.conn, self.sentinel.fileno()], timeout)
                if not got:
                    return False
                if self.conn not in got and not self.conn.poll():
                    raise EOFError  # the process ended and left no answer
                job, kind, body = self.conn.recv()
            except (EOFError, OSError, pickle.UnpicklingError):
                self.broken = True
                self.answer = ("error", "the helper process ended")
                return True
            if job == self.job:  # (an answer of an abandoned job is dropped; "ready", job 0, came before lending)
                self.answer = (kind, body)
        return True


class _PidSentinel:
    """A pidfd (Linux >= 5.3) of a subprocess, readable once it has ended; without pidfd support a
    never-ready pipe (a dead helper is then noticed by its closed connection)."""

    def __init__(self, process: subprocess.Popen[bytes]) -> None:
        self._fd = -1
        with contextlib.suppress(AttributeError, OSError):
            self._fd = os.pidfd_open(process.pid)
        if self._fd < 0:
            r, w = os.pipe()
            self._keep = w
            self._fd = r

    def fileno(self) -> int:
        return self._fd

    def __del__(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self._fd)
            if hasattr(self, "_keep"):
                os.close(self._keep)


@dataclass
class HelperPool:
    """Up to ``size`` helper processes, each running ``python -m entry FD`` (see the module docstring)."""

    size: int = 1
    entry: str = "planner.runtime._helper"
    """The module a helper runs: it serves (:func:`serve`) the task table the pool's users hand it."""
    helpers: list[_Helper] = field(default_factory=list)
    enabled: bool = True
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _jobs: itertools.count[int] = field(default_factory=lambda: itertools.count(1))
    on_job: Callable[[int, str], None] | None = None
    """Called with (helper pid, task) when a helper gets a job (for tests and logs)."""

    # ------------------------------------------------------------------ helpers
    def _spawn(self) -> _Helper:
        parent, child = socket.socketpair()
        env = dict(os.environ)
        env.setdefault("OMP_NUM_THREADS", "1")
        # the folder that holds this package, wherever it was imported from (a checkout on sys.path)
        here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = os.pathsep.join([here, *filter(None, [env.get("PYTHONPATH")])])
        proc = subprocess.Popen([sys.executable, "-m", self.entry, str(child.fileno())],
                                pass_fds=(child.fileno(),), env=env, stdin=subprocess.DEVNULL,
                                close_fds=True)
        child.close()
        conn = Connection(parent.detach())
        return _Helper(proc, conn, _PidSentinel(proc))

    def _fill(self) -> None:
        """Replace the helpers that died (and are not lent) and start missing ones (lock held)."""
        for h in [h for h in self.helpers if not h.alive() and not h.busy]:
            self._close(h)
            self.helpers.remove(h)
        while len(self.helpers) < self.size:
            try:
                self.helpers.append(self._spawn())
            except OSError:
                break

    def _poll_ready(self, h: _Helper) -> None:
        while not h.ready and not h.broken:
            try:
                if not h.conn.poll(0):
                    return
                _, kind, _ = h.conn.recv()
            except (EOFError, OSError):
                h.broken = True
                return
            h.ready = kind == "ready"

    def lend(self, wanted: int) -> list[_Helper]:
        """Up to ``wanted`` idle, started helpers for the caller alone (give them back with
        :meth:`give_back`); starts missing helpers in the background (they are lent once started)."""
        if wanted <= 0 or not self.enabled:
            return []
        out: list[_Helper] = []
        with self._lock:
            self._fill()
            for h in self.helpers:
                if len(out) >= wanted:
                    break
                if h.busy or not h.alive():
                    continue
                self._poll_ready(h)
                if h.job is not None:
                    h.collect(0.0)  # a job abandoned by an earlier plan: busy until its answer is in
                    if h.answer is None:
                        continue
                    if h.answer[0] != "ok":  # (it may have failed to build the problem: send it again)
                        h.run_token = None
                        h.kinds.clear()
                    h.job, h.answer = None, None
                if h.ready:
                    h.busy = True
                    out.append(h)
        return out

    def give_back(self, helpers: Sequence[_Helper]) -> None:
        with self._lock:
            for h in helpers:
                h.busy = False
                if h.answer is not None:
                    h.job, h.answer = None, None

    def start(self, wait_s: float = 0.0) -> bool:
        """Start the helpers now; with ``wait_s``, wait up to that long until all are ready (True
        when they are).  A plan never waits for them; benchmarks and tests may."""
        with self._lock:
            self._fill()
        end = time.monotonic() + wait_s
        while True:
            with self._lock:
                for h in self.helpers:
                    if not h.busy:
                        self._poll_ready(h)
                if all(h.ready and h.alive() for h in self.helpers):
                    return True
                waiting = [h.conn for h in self.helpers if not h.ready and not h.busy and h.alive()]
            left = end - time.monotonic()
            if left <= 0 or not waiting:
                return False
            wait(waiting, left)  # until a helper says it is ready (or ends)

    def _close(self, h: _Helper) -> None:
        with contextlib.suppress(OSError):
            h.conn.close()
        if h.process.poll() is None:
            h.process.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                h.process.wait(2)
            if h.process.poll() is None:
                h.process.kill()

    def close(self) -> None:
        """Stop every helper (a later use starts new ones)."""
        with self._lock:
            for h in self.helpers:
                self._close(h)
            self.helpers.clear()

    def pids(self) -> list[int]:
        with self._lock:
            return [h.pid for h in self.helpers if h.alive()]

    # ------------------------------------------------------------------ work
    def prepare(self, spec: Problem, task: str, kind: Hashable, wanted: int) -> int:
        """Have up to ``wanted`` idle helpers that have built no problem of ``kind`` yet build ``spec``
        now, with the task ``task`` (which should do nothing), and return how many were sent it.

        A helper's first problem of a kind loads what that kind needs (for the planner: the
        problem's compiled functions, 0.1–0.2 s); sent with a plan's first task, it would hold up
        that plan.  Nothing waits for it here: the helper is busy until its answer is in, as with
        an abandoned job (:meth:`lend`), and its later problems of the kind build in milliseconds."""
        helpers = self.lend(wanted)
        sent = 0
        for h in helpers:
            if kind not in h.kinds and h.send(next(self._jobs), spec, task, None):
                h.kinds.add(kind)
                sent += 1
                if self.on_job is not None:
                    self.on_job(h.pid, task)
        self.give_back(helpers)
        return sent

    def map(self, tasks: Mapping[str, TaskFn], task: str, spec: Problem, run: Any, items: Sequence[Any],
            workers: int, progress: ProgressFn | None = None, label: str = "",
            stop: Callable[[Any], bool] | None = None) -> list[Any]:
        """``[tasks[task](run, x) for x in items]``, with up to ``workers - 1`` helpers beside the
        calling thread; ``tasks`` is the table the helpers serve, ``spec`` what they rebuild ``run`` from.

        The calling thread runs items from the front of the list; a feeder thread per helper
        (waiting, it does not hold the GIL) sends it the next item from the back as soon as it has
        answered, so a helper never waits for the calling thread to finish its own item.

        ``stop``: a test of a result after which later items are not needed.  The answer is then the
        results up to and including the first item (in item order) whose result passes it, as in
        order on one thread: items after the first passing one found so far are not started, and
        results after the first passing item are dropped (:class:`_Prefix`)."""
        fn = tasks[task]
        out: list[Any] = [None] * len(items)
        helpers = self.lend(min(workers - 1, len(items) - 1))
        pending = deque(range(len(items)))
        lock = threading.Lock()
        redo: list[int] = []
        done = [0]
        prefix = _Prefix(len(items), stop)

        def feed(h: _Helper) -> None:
            while h.alive():
                with lock:
                    if not pending:
                        return
                    i = pending.pop()  # helpers from the back, the calling thread from the front
                if h.send(next(self._jobs), spec, task, items[i]):
                    if self.on_job is not None:
                        self.on_job(h.pid, task)
                    if not prefix.wait(h, i, lock):
                        return  # not needed after all: the helper is busy until its answer is in (lend)
                kind, body = h.answer if h.answer is not None else ("error", "no answer")
                h.job, h.answer = None, None
                with lock:
                    if kind == "ok":
                        out[i] = body
                        done[0] += 1
                        prefix.record(i, body, pending)
                    else:
                        h.run_token = None  # (it may have failed to build the problem: send it again)
                        redo.append(i)

        def report() -> None:
            if progress:
                progress(label.format(done[0], len(items)))

        feeders = [threading.Thread(target=feed, args=(h,), daemon=True, name="csplan-helper-feed") for h in helpers]
        try:
            for t in feeders:
                t.start()
            while True:
                with lock:
                    if not pending:
                        break
                    i = pending.popleft()
                out[i] = fn(run, items[i])
                with lock:
                    done[0] += 1
                    prefix.record(i, out[i], pending)
                report()
            for t in feeders:
                t.join()
            for i in sorted(redo):  # a helper's error: solved again here, where it surfaces if it is one
                if i < prefix.end:
                    out[i] = fn(run, items[i])
                    prefix.record(i, out[i], pending)
                    done[0] += 1
                    report()
        finally:
            with lock:
                pending.clear()  # (an exception here: the feeders stop after their current item)
            for t in feeders:
                t.join()
            self.give_back(helpers)
        return out[: prefix.end]

    def submit(self, tasks: Mapping[str, TaskFn], task: str, spec: Problem, run: Any, item: Any) -> Ahead | None:
        """``tasks[task](run, item)`` started on an idle helper now, to be taken later
        (:meth:`Ahead.result`); ``None`` when no helper is idle (the caller then runs it itself when
        it gets there)."""
        got = self.lend(1)
        if not got:
            return None
        h = got[0]
        if not h.send(next(self._jobs), spec, task, item):
            self.give_back(got)
            return None
        if self.on_job is not None:
            self.on_job(h.pid, task)
        return Ahead(self, h, tasks[task], run, item)


STOP_POLL_S = 0.05
"""How often a helper's feeder, waiting for an answer of a map with a ``stop`` test, looks whether
the item is still needed [s]."""


class _Prefix:
    """The items a :meth:`HelperPool.map` with a ``stop`` test still needs: ``end`` is one past the
    first item (in item order) found so far whose result passes ``stop``, or all of them."""

    def __init__(self, n: int, stop: Callable[[Any], bool] | None) -> None:
        self.end = n
        self.stop = stop

    def wait(self, h: _Helper, i: int, lock: threading.Lock) -> bool:
        """Wait for helper ``h``'s answer on item ``i``; False, without it, once the item is no longer
        needed (past :attr:`end`)."""
        if self.stop is None:
            return h.collect(None)
        while not h.collect(STOP_POLL_S):
            with lock:
                if i >= self.end:
                    return False
        return True

    def record(self, i: int, result: Any, pending: deque[int]) -> None:
        """Item ``i``'s ``result``: where it passes ``stop``, the pending items after it are dropped
        (the caller holds the map's lock)."""
        if self.stop is None or i >= self.end or not self.stop(result):
            return
        self.end = i + 1
        kept = [j for j in pending if j < self.end]
        pending.clear()
        pending.extend(kept)


@dataclass(eq=False)
class Ahead:
    """A task started ahead of time on a helper (:meth:`HelperPool.submit`)."""

    pool: HelperPool
    helper: _Helper
    fn: TaskFn
    run: Any
    item: Any
    _value: Any = None
    _done: bool = False

    def result(self) -> Any:
        """The answer (waits for it); run in the calling thread where the helper failed."""
        if not self._done:
            h = self.helper
            h.collect(None)
            kind, body = h.answer if h.answer is not None else ("error", "no answer")
            if kind != "ok":
                h.run_token = None  # (it may have failed to build the problem: send it again)
            self.pool.give_back([h])
            self._value = body if kind == "ok" else self.fn(self.run, self.item)
            self._done = True
        return self._value

    def drop(self) -> None:
        """Not needed after all: the helper goes back to the pool (busy until its answer is in)."""
        if not self._done:
            self._done = True
            self.pool.give_back([self.helper])


def _default_size() -> int:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(0, min(8, cores - 1))


DEFAULT_POOL = HelperPool(size=max(1, _default_size()), enabled=_default_size() > 0)
"""The helpers of this process (one less than its cores, at least one; off on a single core)."""


def disable() -> None:
    """No helpers in this process (a sweep worker: the sweep's processes already use every core)."""
    DEFAULT_POOL.enabled = False
    DEFAULT_POOL.close()


atexit.register(DEFAULT_POOL.close)


# --------------------------------------------------------------------------- the helper's side


def serve(fd: int, tasks: Mapping[str, TaskFn], build: Callable[[Any], Any]) -> None:
    """A helper's loop on the connection ``fd``: rebuild the problem (``build(spec)``) when a new
    one comes, run each task of ``tasks`` on it, answer; until the connection closes."""
    conn = Connection(fd)
    conn.send((0, "ready", None))
    runs: dict[int, Any] = {}
    while True:
        try:
            job, spec, token, task, item = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            return
        try:
            if spec is not None:
                runs.clear()
                runs[spec.token] = build(spec)
            answer = tasks[task](runs[token], item)
            conn.send((job, "ok", answer))
        except Exception:  # noqa: BLE001 - the caller runs the item again itself
            conn.send((job, "error", traceback.format_exc()))
