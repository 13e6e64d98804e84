"""The ``choose`` phase of a workshop room over REST, against a real ``csplan serve``: the
facilitator opens it, every participant gets the same pairs of planned paths and answers them,
the answers accumulate, and after the reveal the results and the reports hold each person's
stated and revealed constants and the room's distributions of both.

The room is scenario 2 with the child (``scenarios/scenario2_child.json``). Its pairs are made once
for the module (planning them takes a few seconds); the tests that change the room's phase work
on rooms of their own, on the small scene of ``test_rooms.py``.
"""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from planner.choices.groups import grouped_j1
from tests.app.api.test_rooms import (
    Person,
    Room,
    Server,
    client_for,
    detail_paths,
    join,
    make_room,
    room_scene,
    room_with_people,
    serve,
    set_phase,
    submit,
)

SCENARIO2_CHILD = Path(__file__).resolve().parents[3] / "scenarios" / "scenario2_child.json"
GROUPS = ["pedestrian", "car", "bus", "building", "pedestrian_2"]  # the kinds of scenario 2 and the child
PAIRS_CEILING_S = 180.0
"""How long a test waits for a room's pairs at most (a ceiling for a loaded machine, not a target)."""
ANN_CHOOSES_BY = {"pedestrian": 40.0, "car": 4.0, "bus": 30.0, "building": 10.0, "pedestrian_2": 200.0}
"""The constants Ann's answers follow (a car a tenth of a pedestrian), unlike the ones she types."""
ANN_STATES = {"pedestrian": 40.0, "car": 20.0, "bus": 30.0, "building": 10.0}
BOB_STATES = {"pedestrian": 50.0, "car": 5.0}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    folder = tmp_path_factory.mktemp("rooms-choose")
    with serve(folder, folder / "rooms.sqlite3", CSPLAN_PLAN_CACHE_TTL_S="0") as (base, _):
        yield Server(base, folder / "rooms.sqlite3", folder)


@pytest.fixture
def c(server: Server) -> Iterator[httpx.Client]:
    with client_for(server.base) as client:
        yield client


def pairs_url(room: Room, p: Person) -> str:
    return f"/api/rooms/{room.code}/participants/{p.id}/pairs"


def answers_url(room: Room, p: Person) -> str:
    return f"/api/rooms/{room.code}/participants/{p.id}/answers"


def wait_for_pairs(c: httpx.Client, room: Room, p: Person) -> dict[str, Any]:
    """GET the pairs until they are made: a 409 with Retry-After while they are prepared."""
    deadline = time.monotonic() + PAIRS_CEILING_S
    while True:
        r = c.get(pairs_url(room, p), headers=p.pk)
        if r.status_code == 200:
            return dict(r.json())
        assert r.status_code == 409 and "being prepared" in r.json()["detail"], r.text
        assert int(r.headers["retry-after"]) >= 1
        assert time.monotonic() < deadline, f"the pairs of room {room.code} were not made in {PAIRS_CEILING_S} s"
        time.sleep(0.5)


def choices_by(constants: Mapping[str, float], pairs: list[dict[str, Any]]) -> dict[str, str]:
    """What a chooser with these constants answers: the path of lower J1 (eq. 12 by groups)."""
    out = {}
    for pair in pairs:
        ja, jb = (grouped_j1(constants, pair[s]["severity_by_group"], pair[s].get("fixed_j1", 0.0)) for s in "ab")
        out[pair["pair_id"]] = "a" if ja < jb else "b"
    return out


def put_answers(c: httpx.Client, room: Room, p: Person, answers: Mapping[str, str] | list[tuple[str, str]]
                ) -> httpx.Response:
    items = answers.items() if isinstance(answers, Mapping) else answers
    return c.put(answers_url(room, p), json={"answers": [{"pair_id": k, "choice": v} for k, v in items]},
                 headers=p.pk)


@dataclass
class ChooseRoom:
    """The module's room on scenario 2 with the child: Ann and Bob submitted, Cat did not; all three
    in phase ``choose`` with the pairs made."""

    room: Room
    ann: Person
    bob: Person
    cat: Person
    pairs: dict[str, Any]
    in_choose: dict[str, Any]
    """What GET /api/rooms/{code} said once the pairs were made."""


@pytest.fixture(scope="module")
def choose_room(server: Server) -> Iterator[ChooseRoom]:
    with client_for(server.base) as c:
        room = make_room(c, scenario=json.loads(SCENARIO2_CHILD.read_text()), title="choose test")
        ann, bob, cat = (join(c, room, n) for n in ("Ann", "Bob", "Cat"))
        set_phase(c, room, "weigh")
        submit(c, room, ann, ANN_STATES, comment="as I see it")
        submit(c, room, bob, BOB_STATES)
        opened = set_phase(c, room, "choose")
        assert opened["answered"] == 0
        pairs = wait_for_pairs(c, room, ann)
        yield ChooseRoom(room, ann, bob, cat, pairs, c.get(f"/api/rooms/{room.code}").json())


# ------------------------------------------------------------------ the pairs


def test_everyone_gets_the_same_twelve_pairs_of_the_room(c: httpx.Client, choose_room: ChooseRoom) -> None:
    got = choose_room.pairs
    assert (got["round"], got["reference"], got["groups"], got["answers"]) == (1, "pedestrian", GROUPS, {})
    assert len(got["pairs"]) == 12
    assert len({p["pair_id"] for p in got["pairs"]}) == 12
    for pair in got["pairs"]:
        for side in ("a", "b"):
            path = pair[side]
            assert set(path["severity_by_group"]) == set(GROUPS)
            assert path["manoeuvre"] and len(path["trajectory"]["x"]) == len(path["trajectory"]["t"]) > 30
    bob = c.get(pairs_url(choose_room.room, choose_room.bob), headers=choose_room.bob.pk)
    assert bob.status_code == 200 and bob.json()["pairs"] == got["pairs"]
    assert choose_room.in_choose["phase"] == "choose" and choose_room.in_choose["pairs_ready"] is True


def test_the_pairs_need_the_participants_own_key(c: httpx.Client, choose_room: ChooseRoom) -> None:
    room, ann, bob = choose_room.room, choose_room.ann, choose_room.bob
    assert c.get(pairs_url(room, ann)).status_code == 403
    assert c.get(pairs_url(room, ann), headers=bob.pk).status_code == 403
    assert c.put(answers_url(room, ann), json={"answers": []}, headers=bob.pk).status_code == 403
    ghost = Person("0000000000000000", ann.key, "ghost")
    assert c.get(pairs_url(room, ghost), headers=ghost.pk).status_code == 404


def test_answers_accumulate_and_a_pair_answered_again_keeps_the_last(c: httpx.Client,
                                                                    choose_room: ChooseRoom) -> None:
    room, cat = choose_room.room, choose_room.cat
    pairs = choose_room.pairs["pairs"]
    ids = [p["pair_id"] for p in pairs]
    first = put_answers(c, room, cat, {i: "a" for i in ids[:5]})
    assert first.status_code == 200, first.text
    assert first.json()["n"] == 5 and first.json()["reference"] == "pedestrian"
    assert set(first.json()["estimate"]) == set(GROUPS)
    second = put_answers(c, room, cat, [(ids[0], "b"), (ids[5], "either"), (ids[5], "b")])
    assert second.status_code == 200 and second.json()["n"] == 6
    kept = c.get(pairs_url(room, cat), headers=cat.pk).json()["answers"]
    assert kept == {**{i: "a" for i in ids[:5]}, ids[0]: "b", ids[5]: "b"}
    assert c.get(f"/api/rooms/{room.code}").json()["answered"] >= 1


def test_a_pair_the_room_does_not_have_is_named(c: httpx.Client, choose_room: ChooseRoom) -> None:
    room, bob = choose_room.room, choose_room.bob
    first = choose_room.pairs["pairs"][0]["pair_id"]
    r = put_answers(c, room, bob, [(first, "a"), ("p99", "b")])
    assert detail_paths(r) == ["answers.1.pair_id"]
    assert "p99" in r.json()["detail"][0]["msg"]
    assert detail_paths(put_answers(c, room, bob, [(first, "left")])) == ["answers.0.choice"]
    assert c.get(pairs_url(room, bob), headers=bob.pk).json()["answers"] == {}  # nothing of a refused request


def test_the_results_stay_hidden_while_the_room_chooses(c: httpx.Client, choose_room: ChooseRoom) -> None:
    room = choose_room.room
    url = f"/api/rooms/{room.code}/results"
    for headers in ({}, choose_room.ann.pk):
        r = c.get(url, headers=headers)
        assert r.status_code == 409 and "reveal" in r.json()["detail"]
    assert c.get(url, headers=room.fk).status_code == 200  # the facilitator's preview


# ------------------------------------------------------------------ after the reveal


@pytest.fixture(scope="module")
def revealed(server: Server, choose_room: ChooseRoom) -> dict[str, Any]:
    """Ann answers every pair by :data:`ANN_CHOOSES_BY`, Cat (who did not submit) answers too,
    then the facilitator reveals: the results, Ann's own estimate and the CSV report."""
    room, ann, cat = choose_room.room, choose_room.ann, choose_room.cat
    with client_for(server.base) as c:
        answers = choices_by(ANN_CHOOSES_BY, choose_room.pairs["pairs"])
        own = put_answers(c, room, ann, answers)
        assert own.status_code == 200, own.text
        cats = put_answers(c, room, cat, {p["pair_id"]: "a" for p in choose_room.pairs["pairs"]})
        assert cats.status_code == 200
        set_phase(c, room, "reveal")
        results = c.get(f"/api/rooms/{room.code}/results")
        assert results.status_code == 200, results.text
        report = c.get(f"/api/rooms/{room.code}/report.csv", headers=room.fk)
        html = c.get(f"/api/rooms/{room.code}/report.html", headers=room.fk)
        late = put_answers(c, room, ann, {choose_room.pairs["pairs"][0]["pair_id"]: "b"})
        return {"results": results.json(), "ann": own.json(), "cat": cats.json(), "csv": report.text,
                "html": html.text, "late": late}


def test_the_results_put_each_persons_revealed_constants_next_to_the_stated(choose_room: ChooseRoom,
                                                                          revealed: dict[str, Any]) -> None:
    results, ann_own = revealed["results"], revealed["ann"]
    subs = {s["name"]: s for s in results["submissions"]}
    assert set(subs) == {"Ann", "Bob"}
    ann = subs["Ann"]
    stated = {**ANN_STATES, "pedestrian_2": 200.0}  # the child at the room's own C: Ann gave her none
    assert ann["stated"]["constants"] == stated
    assert ann["stated"]["ratios"] == {g: c / 40.0 for g, c in stated.items()}
    assert ann["revealed"]["estimate"] == ann_own["estimate"] and ann["revealed"]["n"] == 12
    car = ann["revealed"]["estimate"]["car"]
    truth = ANN_CHOOSES_BY["car"] / ANN_CHOOSES_BY["pedestrian"]
    assert car["low"] <= truth <= car["high"]  # her choices, not the 0.5 she typed
    assert car["high"] < ann["stated"]["ratios"]["car"]
    assert car["constant"] == pytest.approx(car["ratio"] * 40.0)
    assert ann["revealed"]["explained"] > 0.7
    bob = subs["Bob"]
    assert bob["revealed"] is None  # he answered nothing
    assert bob["stated"]["ratios"]["car"] == pytest.approx(5.0 / 50.0)
    assert bob["stated"]["constants"]["bus"] == 30.0  # the room's C where he gave none


def test_the_revealed_block_has_everyone_who_answered_and_the_distributions(choose_room: ChooseRoom,
                                                                           revealed: dict[str, Any]) -> None:
    block = revealed["results"]["revealed"]
    assert (block["reference"], block["groups"], block["pairs"]) == ("pedestrian", GROUPS, 12)
    people = {p["name"]: p for p in block["participants"]}
    assert set(people) == {"Ann", "Bob", "Cat"} and block["n"] == 2
    assert people["Cat"]["submitted"] is False and people["Cat"]["stated"] is None
    assert people["Cat"]["revealed"]["estimate"] == revealed["cat"]["estimate"]
    car = block["distribution"]["car"]
    assert car["stated"]["n"] == 2 and car["stated"]["min"] == 5.0 and car["stated"]["max"] == 20.0
    revealed_cars = sorted(people[n]["revealed"]["estimate"]["car"]["constant"] for n in ("Ann", "Cat"))
    assert car["revealed"]["n"] == 2 and (car["revealed"]["min"], car["revealed"]["max"]) == pytest.approx(
        tuple(revealed_cars))
    assert car["stated_ratio"]["median"] == pytest.approx((0.5 + 0.1) / 2)
    assert block["distribution"]["pedestrian"]["revealed_ratio"]["median"] == 1.0


def test_the_csv_report_gains_the_revealed_columns(choose_room: ChooseRoom, revealed: dict[str, Any]) -> None:
    rows = list(csv.DictReader(io.StringIO(revealed["csv"])))
    header = list(rows[0])
    for g in GROUPS:
        assert header.index(f"revealed_{g}") + 1 == header.index(f"revealed_{g}_low")
        assert header.index(f"revealed_{g}_low") + 1 == header.index(f"revealed_{g}_high")
    assert header[-1] == "explained"
    by_name = {r["name"]: r for r in rows}
    assert list(by_name) == ["Ann", "Bob", "Cat"]  # the order they joined
    ann, car = by_name["Ann"], revealed["ann"]["estimate"]["car"]
    assert float(ann["revealed_car"]) == pytest.approx(car["constant"], rel=1e-5)
    assert float(ann["revealed_car_low"]) == pytest.approx(car["low"] * 40.0, rel=1e-5)
    assert float(ann["revealed_car_high"]) == pytest.approx(car["high"] * 40.0, rel=1e-5)
    assert float(ann["explained"]) == pytest.approx(revealed["ann"]["explained"], rel=1e-5)
    assert ann["car"] == "20" and ann["comment"] == "as I see it"
    assert by_name["Bob"]["revealed_car"] == "" and by_name["Bob"]["car"] == "5"
    assert by_name["Cat"]["car"] == "" and by_name["Cat"]["revealed_car"] != ""


def test_the_html_report_shows_stated_vs_revealed(revealed: dict[str, Any]) -> None:
    page = revealed["html"]
    assert "Stated vs revealed" in page and "Stated and revealed in the room" in page
    assert page.count("<td>Cat</td>") == 1  # in the per-person table though she submitted nothing


def test_answers_are_taken_only_while_the_room_chooses(revealed: dict[str, Any]) -> None:
    late = revealed["late"]
    assert late.status_code == 409 and "'choose'" in late.json()["detail"]


# ------------------------------------------------------------------ rooms of their own


def test_a_round_without_choose_has_no_pairs_and_takes_no_answers(c: httpx.Client) -> None:
    room, (ann,) = room_with_people(c, ["Ann"])
    r = c.get(pairs_url(room, ann), headers=ann.pk)
    assert r.status_code == 409 and "'choose'" in r.json()["detail"]
    r = put_answers(c, room, ann, {"p1": "a"})
    assert r.status_code == 409 and "'choose'" in r.json()["detail"]
    assert c.get(f"/api/rooms/{room.code}").json()["pairs_ready"] is False


def test_choose_needs_two_kinds_to_choose_between(c: httpx.Client) -> None:
    scene = room_scene()
    scene["obstacles"] = [o for o in scene["obstacles"] if o["kind"] == "pedestrian"]
    room = make_room(c, scenario=scene)
    r = c.put(f"/api/rooms/{room.code}/phase", json={"phase": "choose"}, headers=room.fk)
    assert r.status_code == 409 and "at least 2 groups" in r.json()["detail"]
    assert c.get(f"/api/rooms/{room.code}").json()["phase"] == "lobby"


def test_the_next_round_answers_the_same_pairs_again(c: httpx.Client, choose_room: ChooseRoom,
                                                     revealed: dict[str, Any]) -> None:
    room, ann = choose_room.room, choose_room.ann
    nxt = c.post(f"/api/rooms/{room.code}/rounds", headers=room.fk).json()
    assert (nxt["round"], nxt["phase"], nxt["pairs_ready"], nxt["answered"]) == (2, "weigh", False, 0)
    assert c.get(pairs_url(room, ann), headers=ann.pk).status_code == 409
    set_phase(c, room, "choose")
    again = wait_for_pairs(c, room, ann)
    assert again["round"] == 2 and again["pairs"] == choose_room.pairs["pairs"] and again["answers"] == {}
    first = c.get(f"/api/rooms/{room.code}/results?round=1").json()
    assert first["revealed"]["n"] == 2  # round 1 keeps its answers
