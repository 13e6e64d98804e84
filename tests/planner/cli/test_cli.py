"""The ``csplan`` command line (planner.cli.main, planner.cli.sweep): bad arguments and files give one
line naming what is wrong and exit code 2, before any planning."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from planner.cli.main import main

ROOT = Path(__file__).resolve().parents[3]
SCENARIO = str(ROOT / "scenarios" / "scenario1.json")


def _fails(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """``main(argv)``'s stderr where it exits with code 2 (argparse's errors exit, the others return)."""
    try:
        code = main(argv)
    except SystemExit as stop:
        code = stop.code  # type: ignore[assignment]
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    return err


def test_deeply_nested_json_is_invalid_json_not_a_traceback(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 5000 + "]" * 5000)
    assert "nested too deeply" in _fails(["plan", str(deep)], capsys)
    assert "nested too deeply" in _fails(["sweep", str(deep), "--axis", "epsilon=0.1,0.2", "--out",
                                           str(tmp_path / "sweep")], capsys)


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "soon"])
def test_a_budget_must_be_a_positive_number_of_seconds(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert "--budget" in _fails(["plan", SCENARIO, f"--budget={value}"], capsys)


def test_an_output_folder_that_cannot_be_made_is_reported_before_planning(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import planner.cli.main
    import planner.cli.sweep

    def no_plan(*args: object, **kwargs: object) -> None:
        raise AssertionError("planned before checking the output folder")

    monkeypatch.setattr(planner.cli.main, "plan", no_plan)
    monkeypatch.setattr(planner.cli.sweep, "plan", no_plan)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    err = _fails(["plan", SCENARIO, "--quiet", "--out", str(blocker / "out")], capsys)
    assert "cannot create the output folder" in err and "a_file" in err
    assert "output folder" in _fails(["compare", SCENARIO, "setting_2", "--out", str(blocker)], capsys)


def test_sweep_workers_must_be_at_least_one(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "--workers" in _fails(["sweep", SCENARIO, "--axis", "epsilon=0.1,0.2", "--out", str(tmp_path),
                                  "--workers", "0"], capsys)


# ------------------------------------------------------------------ --principle (issue 22)


def _scene_file(tmp_path: Path, principle: str = "total", name: str = "one_or_two") -> str:
    from tests.planner.principle_scenes import scene

    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(scene(name, principle).to_json_dict()), encoding="utf-8")
    return str(path)


def _measures(line: str) -> tuple[float, float, str]:
    """(J1_total, J1_worst, worst obstacle id) of a summary's ``final`` line."""
    found = re.search(r"J1_total (\S+)\s+J1_worst (\S+) \(obstacle (\S+)\)", line)
    assert found is not None, line
    return float(found[1]), float(found[2]), found[3]


def test_plan_principle_overrides_the_file_and_the_summary_shows_both_measures(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    file = _scene_file(tmp_path, "total")
    finals = {}
    for principle in ("total", "worst_off"):
        assert main(["plan", file, "--quiet", "--principle", principle]) == 0
        out = capsys.readouterr().out
        assert f"principle {principle}:" in out
        finals[principle] = _measures(next(x for x in out.splitlines() if x.startswith("final")))
    (tot_t, worst_t, _), (tot_w, worst_w, who_w) = finals["total"], finals["worst_off"]
    assert worst_w < 0.95 * worst_t and tot_w > tot_t  # the worst-off path spares the one hurt most, at a cost
    assert main(["plan", file, "--quiet", "--json", "--principle", "worst_off"]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["principle"] == "worst_off" and answer["level2"]["worst_obstacle"] == who_w
    assert answer["level2"]["J1_worst"] == pytest.approx(worst_w, rel=1e-5)
    assert answer["level2"]["J1_total"] == pytest.approx(tot_w, rel=1e-5)


def test_without_the_flag_the_file_principle_is_planned(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", _scene_file(tmp_path, "worst_off"), "--quiet", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["principle"] == "worst_off"


def test_an_unknown_principle_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    err = _fails(["plan", SCENARIO, "--principle", "utility"], capsys)
    assert "--principle" in err and "worst_off" in err
    assert "--principle" in _fails(["compare", SCENARIO, "setting_2", "--principle", "most"], capsys)


def test_compare_a_scene_with_itself_under_the_worst_off_principle(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", _scene_file(tmp_path), "worst_off", "--out", str(tmp_path / "cmp")]) == 0
    lines = capsys.readouterr().out.splitlines()
    a = next(x for x in lines if x.startswith("one_or_two (total)"))
    b = next(x for x in lines if x.startswith("one_or_two under worst_off (worst_off)"))
    assert _measures(b)[1] < 0.95 * _measures(a)[1]
    saved = json.loads((tmp_path / "cmp" / "comparison.json").read_text(encoding="utf-8"))
    assert saved["b"] == "one_or_two under worst_off"


def test_sweep_over_the_principle_on_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    file = _scene_file(tmp_path, name="three_pedestrians")
    err = _fails(["sweep", file, "--axis", "principle=total,fairest", "--out", str(tmp_path / "bad")], capsys)
    assert "axes.0.values.1" in err and "'fairest' is not a principle" in err
    out = tmp_path / "sweep"
    code = main(["sweep", file, "--axis", "principle=total,worst_off", "--out", str(out), "--workers", "1", "--quiet"])
    assert code == 0 and "2/2 planned" in capsys.readouterr().out
    import pyarrow.csv as pacsv

    rows = pacsv.read_csv(out / "cells.csv").to_pylist()
    assert [r["principle"] for r in rows] == ["total", "worst_off"]
    assert rows[1]["J1_worst"] < 0.95 * rows[0]["J1_worst"]
