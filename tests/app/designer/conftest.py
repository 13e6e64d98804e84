"""Fixtures of the designer tests: scenarios from the library, a viser server for panels without a
browser, and a controllable fake planner."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser

from planner import PlanResult, Scenario, load_scenario
from planner.result import SeverityProfile, Trajectory

ROOT = Path(__file__).resolve().parents[3]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture
def scn1() -> Scenario:
    return load_scenario(SCENARIOS / "scenario1.json")


@pytest.fixture
def scn2() -> Scenario:
    """Case study 2 with the child (pedestrian 2 at C = 200)."""
    return load_scenario(SCENARIOS / "scenario2_child.json")


@pytest.fixture
def server() -> Iterator[viser.ViserServer]:
    """A viser server whose own gui and scene the panel tests build on (no browser)."""
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield s
    finally:
        s.stop()


def straight_result(scenario: Scenario, status: str = "optimal", lateral: float = 0.0) -> PlanResult:
    """A kinematically plain result (straight line at constant speed, shifted by ``lateral``) for fakes."""
    n = scenario.horizon.steps
    t = np.linspace(0.0, scenario.horizon.duration, n + 1)
    e = scenario.ego
    c, s = np.cos(e.heading), np.sin(e.heading)
    x = e.position[0] + c * e.speed * t - s * lateral
    y = e.position[1] + s * e.speed * t + c * lateral
    states = np.column_stack([x, y, np.full_like(t, e.heading), np.full_like(t, e.speed), np.zeros_like(t)])
    traj = Trajectory(t, states, np.zeros((n, 2)))
    prof = SeverityProfile(t, {o.id: np.zeros_like(t) for o in scenario.obstacles})
    return PlanResult(status, "fake", 1.0, traj, 1.0, 0.0, traj, prof, [], {"total": 0.0})  # type: ignore[arg-type]


class FakePlanner:
    """A PlanSubmitter whose solves finish only when the test releases them (or after ``delay``)."""

    def __init__(self, auto: bool = False, fail_submits: int = 0) -> None:
        self.auto = auto
        self.fail_submits = fail_submits
        self.submitted: list[tuple[Scenario, Future[PlanResult]]] = []
        self.lock = threading.Lock()

    def __call__(self, scenario: Scenario, previous: PlanResult | None = None) -> Future[PlanResult]:
        with self.lock:
            if self.fail_submits > 0:
                self.fail_submits -= 1
                raise RuntimeError("queue full")
            fut: Future[PlanResult] = Future()
            self.submitted.append((scenario, fut))
        if self.auto:
            fut.set_running_or_notify_cancel()
            fut.set_result(straight_result(scenario))
        return fut

    def start(self, i: int) -> None:
        """Mark solve i as running (it can no longer be cancelled)."""
        self.submitted[i][1].set_running_or_notify_cancel()

    def finish(self, i: int, status: str = "optimal") -> None:
        scn, fut = self.submitted[i]
        if not fut.running():
            fut.set_running_or_notify_cancel()
        fut.set_result(straight_result(scn, status, lateral=float(i)))


def check_library_contract(lib: Any, builtin_id: str, scenario: Scenario) -> None:
    """What every :class:`app.designer.seams.ScenarioLibrary` must do, whatever stores it.

    ``builtin_id`` names a read-only built-in holding ``scenario``.
    """
    from app.designer.seams import LibraryConflictError, LibraryReadOnlyError, ScenarioLibrary

    assert isinstance(lib, ScenarioLibrary)
    entries = {e.id: e for e in lib.list_entries()}
    assert entries[builtin_id].builtin and entries[builtin_id].revision == 1
    assert lib.get(builtin_id).scenario.name == scenario.name
    item = lib.save_new(scenario)
    assert (item.revision, item.builtin) == (1, False)
    item2 = lib.put(item.id, scenario.model_copy(update={"name": "edited"}), base_revision=1)
    assert item2.revision == 2 and lib.get(item.id).scenario.name == "edited"
    assert lib.get(item.id, 1).scenario.name == scenario.name  # nothing is overwritten
    with pytest.raises(LibraryConflictError):
        lib.put(item.id, scenario, base_revision=1)  # someone saved revision 2 in between
    with pytest.raises(LibraryReadOnlyError):
        lib.put(builtin_id, scenario, base_revision=1)
    with pytest.raises(KeyError):
        lib.get("no-such-id")
    mine = lib.save_new(scenario, owner_key="key-of-tab-a")
    assert lib.owns(mine.id, "key-of-tab-a") is True
    assert lib.owns(mine.id, "key-of-tab-b") is False and lib.owns(mine.id, "") is False
    assert lib.owns(item.id, "key-of-tab-a") is None  # saved without a key: nobody's
    assert lib.owns(builtin_id, "key-of-tab-a") is None


WAIT_CEILING_S = 300.0
"""Waits are for conditions; the ceiling only ends a test that would otherwise hang, so it is
generous enough for a loaded 2-core machine."""


def wait_for(cond: Callable[[], object], timeout: float = WAIT_CEILING_S) -> None:
    """Poll ``cond`` until it holds; fail after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.005)
