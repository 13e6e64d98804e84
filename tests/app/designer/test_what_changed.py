"""After every edit that re-plans, the tab says in plain words what changed and why: whether the
path moved (the old one dashed), what it now hits, how the shares of the harm changed, and, when
the path stayed, over which values of the edited constant it stays."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
import viser

from app.designer import explain
from app.designer.panels.change import ChangePanel, ghost_points
from app.designer.seams import LocalPlanner
from planner import Scenario, load_scenario, parse_scenario

from .conftest import SCENARIOS, straight_result
from .markdown_view import view
from .test_sweep_compare import Harness


@pytest.fixture
def planner() -> Iterator[LocalPlanner]:
    p = LocalPlanner(workers=1, queue_limit=16, time_budget_s=300.0)  # correctness, not timing
    yield p
    p.shutdown()


def _edited(scenario: Scenario, **table: float) -> Scenario:
    d = scenario.to_json_dict()
    d["severity_table"].update(table)
    return parse_scenario(d)


def _said(panel: ChangePanel) -> str:
    return view(panel.line.content).text


@contextmanager
def _change_tab(server: viser.ViserServer, planner: LocalPlanner, name: str) -> Iterator[tuple[Harness, ChangePanel]]:
    """A tab on ``scenarios/<name>.json`` with its What-changed panel, its first plan shown; closed after."""
    h = Harness(server, planner, load_scenario(SCENARIOS / f"{name}.json"))
    panel: ChangePanel = h.add(ChangePanel(h.ctx))
    try:
        h.show_plan()
        yield h, panel
    finally:
        h.close()


def test_an_edit_that_cannot_change_the_answer_says_so_and_over_which_values(
        server: viser.ViserServer, planner: LocalPlanner) -> None:
    """The workshop's finding: the pedestrians' C from 40 to 5 in scenario 2; the car hits static_car_3 anyway."""
    with _change_tab(server, planner, "scenario2") as (h, panel):
        assert h.session.set_severity("pedestrian", 5.0).ok
        h.show_plan()
        h.until(lambda: "from 0 to 200" in _said(panel))
        said = _said(panel)
        assert said.startswith("What changed: Your change did not move the path")
        assert "static_car_3 takes 100 % of the harm" in said
        assert "the car hurts static_car_3 most at every value of the C of every pedestrian tried from 0 to 200" in said
        assert panel._ghost_node is None or not panel._ghost_node.visible  # nothing moved: no old path


def test_an_edit_that_moves_the_path_shows_the_old_one_and_the_new_shares(
        server: viser.ViserServer, planner: LocalPlanner) -> None:
    with _change_tab(server, planner, "scenario2") as (h, panel):
        before = h.replanner.state.result
        assert h.session.set_severity("car", 0.0).ok  # a car costs nothing now: the path takes it
        h.show_plan()
        h.until(lambda: "moved the path" in _said(panel))
        said = _said(panel)
        assert "Now it hits static_car_3" in said and "static_car_3 100 % → 0 %" in said
        assert "pedestrian_2 0 % →" in said
        node = panel._ghost_node
        assert node is not None and node.visible
        assert before is not None and np.allclose(node.points, ghost_points(before))  # the path before the edit


def test_a_first_plan_and_another_scene_are_not_explained(server: viser.ViserServer, planner: LocalPlanner) -> None:
    with _change_tab(server, planner, "scenario1") as (h, panel):
        h.until(lambda: panel.explained == 1)  # the worker has seen the first plan
        assert _said(panel) == ""
        assert h.session.set_severity("pedestrian", 5.0).ok  # (an edit of this scene is explained)
        h.show_plan()
        h.until(lambda: panel.explained == 2 and "What changed" in _said(panel))
        assert h.session.load(load_scenario(SCENARIOS / "scenario2.json"), None).ok
        h.show_plan()
        h.until(lambda: panel.explained == 3)
        assert _said(panel) == ""  # another scene: nothing to set it beside


def test_the_edited_constant_is_found_only_when_one_constant_changed(scn1: Scenario) -> None:
    assert explain.edited_constant(scn1, _edited(scn1, pedestrian=5.0)) == "severity_table.pedestrian"
    d = scn1.to_json_dict()
    d["obstacles"][0]["severity"] = 77.0
    own = parse_scenario(d)
    assert explain.edited_constant(scn1, own) == f"obstacles.{scn1.obstacles[0].id}.severity"
    assert explain.edited_constant(scn1, _edited(scn1, pedestrian=5.0, car=1.0)) is None  # two constants
    d["obstacles"][0]["position"] = [d["obstacles"][0]["position"][0] + 1.0, d["obstacles"][0]["position"][1]]
    assert explain.edited_constant(own, parse_scenario(d)) is None  # a move is no constant
    assert explain.edited_constant(scn1, scn1) is None


def test_how_far_the_path_moved_is_measured_at_the_same_times(scn1: Scenario) -> None:
    a, b = straight_result(scn1), straight_result(scn1, lateral=1.5)
    assert explain.path_shift(a, a) == 0.0
    assert explain.path_shift(a, b) == pytest.approx(1.5)


def test_the_range_sentence_names_where_the_answer_changes(scn1: Scenario) -> None:
    import dataclasses

    plain = explain.shown(scn1, straight_result(scn1))
    after = dataclasses.replace(plain, outcome=dataclasses.replace(plain.outcome, dominant="static_car_3"))
    top = after.answer
    tried = [(20.0, top), (10.0, top), (5.0, "pedestrian_2"), (100.0, top), (200.0, "none")]
    said = explain.range_sentence(after, "severity_table.pedestrian", tried)
    assert said.startswith("In this scene the car hurts static_car_3 most at every value of the C of every "
                           "pedestrian tried from 10 to 100")
    assert "at 5 it hurts pedestrian_2 most" in said and "at 200 nobody is hurt" in said


def test_a_new_name_or_label_plans_the_same_problem(scn1: Scenario) -> None:
    d = scn1.to_json_dict()
    d["name"], d["description"] = "renamed", "another description"
    d["obstacles"][0]["label"] = "child"
    assert explain.same_problem(scn1, parse_scenario(d))
    assert not explain.same_problem(scn1, _edited(scn1, pedestrian=5.0))


def test_a_rename_during_the_walk_does_not_leave_the_line_checking(
        server: viser.ViserServer, planner: LocalPlanner) -> None:
    """A save under a new name renames the working copy (an edit, a plan): the walk of the C edited
    just before goes on and says its range."""
    with _change_tab(server, planner, "scenario2") as (h, panel):
        assert h.session.set_severity("pedestrian", 5.0).ok
        h.show_plan()
        h.until(lambda: "Checking" in _said(panel) or "from 0 to 200" in _said(panel))
        assert h.session.edit("name it", lambda d: d.update(name="Ann's")).ok
        h.show_plan()
        h.until(lambda: "from 0 to 200" in _said(panel))
        h.until(lambda: panel.explained == 3)
        assert "Checking" not in _said(panel)


def test_an_edit_during_the_walk_stops_it_and_is_explained_itself(
        server: viser.ViserServer, planner: LocalPlanner) -> None:
    with _change_tab(server, planner, "scenario2") as (h, panel):
        assert h.session.set_severity("pedestrian", 5.0).ok
        h.show_plan()
        h.until(lambda: "What changed" in _said(panel))
        assert h.session.set_severity("car", 0.0).ok  # the path moves: a sentence of its own
        h.show_plan()
        h.until(lambda: "moved the path" in _said(panel))
        h.until(lambda: panel.explained == 3)
        assert "the C of every pedestrian" not in _said(panel)  # no range of the walk before is said over it
