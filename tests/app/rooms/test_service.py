"""RoomService over a real SQLite store with a planner that can fail: plans are kept per distinct
weights, and a failed plan is not kept as the answer for those weights."""

from __future__ import annotations

import dataclasses
from concurrent.futures import Future
from pathlib import Path

from app.pool import failed_result
from app.rooms.service import RoomService, weights_hash
from app.rooms.store import RoomStore
from app.store.db import make_engine, migrate
from planner import PlanResult, Scenario, parse_scenario
from tests.app.api.conftest import street


class FlakyPlanner:
    """Fails the first ``fail`` plans (a ``failed`` result, as the pool gives when a solver raises),
    then answers with a failed-looking result marked ``optimal``; counts the plans."""

    def __init__(self, fail: int) -> None:
        self.fail = fail
        self.calls = 0

    def __call__(self, scenario: Scenario) -> Future[PlanResult]:
        self.calls += 1
        result = failed_result(scenario, "the solver raised")
        if self.calls > self.fail:
            result = dataclasses.replace(result, status="optimal", message="")
        fut: Future[PlanResult] = Future()
        fut.set_result(result)
        return fut


def service(tmp_path: Path, planner: FlakyPlanner) -> RoomService:
    engine = make_engine(f"sqlite:///{tmp_path / 'rooms.sqlite3'}")
    migrate(engine)
    return RoomService(RoomStore(engine), planner, workers=1)


def test_a_failed_plan_is_solved_again_and_then_replaced(tmp_path: Path) -> None:
    planner = FlakyPlanner(fail=1)
    rooms = service(tmp_path, planner)
    try:
        scenario = parse_scenario(street())
        code, _ = rooms.create(scenario, "t", "body")
        pid, _ = rooms.join(code, "Ann")
        rooms.set_phase(code, "weigh")
        _, first = rooms.submit(code, pid, {"pedestrian": 50.0}, {})
        assert first["status"] == "failed"
        _, second = rooms.submit(code, pid, {"pedestrian": 50.0}, {})
        assert second["status"] == "optimal" and planner.calls == 2
        _, third = rooms.submit(code, pid, {"pedestrian": 50.0}, {})
        assert third["status"] == "optimal" and planner.calls == 2  # now kept: one solve for these weights
        room = rooms.room(code)
        stored = rooms.store.plan(code, weights_hash(rooms.weigh(room, {"pedestrian": 50.0}, {})))
        assert stored is not None and stored["status"] == "optimal"
        assert [s.plan["status"] for s in rooms.store.submissions(code)] == ["optimal"]
    finally:
        rooms.close()
