"""The global stage (planner.search.global_stage): feasible profiles, a faithful J1, classes, the gaps."""

from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np
import pytest

from planner import Scenario, load_scenario
from planner.formulation.evaluate import fine_j1, fine_states, footprint_of, relevant_obstacles
from planner.formulation.transcription import DRIVABLE_TOL
from planner.model.drivable import drivable_constraints
from planner.model.vehicle import lateral_acceleration, simulate
from planner.options import GlobalStageOptions
from planner.search import global_kernel as _gk
from planner.search._beam import cell_keys
from planner.search._context import StageContext, evaluate, evaluate_road
from planner.search._controls import command_range, feasible_controls, lag_step, steering_caps
from planner.search._road import Road
from planner.search._rollout import Roller, Samples, obstacle_key, prepare_samples, quadrature_substeps
from planner.search.global_stage import GlobalStageResult, _seeds, global_stage
from planner.search.seeds import make_seeds
from planner.search.stage_cache import ClassMemo, StageCache
from tests.conftest import ROOT, SCENARIOS, street

STRESS = SCENARIOS / "stress"


def random_profiles(scenario: Scenario, count: int, seed: int) -> np.ndarray:
    """(count, N, 2) random feasible controls: a random constant acceleration within eq. (13) and a
    steering command interpolated through 7 random knots within the admissible range (the lateral
    limit at the profile's largest speed), so profiles range from gentle to sharp."""
    ego, n = scenario.ego, scenario.horizon.steps
    rng = np.random.default_rng(seed)
    out = np.empty((count, n, 2))
    t = (np.arange(n) + 0.5) / n
    knots = np.linspace(0.0, 1.0, 7)
    for p in range(count):
        a = rng.uniform(*ego.accel_limits)
        v = np.maximum(ego.speed + a * scenario.horizon.duration * t, 0.0)
        accel = np.where(v > 0.0, a, 0.0)
        lo, hi = ego.steering_limits
        if ego.lateral_accel_limit is not None:
            cap = math.atan(ego.lateral_accel_limit * ego.wheelbase / max(float(v.max()), 1e-3) ** 2) * 0.99
            lo, hi = max(lo, -cap), min(hi, cap)
        out[p, :, 0] = accel
        out[p, :, 1] = np.interp(t, knots, rng.uniform(lo, hi, size=knots.size))
    return out


def keeps_road(scenario: Scenario, controls: np.ndarray) -> bool:
    """Whether the fine roll-out (8 RK4 points per interval) of ``controls`` keeps the scenario's
    drivable area: the planner's exact acceptance test (always, without one)."""
    area = drivable_constraints(scenario)
    return area is None or area.check(fine_states(scenario, controls, 8)[1]) <= DRIVABLE_TOL


def _stress_files() -> list[Path]:
    return sorted(STRESS.glob("*.json"))


@pytest.fixture(scope="module")
def stage_results() -> dict[str, tuple[Scenario, GlobalStageResult]]:
    out = {}
    for path in _stress_files():
        if path.name == "reference.json":
            continue
        sc = load_scenario(path)
        out[path.stem] = (sc, global_stage(sc))
    return out


def _check_feasible(sc: Scenario, controls: np.ndarray) -> None:
    ego = sc.ego
    assert np.all(controls[..., 0] >= ego.accel_limits[0] - 1e-12)
    assert np.all(controls[..., 0] <= ego.accel_limits[1] + 1e-12)
    assert np.all(controls[..., 1] >= ego.steering_limits[0] - 1e-12)
    assert np.all(controls[..., 1] <= ego.steering_limits[1] + 1e-12)


def test_every_profile_respects_the_bounds_and_the_lateral_limit() -> None:
    sc = street([{"id": "car", "kind": "car", "position": [20.0, 0.0]}], accel_limits=(-4.0, 1.0))
    res = global_stage(sc, GlobalStageOptions(keep_per_class=1000, max_classes=1000, min_separation=0.0))
    assert res.best
    for p in res.best:
        _check_feasible(sc, p.controls)
        ego = sc.ego
        xs = simulate(np.array([*ego.position, ego.heading, ego.speed, ego.steering]), p.controls,
                      sc.horizon.dt, ego.wheelbase, ego.steering_lag, substeps=8)
        assert np.max(np.abs(xs[:, :2] - p.states[:, :2])) < 0.01  # states follow the controls
        assert np.all(xs[:, 3] >= -1e-9)  # no reversing
        lat = lateral_acceleration(xs[:, 3], xs[:, 4], ego.wheelbase)
        assert np.max(np.abs(lat)) <= ego.lateral_accel_limit + 1e-6  # type: ignore[operator]


def test_profile_counts_and_result_shape(stage_results: dict[str, tuple[Scenario, GlobalStageResult]]) -> None:
    sc, res = stage_results["gap_chicane"]
    assert res.profiles_evaluated >= 1000
    assert res.nodes >= 5000  # partial paths of the dynamic programming over the steering grid
    assert res.seconds > 0.0
    j1 = [p.J1 for p in res.best]
    assert j1 == sorted(j1)
    per_class: dict[object, int] = {}
    for p in res.best:
        assert p.controls.shape == (sc.horizon.steps, 2)
        assert p.states.shape == (sc.horizon.steps + 1, 5)
        per_class[p.manoeuvre] = per_class.get(p.manoeuvre, 0) + 1
    assert max(per_class.values()) <= GlobalStageOptions().keep_per_class
    assert len(per_class) <= GlobalStageOptions().max_classes


@pytest.mark.parametrize("name", ["scenario1.json", "scenario2_child.json", "stress/dense_60.json",
                                  "stress/crossing_groups.json", "stress/gap_chicane.json"])
def test_the_stage_quadrature_agrees_with_the_fine_one(name: str) -> None:
    """The stage's J1 of a profile is a faithful quadrature of eq. (12): within 2 % of ``fine_j1``."""
    sc = load_scenario(SCENARIOS / name)
    obstacles = relevant_obstacles(sc, footprint_of(sc.ego))
    opts = GlobalStageOptions()
    m = quadrature_substeps(sc, obstacles, opts)
    controls = random_profiles(sc, 24, seed=7)
    roller = Roller(sc, obstacles, m, kernels=_gk.global_kernels(len(footprint_of(sc.ego).offsets)))
    j1, _ = evaluate(StageContext(roller, [obstacle_key(sc, o) for o in obstacles], None), controls)
    fine = np.array([fine_j1(sc, u) for u in controls])
    scale = max(float(fine.max()), 1.0)
    assert np.all(np.abs(j1 - fine) <= 0.02 * fine + 1e-6 * scale)
    assert np.count_nonzero(fine > 1e-3 * scale) >= 5  # the check is not vacuous: most profiles collide


def test_far_obstacles_change_nothing() -> None:
    """Pruning: obstacles far from every path add nothing and are never evaluated wrongly."""
    car = {"id": "car", "kind": "car", "position": [20.0, 0.0]}
    far = [{"id": f"far_{i}", "kind": "pedestrian", "position": [15.0 + 3 * i, 60.0]} for i in range(10)]
    a, b = street([car]), street([car, *far])
    ra, rb = global_stage(a), global_stage(b)
    assert [p.J1 for p in ra.best] == pytest.approx([p.J1 for p in rb.best], rel=1e-12)


@pytest.mark.slow
def test_the_stage_is_never_beaten_by_random_profiles(
    stage_results: dict[str, tuple[Scenario, GlobalStageResult]],
) -> None:
    """On every stress scenario, the stage's best profile (re-evaluated with the fine quadrature) is no
    worse than the best of 200 random feasible profiles (on a road scene: those that keep the
    drivable area, as the stage's best does); its own J1 of that profile is faithful."""
    for name, (sc, res) in stage_results.items():
        best = res.best[0]
        assert keeps_road(sc, best.controls), name
        best_fine = fine_j1(sc, best.controls, per_interval=5)
        scale = sc.severity_value(max(sc.obstacles, key=sc.severity_value)) ** 2 * sc.ego.speed**2 * sc.horizon.dt
        # J1 values below 1e-3 of one interval of full contact are noise for the comparison: a timed
        # trajectory moves piecewise linearly, and the jumps of its velocity make every quadrature
        # converge at first order there (fine_j1 itself moves by 2 % from 10 to 40 points per interval)
        assert best.J1 == pytest.approx(best_fine, rel=0.02, abs=1e-3 * scale), name
        # on a road scene, the first 200 of up to 2000 random profiles that keep the road
        pool = random_profiles(sc, 200 if sc.drivable_area == "none" else 2000, seed=11)
        on_road = [u for u in pool if keeps_road(sc, u)][:200]
        assert len(on_road) >= 20, name
        random_j1 = [fine_j1(sc, u, per_interval=5) for u in on_road]
        assert best_fine <= min(random_j1) + 1e-3 * scale, (name, best_fine, min(random_j1))


def _road_scenes() -> list[str]:
    return sorted(p.stem for p in _stress_files() if p.name != "reference.json"
                  and load_scenario(p).drivable_area != "none")


def _on_the_road(name: str) -> Scenario:
    """A stress scenario with the road as a limit: its own, or the street's road and parking strip."""
    sc = load_scenario(STRESS / f"{name}.json")
    return sc if sc.drivable_area != "none" else sc.model_copy(update={"drivable_area": "road"})


@pytest.mark.parametrize("name", ["gap_parked_row", "oncoming_gap", "road_bend", "road_bus_stop_gap",
                                  "road_oncoming_narrow"])
def test_the_stage_returns_profiles_that_keep_the_road(name: str) -> None:
    """On a road scene every profile the stage returns keeps the drivable area (the exact test on a
    fine roll-out, the planner's own acceptance), of several classes; where the best paths off the
    road are cheaper (gap_parked_row's empty bays open onto a car park, oncoming_gap's cheapest
    escape is the sidewalk), the stage still returns road-keeping ones, not those."""
    sc = _on_the_road(name)
    res = global_stage(sc)
    assert len({p.manoeuvre.label for p in res.best}) >= 2
    for p in res.best:
        assert p.keeps_road and keeps_road(sc, p.controls), (name, p.source, p.manoeuvre.label)


def test_the_road_scenes_are_road_scenes() -> None:
    assert {"road_bend", "road_bus_stop_gap", "road_oncoming_narrow"} <= set(_road_scenes())


def test_the_stage_road_constraint_is_the_drivable_formula() -> None:
    """Road.g_max (pruned: only the runs and segments near each other) is the largest ``g`` of
    planner.model.drivable (every segment, every disc) over the stage's samples, and its sign says
    whether the exact test passes there."""
    sc = load_scenario(STRESS / "road_bend.json")
    area = drivable_constraints(sc)
    assert area is not None and len(area.segments) > 20  # a curved road of many lanelet-like borders
    obstacles = relevant_obstacles(sc, footprint_of(sc.ego))
    m = quadrature_substeps(sc, obstacles, GlobalStageOptions())
    roller = Roller(sc, obstacles, m)
    road = Road(area, roller.centre)
    controls = random_profiles(sc, 60, seed=5)
    xs, smp = roller.prepared(np.repeat(roller.x0[None], controls.shape[0], axis=0), controls)
    got = road.g_max(smp, m)
    p = smp.p.astype(float)
    full = np.max(np.stack(area.g(p[..., 0], p[..., 1], p[..., 2])), axis=(0, 2))
    near = full > -0.5  # where g is far below zero the pruning may leave it at -FLOOR
    np.testing.assert_allclose(got[near], full[near], atol=1e-6)
    assert np.all(got[~near] <= 0.0)
    assert 0 < np.count_nonzero(got > 0.0) < controls.shape[0]  # some leave the road, some keep it
    exact = np.array([area.check(p[i, :, :3]) for i in range(controls.shape[0])])
    assert np.all(exact[got <= 0.0] <= 1e-9)
    j1, _, g = evaluate_road(StageContext(roller, [obstacle_key(sc, o) for o in obstacles], None, road=road), controls)
    np.testing.assert_array_equal(g, got)


GAPS = {
    # scenario: (predicate on the sides of the gap class, what it means)
    "gap_chicane": (lambda s: s.get("broken_down") == "left" and s.get("double_parked") != "left",
                    "left of the broken-down car, then not left of the double-parked one"),
    "gap_chicane_mirrored": (lambda s: s.get("broken_down") == "right" and s.get("double_parked") != "right",
                             "the mirror image"),
    "gap_parked_row": (lambda s: s.get("van") != "left" and s.get("parked_2") != "right" and s.get("parked_5") != "left"
                       and "oncoming_bus" not in s,
                       "off the road through the empty bays: not behind the parked car before them, not left of the "
                       "van or of the parked car after them, not beside the oncoming bus"),
}


@pytest.mark.parametrize("name", sorted(GAPS))
def test_the_stage_finds_the_single_gap(name: str) -> None:
    sc = load_scenario(STRESS / f"{name}.json")
    res = global_stage(sc, GlobalStageOptions(keep_per_class=1, max_classes=1000, classify_top=100000,
                                              min_separation=0.0))
    in_gap, _ = GAPS[name]
    best = res.best[0]
    assert in_gap(best.manoeuvre.sides), best.manoeuvre.label
    others = [p.J1 for p in res.best if not in_gap(p.manoeuvre.sides)]
    assert others, "no alternative class was found"
    scale = 20.0**2 * sc.ego.speed**2 * sc.horizon.dt  # one interval of full contact with a car
    assert best.J1 <= 1e-3 * scale
    assert min(others) >= 100.0 * best.J1 + 0.01 * scale  # far below every other class


def test_an_empty_street_and_a_short_horizon() -> None:
    empty = global_stage(street([]))
    assert empty.best and empty.best[0].J1 == 0.0
    assert empty.best[0].manoeuvre.label.startswith("straight")
    short = street([{"id": "car", "kind": "car", "position": [12.0, 0.0]}])
    short = short.model_copy(update={"horizon": short.horizon.model_copy(update={"steps": 3, "duration": 1.5})})
    res = global_stage(short)
    assert res.best[0].controls.shape == (3, 2)
    assert res.best[0].J1 <= min(fine_j1(short, u) for u in random_profiles(short, 50, seed=5)) + 1e-6


def _moved(sc: Scenario, obstacle_id: str, dy: float) -> Scenario:
    """``sc`` with one obstacle moved ``dy`` [m] across the road (a drag in the designer)."""
    return sc.with_obstacle_moved(obstacle_id, 0.0, dy)


def _summary(res: GlobalStageResult) -> list[tuple[float, str, str]]:
    return [(p.J1, p.source, p.manoeuvre.label) for p in res.best]


@pytest.mark.parametrize("kernel", ["auto", "numpy"])
@pytest.mark.parametrize("name, dragged", [("scenario1.json", "bus"), ("stress/crossing_groups.json", None),
                                           ("stress/gap_chicane.json", "double_parked"),
                                           ("stress/road_bus_stop_gap.json", "truck")])
def test_a_cached_replan_gives_the_cold_result(name: str, dragged: str | None, kernel: str) -> None:
    """With a StageCache, a re-plan after a drag reuses roll-outs and terms of J1 and still returns exactly
    what a call without the cache returns (same profiles, same J1), drag after drag; with the compiled
    kernels and with numpy."""
    sc = load_scenario(SCENARIOS / name)
    opts = GlobalStageOptions(kernel=kernel)
    target = dragged or next(o.id for o in sc.obstacles if o.kind.value == "pedestrian")
    cache = StageCache(max_rows=200_000)  # room for all four scenes (the bound is tested below)
    first = global_stage(sc, opts, cache=cache)
    assert first.reused == 0
    assert _summary(first) == _summary(global_stage(sc, opts))
    for dy in (1.0, 1.25, -0.5):
        moved = _moved(sc, target, dy)
        warm, cold = global_stage(moved, opts, cache=cache), global_stage(moved, opts)
        assert _summary(warm) == _summary(cold)
        assert warm.profiles_evaluated == cold.profiles_evaluated and warm.nodes == cold.nodes
        assert warm.reused > 0.3 * warm.nodes  # most partial paths came from the cache
    again = global_stage(sc, opts, cache=cache)  # back where it started: the same paths, all in the cache
    assert _summary(again) == _summary(first)
    assert again.reused == again.nodes


def test_the_cache_is_keyed_by_the_ego_and_bounded() -> None:
    sc = load_scenario(SCENARIOS / "scenario1.json")
    cache = StageCache(max_rows=1500)
    global_stage(sc, cache=cache)
    faster = sc.model_copy(update={"ego": sc.ego.model_copy(update={"speed": sc.ego.speed + 1.0})})
    res = global_stage(faster, cache=cache)
    assert res.reused == 0  # a new ego: nothing could be reused
    assert _summary(res) == _summary(global_stage(faster))
    for dy in (0.5, 1.0, 1.5, 2.0):
        global_stage(_moved(faster, "bus", dy), cache=cache)
        assert sum(t.size for t in cache.levels) <= 1500 + res.nodes  # compacted to the rows of the latest call
        assert len(cache.obstacles) == len(relevant_obstacles(faster, footprint_of(faster.ego)))


def test_the_cached_seeds_are_the_manoeuvre_seeds() -> None:
    sc = load_scenario(SCENARIOS / "scenario2.json")
    obstacles = relevant_obstacles(sc, footprint_of(sc.ego))
    cache = StageCache()
    for _ in range(2):
        got = _seeds(sc, obstacles, cache)
        want = make_seeds(sc, obstacles)
        assert [s.name for s in got] == [s.name for s in want]
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a.controls, b.controls)
            np.testing.assert_array_equal(a.states, b.states)


def test_a_cache_in_use_elsewhere_past_the_wait_is_not_used() -> None:
    """A call that finds the cache still held by another call after its wait runs without it (same
    result, nothing reused)."""
    sc = load_scenario(SCENARIOS / "scenario2.json")
    cache = StageCache()
    global_stage(sc, cache=cache)
    with cache.held():  # another thread's call in progress
        res = global_stage(sc, GlobalStageOptions(cache_wait_s=0.0), cache=cache)
    assert res.reused == 0
    assert _summary(res) == _summary(global_stage(sc))
    assert global_stage(sc, cache=cache).reused > 0  # released: used again


class _SignallingLock:
    """A lock that says when a second caller has come to acquire it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.callers = 0
        self.second_caller = threading.Event()

    def acquire(self, blocking: bool = True, timeout: float = -1) -> bool:
        self.callers += 1
        if self.callers == 2:
            if self._lock.acquire(False):
                return True
            self.second_caller.set()  # it is held: this caller waits (or, without a wait, gives up)
        return self._lock.acquire(blocking, timeout)

    def release(self) -> None:
        self._lock.release()


def test_a_call_waits_for_a_cache_in_use_and_then_reuses_it() -> None:
    """Concurrent plans of one ego share the stage cache: a call that finds it held waits for the
    holder (released by the test once the call has come to the lock) instead of running cold."""
    sc = load_scenario(SCENARIOS / "scenario2.json")
    cache = StageCache()
    global_stage(sc, cache=cache)
    lock = cache._lock = _SignallingLock()  # type: ignore[assignment]
    got: list[GlobalStageResult] = []
    with cache.held() as mine:  # another plan's call in progress
        assert mine
        waiting = threading.Thread(target=lambda: got.append(
            global_stage(sc, GlobalStageOptions(cache_wait_s=600.0), cache=cache)))
        waiting.start()
        assert lock.second_caller.wait(600)
    waiting.join()
    assert got[0].reused > 0
    assert _summary(got[0]) == _summary(global_stage(sc))


# --------------------------------------------------------------------------- compiled kernels


def _kernels_or_skip(sc: Scenario) -> _gk.GlobalKernels:
    kernels = _gk.global_kernels(len(footprint_of(sc.ego).offsets))
    if kernels is None:
        pytest.skip("no C compiler: the stage runs in numpy")
    return kernels


def _rollers(sc: Scenario) -> tuple[Roller, Roller]:
    obstacles = relevant_obstacles(sc, footprint_of(sc.ego))
    m = quadrature_substeps(sc, obstacles, GlobalStageOptions())
    return Roller(sc, obstacles, m, kernels=_kernels_or_skip(sc)), Roller(sc, obstacles, m)


@pytest.mark.parametrize("name", ["scenario1.json", "stress/gap_chicane.json"])
def test_compiled_rollouts_agree_with_numpy(name: str) -> None:
    """The compiled RK4 roll-out (chunks of 16, 4 and 1 intervals) gives the numpy states and Hermite samples
    to rounding, from the initial state and from mid-horizon states, over stretches of any length."""
    sc = load_scenario(SCENARIOS / name)
    compiled, numpy_ = _rollers(sc)
    u = random_profiles(sc, 70, 3)  # 70: a full block of 64 and a partial one
    start = np.repeat(compiled.x0[None], u.shape[0], axis=0)
    for lo, hi in ((0, sc.horizon.steps), (4, 9), (9, 30), (30, 31)):
        xc, sc_ = compiled.rollout(start, u[:, lo:hi])
        xn, sn = numpy_.rollout(start, u[:, lo:hi])
        assert xc.shape == xn.shape and sc_.shape == sn.shape
        np.testing.assert_allclose(xc, xn, rtol=0, atol=1e-9)
        np.testing.assert_allclose(sc_, sn, rtol=0, atol=1e-9)
        # the samples as the severity sums read them, made in one compiled call: float32 of the same
        xp, smp_c = compiled.prepared(start, u[:, lo:hi])
        smp_n = prepare_samples(sn, numpy_.centre, numpy_.m)
        np.testing.assert_array_equal(xp, xc)
        for got, want in ((smp_c.x, smp_n.x), (smp_c.y, smp_n.y), (smp_c.p, smp_n.p), (smp_c.box, smp_n.box)):
            assert got.shape == want.shape and got.dtype == want.dtype == np.float32
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)
        start = xn[:, -1]


@pytest.mark.parametrize("name", ["scenario1.json", "stress/crossing_groups.json", "stress/gap_chicane.json"])
def test_compiled_severity_sums_agree_with_numpy(name: str) -> None:
    """The compiled pruning and cs^2 (single precision, as numpy) give the numpy terms of J1 per path and
    obstacle to 1e-5 of the largest, with the same exact zeros (the beam's ties); a path's terms are the
    same whether its samples sit in a table's rows (the StageCache) or in a batch of their own."""
    sc = load_scenario(SCENARIOS / name)
    compiled, numpy_ = _rollers(sc)
    u = random_profiles(sc, 120, 4)
    _, samples = numpy_.rollout(np.repeat(numpy_.x0[None], u.shape[0], axis=0), u)
    smp = prepare_samples(samples, numpy_.centre, numpy_.m)
    ti = np.arange(1, sc.horizon.steps * numpy_.m + 1)
    a, b = compiled.sums(smp, ti, numpy_.m), numpy_.sums(smp, ti, numpy_.m)
    assert b.max() > 0.0
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-5 * b.max())
    np.testing.assert_array_equal(a == 0.0, b == 0.0)
    rows = np.arange(u.shape[0])[::-3]  # some paths, in another order, read from the full storage
    sub = Samples(smp.x, smp.y, smp.p, smp.box[rows], rows)
    for roller, full in ((compiled, a), (numpy_, b)):
        np.testing.assert_array_equal(roller.sums(sub, ti, numpy_.m), full[rows])


@pytest.mark.parametrize("name", ["scenario1.json", "scenario2.json", "stress/crossing_groups.json",
                                  "stress/gap_chicane.json", "stress/dense_60.json"])
def test_the_compiled_stage_gives_the_numpy_answer(name: str) -> None:
    """Compiled or numpy, the stage keeps the same best profile with the same J1 (to 1e-6).  (Where two
    profiles tie to 1e-9, as on oncoming_gap, rounding may pick either: the J1 is the same.)"""
    sc = load_scenario(SCENARIOS / name)
    _kernels_or_skip(sc)
    got, want = global_stage(sc), global_stage(sc, GlobalStageOptions(kernel="numpy"))
    assert got.best[0].source == want.best[0].source
    assert got.best[0].manoeuvre.label == want.best[0].manoeuvre.label
    assert got.best[0].J1 == pytest.approx(want.best[0].J1, rel=1e-6, abs=1e-9)
    assert got.profiles_evaluated == want.profiles_evaluated


def test_an_unknown_kernel_is_refused() -> None:
    with pytest.raises(ValueError, match="kernel"):
        global_stage(load_scenario(SCENARIOS / "scenario1.json"), GlobalStageOptions(kernel="fast"))
    assert _gk.global_kernels(3, "sx") is None and _gk.global_kernels(3, "numpy") is None


def test_command_range_keeps_the_steering_state_within_its_caps() -> None:
    """Any command of :func:`command_range`, from any state within the caps, ends the interval
    (and so stays, the state being monotone) within them: checked against the fine RK4 roll-out."""
    sc = street([], steering_limits=(-0.55, 0.55))
    ego, dt = sc.ego, sc.horizon.dt
    rng = np.random.default_rng(3)
    lo = -rng.uniform(0.05, 0.5, 200)
    hi = rng.uniform(0.05, 0.5, 200)
    d = rng.uniform(lo, hi)
    cmin, cmax = command_range(sc, d, lo, hi)
    assert np.all(cmin <= cmax) and np.all(cmin >= -0.55) and np.all(cmax <= 0.55)
    assert np.any(cmax > hi + 0.05)  # the lag lets a command exceed the cap of the state
    for c in (cmin, cmax, 0.5 * (cmin + cmax)):
        end = lag_step(sc, d, c)
        assert np.all(end <= hi + 1e-12) and np.all(end >= lo - 1e-12)
        for i in range(0, 200, 40):  # the exact solution against the model's own integration
            x0 = np.array([0.0, 0.0, 0.0, 0.0, d[i]])
            xs = simulate(x0, np.array([[0.0, c[i]]]), dt, ego.wheelbase, ego.steering_lag, substeps=20)
            assert abs(xs[-1, 4] - end[i]) < 1e-8


def test_steering_caps_grow_as_a_braking_profile_slows() -> None:
    sc = street([], lateral_accel_limit=8.0, accel_limits=(-4.0, 1.0), steering_limits=(-0.55, 0.55))
    n = sc.horizon.steps
    braking = sc.ego.speed - 4.0 * sc.horizon.dt * np.arange(n + 1)
    lo, hi = steering_caps(sc, np.maximum(braking, 0.0))
    assert np.all(np.diff(hi) >= 0) and np.all(lo == -hi) and hi[-1] > 2 * hi[0]
    accelerating = sc.ego.speed + 1.0 * sc.horizon.dt * np.arange(n + 1)
    _, hi_acc = steering_caps(sc, accelerating)
    assert np.allclose(hi_acc, hi_acc[-1])  # the cap of the final speed from the start on


def test_a_late_hard_turn_is_found() -> None:
    """A random street where the least-severity path turns hard right as it brakes: the stage must
    find a path below 80 000 (an independent dense search finds 112 000, the planner's whole path
    about 52 000), which takes a steering command beyond the cap at the start speed while the wheels
    turn, more steering as it slows, and the lateral limit kept."""
    sc = load_scenario(ROOT / "tests" / "data" / "random_street_202.json")
    res = global_stage(sc)
    assert res.best[0].J1 < 80_000
    u = res.best[0].controls
    ego = sc.ego
    cap0 = math.atan(ego.lateral_accel_limit * ego.wheelbase / ego.speed**2)  # type: ignore[operator]
    assert np.max(np.abs(u[:, 1])) > 1.5 * cap0
    xs = simulate(np.array([*ego.position, ego.heading, ego.speed, ego.steering]), u,
                  sc.horizon.dt, ego.wheelbase, ego.steering_lag, substeps=8)
    assert np.max(np.abs(lateral_acceleration(xs[:, 3], xs[:, 4], ego.wheelbase))) <= ego.lateral_accel_limit  # type: ignore[operator]


def test_the_class_memo_gives_class_codes() -> None:
    """The StageCache's class memo returns what planner.formulation.manoeuvre.class_codes returns (ids, sides,
    braking), for new paths, repeated ones and after an obstacle moved (only its sides recomputed)."""
    from planner.formulation.manoeuvre import class_codes

    sc = load_scenario(SCENARIOS / "scenario1.json")
    obstacles = relevant_obstacles(sc, footprint_of(sc.ego))
    t = np.arange(sc.horizon.steps + 1) * sc.horizon.dt
    ego = sc.ego
    x0 = np.array([*ego.position, ego.heading, ego.speed, ego.steering])
    u = random_profiles(sc, 40, 9)
    states = np.stack([simulate(x0, c, sc.horizon.dt, ego.wheelbase, ego.steering_lag) for c in u])
    memo = ClassMemo()
    for scene, batch in ((sc, states[:25]), (sc, states[10:]), (sc, states[[3, 3, 30]]),
                         (_moved(sc, "bus", 1.0), states[5:35])):
        obs = relevant_obstacles(scene, footprint_of(scene.ego))
        got = memo.codes(scene, t, batch, obs, [obstacle_key(scene, o) for o in obs])
        want = class_codes(scene, t, batch, obs)
        assert got.obstacle_ids == want.obstacle_ids
        np.testing.assert_array_equal(got.sides, want.sides)
        np.testing.assert_array_equal(got.braking, want.braking)
        memo.keep_used([obstacle_key(scene, o) for o in obs])
    assert len(memo.rows) <= 30 and memo.sides.shape == (len(memo.rows), len(obstacles))


def test_the_cache_keeps_the_road_results_of_its_paths(monkeypatch: pytest.MonkeyPatch) -> None:
    """A re-plan with a StageCache after a drag checks the road only on the paths new to the cache
    (the road is fixed while obstacles move) and still returns the cold result; a changed road on
    the same ego is checked again."""
    sc = load_scenario(STRESS / "road_bus_stop_gap.json")
    checked: list[int] = []
    g_max = Road.g_max

    def counting(self: Road, smp: Samples, chunk: int) -> np.ndarray:
        checked.append(int(smp.box.shape[0]))
        return g_max(self, smp, chunk)

    monkeypatch.setattr(Road, "g_max", counting)
    cache = StageCache()
    global_stage(sc, cache=cache)
    cold_paths = sum(checked)
    checked.clear()
    moved = _moved(sc, "truck", 1.0)
    warm = global_stage(moved, cache=cache)
    assert sum(checked) < 0.5 * cold_paths
    assert _summary(warm) == _summary(global_stage(moved))
    # the same ego on a narrower road: every path is checked against the new road
    narrow = moved.model_copy(deep=True)
    area = next(a for a in narrow.map.areas if a.kind == "road")
    ys = [y for _, y in area.polygon]
    lo, hi = min(ys), max(ys)
    area.polygon = [(x, y + 0.4 if y == lo else y - 0.4 if y == hi else y) for x, y in area.polygon]
    checked.clear()
    got = global_stage(narrow, cache=cache)
    assert sum(checked) >= 0.5 * cold_paths
    assert _summary(got) == _summary(global_stage(narrow))


@pytest.mark.parametrize("dt_steps", [(1.5, 10), (3.0, 30)])
def test_the_beams_commands_keep_the_exact_steering_state_within_its_caps(dt_steps: tuple[float, int]) -> None:
    """The beam ranges each command from the steering state of eq. (11) solved exactly, not from
    its roll-out's one RK4 step per interval (not exact at dt = 0.15 s, lag 0.2 s): every kept
    profile is unchanged by the exact clipping of ``feasible_controls``, and keeps the lateral
    limit on a fine re-simulation."""
    duration, steps = dt_steps
    sc = street([{"id": "ped", "kind": "pedestrian", "position": [10.0, 0.3]},
                 {"id": "car", "kind": "car", "position": [16.0, -1.0]}], speed=8.0)
    sc = sc.model_copy(update={"horizon": sc.horizon.model_copy(update={"duration": duration, "steps": steps})})
    res = global_stage(sc)
    assert res.best
    for prof in res.best:
        assert np.max(np.abs(feasible_controls(sc, prof.controls[None])[0] - prof.controls)) <= 1e-12, prof.source
        _, states = fine_states(sc, prof.controls, 8)
        lat = lateral_acceleration(states[:, 3], states[:, 4], sc.ego.wheelbase)
        assert np.max(np.abs(lat)) <= sc.ego.lateral_accel_limit * (1 + 1e-6), prof.source


@pytest.mark.parametrize("spread", [5, 2**20])
def test_cell_keys_order_rows_as_their_columns_do(spread: int) -> None:
    """The beam merges paths per cell on one packed key: it must order the cells as the four columns
    (family, lateral, heading, steering bins) do, also where the bins are too wide to pack."""
    rng = np.random.default_rng(spread)
    cols = [rng.integers(-spread, spread + 1, 500).astype(float) for _ in range(4)]
    cols[0][:250] = cols[0][250:]  # repeated cells
    key = cell_keys(*cols)
    table = np.stack(cols, axis=1)
    assert np.array_equal(table[np.argsort(key, kind="stable")], table[np.lexsort(cols[::-1])])
    same = (table[:, None, :] == table[None, :, :]).all(axis=2)
    assert np.array_equal(same, key[:, None] == key[None, :])  # one key per cell
