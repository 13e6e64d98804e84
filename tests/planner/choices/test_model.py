"""The choice model on synthetic pairs: its gradient, recovery of known ratios, the prior's hold
when every answer agrees, "either" answers, and what a chooser answering at random gets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.choices.model import (
    ChoiceData,
    agreement,
    answer_weights,
    fit,
    j1_gap,
    neg_log_posterior,
    posterior_mode,
    typical_tau,
)

GROUPS = ("pedestrian", "car", "child")


def _pairs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Random trades between the three groups: each path hurts some groups more than the other."""
    diff = rng.normal(size=(n, 3)) * np.array([1.0, 4.0, 0.05])
    return diff, np.zeros(n)


def _data(diff: np.ndarray, fixed: np.ndarray, choices: list[str], c_ref: float = 40.0) -> ChoiceData:
    return ChoiceData(diff, fixed, answer_weights(choices), c_ref, typical_tau(diff, fixed, c_ref))


def _choose(diff: np.ndarray, truth: np.ndarray, c_ref: float = 40.0) -> list[str]:
    """A consistent chooser: the path of the smaller J1 under the true ratios."""
    gap = (c_ref * truth) ** 2 @ diff.T
    return ["a" if g > 0 else "b" for g in gap]


def test_the_gradient_and_hessian_are_the_derivatives_of_the_negative_log_posterior() -> None:
    rng = np.random.default_rng(0)
    diff, fixed = _pairs(rng, 9)
    data = _data(diff, fixed + rng.normal(size=9), ["a", "b", "either"] * 3)
    theta = np.array([0.3, -0.8, math.log(data.tau0) + 0.5])
    value, grad, hess = neg_log_posterior(theta, data)
    for i in range(theta.size):
        step = np.zeros_like(theta)
        step[i] = 1e-6
        up, down = neg_log_posterior(theta + step, data), neg_log_posterior(theta - step, data)
        assert grad[i] == pytest.approx((up[0] - down[0]) / 2e-6, rel=1e-5, abs=1e-7)
        assert hess[:, i] == pytest.approx((up[1] - down[1]) / 2e-6, rel=1e-4, abs=1e-6)
    assert math.isfinite(value)


def test_a_consistent_chooser_on_many_pairs_gets_the_true_ratios_back() -> None:
    rng = np.random.default_rng(1)
    diff, fixed = _pairs(rng, 150)
    truth = np.array([1.0, 0.5, 5.0])
    est, _ = fit(_data(diff, fixed, _choose(diff, truth)), GROUPS)
    assert est.ratios["car"].ratio == pytest.approx(0.5, rel=0.15)
    assert est.ratios["child"].ratio == pytest.approx(5.0, rel=0.15)
    for g, r in zip(GROUPS[1:], truth[1:], strict=True):
        assert est.ratios[g].low <= r <= est.ratios[g].high
        assert est.ratios[g].constant == pytest.approx(est.ratios[g].ratio * 40.0)
    assert est.ratios["pedestrian"].ratio == 1.0 and est.reference == "pedestrian"
    assert est.explained > 0.9 and est.explained_in_sample > 0.95 and est.n == 150


def test_the_prior_keeps_the_estimate_finite_when_every_answer_agrees() -> None:
    """Every pair trades cars against pedestrians and the chooser always spares the pedestrians:
    the likelihood alone would send the car's ratio to zero."""
    diff = np.array([[1.0, -10.0 * k, 0.0] for k in range(1, 9)])
    est, _ = fit(_data(diff, np.zeros(8), ["a"] * 8), GROUPS)
    car = est.ratios["car"]
    assert 0.0 < car.low <= car.ratio <= car.high < 1.0
    assert math.isfinite(est.tau) and est.tau > 0


def test_either_answers_put_the_ratio_where_the_two_paths_are_equally_bad() -> None:
    """Pairs trading k units of car harm against 1 of pedestrian harm: a chooser with C_car / C_ped
    = 1/2 picks clearly where k is far from 4, and says "either" at k = 4 (equal J1 there)."""
    ks = [1.0, 2.0, 3.0, 6.0, 8.0, 12.0, 4.0, 4.0, 4.0, 4.0]
    diff = np.array([[1.0, -k, 0.0] for k in ks])
    choices = _choose(diff[:6], np.array([1.0, 0.5, 1.0])) + ["either"] * 4
    est, _ = fit(_data(diff, np.zeros(len(ks)), choices), GROUPS)
    assert est.ratios["car"].ratio == pytest.approx(0.5, rel=0.1)
    assert est.ratios["car"].low <= 0.5 <= est.ratios["car"].high


def test_a_chooser_answering_at_random_is_not_explained_and_gets_wide_intervals() -> None:
    rng = np.random.default_rng(2)
    diff, fixed = _pairs(rng, 30)
    choices = list(rng.choice(["a", "b"], size=30))
    est, _ = fit(_data(diff, fixed, choices), GROUPS)
    assert est.explained <= 0.7
    for g in GROUPS[1:]:
        assert est.ratios[g].high / est.ratios[g].low >= 4.0


def test_no_answers_give_the_prior() -> None:
    diff, fixed = _pairs(np.random.default_rng(3), 0)
    est, _ = fit(ChoiceData(diff, fixed, np.zeros(0), 40.0, 1.0), GROUPS)
    assert est.n == 0 and est.explained == 0.0
    assert est.ratios["car"].low < 0.2 and est.ratios["car"].high > 5.0


def test_agreement_and_the_mode_use_the_same_gap() -> None:
    rng = np.random.default_rng(4)
    diff, fixed = _pairs(rng, 20)
    truth = np.array([1.0, 2.0, 0.5])
    data = _data(diff, fixed, _choose(diff, truth))
    theta, _ = posterior_mode(data)
    gap = j1_gap(theta[:-1], data)
    share = agreement(gap, data.q, math.exp(theta[-1]))
    assert np.all((share > 0.5) == ((gap > 0) == (data.q > 0.5)))


def test_an_unknown_choice_is_named() -> None:
    with pytest.raises(ValueError, match=r"answers\.1\.choice: 'c'"):
        answer_weights(["a", "c"])
