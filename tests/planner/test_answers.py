"""The planner's answers do not change: every scenario file the project keeps is planned as it was
recorded (``tests/data/answers/record.py``).

On the machine the answers were recorded on (``record.machine()``: the CPU, the BLAS and its kernels,
numpy's SIMD code), J1*, J2 and both levels' paths agree to 1e-9.  Another CPU or BLAS rounds
differently, and a local solver's iterates then part by more than rounding: there the status must be
the same and J1* the same minimum (to 1e-3 relative, or both below eq. (16)'s floor: no contact, a tie
with 0).  Within a class a flat valley can hold KKT points a little apart, and rounding picks one:
``road_oncoming_narrow``'s long level-1 crawl ends 1.3e-4 apart with the QP condensed in numpy and in
C; another class is 1e-2 or more away.  J2 and the paths are not compared there: level 2 is a local
solve of eq. (15) within the bound of eq. (16), and other rounding can end it in another local minimum
of J2.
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
        no_contact = max(got["J1"], want["J1"]) <= got["epsilon_abs"]
        assert no_contact or got["J1"] == pytest.approx(want["J1"], rel=1e-3, abs=1e-9), "J1"


def test_every_kept_scenario_file_has_a_recorded_answer() -> None:
    assert sorted(str(p) for p in record.scenario_files()) == sorted(RECORDED["answers"])
