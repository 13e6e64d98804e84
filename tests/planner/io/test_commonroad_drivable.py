"""The road as a limit (planner.model.drivable): the smooth disc constraints against the exact geometry."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

import planner
from planner import ScenarioError, load_scenario, parse_scenario
from planner.model.drivable import (
    SMOOTHING,
    boundary_segments,
    drivable_constraints,
    point_in_polygon,
    segment_distance_sq,
)
from planner.model.severity import Footprint
from tests.conftest import GENEROUS, street

ROOT = Path(__file__).resolve().parents[3]
ESCAPE = ROOT / "scenarios" / "stress" / "offroad_escape.json"
DATA = ROOT / "tests" / "data" / "commonroad"


def two_lane_road(**extra: Any) -> planner.Scenario:
    """Two 3.5 m lanes as two touching polygons (their shared border is no boundary), plus a sidewalk."""
    d = street([]).to_json_dict()
    d["map"] = {"areas": [
        {"kind": "road", "polygon": [[-20.0, -3.5], [80.0, -3.5], [80.0, 0.0], [-20.0, 0.0]]},
        {"kind": "road", "polygon": [[-20.0, 0.0], [80.0, 0.0], [80.0, 3.5], [-20.0, 3.5]]},
        {"kind": "sidewalk", "polygon": [[-20.0, 3.5], [80.0, 3.5], [80.0, 6.5], [-20.0, 6.5]]},
    ]}
    d["drivable_area"] = "road"
    d.update(extra)
    return parse_scenario(d)


def test_none_gives_no_constraint() -> None:
    assert drivable_constraints(street([])) is None


def test_shared_borders_are_not_boundary() -> None:
    sc = two_lane_road()
    area = drivable_constraints(sc)
    assert area is not None
    segs = area.boundary
    on_centre_line = (np.abs(segs[:, 1]) < 1e-9) & (np.abs(segs[:, 3]) < 1e-9)
    assert not on_centre_line.any()
    assert np.isclose(np.abs(segs[:, [1, 3]]), 3.5).all(axis=1).sum() == 2  # the two outer edges, whole
    wide = drivable_constraints(sc.model_copy(update={"drivable_area": "road+sidewalk"}))
    assert wide is not None
    assert (np.isclose(wide.boundary[:, [1, 3]], 6.5).all(axis=1)).any()


def test_inside_and_outside_poses() -> None:
    area = drivable_constraints(two_lane_road())
    assert area is not None and area.start_violation == 0.0
    r = area.radius
    lateral_limit = 3.5 - r  # disc centres at heading 0 all share the lateral position
    ys = np.array([0.0, -1.75, 1.75, lateral_limit - 0.2, lateral_limit + 0.2, 3.5, 5.0, -8.0])
    x, h = np.full_like(ys, 10.0), np.zeros_like(ys)
    g = np.max(np.array(area.g(x, ys, h)), axis=0)
    exact = area.violation(x, ys, h)
    inside = ys.__abs__() <= lateral_limit
    assert (exact[inside] == 0.0).all() and (exact[~inside] > 0.0).all()
    # near the boundary (where the smooth terms matter) g agrees with r - distance within the smoothing
    near = np.abs(np.abs(ys) - lateral_limit) <= 0.5
    assert np.all(np.abs(g[near] - (np.abs(ys[near]) - lateral_limit)) <= SMOOTHING * math.log(2) + 1e-9)
    assert np.all(g[inside] <= 0.0) and np.all(g[near & ~inside] > 0.0)
    # far outside, "inside" is not part of g (a converged path cannot get there); check() says so
    assert area.check(np.array([[10.0, -8.0, 0.0]])) == pytest.approx(8.0 - 3.5 + r)
    # turned across the road, the front disc leaves first
    turned = area.violation(np.array([10.0]), np.array([0.0]), np.array([math.pi / 2]))
    front = max(area.offsets)
    assert turned[0] == pytest.approx(max(0.0, front + r - 3.5), abs=1e-9)


def _signed_distance(area: Any, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """The signed distance by brute force: inside any polygon (even-odd), distance to every boundary segment."""
    inside = np.any([point_in_polygon(px, py, poly) for poly in area.polygons], axis=0)
    dist = np.sqrt(np.min([segment_distance_sq(px, py, seg) for seg in area.boundary], axis=0))
    return np.asarray(np.where(inside, dist, -dist))


@pytest.mark.parametrize("where", ["two lanes", "lanelet network"])
def test_the_check_along_a_path_is_the_largest_exact_violation(where: str) -> None:
    """check() takes every disc at once, with the boundary near the start: on paths that weave on and
    off the road, at every speed, it equals the largest pointwise violation against the whole boundary."""
    if where == "two lanes":
        sc = two_lane_road()
    else:
        pytest.importorskip("commonroad", reason="needs the extra csplan[commonroad]")
        from planner.io.commonroad import import_commonroad

        sc = import_commonroad(DATA / "BEL_Putte-8_2_T-1.xml", drivable_area="road")
    area = drivable_constraints(sc)
    assert area is not None
    path = planner.plan(sc).trajectory.states  # the road's course; random paths weave about it
    normal = np.column_stack([-np.sin(path[:, 2]), np.cos(path[:, 2])])
    rng = np.random.default_rng(7)
    left = 0
    for _ in range(150):
        lateral = np.cumsum(rng.normal(0.0, rng.uniform(0.05, 0.5), len(path)))
        xs, ys = path[:, 0] + lateral * normal[:, 0], path[:, 1] + lateral * normal[:, 1]
        heading = path[:, 2] + rng.normal(0.0, 0.2, len(path))
        states = np.column_stack([xs, ys, heading])
        exact = max(0.0, max(float(np.max(area.radius - _signed_distance(area, cx, cy)))
                             for cx, cy in area.disc_centres(xs, ys, heading)))
        assert area.check(states) == pytest.approx(exact, abs=1e-12)
        left += exact > 0.0
    assert 10 <= left <= 140, left  # paths both on and off the road were checked
    x0, y0, reach = area.near
    far = np.array([[x0 + 2.0 * reach, y0 - 0.5 * reach, 0.3]])  # beyond the start's reach: the whole boundary
    exact = max(float(np.max(area.radius - _signed_distance(area, cx, cy))) for cx, cy in area.disc_centres(*far.T))
    assert area.check(far) == pytest.approx(max(exact, 0.0), abs=1e-12)


def test_numpy_and_casadi_agree_and_the_gradient_is_finite() -> None:
    area = drivable_constraints(two_lane_road())
    assert area is not None
    f = area.casadi_function()
    x, y, h = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("h")
    jac = ca.Function("dg", [x, y, h], [ca.jacobian(f(x, y, h), ca.vertcat(x, y, h))])
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-30, 90, 200), rng.uniform(-10, 10, 200), rng.uniform(-4, 4, 200)])
    pts = np.vstack([pts, [[-20.0, 3.5, 0.0], [10.0, 3.5 - area.radius, 0.0], [80.0, 0.0, 0.0]]])  # on edges
    num = np.array(area.g(pts[:, 0], pts[:, 1], pts[:, 2])).T
    for p, gn in zip(pts, num, strict=True):
        gc = np.asarray(f(*p)).ravel()
        assert gc == pytest.approx(gn, abs=1e-12)
        jv = np.asarray(jac(*p))
        assert np.all(np.isfinite(jv))
    # the gradient is the finite difference (C1 away from the exact segment ends)
    p = np.array([12.3, 2.0, 0.2])
    eps = 1e-6
    fd = np.column_stack([(np.asarray(f(*(p + eps * e))) - np.asarray(f(*(p - eps * e)))).ravel() / (2 * eps)
                          for e in np.eye(3)])
    assert np.asarray(jac(*p)) == pytest.approx(fd, abs=1e-5)


def test_pieces_beyond_the_ego_reach_are_pruned() -> None:
    sc = parse_scenario({**two_lane_road().to_json_dict(), "horizon": {"duration": 1.0, "steps": 10}})
    d = sc.to_json_dict()
    far = [[500.0, -3.5], [600.0, -3.5], [600.0, 3.5], [500.0, 3.5]]
    d["map"]["areas"].append({"kind": "road", "polygon": far})
    area = drivable_constraints(parse_scenario(d))
    assert area is not None
    assert len(area.boundary) > len(area.segments)
    assert area.segments[:, [0, 2]].max() < 500.0


def test_a_lanelet_network_as_the_drivable_area() -> None:
    pytest.importorskip("commonroad", reason="needs the extra csplan[commonroad]")
    from planner.io.commonroad import import_commonroad

    sc = import_commonroad(DATA / "ZAM_Tutorial-1_2_T-1.xml", drivable_area="road")
    area = drivable_constraints(sc)
    assert area is not None
    assert area.start_violation == 0.0
    assert 0 < len(area.segments) <= len(area.boundary)
    # the lanelets' shared borders are inner: a pose on the middle lane border is inside
    polys = [np.asarray(a.polygon) for a in sc.map.areas]
    assert len(boundary_segments(polys)) < sum(len(p) for p in polys)
    # the constraint's simplified boundary stays within 1 cm of the exact one
    from planner.model.drivable import SIMPLIFY_TOL, segment_distance_sq

    for ax, ay, *_ in area.boundary:
        d = min(segment_distance_sq(ax, ay, s) for s in boundary_segments(polys, simplify=SIMPLIFY_TOL))
        assert math.sqrt(d) <= SIMPLIFY_TOL + 1e-9
    ego = sc.ego
    assert area.check(np.array([[ego.position[0] + 20.0, ego.position[1], 0.0]])) == 0.0
    assert area.check(np.array([[ego.position[0] + 20.0, ego.position[1] + 30.0, 0.0]])) > 20.0


def test_where_the_constraint_holds_inside_the_network_the_disc_is_inside() -> None:
    pytest.importorskip("commonroad", reason="needs the extra csplan[commonroad]")
    from planner.io.commonroad import import_commonroad

    sc = import_commonroad(DATA / "BEL_Putte-8_2_T-1.xml", drivable_area="road", duration=3.0)
    area = drivable_constraints(sc)
    assert area is not None and area.start_violation == 0.0
    rng = np.random.default_rng(7)
    cx = sc.ego.position[0] + rng.uniform(-10.0, 10.0, 4000)  # well within the reach the pruning keeps
    cy = sc.ego.position[1] + rng.uniform(-10.0, 10.0, 4000)
    sd = area.signed_distance(cx, cy)
    g = area.disc_constraint(cx, cy)
    ok = (sd > 0.0) & (g <= 0.0)
    assert ok.sum() > 200
    assert np.all(area.radius - sd[ok] <= 0.01)  # within 1 cm (the boundary simplification)
    overlapping = (sd > 0.0) & (sd < area.radius - 0.05)  # centre inside, disc over the edge
    assert overlapping.sum() > 50 and np.all(g[overlapping] > 0.0)  # there it binds


def test_point_in_polygon_even_odd() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    got = point_in_polygon(np.array([1.0, 3.0, -0.5, 1.9]), np.array([1.0, 1.0, 1.0, 0.1]), square)
    assert got.tolist() == [True, False, False, True]


def test_named_areas_must_exist() -> None:
    d = street([]).to_json_dict()
    d["drivable_area"] = "road"
    with pytest.raises(ScenarioError, match=r"drivable_area: 'road' needs map.areas of kind"):
        parse_scenario(d)
    d["drivable_area"] = [[[0.0, -3.0], [50.0, -3.0], [50.0, 3.0], [0.0, 3.0]]]
    area = drivable_constraints(parse_scenario(d))
    assert area is not None and len(area.boundary) == 4


def test_body_discs_cover_the_body_whatever_the_severity_footprint() -> None:
    area = drivable_constraints(two_lane_road(ego={"position": [0.0, 0.0], "footprint": "point"}))
    assert area is not None
    fp = Footprint.discs(4.5, 1.8, 2.7, 3)
    assert area.offsets == fp.offsets and area.radius == fp.radius


def test_offroad_escape_leaves_the_road_without_the_limit() -> None:
    """The stress scenario means what it says: with the road ignored, the cheapest escape is off it."""
    sc = load_scenario(ESCAPE)
    area = drivable_constraints(sc)
    assert area is not None and area.start_violation == 0.0
    free = planner.plan(sc.model_copy(update={"drivable_area": "none"}), options=GENEROUS)
    assert free.status != "failed"
    assert area.check(free.trajectory.states) > 1.0


@pytest.mark.slow
def test_offroad_escape_with_the_road_as_a_limit() -> None:
    sc = load_scenario(ESCAPE)
    area = drivable_constraints(sc)
    assert area is not None
    on_road = planner.plan(sc, options=GENEROUS)
    free = planner.plan(sc.model_copy(update={"drivable_area": "none"}), options=GENEROUS)
    assert on_road.status != "failed", on_road.message
    assert area.check(on_road.trajectory.states) <= 0.01  # the returned path keeps the road within 1 cm
    assert area.check(on_road.level1.states) <= 0.01
    assert np.abs(on_road.trajectory.states[:, 1] - free.trajectory.states[:, 1]).max() > 0.5
    assert on_road.J1_level1 > free.J1_level1
    # the stage solver plans it (the road rows of the stage OCP) and brakes on the road
    assert on_road.info["local_solver"] == "stages"
    v0 = sc.ego.speed
    assert on_road.level1.states[-1, 3] < v0 - 2.0 and on_road.trajectory.states[-1, 3] < v0 - 2.0
    node = planner.plan(sc, options=dataclasses.replace(GENEROUS, local_solver="ipopt"))
    assert node.info["local_solver"] == "ipopt" and area.check(node.level1.states) <= 0.01
    assert on_road.J1_level1 <= 1.02 * node.J1_level1


@pytest.mark.slow
def test_a_lanelet_network_planned_by_the_stage_solver_keeps_the_road_at_ipopts_j1() -> None:
    pytest.importorskip("commonroad", reason="needs the extra csplan[commonroad]")
    from planner.io.commonroad import import_commonroad

    sc = import_commonroad(DATA / "BEL_Putte-8_2_T-1.xml", drivable_area="road")
    area = drivable_constraints(sc)
    assert area is not None
    res = planner.plan(sc, options=GENEROUS)
    assert res.status != "failed", res.message
    assert res.info["local_solver"] == "stages"
    assert area.check(res.trajectory.states) <= 0.01 and area.check(res.level1.states) <= 0.01
    node = planner.plan(sc, options=dataclasses.replace(GENEROUS, local_solver="ipopt"))
    assert node.status != "failed" and node.info["local_solver"] == "ipopt"
    assert res.J1_level1 <= 1.02 * node.J1_level1


def test_an_ego_at_the_very_start_of_its_lanelet_imports_with_the_road_as_a_limit() -> None:
    """CommonRoad may put the ego's centre where its lanelets begin (ZAM_Ramp-1_1_T-1 does), so its rear
    overhangs the mapped road: the road behind the scene's first lanelets is continued, and said."""
    pytest.importorskip("commonroad", reason="needs the extra csplan[commonroad]")
    from planner.io.commonroad import ROAD_BEHIND, import_commonroad

    text = (DATA / "ZAM_Tutorial-1_2_T-1.xml").read_text()
    start = "<x>15.0</x>\n          <y>0.0</y>"
    assert text.count(start) == 1  # the planning problem's initial position
    at_start = text.replace(start, "<x>0.0</x>\n          <y>0.0</y>").encode()  # where lanelets 1-3 begin
    sc = import_commonroad(at_start, drivable_area="road", name="at_start.xml")
    assert any(f"continued straight back by {ROAD_BEHIND:g} m" in n for n in sc.source.notes)  # type: ignore[union-attr]
    area = drivable_constraints(sc)
    assert area is not None and area.start_violation <= 0.0
    res = planner.plan(sc, options=GENEROUS)
    assert res.status != "failed", res.message
    assert res.info["local_solver"] == "stages"
    assert area.check(res.trajectory.states) <= 0.01
    behind = area.check(np.array([[-ROAD_BEHIND - 3.0, 0.0, 0.0, 0.0, 0.0]]))
    assert behind > 0.0  # the continuation ends: the road is not endless


def test_ipopt_pushed_off_the_road_stops_at_the_edge_within_a_centimetre() -> None:
    """The constraint as an NLP would use it: maximise y over a pose sequence pulled towards the grass."""
    area = drivable_constraints(two_lane_road())
    assert area is not None
    n = 8
    w = ca.SX.sym("w", 2 * n)  # y_k and heading_k at x_k = 5 k m
    xs = [5.0 * k for k in range(n)]
    ys, hs = w[:n], w[n:]
    g = ca.vertcat(*[gi for k in range(n) for gi in area.g(xs[k], ys[k], hs[k])])
    cost = ca.sumsqr(ys - 6.0) + ca.sumsqr(hs)  # the grass at y = 6 attracts every pose
    solver = ca.nlpsol("road", "ipopt", {"x": w, "f": cost, "g": g},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10})
    sol = solver(x0=np.zeros(2 * n), lbg=-np.inf, ubg=0.0)
    assert solver.stats()["success"]
    wv = np.asarray(sol["x"]).ravel()
    states = np.column_stack([xs, wv[:n], wv[n:]])
    assert area.check(states) <= 0.01  # kept within 1 cm
    assert states[:, 1].min() >= 3.5 - area.radius - 0.05  # and pushed right up to the edge


def test_the_boundary_of_a_map_is_computed_once_per_geometry() -> None:
    """A re-plan of the same map (a drag) reuses the boundary; a changed polygon gets its own."""
    sc = two_lane_road(ego={"position": [0.0, -1.75]})
    a, b = drivable_constraints(sc), drivable_constraints(sc)
    assert a is not None and b is not None
    assert a.boundary is b.boundary and not a.boundary.flags.writeable
    d = sc.to_json_dict()
    d["map"]["areas"][1]["polygon"][2] = [80.0, 4.0]  # the left lane widens towards its end
    c = drivable_constraints(parse_scenario(d))
    assert c is not None and c.boundary is not a.boundary
    assert not np.array_equal(c.boundary, a.boundary)


def test_the_union_test_is_the_even_odd_rule_of_each_polygon() -> None:
    rng = np.random.default_rng(11)
    polys = [np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [2.0, 1.0], [0.0, 3.0]]),  # not convex
             np.array([[3.0, 2.0], [6.0, 2.0], [6.0, 5.0], [3.0, 5.0]])]
    area = drivable_constraints(parse_scenario({**two_lane_road().to_json_dict(), "drivable_area": [
        p.tolist() for p in polys]}))
    assert area is not None
    px, py = rng.uniform(-1.0, 7.0, (40, 50)), rng.uniform(-1.0, 6.0, (40, 50))
    expected = point_in_polygon(px, py, polys[0]) | point_in_polygon(px, py, polys[1])
    inside = area.signed_distance(px, py) > 0.0
    assert inside.shape == px.shape and np.array_equal(inside, expected) and 0 < expected.sum() < expected.size
    # the even-odd rule itself, one edge at a time
    x0, y0 = polys[0][:, 0], polys[0][:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    parity = np.zeros(px.shape, dtype=bool)
    for ax, ay, bx, by in zip(x0, y0, x1, y1, strict=True):
        with np.errstate(divide="ignore", invalid="ignore"):
            parity ^= ((ay > py) != (by > py)) & (px < ax + (py - ay) * (bx - ax) / (by - ay))
    assert np.array_equal(parity, point_in_polygon(px, py, polys[0]))
