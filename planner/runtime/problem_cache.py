"""The compiled problems of this process, by structure, and the global stage's caches, by ego.

Building a problem takes seconds (the node grid's IPOPT problem) or a fraction of one (the stage
SQP's, once its C library is cached), so each is built once per process and shared by every plan.
"""

from __future__ import annotations

import threading
from typing import Any

from planner.formulation.layout import ProblemKey
from planner.model.scenario import Scenario
from planner.options import PlannerOptions
from planner.search.stage_cache import StageCache
from planner.solvers.node_grid import CompiledProblem
from planner.solvers.stage_sqp import StageProblem


def stage_problem_key(key: ProblemKey, options: PlannerOptions) -> tuple[Any, ...]:
    """What a stage problem (:class:`planner.solvers.stage_sqp.StageProblem`) is built once for: the
    structure and the options its compiled functions depend on."""
    return ("stages", key, options.kernel, options.kernel_cache)


class ProblemCache:
    """Compiled problems by structure; building one takes seconds, so build each once per process."""

    def __init__(self, stage_caches: int = 4) -> None:
        self._problems: dict[tuple[Any, ...], Any] = {}
        self._lock = threading.Lock()
        self._stage_caches: dict[tuple[str, str], StageCache] = {}  # most recently used last
        self.max_stage_caches = stage_caches

    def get(self, key: ProblemKey, options: PlannerOptions) -> CompiledProblem:
        """The problem of ``key`` with the IPOPT and kernel settings of ``options``."""
        ck = (key, tuple(sorted(options.ipopt.items())), options.kernel, options.kernel_cache)
        with self._lock:
            prob = self._problems.get(ck)
            if prob is None:
                prob = CompiledProblem(key, options.ipopt, options.kernel, options.kernel_cache)
                self._problems[ck] = prob
            return prob

    def stage(self, key: ProblemKey, options: PlannerOptions) -> StageProblem:
        """The stage-structured problem (:class:`planner.solvers.stage_sqp.StageProblem`) of ``key``."""
        ck = stage_problem_key(key, options)
        with self._lock:
            prob = self._problems.get(ck)
            if prob is None:
                prob = StageProblem(key, kernel=options.kernel, kernel_cache=options.kernel_cache)
                self._problems[ck] = prob
            return prob

    def global_stage_cache(self, scenario: Scenario) -> StageCache:
        """The :class:`planner.search.stage_cache.StageCache` for ``scenario``'s ego and horizon.

        Re-plans of one ego (a drag, a sweep over severity values) reuse the global stage's
        roll-outs and its J1 terms of the obstacles that did not change; one cache per ego and
        horizon, for the ``max_stage_caches`` most recently planned (several participants of a
        workshop plan different scenes on one server), each bounded by itself.
        """
        key = (scenario.ego.model_dump_json(), scenario.horizon.model_dump_json())
        with self._lock:
            cache = self._stage_caches.pop(key, None)
            cache = StageCache() if cache is None else cache
            self._stage_caches[key] = cache
            while len(self._stage_caches) > self.max_stage_caches:
                self._stage_caches.pop(next(iter(self._stage_caches)))
            return cache

    def forget_global_stages(self) -> None:
        """Drop the global stage's caches (the next plan of every ego starts its stage cold)."""
        with self._lock:
            self._stage_caches.clear()

    def __len__(self) -> int:
        return len(self._problems)


DEFAULT_CACHE = ProblemCache()
