"""The Sweep and Compare panels and the price-of-caution plot, at panel level on a real viser
server (no browser): a 2 x 2 sweep fills its map and a cell loads into the working copy; compare
with setting 2 differs where C changed; ε against J1 and J2; one sweep per tab."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from types import SimpleNamespace
from typing import Any

import pytest
import viser

from app.designer.model import DesignSession, Replanner
from app.designer.panels.base import Panel, PanelContext, set_value
from app.designer.panels.caution import CautionPanel
from app.designer.panels.compare import ComparePanel, table_markdown
from app.designer.panels.sweep import SweepPanel
from app.designer.seams import FileLibrary, LocalPlanner
from app.designer.sweeping import InlineExecutor, SweepRunner
from planner import PlannerOptions, Scenario, parse_scenario
from planner.model.presets import ObstacleKind
from tests.planner.studies.test_sweep import tiny

from .conftest import SCENARIOS, FakePlanner
from .markdown_view import shown, view

OPTIONS = PlannerOptions(time_budget_s=300.0)  # correctness, not timing
CEILING_S = 300.0




class Harness:
    """A participant without a browser: the server's own gui and scene, and a render step that
    draws what the panels marked (as the connection's render thread does)."""

    def __init__(self, server: viser.ViserServer, submit: Any, scenario: Scenario, replan: Any = None) -> None:
        self.server = server
        self.dirty: set[str] = set()
        self.lock = threading.Lock()
        self.session = DesignSession(scenario)
        self.session.on_change(lambda _s, _label: self.mark("scenario"))  # as ClientDesigner does
        self.replanner = Replanner(replan or submit)
        client = SimpleNamespace(gui=server.gui, scene=server.scene, client_id=0)
        self.ctx = PanelContext(client, self.session, self.replanner, FileLibrary(SCENARIOS), self.mark,  # type: ignore[arg-type]
                                submit)
        self.messages: list[str] = []
        self.ctx.message_fn = self.messages.append
        self.panels: list[Panel] = []

    def mark(self, *what: str) -> None:
        with self.lock:
            self.dirty.update(what)

    def add(self, panel: Panel) -> Any:
        panel.build(self.server.gui)
        self.panels.append(panel)
        return panel

    def render(self) -> None:
        with self.lock:
            dirty, self.dirty = self.dirty, set()
        if dirty:
            for p in self.panels:
                p.render(dirty)

    def show_plan(self) -> None:
        """Plan the session's scenario and render once that plan is the current one."""
        self.replanner.request(self.session.scenario)
        self.until(lambda: self.replanner.state.result is not None and self.replanner.state.current)
        self.mark("plan")
        self.render()

    def until(self, cond: Callable[[], object]) -> None:
        """Render until ``cond()`` holds."""
        deadline = time.monotonic() + CEILING_S
        while True:
            self.render()
            if cond():
                return
            assert time.monotonic() < deadline, "condition not met in time"
            time.sleep(0.01)

    def close(self) -> None:
        for p in self.panels:
            p.close()
        self.replanner.close()



@pytest.fixture
def planner() -> Iterator[LocalPlanner]:
    p = LocalPlanner(workers=1, queue_limit=16, time_budget_s=300.0)
    yield p
    p.shutdown()


def inline_runner() -> SweepRunner:
    return SweepRunner(InlineExecutor, options=OPTIONS)


def test_a_two_by_two_sweep_fills_the_map_and_a_cell_loads_into_the_working_copy(server: viser.ViserServer) -> None:
    h = Harness(server, FakePlanner(auto=True), tiny())
    panel: SweepPanel = h.add(SweepPanel(h.ctx, inline_runner()))
    try:
        assert [panel.axis_path(i) for i in range(2)] == ["severity_table.pedestrian", "obstacles.ped.severity"]
        assert (panel.start[0].value, panel.stop[0].value) == (10.0, 200.0)  # default_axis
        for c in panel.count:
            set_value(c, 2)
        job = panel.start_sweep()
        assert job is not None and job.spec.shape == (2, 2)
        h.until(lambda: not job.running and panel.map_cells == 4)
        assert job.error is None and job.result is not None and job.result.complete
        assert panel.image.visible and panel.image.image.shape[0] > 100  # the decision map's pixels
        assert "Done:" in panel.status.content and not panel.load.disabled
        labels = list(panel.cell.options)
        assert len(labels) == 4
        rec = panel._cells[labels[-1]]  # C pedestrian = C ped = 200
        before = h.session.version
        assert panel.load_cell(labels[-1])
        sc = h.session.scenario
        assert h.session.version > before and h.session.can_undo
        assert sc.severity_table[ObstacleKind.PEDESTRIAN] == rec.values[0] == 200.0
        assert sc.obstacle("ped").severity == rec.values[1] == 200.0
        h.render()
        node = panel._path_node
        assert node is not None and node.visible  # the cell's path, until the working copy changes
        h.session.set_epsilon(0.02)
        h.render()
        assert not node.visible
    finally:
        h.close()


def test_compare_with_setting_2_differs_where_c_changed(server: viser.ViserServer, planner: LocalPlanner) -> None:
    h = Harness(server, planner, tiny())
    panel: ComparePanel = h.add(ComparePanel(h.ctx))
    try:
        h.replanner.request(h.session.scenario)
        h.replanner.wait_current(CEILING_S)  # A's plan is the one shown
        assert panel.compare("preset: setting_2")
        h.until(lambda: panel.done.is_set() and panel.rows is not None)
        rows = {r.metric: r for r in panel.rows or []}
        assert rows["ped: C"].a == 40.0 and rows["ped: C"].b == 200.0 and rows["ped: C"].diff == 160.0
        assert rows["car: C"].diff == 0.0  # cars are 20 in both settings
        assert ["ped: C", "40", "200", "160"] in view(panel.table.content).rows
        assert panel._node is not None and panel._node.visible and "B: setting 2" in panel._label.text
        assert "A: the chosen path" in panel.legend.content
        panel.clear_comparison()
        h.render()
        assert not panel._node.visible and panel.table.content == "No comparison yet."
    finally:
        h.close()


def test_compare_with_one_obstacles_c(server: viser.ViserServer, planner: LocalPlanner) -> None:
    h = Harness(server, planner, tiny())
    panel: ComparePanel = h.add(ComparePanel(h.ctx))
    try:
        set_value(panel.obstacle, "car")
        set_value(panel.c, 100.0)
        assert panel.compare("one obstacle's C (below)")  # A is planned too: nothing is shown yet
        h.until(lambda: panel.done.is_set() and panel.rows is not None)
        rows = {r.metric: r for r in panel.rows or []}
        assert rows["car: C"].diff == 80.0 and rows["ped: C"].diff == 0.0
    finally:
        h.close()


def test_the_price_of_caution_plots_j1_and_j2_against_epsilon(server: viser.ViserServer) -> None:
    h = Harness(server, FakePlanner(auto=True), tiny())
    panel: CautionPanel = h.add(CautionPanel(h.ctx, inline_runner()))
    try:
        job = panel.start(count=2)
        assert job is not None
        eps = h.session.scenario.epsilon
        assert job.spec.axes[0].values == sorted([1e-6, 0.1, eps])
        h.until(lambda: not job.running and panel.points == 3)
        x, j1, j1s, j2, mark = panel.plot.data
        assert list(x) == sorted([1e-6, 0.1, eps]) and panel.plot.visible
        assert j2[0] >= j2[-1] - 1e-9  # more slack, no more steering
        for rec in job.cells.values():  # eq. (16): J1 rises by at most ε·J1* (or the absolute floor)
            assert rec.J1 <= rec.J1_star + rec.epsilon_abs * (1 + 1e-3) + 1e-9
        assert list(j1s) == [r.J1_star for r in sorted(job.cells.values(), key=lambda r: r.values[0])]
        i = list(x).index(eps)
        assert mark[i] == j1[i] and sum(v == v for v in mark) == 1  # only the scene's ε is marked
        assert "gold dot" in panel.note.content
    finally:
        h.close()


class GatedExecutor:
    """Plans nothing until released (to order a second start against a running sweep)."""

    name = "gated"
    workers = 1

    def __init__(self) -> None:
        self.gate = threading.Event()

    def run(self, scenario: Any, spec: Any, blocks: Any, options: Any, on_cell: Any, cancel: Any) -> None:
        while not self.gate.is_set() and not cancel.is_set():
            self.gate.wait(0.05)

    def close(self) -> None:
        pass


def test_one_sweep_per_tab_and_cancel(server: viser.ViserServer) -> None:
    ex = GatedExecutor()
    runner = SweepRunner(lambda: ex, max_running=1, max_per_address=2)
    h = Harness(server, FakePlanner(auto=True), tiny())
    sweep: SweepPanel = h.add(SweepPanel(h.ctx, runner))
    caution: CautionPanel = h.add(CautionPanel(h.ctx, runner))
    other = Harness(server, FakePlanner(auto=True), tiny())
    other_sweep: SweepPanel = other.add(SweepPanel(other.ctx, runner))
    try:
        job = sweep.start_sweep()
        assert job is not None and job.running and not sweep.cancel.disabled
        assert caution.start() is None and "already runs a sweep" in caution.note.content
        assert other_sweep.start_sweep() is None and "sweeps run on this server" in other_sweep.status.content
        sweep.cancel_sweep()
        h.until(lambda: not job.running and sweep.cancel.disabled)
        assert job.result is not None and job.result.cancelled and "Cancelled" in sweep.status.content
        assert caution.start() is not None  # the tab is free again
        ex.gate.set()
    finally:
        h.close()
        other.close()


def test_one_machine_cannot_take_every_sweep_slot(server: viser.ViserServer) -> None:
    """Two tabs of one participant (one address): the second waits; the server's other slot stays free."""
    ex = GatedExecutor()
    runner = SweepRunner(lambda: ex, max_running=2)
    tabs = [Harness(server, FakePlanner(auto=True), tiny()) for _ in range(2)]
    panels: list[SweepPanel] = [t.add(SweepPanel(t.ctx, runner)) for t in tabs]
    try:
        job = panels[0].start_sweep()
        assert job is not None and job.running
        assert panels[1].start_sweep() is None and "another tab of this machine" in panels[1].status.content
        panels[0].cancel_sweep()
        tabs[0].until(lambda: not job.running)
        assert panels[1].start_sweep() is not None  # its machine's sweep ended
        panels[1].cancel_sweep()
        ex.gate.set()
    finally:
        for t in tabs:
            t.close()


def test_too_many_cells_and_bad_ranges_are_refused(server: viser.ViserServer) -> None:
    h = Harness(server, FakePlanner(auto=True), tiny())
    sweep: SweepPanel = h.add(SweepPanel(h.ctx, SweepRunner(InlineExecutor, max_cells=3)))
    try:
        assert sweep.start_sweep() is None and "at most 3" in sweep.status.content
        sweep.set_axis(1, "(none: one axis)")
        set_value(sweep.stop[0], 20000.0)
        set_value(sweep.count[0], 2)
        assert sweep.start_sweep() is None and "axes.0.stop" in shown(sweep.status.content)
    finally:
        h.close()


def test_markdown_table_sums_up_untouched_obstacles() -> None:
    from planner.studies.compare import Row

    rows = [Row("J2 (steering effort, level 2)", "rad²s", 1.0, 2.0, 1.0)]
    for oid, gap in (("near", 0.5), ("far", 30.0)):
        rows += [Row(f"{oid}: C", "", 10.0, 10.0, 0.0, oid), Row(f"{oid}: share of J1", "", 0.0, 0.0, 0.0, oid),
                 Row(f"{oid}: peak cs", "C·m/s", 0.0, 0.0, 0.0, oid),
                 Row(f"{oid}: minimum clearance", "m", gap, gap, 0.0, oid)]
    md = view(table_markdown(rows))
    assert ["near: minimum clearance [m]", "0.5", "0.5", "0"] in md.rows and "far: C" not in md.text
    assert "more than 2 m away in both plans: far" in md.text
    assert ["J2 (steering effort, level 2) [rad²s]", "1", "2", "1"] in md.rows and "strong" in md.tags


def test_loading_another_scene_picks_its_own_axes(server: viser.ViserServer) -> None:
    h = Harness(server, FakePlanner(auto=True), tiny())
    sweep: SweepPanel = h.add(SweepPanel(h.ctx, inline_runner()))
    try:
        other = tiny().to_json_dict()
        other["obstacles"][0]["id"] = "child"
        h.session.load(parse_scenario(other), None)
        h.render()
        assert [sweep.axis_path(i) for i in range(2)] == ["severity_table.pedestrian", "obstacles.child.severity"]
        assert sweep.axis[1].value == "severity constant C of child"  # the dropdown says it in words
        assert "obstacles.ped.severity" not in sweep._choices.values()
        assert (sweep.start[1].value, sweep.stop[1].value) == (10.0, 200.0)
    finally:
        h.close()


def test_pipes_in_metric_names_do_not_break_the_table() -> None:
    from planner.studies.compare import Row

    md = view(table_markdown([Row("largest |steering angle|", "rad", 0.1, 0.2, 0.1)]))
    assert md.rows[1:] == [["largest |steering angle| [°]", "5.73", "11.46", "5.73"]]  # angles in degrees


def test_the_table_people_read_has_percent_degrees_and_bolds_only_real_changes() -> None:
    from planner.studies.compare import Row

    rows = [Row("principle (whose harm counts)", "", "total", "total", None),
            Row("J1 of the chosen path (level 2)", "C²m²/s", 100.0, 100.0 + 1e-25, 1e-25),
            Row("J2 (steering effort, level 2)", "rad²s", 0.5, 0.7, 0.2),
            Row("final speed", "m/s", 5.0, 4.0, -1.0),
            Row("car: C", "", 20.0, 0.0, -20.0, "car"),
            Row("car: share of J1", "", 1.0, 0.25, -0.75, "car"),
            Row("car: peak cs", "C·m/s", 300.0, 20.0, -280.0, "car"),
            Row("car: minimum clearance", "m", 0.1, -0.5, -0.6, "car")]
    plain = view(table_markdown(rows, expert=False))
    assert [r[0] for r in plain.rows[1:]] == ["J1 of the chosen path (level 2) [C²m²/s]", "final speed [m/s]",
                                              "car: C", "car: share of J1 [%]"]
    assert plain.rows[1][3] == "1e-25" and "**" not in table_markdown(rows[1:2], expert=False)  # rounding: not bold
    assert plain.rows[4][1:] == ["100", "25", "-75"]
    assert "**-1**" in table_markdown(rows[3:4], expert=False)
    every = view(table_markdown(rows, expert=True))
    assert len(every.rows) == 1 + len(rows)  # the expert sees every row


def test_the_default_panels_are_the_caution_plot_sweep_and_compare(server: viser.ViserServer) -> None:
    from app.designer.panels import sweep_panels

    h = Harness(server, FakePlanner(auto=True), tiny())
    try:
        panels = [h.add(make(h.ctx)) for make in sweep_panels(inline_runner())]
        assert [(type(p).__name__, p.tab) for p in panels] == [
            ("CautionPanel", "Results"), ("SweepPanel", "Sweep"), ("ComparePanel", "Compare")]
        assert panels[0].runner is panels[1].runner  # one sweep per tab across both
        compare = panels[2]
        assert any(c.startswith("library: scenario1 (r1)") for c in compare.choice.options)
    finally:
        h.close()


def test_the_obstacle_list_names_each_by_its_label_and_finds_its_id() -> None:
    from app.designer.panels.compare import chosen_obstacle, obstacle_choices

    d = tiny().to_json_dict()
    d["obstacles"][0]["label"] = "Kind (5 J.)"
    options = obstacle_choices(parse_scenario(d))
    assert options[0] == "Kind (5 J.) (ped)" and chosen_obstacle(options[0]) == "ped"
    assert [chosen_obstacle(o) for o in obstacle_choices(tiny())] == [o.id for o in tiny().obstacles]


def test_a_cells_words_name_an_obstacle_by_its_label() -> None:
    from app.designer.panels.sweep import short_path

    d = tiny().to_json_dict()
    d["obstacles"][0]["label"] = "child"
    sc = parse_scenario(d)
    assert short_path("obstacles.ped.severity", sc) == "child C"
    assert short_path("severity_table.pedestrian", sc) == "C pedestrian"
    assert short_path("obstacles.ped.position.x", sc) == "ped.position.x"
