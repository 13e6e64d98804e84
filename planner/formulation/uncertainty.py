"""Uncertain obstacle positions: the expected severity of eq. (12) by a deterministic quadrature.

An obstacle's :class:`planner.model.scenario.Uncertainty` is a Gaussian error ``e`` of its position
in its own frame (along, across its heading at that time), ``e = diag(sigma(t)) z`` with
``z ~ N(0, I)`` and ``sigma(t) = sigma + growth * t``; its velocity is the mean motion's.  The
planner minimises the expected J1,

    E[J1] = sum_i C_i^2 int V_r^2 E[f_i(p(t) - m_i(t) - R(h_i(t)) e)^2] dt,

eq. (12) with each obstacle's shape value squared in expectation (``V_r``, the relative speed to the
mean motion, is certain).  The expectation is a quadrature over ``z``: the obstacle becomes K
weighted parts; part k sits at ``m(t) + R(h(t)) diag(sigma(t)) z_k(t)``, moves with the mean's
velocity and carries ``C sqrt(w_k)``, so its ``cs^2`` is ``w_k`` times the obstacle's there and the
parts' ``cs^2`` sum to the quadrature of ``E[cs^2]``.  Every consumer (the transcription's slots,
the global stage's rows, the reports) sums parts and needs no kernel of its own.

The nodes are a tensor product of equal-probability strata per dimension (``n`` strata, weights
``1 / n`` each), each node the normal quantile of a point of its stratum; the point moves through
its stratum from one sample to the next (:func:`strata`), so the J1 quadrature over a run of
samples sees many more nodes than K.  A fixed rule (Gauss-Hermite) puts each node's weight at one
offset, and the shape value's steep edge turns its error into a staircase in the path's offset
(docs/uncertainty.md compares both).  The number of strata per dimension follows the
largest sigma over the horizon against the obstacle's grown semi-extent in that dimension
(:data:`NODE_RULE`); a dimension with zero sigma and zero growth has the single node 0, and a certain obstacle is its
one part: the obstacle itself, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from planner.formulation.geometry import footprint_of, obstacle_geometry, obstacle_samples, shape_code
from planner.formulation.problem import j1_quadrature
from planner.model.scenario import Obstacle, Scenario, Uncertainty
from planner.model.severity import obstacle_severity

NODE_RULE: tuple[tuple[float, int], ...] = ((1.0, 2), (2.0, 3), (4.0, 4))
"""(largest ratio, strata): a dimension whose largest sigma over the horizon is at most ``ratio``
times the obstacle's grown semi-extent there gets that many strata; above the last ratio,
:data:`MAX_NODES`.  A dimension with zero sigma and zero growth has the one node 0.  Each part costs
the local solves about as much as an obstacle, so the rule takes the fewest strata that hold the
expectation to Monte Carlo's (docs/uncertainty.md, 'How many strata'; ``bench/bench_uncertainty.py``)."""
MAX_NODES = 5
"""Strata of a dimension whose sigma exceeds every ratio of :data:`NODE_RULE`."""
NODE_BOUND = 4.0
"""Largest standard normal node: the strata's points stay within +-4 sigma of the mean (beyond it
lies 6e-5 of the probability), so an obstacle's reach grows by at most 4 sigma."""
PLASTIC = 1.324717957244746
"""The plastic number, the real root of x^3 = x + 1."""
DITHER = (1.0 / PLASTIC, 1.0 / PLASTIC**2)
"""Per dimension (along, across): the step ``g`` of the strata's shift ``u_j = frac(1/2 + j g)`` from
one sample j to the next: the two-dimensional Kronecker sequence of the plastic number (Roberts'
R2 sequence), whose points spread most evenly over the unit square of any such sequence, so a run
of consecutive samples sees both dimensions' shifts spread over [0, 1)^2 (and every other sample too)."""

_X = np.linspace(-NODE_BOUND, NODE_BOUND, 8001)
_P = np.array([0.5 * math.erfc(-x / math.sqrt(2.0)) for x in _X])


def normal_quantile(p: np.ndarray) -> np.ndarray:
    """The standard normal quantile of probabilities ``p``, within +-:data:`NODE_BOUND` (interpolated
    in a table of the normal CDF at 1e-3 spacing: errors below 1e-6)."""
    return np.asarray(np.interp(p, _P, _X))


def nodes_for(ratio: float) -> int:
    """Strata (at least 2) of a dimension whose largest sigma is ``ratio`` (> 0) times the grown semi-extent."""
    for bound, n in NODE_RULE:
        if ratio <= bound:
            return n
    return MAX_NODES


def largest_sigma(uncertainty: Uncertainty, duration: float) -> tuple[float, float]:
    """(along, across) sigma [m] at the end of the horizon ``duration`` [s], its largest there."""
    sa, sc = uncertainty.sigma_at(np.asarray(duration))
    return float(sa), float(sc)


def is_certain(obstacle: Obstacle) -> bool:
    """Whether ``obstacle``'s position has no error (no uncertainty, or zero sigma and growth)."""
    return obstacle.uncertainty is None or obstacle.uncertainty.certain


def node_counts(scenario: Scenario, obstacle: Obstacle) -> tuple[int, int]:
    """(along, across) strata of ``obstacle``'s position error over ``scenario``'s horizon: 1 where
    the dimension is certain, else :func:`nodes_for` of its largest sigma over the horizon against
    the semi-extent of :func:`planner.formulation.geometry.obstacle_geometry` (grown by the ego
    footprint's radius); (1, 1) for a certain obstacle."""
    unc = obstacle.uncertainty
    if unc is None or unc.certain:
        return 1, 1
    g = obstacle_geometry(obstacle, footprint_of(scenario.ego))
    sa, sc = largest_sigma(unc, scenario.horizon.duration)
    return (nodes_for(sa / g.a) if sa > 0.0 else 1), (nodes_for(sc / g.b) if sc > 0.0 else 1)


def strata(n: int, samples: int, dim: int) -> np.ndarray:
    """(n, S) standard normal nodes of one dimension at ``samples`` consecutive samples: the
    quantiles of the points ``(k + u_j) / n`` of ``n`` equal-probability strata, shifted at sample j
    by ``u_j`` of :data:`DITHER`, so that a run of samples sees many more nodes than ``n``."""
    u = np.mod(0.5 + np.arange(samples) * DITHER[dim], 1.0)
    return normal_quantile((np.arange(n)[:, None] + u[None, :]) / n)


def part_nodes(scenario: Scenario, obstacle: Obstacle, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (K, T, 2) (along, across) and weights (K,) of ``obstacle``'s parts at times ``t`` (T,):
    the tensor product of each dimension's :func:`strata` (the node 0 where its sigma and growth are
    zero), weights ``1 / K``; one part at (0, 0) of weight 1 for a certain obstacle."""
    t = np.asarray(t, dtype=float).reshape(-1)
    na, nc = node_counts(scenario, obstacle)
    xa = strata(na, t.size, 0) if na > 1 else np.zeros((1, t.size))
    xc = strata(nc, t.size, 1) if nc > 1 else np.zeros((1, t.size))
    xi = np.stack(np.broadcast_arrays(xa[:, None, :], xc[None, :, :]), axis=-1).reshape(-1, t.size, 2)
    return xi, np.full(xi.shape[0], 1.0 / xi.shape[0])


def displaced_samples(obstacle: Obstacle, t: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """(K, T, 6) samples of :func:`planner.formulation.geometry.obstacle_samples` at times ``t``
    (T,) with the position moved by the standard normal errors ``xi`` (K, T, 2) or (K, 2) (along,
    across): ``m(t) + R(h(t)) diag(sigma(t)) xi``; heading and velocity are the mean's."""
    t = np.asarray(t, dtype=float).reshape(-1)
    s = obstacle_samples(obstacle, t)
    xi = np.asarray(xi, dtype=float)
    xi = xi[:, None, :] if xi.ndim == 2 else xi
    out = np.broadcast_to(s, (xi.shape[0], *s.shape)).copy()
    unc = obstacle.uncertainty
    if unc is None or unc.certain:
        return out
    sa, sc = unc.sigma_at(t)
    da, dc = xi[..., 0] * sa, xi[..., 1] * sc  # (K, T) metres along and across the heading
    out[..., 0] += da * s[:, 2] - dc * s[:, 3]
    out[..., 1] += da * s[:, 3] + dc * s[:, 2]
    return out


def obstacle_parts(scenario: Scenario, obstacle: Obstacle, t: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """``obstacle``'s parts at times ``t`` (T,): (C_part, samples (T, 6)) per node of
    :func:`part_nodes`, ``C_part = C sqrt(w_k)``.  ``sum_k cs_k^2`` approximates ``E[cs^2]``
    of the module's expectation; a certain obstacle is one part, ``(C, obstacle_samples(obstacle, t))``."""
    c = scenario.severity_value(obstacle)
    if is_certain(obstacle):
        return [(c, obstacle_samples(obstacle, np.asarray(t, dtype=float)))]
    xi, w = part_nodes(scenario, obstacle, t)
    s = displaced_samples(obstacle, t, xi)
    return [(c * math.sqrt(float(wk)), s[k]) for k, wk in enumerate(w)]


def part_count(scenario: Scenario, obstacle: Obstacle) -> int:
    """How many parts :func:`obstacle_parts` gives ``obstacle``."""
    na, nc = node_counts(scenario, obstacle)
    return na * nc


def part_spread(scenario: Scenario, obstacle: Obstacle) -> float:
    """The largest distance [m] of a part from the obstacle's mean position within the horizon
    (0 for a certain obstacle): the reach of the obstacle grows by it."""
    unc = obstacle.uncertainty
    if unc is None or unc.certain:
        return 0.0
    return NODE_BOUND * math.hypot(*largest_sigma(unc, scenario.horizon.duration))


def monte_carlo_j1(scenario: Scenario, obstacle: Obstacle, t: np.ndarray, states: np.ndarray, samples: int,
                   seed: int = 0, batch: int = 4000) -> tuple[float, float]:
    """The reference the quadrature is measured against: ``obstacle``'s expected term of J1,
    ``E[C^2 int V_r^2 f^2 dt]``, by Monte Carlo over ``samples`` draws of its standard normal error
    (one draw per realisation, scaled by ``sigma(t)``: a prediction's error), with the ego at
    ``states`` (T, >= 4) at the equidistant times ``t`` (T odd: composite Simpson, as
    :func:`planner.formulation.evaluate.fine_j1_by_obstacle`).  Returns (mean, standard error)."""
    fp = footprint_of(scenario.ego)
    g = obstacle_geometry(obstacle, fp)
    c = scenario.severity_value(obstacle)
    rng = np.random.default_rng(seed)
    step = float(t[1] - t[0])
    values = []
    for lo in range(0, samples, batch):
        xi = rng.standard_normal((min(batch, samples - lo), 2))
        s = displaced_samples(obstacle, t, xi)  # (B, T, 6)
        cs = obstacle_severity(shape_code(obstacle), states[:, 0], states[:, 1], states[:, 2], states[:, 3],
                               fp.offsets, s[..., 0], s[..., 1], s[..., 2], s[..., 3], s[..., 4], s[..., 5],
                               g.a, g.b, g.d, c)
        values += [j1_quadrature(row * row, step, rule="simpson") for row in np.asarray(cs)]
    v = np.asarray(values)
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(v.size))
