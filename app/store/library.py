"""The scenario store: read-only built-ins and saved scenarios whose every save is a new revision.

Writes are single transactions: a save inserts the scenario row and revision 1; a put moves
``head_revision`` from ``base_revision`` to ``base_revision + 1`` with a compare-and-set UPDATE
(so two writers on the same base cannot both win, on SQLite or PostgreSQL) and inserts the new
revision. Revisions are never updated or deleted (the database refuses it by trigger). A delete
only stamps ``deleted_at``; :meth:`ScenarioStore.undelete` clears it.
"""

from __future__ import annotations

import builtins
import hashlib
import hmac
import json
import logging
import re
import uuid
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, Engine, func, insert, select, text, update

from app.store.db import make_engine, migrate, write_transaction
from app.store.tables import revisions, scenarios
from planner import Scenario, ScenarioError, load_scenario

log = logging.getLogger(__name__)

BUILTIN_PREFIX = "builtin-"
_ID_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
MAX_INT = 2**31 - 1
"""Largest revision number or offset an INTEGER column holds (SQLite and PostgreSQL alike)."""


class StoreError(Exception):
    """Base class of the store's errors."""


class NotFound(StoreError, KeyError):
    """No such scenario (or revision), or it is deleted."""

    def __init__(self, message: str) -> None:
        self.message = message
        super().__init__(message)

    def __str__(self) -> str:
        return self.message


class RevisionConflict(StoreError):
    """``base_revision`` is not the head any more: someone saved in between."""

    def __init__(self, scenario_id: str, base_revision: int, head_revision: int) -> None:
        self.scenario_id = scenario_id
        self.base_revision = base_revision
        self.head_revision = head_revision
        super().__init__(
            f"scenario {scenario_id} is at revision {head_revision}, not {base_revision}: "
            "someone saved in between; fetch the head revision and apply your change to it"
        )


class NotDeleted(StoreError):
    """Undelete of a scenario that is not deleted: the request conflicts with its state (nothing changes)."""


class BuiltinReadOnly(StoreError):
    """Built-in scenarios cannot be changed or deleted (save a copy instead)."""


class StoreCorrupt(StoreError):
    """A stored revision does not match its checksum or no longer validates."""


@dataclass(frozen=True)
class RevisionInfo:
    """One revision of a scenario (without its body)."""

    revision: int
    created_at: datetime
    name: str
    sha256: str


@dataclass(frozen=True)
class StoredScenario:
    """A scenario of the library at one revision."""

    id: str
    revision: int
    head_revision: int
    name: str
    builtin: bool
    created_at: datetime
    updated_at: datetime
    deleted_at: datetime | None = None
    scenario: Scenario | None = field(default=None, compare=False)

    @property
    def deleted(self) -> bool:
        return self.deleted_at is not None


def _now() -> datetime:
    return datetime.now(UTC)


def _utc(d: datetime | None) -> datetime | None:
    if d is None:
        return None
    return d.replace(tzinfo=UTC) if d.tzinfo is None else d.astimezone(UTC)


def _encode(scenario: Scenario) -> tuple[str, str]:
    body = json.dumps(scenario.to_json_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return body, hashlib.sha256(body.encode()).hexdigest()


def _decode(body: str, sha: str, where: str) -> Scenario:
    if hashlib.sha256(body.encode()).hexdigest() != sha:
        raise StoreCorrupt(f"{where}: stored body does not match its sha256")
    try:
        return Scenario.model_validate_json(body)
    except ValueError as err:
        raise StoreCorrupt(f"{where}: stored body no longer validates: {err}") from None


def owner_hash(owner_key: str) -> str:
    """What the store keeps of an owner's key: its SHA-256 (the key itself is never stored)."""
    return hashlib.sha256(owner_key.encode()).hexdigest()


def new_id() -> str:
    """A generated scenario id (uuid4, hex): never derived from user input."""
    return uuid.uuid4().hex


class ScenarioStore:
    """The library over one SQLAlchemy engine, plus read-only built-ins from a folder."""

    def __init__(self, engine: Engine, builtins_dir: Path | None = None) -> None:
        self.engine = engine
        self._builtins: dict[str, tuple[Scenario, datetime]] = {}
        if builtins_dir is not None:
            self._load_builtins(Path(builtins_dir))

    @classmethod
    def open(cls, url: str, builtins_dir: Path | None = None, run_migrations: bool = True,
             connect_timeout_s: int = 5) -> ScenarioStore:
        """Connect to ``url`` and (by default) create or migrate its schema."""
        engine = make_engine(url, connect_timeout_s)
        if run_migrations:
            migrate(engine)
        return cls(engine, builtins_dir)

    def close(self) -> None:
        self.engine.dispose()

    # ------------------------------------------------------------------ built-ins

    def _load_builtins(self, folder: Path) -> None:
        for path in sorted(folder.glob("*.json")):
            sid = BUILTIN_PREFIX + re.sub(r"[^A-Za-z0-9_\-]", "-", path.stem)[:50]
            try:
                sc = load_scenario(path)
            except ScenarioError as err:
                log.warning("built-in scenario %s skipped: %s", path, err)
                continue
            stamp = datetime.fromtimestamp(path.stat().st_mtime, UTC)
            self._builtins[sid] = (sc, stamp)

    def builtin_ids(self) -> list[str]:
        return list(self._builtins)

    def _builtin(self, sid: str, with_scenario: bool = True) -> StoredScenario:
        sc, stamp = self._builtins[sid]
        return StoredScenario(sid, 1, 1, sc.name, True, stamp, stamp, None, sc if with_scenario else None)

    # ------------------------------------------------------------------ transactions

    def _tx(self) -> AbstractContextManager[Connection]:
        """One write transaction (:func:`app.store.db.write_transaction`)."""
        return write_transaction(self.engine)

    def ping(self) -> None:
        """Raise unless the database answers."""
        with self.engine.connect() as conn:
            conn.execute(text("SELECT 1"))

    # ------------------------------------------------------------------ reads

    def list(self, deleted: bool = False, limit: int = 1000, offset: int = 0) -> builtins.list[StoredScenario]:
        """Built-ins first, then saved scenarios newest first; ``deleted=True``: only deleted ones."""
        offset = min(max(0, offset), MAX_INT)
        first: builtins.list[StoredScenario] = []
        if not deleted:
            first = [self._builtin(sid, with_scenario=False) for sid in self._builtins]
        out = first[offset: offset + limit]
        rest = limit - len(out)
        if rest <= 0:
            return out
        cond = scenarios.c.deleted_at.is_not(None) if deleted else scenarios.c.deleted_at.is_(None)
        q = (select(scenarios).where(cond).order_by(scenarios.c.updated_at.desc(), scenarios.c.id)
             .offset(max(0, offset - len(first))).limit(rest))
        with self.engine.connect() as conn:
            rows = conn.execute(q).mappings().all()
        return out + [self._row(r) for r in rows]

    def count(self, deleted: bool = False) -> int:
        cond = scenarios.c.deleted_at.is_not(None) if deleted else scenarios.c.deleted_at.is_(None)
        with self.engine.connect() as conn:
            n = conn.execute(select(func.count()).select_from(scenarios).where(cond)).scalar_one()
        return int(n) + (0 if deleted else len(self._builtins))

    def get(self, scenario_id: str, revision: int | None = None, include_deleted: bool = False) -> StoredScenario:
        """The scenario at ``revision`` (default: head). Deleted ones are NotFound unless asked for."""
        if scenario_id in self._builtins:
            if revision not in (None, 1):
                raise NotFound(f"built-in scenario {scenario_id} has only revision 1")
            return self._builtin(scenario_id)
        self._check_id(scenario_id)
        with self.engine.connect() as conn:
            row = conn.execute(select(scenarios).where(scenarios.c.id == scenario_id)).mappings().first()
            if row is None or (row["deleted_at"] is not None and not include_deleted):
                raise NotFound(self._missing(scenario_id, row))
            if revision is not None and not 1 <= revision <= MAX_INT:
                raise NotFound(f"scenario {scenario_id} has no revision {revision} (head is {row['head_revision']})")
            rev = row["head_revision"] if revision is None else revision
            r = conn.execute(
                select(revisions).where(revisions.c.scenario_id == scenario_id, revisions.c.revision == rev)
            ).mappings().first()
        if r is None:
            raise NotFound(f"scenario {scenario_id} has no revision {rev} (head is {row['head_revision']})")
        sc = _decode(r["body"], r["sha256"], f"scenario {scenario_id} revision {rev}")
        return StoredScenario(
            scenario_id, rev, row["head_revision"], r["name"], False, _utc(row["created_at"]),  # type: ignore[arg-type]
            _utc(r["created_at"]), _utc(row["deleted_at"]), sc,  # type: ignore[arg-type]
        )

    def revisions(self, scenario_id: str) -> builtins.list[RevisionInfo]:
        """Every revision, newest first."""
        if scenario_id in self._builtins:
            b = self._builtin(scenario_id)
            return [RevisionInfo(1, b.created_at, b.name, _encode(b.scenario)[1])]  # type: ignore[arg-type]
        self._check_id(scenario_id)
        with self.engine.connect() as conn:
            row = conn.execute(select(scenarios).where(scenarios.c.id == scenario_id)).mappings().first()
            if row is None or row["deleted_at"] is not None:
                raise NotFound(self._missing(scenario_id, row))
            rows = conn.execute(
                select(revisions.c.revision, revisions.c.created_at, revisions.c.name, revisions.c.sha256)
                .where(revisions.c.scenario_id == scenario_id)
                .order_by(revisions.c.revision.desc())
            ).all()
        return [RevisionInfo(r.revision, _utc(r.created_at), r.name, r.sha256) for r in rows]  # type: ignore[arg-type]

    def owns(self, scenario_id: str, owner_key: str) -> bool | None:
        """Whether ``owner_key`` is the key the scenario was saved with; None when it has no owner
        (a built-in, a scenario saved without a key, an unknown id)."""
        if scenario_id in self._builtins or not _ID_RE.match(scenario_id):
            return None
        with self.engine.connect() as conn:
            stored = conn.execute(select(scenarios.c.owner_hash).where(scenarios.c.id == scenario_id)).scalar()
        return None if stored is None else hmac.compare_digest(str(stored), owner_hash(owner_key))

    # ------------------------------------------------------------------ writes

    def save(self, scenario: Scenario, owner_key: str | None = None) -> StoredScenario:
        """Store ``scenario`` under a new generated id as revision 1 (one transaction); ``owner_key``:
        the key of the designer tab that saves it, which may later save over it (:meth:`owns`)."""
        sid = new_id()
        body, sha = _encode(scenario)
        now = _now()
        with self._tx() as conn:
            conn.execute(insert(scenarios).values(
                id=sid, name=scenario.name, head_revision=1, created_at=now, updated_at=now, deleted_at=None,
                owner_hash=None if owner_key is None else owner_hash(owner_key)))
            conn.execute(insert(revisions).values(
                scenario_id=sid, revision=1, created_at=now, name=scenario.name, body=body, sha256=sha))
        return StoredScenario(sid, 1, 1, scenario.name, False, now, now, None, scenario)

    def put(self, scenario_id: str, scenario: Scenario, base_revision: int) -> StoredScenario:
        """Save ``scenario`` as the revision after ``base_revision``; RevisionConflict if that is not the head."""
        self._writable(scenario_id)
        body, sha = _encode(scenario)
        now = _now()
        new = base_revision + 1
        if not 1 <= base_revision < MAX_INT:
            raise RevisionConflict(scenario_id, base_revision, self.get(scenario_id).head_revision)
        with self._tx() as conn:
            res = conn.execute(
                update(scenarios)
                .where(scenarios.c.id == scenario_id, scenarios.c.head_revision == base_revision,
                       scenarios.c.deleted_at.is_(None))
                .values(head_revision=new, name=scenario.name, updated_at=now)
            )
            if res.rowcount != 1:
                row = conn.execute(select(scenarios).where(scenarios.c.id == scenario_id)).mappings().first()
                if row is None or row["deleted_at"] is not None:
                    raise NotFound(self._missing(scenario_id, row))
                raise RevisionConflict(scenario_id, base_revision, int(row["head_revision"]))
            conn.execute(insert(revisions).values(
                scenario_id=scenario_id, revision=new, created_at=now, name=scenario.name, body=body, sha256=sha))
            created = conn.execute(select(scenarios.c.created_at).where(scenarios.c.id == scenario_id)).scalar_one()
        return StoredScenario(scenario_id, new, new, scenario.name, False, _utc(created), now, None,  # type: ignore[arg-type]
                              scenario)

    def delete(self, scenario_id: str) -> StoredScenario:
        """Soft delete: the scenario leaves the list (see ``list(deleted=True)``) but keeps every revision."""
        self._set_deleted(scenario_id, _now())
        return self.get(scenario_id, include_deleted=True)

    def undelete(self, scenario_id: str) -> StoredScenario:
        """Undo a delete."""
        self._set_deleted(scenario_id, None)
        return self.get(scenario_id)

    def _set_deleted(self, scenario_id: str, when: datetime | None) -> None:
        """Mark a live scenario deleted at ``when``, or (``None``) restore a deleted one: one transaction,
        and the row must be in the opposite state: else :class:`NotFound` (no such scenario, or deleting a
        deleted one, which is gone for every other operation too) or :class:`NotDeleted` (restoring a live one)."""
        self._writable(scenario_id)
        opposite = scenarios.c.deleted_at.is_(None) if when is not None else scenarios.c.deleted_at.is_not(None)
        with self._tx() as conn:
            res = conn.execute(update(scenarios).where(scenarios.c.id == scenario_id, opposite)
                               .values(deleted_at=when))
            if res.rowcount != 1:
                row = conn.execute(select(scenarios).where(scenarios.c.id == scenario_id)).mappings().first()
                if when is not None or row is None:
                    raise NotFound(self._missing(scenario_id, row))
                raise NotDeleted(f"scenario {scenario_id} is not deleted: nothing to undo")

    # ------------------------------------------------------------------ helpers

    def _writable(self, scenario_id: str) -> None:
        if scenario_id in self._builtins:
            raise BuiltinReadOnly(
                f"{scenario_id} is a built-in scenario and read-only; POST it to /api/scenarios to save a copy")
        self._check_id(scenario_id)

    @staticmethod
    def _check_id(scenario_id: str) -> None:
        if not _ID_RE.match(scenario_id):
            raise NotFound(f"no scenario {scenario_id[:80]!r}")

    @staticmethod
    def _missing(scenario_id: str, row: Any) -> str:
        if row is not None and row["deleted_at"] is not None:
            return f"scenario {scenario_id} is deleted; POST /api/scenarios/{scenario_id}/undelete restores it"
        return f"no scenario {scenario_id}"

    def _row(self, r: Any) -> StoredScenario:
        return StoredScenario(r["id"], r["head_revision"], r["head_revision"], r["name"], False,
                              _utc(r["created_at"]), _utc(r["updated_at"]), _utc(r["deleted_at"]))  # type: ignore[arg-type]
