"""Level-1 solves on helper processes (planner.runtime.parallel): the same plan as one process, robust to a
helper that dies."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest

from planner import PlannerOptions, Scenario, load_scenario, plan
from planner.io.commonroad import import_commonroad
from planner.model.scenario import parse_scenario
from planner.result import PlanResult
from planner.runtime.parallel import DEFAULT_POOL, HelperPool
from planner.runtime.problem_cache import DEFAULT_CACHE
from planner.runtime.run import begin
from planner.runtime.tasks import prepare_helpers
from tests.planner.runtime._toy_helper import TASKS, Toy

ROOT = Path(__file__).resolve().parents[3]
OPTS = {w: PlannerOptions(time_budget_s=120.0, workers=w) for w in (1, 2)}


@pytest.fixture
def helpers():
    """The default pool, started and ready, with a record of the jobs its helpers got."""
    if not DEFAULT_POOL.enabled:
        pytest.skip("helpers are off on a single core")
    assert DEFAULT_POOL.start(wait_s=120.0), "the helper processes did not start"
    jobs: list[tuple[int, str]] = []
    DEFAULT_POOL.on_job = lambda pid, task: jobs.append((pid, task))
    yield jobs
    DEFAULT_POOL.on_job = None


def _settled() -> None:
    """Every helper's outstanding answer in (a plan may leave one building its problem, or finishing
    an abandoned solve), so that the next plan may lend them."""
    for h in DEFAULT_POOL.helpers:
        h.collect(None)


def _ready_for(sc: Scenario) -> None:
    """The helpers have built ``sc``'s structure (:func:`prepare_helpers`, as a plan of it does first)."""
    prepare_helpers(begin(sc, OPTS[2], DEFAULT_CACHE))
    _settled()


def _same(a: PlanResult, b: PlanResult) -> None:
    assert a.status == b.status
    assert a.J1_level1 == b.J1_level1
    np.testing.assert_array_equal(a.level1.controls, b.level1.controls)
    np.testing.assert_array_equal(a.level2.controls, b.level2.controls)
    assert [(c.seed, c.J1, c.status, c.iterations) for c in a.candidates] == \
        [(c.seed, c.J1, c.status, c.iterations) for c in b.candidates]


# random_street_405: two screened starts below the best minimum, refined in one batch (the batch must
# not follow ``workers``: the plan must not depend on the cores it ran on)
@pytest.mark.parametrize("name", ["scenarios/scenario1.json", "scenarios/stress/dense_28.json",
                                  "tests/data/random_street_405.json"])
def test_helpers_give_the_plan_of_one_process(helpers, name: str) -> None:
    sc = load_scenario(ROOT / name)
    alone = plan(sc, options=OPTS[1])
    assert not helpers
    _ready_for(sc)
    helpers.clear()
    both = plan(sc, options=OPTS[2])
    assert "prepare" not in {task for _, task in helpers}  # built once, before
    assert helpers, "the cold plan's starts went to no helper"
    _same(alone, both)
    # a re-plan after a drag: its first warm solve runs on a helper during the global stage
    # (the obstacle the path hits: its move changes the minimum)
    moved = sc.with_obstacle_moved(both.top_contributors(1)[0][0], 0.0, 1.0)
    helpers.clear()
    warm_both = plan(moved, previous=both, options=OPTS[2])
    assert "solve" in {task for _, task in helpers}
    warm_alone = plan(moved, previous=alone, options=OPTS[1])
    _same(warm_alone, warm_both)
    assert "level2_ahead" not in warm_alone.timing


def test_a_re_plan_takes_level_2_from_the_helper_while_it_screens(helpers) -> None:
    """scenario 2, its collision partner dragged 1 m: the re-plan's last level-1 solve is one screen
    on the plan's thread; level 2 from the best minimum so far runs on the helper meanwhile, and
    the plan takes it (that minimum stays the best): the level 2 it would have solved itself."""
    sc = load_scenario(ROOT / "scenarios" / "scenario2.json")
    base = plan(sc, options=OPTS[2])
    moved = sc.with_obstacle_moved(base.top_contributors(1)[0][0], 0.0, 1.0)
    _settled()
    helpers.clear()
    warm = plan(moved, previous=base, options=OPTS[2])
    assert [task for _, task in helpers] == ["solve", "level2"]
    assert warm.timing.get("level2_ahead") == 1.0
    alone = plan(moved, previous=plan(sc, options=OPTS[1]), options=OPTS[1])
    assert "level2_ahead" not in alone.timing
    _same(alone, warm)


def test_a_helper_that_dies_costs_only_time(helpers) -> None:
    sc = load_scenario(ROOT / "scenarios" / "scenario2.json")
    alone = plan(sc, options=OPTS[1])
    killed: list[int] = []

    def kill(pid: int, task: str) -> None:  # the helper dies with its first job
        if not killed:
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    DEFAULT_POOL.on_job = kill
    _same(alone, plan(sc, options=OPTS[2]))
    assert killed
    # the pool replaces it: once the new helper has started, plans use it again
    DEFAULT_POOL.on_job = lambda pid, task: helpers.append((pid, task))
    assert DEFAULT_POOL.start(wait_s=120.0)
    assert killed[0] not in DEFAULT_POOL.pids()
    _same(alone, plan(sc, options=OPTS[2]))
    assert helpers and all(pid != killed[0] for pid, _ in helpers)


def test_one_worker_uses_no_helper(helpers) -> None:
    plan(load_scenario(ROOT / "scenarios" / "scenario1.json"), options=OPTS[1])
    assert helpers == []


def test_a_plan_that_raises_gives_its_helper_back(helpers, monkeypatch) -> None:
    import planner.runtime.pipeline as pipeline

    sc = load_scenario(ROOT / "scenarios" / "scenario1.json")
    base = plan(sc, options=OPTS[2])
    moved = sc.with_obstacle_moved(base.top_contributors(1)[0][0], 0.0, 1.0)
    _settled()
    helpers.clear()

    def broken(*args, **kwargs):
        raise RuntimeError("the global stage broke")

    monkeypatch.setattr(pipeline, "run_global_stage", broken)
    with pytest.raises(RuntimeError, match="the global stage broke"):
        plan(moved, previous=base, options=OPTS[2])
    assert helpers, "the re-plan's first warm solve was not sent ahead to a helper"
    monkeypatch.undo()
    for h in DEFAULT_POOL.helpers:  # the helper finishes the abandoned solve: its answer comes in ...
        h.collect(None)
    lent = DEFAULT_POOL.lend(1)  # ... and it is lent again
    DEFAULT_POOL.give_back(lent)
    assert lent, "the helper of the raising plan was never given back"


def test_a_solve_at_j1_zero_ends_the_search_alike_on_one_and_two_processes(helpers) -> None:
    """OSC_PedestrianCollision-1_1_T-1 with the road as a limit: the first of its four starts converges
    at J1 = 0, a global minimiser; the others (one of them runs along the road's edge) are not
    solved, and a helper's answers for starts after it are dropped, so both plans are the same."""
    pytest.importorskip("commonroad")
    data = (ROOT / "tests" / "data" / "commonroad" / "OSC_PedestrianCollision-1_1_T-1.xml").read_bytes()
    sc = import_commonroad(data, name="osc_1", drivable_area="road")
    alone = plan(sc, options=OPTS[1])
    _ready_for(sc)
    helpers.clear()
    both = plan(sc, options=OPTS[2])
    assert helpers, "the cold plan's starts went to no helper"
    _same(alone, both)
    assert alone.status == "optimal"
    assert alone.J1_level1 <= OPTS[1].epsilon_floor * alone.info["objective_ref"]
    assert alone.info["global_stage"]["start_classes"] == 4
    assert [c.status for c in alone.candidates] == ["optimal"]
    # the helper left to finish a start no longer needed is lent again once its answer is in
    for h in DEFAULT_POOL.helpers:
        assert h.collect(None)  # waits for the abandoned start's answer
    lent = DEFAULT_POOL.lend(1)
    assert lent, "the helper stayed busy after its abandoned start was answered"
    DEFAULT_POOL.give_back(lent)


def test_a_helper_builds_a_new_structure_beside_the_plan_and_once(helpers) -> None:
    """A helper's first problem of a structure loads its compiled functions (0.1-0.2 s): the plan
    sends it that problem first, to build beside the plan, and waits for no helper's build; the
    next plan of that structure sends nothing of the kind, and both plans are the one process's."""
    d = load_scenario(ROOT / "scenarios" / "scenario1.json").to_json_dict()
    d["horizon"] = {**d["horizon"], "steps": 29}  # a structure no other test plans
    sc = parse_scenario(d)
    alone = plan(sc, options=OPTS[1])
    _settled()
    helpers.clear()
    first = plan(sc, options=OPTS[2])
    assert [task for _, task in helpers][:1] == ["prepare"]
    assert [task for _, task in helpers].count("prepare") == 1
    _settled()
    helpers.clear()
    second = plan(sc, options=OPTS[2])
    assert helpers and "prepare" not in {task for _, task in helpers}
    _same(alone, first)
    _same(alone, second)


def test_prepare_builds_each_kind_once_and_a_failed_build_is_sent_again() -> None:
    """The pool's rule, on a toy problem: a helper is sent a kind's problem once, and its later tasks
    of that problem use what it built; a build that failed leaves the helper without the problem
    and the kind, so they are sent again."""
    pool = HelperPool(size=1, entry="tests.planner.runtime._toy_helper")
    try:
        assert pool.start(wait_s=120.0)
        helper = pool.helpers[0]
        assert pool.prepare(Toy(1, 7), "nothing", "seven", 1) == 1
        helper.collect(None)
        assert pool.prepare(Toy(2, 7), "nothing", "seven", 1) == 0  # idle, and has the kind
        ahead = pool.submit(TASKS, "value", Toy(1, 7), "the caller's", "a")
        assert ahead is not None and ahead.result() == (7, "a")  # the helper's problem, built once
        # a problem that cannot be built: the helper answers with an error, which clears what it has
        assert pool.prepare(Toy(4, -1), "nothing", "broken", 1) == 1
        helper.collect(None)
        lent = pool.lend(1)
        assert lent == [helper] and helper.run_token is None and not helper.kinds
        pool.give_back(lent)
        assert pool.prepare(Toy(5, 3), "nothing", "seven", 1) == 1  # the kind is sent again
        helper.collect(None)
        ahead = pool.submit(TASKS, "value", Toy(5, 3), "the caller's", "c")
        assert ahead is not None and ahead.result() == (3, "c")
    finally:
        pool.close()
