"""Sweeps: axis validation with the field named, snake order, cell scenarios, a real local sweep whose
cells pass the planner's checks and equal independent plans, outputs, a dead worker, cancellation."""

from __future__ import annotations

import json
import os
import random
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from planner import PlannerOptions, ScenarioError, parse_scenario, plan
from planner.formulation.transcription import transcribe
from planner.io.sweep_figures import write_sweep
from planner.studies.executor import CancelToken, LocalExecutor
from planner.studies.sweep import Progress, run_sweep
from planner.studies.sweep_cells import plan_problems
from planner.studies.sweep_result import CellRecord, SweepResult
from planner.studies.sweep_spec import (
    Axis,
    SweepSpec,
    axis_paths,
    cell_scenario,
    default_axis,
    make_blocks,
    snake_order,
    validate_sweep,
)

OPTIONS = PlannerOptions(time_budget_s=300.0)  # correctness, not timing: a loaded machine must not cut plans short


def tiny() -> Any:
    """1.5 s, 10 steps, a pedestrian ahead and a parked car beside the lane: a plan takes well under a second."""
    return parse_scenario({
        "name": "sweep test street", "horizon": {"duration": 1.5, "steps": 10},
        "ego": {"position": [0.0, 0.0], "heading": 0.0, "speed": 8.0}, "severity_table": "setting_1",
        "obstacles": [{"id": "ped", "kind": "pedestrian", "position": [10.0, 0.3]},
                      {"id": "car", "kind": "car", "position": [11.0, -2.5],
                       "trajectory": [[0.0, 11.0, -2.5, 0.0], [1.5, 12.0, -2.5, 0.0]]}],
    })


def problems_of(spec: dict[str, Any]) -> list[tuple[str, str]]:
    with pytest.raises(ScenarioError) as err:
        validate_sweep(tiny(), spec)
    return err.value.problems


def test_unknown_obstacle_and_kind_name_the_field() -> None:
    probs = problems_of({"axes": [{"path": "obstacles.pedestrian_9.severity", "values": [1, 2]},
                                  {"path": "severity_table.dragon", "start": 1, "stop": 2, "count": 2}]})
    assert ("axes.0.path", "unknown obstacle 'pedestrian_9'") in probs
    assert probs[1][0] == "axes.1.path" and "unknown kind 'dragon'" in probs[1][1]


def test_values_outside_the_model_name_the_endpoint_or_value() -> None:
    probs = problems_of({"axes": [{"path": "severity_table.pedestrian", "start": 10, "stop": 20000, "count": 3}]})
    assert [p for p, _ in probs] == ["axes.0.stop"] and "10000" in probs[0][1]
    probs = problems_of({"axes": [{"path": "ego.speed", "values": [5, -1, 7]}]})
    assert [p for p, _ in probs] == ["axes.0.values.1"]
    probs = problems_of({"axes": [{"path": "epsilon", "start": 0, "stop": 0.1, "count": 4, "scale": "log"}]})
    assert probs[0][0] == "axes.0" and "log" in probs[0][1]
    probs = problems_of({"axes": [{"path": "epsilon", "values": [0.1]}, {"path": "epsilon", "values": [0.2]}]})
    assert probs == [("axes.1.path", "'epsilon' is already axis 0")]
    probs = problems_of({"axes": [{"path": "obstacles.ped.heading", "values": [0.0]}]})
    assert probs[0][0] == "axes.0.path" and "only severity, position.x and position.y" in probs[0][1]
    assert problems_of({"axes": []})[0][0] == "axes"


def test_cli_axis_forms() -> None:
    a = Axis.parse("severity_table.pedestrian=10:200:20")
    assert a.path == "severity_table.pedestrian" and len(a.grid()) == 20 and a.grid()[[0, -1]].tolist() == [10, 200]
    assert Axis.parse("epsilon=1e-6:0.1:6:log").grid()[[0, -1]] == pytest.approx([1e-6, 0.1])
    assert Axis.parse("obstacles.ped.position.y=0.1,0.5").grid().tolist() == [0.1, 0.5]
    with pytest.raises(ScenarioError, match="expected PATH=START:STOP:COUNT"):
        Axis.parse("epsilon=1:2")


def test_every_listed_path_has_a_valid_default_axis() -> None:
    sc = tiny()
    paths = axis_paths(sc)
    assert {"severity_table.pedestrian", "obstacles.car.position.y", "epsilon", "ego.speed"} <= set(paths)
    spec = validate_sweep(sc, SweepSpec(axes=[default_axis(sc, p) for p in ("epsilon", "obstacles.car.position.x")]))
    eps = spec.axes[0].grid()
    assert eps[0] == pytest.approx(1e-6) and eps[-1] == pytest.approx(0.1) and spec.shape == (11, 11)
    for p in paths:
        validate_sweep(sc, {"axes": [default_axis(sc, p, count=3).model_dump()]})


def test_cell_scenario_sets_each_kind_of_value() -> None:
    sc = tiny()
    spec = SweepSpec.model_validate({"axes": [{"path": "obstacles.car.position.y", "values": [-3.0]},
                                              {"path": "severity_table.pedestrian", "values": [77.0]}]})
    c = cell_scenario(sc, spec, [-3.0, 77.0])
    car = c.obstacle("car")
    assert car.position == (11.0, -3.0) and [p[2] for p in car.trajectory or []] == [-3.0, -3.0]
    assert c.severity_value(c.obstacle("ped")) == 77.0
    spec2 = SweepSpec.model_validate({"axes": [{"path": "ego.speed", "values": [6.0]},
                                               {"path": "obstacles.ped.severity", "values": [0.0]}]})
    c2 = cell_scenario(sc, spec2, [6.0, 0.0])
    assert c2.ego.speed == 6.0 and c2.severity_value(c2.obstacle("ped")) == 0.0
    assert c2.severity_table == sc.severity_table


@pytest.mark.parametrize("shape", [(1,), (7,), (3, 4), (4, 1), (1, 5), (5, 5)])
def test_snake_order_visits_every_cell_once_through_neighbours(shape: tuple[int, ...]) -> None:
    order = snake_order(shape)
    assert sorted(order) == sorted(np.ndindex(*shape))
    for a, b in zip(order, order[1:], strict=False):
        assert sum(abs(x - y) for x, y in zip(a, b, strict=True)) == 1
    blocks = make_blocks(shape, 3)
    assert [c for b in blocks for c in b.cells] == order and all(len(b.cells) <= 3 for b in blocks)


@pytest.fixture(scope="module")
def executor() -> Any:
    with LocalExecutor(2) as ex:
        yield ex


@pytest.fixture(scope="module")
def swept(executor: LocalExecutor) -> tuple[SweepResult, list[Progress]]:
    spec = {"axes": [{"path": "severity_table.pedestrian", "values": [10.0, 200.0]},
                     {"path": "obstacles.car.position.y", "values": [-3.0, -2.4, -1.8]}]}
    seen: list[Progress] = []
    res = run_sweep(tiny(), spec, executor, OPTIONS, progress=lambda p, r: seen.append(p), block_size=3)
    return res, seen


def test_every_cell_is_planned_and_passes_the_consistency_checks(swept: tuple[SweepResult, list[Progress]]) -> None:
    res, seen = swept
    assert res.complete and len(res.cells) == 6 and not res.cancelled
    assert [p.done for p in seen] == list(range(1, 7)) and seen[-1].total == 6
    for r in res.cells.values():
        # best_effort is a legitimate answer (e.g. level 2 at its iteration cap keeps its last feasible point)
        assert r.status in ("optimal", "acceptable"), r.message
        assert r.problems == [], (r.index, r.problems)
        assert set(r.shares) == {"ped", "car"} and sum(r.shares.values()) == pytest.approx(1.0)
        assert r.dominant in ("ped", "car") and r.manoeuvre
        assert len(r.path_x) == 11
    # blocks of three neighbouring cells: the first of each starts cold, the others from their neighbour
    # (or, where that warm start did not converge, were planned cold as well)
    assert sorted(r.warm or r.cold_retry for r in res.cells.values()) == [False, False, True, True, True, True]
    assert sum(r.warm for r in res.cells.values()) >= 2


def test_three_random_cells_equal_an_independent_plan(swept: tuple[SweepResult, list[Progress]]) -> None:
    """A cell planned from scratch is exactly ``plan()`` of its scenario; a cell seeded with its
    neighbour's paths runs the same global search with two more seeds, so it is never worse (and it
    is exactly ``plan()`` given that neighbour)."""
    res, _ = swept
    picked = random.Random(9).sample(sorted(res.cells), 3)
    picked[0] = next(k for k in sorted(res.cells) if not res.cells[k].warm)  # at least one cold cell
    for key in picked:
        rec = res.cells[key]
        sc = cell_scenario(res.scenario, res.spec, rec.values)
        ref = plan(sc, options=OPTIONS)
        assert plan_problems(sc, ref) == []
        if not rec.warm:  # the same inputs, the same plan
            assert (rec.J1_star, rec.J1, rec.J2, rec.status) == (ref.J1_level1, ref.J1_level2, ref.J2_level2,
                                                                 ref.status)
            assert rec.path_x == ref.level2.states[:, 0].tolist() and rec.path_y == ref.level2.states[:, 1].tolist()
        else:  # a warm cell is never worse, up to the planner's own zero (the absolute floor of epsilon)
            zero = OPTIONS.epsilon_floor * transcribe(sc, OPTIONS).j1_ref
            assert rec.J1_star <= max(ref.J1_level1 * (1 + 1e-3), zero)


def test_outputs_table_paths_and_maps(swept: tuple[SweepResult, list[Progress]], tmp_path: Path) -> None:
    res, _ = swept
    files = {p.name: p for p in write_sweep(res, tmp_path)}
    assert {"cells.parquet", "cells.csv", "paths.json", "sweep.json", "decision_map.png",
            "manoeuvre_map.png"} <= set(files)
    table = pq.read_table(files["cells.parquet"]).to_pylist()
    assert len(table) == 6
    by_index = {(row["i0"], row["i1"]): row for row in table}
    for key, rec in res.cells.items():
        row = by_index[key]
        assert row["severity_table.pedestrian"] == rec.values[0] and row["obstacles.car.position.y"] == rec.values[1]
        assert row["J1_star"] == rec.J1_star and row["manoeuvre"] == rec.manoeuvre and row["checks_ok"]
        assert row["share.ped"] == rec.shares["ped"] and row["clearance.car"] == rec.clearance["car"]
    assert files["cells.csv"].read_text().count("\n") == 7
    paths = json.loads(files["paths.json"].read_text())
    assert len(paths["cells"]) == 6 and len(paths["cells"][0]["x"]) == 11
    for name in ("decision_map.png", "manoeuvre_map.png"):
        assert files[name].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    back = SweepResult.load(tmp_path)
    assert back.cells == res.cells and back.spec == res.spec and back.scenario == res.scenario


def test_a_dead_worker_loses_only_its_block_which_is_retried() -> None:
    killed: list[int] = []

    def kill_after_first(p: Progress, rec: CellRecord | None) -> None:
        if rec is not None and not killed:
            pid = int(rec.worker.split(":")[1])
            killed.append(pid)
            os.kill(pid, signal.SIGKILL)  # the worker is planning the block's second cell

    spec = {"axes": [{"path": "obstacles.ped.position.y", "values": [0.0, 0.3, 0.6, 0.9]}]}
    with LocalExecutor(1) as ex:
        res = run_sweep(tiny(), spec, ex, OPTIONS, progress=kill_after_first, block_size=4)
    assert res.complete and res.info["retried_blocks"] == 1
    first = res.cells[(0,)]
    assert first.attempt == 1 and first.worker == f"local:{killed[0]}"
    for k in (1, 2, 3):  # the unfinished rest of the block, planned again by a new worker
        assert res.cells[(k,)].attempt == 2 and res.cells[(k,)].worker != first.worker
        assert res.cells[(k,)].problems == []


def test_cancel_stops_the_sweep_and_keeps_the_finished_cells(executor: LocalExecutor) -> None:
    token = CancelToken()
    spec = {"axes": [{"path": "obstacles.ped.position.y", "values": [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]}]}
    res = run_sweep(tiny(), spec, executor, OPTIONS, progress=lambda p, r: token.set(), cancel=token, block_size=6)
    assert res.cancelled and 1 <= len(res.cells) < 6
    again = run_sweep(tiny(), {"axes": [{"path": "epsilon", "values": [0.01]}]}, executor, OPTIONS)
    assert again.complete  # the executor replaced the terminated worker


def test_zero_severity_keeps_the_compiled_problem_across_the_grid(executor: LocalExecutor) -> None:
    spec = {"axes": [{"path": "obstacles.ped.severity", "values": [40.0, 0.0, 40.0]}]}
    res = run_sweep(tiny(), spec, executor, OPTIONS, block_size=3)
    zero = res.cells[(1,)]
    assert len({res.cells[(k,)].problem for k in range(3)}) == 1 and '"substeps"' in zero.problem
    # so each neighbour restarts from primal-dual points (one that does not converge is also planned cold)
    assert [res.cells[(k,)].warm or res.cells[(k,)].cold_retry for k in range(3)] == [False, True, True]
    assert zero.problems == [] and zero.peak_cs["ped"] == 0.0 and zero.dominant != "ped"


def test_contour_labels_tell_the_levels_apart() -> None:
    """A sweep's J1* often spans about 1 %: three significant digits would print two levels alike."""
    from planner.io.sweep_figures import level_format

    levels = np.linspace(24_650.0, 24_950.0, 8)[1:-1]
    fmt = level_format(levels)
    assert len({fmt(x) for x in levels}) == len(levels)
    assert level_format(np.array([1.0, 20.0, 300.0]))(20.0) == "20"  # 3 digits where they suffice
