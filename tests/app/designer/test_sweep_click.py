"""The Sweep tab's clickable map: squares in the 3D scene, one per cell, coloured as the picture;
a click on a planned square loads that cell (as "Load this cell" does), a click on one not planned
yet changes nothing and says so; over viser's own wire protocol a click in one tab loads into that
tab only."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser

from app.designer.panels import sweep_panels
from app.designer.panels.sweep import UNPLANNED, SweepPanel, board_texture, square_colors
from app.designer.seams import FileLibrary
from app.designer.server import DesignerServer
from app.designer.sweeping import InlineExecutor, SweepRunner
from planner.model.presets import ObstacleKind
from planner.studies.sweep_cells import plan_block
from tests.planner.studies.test_sweep import tiny

from .conftest import FakePlanner
from .test_sweep_compare import CEILING_S, OPTIONS, GatedExecutor, Harness, inline_runner
from .viser_wire import WireParticipant


class FirstCellThenWait(GatedExecutor):
    """Plans the sweep's first cell, then nothing until released (a sweep caught half-way)."""

    name = "first-cell"

    def run(self, scenario: Any, spec: Any, blocks: Any, options: Any, on_cell: Any, cancel: Any) -> None:
        for rec in plan_block(scenario, spec, blocks[0], options, worker="t", cancelled=cancel.is_set):
            on_cell(rec)
            break
        super().run(scenario, spec, blocks, options, on_cell, cancel)


def _two_by_two(panel: SweepPanel) -> None:
    for c in panel.count:
        c.value = 2


def test_clicking_a_square_loads_that_cell_and_frames_it(server: viser.ViserServer) -> None:
    h = Harness(server, FakePlanner(auto=True), tiny())
    panel: SweepPanel = h.add(SweepPanel(h.ctx, inline_runner()))
    try:
        _two_by_two(panel)
        job = panel.start_sweep()
        assert job is not None
        h.until(lambda: not job.running and panel.map_cells == 4 and panel._tiles is not None
                and len(panel._tiles[2]) > 0)
        h.render()
        board = panel.board
        assert board.squares is not None and board.shape == (2, 2)
        colors, legend = square_colors(job.snapshot(), "dominant")
        assert np.array_equal(board.squares.image, board_texture(colors, (2, 2)))  # the picture's colours ...
        assert tuple(board.squares.image[60, 60]) == tuple(colors[3])  # cell (1, 1): second column, second row
        assert not (colors == np.array(UNPLANNED)).all(axis=1).any()
        assert all(text for text, _rgb in legend)
        for k in range(4):  # square k is cell np.unravel_index(k, shape): axis 1 across, axis 2 up
            i, j = np.unravel_index(k, (2, 2))
            c = board.square_center(k)
            x0 = board.square_center(0)
            assert (np.dot(c - x0, board.pose.rotation[:, 0]) > 0) == (i == 1)
            assert (np.dot(c - x0, board.pose.rotation[:, 1]) > 0) == (j == 1)
        k = 2  # axis-1 value 200, axis-2 value 10
        rec = job.cells[(1, 0)]
        before = h.session.version
        # the board's own click handler, as viser calls it for a click on square k
        assert board.targets is not None
        n = board.pose.rotation[:, 2]
        origin = board.square_center(k) + 30.0 * n
        board._clicked(type("E", (), {"instance_index": k, "ray_origin": tuple(origin), "ray_direction": tuple(-n)})())
        sc = h.session.scenario
        assert h.session.version == before + 1 and h.session.can_undo
        assert sc.severity_table[ObstacleKind.PEDESTRIAN] == rec.values[0] == 200.0
        assert sc.obstacle("ped").severity == rec.values[1] == 10.0
        assert h.session.undo_label() is not None and "sweep cell" in h.session.undo_label()
        h.render()
        assert board._ring.visible and tuple(board._ring.position) == pytest.approx(
            tuple(board.pose.local(tuple(board.square_center(k)))), abs=1e-6)  # the loaded cell is framed
        assert panel._path_node is not None and panel._path_node.visible
        assert "Loaded" in panel.pick_note.content and str(panel.cell.value).startswith("C pedestrian = 200")
        # without an instance index the click's ray names the square (slanted, off its centre)
        c = board.square_center(1)
        origin = c + 5.0 * n + 0.3 * board.pose.tile * board.pose.rotation[:, 1]
        assert board.index_at(tuple(origin), tuple(-n + 0.01 * board.pose.rotation[:, 0])) == 1
        assert board.index_at(tuple(c + 5.0 * n + 40.0 * board.pose.rotation[:, 0]), tuple(-n)) is None
    finally:
        h.close()


def test_a_click_on_a_square_not_planned_yet_changes_nothing_and_says_so(server: viser.ViserServer) -> None:
    ex = FirstCellThenWait()
    h = Harness(server, FakePlanner(auto=True), tiny())
    panel: SweepPanel = h.add(SweepPanel(h.ctx, SweepRunner(lambda: ex, options=OPTIONS)))
    try:
        _two_by_two(panel)
        job = panel.start_sweep()
        assert job is not None
        h.until(lambda: len(job.cells) == 1 and panel._tiles is not None and panel.board.squares is not None)
        h.render()
        (planned,) = job.cells
        k_planned = int(np.ravel_multi_index(planned, job.spec.shape))
        grey = [k for k in range(4) if k != k_planned]
        assert all(tuple(panel.board._colors[k]) == UNPLANNED for k in grey)
        assert not np.array_equal(panel.board._colors[k_planned], UNPLANNED)
        before, scenario = h.session.version, h.session.scenario
        for k in grey:
            assert not panel.click_cell(k)
            assert h.session.version == before and h.session.scenario == scenario
            assert "not planned yet" in panel.pick_note.content and panel.pick_note.visible
            assert "not planned yet" in h.messages[-1]
        h.render()
        assert not panel.board._ring.visible  # nothing loaded, nothing framed
        assert not panel.click_cell(None) and "not a square" in panel.pick_note.content
        assert panel.click_cell(k_planned) and h.session.version == before + 1
        ex.gate.set()
        h.until(lambda: not job.running)
    finally:
        ex.gate.set()
        h.close()


# ---------------------------------------------------------------------------------- over the wire
def _gui_uuid(p: WireParticipant, label: str, nth: int = 0) -> str:
    found = [u for u, m in p.gui.items() if m["props"].get("label") == label]
    assert len(found) > nth, (label, sorted({str(m["props"].get("label")) for m in p.gui.values()}))
    return found[nth]


@pytest.fixture
def designer(tmp_path: Path) -> Iterator[tuple[DesignerServer, str]]:
    (tmp_path / "tiny.json").write_text(json.dumps(tiny().to_json_dict()))
    runner = SweepRunner(InlineExecutor, options=OPTIONS)
    ds = DesignerServer(FakePlanner(auto=True), FileLibrary(tmp_path), port=0, default_scenario="tiny",
                        panels=sweep_panels(runner))
    port = ds.start()
    yield ds, f"ws://127.0.0.1:{port}"
    ds.stop()


def test_a_click_over_the_wire_loads_the_cell_into_that_tab_only(designer: tuple[DesignerServer, str]) -> None:
    ds, url = designer
    asyncio.run(_wire(ds, url))


async def _until(pred: Any) -> None:
    deadline = time.monotonic() + CEILING_S
    while not pred():
        assert time.monotonic() < deadline, "condition not met in time"
        await asyncio.sleep(0.02)


async def _wire(ds: DesignerServer, url: str) -> None:
    a, b = WireParticipant(url), WireParticipant(url)
    await a.connect()
    await a.wait_for(lambda p: "/plan/level2" in p.scene and any(
        m["props"].get("label") == "Start sweep" for m in p.gui.values()), CEILING_S)
    await b.connect()
    await b.wait_for(lambda p: "/plan/level2" in p.scene, CEILING_S)
    await _until(lambda: len(ds.clients) == 2)
    owner_a = a.scene["/plan/level2"]["owner"]
    sa = ds.clients[int(owner_a)]
    sb = next(c for cid, c in ds.clients.items() if c is not sa)
    panel_a = next(p for p in sa.panels if isinstance(p, SweepPanel))
    for nth in (0, 1):  # both axes: 2 values
        await a.send({"type": "GuiUpdateMessage", "uuid": _gui_uuid(a, "values", nth), "updates": {"value": 2}})
    await _until(lambda: [int(c.value) for c in panel_a.count] == [2, 2])
    await a.send({"type": "GuiUpdateMessage", "uuid": _gui_uuid(a, "Start sweep"), "updates": {"value": True}})
    await _until(lambda: panel_a.job is not None and not panel_a.job.running)
    name = "/sweep/map/squares"

    def coloured(p: WireParticipant) -> bool:  # every square coloured, and A's browser has that texture
        node, cols = p.scene.get(name), panel_a.board._colors
        return node is not None and cols is not None and not (cols == np.array(UNPLANNED)).all(axis=1).any() \
            and bytes(node["props"]["_data"]) == bytes(panel_a.board.squares._data)

    await a.wait_for(coloured, CEILING_S)  # the map filled in, in A's browser
    assert name not in b.scene  # B started nothing and sees no map
    job = panel_a.job
    assert job is not None
    rec = job.cells[(1, 1)]
    version_b, scenario_b = sb.session.version, sb.session.scenario
    before = sa.session.version
    board = panel_a.board
    n = board.pose.rotation[:, 2]
    origin = board.square_center(3) + 20.0 * n
    target = "/sweep/map/targets"  # what the browser sends for a click on square 3 (cell (1, 1))
    await a.send({"type": "SceneNodeClickMessage", "name": target, "instance_index": 3,
                  "ray_origin": [float(v) for v in origin], "ray_direction": [float(v) for v in -n],
                  "screen_pos": [0.5, 0.5], "modifier": None, "owner": a.scene[target].get("owner", "")})
    await _until(lambda: sa.session.version > before)
    sc = sa.session.scenario
    assert sc.severity_table[ObstacleKind.PEDESTRIAN] == rec.values[0] == 200.0
    assert sc.obstacle("ped").severity == rec.values[1] == 200.0
    ring = tuple(panel_a.board.pose.local(tuple(panel_a.board.square_center(3))))
    await a.wait_for(lambda p: p.positions.get("/sweep/map/picked") == pytest.approx(ring, abs=1e-4), CEILING_S)
    assert sb.session.version == version_b and sb.session.scenario == scenario_b  # B's copy untouched
    await a.close()
    await b.close()


def test_a_one_axis_sweep_is_one_row_of_squares(server: viser.ViserServer) -> None:
    h = Harness(server, FakePlanner(auto=True), tiny())
    panel: SweepPanel = h.add(SweepPanel(h.ctx, inline_runner()))
    try:
        panel.set_axis(1, "(none: one axis)")
        panel.count[0].value = 3
        job = panel.start_sweep()
        assert job is not None and job.spec.shape == (3,)
        h.until(lambda: not job.running and panel._tiles is not None and len(panel._tiles[1]) == 3
                and panel.board.squares is not None)
        h.render()
        assert panel.board.shape == (3, 1) and panel.board.squares.image.shape[:2] == (40, 120)
        rec = job.cells[(1,)]
        assert panel.click_cell(1)
        assert h.session.scenario.severity_table[ObstacleKind.PEDESTRIAN] == rec.values[0] == 105.0
    finally:
        h.close()
