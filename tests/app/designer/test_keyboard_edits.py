"""An obstacle can be placed without a mouse: x, y and heading typed into the editor."""

from __future__ import annotations

import math

import viser

from app.designer.panels.base import set_value
from app.designer.panels.editor import ObstacleEditorPanel
from planner import Scenario

from .conftest import FakePlanner
from .test_sweep_compare import Harness


def test_typed_x_y_and_heading_move_and_turn_the_selected_obstacle(server: viser.ViserServer, scn1: Scenario) -> None:
    h = Harness(server, FakePlanner(auto=True), scn1)
    editor: ObstacleEditorPanel = h.add(ObstacleEditorPanel(h.ctx))
    try:
        h.ctx.select("bus")
        h.mark("scenario")
        h.render()
        bus = h.session.scenario.obstacle("bus")
        assert (editor.x.value, editor.y.value) == (round(bus.position[0], 2), round(bus.position[1], 2))
        set_value(editor.x, bus.position[0] + 2.5)
        set_value(editor.y, bus.position[1] - 1.0)
        set_value(editor.heading, 90.0)
        moved = h.session.scenario.obstacle("bus")
        assert moved.position == (bus.position[0] + 2.5, bus.position[1] - 1.0)
        assert math.isclose(moved.heading, math.pi / 2)
        assert h.session.undo() is not None and h.session.undo() is not None  # each field one undoable edit
        assert h.session.scenario.obstacle("bus").position == (bus.position[0] + 2.5, bus.position[1])
        h.render()
        assert editor.y.value == round(bus.position[1], 2)  # the fields follow the working copy
    finally:
        h.close()


def test_a_rooms_fixed_scene_disables_the_position_fields(server: viser.ViserServer, scn1: Scenario) -> None:
    h = Harness(server, FakePlanner(auto=True), scn1)
    h.session.fix_all_but_weights("the room's scenario")
    editor: ObstacleEditorPanel = h.add(ObstacleEditorPanel(h.ctx))
    try:
        assert editor.x.disabled and editor.y.disabled and editor.heading.disabled
    finally:
        h.close()
