"""Sweep jobs of the service: kept in the database, run on a background thread on an executor.

A job row (table ``sweeps``) holds the request, the state and the progress; every finished cell is
written to ``sweep_cells`` as it arrives, and the outputs (PNG maps, Parquet, CSV, paths) to
``sweep_files`` when the sweep ends.  So a job and its results survive a restart; a job that
was queued or running when the service stopped is marked ``interrupted`` at the next start
(its finished cells are kept, and ``resume`` plans only the rest).

States: ``queued`` -> ``running`` -> ``done`` | ``cancelled`` | ``failed``; ``interrupted``
when the service stopped under it.  A job belongs to whoever started it: :meth:`SweepJobs.submit`
returns a key (kept only as its SHA-256), and :meth:`SweepJobs.owns` checks it before a cancel or
resume.  Each start or resume is a run: the progress counts the time of the runs, not the time
the job lay interrupted.  At most ``settings.sweep_max_jobs`` run at once
(:class:`SweepsBusy` past that: 503 with Retry-After); a sweep has at most
``settings.sweep_max_cells`` cells (422 naming ``axes``).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import secrets
import threading
import uuid
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    Column,
    DateTime,
    Engine,
    Float,
    ForeignKey,
    Integer,
    LargeBinary,
    String,
    Table,
    Text,
    delete,
    insert,
    select,
    update,
)

from app.service import LimitExceeded
from app.store.tables import metadata
from planner import PlannerOptions, Scenario, parse_scenario
from planner.errors import require_extra
from planner.studies.executor import CancelToken, DaskExecutor, LocalExecutor
from planner.studies.sweep import Progress, run_sweep
from planner.studies.sweep_result import CellRecord, SweepResult
from planner.studies.sweep_spec import SweepSpec, validate_sweep

log = logging.getLogger(__name__)

ACTIVE = ("queued", "running")
FINAL = ("done", "cancelled", "failed", "interrupted")
FILES = {
    "decision_map.png": "image/png",
    "manoeuvre_map.png": "image/png",
    "sweep_curve.png": "image/png",
    "cells.parquet": "application/vnd.apache.parquet",
    "cells.csv": "text/csv",
    "paths.json": "application/json",
}

sweeps = Table(
    "sweeps",
    metadata,
    Column("id", String(32), primary_key=True),
    Column("name", String(200), nullable=False),
    Column("state", String(16), nullable=False),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("updated_at", DateTime(timezone=True), nullable=False),
    Column("finished_at", DateTime(timezone=True), nullable=True),
    Column("request", Text, nullable=False, comment="scenario and spec JSON"),
    Column("total_cells", Integer, nullable=False),
    Column("done_cells", Integer, nullable=False),
    Column("retried_blocks", Integer, nullable=False),
    Column("executor", String(200), nullable=False),
    Column("message", Text, nullable=False),
    Column("summary", Text, nullable=True),
    Column("key_hash", String(64), nullable=True, comment="SHA-256 of the key its start answered (None: older jobs)"),
    Column("run_started_at", DateTime(timezone=True), nullable=True, comment="start of the last run"),
    Column("run_first_cell", Integer, nullable=False, server_default="0", comment="cells done before the last run"),
    Column("worked_s", Float, nullable=False, server_default="0", comment="seconds of the runs before the last"),
)
sweep_cells = Table(
    "sweep_cells",
    metadata,
    Column("sweep_id", String(32), ForeignKey("sweeps.id"), primary_key=True),
    Column("cell", String(32), primary_key=True, comment="grid index 'i' or 'i,j'"),
    Column("record", Text, nullable=False),
)
sweep_files = Table(
    "sweep_files",
    metadata,
    Column("sweep_id", String(32), ForeignKey("sweeps.id"), primary_key=True),
    Column("name", String(64), primary_key=True),
    Column("media_type", String(64), nullable=False),
    Column("body", LargeBinary, nullable=False),
)


class SweepsBusy(RuntimeError):
    """``limit`` sweeps are running already; retry after ``retry_after_s``."""

    def __init__(self, running: int, limit: int, retry_after_s: int) -> None:
        self.retry_after_s = retry_after_s
        super().__init__(f"{running} sweeps are running (at most {limit} at once); retry in {retry_after_s} s")


class SweepNotFound(KeyError):
    def __init__(self, sweep_id: str) -> None:
        self.message = f"no sweep {sweep_id!r}"
        super().__init__(self.message)

    def __str__(self) -> str:
        return self.message


def _now() -> datetime:
    return datetime.now(UTC)


def _cell_key(index: tuple[int, ...]) -> str:
    return ",".join(str(i) for i in index)


def _key_hash(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def _seconds(later: datetime, earlier: datetime) -> float:
    return max(0.0, (later.replace(tzinfo=UTC) - earlier.replace(tzinfo=UTC)).total_seconds())


def _last_run_s(r: Any, now: datetime) -> float:
    """Seconds of the job's last run (to its end, or to ``now`` while it runs); from its creation
    for a job from before runs were recorded."""
    return _seconds(r.finished_at or now, r.run_started_at if r.run_started_at is not None else r.created_at)


def _progress(r: Any, now: datetime) -> dict[str, Any]:
    """Cells done of total, the time of all runs (``elapsed_s``) and of the last (``run_elapsed_s``),
    and the rate and time left of the last run (a resume plans only the missing cells)."""
    run_s = _last_run_s(r, now)
    run = Progress(r.done_cells - r.run_first_cell, r.total_cells - r.run_first_cell, 0, max(run_s, 1e-9),
                   r.retried_blocks)
    return {"done": r.done_cells, "total": r.total_cells, "elapsed_s": r.worked_s + run_s, "run_elapsed_s": run_s,
            "rate_cells_per_s": run.rate, "eta_s": run.eta_s if r.state in ACTIVE else None,
            "retried_blocks": r.retried_blocks}


ExecutorFactory = Callable[[], Any]


class SweepJobs:
    """The service's sweep jobs (plain Python; the routes call it).

    ``executor_factory()`` makes the executor of one job (default: a local pool of
    ``workers`` processes, or Dask when ``dask_scheduler`` is set); it is closed when the job ends.
    """

    def __init__(self, engine: Engine, max_jobs: int = 1, max_cells: int = 625, workers: int = 2,
                 dask_scheduler: str | None = None, options: PlannerOptions | None = None,
                 retry_after_s: int = 10, executor_factory: ExecutorFactory | None = None,
                 clock: Callable[[], datetime] = _now) -> None:
        self.engine = engine
        self.max_jobs = max_jobs
        self.max_cells = max_cells
        self.workers = workers
        self.dask_scheduler = dask_scheduler
        self.options = options or PlannerOptions()
        self.retry_after_s = retry_after_s
        self.executor_factory = executor_factory or self._default_executor
        self.clock = clock
        """The time of the job rows (tests set it)."""
        self._lock = threading.Lock()
        self._running: dict[str, tuple[threading.Thread, CancelToken]] = {}
        self._closed = False

    def _check_engine(self) -> None:
        """A job that would go to a Dask cluster needs the ``dask`` extra: refused before it starts."""
        if self.dask_scheduler and self.executor_factory == self._default_executor:
            require_extra("dask", "Sweeps on a Dask cluster (CSPLAN_DASK_SCHEDULER)")

    def _default_executor(self) -> Any:
        if self.dask_scheduler:
            return DaskExecutor(self.dask_scheduler)
        return LocalExecutor(self.workers)

    # ---------------------------------------------------------------- lifecycle

    def recover(self) -> int:
        """Mark the jobs a previous process left queued or running as ``interrupted``; returns how many.

        Their run ended at their last sign of life (``updated_at``), not now."""
        with self.engine.begin() as conn:
            res = conn.execute(update(sweeps).where(sweeps.c.state.in_(ACTIVE)).values(
                state="interrupted", finished_at=sweeps.c.updated_at, updated_at=self.clock(),
                message="the service stopped while this sweep ran; its finished cells are kept (POST .../resume)"))
            return int(res.rowcount or 0)

    def shutdown(self, timeout_s: float = 30.0) -> None:
        """Stop every running job (they end ``interrupted``) and wait for their threads."""
        with self._lock:
            self._closed = True
            running = list(self._running.items())
        for _, (_, token) in running:
            token.set()
        for _, (thread, _) in running:
            thread.join(timeout_s)

    # ---------------------------------------------------------------- requests

    def check(self, scenario: Scenario, spec: SweepSpec | dict[str, Any]) -> SweepSpec:
        """Validate the axes against the scenario and the cell limit (422 problems)."""
        spec = validate_sweep(scenario, spec)
        if spec.n_cells > self.max_cells:
            shape = " x ".join(str(n) for n in spec.shape)
            raise LimitExceeded([("axes", f"{shape} = {spec.n_cells} cells; at most {self.max_cells} "
                                          "per sweep (service limit CSPLAN_SWEEP_MAX_CELLS)")])
        return spec

    def submit(self, scenario: Scenario, spec: SweepSpec | dict[str, Any]) -> tuple[str, str]:
        """Start a job; its id and its key (the key is not kept: only its hash is).
        Raises :class:`SweepsBusy` when ``max_jobs`` are running, and
        :class:`planner.errors.MissingExtra` when the sweeps go to Dask and it is not installed."""
        self._check_engine()
        spec = self.check(scenario, spec)
        sweep_id, key = uuid.uuid4().hex, secrets.token_urlsafe(24)
        request = {"scenario": scenario.to_json_dict(), "spec": spec.model_dump(mode="json")}
        with self._lock:
            if self._closed:
                raise SweepsBusy(len(self._running), self.max_jobs, self.retry_after_s)
            if len(self._running) >= self.max_jobs:
                raise SweepsBusy(len(self._running), self.max_jobs, self.retry_after_s)
            now = self.clock()
            with self.engine.begin() as conn:
                conn.execute(insert(sweeps).values(
                    id=sweep_id, name=scenario.name[:200], state="queued", created_at=now, updated_at=now,
                    request=json.dumps(request), total_cells=spec.n_cells, done_cells=0, retried_blocks=0,
                    executor="", message="", key_hash=_key_hash(key), run_started_at=now, run_first_cell=0,
                    worked_s=0.0))
            self._start(sweep_id, scenario, spec, {})
        return sweep_id, key

    def owns(self, sweep_id: str, key: str) -> bool | None:
        """Whether ``key`` is the key of the job (constant time); None for a job started without one."""
        row = self._row(sweep_id)
        if row.key_hash is None:
            return None
        return hmac.compare_digest(_key_hash(key), str(row.key_hash))

    def resume(self, sweep_id: str) -> None:
        """Continue an interrupted (or cancelled, or failed) job: only its missing cells are planned."""
        row = self._row(sweep_id)
        if row.state in ACTIVE or row.state == "done":
            return
        self._check_engine()
        req = json.loads(row.request)
        scenario, spec = parse_scenario(req["scenario"]), SweepSpec.model_validate(req["spec"])
        done = {c.index: c for c in self.cells(sweep_id)}
        with self._lock:
            if len(self._running) >= self.max_jobs or self._closed:
                raise SweepsBusy(len(self._running), self.max_jobs, self.retry_after_s)
            now = self.clock()
            with self.engine.begin() as conn:
                conn.execute(update(sweeps).where(sweeps.c.id == sweep_id).values(
                    state="queued", updated_at=now, finished_at=None, message="resumed", run_started_at=now,
                    run_first_cell=len(done), worked_s=row.worked_s + _last_run_s(row, now)))
                conn.execute(delete(sweep_files).where(sweep_files.c.sweep_id == sweep_id))
            self._start(sweep_id, scenario, spec, done)

    def cancel(self, sweep_id: str) -> str:
        """Cancel a running job (its state becomes ``cancelled``); the job's state after the call."""
        row = self._row(sweep_id)
        with self._lock:
            item = self._running.get(sweep_id)
        if item is None:
            return str(row.state)
        thread, token = item
        token.set()
        thread.join()
        return str(self._row(sweep_id).state)

    def running(self) -> list[str]:
        with self._lock:
            return list(self._running)

    def wait(self, sweep_id: str, timeout_s: float | None = None) -> str:
        """Wait for a job's thread to end (tests, scripts); its state then."""
        with self._lock:
            item = self._running.get(sweep_id)
        if item is not None:
            item[0].join(timeout_s)
        return str(self._row(sweep_id).state)

    # ---------------------------------------------------------------- reading

    def _row(self, sweep_id: str) -> Any:
        with self.engine.connect() as conn:
            row = conn.execute(select(sweeps).where(sweeps.c.id == sweep_id)).first()
        if row is None:
            raise SweepNotFound(sweep_id)
        return row

    def status(self, sweep_id: str) -> dict[str, Any]:
        """The job: state, progress, axes, and the summary when it has ended."""
        r = self._row(sweep_id)
        req = json.loads(r.request)
        with self.engine.connect() as conn:
            names = [n for (n,) in conn.execute(select(sweep_files.c.name).where(sweep_files.c.sweep_id == sweep_id))]
        return {
            "id": r.id, "name": r.name, "state": r.state, "message": r.message, "executor": r.executor,
            "created_at": r.created_at.replace(tzinfo=UTC).isoformat(),
            "finished_at": r.finished_at.replace(tzinfo=UTC).isoformat() if r.finished_at else None,
            "axes": req["spec"]["axes"], "shape": list(SweepSpec.model_validate(req["spec"]).shape),
            "progress": _progress(r, self.clock()),
            "summary": json.loads(r.summary) if r.summary else None,
            "files": sorted(names),
        }

    def list_jobs(self, limit: int = 50) -> list[dict[str, Any]]:
        with self.engine.connect() as conn:
            ids = [i for (i,) in conn.execute(select(sweeps.c.id).order_by(sweeps.c.created_at.desc()).limit(limit))]
        return [self.status(i) for i in ids]

    def cells(self, sweep_id: str) -> list[CellRecord]:
        self._row(sweep_id)
        with self.engine.connect() as conn:
            rows = conn.execute(select(sweep_cells.c.record).where(sweep_cells.c.sweep_id == sweep_id)).all()
        return sorted((CellRecord.from_dict(json.loads(b)) for (b,) in rows), key=lambda c: c.index)

    def file(self, sweep_id: str, name: str) -> tuple[bytes, str]:
        with self.engine.connect() as conn:
            row = conn.execute(select(sweep_files.c.body, sweep_files.c.media_type).where(
                sweep_files.c.sweep_id == sweep_id, sweep_files.c.name == name)).first()
        if row is None:
            self._row(sweep_id)
            raise SweepNotFound(f"{sweep_id}/{name}")
        return bytes(row.body), str(row.media_type)

    def result(self, sweep_id: str) -> SweepResult:
        r = self._row(sweep_id)
        req = json.loads(r.request)
        return SweepResult(parse_scenario(req["scenario"]), SweepSpec.model_validate(req["spec"]),
                           {c.index: c for c in self.cells(sweep_id)}, cancelled=r.state == "cancelled",
                           executor=r.executor)

    # ---------------------------------------------------------------- running

    def _start(self, sweep_id: str, scenario: Scenario, spec: SweepSpec,
               done: dict[tuple[int, ...], CellRecord]) -> None:
        token = CancelToken()
        thread = threading.Thread(target=self._run, args=(sweep_id, scenario, spec, done, token),
                                  name=f"csplan-sweep-{sweep_id[:8]}", daemon=True)
        self._running[sweep_id] = (thread, token)
        thread.start()

    def _set(self, sweep_id: str, **values: Any) -> None:
        with self.engine.begin() as conn:
            conn.execute(update(sweeps).where(sweeps.c.id == sweep_id).values(updated_at=self.clock(), **values))

    def _run(self, sweep_id: str, scenario: Scenario, spec: SweepSpec, done: dict[tuple[int, ...], CellRecord],
             token: CancelToken) -> None:
        executor: Any = None
        try:
            executor = self.executor_factory()
            self._set(sweep_id, state="running", executor=f"{executor.name} ({executor.workers} workers)",
                      done_cells=len(done))
            base = len(done)

            def progress(p: Progress, rec: CellRecord | None) -> None:
                with self.engine.begin() as conn:
                    if rec is not None:
                        conn.execute(delete(sweep_cells).where(sweep_cells.c.sweep_id == sweep_id,
                                                               sweep_cells.c.cell == _cell_key(rec.index)))
                        conn.execute(insert(sweep_cells).values(sweep_id=sweep_id, cell=_cell_key(rec.index),
                                                                record=json.dumps(rec.to_dict())))
                    conn.execute(update(sweeps).where(sweeps.c.id == sweep_id).values(
                        done_cells=max(p.done, base), retried_blocks=p.retried_blocks, updated_at=self.clock()))

            result = run_sweep(scenario, spec, executor, self.options, progress, token, skip=done)
            if token.is_set():
                state = "interrupted" if self._closed else "cancelled"
                msg = "the service stopped" if self._closed else "cancelled"
            else:
                state, msg = "done", "finished"
            self._store_files(sweep_id, result)
            self._set(sweep_id, state=state, message=msg, finished_at=self.clock(), done_cells=len(result.cells),
                      summary=json.dumps(result.summary()))
        except Exception as err:  # noqa: BLE001 - the job records the failure; the service goes on
            log.exception("sweep %s failed", sweep_id)
            self._set(sweep_id, state="failed", message=f"{type(err).__name__}: {err}", finished_at=self.clock())
        finally:
            if executor is not None:
                try:
                    executor.close()
                except Exception:  # noqa: BLE001
                    log.exception("closing the executor of sweep %s", sweep_id)
            with self._lock:
                self._running.pop(sweep_id, None)

    def _store_files(self, sweep_id: str, result: SweepResult) -> None:
        import tempfile
        from pathlib import Path

        from planner.io.sweep_figures import write_sweep

        if not result.cells:
            return
        with tempfile.TemporaryDirectory(prefix="csplan-sweep-") as tmp:
            written = write_sweep(result, Path(tmp))
            with self.engine.begin() as conn:
                conn.execute(delete(sweep_files).where(sweep_files.c.sweep_id == sweep_id))
                for p in written:
                    if p.name in FILES:
                        conn.execute(insert(sweep_files).values(sweep_id=sweep_id, name=p.name,
                                                                media_type=FILES[p.name], body=p.read_bytes()))


def jobs_from_settings(settings: Any, engine: Engine) -> SweepJobs:
    return SweepJobs(engine, max_jobs=settings.sweep_max_jobs, max_cells=settings.sweep_max_cells,
                     workers=settings.sweep_workers, dask_scheduler=settings.dask_scheduler,
                     options=PlannerOptions(time_budget_s=settings.plan_budget_s, workers=settings.planner_workers),
                     retry_after_s=settings.retry_after_s)


@asynccontextmanager
async def sweeps_lifespan(app: Any) -> AsyncIterator[None]:
    """The service's sweep jobs on ``app.state.sweeps``: recovered at start, stopped at shutdown."""
    from fastapi.concurrency import run_in_threadpool

    jobs = jobs_from_settings(app.state.settings, app.state.store.engine)
    interrupted = await run_in_threadpool(jobs.recover)
    if interrupted:
        log.warning("%d sweeps were interrupted by the last shutdown", interrupted)
    app.state.sweeps = jobs
    try:
        yield
    finally:
        await run_in_threadpool(jobs.shutdown)
