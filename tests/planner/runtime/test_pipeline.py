"""plan() and follow(): the stages of a plan, and one cheap step for live drags."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from planner import PlannerOptions, Scenario, follow, load_scenario, plan
from planner.formulation.evaluate import fine_j1
from planner.formulation.problem import j2
from planner.formulation.transcription import transcribe
from planner.runtime.local_solves import SCREEN_ITERATIONS as PIPELINE_SCREEN
from planner.runtime.problem_cache import ProblemCache
from planner.runtime.replan import FAR_WORSENED
from tests.conftest import GENEROUS, SCENARIOS, street

DATA = Path(__file__).resolve().parents[2] / "data"

CAR_AND_PEDESTRIAN = [
    {"id": "car", "kind": "car", "position": [15.0, 0.0]},
    {"id": "ped", "kind": "pedestrian", "position": [14.0, 2.6], "heading": -1.5708, "speed": 1.0},
]


def test_follow_moves_the_previous_path_with_few_iterations() -> None:
    sc = street(CAR_AND_PEDESTRIAN)
    first = plan(sc, options=GENEROUS)
    moved = sc.model_copy(deep=True)
    moved.obstacles[0].position = (15.0, 0.6)  # the car, dragged 60 cm
    step = follow(moved, first, options=GENEROUS)
    assert step.info["phase"] == "following" and first.info["phase"] == "converged"
    assert all(c.seed.startswith("previous_") for c in step.candidates)
    assert step.candidates[0].iterations <= GENEROUS.follow_iterations
    assert all(c.iterations == 0 and "carried" in c.message for c in step.candidates[1:])  # one solve
    assert step.status != "failed"
    # never worse than simply keeping the previous controls in the moved scene
    assert fine_j1(moved, step.level1.controls) <= fine_j1(moved, first.level1.controls) * 1.02 + 1e-6
    assert step.J1_level2 <= (step.J1_level1 + step.info["epsilon_abs"]) * (1 + 1e-4)
    assert step.info["path_moved"] is True


def test_a_follow_step_says_when_the_path_shown_is_still_the_optimum() -> None:
    sc = street(CAR_AND_PEDESTRIAN)
    first = plan(sc, options=GENEROUS)
    again = follow(sc, first, options=GENEROUS)  # a pointer event that moved nothing
    assert again.info["path_moved"] is False
    np.testing.assert_array_equal(again.level2.states, first.level2.states)


@pytest.mark.parametrize("dy", [-0.6, 0.6])
def test_a_follow_step_starts_from_the_previous_minimum_best_in_the_new_scene(dy: float) -> None:
    """A drag that pushes the collision partner into the path shown switches to another minimum the
    plan had found, where that one is now better; the others are carried to the next step."""
    sc = load_scenario(SCENARIOS / "scenario1.json")
    first = plan(sc)
    minima = [c for c in first.candidates if c.status in ("optimal", "acceptable")]
    moved = sc.model_copy(deep=True)
    car = moved.obstacle("static_car_3")
    car.position = (car.position[0], car.position[1] + dy)
    step = follow(moved, first)
    best = min(fine_j1(moved, c.trajectory.controls) for c in minima)
    assert fine_j1(moved, step.level1.controls) <= best * 1.02
    again = follow(moved, step)
    assert len(again.candidates) == len(step.candidates) > 1  # carried through


def test_follow_of_another_structure_is_a_full_plan() -> None:
    sc = street(CAR_AND_PEDESTRIAN)
    first = plan(sc, options=GENEROUS)
    more = street([*CAR_AND_PEDESTRIAN, *({"id": f"p{i}", "kind": "pedestrian", "position": [18.0 + i, -2.5]}
                                          for i in range(3))])
    res = follow(more, first, options=GENEROUS)
    assert res.info["phase"] == "converged"
    assert res.info["global_stage"]["profiles_evaluated"] > 0


def test_zero_severity_obstacles_keep_their_slots_when_asked() -> None:
    sc = street(CAR_AND_PEDESTRIAN)
    zero = sc.model_copy(deep=True)
    zero.obstacles[1].severity = 0.0
    pruned = plan(zero, options=GENEROUS)
    kept = plan(zero, options=PlannerOptions(time_budget_s=300.0, keep_zero_severity=True))
    assert pruned.info["planned_obstacles"] == ["car"]
    assert sorted(kept.info["planned_obstacles"]) == ["car", "ped"]
    assert kept.J1_level1 == np.float64(kept.J1_level1)  # a number, and the same problem size as C > 0
    full = plan(sc, options=PlannerOptions(time_budget_s=300.0, keep_zero_severity=True))
    assert kept.info["slots"] == full.info["slots"]


def test_level2_at_the_floor_keeps_the_bound_and_smooths_the_level1_path() -> None:
    """J1* = 0 (the car can be passed): level 2 minimises J2 among the contact-free paths.

    The bound of eq. (16) is then the absolute floor, where J1 is flat inside the feasible set and
    steep at the edge of every fuzzy band; level 2 is never rougher than level 1 nor above the
    bound, and the plan says which solver gave it.
    """
    sc = street([{"id": "car", "kind": "car", "position": [16.0, 0.0]}])
    res = plan(sc, options=GENEROUS)
    floor = GENEROUS.epsilon_floor * transcribe(sc, GENEROUS).j1_ref
    assert res.J1_level1 <= floor
    assert res.status in ("optimal", "acceptable")
    assert res.info["level2_solver"] in ("stages", "stages, then ipopt")
    assert res.J1_level2 <= (res.J1_level1 + res.info["epsilon_abs"]) * (1 + 1e-4)
    dt = sc.horizon.duration / sc.horizon.steps
    assert j2(res.level2.controls[:, 1], dt) <= j2(res.level1.controls[:, 1], dt) + 1e-9
    ipopt = plan(sc, options=dataclasses.replace(GENEROUS, local_solver="ipopt"))
    assert ipopt.info["level2_solver"] == "ipopt"


def test_replans_reuse_the_global_stage_of_the_same_ego(scenario1: Scenario) -> None:
    """A re-plan after a drag reuses the global stage's roll-outs (same answer as a fresh cache)."""
    cache = ProblemCache()
    first = plan(scenario1, options=GENEROUS, cache=cache)
    assert first.timing["global_stage_reused_paths"] == 0
    moved = _moved(scenario1, "static_car_3", 0.0, 1.0)  # the largest contributor, dragged 1 m
    again = plan(moved, previous=first, options=GENEROUS, cache=cache)
    assert again.J1_level1 > GENEROUS.epsilon_floor * transcribe(moved, GENEROUS).j1_ref  # J1* > 0: the stage runs
    assert again.timing["global_stage_reused_paths"] > 0
    fresh = plan(moved, previous=first, options=GENEROUS, cache=ProblemCache())
    assert fresh.timing["global_stage_reused_paths"] == 0
    assert again.J1_level1 == fresh.J1_level1
    # another ego is another cache; the oldest of more than max_stage_caches egos is dropped
    for speed in (8.0, 9.0, 11.0, 12.0):
        plan(street(CAR_AND_PEDESTRIAN, speed=speed), options=GENEROUS, cache=cache)
    third = plan(moved, previous=first, options=GENEROUS, cache=cache)
    assert third.timing["global_stage_reused_paths"] == 0


def test_a_previous_minimum_at_the_floor_skips_the_global_stage() -> None:
    """The pedestrian dragged 1 m: the previous path still touches nothing (J1 = 0, a global
    minimiser of J1 >= 0), so the re-plan keeps it without a global stage or a level-1 solve."""
    sc = street(CAR_AND_PEDESTRIAN)
    first = plan(sc, options=GENEROUS)
    moved = _moved(sc, "ped", 0.0, -1.0)
    floor = GENEROUS.epsilon_floor * transcribe(moved, GENEROUS).j1_ref
    again = plan(moved, previous=first, options=GENEROUS)
    assert first.J1_level1 <= floor and again.J1_level1 <= floor
    assert "skipped" in again.info["global_stage"] and "global_stage_s" not in again.timing
    assert all(c.iterations == 0 and c.seed.startswith("previous_") for c in again.candidates)
    assert fine_j1(moved, again.level1.controls) <= floor
    assert again.J1_level2 <= (again.J1_level1 + again.info["epsilon_abs"]) * (1 + 1e-4)
    cold = plan(moved, options=GENEROUS, cache=ProblemCache())
    assert cold.J1_level1 <= floor and "skipped" not in cold.info["global_stage"]


def test_a_change_that_touches_no_path_solves_nothing(scenario1: Scenario) -> None:
    """A car far behind the ego moved 1 m: J1 of every previous minimum and of the level-2 path is as
    it was, so they are kept as they are (no iteration at either level) and the plan is the previous one."""
    first = plan(scenario1, options=GENEROUS)
    moved = _moved(scenario1, "moving_car_1", 0.0, 1.0)
    again = plan(moved, previous=first, options=GENEROUS)
    assert [c.iterations for c in again.candidates] == [0] * len(again.candidates)
    assert all(c.seed.startswith("previous_") for c in again.candidates)
    assert again.info["level2_solver"] == ""  # level 2 kept
    assert again.J1_level1 == pytest.approx(first.J1_level1, rel=1e-9)
    np.testing.assert_array_equal(again.level2.controls, first.level2.controls)
    assert again.status == first.status
    cold = plan(moved, options=GENEROUS, cache=ProblemCache())
    assert again.J1_level1 <= cold.J1_level1 * 1.02


def _moved(sc: Scenario, oid: str, dx: float, dy: float) -> Scenario:
    """``sc`` with obstacle ``oid`` (and its timed trajectory) moved by (dx, dy) [m]."""
    return sc.with_obstacle_moved(oid, dx, dy)


# drags after which a re-plan that only followed its previous minima, or added only the stage's
# profiles that beat them, would end above a cold plan: a new class the stage ranks third
# (icy_choice), a better minimum of the same class (crossing_groups), the stage's best class
# refining far below its profile (oncoming_gap, scenario2); and one where the drag blocks the
# previous gap and opens another (gap_parked_row: J1* = 0 again)
HARD_DRAGS = [
    ("stress/icy_choice.json", "static_car", 0.0, 1.0),
    ("stress/crossing_groups.json", "group_a_0", 0.0, 1.0),
    ("stress/oncoming_gap.json", "parked_1", 0.0, 1.0),
    ("scenario2.json", "pedestrian_3", 0.0, 1.0),
    ("stress/gap_parked_row.json", "parked_2", 0.0, 1.0),
]


@pytest.mark.parametrize(("name", "oid", "dx", "dy"), HARD_DRAGS)
def test_a_warm_replan_is_never_worse_than_a_cold_plan(name: str, oid: str, dx: float, dy: float) -> None:
    sc = load_scenario(SCENARIOS / name)
    first = plan(sc, options=GENEROUS)
    moved = _moved(sc, oid, dx, dy)
    warm = plan(moved, previous=first, options=GENEROUS)
    cold = plan(moved, options=GENEROUS, cache=ProblemCache())
    assert any(c.seed.startswith("previous_") for c in warm.candidates) or warm.J1_level1 <= warm.info["epsilon_abs"]
    floor = GENEROUS.epsilon_floor * transcribe(moved, GENEROUS).j1_ref  # differences below it are ties
    assert warm.J1_level1 <= cold.J1_level1 * 1.02 + floor, (warm.message, cold.message)


def test_a_start_at_the_floor_ends_the_level1_search() -> None:
    """The drag blocks the previous gap and the stage finds another with J1 = 0: that start is a
    global minimiser of J1 >= 0, so the previous minima (now in contact) are not solved at all."""
    sc = load_scenario(SCENARIOS / "stress/gap_parked_row.json")
    first = plan(sc, options=GENEROUS)
    # 1.5 m into the road: a braking path of the first plan slipped past it when moved 1.0 m
    moved = _moved(sc, "parked_2", 0.0, 1.5)
    floor = GENEROUS.epsilon_floor * transcribe(moved, GENEROUS).j1_ref
    assert min(fine_j1(moved, c.trajectory.controls) for c in first.candidates) > floor  # every old path hits the car
    warm = plan(moved, previous=first, options=GENEROUS)
    assert warm.J1_level1 <= floor
    assert warm.candidates and all(c.iterations == 0 and c.J1 <= floor for c in warm.candidates)
    assert not any(c.seed.startswith("previous_") for c in warm.candidates)
    assert warm.J1_level2 <= (warm.J1_level1 + warm.info["epsilon_abs"]) * (1 + 1e-4)


def test_a_replan_of_an_unchanged_scene_solves_little() -> None:
    """Nothing moved: the previous minima are still minima, the stage ranks the same classes, so
    the re-plan takes a few iterations (the stage's best start is screened) and the same J1*."""
    sc = load_scenario(SCENARIOS / "scenario1.json")
    first = plan(sc, options=GENEROUS)
    again = plan(sc, previous=first, options=GENEROUS)
    assert again.J1_level1 == pytest.approx(first.J1_level1, rel=1e-3)
    solved = sum(c.iterations for c in again.candidates)
    assert solved <= 2 * len(again.candidates) + PIPELINE_SCREEN, [(c.seed, c.iterations) for c in again.candidates]
    assert sum(c.iterations for c in first.candidates) > solved


@pytest.mark.slow
def test_the_global_stage_uses_the_planners_kernel_settings(tmp_path: Path) -> None:
    """``PlannerOptions.kernel_cache`` holds the global stage's compiled kernels too, and
    ``kernel="sx"`` (no compiled code) keeps the stage in numpy."""
    sc = street([{"id": "car", "kind": "car", "position": [15.0, 0.0]}])
    plan(sc, options=dataclasses.replace(GENEROUS, kernel="sx", kernel_cache=str(tmp_path / "sx")),
         cache=ProblemCache())
    assert not list((tmp_path / "sx").rglob("csplan_gkernel_*"))
    plan(sc, options=dataclasses.replace(GENEROUS, kernel_cache=str(tmp_path / "c")), cache=ProblemCache())
    assert list((tmp_path / "c").rglob("csplan_gkernel_*"))


def test_previous_minima_far_above_the_best_are_not_solved_again(scenario1: Scenario) -> None:
    """The largest contributor dragged 1 m: the best previous minimum falls to a few hundred, the
    two others rise to some 50 000 (80x): those are kept as they are, and J1* is a cold plan's.
    Beside the one minimum followed only starts of classes new to the re-plan are screened."""
    first = plan(scenario1, options=GENEROUS)
    moved = _moved(scenario1, "static_car_3", 0.0, 1.0)
    warm = plan(moved, previous=first, options=GENEROUS)
    previous = [c for c in warm.candidates if c.seed.startswith("previous_") and not c.screened]
    followed = [c for c in previous if c.iterations > 0]
    assert len(followed) == 1 and followed[0].J1 == warm.J1_level1
    kept = [c for c in previous if c.iterations == 0]
    assert kept and all(c.J1 > FAR_WORSENED * warm.J1_level1 for c in kept)
    fresh = [c for c in warm.candidates if not c.seed.startswith("previous_")]
    assert all(c.iterations <= PIPELINE_SCREEN for c in fresh if c.screened)
    cold = plan(moved, options=GENEROUS, cache=ProblemCache())
    assert warm.J1_level1 <= cold.J1_level1 * 1.02


@pytest.mark.parametrize("path", ["tests/data/red_road_squeeze.json", "scenarios/stress/road_oncoming_narrow.json"])
@pytest.mark.slow
def test_a_global_minimum_in_a_class_the_stage_ranks_low_is_found(path: str) -> None:
    """Road scenes where the global minimum lies in the 9th / 10th class the stage ranks (its coarse
    profile at about twice the best one's J1): refining only the three best classes misses it.
    The plan screens the further classes and must be within 2 % of refining every
    class (12) to its minimum."""
    sc = load_scenario(SCENARIOS.parent / path)
    res = plan(sc, options=GENEROUS)
    every = plan(sc, options=dataclasses.replace(GENEROUS, screen_classes=12, refine_classes=12))
    assert res.J1_level1 <= every.J1_level1 * 1.02, (res.message, every.message)
    three = plan(sc, options=dataclasses.replace(GENEROUS, screen_classes=3))
    assert res.J1_level1 <= 0.8 * three.J1_level1  # the case guarded: the three best classes miss it
    assert any(c.screened for c in res.candidates)


def test_a_long_drag_of_replans_keeps_a_bounded_set_of_starts(scenario1: Scenario) -> None:
    """Eight re-plans in a row, each from the one before, as the pointer moves a car across the
    road: the screened starts carried from plan to plan stay at most ``screen_classes``, so a
    plan's candidates never pile up, and each J1* is that of a cold plan of its scene."""
    previous = plan(scenario1, options=GENEROUS)
    opts = GENEROUS
    for step in range(1, 9):
        moved = _moved(scenario1, "static_car_3", 0.0, 0.25 * step)
        previous = plan(moved, previous=previous, options=opts)
        carried = [c for c in previous.candidates if c.screened and c.iterations == 0]
        assert len(carried) <= opts.screen_classes
        assert len(previous.candidates) <= opts.warm_starts + 2 * opts.screen_classes
    cold = plan(moved, options=opts, cache=ProblemCache())
    floor = opts.epsilon_floor * transcribe(moved, opts).j1_ref
    assert previous.J1_level1 <= cold.J1_level1 * 1.02 + floor


@pytest.mark.slow
def test_the_answer_is_a_finished_solve_not_a_stopped_screen() -> None:
    """A random road street where a screened start stops just below (within 1 %) the best
    finished minimum: it must not be the answer, unfinished (status best_effort).  Every screened
    start below the best minimum goes on, so the best candidate is a finished solve."""
    sc = load_scenario(DATA / "road_street_507.json")
    res = plan(sc, options=GENEROUS)
    assert res.status in ("optimal", "acceptable"), res.message
    best = min(res.candidates, key=lambda c: c.J1)
    assert not best.screened and best.status in ("optimal", "acceptable")
    assert all(c.J1 >= best.J1 for c in res.candidates if c.screened)


@pytest.mark.parametrize(("name", "dense"), [("random_street_405", 44210.0), ("random_street_406", 2267.0)])
@pytest.mark.slow
def test_an_answer_that_brakes_then_keeps_its_speed_is_found(name: str, dense: float) -> None:
    """Two seeded random streets (bench/random_streets.py) where the best path brakes for about a
    second and then keeps or regains its speed through a gap: with constant-acceleration families
    only, the global stage and every local solver from its starts end above the dense search of
    bench/global_check.py (``dense``, its J1).  With the switched families
    (GlobalStageOptions.accel_switches) J1* is within 2 % of it."""
    from planner.options import GlobalStageOptions

    sc = load_scenario(DATA / f"{name}.json")
    res = plan(sc, options=GENEROUS)
    assert fine_j1(sc, res.level1.controls) <= 1.02 * dense, res.message
    constant = plan(sc, options=dataclasses.replace(GENEROUS, global_stage=GlobalStageOptions(accel_switches=())))
    assert constant.J1_level1 >= 1.04 * dense  # the case guarded


def test_a_stopped_solve_a_hair_below_a_converged_one_does_not_make_the_answer() -> None:
    """Level-1 minima within TIE_J1 of the least J1 are one tie, and a converged one wins it (a
    red-team crowd scene: a start its iteration cap stopped 8e-6 below a converged one on the same
    path must not make the answer "best_effort").  Beyond the tie the least J1 wins."""
    from planner.runtime.answer import TIE_J1, level1_answer
    from planner.solvers.local import LocalSolution

    u = np.zeros((10, 2))
    x = np.zeros((11, 5))

    def sol(j1: float, status: str) -> LocalSolution:
        return LocalSolution(status, "", u, x, j1, 100, 0.1)  # type: ignore[arg-type]

    floor, regularisation = 1e-3, 1e-4
    stopped, converged = sol(8061.749, "best_effort"), sol(8061.810, "optimal")
    assert level1_answer([stopped, converged], floor, regularisation) is converged
    lower = sol(8061.749 * (1 - 2 * TIE_J1), "best_effort")
    assert level1_answer([lower, converged], floor, regularisation) is lower


def test_the_plan_on_release_after_a_long_drag_is_as_good_as_a_cold_plan() -> None:
    """A drag of follow steps carries minima unsolved; the release's plan must not trust them, and must
    refine what a cold plan refines (scenario 1's parked car dragged 5 m across the road)."""
    sc = load_scenario(SCENARIOS / "scenario1.json")
    step = plan(sc)
    cur = sc
    for _ in range(50):
        cur = cur.model_copy(deep=True)
        car = cur.obstacle("static_car_3")
        car.position = (car.position[0], car.position[1] - 0.1)
        step = follow(cur, step)
    release = plan(cur, previous=step)
    cold = plan(cur)
    assert release.J1_level1 <= cold.J1_level1 * 1.02 + release.info["epsilon_abs"]
