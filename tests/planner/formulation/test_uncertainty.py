"""Uncertain obstacle positions (planner.formulation.uncertainty): the parts' expected J1 against a
Monte-Carlo expectation, sigma = 0 as today's plan, wider berths for larger sigma, the global stage's
terms per obstacle, and the stage cache across sigmas."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from typing import Any

import numpy as np
import pytest

from planner import PlannerOptions, load_scenario, plan
from planner.formulation.evaluate import (
    clearance,
    fine_j1_by_obstacle,
    fine_states,
    footprint_of,
    obstacle_geometry,
    relevant_obstacles,
    severity_along,
    severity_field,
)
from planner.formulation.transcription import transcribe
from planner.formulation.uncertainty import (
    monte_carlo_j1,
    node_counts,
    obstacle_parts,
    part_count,
    part_nodes,
)
from planner.model.scenario import Scenario
from planner.model.severity import SHAPE_ELLIPSE, obstacle_severity
from planner.options import GlobalStageOptions
from planner.search._rollout import Roller, quadrature_substeps
from planner.search.global_stage import global_stage
from planner.search.stage_cache import StageCache
from tests.conftest import ROOT, SCENARIOS, street

SHAPES = {
    "circle": {"kind": "pedestrian", "shape": "circle", "length": 0.6, "width": 0.6},
    "ellipse": {"kind": "car", "shape": "ellipse", "length": 4.0, "width": 1.6},
    "rectangle": {"kind": "car", "shape": "rectangle", "length": 4.5, "width": 1.8},
}
HEADING = 0.5  # oblique: both dimensions of the error move the obstacle across the ego's path
PASS_X = 12.0  # the ego (10 m/s along +x from the origin) passes the obstacle after about 1 s


def _scene(shape: str, lateral: float, sigma: tuple[float, float], growth: tuple[float, float]) -> Scenario:
    o = {"id": "o", **SHAPES[shape], "position": [PASS_X, lateral], "heading": HEADING, "fuzziness": 0.5,
         "uncertainty": {"sigma": list(sigma), "growth": list(growth)}}
    return street([o])


def _half_across(shape: str) -> float:
    """The obstacle's grown half-extent across the ego's path (along y) [m]."""
    sc = _scene(shape, 0.0, (0.0, 0.0), (0.0, 0.0))
    g = obstacle_geometry(sc.obstacles[0], footprint_of(sc.ego))
    c, s = abs(math.cos(HEADING)), abs(math.sin(HEADING))
    if shape == "rectangle":
        return g.a * s + g.b * c
    return math.hypot(g.a * s, g.b * c)


def _sigmas(shape: str, level: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """(sigma, growth): small (a tenth of the obstacle), as large as the obstacle, or growing from 0
    to half the obstacle's size at the pass."""
    length, width = SHAPES[shape]["length"], SHAPES[shape]["width"]
    assert isinstance(length, float) and isinstance(width, float)
    if level == "small":
        return (0.1 * length, 0.1 * width), (0.0, 0.0)
    if level == "obstacle":
        return (length, width), (0.0, 0.0)
    return (0.0, 0.0), (0.5 * length, 0.5 * width)


def _expected_mc(sc: Scenario, controls: np.ndarray) -> tuple[float, float]:
    """The Monte-Carlo expectation of the obstacle's J1 term on the path ``controls``, drawn until its
    standard error is below 1 %."""
    t, xs = fine_states(sc, controls, 10)
    for n in (8000, 32000, 96000):
        mean, se = monte_carlo_j1(sc, sc.obstacles[0], t, xs, n, seed=7)
        if se < 0.01 * mean:
            return mean, se
    return mean, se


FAST_CASES = {("circle", "graze", "obstacle"), ("ellipse", "near", "growth"), ("rectangle", "hit", "small")}
"""One case per shape in the fast suite; the whole grid (Monte Carlo to 1 % takes seconds a case) is slow."""


def _mc_cases() -> list[Any]:
    return [pytest.param(shape, path, level, marks=() if (shape, path, level) in FAST_CASES else pytest.mark.slow)
            for shape in ("circle", "ellipse", "rectangle") for path in ("hit", "graze", "near")
            for level in ("small", "obstacle", "growth")]


@pytest.mark.parametrize(("shape", "path", "level"), _mc_cases())
def test_expected_j1_of_the_parts_matches_monte_carlo(shape: str, path: str, level: str) -> None:
    sigma, growth = _sigmas(shape, level)
    edge = _half_across(shape)
    # the error's standard deviation across the path at the pass (t ~ 1.2 s): the near miss passes
    # half of it outside the edge
    s_pass = math.hypot(*(s + g * 1.2 for s, g in zip(sigma, growth, strict=True))) / math.sqrt(2.0)
    lateral = {"hit": 0.0, "graze": edge, "near": edge + 0.5 * s_pass}[path]
    sc = _scene(shape, lateral, sigma, growth)
    controls = np.zeros((sc.horizon.steps, 2))
    mc, se = _expected_mc(sc, controls)
    assert se < 0.01 * mc
    parts = fine_j1_by_obstacle(sc, controls)["o"]
    assert parts == pytest.approx(mc, rel=0.05), (part_count(sc, sc.obstacles[0]), parts / mc - 1.0)


def test_a_certain_obstacle_is_itself_and_a_certain_dimension_has_one_node() -> None:
    sc = _scene("rectangle", 0.0, (0.0, 0.0), (0.0, 0.0))
    t = np.linspace(0.0, 2.0, 41)
    [(c, s)] = obstacle_parts(sc, sc.obstacles[0], t)
    bare = sc.obstacles[0].model_copy(update={"uncertainty": None})
    assert c == sc.severity_value(bare)
    assert np.array_equal(s, obstacle_parts(sc.model_copy(update={"obstacles": [bare]}), bare, t)[0][1])
    along = _scene("rectangle", 0.0, (0.5, 0.0), (0.0, 0.0))
    assert node_counts(along, along.obstacles[0])[1] == 1
    xi, w = part_nodes(along, along.obstacles[0], t)
    assert np.all(xi[..., 1] == 0.0) and w.sum() == pytest.approx(1.0)
    # the parts' squared C sum to the obstacle's: the weights sum to 1
    parts = obstacle_parts(along, along.obstacles[0], t)
    assert sum(cp * cp for cp, _ in parts) == pytest.approx(sc.severity_value(bare) ** 2)


def test_severity_along_is_the_root_of_the_expected_square() -> None:
    sc = _scene("circle", 0.5, (0.3, 0.3), (0.2, 0.2))
    t, xs = fine_states(sc, np.zeros((sc.horizon.steps, 2)), 10)
    fp = footprint_of(sc.ego)
    g = obstacle_geometry(sc.obstacles[0], fp)
    sq = np.zeros(t.size)
    for c, s in obstacle_parts(sc, sc.obstacles[0], t):
        v = obstacle_severity(SHAPE_ELLIPSE, xs[:, 0], xs[:, 1], xs[:, 2], xs[:, 3], fp.offsets,
                              s[:, 0], s[:, 1], s[:, 2], s[:, 3], s[:, 4], s[:, 5], g.a, g.b, g.d, c)
        sq += v * v
    assert severity_along(sc, t, xs)["o"] == pytest.approx(np.sqrt(sq), rel=1e-12, abs=1e-12)


def test_an_uncertain_obstacle_out_of_reach_is_kept_when_its_parts_can_reach() -> None:
    far = {"id": "o", **SHAPES["circle"], "position": [12.0, 30.0]}
    assert relevant_obstacles(street([far]), footprint_of(street([]).ego)) == []
    unsure = {**far, "uncertainty": {"sigma": [0.0, 0.0], "growth": [2.0, 8.0]}}
    sc = street([unsure])
    assert [o.id for o in relevant_obstacles(sc, footprint_of(sc.ego))] == ["o"]


def _with_uncertainty(sc: Scenario, ids: set[str], sigma: tuple[float, float] | None,
                      growth: tuple[float, float] = (0.0, 0.0)) -> Scenario:
    unc = None if sigma is None else {"sigma": list(sigma), "growth": list(growth)}
    data = sc.model_dump(mode="json")
    for o in data["obstacles"]:
        if o["id"] in ids:
            o["uncertainty"] = unc
    return Scenario.model_validate(data)


def test_zero_sigma_is_todays_plan() -> None:
    sc = load_scenario(SCENARIOS / "scenario2.json")
    ids = {o.id for o in sc.obstacles}
    none, zero = _with_uncertainty(sc, ids, None), _with_uncertainty(sc, ids, (0.0, 0.0))
    a, b = plan(none), plan(zero)
    assert np.array_equal(a.level2.controls, b.level2.controls)
    assert a.J1_level1 == b.J1_level1
    assert transcribe(zero, PlannerOptions()).key == transcribe(none, PlannerOptions()).key


def _swerve_scene(sigma: float) -> Scenario:
    """A pedestrian standing 0.6 m left of the ego's line, 20 m ahead: the ego swerves right past it."""
    ped = {"id": "ped", "kind": "pedestrian", "position": [20.0, 0.6], "fuzziness": 0.5,
           "uncertainty": {"sigma": [sigma, sigma], "growth": [0.0, 0.0]}}
    return street([ped], accel_limits=[-0.5, 0.5]).model_copy(
        update={"horizon": street([]).horizon.model_copy(update={"duration": 3.0, "steps": 30})})


def test_a_larger_sigma_never_brings_the_path_closer_to_the_mean() -> None:
    gaps = []
    for sigma in (0.0, 0.3, 0.6, 1.0):
        sc = Scenario.model_validate(_swerve_scene(sigma).model_dump(mode="json"))
        r = plan(sc)
        gaps.append(float(np.min(clearance(sc, r.level2.t, r.level2.states, sc.obstacles[0]))))
    assert all(b >= a - 1e-3 for a, b in zip(gaps, gaps[1:], strict=False)), gaps
    assert gaps[-1] > gaps[0] + 0.2, gaps  # and sigma 1 m does widen the berth


def test_global_stage_terms_by_obstacle_are_the_expected_j1() -> None:
    sc = load_scenario(SCENARIOS / "scenario2.json")
    base = plan(sc)
    top = {oid for oid, _, _ in base.top_contributors(2)}
    unsure = _with_uncertainty(sc, top, (0.3, 0.3), (0.2, 0.2))
    stage = global_stage(unsure)
    controls = stage.best[0].controls
    obstacles = relevant_obstacles(unsure, footprint_of(unsure.ego))
    opts = GlobalStageOptions()
    roller = Roller(unsure, obstacles, quadrature_substeps(unsure, obstacles, opts))
    assert roller.table.n == sum(part_count(unsure, o) for o in obstacles) > len(obstacles)
    _, smp = roller.prepared(roller.x0[None], np.asarray(controls)[None])
    rows = roller.sums(smp, np.arange(1, roller.t.size), roller.m)[0] + roller.start_terms
    terms = roller.by_obstacle(rows[None])[0]
    fine = fine_j1_by_obstacle(unsure, np.asarray(controls))
    total = sum(fine.values())
    for o, term in zip(obstacles, terms, strict=True):
        # the stage's quadrature (M samples per interval, single precision) of the same parts
        assert term == pytest.approx(fine[o.id], rel=0.1, abs=1e-2 * total), o.id


_FRESH = """
import json, sys
import numpy as np
from planner import plan
from planner.model.scenario import Scenario
sc = Scenario.model_validate_json(sys.stdin.read())
print(json.dumps(plan(sc).level2.controls.tolist()))
"""


def test_the_stage_cache_never_reuses_a_term_across_sigmas() -> None:
    """Two sigmas with the same number of parts, planned one after the other in this process (the
    second finds the first's stage in the cache): the second is the plan of a fresh process."""
    sc = load_scenario(SCENARIOS / "scenario2.json")
    top = {oid for oid, _, _ in plan(sc).top_contributors(1)}
    first, second = _with_uncertainty(sc, top, (0.3, 0.3)), _with_uncertainty(sc, top, (0.35, 0.35))
    assert [part_count(first, o) for o in first.obstacles] == [part_count(second, o) for o in second.obstacles]
    cache = StageCache()
    global_stage(first, cache=cache)
    cached, cold = global_stage(second, cache=cache), global_stage(second)
    assert [p.J1 for p in cached.best] == [p.J1 for p in cold.best]
    plan(first)
    here = plan(second).level2.controls
    out = subprocess.run([sys.executable, "-c", _FRESH], input=second.model_dump_json(), capture_output=True,
                         text=True, check=True, cwd=ROOT, env=_env())
    fresh = np.asarray(json.loads(out.stdout.strip().splitlines()[-1]))
    assert np.array_equal(here, fresh)


def _env() -> dict[str, Any]:
    import os

    return {**os.environ, "PYTHONPATH": str(ROOT)}


def test_the_heat_map_spreads_an_uncertain_obstacle() -> None:
    """The expected severity field is lower at the mean and reaches further than the certain one."""
    certain = street([{"id": "o", **SHAPES["circle"], "position": [12.0, 0.0]}])
    unsure = _with_uncertainty(certain, {"o"}, (1.0, 1.0))
    xs = np.array([12.0, 12.0, 12.0])
    ys = np.array([0.0, 3.5, 5.0])  # the mean, beyond the certain shape's reach, further out
    a, b = severity_field(certain, 0.0, xs, ys), severity_field(unsure, 0.0, xs, ys)
    assert b[0] < a[0] and b[1] > a[1] == 0.0 and b[1] > b[2] >= 0.0
