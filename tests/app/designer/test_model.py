"""DesignSession (working copy, validation, undo/redo) and Replanner (latest-wins), without a browser."""

from __future__ import annotations

import math

import pytest

from app.designer.model import DesignSession, RateLimiter, Replanner
from app.designer.seams import FileLibrary
from planner import Scenario

from .conftest import SCENARIOS, FakePlanner, check_library_contract


def _pos(s: Scenario, oid: str) -> tuple[float, float]:
    return tuple(s.obstacle(oid).position)  # type: ignore[return-value]


# ------------------------------------------------------------------ editing and history

def test_edit_undo_redo_restores_exact_states(scn1: Scenario) -> None:
    s = DesignSession(scn1)
    before = s.data()
    assert s.set_obstacle("bus", length=10.0)
    assert s.set_severity("pedestrian", 200.0)
    assert s.scenario.obstacle("bus").length == 10.0
    assert s.scenario.severity_table["pedestrian"] == 200.0
    assert s.undo() == "severity pedestrian = 200"
    assert s.scenario.severity_table["pedestrian"] == 40.0
    assert s.scenario.obstacle("bus").length == 10.0
    assert s.undo() == "bus: length"
    assert s.data() == before
    assert not s.can_undo and s.undo() is None
    assert s.redo() == "bus: length"
    assert s.scenario.obstacle("bus").length == 10.0
    # a new edit clears the redo stack
    assert s.set_epsilon(0.05)
    assert not s.can_redo and s.redo() is None


def test_drag_is_one_history_entry_and_moves_relative_to_start(scn1: Scenario) -> None:
    s = DesignSession(scn1)
    x0, y0 = _pos(scn1, "pedestrian_1")
    s.move_obstacle("pedestrian_1", 0.0, 0.0, 0.0, "start")
    for k in range(1, 6):
        assert s.move_obstacle("pedestrian_1", 0.5 * k, -0.2 * k, 0.0, "update")
    assert s.move_obstacle("pedestrian_1", 3.0, -1.0, math.pi / 2, "end")
    x, y = _pos(s.scenario, "pedestrian_1")
    assert (x, y) == pytest.approx((x0 + 3.0, y0 - 1.0))
    assert s.scenario.obstacle("pedestrian_1").heading == pytest.approx(math.pi / 2)
    assert s.undo() == "move pedestrian_1"
    assert _pos(s.scenario, "pedestrian_1") == pytest.approx((x0, y0))
    assert not s.can_undo


def test_drag_of_trajectory_obstacle_shifts_the_whole_trajectory(scn1: Scenario) -> None:
    data = scn1.to_json_dict()
    data["obstacles"].append({"id": "walker", "kind": "pedestrian", "trajectory": [[0, 10, 5, 0], [3, 13, 5, 0]]})
    s = DesignSession(Scenario.model_validate(data))
    s.move_obstacle("walker", 1.0, 2.0, 0.0, "end")
    tr = s.scenario.obstacle("walker").trajectory
    assert tr is not None and [p[1:3] for p in tr] == [(11.0, 7.0), (14.0, 7.0)]


@pytest.mark.parametrize(
    ("values", "expected"),
    [
        ({"length": -1.0}, "obstacle 'bus' length: Input should be greater than or equal to 0.01"),
        ({"fuzziness": 0.0}, "obstacle 'bus' fuzziness: Input should be greater than or equal to 0.001"),
        ({"speed": 500.0}, "obstacle 'bus' speed: Input should be less than or equal to 70"),
        ({"severity": -3.0}, "obstacle 'bus' severity: Input should be greater than or equal to 0"),
        ({"length": float("nan")}, "obstacle 'bus' length: must be a finite number"),
        ({"colour": "red"}, "unknown field 'colour'"),
    ],
)
def test_bad_editor_values_are_refused_with_a_clear_message(scn1: Scenario, values: dict, expected: str) -> None:
    s = DesignSession(scn1)
    before = s.data()
    out = s.set_obstacle("bus", **values)
    assert not out.ok
    assert any(expected in e for e in out.errors), out.errors
    assert s.data() == before and not s.can_undo


def test_bad_severity_and_horizon_values(scn1: Scenario) -> None:
    s = DesignSession(scn1)
    out = s.set_severity("car", -5.0)
    assert not out and "severity value of car" in out.errors[0] and "greater than or equal to 0" in out.errors[0]
    out = s.set_horizon(duration=40.0)
    assert not out and out.errors[0].startswith("horizon.duration:")
    out = s.set_severity("dragon", 5.0)
    assert not out and "unknown kind 'dragon'" in out.errors[0]
    assert not s.can_undo


def test_circle_keeps_length_equal_width_and_kind_change(scn1: Scenario) -> None:
    s = DesignSession(scn1)
    assert s.set_obstacle("pedestrian_1", width=1.2)
    o = s.scenario.obstacle("pedestrian_1")
    assert (o.length, o.width) == (1.2, 1.2)
    assert s.set_obstacle("pedestrian_1", kind="bicycle", shape="rectangle", length=1.8, width=0.6)
    o = s.scenario.obstacle("pedestrian_1")
    assert (o.kind.value, o.shape, o.length, o.width) == ("bicycle", "rectangle", 1.8, 0.6)


def test_add_delete_presets_footprint(scn1: Scenario) -> None:
    s = DesignSession(scn1)
    n = len(scn1.obstacles)
    out, oid = s.add_obstacle("pedestrian", (35.0, 0.0))
    assert out and oid == "pedestrian_3"
    o = s.scenario.obstacle(oid)
    assert o.shape == "circle" and o.length == o.width == 0.6
    out, oid2 = s.add_obstacle("pedestrian", (36.0, 0.0))
    assert oid2 == "pedestrian_4"
    assert s.delete_obstacle("bus") and len(s.scenario.obstacles) == n + 1
    assert not s.delete_obstacle("bus").ok
    assert s.apply_preset("setting_2") and s.scenario.severity_table["pedestrian"] == 200.0
    assert not s.apply_preset("setting_9").ok
    assert s.set_footprint("point") and s.scenario.ego.footprint == "point"
    assert not s.set_footprint("square").ok
    assert s.add_obstacle("dragon", (0, 0))[0].errors[0].startswith("unknown kind")


def test_sessions_from_one_library_are_isolated() -> None:
    lib = FileLibrary(SCENARIOS)
    a = DesignSession(lib.get("scenario1").scenario, ("scenario1", 1, True))
    b = DesignSession(lib.get("scenario1").scenario, ("scenario1", 1, True))
    assert a.move_obstacle("pedestrian_1", 5.0, 0.0, 0.0, "end")
    assert a.set_severity("car", 99.0)
    assert _pos(a.scenario, "pedestrian_1") != _pos(b.scenario, "pedestrian_1")
    assert b.scenario.severity_table["car"] == 20.0
    assert lib.get("scenario1").scenario.severity_table["car"] == 20.0
    assert _pos(lib.get("scenario1").scenario, "pedestrian_1") == _pos(b.scenario, "pedestrian_1")


def test_library_saves_revisions_and_detects_conflicts(scn1: Scenario) -> None:
    lib = FileLibrary(SCENARIOS)
    assert {e.id for e in lib.list_entries()} >= {"scenario1", "scenario2", "scenario2_child"}
    check_library_contract(lib, "scenario1", scn1)


# ------------------------------------------------------------------ latest-wins re-planning

def test_stale_result_is_never_applied(scn1: Scenario) -> None:
    fake = FakePlanner()
    states = []
    rp = Replanner(fake, states.append)
    g1 = rp.request(scn1)
    fake.start(0)  # solve 1 runs: cannot be cancelled
    s = DesignSession(scn1)
    s.set_severity("car", 50.0)
    g2 = rp.request(s.scenario)
    assert g2 == g1 + 1
    assert len(fake.submitted) == 1  # one solve in flight per session: the newest waits
    fake.finish(0)  # the stale result arrives
    assert rp.state.result is None and rp.state.status == "busy" and rp.state.discarded == 1
    assert len(fake.submitted) == 2 and fake.submitted[1][0].severity_table["car"] == 50.0
    fake.finish(1)
    st = rp.state
    assert st.status == "optimal" and st.current and st.result_generation == g2
    # it is the result of solve 2 (the fake shifts solve i sideways by i metres), not of solve 1
    assert st.result is not None and st.result.level2.states[0, 1] == pytest.approx(scn1.ego.position[1] - 1.0)
    # every state ever published with a result carries the generation it was solved for
    assert all(x.result is None or x.result_generation in (0, g2) for x in states)


def test_queued_solve_of_superseded_edit_is_cancelled(scn1: Scenario) -> None:
    fake = FakePlanner()
    rp = Replanner(fake)
    rp.request(scn1)  # queued, not running
    rp.request(scn1)
    rp.request(scn1)
    # each newer request cancelled the queued future and submitted itself
    assert [f.cancelled() for _, f in fake.submitted] == [True, True, False]
    fake.finish(2)
    assert rp.state.current and rp.state.generation == 3


def test_latest_wins_with_a_slow_real_thread_planner(scn1: Scenario) -> None:
    import threading
    import time
    from concurrent.futures import ThreadPoolExecutor

    from .conftest import straight_result

    pool = ThreadPoolExecutor(1)
    calls: list[float] = []
    edited = threading.Event()  # the first solve lasts until every edit has been made

    def slow(scenario: Scenario, previous=None):
        def run():
            calls.append(scenario.severity_table["car"])
            edited.wait(5.0)
            return straight_result(scenario, lateral=scenario.severity_table["car"])
        return pool.submit(run)

    rp = Replanner(slow)
    s = DesignSession(scn1)
    for v in (21.0, 22.0, 23.0, 24.0, 25.0):
        s.set_severity("car", v)
        rp.request(s.scenario)
        time.sleep(0.03)
    edited.set()
    st = rp.wait_current(5.0)
    assert st.result is not None and st.result.level2.states[0, 1] == pytest.approx(scn1.ego.position[1] - 25.0)
    assert calls[0] == 21.0 and calls[-1] == 25.0 and len(calls) < 5  # intermediate edits were skipped
    pool.shutdown()


def test_failed_and_best_effort_plans_are_reported(scn1: Scenario) -> None:
    fake = FakePlanner()
    rp = Replanner(fake)
    rp.request(scn1)
    fake.finish(0, status="best_effort")
    assert rp.state.status == "best_effort" and rp.state.current
    rp.request(scn1)
    fake.finish(1, status="failed")
    assert rp.state.status == "failed"
    rp.request(scn1)
    fake.submitted[2][1].set_running_or_notify_cancel()
    fake.submitted[2][1].set_exception(ValueError("boom"))
    assert rp.state.status == "error" and "boom" in rp.state.message and rp.state.result is None


def test_full_pool_is_retried_with_the_newest_edit(scn1: Scenario) -> None:
    fake = FakePlanner(auto=True, fail_submits=1)
    rp = Replanner(fake, retry_delay_s=0.05)
    rp.request(scn1)
    assert rp.state.status == "busy" and "planner busy" in rp.state.message
    st = rp.wait_current(2.0)
    assert st.status == "optimal" and len(fake.submitted) == 1


def test_rate_limiter_bounds_drag_replans() -> None:
    now = [0.0]
    rl = RateLimiter(0.5, clock=lambda: now[0])
    fired = 0
    for _ in range(100):  # 100 drag updates over 2 s
        fired += rl.ready()
        now[0] += 0.02
    assert fired == 4


def test_static_page_needs_no_internet_and_embeds_the_viser_port() -> None:
    import re

    from .conftest import ROOT

    html = (ROOT / "static" / "index.html").read_text(encoding="utf-8")
    assert not re.search(r"""(src|href)\s*=\s*["']https?://""", html), "no CDN or external resource"
    assert "?websocket=" in html and "viser_port" in html and 'href="/docs"' in html


def test_no_op_edit_records_nothing(scn1: Scenario) -> None:
    s = DesignSession(scn1)
    seen = []
    s.on_change(lambda _s, label: seen.append(label))
    assert s.set_severity("car", 20.0)  # already 20
    assert s.set_obstacle("bus", length=12.0)
    assert not s.can_undo and seen == [] and s.version == 0
