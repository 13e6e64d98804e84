"""What the ``csplan`` subcommands share: argument types that name a bad value before any work,
and the output folder made (or refused) before a plan runs."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from planner.errors import PlannerError
from planner.model.scenario import PRINCIPLES, Principle, Scenario, parse_scenario
from planner.result import PlanResult, principle_measures

PRINCIPLE_HELP = ("whose harm counts, overriding the file's principle: 'total' (the sum of every obstacle's "
                  "severity, eq. 12) or 'worst_off' (the largest single obstacle's term)")


def budget(text: str) -> float:
    """``--budget``: a wall-time budget [s], a positive finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"the budget must be a positive number of seconds, not {text!r}")
    return value


def workers(text: str) -> int:
    """``--workers``: a count of worker processes, at least 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"at least 1 worker, not {value}")
    return value


def output_folder(path: str | Path) -> Path:
    """``--out DIR``, made now (with its parents), so that a folder that cannot be written is
    reported before the plan or sweep that would fill it runs."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise PlannerError(f"cannot create the output folder {str(out)!r}: {err.strerror or err}") from None
    if not out.is_dir():
        raise PlannerError(f"the output folder {str(out)!r} is not a folder")
    return out


def with_principle(scenario: Scenario, principle: Principle | None) -> Scenario:
    """``scenario`` planned under ``principle`` (``--principle``), validated again; unchanged for None."""
    if principle is None or principle == scenario.principle:
        return scenario
    return parse_scenario({**scenario.to_json_dict(), "principle": principle})


def add_principle_option(p: argparse.ArgumentParser) -> None:
    """``--principle total|worst_off`` on a subcommand that plans scenarios."""
    p.add_argument("--principle", choices=PRINCIPLES, help=PRINCIPLE_HELP)


def final_measures(result: PlanResult) -> dict[str, Any]:
    """Both principles' measures of the final (level-2) path: ``J1_total``, ``J1_worst``, ``worst_obstacle``."""
    return principle_measures(result.J1_level2, result.terms_level2)


def measures_line(result: PlanResult) -> str:
    """``J1_total ... J1_worst ... (obstacle)`` of the final path, whatever the principle planned it."""
    m = final_measures(result)
    who = f"obstacle {m['worst_obstacle']}" if m["worst_obstacle"] is not None else "no obstacle is touched"
    return f"J1_total {m['J1_total']:.6g}   J1_worst {m['J1_worst']:.6g} ({who})"
