"""The structure of a compiled problem: its key, the obstacle slots, the row layouts of both
transcriptions and the containers of the numbers a solve takes.

Both local solvers and the transcription read these from here, so a row or a slot means the same
in the node grid (IPOPT, :mod:`planner.solvers.node_grid`) and in the stage SQP
(:mod:`planner.solvers.stage_sqp`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.model.vehicle import NX

SLOT_STATIC = 4
"""Numbers per obstacle slot that do not change along the horizon: a, b, d, C."""
SLOT_DYNAMIC = 6
"""Numbers per obstacle slot and sample: xc, yc, cos(heading), sin(heading), vx, vy."""


@dataclass(frozen=True)
class ProblemKey:
    """What fixes the structure of a compiled problem (everything else is a parameter)."""

    steps: int
    substeps: int
    n_ellipse: int
    n_rect: int
    n_points: int
    n_segments: int = 0
    """Boundary-segment slots of the drivable area (0: no drivable area, the paper's problem)."""
    n_discs: int = 0
    """Body discs of the drivable-area constraint (0 without one)."""

    @property
    def n_slots(self) -> int:
        return self.n_ellipse + self.n_rect

    @property
    def n_drivable(self) -> int:
        """Drivable-area rows per node."""
        return self.n_discs if self.n_segments else 0

    @property
    def n_nodes(self) -> int:
        return self.steps * self.substeps + 1


@dataclass(frozen=True)
class ConstraintLayout:
    """Where each kind of row sits in the constraint vector g of the node grid
    (:class:`planner.solvers.node_grid.CompiledProblem`)."""

    continuity: slice  # x_{j+1} - RK4(x_j, u), NX rows per sub-step
    lateral: slice  # lateral acceleration at nodes 1..NM (path constraint)
    j1: int  # g1 * J1, the row of eq. (16)
    drivable: slice  # the road as a limit at nodes 1..NM, node-major: one row per body disc

    @staticmethod
    def of(n_nodes: int, n_drivable: int = 0) -> ConstraintLayout:
        """The layout of ``n_nodes`` nodes with ``n_drivable`` drivable-area rows per node 1..NM."""
        nm = n_nodes - 1
        lat = NX * nm + nm
        end = lat + n_drivable * nm
        return ConstraintLayout(slice(0, NX * nm), slice(NX * nm, lat), end, slice(lat, end))

    @staticmethod
    def for_key(key: ProblemKey) -> ConstraintLayout:
        return ConstraintLayout.of(key.n_nodes, key.n_drivable)


@dataclass(frozen=True)
class StageRows:
    """Where each kind of path row sits in the stage problem's row vector (and in its multipliers,
    :class:`planner.solvers.stage_sqp.StageWarm`): [lateral NM; speed N; road K NM; terms S; J1 1].

    ``lateral``: the lateral acceleration at the M sub-step ends of every stage; ``speed``:
    ``v_k >= 0`` at the nodes 1..N; ``road``: the drivable area at the samples 1..NM, sample-major,
    one row per body disc (empty without a drivable area); ``terms``: one row per obstacle (at most
    one per slot) under the worst-off principle, its epigraph row ``log J1_i <= tau`` at level 1 and
    its bound ``J1_i <= bound_worst`` at level 2 (unused under ``total``); ``j1``: the bound (16),
    the last row.
    """

    lateral: slice
    speed: slice
    road: slice
    terms: slice
    j1: int

    @property
    def size(self) -> int:
        return self.j1 + 1

    @staticmethod
    def of(key: ProblemKey) -> StageRows:
        n, nm = key.steps, key.steps * key.substeps
        road_end = nm + n + key.n_drivable * nm
        terms_end = road_end + key.n_slots
        return StageRows(slice(0, nm), slice(nm, nm + n), slice(nm + n, road_end), slice(road_end, terms_end),
                         terms_end)


def join_decision(states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """The node grid's decision vector ``w = [vec(X) (node-major); vec(U) (stage-major)]``."""
    return np.concatenate([np.asarray(states).reshape(-1), np.asarray(controls).reshape(-1)])


@dataclass
class SlotData:
    """Numeric obstacle data for the slots of one problem.

    ``static``: (n_slots, 4) rows a, b, d, C.  ``dynamic``: (NM + 1, n_slots, 6) sampled
    xc, yc, cos(heading), sin(heading), vx, vy at the node times.
    """

    static: np.ndarray
    dynamic: np.ndarray


@dataclass
class ProblemParams:
    """All numbers a solve needs besides the initial guess."""

    dt: float
    wheelbase: float
    steering_lag: float
    j1_scale: float
    j2_scale: float
    accel_scale: float
    offsets: np.ndarray  # (K,)
    slots: SlotData
    drivable: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """The drivable-area block (:meth:`planner.model.drivable.DrivableArea.parameters`), empty without one."""
