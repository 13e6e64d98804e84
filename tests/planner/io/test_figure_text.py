"""Issue 24, finding 1, in the figures: a scenario's name, an obstacle's id and a comparison's
names are drawn as typed.  ``$...$`` in them would be mathtext (a fraction, or a figure that fails
to save on an unknown command); each figure is drawn and saved, and the text artists carrying the
user strings are read back from it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.text import Text

from planner import Scenario, parse_scenario
from planner.io.figures import write_figures
from planner.io.sweep_figures import compare_figures, decision_map, sweep_curve
from planner.studies.sweep_result import CellRecord, SweepResult
from planner.studies.sweep_spec import validate_sweep
from tests.app.designer.conftest import straight_result
from tests.planner.studies.test_sweep import tiny

NAME = "A $\\frac{a}{b}$ <b>bold</b> $\\nope$ 100% _x_ #1"
"""Valid mathtext, an HTML tag, mathtext that does not parse, and TeX's special characters."""
ID = "__x__"
"""The schema's ids are [A-Za-z0-9_.-]: no ``$``, but TeX's ``_``."""


def scenario(name: str = NAME) -> Scenario:
    d = tiny().to_json_dict()
    d["name"] = name
    d["obstacles"][0]["id"] = ID
    return parse_scenario(d)


@pytest.fixture
def saved(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[Figure]]:
    """Every figure saved meanwhile (after it was saved: the save must not raise)."""
    figures: list[Figure] = []
    save = Figure.savefig

    def record(self: Figure, *args: Any, **kwargs: Any) -> Any:
        out = save(self, *args, **kwargs)
        figures.append(self)
        return out

    monkeypatch.setattr(Figure, "savefig", record)
    yield figures


def as_typed(text: Text) -> bool:
    return text.get_parse_math() is False and text.get_usetex() is False


def texts_with(fig: Figure, s: str) -> list[Text]:
    return [t for t in fig.findobj(Text) if isinstance(t, Text) and s in t.get_text()]


def assert_drawn_as_typed(fig: Figure, *strings: str) -> None:
    for s in strings:
        found = texts_with(fig, s)
        assert found, f"{s!r} is not in the figure"
        assert all(as_typed(t) for t in found), [t.get_text() for t in found if not as_typed(t)]


def test_plan_figures_draw_the_name_and_ids_as_typed(saved: list[Figure], tmp_path: Path) -> None:
    sc = scenario()
    res = straight_result(sc)
    paths = write_figures(sc, res, tmp_path)
    assert all(p.stat().st_size > 1000 for p in paths)
    paths_fig = saved[0]
    assert paths_fig.axes[0].get_title() == f"{NAME}: planned path (optimal)"
    assert as_typed(paths_fig.axes[0].title)
    assert_drawn_as_typed(paths_fig, ID)


def sweep_of(sc: Scenario, axes: list[dict[str, Any]]) -> SweepResult:
    """Every cell of ``axes`` with a made-up record: the obstacle ``ID`` hit and a manoeuvre class
    quoting the name where the first axis' index is 1, "none" and "brake" elsewhere."""
    spec = validate_sweep(sc, {"axes": axes})
    recs: dict[tuple[int, ...], CellRecord] = {}
    grids = [a.grid() for a in spec.axes]
    for index in np.ndindex(spec.shape):
        values = tuple(float(g[i]) for g, i in zip(grids, index, strict=True))
        recs[index] = CellRecord(
            index=index, values=values, status="optimal", message="", J1_star=1.0 + sum(index), J1=1.0 + sum(index),
            J2=0.1, epsilon_abs=0.01, manoeuvre=f"swerve past {NAME}" if index[0] else "brake", sides={},
            braking=False, dominant=ID if index[0] else "none", shares={}, peak_cs={}, clearance={}, contact=[],
            warm=False, seconds=0.1, build_s=0.0, iterations=1, problems=[], path_t=[0.0], path_x=[0.0],
            path_y=[0.0])
    return SweepResult(sc, spec, recs)


def test_sweep_maps_draw_the_name_ids_and_classes_as_typed(saved: list[Figure]) -> None:
    sc = scenario()
    two = sweep_of(sc, [{"path": "severity_table.pedestrian", "values": [10.0, 200.0]},
                        {"path": f"obstacles.{ID}.severity", "values": [10.0, 200.0]}])
    for by in ("dominant", "manoeuvre"):
        assert decision_map(two, by)[:4] == b"\x89PNG"
        fig = saved[-1]
        title = " ".join(fig.axes[0].get_title().split("\nColour:")[0].split("\n"))
        assert title.startswith("Over severity constant C of every pedestrian (Table 1) and severity constant C of")
        assert title.endswith(f"the rest as in: {NAME[:60]}")  # what the sweep sets first: the name may say another
        assert as_typed(fig.axes[0].title)
        assert_drawn_as_typed(fig, ID if by == "dominant" else f"swerve past {NAME}")
    one = sweep_of(sc, [{"path": f"obstacles.{ID}.severity", "values": [10.0, 200.0]}])
    assert sweep_curve(one)[:4] == b"\x89PNG"
    fig = saved[-1]
    *head, last = fig.axes[0].get_title().splitlines()
    assert " ".join(head) == f"Over severity constant C of {ID}; the rest as in: {NAME[:60]}"
    assert last == "What changes with it"
    assert as_typed(fig.axes[0].title)
    assert_drawn_as_typed(fig, f"swerve past {NAME}", ID)


def test_comparison_figures_draw_the_names_as_typed(saved: list[Figure], tmp_path: Path) -> None:
    a = scenario()
    b = scenario()
    name_b = "B <i>$\\nope$</i>"
    files = compare_figures((NAME, a, straight_result(a)), (name_b, b, straight_result(b, lateral=1.0)), tmp_path)
    assert len(files) == 4 and len(saved) == 4
    for fig in saved:
        assert_drawn_as_typed(fig, NAME, name_b)


def test_a_map_of_values_that_cannot_be_negative_does_not_reach_below_zero() -> None:
    import numpy as np

    from planner.io.sweep_figures import _edges

    edges = _edges(np.array([10.0, 105.0, 200.0]), log=False, floor=0.0)
    assert edges[0] == 0.0 and edges[-1] == 247.5  # C from 10: the first cell stops at 0, not at -37.5
    assert _edges(np.array([0.0, 3.0]), log=False)[0] == -1.5  # a position may be negative: a whole cell
