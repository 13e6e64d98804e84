"""The stage form of the problem: the numbers of one stage solve (:class:`StageData`), the objective of
each level, eqs. (12)-(15), and the J1 bound (16) as the row ``log(J1 / bound) <= 0``.

The stage SQP (:mod:`planner.solvers.stage_sqp`) and its IPOPT reference
(:mod:`planner.solvers.stage_reference`) read the problem from here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.formulation.layout import ConstraintLayout, ProblemKey
from planner.formulation.problem import WORST_OFF_TIE, objective_weights
from planner.formulation.transcription import Transcription
from planner.model.drivable import DrivableArea
from planner.model.vehicle import NU


@dataclass(frozen=True)
class StageData:
    """All numbers of one solve besides the start (the parameters of one stage problem).

    ``x0`` (5,) initial state of eq. (14); ``glob`` (3,) = (h [s], L [m], Delta T [s]);
    ``offsets`` (K,) footprint offsets [m]; ``static`` (S, 4) slot rows a, b, d, C;
    ``dynamic`` (NM + 1, S, 6) slot poses/velocities at the sample times; ``u_lower``/``u_upper``
    (2,) bounds of eq. (13) on (a [m/s^2], delta_s [rad]); ``lateral_limit`` [m/s^2] (inf: none);
    ``j1_scale`` = 1 / the objective's J1 scale (:func:`planner.formulation.transcription.objective_ref`),
    ``j2_scale``, ``accel_scale`` the objective scales of the transcription; ``regularisation`` the
    tie-breaking weight r; ``drivable`` the drivable-area block
    (:meth:`planner.model.drivable.DrivableArea.parameters` with ``key.n_segments`` slots; empty without one).
    """

    key: ProblemKey
    x0: np.ndarray
    glob: np.ndarray
    offsets: np.ndarray
    static: np.ndarray
    dynamic: np.ndarray
    u_lower: np.ndarray
    u_upper: np.ndarray
    lateral_limit: float
    j1_scale: float
    j2_scale: float
    accel_scale: float
    regularisation: float = 1e-4
    drivable: np.ndarray = field(default_factory=lambda: np.zeros(0))
    principle: str = "total"
    groups: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """(S,) the obstacle each slot belongs to (-1: empty); empty: slot i is obstacle i."""
    area: DrivableArea | None = field(default=None, compare=False, repr=False)
    """The drivable area itself (its polygons tell a road row's side: :mod:`planner.solvers.stage_road`)."""

    @staticmethod
    def from_transcription(tr: Transcription, regularisation: float = 1e-4) -> StageData:
        """From a transcription (its key, parameters, x0 and bounds)."""
        key = tr.key
        p = tr.params
        n = key.steps
        lbu = np.asarray(tr.lbw[-NU * n:], dtype=float).reshape(n, NU)
        ubu = np.asarray(tr.ubw[-NU * n:], dtype=float).reshape(n, NU)
        lateral = np.asarray(tr.ubg)[ConstraintLayout.of(key.n_nodes).lateral]
        lat = float(lateral[0]) if lateral.size else math.inf
        return StageData(
            key=key,
            x0=np.asarray(tr.x0, dtype=float).copy(),
            glob=np.array([p.dt, p.wheelbase, p.steering_lag], dtype=float),
            offsets=np.asarray(p.offsets, dtype=float).copy(),
            static=np.asarray(p.slots.static, dtype=float).copy(),
            dynamic=np.asarray(p.slots.dynamic, dtype=float).copy(),
            u_lower=lbu[0].copy(),
            u_upper=ubu[0].copy(),
            lateral_limit=lat,
            j1_scale=float(p.j1_scale),
            j2_scale=float(p.j2_scale),
            accel_scale=float(p.accel_scale),
            regularisation=regularisation,
            drivable=np.asarray(p.drivable, dtype=float).copy(),
            principle=tr.principle,
            groups=np.asarray(tr.slot_obstacle, dtype=np.int64).copy(),
            area=tr.drivable,
        )

    @property
    def dt(self) -> float:
        return float(self.glob[0])

    @property
    def slot_groups(self) -> np.ndarray:
        """(S,) the obstacle of each slot (-1: an empty slot)."""
        if self.groups.size:
            return self.groups
        return np.where(self.static[:, 3] != 0.0, np.arange(self.key.n_slots), -1)

    @property
    def n_groups(self) -> int:
        """The number of obstacles (at most the slots)."""
        g = self.slot_groups
        return int(g.max()) + 1 if g.size and g.max() >= 0 else 0

    @property
    def worst_off(self) -> bool:
        """Whether level 1 minimises the worst-off objective
        (:func:`planner.formulation.problem.principle_objective`)."""
        return self.principle == "worst_off"

    @property
    def log_floor(self) -> float:
        """The J1 [C^2 m^2/s^2 s] added inside the worst-off objective's logarithms, ``log(J1_i + floor)``:
        :data:`WORST_OFF_FLOOR` of the objective's J1 scale, so an untouched obstacle's row stays finite."""
        return WORST_OFF_FLOOR / self.j1_scale

    def weights(self) -> np.ndarray:
        """Quadrature weights [s] of the NM + 1 samples of eq. (12): ``h/M`` times the trapezoid rule."""
        nm = self.key.steps * self.key.substeps
        w = np.full(nm + 1, self.dt / self.key.substeps)
        w[[0, -1]] *= 0.5
        return w


WORST_OFF_FLOOR = 1e-6
"""The floor inside the worst-off level 1's logarithms, as a share of the objective's J1 scale."""


def worst_off_log(J1: float, terms: np.ndarray, data: StageData) -> tuple[float, float]:
    """``(log(J1_worst + fl), log(J1_total + fl))`` with ``fl`` = :attr:`StageData.log_floor`, both
    shifted by ``log s1`` so they are near 0 at the objective's J1 scale: the two parts of the
    worst-off objective ``(1 - rho) tau + rho log J1_total``
    (:func:`planner.formulation.problem.principle_objective`)."""
    fl, s1 = data.log_floor, data.j1_scale
    worst = float(np.max(terms, initial=0.0))
    return math.log(s1 * (worst + fl)), math.log(s1 * (J1 + fl))


def stage_objective(data: StageData, level: int, J1: float, U: np.ndarray, terms: np.ndarray | None = None) -> float:
    """The objective of ``level`` at controls ``U`` (N, 2) with J1 of eq. (12): level 1
    ``s1 J1 + r (s2 J2 + s_a J_a)``, level 2 ``s2 J2 + r s_a J_a`` (J2 of eq. (15), ``J_a = int a^2``).

    Under the worst-off principle level 1 is ``(1 - rho) log(s1 (J1_worst + fl)) + rho log(s1 (J1 + fl))
    + r (s2 J2 + s_a J_a)``, the logarithm of :func:`planner.formulation.problem.principle_objective`
    (``terms``: each obstacle's J1_i)."""
    h, r = data.dt, data.regularisation
    steer = h * float(np.sum(U[:, 1] ** 2))
    acc = h * float(np.sum(U[:, 0] ** 2))
    if level == 1:
        controls = r * (data.j2_scale * steer + data.accel_scale * acc)
        if data.worst_off:
            assert terms is not None
            tau, log_total = worst_off_log(J1, terms, data)
            return (1.0 - WORST_OFF_TIE) * tau + WORST_OFF_TIE * log_total + controls
        return data.j1_scale * J1 + controls
    return data.j2_scale * steer + r * data.accel_scale * acc


def control_weights(data: StageData, level: int) -> np.ndarray:
    """(2,) weights (a, delta_s) of ``sum_k h (w_a a_k^2 + w_s delta_k^2)`` in the objective of ``level``
    (:func:`planner.formulation.problem.objective_weights` times the scales and the step)."""
    _, w_steer, w_acc = objective_weights(level, data.regularisation)
    return np.array([w_acc * data.accel_scale * data.dt, w_steer * data.j2_scale * data.dt])


J1_LOG_FLOOR = 1e-20
"""J1 below this share of 1 / j1_scale (the objective's J1 scale) counts as this much in the log
row of eq. (16) (far above the pruned pairs' < 1e-30 a sample, so the log's slope is still the sum's own)."""


def j1_row(j1: float, bound: float, data: StageData) -> tuple[float, float]:
    """The J1 bound of eq. (16), ``J1 <= bound``, as the row ``log(J1 / bound) <= 0`` (the same set):
    its value and the factor ``1 / J1`` that turns J1's derivatives into the row's.

    J1 is a sum of exponential bumps (eq. (3)'s ``exp(-(e/d)^4)`` per sample): linearised as it is,
    it has no slope where J1 is tiny and a wall where it is not, so that a step chosen on the linear
    row can land orders of magnitude above the bound; its logarithm is the exponent's polynomial,
    which a linear model follows.  At ``J1 = bound`` the row and its slope are those of
    ``J1 / bound - 1``.  J1 is floored at :data:`J1_LOG_FLOOR` / ``j1_scale``."""
    j = max(j1, J1_LOG_FLOOR / data.j1_scale)
    return math.log(j / bound), 1.0 / j
