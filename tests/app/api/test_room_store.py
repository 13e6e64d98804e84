"""The rooms' store on SQLite and on PostgreSQL: codes and keys, names unique regardless of case,
phases that refuse writes, one submission per participant and round, and plans kept once per weights."""

from __future__ import annotations

import json
import threading
from datetime import UTC, datetime
from typing import Any

import pytest

from app.rooms.store import CODE_ALPHABET, NameTaken, RoomConflict, RoomNotFound, RoomStore
from app.store.db import head_revision, make_engine, migrate

PLAN: dict[str, Any] = {"status": "optimal", "J1": 1.0, "manoeuvre": "straight", "trajectory": {}}


@pytest.fixture
def rooms(db_url: str) -> Any:
    engine = make_engine(db_url)
    migrate(engine)
    yield RoomStore(engine)
    engine.dispose()


def test_a_room_from_creation_to_closing(rooms: RoomStore) -> None:
    code, key = rooms.create({"name": "s"}, "Morning", "body")
    assert len(code) == 6 and set(code) <= set(CODE_ALPHABET) and len(key) >= 22
    assert rooms.facilitator_is(code, key) and not rooms.facilitator_is(code, key + "x")
    with pytest.raises(RoomNotFound):
        rooms.get("ABCDEF" if code != "ABCDEF" else "ABCDEG")
    ann, ann_key = rooms.join(code, "Ann")
    with pytest.raises(NameTaken):
        rooms.join(code, "  ANN ")  # the same name, another spelling
    assert rooms.participant_is(code, ann, ann_key) is True
    assert rooms.participant_is(code, ann, "wrong") is False
    assert rooms.participant_is(code, "nobody", ann_key) is None
    with pytest.raises(RoomConflict, match="weigh"):
        rooms.submit(code, ann, {"car": 1.0}, {}, "", "h1", PLAN)  # still in the lobby
    rooms.set_phase(code, "weigh")
    assert rooms.submit(code, ann, {"car": 1.0}, {}, "first", "h1", PLAN) == 1
    assert rooms.submit(code, ann, {"car": 2.0}, {}, "second", "h2", {**PLAN, "J1": 2.0}) == 1
    subs = rooms.submissions(code, 1)
    assert [(s.name, s.severity_table, s.comment, s.plan["J1"]) for s in subs] == [("Ann", {"car": 2.0}, "second", 2.0)]
    room = rooms.next_round(code)
    assert (room.round, room.phase, room.submitted, room.participants) == (2, "weigh", 0, 1)
    rooms.set_phase(code, "closed")
    for write in (lambda: rooms.join(code, "Bob"), lambda: rooms.set_phase(code, "weigh"),
                  lambda: rooms.next_round(code), lambda: rooms.submit(code, ann, {}, {}, "", "h1", PLAN)):
        with pytest.raises(RoomConflict, match="closed|phase"):
            write()
    assert rooms.get(code).phase == "closed" and len(rooms.submissions(code)) == 1


def test_identical_weights_submitted_at_once_keep_one_plan(rooms: RoomStore) -> None:
    code, _ = rooms.create({"name": "s"}, "t", "body")
    people = [rooms.join(code, f"p{i}")[0] for i in range(8)]
    rooms.set_phase(code, "weigh")
    errors: list[BaseException] = []

    def submit(pid: str) -> None:
        try:
            rooms.submit(code, pid, {"car": 5.0}, {}, "", "same", PLAN)
        except BaseException as err:
            errors.append(err)

    threads = [threading.Thread(target=submit, args=(p,)) for p in people]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert len(rooms.submissions(code, 1)) == 8 and rooms.plan(code, "same") == PLAN


def test_a_submission_keeps_its_principle(rooms: RoomStore) -> None:
    code, _ = rooms.create({"name": "s"}, "t", "body")
    ann, bob = rooms.join(code, "Ann")[0], rooms.join(code, "Bob")[0]
    rooms.set_phase(code, "weigh")
    rooms.submit(code, ann, {"car": 5.0}, {}, "", "h-total", PLAN)
    rooms.submit(code, bob, {"car": 5.0}, {}, "", "h-worst", {**PLAN, "principle": "worst_off"}, "worst_off")
    subs = rooms.submissions(code, 1)
    assert [(s.name, s.principle, s.weights_hash) for s in subs] == [("Ann", "total", "h-total"),
                                                                      ("Bob", "worst_off", "h-worst")]
    rooms.submit(code, bob, {"car": 5.0}, {}, "", "h-total", PLAN, "total")  # changed their mind
    assert [s.principle for s in rooms.submissions(code, 1)] == ["total", "total"]


def test_submissions_from_before_principles_are_total(tmp_path: Any) -> None:
    """A database at migration 0006 with a submission in it: 0007 keeps it, planned under total."""
    from alembic import command
    from sqlalchemy import insert

    from app.rooms.tables import participants, plans, rooms, submissions
    from app.store.db import _alembic_config

    engine = make_engine(f"sqlite:///{tmp_path / 'old.sqlite3'}")
    cfg = _alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0006")
    now = datetime.now(UTC)
    with engine.begin() as conn:
        conn.execute(insert(rooms).values(code="ABCDEF", title="t", phase="weigh", round=1, scenario="{}",
                                          scenario_source="body", facilitator_key_hash="x", created_at=now,
                                          updated_at=now))
        conn.execute(insert(participants).values(id="p1", room_code="ABCDEF", name="Ann", name_key="ann",
                                                 key_hash="y", joined_at=now))
        conn.execute(insert(plans).values(room_code="ABCDEF", weights_hash="h", plan=json.dumps(PLAN),
                                          created_at=now))
        conn.execute(insert(submissions).values(  # the columns of 0006: no principle
            participant_id="p1", round=1, room_code="ABCDEF", severity_table="{}", severity="{}", comment="",
            weights_hash="h", submitted_at=now))
    assert migrate(engine) == head_revision()
    assert [s.principle for s in RoomStore(engine).submissions("ABCDEF", 1)] == ["total"]
    engine.dispose()


def test_a_rooms_heatmap_scale_is_kept_refused_when_bad_and_frozen_when_closed(rooms: RoomStore) -> None:
    code, _ = rooms.create({"name": "s"}, "t", "body", heatmap_scale=2000.0)
    assert rooms.get(code).heatmap_scale == 2000.0
    assert rooms.set_heatmap_scale(code, None).heatmap_scale is None  # the severity preset's
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="heatmap_scale"):
            rooms.set_heatmap_scale(code, bad)
    assert rooms.set_heatmap_scale(code, 750.0).heatmap_scale == 750.0
    rooms.set_phase(code, "closed")
    with pytest.raises(RoomConflict, match="closed"):
        rooms.set_heatmap_scale(code, 10.0)
    assert rooms.get(code).heatmap_scale == 750.0


def test_rooms_from_before_0008_show_the_presets_scale(tmp_path: Any) -> None:
    """A database at migration 0007 with a room in it: 0008 keeps it, on the severity preset's scale."""
    from alembic import command
    from sqlalchemy import insert

    from app.rooms.tables import rooms
    from app.store.db import _alembic_config

    engine = make_engine(f"sqlite:///{tmp_path / 'old.sqlite3'}")
    cfg = _alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0007")
    now = datetime.now(UTC)
    with engine.begin() as conn:  # the columns of 0007: no heatmap_scale
        conn.execute(insert(rooms).values(code="ABCDEF", title="t", phase="weigh", round=1, scenario="{}",
                                          scenario_source="body", facilitator_key_hash="x", created_at=now,
                                          updated_at=now))
    assert migrate(engine) == head_revision()
    assert RoomStore(engine).get("ABCDEF").heatmap_scale is None
    engine.dispose()
