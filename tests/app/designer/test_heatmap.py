"""The heat-map layer: planner values on the grid, adaptive resolution under the budget, sharp colours."""

from __future__ import annotations

import numpy as np
import pytest

from app.designer.heatmap import AdaptiveHeatmap, Bounds, colorize, legend_html, scene_bounds, sharp_texture
from planner import Scenario
from planner.formulation.evaluate import severity_field


class FakeClock:
    """A field function whose cost is ``per_cell`` seconds of a fake clock for each grid cell."""

    def __init__(self, per_cell: float) -> None:
        self.now = 0.0
        self.per_cell = per_cell
        self.sizes: list[int] = []

    def clock(self) -> float:
        return self.now

    def field(self, scenario, t, xs, ys, ego_speed=None, ego_heading=None):
        xs, ys = np.broadcast_arrays(xs, ys)
        self.now += self.per_cell * xs.size
        self.sizes.append(xs.size)
        return np.zeros(xs.shape)


def test_values_are_the_planners_severity_field(scn1: Scenario) -> None:
    hm = AdaptiveHeatmap(budget_s=10.0)
    b = Bounds(10.0, 30.0, -6.0, 6.0)
    frame = hm.compute(scn1, 0.5, ego_speed=8.0, ego_heading=3.0, bounds=b)
    ny, nx = frame.shape
    c = frame.cell
    j, i = ny // 3, nx // 2
    expect = severity_field(scn1, 0.5, np.array(b.x0 + (i + 0.5) * c), np.array(b.y0 + (j + 0.5) * c), 8.0, 3.0)
    assert frame.values[j, i] == pytest.approx(float(expect))
    assert frame.values.max() > 0  # the bus and the parked cars lie in these bounds


def test_resolution_coarsens_to_meet_the_budget_and_refines_when_cheap(scn1: Scenario) -> None:
    fc = FakeClock(per_cell=1e-5)  # 0.5 m cells over scenario 1's reach: far over 50 ms
    hm = AdaptiveHeatmap(budget_s=0.05, field_fn=fc.field, clock=fc.clock)
    b = scene_bounds(scn1)
    times = []
    for _ in range(6):
        f = hm.compute(scn1, 0.0, bounds=b)
        times.append(f.elapsed_s)
    assert times[0] > 0.05
    assert all(t <= 0.05 for t in times[2:]), times
    coarse = hm.cell
    fc.per_cell = 1e-8  # a hundred times cheaper: the grid refines back towards the finest level
    for _ in range(12):
        f = hm.compute(scn1, 0.0, bounds=b)
        assert f.elapsed_s <= 0.05
    assert hm.cell < coarse and hm.cell == hm.levels[0]


def test_real_update_stays_near_budget_after_adapting(scn1: Scenario) -> None:
    hm = AdaptiveHeatmap(budget_s=0.05)
    frames = [hm.compute(scn1, 1.0) for _ in range(5)]
    # a loaded 2-core machine may exceed it now and then; the adaptation must have reacted: every
    # frame over the budget is followed by a coarser one, unless it already had the coarsest cells
    for f, after in zip(frames[:-1], frames[1:], strict=True):
        assert f.elapsed_s <= hm.budget_s or after.cell > f.cell or f.cell == hm.levels[-1], (f.elapsed_s, f.cell)


def test_colours_are_sharp_transparent_at_zero_and_rows_keep_grid_order() -> None:
    v = np.zeros((3, 4))
    v[2, 0] = 100.0  # highest y row, first column
    rgba = colorize(v, vmax=100.0)
    assert rgba.shape == (3, 4, 4) and rgba.dtype == np.uint8
    assert rgba[2, 0, 3] > 200 and rgba[0, 0, 3] == 0  # viser puts image row 0 at the plane's -y edge
    tex = sharp_texture(rgba, max_pixels=24)
    assert tex.shape == (18, 24, 4)
    assert (tex[12:, :6] == rgba[2, 0]).all() and (tex[6:12, :6] == rgba[1, 0]).all()


def test_legend_states_scale_and_units() -> None:
    html = legend_html(400.0, 0.5, 1.5)
    assert "C·m/s" in html and ">400<" in html and ">0<" in html and "t = 1.5 s" in html and "0.5 m" in html
    assert "http" not in html
