"""The stage SQP under the worst-off principle (issue 22): level 1 minimises the largest obstacle's term
of eq. (12) through its epigraph, level 2 keeps every term within its bound, and IPOPT on the same NLP
(exact Hessians, :class:`planner.solvers.stage_reference.IpoptReference`) agrees."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.formulation.problem import principle_bounds, principle_objective
from planner.formulation.stage_data import StageData
from planner.formulation.transcription import transcribe
from planner.options import PlannerOptions
from planner.runtime.problem_cache import ProblemCache
from planner.solvers.stage_reference import IpoptReference
from planner.solvers.stage_sqp import StageProblem
from tests.planner.principle_scenes import SCENES, scene

OPTIONS = PlannerOptions()
CACHE = ProblemCache()


def _problem(name: str, principle: str) -> tuple[StageProblem, StageData]:
    tr = transcribe(scene(name, principle), OPTIONS)
    return CACHE.stage(tr.key, OPTIONS), StageData.from_transcription(tr)


def _objective(j1: float, terms: np.ndarray) -> float:
    return float(principle_objective(j1, float(np.max(terms)), "worst_off"))


def _straight() -> np.ndarray:
    """Full braking, the wheel a little to the left: into the wall of people, off its symmetry axis."""
    return np.tile([-1.0, 0.05], (16, 1))


@pytest.mark.parametrize("name", sorted(SCENES))
def test_worst_off_level1_lowers_the_largest_term_and_pays_in_the_total(name: str) -> None:
    total_prob, total_data = _problem(name, "total")
    prob, data = _problem(name, "worst_off")
    start = total_prob.level1(total_data, _straight())  # the total principle's minimum from this start
    worst_off = prob.level1(data, start.controls)
    assert worst_off.status in ("optimal", "acceptable"), worst_off.message
    assert np.isclose(worst_off.terms.sum(), worst_off.J1, rtol=1e-12)
    # the person hurt most is hurt no more, and the total is no smaller (the total's minimum was the start)
    assert worst_off.terms.max() <= start.terms.max() * (1 + 1e-9)
    assert worst_off.J1 >= start.J1 * (1 - 1e-6)
    if name == "pedestrian_or_car":  # its minimum of the total is far from the worst-off one: the car's term falls
        assert worst_off.terms.max() < 0.95 * start.terms.max()


@pytest.mark.parametrize("name", ["three_pedestrians", "pedestrian_or_car"])
def test_worst_off_level1_matches_ipopt_on_the_same_nlp(name: str) -> None:
    prob, data = _problem(name, "worst_off")
    total_prob, total_data = _problem(name, "total")
    start = total_prob.level1(total_data, _straight()).controls
    sqp = prob.level1(data, start)
    ref = IpoptReference(data.key, groups=data.slot_groups).solve(prob, data, start)
    assert ref.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level"), ref.status
    ref_terms = prob.evaluate(data, ref.controls).terms
    # the same minimum of the worst-off objective from the same start
    assert _objective(sqp.J1, sqp.terms) == pytest.approx(_objective(ref.J1, ref_terms), rel=2e-3)
    assert sqp.terms.max() == pytest.approx(ref_terms.max(), rel=2e-3)


def test_worst_off_level1_spreads_the_harm_over_the_people_it_cannot_miss() -> None:
    prob, data = _problem("three_pedestrians", "worst_off")
    sol = prob.level1(data, _straight())
    hit = np.sort(sol.terms)[::-1]
    # a max is least where the largest terms are equal: the two pedestrians it hits share the harm
    assert hit[1] == pytest.approx(hit[0], rel=1e-3)
    assert hit[0] > 1e3


@pytest.mark.parametrize("name", sorted(SCENES))
def test_worst_off_level2_keeps_every_term_and_the_total_within_their_bounds(name: str) -> None:
    prob, data = _problem(name, "worst_off")
    l1 = prob.level1(data, _straight())
    bound, worst_bound, eps = principle_bounds("worst_off", l1.J1, float(l1.terms.max()), 0.01, 1e-6)
    assert math.isfinite(worst_bound) and eps > 0
    l2 = prob.level2(data, l1.controls, bound, worst_bound=worst_bound)
    assert l2.status in ("optimal", "acceptable"), l2.message
    assert l2.terms.max() <= worst_bound * (1 + 1e-6)
    assert l2.J1 <= bound * (1 + 1e-6)
    assert l2.J2 <= l1.J2 * (1 + 1e-9)  # the least steering among those paths: never more than the start's


def test_the_total_principle_has_no_term_rows() -> None:
    prob, data = _problem("three_pedestrians", "total")
    sol = prob.level1(data, _straight())
    rows = prob.rows.terms
    assert not np.any(sol.warm.lam_rows[rows])  # its QPs never had the obstacles' rows
    assert np.isclose(sol.terms.sum(), sol.J1, rtol=1e-12)
