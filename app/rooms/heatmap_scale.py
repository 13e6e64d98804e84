"""The top of the heat-map's colour scale as a value someone sets: what a valid top is.

One rule for the Scene tab's own top, a room's shared top (its facilitator's Room tab and the
REST field ``heatmap_scale``) and the rooms' store: a positive, finite number of C·m/s (the unit
of eq. 6, a severity constant times a speed). No viser, no matplotlib: the rooms import it.
"""

from __future__ import annotations

import math

SCALE_UNITS = "C·m/s"


def check_scale_top(value: object, what: str = "heat-map scale top") -> float:
    """``value`` as a top [C·m/s]; ValueError naming ``what`` and what is wrong with it."""
    if isinstance(value, bool):
        raise ValueError(f"{what}: must be a number of {SCALE_UNITS}, not a boolean")
    if isinstance(value, str):
        text = value.strip()
        try:
            number = float(text)
        except ValueError:
            raise ValueError(f"{what}: {text[:40]!r} is not a number; give a positive number of {SCALE_UNITS}"
                             ) from None
    elif isinstance(value, (int, float)):
        try:
            number = float(value)
        except OverflowError:  # an integer of hundreds of digits
            raise ValueError(f"{what}: must be a finite number of {SCALE_UNITS}, not {str(value)[:20]}…") from None
    else:
        raise ValueError(f"{what}: must be a number of {SCALE_UNITS}, not {type(value).__name__}")
    if not math.isfinite(number):
        raise ValueError(f"{what}: must be a finite number of {SCALE_UNITS}, not {number}")
    if number <= 0:
        raise ValueError(f"{what}: must be above 0 {SCALE_UNITS} (a top of {number:g} colours nothing)")
    return number
