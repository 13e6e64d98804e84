"""The global stage's main profile family: dynamic programming over a steering grid (:func:`beam_search`).

The horizon is cut into ``beam_segments`` stretches; on each, every kept path branches into
``beam_levels`` steering levels from full right to full left, under each of the acceleration
families.  After each stretch, paths that end in the same cell of (family, lateral offset,
heading, steering angle) have the same future, so only the one with the least J1 so far is kept,
and at most ``beam_width`` cells per family survive.  The grid thus covers
``beam_levels ** beam_segments`` profiles per family with the work of ``beam_width * beam_levels``
per stretch.  Children share their parent's roll-out and J1 so far: each stretch is rolled out
once per partial path (:class:`planner.search._rollout.Roller`).

The survivors depend only on the paths and their J1, not on the order they were found in (ties
and the random half are decided by a fixed hash of each path's code), so a re-plan after a small
change keeps most of the same paths and finds them in the
:class:`planner.search.stage_cache.StageCache`.

"J1 so far" is the score of the scenario's principle
(:meth:`planner.search._context.StageContext.score`).  Under ``"total"`` it is the sum of the
terms so far, additive along a path, so the merge is exact dynamic programming.  Under
``"worst_off"`` the score (of the largest obstacle's term) is not additive: each partial path
carries its term per obstacle so far (:attr:`_Paths.terms`), a child adds its stretch's terms
obstacle by obstacle, and paths are merged and truncated by the score of those partial terms: a
heuristic (two paths in a cell may each be better for a different future), which the classes'
best profiles and the pattern search then take further.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.model.drivable import FLOOR
from planner.model.scenario import Scenario
from planner.model.vehicle import NU, NX
from planner.options import GlobalStageOptions
from planner.search._context import StageContext
from planner.search._controls import command_range, lag_step, steering_caps
from planner.search._rollout import Roller
from planner.search.stage_cache import PathTable


def segment_bounds(steps: int, segments: int) -> np.ndarray:
    """Control-interval indices where the steering stretches begin and end, (segments + 1,)."""
    return np.unique(np.linspace(0, steps, min(segments, steps) + 1).round().astype(int))


def _accel_profile(scenario: Scenario, accel: float) -> np.ndarray:
    """(N,) acceleration held at ``accel`` (clipped to eq. 13) until the ego would stop, then what stops it at v = 0."""
    ego, hz = scenario.ego, scenario.horizon
    a = float(np.clip(accel, *ego.accel_limits))
    out = np.empty(hz.steps)
    v = ego.speed
    for k in range(hz.steps):
        ak = max(a, -v / hz.dt)
        out[k] = ak
        v += ak * hz.dt
    return out


def _speeds(scenario: Scenario, accel: np.ndarray) -> np.ndarray:
    """(N + 1,) speeds [m/s] under the acceleration profile ``accel`` (N,)."""
    return np.asarray(scenario.ego.speed + np.concatenate([[0.0], np.cumsum(accel) * scenario.horizon.dt]))


def _mix(codes: np.ndarray) -> np.ndarray:
    """A pseudo-random uint64 of each int64 path code (splitmix64's finaliser): a fixed, uniform draw."""
    z = codes.astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return np.asarray(z ^ (z >> np.uint64(31)))


def _truncate(cells: np.ndarray, score: np.ndarray, codes: np.ndarray, width: int) -> np.ndarray:
    """At most ``width`` of ``cells``: the better half by their ``score`` so far (J1 under
    ``"total"``), the rest drawn evenly from the others.

    Many paths have J1 = 0 so far; ranking those by J1 alone would keep an arbitrary subset of them,
    the draw keeps the survivors spread over the reachable states.  Ties of J1 go to the smaller
    path code, and the draw takes the paths of the smallest fixed random numbers (:func:`_mix` of
    their codes), so which paths survive depends only on the paths and their J1, not on the order
    they come in (a re-plan where few J1 changed keeps almost the same paths, and finds them in the
    cache).
    """
    if cells.size <= width:
        return cells
    order = cells[np.lexsort((codes[cells], score[cells]))]
    draw = _mix(codes)
    half = width // 2
    rest = order[half:]
    pick = rest[np.argsort(draw[rest], kind="stable")[: width - half]]
    return np.concatenate([order[:half], np.sort(pick)])


def cell_keys(*columns: np.ndarray) -> np.ndarray:
    """One int64 per row of the integer-valued ``columns`` that orders the rows as the columns do,
    lexicographically (the first column leading): one sort key instead of four."""
    ints = [col.astype(np.int64) for col in columns]
    if not ints[0].size:
        return np.zeros(0, dtype=np.int64)
    key = np.zeros(ints[0].size, dtype=np.int64)
    span = 1
    for c in ints:
        lo = int(c.min())
        width = int(c.max()) - lo + 1
        span *= width
        if span >= 2**62:  # (not with the stage's bins and horizons) the rank of each row's cell instead
            return np.asarray(np.unique(np.stack(ints, axis=1), axis=0, return_inverse=True)[1], dtype=np.int64)
        key = key * width + (c - lo)
    return key


def _families(scenario: Scenario, options: GlobalStageOptions) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The acceleration families of :func:`beam_search`: (its name, its profile (N,), the caps of
    the steering state (2, N): :func:`planner.search._controls.steering_caps` of its speeds).

    Constant accelerations (``accel_fractions`` of a_min and of a_max, and zero), each held until
    the ego would stop; then full braking switched at ``accel_switches`` of the horizon to zero or
    to full acceleration (constant accelerations alone miss the streets whose answer is to brake
    for a moment and then keep the speed through a gap)."""
    ego, n = scenario.ego, scenario.horizon.steps
    profiles: dict[str, np.ndarray] = {}
    accels = [a * f for a in ego.accel_limits for f in options.accel_fractions] + [0.0]
    for a in dict.fromkeys(a for a in accels if a == 0.0 or abs(a) > 1e-9):
        profiles[f"a={a:+g}"] = _accel_profile(scenario, a)
    brake = _accel_profile(scenario, ego.accel_limits[0])
    for frac in options.accel_switches:
        k = int(round(frac * n))
        if not 0 < k < n or brake[k - 1] > ego.accel_limits[0]:  # (stopped before the switch: no new family)
            continue
        for after in dict.fromkeys((0.0, ego.accel_limits[1])):
            acc = brake.copy()
            acc[k:] = after
            profiles[f"a={ego.accel_limits[0]:+g}, then {after:+g} from {k * scenario.horizon.dt:.2g} s"] = acc
    return [(name, acc, np.stack(steering_caps(scenario, _speeds(scenario, acc)))) for name, acc in profiles.items()]


def _beam_commands(scenario: Scenario, steering: np.ndarray, frac: np.ndarray, caps: np.ndarray) -> np.ndarray:
    """The steering commands (Q, L) of the beam's children over a stretch of L intervals.

    ``steering`` (Q,): each child's steering state at the stretch's start (its parent's end);
    ``frac`` (Q,): its level, a fraction of the state's cap from -1 (full right) to 1 (full left);
    ``caps`` (Q, 2, L): the caps (lo, hi) of the steering state on each interval
    (:func:`planner.search._controls.steering_caps`).  The command is that fraction of the cap, and
    for the two extreme levels the hardest command that keeps the steering state within its caps
    (eq. (11) solved exactly from the state, :func:`planner.search._controls.command_range`).  A
    child's commands depend on its path only.
    """
    left_turn, full = frac >= 0, np.abs(frac) >= 1.0
    # within the state's caps for any state
    plain = np.where(left_turn[:, None], frac[:, None] * caps[:, 1], -frac[:, None] * caps[:, 0])
    out = np.empty(plain.shape)
    d = steering
    for j in range(plain.shape[1]):
        cmin, cmax = command_range(scenario, d, caps[:, 0, j], caps[:, 1, j])
        bang = np.where(left_turn, cmax, cmin)  # full steering: as hard as the lag allows
        out[:, j] = np.minimum(np.maximum(np.where(full, bang, plain[:, j]), cmin), cmax) + 0.0
        d = lag_step(scenario, d, out[:, j])
    return out


@dataclass(frozen=True)
class Leaves:
    """The complete profiles of :func:`beam_search`: B profiles and how they were found."""

    controls: np.ndarray  # (B, N, 2)
    states: np.ndarray  # (B, N + 1, 5)
    j1: np.ndarray  # (B,)
    sources: list[str]
    nodes: int
    """Partial paths (one stretch each) rolled out and scored."""
    reused: int = 0
    """Of those, the partial paths taken from the cache."""
    road: np.ndarray | None = None  # (B,) the largest road constraint g along each (None: no road)
    score: np.ndarray | None = None
    """(B,) the principle's score (:meth:`planner.search._context.StageContext.score`; None: ``j1``)."""
    terms: np.ndarray | None = None
    """(B, obstacles) each obstacle's term of J1 (kept under ``worst_off`` only; None: not kept)."""


@dataclass(frozen=True)
class _Paths:
    """Partial paths that end at the same interval: Q rows.

    ``fam``: the acceleration family; ``code``: the path's name (family, then one
    base-``beam_levels`` digit per stretch); ``end`` (Q, 5): the state there; ``delta``: the
    steering state of eq. (11) solved exactly (the roll-out's one RK4 step per interval is not
    exact, and commands ranged from its state could break the lateral caps); ``j1``: J1 so far;
    ``road_g``: the largest road constraint ``g`` so far; ``terms`` (Q, obstacles): each
    obstacle's term of J1 so far, under a principle that needs them (None under ``"total"``);
    ``score``: the principle's score of J1 and ``terms`` so far (``j1`` itself under ``"total"``).
    """

    fam: np.ndarray
    code: np.ndarray
    end: np.ndarray
    delta: np.ndarray
    j1: np.ndarray
    road_g: np.ndarray
    terms: np.ndarray | None
    score: np.ndarray

    def take(self, rows: np.ndarray) -> _Paths:
        return _Paths(self.fam[rows], self.code[rows], self.end[rows], self.delta[rows], self.j1[rows],
                      self.road_g[rows], None if self.terms is None else self.terms[rows], self.score[rows])


@dataclass(frozen=True)
class _Branches:
    """The children of one stretch before their roll-out: their parent's row, their code, the
    steering state they start from, their level, the caps of their steering state (Q, 2, L) and
    their accelerations (Q, L)."""

    par: np.ndarray
    code: np.ndarray
    delta: np.ndarray
    frac: np.ndarray
    caps: np.ndarray
    acc: np.ndarray


@dataclass(frozen=True)
class _Children:
    """The children of one stretch, rolled out and scored: their parent's row, their paths at the
    stretch's end, their steering commands (Q, L) and node states (Q, L + 1, 5)."""

    par: np.ndarray
    paths: _Paths
    steer: np.ndarray
    xs: np.ndarray


def beam_search(scenario: Scenario, roller: Roller, options: GlobalStageOptions,
                ctx: StageContext | None = None) -> Leaves:
    """Dynamic programming over the steering grid: the stage's main profile family.

    On each stretch every kept path branches into ``beam_levels`` steering levels: fractions of
    the cap of the steering state on each interval (eq. 13 and the lateral limit,
    :func:`planner.search._controls.steering_caps`), and at the two extremes the hardest command
    the steering lag allows (:func:`planner.search._controls.command_range`), under each of the
    acceleration families (:func:`_families`).  A path that has left the drivable area is no
    answer, nor is any continuation of it: only the paths that keep it go on (all, where none
    does: the least bad are then found by J1).  After each stretch but the last the paths are
    merged per cell (:meth:`_Beam.merged`); the last stretch's children are all complete profiles.

    With a cache in ``ctx`` (:class:`planner.search.stage_cache.StageCache`), a path rolled out by
    an earlier call is taken from it with its terms of J1, and only missing terms are evaluated.
    """
    beam = _Beam(scenario, roller, options, ctx)
    front = beam.start()
    history: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per stretch: parent, steering, states
    nodes = reused = 0
    for s_i in range(beam.stretches):
        kids, taken = beam.children(front, s_i)
        nodes += kids.par.size
        reused += taken
        keep = np.flatnonzero(kids.paths.road_g <= 0.0)
        if keep.size == 0:
            keep = np.arange(kids.par.size)
        if s_i < beam.stretches - 1:  # merge paths that end in the same cell; the last stretch keeps all
            keep = beam.merged(kids.paths, keep)
        history.append((kids.par[keep], kids.steer[keep], kids.xs[keep]))
        front = kids.paths.take(keep)
    return beam.leaves(front, history, nodes, reused)


class _Beam:
    """The fixed data of one :func:`beam_search`: the stretches, the families, the levels, the cache's tables."""

    def __init__(self, scenario: Scenario, roller: Roller, options: GlobalStageOptions,
                 ctx: StageContext | None) -> None:
        self.scenario, self.roller, self.options, self.ctx = scenario, roller, options, ctx
        ego = scenario.ego
        self.bounds = segment_bounds(scenario.horizon.steps, options.beam_segments)
        self.stretches = len(self.bounds) - 1
        fams = _families(scenario, options)
        self.names = [f"beam {name}" for name, _, _ in fams]
        self.acc = np.stack([f[1] for f in fams])  # (F, N)
        self.caps = np.stack([f[2] for f in fams])  # (F, 2, N): caps of the steering state
        self.levels = options.beam_levels
        self.frac = np.linspace(-1.0, 1.0, self.levels) if self.levels > 1 else np.zeros(1)  # full right .. left
        self.left = np.array([-math.sin(ego.heading), math.cos(ego.heading)])
        self.p0 = np.asarray(ego.position, dtype=float)
        self.tables = ctx.cache.levels if ctx is not None and ctx.cache is not None else None

    def start(self) -> _Paths:
        """One empty path per family at the initial state (which keeps the road)."""
        n_f = len(self.names)
        j1 = np.full(n_f, self.roller.j1_start)
        terms = None
        if self.ctx is not None and self.ctx.per_obstacle:
            terms = np.repeat(self.roller.by_obstacle(self.roller.start_terms)[None, :], n_f, axis=0)
        return _Paths(np.arange(n_f), np.arange(n_f, dtype=np.int64), np.repeat(self.roller.x0[None, :], n_f, axis=0),
                      np.full(n_f, float(self.scenario.ego.steering)), j1, np.full(n_f, -FLOOR), terms,
                      j1 if self.ctx is None else self.ctx.score(j1, terms))

    def children(self, front: _Paths, s_i: int) -> tuple[_Children, int]:
        """Every path of ``front`` continued over stretch ``s_i`` at each level, rolled out and
        scored, and how many of them were taken from the cache."""
        k0, k1 = self.bounds[s_i], self.bounds[s_i + 1]
        n_v, m = self.levels, self.roller.m
        par = np.repeat(np.arange(front.fam.size), n_v)
        vi = np.tile(np.arange(n_v), front.fam.size)
        fam = front.fam[par]
        br = _Branches(par, front.code[par] * n_v + vi, front.delta[par], self.frac[vi], self.caps[fam, :, k0:k1],
                       self.acc[fam, k0:k1])
        ti = np.arange(int(k0) * m + 1, int(k1) * m + 1)
        if self.tables is None or self.ctx is None:
            steer, xs, dterms, dg = self._rolled(br, front.end, ti)
            taken = 0
        else:
            steer, xs, dterms, dg, taken = self._cached(self.ctx, self.tables[s_i], br, front.end, ti)
        delta = br.delta
        for j in range(steer.shape[1]):
            delta = lag_step(self.scenario, delta, steer[:, j])
        j1 = front.j1[par] + dterms.sum(axis=1)
        terms = None if front.terms is None else front.terms[par] + self.roller.by_obstacle(dterms)
        score = j1 if self.ctx is None else self.ctx.score(j1, terms)
        paths = _Paths(fam, br.code, xs[:, -1], delta, j1, np.maximum(front.road_g[par], dg), terms, score)
        return _Children(par, paths, steer, xs), taken

    def _rolled(self, br: _Branches, start: np.ndarray,
                ti: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Steering commands, node states, the terms of J1 per row of the roller's table over the
        stretch (samples ``ti``) and the largest road ``g`` of the children ``br`` of the paths
        ending at ``start``."""
        roller, m = self.roller, self.roller.m
        steer = _beam_commands(self.scenario, br.delta, br.frac, br.caps)
        xs, smp = roller.prepared(start[br.par], np.stack([br.acc, steer], axis=2))
        dterms = roller.sums(smp, ti, m)
        dg = self.ctx.road_g(smp, m) if self.ctx is not None else np.full(br.par.size, -FLOOR)
        return steer, xs, dterms, dg

    def _cached(self, ctx: StageContext, table: PathTable, br: _Branches, start: np.ndarray,
                ti: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
        """:meth:`_rolled` through the cache's ``table`` of this stretch: the paths it holds keep
        their commands, roll-outs and terms; the others are rolled out and added.  Also returns
        how many it held."""
        m = self.roller.m
        rows = table.find(br.code)
        new = rows < 0
        taken = int(br.code.size - np.count_nonzero(new))
        if new.any():
            steer_new = _beam_commands(self.scenario, br.delta[new], br.frac[new], br.caps[new])
            xs_new, smp = self.roller.prepared(start[br.par[new]], np.stack([br.acc[new], steer_new], axis=2))
            rows[new] = table.append(br.code[new], xs_new, smp, steer_new)
        dterms = ctx.terms(table, rows, ti, m)
        dg = ctx.road_rows(table, rows, m)
        ctx.used.append(rows)
        return table.steer[rows], table.xs[rows], dterms, dg, taken

    def merged(self, paths: _Paths, keep: np.ndarray) -> np.ndarray:
        """Of the paths ``keep``, the one with the least score so far (:attr:`_Paths.score`, J1
        under ``"total"``; ties: the smallest code) in each cell of (family, lateral offset,
        heading, steering angle) at their end, and of those at most ``beam_width`` per family
        (:func:`_truncate`)."""
        ego, opts, end = self.scenario.ego, self.options, paths.end
        lat = np.round((end[:, :2] - self.p0) @ self.left / opts.bin_lateral)
        hdg = np.round((end[:, 2] - ego.heading) / opts.bin_heading)
        st = np.round(end[:, 4] / opts.bin_steering)
        cell = cell_keys(paths.fam[keep], lat[keep], hdg[keep], st[keep])
        order = np.lexsort((paths.code[keep], paths.score[keep], cell))  # ties: the smallest code
        cs = cell[order]
        first = np.ones(order.size, dtype=bool)
        first[1:] = cs[1:] != cs[:-1]
        keep = keep[order[first]]  # the best path of each cell, by family (the key's leading part)
        ends = np.searchsorted(paths.fam[keep], np.arange(len(self.names) + 1))
        return np.concatenate([_truncate(keep[a:b], paths.score, paths.code, opts.beam_width)  # at most beam_width
                               for a, b in zip(ends[:-1], ends[1:], strict=True)])  # cells per family

    def leaves(self, front: _Paths, history: list[tuple[np.ndarray, np.ndarray, np.ndarray]], nodes: int,
               reused: int) -> Leaves:
        """The complete profiles of the last stretch's paths ``front``, traced back through ``history``."""
        n, b = self.scenario.horizon.steps, front.fam.size
        states = np.empty((b, n + 1, NX))
        controls = np.empty((b, n, NU))
        states[:, 0] = self.roller.x0
        idx = np.arange(b)
        for (par_k, steer_k, xs_k), k0, k1 in zip(history[::-1], self.bounds[-2::-1], self.bounds[:0:-1],
                                                  strict=True):
            states[:, k0 + 1 : k1 + 1] = xs_k[idx, 1:]
            controls[:, k0:k1, 1] = steer_k[idx]
            idx = par_k[idx]
        controls[..., 0] = self.acc[front.fam]
        sources = [self.names[f] for f in front.fam.tolist()]
        has_road = self.ctx is not None and self.ctx.road is not None
        return Leaves(controls, states, front.j1, sources, nodes, reused, front.road_g if has_road else None,
                      front.score, front.terms)
