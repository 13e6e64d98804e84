"""The scenario store from plain Python, on SQLite and on PostgreSQL."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from sqlalchemy import text
from sqlalchemy.exc import DBAPIError

from app.store import BuiltinReadOnly, NotDeleted, NotFound, RevisionConflict, ScenarioStore
from app.store.db import current_revision, head_revision, migrate
from planner import Scenario, parse_scenario
from tests.app.api.conftest import SCENARIOS, street


def sc(y: float = 0.0, name: str = "s") -> Scenario:
    return parse_scenario(street(y=y, name=name))


def test_save_get_roundtrip(store: ScenarioStore) -> None:
    original = sc(0.3, "first")
    saved = store.save(original)
    assert saved.revision == 1 and saved.head_revision == 1 and not saved.builtin
    got = store.get(saved.id)
    assert got.scenario == original
    assert got.name == "first" and got.revision == 1


def test_ids_are_generated_and_unique(store: ScenarioStore) -> None:
    ids = {store.save(sc(name="../../etc/passwd")).id for _ in range(20)}
    assert len(ids) == 20
    assert all(len(i) == 32 and all(c in "0123456789abcdef" for c in i) for i in ids)


def test_every_save_is_a_new_revision_and_old_ones_stay(store: ScenarioStore) -> None:
    s = store.save(sc(0.0, "v1"))
    for k in range(2, 6):
        out = store.put(s.id, sc(0.1 * k, f"v{k}"), base_revision=k - 1)
        assert out.revision == k == out.head_revision
    revs = store.revisions(s.id)
    assert [r.revision for r in revs] == [5, 4, 3, 2, 1]  # newest first
    assert [r.name for r in revs] == ["v5", "v4", "v3", "v2", "v1"]
    for k in range(1, 6):
        old = store.get(s.id, revision=k)
        assert old.name == f"v{k}" and old.head_revision == 5
        assert old.scenario is not None
        assert old.scenario.obstacles[0].position[1] == pytest.approx(0.1 * k if k > 1 else 0.0)
    with pytest.raises(NotFound):
        store.get(s.id, revision=6)


def test_stale_base_revision_conflicts(store: ScenarioStore) -> None:
    s = store.save(sc(name="a"))
    store.put(s.id, sc(name="b"), base_revision=1)
    with pytest.raises(RevisionConflict) as err:
        store.put(s.id, sc(name="c"), base_revision=1)
    assert err.value.head_revision == 2 and err.value.base_revision == 1
    assert store.get(s.id).name == "b"  # the loser changed nothing
    assert len(store.revisions(s.id)) == 2


def test_concurrent_writers_on_one_base_exactly_one_wins(store: ScenarioStore) -> None:
    s = store.save(sc(name="base"))
    outcomes: list[str] = []
    lock = threading.Lock()
    barrier = threading.Barrier(6)

    def writer(i: int) -> None:
        barrier.wait()
        try:
            store.put(s.id, sc(name=f"w{i}"), base_revision=1)
            res = f"won {i}"
        except RevisionConflict:
            res = "conflict"
        with lock:
            outcomes.append(res)

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    winners = [o for o in outcomes if o.startswith("won")]
    assert len(outcomes) == 6 and len(winners) == 1, outcomes
    head = store.get(s.id)
    assert head.revision == 2 and head.name == f"w{winners[0].split()[1]}"


def test_soft_delete_list_and_undo(store: ScenarioStore) -> None:
    keep = store.save(sc(name="keep"))
    gone = store.save(sc(name="gone"))
    store.put(gone.id, sc(name="gone2"), base_revision=1)
    deleted = store.delete(gone.id)
    assert deleted.deleted and deleted.deleted_at is not None
    live = [s.id for s in store.list()]
    assert keep.id in live and gone.id not in live
    assert [s.id for s in store.list(deleted=True)] == [gone.id]
    with pytest.raises(NotFound, match="deleted"):
        store.get(gone.id)
    with pytest.raises(NotFound):
        store.put(gone.id, sc(), base_revision=2)
    with pytest.raises(NotFound):
        store.delete(gone.id)
    assert store.get(gone.id, include_deleted=True).name == "gone2"
    back = store.undelete(gone.id)
    assert not back.deleted and back.revision == 2 and back.name == "gone2"
    assert [r.revision for r in store.revisions(gone.id)] == [2, 1]  # nothing lost
    with pytest.raises(NotDeleted, match="not deleted"):
        store.undelete(gone.id)
    assert store.count() == 3 + 2 and store.count(deleted=True) == 0


def test_builtins_are_read_only(store: ScenarioStore) -> None:
    ids = store.builtin_ids()
    assert set(ids) == {f"builtin-{p.stem}" for p in SCENARIOS.glob("*.json")}
    b = store.get("builtin-scenario1")
    assert b.builtin and b.scenario is not None and b.scenario.name.startswith("Scenario 1")
    with pytest.raises(BuiltinReadOnly):
        store.put("builtin-scenario1", sc(), base_revision=1)
    with pytest.raises(BuiltinReadOnly):
        store.delete("builtin-scenario1")
    with pytest.raises(NotFound):
        store.get("builtin-scenario1", revision=2)
    assert [r.revision for r in store.revisions("builtin-scenario1")] == [1]
    listed = store.list()[: len(ids)]
    assert [x.id for x in listed] == ids and all(x.builtin and x.revision == 1 for x in listed)


@pytest.mark.parametrize("bad", ["nope", "../../etc/passwd", "x" * 65, "", "a b", "0" * 32])
def test_unknown_ids_are_not_found(store: ScenarioStore, bad: str) -> None:
    with pytest.raises(NotFound):
        store.get(bad)
    with pytest.raises(NotFound):
        store.revisions(bad)
    with pytest.raises(NotFound):
        store.put(bad, sc(), base_revision=1)
    with pytest.raises(NotFound):
        store.delete(bad)


def test_database_refuses_to_overwrite_a_revision(store: ScenarioStore) -> None:
    s = store.save(sc(name="v1"))
    for stmt in ("UPDATE revisions SET name = 'x'", "DELETE FROM revisions"):
        with pytest.raises(DBAPIError, match="immutable"):
            with store.engine.begin() as conn:
                conn.execute(text(stmt))
    assert store.get(s.id).name == "v1"


def test_migrations_are_idempotent(db_url: str) -> None:
    s = ScenarioStore.open(db_url)
    try:
        assert current_revision(s.engine) == head_revision() == "0009"
        saved = s.save(sc(name="kept"))
        assert migrate(s.engine) == "0009"  # a second start-up changes nothing
        assert s.get(saved.id).name == "kept"
    finally:
        s.close()


def test_a_scenario_is_owned_by_the_key_it_was_saved_with_and_the_key_is_not_stored(store: ScenarioStore) -> None:
    mine = store.save(sc(name="mine"), owner_key="tab-key-1")
    api = store.save(sc(name="through the API"))
    assert store.owns(mine.id, "tab-key-1") is True
    assert store.owns(mine.id, "tab-key-2") is False and store.owns(mine.id, "") is False
    assert store.owns(api.id, "tab-key-1") is None and store.owns("no-such-id", "tab-key-1") is None
    assert store.owns("builtin-scenario1", "tab-key-1") is None and store.owns("../x", "tab-key-1") is None
    store.put(mine.id, sc(name="mine 2"), base_revision=1)
    assert store.owns(mine.id, "tab-key-1") is True  # a revision keeps the owner
    with store.engine.connect() as conn:
        kept = conn.execute(text("SELECT owner_hash FROM scenarios WHERE id = :i"), {"i": mine.id}).scalar()
    assert kept is not None and "tab-key-1" not in kept and len(kept) == 64


def test_scenarios_from_before_owners_belong_to_nobody(tmp_path: Path) -> None:
    from alembic import command

    from app.store.db import _alembic_config, make_engine

    engine = make_engine(f"sqlite:///{tmp_path / 'old.sqlite3'}")
    cfg = _alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0008")
    old = ScenarioStore(engine)
    with engine.begin() as conn:  # the columns of 0008: no owner_hash
        conn.execute(text("INSERT INTO scenarios (id, name, head_revision, created_at, updated_at) "
                          "VALUES ('abc', 'old', 1, '2026-12-01 00:00:00', '2026-12-01 00:00:00')"))
    assert migrate(engine) == head_revision()
    assert old.owns("abc", "") is None and old.owns("abc", "any key") is None
    engine.dispose()


def test_sqlite_runs_in_wal_mode(tmp_path: Path) -> None:
    s = ScenarioStore.open(f"sqlite:///{tmp_path / 'sub' / 'dir' / 'db.sqlite3'}")
    try:
        with s.engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL
    finally:
        s.close()


def test_sqlite_writes_take_the_lock_at_begin_and_readers_never_wait(tmp_path: Path) -> None:
    import sqlite3

    from sqlalchemy import event

    db = tmp_path / "locks.sqlite3"
    s = ScenarioStore.open(f"sqlite:///{db}")
    begins: list[str] = []
    event.listen(s.engine, "before_cursor_execute",
                 lambda _c, _cur, stmt, *_: begins.append(stmt) if stmt.startswith("BEGIN") else None)
    try:
        saved = s.save(sc(name="v1"))
        s.get(saved.id)
        assert begins == ["BEGIN IMMEDIATE", "BEGIN DEFERRED"]
        other = sqlite3.connect(db, isolation_level=None)
        other.execute("BEGIN IMMEDIATE")  # another writer holds the write lock ...
        other.execute("UPDATE scenarios SET name = 'uncommitted'")
        # no busy wait on the store's connections from here: a read that had to wait for the lock fails at once
        event.listen(s.engine, "checkout", lambda dbapi, *_: dbapi.execute("PRAGMA busy_timeout = 0"))
        assert s.get(saved.id).name == "v1"  # ... a reader still sees the last commit, at once (WAL)
        other.execute("ROLLBACK")
        other.close()
    finally:
        s.close()


def test_list_pages_across_builtins_and_saved(store: ScenarioStore) -> None:
    ids = [store.save(sc(name=f"n{i}")).id for i in range(4)]
    everything = [x.id for x in store.list()]
    assert everything == store.builtin_ids() + ids[::-1]  # built-ins, then newest first
    pages = [[x.id for x in store.list(limit=2, offset=o)] for o in range(0, len(everything), 2)]
    assert sum(pages, []) == everything and all(len(p) <= 2 for p in pages)
    assert [x.id for x in store.list(limit=3, offset=len(everything) - 1)] == everything[-1:]
