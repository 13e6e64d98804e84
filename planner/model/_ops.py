"""The few elementary functions the model formulas need, for numpy arrays and for CasADi symbols.

Every formula in :mod:`planner.model.severity` and :mod:`planner.model.vehicle` is written once against an
``Ops`` namespace, so the same code builds the CasADi expression used inside the optimal control
problem and evaluates numpy arrays for heat-maps, reports and checks (one source of truth).
Python's arithmetic operators already work on both; only named functions differ.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np


@dataclass(frozen=True)
class Ops:
    """Elementary functions of one backend."""

    name: str
    exp: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    fabs: Callable[[Any], Any]
    fmax: Callable[[Any, Any], Any]
    fmin: Callable[[Any, Any], Any]
    cos: Callable[[Any], Any]
    sin: Callable[[Any], Any]
    tan: Callable[[Any], Any]


NUMPY = Ops("numpy", np.exp, np.sqrt, np.abs, np.maximum, np.minimum, np.cos, np.sin, np.tan)
CASADI = Ops("casadi", ca.exp, ca.sqrt, ca.fabs, ca.fmax, ca.fmin, ca.cos, ca.sin, ca.tan)

_SYMBOLIC = (ca.SX, ca.MX, ca.DM)


def ops_for(*args: Any) -> Ops:
    """CASADI if any argument is a CasADi object, else NUMPY."""
    return CASADI if any(isinstance(a, _SYMBOLIC) for a in args) else NUMPY
