"""The ``csplan`` command line (planner.cli.main, planner.cli.sweep): bad arguments and files give one
line naming what is wrong and exit code 2, before any planning."""

from __future__ import annotations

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
