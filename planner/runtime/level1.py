"""Level 1: the starts (the global stage's best profile per manoeuvre class, or the manoeuvre seeds)
and the search that refines them into local minima of OCP1, eq. (12) subject to (7)-(11), (13), (14)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from planner.formulation.manoeuvre import Manoeuvre
from planner.options import GlobalStageOptions
from planner.result import PlanResult
from planner.runtime.answer import level1_answer
from planner.runtime.local_solves import SCREEN_ITERATIONS, minima, refine, solve_or_keep
from planner.runtime.parallel import Ahead
from planner.runtime.replan import follow_previous_minima, previous_paths, resume_screened, worth_refining
from planner.runtime.run import Run, Solved, Start, same_path
from planner.runtime.tasks import Level2Ahead, run_tasks
from planner.search.global_stage import GlobalStageResult, global_stage
from planner.search.seeds import Seed, make_seeds
from planner.solvers.local import LocalSolution
from planner.solvers.node_solve import ProgressFn, map_threads

CACHE_WAIT_SHARE = 0.25
"""A plan's global stage waits for its ego's stage cache (held by another plan) at most this share of
the plan's remaining budget (and ``GlobalStageOptions.cache_wait_s``)."""
REFINE_BATCH = 2  # screened starts worth finishing are refined this many at a time (lowest first),
# whatever ``options.workers`` is: the plan must not depend on the cores it ran on
SCREEN_HINT_RATIO = 3.0  # a cold plan screens the classes whose best profile is within this of the best one


# --------------------------------------------------------------------------- the starts


def run_global_stage(run: Run, extra: list[Seed]) -> tuple[GlobalStageResult, dict[str, Any]]:
    """Method "global": the global stage of ``run``'s scenario (with the stage cache of its ego).

    ``extra``: paths evaluated beside the stage's own profiles (a previous plan of another
    structure).  A re-plan of the same structure passes none: its previous minima are followed as
    warm starts anyway, and the stage is then exactly a cold plan's (its cached roll-outs reused).
    """
    # the planner's kernel setting and cache folder hold for the stage's compiled kernels too
    # a stage cache in use by another plan is waited for at most a quarter of the plan's budget left
    base = run.options.global_stage or GlobalStageOptions()
    stage_opts = dataclasses.replace(base, kernel=run.options.kernel, kernel_cache=run.options.kernel_cache,
                                     extra_profiles=np.asarray([sd.controls for sd in extra]) if extra else None,
                                     cache_wait_s=min(base.cache_wait_s, max(0.0, CACHE_WAIT_SHARE * run.remaining())))
    stage = global_stage(run.scenario, stage_opts, cache=run.cache.global_stage_cache(run.scenario))
    # "seconds" and "reused" go to the result's timing: how the answer was computed, not what it is
    # (a plan of the same scene gives the same answer with or without the stage cache)
    info: dict[str, Any] = {"profiles_evaluated": stage.profiles_evaluated, "partial_paths": stage.nodes,
                            "classes": stage.classes, "seconds": stage.seconds, "reused": stage.reused}
    return stage, info


def global_starts(run: Run, stage: GlobalStageResult, info: dict[str, Any]) -> list[Start]:
    """The starts of a cold plan: the best profile of each of the ``screen_classes`` most promising
    classes (:func:`screen_and_refine` screens them and refines the best).

    The global stage ranks every profile by the principle's score (J1 under ``total``) on its own
    no-tunnelling quadrature, among those
    that keep the drivable area when the scenario has one (the stage knows it: its best profiles
    keep it, so the starts of the best classes do); each start keeps that J1 (``hint``) and its
    class.  Beyond the first ``refine_classes`` only classes within ``SCREEN_HINT_RATIO`` of the
    best profile's J1 are taken: a lower-ranked class that holds the global minimum lies well
    within that ratio (see docs/decisions.md, 'Screened classes').
    Where the stage found fewer classes than there are starts to refine (not screen), further distinct
    paths of the chosen classes follow (one class can hold several local minima of J1, e.g.
    braking with the wheel turned either way).
    """
    seen: list[np.ndarray] = []
    starts: list[Start] = []
    classes: list[Manoeuvre] = []
    ranked = list(enumerate(stage.best))
    top = max(stage.best[0].score, run.floor) if stage.best else math.inf
    for second_pass in (False, True):
        count = run.options.refine_classes if second_pass else max(run.options.screen_classes,
                                                                    run.options.refine_classes)
        for rank, prof in ranked:
            if len(starts) >= count:
                break
            if (prof.manoeuvre in classes) != second_pass or any(same_path(prof.states, o) for o in seen):
                continue
            if len(starts) >= run.options.refine_classes and prof.score > SCREEN_HINT_RATIO * top:
                continue
            seen.append(prof.states)
            classes.append(prof.manoeuvre)
            starts.append(Start(f"global_{rank + 1}: {prof.manoeuvre.label} ({prof.source})", prof.controls,
                                classes=frozenset({prof.manoeuvre.label}), hint=prof.score))
        if not second_pass:
            info["start_classes"] = len(starts)  # starts of distinct classes
    return starts


def seed_starts(run: Run, previous: PlanResult | None) -> list[Start]:
    """Method "multistart": the manoeuvre seeds (and a previous plan's paths) as cold starts."""
    seeds = previous_paths(run, previous) + make_seeds(run.scenario, run.tr.obstacles, run.options.max_seeds,
                                                       run.options.kernel, run.options.kernel_cache)
    return [Start(sd.name, sd.controls) for sd in seeds]


# --------------------------------------------------------------------------- the search


def _rank_distinct(results: list[Solved]) -> list[int]:
    """Indices of the solved results, lowest J1 first, one per path (the best of those within 25 cm)."""
    solved = [(i, sol) for i, (_, sol) in enumerate(results) if sol is not None]
    solved.sort(key=lambda item: item[1].objective)
    kept: list[tuple[int, np.ndarray]] = []
    for i, sol in solved:
        if all(not same_path(sol.states, other) for _, other in kept):
            kept.append((i, sol.states))
    return [i for i, _ in kept]


def _best_finished(results: list[Solved]) -> float:
    """The least J1 among the feasible solves that were not stopped by their cap (inf: none)."""
    best = _best_finished_solution(results)
    return math.inf if best is None else best.objective


def _best_finished_solution(results: list[Solved]) -> LocalSolution | None:
    """The feasible solve of least J1 (the principle's objective) that was not stopped by its cap."""
    finished = [sol for _, sol in results if sol is not None and sol.feasible and not sol.capped]
    return min(finished, key=lambda sol: sol.objective, default=None)


def worth_finishing(run: Run, sol: LocalSolution, best: LocalSolution | None) -> bool:
    """Whether a screened start goes on to its minimum: where it is already below the best minimum,
    or, under ``worst_off``, where another obstacle than the best minimum's bears its largest term.
    Such a start is on another face of the maximum, and its screen says nothing of where it ends
    (docs/decisions.md, 'Worst-off screens by the worst obstacle')."""
    if best is None or sol.objective < best.objective:
        return True
    if not run.worst_off or sol.terms is None or best.terms is None or sol.terms.size == 0:
        return False
    return int(np.argmax(sol.terms)) != int(np.argmax(best.terms))


def search_multistart(run: Run, starts: list[Start], progress: ProgressFn | None) -> list[Solved]:
    """Two phases: every start a few iterations, then the best distinct unfinished ones to the end."""
    opts = run.options

    def screen(start: Start) -> Solved:
        cap = opts.warm_iterations if start.warm is not None else opts.screen_iterations
        return start, run.solve(start, cap)

    results: list[Solved] = map_threads(screen, starts, opts.workers, progress, "level 1: {}/{} starts")
    best = _rank_distinct(results)[: opts.refine_best]
    unfinished = [i for i in best if results[i][1] is not None and results[i][1].capped]  # type: ignore[union-attr]

    def finish(i: int) -> LocalSolution:
        start, sol = results[i]
        assert sol is not None
        return refine(run, start, sol)

    for i, sol in zip(unfinished, map_threads(finish, unfinished, opts.workers), strict=True):
        results[i] = (results[i][0], sol)
    return results


def search_global(run: Run, warm: list[Start], fresh: list[Start], info: dict[str, Any],
                  progress: ProgressFn | None, screened_before: list[Start] | None = None,
                  ahead: Ahead | None = None, lead: Level2Ahead | None = None) -> list[Solved]:
    """Method "global": one ranked list of a re-plan's warm starts and the global stage's starts.

    1. A start with J1 = 0 (below the floor of eq. (16)'s epsilon) and on the road is a global
       minimiser of J1 >= 0: the starts at the floor are kept as they are and nothing else is
       solved (every other local minimum could at best tie with them).
    2. The warm starts, a re-plan's previous minima (:func:`planner.runtime.replan.follow_previous_minima`).
    3. The global stage's starts (:func:`global_starts`): in a cold plan all of them, screened
       and the best refined (:func:`screen_and_refine`); in a re-plan those
       :func:`planner.runtime.replan.worth_refining` picks are refined or screened.
    4. A re-plan's ``screened_before`` (the starts the previous plan screened and left), resumed
       where the change brought them below the best minimum of step 2, else carried on as they are
       (:func:`planner.runtime.replan.resume_screened`).

    ``ahead``: step 2's first solve, started on a helper process during the global stage
    (:func:`planner.runtime.tasks.solve_ahead`).  ``lead``: where step 3 solves at most one start
    of each kind (so on this thread, one at a time), level 2 from the best minimum so far starts on
    a helper meanwhile (:class:`planner.runtime.tasks.Level2Ahead`).
    """
    at_floor = [s for s in warm + fresh if run.at_floor(s)]
    if at_floor:
        if ahead is not None:
            ahead.drop()
        info["refined_starts"] = sum(1 for s in at_floor if s in fresh)
        return [(s, solve_or_keep(run, s)) for s in at_floor]
    results, bar = follow_previous_minima(run, warm, ahead, progress)
    results += resume_screened(run, screened_before or [], results, bar)
    bar = min(bar, _best_finished(results))
    if not results and len(fresh) > run.options.refine_classes:
        return screen_and_refine(run, fresh, info, progress)
    screens: list[Start] = []
    if results:
        fresh, screens = worth_refining(run, results, fresh, bar)
    if lead is not None and 0 < len(fresh) + len(screens) and len(fresh) <= 1 and len(screens) <= 1:
        # the last solves run here, one at a time (run_tasks of one item): the helper is free for level 2
        found = [sol for _, sol in results if sol is not None and sol.feasible]
        if found:
            lead.start(run, level1_answer(found, run.floor, run.options.regularisation))
    # a cold plan's start that converges at J1 = 0 ends the search, as in screen_and_refine
    stop = None if results else run.ends_search
    solved = run_tasks(run, "solve", fresh, progress, "level 1: {}/{} starts", stop=stop)
    info["refined_starts"] = len(solved) + len(screens)
    results += zip(fresh[: len(solved)], solved, strict=True)
    bar = min((m.objective for m in minima(results) if m.feasible), default=math.inf)
    results += zip(screens, run_tasks(run, "screen", [(s, bar) for s in screens]), strict=True)
    return results


def screen_and_refine(run: Run, starts: list[Start], info: dict[str, Any],
                      progress: ProgressFn | None) -> list[Solved]:
    """A cold plan's level-1 search over more classes than it refines: the first
    ``refine_classes`` starts (the stage's best classes) to their minima, every further start
    ``SCREEN_ITERATIONS`` iterations, and those of them that then beat the best minimum (or, under
    ``worst_off``, hurt another obstacle most: :func:`worth_finishing`) on to theirs, lowest first,
    until none is left worth finishing
    (so the answer is always a finished solve, never a stopped one that happened to be lower).

    The global stage's J1 ranks its coarse profiles only roughly (a profile often refines far below
    its J1, some classes far more than others); a few iterations tell where a start is going at a
    fraction of a full solve (see docs/decisions.md, 'Screened classes').  A solve that converges at
    J1 = 0 (below the floor of eq. (16)'s epsilon) is a global minimiser and ends the search: the
    starts after it are not solved (:meth:`planner.runtime.run.Run.ends_search`)."""
    head, tail = starts[: run.options.refine_classes], starts[run.options.refine_classes:]
    both = [(s, None) for s in head] + [(s, SCREEN_ITERATIONS) for s in tail]
    solved = run_tasks(run, "solve_capped", both, progress, "level 1: {}/{} starts", stop=run.ends_search)
    results: list[Solved] = list(zip(starts[: len(solved)], solved, strict=True))  # the rest: unsolved
    info["screened_starts"] = max(len(results) - len(head), 0)
    refined = min(len(results), len(head))
    while True:
        best = _best_finished_solution(results)
        if best is not None and run.ends_search(best):
            break
        todo = [i for i in _rank_distinct(results) if (sol := results[i][1]) is not None and sol.capped
                and worth_finishing(run, sol, best)][:REFINE_BATCH]
        if not todo:
            break
        for i, sol in zip(todo, run_tasks(run, "finish", [results[i] for i in todo]), strict=True):
            results[i] = (results[i][0], sol)
        refined += len(todo)
    info["refined_starts"] = refined
    return results
