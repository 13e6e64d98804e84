"""What the ``csplan`` subcommands share: argument types that name a bad value before any work,
and the output folder made (or refused) before a plan runs."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from planner.errors import PlannerError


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
