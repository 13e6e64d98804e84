"""Manoeuvre classes of paths: which side the ego passes each obstacle it comes near, and braking.

J1 of eq. (12) is non-convex; its local minima are, roughly, one per *manoeuvre class*: for every
obstacle the path comes near, the side the ego passes it on, plus whether it brakes.  This module
gives that class one definition, used by the global stage (:mod:`planner.search.global_stage`, many paths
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
  (:func:`planner.formulation.evaluate.relevant_obstacles`), unless a list is given.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from planner import native as _kernel
from planner.formulation.evaluate import footprint_of, obstacle_samples, relevant_obstacles
from planner.model.scenario import Obstacle, Scenario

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
        rows = np.ascontiguousarray(np.concatenate([self.sides, self.braking[:, None].astype(np.int8)], axis=1))
        # each row as one opaque value: a 1-d unique (np.unique's axis=0 is many times slower)
        flat = rows.view(np.dtype((np.void, rows.shape[1]))).reshape(-1)
        _, inverse = np.unique(flat, return_inverse=True)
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
    return np.asarray(np.maximum(np.hypot(u / a, w / b) - 1.0, 0.0) * min(a, b))


def obstacle_poses(obstacle: Obstacle, t: np.ndarray) -> np.ndarray:
    """(S, 4) x, y, cos and sin of the heading of ``obstacle`` at the sample times ``t`` (S,)."""
    return np.ascontiguousarray(obstacle_samples(obstacle, t)[:, :4])


def class_codes(
    scenario: Scenario,
    t: np.ndarray,
    states: np.ndarray,
    obstacles: Sequence[Obstacle] | None = None,
    near_clearance: float = NEAR_CLEARANCE,
    brake_fraction: float = BRAKE_FRACTION,
    *,
    poses: Sequence[np.ndarray] | None = None,
    kernel: str = "auto",
    kernel_cache: str | None = None,
) -> ClassCodes:
    """Manoeuvre classes of many paths at once (the definition in the module docstring).

    ``t``: (S,) sample times [s]; ``states``: (P, S, 5) ego states (x, y, heading, speed,
    steering) of P paths at those times (or (S, 5) for one path).  ``obstacles``: the obstacles
    to consider, default :func:`planner.formulation.evaluate.relevant_obstacles`; they are reported in
    scenario order.  ``poses``: optionally each obstacle's :func:`obstacle_poses` at ``t`` (in the
    order of ``obstacles``; a caller classifying many batches keeps them).  Cost: O(P S n) for n
    obstacles.  ``kernel``: "auto" runs the closest approaches and sides as compiled C
    (:func:`sides_kernel`, when a C compiler works; the same operations in double precision, the
    same codes), "numpy" or "sx" in numpy (:func:`_sides_numpy`); ``kernel_cache``: the cache root
    of :func:`planner.native.cache_dir`.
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
    perm = sorted(range(len(obstacles)), key=lambda i: order.get(obstacles[i].id, len(order)))
    obs = [obstacles[i] for i in perm]
    pose = [obstacle_poses(o, t) for o in obs] if poses is None else [poses[i] for i in perm]
    n_paths = xs.shape[0]
    ch, sh = np.cos(xs[..., 2]), np.sin(xs[..., 2])
    cx = xs[..., 0] + 0.5 * ego.wheelbase * ch  # body centre (P, S)
    cy = xs[..., 1] + 0.5 * ego.wheelbase * sh
    near = ego.width / 2.0 + near_clearance
    lib = sides_kernel(kernel_cache) if kernel == "auto" and obs and n_paths else None
    if lib is not None:
        sides = _sides_c(lib, (cx, cy, ch, sh), obs, pose, near, 0.5 * ego.length)
    else:
        sides = _sides_numpy((cx, cy, ch, sh), obs, pose, near, 0.5 * ego.length)
    drop = brake_fraction * min(ego.speed, max(-ego.accel_limits[0], 0.0) * float(t[-1] - t[0]))
    braking = (np.min(xs[..., 3], axis=1) < ego.speed - drop) if drop > 0.0 else np.zeros(n_paths, dtype=bool)
    return ClassCodes(tuple(o.id for o in obs), sides, braking)


Body = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""The ego's body centre x, y and the cosine and sine of its heading, (P, S) each."""


def _sides_numpy(body: Body, obs: Sequence[Obstacle], poses: Sequence[np.ndarray], near: float,
                 half_length: float) -> np.ndarray:
    """(P, n) side codes of the paths ``body`` for the obstacles ``obs`` at their ``poses`` (S, 4)."""
    cx, cy, ch, sh = body
    n_paths = cx.shape[0]
    sides = np.zeros((n_paths, len(obs)), dtype=np.int8)
    rows = np.arange(n_paths)
    for i, (o, s) in enumerate(zip(obs, poses, strict=True)):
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
        reach = half_length + a * np.abs(rel) + b * np.sqrt(np.maximum(1.0 - rel * rel, 0.0))
        close = (gap[rows, j] <= near) & (np.abs(along) <= reach)
        sides[:, i] = np.where(close, np.where(cross > 0.0, RIGHT, LEFT), NOT_NEAR)
    return sides


# The loop of _sides_numpy in C: the same double-precision operations in the same order (no fused
# multiply-adds), hypot and sqrt of the C library as numpy's, the first closest sample on ties.
_SIDES_SOURCE = f"#define SIDE_LEFT {LEFT}\n#define SIDE_RIGHT {RIGHT}\n#define NOT_NEAR {NOT_NEAR}\n" + r"""
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

/* gap of (u, w) in the obstacle's frame to its outline (_gap_to_outline), and the score argmin'd */
static double gap_of(int rect, double u, double w, double a, double b, double m) {
  if (rect) {
    double du = fabs(u) - a, dw = fabs(w) - b;
    du = du > 0.0 ? du : 0.0;
    dw = dw > 0.0 ? dw : 0.0;
    return hypot(du, dw);
  }
  double r = hypot(u / a, w / b) - 1.0;
  return (r > 0.0 ? r : 0.0) * m;
}

void mc_sides(int64_t n_p, int64_t n_s, int64_t n_o, const double *cx, const double *cy, const double *ch,
              const double *sh, const double *pose, const int8_t *rect, const double *ab, double near,
              double half_length, int8_t *out) {
  double *d2 = malloc(sizeof(double) * (size_t)(n_s > 0 ? n_s : 1));
  for (int64_t i = 0; i < n_o; ++i) {
    const double a = ab[2 * i], b = ab[2 * i + 1], m = a < b ? a : b, big = a < b ? b : a;
    const double *q = pose + 4 * n_s * i;
    /* the gap is at least |d| - R (rectangle: R its half-diagonal) or (|d| / big - 1) m (ellipse)
       for a centre distance |d|: every gap exceeds `near` beyond `far`, and a sample whose bound
       of the score exceeds the best score so far is not the closest approach (1e-9 of rounding room) */
    const double diag = hypot(a, b);
    const double far = (rect[i] ? diag + near : big * (1.0 + near / m)) * (1.0 + 1e-9) + 1e-9;
    for (int64_t p = 0; p < n_p; ++p) {
      const double *px = cx + n_s * p, *py = cy + n_s * p;
      int64_t s0 = 0;
      for (int64_t s = 0; s < n_s; ++s) {
        const double dx = px[s] - q[4 * s], dy = py[s] - q[4 * s + 1];
        d2[s] = dx * dx + dy * dy;
        if (d2[s] < d2[s0]) s0 = s;
      }
      if (n_s == 0 || d2[s0] > far * far) {
        out[n_o * p + i] = NOT_NEAR;
        continue;
      }
      int64_t j = -1;
      double best = 0.0, gap_j = 0.0;
      for (int64_t k = -1; k < n_s; ++k) {  /* the nearest sample first, then the others */
        const int64_t s = k < 0 ? s0 : k;
        if (k == s0) continue;
        if (j >= 0) {
          const double d = sqrt(d2[s]);
          double lb = rect[i] ? d - diag : (d / big - 1.0) * m;
          lb = (lb > 0.0 ? lb : 0.0) + 1e-3 * d;
          if (lb * (1.0 - 1e-9) - 1e-12 > best) continue;
        }
        const double dx = px[s] - q[4 * s], dy = py[s] - q[4 * s + 1];
        const double u = dx * q[4 * s + 2] + dy * q[4 * s + 3];
        const double w = -dx * q[4 * s + 3] + dy * q[4 * s + 2];
        const double gap = gap_of(rect[i], u, w, a, b, m);
        const double score = gap + 1e-3 * hypot(dx, dy);
        if (j < 0 || score < best || (score == best && s < j)) {  /* numpy's argmin: the first minimum */
          best = score;
          j = s;
          gap_j = gap;
        }
      }
      const double c = ch[n_s * p + j], sn = sh[n_s * p + j];
      const double dx = px[j] - q[4 * j], dy = py[j] - q[4 * j + 1];
      const double along = c * (-dx) + sn * (-dy);
      const double cross = c * (-dy) - sn * (-dx);
      const double rel = q[4 * j + 2] * c + q[4 * j + 3] * sn;
      const double r2 = 1.0 - rel * rel;
      const double reach = half_length + a * fabs(rel) + b * sqrt(r2 > 0.0 ? r2 : 0.0);
      const int close = gap_j <= near && fabs(along) <= reach;
      out[n_o * p + i] = close ? (cross > 0.0 ? SIDE_RIGHT : SIDE_LEFT) : NOT_NEAR;
    }
  }
  free(d2);
}
"""

def sides_kernel(root: str | Path | None = None) -> Any:
    """The compiled side loop of :func:`class_codes` (a ctypes function), or ``None`` (use numpy),
    by :func:`planner.native.c_function`."""
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    return _kernel.c_function(_SIDES_SOURCE, "mc_sides", [i64, i64, i64, *([ptr] * 7), ctypes.c_double,
                                                          ctypes.c_double, ptr], "the manoeuvre-class kernel", root)


def _sides_c(fn: Any, body: Body, obs: Sequence[Obstacle], poses: Sequence[np.ndarray], near: float,
             half_length: float) -> np.ndarray:
    """:func:`_sides_numpy` by the compiled loop ``fn`` (:func:`sides_kernel`)."""
    cx, cy, ch, sh = (np.ascontiguousarray(a, dtype=np.float64) for a in body)
    n_paths, n_s = cx.shape
    pose = np.ascontiguousarray(np.stack(poses), dtype=np.float64)  # (n, S, 4)
    rect = np.array([o.shape == "rectangle" for o in obs], dtype=np.int8)
    ab = np.array([o.semi_axes for o in obs], dtype=np.float64)
    out = np.empty((n_paths, len(obs)), dtype=np.int8)
    arrays = (cx, cy, ch, sh, pose, rect, ab)
    fn(n_paths, n_s, len(obs), *(a.ctypes.data for a in arrays), float(near), float(half_length), out.ctypes.data)
    return out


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
