"""The pattern search around the best profiles of the global stage (:func:`polish`).

J1 (and the worst-off score) is continuous in the controls, and the beam's discrete levels (a
handful of accelerations and steering commands) leave a little on the table: a few rounds of
pattern search around the best profile of each of the best classes take it, so that the classes
compete with their best profiles rather than with where the grid's levels happen to fall.
"""

from __future__ import annotations

import numpy as np

from planner.model.scenario import Scenario
from planner.model.vehicle import NU
from planner.options import GlobalStageOptions
from planner.search._context import Scored, StageContext, evaluate_scored
from planner.search._controls import feasible_controls


def _variants(scenario: Scenario, u: np.ndarray, rng: np.random.Generator, count: int) -> np.ndarray:
    """(K, count + 12, N, 2) neighbours of each of the controls ``u`` (K, N, 2) for the pattern search.

    Its acceleration held at 8 levels across [a_min, a_max] (the steering kept), its steering
    scaled by 0.85 and 1.15 and shifted one interval earlier and later, and ``count`` random smooth
    perturbations (steering through 7 knots, 15 % of its range, and the acceleration by 15 %).
    """
    ego = scenario.ego
    n_k, n = u.shape[:2]
    lo_a, hi_a = ego.accel_limits
    lo_s, hi_s = ego.steering_limits
    out = np.empty((n_k, 12 + count, n, NU))
    out[:, :8, :, 0] = np.linspace(lo_a, hi_a, 8)[None, :, None]
    out[:, :8, :, 1] = u[:, None, :, 1]
    out[:, 8:12, :, 0] = u[:, None, :, 0]
    out[:, 8, :, 1] = u[..., 1] * 0.85
    out[:, 9, :, 1] = u[..., 1] * 1.15
    out[:, 10, :, 1] = np.concatenate([u[:, 1:, 1], u[:, -1:, 1]], axis=1)
    out[:, 11, :, 1] = np.concatenate([u[:, :1, 1], u[:, :-1, 1]], axis=1)
    t = (np.arange(n) + 0.5) / n
    knots = np.linspace(0.0, 1.0, 7)
    # the random draws in a fixed order (profile by profile), then applied at once
    dk = np.empty((n_k, count, knots.size))
    da = np.empty((n_k, count))
    for k in range(n_k):
        for c in range(count):
            dk[k, c] = rng.normal(0.0, 0.15 * (hi_s - lo_s), size=knots.size)
            da[k, c] = rng.normal(0.0, 0.15 * (hi_a - lo_a))
    # piecewise-linear interpolation through the knots, as a (N, 7) matrix
    basis = np.stack([np.interp(t, knots, np.eye(knots.size)[j]) for j in range(knots.size)], axis=1)
    out[:, 12:, :, 0] = u[:, None, :, 0] + da[..., None]
    out[:, 12:, :, 1] = u[:, None, :, 1] + dk @ basis.T
    return out


def polish(scenario: Scenario, controls: np.ndarray, start: Scored, ctx: StageContext, options: GlobalStageOptions
           ) -> tuple[np.ndarray, Scored, int]:
    """A few rounds of pattern search around the profiles ``controls`` (K, N, 2), evaluated as ``start``.

    Every round evaluates the neighbours of :func:`_variants` of each profile (made feasible) and
    moves to the best one when it is better by the principle's score
    (:meth:`planner.search._context.StageContext.score`, J1 under ``"total"``).  With a drivable
    area (``start.road``: the profiles' largest road constraint g,
    :class:`planner.search._road.Road`) "better" is lexicographic: keeping the road first, then the
    score; a neighbour that leaves the road never replaces one that keeps it.  Returns the
    improved controls, their evaluation (states (K, N + 1, 5), J1, score, terms per obstacle where
    ``start`` has them, road constraint) and the profiles evaluated.
    """
    rng = np.random.default_rng(1)
    cur, cur_j1, cur_x, cur_s = controls.copy(), start.j1.copy(), start.xs.copy(), start.score.copy()
    cur_g = start.road.copy()
    cur_t = None if start.terms is None else start.terms.copy()
    evaluated = 0
    for _ in range(options.polish_rounds):
        cand = _variants(scenario, cur, rng, options.polish_random)
        per = cand.shape[1]
        cand = feasible_controls(scenario, cand.reshape(-1, *cur.shape[1:]))
        ev = evaluate_scored(ctx, cand, with_terms=cur_t is not None)
        cs, cg = ev.score, ev.road
        evaluated += cand.shape[0]
        rank = np.where(cg <= 0.0, cs, np.inf)  # the best road-keeping neighbour
        best = rank.reshape(cur.shape[0], per).argmin(axis=1)
        for k, b in enumerate(best):
            i = k * per + b
            if cg[i] <= 0.0 and (cur_g[k] > 0.0 or cs[i] < cur_s[k]):
                cur[k], cur_j1[k], cur_x[k], cur_g[k], cur_s[k] = cand[i], ev.j1[i], ev.xs[i], cg[i], cs[i]
                if cur_t is not None and ev.terms is not None:
                    cur_t[k] = ev.terms[i]
    return cur, Scored(cur_j1, cur_s, cur_t, cur_x, cur_g), evaluated
