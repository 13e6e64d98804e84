"""The bounded solve pool: GIL release, queue limit, coalescing, cache, equality with plain plans."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from concurrent.futures import wait

import pytest

from app.pool import PoolFull, SolvePool, failed_result, request_key
from planner import PlannerOptions, PlanResult, Scenario, parse_scenario, plan
from tests.app.api.conftest import street, without_timing

OPTIONS = PlannerOptions(time_budget_s=120.0, workers=1)


def sc(y: float = 0.0) -> Scenario:
    return parse_scenario(street(y=y))


def _cpu_while(work: Callable[[], object]) -> tuple[float, float, int]:
    """Run ``work`` in a thread while this thread spins: (work's CPU seconds, the spinner's CPU
    seconds meanwhile, spins).

    A thread that holds the GIL inside a C call stops every other Python thread for the whole call,
    so the spinner gets next to no CPU; one that releases it leaves both threads runnable, and the
    scheduler shares the cores between them alike however loaded the machine is (CPU time, unlike
    wall-clock gaps, does not count the time another process had the core)."""
    work_cpu: list[float] = []

    def run() -> None:
        t0 = time.thread_time()
        work()
        work_cpu.append(time.thread_time() - t0)

    th = threading.Thread(target=run)
    spins = 0
    c0 = time.thread_time()
    th.start()
    while th.is_alive():
        spins += 1
    th.join()
    return work_cpu[0], time.thread_time() - c0, spins


@pytest.mark.alone
def test_casadi_releases_the_gil_during_an_ipopt_solve() -> None:
    """The finding the pool rests on: threads are enough because IPOPT runs without the GIL."""
    import casadi as ca

    n = 400
    x = ca.SX.sym("x", n)
    f = ca.sum1(100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)  # Rosenbrock chain: ~0.5 s in IPOPT
    solver = ca.nlpsol("gil", "ipopt", {"x": x, "f": f},
                       {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False})
    work, spinner, spins = _cpu_while(lambda: solver(x0=[-1.2] * n))
    assert work > 0.1, "the test solve is too short to tell"
    assert spinner > 0.25 * work, f"another thread ran {spinner:.3f} CPU s beside a {work:.3f} s solve: GIL held"
    assert spins > 1000


@pytest.mark.alone
def test_a_plan_does_not_stall_other_threads() -> None:
    plan(sc(), options=OPTIONS)  # compile outside the measurement
    work, spinner, _ = _cpu_while(lambda: plan(sc(0.05), options=OPTIONS))
    assert spinner > 0.25 * work, f"another thread ran {spinner:.3f} CPU s beside a plan's {work:.3f} s"


class SlowPlan:
    """A plan function that blocks until released (the queue-limit logic, without solver timing)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.calls = 0
        self.lock = threading.Lock()

    def __call__(self, scenario: Scenario, previous: PlanResult | None, options: PlannerOptions) -> PlanResult:
        with self.lock:
            self.calls += 1
        self.release.wait(30)
        return plan(scenario, previous=previous, options=options)


def test_queue_limit_answers_poolfull_at_once_then_recovers() -> None:
    slow = SlowPlan()
    pool = SolvePool(workers=2, queue_limit=3, options=OPTIONS, plan_fn=slow)
    try:
        futures = [pool.submit(sc(0.1 * i)) for i in range(5)]  # 2 running + 3 waiting
        deadline = time.monotonic() + 10
        while slow.calls < 2 and time.monotonic() < deadline:  # both workers have picked one up
            time.sleep(0.005)
        with pytest.raises(PoolFull) as err:
            pool.submit(sc(9.0))
        assert not any(f.done() for f in futures)  # refused at once, not a hang: no place had been freed
        assert err.value.retry_after_s == pool.retry_after_s and err.value.queued == 3
        stats = pool.stats()
        assert (stats.running, stats.queued) == (2, 3)
        slow.release.set()
        done, _ = wait(futures, timeout=60)
        assert len(done) == 5 and all(f.result().status in ("optimal", "acceptable") for f in futures)
        assert pool.submit(sc(9.0)).result(60) is not None  # room again
    finally:
        slow.release.set()
        pool.shutdown()


def test_identical_requests_share_one_solve_and_are_cached() -> None:
    slow = SlowPlan()
    pool = SolvePool(workers=1, queue_limit=0, options=OPTIONS, plan_fn=slow, cache_ttl_s=60)
    try:
        a = pool.submit(sc(0.2))
        b = pool.submit(sc(0.2))  # identical while running: the same future, no PoolFull
        assert a is b
        slow.release.set()
        first = a.result(60)
        c = pool.submit(sc(0.2))
        assert c.done() and c.result() is first and slow.calls == 1
        assert pool.was_cached(sc(0.2)) and not pool.was_cached(sc(0.3))
        assert pool.stats().cache_hits == 2
    finally:
        slow.release.set()
        pool.shutdown()


def test_cache_entries_expire() -> None:
    pool = SolvePool(workers=1, queue_limit=2, options=OPTIONS, cache_ttl_s=1.0)
    try:
        first = pool.submit(sc(0.4)).result(60)
        assert pool.was_cached(sc(0.4))
        time.sleep(1.1)
        assert not pool.was_cached(sc(0.4))
        again = pool.submit(sc(0.4)).result(60)
        assert again is not first and pool.stats().solved == 2
    finally:
        pool.shutdown()


def test_request_key_tells_scenarios_and_options_apart() -> None:
    assert request_key(sc(0.1), OPTIONS) == request_key(parse_scenario(street(y=0.1)), OPTIONS)
    assert request_key(sc(0.1), OPTIONS) != request_key(sc(0.2), OPTIONS)
    assert request_key(sc(0.1), OPTIONS) != request_key(sc(0.1), PlannerOptions(time_budget_s=5.0, workers=1))


def test_pool_results_equal_plain_plans() -> None:
    pool = SolvePool(workers=2, queue_limit=4, options=OPTIONS)
    try:
        scenarios = [sc(0.15 * i) for i in range(4)]
        futures = [pool.submit(s) for s in scenarios]
        got = [without_timing(f.result(120).to_dict()) for f in futures]
    finally:
        pool.shutdown()
    want = [without_timing(plan(s, options=OPTIONS).to_dict()) for s in scenarios]
    assert got == want


def test_shutdown_refuses_new_work() -> None:
    from app.pool import PoolClosed

    pool = SolvePool(workers=1, queue_limit=1, options=OPTIONS)
    pool.shutdown()
    with pytest.raises(PoolClosed):
        pool.submit(sc())


def test_a_failed_plan_keeps_the_scenarios_principle_and_both_measures() -> None:
    sc = parse_scenario(street()).model_copy(update={"principle": "worst_off"})
    d = failed_result(sc, "the solver raised").to_dict(False)
    assert d["status"] == "failed" and d["principle"] == "worst_off"
    m = d["level2"]
    assert set(m["J1_by_obstacle"]) == {o.id for o in sc.obstacles}
    assert m["J1_total"] == pytest.approx(sum(m["J1_by_obstacle"].values()))
    assert m["J1_worst"] == max(m["J1_by_obstacle"].values())


def test_the_cache_tells_previous_plans_of_two_principles_apart() -> None:
    sc = parse_scenario(street())
    previous = plan(sc)
    other = dataclasses.replace(previous, principle="worst_off")
    opts = PlannerOptions()
    assert request_key(sc, opts, previous) != request_key(sc, opts, other)
