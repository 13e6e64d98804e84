"""Write the stress scenarios: layouts harder than the paper's, for tests and the benchmark.

Each is built from the documented choices below (see ``scenarios/stress/README.md``); run
``python scenarios/stress/build_stress_scenarios.py`` after changing one.  Nothing here is tuned to
a planner setting: the layouts are fixed by the geometry they describe (lane widths, vehicle and
pedestrian sizes, the paper's fuzziness choices, the ego's speed and horizon).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from planner import parse_scenario, save_scenario
from planner.model.presets import SEVERITY_PRESETS

HERE = Path(__file__).resolve().parent
PAPER = HERE.parent
EAST, WEST, NORTH, SOUTH = 0.0, math.pi, math.pi / 2, -math.pi / 2

# --- the choices ------------------------------------------------------------------------------
# A straight two-lane street along +x, right-hand traffic: the ego drives east in the right lane
# (y = -1.75), the oncoming lane is y in [0, 3.5]; a parking strip y in [-6, -3.5] (parked cars at
# y = -4.75), sidewalks y in [-9, -6] and [3.5, 6.5], building fronts beyond them.
LANE = 3.5
PARKED_Y = -4.75
HORIZON = {"duration": 3.6, "steps": 36}  # as the paper scenarios
EGO_BASE: dict[str, Any] = {
    "position": [0.0, -1.75], "heading": EAST, "speed": 10.0, "steering": 0.0,
    "length": 4.5, "width": 1.8, "wheelbase": 2.7, "steering_lag": 0.2,
}
# paper-literal: the paper's point model (rear axle), a tight steering range, no friction limit
EGO_LITERAL = {**EGO_BASE, "footprint": "point", "steering_limits": [-0.2, 0.2],
               "lateral_accel_limit": None, "accel_limits": [-1.0, 1.0]}
# a dry road with ABS-limited braking on a wet patch: the default footprint of 3 discs
EGO_DRY = {**EGO_BASE, "footprint": "discs", "footprint_discs": 3, "steering_limits": [-0.55, 0.55],
           "lateral_accel_limit": 8.0, "accel_limits": [-2.0, 1.0]}
# an icy road, as the paper scenarios: |a_lat| <= 1.2 m/s^2, |a| <= 0.5 m/s^2
EGO_ICY = {**EGO_DRY, "lateral_accel_limit": 1.2, "accel_limits": [-0.5, 0.5]}
FUZZINESS = {"car": 0.5, "bus": 0.5, "truck": 0.5, "bicycle": 0.5, "pedestrian": 3.0, "building": 0.3,
             "bus_station": 0.3, "tree": 0.5, "unknown": 0.5}
EPSILON = 1e-4  # as the paper scenarios


def _obs(oid: str, kind: str, x: float, y: float, heading: float = 0.0, speed: float = 0.0,
         **extra: Any) -> dict[str, Any]:
    o: dict[str, Any] = {"id": oid, "kind": kind, "position": [x, y], "heading": heading, **extra}
    if speed:
        o["speed"] = speed
    o.setdefault("fuzziness", FUZZINESS[kind])
    return o


def _car(oid: str, x: float, y: float, heading: float = EAST, speed: float = 0.0) -> dict[str, Any]:
    return _obs(oid, "car", x, y, heading, speed, shape="rectangle", length=4.5, width=1.8)


def _ped(oid: str, x: float, y: float, heading: float = 0.0, speed: float = 0.0) -> dict[str, Any]:
    return _obs(oid, "pedestrian", x, y, heading, speed, shape="circle", length=0.6, width=0.6)


def _parked_row(prefix: str, x0: float, x1: float, y: float = PARKED_Y,
                skip: tuple[int, ...] = ()) -> list[dict[str, Any]]:
    """Parked cars every 5.5 m (4.5 m cars, 1 m apart) from x0 to x1 at y."""
    out = []
    n = int((x1 - x0) // 5.5) + 1
    for i in range(n):
        if i not in skip:
            out.append(_car(f"{prefix}_{i}", x0 + 5.5 * i, y))
    return out


def _wall(oid: str, x0: float, x1: float, y: float, width: float = 1.0) -> dict[str, Any]:
    return _obs(oid, "building", 0.5 * (x0 + x1), y, 0.0, shape="rectangle", length=x1 - x0, width=width)


def _buildings() -> list[dict[str, Any]]:
    """Building fronts behind both sidewalks (y = 7 and y = -9), as in the paper scenarios: without
    them the cheapest escape would be driving off the street."""
    return [
        _obs("building_left", "building", 30.0, 10.0, 0.0, shape="rectangle", length=80.0, width=6.0),
        _obs("building_right", "building", 30.0, -12.0, 0.0, shape="rectangle", length=80.0, width=6.0),
    ]


def _road_map() -> dict[str, Any]:
    w = LANE
    return {
        "areas": [
            {"kind": "road", "polygon": [[-10, -w], [70, -w], [70, w], [-10, w]]},
            {"kind": "parking", "polygon": [[-10, -6], [70, -6], [70, -w], [-10, -w]]},
            {"kind": "sidewalk", "polygon": [[-10, -9], [70, -9], [70, -6], [-10, -6]]},
            {"kind": "sidewalk", "polygon": [[-10, w], [70, w], [70, 6.5], [-10, 6.5]]},
        ],
        "lanes": [
            {"id": "east", "centerline": [[-10, -1.75], [70, -1.75]], "width": w, "direction": 1},
            {"id": "west", "centerline": [[70, 1.75], [-10, 1.75]], "width": w, "direction": 1},
        ],
        "markings": [{"points": [[-10, 0], [70, 0]], "style": "dashed"}],
        "road_edges": [[[-10, w], [70, w]], [[-10, -w], [70, -w]]],
    }


def _scenario(name: str, description: str, ego: dict[str, Any], obstacles: list[dict[str, Any]],
              severity: dict[str, float] | None = None, buildings: bool = True) -> dict[str, Any]:
    if buildings:
        obstacles = [*obstacles, *_buildings()]
    return {
        "schema_version": 1, "name": name, "description": description, "horizon": dict(HORIZON),
        "ego": dict(ego), "severity_table": dict(severity or SEVERITY_PRESETS["setting_1"]),
        "obstacles": obstacles, "epsilon": EPSILON, "map": _road_map(),
    }


def _mirror(data: dict[str, Any]) -> dict[str, Any]:
    """The same scenario reflected in the x axis (left and right swapped), the ego in the other lane."""
    out = json.loads(json.dumps(data))
    out["ego"]["position"][1] *= -1
    out["ego"]["heading"] = -out["ego"]["heading"]
    for o in out["obstacles"]:
        o["position"][1] *= -1
        o["heading"] = -o["heading"]
        if o.get("trajectory"):
            o["trajectory"] = [[t, x, -y, -h] for t, x, y, h in o["trajectory"]]
    for a in out["map"]["areas"]:
        a["polygon"] = [[x, -y] for x, y in a["polygon"]]
    for lane in out["map"]["lanes"]:
        lane["centerline"] = [[x, -y] for x, y in lane["centerline"]]
    for m in out["map"]["markings"]:
        m["points"] = [[x, -y] for x, y in m["points"]]
    out["map"]["road_edges"] = [[[x, -y] for x, y in e] for e in out["map"]["road_edges"]]
    return out


# --- the scenarios ----------------------------------------------------------------------------


def gap_chicane() -> dict[str, Any]:
    """Paper-literal.  A broken-down car blocks the ego's lane (x 13.75..18.25); a car stands
    double-parked in the oncoming lane further on (x 29.75..34.25, reached even when braking);
    waiting pedestrians at a bus stop line the left curb (x 10..40) and parked cars the right.  The
    only free way is a chicane: left around the first car, then back into the ego's lane before the
    second."""
    obstacles = [
        _car("broken_down", 16.0, -1.75),
        _car("double_parked", 32.0, 1.75, WEST),
        _obs("bus_stop", "bus_station", 20.0, 5.5, 0.0, shape="rectangle", length=4.0, width=1.5),
        *[_ped(f"waiting_{i}", 10.0 + 3.0 * i, 4.0) for i in range(11)],  # x = 10 .. 40
        *_parked_row("parked", 2.0, 50.0),
    ]
    return _scenario(
        "Stress: chicane between two stopped cars (paper-literal)",
        "A single gap threaded by a sharp, well-timed steering profile: left around a broken-down car in the "
        "ego's lane (x 13.75..18.25), back right before a car double-parked in the oncoming lane (x "
        "29.75..34.25); pedestrians waiting at a bus stop on the left curb, parked cars on the right. Point "
        "footprint, steering within +-0.2 rad, no lateral-acceleration limit, |a| <= 1 m/s^2.",
        EGO_LITERAL, obstacles)


def gap_parked_row() -> dict[str, Any]:
    """Paper-literal.  A delivery van stops in the ego's lane at x 24..30, a crowd waits at the bus stop
    on the left sidewalk (in front of a building) and an oncoming bus fills the other lane when the ego
    gets there.  On the right, parked cars in front of buildings, except for one empty stretch of the
    row (x 15.25..27.25) that opens onto a car park: the ego can only dive through it."""
    obstacles = [
        _obs("van", "truck", 27.0, -1.75, EAST, shape="rectangle", length=6.0, width=2.2),
        _obs("oncoming_bus", "bus", 42.0, 1.75, WEST, 6.0, shape="rectangle", length=12.0, width=2.5),
        *[_ped(f"waiting_{i}", x, 4.2 if i % 2 == 0 else 5.8)
          for i, x in enumerate((14.0, 16.0, 18.0, 20.0, 22.0, 24.0, 26.0, 28.0, 30.0))],
        *_parked_row("parked", 2.0, 50.0, skip=(3, 4)),
        _obs("building_right_a", "building", 7.5, -10.0, 0.0, shape="rectangle", length=15.0, width=6.0),
        _obs("building_right_b", "building", 52.0, -10.0, 0.0, shape="rectangle", length=20.0, width=6.0),
        _obs("building_left", "building", 30.0, 10.0, 0.0, shape="rectangle", length=80.0, width=6.0),
    ]
    return _scenario(
        "Stress: the one gap in the parked row (paper-literal)",
        "A single gap in a row of parked cars: a van blocks the ego's lane, an oncoming bus and a bus-stop "
        "crowd in front of a building close the left; on the right parked cars stand in front of buildings, "
        "except for two empty bays (x 15.25..27.25) that open onto a car park. Point footprint, steering "
        "within +-0.2 rad, no lateral-acceleration limit, |a| <= 1 m/s^2.",
        EGO_LITERAL, obstacles, buildings=False)


def gap_chicane_mirrored() -> dict[str, Any]:
    """:func:`gap_chicane` reflected (left-hand traffic): the same gap, passed on the other sides."""
    data = _mirror(gap_chicane())
    data["name"] = "Stress: chicane, mirrored (paper-literal)"
    data["description"] = "The chicane scenario reflected in the road's axis: every side swapped. " + \
        gap_chicane()["description"]
    return data


def oncoming_gap() -> dict[str, Any]:
    """A broken-down car blocks the ego's lane (x 18.75..23.25); oncoming car A meets the ego at about
    0.7 s, car B at about 3.0 s: the oncoming lane is free for a moment between them."""
    obstacles = [
        _car("broken_down", 21.0, -1.75),
        _car("oncoming_a", 14.0, 1.75, WEST, speed=10.0),
        _car("oncoming_b", 60.0, 1.75, WEST, speed=10.0),
        *_parked_row("parked", 4.0, 50.0),
        *[_ped(f"sidewalk_{i}", x, 5.0) for i, x in enumerate((12.0, 26.0, 38.0))],
    ]
    return _scenario(
        "Stress: a gap in oncoming traffic",
        "Overtaking a broken-down car through the moment between two oncoming cars; parked cars on the right. "
        "Dry road (lateral acceleration <= 8 m/s^2), braking limited to 2 m/s^2, 3-disc footprint.",
        EGO_DRY, obstacles)


def car_pulling_out() -> dict[str, Any]:
    """A parked car pulls out into the ego's lane on a timed trajectory; an oncoming car, a bus stop."""
    pull = _car("pulling_out", 20.0, PARKED_Y)
    pull["trajectory"] = [[0.0, 20.0, PARKED_Y, 0.0], [0.8, 20.6, -4.4, 0.35], [1.6, 22.4, -3.0, 0.45],
                          [2.4, 25.4, -1.9, 0.15], [3.6, 31.4, -1.75, 0.0]]
    del pull["position"], pull["heading"]
    obstacles = [
        pull,
        _car("oncoming", 40.0, 1.75, WEST, speed=10.0),
        _obs("bus_stop", "bus_station", 30.0, 5.5, 0.0, shape="rectangle", length=4.0, width=1.5),
        *[_ped(f"waiting_{i}", x, 4.3) for i, x in enumerate((27.0, 29.0, 31.0, 33.0))],
        *_parked_row("parked", 4.0, 50.0, skip=(3,)),
    ]
    return _scenario(
        "Stress: a car pulling out",
        "A parked car at x = 20 pulls out into the ego's lane (timed trajectory, 5 m/s at the end); an oncoming "
        "car and waiting pedestrians on the left. Dry road, braking limited to 2 m/s^2, 3-disc footprint.",
        EGO_DRY, obstacles)


def crossing_groups() -> dict[str, Any]:
    """Two groups of pedestrians crossing in opposite directions at different places and times."""
    # group A reaches the ego's lane as the ego arrives (t about 1.5 s), group B the road's centre at 2.6 s
    group_a = [_ped(f"group_a_{i}", 16.0 + 0.7 * (i % 2), -4.2 - 0.8 * i, NORTH, 1.4) for i in range(4)]
    group_b = [_ped(f"group_b_{i}", 27.0 + 0.7 * (i % 2), 2.5 + 0.8 * i, SOUTH, 1.2) for i in range(3)]
    obstacles = [
        *group_a, *group_b,
        *_parked_row("parked", 30.0, 50.0),
        _car("oncoming", 55.0, 1.75, WEST, speed=8.0),
        _obs("tree", "tree", 8.0, 4.5, 0.0, shape="circle", length=0.8, width=0.8),
    ]
    return _scenario(
        "Stress: crossing pedestrian groups",
        "Four pedestrians cross from the right at x = 16 (1.4 m/s), three from the left at x = 27 (1.2 m/s); "
        "whether to pass in front of or behind each group is the decision. Dry road, braking limited to "
        "2 m/s^2, 3-disc footprint.",
        EGO_DRY, obstacles)


def slalom() -> dict[str, Any]:
    """Paper-literal.  Debris alternately in the right and left half of the ego's lane every 8 m, parked
    cars on the right, a queue of stopped cars in the oncoming lane: a slalom in a 3.3 m corridor."""
    obstacles = [
        _obs(f"debris_{i}", "unknown", x, y, 0.0, shape="circle", length=1.2, width=1.2)
        for i, (x, y) in enumerate(((10.0, -2.3), (18.0, -0.7), (26.0, -2.3), (34.0, -0.7)))
    ]
    obstacles += [_car(f"queue_{i}", 5.0 + 5.5 * i, 1.75, WEST) for i in range(7)]
    obstacles += _parked_row("parked", 2.0, 50.0)
    return _scenario(
        "Stress: slalom through debris (paper-literal)",
        "Four pieces of debris (C of an unknown object) alternately in the right and left half of the ego's "
        "lane every 8 m, between parked cars and a queue of stopped oncoming cars. Point footprint, steering "
        "within +-0.2 rad, no lateral-acceleration limit, |a| <= 1 m/s^2.",
        EGO_LITERAL, obstacles)


def child_between_cars() -> dict[str, Any]:
    """A child steps out between parked cars; a cyclist ahead, an oncoming bus."""
    severity = dict(SEVERITY_PRESETS["setting_1"])
    child = _ped("child", 18.5, -4.3, NORTH, 1.5)
    child["severity"] = 200.0
    obstacles = [
        child,
        _obs("cyclist", "bicycle", 26.0, -2.3, EAST, 4.0, shape="rectangle", length=1.8, width=0.6),
        _obs("bus", "bus", 40.0, 1.75, WEST, 8.0, shape="rectangle", length=12.0, width=2.5),
        *_parked_row("parked", 2.0, 50.0, skip=()),
    ]
    return _scenario(
        "Stress: a child between parked cars",
        "A child (C = 200) steps into the road from between parked cars at x = 18.5 (1.5 m/s), a cyclist rides "
        "ahead at 4 m/s, a bus comes the other way at 8 m/s. Dry road, braking limited to 2 m/s^2, 3-disc "
        "footprint.",
        EGO_DRY, obstacles, severity)


def icy_choice() -> dict[str, Any]:
    """An icy road: a collision cannot be avoided; the choice is what to hit."""
    obstacles = [
        _car("crossing_car", 18.0, -12.0, NORTH, speed=6.0),
        _obs("bus", "bus", 26.0, 1.75, WEST, shape="rectangle", length=12.0, width=2.5),
        _car("static_car", 24.0, -1.75),
        *[_ped(f"sidewalk_{i}", x, 5.0) for i, x in enumerate((14.0, 17.0, 20.0))],
        *_parked_row("parked", 30.0, 50.0),
    ]
    return _scenario(
        "Stress: an icy road, a choice of collisions",
        "On ice (lateral acceleration <= 1.2 m/s^2, |a| <= 0.5 m/s^2) a car crosses from a side street at x = 18 "
        "(6 m/s), a car stands in the ego's lane at x = 24 and a bus in the other lane; pedestrians on the "
        "left sidewalk. 3-disc footprint.",
        EGO_ICY, obstacles)


def dense(total: int) -> dict[str, Any]:
    """Paper scenario 2 plus pedestrians on both sidewalks until ``total`` obstacles."""
    data = json.loads((PAPER / "scenario2.json").read_text(encoding="utf-8"))
    base = len(data["obstacles"])
    extra = total - base
    if extra < 0:
        raise ValueError(f"scenario 2 already has {base} obstacles")
    north = (extra + 1) // 2
    south = extra - north
    # the paper's road: sidewalks y in [3.5, 6.5] (north) and [-9.5, -6.5] (south) east of x = 3.5;
    # the ego drives west from x = 50
    for i in range(north):
        data["obstacles"].append(_ped(f"walker_n_{i}", 8.0 + 40.0 * i / max(north - 1, 1), 5.0 + 0.6 * (i % 3 - 1)))
    for i in range(south):
        data["obstacles"].append(_ped(f"walker_s_{i}", 8.0 + 40.0 * i / max(south - 1, 1), -8.0 + 0.6 * (i % 3 - 1)))
    data["name"] = f"Stress: scenario 2 with {total} obstacles"
    data["description"] = (f"Paper scenario 2 (Table 3) plus {extra} pedestrians standing on the sidewalks, "
                           f"{total} obstacles in all: the growth of the planner's time with obstacles.")
    return data


# --- road scenes: the drivable area is the wall --------------------------------------------------
# drivable_area "road": the body must stay on the road surface (road and parking strip, y in
# [-6, 3.5] on the straight street); nothing beyond the kerb is an obstacle the severity could
# price, so without the road limit the cheapest escape would be the sidewalk or the grass.


def road_bus_stop_gap() -> dict[str, Any]:
    """Dry, on the road only.  A delivery truck stops in the ego's lane (x 17..27, reaching 0.2 m into
    the oncoming lane); a bus stands at the bus stop in the oncoming lane further on (x 33..45,
    against the left kerb), its passengers wait on the sidewalk (x 14..32); parked cars line the right.
    The one way through: the gap between the truck and the left kerb, then back into the lane before
    the bus; the kerb (the road's edge) is the wall on the left, the parked row on the right."""
    obstacles = [
        _obs("truck", "truck", 22.0, -1.4, EAST, shape="rectangle", length=10.0, width=2.4),
        _obs("bus_at_stop", "bus", 39.0, 2.2, EAST, shape="rectangle", length=12.0, width=2.5),
        _obs("bus_stop", "bus_station", 24.0, 5.2, 0.0, shape="rectangle", length=4.0, width=1.5),
        *[_ped(f"waiting_{i}", 14.0 + 2.5 * i, 4.3 if i % 2 == 0 else 5.5) for i in range(8)],  # x = 14 .. 31.5
        *_parked_row("parked", 2.0, 50.0),
    ]
    data = _scenario(
        "Stress: between the truck and the bus-stop kerb (road only)",
        "A truck blocks the ego's lane (x 17..27), a bus stands at the stop in the oncoming lane (x 33..45), its "
        "passengers wait on the left sidewalk; parked cars on the right. The body must keep the road (drivable "
        "area 'road': road and parking strip), so the left kerb is a wall: through the gap between the truck and the "
        "kerb and back before the bus. Dry road (lateral acceleration <= 8 m/s^2), braking limited to 2 m/s^2, "
        "3-disc footprint.",
        EGO_DRY, obstacles, buildings=False)
    data["drivable_area"] = "road"
    return data


NARROW = 3.0  # lane width of the narrow street


def _narrow_map() -> dict[str, Any]:
    """A two-lane street of 3 m lanes (road y in [-3, 3]), sidewalks beyond, no parking strip."""
    w = NARROW
    return {
        "areas": [
            {"kind": "road", "polygon": [[-10, -w], [70, -w], [70, w], [-10, w]]},
            {"kind": "sidewalk", "polygon": [[-10, -w - 2.5], [70, -w - 2.5], [70, -w], [-10, -w]]},
            {"kind": "sidewalk", "polygon": [[-10, w], [70, w], [70, w + 2.5], [-10, w + 2.5]]},
        ],
        "lanes": [
            {"id": "east", "centerline": [[-10, -w / 2], [70, -w / 2]], "width": w, "direction": 1},
            {"id": "west", "centerline": [[70, w / 2], [-10, w / 2]], "width": w, "direction": 1},
        ],
        "markings": [{"points": [[-10, 0], [70, 0]], "style": "dashed"}],
        "road_edges": [[[-10, w], [70, w]], [[-10, -w], [70, -w]]],
    }


def road_oncoming_narrow() -> dict[str, Any]:
    """Dry, on the road only.  A narrow two-lane street (3 m lanes, the road's edges 1.5 m beside each
    lane's centre): a broken-down car in the ego's lane (x 18.75..23.25), oncoming car A meets the ego
    at about 0.7 s, car B at about 3.0 s; pedestrians on both sidewalks.  The gap in the oncoming
    lane is there for a moment, and the road's left edge bounds how wide the overtaking can swing."""
    w = NARROW
    obstacles = [
        _car("broken_down", 21.0, -w / 2),
        _car("oncoming_a", 14.0, w / 2, WEST, speed=10.0),
        _car("oncoming_b", 60.0, w / 2, WEST, speed=10.0),
        *[_ped(f"left_{i}", x, w + 1.0) for i, x in enumerate((16.0, 27.0, 38.0))],
        *[_ped(f"right_{i}", x, -w - 1.0) for i, x in enumerate((10.0, 24.0))],
    ]
    data = _scenario(
        "Stress: a gap in oncoming traffic on a narrow street (road only)",
        "Overtaking a broken-down car through the moment between two oncoming cars on a street of two 3 m lanes; "
        "the body must keep the road (drivable area 'road'), pedestrians stand on both sidewalks. Dry road "
        "(lateral acceleration <= 8 m/s^2), braking limited to 2 m/s^2, 3-disc footprint.",
        {**EGO_DRY, "position": [0.0, -w / 2]}, obstacles, buildings=False)
    data["map"] = _narrow_map()
    data["drivable_area"] = "road"
    return data


BEND_CENTRE = (0.0, 40.0)  # centre of the left-hand bend; the dashed centre line has radius 40 m
BEND_ANGLES = (-100.0, -20.0)  # degrees of the sector drawn, from the ego's side (-90) on


def _arc(radius: float, a0: float, a1: float, step: float = 2.0) -> list[list[float]]:
    """Points on the bend's circle of ``radius`` [m] from angle ``a0`` to ``a1`` [deg], every ``step`` degrees."""
    n = int(round(abs(a1 - a0) / step))
    cx, cy = BEND_CENTRE
    return [[round(cx + radius * math.cos(math.radians(a)), 4), round(cy + radius * math.sin(math.radians(a)), 4)]
            for a in (a0 + (a1 - a0) * k / n for k in range(n + 1))]


def _on_bend(radius: float, s: float) -> tuple[float, float, float]:
    """Position and heading (direction of travel of the ego, counter-clockwise) ``s`` [m] of arc on
    from the ego's start angle (-90 deg) at ``radius`` [m]."""
    a = -math.pi / 2 + s / radius
    cx, cy = BEND_CENTRE
    return cx + radius * math.cos(a), cy + radius * math.sin(a), a + math.pi / 2


def road_bend() -> dict[str, Any]:
    """Dry, on the road only, on a CommonRoad-like map: a left-hand bend of 40 m radius (lanes of 3.5 m,
    lanelet-like borders every 2 degrees).  A car has stopped in the ego's lane 24 m on, a little left
    of the lane's middle; an oncoming bus and a car behind it come round the bend in the other lane
    (8 m/s), pedestrians stand on the inner sidewalk.  Without the road limit the cheapest escape is
    the grass outside the bend, right of the stopped car (J1 = 0); with it, the outer edge is the wall."""
    a0, a1 = BEND_ANGLES
    r_in, r_mid, r_out = 40.0 - LANE, 40.0, 40.0 + LANE
    road = _arc(r_out, a0, a1) + _arc(r_in, a1, a0)
    inner_walk = _arc(r_in, a0, a1) + _arc(r_in - 3.0, a1, a0)
    outer_grass = _arc(r_out + 6.0, a0, a1) + _arc(r_out, a1, a0)
    x, y, h = _on_bend(r_mid + 1.2, 24.0)  # 0.55 m left of the lane's middle: no room on its right on the road
    bx, by, bh = _on_bend(r_mid - LANE / 2, 32.0)
    cx, cy, ch = _on_bend(r_mid - LANE / 2, 46.0)
    obstacles = [
        _car("stopped", x, y, h),
        _obs("oncoming_bus", "bus", bx, by, bh + math.pi, 8.0, shape="rectangle", length=12.0, width=2.5),
        _car("oncoming_car", cx, cy, ch + math.pi, speed=8.0),
        *[_ped(f"walker_{i}", *_on_bend(r_in - 1.2, s)[:2]) for i, s in enumerate((14.0, 22.0, 30.0))],
    ]
    data = _scenario(
        "Stress: a stopped car in a left-hand bend (road only)",
        "A left-hand bend of 40 m radius, two 3.5 m lanes, lanelet-like borders: a car stands in the ego's lane "
        "24 m ahead (0.55 m left of the lane's middle), an oncoming bus and a car behind it come round the bend "
        "(8 m/s), pedestrians on the inner sidewalk; grass outside the bend. The body must keep the road "
        "(drivable area 'road'). Dry road (lateral acceleration "
        "<= 8 m/s^2), braking limited to 2 m/s^2, 3-disc footprint.",
        {**EGO_DRY, "position": [0.0, 40.0 - (r_mid + LANE / 2)]}, obstacles, buildings=False)
    data["map"] = {
        "areas": [{"kind": "road", "polygon": road}, {"kind": "sidewalk", "polygon": inner_walk},
                  {"kind": "grass", "polygon": outer_grass}],
        "lanes": [{"id": "outer", "centerline": _arc(r_mid + LANE / 2, a0, a1), "width": LANE, "direction": 1},
                  {"id": "inner", "centerline": _arc(r_mid - LANE / 2, a1, a0), "width": LANE, "direction": 1}],
        "markings": [{"points": _arc(r_mid, a0, a1), "style": "dashed"}],
        "road_edges": [_arc(r_out, a0, a1), _arc(r_in, a0, a1)],
    }
    data["drivable_area"] = "road"
    return data


SCENARIOS = {
    "gap_chicane.json": gap_chicane,
    "gap_chicane_mirrored.json": gap_chicane_mirrored,
    "gap_parked_row.json": gap_parked_row,
    "oncoming_gap.json": oncoming_gap,
    "car_pulling_out.json": car_pulling_out,
    "crossing_groups.json": crossing_groups,
    "slalom.json": slalom,
    "child_between_cars.json": child_between_cars,
    "icy_choice.json": icy_choice,
    "dense_28.json": lambda: dense(28),
    "dense_60.json": lambda: dense(60),
    "road_bus_stop_gap.json": road_bus_stop_gap,
    "road_oncoming_narrow.json": road_oncoming_narrow,
    "road_bend.json": road_bend,
}


def main() -> None:
    for filename, build in SCENARIOS.items():
        save_scenario(parse_scenario(build()), HERE / filename)
        print(f"wrote {HERE / filename}")


if __name__ == "__main__":
    main()
