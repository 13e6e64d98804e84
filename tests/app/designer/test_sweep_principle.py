"""The Sweep panel over the principle (issue 22): the axis list offers ``principle`` and an obstacle's
``uncertainty.sigma``; a principle sweep plans one cell per principle, names its cells and squares by
the words, and a worst-off cell loads the worst-off principle into the working copy."""

from __future__ import annotations

from typing import Any

from app.designer.panels.sweep import NONE, SweepPanel
from tests.planner.principle_scenes import scene

from .conftest import FakePlanner
from .test_sweep_compare import Harness, inline_runner


def test_a_principle_sweep_labels_its_cells_by_the_words_and_loads_one(server: Any) -> None:  # noqa: F811
    h = Harness(server, FakePlanner(auto=True), scene("three_pedestrians"))
    panel: SweepPanel = h.add(SweepPanel(h.ctx, inline_runner()))
    try:
        assert {"principle", "obstacles.b.uncertainty.sigma"} <= set(panel._choices.values())
        panel.set_axis(0, "principle")
        panel.set_axis(1, NONE)
        axes = panel.spec_dict()["axes"]
        assert [(a["path"], a["values"]) for a in axes] == [("principle", ["total", "worst_off"])]
        job = panel.start_sweep()
        assert job is not None and job.spec.shape == (2,)
        h.until(lambda: not job.running and panel.map_cells == 2)
        assert job.error is None and job.result is not None and job.result.complete
        labels = list(panel.cell.options)
        assert [label.split(" → ")[0] for label in labels] == ["principle = total", "principle = worst_off"]
        assert panel.load_cell(labels[1])
        assert h.session.scenario.principle == "worst_off"
    finally:
        h.close()
