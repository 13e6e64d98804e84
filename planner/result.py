"""The plan result: plain numpy arrays and numbers, serialisable to JSON (``to_dict``).

Results are immutable once built: the dataclasses are frozen and their arrays read-only, so a
service can hand one result to every caller (and keep it as a warm start) without copies.
"""

from __future__ import annotations

import json
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

Status = Literal["optimal", "acceptable", "best_effort", "failed"]
STATUS_ORDER: dict[str, int] = {"optimal": 0, "acceptable": 1, "best_effort": 2, "failed": 3}


def _list(a: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=float).reshape(-1)]


def _frozen(a: np.ndarray) -> np.ndarray:
    """A read-only float copy of ``a``."""
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class Trajectory:
    """States at the N + 1 nodes and the piecewise-constant controls of the N intervals.

    ``t`` [s], ``x``, ``y`` [m] (rear-axle midpoint), ``heading`` [rad], ``speed`` [m/s],
    ``steering`` [rad]; ``accel`` [m/s^2] and ``steering_cmd`` [rad] per interval.
    """

    t: np.ndarray
    states: np.ndarray  # (N + 1, 5)
    controls: np.ndarray  # (N, 2)

    def __post_init__(self) -> None:
        for name in ("t", "states", "controls"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    def to_dict(self) -> dict[str, list[float]]:
        s, u = self.states, self.controls
        return {
            "t": _list(self.t),
            "x": _list(s[:, 0]),
            "y": _list(s[:, 1]),
            "heading": _list(s[:, 2]),
            "speed": _list(s[:, 3]),
            "steering": _list(s[:, 4]),
            "accel": _list(u[:, 0]),
            "steering_cmd": _list(u[:, 1]),
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Trajectory:
        states = np.column_stack([d[k] for k in ("x", "y", "heading", "speed", "steering")])
        controls = np.column_stack([d[k] for k in ("accel", "steering_cmd")])
        return Trajectory(np.asarray(d["t"], dtype=float), states.astype(float), controls.astype(float))


@dataclass(frozen=True)
class WarmStart:
    """A local solution in the solver's own terms, to warm-start the next plan of a nearby scenario.

    ``key`` identifies the solver and the compiled problem it belongs to (the point is only
    meaningful there); ``data`` is the solver's own immutable primal-dual point
    (:class:`planner.solvers.node_solve.NodePoint` or the stage solver's ``StageWarm``).  Not serialised.
    """

    key: Hashable
    data: Any


@dataclass(frozen=True)
class Candidate:
    """One start of the level-1 global search and where the local solver took it."""

    seed: str
    J1: float
    status: Status
    iterations: int
    message: str
    trajectory: Trajectory
    warm: WarmStart | None = field(default=None, repr=False, compare=False)
    classes: frozenset[str] = field(default=frozenset(), repr=False, compare=False)
    """The global stage's manoeuvre classes this start stood for (its own, or, for a restart of an
    earlier minimum, those of every start that ended there): a re-plan refines only new ones."""
    screened: bool = field(default=False, repr=False, compare=False)
    """Stopped after its screen, not refined (it was not among the best screened starts): a
    re-plan resumes it only where the change brought its J1 below the re-plan's best minimum."""
    score: float | None = field(default=None, repr=False, compare=False)
    """The principle's level-1 objective where the principle is not ``total`` (None: it is J1)."""
    carried: bool = field(default=False, repr=False, compare=False)
    """A follow step's previous minimum, carried along and not solved in this scene: a re-plan
    solves it again before it counts as a minimum (:func:`planner.runtime.replan.warm_starts`)."""

    @property
    def objective(self) -> float:
        """What level 1 minimised: J1 under the total principle, else :attr:`score`."""
        return self.J1 if self.score is None else self.score

    def to_dict(self, with_trajectory: bool = True) -> dict[str, Any]:
        d: dict[str, Any] = {
            "seed": self.seed,
            "J1": float(self.J1),
            "status": self.status,
            "iterations": int(self.iterations),
            "message": self.message,
        }
        if with_trajectory:
            d["trajectory"] = self.trajectory.to_dict()
        return d


@dataclass(frozen=True)
class SeverityProfile:
    """cs_i(t) of eq. (6) along the final plan (not squared), per obstacle id, and their sum."""

    t: np.ndarray
    by_obstacle: dict[str, np.ndarray]

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _frozen(self.t))
        object.__setattr__(self, "by_obstacle", {k: _frozen(v) for k, v in self.by_obstacle.items()})

    @property
    def total(self) -> np.ndarray:
        if not self.by_obstacle:
            return np.zeros_like(self.t)
        return np.asarray(np.sum(np.vstack(list(self.by_obstacle.values())), axis=0), dtype=float)

    def peak(self) -> dict[str, float]:
        return {k: float(np.max(v)) if v.size else 0.0 for k, v in self.by_obstacle.items()}

    def integral_sq(self) -> dict[str, float]:
        """Integral of cs_i^2 over time per obstacle (its share of J1, trapezoid on ``t``)."""
        return {k: float(np.trapezoid(v * v, self.t)) for k, v in self.by_obstacle.items()}

    def to_dict(self) -> dict[str, Any]:
        return {
            "t": _list(self.t),
            "total": _list(self.total),
            "by_obstacle": {k: _list(v) for k, v in self.by_obstacle.items()},
        }


def principle_measures(j1_total: float, terms: dict[str, float]) -> dict[str, Any]:
    """Both principles' measures of a path, whatever the principle planned it: ``J1_total`` (eq. 12),
    ``J1_worst`` (the largest single obstacle's term) and ``worst_obstacle`` (its id; None when no
    obstacle is touched), and each obstacle's term ``J1_by_obstacle``."""
    worst_id = max(terms, key=lambda k: terms[k]) if terms else None
    worst = float(terms[worst_id]) if worst_id is not None else 0.0
    return {"J1_total": float(j1_total), "J1_worst": worst, "worst_obstacle": worst_id if worst > 0.0 else None,
            "J1_by_obstacle": {k: float(v) for k, v in terms.items()}}


@dataclass(frozen=True)
class PlanResult:
    """What :func:`planner.plan` returns."""

    status: Status
    message: str
    J1_level1: float
    level1: Trajectory
    J1_level2: float
    J2_level2: float
    level2: Trajectory
    severity: SeverityProfile
    candidates: list[Candidate]
    timing: dict[str, float]
    info: dict[str, Any] = field(default_factory=dict)
    warm_level2: WarmStart | None = field(default=None, repr=False, compare=False)
    """Level 2's primal-dual point, to warm-start the level 2 of the next re-plan."""
    principle: str = "total"
    """Whose harm counts (``Scenario.principle``): what level 1 minimised."""
    terms_level1: dict[str, float] = field(default_factory=dict)
    """Each planned obstacle's term ``J1_i`` of eq. (12) on the planner's quadrature, level-1 path."""
    terms_level2: dict[str, float] = field(default_factory=dict)
    """The same for the level-2 path."""

    @property
    def trajectory(self) -> Trajectory:
        """The final plan (level 2)."""
        return self.level2

    def top_contributors(self, n: int = 5) -> list[tuple[str, float, float]]:
        """(id, peak cs, share of J1) for the obstacles with the largest share, largest first."""
        shares = self.severity.integral_sq()
        total = sum(shares.values()) or 1.0
        peaks = self.severity.peak()
        ranked = sorted(shares, key=lambda k: shares[k], reverse=True)
        return [(k, peaks[k], shares[k] / total) for k in ranked[:n] if shares[k] > 0]

    def to_dict(self, with_candidate_trajectories: bool = True) -> dict[str, Any]:
        return {
            "status": self.status,
            "message": self.message,
            "principle": self.principle,
            "level1": {"J1": float(self.J1_level1), **principle_measures(self.J1_level1, self.terms_level1),
                       "trajectory": self.level1.to_dict()},
            "level2": {
                "J1": float(self.J1_level2),
                **principle_measures(self.J1_level2, self.terms_level2),
                "J2": float(self.J2_level2),
                "trajectory": self.level2.to_dict(),
            },
            "severity": self.severity.to_dict(),
            "candidates": [c.to_dict(with_candidate_trajectories) for c in self.candidates],
            "timing": {k: float(v) for k, v in self.timing.items()},
            "info": json.loads(json.dumps(self.info)),  # a copy: the caller may change it
        }
