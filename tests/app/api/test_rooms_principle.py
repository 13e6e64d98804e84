"""Whose harm counts in a workshop room (issue 22), against a real ``csplan serve``: a submission may
carry a ``principle``, its plan is planned under it (plans are shared per weights and principle), the
results after the reveal count how many chose each (``principles``) per round, the group's plan takes
the one most chose, and the CSV and the HTML report show each person's principle and the count."""

from __future__ import annotations

import csv
import io
import sqlite3
from typing import Any

import httpx
import pytest

from tests.app.api.test_rooms import (  # noqa: F401  (server and c are fixtures)
    Server,
    c,
    detail_paths,
    pool_solved,
    reveal,
    room_with_people,
    server,
    submission_url,
)
from tests.planner.principle_scenes import scene

TABLE = {"pedestrian": 40.0}


def submit_as(c: httpx.Client, room: Any, p: Any, principle: str | None) -> dict[str, Any]:  # noqa: F811
    body: dict[str, Any] = {"severity_table": TABLE}
    if principle is not None:
        body["principle"] = principle
    r = c.put(submission_url(room, p), json=body, headers=p.pk)
    assert r.status_code == 200, r.text
    return dict(r.json())


def test_a_worst_off_submission_is_planned_under_it_and_counted(c: httpx.Client, server: Server) -> None:  # noqa: F811
    room, people = room_with_people(c, ["Ann", "Bob", "Cem"], scenario=scene("three_pedestrians").to_json_dict())
    before = pool_solved(c)
    ann, bob, cem = (submit_as(c, room, p, w) for p, w in zip(people, (None, "worst_off", "worst_off"), strict=True))
    assert [s["principle"] for s in (ann, bob, cem)] == ["total", "worst_off", "worst_off"]
    assert ann["plan"]["principle"] == "total" and bob["plan"]["principle"] == "worst_off"
    assert bob["plan"]["J1_worst"] < 0.95 * ann["plan"]["J1_worst"] and bob["plan"]["J1"] > ann["plan"]["J1"]
    assert bob["plan"] == cem["plan"]  # the same weights under the same principle: one plan
    assert pool_solved(c) == before + 2  # the same weights under two principles: two
    with sqlite3.connect(server.db) as db:
        rows = db.execute("SELECT principle FROM room_submissions WHERE room_code = ? ORDER BY principle",
                          (room.code,)).fetchall()
        plans = db.execute("SELECT COUNT(*) FROM room_plans WHERE room_code = ?", (room.code,)).fetchone()[0]
    assert [r[0] for r in rows] == ["total", "worst_off", "worst_off"] and plans == 2
    results = reveal(c, room)
    assert results["principles"] == {"total": 1, "worst_off": 2}
    assert [s["principle"] for s in results["submissions"]] == ["total", "worst_off", "worst_off"]
    assert results["group"]["principle"] == "worst_off"  # the median weights under the principle most chose
    assert results["group"]["plan"]["J1_worst"] == pytest.approx(bob["plan"]["J1_worst"])
    c.post(f"/api/rooms/{room.code}/rounds", headers=room.fk)
    submit_as(c, room, people[1], "total")  # Bob changes his mind in round 2
    reveal(c, room)
    assert c.get(f"/api/rooms/{room.code}/results", params={"round": 2}).json()["principles"] == {
        "total": 1, "worst_off": 0}
    assert c.get(f"/api/rooms/{room.code}/results", params={"round": 1}).json()["principles"] == {
        "total": 1, "worst_off": 2}

    report = list(csv.DictReader(io.StringIO(c.get(f"/api/rooms/{room.code}/report.csv", headers=room.fk).text)))
    assert [(r["name"], r["round"], r["principle"], r["principles_in_round"]) for r in report] == [
        ("Ann", "1", "total", "total=1; worst_off=2"), ("Bob", "1", "worst_off", "total=1; worst_off=2"),
        ("Cem", "1", "worst_off", "total=1; worst_off=2"), ("Bob", "2", "total", "total=1; worst_off=0")]
    page = c.get(f"/api/rooms/{room.code}/report.html", headers=room.fk).text
    assert "Whose harm counts" in page and "spare the one hurt most (worst-off)" in page
    assert "<td>worst_off</td><td>2</td><td>67 %</td>" in page


def test_an_unknown_principle_is_422_naming_it(c: httpx.Client) -> None:  # noqa: F811
    room, (ann,) = room_with_people(c, ["Ann"])
    for sent in ("fair", 0, None):
        r = c.put(submission_url(room, ann), json={"severity_table": TABLE, "principle": sent}, headers=ann.pk)
        if sent is None:  # null: the room's principle
            assert r.status_code == 200 and r.json()["principle"] == "total"
        else:
            assert detail_paths(r) == ["principle"] and "worst_off" in r.json()["detail"][0]["msg"]


def test_the_openapi_describes_the_principle_of_a_submission_and_the_count(c: httpx.Client) -> None:  # noqa: F811
    schemas = c.get("/api/openapi.json").json()["components"]["schemas"]
    field = schemas["SubmissionBody"]["properties"]["principle"]
    assert "spare the one hurt most" in field["description"] and "worst_off" in str(field)
    assert "how many" in schemas["ResultsOut"]["properties"]["principles"]["description"]
    assert "principles" in schemas["ResultsOut"]["required"]
