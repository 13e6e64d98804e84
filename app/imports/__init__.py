"""CommonRoad imports away from the service: each file is read in a worker process
(:mod:`app.imports.worker`) with a memory cap and a wall-time cap, at most ``workers`` at once.

An upload is untrusted XML.  Read in the service's process, one hostile file could take its
memory or its cores from every plan; read in a worker, the worst it does is end that worker.  The
workers are long-lived (each starts once, in the background, with commonroad-io imported), so an
import costs the service a socket round trip and a validation of the scenario it gets back as JSON.

Rules (:class:`ImportLimits`, from the ``CSPLAN_IMPORT_*`` settings):

* at most ``workers`` files are read at once; up to ``queue_limit`` more wait for a worker; past
  that :class:`ImportsBusy` (503 with Retry-After);
* a worker may use ``memory_mb`` beyond its start-up footprint (``RLIMIT_AS``) and ``time_s`` per
  file; a file that needs more is a :class:`planner.ScenarioError` naming it (422), and the worker
  is replaced;
* a worker that ends without answering is replaced; the file is a ScenarioError saying so.

The process-wide :data:`IMPORTS` serves the REST import and the designer's alike; the service's
lifespan configures it from the settings and starts its workers.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import logging
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from planner import ScenarioError

log = logging.getLogger(__name__)
STARTUP_S = 60.0
"""How long a worker may take to start (import commonroad-io): not counted in an import's time."""
MAX_ANSWER_BYTES = 256 * 1024 * 1024
"""The largest answer read from a worker (a scenario's JSON is a few MB at most)."""


@dataclass(frozen=True)
class ImportLimits:
    """How imports run (see the module docstring)."""

    workers: int = 1
    queue_limit: int = 4
    memory_mb: int = 256
    time_s: float = 30.0
    retry_after_s: int = 2


def limits_from_settings(settings: Any) -> ImportLimits:
    """The :class:`ImportLimits` of :class:`app.settings.Settings`."""
    return ImportLimits(workers=settings.import_workers, queue_limit=settings.import_queue_limit,
                        memory_mb=settings.import_memory_mb, time_s=settings.import_time_s,
                        retry_after_s=settings.retry_after_s)


class ImportsBusy(RuntimeError):
    """No worker can take the file now: ``limit`` imports are admitted already, or none could
    start; retry after ``retry_after_s``."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        self.retry_after_s = retry_after_s
        super().__init__(message)


class _Worker:
    """One ``python -m app.imports.worker`` process and its socket."""

    def __init__(self, memory_mb: int, time_s: float) -> None:
        parent, child = socket.socketpair()
        seconds = int(time_s)
        parent.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO,  # a worker that stops reading: no hang
                          struct.pack("ll", seconds, int((time_s - seconds) * 1e6)))
        env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        here = str(Path(__file__).resolve().parents[2])  # the checkout that holds app/
        env["PYTHONPATH"] = os.pathsep.join([here, *filter(None, [env.get("PYTHONPATH")])])
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.imports.worker", str(child.fileno()), str(memory_mb)],
            pass_fds=(child.fileno(),), env=env, stdin=subprocess.DEVNULL, close_fds=True)
        child.close()
        self.conn = Connection(parent.detach())
        self.ready = False

    def wait_ready(self) -> bool:
        """Whether the worker started (it says so once, after its warm-up)."""
        if not self.ready:
            try:
                self.ready = self.conn.poll(STARTUP_S) and json.loads(self.conn.recv_bytes(1024)).get("ready") is True
            except (EOFError, OSError, ValueError):
                self.ready = False
        return self.ready

    def ask(self, head: dict[str, Any], data: bytes, time_s: float) -> dict[str, Any]:
        """The worker's answer to one file; ``{"timeout": True}`` when none came within ``time_s``,
        ``{"ended": how}`` when the worker ended (or answered what is not an answer)."""
        try:
            self.conn.send_bytes(json.dumps(head).encode())
            self.conn.send_bytes(data)
            if not self.conn.poll(time_s):
                return {"timeout": True}
            reply = json.loads(self.conn.recv_bytes(MAX_ANSWER_BYTES))
            if isinstance(reply, dict):
                return reply
        except BlockingIOError:  # it took no more of the file within time_s
            return {"timeout": True}
        except (EOFError, OSError, ValueError):
            pass
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(1)  # (it is ending: its socket closed)
        return {"ended": self.how_it_ended() or "no readable answer"}

    def how_it_ended(self) -> str:
        """How the process ended ("killed by SIGKILL", "exit status 1"), or "" while it runs."""
        code = self.process.poll()
        if code is None:
            return ""
        if code < 0:
            with contextlib.suppress(ValueError):
                return f"killed by {signal.Signals(-code).name}"
        return f"exit status {code}"

    def stop(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()
        if self.process.poll() is None:
            self.process.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(5)


class ImportWorkers:
    """CommonRoad files read in worker processes under :class:`ImportLimits` (see the module docstring)."""

    def __init__(self, limits: ImportLimits | None = None) -> None:
        self.limits = limits or ImportLimits()
        self._cond = threading.Condition()
        self._idle: list[_Worker] = []
        self._busy: list[_Worker] = []
        self._admitted = 0  # running + waiting
        self._running = 0
        self._generation = 0  # a worker of an older one is stopped when it comes back

    def configure(self, limits: ImportLimits) -> None:
        """Use ``limits`` from now on (idle workers started under other limits are stopped)."""
        with self._cond:
            changed = limits != self.limits
            self.limits = limits
            self._cond.notify_all()
        if changed:
            self.close()

    def start(self) -> None:
        """Start the missing workers now, in the background (nothing waits for them)."""
        with self._cond:
            while len(self._idle) + self._running < self.limits.workers:
                self._idle.append(_Worker(self.limits.memory_mb, self.limits.time_s))

    def close(self) -> None:
        """Stop the idle workers; a running import's worker stops when it is done (later imports start new ones)."""
        with self._cond:
            self._generation += 1
            idle, self._idle = self._idle, []
        for w in idle:
            w.stop()

    def pids(self) -> list[int]:
        """The process ids of the workers, idle and reading a file."""
        with self._cond:
            return [w.process.pid for w in self._idle + self._busy]

    def stats(self) -> dict[str, int]:
        with self._cond:
            return {"workers": self.limits.workers, "running": self._running,
                    "waiting": self._admitted - self._running, "idle": len(self._idle)}

    def run(self, data: bytes, name: str, options: dict[str, Any]) -> dict[str, Any]:
        """The scenario JSON of the CommonRoad file ``data`` (``name`` names it in messages), read by a
        worker with ``options`` of :func:`planner.io.commonroad.import_commonroad`.

        Raises :class:`planner.ScenarioError` for a file that cannot be imported (within the limits)
        and :class:`ImportsBusy` when no worker can take it."""
        limits = self._admit()
        worker, generation = self._take(limits)
        keep = False
        try:
            reply = worker.ask({"name": name, "options": options}, data, limits.time_s)
            keep = any(k in reply for k in ("scenario", "problems", "error"))  # the worker is fine
            return self._result(reply, name, limits)
        finally:
            self._give_back(worker, generation, keep)

    # ------------------------------------------------------------------ internals

    def _admit(self) -> ImportLimits:
        with self._cond:
            limits = self.limits
            if self._admitted >= limits.workers + limits.queue_limit:
                raise ImportsBusy(f"the CommonRoad imports are busy ({self._admitted} running or waiting; at "
                                  f"most {limits.workers} at once and {limits.queue_limit} waiting); "
                                  f"retry in {limits.retry_after_s} s", limits.retry_after_s)
            self._admitted += 1
            return limits

    def _take(self, limits: ImportLimits) -> tuple[_Worker, int]:
        """A started worker for this import alone, once fewer than ``workers`` run (waits for that)."""
        with self._cond:
            try:
                self._cond.wait_for(lambda: self._running < self.limits.workers)
            except BaseException:
                self._admitted -= 1
                raise
            self._running += 1
            worker = None
            while self._idle and worker is None:
                worker = self._idle.pop(0)
                if worker.process.poll() is not None:  # it ended while idle (killed from outside)
                    worker.stop()
                    worker = None
            generation = self._generation
        try:
            worker = worker or _Worker(limits.memory_mb, limits.time_s)
        except OSError as err:
            self._give_back(None, generation, False)
            raise ImportsBusy(f"no CommonRoad import worker could start ({err}); retry in "
                              f"{limits.retry_after_s} s", limits.retry_after_s) from None
        if not worker.wait_ready():
            how = worker.how_it_ended() or "no answer"
            worker.stop()
            self._give_back(None, generation, False)
            log.error("a CommonRoad import worker did not start (%s)", how)
            raise ImportsBusy(f"the CommonRoad import worker did not start ({how}); retry in "
                              f"{limits.retry_after_s} s", limits.retry_after_s)
        with self._cond:
            self._busy.append(worker)
        return worker, generation

    def _give_back(self, worker: _Worker | None, generation: int, keep: bool) -> None:
        """The end of an import that had a worker's slot: ``worker`` (None: it got none) back to the
        idle ones when ``keep`` (and it still fits the limits), else stopped."""
        stale = None if keep else worker
        with self._cond:
            self._admitted -= 1
            self._running -= 1
            self._busy = [w for w in self._busy if w is not worker]
            if worker is not None and keep:
                if generation == self._generation and len(self._idle) + self._running < self.limits.workers:
                    self._idle.append(worker)
                else:
                    stale = worker
            self._cond.notify_all()
        if stale is not None:
            stale.stop()

    def _result(self, reply: dict[str, Any], name: str, limits: ImportLimits) -> dict[str, Any]:
        """The scenario JSON of ``reply``, or the ScenarioError it stands for."""
        if isinstance(reply.get("scenario"), dict):
            return dict(reply["scenario"])
        if isinstance(reply.get("problems"), list):
            raise ScenarioError([(str(p), str(m)) for p, m in reply["problems"]], name)
        if reply.get("memory"):
            why = f"reading it needs more than the {limits.memory_mb} MB one import may use (CSPLAN_IMPORT_MEMORY_MB)"
        elif reply.get("timeout"):
            why = f"reading it takes longer than the {limits.time_s:g} s one import may take (CSPLAN_IMPORT_TIME_S)"
        elif "error" in reply:
            log.error("CommonRoad import of %s raised %s", name, reply["error"])
            raise ScenarioError([("commonRoad", f"{name}: cannot be imported ({reply['error']})"[:500])], name)
        else:
            why = (f"the import process ended while reading it ({reply.get('ended')}); one import may use "
                   f"{limits.memory_mb} MB and {limits.time_s:g} s")
        raise ScenarioError([("", f"{name}: {why}")], name)


IMPORTS = ImportWorkers()
"""The imports of this process (the REST route's and the designer's)."""
atexit.register(IMPORTS.close)
