"""Participants who leave take their sessions with them.

Clients come and go over viser's own wire protocol: one of them leaves with a price-of-caution
sweep running, one with a comparison being planned, one while its session is still being built.
Afterwards nothing of theirs is left on the server: no session, panel, re-planner or viser client
handle (freed without Python's automatic collector, which is off here: it runs its full pass
only when it pleases), no thread, no entry in the server's registries, no solve queued and no
sweep holding the server's sweep slot.
"""

from __future__ import annotations

import asyncio
import gc
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import viser

from app.designer.model import DesignSession, Replanner
from app.designer.panels import sweep_panels
from app.designer.panels.base import Panel, PanelContext
from app.designer.panels.caution import CautionPanel
from app.designer.seams import FileLibrary, LibraryItem
from app.designer.server import DesignerServer
from app.designer.sweeping import SweepBusyError, SweepJob, SweepRunner
from app.designer.view import ClientDesigner
from planner.studies.sweep_spec import validate_sweep

from .conftest import SCENARIOS, WAIT_CEILING_S, FakePlanner
from .test_sweep_compare import GatedExecutor
from .viser_wire import WireParticipant

N = 4
SESSION_TYPES: tuple[type, ...] = (ClientDesigner, DesignSession, Replanner, PanelContext, Panel, viser.ClientHandle)


class GatedLibrary(FileLibrary):
    """The built-in scenarios; while ``hold`` is set, ``get`` waits for ``gate`` (a session caught
    while the server builds it: the first thing it does is read the scenario it starts with)."""

    def __init__(self, folder: Path) -> None:
        super().__init__(folder)
        self.hold = threading.Event()
        self.gate = threading.Event()
        self.waiting = threading.Event()

    def get(self, scenario_id: str, revision: int | None = None) -> LibraryItem:
        if self.hold.is_set():
            self.waiting.set()
            assert self.gate.wait(WAIT_CEILING_S), "the test never opened the gate"
        return super().get(scenario_id, revision)


class OtherTab:
    """Another participant's tab, to the sweep runner."""


@pytest.fixture
def no_automatic_gc() -> Iterator[None]:
    gc.collect()  # what earlier tests left
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _alive(besides: set[int] | None = None) -> dict[str, int]:
    """How many objects of each session type exist (listing them collects nothing), leaving out
    those whose ids are in ``besides`` (what earlier tests in this process still hold)."""
    counts = dict.fromkeys((t.__name__ for t in SESSION_TYPES), 0)
    for o in gc.get_objects():
        for t in SESSION_TYPES:
            if isinstance(o, t) and (besides is None or id(o) not in besides):
                counts[t.__name__] += 1
    return counts


def _alive_ids() -> set[int]:
    """The ids of the session objects alive now."""
    return {id(o) for o in gc.get_objects() if isinstance(o, SESSION_TYPES)}


def _designer_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t.name.startswith("designer-") and t.name != "designer-collect"}


def _gui_uuid(p: WireParticipant, label: str) -> str:
    found = [u for u, m in p.gui.items() if m["props"].get("label") == label]
    assert found, (label, sorted({str(m["props"].get("label")) for m in p.gui.values()}))
    return found[0]


def _full(p: WireParticipant) -> bool:
    """The whole page arrived: scene, heat-map, plan and the Results tab's buttons."""
    labels = {m["props"].get("label") for m in p.gui.values()}
    return {"/plan/level2", "/heatmap"} <= set(p.scene) and "Plan J1 and J2 against ε" in labels


async def _until(pred: Any) -> None:
    deadline = time.monotonic() + WAIT_CEILING_S
    while not pred():
        assert time.monotonic() < deadline, "condition not met in time"
        await asyncio.sleep(0.02)


def test_clients_that_left_leave_nothing_behind(no_automatic_gc: None) -> None:
    planner = FakePlanner()
    library = GatedLibrary(SCENARIOS)
    sweeps = GatedExecutor()  # plans nothing until cancelled
    runner = SweepRunner(lambda: sweeps, max_running=1)
    ds = DesignerServer(planner, library, port=0, panels=sweep_panels(runner))
    # what earlier tests in this process still hold (another test's designer may be shutting down)
    earlier, threads_before = _alive_ids(), _designer_threads()
    url = f"ws://127.0.0.1:{ds.start()}"
    try:
        asyncio.run(_come_and_go(ds, url, planner, library))
        assert ds.collector.wait_idle(WAIT_CEILING_S)
        assert not ds.clients and ds.server is not None and not ds.server.get_clients()
        assert not any(_alive(earlier).values()), ("sessions of clients that left are still alive",
                                                   _alive(earlier))
        assert ds.collector.given_up == 0
        asyncio.run(_until(lambda: _designer_threads() <= threads_before))
        assert all(f.cancelled() or f.done() for _s, f in planner.submitted), "a solve of a tab that left is queued"
        assert planner.submitted[-1][1].cancelled()  # the comparison's plan B
        scenario = library.get("scenario1").scenario
        spec = validate_sweep(scenario, {"axes": [{"path": "epsilon", "values": [0.01, 0.1]}]})
        try:  # the sweep of the tab that left no longer holds the server's only sweep slot
            job = runner.start(OtherTab(), scenario, spec, "sweep", lambda _j: None, lambda _j: None)
        except SweepBusyError as err:
            pytest.fail(f"the sweep of a tab that left still runs: {err}")
        job.cancel()
        assert job.done.wait(WAIT_CEILING_S)
    finally:
        ds.stop()


async def _come_and_go(ds: DesignerServer, url: str, planner: FakePlanner, library: GatedLibrary) -> None:
    ps = [WireParticipant(url) for _ in range(N)]
    await asyncio.gather(*(p.connect() for p in ps))
    await _until(lambda: len(ds.clients) == N and len(planner.submitted) == 1)
    planner.finish(0)  # the first plans of one scenario are one solve
    await asyncio.gather(*(p.wait_for(_full, WAIT_CEILING_S) for p in ps))
    job = await _sweep_and_compare(ds, ps, planner)

    library.hold.set()  # the next client leaves while the server builds its session
    late = WireParticipant(url)
    await late.connect()
    await _until(library.waiting.is_set)
    await late.close()
    await _until(lambda: ds.server is not None and len(ds.server.get_clients()) == N)
    library.gate.set()

    await asyncio.gather(*(p.close() for p in ps))
    await _until(lambda: ds.collector.received == N + 1)  # every session was handed over to be freed
    assert job.token.is_set()  # the sweep was cancelled with its tab


async def _sweep_and_compare(ds: DesignerServer, ps: list[WireParticipant], planner: FakePlanner) -> SweepJob:
    """The first participant starts a price-of-caution sweep, the second a comparison (its plan B
    stays queued); the sweep's job."""
    by_owner = {str(cid): c for cid, c in ds.clients.items()}
    sweeper, comparer = (by_owner[p.scene["/plan/level2"]["owner"]] for p in ps[:2])
    caution = next(p for p in sweeper.panels if isinstance(p, CautionPanel))
    await ps[0].send({"type": "GuiUpdateMessage", "uuid": _gui_uuid(ps[0], "Plan J1 and J2 against ε"),
                      "updates": {"value": True}})
    await _until(lambda: caution.job is not None and caution.job.running)
    await ps[1].send({"type": "GuiUpdateMessage", "uuid": _gui_uuid(ps[1], "Compare"), "updates": {"value": True}})
    await _until(lambda: len(planner.submitted) == 2)
    assert comparer.plans.pending == 1
    assert caution.job is not None
    return caution.job
