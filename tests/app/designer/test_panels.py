"""The designer's parts below the browser: schema-derived widget limits, the per-thread quiet
guard, label stacking and first-view framing, and the follow steps of a drag (latency first)."""

from __future__ import annotations

import math
import threading

import pytest
from pydantic import ValidationError

from app.designer import geometry as geo
from app.designer import limits as lim
from app.designer.model import Replanner
from app.designer.panels.base import Quiet
from planner import PlanResult, Scenario
from planner.model.scenario import Horizon

from .conftest import FakePlanner, straight_result, wait_for


@pytest.mark.parametrize(("limits", "step"), [(lim.HORIZON_DURATION, 0.1), (lim.OBSTACLE_LENGTH, 0.05),
                                              (lim.OBSTACLE_FUZZINESS, 0.05), (lim.EPSILON, 0.005),
                                              (lim.SEVERITY_VALUE, 1.0), (lim.HORIZON_STEPS, 1.0)])
def test_widget_limits_are_what_the_model_accepts(limits: lim.Limits, step: float) -> None:
    lo, hi = limits.widget(step)
    assert limits.accepts(lo) and limits.accepts(hi)
    assert not limits.accepts(lo - step) and not limits.accepts(hi + step)


def test_the_horizon_widget_goes_as_low_as_the_model() -> None:
    lo, _hi = lim.HORIZON_DURATION.widget(0.1)
    assert lo == pytest.approx(0.1)  # the model says "> 0"; the old widget stopped at 0.5
    Horizon(duration=lo, steps=30)
    with pytest.raises(ValidationError):
        Horizon(duration=0.0, steps=30)


def test_quiet_is_per_thread() -> None:
    q = Quiet()
    seen: list[bool] = []
    with q():
        assert q.active
        t = threading.Thread(target=lambda: seen.append(q.active))  # a participant's edit meanwhile
        t.start()
        t.join()
    assert seen == [False] and not q.active


def test_close_obstacles_share_one_label_placed_at_their_centre() -> None:
    pts = [(0.0, 0.0), (30.0, 0.0), (3.0, 0.0), (6.0, 0.0), (40.0, 0.0), (33.9, 0.0)]
    groups = geo.label_groups(pts, radius=4.0)
    assert groups == [[0, 2, 3], [1, 5], [4]]  # 0 and 3 are 6 m apart, joined through 2
    assert geo.group_anchor(pts, groups[0]) == 2 and geo.group_anchor(pts, [4]) == 4


def test_first_view_frames_the_ego_and_what_it_can_reach() -> None:
    reach = 30.0
    (px, py, pz), (lx, ly, lz) = geo.frame_view((0.0, 0.0), 0.0, reach, [(20.0, 3.0), (25.0, -4.0), (300.0, 0.0)])
    assert px < 0.0 < pz and lz == 0.0  # from behind the ego and above the street
    assert 0.0 < lx < reach  # looking at the reachable stretch, not at the far obstacle
    fov = 1.0
    dist = math.dist((px, py, pz), (lx, ly, lz))
    assert dist * math.tan(fov / 2) >= 0.5 * reach  # half the box fits in half the view


class GatedFollow:
    """A follow step the test releases, to order it against full plans."""

    def __init__(self) -> None:
        self.calls: list[tuple[Scenario, threading.Event, list[PlanResult]]] = []
        self.lock = threading.Lock()

    def __call__(self, scenario: Scenario, previous: PlanResult) -> PlanResult:
        gate = threading.Event()
        box: list[PlanResult] = []
        with self.lock:
            self.calls.append((scenario, gate, box))
        gate.wait(10)
        res = straight_result(scenario, lateral=7.0)
        res.info["phase"] = "following"
        box.append(res)
        return res


def test_follow_steps_show_and_a_stale_full_plan_never_overwrites_them(scn1: Scenario) -> None:
    planner, follow = FakePlanner(), GatedFollow()
    rp = Replanner(planner, follow=follow)
    rp.request(scn1)
    planner.finish(0)
    wait_for(lambda: rp.state.current)
    moved = scn1.model_copy(update={"epsilon": 0.02})
    g_full = rp.request(moved)  # a full plan starts (e.g. a severity edit) ...
    planner.start(1)
    g_step = rp.follow(moved)  # ... then a drag moves on
    assert g_step > g_full
    wait_for(lambda: len(follow.calls) == 1)
    follow.calls[0][1].set()
    wait_for(lambda: rp.state.result_generation == g_step)
    assert rp.state.current and rp.state.result is not None
    assert rp.state.result.info["phase"] == "following"
    planner.finish(1)  # the older full plan ends late: dropped
    wait_for(lambda: rp.state.discarded >= 1)
    assert rp.state.result.info["phase"] == "following" and rp.state.result_generation == g_step
    g_end = rp.request(moved)  # release: the full plan replaces the step
    planner.finish(2)
    wait_for(lambda: rp.state.result_generation == g_end)
    assert rp.state.current and rp.state.result.info.get("phase", "converged") == "converged"
    rp.close()


def test_a_late_follow_step_never_overwrites_the_full_plan(scn1: Scenario) -> None:
    planner, follow = FakePlanner(auto=True), GatedFollow()
    rp = Replanner(planner, follow=follow)
    rp.request(scn1)
    wait_for(lambda: rp.state.current)
    rp.follow(scn1)
    wait_for(lambda: len(follow.calls) == 1)
    g_end = rp.request(scn1)  # released before the step finished
    wait_for(lambda: rp.state.result_generation == g_end)
    follow.calls[0][1].set()
    wait_for(lambda: bool(follow.calls[0][2]))
    wait_for(lambda: rp.state.discarded >= 1)
    assert rp.state.result_generation == g_end
    assert rp.state.result is not None and "phase" not in rp.state.result.info
    rp.close()


def test_without_a_follow_step_drags_replan_in_full(scn1: Scenario) -> None:
    rp = Replanner(FakePlanner(auto=True))
    assert not rp.can_follow  # the view then re-plans in full at most every drag_replan_interval_s


@pytest.mark.slow
def test_a_tab_saves_its_own_versions_and_only_the_token_saves_over_others(scn1: Scenario) -> None:
    """CSPLAN_API_TOKEN set: every tab saves new scenarios of its own and saves over those; saving
    over another's scenario waits for the facilitator's token, entered once in the tab."""
    import viser

    from app.designer.panels.base import set_value
    from app.designer.seams import FileLibrary
    from app.designer.server import DesignerServer

    from .conftest import SCENARIOS
    from .viser_wire import WireParticipant

    calls: list[str | None] = []
    clients: list[str] = []

    def check(token: str, client: str) -> bool:
        calls.append(token)
        clients.append(client)
        return token == "s3cret"

    server = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, write_check=check)
    port = server.start()
    try:
        import asyncio

        async def join() -> WireParticipant:
            p = WireParticipant(f"ws://127.0.0.1:{port}")
            await p.connect()
            await p.wait_for(lambda q: "/plan/level2" in q.scene, 60)
            return p

        p = asyncio.run(join())
        wait_for(lambda: len(server.clients) == 1)
        cd = next(iter(server.clients.values()))
        lib = cd.library_panel
        assert not lib.unlocked and not lib.save.disabled
        assert not lib.may_save_over()[0] and "built-in" in lib.may_save_over()[1]
        lib._save()  # the built-in's own name: two entries alike
        assert "has a scenario named" in lib.msg.content and len(server.library.list_entries()) == len(
            list(SCENARIOS.glob("*.json")))
        set_value(lib.name, "  ")
        lib._save()
        assert "give it a name" in lib.msg.content
        set_value(lib.name, "Ann: the bus at C = 5")
        lib._save()
        mine = cd.session.source
        assert mine is not None and server.library.get(mine[0]).scenario.name == "Ann: the bus at C = 5"
        assert cd.session.scenario.name == "Ann: the bus at C = 5"  # the working copy carries it too
        assert lib.may_save_over() == (True, "")  # its own: no token needed
        lib._save_over()
        assert server.library.get(mine[0]).revision == 2

        theirs = server.library.save_new(scn1.model_copy(update={"name": "the facilitator's"}), owner_key="other")
        assert lib._adopt(theirs.scenario, (theirs.id, 1, False))
        ok, why = lib.may_save_over()
        assert not ok and "another tab" in why and "token" in why
        lib._save_over()
        assert "Not saved" in lib.msg.content and server.library.get(theirs.id).revision == 1
        lib.token.value = "wrong"
        lib._unlock()
        assert not lib.unlocked and "Wrong token" in lib.lock_note.content
        from app.security import TooManyGuesses

        def locked_out(token: str, client: str) -> bool:
            raise TooManyGuesses(3.0)

        lib.write_check, kept = locked_out, lib.write_check
        lib.token.value = "s3cret"
        lib._unlock()  # this address guessed too often: even the right token waits
        assert not lib.unlocked and "try again in 3 s" in lib.lock_note.content and lib.token.value == ""
        lib.write_check = kept
        lib.token.value = "s3cret"
        lib._unlock()
        assert lib.unlocked and lib.token.value == ""
        assert calls == ["wrong", "s3cret"] and clients == ["127.0.0.1", "127.0.0.1"]  # the tab's address
        assert lib.may_save_over() == (True, "")
        lib._save_over()
        assert server.library.get(theirs.id).revision == 2
        assert server.library.get(theirs.id, 1).scenario.name == "the facilitator's"  # revision 1 stays
        assert isinstance(viser.__version__, str) and p.windows > 0
    finally:
        server.stop()


@pytest.mark.parametrize(("moved", "says_stays"), [(True, False), (False, True), (None, False)])
def test_the_header_says_when_a_follow_step_keeps_the_path(scn1: Scenario, moved: bool | None,
                                                           says_stays: bool) -> None:
    from types import SimpleNamespace

    from app.designer.model import PlanState
    from app.designer.panels.results import HeaderPanel

    res = straight_result(scn1)
    res.info["phase"] = "following"
    if moved is not None:
        res.info["path_moved"] = moved
    state = PlanState("optimal", 3, 3, res)
    header = HeaderPanel(SimpleNamespace(replanner=SimpleNamespace(state=state)))  # type: ignore[arg-type]
    header.busy, header.status = SimpleNamespace(visible=False), SimpleNamespace(content="")
    header.render({"plan"})
    assert "FOLLOWING your drag" in header.status.content
    assert ("the path stays" in header.status.content) == says_stays
