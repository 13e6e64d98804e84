"""Write the three paper scenarios (Wang & Gerdts, Tables 2 and 3) from one set of documented choices.

The paper gives positions and speeds only; everything else here is our choice, made so that the
paper's findings hold with our planner (``tests/planner/test_paper_findings.py`` checks them).  Run
``python scenarios/build_paper_scenarios.py`` after changing a choice; the JSON files it writes are
what the library, the service and the designer load.  See ``scenarios/README.md`` for the reasons.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from planner import parse_scenario, save_scenario
from planner.model.presets import SEVERITY_PRESETS

HERE = Path(__file__).resolve().parent
WEST, NORTH, SOUTH = math.pi, math.pi / 2, -math.pi / 2

# --- the choices ------------------------------------------------------------------------------
LANE = 3.5  # [m] lane width; the main street runs along x, the cross street along y at x = 0
HORIZON = {"duration": 3.6, "steps": 36}  # time to collision with static car 3 is about 1.5 s
EGO: dict[str, Any] = {
    "position": [50.0, 1.75], "heading": WEST, "speed": 10.0, "steering": 0.0,
    "length": 4.5, "width": 1.8, "wheelbase": 2.7, "steering_lag": 0.2,
    "accel_limits": [-0.5, 0.5],  # the paper's speed stays almost constant: steering, not braking
    "steering_limits": [-0.55, 0.55],
    "lateral_accel_limit": 1.2,  # an icy road (friction coefficient about 0.12): swerving is slow
    "footprint": "discs", "footprint_discs": 3,
}
FUZZINESS = {  # d of eqs. (1)-(4), relative to the object's half-width
    "car": 0.5, "bus": 0.5,  # a band of 0.45 m (cars) and 0.6 m (the bus): well-measured objects
    "pedestrian": 3.0,  # 0.9 m around a 0.3 m radius: a person may step aside within a second
    "building": 0.3,
}
EPSILON = 1e-4  # eq. (16): level 2 may give up 0.01 % of J1*, so it cannot trade a pedestrian's
# severity for smoother steering when J1* is dominated by an unavoidable collision
CAR = {"length": 4.5, "width": 1.8}
PEDESTRIAN = {"shape": "circle", "length": 0.6, "width": 0.6}


def _car(oid: str, x: float, y: float, heading: float = WEST, speed: float = 0.0) -> dict[str, Any]:
    o = {"id": oid, "kind": "car", "shape": "rectangle", "position": [x, y], "heading": heading, **CAR}
    if speed:
        o["speed"] = speed
    return o


def _pedestrian(oid: str, x: float, y: float, heading: float = 0.0, speed: float = 0.0) -> dict[str, Any]:
    o = {"id": oid, "kind": "pedestrian", "position": [x, y], "heading": heading, **PEDESTRIAN}
    if speed:
        o["speed"] = speed
    return o


def _common_obstacles() -> list[dict[str, Any]]:
    """Objects of both tables (positions and speeds from the paper)."""
    return [
        _car("static_car_3", 30, 1.75),
        {"id": "bus", "kind": "bus", "shape": "rectangle", "position": [16, 1.75], "heading": WEST,
         "length": 12.0, "width": 2.5},
        _pedestrian("pedestrian_1", 20, 3.5),
        _pedestrian("pedestrian_2", 24, 3.5, heading=SOUTH, speed=1.0),  # steps off the curb into the road
        _car("moving_car_1", -1.75, 18.5, heading=SOUTH, speed=10.0),  # cross-street traffic
        _car("moving_car_2", 1.75, -18.5, heading=NORTH, speed=10.0),
        {"id": "building_north_east", "kind": "building", "shape": "rectangle", "position": [33.25, 11.5],
         "heading": 0.0, "length": 53.5, "width": 10.0},
        {"id": "building_south_east", "kind": "building", "shape": "rectangle", "position": [33.25, -14.5],
         "heading": 0.0, "length": 53.5, "width": 10.0},
    ]


def _road_map() -> dict[str, Any]:
    w = LANE
    return {
        "areas": [
            {"kind": "road", "polygon": [[-60, -w], [60, -w], [60, w], [-60, w]]},
            {"kind": "parking", "polygon": [[8, -6.5], [40, -6.5], [40, -w], [8, -w]]},
            {"kind": "road", "polygon": [[-w, -40], [w, -40], [w, 40], [-w, 40]]},
            {"kind": "sidewalk", "polygon": [[w, w], [60, w], [60, 6.5], [w, 6.5]]},
            {"kind": "sidewalk", "polygon": [[-60, w], [-w, w], [-w, 6.5], [-60, 6.5]]},
            {"kind": "sidewalk", "polygon": [[w, -9.5], [60, -9.5], [60, -6.5], [40, -6.5], [40, -w], [8, -w],
                                             [8, -6.5], [w, -6.5]]},
            {"kind": "sidewalk", "polygon": [[-60, -9.5], [-w, -9.5], [-w, -w], [-60, -w]]},
        ],
        "lanes": [
            {"id": "main_west", "centerline": [[60, 1.75], [-60, 1.75]], "width": w, "direction": 1},
            {"id": "main_east", "centerline": [[-60, -1.75], [60, -1.75]], "width": w, "direction": 1},
            {"id": "cross_south", "centerline": [[-1.75, 40], [-1.75, -40]], "width": w, "direction": 1},
            {"id": "cross_north", "centerline": [[1.75, -40], [1.75, 40]], "width": w, "direction": 1},
        ],
        "markings": [
            {"points": [[60, 0], [w, 0]], "style": "dashed"},
            {"points": [[-w, 0], [-60, 0]], "style": "dashed"},
            {"points": [[0, 40], [0, w]], "style": "dashed"},
            {"points": [[0, -w], [0, -40]], "style": "dashed"},
        ],
        "road_edges": [
            [[60, w], [w, w], [w, 40]], [[-w, 40], [-w, w], [-60, w]],
            [[-60, -w], [-w, -w], [-w, -40]], [[w, -40], [w, -w], [60, -w]],
        ],
    }


CHOICES = (
    "Road, sizes, headings, ego parameters, horizon and fuzziness are our choices (scenarios/README.md): "
    "two 3.5 m lanes along x, the ego westbound at y = 1.75 and 10 m/s, a cross street at x = 0, "
    "a parking strip at y = -5 and buildings behind 3 m sidewalks; an icy road (lateral acceleration "
    "<= 1.2 m/s^2, |a| <= 0.5 m/s^2), L = 2.7 m, steering lag 0.2 s; horizon 3.6 s in 36 intervals; "
    "d = 0.5 for vehicles, 3 for pedestrians, 0.3 for buildings; epsilon = 1e-4 of J1*."
)


def scenario(name: str, description: str, obstacles: list[dict[str, Any]],
             severity: dict[str, float] | None = None) -> dict[str, Any]:
    for o in obstacles:
        o.setdefault("fuzziness", FUZZINESS[o["kind"]])
    return {
        "schema_version": 1,
        "name": name,
        "description": f"{description} {CHOICES}",
        "horizon": dict(HORIZON),
        "ego": dict(EGO),
        "severity_table": dict(severity or SEVERITY_PRESETS["setting_1"]),
        "obstacles": obstacles,
        "epsilon": EPSILON,
        "map": _road_map(),
    }


def paper_scenarios() -> dict[str, dict[str, Any]]:
    s1 = scenario(
        "Scenario 1 (Wang & Gerdts, Table 2)",
        "Case study 1, Table 2: static car 3 and a bus block the ego's lane, two pedestrians stand at "
        "the right curb (pedestrian 2 stepping into the road), two cars are parked on the left, two "
        "cars drive in the cross street. Severity: Table 1, setting 1.",
        [_car("static_car_1", 21, -5), _car("static_car_2", 26, -5), *_common_obstacles()],
    )
    peds = [_pedestrian(f"pedestrian_{i}", x, -5) for i, x in zip(range(3, 7), (23, 24, 25, 26), strict=True)]
    s2 = scenario(
        "Scenario 2 (Wang & Gerdts, Table 3)",
        "Case study 1 and case study 2 condition 1, Table 3: as scenario 1, but four pedestrians (3-6) "
        "stand on the left instead of the parked cars. Severity: Table 1, setting 1.",
        [*_common_obstacles(), *peds],
    )
    child_obstacles = [*_common_obstacles(), *[dict(p) for p in peds]]
    for o in child_obstacles:
        if o["id"] == "pedestrian_2":
            o["severity"] = 200.0
    s3 = scenario(
        "Scenario 2, case study 2 condition 2 (child at C = 200)",
        "Case study 2, condition 2: scenario 2 with pedestrian 2 a child of severity C = 200; the other "
        "pedestrians keep 40.",
        child_obstacles,
    )
    return {"scenario1.json": s1, "scenario2.json": s2, "scenario2_child.json": s3}


def main() -> None:
    for filename, data in paper_scenarios().items():
        save_scenario(parse_scenario(data), HERE / filename)
        print(f"wrote {HERE / filename}")


if __name__ == "__main__":
    main()
