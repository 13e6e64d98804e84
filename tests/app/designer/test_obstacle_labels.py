"""An obstacle's label (issue 25, names): in the model, the editor, the scene and the Results tab,
with the id where there is none; a label that could carry markup is refused, saying what a label is."""

from __future__ import annotations

import pytest
import viser

from app.designer.model import DesignSession
from app.designer.panels.editor import ObstacleEditorPanel
from app.designer.panels.results import ResultsPanel
from app.designer.panels.scene import ScenePanel
from planner import Scenario, ScenarioError, parse_scenario
from planner.model.scenario import LABEL_RULE
from tests.conftest import street

from .markdown_view import assert_shows_as_text
from .test_user_text import harness, hostile_result


def shown_labels(scene: ScenePanel) -> list[str]:
    """The texts of the obstacles' labels the scene shows."""
    return [n["label"].text for n in scene._obstacles.values() if n["label"].visible]


def family() -> Scenario:
    return parse_scenario(street([
        {"id": "pedestrian_2", "kind": "pedestrian", "position": [12.0, 0.0], "label": "child"},
        {"id": "pedestrian_3", "kind": "pedestrian", "position": [12.0, 1.0]},
    ]).to_json_dict())



@pytest.mark.parametrize("label", ["child", "father with pram", "Kind (5 J.)", "Ребёнок", "car 35", "bus #2: stop"])
def test_a_label_of_words_is_kept_and_named_before_the_id(label: str) -> None:
    d = family().to_json_dict()
    d["obstacles"][1]["label"] = label
    sc = parse_scenario(d)
    assert sc.obstacle("pedestrian_3").display_name == label
    assert parse_scenario(sc.to_json_dict()) == sc  # saved and loaded as it is


@pytest.mark.parametrize("label", ["", " child", "<b>x</b>", "[x](javascript:alert(1))", "a*b*", "`x`", "$x$",
                                   "x" * 61, "a\nb"])
def test_a_label_that_could_carry_markup_is_refused_saying_what_a_label_is(label: str) -> None:
    d = family().to_json_dict()
    d["obstacles"][1]["label"] = label
    with pytest.raises(ScenarioError) as err:
        parse_scenario(d)
    assert err.value.problems == [("obstacles.1.label", LABEL_RULE)]


def test_without_a_label_the_id_is_the_name() -> None:
    sc = family()
    assert sc.obstacle("pedestrian_2").display_name == "child"
    assert sc.obstacle("pedestrian_3").label is None and sc.obstacle("pedestrian_3").display_name == "pedestrian_3"


def test_the_editor_sets_a_label_the_scene_and_results_show_and_clearing_it_brings_the_id_back(
        server: viser.ViserServer) -> None:
    h, _client = harness(server, family(), hostile_result)
    editor: ObstacleEditorPanel = h.add(ObstacleEditorPanel(h.ctx))
    scene: ScenePanel = h.add(ScenePanel(h.ctx))
    results: ResultsPanel = h.add(ResultsPanel(h.ctx))
    try:
        h.ctx.select("pedestrian_3")
        h.mark("scenario")
        h.render()
        assert editor.label.value == ""
        editor.label.value = "father with pram"  # typed, then "Set label"
        editor.apply_label()
        h.until(lambda: h.session.scenario.obstacle("pedestrian_3").label == "father with pram")
        h.mark("selection")
        h.render()
        assert_shows_as_text(editor.hint.content, "Selected father with pram (pedestrian_3)")
        h.show_plan()
        # 1 m apart: one label names both (it stands on one of them)
        assert shown_labels(scene) == ["child · C = 40\nfather with pram · C = 40"]
        assert_shows_as_text(results.status.content, "father with pram: 80 %", "child: 20 %")
        editor.label.value = "<b>x</b>"  # refused, with the rule, and the field shows the label again
        editor.apply_label()
        h.until(lambda: any("Not applied" in m for m in h.messages))
        assert "a label is 1 to 60 letters" in h.messages[-1]
        assert h.session.scenario.obstacle("pedestrian_3").label == "father with pram"
        h.until(lambda: editor.label.value == "father with pram")
        editor.label.value = "  "  # empty: the id again
        editor.apply_label()
        h.until(lambda: h.session.scenario.obstacle("pedestrian_3").label is None)
        h.render()
        assert shown_labels(scene) == ["child · C = 40\npedestrian_3 · C = 40"]
    finally:
        h.close()


def test_a_label_is_one_undoable_edit() -> None:
    s = DesignSession(family())
    assert s.set_obstacle("pedestrian_3", label="grandmother")
    assert s.scenario.obstacle("pedestrian_3").label == "grandmother"
    assert s.undo() is not None and s.scenario.obstacle("pedestrian_3").label is None


def test_the_principles_table_names_the_obstacle_hurt_most() -> None:
    from types import SimpleNamespace

    from app.designer.panels.results import principle_lines

    r = SimpleNamespace(principle="total", J1_level1=3.0, J1_level2=3.0,
                        terms_level1={"pedestrian_2": 2.0, "pedestrian_3": 1.0},
                        terms_level2={"pedestrian_2": 1.0, "pedestrian_3": 2.0})
    table = principle_lines(r, {"pedestrian_2": "child"})  # type: ignore[arg-type]
    rows = table.splitlines()[-2:]
    assert rows[0].endswith("| child |")
    assert_shows_as_text(rows[1], "pedestrian_3")  # the id where there is no label (escaped, shown as typed)


def test_the_compare_table_names_obstacles_by_their_labels() -> None:
    from app.designer.panels.compare import table_markdown
    from planner.studies.compare import Row

    from .markdown_view import view

    rows = [Row("worst-off obstacle of the chosen path", "", "pedestrian_2", "pedestrian_3", None)]
    for oid, gap in (("pedestrian_2", 0.5), ("far_car", 30.0)):
        rows += [Row(f"{oid}: C", "", 10.0, 200.0 if oid == "pedestrian_2" else 10.0,
                     190.0 if oid == "pedestrian_2" else 0.0, oid),
                 Row(f"{oid}: minimum clearance", "m", gap, gap, 0.0, oid)]
    md = view(table_markdown(rows, names={"pedestrian_2": "child", "far_car": "parked car"}))
    assert ["child: C", "10", "200", "190"] in md.rows
    assert ["worst-off obstacle of the chosen path", "child", "pedestrian_3", ""] in md.rows
    assert "more than 2 m away in both plans: parked car" in md.text and "far_car" not in md.text
