"""A live drag through the server, as a browser does it: latency first.

A wire client (viser 1.1.1's protocol) drags an obstacle's gizmo while the follow step is held on
a gate: the pointer events that arrive meanwhile are coalesced (the next step is planned for the
newest pose, never for the ones in between), the newest step's path is drawn, a step still
running at release never replaces the full plan, and the last path drawn is the full plan of the
final position.  The heat-map waits while a drag goes on (its pass never holds up the path).
No timing assertions: every wait is for a condition.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Future
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from app.designer import geometry as geo
from app.designer.model import Replanner
from app.designer.seams import FileLibrary
from app.designer.server import DesignerServer
from app.designer.view import ClientDesigner, coalesce_pointer_updates
from planner import PlanResult, Scenario

from .conftest import SCENARIOS, WAIT_CEILING_S, straight_result, wait_for
from .viser_wire import WireParticipant

OID = "static_car_3"
PATH = "/plan/level2"


def _obstacle_y(scenario: Scenario) -> float:
    return float(scenario.obstacle(OID).position[1])


def full_plan_of(scenario: Scenario) -> PlanResult:
    """The fake full plan: a straight path whose offset encodes the obstacle's position."""
    return straight_result(scenario, lateral=100.0 + _obstacle_y(scenario))


def follow_path_of(scenario: Scenario) -> PlanResult:
    res = straight_result(scenario, lateral=_obstacle_y(scenario))
    res.info["phase"] = "following"
    return res


def ribbon_of(result: PlanResult) -> np.ndarray:
    l2 = result.level2.states
    v, _f = geo.ribbon(l2[:, 0], l2[:, 1], 0.7, 0.11)
    return np.asarray(v, dtype=np.float32).reshape(-1, 3)


class Planner:
    """Full plans finish at once (the path encodes the layout); records each ``previous``."""

    def __init__(self) -> None:
        self.calls: list[tuple[Scenario, PlanResult | None]] = []

    def __call__(self, scenario: Scenario, previous: PlanResult | None = None) -> Future[PlanResult]:
        self.calls.append((scenario, previous))
        fut: Future[PlanResult] = Future()
        fut.set_running_or_notify_cancel()
        fut.set_result(full_plan_of(scenario))
        return fut


class GatedFollow:
    """A follow step that waits while ``gate`` is clear; records the layouts it was called for."""

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.gate.set()
        self.started: list[float] = []
        self.finished: list[float] = []

    def __call__(self, scenario: Scenario, previous: PlanResult) -> PlanResult:
        self.started.append(_obstacle_y(scenario))
        assert self.gate.wait(WAIT_CEILING_S)
        res = follow_path_of(scenario)
        self.finished.append(_obstacle_y(scenario))
        return res


class PathLog(WireParticipant):
    """A wire participant that keeps every path it is sent, in order."""

    def __init__(self, url: str) -> None:
        super().__init__(url)
        self.paths: list[np.ndarray] = []

    def _apply(self, m: dict[str, Any], now: float) -> None:
        super()._apply(m, now)
        if m.get("name") == PATH:
            props = m.get("updates") if m.get("type") == "SceneNodeUpdateMessage" else m.get("props")
            if props and "vertices" in props:
                self.paths.append(np.asarray(props["vertices"], dtype=np.float32).reshape(-1, 3).copy())


@pytest.fixture
def served() -> Iterator[tuple[DesignerServer, Planner, GatedFollow, str]]:
    planner, follow = Planner(), GatedFollow()
    server = DesignerServer(planner, FileLibrary(SCENARIOS), port=0, follow=follow)
    port = server.start()
    yield server, planner, follow, f"ws://127.0.0.1:{port}"
    follow.gate.set()
    server.stop()


def _index(paths: list[np.ndarray], path: np.ndarray) -> int:
    """Index of the last entry of ``paths`` equal to ``path`` (-1: never sent)."""
    hits = [i for i, p in enumerate(paths) if p.shape == path.shape and np.allclose(p, path, atol=1e-4)]
    return hits[-1] if hits else -1


def test_a_drag_follows_the_newest_pose_and_ends_on_the_full_plan(
        served: tuple[DesignerServer, Planner, GatedFollow, str]) -> None:
    server, planner, follow, url = served
    n = 20

    async def run() -> None:
        p = PathLog(url)
        await p.connect()
        await p.wait_for(lambda q: PATH in q.scene and f"/obs/{OID}" in q.scene, WAIT_CEILING_S)
        wait_for(lambda: len(server.clients) == 1)
        cd = next(iter(server.clients.values()))
        wait_for(lambda: cd.replanner.state.current)
        sc0 = cd.session.scenario
        x0, y0 = sc0.obstacle(OID).position
        ys = [y0 - 0.25 * (k + 1) for k in range(n)]
        name, owner = f"/obs/{OID}", p.scene[f"/obs/{OID}"].get("owner", "")
        wxyz = list(geo.yaw_wxyz(sc0.obstacle(OID).heading))

        async def pose(y: float) -> None:
            await p.send({"type": "TransformControlsUpdateMessage", "name": name, "wxyz": wxyz,
                          "position": [x0, y, 0.0], "owner": owner})

        def at(y: float) -> bool:
            return math.isclose(_obstacle_y(cd.session.scenario), y, abs_tol=1e-9)

        # ---- the first pointer event starts a step, which hangs; the other n - 1 come in meanwhile
        follow.gate.clear()
        await p.send({"type": "TransformControlsDragStartMessage", "name": name, "owner": owner})
        await pose(ys[0])
        wait_for(lambda: len(follow.started) == 1)
        for y in ys[1:]:
            await pose(y)
        wait_for(lambda: at(ys[-1]))  # every pointer event has been handled
        follow.gate.set()
        wait_for(lambda: len(follow.finished) == 2)
        # coalesced: after the step of the first pose, the newest; none of the poses in between
        assert follow.started == pytest.approx([ys[0], ys[-1]])
        newest = ribbon_of(follow_path_of(cd.session.scenario))
        await p.wait_for(lambda q: _index(q.paths, newest) >= 0, WAIT_CEILING_S)
        for y in ys[1:-1]:  # no path of a pose in between was ever drawn
            between = sc0.model_copy(deep=True)
            between.obstacle(OID).position = (x0, y)
            assert _index(p.paths, ribbon_of(follow_path_of(between))) == -1
        stepped = len(p.paths)

        # ---- two more poses: the step of the first still runs, the second waits, when the pointer is released
        follow.gate.clear()
        y_mid, y_end = ys[-1] - 0.25, ys[-1] - 0.5
        await pose(y_mid)
        wait_for(lambda: len(follow.started) == 3)
        await pose(y_end)
        wait_for(lambda: at(y_end))
        await p.send({"type": "TransformControlsDragEndMessage", "name": name, "owner": owner})
        wait_for(lambda: at(y_end) and cd.replanner.state.current and cd.ctx.dragging is None)
        final = cd.session.scenario
        converged = ribbon_of(full_plan_of(final))
        await p.wait_for(lambda q: _index(q.paths, converged) >= 0, WAIT_CEILING_S)
        # the release's full plan started from the newest step shown, not from the plan before the drag
        last_scenario, previous = planner.calls[-1]
        assert _obstacle_y(last_scenario) == pytest.approx(y_end)
        assert previous is not None and previous.info.get("phase") == "following"
        shown = final.model_copy(deep=True)
        shown.obstacle(OID).position = (x0, ys[-1])
        assert np.allclose(previous.level2.states, follow_path_of(shown).level2.states)

        discarded = cd.replanner.state.discarded
        follow.gate.set()  # the late step ends after the full plan: it must not be drawn
        wait_for(lambda: len(follow.finished) >= 3 and cd.replanner.state.discarded > discarded)
        cd.ctx.message("barrier")  # sent after anything the late step could have caused
        await p.wait_for(lambda q: any("barrier" in m for m in q.markdown()), WAIT_CEILING_S)
        assert follow.started[2:] == pytest.approx([y_mid])  # the waiting step was dropped at the release
        assert _index(p.paths, converged) == len(p.paths) - 1  # the last path drawn is the full plan
        assert np.allclose(p.vertices(PATH), converged, atol=1e-4)
        assert len(p.paths) > stepped
        await p.close()

    asyncio.run(run())


def test_pointer_updates_coalesce_to_the_newest_pose() -> None:
    g = object()
    items = [("a", g, "start", 0, 0, 0), ("a", g, "update", 1, 0, 0), ("a", g, "update", 2, 0, 0),
             ("b", g, "update", 5, 0, 0), ("a", g, "update", 3, 0, 0), ("a", g, "update", 4, 0, 0),
             ("a", g, "end", 4, 0, 0), ("a", g, "update", 9, 0, 0)]
    out = coalesce_pointer_updates(items)
    assert [(o[0], o[2], o[3]) for o in out] == [("a", "start", 0), ("a", "update", 2), ("b", "update", 5),
                                                 ("a", "update", 4), ("a", "end", 4), ("a", "update", 9)]


def _render_queue(dragging: str | None, heat_drawn_at: float) -> Any:
    """What :meth:`ClientDesigner._next_dirty` reads, without a connection."""
    return SimpleNamespace(_cv=threading.Condition(), _dirty=set(), _closed=False,
                           ctx=SimpleNamespace(dragging=dragging), _heat_at=heat_drawn_at)


def test_the_heat_map_never_holds_up_the_path() -> None:
    q = _render_queue(dragging="static_car_3", heat_drawn_at=time.monotonic())
    ClientDesigner._mark(q, "scenario")  # type: ignore[arg-type]
    ClientDesigner._mark(q, "plan")  # type: ignore[arg-type]
    assert q._dirty == {"scenario", "plan", "heat"}
    assert ClientDesigner._next_dirty(q) == {"scenario", "plan"}  # type: ignore[arg-type]  # the path first
    assert q._dirty == {"heat"}  # the heat-map waits (it was just drawn and the drag goes on)
    q.ctx.dragging = None  # released: the heat-map is drawn next, alone
    assert ClientDesigner._next_dirty(q) == {"heat"}  # type: ignore[arg-type]
    assert q._dirty == set()
    ClientDesigner._mark(q, "selection")  # type: ignore[arg-type]
    assert q._dirty == {"selection"}  # what the heat-map does not depend on does not redraw it
    q2 = _render_queue(dragging="static_car_3", heat_drawn_at=-math.inf)
    ClientDesigner._mark(q2, "time")  # type: ignore[arg-type]
    assert ClientDesigner._next_dirty(q2) == {"time"}  # type: ignore[arg-type]
    assert ClientDesigner._next_dirty(q2) == {"heat"}  # type: ignore[arg-type]  # during a drag, when due


def test_a_release_plans_from_the_newest_step(scn1: Scenario) -> None:
    planner, follow = Planner(), GatedFollow()
    rp = Replanner(planner, follow=follow)
    rp.request(scn1)
    wait_for(lambda: rp.state.current)
    moved = scn1.model_copy(deep=True)
    moved.obstacle(OID).position = (30.0, -1.0)
    g = rp.follow(moved)
    wait_for(lambda: rp.state.result_generation == g)
    rp.request(moved)
    wait_for(lambda: len(planner.calls) == 2 and rp.state.current)
    assert planner.calls[1][1] is not None and planner.calls[1][1].info.get("phase") == "following"
    rp.request(moved)  # after the converged plan, the next edit plans from it
    wait_for(lambda: len(planner.calls) == 3)
    assert planner.calls[2][1] is not None and "phase" not in planner.calls[2][1].info
    rp.close()
