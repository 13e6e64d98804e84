"""Engines and schema migration: SQLite (embedded, WAL) or any SQLAlchemy URL such as PostgreSQL."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.engine import make_url

MIGRATIONS = Path(__file__).resolve().parents[1] / "migrations"


def make_engine(url: str, connect_timeout_s: int = 5) -> Engine:
    """An engine for ``url``; for SQLite the file's folder is created and WAL mode switched on.

    A database server (PostgreSQL) that does not answer fails a request after ``connect_timeout_s``
    (connecting, or waiting for a pooled connection) instead of hanging it; connections are checked
    before use (``pool_pre_ping``), so the service recovers by itself once the server is back.

    SQLite connections run with ``journal_mode=WAL``, ``synchronous=FULL`` (a commit is on disk
    before it returns), foreign keys on and a busy timeout; every transaction starts with
    ``BEGIN IMMEDIATE`` so that two writers queue instead of failing on a lock upgrade.
    """
    u = make_url(url)
    if u.get_backend_name() != "sqlite":
        args: dict[str, Any] = {"connect_timeout": connect_timeout_s} if u.get_backend_name() == "postgresql" else {}
        return create_engine(u, pool_pre_ping=True, pool_timeout=connect_timeout_s, connect_args=args)
    if u.database and u.database != ":memory:":
        Path(u.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(u, connect_args={"check_same_thread": False, "timeout": 30})

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (pysqlite's own is deferred and late)
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=FULL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA busy_timeout=30000")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        mode = conn.get_execution_options().get("sqlite_begin", "DEFERRED")
        if mode not in ("DEFERRED", "IMMEDIATE", "EXCLUSIVE"):
            raise ValueError(f"sqlite_begin must be DEFERRED, IMMEDIATE or EXCLUSIVE, not {mode!r}")
        conn.exec_driver_sql(f"BEGIN {mode}")

    return engine


@contextmanager
def write_transaction(engine: Engine) -> Iterator[Connection]:
    """One write transaction (on SQLite: BEGIN IMMEDIATE, so two writers queue; see :func:`make_engine`)."""
    with engine.connect() as conn:
        conn = conn.execution_options(sqlite_begin="IMMEDIATE")
        with conn.begin():
            yield conn


def _alembic_config() -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    return cfg


def head_revision() -> str | None:
    """The newest migration of this code."""
    return ScriptDirectory.from_config(_alembic_config()).get_current_head()


def current_revision(engine: Engine) -> str | None:
    """The migration the database is at (None: empty database)."""
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def migrate(engine: Engine) -> str | None:
    """Create or upgrade the schema to the newest migration, in one transaction; returns it."""
    cfg = _alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "head")
    return current_revision(engine)
