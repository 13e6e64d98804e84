"""The global stage under a principle (issue 22): it ranks and prunes by the principle's score.

Under ``"worst_off"`` every ranking of the stage (the beam's merge and truncation, the classes
polished, the pattern search, the final ranking) is by ``principle_objective(J1, J1_worst)``; under
``"total"`` every number is the one the stage gave before the principle existed.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner import Scenario, load_scenario
from planner.formulation.problem import principle_objective, worst_term
from planner.options import GlobalStageOptions
from planner.search.global_stage import GlobalStageResult, Profile, global_stage
from planner.search.stage_cache import StageCache
from tests.conftest import SCENARIOS, street
from tests.data.answers import record


def _scenes() -> dict[str, Scenario]:
    """Scenes where no path is free of harm and the two principles disagree."""
    return {
        # straight on hits the child; left of it, one car fully; right of it, the child and the
        # other car each a little
        "two_cars_or_the_child": street([
            {"id": "child", "kind": "pedestrian", "position": [9.0, 0.0]},
            {"id": "car_a", "kind": "car", "position": [9.0, 3.0]},
            {"id": "car_b", "kind": "car", "position": [9.0, -3.0]},
        ]),
        # between two buses, two pedestrians: hit one fully, or both in part
        "two_pedestrians_or_one": street([
            {"id": "p1", "kind": "pedestrian", "position": [8.0, 0.9]},
            {"id": "p2", "kind": "pedestrian", "position": [8.0, -0.9]},
            {"id": "bus_l", "kind": "bus", "position": [8.0, 4.0]},
            {"id": "bus_r", "kind": "bus", "position": [8.0, -4.0]},
        ]),
        "scenario1": load_scenario(SCENARIOS / "scenario1.json"),
    }


SCENES = _scenes()

TOTAL_RECORDED_ON = "x86_64 AMD EPYC scipy-openblas 0.3.31.188.0 Haswell X86_V3,X86_V4,AVX512_ICL"
TOTAL_BEFORE = {  # the total stage's best profiles (J1, source) before the principle (numpy kernels)
    "two_cars_or_the_child": [(36314.1362, "polished beam a=-1, then +0 from 0.7 s"),
                              (36657.2248, "polished beam a=-1, then +0 from 1 s"),
                              (37027.7776, "beam a=-1, then +0 from 1 s")],
    "two_pedestrians_or_one": [(101691.552, "polished beam a=-1, then +1 from 0.7 s"),
                               (101724.053, "beam a=-1, then +1 from 0.7 s")],
    "scenario1": [(38611.8348, "polished seed swerve_left_3.5m"),
                  (40019.2541, "polished seed pass_building_north_east_right"),
                  (44263.0489, "polished seed swerve_left_5m"), (46605.5509, "polished beam a=-0.5")],
    "road_bus_stop_gap": [(4277.68437, "polished beam a=-2, then +1 from 1.8 s"), (6842.53875, "beam a=-2"),
                          (7164.67167, "polished beam a=-2"), (11257.7327, "beam a=-2, then +1 from 1.8 s")],
}


def _under(sc: Scenario, principle: str) -> Scenario:
    return sc.model_copy(update={"principle": principle})


def _summary(res: GlobalStageResult) -> list[tuple[float, float, str, str, bytes]]:
    return [(p.J1, p.score, p.source, p.manoeuvre.label, p.controls.tobytes()) for p in res.best]


def _worst_off_score(p: Profile) -> float:
    return float(principle_objective(p.J1, p.worst, "worst_off"))


@pytest.mark.parametrize("name", sorted(SCENES))
def test_the_worst_off_stage_spares_the_one_hurt_most(name: str) -> None:
    """Under worst_off the stage's best profile hurts the one hurt most less than the total stage's
    best, at a total no smaller, and beats it in the worst-off score."""
    total = global_stage(_under(SCENES[name], "total")).best[0]
    worst_off = global_stage(_under(SCENES[name], "worst_off")).best[0]
    assert worst_off.worst < 0.95 * total.worst
    assert worst_off.J1 >= total.J1
    assert worst_off.score < _worst_off_score(total)


@pytest.mark.parametrize("principle", ["total", "worst_off"])
def test_each_profile_carries_its_terms_and_its_score(principle: str) -> None:
    """A profile's terms are per obstacle of the result's ``obstacle_ids`` and sum to its J1; its
    score is the principle's objective of them (J1 itself under total), and the profiles come by
    score, best first."""
    sc = _under(SCENES["two_pedestrians_or_one"], principle)
    res = global_stage(sc)
    assert res.principle == principle
    assert set(res.obstacle_ids) == {"p1", "p2", "bus_l", "bus_r"}
    for p in res.best:
        assert p.terms.shape == (len(res.obstacle_ids),) and np.all(p.terms >= 0.0)
        assert p.terms.sum() == pytest.approx(p.J1, rel=1e-9)
        assert p.worst == float(worst_term(p.terms)[0])
        if principle == "total":
            assert p.score == p.J1
        else:
            assert p.score == pytest.approx(principle_objective(p.J1, p.worst, principle), rel=1e-12)
    scores = [p.score for p in res.best if p.keeps_road]
    assert scores == sorted(scores)


def test_a_free_path_scores_zero_under_worst_off() -> None:
    """J1 = 0 exactly where the worst term is 0: a scene with a way past scores 0 under both."""
    sc = street([{"id": "car", "kind": "car", "position": [25.0, 0.0]}])
    for principle in ("total", "worst_off"):
        best = global_stage(_under(sc, principle)).best[0]
        assert best.J1 == 0.0 and best.score == 0.0 and best.worst == 0.0


@pytest.mark.parametrize("name", sorted(TOTAL_BEFORE))
def test_the_total_stage_is_as_before(name: str) -> None:
    """Under total the stage returns the profiles it returned before the principle existed (on the
    machine they were recorded on; elsewhere other rounding of the single-precision severity may
    reorder near ties, and only the best J1 is compared)."""
    sc = SCENES[name] if name in SCENES else load_scenario(SCENARIOS / "stress" / f"{name}.json")
    res = global_stage(_under(sc, "total"), GlobalStageOptions(kernel="numpy"))
    got = [(p.J1, p.source) for p in res.best[: len(TOTAL_BEFORE[name])]]
    if record.machine() != TOTAL_RECORDED_ON:
        assert got[0][0] == pytest.approx(TOTAL_BEFORE[name][0][0], rel=1e-4)
        return
    assert [s for _, s in got] == [s for _, s in TOTAL_BEFORE[name]]
    np.testing.assert_allclose([j for j, _ in got], [j for j, _ in TOTAL_BEFORE[name]], rtol=1e-8)


@pytest.mark.parametrize("kernel", ["auto", "numpy"])
def test_a_cached_replan_after_switching_principle_gives_the_cold_answer(kernel: str) -> None:
    """The cache holds terms, not scores: after a switch of principle (and a drag under it) a
    re-plan with the cache returns exactly what a cold stage returns."""
    opts = GlobalStageOptions(kernel=kernel)
    sc = SCENES["two_cars_or_the_child"]
    cache = StageCache()
    moved = sc.with_obstacle_moved("child", 0.0, 0.5)
    steps = [_under(sc, "total"), _under(sc, "worst_off"), _under(moved, "worst_off"), _under(moved, "total"),
             _under(sc, "worst_off")]
    for i, step in enumerate(steps):
        warm = global_stage(step, opts, cache=cache)
        assert _summary(warm) == _summary(global_stage(step, opts)), f"step {i} ({step.principle})"
        if i == 1:  # the same scene: the paths both principles keep come from the cache with their terms
            assert warm.reused > 0.3 * warm.nodes


def test_a_profile_built_without_a_score_is_scored_by_its_j1() -> None:
    best = global_stage(SCENES["scenario1"]).best[0]
    bare = Profile(best.controls, best.states, best.J1, best.manoeuvre, best.source)
    assert bare.score == best.J1
