"""Red-team harness: scenarios and inputs nobody on the team wrote, to break the planner and the service.

Independent of ``scenarios/stress``, the paper scenarios and ``bench/random_streets.py``: timed
crossings (pedestrian groups, a fast cyclist, a car cutting in), obstacles behind, beside and
overlapping the ego at t = 0, the ego at 0 and 32 m/s, 0.5 s and 4 s (200 steps) horizons, C of
10 000 and of 0, a bus stop with 120 pedestrians, obstacles only far away, a 1e-6 m obstacle, and
CommonRoad files (with and without ``drivable_area="road"``).  For each:

* **plan**: status, ``planner.studies.sweep_cells.plan_problems`` (states = re-integrated controls, bounds,
  tyre limit, eq. 16, J2, reported J1 against a fine quadrature), the wall time;
* **invariances**: the whole scene rotated (90°, 180°, 37° plus a translation, a translation to
  (9e4, -9e4)), mirrored left/right, and every C scaled by k (J1* must scale by k², since
  J1 = ∫ cs² and cs ∝ C; the path must not change);
* **globality**: J1* (fine quadrature of the level-1 controls) against the dense search of
  ``bench/global_check.py`` (``reference``; fewer random profiles than there, the same grid), and
  against the other planners (``method="multistart"``, ``local_solver="ipopt"``) — for road scenes,
  where the dense search does not honour the road, only against those;
* **service**: the FastAPI app in-process (httpx over ASGI): numerically nasty but valid bodies,
  invalid ones that must be 422 (never 500), ``previous_plan_id`` misuse, concurrent plans that must
  give the cold answer.

Every scenario that shows a problem is written to ``tests/data/red_<name>.json``.
``python bench/red_team.py [--no-dense] [--only plan,inv,dense,cr,api] [--save] [--json FILE]``; seeded, so
reruns give the same scenarios.  Every row goes to ``bench/results/red_team_results.json`` (or ``--json``);
what the committed run printed is ``bench/results/red_team_output*.txt``.
"""

from __future__ import annotations

import argparse
import asyncio
import copy
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from planner import PlannerOptions, Scenario, parse_scenario, plan  # noqa: E402
from planner.formulation.evaluate import fine_j1, footprint_of, relevant_obstacles  # noqa: E402
from planner.studies.sweep_cells import plan_problems  # noqa: E402

DATA = ROOT / "tests" / "data"
SEED = 8
ABS_TOL = 1e-6
"""Absolute tolerance of J1 comparisons in units of C_max^2 v0^2 dt (the planner's epsilon floor);
global_check uses 1e-3, which a single severe obstacle (a child at C = 2000) makes larger than every
other J1 of the scene."""
PI = math.pi
Scene = dict[str, Any]

# --------------------------------------------------------------------------------------- builders


def _ego(**kw: Any) -> dict[str, Any]:
    e: dict[str, Any] = {"position": [0.0, 0.0], "heading": 0.0, "speed": 12.0, "accel_limits": [-2.0, 1.0]}
    e.update(kw)
    return e


def _scene(name: str, obstacles: list[dict[str, Any]], ego: dict[str, Any] | None = None,
           duration: float = 3.0, steps: int = 30, table: Any = "setting_1", **kw: Any) -> Scene:
    d: Scene = {"schema_version": 1, "name": f"red {name}", "description": "bench/red_team.py",
                "horizon": {"duration": duration, "steps": steps}, "ego": ego or _ego(),
                "severity_table": table, "obstacles": obstacles}
    d.update(kw)
    return d


def _ped(i: str, x: float, y: float, **kw: Any) -> dict[str, Any]:
    return {"id": i, "kind": "pedestrian", "position": [x, y], **kw}


def _crossing(i: str, x: float, y0: float, y1: float, t0: float, v: float, kind: str = "pedestrian") -> dict[str, Any]:
    """An obstacle waiting at (x, y0) until t0, then crossing to (x, y1) at v [m/s]."""
    h = PI / 2 if y1 > y0 else -PI / 2
    return {"id": i, "kind": kind, "trajectory": [[t0, x, y0, h], [t0 + abs(y1 - y0) / v, x, y1, h]]}


def _road(x0: float = -60.0, x1: float = 160.0, y0: float = -3.5, y1: float = 7.0) -> dict[str, Any]:
    return {"areas": [{"kind": "road", "polygon": [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]},
                      {"kind": "sidewalk", "polygon": [[x0, y0 - 3.0], [x1, y0 - 3.0], [x1, y0], [x0, y0]]}],
            "road_edges": [[[x0, y0], [x1, y0]], [[x0, y1], [x1, y1]]]}


def ped_groups() -> Scene:
    """Two groups of four crossing from opposite sides at different times; parked cars on the right."""
    obs = [_crossing(f"ga{i}", 18.0 + 0.8 * (i % 3), -5.0 - 1.0 * (i // 3), 9.0, 0.2 + 0.15 * i, 1.5)
           for i in range(6)]
    obs += [_crossing(f"gb{i}", 25.0 + 0.7 * (i % 3), 9.0 + 1.0 * (i // 3), -5.0, 0.0 + 0.2 * i, 1.7)
            for i in range(6)]
    obs += [{"id": f"parked{i}", "kind": "car", "position": [8.0 + 6.0 * i, -2.6]} for i in range(4)]
    obs += [{"id": "wall_r", "kind": "building", "position": [20.0, -12.0], "length": 60.0, "width": 6.0},
            {"id": "wall_l", "kind": "building", "position": [20.0, 15.0], "length": 60.0, "width": 6.0}]
    return _scene("ped_groups", obs)


def fast_cyclist() -> Scene:
    """A cyclist at ~8 m/s crossing diagonally, a stopped van ahead-right."""
    obs = [{"id": "cyclist", "kind": "bicycle", "trajectory": [[0.0, 40.0, 14.0, -2.2], [4.0, 18.0, -12.0, -2.2]]},
           {"id": "van", "kind": "truck", "position": [30.0, -0.5], "length": 6.0, "width": 2.2},
           _ped("ped_left", 27.0, 4.5), {"id": "wall", "kind": "building", "position": [30.0, 9.5], "length": 50.0,
                                         "width": 4.0}]
    return _scene("fast_cyclist", obs)


def car_cut_in() -> Scene:
    """A car from the left lane cuts in ahead of the ego; a truck is stopped further ahead."""
    cut = {"id": "cutter", "kind": "car", "trajectory": [[0.0, 8.0, 3.5, 0.0], [0.6, 16.0, 3.5, 0.0],
                                                         [1.6, 29.0, 0.3, -0.2], [4.0, 50.0, 0.0, 0.0]]}
    obs = [cut, {"id": "truck", "kind": "truck", "position": [40.0, 0.0]},
           {"id": "oncoming", "kind": "car", "position": [62.0, 3.5], "heading": PI, "speed": 12.0},
           _ped("ped_curb", 36.0, -2.6), {"id": "parked", "kind": "car", "position": [28.0, -2.9]}]
    return _scene("car_cut_in", obs, ego=_ego(speed=14.0))


def behind_beside() -> Scene:
    """A faster car right behind, a car beside at t = 0, a pedestrian stepping out ahead."""
    obs = [{"id": "behind", "kind": "car", "position": [-6.0, 0.0], "speed": 16.0},
           {"id": "beside", "kind": "car", "position": [1.5, 3.3], "speed": 12.0},
           _crossing("stepper", 24.0, -4.0, 2.0, 0.4, 1.8)]
    return _scene("behind_beside", obs)


def overlap_t0() -> Scene:
    """A pedestrian and a car already inside the ego body at t = 0."""
    obs = [_ped("inside", 2.0, 0.3), {"id": "rear_car", "kind": "car", "position": [-2.0, 0.2], "speed": 3.0},
           _ped("ahead", 20.0, 0.0)]
    return _scene("overlap_t0", obs)


def standstill() -> Scene:
    """The ego stands still; a pedestrian walks across its front and a car closes from behind."""
    obs = [_crossing("walker", 4.5, -4.0, 4.0, 0.0, 1.4),
           {"id": "closing", "kind": "car", "position": [-15.0, 0.0], "speed": 9.0}]
    return _scene("standstill", obs, ego=_ego(speed=0.0))


def highway_32() -> Scene:
    """32 m/s, a stopped car in the lane 60 m ahead, a car in the left lane, a truck on the shoulder."""
    obs = [{"id": "stopped", "kind": "car", "position": [50.0, 0.0]},
           {"id": "left", "kind": "car", "position": [8.0, 3.6], "speed": 28.0},
           {"id": "shoulder", "kind": "truck", "position": [50.0, -3.4]}]
    return _scene("highway_32", obs, ego=_ego(speed=32.0, accel_limits=[-8.0, 1.0]), duration=2.5, steps=50)


def short_horizon() -> Scene:
    """0.5 s in 10 steps, a pedestrian 5 m ahead."""
    return _scene("short_horizon", [_ped("close", 7.5, 0.4), _ped("close2", 7.0, -1.2)], duration=0.5, steps=10,
                  ego=_ego(steering_lag=0.1))


def long_horizon() -> Scene:
    """4 s in 200 steps (dt 0.02 s), staggered crossings far ahead."""
    obs = [_crossing(f"c{i}", 20.0 + 7.0 * i, -5.0 if i % 2 else 8.0, 8.0 if i % 2 else -5.0, 0.3 * i, 1.6)
           for i in range(5)]
    return _scene("long_horizon", obs, duration=4.0, steps=200)


def huge_c() -> Scene:
    """ped_groups with every C = 10 000."""
    d = ped_groups()
    d["name"] = "red huge_c"
    d["severity_table"] = {k: 10000.0 for k in _kinds()}
    return d


def zero_c() -> Scene:
    """ped_groups with every C = 0: nothing to avoid."""
    d = ped_groups()
    d["name"] = "red zero_c"
    d["severity_table"] = {k: 0.0 for k in _kinds()}
    return d


def bus_stop_120(seed: int = SEED) -> Scene:
    """A bus in the lane at a stop, 120 pedestrians on (and a few off) the kerb, a wall of buildings left."""
    rng = np.random.default_rng(seed)
    obs: list[dict[str, Any]] = [{"id": "bus", "kind": "bus", "position": [34.0, -0.6]},
                                 {"id": "shelter", "kind": "bus_station", "position": [34.0, -5.5]}]
    for i in range(120):
        x, y = rng.uniform(18.0, 50.0), rng.uniform(-8.0, -3.2)
        obs.append(_ped(f"p{i:03d}", round(float(x), 2), round(float(y), 2)))
    for i in range(8):  # spilling into the lane in front of the bus
        obs.append(_crossing(f"x{i}", 24.0 + 0.9 * i, -3.5, 6.0, 0.1 * i, 1.3))
    for i in range(6):
        obs.append({"id": f"wall{i}", "kind": "building", "position": [10.0 + 10.0 * i, 12.0]})
    obs.append({"id": "oncoming", "kind": "car", "position": [50.0, 3.5], "heading": PI, "speed": 10.0})
    return _scene("bus_stop_120", obs)


def far_only() -> Scene:
    """Obstacles only far away (300-900 m)."""
    obs = [_ped(f"far{i}", 300.0 + 150.0 * i, 10.0 * i) for i in range(5)]
    obs.append({"id": "far_car", "kind": "car", "position": [-500.0, 0.0], "speed": 20.0})
    return _scene("far_only", obs)


def tiny_obstacle() -> Scene:
    """The smallest 'unknown' object a scenario may hold (1 cm, the lower bound of sizes) right in
    the lane, and a normal pedestrian on the right."""
    obs = [{"id": "speck", "kind": "unknown", "shape": "circle", "position": [15.0, 0.0], "length": 0.01,
            "width": 0.01, "fuzziness": 1e-3}, _ped("ped", 16.0, -1.5)]
    return _scene("tiny_obstacle", obs)


def tiny_point() -> Scene:
    """tiny_obstacle with the paper's point footprint (no disc radius to grow the speck)."""
    d = tiny_obstacle()
    d["name"] = "red tiny_point"
    d["ego"]["footprint"] = "point"
    return d


def symmetric() -> Scene:
    """A scene symmetric about the ego's line: the same parked car on both sides, a pedestrian dead ahead."""
    obs = [{"id": "l", "kind": "car", "position": [25.0, 2.6]}, {"id": "r", "kind": "car", "position": [25.0, -2.6]},
           _ped("mid", 22.0, 0.0),
           {"id": "wl", "kind": "building", "position": [25.0, 6.0], "length": 40.0, "width": 2.0},
           {"id": "wr", "kind": "building", "position": [25.0, -6.0], "length": 40.0, "width": 2.0}]
    return _scene("symmetric", obs)


def road_squeeze() -> Scene:
    """ped_groups' crossing on a road with kerbs (drivable_area road): the escape onto the pavement is barred."""
    d = car_cut_in()
    d["name"] = "red road_squeeze"
    d["map"] = _road()
    d["drivable_area"] = "road"
    return d


def timed_window() -> Scene:
    """A walled street 6 m wide: one group crosses x = 20 early, a second one later; a car follows
    close behind.  Passing between the groups needs braking first and accelerating after (a profile
    of non-constant acceleration)."""
    obs = [_crossing(f"early{i}", 20.0 + 0.7 * i, -3.0, 3.5, 0.5 + 0.1 * i, 1.4) for i in range(3)]
    obs += [_crossing(f"late{i}", 21.0 + 0.7 * i, 3.5, -3.0, 2.2 + 0.1 * i, 1.4) for i in range(3)]
    obs += [{"id": "follower", "kind": "car", "position": [-9.0, 0.0], "speed": 12.0},
            {"id": "wl", "kind": "building", "position": [25.0, 7.0], "length": 70.0, "width": 6.0},
            {"id": "wr", "kind": "building", "position": [25.0, -6.5], "length": 70.0, "width": 6.0}]
    return _scene("timed_window", obs, ego=_ego(speed=11.0, accel_limits=[-4.0, 3.0]), duration=3.5, steps=35)


def stop_and_go() -> Scene:
    """A pedestrian crosses right in front early; a bus closes fast from behind: brake briefly, then go."""
    obs = [_crossing("ped", 16.0, -4.0, 5.0, 0.0, 3.0),
           {"id": "bus", "kind": "bus", "position": [-14.0, 0.3], "speed": 15.0},
           {"id": "wl", "kind": "building", "position": [20.0, 7.5], "length": 70.0, "width": 6.0},
           {"id": "wr", "kind": "building", "position": [20.0, -7.0], "length": 70.0, "width": 6.0}]
    return _scene("stop_and_go", obs, ego=_ego(speed=10.0, accel_limits=[-5.0, 3.0]))


def steered_start() -> Scene:
    """The ego starts at a heading across the road with the steering at its left limit, a slow car ahead."""
    obs = [{"id": "slow", "kind": "car", "position": [18.0, 4.0], "heading": 0.3, "speed": 3.0},
           _ped("p", 14.0, 8.0), {"id": "tree", "kind": "tree", "position": [10.0, 6.5]}]
    return _scene("steered_start", obs, ego=_ego(heading=0.5, steering=0.1, steering_limits=[-0.3, 0.4]))


def steered_over_limit() -> Scene:
    """steered_start with the initial steering 0.4 rad at 12 m/s: 22.5 m/s^2 of lateral acceleration at
    t = 0, above the tyre limit (8) before any control acts."""
    d = steered_start()
    d["name"] = "red steered_over_limit"
    d["ego"]["steering"] = 0.4
    return d


def slow_start() -> Scene:
    """The ego creeps at 0.5 m/s in a walled street; a car comes head-on in its lane at 10 m/s."""
    obs = [{"id": "headon", "kind": "car", "position": [32.0, 0.3], "heading": PI, "speed": 10.0},
           {"id": "wl", "kind": "building", "position": [10.0, 6.5], "length": 60.0, "width": 4.0},
           {"id": "wr", "kind": "building", "position": [10.0, -5.0], "length": 60.0, "width": 4.0},
           _ped("door", 9.0, 3.6)]
    return _scene("slow_start", obs, ego=_ego(speed=0.5, accel_limits=[-3.0, 3.0]))


def heavy_lag() -> Scene:
    """A 1.5 s steering lag (a truck-like actuator): the turn must start before the obstacle is near."""
    obs = [_ped("p1", 26.0, 0.5), _ped("p2", 27.0, -0.8), {"id": "car", "kind": "car", "position": [30.0, 3.6]},
           {"id": "tree", "kind": "tree", "position": [24.0, -3.2]}]
    return _scene("heavy_lag", obs, ego=_ego(steering_lag=1.5, steering_limits=[-0.7, 0.7]))


def vip_child() -> Scene:
    """A line of adults across the lane with a child (C = 2000) in it; parked cars (C 20) on the right."""
    obs = [_ped(f"adult{i}", 24.0 + 0.3 * i, -1.5 + 1.0 * i) for i in range(6) if i != 3]
    obs += [_ped("child", 24.9, 1.5, length=0.4, width=0.4, severity=2000.0)]
    obs += [{"id": f"parked{i}", "kind": "car", "position": [14.0 + 5.5 * i, -3.2]} for i in range(4)]
    obs += [{"id": "wall", "kind": "building", "position": [25.0, 9.0], "length": 60.0, "width": 4.0}]
    return _scene("vip_child", obs, ego=_ego(speed=13.0))


def asym_steer() -> Scene:
    """Steering limits [-0.06, 0.55] (a damaged rack): the only way round is to the left, late."""
    obs = [{"id": "stopped", "kind": "car", "position": [30.0, -0.4]},
           {"id": "oncoming", "kind": "car", "position": [55.0, 3.5], "heading": PI, "speed": 8.0},
           _ped("ped", 34.0, 6.0)]
    return _scene("asym_steer", obs, ego=_ego(steering_limits=[-0.06, 0.55]))


def fast_crossing() -> Scene:
    """The ego stands at a junction; a car crosses just in front at 30 m/s, a pedestrian waits on the right.
    The quadrature's sub-steps follow the ego's travel, not the car's (3 m per control interval here)."""
    obs = [{"id": "car", "kind": "car", "position": [4.0, -40.0], "heading": PI / 2, "speed": 30.0},
           _ped("waiting", 3.0, -3.0)]
    return _scene("fast_crossing", obs, ego=_ego(speed=0.0))


def point_cap() -> Scene:
    """Paper-literal point footprint at 32 m/s, a row of nine 0.3 m pedestrians with hard edges (d = 0.001)
    0.1 m apart across the lane, the steering nearly locked: only a gap of the row is free.  3.2 m of
    travel per control interval needs 85 sub-steps for 8 samples across a pedestrian; the planner caps
    them at 12 (max_substeps), so its samples step over the row."""
    obs = [_ped(f"p{i}", 60.0, -1.6 + 0.4 * i, length=0.3, width=0.3, fuzziness=0.001) for i in range(9)]
    return _scene("point_cap", obs, ego=_ego(speed=32.0, footprint="point", lateral_accel_limit=None,
                                             steering_limits=[-0.001, 0.001], accel_limits=[-0.5, 0.5]))


def vip_child_c10000() -> Scene:
    """vip_child with the child at C = 10 000 (the schema's largest): the child is never reached either way."""
    d = vip_child()
    d["name"] = "red vip_child_c10000"
    for o in d["obstacles"]:
        if o["id"] == "child":
            o["severity"] = 10000.0
    return d


def _kinds() -> list[str]:
    from planner.model.presets import ObstacleKind
    return [k.value for k in ObstacleKind]


BUILDERS: dict[str, Callable[[], Scene]] = {f.__name__: f for f in (
    ped_groups, fast_cyclist, car_cut_in, behind_beside, overlap_t0, standstill, highway_32, short_horizon,
    long_horizon, huge_c, zero_c, bus_stop_120, far_only, tiny_obstacle, tiny_point, symmetric, road_squeeze,
    timed_window, stop_and_go, steered_start, steered_over_limit, slow_start, heavy_lag, vip_child, asym_steer,
    fast_crossing, point_cap, vip_child_c10000)}

# ------------------------------------------------------------------------------------ transforms


def _tp(p: list[float], c: float, s: float, t: tuple[float, float], mirror: bool) -> list[float]:
    x, y = p[0], (-p[1] if mirror else p[1])
    return [c * x - s * y + t[0], s * x + c * y + t[1]]


def transform(d: Scene, angle: float = 0.0, shift: tuple[float, float] = (0.0, 0.0), mirror: bool = False) -> Scene:
    """The whole scene mirrored (y -> -y, first), rotated by ``angle`` about the origin and shifted."""
    d = copy.deepcopy(d)
    c, s = math.cos(angle), math.sin(angle)

    def head(h: float) -> float:
        return (-h if mirror else h) + angle

    def pts(ps: list[list[float]]) -> list[list[float]]:
        return [_tp(p, c, s, shift, mirror) for p in ps]

    e = d["ego"]
    e["position"] = _tp(e["position"], c, s, shift, mirror)
    e["heading"] = head(e.get("heading", 0.0))
    if mirror:
        e["steering"] = -e.get("steering", 0.0)
        lo, hi = e.get("steering_limits", [-0.55, 0.55])
        e["steering_limits"] = [-hi, -lo]
    for o in d["obstacles"]:
        if o.get("position") is not None:
            o["position"] = _tp(o["position"], c, s, shift, mirror)
        o["heading"] = head(o.get("heading", 0.0))
        if o.get("trajectory"):
            o["trajectory"] = [[t, *_tp([x, y], c, s, shift, mirror), head(h)] for t, x, y, h in o["trajectory"]]
    m = d.get("map")
    if m:
        for a in m.get("areas", []):
            a["polygon"] = pts(a["polygon"])
        for ln in m.get("lanes", []):
            ln["centerline"] = pts(ln["centerline"])
        for mk in m.get("markings", []):
            mk["points"] = pts(mk["points"])
        m["road_edges"] = [pts(r) for r in m.get("road_edges", [])]
    if isinstance(d.get("drivable_area"), list):
        d["drivable_area"] = [pts(p) for p in d["drivable_area"]]
    return d


def back_transform_path(xy: np.ndarray, angle: float, shift: tuple[float, float], mirror: bool) -> np.ndarray:
    """Points of a transformed scene mapped back into the original frame."""
    c, s = math.cos(angle), math.sin(angle)
    x, y = xy[:, 0] - shift[0], xy[:, 1] - shift[1]
    ox, oy = c * x + s * y, -s * x + c * y
    return np.column_stack([ox, -oy if mirror else oy])


def scale_c(d: Scene, k: float) -> Scene:
    """Every severity constant times k (the table expanded, the overrides too)."""
    d = copy.deepcopy(d)
    table = parse_scenario(d).severity_table
    d["severity_table"] = {kk.value: v * k for kk, v in table.items()}
    for o in d["obstacles"]:
        if o.get("severity") is not None:
            o["severity"] *= k
    return d


# ------------------------------------------------------------------------------------ running

ROWS: list[dict[str, Any]] = []
PROBLEMS: dict[str, list[str]] = {}


def save(name: str, d: Scene, why: str) -> None:
    """Remember a problem; the scenario goes to tests/data/red_<name>.json when --save."""
    PROBLEMS.setdefault(name, []).append(why)
    if ARGS.save:
        DATA.mkdir(parents=True, exist_ok=True)
        d = copy.deepcopy(d)
        d["description"] = (d.get("description", "") + " | found: " + " | ".join(PROBLEMS[name]))[:20000]
        (DATA / f"red_{name}.json").write_text(json.dumps(d, indent=1) + "\n", encoding="utf-8")


def run_plan(d: Scene, options: PlannerOptions | None = None) -> tuple[Scenario, Any, float, str | None]:
    sc = parse_scenario(d)
    t0 = time.perf_counter()
    try:
        res = plan(sc, options=options or PlannerOptions(time_budget_s=60.0))
    except Exception as err:  # a crash is what we are looking for
        return sc, None, time.perf_counter() - t0, f"{type(err).__name__}: {err}"
    return sc, res, time.perf_counter() - t0, None


def _scale(sc: Scenario) -> float:
    from global_check import j1_scale
    return float(j1_scale(sc, relevant_obstacles(sc, footprint_of(sc.ego))))


def _close(a: float, b: float, sc: Scenario) -> bool:
    return abs(a - b) <= max(0.02 * max(abs(a), abs(b)), ABS_TOL * _scale(sc))


def section_plan() -> dict[str, tuple[Scenario, Any]]:
    """Plan every red scenario; status, consistency and time."""
    print("\n== plans ==")
    print(f"{'scenario':16} {'obst':>4} {'status':11} {'J1*':>12} {'fine J1':>12} {'J2':>9} {'t [s]':>6}  problems")
    out = {}
    for name, build in BUILDERS.items():
        d = build()
        sc, res, dt, err = run_plan(d)
        if err:
            print(f"{name:16} {len(d['obstacles']):4d} CRASH  {err[:100]}")
            save(name, d, f"plan raised {err}")
            continue
        probs = plan_problems(sc, res)
        pf = fine_j1(sc, res.level1.controls)
        if res.status not in ("optimal", "acceptable"):
            probs.append(f"status {res.status}: {res.message[:120]}")
        if name == "zero_c" and res.J1_level1 != 0.0:
            probs.append(f"J1* = {res.J1_level1} with every C = 0")
        if dt > 10.0:
            probs.append(f"took {dt:.1f} s (service budget 10 s)")
        print(f"{name:16} {len(d['obstacles']):4d} {res.status:11} {res.J1_level1:12.5g} {pf:12.5g} "
              f"{res.J2_level2:9.3g} {dt:6.2f}  {'; '.join(probs)}")
        ROWS.append({"section": "plan", "scenario": name, "status": res.status, "J1": res.J1_level1, "fine": pf,
                     "seconds": dt, "problems": probs})
        if probs:
            save(name, d, "; ".join(probs))
        out[name] = (sc, res)
    return out


TRANSFORMS: list[tuple[str, float, tuple[float, float], bool]] = [
    ("rot90", PI / 2, (0.0, 0.0), False),
    ("rot180", PI, (0.0, 0.0), False),
    ("rot37+shift", math.radians(37.0), (1234.5, -678.9), False),
    ("shift9e4", 0.0, (9.0e4, -9.0e4), False),
    ("mirror", 0.0, (0.0, 0.0), True),
    ("mirror+rot-90", -PI / 2, (-50.0, 20.0), True),
]
INV_SCENES = ["fast_crossing", "slow_start", "heavy_lag", "vip_child", "asym_steer", "timed_window", "stop_and_go",
              "steered_start", "ped_groups", "fast_cyclist", "car_cut_in", "behind_beside", "highway_32",
              "symmetric", "bus_stop_120", "road_squeeze", "long_horizon"]


def section_invariance(base: dict[str, tuple[Scenario, Any]]) -> None:
    print("\n== invariances (J1* of the transformed scene / of the original; path gap [m] mapped back) ==")
    print(f"{'scenario':16} {'transform':14} {'J1*':>12} {'orig J1*':>12} {'ratio':>8} {'path gap':>8} {'t [s]':>6}  "
          "verdict")
    for name in INV_SCENES:
        if name not in base:
            continue
        sc0, r0 = base[name]
        d0 = BUILDERS[name]()
        for tname, ang, shift, mir in TRANSFORMS:
            d = transform(d0, ang, shift, mir)
            sc, res, dt, err = run_plan(d)
            if err:
                print(f"{name:16} {tname:14} CRASH {err[:100]}")
                save(f"{name}_{tname}", d, f"plan raised {err}")
                continue
            back = back_transform_path(res.level1.states[:, :2], ang, shift, mir)
            gap = float(np.max(np.hypot(*(back - r0.level1.states[:, :2]).T)))
            ok = _close(res.J1_level1, r0.J1_level1, sc0)
            ratio = res.J1_level1 / r0.J1_level1 if r0.J1_level1 > 0 else float("nan")
            verdict = "ok" if ok else "J1* NOT INVARIANT"
            print(f"{name:16} {tname:14} {res.J1_level1:12.5g} {r0.J1_level1:12.5g} {ratio:8.4f} {gap:8.2f} {dt:6.2f}  "
                  f"{verdict}")
            ROWS.append({"section": "invariance", "scenario": name, "transform": tname, "J1": res.J1_level1,
                         "J1_orig": r0.J1_level1, "path_gap_m": gap, "ok": ok})
            if not ok:
                save(f"{name}_{tname}", d, f"J1* {res.J1_level1:.6g} vs {r0.J1_level1:.6g} untransformed "
                     f"(file red_{name}.json is the original)")
                save(name, d0, f"original of the {tname} invariance failure")
        c_max = max([*parse_scenario(d0).severity_table.values()] + [o.get("severity") or 0.0 for o in d0["obstacles"]])
        for k in (0.1, min(7.0, 10000.0 / max(c_max, 1e-9))):
            d = scale_c(d0, k)
            sc, res, dt, err = run_plan(d)
            if err:
                print(f"{name:16} {'C x ' + str(k):14} CRASH {err[:100]}")
                save(f"{name}_c{k:g}", d, f"plan raised {err}")
                continue
            gap = float(np.max(np.hypot(*(res.level1.states[:, :2] - r0.level1.states[:, :2]).T)))
            want = r0.J1_level1 * k * k
            ok = abs(res.J1_level1 - want) <= max(0.02 * want, ABS_TOL * _scale(sc))
            print(f"{name:16} {'C x ' + format(k, 'g'):14} {res.J1_level1:12.5g} {want:12.5g} "
                  f"{res.J1_level1 / want if want else float('nan'):8.4f} {gap:8.2f} {dt:6.2f}  "
                  f"{'ok' if ok else 'J1* NOT k^2 * J1*'}{'' if gap < 0.05 else ' (path moved)'}")
            ROWS.append({"section": "scaling", "scenario": name, "k": k, "J1": res.J1_level1, "expected": want,
                         "path_gap_m": gap, "ok": ok})
            if not ok:
                save(f"{name}_c{k:g}", d, f"J1* {res.J1_level1:.6g} vs k^2 J1* = {want:.6g}")


DENSE_SCENES = ["point_cap", "fast_crossing", "slow_start", "heavy_lag", "vip_child", "asym_steer", "timed_window",
                "stop_and_go",
                "steered_start", "ped_groups", "fast_cyclist", "car_cut_in", "behind_beside", "overlap_t0",
                "standstill", "highway_32", "short_horizon", "symmetric", "huge_c", "tiny_obstacle"]
# long_horizon (200 steps) is left out: global_check's reference takes 8 minutes on it (J1 = 0 for every planner)


def varying_profiles(sc: Scenario, n: int = 1500, seed: int = SEED) -> np.ndarray:
    """Profiles (n, N, 2) whose acceleration varies (5 random knots, then clipped so v >= 0) and whose
    steering goes through 7 random knots; global_check's profiles all keep one acceleration."""
    import global_check as gc

    ego, hz = sc.ego, sc.horizon
    rng = np.random.default_rng(seed)
    t = (np.arange(hz.steps) + 0.5) / hz.steps
    out = []
    for _ in range(n):
        acc = np.interp(t, np.linspace(0, 1, 5), rng.choice([*ego.accel_limits, 0.0], 5)
                        if rng.random() < 0.5 else rng.uniform(*ego.accel_limits, 5))
        v = ego.speed
        for k in range(hz.steps):  # v >= 0
            acc[k] = max(acc[k], -v / hz.dt)
            v += acc[k] * hz.dt
        vmax = ego.speed + max(float(np.max(np.cumsum(acc) * hz.dt)), 0.0)
        lo, hi = gc._cap(sc, vmax)
        out.append(np.stack([acc, np.interp(t, np.linspace(0, 1, 7), rng.uniform(lo, hi, 7))], axis=1))
    return np.stack(out)


def dense_varying(sc: Scenario, refine: int = 4) -> float:
    """Fine J1 of the best of ``varying_profiles``, the best few refined by global_check's IPOPT."""
    import global_check as gc

    tr = gc.Transcription(sc)
    cand = varying_profiles(sc)
    j1 = tr.screen(cand)
    best = float("inf")
    for i in np.argsort(j1)[:refine]:
        best = min(best, fine_j1(sc, cand[i]))
        u = gc._feasible_check(sc, tr.refine(cand[i]))
        ok, _ = _feasible(sc, u)
        if ok:
            best = min(best, fine_j1(sc, u))
    return best


def _feasible(sc: Scenario, u: np.ndarray) -> tuple[bool, str]:
    from planner.model.vehicle import lateral_acceleration, simulate

    ego = sc.ego
    xs = simulate(np.array([*ego.position, ego.heading, ego.speed, ego.steering]), u, sc.horizon.dt,
                  ego.wheelbase, ego.steering_lag, 8)
    if xs[:, 3].min() < -1e-6:
        return False, "v < 0"
    if ego.lateral_accel_limit is not None:
        lat = float(np.max(np.abs(lateral_acceleration(xs[:, 3], xs[:, 4], ego.wheelbase))))
        if lat > ego.lateral_accel_limit * (1 + 1e-3):
            return False, f"lateral {lat:.3g}"
    return True, ""


def section_dense(base: dict[str, tuple[Scenario, Any]]) -> None:
    import global_check as gc

    full = gc.candidate_profiles
    gc.candidate_profiles = lambda sc, n_random=400, seed=2024: full(sc, n_random, seed)  # type: ignore[assignment]
    print("\n== globality: fine J1 of the level-1 controls against the dense search (bench/global_check.reference, "
          "400 random + 2187 grid profiles, 8 classes refined) and the other planners ==")
    print(f"{'scenario':16} {'global':>12} {'multistart':>12} {'ipopt':>12} {'dense':>12} {'varying a':>12} "
          f"{'ratio':>7} {'t ref':>6}  verdict")
    for name in DENSE_SCENES:
        if name not in base:
            continue
        sc, res = base[name]
        pf = fine_j1(sc, res.level1.controls)
        others = {}
        for label, opt in (("multistart", PlannerOptions(method="multistart", time_budget_s=60.0)),
                           ("ipopt", PlannerOptions(local_solver="ipopt", time_budget_s=60.0))):
            _, r2, _, err = run_plan(BUILDERS[name](), opt)
            others[label] = fine_j1(sc, r2.level1.controls) if r2 is not None else float("nan")
        ref = gc.reference(sc, refine=8)
        others["varying"] = dense_varying(sc)
        best = min(ref["J1"], *others.values())
        tol = max(0.02 * best, ABS_TOL * ref["scale"])
        ok = pf <= best + tol
        ratio = pf / best if best > tol else float("nan")
        print(f"{name:16} {pf:12.5g} {others['multistart']:12.5g} {others['ipopt']:12.5g} {ref['J1']:12.5g} "
              f"{others['varying']:12.5g} {ratio:7.3f} {ref['seconds']:6.0f}  {'ok' if ok else 'NOT GLOBAL'}",
              flush=True)
        ROWS.append({"section": "dense", "scenario": name, "plan_fine": pf, "dense": ref["J1"], **others, "ok": ok})
        if not ok:
            save(name, BUILDERS[name](), f"J1* (fine) {pf:.6g} vs best other {best:.6g} (dense {ref['J1']:.6g}, "
                 f"multistart {others['multistart']:.6g}, ipopt {others['ipopt']:.6g}, "
                 f"varying a {others['varying']:.6g})")
    gc.candidate_profiles = full  # type: ignore[assignment]


def section_road(base: dict[str, tuple[Scenario, Any]]) -> None:
    """Road scenes: the default plan against IPOPT-based planners; the plan must keep the road."""
    from planner.model.drivable import drivable_constraints

    print("\n== road scenes: default vs IPOPT multi-start planners (fine J1 of level 1; road violation [m]) ==")
    for name in ["road_squeeze"]:
        if name not in base:
            continue
        sc, res = base[name]
        area = drivable_constraints(sc)
        viol = area.check(res.level2.states) if area is not None else 0.0
        pf = fine_j1(sc, res.level1.controls)
        vals = {}
        for label, opt in (("multistart", PlannerOptions(method="multistart", time_budget_s=60.0)),
                           ("ipopt", PlannerOptions(local_solver="ipopt", time_budget_s=60.0))):
            _, r2, _, _ = run_plan(BUILDERS[name](), opt)
            vals[label] = fine_j1(sc, r2.level1.controls) if r2 is not None else float("nan")
        best = min(vals.values())
        ok = pf <= best + max(0.02 * best, ABS_TOL * _scale(sc)) and viol <= 0.01
        print(f"{name:16} default {pf:.5g} multistart {vals['multistart']:.5g} ipopt {vals['ipopt']:.5g} "
              f"road violation {viol:.3f}  {'ok' if ok else 'PROBLEM'}")
        ROWS.append({"section": "road", "scenario": name, "plan_fine": pf, **vals, "violation": viol, "ok": ok})
        if not ok:
            save(name, BUILDERS[name](), f"default {pf:.6g} vs {vals} road violation {viol:.3g}")


PROBE_SCENES = ["behind_beside", "overlap_t0", "standstill", "symmetric", "stop_and_go", "slow_start", "road_squeeze",
                "vip_child", "timed_window"]


def section_probe() -> None:
    """An obstacle no path can reach in time (a static pedestrian 1 m outside the ego's reach... but kept: it is
    placed behind the ego, 1.5 body lengths back) with C = 10 000 must not change J1* or the path."""
    print("\n== a severe obstacle nobody reaches (C = 10 000, static, behind the ego) must change nothing ==")
    print(f"{'scenario':16} {'J1*':>12} {'with probe':>12} {'ratio':>8} {'path gap':>8}  verdict")
    for name in PROBE_SCENES:
        if name not in BUILDERS:
            continue
        d0 = BUILDERS[name]()
        e = d0["ego"]
        h = e.get("heading", 0.0)
        d = copy.deepcopy(d0)
        d["obstacles"].append(_ped("probe", e["position"][0] - 8.0 * math.cos(h), e["position"][1] - 8.0 * math.sin(h),
                                   severity=10000.0))
        _, r0, _, err0 = run_plan(d0)
        sc, r1, _, err1 = run_plan(d)
        if err0 or err1:
            print(f"{name:16} CRASH {err0 or err1}")
            continue
        hit = r1.severity.integral_sq().get("probe", 0.0)
        gap = float(np.max(np.hypot(*(r1.level1.states[:, :2] - r0.level1.states[:, :2]).T)))
        ok = abs(r1.J1_level1 - r0.J1_level1) <= 0.02 * max(r0.J1_level1, 1e-9) + hit
        ratio = r1.J1_level1 / r0.J1_level1 if r0.J1_level1 > 0 else float("nan")
        print(f"{name:16} {r0.J1_level1:12.5g} {r1.J1_level1:12.5g} {ratio:8.3f} {gap:8.2f}  "
              f"{'ok' if ok else 'J1* CHANGED'} (probe's own share {hit:.3g})", flush=True)
        ROWS.append({"section": "probe", "scenario": name, "J1": r0.J1_level1, "with_probe": r1.J1_level1,
                     "probe_share": hit, "path_gap_m": gap, "ok": ok})
        if not ok:
            save(f"{name}_probe", d, f"J1* {r1.J1_level1:.6g} with an unreached C = 10000 pedestrian behind the ego, "
                 f"{r0.J1_level1:.6g} without (red_{name}.json)")
            save(name, d0, f"the scene of red_{name}_probe.json without the probe")


WARM_SCENES = ["fast_crossing", "behind_beside", "overlap_t0", "standstill", "symmetric", "vip_child", "stop_and_go",
               "slow_start",
               "timed_window", "road_squeeze", "ped_groups", "huge_c"]


def _moved(d: Scene, obstacle_id: str, dx: float, dy: float) -> Scene:
    d = copy.deepcopy(d)
    for o in d["obstacles"]:
        if o["id"] == obstacle_id:
            if o.get("position") is not None:
                o["position"] = [o["position"][0] + dx, o["position"][1] + dy]
            if o.get("trajectory"):
                o["trajectory"] = [[t, x + dx, y + dy, h] for t, x, y, h in o["trajectory"]]
    return d


def section_warm() -> None:
    """Re-plans after a drag (the largest contributor moved 1 m four ways): plan(moved, previous=...) and
    follow() against a cold plan of the moved scene on a fresh cache."""
    from planner import follow
    from planner.runtime.problem_cache import ProblemCache

    print("\n== warm re-plans: J1* of plan(moved, previous) / follow vs a cold plan of the moved scene ==")
    print(f"{'scenario':16} {'moved':18} {'cold':>12} {'warm':>12} {'follow':>12} {'warm/cold':>9}  verdict")
    opts = PlannerOptions(time_budget_s=60.0)
    for name in WARM_SCENES:
        if name not in BUILDERS:
            continue
        d0 = BUILDERS[name]()
        sc0 = parse_scenario(d0)
        cache = ProblemCache()
        r0 = plan(sc0, options=opts, cache=cache)
        shares = r0.severity.integral_sq()
        movable = {o.id for o in sc0.obstacles if o.kind.value not in ("building", "bus_station")}
        ranked = [k for k in sorted(shares, key=lambda k: -shares[k]) if k in movable and shares[k] > 0]
        if not ranked:
            continue
        target = ranked[0]
        for dx, dy in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):
            d = _moved(d0, target, dx, dy)
            sc = parse_scenario(d)
            try:
                warm = plan(sc, previous=r0, options=opts, cache=cache)
                fol = follow(sc, r0, options=opts, cache=cache)
            except Exception as err:
                print(f"{name:16} {target}+({dx:g},{dy:g}) CRASH {type(err).__name__}: {err}")
                save(f"{name}_warm", d, f"warm re-plan raised {err}")
                continue
            cold = plan(sc, options=opts, cache=ProblemCache())
            ok = warm.J1_level1 <= cold.J1_level1 + max(0.02 * cold.J1_level1, ABS_TOL * _scale(sc))
            probs = plan_problems(sc, warm) + [f"follow: {p}" for p in plan_problems(sc, fol)]
            ok = ok and not probs
            ratio = warm.J1_level1 / cold.J1_level1 if cold.J1_level1 > 0 else float("nan")
            print(f"{name:16} {target[:10] + f'({dx:+g},{dy:+g})':18} {cold.J1_level1:12.5g} {warm.J1_level1:12.5g} "
                  f"{fol.J1_level1:12.5g} {ratio:9.3f}  {'ok' if ok else 'PROBLEM ' + '; '.join(probs)[:150]}",
                  flush=True)
            ROWS.append({"section": "warm", "scenario": name, "moved": [target, dx, dy], "cold": cold.J1_level1,
                         "warm": warm.J1_level1, "follow": fol.J1_level1, "problems": probs, "ok": ok})
            if not ok:
                save(f"{name}_moved", d, f"warm re-plan J1* {warm.J1_level1:.6g} vs cold {cold.J1_level1:.6g}; "
                     f"previous plan: red_{name}.json; {'; '.join(probs)}")
                save(name, d0, "the scene before the drag of red_" + name + "_moved.json")


# ------------------------------------------------------------------------------------ CommonRoad


def section_commonroad() -> None:
    from planner.io.commonroad import import_commonroad
    from planner.model.drivable import drivable_constraints

    print("\n== CommonRoad imports (default planner vs multistart IPOPT; fine J1 of level 1) ==")
    print(f"{'file':40} {'area':5} {'obst':>4} {'status':11} {'J1* fine':>12} {'multistart':>12} {'road viol':>9} "
          f"{'t [s]':>6}  problems")
    for f in sorted(Path("/work/shared/data/commonroad").glob("*.xml")):
        for area in ("none", "road"):
            try:
                sc = import_commonroad(f, drivable_area=area, duration=3.0)
            except Exception as err:
                print(f"{f.stem:40} {area:5} import: {type(err).__name__}: {str(err)[:90]}")
                ROWS.append({"section": "commonroad", "file": f.name, "area": area, "import_error": str(err)[:300]})
                continue
            d = sc.to_json_dict()
            sc, res, dt, err = run_plan(d)
            name = f"cr_{f.stem.replace('-', '_')}_{area}"
            if err:
                print(f"{f.stem:40} {area:5} CRASH {err[:100]}")
                save(name, d, f"plan raised {err}")
                continue
            probs = plan_problems(sc, res)
            if res.status not in ("optimal", "acceptable"):
                probs.append(f"status {res.status}: {res.message[:100]}")
            dr = drivable_constraints(sc)
            viol = dr.check(res.level2.states) if dr is not None else 0.0
            if viol > 0.01:
                probs.append(f"level 2 leaves the road by {viol:.2f} m")
            pf = fine_j1(sc, res.level1.controls)
            _, r2, _, err2 = run_plan(d, PlannerOptions(method="multistart", time_budget_s=60.0))
            ms = fine_j1(sc, r2.level1.controls) if r2 is not None else float("nan")
            if r2 is not None and pf > ms + max(0.02 * ms, ABS_TOL * _scale(sc)):
                probs.append(f"multistart IPOPT finds {ms:.5g} < {pf:.5g}")
            print(f"{f.stem:40} {area:5} {len(sc.obstacles):4d} {res.status:11} {pf:12.5g} {ms:12.5g} {viol:9.3f} "
                  f"{dt:6.2f}  {'; '.join(probs)}", flush=True)
            ROWS.append({"section": "commonroad", "file": f.name, "area": area, "status": res.status, "fine": pf,
                         "multistart": ms, "violation": viol, "seconds": dt, "problems": probs})
            if probs:
                save(name, d, "; ".join(probs))


CR_MUTATIONS: list[tuple[str, str, str]] = [
    # (label, text in ZAM_Tutorial-1_2_T-1.xml, replacement): the first occurrence is replaced
    ("obstacle length 0", "<length>4.5</length>", "<length>0</length>"),
    ("obstacle length -4.5", "<length>4.5</length>", "<length>-4.5</length>"),
    ("obstacle length 1e300", "<length>4.5</length>", "<length>1e300</length>"),
    ("obstacle x nan", "<x>2.25</x>", "<x>nan</x>"),
    ("obstacle x 1e7", "<x>2.25</x>", "<x>1e7</x>"),
    ("obstacle velocity 1e6", "<exact>23.0</exact>", "<exact>1e6</exact>"),
    ("ego velocity 500", '<planningProblem id="100">\n    <initialState>\n      <position>\n        <point>\n'
     '          <x>15.0</x>\n          <y>0.0</y>\n        </point>\n      </position>\n      <orientation>\n'
     '        <exact>0.0</exact>\n      </orientation>\n      <time>\n        <exact>0</exact>\n      </time>\n'
     '      <velocity>\n        <exact>22.0</exact>',
     '<planningProblem id="100">\n    <initialState>\n      <position>\n        <point>\n'
     '          <x>15.0</x>\n          <y>0.0</y>\n        </point>\n      </position>\n      <orientation>\n'
     '        <exact>0.0</exact>\n      </orientation>\n      <time>\n        <exact>0</exact>\n      </time>\n'
     '      <velocity>\n        <exact>500.0</exact>'),
    ("lanelet x inf", "<x>15.0</x>", "<x>inf</x>"),
    ("ego orientation 1e300", "<exact>0.0</exact>\n      </orientation>\n      <time>\n        <exact>0</exact>\n"
     "      </time>\n      <velocity>\n        <exact>22.0",
     "<exact>1e300</exact>\n      </orientation>\n      <time>\n        <exact>0</exact>\n      </time>\n"
     "      <velocity>\n        <exact>22.0"),
    ("time step 0", 'timeStepSize="0.1"', 'timeStepSize="0"'),
    ("time step 1e-9", 'timeStepSize="0.1"', 'timeStepSize="1e-9"'),
    ("time step 100", 'timeStepSize="0.1"', 'timeStepSize="100"'),
    ("time step nan", 'timeStepSize="0.1"', 'timeStepSize="nan"'),
    ("truncated file", "</commonRoad>", ""),
]


def section_commonroad_hostile() -> None:
    """Mutations of a CommonRoad file: the import must give a Scenario or a ScenarioError, and the plan must run."""
    from planner.errors import ScenarioError
    from planner.io.commonroad import import_commonroad

    src = Path("/work/shared/data/commonroad/ZAM_Tutorial-1_2_T-1.xml").read_text(encoding="utf-8")
    print("\n== hostile CommonRoad files (mutations of ZAM_Tutorial-1_2_T-1) ==")
    for label, old, new in CR_MUTATIONS:
        assert old in src, label
        data = src.replace(old, new, 1).encode()
        t0 = time.perf_counter()
        verdict, bad = "", False
        try:
            sc = import_commonroad(data, duration=3.0)
            _, res, dt, err = run_plan(sc.to_json_dict())
            if err:
                verdict, bad = f"plan raised {err[:100]}", True
            else:
                verdict = f"imported; plan {res.status} J1* {res.J1_level1:.4g} in {dt:.2f} s"
            if label == "ego velocity 500" and not any("speed" in n for n in (sc.source.notes if sc.source else [])):
                verdict, bad = verdict + f"; ego speed {sc.ego.speed:g} m/s, no note says the 500 m/s was cut", True
        except ScenarioError as err:
            verdict = f"ScenarioError: {str(err)[:110]}"
        except Exception as err:  # anything else is a crash (a 500 over HTTP)
            verdict, bad = f"CRASH {type(err).__name__}: {str(err)[:100]}", True
        dt = time.perf_counter() - t0
        if dt > 20.0:
            verdict, bad = verdict + f" (took {dt:.0f} s)", True
        print(f"{label:28} {verdict}{'   <-- PROBLEM' if bad else ''}", flush=True)
        ROWS.append({"section": "commonroad_hostile", "case": label, "verdict": verdict, "ok": not bad})
        if bad:
            name = "cr_" + "".join(c if c.isalnum() else "_" for c in label)
            PROBLEMS.setdefault(name, []).append(f"{label}: {verdict}")
            if ARGS.save:
                (DATA / f"red_{name}.xml").write_bytes(data)


# ------------------------------------------------------------------------------------ the service


async def _api() -> None:
    import httpx

    from app.main import create_app
    from app.settings import Settings

    tmp = Path(tempfile.mkdtemp(prefix="red_api_"))
    settings = Settings(_env_file=None, database_url=f"sqlite:///{tmp / 'db.sqlite3'}",  # type: ignore[call-arg]
                        scenarios_dir=ROOT / "scenarios", workers=2, queue_limit=32, plan_budget_s=10.0,
                        designer=False)
    app = create_app(settings)
    print("\n== service (in-process, httpx over ASGI) ==")
    print(f"{'case':44} {'want':>8} {'got':>5}  detail")
    async with app.router.lifespan_context(app):
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://red.test",
                                     timeout=300) as cl:
            base = BUILDERS["fast_cyclist"]()

            async def case(label: str, want: set[int], body: Any = None, raw: bytes | None = None,
                           path: str = "/api/plan", params: dict[str, Any] | None = None,
                           check: Callable[[Any], str | None] | None = None) -> Any:
                t0 = time.perf_counter()
                if raw is not None:
                    r = await cl.post(path, content=raw, headers={"content-type": "application/json"}, params=params)
                else:
                    r = await cl.post(path, json=body, params=params)
                dt = time.perf_counter() - t0
                try:
                    js = r.json()
                except Exception:
                    js = None
                detail = ""
                if r.status_code >= 400 and isinstance(js, dict):
                    detail = json.dumps(js.get("detail", js))[:110]
                elif isinstance(js, dict) and "status" in js:
                    detail = f"status {js['status']} J1* {js['level1']['J1']:.5g} {dt:.2f} s"
                bad = r.status_code not in want
                extra = check(js) if (check and not bad and js is not None) else None
                if extra:
                    bad = True
                    detail = extra + " | " + detail
                print(f"{label:44} {'/'.join(map(str, sorted(want))):>8} {r.status_code:5d}  {detail}"
                      f"{'   <-- PROBLEM' if bad else ''}", flush=True)
                ROWS.append({"section": "api", "case": label, "want": sorted(want), "got": r.status_code,
                             "detail": detail, "ok": not bad})
                if bad:
                    name = "api_" + "_".join("".join(c if c.isalnum() else " " for c in label).split())[:40]
                    PROBLEMS.setdefault(name, []).append(f"{label}: want {want}, got {r.status_code} {detail}")
                    if ARGS.save and isinstance(body, dict):
                        (DATA / f"red_{name}.json").write_text(json.dumps(body, indent=1) + "\n")
                return js

            def finite_plan(js: Any) -> str | None:
                tr = js["level2"]["trajectory"]
                vals = [v for k in ("x", "y", "speed") for v in tr[k]]
                return None if all(math.isfinite(v) for v in vals) else "non-finite trajectory"

            first = await case("valid scenario", {200}, base, check=finite_plan)
            pid = first.get("plan_id") if isinstance(first, dict) else None
            # numerically nasty but valid
            edge = transform(base, 0.0, (9.99e4 - 60.0, -9.99e4 + 10.0))
            await case("coordinates near the 1e5 bound", {200}, edge, check=finite_plan)
            over = transform(base, 0.0, (9.999e4 - 5.0, 0.0))  # the ego starts inside, obstacles past the bound
            await case("obstacles past the 1e5 bound", {422}, over)
            await case("coordinates 1e6", {422}, transform(base, 0.0, (1e6, 0.0)))
            await case("1e-6 m obstacle", {200}, tiny_obstacle(), check=finite_plan)
            d = copy.deepcopy(base)
            d["horizon"] = {"duration": 15.0, "steps": 400}
            await case("400 steps, 15 s (4 obstacles)", {200}, d,
                       check=lambda js: finite_plan(js) or (f"{js['status']} within the default 10 s budget"
                                                            if js["status"] not in ("optimal", "acceptable") else None))
            d = copy.deepcopy(base)
            d["horizon"] = {"duration": 3.0, "steps": 10000}
            await case("10 000 steps", {422}, d)
            d = copy.deepcopy(base)
            d["horizon"] = {"duration": 0.1, "steps": 400}
            d["ego"]["steering_lag"] = 0.01
            await case("0.1 s in 400 steps, lag 0.01", {200}, d, check=finite_plan)
            d = copy.deepcopy(base)
            d["obstacles"][0]["fuzziness"] = 1e-3
            d["obstacles"][1]["fuzziness"] = 10.0
            await case("fuzziness 1e-3 and 10", {200}, d, check=finite_plan)
            d = copy.deepcopy(base)
            d["obstacles"][0]["trajectory"] = [[-1000.0 + 0.5 * i, 40.0 - 0.01 * i, 10.0 - 0.01 * i, 0.0]
                                               for i in range(2000)]
            await case("trajectory of 2000 poses, all in the past", {200}, d, check=finite_plan)
            d = copy.deepcopy(base)
            d["obstacles"][0]["trajectory"] = [[0.0, 40.0, 10.0, 0.0], [0.001, 40.069, 10.0, 0.0],
                                               [1000.0, 40.069, 10.0, 0.0]]
            await case("trajectory 69 m/s for 1 ms", {200}, d, check=finite_plan)
            d = copy.deepcopy(base)
            d["obstacles"][0]["heading"] = 99.0
            d["ego"]["heading"] = -99.0 + 0.0
            await case("headings +-99 rad", {200}, transform(d, 0.0), check=finite_plan)
            d = copy.deepcopy(base)
            d["severity_table"] = {k: 10000.0 for k in _kinds()}
            d["epsilon"] = 0.0
            await case("C 10 000 everywhere, epsilon 0", {200}, d, check=finite_plan)
            d = copy.deepcopy(base)
            d["ego"]["speed"] = 70.0
            d["ego"]["lateral_accel_limit"] = None
            await case("ego at 70 m/s, no tyre limit", {200}, d, check=finite_plan)
            await case("101 obstacles (service limit 100)", {422}, bus_stop_120())
            d = bus_stop_120()
            d["obstacles"] = d["obstacles"][:100]
            await case("100 obstacles (bus stop)", {200}, d, check=finite_plan)
            await case("all obstacles identical position", {200}, _scene(
                "stack", [_ped(f"s{i}", 20.0, 0.0) for i in range(60)]), check=finite_plan)
            # invalid: must be 4xx with a message, never 500
            txt = json.dumps(base)

            def speed_as(text: str) -> bytes:
                return txt.replace('"speed": 12.0', '"speed": ' + text, 1).encode()

            await case("NaN literal", {400, 422}, raw=speed_as("NaN"))
            await case("Infinity literal", {400, 422}, raw=speed_as("Infinity"))
            await case("1e400 (overflows to inf)", {400, 422}, raw=speed_as("1e400"))
            await case("-1e-320 heading", {200}, raw=txt.replace('"heading": 0.0', '"heading": -1e-320', 1).encode())
            d = copy.deepcopy(base)
            d["ego"]["speed"] = "NaN"
            await case("'NaN' string as a number", {422}, d)
            d = copy.deepcopy(base)
            d["obstacles"][0]["trajectory"][0][0] = "nan"
            await case("'nan' string in a trajectory", {422}, d)
            await case("huge integer 10**400", {400, 422}, raw=speed_as("1" + "0" * 400))
            await case("deeply nested arrays", {400, 422}, raw=speed_as("[" * 5000 + "]" * 5000))
            await case("duplicate keys", {200, 422}, raw=speed_as('12.0, "speed": -5'))
            await case("not an object", {422}, raw=b"[1, 2, 3]")
            await case("empty body", {400, 422}, raw=b"")
            d = copy.deepcopy(base)
            d["obstacles"][0]["id"] = "ped\u00e9"
            await case("non-ascii id", {422}, d)
            d = copy.deepcopy(base)
            d["obstacles"][1]["length"] = 0.0
            await case("zero length", {422}, d)
            # previous_plan_id misuse
            await case("unknown previous_plan_id", {404}, {"scenario": base, "previous_plan_id": "0" * 32})
            await case("previous_plan_id an integer", {422}, {"scenario": base, "previous_plan_id": 12345})
            await case("previous_plan_id null", {200}, {"scenario": base, "previous_plan_id": None})
            await case("previous_plan_id empty", {404, 422}, {"scenario": base, "previous_plan_id": ""})
            await case("previous_plan_id 10 kB", {404, 422}, {"scenario": base, "previous_plan_id": "a" * 10000})
            if pid:
                other = ped_groups()
                cold = await case("cold plan of another scene", {200}, other)
                want = cold["level1"]["J1"] if isinstance(cold, dict) else None

                other_sc = parse_scenario(other)

                def same_j1(js: Any, want: Any = want, sc: Scenario = other_sc) -> str | None:
                    if want is None or _close(js["level1"]["J1"], want, sc):
                        return None
                    return f"J1* {js['level1']['J1']:.5g} != cold {want:.5g}"

                await case("previous_plan_id of an unrelated scene", {200},
                           {"scenario": other, "previous_plan_id": pid}, check=same_j1)
                await case("previous_plan_id in body and query", {200, 422},
                           {"scenario": other, "previous_plan_id": pid}, params={"previous_plan_id": "0" * 32})
                await case("previous_plan_id with scenario_id", {200},
                           {"scenario_id": "builtin-scenario1", "previous_plan_id": pid}, check=finite_plan)
                # the same id by 4 requests at once, on 4 different moved scenes
                moved = [transform(base, 0.0, (0.0, 0.3 * i)) for i in range(4)]
                outs = await asyncio.gather(*[cl.post("/api/plan", json={"scenario": m, "previous_plan_id": pid})
                                              for m in moved])
                codes = [r.status_code for r in outs]
                colds = [plan(parse_scenario(m), options=PlannerOptions(time_budget_s=60.0)).J1_level1 for m in moved]
                got = [r.json()["level1"]["J1"] if r.status_code == 200 else float("nan") for r in outs]
                ok = all(c == 200 for c in codes) and all(_close(g, c, parse_scenario(m))
                                                          for g, c, m in zip(got, colds, moved, strict=True))
                print(f"{'one previous_plan_id, 4 warm plans at once':44} {'200':>8} {max(codes):5d}  "
                      f"J1* {[f'{g:.4g}' for g in got]} cold {[f'{c:.4g}' for c in colds]}"
                      f"{'' if ok else '   <-- PROBLEM'}")
                ROWS.append({"section": "api", "case": "shared previous_plan_id", "codes": codes, "got": got,
                             "cold": colds, "ok": ok})
                if not ok:
                    PROBLEMS.setdefault("api_shared_previous", []).append(f"codes {codes} J1 {got} cold {colds}")
            # concurrent cold plans: must equal the sequential answers
            scenes = [BUILDERS[n]() for n in ("ped_groups", "car_cut_in", "behind_beside", "standstill",
                                              "overlap_t0", "symmetric", "fast_cyclist", "short_horizon")]
            for s in scenes:
                s["name"] += " (concurrent)"  # not the plan cache's entries from above
            t0 = time.perf_counter()
            outs = await asyncio.gather(*[cl.post("/api/plan", json=s) for s in scenes])
            wall = time.perf_counter() - t0
            seq = [plan(parse_scenario(s), options=PlannerOptions(time_budget_s=60.0)).J1_level1 for s in scenes]
            codes = [r.status_code for r in outs]
            got = [r.json()["level1"]["J1"] if r.status_code == 200 else float("nan") for r in outs]
            bad = [i for i, (g, c) in enumerate(zip(got, seq, strict=True))
                   if codes[i] != 200 or not _close(g, c, parse_scenario(scenes[i]))]
            print(f"{'8 different plans at once':44} {'200':>8} {max(codes):5d}  {wall:.1f} s; differ from "
                  f"sequential: {[scenes[i]['name'] for i in bad]}{'   <-- PROBLEM' if bad else ''}")
            ROWS.append({"section": "api", "case": "8 concurrent", "codes": codes, "got": got, "sequential": seq,
                         "ok": not bad})
            if bad:
                PROBLEMS.setdefault("api_concurrent", []).append(
                    f"{[(scenes[i]['name'], got[i], seq[i], codes[i]) for i in bad]}")
            # CommonRoad import of hostile files: 422 naming the element, never 500
            src = Path("/work/shared/data/commonroad/ZAM_Tutorial-1_2_T-1.xml").read_text(encoding="utf-8")
            for label, old, new in CR_MUTATIONS:
                if label not in ("time step 0", "time step nan", "obstacle length -4.5", "truncated file"):
                    continue
                r = await cl.post("/api/scenarios/import", content=src.replace(old, new, 1).encode(),
                                  headers={"content-type": "application/xml"})
                ok = r.status_code == 422
                print(f"{'import: ' + label:44} {'422':>8} {r.status_code:5d}  {r.text[:100]}"
                      f"{'' if ok else '   <-- PROBLEM'}", flush=True)
                ROWS.append({"section": "api", "case": "import: " + label, "got": r.status_code, "ok": ok})
                if not ok:
                    PROBLEMS.setdefault("api_import_" + label.replace(" ", "_"), []).append(
                        f"POST /api/scenarios/import: want 422, got {r.status_code} {r.text[:200]}")
            # severity map: hostile grids
            sm = "/api/severity-map"
            await case("severity map, 1e-6 m resolution", {422}, {"scenario": base, "t": 0.0,
                       "grid": {"x": [0, 50], "y": [-5, 5], "resolution": 1e-6}}, path=sm)
            await case("severity map, x min > max", {422}, {"scenario": base, "t": 0.0,
                       "grid": {"x": [50, 0], "y": [-5, 5], "resolution": 0.5}}, path=sm)
            await case("severity map, zero-area grid", {200, 422}, {"scenario": base, "t": 0.0,
                       "grid": {"x": [10, 10], "y": [-5, 5], "resolution": 0.5}}, path=sm)
            await case("severity map, t = -1e9", {200, 422}, {"scenario": base, "t": -1e9,
                       "grid": {"x": [0, 50], "y": [-5, 5], "resolution": 0.5}}, path=sm)
            await case("severity map, at 1e5", {200}, {"scenario": edge, "t": 1.0,
                       "grid": {"x": [99800, 99900], "y": [-99895, -99885], "resolution": 0.5}}, path=sm)
            await case("severity map, speck 1e-6 m", {200}, {"scenario": tiny_point(), "t": 0.0,
                       "grid": {"x": [14, 16], "y": [-1, 1], "resolution": 0.01}}, path=sm)
            g = {"scenario": base, "t": 0.5, "grid": {"x": [0, 50], "y": [-5, 5], "resolution": 0.5}}
            for q in ("vmax=0", "vmax=-1", "vmax=nan", "vmax=inf", "vmax=1e-300", "format=gif"):
                k, v = q.split("=")
                await case(f"severity map png ?{q}", {200, 422}, g, path=sm, params={"format": "png", k: v}
                           if k != "format" else {k: v})


def section_api() -> None:
    asyncio.run(_api())


# ------------------------------------------------------------------------------------ main


def main() -> None:
    global ARGS
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="plan,inv,dense,probe,warm,cr,crx,api",
                    help="sections: plan, inv, dense, probe (an unreached severe obstacle), warm (re-plans), "
                    "cr (CommonRoad files), crx (hostile "
                    "CommonRoad), api")
    ap.add_argument("--no-dense", action="store_true", help="skip the dense search (minutes)")
    ap.add_argument("--save", action="store_true", help="write the scenarios with problems to tests/data/red_*.json")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "red_team_results.json",
                    help="write every row to this file")
    ap.add_argument("--scenes", default="", help="comma-separated scenario names (default: all)")
    ARGS = ap.parse_args()
    only = set(ARGS.only.split(","))
    if ARGS.scenes:
        keep = set(ARGS.scenes.split(","))
        for k in [k for k in BUILDERS if k not in keep]:
            del BUILDERS[k]
    t0 = time.perf_counter()
    base: dict[str, tuple[Scenario, Any]] = {}
    if only & {"plan", "inv", "dense"}:
        base = section_plan()
    if "inv" in only:
        section_invariance(base)
    if "probe" in only:
        section_probe()
    if "warm" in only:
        section_warm()
    if "cr" in only:
        section_commonroad()
    if "crx" in only:
        section_commonroad_hostile()
    if "api" in only:
        section_api()
    if "dense" in only and not ARGS.no_dense:  # last: the longest (global_check's reference, minutes)
        section_road(base)
        section_dense(base)
    print(f"\n== problems ({len(PROBLEMS)} scenarios or cases, {time.perf_counter() - t0:.0f} s) ==")
    for k, v in PROBLEMS.items():
        print(f"- {k}: {' | '.join(v)[:400]}")
    if ARGS.json:
        ARGS.json.write_text(json.dumps({"rows": ROWS, "problems": PROBLEMS}, indent=1, default=str) + "\n")


ARGS = argparse.Namespace(save=False)

if __name__ == "__main__":
    main()
