"""What the global stage keeps per ego between calls (:class:`StageCache`): roll-outs, terms of J1, classes, seeds.

Everything of the stage but the obstacles' terms of J1 depends on the ego, the horizon and the
options only.  A cache passed to successive calls keeps the partial paths of the beam (named by
their choices), the other profiles (by their controls), their samples and their term per obstacle
(by :func:`planner.search._rollout.obstacle_key`), their road constraint, their manoeuvre sides
and the seeds' tracking runs; a re-plan after a drag re-evaluates only the moved obstacle's terms
and the paths it has not seen, and redoes every decision of the search from those numbers, so it
returns exactly what a call without the cache returns.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from planner.formulation.manoeuvre import ClassCodes, class_codes, obstacle_poses
from planner.model.scenario import Obstacle, Scenario
from planner.model.vehicle import NX
from planner.search._rollout import ObstacleData, ObstacleKey, Samples


class PathTable:
    """Partial paths kept between calls: their node states, prepared samples and per-obstacle terms.

    Rows are appended (capacity doubling) and found by an int64 code (:meth:`find`); ``terms``
    (rows, slots) holds each path's term of J1 over its samples for the obstacle of each slot
    (``slots``: obstacle key -> column), NaN where not computed yet.
    """

    def __init__(self) -> None:
        self.size = 0
        self.codes = np.empty(0, dtype=np.int64)
        self.xs = np.empty((0, 0, NX))
        self.sx = np.empty((0, 0), dtype=np.float32)
        self.sy = np.empty((0, 0), dtype=np.float32)
        self.sp = np.empty((0, 0, 4), dtype=np.float32)
        self.sb = np.empty((0, 4, 0), dtype=np.float32)
        self.steer = np.empty((0, 0))  # the steering commands of the rows' intervals (partial paths)
        self.terms = np.empty((0, 0))
        self.road = np.empty(0)  # each row's largest road g (StageContext.road_rows), NaN: not yet
        self.road_key: object = None  # the road ``road`` was computed for
        self.slots: dict[ObstacleKey, int] = {}
        self._sorted = np.empty(0, dtype=np.int64)
        self._perm = np.empty(0, dtype=np.int64)

    def find(self, codes: np.ndarray) -> np.ndarray:
        """Row of each code, -1 where absent."""
        if self.size == 0:
            return np.full(codes.shape, -1, dtype=np.int64)
        pos = np.minimum(np.searchsorted(self._sorted, codes), self.size - 1)
        return np.where(self._sorted[pos] == codes, self._perm[pos], -1)

    def append(self, codes: np.ndarray, xs: np.ndarray, smp: Samples, steer: np.ndarray | None = None) -> np.ndarray:
        """Rows of the new paths ``codes`` (not in the table yet); ``steer`` their steering commands.

        The arrays grow by half again their size (a re-plan's new paths then fit), allocated
        empty: only the rows written are touched (a cold call with a cache writes its paths once,
        no NaN fill of room it may never use)."""
        steer = np.zeros((codes.size, 0)) if steer is None else steer
        lo, hi = self.size, self.size + codes.size
        parts = {"codes": codes, "xs": xs, "sx": smp.x, "sy": smp.y, "sp": smp.p, "sb": smp.box, "steer": steer}
        if hi > self.codes.size:
            cap = max(2 * self.codes.size, (3 * hi) // 2, 256)  # room for a re-plan's new paths
            for name, part in parts.items():
                setattr(self, name, self._grown(getattr(self, name), cap, part))
            self.terms = self._grown(self.terms, cap, self.terms)
            self.road = self._grown(self.road, cap, self.road)
        for name, part in parts.items():
            getattr(self, name)[lo:hi] = part
        self.terms[lo:hi] = np.nan
        self.road[lo:hi] = np.nan
        self.size = hi
        rows = np.arange(lo, hi)
        new_order = np.argsort(codes, kind="stable")  # merged into the sorted index (the codes are new)
        at = np.searchsorted(self._sorted, codes[new_order])
        self._sorted = np.insert(self._sorted, at, codes[new_order])
        self._perm = np.insert(self._perm, at, rows[new_order])
        return rows

    def _grown(self, a: np.ndarray, cap: int, like: np.ndarray) -> np.ndarray:
        """``a``'s first ``size`` rows in an empty array of ``cap`` rows shaped and typed like ``like``'s."""
        out = np.empty((cap, *like.shape[1:]), dtype=like.dtype)
        if self.size:
            out[: self.size] = a[: self.size]
        return out

    def recode(self, codes: np.ndarray) -> None:
        """The codes of the rows (same order)."""
        self.codes[: codes.size] = codes
        self._perm = np.argsort(codes, kind="stable")
        self._sorted = codes[self._perm]

    def samples(self, rows: np.ndarray) -> Samples:
        return Samples(self.sx, self.sy, self.sp, self.sb[rows], rows)

    def columns(self, keys: list[ObstacleKey]) -> np.ndarray:
        """The term columns of the obstacles ``keys`` (new ones get a free or a new column, NaN)."""
        new = [k for k in dict.fromkeys(keys) if k not in self.slots]
        if new:
            free = sorted(set(range(self.terms.shape[1])) - set(self.slots.values()))
            n_cols = self.terms.shape[1]
            if len(new) > len(free):
                grow = max(len(new) - len(free) + 8, n_cols // 2)
                wider = np.empty((self.terms.shape[0], n_cols + grow))
                wider[: self.size, :n_cols] = self.terms[: self.size]
                self.terms = wider
                free += list(range(n_cols, n_cols + grow))
            slots = free[: len(new)]
            self.terms[: self.size, slots] = np.nan  # (the rows appended later are NaN from the start)
            self.slots.update(zip(new, slots, strict=True))
        return np.array([self.slots[k] for k in keys], dtype=np.int64)

    def keep_only(self, keys: set[ObstacleKey], rows: np.ndarray | None) -> None:
        """Forget the terms of obstacles not in ``keys`` and, if ``rows`` is given, every other row."""
        self.slots = {k: v for k, v in self.slots.items() if k in keys}
        if rows is None:
            return
        rows = np.unique(rows)
        self.codes = self.codes[rows]
        self.xs, self.sx, self.sy, self.sp, self.sb, self.steer = (
            a[rows] for a in (self.xs, self.sx, self.sy, self.sp, self.sb, self.steer))
        self.terms = self.terms[rows]
        self.road = self.road[rows]
        self.size = rows.size
        self.recode(self.codes)


def miss_groups(miss: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(rows, columns) blocks that cover the True entries of ``miss`` (rows x obstacles): the rows
    missing every column with all of them, the other rows that miss some with the columns any of
    them misses (after a drag: the moved obstacle); so new paths and changed obstacles are each
    evaluated in one call, and a value depends on its row and column only."""
    every = miss.all(axis=1)
    groups = [(np.flatnonzero(every), np.arange(miss.shape[1]))] if every.any() else []
    seen = np.flatnonzero(miss.any(axis=1) & ~every)
    if seen.size:
        groups.append((seen, np.flatnonzero(miss[seen].any(axis=0))))
    return groups


_UNKNOWN = np.int8(-128)  # a side not evaluated yet


class ClassMemo:
    """Manoeuvre-class sides kept between calls: per path (by its node states, exact bytes) and
    obstacle (by :func:`planner.search._rollout.obstacle_key`), the side of
    :func:`planner.formulation.manoeuvre.class_codes`, and the path's braking flag.  A side depends
    on the path and that obstacle only (and the ego, fixed by the cache's key), so a re-plan
    classifies the new paths and, for the others, only the obstacles that changed.  Holds the
    paths of the latest call only."""

    def __init__(self) -> None:
        self.rows: dict[bytes, int] = {}
        self.slots: dict[ObstacleKey, int] = {}
        self.sides = np.zeros((0, 0), dtype=np.int8)
        self.braking = np.zeros(0, dtype=bool)
        self.used: set[int] = set()
        self.poses: dict[ObstacleKey, np.ndarray] = {}
        self.t = b""

    def codes(self, scenario: Scenario, t: np.ndarray, states: np.ndarray, obstacles: list[Obstacle],
              keys: list[ObstacleKey], kernel: str = "auto", kernel_cache: str | None = None) -> ClassCodes:
        """:func:`planner.formulation.manoeuvre.class_codes` of ``states`` (P, N + 1, 5) at times ``t``, the same arrays
        (``kernel``, ``kernel_cache``: its compiled kernel's settings)."""
        rank = {o.id: i for i, o in enumerate(scenario.obstacles)}
        perm = sorted(range(len(obstacles)), key=lambda i: rank.get(obstacles[i].id, len(rank)))  # class_codes' order
        ids = tuple(obstacles[i].id for i in perm)
        if len(set(ids)) < len(ids) or states.shape[0] == 0:
            return class_codes(scenario, t, states, obstacles, kernel=kernel, kernel_cache=kernel_cache)
        if self.t != t.tobytes():  # the obstacles' poses at the times t, by key
            self.poses, self.t = {}, t.tobytes()
        for o, k in zip(obstacles, keys, strict=True):
            if k not in self.poses:
                self.poses[k] = obstacle_poses(o, t)
        for k in keys:
            if k not in self.slots:
                self.slots[k] = len(self.slots)
        if self.sides.shape[1] < len(self.slots):
            grown = np.full((self.sides.shape[0], len(self.slots) + 8), _UNKNOWN, dtype=np.int8)
            grown[:, : self.sides.shape[1]] = self.sides
            self.sides = grown
        cols = np.array([self.slots[keys[i]] for i in perm], dtype=np.int64)
        blobs = [np.ascontiguousarray(x).tobytes() for x in states]
        rows = np.array([self.rows.get(b, -1) for b in blobs], dtype=np.int64)
        new = rows < 0
        if new.any():  # the new paths get rows (duplicates among them share one)
            first: dict[bytes, int] = {}
            for i in np.flatnonzero(new):
                first.setdefault(blobs[i], len(self.rows) + len(first))
            self.sides = np.concatenate([self.sides, np.full((len(first), self.sides.shape[1]), _UNKNOWN, np.int8)])
            self.braking = np.concatenate([self.braking, np.zeros(len(first), dtype=bool)])
            self.rows.update(first)
            rows = np.array([self.rows[b] for b in blobs], dtype=np.int64)
        held = self.sides[rows][:, cols]
        miss = held == _UNKNOWN
        if miss.any():
            for which, which_o in miss_groups(miss):
                got = class_codes(scenario, t, states[which], [obstacles[perm[j]] for j in which_o],
                                  poses=[self.poses[keys[perm[j]]] for j in which_o], kernel=kernel,
                                  kernel_cache=kernel_cache)
                got_sides = got.sides[:, [got.obstacle_ids.index(ids[j]) for j in which_o]]
                held[np.ix_(which, which_o)] = got_sides
                self.sides[np.ix_(rows[which], cols[which_o])] = got_sides
                self.braking[rows[which]] = got.braking
        self.used.update(int(r) for r in rows)
        return ClassCodes(ids, np.ascontiguousarray(held), self.braking[rows].copy())

    def keep_used(self, keys: list[ObstacleKey]) -> None:
        """Forget the paths the latest call did not classify and the obstacles not in ``keys``."""
        keep = sorted(self.used)
        remap = {old: new for new, old in enumerate(keep)}
        self.rows = {b: remap[r] for b, r in self.rows.items() if r in remap}
        live = [k for k in dict.fromkeys(keys) if k in self.slots]
        self.sides = self.sides[keep][:, [self.slots[k] for k in live]]
        self.braking = self.braking[keep]
        self.slots = {k: i for i, k in enumerate(live)}
        self.poses = {k: v for k, v in self.poses.items() if k in self.slots}
        self.used = set()


class StageCache:
    """What :func:`planner.search.global_stage.global_stage` may reuse from its earlier calls: pass
    one object to every call.

    The stage's work splits into what depends on the ego, the horizon and the options only (the
    profiles, their roll-outs and quadrature samples, the manoeuvre seeds) and the terms of J1,
    which decompose over the obstacles (eq. 12 sums ``cs_i^2`` over i).  The cache keeps, for the
    ego, horizon, options and sample count M of the latest call, every partial path of the dynamic
    programming (by its sequence of choices) and every other profile evaluated (by its controls),
    with their samples and their term of J1 per obstacle (by :func:`planner.search._rollout.obstacle_key`), and the
    obstacles' poses at the samples (and a partial path's steering commands).  A call with the same
    ego then rolls out only paths it has not seen (with every obstacle) and evaluates for the
    others only the terms of obstacles that changed: a re-plan after one obstacle
    moved re-evaluates that obstacle's term on the cached samples, and the search's decisions
    (which it redoes in full, from the same numbers) come out as in a cold call.

    Bounded: terms are kept only for the obstacles of the latest call; when the partial paths have
    grown past ``max_rows`` (about 1 kB each), or the whole profiles past ``max_rows / 20`` (about
    10 kB each), only the rows the latest call used are kept.  A new ego, horizon, option set or M
    clears it.  Thread-safe: a call that finds the cache in use by another waits for it a while
    (:attr:`planner.options.GlobalStageOptions.cache_wait_s`), then runs without it.
    """

    def __init__(self, max_rows: int = 40000) -> None:
        self.max_rows = max_rows
        self._lock = threading.Lock()
        self.clear()

    def clear(self) -> None:
        """Forget everything (the next call is cold)."""
        self._key: object = None
        self.levels: list[PathTable] = []
        self.profiles = PathTable()
        self.profile_codes: dict[bytes, int] = {}
        self.seeds: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}
        self.obstacles: dict[ObstacleKey, ObstacleData] = {}
        self.classes = ClassMemo()

    @contextmanager
    def held(self, wait_s: float = 0.0) -> Iterator[bool]:
        """Hold the cache for one call: yields True, or False (holding nothing) when another call
        still holds it after ``wait_s`` seconds (the caller then runs without the cache)."""
        mine = self._lock.acquire(timeout=wait_s) if wait_s > 0.0 else self._lock.acquire(blocking=False)
        try:
            yield mine
        finally:
            if mine:
                self._lock.release()

    def begin(self, key: object, n_levels: int) -> None:
        """Start a call whose ego, horizon, options and M are ``key``, with ``n_levels`` stretches
        in its beam: a new key clears the cache."""
        if key != self._key:
            self.clear()
            self._key = key
        if len(self.levels) != n_levels:
            self.levels = [PathTable() for _ in range(n_levels)]

    def end(self, keys: set[ObstacleKey], used: list[np.ndarray], used_profiles: list[np.ndarray]) -> None:
        """Finish a call with the obstacles ``keys`` that used the rows ``used`` of each beam level
        and ``used_profiles`` of the whole profiles: forget other obstacles' terms, and the unused
        rows where the tables have outgrown their bound."""
        big = sum(t.size for t in self.levels) > self.max_rows
        for t, rows in zip(self.levels, used, strict=False):
            t.keep_only(keys, rows if big else None)
        if self.profiles.size > self.max_rows // 20 and used_profiles:  # whole-horizon rows are ~10x larger
            keep = np.unique(np.concatenate(used_profiles))
            remap = np.full(self.profiles.size, -1, dtype=np.int64)
            remap[keep] = np.arange(keep.size)
            self.profiles.keep_only(keys, keep)
            self.profiles.recode(np.arange(keep.size, dtype=np.int64))  # profile rows are numbered
            self.profile_codes = {b: int(remap[r]) for b, r in self.profile_codes.items() if remap[r] >= 0}
        else:
            self.profiles.keep_only(keys, None)
        self.obstacles = {k: v for k, v in self.obstacles.items() if k in keys}
        if len(self.seeds) > 256:  # the seeds passing a dragged obstacle change with it
            self.seeds.clear()
