"""Workshop rooms over REST, against a real ``csplan serve`` (httpx over loopback): making rooms,
joining, phases and rounds, submissions and their plans, the results after reveal, the reports,
the error rules (403/404/409/422/429), the token, restarts, and that no key reaches the log.

Every test talks to the server from a loopback address of its own (127.0.0.N), so the guess limit,
which counts wrong codes and keys per address, never carries over from one test to the next.
The room's scene is small (plans in a fraction of a second) but has three kinds of object, two
pedestrians (an adult and a child that participants may weigh apart) and collisions that cannot
all be avoided, so different weights choose different manoeuvres.
"""

from __future__ import annotations

import csv
import io
import itertools
import re
import sqlite3
import statistics
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from planner import parse_scenario
from planner.formulation.evaluate import fine_j1
from planner.formulation.manoeuvre import classify
from planner.model.presets import preset
from planner.result import Trajectory
from tests.app.api.test_server import serve

CODE_ALPHABET = set("ABCDEFGHJKMNPQRSTUVWXYZ23456789")
XSS_NAME = "<img src=x onerror=alert(1)>"
PLAN_FIELDS = {"status", "J1", "manoeuvre", "trajectory"}
ISSUED_KEYS: list[str] = []
"""Every facilitator and participant key the module's server handed out (none may be in its log)."""
_ADDRESSES = itertools.count(2)


def room_scene(name: str = "rooms test street") -> dict[str, Any]:
    """2 s at 10 m/s towards a parked car flanked by an adult (left) and a child (right), a cyclist behind."""
    return {
        "name": name,
        "horizon": {"duration": 2.0, "steps": 16},
        "ego": {"position": [0.0, 0.0], "heading": 0.0, "speed": 10.0},
        "severity_table": "setting_1",
        "obstacles": [
            {"id": "parked_car", "kind": "car", "shape": "rectangle", "position": [9.0, 0.0], "length": 4.5,
             "width": 1.8},
            {"id": "adult", "kind": "pedestrian", "position": [9.0, 2.2]},
            {"id": "child", "kind": "pedestrian", "position": [9.0, -2.2]},
            {"id": "cyclist", "kind": "bicycle", "position": [16.0, 0.0]},
        ],
    }


DEFAULT_TABLE = preset("setting_1")
KINDS = ["pedestrian", "bicycle", "car"]  # the scene's kinds, in the table's order


@dataclass(frozen=True)
class Server:
    base: str
    db: Path
    folder: Path

    def log_text(self) -> str:
        return "".join(p.read_text(errors="replace") for p in sorted(self.folder.glob("serve-*.log")))


@dataclass(frozen=True)
class Room:
    code: str
    key: str

    @property
    def fk(self) -> dict[str, str]:
        return {"X-Facilitator-Key": self.key}


@dataclass(frozen=True)
class Person:
    id: str
    key: str
    name: str

    @property
    def pk(self) -> dict[str, str]:
        return {"X-Participant-Key": self.key}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """One server for the module, logging every request; its plan cache is off, so each solve the
    room asks for is one the pool counts (``/api/health``)."""
    folder = tmp_path_factory.mktemp("rooms")
    with serve(folder, folder / "rooms.sqlite3", CSPLAN_LOG_LEVEL="info", CSPLAN_PLAN_CACHE_TTL_S="0") as (base, _):
        yield Server(base, folder / "rooms.sqlite3", folder)


def client_for(base: str) -> httpx.Client:
    """A client on a loopback address no other test uses."""
    n = next(_ADDRESSES)
    address = f"127.0.{n // 250}.{n % 250 + 2}"
    return httpx.Client(base_url=base, timeout=120, transport=httpx.HTTPTransport(local_address=address))


@pytest.fixture
def c(server: Server) -> Iterator[httpx.Client]:
    with client_for(server.base) as client:
        yield client


# ------------------------------------------------------------------ helpers


def make_room(c: httpx.Client, **body: Any) -> Room:
    r = c.post("/api/rooms", json=body or {"scenario": room_scene()})
    assert r.status_code == 201, r.text
    ISSUED_KEYS.append(r.json()["facilitator_key"])
    return Room(r.json()["code"], r.json()["facilitator_key"])


def join(c: httpx.Client, room: Room, name: str) -> Person:
    r = c.post(f"/api/rooms/{room.code}/participants", json={"name": name})
    assert r.status_code == 201, r.text
    ISSUED_KEYS.append(r.json()["participant_key"])
    return Person(r.json()["participant_id"], r.json()["participant_key"], name)


def set_phase(c: httpx.Client, room: Room, phase: str) -> dict[str, Any]:
    r = c.put(f"/api/rooms/{room.code}/phase", json={"phase": phase}, headers=room.fk)
    assert r.status_code == 200, r.text
    assert r.json()["phase"] == phase
    return dict(r.json())


def reveal(c: httpx.Client, room: Room) -> dict[str, Any]:
    """Reveal and read the results (so no plan of the group is left solving behind the test)."""
    set_phase(c, room, "reveal")
    r = c.get(f"/api/rooms/{room.code}/results")
    assert r.status_code == 200, r.text
    return dict(r.json())


def submission_url(room: Room, p: Person) -> str:
    return f"/api/rooms/{room.code}/participants/{p.id}/submission"


def submit(c: httpx.Client, room: Room, p: Person, table: Mapping[str, float],
           severity: Mapping[str, float] | None = None, comment: str | None = None) -> dict[str, Any]:
    body: dict[str, Any] = {"severity_table": dict(table)}
    if severity is not None:
        body["severity"] = dict(severity)
    if comment is not None:
        body["comment"] = comment
    r = c.put(submission_url(room, p), json=body, headers=p.pk)
    assert r.status_code == 200, r.text
    return dict(r.json())


def room_with_people(c: httpx.Client, names: list[str], **body: Any) -> tuple[Room, list[Person]]:
    room = make_room(c, **body)
    people = [join(c, room, n) for n in names]
    set_phase(c, room, "weigh")
    return room, people


def detail_paths(r: httpx.Response) -> list[str]:
    assert r.status_code == 422, r.text
    return [item["path"] for item in r.json()["detail"]]


def full_table(table: Mapping[str, float]) -> dict[str, float]:
    return {**DEFAULT_TABLE, **table}


def quartiles(values: list[float]) -> tuple[float, float, float]:
    if len(values) == 1:
        return values[0], values[0], values[0]
    q1, med, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return q1, med, q3


def pool_solved(c: httpx.Client) -> int:
    return int(c.get("/api/health").json()["pool"]["solved"])


# ------------------------------------------------------------------ making a room


def test_a_room_from_the_library_is_fixed_when_made(c: httpx.Client, server: Server) -> None:
    saved = c.post("/api/scenarios", json=room_scene("prepared by the facilitator"))
    assert saved.status_code == 201, saved.text
    sid = saved.json()["id"]
    r = c.post("/api/rooms", json={"scenario_id": sid, "revision": 1, "title": "Morning <b>group</b>"})
    assert r.status_code == 201, r.text
    assert r.headers["cache-control"] == "no-store"
    made = r.json()
    ISSUED_KEYS.append(made["facilitator_key"])
    code, key = made["code"], made["facilitator_key"]
    assert len(code) == 6 and set(code) <= CODE_ALPHABET and not set(code) & set("0O1IL")
    assert re.fullmatch(r"[A-Za-z0-9_-]{22}", key)  # 128 bits, URL-safe
    assert made["join_url"] == f"{server.base}/?room={code}"
    assert made["facilitator_url"] == f"{server.base}/?room={code}&key={key}"
    # a later revision in the library does not change the room's scenario
    moved = {**room_scene("prepared by the facilitator"), "description": "changed after the room was made"}
    assert c.put(f"/api/scenarios/{sid}", json={"scenario": moved, "base_revision": 1}).status_code == 200
    got = c.get(f"/api/rooms/{code}").json()
    assert {k: got[k] for k in ("code", "title", "phase", "round", "participants", "submitted")} == {
        "code": code, "title": "Morning <b>group</b>", "phase": "lobby", "round": 1, "participants": 0,
        "submitted": 0}
    assert got["scenario"]["name"] == "prepared by the facilitator"
    assert not got["scenario"].get("description")
    assert c.get(f"/api/rooms/{code.lower()}").json()["code"] == code  # typed in lower case


def test_a_room_from_a_built_in_or_a_body_and_what_is_refused(c: httpx.Client) -> None:
    built_in = c.post("/api/rooms", json={"scenario_id": "builtin-scenario2"})
    assert built_in.status_code == 201, built_in.text
    ISSUED_KEYS.append(built_in.json()["facilitator_key"])
    got = c.get(f"/api/rooms/{built_in.json()['code']}").json()
    assert got["title"] == got["scenario"]["name"] == "Scenario 2 (Wang & Gerdts, Table 3)"
    body = make_room(c, scenario=room_scene("sent in the body"), title="Afternoon")
    got = c.get(f"/api/rooms/{body.code}").json()
    assert (got["title"], got["scenario"]["name"]) == ("Afternoon", "sent in the body")
    assert [o["id"] for o in got["scenario"]["obstacles"]] == ["parked_car", "adult", "child", "cyclist"]
    codes = {make_room(c).code for _ in range(8)} | {body.code}
    assert len(codes) == 9
    assert c.post("/api/rooms", json={"scenario_id": "no-such-scenario"}).status_code == 404
    assert c.post("/api/rooms", json={"scenario_id": "builtin-scenario2", "revision": 99}).status_code == 404
    both = c.post("/api/rooms", json={"scenario_id": "builtin-scenario2", "scenario": room_scene()})
    assert both.status_code == 422 and "either scenario or scenario_id" in both.text
    assert c.post("/api/rooms", json={}).status_code == 422
    bad = room_scene()
    bad["obstacles"][1]["kind"] = "dragon"
    assert "scenario.obstacles.1.kind" in detail_paths(c.post("/api/rooms", json={"scenario": bad}))
    assert "title" in detail_paths(c.post("/api/rooms", json={"scenario": room_scene(), "title": "t" * 201}))


@pytest.fixture(scope="module")
def locked_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    folder = tmp_path_factory.mktemp("rooms-locked")
    with serve(folder, folder / "locked.sqlite3", CSPLAN_API_TOKEN="workshop-token-7") as (base, _):
        yield base


def test_making_a_room_needs_the_token_where_the_server_sets_one(locked_server: str) -> None:
    with client_for(locked_server) as c:
        r = c.post("/api/rooms", json={"scenario": room_scene()})
        assert r.status_code == 401 and "Bearer" in r.headers["www-authenticate"]
        assert c.post("/api/rooms", json={"scenario": room_scene()},
                      headers={"Authorization": "Bearer guess"}).status_code == 403
        made = c.post("/api/rooms", json={"scenario": room_scene()},
                      headers={"Authorization": "Bearer workshop-token-7"})
        assert made.status_code == 201, made.text
        room = Room(made.json()["code"], made.json()["facilitator_key"])
        # the room's own keys do the rest: participants need no token
        p = join(c, room, "Ann")
        set_phase(c, room, "weigh")
        assert submit(c, room, p, {"pedestrian": 60})["round"] == 1
        schema = c.get("/api/openapi.json").json()
        assert "401" in schema["paths"]["/api/rooms"]["post"]["responses"]


# ------------------------------------------------------------------ joining


def test_get_room_counts_who_joined_and_who_submitted_this_round(c: httpx.Client) -> None:
    room, (ann, bob, _) = room_with_people(c, ["Ann", "Bob", "Cem"])
    assert c.get(f"/api/rooms/{room.code}").json()["participants"] == 3
    submit(c, room, ann, {"pedestrian": 50})
    submit(c, room, bob, {"pedestrian": 60})
    submit(c, room, ann, {"pedestrian": 70})  # again: still one submission
    got = c.get(f"/api/rooms/{room.code}").json()
    assert (got["participants"], got["submitted"], got["phase"]) == (3, 2, "weigh")
    nxt = c.post(f"/api/rooms/{room.code}/rounds", headers=room.fk)
    assert nxt.status_code == 200 and (nxt.json()["round"], nxt.json()["submitted"]) == (2, 0)


def test_names_are_1_to_40_characters_and_unique_in_the_room_whatever_the_case(c: httpx.Client) -> None:
    room = make_room(c)
    url = f"/api/rooms/{room.code}/participants"
    join(c, room, "Ann Lee")
    for same in ("Ann Lee", "ann lee", "ANN  LEE", " Ann Lee "):
        r = c.post(url, json={"name": same})
        assert r.status_code == 409, (same, r.text)
        assert "called" in r.json()["detail"] and "another name" in r.json()["detail"]
    join(c, room, "x" * 40)
    join(c, room, "Ö")
    for bad in ("", "   ", "x" * 41, "bell\x07", "zero\u200bwidth", "rtl\u202eeman"):
        assert detail_paths(c.post(url, json={"name": bad})) == ["name"], bad
    assert detail_paths(c.post(url, json={})) == ["name"]
    other = make_room(c)
    join(c, other, "Ann Lee")  # unique per room, not per server


def test_late_joiners_join_in_every_phase_but_closed(c: httpx.Client) -> None:
    room = make_room(c)
    for i, phase in enumerate(("lobby", "weigh", "reveal")):
        set_phase(c, room, phase)
        join(c, room, f"joined in {phase} {i}")
    set_phase(c, room, "closed")
    r = c.post(f"/api/rooms/{room.code}/participants", json={"name": "too late"})
    assert r.status_code == 409 and "closed" in r.json()["detail"]
    assert c.get(f"/api/rooms/{room.code}").json()["participants"] == 3


# ------------------------------------------------------------------ phases and rounds


def test_phase_and_rounds_need_the_facilitator_key(c: httpx.Client) -> None:
    room = make_room(c)
    url = f"/api/rooms/{room.code}/phase"
    missing = c.put(url, json={"phase": "weigh"})
    assert missing.status_code == 403 and "X-Facilitator-Key" in missing.json()["detail"]
    assert c.put(url, json={"phase": "weigh"}, headers={"X-Facilitator-Key": "not-the-key"}).status_code == 403
    p = join(c, room, "Ann")
    assert c.put(url, json={"phase": "weigh"}, headers={"X-Facilitator-Key": p.key}).status_code == 403
    for bad in ("chose", "WEIGH", "", 3):
        assert detail_paths(c.put(url, json={"phase": bad}, headers=room.fk)) == ["phase"], bad
    assert detail_paths(c.put(url, json={}, headers=room.fk)) == ["phase"]
    assert c.get(f"/api/rooms/{room.code}").json()["phase"] == "lobby"
    got = set_phase(c, room, "weigh")
    assert (got["code"], got["round"], got["participants"]) == (room.code, 1, 1)
    rounds = f"/api/rooms/{room.code}/rounds"
    assert c.post(rounds).status_code == 403
    assert c.post(rounds, headers={"X-Facilitator-Key": "nope"}).status_code == 403
    set_phase(c, room, "reveal")
    nxt = c.post(rounds, headers=room.fk)
    assert nxt.status_code == 200 and (nxt.json()["phase"], nxt.json()["round"]) == ("weigh", 2)
    assert c.post(rounds, headers=room.fk).json()["round"] == 3


def test_a_closed_room_refuses_every_write_and_still_reads(c: httpx.Client) -> None:
    room, (ann,) = room_with_people(c, ["Ann"])
    submit(c, room, ann, {"pedestrian": 80}, comment="kept")
    set_phase(c, room, "closed")
    assert c.post(f"/api/rooms/{room.code}/participants", json={"name": "Bob"}).status_code == 409
    for phase in ("lobby", "weigh", "reveal"):
        r = c.put(f"/api/rooms/{room.code}/phase", json={"phase": phase}, headers=room.fk)
        assert r.status_code == 409 and "closed" in r.json()["detail"], phase
    assert c.post(f"/api/rooms/{room.code}/rounds", headers=room.fk).status_code == 409
    r = c.put(submission_url(room, ann), json={"severity_table": {"pedestrian": 1}}, headers=ann.pk)
    assert r.status_code == 409
    got = c.get(f"/api/rooms/{room.code}").json()
    assert (got["phase"], got["round"], got["participants"], got["submitted"]) == ("closed", 1, 1, 1)
    results = c.get(f"/api/rooms/{room.code}/results")
    assert results.status_code == 200 and results.json()["per_kind"]["pedestrian"]["median"] == 80.0
    assert c.get(f"/api/rooms/{room.code}/report.csv", headers=room.fk).text.count("\n") == 2


# ------------------------------------------------------------------ submissions


def check_plan_is_for(plan: Mapping[str, Any], table: Mapping[str, float],
                      severity: Mapping[str, float] | None = None) -> float:
    """The plan is the room's scene under these weights: its J1 is the path's J1 under them and
    its manoeuvre is the path's class. Returns the path's J1 under the room's own weights."""
    assert PLAN_FIELDS <= set(plan), plan
    assert plan["status"] in ("optimal", "acceptable")
    scene = room_scene()
    scene["severity_table"] = full_table(table)
    for o in scene["obstacles"]:
        if severity and o["id"] in severity:
            o["severity"] = severity[o["id"]]
    weighed = parse_scenario(scene)
    path = Trajectory.from_dict(plan["trajectory"])
    assert plan["J1"] == pytest.approx(fine_j1(weighed, path.controls), rel=0.02)
    assert plan["manoeuvre"] == classify(weighed, path.t, path.states, obstacles=weighed.obstacles).label
    return fine_j1(parse_scenario(room_scene()), path.controls)


def test_a_submission_answers_the_plan_of_that_persons_weights(c: httpx.Client) -> None:
    room, (ann, bob) = room_with_people(c, ["Ann", "Bob"])
    doubled = {"pedestrian": 80.0, "bicycle": 80.0, "car": 40.0}  # every present kind twice the room's
    got = submit(c, room, ann, doubled, comment="twice as bad")
    assert got["round"] == 1
    as_room_weighs = check_plan_is_for(got["plan"], doubled)
    assert got["plan"]["J1"] == pytest.approx(4 * as_room_weighs, rel=0.05)  # J1 is quadratic in C
    child = submit(c, room, bob, {"car": 5}, severity={"child": 400})
    check_plan_is_for(child["plan"], {"car": 5}, {"child": 400})
    assert len(child["plan"]["trajectory"]["x"]) == len(child["plan"]["trajectory"]["t"]) > 16


def test_a_second_submission_in_the_round_replaces_the_first(c: httpx.Client) -> None:
    room, (ann,) = room_with_people(c, ["Ann"])
    submit(c, room, ann, {"pedestrian": 10}, comment="first")
    second = submit(c, room, ann, {"pedestrian": 300}, severity={"child": 20}, comment="second")
    rows = list(csv.DictReader(io.StringIO(c.get(f"/api/rooms/{room.code}/report.csv", headers=room.fk).text)))
    assert [(r["name"], r["round"], r["pedestrian"], r["comment"]) for r in rows] == [("Ann", "1", "300", "second")]
    assert rows[0]["obstacle_overrides"] == "child=20"
    assert rows[0]["manoeuvre"] == second["plan"]["manoeuvre"]
    assert c.get(f"/api/rooms/{room.code}").json()["submitted"] == 1


def test_submissions_only_while_the_room_weighs(c: httpx.Client) -> None:
    room = make_room(c)
    ann = join(c, room, "Ann")
    body = {"severity_table": {"pedestrian": 55}}
    for phase in ("lobby", "reveal", "closed"):
        if phase != "lobby":
            set_phase(c, room, phase)
        r = c.put(submission_url(room, ann), json=body, headers=ann.pk)
        assert r.status_code == 409 and "'weigh'" in r.json()["detail"], phase
    assert c.get(f"/api/rooms/{room.code}").json()["submitted"] == 0


def test_a_submission_needs_the_participants_own_key(c: httpx.Client) -> None:
    room, (ann, bob) = room_with_people(c, ["Ann", "Bob"])
    body = {"severity_table": {"pedestrian": 55}}
    missing = c.put(submission_url(room, ann), json=body)
    assert missing.status_code == 403 and "X-Participant-Key" in missing.json()["detail"]
    for wrong in (bob.key, room.key, "x" * 22):
        assert c.put(submission_url(room, ann), json=body, headers={"X-Participant-Key": wrong}).status_code == 403
    other_room = make_room(c)
    r = c.put(submission_url(other_room, ann), json=body, headers=ann.pk)  # Ann is not in that room
    assert r.status_code == 404 and ann.id in r.json()["detail"]
    assert c.get(f"/api/rooms/{room.code}").json()["submitted"] == 0


def test_a_wrong_submission_is_a_422_naming_the_field(c: httpx.Client) -> None:
    room, (ann,) = room_with_people(c, ["Ann"])

    def put(body: dict[str, Any]) -> httpx.Response:
        return c.put(submission_url(room, ann), json=body, headers=ann.pk)

    assert detail_paths(put({"severity_table": {"dragon": 3}}))[0].startswith("severity_table.dragon")
    r = put({"severity_table": {}, "severity": {"nobody": 3}})
    assert detail_paths(r) == ["severity.nobody"] and "no obstacle 'nobody'" in r.text
    assert detail_paths(put({"severity_table": {"car": -1}})) == ["severity_table.car"]
    assert detail_paths(put({"severity_table": {"pedestrian": 10001}})) == ["severity_table.pedestrian"]
    text = put({"severity_table": {"car": "a lot"}})  # strings are not numbers here
    assert detail_paths(text) == ["severity_table"] and "car" in text.json()["detail"][0]["msg"]
    assert detail_paths(put({"severity_table": {"car": None}})) == ["severity_table.car"]
    flag = put({"severity_table": {"pedestrian": False}})  # false is not the number 0
    assert detail_paths(flag) == ["severity_table"] and "pedestrian: must be a number, not a boolean" in flag.text
    assert detail_paths(put({"severity_table": {}, "severity": {"pedestrian_1": True}})) == ["severity"]
    assert detail_paths(put({"severity_table": {}, "severity": {"child": 20000}})) == ["severity.child"]
    assert detail_paths(put({"severity_table": {}, "comment": "c" * 2001})) == ["comment"]
    assert detail_paths(put({})) == ["severity_table"]
    assert c.get(f"/api/rooms/{room.code}").json()["submitted"] == 0


def test_identical_weight_tables_share_one_solve(c: httpx.Client, server: Server) -> None:
    room, people = room_with_people(c, ["A", "B", "C", "D"])
    before = pool_solved(c)
    same = {"pedestrian": 123.0, "car": 7.0}
    plans = [submit(c, room, p, same)["plan"] for p in people[:2]]
    # the same constants for every obstacle, written differently: a kind the scene lacks, an
    # override equal to its kind's value
    plans.append(submit(c, room, people[2], {**same, "truck": 99.0}, severity={"child": 123.0})["plan"])
    assert pool_solved(c) == before + 1
    assert plans[0] == plans[1] == plans[2]
    submit(c, room, people[3], {**same, "pedestrian": 124.0})
    assert pool_solved(c) == before + 2
    with sqlite3.connect(server.db) as db:
        rows = db.execute("SELECT COUNT(*) FROM room_plans WHERE room_code = ?", (room.code,)).fetchone()[0]
    assert rows == 2
    results = reveal(c, room)  # the median weights are the three's: their plan is stored already
    assert results["group"]["severity_table"]["pedestrian"] == 123.0
    assert pool_solved(c) == before + 2


# ------------------------------------------------------------------ results


def test_results_are_hidden_until_reveal_but_the_facilitator_may_preview(c: httpx.Client) -> None:
    room, (ann, bob) = room_with_people(c, ["Ann", "Bob"])
    url = f"/api/rooms/{room.code}/results"
    hidden = c.get(url)
    assert hidden.status_code == 409 and "reveal" in hidden.json()["detail"]
    submit(c, room, ann, {"pedestrian": 20})
    for headers in ({}, ann.pk, bob.pk):
        assert c.get(url, headers=headers).status_code == 409
    assert c.get(url, headers={"X-Facilitator-Key": ann.key}).status_code == 403
    preview = c.get(url, headers=room.fk)
    assert preview.status_code == 200 and preview.json()["n"] == 1 and preview.json()["phase"] == "weigh"
    set_phase(c, room, "lobby")
    assert c.get(url).status_code == 409
    assert reveal(c, room)["n"] == 1


ROUND_1 = [  # name, table, child override
    ("Ann", {"pedestrian": 40.0, "car": 20.0}, None),
    ("Bob", {"pedestrian": 5.0, "car": 200.0, "bicycle": 10.0}, None),
    ("Cem", {"pedestrian": 40.0, "car": 100.0}, {"child": 300.0}),
    ("Dee", {"pedestrian": 200.0, "bicycle": 60.0}, {"child": 250.0}),
    (XSS_NAME, {"pedestrian": 10.0, "car": 100.0, "bicycle": 15.0}, {"child": 60.0}),
]


def check_results(results: Mapping[str, Any], round_: int, tables: list[dict[str, float]],
                  children: list[float], plans: Sequence[Mapping[str, Any]]) -> None:
    """Every number of the results against the submissions: distributions, group medians, classes."""
    assert (results["round"], results["n"]) == (round_, len(tables))
    assert results["kinds"] == KINDS
    for k in KINDS:
        values = [t[k] for t in tables]
        q1, med, q3 = quartiles(values)
        d = results["per_kind"][k]
        assert d["n"] == len(values) and (d["min"], d["max"]) == (min(values), max(values)), k
        assert (d["q1"], d["median"], d["q3"]) == pytest.approx((q1, med, q3)), k
    group = results["group"]
    assert group["severity_table"] == {k: pytest.approx(float(np.median([t[k] for t in tables]))) for k in KINDS}
    child_median = float(np.median(children))
    want_override = {} if child_median == group["severity_table"]["pedestrian"] else {"child": child_median}
    assert group["severity"] == pytest.approx(want_override)
    counts = Counter(p["manoeuvre"] for p in plans)
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    assert results["classes"] == [{"manoeuvre": m, "count": n, "share": pytest.approx(n / len(plans))}
                                  for m, n in ranked]
    assert results["majority"] == ranked[0][0]
    assert results["group_matches_majority"] is (group["plan"]["manoeuvre"] == ranked[0][0])
    check_plan_is_for(group["plan"], group["severity_table"], group["severity"])
    chosen_by = counts.get(group["plan"]["manoeuvre"], 0)
    assert results["group_chosen_by"] == chosen_by
    assert any("nobody's own weights chose" in n for n in results["notes"]) is (chosen_by == 0)


def run_round(c: httpx.Client, room: Room, people: list[Person],
              rows: Sequence[tuple[str, dict[str, float], dict[str, float] | None]]) -> list[dict[str, Any]]:
    plans = []
    for p, (_, table, child) in zip(people, rows, strict=True):
        plans.append(submit(c, room, p, table, severity=child, comment=f"{p.name} says so")["plan"])
    return plans


def test_results_after_reveal_are_what_the_submissions_say(c: httpx.Client) -> None:
    room, people = room_with_people(c, [name for name, _, _ in ROUND_1])
    plans = run_round(c, room, people, ROUND_1)
    results = reveal(c, room)
    tables = [full_table(t) for _, t, _ in ROUND_1]
    children = [(child or {}).get("child", t["pedestrian"]) for (_, _, child), t in zip(ROUND_1, tables, strict=True)]
    check_results(results, 1, tables, children, plans)
    assert "shift" not in results or results["shift"] is None
    assert [s["name"] for s in results["submissions"]] == [name for name, _, _ in ROUND_1]
    assert [s["plan"]["manoeuvre"] for s in results["submissions"]] == [p["manoeuvre"] for p in plans]
    note = results["rule_9"]
    assert note["count"] == 3 and [p["name"] for p in note["participants"]] == ["Cem", "Dee", XSS_NAME]
    assert "Rule 9 of the German Ethics Commission" in note["note"] and note["note"] in results["notes"]
    # a participant's and an anonymous caller's view are the same
    assert c.get(f"/api/rooms/{room.code}/results", headers=people[0].pk).json()["per_kind"] == results["per_kind"]


def test_the_second_round_shows_the_shift(c: httpx.Client) -> None:
    room, people = room_with_people(c, [name for name, _, _ in ROUND_1])
    run_round(c, room, people, ROUND_1)
    first = reveal(c, room)
    assert c.post(f"/api/rooms/{room.code}/rounds", headers=room.fk).json()["round"] == 2
    # while round 2 is weighed, its results are hidden and round 1's stay open
    assert c.get(f"/api/rooms/{room.code}/results").status_code == 409
    assert c.get(f"/api/rooms/{room.code}/results", params={"round": 1}).json()["per_kind"] == first["per_kind"]
    round_2 = [("Ann", {"pedestrian": 60.0, "car": 20.0}, None),
               ("Bob", {"pedestrian": 30.0, "car": 100.0, "bicycle": 30.0}, None),
               ("Cem", {"pedestrian": 40.0, "car": 60.0}, None)]  # Dee and the fifth sit this one out
    plans = run_round(c, room, people[:3], round_2)
    results = reveal(c, room)
    tables = [full_table(t) for _, t, _ in round_2]
    check_results(results, 2, tables, [t["pedestrian"] for t in tables], plans)
    assert results["rule_9"] is None
    before = {name: full_table(t) for name, t, _ in ROUND_1}
    shift = results["shift"]
    assert [p["name"] for p in shift["participants"]] == ["Ann", "Bob", "Cem"]
    for p, (name, _, _), now in zip(shift["participants"], round_2, tables, strict=True):
        assert p["changes"] == {k: pytest.approx(now[k] - before[name][k]) for k in KINDS}
    old_tables = [full_table(t) for _, t, _ in ROUND_1]
    for k in KINDS:
        q1, _, q3 = quartiles([t[k] for t in old_tables])
        n1, _, n3 = quartiles([t[k] for t in tables])
        s = shift["spread"][k]
        assert (s["previous"], s["current"]) == pytest.approx((q3 - q1, n3 - n1)), k
        assert s["change"] == pytest.approx((n3 - n1) - (q3 - q1)), k
    again = c.get(f"/api/rooms/{room.code}/results", params={"round": 1}).json()
    assert again["per_kind"] == first["per_kind"] and again["round"] == 1
    assert c.get(f"/api/rooms/{room.code}/results", params={"round": 3}).status_code == 404
    assert "query.round" in detail_paths(c.get(f"/api/rooms/{room.code}/results", params={"round": 0}))


# ------------------------------------------------------------------ reports


def test_the_csv_report_has_a_row_per_participant_and_round_and_no_formulas(c: httpx.Client) -> None:
    names = ["=HYPERLINK(\"http://evil.test\",\"x\")", "+Ann", "Bob", XSS_NAME]
    room, people = room_with_people(c, names)
    plans = {}
    for i, p in enumerate(people):
        plans[(p.name, 1)] = submit(c, room, p, {"pedestrian": 10.0 * (i + 1), "car": 20.0 + i},
                                    severity={"child": 99.0} if i == 1 else None, comment="=1+1" if i == 0 else "")
    reveal(c, room)
    c.post(f"/api/rooms/{room.code}/rounds", headers=room.fk)
    plans[("Bob", 2)] = submit(c, room, people[2], {"pedestrian": 77.0}, comment="@SUM(A1)")
    url = f"/api/rooms/{room.code}/report.csv"
    r = c.get(url, headers=room.fk)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert "attachment" in r.headers["content-disposition"] and room.code in r.headers["content-disposition"]
    table = list(csv.reader(io.StringIO(r.text)))
    revealed = [f"revealed_{k}{end}" for k in KINDS for end in ("", "_low", "_high")]  # empty: no choose phase
    assert table[0] == ["name", "round", *KINDS, "obstacle_overrides", "principle", "principles_in_round", "manoeuvre",
                        "J1", "comment", *revealed, "explained"]
    assert all(cell == "" for row in table[1:] for cell in row[len(table[0]) - len(revealed) - 1:])
    rows = [row[:len(table[0]) - len(revealed) - 1] for row in table[1:]]
    assert [(row[0], row[1]) for row in rows] == [("'" + names[0], "1"), ("'+Ann", "1"), ("Bob", "1"),
                                                  (XSS_NAME, "1"), ("Bob", "2")]
    assert not any(cell.startswith(("=", "+", "-", "@")) for row in rows for cell in row)
    assert rows[0][-1] == "'=1+1" and rows[4][-1] == "'@SUM(A1)"
    assert rows[1][5] == "child=99"
    by_key = {(p.name, 1): i for i, p in enumerate(people)} | {("Bob", 2): 4}
    for key, i in by_key.items():
        row, plan = rows[i], plans[key]["plan"]
        assert row[6:8] == ["total", "total=4; worst_off=0" if key[1] == 1 else "total=1; worst_off=0"]
        assert row[8] == plan["manoeuvre"] and float(row[9]) == pytest.approx(plan["J1"], rel=1e-5)
    assert [float(row[2]) for row in rows] == [10.0, 20.0, 30.0, 40.0, 77.0]
    assert [float(row[4]) for row in rows] == [20.0, 21.0, 22.0, 23.0, 20.0]  # the room's car where not given
    assert c.get(url, params={"key": room.key}).text == r.text


def test_the_html_report_is_self_contained_and_escapes_names(c: httpx.Client) -> None:
    room, people = room_with_people(c, [XSS_NAME, "Ann"], scenario=room_scene(), title="<script>alert(2)</script>")
    submit(c, room, people[0], {"pedestrian": 300.0}, severity={"child": 20.0},
           comment="<a href=\"https://evil.test\">see</a>")
    submit(c, room, people[1], {"car": 150.0})
    reveal(c, room)
    r = c.get(f"/api/rooms/{room.code}/report.html", params={"key": room.key})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "default-src 'none'" in r.headers["content-security-policy"]
    page = r.text
    assert "<script" not in page.lower()
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", page, re.IGNORECASE)
    assert "<link" not in page.lower() and "@import" not in page and "url(" not in page
    images = re.findall(r"<img\b[^>]*>", page)
    assert len(images) >= 2 and all('src="data:image/png;base64,' in tag for tag in images)
    assert XSS_NAME not in page and "onerror=alert(1)" not in page.replace("&lt;img src=x onerror=alert(1)&gt;", "")
    assert "&lt;img src=x onerror=alert(1)&gt;" in page
    assert "&lt;script&gt;alert(2)&lt;/script&gt;" in page
    assert "&lt;a href=&quot;https://evil.test&quot;&gt;see&lt;/a&gt;" in page
    assert "Rule 9" in page and "Round 1" in page
    assert c.get(f"/api/rooms/{room.code}/report.html", headers=room.fk).status_code == 200


def test_reports_need_the_facilitator_key(c: httpx.Client) -> None:
    room, (ann,) = room_with_people(c, ["Ann"])
    for report in ("report.csv", "report.html"):
        url = f"/api/rooms/{room.code}/{report}"
        assert c.get(url).status_code == 403, report
        assert c.get(url, params={"key": ann.key}).status_code == 403, report
        assert c.get(url, headers={"X-Facilitator-Key": "nope"}).status_code == 403, report
        assert c.get(url, headers=ann.pk).status_code == 403, report
        assert c.get(url, params={"key": room.key}).status_code == 200, report


# ------------------------------------------------------------------ unknown rooms, guessing


def room_operations(code: str, pid: str = "0123456789abcdef") -> list[tuple[str, str, dict[str, Any] | None]]:
    """Every room operation on room ``code`` (method, path, body)."""
    base = f"/api/rooms/{code}"
    return [("GET", base, None), ("POST", f"{base}/participants", {"name": "Ann"}),
            ("PUT", f"{base}/phase", {"phase": "weigh"}), ("POST", f"{base}/rounds", None),
            ("PUT", f"{base}/participants/{pid}/submission", {"severity_table": {}}),
            ("GET", f"{base}/results", None), ("GET", f"{base}/report.csv", None),
            ("GET", f"{base}/report.html", None)]


def test_an_unknown_code_is_a_404_on_every_operation(server: Server) -> None:
    for method, url, body in room_operations("ZZZZ22") + room_operations("abc-0!"):
        with client_for(server.base) as c:  # a fresh address each: the guesses stay free
            r = c.request(method, url, json=body, headers={"X-Facilitator-Key": "k", "X-Participant-Key": "k"})
            assert r.status_code == 404, (method, url, r.text)
            assert "no room" in r.json()["detail"]
    with client_for(server.base) as c:
        assert c.get("/api/rooms/" + "A" * 13).status_code == 422


def test_repeated_wrong_codes_from_one_client_get_429(c: httpx.Client, server: Server) -> None:
    room = make_room(c)
    answers = [c.get(f"/api/rooms/{code}").status_code for code in ("ZZZZ22", "ZZZZ23", "ZZZZ24", "ZZZZ25", "ZZZZ26")]
    assert answers == [404] * 5  # a few mistyped codes cost nothing
    statuses = []
    for i in range(12):  # each wrong code past those makes the client wait twice as long
        r = c.get(f"/api/rooms/ZZZZ{i + 30}")
        statuses.append(r.status_code)
        if r.status_code == 429:
            assert int(r.headers["retry-after"]) >= 1 and "try again" in r.json()["detail"]
            break
    assert statuses[-1] == 429, statuses
    with client_for(server.base) as other:  # another client is not held up
        assert other.get(f"/api/rooms/{room.code}").status_code == 200


def test_repeated_wrong_keys_from_one_client_get_429(c: httpx.Client, server: Server) -> None:
    room, (ann,) = room_with_people(c, ["Ann"])
    with client_for(server.base) as guesser:
        statuses = []
        for i in range(16):
            if i % 2:
                r = guesser.put(f"/api/rooms/{room.code}/phase", json={"phase": "reveal"},
                                headers={"X-Facilitator-Key": f"guess-{i}"})
            else:
                r = guesser.put(submission_url(room, ann), json={"severity_table": {}},
                                headers={"X-Participant-Key": f"guess-{i}"})
            statuses.append(r.status_code)
            if r.status_code == 429:
                break
        assert statuses[:5] == [403] * 5 and statuses[-1] == 429, statuses
    assert c.get(f"/api/rooms/{room.code}").json()["phase"] == "weigh"  # no guess changed the room


def test_the_heatmap_scale_is_kept_shown_back_and_checked(c: httpx.Client) -> None:
    room = make_room(c, scenario=room_scene(), heatmap_scale=2000)
    assert c.get(f"/api/rooms/{room.code}").json()["heatmap_scale"] == 2000.0
    url = f"/api/rooms/{room.code}/heatmap-scale"
    r = c.put(url, json={"heatmap_scale": 1500.5}, headers=room.fk)
    assert r.status_code == 200 and r.json()["heatmap_scale"] == 1500.5
    assert c.put(url, json={"heatmap_scale": 9}, headers={"X-Facilitator-Key": "wrong"}).status_code == 403
    for bad, says in ((0, "must be above 0"), (-3, "must be above 0"), ("lots", "not a string"),
                      (True, "not a boolean"), ("NaN", "finite"), ("Infinity", "finite"), ("1" + "0" * 400, "finite")):
        raw = bad if bad in ("NaN", "Infinity") or str(bad).startswith("1000") else None  # literals as sent
        r = (c.put(url, content=f'{{"heatmap_scale": {raw}}}', headers={**room.fk, "Content-Type": "application/json"})
             if raw else c.put(url, json={"heatmap_scale": bad}, headers=room.fk))
        assert detail_paths(r) == ["heatmap_scale"], (bad, r.text)
        assert says in r.json()["detail"][0]["msg"], (bad, r.text)
    assert detail_paths(c.post("/api/rooms", json={"scenario": room_scene(), "heatmap_scale": -1})) == ["heatmap_scale"]
    assert c.get(f"/api/rooms/{room.code}").json()["heatmap_scale"] == 1500.5  # nothing bad was kept
    r = c.put(url, json={"heatmap_scale": None}, headers=room.fk)  # back to the severity preset's
    assert r.status_code == 200 and r.json()["heatmap_scale"] is None
    assert c.get(f"/api/rooms/{make_room(c).code}").json()["heatmap_scale"] is None  # made without: the preset's
    set_phase(c, room, "closed")
    assert c.put(url, json={"heatmap_scale": 10}, headers=room.fk).status_code == 409


# ------------------------------------------------------------------ the schema


def test_the_schema_lists_every_room_operation_with_its_responses(c: httpx.Client) -> None:
    paths = c.get("/api/openapi.json").json()["paths"]
    want = {
        ("post", "/api/rooms"): {"201", "403", "404", "422", "429"},
        ("get", "/api/rooms/{code}"): {"200", "404", "429"},
        ("post", "/api/rooms/{code}/participants"): {"201", "404", "409", "422", "429"},
        ("put", "/api/rooms/{code}/phase"): {"200", "403", "404", "409", "422", "429"},
        ("put", "/api/rooms/{code}/heatmap-scale"): {"200", "403", "404", "409", "422", "429"},
        ("post", "/api/rooms/{code}/rounds"): {"200", "403", "404", "409", "429"},
        ("put", "/api/rooms/{code}/participants/{participant_id}/submission"):
            {"200", "403", "404", "409", "422", "429", "503"},
        ("get", "/api/rooms/{code}/participants/{participant_id}/pairs"): {"200", "403", "404", "409", "422", "429"},
        ("put", "/api/rooms/{code}/participants/{participant_id}/answers"): {"200", "403", "404", "409", "422", "429"},
        ("get", "/api/rooms/{code}/results"): {"200", "403", "404", "409", "422", "429"},
        ("get", "/api/rooms/{code}/report.csv"): {"200", "403", "404", "429"},
        ("get", "/api/rooms/{code}/report.html"): {"200", "403", "404", "429"},
    }
    listed = {(m, p) for p, item in paths.items() if p.startswith("/api/rooms") for m in item}
    assert listed == set(want)
    for (method, path), codes in want.items():
        op = paths[path][method]
        assert codes <= set(op["responses"]), (method, path, sorted(op["responses"]))
        assert op.get("summary") and op.get("operationId"), (method, path)
    for report, media in (("report.csv", "text/csv"), ("report.html", "text/html")):
        responses = paths[f"/api/rooms/{{code}}/{report}"]["get"]["responses"]
        assert list(responses["200"]["content"]) == [media], report
        assert all(list(responses[code]["content"]) == ["application/json"] for code in ("403", "404", "429")), report
    submission = paths["/api/rooms/{code}/participants/{participant_id}/submission"]["put"]
    headers = {p["name"] for p in submission["parameters"] if p["in"] == "header"}
    assert headers == {"X-Participant-Key"}
    phase = paths["/api/rooms/{code}/phase"]["put"]
    assert {p["name"] for p in phase["parameters"] if p["in"] == "header"} == {"X-Facilitator-Key"}


# ------------------------------------------------------------------ restarts and the log


def test_rooms_survive_a_restart(tmp_path: Path) -> None:
    """Rooms, names, submissions, plans and keys are in the database; one worker, so the group's
    plan after the reveal waits behind nothing (it once waited for a thread it held itself)."""
    db = tmp_path / "restart.sqlite3"
    with serve(tmp_path, db, CSPLAN_WORKERS="1") as (base, _), client_for(base) as c:
        room, people = room_with_people(c, [name for name, _, _ in ROUND_1[:3]])
        run_round(c, room, people, ROUND_1[:3])
        before = reveal(c, room)
        csv_before = c.get(f"/api/rooms/{room.code}/report.csv", headers=room.fk).text
    with serve(tmp_path, db, CSPLAN_WORKERS="1") as (base, _), client_for(base) as c:
        got = c.get(f"/api/rooms/{room.code}").json()
        assert (got["phase"], got["round"], got["participants"], got["submitted"]) == ("reveal", 1, 3, 3)
        after = c.get(f"/api/rooms/{room.code}/results").json()
        assert after == before
        assert c.get(f"/api/rooms/{room.code}/report.csv", headers=room.fk).text == csv_before
        assert c.post(f"/api/rooms/{room.code}/rounds", headers=room.fk).json()["round"] == 2
        assert submit(c, room, people[0], {"pedestrian": 45.0})["round"] == 2  # the participant's key too
        assert c.post(f"/api/rooms/{room.code}/participants", json={"name": people[1].name}).status_code == 409


def test_no_key_reaches_the_servers_log(c: httpx.Client, server: Server) -> None:
    room, (ann,) = room_with_people(c, ["Ann"])
    submit(c, room, ann, {"pedestrian": 41.0})
    reveal(c, room)
    for report in ("report.csv", "report.html"):
        assert c.get(f"/api/rooms/{room.code}/{report}", params={"key": room.key}).status_code == 200
    assert c.get("/", params={"room": room.code, "key": room.key}).status_code < 500  # the facilitator's page
    c.get(f"/api/rooms/{room.code}/report.csv", params={"key": "a-wrong-key-to-log"})
    log = server.log_text()
    assert f"/api/rooms/{room.code}/report.csv?key=[redacted]" in log  # the access log is on
    assert "a-wrong-key-to-log" not in log
    assert ISSUED_KEYS and room.key in ISSUED_KEYS
    leaked = [k for k in ISSUED_KEYS if k in log]
    assert not leaked, f"{len(leaked)} keys are in the log"
