"""The compiled road test of the global stage (planner.search.road_kernel) against its numpy reference
(Road.g_max_numpy): the same g on real maps (every call of whole plans) and on random paths."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner import PlannerOptions, Scenario, ScenarioError, load_scenario, plan
from planner.model.drivable import FLOOR, drivable_constraints
from planner.search import road_kernel
from planner.search._road import Road
from planner.search._rollout import Samples, prepare_samples
from tests.conftest import ROOT, SCENARIOS

DATA = ROOT / "tests" / "data" / "commonroad"
TOL = 1e-14
"""[m] absolute: the two agree to the last bit or so; g is at most FLOOR in size."""


def _compiled_road(sc: Scenario, centre: float) -> Road:
    area = drivable_constraints(sc)
    assert area is not None and len(area.segments)
    road = Road(area, centre)
    if road.compiled is None:
        pytest.skip("no working C compiler: the road test runs in numpy")
    return road


def _road_maps() -> list[Path]:
    return sorted(p for p in DATA.glob("*.xml") if p.name != "test_reading_all.xml")


@pytest.mark.parametrize("path", _road_maps(), ids=lambda p: p.stem)
def test_compiled_g_max_is_numpys_in_whole_plans_on_real_maps(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every road test of a plan of a CommonRoad file imported with ``drivable_area: road`` (the
    beam's partial paths, the seeds, the polish, table rows): compiled and numpy agree."""
    pytest.importorskip("commonroad", reason="needs the extra csplan[commonroad]")
    from planner.io.commonroad import import_commonroad

    try:
        sc = import_commonroad(path, drivable_area="road")
    except ScenarioError as err:
        pytest.skip(f"the import refuses the road: {err}")
    _compiled_road(sc, 0.0)
    seen: list[tuple[np.ndarray, np.ndarray, bool]] = []
    g_max = Road.g_max

    def both(self: Road, smp: Samples, chunk: int) -> np.ndarray:
        got = g_max(self, smp, chunk)
        seen.append((got, self.g_max_numpy(smp, chunk), smp.rows is not None))
        return got

    monkeypatch.setattr(Road, "g_max", both)
    plan(sc, options=PlannerOptions(time_budget_s=60.0))
    assert seen
    got, ref = np.concatenate([s[0] for s in seen]), np.concatenate([s[1] for s in seen])
    assert got.size > 1000
    np.testing.assert_allclose(got, ref, rtol=0.0, atol=TOL)
    np.testing.assert_array_equal(got <= 0.0, ref <= 0.0)  # the same profiles keep the road
    assert any(rows for _, _, rows in seen)  # the table's samples (rows) were tested too
    assert np.any(ref > -FLOOR)  # some paths came near a segment


def _random_paths(segments: np.ndarray, n_p: int, n_s: int, seed: int) -> np.ndarray:
    """(n_p, n_s, 4) random walks (x, y, heading, speed) starting near random boundary segments, a few
    far from all of them."""
    rng = np.random.default_rng(seed)
    start = segments[rng.integers(0, len(segments), n_p)]
    mid = 0.5 * (start[:, :2] + start[:, 2:]) + rng.normal(0.0, 1.5, (n_p, 2))
    mid[: n_p // 20] += 1e4  # far away: -FLOOR
    heading = rng.uniform(-np.pi, np.pi, n_p)[:, None] + np.cumsum(rng.normal(0.0, 0.05, (n_p, n_s)), axis=1)
    step = rng.uniform(0.05, 0.4, (n_p, 1))
    out = np.empty((n_p, n_s, 4))
    out[..., 0] = mid[:, :1] + np.cumsum(step * np.cos(heading), axis=1)
    out[..., 1] = mid[:, 1:] + np.cumsum(step * np.sin(heading), axis=1)
    out[..., 2] = heading
    out[..., 3] = 5.0
    return out


def _scenes() -> list[Any]:
    return [SCENARIOS / "stress" / "road_bend.json", DATA / "ZAM_Tutorial-1_2_T-1.xml", DATA / "BEL_Putte-8_2_T-1.xml"]


@pytest.mark.parametrize("path", _scenes(), ids=lambda p: p.stem)
@pytest.mark.parametrize("chunk", [1, 3, 8])
def test_compiled_g_max_is_numpys_on_random_paths(path: Path, chunk: int) -> None:
    """Random paths about the boundary (inside, across, outside, far), all samples and a subset by
    rows: compiled and numpy agree, and both are -FLOOR where no segment is near."""
    if path.suffix == ".xml":
        pytest.importorskip("commonroad", reason="needs the extra csplan[commonroad]")
        from planner.io.commonroad import import_commonroad

        sc = import_commonroad(path, drivable_area="road")
    else:
        sc = load_scenario(path)
    centre = 1.3
    road = _compiled_road(sc, centre)
    xs = _random_paths(road.segments, 400, 6 * chunk, seed=chunk)
    smp = prepare_samples(xs, centre, chunk)
    got, ref = road.g_max(smp, chunk), road.g_max_numpy(smp, chunk)
    np.testing.assert_allclose(got, ref, rtol=0.0, atol=TOL)
    assert np.all(got[:20] == -FLOOR) and np.any(ref > 0.0) and np.any((ref < 0.0) & (ref > -FLOOR))
    rows = np.random.default_rng(1).permutation(400)[:150]
    sub = Samples(smp.x, smp.y, smp.p, smp.box[rows], rows)
    np.testing.assert_allclose(road.g_max(sub, chunk), road.g_max_numpy(sub, chunk), rtol=0.0, atol=TOL)
    np.testing.assert_allclose(road.g_max(sub, chunk), ref[rows], rtol=0.0, atol=TOL)


def test_the_road_kernel_follows_the_kernel_option() -> None:
    assert road_kernel.road_function("numpy") is None and road_kernel.road_function("sx") is None
    with pytest.raises(ValueError, match="kernel must be"):
        road_kernel.road_function("fast")
    sc = load_scenario(SCENARIOS / "stress" / "road_bend.json")
    road = Road.of(sc, 0.0, "numpy")
    assert road is not None and road.compiled is None

