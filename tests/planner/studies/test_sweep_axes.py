"""Sweep axes of issue 22: ``principle``, a categorical axis whose values are words, and an
obstacle's position error ``obstacles.<id>.uncertainty.sigma`` (both components, or ``.0``/``.1``).

Bad values name the axis and the value; a real two-cell principle sweep plans each principle's
path, labels its cells by the words in the table, the files and the maps."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

from planner import PlannerOptions, ScenarioError, plan
from planner.io.sweep_figures import write_sweep
from planner.studies.executor import LocalExecutor
from planner.studies.sweep import run_sweep
from planner.studies.sweep_result import SweepResult
from planner.studies.sweep_spec import Axis, SweepSpec, axis_label, cell_scenario, validate_sweep, value_text
from tests.planner.principle_scenes import scene

OPTIONS = PlannerOptions(time_budget_s=300.0)  # correctness, not timing
PRINCIPLES = ["total", "worst_off"]


def problems_of(spec: dict[str, Any]) -> list[tuple[str, str]]:
    with pytest.raises(ScenarioError) as err:
        validate_sweep(scene("one_or_two"), spec)
    return err.value.problems


def test_the_principle_axis_takes_its_words_on_the_cli_and_in_a_body() -> None:
    a = Axis.parse("principle=total,worst_off")
    assert a.categorical and a.settings() == PRINCIPLES and a.grid().tolist() == [0.0, 1.0]
    assert a.coordinate("worst_off") == 1.0 and value_text("worst_off") == "worst_off"
    spec = validate_sweep(scene("one_or_two"), {"axes": [{"path": "principle", "values": PRINCIPLES}]})
    assert spec.shape == (2,) and not Axis.parse("epsilon=0.1,0.2").categorical
    assert [cell_scenario(scene("one_or_two"), spec, [w]).principle for w in PRINCIPLES] == PRINCIPLES
    assert axis_label(a) == "whose harm counts (principle)"


def test_unknown_or_mistyped_principle_values_name_the_axis_and_the_value() -> None:
    probs = problems_of({"axes": [{"path": "principle", "values": ["total", "fairest"]}]})
    assert probs == [("axes.0.values.1", "'fairest' is not a principle: give 'total' or 'worst_off'")]
    probs = problems_of({"axes": [{"path": "epsilon", "values": [0.1]}, {"path": "principle", "values": [0, 1]}]})
    assert [p for p, _ in probs] == ["axes.1.values.0", "axes.1.values.1"]
    probs = problems_of({"axes": [{"path": "principle", "start": 0, "stop": 1, "count": 2}]})
    assert probs[0][0] == "axes.0" and "principle takes words" in probs[0][1] and "worst_off" in probs[0][1]
    probs = problems_of({"axes": [{"path": "epsilon", "values": ["big"]}]})
    assert probs == [("axes.0.values.0", "epsilon takes numbers, not the word 'big'")]
    assert problems_of({"axes": [{"path": "principle", "values": ["total", 1.0]}]})[0][0] == "axes.0"
    with pytest.raises(ScenarioError) as err:
        validate_sweep(scene("one_or_two"), SweepSpec(axes=[Axis.parse("principle=total,utility")]))
    assert err.value.problems[0][0] == "axes.0.values.1" and "'utility'" in err.value.problems[0][1]


def test_the_sigma_axis_sets_one_or_both_components_and_keeps_the_growth() -> None:
    sc = scene("one_or_two")
    data = sc.to_json_dict()
    data["obstacles"][0]["uncertainty"] = {"sigma": [0.1, 0.2], "growth": [0.3, 0.4]}
    grown = type(sc).model_validate(data)
    for path, want in (("obstacles.p.uncertainty.sigma", (0.7, 0.7)), ("obstacles.p.uncertainty.sigma.0", (0.7, 0.2)),
                       ("obstacles.p.uncertainty.sigma.1", (0.1, 0.7))):
        spec = validate_sweep(grown, {"axes": [{"path": path, "values": [0.7]}]})
        u = cell_scenario(grown, spec, [0.7]).obstacle("p").uncertainty
        assert u is not None and u.sigma == want and u.growth == (0.3, 0.4), path
    spec = validate_sweep(sc, {"axes": [{"path": "obstacles.q1.uncertainty.sigma", "start": 0, "stop": 1, "count": 3}]})
    u = cell_scenario(sc, spec, [0.5]).obstacle("q1").uncertainty  # q1 had none
    assert u is not None and u.sigma == (0.5, 0.5) and u.growth == (0.0, 0.0)
    assert axis_label(spec.axes[0], sc) == "q1 position error σ at t = 0, along and across [m]"
    probs = problems_of({"axes": [{"path": "obstacles.p.uncertainty.sigma", "start": 0, "stop": 25, "count": 2}]})
    assert {p for p, _ in probs} == {"axes.0.stop"} and "25 gives an invalid scenario" in probs[0][1]
    probs = problems_of({"axes": [{"path": "obstacles.p.uncertainty.sigma.2", "values": [1.0]}]})
    assert probs[0][0] == "axes.0.path" and "uncertainty.sigma" in probs[0][1]


@pytest.fixture(scope="module")
def principle_sweep() -> SweepResult:
    """Both cells in one block: the worst-off cell follows the total one (and is planned from scratch)."""
    with LocalExecutor(1) as ex:
        return run_sweep(scene("three_pedestrians"), {"axes": [{"path": "principle", "values": PRINCIPLES}]}, ex,
                         OPTIONS, block_size=2)


def test_a_principle_sweep_plans_each_principle(principle_sweep: SweepResult) -> None:
    total, worst = principle_sweep.cells[(0,)], principle_sweep.cells[(1,)]
    assert (total.values, worst.values) == (("total",), ("worst_off",))
    assert (total.principle, worst.principle) == ("total", "worst_off")
    assert total.problems == [] and worst.problems == []  # eq. (16) checked under each cell's principle
    assert worst.J1_worst < 0.95 * total.J1_worst and worst.J1 > total.J1  # spares the one hurt most, at a cost
    assert not worst.warm  # the total's minima are no warm start of the worst-off objective
    for rec in (total, worst):
        ref = plan(cell_scenario(principle_sweep.scenario, principle_sweep.spec, rec.values), options=OPTIONS)
        measures = ref.to_dict()["level2"]
        assert (rec.J1, rec.J1_worst, rec.worst_obstacle) == (
            measures["J1_total"], measures["J1_worst"], measures["worst_obstacle"])


def test_principle_cells_are_labelled_by_their_words(principle_sweep: SweepResult, tmp_path: Path) -> None:
    files = {p.name: p for p in write_sweep(principle_sweep, tmp_path)}
    table = pq.read_table(files["cells.parquet"]).to_pylist()
    assert [row["principle"] for row in table] == PRINCIPLES and [row["i0"] for row in table] == [0, 1]
    assert [row["J1_worst"] for row in table] == [principle_sweep.cells[(k,)].J1_worst for k in (0, 1)]
    assert '"worst_off"' in files["cells.csv"].read_text()
    assert files["sweep_curve.png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    back = SweepResult.load(tmp_path)
    assert back.cells == principle_sweep.cells and back.spec == principle_sweep.spec


def test_a_map_over_the_principle_and_a_number(tmp_path: Path) -> None:
    spec = {"axes": [{"path": "principle", "values": PRINCIPLES}, {"path": "obstacles.b.severity", "values": [40.0]}]}
    with LocalExecutor(1) as ex:
        res = run_sweep(scene("three_pedestrians"), spec, ex, OPTIONS)
    assert res.complete and [res.cells[(k, 0)].values for k in (0, 1)] == [("total", 40.0), ("worst_off", 40.0)]
    files = {p.name: p for p in write_sweep(res, tmp_path)}
    assert files["decision_map.png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    row = pq.read_table(files["cells.parquet"]).to_pylist()[1]
    assert row["principle"] == "worst_off" and row["obstacles.b.severity"] == 40.0
