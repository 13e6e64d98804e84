"""kill -9 of the server during a burst of room submissions loses none that was answered.

A real ``csplan serve`` on a SQLite file; many participants submit at once, each with weights of
their own; once at least :data:`KILL_AFTER` of them have their 200 the server gets SIGKILL. After a
restart on the same file every answered submission is in the results and the CSV with exactly the
weights, comment and plan it was answered with, and any other stored one is whole (a request cut
off after its commit may be kept; none is half kept).
"""

from __future__ import annotations

import csv
import io
import os
import signal
import sqlite3
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx

from tests.app.api.test_rooms import (
    KINDS,
    Person,
    Room,
    client_for,
    full_table,
    join,
    make_room,
    room_scene,
    set_phase,
    submission_url,
)
from tests.app.api.test_server import serve

PARTICIPANTS = 48
KILL_AFTER = 8


def weights_of(i: int) -> dict[str, Any]:
    """Participant ``i``'s submission: a table of their own, a child override for every third."""
    body: dict[str, Any] = {"severity_table": {"pedestrian": 10.0 + 3 * i, "car": 5.0 + i, "bicycle": 200.0 - 2 * i},
                            "comment": f"participant {i}: my reasons"}
    if i % 3 == 0:
        body["severity"] = {"child": 400.0 - i}
    return body


class Burst:
    """Everyone's submission at once; the answers with status 200, and a condition to wait on."""

    def __init__(self, room: Room, people: list[Person]) -> None:
        self.room, self.people = room, people
        self.answered: dict[str, dict[str, Any]] = {}  # participant id -> the 200's body
        self.cut_off = 0
        self.other: list[str] = []
        self.changed = threading.Condition()

    def send(self, client: httpx.Client, i: int) -> None:
        p = self.people[i]
        try:
            r = client.put(submission_url(self.room, p), json=weights_of(i), headers=p.pk)
        except httpx.TransportError:
            with self.changed:
                self.cut_off += 1
                self.changed.notify_all()
            return
        with self.changed:
            if r.status_code == 200:
                self.answered[p.id] = r.json()
            else:
                self.other.append(f"{r.status_code} {r.text[:200]}")
            self.changed.notify_all()

    def settled(self) -> int:
        return len(self.answered) + self.cut_off + len(self.other)


def run_burst_and_kill(tmp_path: Path, db: Path) -> tuple[Room, list[Person], Burst]:
    with serve(tmp_path, db) as (base, proc), client_for(base) as c:
        room = make_room(c, scenario=room_scene(), title="kill -9")
        people = [join(c, room, f"person {i:02d}") for i in range(PARTICIPANTS)]
        set_phase(c, room, "weigh")
        burst = Burst(room, people)
        with client_for(base) as sender, ThreadPoolExecutor(PARTICIPANTS) as senders:  # up to 100 connections
            for i in range(PARTICIPANTS):
                senders.submit(burst.send, sender, i)
            with burst.changed:
                burst.changed.wait_for(lambda: len(burst.answered) >= KILL_AFTER or burst.settled() == PARTICIPANTS,
                                       timeout=300)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    return room, people, burst


def test_kill_9_during_a_burst_of_submissions_loses_no_answered_one(tmp_path: Path) -> None:
    db = tmp_path / "rooms-kill.sqlite3"
    room, people, burst = run_burst_and_kill(tmp_path, db)
    assert not burst.other, burst.other
    assert len(burst.answered) >= KILL_AFTER, (len(burst.answered), burst.cut_off)
    with sqlite3.connect(db) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    index = {p.id: i for i, p in enumerate(people)}
    with serve(tmp_path, db) as (base, _), client_for(base) as c:
        assert c.get(f"/api/rooms/{room.code}").json()["phase"] == "weigh"
        set_phase(c, room, "reveal")
        results = c.get(f"/api/rooms/{room.code}/results").json()
        report = c.get(f"/api/rooms/{room.code}/report.csv", headers=room.fk).text
    stored = {s["participant_id"]: s for s in results["submissions"]}
    missing = sorted(set(burst.answered) - set(stored))
    assert not missing, f"{len(missing)} answered submissions are gone after kill -9"
    rows = {row["name"]: row for row in csv.DictReader(io.StringIO(report))}
    assert len(rows) == len(stored) == results["n"]
    for pid, sub in stored.items():
        i = index[pid]
        sent = weights_of(i)
        assert sub["severity_table"] == full_table(sent["severity_table"]), pid
        assert sub["severity"] == sent.get("severity", {}) and sub["comment"] == sent["comment"], pid
        row = rows[people[i].name]
        assert row["round"] == "1" and row["comment"] == sent["comment"]
        assert [float(row[k]) for k in KINDS] == [full_table(sent["severity_table"])[k] for k in KINDS]
        assert row["obstacle_overrides"] == "; ".join(f"{k}={v:g}" for k, v in sent.get("severity", {}).items())
        if pid in burst.answered:
            plan = burst.answered[pid]["plan"]
            assert sub["plan"]["manoeuvre"] == plan["manoeuvre"] == row["manoeuvre"]
            assert sub["plan"]["J1"] == plan["J1"]
