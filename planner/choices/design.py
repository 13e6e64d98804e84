"""Pairs of planned paths to choose between, and the questionnaire that holds them.

The pool: paths planned on one scenario under different severity tables (each group's constant
spread over a factor :data:`SPAN` either side of the stated ratios), with every local minimum the
global search found on the way.  A pair is kept when its two paths look different, neither is no
worse for every group (not dominated), and its indifference boundary crosses the prior's plausible
ratios (near a boundary where the optimal path changes).

A fixed questionnaire takes the pairs that split the prior's draws into the most distinct answer
patterns (the most a consistent chooser's answers can tell); an adaptive one issues, one at a time,
the pair whose answer the current estimate is least sure of (the largest expected information).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planner.choices.groups import (
    Grouping,
    fixed_j1,
    resolve_groups,
    severity_by_group,
    unit_severity_integrals,
)
from planner.choices.model import (
    ChoiceData,
    Estimate,
    answer_weights,
    fit,
    j1_gap,
    posterior_mode,
    posterior_sample,
    prior_samples,
    typical_tau,
)
from planner.formulation.manoeuvre import classify
from planner.model.scenario import Scenario
from planner.options import PlannerOptions
from planner.result import PlanResult, Trajectory
from planner.runtime.pipeline import plan
from planner.studies.sweep_cells import planner_options

SPAN = 12.0
"""The pool's tables put each group's ratio up to this factor either side of the stated one."""
PLANS_PER_GROUP = 15
MIN_PLANS, MAX_PLANS = 12, 40
SEPARATION = 0.5
"""Two paths of a pair are at least this far apart [m] at some time (else they look the same)."""
DOMINANCE_TOL = 1e-3
"""A group's integrals closer than this share of the pool's largest for that group count as equal."""
BOUNDARY_SHARE = 0.02
"""A pair is kept when at least this share of the prior's draws prefer each of its paths."""
DESIGN_DRAWS = 2048
ADAPTIVE_DRAWS = 8192
MIN_DRAWS = 256
REFINE_MIN_STEP, REFINE_MAX_STEP = math.log(1.15), math.log(3.0)
"""Half the distance [ln units] between the two tables of a refinement: half the posterior's
standard deviation along the axis, within these bounds."""
CHECK_EVERY = 4
"""Every fourth pair of an adaptive questionnaire checks consistency: its answer is one the earlier
answers already predict (at :data:`CHECK_CERTAINTY`).  Without such pairs any run of answers, even
random ones, fits some constants, since each pair is asked where the estimate is unsure."""
CHECK_CERTAINTY = 0.97
MAX_PAIRS = 60


@dataclass(frozen=True)
class PathOption:
    """One path of the pool: its trajectory, manoeuvre, ``S_k`` per group and ``F`` (see groups)."""

    trajectory: Trajectory
    manoeuvre: str
    severity_by_group: Mapping[str, float]
    fixed_j1: float

    def to_dict(self) -> dict[str, Any]:
        return {"trajectory": self.trajectory.to_dict(), "manoeuvre": self.manoeuvre,
                "severity_by_group": dict(self.severity_by_group), "fixed_j1": self.fixed_j1}

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> PathOption:
        return PathOption(Trajectory.from_dict(d["trajectory"]), str(d["manoeuvre"]),
                          {k: float(v) for k, v in d["severity_by_group"].items()}, float(d["fixed_j1"]))


@dataclass(frozen=True)
class Pair:
    """An issued pair: path ``a`` and path ``b`` of the pool, by index."""

    pair_id: str
    a: int
    b: int


def table_for(scenario: Scenario, grouping: Grouping, constants: Mapping[str, float]) -> Scenario:
    """``scenario`` with every member of each group at the group's constant."""
    out = scenario.model_copy(deep=True)
    for g, members in grouping.members.items():
        for oid in members:
            out.obstacle(oid).severity = float(constants[g])
    return out


def pool_tables(grouping: Grouping, count: int) -> list[dict[str, float]]:
    """``count`` tables: the stated one; each group alone at :data:`SPAN` ^ (±1/3, ±1) of its stated
    ratio; then quasi-random ratios within :data:`SPAN` of the stated ones for the rest."""
    from scipy.stats import qmc

    base = {g: max(grouping.stated[g], 1e-3) for g in grouping.groups}
    tables = [dict(base)]
    for g in grouping.estimated:
        tables += [{**base, g: base[g] * SPAN ** e} for e in (-1 / 3, 1 / 3, -1.0, 1.0)]
    dims = len(grouping.estimated)
    rest = max(0, count - len(tables))
    for row in qmc.Halton(dims, scramble=True, seed=1).random(rest) if rest else []:
        tables.append({**base, **{g: base[g] * SPAN ** (2.0 * x - 1.0)
                                  for g, x in zip(grouping.estimated, row, strict=True)}})
    return tables[:max(count, 1)]


def _option(scenario: Scenario, grouping: Grouping, trajectory: Trajectory) -> PathOption:
    per = unit_severity_integrals(scenario, trajectory)
    label = classify(scenario, trajectory.t, trajectory.states, obstacles=scenario.obstacles).label
    return PathOption(trajectory, label, severity_by_group(grouping, per), fixed_j1(grouping, per))


def _paths_of(result: PlanResult) -> list[Trajectory]:
    if result.status == "failed":
        return []
    return [result.level2] + [c.trajectory for c in result.candidates if c.status != "failed"]


def _columns(options: Sequence[PathOption], groups: Sequence[str]) -> np.ndarray:
    """Each option's ``S_k`` in ``groups`` order and its ``F`` as the last column."""
    return np.array([[o.severity_by_group[g] for g in groups] + [o.fixed_j1] for o in options],
                    dtype=float).reshape(len(options), len(groups) + 1)


def _distinct(options: list[PathOption], groups: Sequence[str], kept: Sequence[PathOption] = ()) -> list[PathOption]:
    """The options whose integrals differ from every earlier one and from ``kept`` (by more than
    :data:`DOMINANCE_TOL` of each column's scale)."""
    if not options:
        return []
    every = _columns([*kept, *options], groups)
    tol = DOMINANCE_TOL * np.maximum(every.max(axis=0), 1e-12)
    rows = list(every[:len(kept)])
    out = []
    for o, row in zip(options, every[len(kept):], strict=True):
        if not rows or np.all(np.any(np.abs(np.asarray(rows) - row) > tol, axis=1)):
            rows.append(row)
            out.append(o)
    return out


def path_pool(scenario: Scenario, grouping: Grouping, plans: int, options: PlannerOptions | None = None,
              progress: Callable[[int, int], None] | None = None) -> list[PathOption]:
    """The distinct paths of ``plans`` plans of ``scenario`` under :func:`pool_tables`, each warm
    from the one before."""
    opts = planner_options(options)
    previous: PlanResult | None = None
    found: list[PathOption] = []
    tables = pool_tables(grouping, plans)
    for i, table in enumerate(tables):
        sc = table_for(scenario, grouping, table)
        previous = plan(sc, previous=previous, options=opts)
        found += [_option(scenario, grouping, tr) for tr in _paths_of(previous)]
        if progress is not None:
            progress(i + 1, len(tables))
    return _distinct(found, grouping.groups)


def _matrix(pool: Sequence[PathOption], groups: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    s = np.array([[o.severity_by_group[g] for g in groups] for o in pool], dtype=float).reshape(len(pool), len(groups))
    return s, np.array([o.fixed_j1 for o in pool], dtype=float)


def _pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(n, k=1)
    return i, j


def candidate_pairs(pool: Sequence[PathOption], grouping: Grouping, c_ref: float) -> list[tuple[int, int]]:
    """Pairs of the pool that look different (:data:`SEPARATION`), trade groups (neither path is no
    worse for every group) and whose indifference boundary the prior's draws straddle
    (:data:`BOUNDARY_SHARE`)."""
    if len(pool) < 2:
        return []
    cols = _columns(pool, grouping.groups)
    tol = DOMINANCE_TOL * np.maximum(cols.max(axis=0), 1e-12)
    i, j = _pair_indices(len(pool))
    d = cols[j] - cols[i]
    trade = np.any(d > tol, axis=1) & np.any(d < -tol, axis=1)
    xy = np.stack([o.trajectory.states[:, :2] for o in pool])  # (paths, nodes, 2)
    apart = np.max(np.hypot(*(xy[j] - xy[i]).transpose(2, 0, 1)), axis=1) >= SEPARATION
    i, j, d = i[trade & apart], j[trade & apart], d[trade & apart]
    draws = prior_samples(len(grouping.estimated), DESIGN_DRAWS, seed=2)
    share = np.mean(j1_gap(draws, ChoiceData(d[:, :-1], d[:, -1], np.zeros(len(d)), c_ref, 1.0)) > 0, axis=0)
    keep = (share >= BOUNDARY_SHARE) & (share <= 1 - BOUNDARY_SHARE)
    return [(int(a), int(b)) for a, b in zip(i[keep], j[keep], strict=True)]


def _entropy(codes: np.ndarray) -> float:
    _, counts = np.unique(codes, return_counts=True)
    p = counts / counts.sum()
    return float(-np.sum(p * np.log(p)))


def design_pairs(pool: Sequence[PathOption], grouping: Grouping, candidates: Sequence[tuple[int, int]],
                 count: int, c_ref: float) -> list[tuple[int, int]]:
    """``count`` candidates chosen greedily to split the prior's draws into the most distinct
    patterns of deterministic answers (a fixed design)."""
    draws = prior_samples(len(grouping.estimated), DESIGN_DRAWS, seed=3)
    s, f = _matrix(pool, grouping.groups)
    prefers = np.empty((len(candidates), len(draws)), dtype=bool)
    for n, (i, j) in enumerate(candidates):
        data = ChoiceData((s[j] - s[i])[None, :], np.array([f[j] - f[i]]), np.zeros(1), c_ref, 1.0)
        prefers[n] = j1_gap(draws, data)[:, 0] > 0
    codes = np.zeros(len(draws), dtype=np.int64)
    chosen: list[int] = []
    for _ in range(min(count, len(candidates))):
        best, best_h = -1, -1.0
        for n in range(len(candidates)):
            if n in chosen:
                continue
            h = _entropy(codes * 2 + prefers[n])
            if h > best_h + 1e-12:
                best, best_h = n, h
        chosen.append(best)
        codes = (codes * 2 + prefers[best]) % (2 ** 61 - 1)
    return [candidates[n] for n in chosen]


@dataclass(frozen=True)
class Questionnaire:
    """A scenario's pool of paths, its candidate pairs and the pairs issued so far.

    Everything a service stores (:meth:`to_dict`); answers are kept by the caller, by ``pair_id``.
    """

    grouping: Grouping
    pool: tuple[PathOption, ...]
    candidates: tuple[tuple[int, int], ...]
    issued: tuple[Pair, ...]
    size: int
    adaptive: bool
    tau0: float
    scenario: Mapping[str, Any] = field(default_factory=dict)
    """The scenario's JSON: an adaptive questionnaire plans new paths on it."""
    seed: int = 0
    info: Mapping[str, Any] = field(default_factory=dict)

    @property
    def reference(self) -> str:
        return self.grouping.reference

    @property
    def c_ref(self) -> float:
        return float(self.grouping.stated[self.grouping.reference])

    def pair(self, pair_id: str) -> Pair:
        for p in self.issued:
            if p.pair_id == pair_id:
                return p
        raise KeyError(pair_id)

    def pair_dict(self, pair: Pair) -> dict[str, Any]:
        """The pair as the REST service gives it: ``{"pair_id", "a": {...}, "b": {...}}``."""
        return {"pair_id": pair.pair_id, "a": self.pool[pair.a].to_dict(), "b": self.pool[pair.b].to_dict()}

    def data(self, answers: Mapping[str, str]) -> ChoiceData:
        """The answered issued pairs in the model's terms (answers to unknown pairs are ignored)."""
        s, f = _matrix(self.pool, self.grouping.groups)
        rows = [(p, answers[p.pair_id]) for p in self.issued if p.pair_id in answers]
        diff = np.array([s[p.b] - s[p.a] for p, _ in rows], dtype=float).reshape(len(rows), s.shape[1])
        fixed = np.array([f[p.b] - f[p.a] for p, _ in rows], dtype=float)
        return ChoiceData(diff, fixed, answer_weights([c for _, c in rows]), self.c_ref, self.tau0)

    def to_dict(self) -> dict[str, Any]:
        return {"grouping": self.grouping.to_dict(), "pool": [o.to_dict() for o in self.pool],
                "candidates": [list(c) for c in self.candidates],
                "issued": [[p.pair_id, p.a, p.b] for p in self.issued], "size": self.size,
                "adaptive": self.adaptive, "tau0": self.tau0, "scenario": dict(self.scenario), "seed": self.seed,
                "info": dict(self.info)}

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> Questionnaire:
        return Questionnaire(
            Grouping.from_dict(d["grouping"]), tuple(PathOption.from_dict(o) for o in d["pool"]),
            tuple((int(a), int(b)) for a, b in d["candidates"]),
            tuple(Pair(str(p), int(a), int(b)) for p, a, b in d["issued"]), int(d["size"]), bool(d["adaptive"]),
            float(d["tau0"]), dict(d.get("scenario", {})), int(d.get("seed", 0)), dict(d.get("info", {})),
        )


def _issue(q: Questionnaire, index_pair: tuple[int, int], rng: random.Random) -> Pair:
    """A pair with its two paths in random order (no side is favoured), numbered in issue order."""
    i, j = index_pair
    if rng.random() < 0.5:
        i, j = j, i
    return Pair(f"p{len(q.issued) + 1}", i, j)


def make_questionnaire(scenario: Scenario, pairs: int = 12, groups: Sequence[str] | None = None,
                       adaptive: bool = False, options: PlannerOptions | None = None, seed: int = 0,
                       progress: Callable[[int, int], None] | None = None) -> Questionnaire:
    """Plan the pool, find the candidate pairs and issue the first pairs (all ``pairs`` of a fixed
    questionnaire; the first of an adaptive one).  Raises :class:`planner.errors.ScenarioError` for
    groups the scenario does not have, and ``ValueError`` when the scenario offers no trade."""
    if not 1 <= pairs <= MAX_PAIRS:
        raise ValueError(f"pairs: {pairs} is not between 1 and {MAX_PAIRS}")
    grouping = resolve_groups(scenario, groups)
    plans = min(MAX_PLANS, max(MIN_PLANS, PLANS_PER_GROUP * len(grouping.estimated)))
    pool = path_pool(scenario, grouping, plans, options, progress)
    c_ref = float(grouping.stated[grouping.reference])
    cands = candidate_pairs(pool, grouping, c_ref)
    if not cands:
        raise ValueError(
            f"the scenario {scenario.name!r} offers no choice between {', '.join(grouping.groups)}: every pair of its "
            f"{len(pool)} planned paths either looks the same or is no worse for every group")
    s, f = _matrix(pool, grouping.groups)
    diff = np.array([s[j] - s[i] for i, j in cands])
    tau0 = typical_tau(diff, np.array([f[j] - f[i] for i, j in cands]), c_ref)
    q = Questionnaire(grouping, tuple(pool), tuple(cands), (), pairs, adaptive, tau0, scenario.to_json_dict(), seed,
                      {"plans": plans, "pool": len(pool), "candidates": len(cands)})
    rng = random.Random(seed)
    if adaptive:
        return issue_next(q, {}, options)[0]
    picked = design_pairs(pool, grouping, cands, pairs, c_ref)
    rng.shuffle(picked)
    issued: list[Pair] = []
    for ip in picked:
        issued.append(_issue(replace(q, issued=tuple(issued)), ip, rng))
    return replace(q, issued=tuple(issued))


def posterior_draws(q: Questionnaire, theta: np.ndarray, answers: Mapping[str, str]) -> tuple[np.ndarray, np.ndarray]:
    """Posterior draws of ``(ln r_1 .. ln r_d, ln τ)`` given ``answers`` and their weights
    (:func:`planner.choices.model.posterior_sample` about the mode ``theta``), without the draws of
    negligible weight (those outside 99.9 % of the mass)."""
    draws, w = posterior_sample(q.data(answers), theta, ADAPTIVE_DRAWS, seed=4 + len(answers))
    order = np.argsort(w)[::-1]
    keep = order[:max(MIN_DRAWS, int(np.searchsorted(np.cumsum(w[order]), 0.999)) + 1)]
    return draws[keep], w[keep] / w[keep].sum()


def _weighted_variance(draws: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The variance of each column of ``draws`` under weights ``w`` (..., n): shape (..., d)."""
    total = np.maximum(w.sum(axis=-1, keepdims=True), 1e-300)
    mean = (w @ draws) / total
    return np.asarray((w @ draws ** 2) / total - mean ** 2)


def predicted_certainty(q: Questionnaire, theta: np.ndarray, answers: Mapping[str, str],
                        pending: Sequence[tuple[int, int]]) -> np.ndarray:
    """How sure the posterior is of each pending pair's answer: ``max(P(A), P(B))``."""
    draws, w = posterior_draws(q, theta, answers)
    pa = w @ _preferences(q, draws, pending)
    return np.asarray(np.maximum(pa, 1.0 - pa))


def _preferences(q: Questionnaire, draws: np.ndarray,
                 pending: Sequence[tuple[int, int]]) -> np.ndarray:
    """P(A) of each pending pair for each draw, τ at ``theta``'s: shape (draws, pending)."""
    s, f = _matrix(q.pool, q.grouping.groups)
    diff = np.array([s[j] - s[i] for i, j in pending]).reshape(len(pending), s.shape[1])
    fixed = np.array([f[j] - f[i] for i, j in pending])
    data = ChoiceData(diff, fixed, np.zeros(len(pending)), q.c_ref, q.tau0)
    return np.asarray(0.5 * (1.0 + np.tanh(0.5 * j1_gap(draws[:, :-1], data) * np.exp(-draws[:, -1:]))))


def expected_variance_drop(q: Questionnaire, theta: np.ndarray, answers: Mapping[str, str],
                           pending: Sequence[tuple[int, int]]) -> np.ndarray:
    """For each pending pair, how much its answer is expected to shrink the posterior variance of
    each ln ratio, as the log of the variance before over the expected variance after, summed over
    the groups (for normal marginals, the information the answer gives on each): every group's
    shrinking counts alike, so no ratio is left unpinned while another is pinned ever more finely."""
    draws, w = posterior_draws(q, theta, answers)
    p = _preferences(q, draws, pending)
    ratios = draws[:, :-1]
    now = np.maximum(_weighted_variance(ratios, w), 1e-12)
    wa, wb = (w[:, None] * p).T, (w[:, None] * (1 - p)).T  # (pending, draws)
    pa = wa.sum(axis=1, keepdims=True)
    after = pa * _weighted_variance(ratios, wa) + (1 - pa) * _weighted_variance(ratios, wb)
    return np.asarray(np.sum(np.log(now / np.maximum(after, 1e-12)), axis=1))


def estimate(q: Questionnaire, answers: Mapping[str, str]) -> tuple[Estimate, np.ndarray]:
    """The estimate of ``answers`` (by pair id) to ``q``'s issued pairs, and the mode's parameters."""
    return fit(q.data(answers), q.grouping.groups)


def refine_pool(q: Questionnaire, theta: np.ndarray, answers: Mapping[str, str],
                options: PlannerOptions | None = None) -> Questionnaire:
    """``q`` with the paths of two more plans in its pool, either side of the posterior mean of the
    ln ratios along one principal axis of the posterior (the axes take turns, the widest first):
    the optimal path changes between the two tables, so their pairs ask where the estimate is
    least sure, whichever mix of groups that is."""
    from planner.model.scenario import parse_scenario

    draws, w = posterior_draws(q, theta, answers)
    ratios = draws[:, :-1]
    mean = w @ ratios
    spread = np.atleast_2d(np.cov(ratios.T, aweights=w)) if len(ratios) > 1 else np.eye(ratios.shape[1])
    values, vectors = np.linalg.eigh(spread)
    order = np.argsort(values)[::-1]
    axis = order[len(q.issued) % len(order)]
    half = float(np.clip(0.5 * math.sqrt(max(values[axis], 0.0)), REFINE_MIN_STEP, REFINE_MAX_STEP))
    g = q.grouping
    scenario = parse_scenario(q.scenario)
    found: list[PathOption] = []
    for side in (-1.0, 1.0):
        point = mean + side * half * vectors[:, axis]
        table = {g.reference: q.c_ref, **{name: q.c_ref * math.exp(float(m)) for name, m in zip(g.estimated, point,
                                                                                                strict=True)}}
        result = plan(table_for(scenario, g, table), options=planner_options(options))
        found += [_option(scenario, g, tr) for tr in _paths_of(result)]
    pool = [*q.pool, *_distinct(found, g.groups, q.pool)]
    if len(pool) == len(q.pool):
        return q
    cands = candidate_pairs(pool, g, q.c_ref)
    return replace(q, pool=tuple(pool), candidates=tuple(cands) or q.candidates,
                   info={**q.info, "pool": len(pool), "candidates": len(cands)})


def issue_next(q: Questionnaire, answers: Mapping[str, str], options: PlannerOptions | None = None,
               limit: int | None = None) -> tuple[Questionnaire, Pair | None]:
    """The next pair to answer: the first issued pair without an answer, else (adaptive, fewer than
    ``limit`` issued: ``size`` by default) a new pair: the pool is refined about the current estimate
    (:func:`refine_pool`), and the pending candidate expected to shrink the estimate's uncertainty
    most is issued.  ``None`` when every pair is answered."""
    for p in q.issued:
        if p.pair_id not in answers:
            return q, p
    if not q.adaptive or len(q.issued) >= min(MAX_PAIRS, q.size if limit is None else limit):
        return q, None
    theta, _ = posterior_mode(q.data(answers))
    if answers and q.scenario:
        q = refine_pool(q, theta, answers, options)
    used = {frozenset((p.a, p.b)) for p in q.issued}
    pending = [c for c in q.candidates if frozenset(c) not in used]
    if not pending:
        return q, None
    if (len(q.issued) + 1) % CHECK_EVERY == 0:
        pick = int(np.argmin(np.abs(predicted_certainty(q, theta, answers, pending) - CHECK_CERTAINTY)))
    else:
        pick = int(np.argmax(expected_variance_drop(q, theta, answers, pending)))
    rng = random.Random(q.seed * 1_000_003 + len(q.issued))
    pair = _issue(q, pending[pick], rng)
    return replace(q, issued=(*q.issued, pair)), pair
