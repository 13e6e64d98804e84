"""SharedPlans: first plans of one scenario are one solve; every caller's future is its own."""

from __future__ import annotations

from concurrent.futures import Future

from app.designer.model import Replanner
from app.designer.seams import SharedPlans
from planner import PlanResult, Scenario

from .conftest import FakePlanner, straight_result


class PoolLike(FakePlanner):
    """Like the service's pool: identical queued requests get the *same* future."""

    def __call__(self, scenario: Scenario, previous: PlanResult | None = None) -> Future[PlanResult]:
        with self.lock:
            for s, f in self.submitted:
                if s == scenario and previous is None and not f.done():
                    return f
        return super().__call__(scenario, previous)


def test_identical_first_plans_are_one_solve(scn1: Scenario) -> None:
    inner = FakePlanner()
    shared = SharedPlans(inner)
    futs = [shared(scn1) for _ in range(10)]
    assert len(inner.submitted) == 1 and shared.solves == 1
    assert len({id(f) for f in futs}) == 10  # each caller its own future
    inner.finish(0)
    assert all(f.result(timeout=1).status == "optimal" for f in futs)
    later = shared(scn1)  # a tab joining later: answered from the kept plan, no solve
    assert later.done() and later.result() is futs[0].result()
    assert len(inner.submitted) == 1


def test_one_caller_cancelling_never_cancels_another(scn1: Scenario) -> None:
    inner = PoolLike()
    shared = SharedPlans(inner)
    a, b = shared(scn1), shared(scn1)
    assert a.cancel()  # tab A moved an obstacle: its first plan is superseded
    assert not inner.submitted[0][1].cancelled()  # the solve goes on for tab B
    inner.finish(0)
    assert b.result(timeout=1).status == "optimal"


def test_a_queued_solve_nobody_waits_for_is_cancelled(scn1: Scenario) -> None:
    inner = FakePlanner()
    shared = SharedPlans(inner)
    a, b = shared(scn1), shared(scn1)
    assert a.cancel() and b.cancel()
    assert inner.submitted[0][1].cancelled()  # the pool's slot is free again
    c = shared(scn1)  # and the next request is a fresh solve, not the cancelled one
    assert len(inner.submitted) == 2 and not c.done()


def test_a_running_solve_of_one_caller_is_not_cancelled(scn1: Scenario) -> None:
    inner = FakePlanner()
    shared = SharedPlans(inner)
    a = shared(scn1)
    inner.start(0)
    assert not a.cancel()  # like an unshared running solve: the caller waits for it
    inner.finish(0)
    assert a.result(timeout=1).status == "optimal"


def test_warm_replans_are_not_shared(scn1: Scenario) -> None:
    inner = FakePlanner()
    shared = SharedPlans(inner)
    prev = straight_result(scn1)
    shared(scn1, prev), shared(scn1, prev)
    assert len(inner.submitted) == 2


def test_failures_reach_every_caller_and_are_not_kept(scn1: Scenario) -> None:
    inner = FakePlanner()
    shared = SharedPlans(inner)
    a, b = shared(scn1), shared(scn1)
    inner.start(0)
    inner.submitted[0][1].set_exception(RuntimeError("solver crashed"))
    for f in (a, b):
        assert isinstance(f.exception(timeout=1), RuntimeError)
    shared(scn1)
    assert len(inner.submitted) == 2  # tried again, not answered with the failure


def test_two_replanners_on_one_pool_both_get_their_first_plan(scn1: Scenario) -> None:
    """The stuck-tab bug: over the pool's shared future, tab A's superseding edit cancelled tab B's
    first plan and B waited for ever."""
    inner = PoolLike()
    shared = SharedPlans(inner)
    ra, rb = Replanner(shared), Replanner(shared)
    ra.request(scn1)
    rb.request(scn1)
    moved = scn1.model_copy(update={"epsilon": 0.05})
    ra.request(moved)  # A edits while the shared first plan is still queued
    for i in range(len(inner.submitted)):
        if not inner.submitted[i][1].done():
            inner.finish(i)
    assert rb.wait_current(5).status == "optimal"
    for i in range(len(inner.submitted)):
        if not inner.submitted[i][1].done():
            inner.finish(i)
    assert ra.wait_current(5).status == "optimal"
    assert ra.state.result is not None and ra.state.generation == 2
