"""Record (or compare against) the planner's answers on every scenario the project keeps.

The answers are J1*, J2 and the path of each scenario file under ``scenarios/`` and ``tests/data/``
(CommonRoad files included where they import), planned with a budget no plan reaches so that the
answer does not depend on the machine's load.  ``tests/planner/test_answers.py`` compares a fresh plan of
each file with ``answers.json``; run this file to record them anew after a deliberate change:

    .venv/bin/python tests/data/answers/record.py
"""

from __future__ import annotations

import json
import platform
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[3]
OUT = Path(__file__).with_name("answers.json")
OPTIONS = {"time_budget_s": 600.0, "workers": 1}


def scenario_files() -> list[Path]:
    """Every scenario file of ``scenarios/`` and ``tests/data/``, as paths relative to the root."""
    files = sorted((ROOT / "scenarios").rglob("*.json")) + sorted((ROOT / "tests" / "data").rglob("*.json"))
    files += sorted((ROOT / "tests" / "data").rglob("*.xml"))
    return [f.relative_to(ROOT) for f in files if f.parent != OUT.parent and _is_scenario(f)]


def _is_scenario(path: Path) -> bool:
    """A CommonRoad file, or a JSON file that holds a scenario (not a table of reference values)."""
    if path.suffix == ".xml":
        return True
    data = json.loads(path.read_text())
    return isinstance(data, dict) and "ego" in data


def machine() -> str:
    """The floating point the answers were recorded on: the CPU, numpy's BLAS and the kernels it runs
    (``OPENBLAS_CORETYPE`` chooses them where it is set, for numpy's and CasADi's OpenBLAS alike; unset,
    OpenBLAS picks them for the CPU), the SIMD code numpy dispatches to on this CPU, and whether the
    stage QP is condensed by compiled C or by numpy (no C compiler: other rounding)."""
    import os

    import numpy as np

    from planner.solvers.condensing import condense_kernel

    blas = np.show_config(mode="dicts").get("Build Dependencies", {}).get("blas", {})  # type: ignore[union-attr]
    cpu = platform.processor() or _cpu_model()
    core = os.environ.get("OPENBLAS_CORETYPE") or "auto"
    qp = "condensing-c" if condense_kernel() is not None else "condensing-numpy"
    return f"{platform.machine()} {cpu} {blas.get('name', '?')} {blas.get('version', '?')} {core} {_simd()} {qp}"


def _simd() -> str:
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:
        return "?"
    return ",".join(f for f in __cpu_dispatch__ if __cpu_features__.get(f)) or "baseline"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "?"


def load(rel: Path) -> Any:
    """The scenario of one file; None where it is a CommonRoad file the importer refuses."""
    import planner

    if rel.suffix == ".xml":
        from planner.errors import PlannerError
        from planner.io.commonroad import import_commonroad

        try:
            return import_commonroad(ROOT / rel)
        except (PlannerError, ValueError):
            return None
    return planner.load_scenario(ROOT / rel)


def answer(rel: Path) -> dict[str, Any] | None:
    """The planner's answer on one file: status, J1*, J2 and the states of both levels' paths, or the
    error that refuses it (None: a CommonRoad file that does not import)."""
    import planner

    sc = load(rel)
    if sc is None:
        return None
    try:
        res = planner.plan(sc, options=planner.PlannerOptions(**OPTIONS))  # type: ignore[arg-type]
    except planner.PlannerError as err:
        return {"error": str(err)}
    return {
        "status": res.status,
        "J1": float(res.J1_level1),
        "J2": float(res.J2_level2),
        "epsilon_abs": float(res.info.get("epsilon_abs", 0.0)),  # eq. (16)'s slack: J1* below it is no contact
        "level1": res.level1.states.tolist(),
        "states": res.trajectory.states.tolist(),
    }


def main() -> None:
    out = {"machine": machine(), "options": OPTIONS, "answers": {}}
    for rel in scenario_files():
        out["answers"][str(rel)] = answer(rel)
        print(rel, file=sys.stderr)
    OUT.write_text(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
