"""The choice model: which of two paths a chooser with constants C prefers, and the constants a
set of choices implies.

A chooser prefers path A to path B with probability ``σ((J1_B(C) - J1_A(C)) / τ)`` (a logit, or
Bradley–Terry, model), where ``J1(C) = sum_k C_k^2 S_k + F`` is eq. (12) by groups
(:mod:`planner.choices.groups`).  The reference group keeps the constant the scenario states, so
the parameters are the ratios ``r_k = C_k / C_ref`` of the other groups and τ [the units of J1].
An "either" answer counts as half a choice of each path: the two paths are equally bad.

The estimate is the posterior median of each ratio under a weak prior (each ``ln r_k`` normal
about 0 with a standard deviation of ln 10; ``ln τ`` normal about a typical J1 difference of the
pairs), which keeps it finite when every answer agrees.  The median, not the mode: a consistent
chooser's answers allow a range of ratios equally, and the mode would sit at the end of it nearest
the prior's centre.  Intervals are the central 80 % of the posterior of each ratio, τ integrated
out, by importance sampling (:func:`posterior_sample`): a chooser who contradicts himself has a
posterior with several modes, which a profile or Laplace interval about one mode would hide.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

Choice = Literal["a", "b", "either"]
CHOICE_WEIGHT: dict[str, float] = {"a": 1.0, "b": 0.0, "either": 0.5}
"""q of an answer: the share of a choice of path A it counts as."""

PRIOR_SD = math.log(10.0)
"""Standard deviation of the prior of each ln(C_k / C_ref)."""
TAU_PRIOR_SD = math.log(100.0)
"""Standard deviation of the prior of ln τ about the pairs' typical J1 difference."""
TAU_PRIOR_SHARE = 0.1
"""The prior's τ: this share of the median |J1_B - J1_A| of the pairs at equal constants."""
LOG_RATIO_BOUND = math.log(1e4)
NEWTON_ITERATIONS = 100
LEVEL = 0.8
POSTERIOR_DRAWS = 16384
LOCAL_SD = 1.0
"""The spread [ln units] of the proposal's local half about the mode."""
EITHER_BAND = math.log(3.0)
"""An "either" is reproduced when the fit gives the two paths odds within 3 : 1."""


@dataclass(frozen=True)
class ChoiceData:
    """The answered pairs in the model's terms.

    ``diff[p, k] = S_k(B) - S_k(A)`` for the groups in order (the reference first),
    ``fixed_diff[p] = F(B) - F(A)``, ``q[p]`` the answer's weight (:data:`CHOICE_WEIGHT`),
    ``c_ref`` the reference group's constant and ``tau0`` the centre of τ's prior.
    """

    diff: np.ndarray
    fixed_diff: np.ndarray
    q: np.ndarray
    c_ref: float
    tau0: float

    @property
    def n(self) -> int:
        return int(self.q.size)

    @property
    def dims(self) -> int:
        """Estimated ratios (the groups after the reference)."""
        return int(self.diff.shape[1]) - 1

    def subset(self, keep: np.ndarray) -> ChoiceData:
        return ChoiceData(self.diff[keep], self.fixed_diff[keep], self.q[keep], self.c_ref, self.tau0)


def typical_tau(diff: np.ndarray, fixed_diff: np.ndarray, c_ref: float) -> float:
    """The centre of τ's prior: :data:`TAU_PRIOR_SHARE` of the median J1 difference at equal constants."""
    gaps = np.abs(c_ref ** 2 * diff.sum(axis=1) + fixed_diff) if diff.size else np.zeros(0)
    gaps = gaps[gaps > 0]
    return float(TAU_PRIOR_SHARE * np.median(gaps)) if gaps.size else 1.0


def j1_gap(log_ratios: np.ndarray, data: ChoiceData) -> np.ndarray:
    """``J1_B - J1_A`` of each pair for the ratios ``exp(log_ratios)`` (shape (..., dims)) -> (..., n)."""
    lr = np.asarray(log_ratios, dtype=float)
    weights = data.c_ref ** 2 * np.exp(2.0 * np.concatenate([np.zeros(lr.shape[:-1] + (1,)), lr], axis=-1))
    return np.asarray(weights @ data.diff.T + data.fixed_diff)


def preference(log_ratios: np.ndarray, log_tau: float | np.ndarray, data: ChoiceData) -> np.ndarray:
    """P(path A chosen) of each pair: ``σ((J1_B - J1_A) / τ)``."""
    z = j1_gap(log_ratios, data) * np.exp(-np.asarray(log_tau))[..., None] if np.ndim(log_tau) else \
        j1_gap(log_ratios, data) * math.exp(-float(log_tau))
    return np.asarray(0.5 * (1.0 + np.tanh(0.5 * z)))


def _log_sigmoid(z: np.ndarray) -> np.ndarray:
    return np.asarray(-np.logaddexp(0.0, -z))


def neg_log_posterior(theta: np.ndarray, data: ChoiceData) -> tuple[float, np.ndarray, np.ndarray]:
    """The negative log posterior of ``theta = (ln r_1 .. ln r_d, ln τ)``, its gradient and Hessian."""
    lr, lt = theta[:-1], float(theta[-1])
    tau = math.exp(lt)
    z = j1_gap(lr, data) / tau
    value = -float(np.sum(data.q * _log_sigmoid(z) + (1.0 - data.q) * _log_sigmoid(-z)))
    p = 0.5 * (1.0 + np.tanh(0.5 * z))
    dz, ddz = p - data.q, p * (1.0 - p)  # first and second derivative of -loglik by z
    weights = data.c_ref ** 2 * np.exp(2.0 * lr)
    jac = np.column_stack([2.0 * data.diff[:, 1:] * weights / tau, -z])  # dz/dtheta, (n, d + 1)
    grad = jac.T @ dz
    hess = (jac * ddz[:, None]).T @ jac
    # second derivatives of z: d2z/dlr_k^2 = 2 dz/dlr_k, d2z/dlr_k dlt = -dz/dlr_k, d2z/dlt^2 = z
    hess[:-1, :-1] += np.diag(2.0 * (dz @ jac[:, :-1]))
    cross = -(dz @ jac[:, :-1])
    hess[:-1, -1] += cross
    hess[-1, :-1] += cross
    hess[-1, -1] += float(dz @ z)
    u = lt - math.log(data.tau0)
    value += float(0.5 * np.sum(lr * lr) / PRIOR_SD ** 2 + 0.5 * u * u / TAU_PRIOR_SD ** 2)
    grad[:-1] += lr / PRIOR_SD ** 2
    grad[-1] += u / TAU_PRIOR_SD ** 2
    hess[np.diag_indices_from(hess)] += np.array([1.0 / PRIOR_SD ** 2] * data.dims + [1.0 / TAU_PRIOR_SD ** 2])
    return value, grad, hess


def _bounds(data: ChoiceData) -> tuple[np.ndarray, np.ndarray]:
    lt = math.log(data.tau0)
    return (np.array([-LOG_RATIO_BOUND] * data.dims + [lt - 6 * TAU_PRIOR_SD]),
            np.array([LOG_RATIO_BOUND] * data.dims + [lt + 6 * TAU_PRIOR_SD]))


def _minimise(data: ChoiceData, start: np.ndarray) -> tuple[np.ndarray, float]:
    """A local mode from ``start``: Newton steps, damped (Levenberg) where the Hessian is not
    positive definite or the step does not descend, within the parameters' bounds."""
    lo, hi = _bounds(data)
    x = np.clip(np.asarray(start, dtype=float), lo, hi)
    value, grad, hess = neg_log_posterior(x, data)
    damping = 0.0
    for _ in range(NEWTON_ITERATIONS):
        if np.max(np.abs(grad)) < 1e-9:
            break
        eye = np.eye(x.size)
        try:
            step = -np.linalg.solve(hess + damping * eye, grad)
            if grad @ step >= 0:
                raise np.linalg.LinAlgError
        except np.linalg.LinAlgError:
            damping = max(1e-3, 10.0 * damping)
            continue
        trial = np.clip(x + step, lo, hi)
        t_value, t_grad, t_hess = neg_log_posterior(trial, data)
        if t_value <= value + 1e-4 * float(grad @ (trial - x)):
            converged = value - t_value < 1e-12 * (1.0 + abs(value))
            x, value, grad, hess = trial, t_value, t_grad, t_hess
            damping *= 0.1
            if converged:
                break
        else:
            damping = max(1e-3, 10.0 * damping)
    return x, value


def _values(thetas: np.ndarray, data: ChoiceData) -> np.ndarray:
    """The negative log posterior of each row of ``thetas`` (no derivatives)."""
    z = j1_gap(thetas[:, :-1], data) * np.exp(-thetas[:, -1:])
    out = -np.sum(data.q * _log_sigmoid(z) + (1.0 - data.q) * _log_sigmoid(-z), axis=1)
    u = thetas[:, -1] - math.log(data.tau0)
    return np.asarray(out + 0.5 * np.sum(thetas[:, :-1] ** 2, axis=1) / PRIOR_SD ** 2 + 0.5 * u * u / TAU_PRIOR_SD ** 2)


def prior_samples(dims: int, count: int, seed: int = 0) -> np.ndarray:
    """``count`` quasi-random draws of (ln r_1 .. ln r_d) from the prior (a scrambled Sobol sequence)."""
    from scipy.stats import norm, qmc

    if dims == 0:
        return np.zeros((count, 0))
    u = qmc.Sobol(dims, scramble=True, seed=seed).random(count)
    return np.asarray(norm.ppf(np.clip(u, 1e-9, 1 - 1e-9)) * PRIOR_SD)


def posterior_mode(data: ChoiceData, start: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """``(theta, value)`` at the posterior's mode, searched from the best of 256 prior draws at
    each of three τ (and from ``start``)."""
    lt0 = math.log(data.tau0)
    starts = [np.append(np.zeros(data.dims), lt0)]
    if data.n:
        draws = prior_samples(data.dims, 256)
        for lt in (lt0 - TAU_PRIOR_SD, lt0 - TAU_PRIOR_SD / 3, lt0):
            thetas = np.column_stack([draws, np.full(len(draws), lt)])
            starts.append(thetas[int(np.argmin(_values(thetas, data)))])
    if start is not None:
        starts.append(np.asarray(start, dtype=float))
    return min((_minimise(data, s) for s in starts), key=lambda m: m[1])


def _laplace_scale(data: ChoiceData, mode: np.ndarray) -> np.ndarray:
    """A Cholesky factor of twice the Laplace covariance at ``mode`` (the inverse Hessian of the
    negative log posterior), or :data:`LOCAL_SD` where that is not positive definite."""
    hess = neg_log_posterior(mode, data)[2]
    try:
        return np.asarray(np.linalg.cholesky(4.0 * np.linalg.inv(0.5 * (hess + hess.T))))
    except np.linalg.LinAlgError:
        return np.eye(mode.size) * LOCAL_SD


def posterior_sample(data: ChoiceData, mode: np.ndarray, count: int = POSTERIOR_DRAWS,
                     seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Draws of ``theta = (ln r_1 .. ln r_d, ln τ)`` with normalised importance weights: the posterior.

    The proposal mixes, in thirds, the prior, a normal of :data:`LOCAL_SD` about ``mode`` and a
    normal of twice the Laplace covariance about it: a posterior with several modes (a chooser who
    contradicts himself) is seen whole, and a narrow one (many consistent answers) still gets many draws.
    """
    from scipy.stats import multivariate_normal, norm, qmc

    dims = data.dims + 1
    u = qmc.Sobol(dims, scramble=True, seed=seed).random(count)
    z = norm.ppf(np.clip(u, 1e-9, 1 - 1e-9))
    prior_mean = np.array([0.0] * data.dims + [math.log(data.tau0)])
    prior_cov = np.diag([PRIOR_SD ** 2] * data.dims + [TAU_PRIOR_SD ** 2])
    centre = np.asarray(mode, dtype=float)
    chol = _laplace_scale(data, centre)
    parts = [(prior_mean, np.sqrt(prior_cov)), (centre, np.eye(dims) * LOCAL_SD), (centre, chol)]
    third = np.array_split(np.arange(count), 3)
    draws = np.vstack([m + z[idx] @ c.T for (m, c), idx in zip(parts, third, strict=True)])
    log_prior = multivariate_normal(prior_mean, prior_cov).logpdf(draws).reshape(-1)
    log_parts = [multivariate_normal(m, c @ c.T, allow_singular=True).logpdf(draws).reshape(-1) for m, c in parts]
    log_w = log_prior - (np.logaddexp.reduce(np.vstack(log_parts), axis=0) - math.log(3.0))
    if data.n:
        zed = j1_gap(draws[:, :-1], data) * np.exp(-draws[:, -1:])
        log_w = log_w + np.sum(data.q * _log_sigmoid(zed) + (1.0 - data.q) * _log_sigmoid(-zed), axis=1)
    w = np.exp(log_w - np.max(log_w))
    return draws, w / w.sum()


def weighted_quantile(values: np.ndarray, weights: np.ndarray, share: float) -> float:
    order = np.argsort(values)
    cum = np.cumsum(weights[order])
    return float(values[order][min(int(np.searchsorted(cum, share * cum[-1])), len(values) - 1)])


def reproduced(gap: np.ndarray, q: np.ndarray, tau: float) -> np.ndarray:
    """Whether each answer is what constants giving ``gap = J1_B - J1_A`` would choose: path A when
    the gap is positive, B when negative, "either" when the odds are within 3 : 1."""
    return np.where(q == 0.5, np.abs(gap) <= EITHER_BAND * tau, np.where(q > 0.5, gap > 0, gap < 0))


@dataclass(frozen=True)
class RatioEstimate:
    """One group's ``C_k / C_ref``: the posterior median and its central 80 % interval, and the implied C."""

    ratio: float
    low: float
    high: float
    constant: float

    def to_dict(self) -> dict[str, float]:
        return {"ratio": self.ratio, "low": self.low, "high": self.high, "constant": self.constant}


@dataclass(frozen=True)
class Estimate:
    """What a chooser's answers imply.

    ``explained``: the share of answers that the fitted constants reproduce, each answer judged by
    constants fitted to the *other* answers (leave one out) and counted by the probability the model
    gives it (:func:`agreement`), so that a chooser answering at random is not explained by fitting
    the noise; ``explained_in_sample``: the share of answers the fit to all of them reproduces
    outright (:func:`reproduced`).
    """

    reference: str
    ratios: Mapping[str, RatioEstimate]
    tau: float
    explained: float
    explained_in_sample: float
    n: int

    def to_dict(self) -> dict[str, object]:
        return {"estimate": {g: r.to_dict() for g, r in self.ratios.items()}, "reference": self.reference,
                "tau": self.tau, "explained": self.explained, "explained_in_sample": self.explained_in_sample,
                "n": self.n, "level": LEVEL}


def agreement(gap: np.ndarray, q: np.ndarray, tau: float) -> np.ndarray:
    """The probability that a chooser with the fitted constants and τ gives each answer again: P(A)
    for "a", P(B) for "b", and ``1 - |P(A) - P(B)|`` for "either"."""
    pa = 0.5 * (1.0 + np.tanh(0.5 * gap / tau))
    return np.asarray(np.where(q == 0.5, 1.0 - np.abs(2.0 * pa - 1.0), np.where(q > 0.5, pa, 1.0 - pa)))


def _held_out_agreement(data: ChoiceData, mode: np.ndarray) -> float:
    total = 0.0
    for j in range(data.n):
        keep = np.arange(data.n) != j
        theta, _ = _minimise(data.subset(keep), mode)
        left = data.subset(~keep)
        total += float(agreement(j1_gap(theta[:-1], left), left.q, math.exp(theta[-1]))[0])
    return total / data.n


def fit(data: ChoiceData, groups: Sequence[str]) -> tuple[Estimate, np.ndarray]:
    """The estimate of ``data``'s answers for ``groups`` (the reference first), and the mode's theta."""
    mode, _ = posterior_mode(data)
    draws, w = posterior_sample(data, mode)
    ratios = {groups[0]: RatioEstimate(1.0, 1.0, 1.0, data.c_ref)}
    tail = (1.0 - LEVEL) / 2.0
    for i, g in enumerate(groups[1:]):
        lo, mid, hi = (weighted_quantile(draws[:, i], w, share) for share in (tail, 0.5, 1.0 - tail))
        r = math.exp(mid)
        ratios[g] = RatioEstimate(r, math.exp(lo), math.exp(hi), r * data.c_ref)
    tau = math.exp(float(mode[-1]))
    if data.n:
        inside = float(np.mean(reproduced(j1_gap(mode[:-1], data), data.q, tau)))
        held_out = _held_out_agreement(data, mode)
    else:
        inside = held_out = 0.0
    return Estimate(groups[0], ratios, tau, held_out, inside, data.n), mode


def answer_weights(choices: Sequence[str]) -> np.ndarray:
    """q of each answer, naming the one that is not "a", "b" or "either"."""
    out = []
    for i, c in enumerate(choices):
        if c not in CHOICE_WEIGHT:
            raise ValueError(f"answers.{i}.choice: {c!r} is not one of 'a', 'b', 'either'")
        out.append(CHOICE_WEIGHT[c])
    return np.asarray(out, dtype=float)
