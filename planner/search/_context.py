"""One call's evaluation of profiles (:class:`StageContext`): the roller, the road and the cache together.

Whole profiles and the beam's partial paths are scored here: J1 from their terms per obstacle and
their largest road constraint ``g``, taken from the :class:`planner.search.stage_cache.StageCache`
where it holds them and evaluated (and stored) where it does not.

Every ranking of the stage is by the *score* of the scenario's principle (:func:`score_of`):
J1 itself under ``"total"`` (eq. 12), and under ``"worst_off"``
:func:`planner.formulation.problem.principle_objective` of J1 and the largest obstacle's term.
The terms (per row of the roller's table, per obstacle after
:meth:`planner.search._rollout.Roller.by_obstacle`) do not depend on the principle, so the cache
holds them for both.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.formulation.problem import principle_objective, worst_term
from planner.model.drivable import FLOOR
from planner.search._road import Road
from planner.search._rollout import ObstacleKey, Roller, Samples
from planner.search.stage_cache import PathTable, StageCache, miss_groups

Index = np.ndarray | slice


def _run_or(idx: np.ndarray) -> Index:
    """``idx`` as a slice where it is a run of consecutive indices (a cold call's rows and columns
    are): numpy copies a slice's block many times faster than it gathers or scatters an index array."""
    if idx.size and int(idx[-1]) - int(idx[0]) == idx.size - 1 and (idx.size < 3 or bool(np.all(np.diff(idx) == 1))):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


def _take(a: np.ndarray, rows: Index, cols: Index) -> np.ndarray:
    """``a[rows][:, cols]`` (each a slice or an index array)."""
    out: np.ndarray = a[rows, cols] if isinstance(rows, slice) or isinstance(cols, slice) else a[np.ix_(rows, cols)]
    return out


def _put(a: np.ndarray, rows: Index, cols: Index, vals: np.ndarray) -> None:
    """``a[rows][:, cols] = vals`` in place (each a slice or an index array)."""
    if isinstance(rows, slice) or isinstance(cols, slice):
        a[rows, cols] = vals
    else:
        a[np.ix_(rows, cols)] = vals


@dataclass
class StageContext:
    """One call of :func:`planner.search.global_stage.global_stage`: the roller, the obstacles'
    keys, the road and the cache if any; ``used`` and ``used_profiles`` collect the cache rows the
    call read (per beam level, and of the whole profiles), which the cache keeps at its end."""

    roller: Roller
    keys: list[ObstacleKey]
    cache: StageCache | None
    used: list[np.ndarray] = field(default_factory=list)
    used_profiles: list[np.ndarray] = field(default_factory=list)
    road: Road | None = None
    """The drivable area (None: the scenario has none): profiles that leave it are no answer."""
    principle: str = "total"
    """The scenario's principle (:attr:`planner.model.scenario.Scenario.principle`): what
    :meth:`score` ranks by."""

    @property
    def per_obstacle(self) -> bool:
        """Whether the score needs each obstacle's term (``worst_off``), not only their sum."""
        return self.principle != "total"

    def score(self, j1: np.ndarray, terms: np.ndarray | None) -> np.ndarray:
        """:func:`score_of` under this call's principle."""
        return score_of(self.principle, j1, terms)

    def obstacle_terms(self, row_terms: np.ndarray) -> np.ndarray:
        """(P, number of obstacles) each obstacle's term of J1 of whole profiles from their terms per
        row of the roller's table over every sample but the first, the initial state's added."""
        roller = self.roller
        return roller.by_obstacle(roller.start_terms[None, :] + row_terms)

    def road_g(self, smp: Samples, chunk: int) -> np.ndarray:
        """(P,) the largest road constraint ``g`` of the paths of ``smp`` (:meth:`Road.g_max`;
        -FLOOR without a road)."""
        return np.full(smp.box.shape[0], -FLOOR) if self.road is None else self.road.g_max(smp, chunk)

    def road_rows(self, table: PathTable, rows: np.ndarray, chunk: int) -> np.ndarray:
        """:meth:`road_g` of the paths ``rows`` of ``table``, kept in the table: the road is fixed
        while obstacles move, so a re-plan evaluates only the paths new to it (a path's ``g`` does
        not depend on the others evaluated with it)."""
        if self.road is None:
            return np.full(rows.size, -FLOOR)
        if table.road_key != self.road.key:
            table.road[:] = np.nan
            table.road_key = self.road.key
        held: np.ndarray = table.road[rows]
        miss = np.isnan(held)
        if miss.any():
            sub = rows[miss]
            held[miss] = self.road.g_max(table.samples(sub), chunk)
            table.road[sub] = held[miss]
        return held

    def terms(self, table: PathTable, rows: np.ndarray, ti: np.ndarray, chunk: int) -> np.ndarray:
        """(len(rows), O) terms of J1 of the paths ``rows`` of ``table`` over the samples ``ti``.

        The terms the table holds are taken; the missing ones (paths new to the table, obstacles
        new or moved) are evaluated on the stored samples and stored.
        """
        roller = self.roller
        if not self.keys:
            return np.empty((rows.size, 0))
        cols = table.columns(self.keys)
        # (C order: sums as in a call without cache)
        held: np.ndarray = np.ascontiguousarray(_take(table.terms, _run_or(rows), _run_or(cols)))
        miss = np.isnan(held)
        if not miss.any():
            return held
        # the paths new to the table (every term missing) with every obstacle, the others with the
        # obstacles they miss (after a drag: the moved one); a term depends on its path and its
        # obstacle only, so the grouping changes no number
        for which, which_o in miss_groups(miss):
            sub = roller.table if which_o.size == roller.table.n else roller.table.subset(which_o)
            vals = roller.sums(table.samples(rows[which]), ti, chunk, sub)
            _put(held, _run_or(which), _run_or(which_o), vals)
            _put(table.terms, _run_or(rows[which]), _run_or(cols[which_o]), vals)
        return held


def score_of(principle: str, j1: np.ndarray, terms: np.ndarray | None) -> np.ndarray:
    """(P,) the score the stage ranks profiles (or partial paths) by under ``principle``: ``j1``
    (P,) itself under ``"total"`` (the same array: no number changes), else
    :func:`planner.formulation.problem.principle_objective` of ``j1`` and the largest of ``terms``
    (P, obstacles), each obstacle's term (:func:`planner.formulation.problem.worst_term`).
    0 exactly where ``j1`` is 0 (the terms are >= 0)."""
    if principle == "total":
        return j1
    if terms is None:
        raise ValueError(f"the principle {principle!r} needs each obstacle's term of J1")
    worst, _ = worst_term(terms)
    return np.asarray(principle_objective(j1, worst, principle), dtype=float).reshape(j1.shape)


@dataclass(frozen=True)
class Scored:
    """Whole profiles evaluated (:func:`evaluate_scored`): J1 (P,) of eq. (12), the principle's
    score (P,) (:func:`score_of`), each obstacle's term of J1 (P, obstacles; None under ``"total"``
    where not asked for), node states (P, N + 1, 5) and the largest road constraint ``g`` (P,)."""

    j1: np.ndarray
    score: np.ndarray
    terms: np.ndarray | None
    xs: np.ndarray
    road: np.ndarray


def evaluate(ctx: StageContext, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """J1 (P,) of eq. (12) and node states (P, N + 1, 5) of whole profiles ``controls`` (P, N, 2)."""
    j1, xs, _ = evaluate_road(ctx, controls)
    return j1, xs


def evaluate_road(ctx: StageContext, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """J1 (P,) of eq. (12), node states (P, N + 1, 5) and the largest road constraint ``g`` (P,)
    (:meth:`StageContext.road_g`, <= 0: the profile keeps the drivable area) of whole profiles
    ``controls`` (P, N, 2).

    With a cache, profiles evaluated before (equal controls) are not rolled out again, and only
    the terms of obstacles new since then are evaluated.
    """
    row_terms, xs, road = _evaluate_rows(ctx, controls)
    return ctx.roller.j1_start + row_terms.sum(axis=1), xs, road


def evaluate_scored(ctx: StageContext, controls: np.ndarray, with_terms: bool = False) -> Scored:
    """:func:`evaluate_road` of whole profiles ``controls`` (P, N, 2) with the score of the call's
    principle and, under ``worst_off`` or ``with_terms``, each obstacle's term of J1."""
    row_terms, xs, road = _evaluate_rows(ctx, controls)
    j1 = ctx.roller.j1_start + row_terms.sum(axis=1)
    terms = ctx.obstacle_terms(row_terms) if with_terms or ctx.per_obstacle else None
    return Scored(j1, ctx.score(j1, terms), terms, xs, road)


def _evaluate_rows(ctx: StageContext, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P, O) terms per row of the roller's table over every sample but the first, node states
    (P, N + 1, 5) and the largest road ``g`` (P,) of whole profiles ``controls`` (P, N, 2)
    (:func:`evaluate_road`)."""
    roller, cache = ctx.roller, ctx.cache
    n_p, n = controls.shape[:2]
    ti = np.arange(1, n * roller.m + 1)
    if cache is None:
        xs, smp = roller.prepared(np.repeat(roller.x0[None], n_p, axis=0), controls)
        return roller.sums(smp, ti, roller.m), xs, ctx.road_g(smp, roller.m)
    table, codes = cache.profiles, cache.profile_codes
    blobs = [np.ascontiguousarray(c + 0.0).tobytes() for c in controls]  # -0.0 -> 0.0
    first: dict[bytes, int] = {}
    for i, blob in enumerate(blobs):
        if blob not in codes:
            first.setdefault(blob, i)
    if first:
        idx = np.array(list(first.values()))
        xs, smp = roller.prepared(np.repeat(roller.x0[None], idx.size, axis=0), controls[idx])
        rows = table.append(np.arange(table.size, table.size + idx.size, dtype=np.int64), xs, smp)
        codes.update(zip(first, (int(r) for r in rows), strict=True))
    rows = np.array([codes[b] for b in blobs], dtype=np.int64)
    ctx.used_profiles.append(rows)
    road = ctx.road_rows(table, rows, roller.m)
    return ctx.terms(table, rows, ti, roller.m), table.xs[rows], road
