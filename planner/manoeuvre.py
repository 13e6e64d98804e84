"""Manoeuvre classes of paths: which side the ego passes each obstacle it comes near, and braking.

J1 of eq. (12) is non-convex; its local minima are, roughly, one per *manoeuvre class*: for every
obstacle the path comes near, the side the ego passes it on, plus whether it brakes.  This module
gives that class one definition, used by the global stage (:mod:`planner.global_stage`, many paths
at once through :func:`class_codes`) and by anyone who labels a single path (:func:`classify`).

Definition (all geometry in the world frame, metres):

* The ego is represented by its body centre, ``wheelbase / 2`` ahead of the rear axle along the
  heading (the middle of the ``discs`` footprint), at the sample times ``t``.
* Its gap to an obstacle at time t is the distance from that point to the obstacle's outline
  (rectangle, ellipse or circle of its full ``length x width`` at its pose at time t; 0 inside).
* The *closest approach* is the sample with the smallest gap (ties inside the obstacle broken by
  the distance to its centre).  The ego *passes* the obstacle when there the gap is at most
  ``ego.width / 2 + near_clearance`` (a body clearance of about ``near_clearance``) and the two
  are alongside: the obstacle is neither wholly ahead of nor wholly behind the ego's body along its
  direction of travel (an obstacle still ahead when the horizon ends has not been passed yet).
* The side is taken at the closest approach, relative to the ego's direction of travel (its
  heading; the model does not reverse): the obstacle's centre on the ego's right means the ego
  passes *left of* it, and vice versa.  For a moving obstacle this is the side in space-time:
  passing in front of a crossing pedestrian and passing behind it are different classes.
* ``braking``: the speed falls below ``v0 - brake_fraction * min(v0, |a_min| T)`` at some sample,
  i.e. by more than half of what full braking over the horizon could take off.
* Obstacles considered: those that can contribute to J1 within the horizon
  (:func:`planner.evaluate.relevant_obstacles`), unless a list is given.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from planner.evaluate import footprint_of, obstacle_samples, relevant_obstacles
from planner.scenario import Obstacle, Scenario

Side = Literal["left", "right"]
NEAR_CLEARANCE = 2.0  # [m] body clearance below which an obstacle alongside counts as passed
BRAKE_FRACTION = 0.5  # of the largest speed reduction the horizon allows
LEFT, RIGHT, NOT_NEAR = 1, -1, 0  # codes of ClassCodes.sides


@dataclass(frozen=True, eq=False)
class Manoeuvre:
    """The manoeuvre class of one path.

    ``sides``: obstacle id -> the side the ego passes it on ("left": the ego is left of it);
    ``braking``: the ego brakes substantially; ``label``: human-readable, e.g.
    ``"left of static_car_3, right of bus, braking"`` (obstacles in scenario order), or
    ``"straight"`` when no obstacle is passed.  Two classes are equal when their sides and
    braking are equal (the label follows from them).
    """

    label: str
    sides: dict[str, Side]
    braking: bool

    def _key(self) -> tuple[frozenset[tuple[str, Side]], bool]:
        return frozenset(self.sides.items()), self.braking

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Manoeuvre):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


@dataclass(frozen=True)
class ClassCodes:
    """Manoeuvre classes of P paths in array form (the result of :func:`class_codes`).

    ``obstacle_ids``: (n,) ids in scenario order; ``sides``: (P, n) int8 with :data:`LEFT` (+1),
    :data:`RIGHT` (-1) or :data:`NOT_NEAR` (0); ``braking``: (P,) bool.
    """

    obstacle_ids: tuple[str, ...]
    sides: np.ndarray
    braking: np.ndarray

    def __len__(self) -> int:
        return int(self.braking.shape[0])

    def keys(self) -> np.ndarray:
        """(P,) int64 class index: equal for paths of the same class, numbered 0, 1, ... ."""
        rows = np.concatenate([self.sides, self.braking[:, None].astype(np.int8)], axis=1)
        _, inverse = np.unique(rows, axis=0, return_inverse=True)
        return np.asarray(inverse, dtype=np.int64).reshape(-1)

    def manoeuvre(self, p: int) -> Manoeuvre:
        """The :class:`Manoeuvre` of path ``p``."""
        sides: dict[str, Side] = {}
        parts = []
        for oid, code in zip(self.obstacle_ids, self.sides[p], strict=True):
            if code == NOT_NEAR:
                continue
            side: Side = "left" if code == LEFT else "right"
            sides[oid] = side
            parts.append(f"{side} of {oid}")
        braking = bool(self.braking[p])
        if not parts:
            parts.append("straight")
        if braking:
            parts.append("braking")
        return Manoeuvre(", ".join(parts), sides, braking)


def _gap_to_outline(obstacle: Obstacle, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Distance [m] from points (u, w) in the obstacle's frame (eq. 5) to its outline, 0 inside.

    Exact for rectangles and circles; for ellipses the scaled radial distance
    ``(|(u/a, w/b)| - 1) * min(a, b)``, a lower bound of the true distance.
    """
    a, b = obstacle.semi_axes
    if obstacle.shape == "rectangle":
        return np.asarray(np.hypot(np.maximum(np.abs(u) - a, 0.0), np.maximum(np.abs(w) - b, 0.0)))
    return np.maximum(np.hypot(u / a, w / b) - 1.0, 0.0) * min(a, b)


def class_codes(
    scenario: Scenario,
    t: np.ndarray,
    states: np.ndarray,
    obstacles: Sequence[Obstacle] | None = None,
    near_clearance: float = NEAR_CLEARANCE,
    brake_fraction: float = BRAKE_FRACTION,
) -> ClassCodes:
    """Manoeuvre classes of many paths at once (the definition in the module docstring).

    ``t``: (S,) sample times [s]; ``states``: (P, S, 5) ego states (x, y, heading, speed,
    steering) of P paths at those times (or (S, 5) for one path).  ``obstacles``: the obstacles
    to consider, default :func:`planner.evaluate.relevant_obstacles`; they are reported in
    scenario order.  Cost: O(P S n) for n obstacles.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    xs = np.asarray(states, dtype=float)
    if xs.ndim == 2:
        xs = xs[None]
    if xs.ndim != 3 or xs.shape[1] != t.shape[0] or xs.shape[2] < 4:
        raise ValueError(f"states must be (P, {t.shape[0]}, 5) for {t.shape[0]} times; got {xs.shape}")
    ego = scenario.ego
    if obstacles is None:
        obstacles = relevant_obstacles(scenario, footprint_of(ego))
    order = {o.id: i for i, o in enumerate(scenario.obstacles)}
    obs = sorted(obstacles, key=lambda o: order.get(o.id, len(order)))
    n_paths = xs.shape[0]
    ch, sh = np.cos(xs[..., 2]), np.sin(xs[..., 2])
    cx = xs[..., 0] + 0.5 * ego.wheelbase * ch  # body centre (P, S)
    cy = xs[..., 1] + 0.5 * ego.wheelbase * sh
    near = ego.width / 2.0 + near_clearance
    sides = np.zeros((n_paths, len(obs)), dtype=np.int8)
    rows = np.arange(n_paths)
    for i, o in enumerate(obs):
        s = obstacle_samples(o, t)  # (S, 6)
        dx, dy = cx - s[:, 0], cy - s[:, 1]
        u = dx * s[:, 2] + dy * s[:, 3]
        w = -dx * s[:, 3] + dy * s[:, 2]
        gap = _gap_to_outline(o, u, w)
        j = np.argmin(gap + 1e-3 * np.hypot(dx, dy), axis=1)  # closest approach per path
        # obstacle centre relative to the ego: along its direction of travel, and across (> 0: on its left)
        along = ch[rows, j] * (-dx[rows, j]) + sh[rows, j] * (-dy[rows, j])
        cross = ch[rows, j] * (-dy[rows, j]) - sh[rows, j] * (-dx[rows, j])
        a, b = o.semi_axes
        rel = s[j, 2] * ch[rows, j] + s[j, 3] * sh[rows, j]  # cos of the heading difference
        reach = 0.5 * ego.length + a * np.abs(rel) + b * np.sqrt(np.maximum(1.0 - rel * rel, 0.0))
        close = (gap[rows, j] <= near) & (np.abs(along) <= reach)
        sides[:, i] = np.where(close, np.where(cross > 0.0, RIGHT, LEFT), NOT_NEAR)
    drop = brake_fraction * min(ego.speed, max(-ego.accel_limits[0], 0.0) * float(t[-1] - t[0]))
    braking = (np.min(xs[..., 3], axis=1) < ego.speed - drop) if drop > 0.0 else np.zeros(n_paths, dtype=bool)
    return ClassCodes(tuple(o.id for o in obs), sides, braking)


def classify(
    scenario: Scenario,
    t: np.ndarray,
    states: np.ndarray,
    obstacles: Sequence[Obstacle] | None = None,
    near_clearance: float = NEAR_CLEARANCE,
    brake_fraction: float = BRAKE_FRACTION,
) -> Manoeuvre:
    """The :class:`Manoeuvre` of one path: ``states`` (S, 5) at times ``t`` (S,) [s].

    The same definition as :func:`class_codes` (it is that function on one path).
    """
    xs = np.asarray(states, dtype=float)
    if xs.ndim != 2:
        raise ValueError(f"states must be (S, 5) for one path; got {xs.shape}")
    return class_codes(scenario, t, xs[None], obstacles, near_clearance, brake_fraction).manoeuvre(0)
