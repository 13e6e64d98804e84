"""The chosen path in the scene: a yellow ribbon on a wider black one, its edge, shown and hidden together."""

from __future__ import annotations

import numpy as np
import viser

from app.designer import geometry as geo
from app.designer.panels.scene import LEVEL2_EDGE, LEVEL2_WIDTH, ScenePanel
from tests.conftest import street

from .test_user_text import harness, hostile_result


def _width(vertices: np.ndarray) -> float:
    """The width [m] of a ribbon along x (its two edges at its first station)."""
    return float(np.hypot(*(vertices[0, :2] - vertices[1, :2])))


def test_the_chosen_path_lies_on_a_wider_edge_that_is_shown_and_hidden_with_it(server: viser.ViserServer) -> None:
    h, _client = harness(server, street([{"id": "pedestrian_1", "kind": "pedestrian", "position": [12.0, 0.0]}]),
                         hostile_result)
    scene: ScenePanel = h.add(ScenePanel(h.ctx))
    try:
        h.show_plan()
        path, edge = scene._plan["/plan/level2"], scene._plan["/plan/level2_outline"]
        assert tuple(path.color) == geo.LEVEL2_COLOR and tuple(edge.color) == geo.LEVEL2_OUTLINE_COLOR
        assert np.isclose(_width(edge.vertices), LEVEL2_WIDTH + 2 * LEVEL2_EDGE, atol=1e-4)
        assert np.isclose(_width(path.vertices), LEVEL2_WIDTH, atol=1e-4)
        assert edge.vertices[0, 2] < path.vertices[0, 2]  # under the path
        assert path.visible and edge.visible and path.opacity == edge.opacity
        scene.show_plan = lambda: False
        h.mark("plan")
        h.render()
        assert not path.visible and not edge.visible
        scene.show_plan = lambda: True
        h.mark("plan")
        h.render()
        assert path.visible and edge.visible
    finally:
        h.close()
