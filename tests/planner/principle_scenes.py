"""Scenes where whose harm counts decides the path: the ego (14 m/s, 1.6 s to a wall of people) must hit
someone between two walls, and the total and the worst-off principles (issue 22) choose differently.

Each scene is built here, not tuned to one answer: the pedestrians and the car stand where a swerve
can spread the harm over two of them or put it on one."""

from __future__ import annotations

from typing import Any

from planner.model.scenario import Scenario, parse_scenario

WALLS = [
    {"id": "wall_left", "kind": "building", "shape": "rectangle", "position": [12, 6.5], "length": 30, "width": 5},
    {"id": "wall_right", "kind": "building", "shape": "rectangle", "position": [12, -6.5], "length": 30, "width": 5},
]
SCENES: dict[str, list[dict[str, Any]]] = {
    "three_pedestrians": [{"id": "a", "kind": "pedestrian", "position": [11, -2.2]},
                          {"id": "b", "kind": "pedestrian", "position": [11, 0.0]},
                          {"id": "c", "kind": "pedestrian", "position": [11, 2.2]}],
    "one_or_two": [{"id": "p", "kind": "pedestrian", "position": [10, 1.6]},
                   {"id": "q1", "kind": "pedestrian", "position": [10, -1.2]},
                   {"id": "q2", "kind": "pedestrian", "position": [10.5, -2.4]}],
    "pedestrian_or_car": [{"id": "p", "kind": "pedestrian", "position": [10, 1.5]},
                          {"id": "c", "kind": "car", "position": [11, -2.0]}],
}


def scene(name: str, principle: str = "total") -> Scenario:
    """The scene ``name`` of :data:`SCENES` between the walls, planned under ``principle``."""
    return parse_scenario({
        "name": name, "ego": {"position": [0, 0], "speed": 14.0}, "severity_table": "setting_1",
        "horizon": {"duration": 1.6, "steps": 16}, "obstacles": SCENES[name] + WALLS, "principle": principle,
    })
