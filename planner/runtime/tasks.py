"""A plan's work on helper processes: the task table the helpers serve (:data:`TASKS`), a batch of
level-1 solves (:func:`run_tasks`), and the solves started ahead of time (a re-plan's first warm
solve, :func:`solve_ahead`; level 2 from the best minimum so far, :class:`Level2Ahead`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from planner.runtime.level2 import Level2SQP, level2_sqp
from planner.runtime.local_solves import refine, screen, solve_or_keep, solve_to_minimum
from planner.runtime.parallel import DEFAULT_POOL, Ahead, TaskFn
from planner.runtime.problem_cache import stage_problem_key
from planner.runtime.replan import Level2Basis, untouched
from planner.runtime.run import Run, Solved, Start
from planner.solvers.local import LocalSolution
from planner.solvers.node_solve import ProgressFn, map_threads

# the tasks of a plan, ``fn(run, item)``: what a helper process runs on its copy of the plan's run


def _solve_capped(run: Run, item: tuple[Start, int | None]) -> LocalSolution | None:
    """A start to its minimum (cap ``None``), or ``cap`` iterations of it (a screen)."""
    start, cap = item
    return solve_to_minimum(run, start) if cap is None else solve_or_keep(run, start, cap)


def _screen(run: Run, item: tuple[Start, float]) -> LocalSolution | None:
    """:func:`planner.runtime.local_solves.screen` against the bar ``item[1]``."""
    return screen(run, *item)


def _finish(run: Run, item: Solved) -> LocalSolution | None:
    """A screened start's solve continued to its minimum where its cap stopped it."""
    start, sol = item
    return refine(run, start, sol) if sol is not None and sol.capped else sol


def _level2(run: Run, item: tuple[LocalSolution, Level2Basis | None]) -> Level2SQP:
    """:class:`Level2Ahead`'s job: level 2's solve by the default solver from the level-1 solution
    ``item[0]``.  What IPOPT may have to finish is left to the plan (its node-grid problem is built
    where the plan runs).  The bounds of eq. (16) come from it, as the plan takes them."""
    best, previous = item
    return level2_sqp(run, best, run.bounds(best)[0], previous)


def _prepare(run: Run, item: None) -> None:
    """Nothing: sent with a plan's problem, it has a helper build that problem ahead of the plan's
    tasks (:func:`prepare_helpers`)."""


TASKS: Mapping[str, TaskFn] = {"solve": solve_to_minimum, "solve_capped": _solve_capped, "screen": _screen,
                               "finish": _finish, "level2": _level2, "prepare": _prepare}
"""The tasks a plan may give a helper process, by name (the helper's entry point,
:mod:`planner.runtime._helper`, serves this table)."""


def prepare_helpers(run: Run) -> int:
    """At a plan's start: the idle helper processes that have not built a problem of this plan's
    structure yet build it now, beside the plan (:meth:`planner.runtime.parallel.HelperPool.prepare`),
    so that no plan waits on a helper loading its compiled functions; the number sent it."""
    if not run.helpers:
        return 0
    kind = stage_problem_key(run.tr.key, run.options)
    return DEFAULT_POOL.prepare(run.spec(), "prepare", kind, run.options.workers - 1)


def run_tasks(run: Run, task: str, items: list[Any], progress: ProgressFn | None = None,
              label: str = "", stop: Callable[[Any], bool] | None = None) -> list[Any]:
    """``[TASKS[task](run, x) for x in items]``, on the calling thread and up to
    ``options.workers - 1`` helper processes (:mod:`planner.runtime.parallel`), in item order.

    ``stop``: the results end with the first that passes this test (the later items are not
    needed), on any number of processes alike (:meth:`planner.runtime.parallel.HelperPool.map`)."""
    if run.helpers and len(items) > 1:
        return DEFAULT_POOL.map(TASKS, task, run.spec(), run, items, run.options.workers, progress, label, stop)
    fn = TASKS[task]
    if stop is None:
        return map_threads(lambda x: fn(run, x), items, 1, progress, label)
    out: list[Any] = []
    for x in items:
        out.append(fn(run, x))
        if progress:
            progress(label.format(len(out), len(items)))
        if stop(out[-1]):
            break
    return out


def solve_ahead(run: Run, warm: list[Start]) -> Ahead | None:
    """A re-plan's first warm solve (the previous minimum of least J1 in the new scene, the first
    that :func:`planner.runtime.replan.follow_previous_minima` solves), started on a helper process
    while the global stage runs."""
    if not run.helpers or not warm:
        return None
    first = min(warm, key=lambda s: run.score(s.controls))
    if untouched(run, first):
        return None
    return DEFAULT_POOL.submit(TASKS, "solve", run.spec(), run, first)


@dataclass(eq=False)
class Level2Ahead:
    """Level 2's solve from the best level-1 minimum so far (:func:`planner.runtime.answer.level1_answer`),
    on a helper process while the plan's thread runs the last level-1 solves, one start at a time
    (:func:`planner.runtime.level1.search_global`, step 3); where that minimum stays the best, its
    level 2 is the plan's (:func:`planner.runtime.pipeline.plan`): the same computation on the same
    problem, done meanwhile."""

    basis: Level2Basis | None
    best: LocalSolution | None = None
    job: Ahead | None = None

    def start(self, run: Run, best: LocalSolution) -> None:
        if not run.helpers:
            return
        self.job = DEFAULT_POOL.submit(TASKS, "level2", run.spec(), run, (best, self.basis))
        self.best = best if self.job is not None else None

    def take(self, best: LocalSolution) -> Level2SQP | None:
        """The helper's level-2 solve where it started from ``best`` (waits for it), else ``None``."""
        if self.job is None or best is not self.best:
            return None
        got = self.job.result()
        return got if isinstance(got, Level2SQP) else None

    def drop(self) -> None:
        if self.job is not None:
            self.job.drop()
