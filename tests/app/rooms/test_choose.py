"""The pairs of a room's ``choose`` phase in RoomService over a real SQLite store: made in the
background when the facilitator opens the phase (pending until then, a failure said and tried
again, made again after a restart), answered only in ``choose``, and each participant's estimate
fitted once per set of answers."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import pytest

import app.rooms.choose as choose
from app.rooms.choose import PairsPending
from app.rooms.service import RoomService
from app.rooms.store import RoomConflict, RoomStore
from app.store.db import make_engine, migrate
from planner import PlanResult, Scenario, ScenarioError, parse_scenario
from planner.choices.design import Questionnaire, make_questionnaire
from tests.app.api.test_rooms import room_scene

CEILING_S = 60.0
"""How long a test waits for a background job at most (a ceiling, not a target)."""


@pytest.fixture(scope="module")
def questionnaire() -> Questionnaire:
    """The small scene's 12 pairs, made once for the module (a few seconds of planning)."""
    return make_questionnaire(parse_scenario(room_scene()), pairs=12)


def no_solves(scenario: Scenario) -> Future[PlanResult]:
    raise AssertionError("these tests plan no submission")


class Maker:
    """Makes a room's pairs when let (:attr:`go`): first by raising ``fail`` (if given), then
    by answering ``answer``; counts its calls."""

    def __init__(self, answer: Questionnaire, fail: str | None = None) -> None:
        self.answer, self.fail = answer, fail
        self.go = threading.Event()
        self.calls = 0

    def __call__(self, scenario: Scenario) -> Questionnaire:
        self.calls += 1
        assert self.go.wait(CEILING_S)
        if self.fail is not None and self.calls == 1:
            raise ValueError(self.fail)
        return self.answer


class Events:
    """The service's listener: waits for a change of one kind."""

    def __init__(self) -> None:
        self.seen: list[str] = []
        self._cv = threading.Condition()

    def __call__(self, _code: str, what: str) -> None:
        with self._cv:
            self.seen.append(what)
            self._cv.notify_all()

    def wait_for(self, what: str, count: int = 1) -> None:
        with self._cv:
            assert self._cv.wait_for(lambda: self.seen.count(what) >= count, CEILING_S), self.seen


@pytest.fixture
def db(tmp_path: Path) -> str:
    url = f"sqlite:///{tmp_path / 'rooms.sqlite3'}"
    migrate(make_engine(url))
    return url


def service(db: str, maker: Maker) -> RoomService:
    return RoomService(RoomStore(make_engine(db)), no_solves, workers=1, make_pairs=maker)


@pytest.fixture
def maker(questionnaire: Questionnaire) -> Maker:
    return Maker(questionnaire, fail="the scenario offers no choice between pedestrian, bicycle, car")


@pytest.fixture
def rooms(db: str, maker: Maker) -> Iterator[RoomService]:
    s = service(db, maker)
    yield s
    maker.go.set()
    s.close()


def test_the_pairs_are_pending_then_a_failure_is_said_and_tried_again(rooms: RoomService, maker: Maker) -> None:
    events = Events()
    code, _ = rooms.create(parse_scenario(room_scene()), "t", "body")
    rooms.subscribe(code, events)
    pid, _ = rooms.join(code, "Ann")
    rooms.set_phase(code, "choose")
    with pytest.raises(PairsPending, match="being prepared"):
        rooms.room_pairs(code, pid)
    with pytest.raises(PairsPending):
        rooms.answer(code, pid, [("p1", "a")])
    assert rooms.room(code).pairs_ready is False
    maker.go.set()
    events.wait_for("pairs")
    with pytest.raises(RoomConflict, match="could not be made .the scenario offers no choice"):
        rooms.room_pairs(code, pid)
    rooms.set_phase(code, "choose")  # the facilitator tries again
    events.wait_for("pairs", 2)
    got = rooms.room_pairs(code, pid)
    assert maker.calls == 2 and len(got["pairs"]) == 12 and got["answers"] == {}
    assert rooms.room(code).pairs_ready is True
    rooms.set_phase(code, "choose")  # stored: not made again
    assert rooms.room_pairs(code, pid)["pairs"] == got["pairs"] and maker.calls == 2


def test_a_restarted_service_makes_the_pairs_of_a_room_left_in_choose(db: str, questionnaire: Questionnaire) -> None:
    first = Maker(questionnaire, fail="the server stopped")  # nothing stored, as when it stops while making them
    before = service(db, first)
    code, _ = before.create(parse_scenario(room_scene()), "t", "body")
    stopped = Events()
    before.subscribe(code, stopped)
    pid, _ = before.join(code, "Ann")
    before.set_phase(code, "choose")
    first.go.set()
    stopped.wait_for("pairs")
    before.close()
    second = Maker(questionnaire)
    after = service(db, second)
    try:
        events = Events()
        after.subscribe(code, events)
        with pytest.raises(PairsPending):
            after.room_pairs(code, pid)
        second.go.set()
        events.wait_for("pairs")
        assert len(after.room_pairs(code, pid)["pairs"]) == 12
    finally:
        after.close()


def ready_room(rooms: RoomService, maker: Maker, names: list[str]) -> tuple[str, list[str]]:
    maker.fail = None
    maker.go.set()
    code, _ = rooms.create(parse_scenario(room_scene()), "t", "body")
    events = Events()
    rooms.subscribe(code, events)
    pids = [rooms.join(code, n)[0] for n in names]
    rooms.set_phase(code, "choose")
    events.wait_for("pairs")
    return code, pids


def test_each_estimate_is_fitted_once_per_set_of_answers(rooms: RoomService, maker: Maker,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    fits: list[dict[str, str]] = []
    real = choose.estimate

    def counted(q: Questionnaire, answers: dict[str, str]) -> Any:
        fits.append(dict(answers))
        return real(q, answers)

    monkeypatch.setattr(choose, "estimate", counted)
    code, (ann, bob) = ready_room(rooms, maker, ["Ann", "Bob"])
    ids = [p["pair_id"] for p in rooms.room_pairs(code, ann)["pairs"]]
    first = rooms.answer(code, ann, [(ids[0], "a"), (ids[1], "b")])
    assert first.n == 2 and len(fits) == 1
    assert rooms.estimate(code, ann) is first and len(fits) == 1
    again = rooms.answer(code, ann, [(ids[1], "either")])
    assert again is not first and again.n == 2 and fits[-1] == {ids[0]: "a", ids[1]: "either"}
    rooms.set_phase(code, "reveal")
    results = rooms.results(code)
    assert len(fits) == 2  # the results use Ann's estimate as fitted
    people = {p["name"]: p for p in results["revealed"]["participants"]}
    assert set(people) == {"Ann"} and people["Ann"]["revealed"] == again.to_dict()
    assert rooms.estimate(code, bob) is not None and rooms.estimates(code, 1).keys() == {ann}


def test_answers_need_the_choose_phase_and_pairs_of_the_room(rooms: RoomService, maker: Maker) -> None:
    code, (ann,) = ready_room(rooms, maker, ["Ann"])
    with pytest.raises(ScenarioError) as err:
        rooms.answer(code, ann, [("p1", "a"), ("p2", "b"), ("q7", "a")])
    assert [p for p, _ in err.value.problems] == ["answers.2.pair_id"]
    assert rooms.store.answers(code, 1) == {}
    rooms.set_phase(code, "reveal")
    with pytest.raises(RoomConflict, match="only while it is in 'choose'"):
        rooms.answer(code, ann, [("p1", "a")])
    assert len(rooms.room_pairs(code, ann)["pairs"]) == 12  # still readable after the reveal
    rooms.next_round(code)
    with pytest.raises(RoomConflict, match="no pairs in round 2"):
        rooms.room_pairs(code, ann)
    assert rooms.estimate(code, ann) is None


def test_choose_is_refused_on_a_scenario_with_one_kind(rooms: RoomService) -> None:
    scene = room_scene()
    scene["obstacles"] = [o for o in scene["obstacles"] if o["kind"] == "pedestrian"]
    code, _ = rooms.create(parse_scenario(scene), "t", "body")
    with pytest.raises(RoomConflict, match="cannot open 'choose'"):
        rooms.set_phase(code, "choose")
    assert rooms.room(code).phase == "lobby"
