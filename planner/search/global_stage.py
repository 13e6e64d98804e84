"""The global stage of level 1: thousands of control profiles rolled out and scored before any local solve.

J1 of eq. (12) has one local minimum per manoeuvre class, and a gap that only a sharp, well-timed
steering profile threads is a narrow basin a handful of seeds can miss.  :func:`global_stage`
evaluates a large structured set of feasible control profiles (controls ``(N, 2)``, piecewise
constant per control interval of the scenario's horizon) at once and keeps the best few of each
distinct manoeuvre class (:mod:`planner.formulation.manoeuvre`) for the local solver to refine:

1. the dynamic programming over a steering grid under a few acceleration families
   (:mod:`planner.search._beam`);
2. the manoeuvre seeds of :mod:`planner.search.seeds` and any extra profiles, made feasible
   (:mod:`planner.search._controls`);
3. the pattern search around the best profile of each of the best classes
   (:mod:`planner.search._polish`);
4. the ranking: the principle's score among the profiles that keep the drivable area, all of
   them first (:mod:`planner.search._road`);
5. at most ``keep_per_class`` profiles of each of the best ``max_classes`` classes, on distinct paths.

Every profile is rolled out and its J1 integrated by :mod:`planner.search._rollout` (eqs. 7–12;
compiled kernels of :mod:`planner.search.global_kernel` where a C compiler works) and scored
through :mod:`planner.search._context`, which reads and fills the
:class:`planner.search.stage_cache.StageCache` when one is passed: a call with the cache returns
exactly what a call without it returns.

Every ranking and pruning (the beam's merge and truncation, the classes polished, the pattern
search's moves, the final ranking) is by the score of the scenario's principle
(:func:`planner.search._context.score_of`): J1 of eq. (12) under ``"total"``, and under
``"worst_off"`` ``J1_worst^(1 - rho) J1^rho``
(:func:`planner.formulation.problem.principle_objective`), so the stage's answer is global under
either; each :class:`Profile` carries both J1 and its score.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from planner.formulation.evaluate import footprint_of, relevant_obstacles
from planner.formulation.manoeuvre import ClassCodes, Manoeuvre
from planner.formulation.problem import worst_term
from planner.model.drivable import FLOOR
from planner.model.scenario import Obstacle, Scenario
from planner.model.vehicle import NU
from planner.options import GlobalStageOptions
from planner.search import global_kernel as _gk
from planner.search._beam import Leaves, beam_search, segment_bounds
from planner.search._context import Scored, StageContext, evaluate_scored
from planner.search._controls import feasible_controls
from planner.search._polish import polish
from planner.search._road import Road, road_rank
from planner.search._rollout import ObstacleKey, Roller, obstacle_key, quadrature_substeps
from planner.search.seeds import Seed, make_seeds, seed_runs, track_offsets
from planner.search.stage_cache import ClassMemo, StageCache


@dataclass(frozen=True)
class Profile:
    """One evaluated control profile.

    ``controls`` (N, 2): acceleration [m/s^2] and steering command [rad] per control interval;
    ``states`` (N + 1, 5) at the interval boundaries; ``J1`` of eq. (12) (the total, whatever the
    principle) by the stage's quadrature [C^2 m^2/s]; ``manoeuvre`` its class; ``source`` the
    family it came from.
    """

    controls: np.ndarray
    states: np.ndarray
    J1: float
    manoeuvre: Manoeuvre
    source: str
    keeps_road: bool = True
    """Whether its roll-out keeps the scenario's drivable area (:class:`planner.search._road.Road`;
    always without one)."""
    score: float = math.nan
    """What the stage ranked it by, the scenario's principle's level-1 objective
    (:func:`planner.formulation.problem.principle_objective` of ``J1`` and the largest of
    ``terms``) [C^2 m^2/s]: ``J1`` itself under ``"total"`` (and where not given); 0 exactly where
    ``J1`` is 0."""
    terms: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    """(obstacles,) each obstacle's term of J1, ``J1_i = C_i^2 int (V_r f_i)^2 dt``, in the order of
    :attr:`GlobalStageResult.obstacle_ids` (the obstacles that can contribute; an obstacle of
    several rows of the roller's table, :meth:`planner.search._rollout.Roller.by_obstacle`, has
    their sum); they sum to ``J1`` up to rounding."""

    def __post_init__(self) -> None:
        if math.isnan(self.score):
            object.__setattr__(self, "score", self.J1)

    @property
    def worst(self) -> float:
        """J1_worst, the largest obstacle's term (:func:`planner.formulation.problem.worst_term`)."""
        return float(worst_term(self.terms)[0])


@dataclass(frozen=True)
class GlobalStageResult:
    """``best``: at most ``keep_per_class`` profiles per class, lowest score (J1 under ``"total"``) first.

    ``profiles_evaluated``: profiles scored; ``seconds``: wall time of the stage; ``substeps``: M,
    the quadrature samples per control interval; ``classes``: distinct classes among the
    classified profiles.
    """

    best: list[Profile]
    profiles_evaluated: int
    seconds: float
    substeps: int
    classes: int
    nodes: int = 0
    """Partial paths (one stretch each) the dynamic programming rolled out and scored."""
    reused: int = 0
    """Of those, the partial paths taken from the :class:`StageCache` (not rolled out again)."""
    obstacle_ids: tuple[str, ...] = ()
    """The obstacles of each :attr:`Profile.terms`, in order: those that can contribute to J1."""
    principle: str = "total"
    """The principle whose score ranked :attr:`best` (the scenario's)."""


def global_stage(scenario: Scenario, options: GlobalStageOptions | None = None,
                 cache: StageCache | None = None) -> GlobalStageResult:
    """Evaluate the structured profile set of ``scenario`` and keep the best few of each class.

    Uses the scenario's horizon (N intervals of ``dt``); returns controls (N, 2) per profile.
    See the module docstring for the steps.  ``cache``: a :class:`StageCache` shared by
    successive calls (e.g. the re-plans of a drag); the result is the one a call without it
    gives, only faster when the ego, the horizon and the options are those of the previous call.
    A cache in use by another call is waited for up to ``options.cache_wait_s``; past it this call
    runs without it.
    """
    options = options or GlobalStageOptions()
    t_start = time.perf_counter()
    if cache is None:
        return _global_stage(scenario, options, None, t_start)
    with cache.held(options.cache_wait_s) as mine:
        return _global_stage(scenario, options, cache if mine else None, t_start)


def _global_stage(scenario: Scenario, options: GlobalStageOptions, cache: StageCache | None,
                  t_start: float) -> GlobalStageResult:
    """:func:`global_stage` with the cache held (or None): the steps of the module docstring."""
    call = _Call.open(scenario, options, cache)
    leaves = beam_search(scenario, call.ctx.roller, options, call.ctx)
    pool = _Pool.of_leaves(leaves).joined(_other_profiles(call))
    tried = 0  # the polish's neighbours
    if options.polish_rounds > 0 and options.polish_profiles > 0:
        polished, tried = _polished(call, pool)
        pool = pool.joined(polished)
    if cache is not None:
        cache.end(set(call.ctx.keys), call.ctx.used, call.ctx.used_profiles)
    kept, classes = _kept(call, pool)
    if cache is not None:
        cache.classes.keep_used(call.keys)
    return GlobalStageResult(kept, pool.size + tried, time.perf_counter() - t_start, call.ctx.roller.m, classes,
                             leaves.nodes, leaves.reused, tuple(o.id for o in call.obstacles), scenario.principle)


@dataclass(frozen=True)
class _Call:
    """One call of :func:`global_stage`: its scenario and options, the obstacles that can
    contribute to J1 and their keys, the evaluation context and the memo of manoeuvre classes."""

    scenario: Scenario
    options: GlobalStageOptions
    obstacles: list[Obstacle]
    ctx: StageContext
    memo: ClassMemo
    keys: list[ObstacleKey]
    """The keys of :attr:`obstacles`, in their order (the context's are its roller's rows': one per part)."""

    @staticmethod
    def open(scenario: Scenario, options: GlobalStageOptions, cache: StageCache | None) -> _Call:
        """The call's obstacles, quadrature (M samples per interval), roller and road, the cache
        begun for its ego, horizon, options and M."""
        ego, hz = scenario.ego, scenario.horizon
        fp = footprint_of(ego)
        obstacles = relevant_obstacles(scenario, fp)
        m = quadrature_substeps(scenario, obstacles, options)
        keys = [obstacle_key(scenario, o) for o in obstacles]
        if cache is not None:
            key = (ego.model_dump_json(), hz.model_dump_json(), dataclasses.replace(options, extra_profiles=None), m)
            cache.begin(key, segment_bounds(hz.steps, options.beam_segments).size - 1)
        kernels = _gk.global_kernels(len(fp.offsets), options.kernel, options.kernel_cache)
        roller = Roller(scenario, obstacles, m, (keys, cache.obstacles) if cache is not None else None, kernels)
        road = Road.of(scenario, roller.centre, options.kernel, options.kernel_cache)
        ctx = StageContext(roller, roller.keys if cache is not None else keys, cache, road=road,
                           principle=scenario.principle)
        # the memo (the cache's, or one for this call) remembers each path's class, so the final
        # ranking classifies only the polished profiles and those new at the cut
        memo = cache.classes if cache is not None else ClassMemo()
        return _Call(scenario, options, obstacles, ctx, memo, keys)

    def classes(self, states: np.ndarray) -> ClassCodes:
        """The manoeuvre classes of the paths ``states`` (P, N + 1, 5) at the horizon's nodes."""
        hz = self.scenario.horizon
        t_nodes = np.arange(hz.steps + 1) * hz.dt
        return self.memo.codes(self.scenario, t_nodes, states, self.obstacles, self.keys, self.options.kernel,
                               self.options.kernel_cache)


@dataclass(frozen=True)
class _Pool:
    """The profiles evaluated so far: controls (P, N, 2), node states (P, N + 1, 5), J1 (P,), the
    largest road constraint ``g`` (P,; <= 0: keeps the drivable area), where each came from, the
    principle's score (P,) and each obstacle's term (P, obstacles; None under ``"total"``, where
    the beam keeps only their sum)."""

    controls: np.ndarray
    states: np.ndarray
    j1: np.ndarray
    road_g: np.ndarray
    sources: list[str]
    score: np.ndarray
    terms: np.ndarray | None

    @staticmethod
    def of_leaves(leaves: Leaves) -> _Pool:
        road_g = leaves.road if leaves.road is not None else np.full(leaves.j1.size, -FLOOR)
        score = leaves.j1 if leaves.score is None else leaves.score
        return _Pool(leaves.controls, leaves.states, leaves.j1, road_g, leaves.sources, score, leaves.terms)

    @staticmethod
    def of_scored(controls: np.ndarray, ev: Scored, sources: list[str]) -> _Pool:
        return _Pool(controls, ev.xs, ev.j1, ev.road, sources, ev.score, ev.terms)

    @property
    def size(self) -> int:
        return int(self.j1.size)

    def joined(self, other: _Pool | None) -> _Pool:
        """This pool and then ``other``'s profiles."""
        if other is None:
            return self
        terms = None if self.terms is None or other.terms is None else np.concatenate([self.terms, other.terms])
        return _Pool(np.concatenate([self.controls, other.controls]), np.concatenate([self.states, other.states]),
                     np.concatenate([self.j1, other.j1]), np.concatenate([self.road_g, other.road_g]),
                     self.sources + other.sources, np.concatenate([self.score, other.score]), terms)

    def scored(self, rows: list[int]) -> Scored:
        """The evaluation of the profiles ``rows``."""
        return Scored(self.j1[rows], self.score[rows], None if self.terms is None else self.terms[rows],
                      self.states[rows], self.road_g[rows])


def _other_profiles(call: _Call) -> _Pool | None:
    """The manoeuvre seeds (``options.seeds``) and ``options.extra_profiles``, made feasible and
    evaluated (None: there are none)."""
    options, hz = call.options, call.scenario.horizon
    extra: list[np.ndarray] = []
    sources: list[str] = []
    if options.seeds:
        for sd in _seeds(call.scenario, call.obstacles, call.ctx.cache, options.kernel, options.kernel_cache):
            extra.append(sd.controls)
            sources.append(f"seed {sd.name}")
    if options.extra_profiles is not None:
        ex = np.asarray(options.extra_profiles, dtype=float).reshape(-1, hz.steps, NU)
        extra += list(ex)
        sources += ["extra"] * ex.shape[0]
    if not extra:
        return None
    controls = feasible_controls(call.scenario, np.stack(extra))
    return _Pool.of_scored(controls, evaluate_scored(call.ctx, controls), sources)


def _polished(call: _Call, pool: _Pool) -> tuple[_Pool, int]:
    """The best profile of each of the best classes (``polish_profiles`` of them, on distinct
    paths, by the principle's score), polished (:func:`planner.search._polish.polish`), and the
    neighbours it tried.

    The polished profiles join the pool beside their originals, so that the classes compete with
    their best profiles.  Under ``worst_off`` the best by J1 follow the best by score
    (:func:`_then`): the worst-off score is flat across the paths that share their worst term,
    and those can fill the first ``classify_top`` with a few classes; and each chosen class's
    best profile by J1 is polished too (:func:`_best_by_j1`), a second start in its basin."""
    options = call.options
    order = np.argsort(road_rank(pool.score, pool.road_g), kind="stable")[: options.classify_top]
    if call.ctx.per_obstacle:
        order = _then(order, np.argsort(road_rank(pool.j1, pool.road_g), kind="stable")[: options.classify_top])
    class_keys = call.classes(pool.states[order]).keys()
    chosen: list[int] = []
    seen: set[int] = set()
    distinct = _Distinct(options.min_separation, options.polish_profiles)
    for r_i, i in enumerate(order):
        if len(chosen) >= options.polish_profiles:
            break
        if int(class_keys[r_i]) not in seen and not distinct.near(pool.states[i]):
            seen.add(int(class_keys[r_i]))
            chosen.append(int(i))
            distinct.add(pool.states[i])
    if call.ctx.per_obstacle:
        chosen += _best_by_j1(pool, order, class_keys, seen, distinct)
    controls, ev, tried = polish(call.scenario, pool.controls[chosen], pool.scored(chosen), call.ctx, options)
    return _Pool.of_scored(controls, ev, [f"polished {pool.sources[c]}" for c in chosen]), tried


def _best_by_j1(pool: _Pool, order: np.ndarray, class_keys: np.ndarray, classes: set[int],
                distinct: _Distinct) -> list[int]:
    """Of the profiles ``order`` (of classes ``class_keys``), the least J1 of each of ``classes``
    that keeps the road where the class's first does, where it is on a path of its own
    (``distinct``, which it joins)."""
    out: list[int] = []
    for c in sorted(classes):
        members = order[class_keys == c]
        members = members[(pool.road_g[members] <= 0.0) == (pool.road_g[members[0]] <= 0.0)]
        i = int(members[np.argmin(pool.j1[members])])
        if not distinct.near(pool.states[i]):
            out.append(i)
            distinct.add(pool.states[i])
    return out


def _then(first: np.ndarray, more: np.ndarray) -> np.ndarray:
    """The indices ``first``, then those of ``more`` not among them (each in its order)."""
    return np.concatenate([first, more[~np.isin(more, first)]])


def _ranked(pool: _Pool, top: int, by: np.ndarray) -> np.ndarray:
    """The ``top`` best profiles of ``pool`` by :func:`planner.search._road.road_rank` of ``by``
    (their score or J1), best first; only those that keep the road where the best does."""
    n_p = pool.size
    top = min(top, n_p)
    rank = road_rank(by, pool.road_g)
    idx = np.argpartition(rank, top - 1)[:top] if top < n_p else np.arange(n_p)
    idx = idx[np.argsort(rank[idx], kind="stable")]
    if idx.size and pool.road_g[idx[0]] <= 0.0:
        idx = idx[pool.road_g[idx] <= 0.0]  # some profile keeps the road: only those are answers
    return idx


def _kept(call: _Call, pool: _Pool) -> tuple[list[Profile], int]:
    """The profiles the stage returns: of the best ``classify_top`` by score (:func:`_ranked`; under
    ``worst_off`` the best ``classify_top`` by J1 after them, :func:`_then`), at most
    ``keep_per_class`` of each of the first ``max_classes`` classes, each leaving every profile
    kept before it by more than ``min_separation`` somewhere; and the classes among them."""
    options = call.options
    idx = _ranked(pool, options.classify_top, pool.score)
    if call.ctx.per_obstacle:
        idx = _then(idx, _ranked(pool, options.classify_top, pool.j1))
    states = pool.states[idx]
    codes = call.classes(states)
    class_keys = codes.keys()
    chosen: list[int] = []  # (rows of idx)
    kept_paths = _Distinct(options.min_separation, 16)
    per_class: dict[int, int] = {}
    for r in range(idx.size):
        c = int(class_keys[r])
        if c not in per_class and len(per_class) >= options.max_classes:
            continue
        if per_class.get(c, 0) >= options.keep_per_class:
            continue
        if kept_paths.near(states[r]):
            continue  # another profile kept already follows (almost) the same path
        per_class[c] = per_class.get(c, 0) + 1
        kept_paths.add(states[r])
        chosen.append(r)
    terms = _terms_of(call, pool, idx[chosen])
    kept = [Profile(pool.controls[p].copy(), states[r].copy(), float(pool.j1[p]), codes.manoeuvre(r), pool.sources[p],
                    bool(pool.road_g[p] <= 0.0), float(pool.score[p]), terms[k])
            for k, (r, p) in enumerate(zip(chosen, idx[chosen].tolist(), strict=True))]
    return kept, int(np.unique(class_keys).size)


def _terms_of(call: _Call, pool: _Pool, rows: np.ndarray) -> np.ndarray:
    """(len(rows), obstacles) each obstacle's term of J1 of the pool's profiles ``rows``: the pool's
    where it keeps them (``worst_off``), else (``"total"``, whose beam keeps only the sums) from a
    roll-out of those few profiles without the cache (which they leave as it is)."""
    if pool.terms is not None:
        return np.asarray(pool.terms[rows])
    roller = call.ctx.roller
    if rows.size == 0 or not call.keys:
        return np.zeros((rows.size, roller.n_obstacles))
    xs, smp = roller.prepared(np.repeat(roller.x0[None], rows.size, axis=0), pool.controls[rows])
    return call.ctx.obstacle_terms(roller.sums(smp, np.arange(1, roller.n * roller.m + 1), roller.m))


class _Distinct:
    """Paths kept so far, to test whether another one follows (almost) the same path."""

    def __init__(self, tol: float, capacity: int) -> None:
        self.tol = tol
        self.xy: np.ndarray | None = None
        self.n = 0
        self.capacity = capacity

    def near(self, path: np.ndarray) -> bool:
        """Whether ``path`` (N + 1, 5) stays within ``tol`` [m] of a kept path all along."""
        if self.xy is None or self.n == 0:
            return False
        d = self.xy[: self.n] - path[:, :2]
        return bool(np.any(np.max(d[..., 0] ** 2 + d[..., 1] ** 2, axis=1) < self.tol**2))

    def add(self, path: np.ndarray) -> None:
        if self.xy is None or self.n == self.xy.shape[0]:
            grown = np.empty((max(self.capacity, 2 * self.n), path.shape[0], 2))
            if self.xy is not None:
                grown[: self.n] = self.xy[: self.n]
            self.xy = grown
        self.xy[self.n] = path[:, :2]
        self.n += 1


def _seeds(scenario: Scenario, obstacles: list[Obstacle], cache: StageCache | None, kernel: str = "auto",
           kernel_cache: str | None = None) -> list[Seed]:
    """The manoeuvre seeds of :func:`planner.search.seeds.make_seeds` (the same list, tested); with a
    cache, each seed's tracking run (:func:`planner.search.seeds.track_offsets`, which depends on the ego,
    the horizon, its lateral offset and its acceleration only) is made once."""
    if cache is None:
        return make_seeds(scenario, obstacles, kernel=kernel, kernel_cache=kernel_cache)
    runs = [(name, (off, acc)) for name, off, acc in seed_runs(scenario, obstacles)]
    missing = list(dict.fromkeys(r for _, r in runs if r not in cache.seeds))
    if missing:
        u, x = track_offsets(scenario, [r[0] for r in missing], [r[1] for r in missing], kernel=kernel,
                             kernel_cache=kernel_cache)
        cache.seeds.update({r: (u[i], x[i]) for i, r in enumerate(missing)})
    return [Seed(name, *cache.seeds[r]) for name, r in runs]
