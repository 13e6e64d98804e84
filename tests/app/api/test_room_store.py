"""The rooms' store on SQLite and on PostgreSQL: codes and keys, names unique regardless of case,
phases that refuse writes, one submission per participant and round, and plans kept once per weights."""

from __future__ import annotations

import threading
from typing import Any

import pytest

from app.rooms.store import CODE_ALPHABET, NameTaken, RoomConflict, RoomNotFound, RoomStore
from app.store.db import make_engine, migrate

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
