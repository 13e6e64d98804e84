"""The Library tab's CommonRoad import (upload) and export (download), without a browser.

Handle-level: the panel's widgets live on a real ``viser.ViserServer`` (port 0), its context has a
real session and re-planner over a fake planner, and a fake client records downloads and
notifications.  One test uploads over viser's wire, as the web client's upload button does.
"""

from __future__ import annotations

import asyncio
import uuid
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import viser

from app.designer.model import DesignSession, Replanner
from app.designer.panels import library as library_mod
from app.designer.panels.base import PanelContext
from app.designer.panels.library import NO_EXTRA, LibraryPanel
from app.designer.seams import FileLibrary
from planner import Scenario

from .conftest import SCENARIOS, WAIT_CEILING_S, FakePlanner, wait_for
from .markdown_view import shown

pytest.importorskip("commonroad")

DATA = Path(__file__).resolve().parents[2] / "data" / "commonroad"
TUTORIAL = DATA / "ZAM_Tutorial-1_2_T-1.xml"
BENCHMARK = "ZAM_Tutorial-1_1_T-1"
"""The benchmark id inside that file (its name says 1_2)."""


class FakeClient:
    """What the panel uses of a ``viser.ClientHandle``."""

    def __init__(self) -> None:
        self.downloads: list[tuple[str, bytes]] = []
        self.notes: list[SimpleNamespace] = []
        """Every notification shown; a loading one is updated in place when the work ends."""

    def send_file_download(self, filename: str, content: bytes, save_immediately: bool = False) -> None:
        self.downloads.append((filename, content))

    def add_notification(self, title: str, body: str, **kw: Any) -> SimpleNamespace:
        note = SimpleNamespace(title=title, body=body, **kw)
        self.notes.append(note)
        return note



def make_panel(server: viser.ViserServer, scn: Scenario, planner: FakePlanner,
               limits: Any = None) -> tuple[LibraryPanel, FakeClient, Replanner]:
    client = FakeClient()
    rp = Replanner(planner)
    ctx = PanelContext(client, DesignSession(scn, ("scenario1", 1, True)), rp,  # type: ignore[arg-type]
                       FileLibrary(SCENARIOS), lambda *_what: None)
    ctx.limits = limits
    panel = LibraryPanel(ctx)
    panel.build(server.gui)
    return panel, client, rp


def test_a_commonroad_file_imports_into_the_working_copy_and_saves(server: viser.ViserServer,
                                                                   scn1: Scenario) -> None:
    planner = FakePlanner(auto=True)
    panel, client, rp = make_panel(server, scn1, planner)
    loaded: list[Scenario] = []
    panel.on_load.append(loaded.append)
    assert panel.cr_available and not panel.cr_upload.disabled

    sc = panel.import_file(TUTORIAL.name, TUTORIAL.read_bytes())

    assert sc is not None
    work = panel.ctx.session.scenario
    assert work.source is not None and work.source.benchmark_id == BENCHMARK
    assert work.source.file == TUTORIAL.name
    assert len(work.obstacles) == len(sc.obstacles) > 0 and work.map.areas
    assert panel.ctx.session.source is None  # not in the library yet
    assert loaded == [sc] and planner.submitted[-1][0] == work  # planned like a loaded scenario
    assert "planning problem" in panel.cr_summary.content and "imported" in panel.msg.content
    assert [n.title for n in client.notes] == [f"Imported {TUTORIAL.name}"]  # the loading one, updated
    assert not client.notes[0].loading and "planning problem 100" in client.notes[0].body
    assert rp.wait_current(WAIT_CEILING_S).current

    panel.render({"scenario"})  # the Name field takes the imported scenario's name
    assert panel.name.value == work.name
    panel._save()  # the existing save: a new library scenario
    src = panel.ctx.session.source
    assert src is not None and not src[2]
    assert panel.ctx.library.get(src[0]).scenario.source == work.source

    panel.ctx.session.undo()  # the import is undoable like a load
    panel.ctx.session.undo()
    assert panel.ctx.session.scenario.name == scn1.name
    rp.close()


@pytest.mark.parametrize(("name", "data", "says"), [
    ("notes.txt", b"just some text, no XML", "not XML"),
    ("other.xml", b"<osm version='0.6'/>", "not CommonRoad XML"),
    ("empty.xml", b"", "empty"),
])
def test_a_bad_file_says_why_and_leaves_the_working_copy(server: viser.ViserServer, scn1: Scenario,
                                                          name: str, data: bytes, says: str) -> None:
    planner = FakePlanner(auto=True)
    panel, client, rp = make_panel(server, scn1, planner)
    before, version = panel.ctx.session.data, panel.ctx.session.version

    assert panel.import_file(name, data) is None

    assert panel.ctx.session.data == before and panel.ctx.session.version == version
    assert panel.ctx.session.source == ("scenario1", 1, True)
    assert not planner.submitted  # nothing re-planned
    assert panel.msg.content.startswith("! ") and name in shown(panel.msg.content) and says in shown(panel.msg.content)
    (note,) = client.notes
    assert name in note.title and says in note.body and name in note.body and not note.loading
    rp.close()


def test_the_import_is_capped_by_the_service_limits(server: viser.ViserServer, scn1: Scenario) -> None:
    limits = SimpleNamespace(max_duration_s=1.0, max_steps=400, max_obstacles=100, max_body_bytes=1_000_000)
    panel, _client, rp = make_panel(server, scn1, FakePlanner(auto=True), limits)
    sc = panel.import_file(TUTORIAL.name, TUTORIAL.read_bytes())
    assert sc is not None and sc.horizon.duration <= 1.0 + 1e-9

    limits.max_body_bytes = 1024
    assert panel.import_file(TUTORIAL.name, TUTORIAL.read_bytes()) is None
    assert "at most 1024" in panel.msg.content and panel.ctx.session.scenario == sc
    rp.close()


def test_without_the_extra_the_tab_says_so(server: viser.ViserServer, scn1: Scenario,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(library_mod, "commonroad_available", lambda: False)
    panel, _client, rp = make_panel(server, scn1, FakePlanner(auto=True))
    assert panel.cr_upload.disabled and panel.cr_solution.disabled and NO_EXTRA in panel.cr_note.content
    assert panel.import_file(TUTORIAL.name, TUTORIAL.read_bytes()) is None
    assert NO_EXTRA in shown(panel.msg.content) and panel.ctx.session.scenario == scn1
    rp.close()


def test_the_plan_exports_as_commonroad_that_reads_back(server: viser.ViserServer, scn1: Scenario,
                                                        tmp_path: Path) -> None:
    from commonroad.common.solution import CommonRoadSolutionReader

    from planner.io.commonroad import import_commonroad, read_commonroad

    planner = FakePlanner()  # plans finish when the test says so
    panel, client, rp = make_panel(server, scn1, planner)
    sc = panel.import_file(TUTORIAL.name, TUTORIAL.read_bytes())
    assert sc is not None
    panel.render({"plan"})
    assert panel.cr_solution.disabled and panel.cr_scenario.disabled  # no plan yet
    assert "waits for the plan" in panel.cr_note.content
    assert panel.export_commonroad("solution") is None and "no plan" in panel.msg.content
    assert not client.downloads

    planner.finish(len(planner.submitted) - 1)
    assert rp.wait_current(WAIT_CEILING_S).current
    panel.render({"plan"})
    assert not panel.cr_solution.disabled and not panel.cr_scenario.disabled

    solution = panel.export_commonroad("solution")
    assert solution is not None and client.downloads[-1] == (f"solution_{BENCHMARK}.xml", solution)
    path = tmp_path / "solution.xml"
    path.write_bytes(solution)
    sol = CommonRoadSolutionReader.open(str(path))
    assert BENCHMARK in sol.benchmark_id
    states = sol.planning_problem_solutions[0].trajectory.state_list
    traj = rp.state.result.trajectory  # type: ignore[union-attr]
    assert len(states) == len(traj.t)
    assert list(states[-1].position) == pytest.approx(traj.states[-1, :2], abs=1e-6)

    scenario = panel.export_commonroad("scenario")
    assert scenario is not None and client.downloads[-1][0] == f"{BENCHMARK}_planned.xml"
    cr, _problems, _header = read_commonroad(scenario, name="planned.xml")
    assert len(cr.dynamic_obstacles) + len(cr.static_obstacles) == len(sc.obstacles) + 1  # + the planned ego
    again = import_commonroad(scenario, name="planned.xml")
    assert {o.id for o in sc.obstacles} <= {o.id for o in again.obstacles}
    rp.close()


def test_the_upload_button_imports_over_the_wire(scn1: Scenario) -> None:
    """The web client's upload: FileTransferStartUpload + parts to the button → the working copy."""
    from app.designer.server import DesignerServer

    from .viser_wire import WireParticipant

    designer = DesignerServer(FakePlanner(auto=True), FileLibrary(SCENARIOS), port=0, follow=None)
    port = designer.start()
    data = TUTORIAL.read_bytes()
    try:
        async def upload() -> Any:
            p = WireParticipant(f"ws://127.0.0.1:{port}")
            await p.connect()
            await p.wait_for(lambda q: any(e.get("type") == "GuiUploadButtonMessage" for e in q.gui.values()), 60)
            button = next(u for u, e in p.gui.items() if e.get("type") == "GuiUploadButtonMessage")
            tid = str(uuid.uuid4())
            chunk = 64 * 1024
            parts = [data[i:i + chunk] for i in range(0, len(data), chunk)]
            await p.send({"type": "FileTransferStartUpload", "source_component_uuid": button, "transfer_uuid": tid,
                          "filename": TUTORIAL.name, "mime_type": "text/xml", "part_count": len(parts),
                          "size_bytes": len(data)})
            for i, part in enumerate(parts):
                await p.send({"type": "FileTransferPart", "source_component_uuid": button, "transfer_uuid": tid,
                              "part_index": i, "content": part})
            await p.wait_for(lambda q: any("ZAM_Tutorial-1_2_T-1" in m and "planning problem" in m
                                           for m in q.markdown()), 60)
            cd = next(iter(designer.clients.values()))
            await p.close()
            return cd

        cd = asyncio.run(upload())
        wait_for(lambda: cd.session.scenario.source is not None)
        src = cd.session.scenario.source
        assert src is not None and src.benchmark_id == BENCHMARK
    finally:
        designer.stop()


def test_a_paper_scenario_exports_too(server: viser.ViserServer, scn1: Scenario) -> None:
    from planner.io.commonroad import read_commonroad

    planner = FakePlanner(auto=True)
    panel, client, rp = make_panel(server, scn1, planner)
    rp.request(scn1)
    assert rp.wait_current(WAIT_CEILING_S).current
    panel.render({"plan"})
    assert not panel.cr_scenario.disabled
    data = panel.export_commonroad("scenario")
    assert data is not None and "made-up benchmark id" in panel.msg.content
    cr, _problems, _header = read_commonroad(data, name="planned.xml")
    assert len(cr.dynamic_obstacles) + len(cr.static_obstacles) == len(scn1.obstacles) + 1
    assert panel.export_commonroad("solution") is not None and len(client.downloads) == 2
    rp.close()
