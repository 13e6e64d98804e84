"""Groups, the pool of planned paths, the pairs, and recovery of a simulated chooser's constants on
scenario 2 with the child (planned paths, so these take seconds)."""

from __future__ import annotations

import dataclasses
import math
import random
from pathlib import Path

import numpy as np
import pytest

from planner.choices.design import (
    SEPARATION,
    Questionnaire,
    candidate_pairs,
    estimate,
    issue_next,
    make_questionnaire,
)
from planner.choices.groups import (
    grouped_j1,
    groups_as_typed,
    resolve_groups,
    severity_by_group,
    unit_severity_integrals,
)
from planner.errors import ScenarioError
from planner.formulation.evaluate import fine_j1
from planner.model.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]
CHILD = load_scenario(ROOT / "scenarios" / "scenario2_child.json")
GROUPS = ["pedestrian", "car", "pedestrian_2"]


@pytest.fixture(scope="module")
def adaptive() -> Questionnaire:
    return make_questionnaire(CHILD, pairs=12, groups=GROUPS, adaptive=True)


def test_default_groups_are_the_kinds_present_with_pedestrians_first() -> None:
    g = resolve_groups(CHILD)
    assert g.reference == "pedestrian" and set(g.groups) == {o.kind.value for o in CHILD.obstacles}
    assert "pedestrian_2" in g.members["pedestrian"] and not g.fixed


def test_groups_as_typed_weigh_an_obstacle_with_its_own_value_apart() -> None:
    assert groups_as_typed(CHILD) == ["pedestrian", "car", "bus", "building", "pedestrian_2"]
    plain = load_scenario(ROOT / "scenarios" / "scenario2.json")
    assert groups_as_typed(plain) == ["pedestrian", "car", "bus", "building"]


def test_a_named_obstacle_leaves_its_kind_and_unlisted_kinds_keep_their_constants() -> None:
    g = resolve_groups(CHILD, GROUPS)
    assert g.members["pedestrian_2"] == ("pedestrian_2",) and "pedestrian_2" not in g.members["pedestrian"]
    assert g.stated == {"pedestrian": 40.0, "car": 20.0, "pedestrian_2": 200.0}
    assert g.fixed["bus"] == 30.0 and g.fixed["building_north_east"] == 10.0


@pytest.mark.parametrize(("groups", "where", "what"), [
    (["pedestrian", "lorry"], "groups.1", "neither an obstacle id"),
    (["pedestrian", "car", "car"], "groups.2", "listed twice"),
    (["pedestrian", "truck"], "groups.1", "no obstacle of kind 'truck'"),
    (["pedestrian"], "groups", "at least 2 groups"),
])
def test_bad_groups_are_named(groups: list[str], where: str, what: str) -> None:
    with pytest.raises(ScenarioError) as err:
        resolve_groups(CHILD, groups)
    assert any(path == where and what in msg for path, msg in err.value.problems), err.value.problems


def test_eq_12_by_groups_is_the_fine_quadrature_of_the_plan(adaptive: Questionnaire) -> None:
    """J1 = sum_k C_k^2 S_k + F with the stated constants is eq. (12) of the scenario itself."""
    g = adaptive.grouping
    for option in adaptive.pool[:5]:
        per = unit_severity_integrals(CHILD, option.trajectory)
        assert severity_by_group(g, per) == pytest.approx(dict(option.severity_by_group), rel=1e-12)
        j1 = grouped_j1(g.stated, option.severity_by_group, option.fixed_j1)
        assert j1 == pytest.approx(fine_j1(CHILD, option.trajectory.controls), rel=1e-9)


def test_candidate_pairs_trade_groups_and_look_different(adaptive: Questionnaire) -> None:
    q = adaptive
    assert len(q.pool) >= 10 and len(q.candidates) >= 12
    for i, j in q.candidates:
        a, b = q.pool[i], q.pool[j]
        d = [b.severity_by_group[k] - a.severity_by_group[k] for k in q.grouping.groups] + [b.fixed_j1 - a.fixed_j1]
        assert max(d) > 0 > min(d), "one path of a pair is no worse for every group"
        gap = np.hypot(*(a.trajectory.states[:, :2] - b.trajectory.states[:, :2]).T)
        assert np.max(gap) >= SEPARATION
    assert set(candidate_pairs(q.pool, q.grouping, q.c_ref)) == set(q.candidates)


def test_a_fixed_questionnaire_issues_distinct_pairs_and_survives_json() -> None:
    q = make_questionnaire(CHILD, pairs=6, groups=["pedestrian", "car"])
    assert [p.pair_id for p in q.issued] == [f"p{i}" for i in range(1, 7)]
    assert len({frozenset((p.a, p.b)) for p in q.issued}) == 6
    again = Questionnaire.from_dict(q.to_dict())
    assert again.to_dict() == q.to_dict()
    d = q.pair_dict(q.issued[0])
    assert set(d) == {"pair_id", "a", "b"} and set(d["a"]) == {"trajectory", "manoeuvre", "severity_by_group",
                                                                 "fixed_j1"}
    assert issue_next(q, {})[1] == q.issued[0]
    assert issue_next(q, {p.pair_id: "a" for p in q.issued})[1] is None  # a fixed questionnaire has no more


def _run(q: Questionnaire, answer: object) -> tuple[Questionnaire, dict[str, str]]:
    answers: dict[str, str] = {}
    while True:
        q, pair = issue_next(q, answers)
        if pair is None:
            return q, answers
        assert issue_next(q, answers)[1] == pair  # an unanswered pair is given again, not a new one
        answers[pair.pair_id] = answer(q, pair)  # type: ignore[operator]


def test_twelve_adaptive_answers_of_a_consistent_chooser_pin_the_child_and_the_car(adaptive: Questionnaire) -> None:
    """The issue's target: the child 5x the other pedestrians, a car 0.5x, answering by the model
    with a small τ: each ratio within a factor 1.5 after 12 adaptive pairs."""
    truth = {"pedestrian": 40.0, "car": 20.0, "pedestrian_2": 200.0}
    rng = random.Random(7)
    tau = 0.01 * adaptive.tau0

    def chooser(q: Questionnaire, pair: object) -> str:
        a, b = q.pool[pair.a], q.pool[pair.b]  # type: ignore[attr-defined]
        gap = grouped_j1(truth, b.severity_by_group, b.fixed_j1) - grouped_j1(truth, a.severity_by_group, a.fixed_j1)
        return "a" if rng.random() < 0.5 * (1 + math.tanh(0.5 * gap / tau)) else "b"

    q, answers = _run(adaptive, chooser)
    assert len(answers) == 12
    est, _ = estimate(q, answers)
    for g in ("car", "pedestrian_2"):
        want = truth[g] / truth["pedestrian"]
        assert 1 / 1.5 <= est.ratios[g].ratio / want <= 1.5, (g, est.to_dict())
    assert est.explained > 0.7


def test_a_chooser_answering_at_random_is_not_explained(adaptive: Questionnaire) -> None:
    """The issue's target for a random chooser: ``explained`` <= 0.7 and intervals covering at least
    a factor 4 (the consistency checks among the adaptive pairs catch the contradictions)."""
    rng = random.Random(11)
    q, answers = _run(adaptive, lambda q, p: rng.choice("ab"))
    est, _ = estimate(q, answers)
    assert est.explained <= 0.7, est.to_dict()
    for g in ("car", "pedestrian_2"):
        assert est.ratios[g].high / est.ratios[g].low >= 4.0, est.to_dict()


def test_an_adaptive_questionnaire_may_go_on_past_its_size(adaptive: Questionnaire) -> None:
    q, answers = _run(dataclasses.replace(adaptive, size=2), lambda q, p: "a")
    assert len(answers) == 2
    q, pair = issue_next(q, answers, limit=3)
    assert pair is not None and pair.pair_id == "p3"
