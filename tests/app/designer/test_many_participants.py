"""A room on one server: twelve participants speaking viser's own wire protocol (no browser).

Each gets its own scene and plan; one's edits never appear in another's scene; a participant that
stops reading (a frozen tab) does not stall the others; disconnects free their sessions; the first
plans of one scenario are one solve, and the scene is sent before the plan.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from app.designer import geometry as geo
from app.designer.seams import FileLibrary, LocalPlanner
from app.designer.server import DesignerServer

from .conftest import SCENARIOS
from .viser_wire import WireParticipant

N = 12
CEILING_S = 240.0  # waits for conditions, not timing: a loaded 2-core machine may be slow


@pytest.fixture
def room() -> Iterator[tuple[DesignerServer, str]]:
    planner = LocalPlanner(workers=1, queue_limit=32, time_budget_s=300.0)
    server = DesignerServer(planner, FileLibrary(SCENARIOS), port=0)
    port = server.start()
    yield server, f"ws://127.0.0.1:{port}"
    server.stop()
    planner.shutdown()


def _has_plan(p: WireParticipant) -> bool:
    return "/plan/level2" in p.scene


def _path(p: WireParticipant) -> np.ndarray:
    v = p.vertices("/plan/level2")
    assert v is not None
    return v


async def _until(pred: Any, timeout: float = CEILING_S) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "condition not met in time"
        await asyncio.sleep(0.05)


@pytest.mark.slow
def test_a_room_of_participants(room: tuple[DesignerServer, str]) -> None:
    server, url = room
    asyncio.run(_room(server, url))


async def _room(server: DesignerServer, url: str) -> None:
    ps = [WireParticipant(url) for _ in range(N)]
    await asyncio.gather(*(p.connect() for p in ps))
    await asyncio.gather(*(p.wait_for(_has_plan, CEILING_S) for p in ps))
    await _until(lambda: len(server.clients) == N)
    sessions = list(server.clients.values())
    # the render thread notes its timestamps as it hands the messages over: a fast reader may have
    # them before the note is written
    await _until(lambda: all("first_plan_sent" in c.timeline for c in sessions))

    # the heat-map has its own render pass after the plan (the path is not held up by it): wait for it
    await asyncio.gather(*(p.wait_for(lambda q: "/heatmap" in q.scene, CEILING_S) for p in ps))

    # ---- everyone has a whole scene and its first plan; the plans were one solve; scene before plan
    assert server.plans.solves == 1, server.plans.solves
    for p in ps:
        assert {"/map/ground", "/ego", "/obs/static_car_3", "/heatmap"} <= set(p.scene)
        assert p.arrivals["/obs/static_car_3"] <= p.arrivals["/plan/level2"]
    for c in sessions:
        assert c.timeline["scene_sent"] <= c.timeline["first_plan_sent"]
    first = _path(ps[0])
    assert all(np.array_equal(_path(p), first) for p in ps)

    # ---- one frozen tab: it keeps dragging (so the server has plenty to send it) but reads nothing
    frozen, editor, others = ps[0], ps[1], ps[2:]
    frozen.freeze()
    name = "/obs/static_car_3"
    wxyz = tuple(geo.yaw_wxyz(math.pi))
    x0, y0 = server.library.get("scenario1").scenario.obstacle("static_car_3").position
    for k in range(3):
        await frozen.drag(name, [(x0, y0 - 0.5 * j - k, 0.0) for j in range(1, 4)], wxyz, pause_s=0.02)

    # ---- the editor moves the collision partner out of the lane: its path changes, nobody else's
    session_of = {id(p): s for p, s in zip(ps, _sessions_by_connect_order(server, ps), strict=True)}
    before = {id(p): _path(p).copy() for p in others}
    ed = session_of[id(editor)]
    gen0 = ed.replanner.generation
    await editor.drag(name, [(x0, y0 - 0.9 * j, 0.0) for j in range(1, 5)], wxyz)
    await _until(lambda: ed.replanner.generation > gen0 and ed.replanner.state.current
                 and ed.replanner.state.status != "busy")
    assert ed.session.scenario.obstacle("static_car_3").position == pytest.approx((x0, y0 - 3.6), abs=1e-6)
    await editor.wait_for(lambda p: not np.array_equal(_path(p), first), CEILING_S)
    await asyncio.sleep(0)  # the others' sockets had every chance to receive a leak
    for p in others:
        s = session_of[id(p)]
        assert s.session.scenario.obstacle("static_car_3").position == pytest.approx((x0, y0))
        assert np.array_equal(_path(p), before[id(p)])
        assert p.positions.get(name, (x0, y0, 0.0))[1] == pytest.approx(y0)

    # ---- the frozen tab stalled nobody: a third participant edits and gets its plan meanwhile
    other = others[0]
    so = session_of[id(other)]
    gen1 = so.replanner.generation
    await other.drag(name, [(x0, y0 + 0.5 * j, 0.0) for j in range(1, 3)], wxyz)
    await _until(lambda: so.replanner.generation > gen1 and so.replanner.state.current)
    await other.wait_for(lambda p: not np.array_equal(_path(p), before[id(p)]), CEILING_S)

    # ---- disconnects free their sessions (the frozen one included)
    leaving = ps[:6]
    await asyncio.gather(*(p.close() for p in leaving))
    await _until(lambda: len(server.clients) == N - len(leaving))
    for p in leaving:
        assert session_of[id(p)].closed
    await asyncio.gather(*(p.close() for p in ps[6:]))
    await _until(lambda: not server.clients)


def _sessions_by_connect_order(server: DesignerServer, ps: list[WireParticipant]) -> list[Any]:
    """The server's sessions in the participants' order: viser numbers connections as they open,
    and each participant's ``client_id`` is learned from the owner stamp of its own scene nodes."""
    by_owner = {str(cid): c for cid, c in server.clients.items()}
    return [by_owner[p.scene["/obs/static_car_3"]["owner"]] for p in ps]
