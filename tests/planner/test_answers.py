"""The planner's answers do not change: every scenario file the project keeps is planned as it was
recorded (``tests/data/answers/record.py``).

On the machine the answers were recorded on, J1*, J2 and both levels' paths agree to 1e-9.  Another
CPU or BLAS rounds differently, and a local solver's iterates then part by more than rounding, so
there J1* and J2 must agree to 1e-4 relative (the same minimum) and the paths are not compared.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ANSWERS = Path(__file__).resolve().parents[1] / "data" / "answers"
sys.path.insert(0, str(ANSWERS))
import record  # noqa: E402

RECORDED: dict[str, Any] = json.loads((ANSWERS / "answers.json").read_text())
SAME_MACHINE = RECORDED["machine"] == record.machine()


@pytest.mark.slow
@pytest.mark.parametrize("rel", sorted(RECORDED["answers"]))
def test_the_answer_is_the_recorded_one(rel: str) -> None:
    want = RECORDED["answers"][rel]
    got = record.answer(Path(rel))
    if want is None or "error" in want:
        assert got == want
        return
    assert got is not None and "error" not in got, got
    assert got["status"] == want["status"]
    if SAME_MACHINE:
        for key in ("J1", "J2"):
            assert got[key] == pytest.approx(want[key], rel=1e-9, abs=1e-9), key
        for key in ("level1", "states"):
            assert np.allclose(got[key], want[key], rtol=1e-9, atol=1e-9), key
    else:
        for key in ("J1", "J2"):
            assert got[key] == pytest.approx(want[key], rel=1e-4, abs=1e-9), key


def test_every_kept_scenario_file_has_a_recorded_answer() -> None:
    assert sorted(str(p) for p in record.scenario_files()) == sorted(RECORDED["answers"])
