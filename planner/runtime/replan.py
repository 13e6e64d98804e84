"""The re-plan policy: what a plan takes from the previous plan of a nearby scene (its objective
scale, its distinct minima as warm starts, its screened starts, its paths, its level-2 point), and
which of them it solves again, screens, or keeps as they are."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from planner.formulation.problem import j2, principle_bounds
from planner.result import Candidate, PlanResult, Status, WarmStart
from planner.runtime.local_solves import minima, screen, solve_start, solve_to_minimum
from planner.runtime.parallel import Ahead
from planner.runtime.run import Bounds, Run, Solved, Start, rescaled, same_path
from planner.search.seeds import Seed
from planner.solvers.local import LocalSolution
from planner.solvers.node_solve import NodeSolver, ProgressFn

FAR = 4.0  # a previous minimum this many times above the best one of a re-plan is beaten by far ...
WORSENED = 0.05  # ... unless the drag raised its J1 by more than this fraction (then it may slide far) ...
FAR_WORSENED = 20.0  # ... and is still less than this many times above the best one
UNTOUCHED = 1e-9  # a path whose J1 changed by less than this fraction is one the change did not touch


def previous_scale(run: Run, previous: PlanResult | None) -> Run:
    """``run`` on the objective scale of ``previous`` (its warm points were found on it), where
    ``previous`` came from the same method (a global stage sets its own scale after)."""
    ref = previous.info.get("objective_ref") if previous is not None else None
    if ref is None or previous is None or previous.info.get("method") != run.options.method:
        return run
    return rescaled(run, float(ref))


# --------------------------------------------------------------------------- what a re-plan starts from


def warm_starts(run: Run, previous: PlanResult | None) -> list[Start]:
    """The distinct local minima of ``previous``, best first, as primal-dual warm starts.

    Only a plan of the same solver and compiled problem qualifies (same horizon, sub-steps and
    slot counts); starts that ended on the same path (within 25 cm) are one manoeuvre class and
    give one start.  The re-plan thus follows every class the previous search found, from where it
    ended; the ego's initial state may have changed, so each start's states are re-simulated.
    Each start remembers its J1 in the previous scene (``previous_j1``).  A plan under another
    principle qualifies neither: its minima are another objective's (a re-plan that followed them
    would stay in the previous principle's basin).
    """
    if previous is None or not same_principle(run, previous):
        return []
    usable = sorted((c for c in previous.candidates if c.warm is not None and c.warm.key == run.solver.key),
                    key=lambda c: c.objective)
    # the minima the previous search finished; the starts it stopped early were judged unpromising
    finished = [c for c in usable if c.status in ("optimal", "acceptable")]
    usable = finished or usable
    kept: list[tuple[Candidate, set[str]]] = []
    for c in usable:
        # a start carried through a drag unsolved vouches for no class: the stage's starts of its
        # classes count as new for the re-plan (worth_refining)
        classes = set() if c.carried else set(c.classes)
        same = next((k for k in kept if same_path(c.trajectory.states, k[0].trajectory.states)), None)
        if same is None:
            kept.append((c, classes))
        else:
            same[1].update(classes)  # one path: the classes of every start that ended there
    out = []
    for c, classes in kept[: run.options.warm_starts]:
        # a stopped start resumes, and so does one a follow step carried without solving it there
        converged = c.status in ("optimal", "acceptable") and not c.carried
        mode = "warm" if converged else "resume"
        has_point = c.warm is not None and c.warm.data is not None  # a start kept unsolved has none
        out.append(Start(_previous_name(c), c.trajectory.controls, c.warm, mode if has_point else "cold",
                         frozenset(classes), previous_j1=c.objective,
                         previous_status=c.status if converged else "best_effort"))
    return out


def same_principle(run: Run, previous: PlanResult) -> bool:
    """Whether ``previous`` minimised the principle ``run`` minimises."""
    return previous.principle == run.tr.principle


def _previous_name(c: Candidate) -> str:
    """The name of a start that restarts ``c`` of a previous plan (one ``previous_`` prefix)."""
    return c.seed if c.seed.startswith("previous_") else f"previous_{c.seed}"


def screened_starts(run: Run, previous: PlanResult | None) -> list[Start]:
    """The starts ``previous`` screened and did not refine
    (:func:`planner.runtime.level1.screen_and_refine`), to resume from their stopped points (same
    solver, compiled problem and principle only)."""
    if previous is None or not same_principle(run, previous):
        return []
    return [Start(_previous_name(c), c.trajectory.controls, c.warm, "resume", c.classes,
                  previous_j1=c.objective, previous_status=c.status)
            for c in previous.candidates
            if c.screened and c.warm is not None and c.warm.key == run.solver.key and c.warm.data is not None]


def previous_paths(run: Run, previous: PlanResult | None) -> list[Seed]:
    """A plan of another structure (e.g. one obstacle more): its two paths are still good guesses.
    A plan under another principle gives none: switching the principle plans as a new scene does."""
    if previous is None or len(previous.level1.controls) != run.tr.key.steps or not same_principle(run, previous):
        return []
    return [Seed("previous_level1", previous.level1.controls, previous.level1.states),
            Seed("previous_level2", previous.level2.controls, previous.level2.states)]


# --------------------------------------------------------------------------- which previous minima are solved


def beaten_by_far(run: Run, start: Start, bar: float) -> bool:
    """Whether a previous minimum need not be followed: ``FAR`` times above the best minimum of
    this re-plan (``bar``), and the drag has not made it worse (it is still about the minimum it
    was, so refining it would not bring it down to ``bar``); or ``FAR_WORSENED`` times above it
    however the drag changed it (the drag moved an obstacle toward it; a path that slides away
    from there into a gap the obstacle left is the global stage's to find)."""
    j1 = run.score(start.controls)
    if start.previous_j1 is None:
        return False
    return j1 > FAR_WORSENED * bar or (j1 > FAR * bar and j1 <= (1.0 + WORSENED) * start.previous_j1)


def untouched(run: Run, start: Start) -> bool:
    """Whether a warm start is a minimum the change did not touch: converged in the previous plan,
    and its J1 in the new scene is its J1 there (within ``UNTOUCHED``, relative).  The terms of J1
    along it are then the previous ones (each is >= 0, so an obstacle that moved added and took
    nothing there), it is still that local minimum, and solving it again would take its one or two
    iterations back to the same point."""
    if start.mode != "warm" or start.previous_j1 is None or start.previous_status not in ("optimal", "acceptable"):
        return False
    return abs(run.score(start.controls) - start.previous_j1) <= UNTOUCHED * max(start.previous_j1, run.floor)


def follow_previous_minima(run: Run, warm: list[Start], ahead: Ahead | None,
                           progress: ProgressFn | None) -> tuple[list[Solved], float]:
    """Step 2 of :func:`planner.runtime.level1.search_global`: the previous minima, lowest J1 in the
    new scene first, and the best feasible J1 among them.

    The first goes to its minimum, each further one is screened against the best minimum so far
    (:func:`planner.runtime.local_solves.screen`: a few iterations, and on to its minimum where it
    then beats that; previous minima that slide into another's basin cost only the screen, see
    docs/decisions.md, 'Screening previous minima').  One that the best minimum so far beats by
    far and that the drag did not make worse (:func:`beaten_by_far`), or that the change did not
    touch (:func:`untouched`), is kept as it is, not solved again.  ``ahead``: the first solve,
    started on a helper process (:func:`planner.runtime.tasks.solve_ahead`).
    """
    results: list[Solved] = []
    bar = math.inf
    for start in sorted(warm, key=lambda s: run.score(s.controls)):
        if results and beaten_by_far(run, start, bar):
            why = f"not solved again: its J1 ({run.score(start.controls):.6g}) is far above the best, and not raised"
            results.append((start, run.kept(start, "acceptable", why)))
            continue
        if untouched(run, start):
            assert start.previous_status is not None
            kept = run.kept(start, start.previous_status, "not solved again: the change left its J1 as it was")
            results.append((start, kept))
            if kept.feasible:
                bar = min(bar, kept.objective)
            continue
        if ahead is not None and start is ahead.item:
            sol = ahead.result()
        elif math.isinf(bar):
            sol = solve_to_minimum(run, start)
        else:  # below the best minimum so far after a few iterations, or left there (screen)
            sol = screen(run, start, bar)
        results.append((start, sol))
        if sol is not None and sol.feasible:
            bar = min(bar, sol.objective)
        if progress:
            progress(f"level 1: {len(results)} warm starts")
    return results, bar


def resume_screened(run: Run, starts: list[Start], results: list[Solved], bar: float) -> list[Solved]:
    """Step 4 of :func:`planner.runtime.level1.search_global`: the previous plan's screened starts,
    resumed where their J1 in the new scene is below ``bar`` (at most ``refine_classes`` of them,
    lowest first) and on another path than the minima found; the others kept where they stopped
    (the ``screen_classes`` lowest: a long drag's re-plans do not pile them up), as starts for the
    next re-plan, never as this plan's answer (unsolved here, they count as not feasible)."""
    seen = [sol.states for sol in minima(results)]
    out: list[Solved] = []
    resumed = 0
    for start in sorted(starts, key=lambda s: run.score(s.controls))[: run.options.screen_classes]:
        if (resumed < run.options.refine_classes and run.score(start.controls) < bar
                and not any(same_path(run.states(start.controls), o) for o in seen)):
            resumed += 1
            out.append(solve_start(run, start))
        else:
            kept = run.kept(start, "best_effort", "screened in an earlier plan, not resumed")
            out.append((start, dataclasses.replace(kept, capped=True, feasible=False)))
    return out


def _worsened(results: list[Solved]) -> bool:
    """Whether the change raised the best previous minimum (by more than ``WORSENED``): only then
    can the stage's best start, refined by the previous plan into one of its minima, now end
    elsewhere and lower."""
    followed = [(start, sol) for start, sol in results if sol is not None and sol.feasible]
    if not followed:
        return True
    start, sol = min(followed, key=lambda item: item[1].objective)
    return start.previous_j1 is None or sol.objective > (1.0 + WORSENED) * start.previous_j1


def worth_refining(run: Run, results: list[Solved], fresh: list[Start],
                   bar: float) -> tuple[list[Start], list[Start]]:
    """The global stage's starts a re-plan refines beside the previous minima (step 3 of
    :func:`planner.runtime.level1.search_global`), and those it screens.

    ``results``: the previous minima, followed or left; ``bar``: the best feasible J1 among them.
    Only starts on another path than every previous minimum count.  Refined: those whose profile
    beats ``bar``, and those of a new class among the stage's first ``refine_classes`` (a cold plan
    refines them whatever their J1: no previous minimum stands for their class).  Screened
    (:func:`planner.runtime.local_solves.screen`): the further ones of a new class (no start of the
    previous plans had it: the change reordered the classes the stage ranks first, as a new gap
    does; a cold plan would screen them too), and the stage's best profile where the
    change raised the best previous minimum (:func:`_worsened`), since a coarse profile often
    refines far below its J1.  An off-road start has no J1 to compare: it is refined only where no
    previous minimum is feasible.
    """
    found = minima(results)
    seen = [sol.states for sol in found]
    feasible = any(sol.feasible for sol in found)
    known = frozenset().union(*(start.classes for start, _ in results))
    on_road = [s for s in fresh if run.keeps_road(s.controls)]
    best = min(on_road, key=lambda s: s.hint) if on_road and _worsened(results) else None
    refine: list[Start] = []
    screens: list[Start] = []
    top = fresh[: run.options.refine_classes]  # the starts a cold plan refines whatever their J1
    for s in fresh:
        states = run.states(s.controls)
        if any(same_path(states, o) for o in seen):
            continue
        new_class = not s.classes <= known
        if s not in on_road:
            if not feasible:
                refine.append(s)
        elif s.hint < bar or (new_class and s in top):
            refine.append(s)
        elif s is best or new_class:
            screens.append(s)
    return refine, screens


# --------------------------------------------------------------------------- what level 2 takes from it


@dataclass(frozen=True, eq=False)
class Level2Basis:
    """What level 2 of a re-plan takes from the previous plan (:func:`level2_start`,
    :func:`level2_untouched`): its level-2 controls and primal-dual point, its status and its J1
    at both levels; small enough to send a helper process with a level-2 solve."""

    controls: np.ndarray
    warm: WarmStart | None
    status: Status
    J1_level1: float
    J1_level2: float
    worst_level1: float = 0.0
    """The largest obstacle's term of J1 of the level-1 path (the worst-off principle's bound)."""
    worst_level2: float = 0.0

    @staticmethod
    def of(previous: PlanResult | None) -> Level2Basis | None:
        if previous is None:
            return None
        return Level2Basis(previous.level2.controls, previous.warm_level2, previous.status,
                           previous.J1_level1, previous.J1_level2,
                           max(previous.terms_level1.values(), default=0.0),
                           max(previous.terms_level2.values(), default=0.0))


def level2_start(run: Run, best: LocalSolution, bounds: Bounds, previous: Level2Basis | None) -> Start:
    """Level 2's start: the best level-1 path, or the previous plan's level-2 path where that is the better one.

    Both are feasible points of OCP2 when the previous level-2 path keeps the new bound (and the
    drivable area); then the one with the lower J2 (eq. 15, level 2's objective) is the better
    start, whichever manoeuvre class the level-1 path took (at J1* = 0 every contact-free path is
    a level-1 minimiser).  The previous primal-dual point is used where it is this solver's (a
    level 2 finished by IPOPT gives the stage solver none: its path then starts cold).  A level-1
    point that was kept without a solve has no dual point either: level 2 then starts cold.

    Where the level-1 path is the start, the stage SQP takes the previous level-2 multipliers with
    it (its warm start is the multipliers only; those of the J1 row and the active limits of OCP2
    are a far better guess than level 1's, which has no J1 row; see docs/decisions.md, 'Level 2's
    warm multipliers').
    """
    start = Start("level 2", best.controls, best.warm, "warm" if best.iterations > 0 else "cold")
    if previous is None or previous.controls.shape != best.controls.shape:
        return start
    prev2 = previous.warm
    usable = prev2 is not None and prev2.key == run.solver.key and prev2.data is not None
    u = previous.controls
    dt = run.tr.params.dt
    if (not bounds.keeps(run.j1(u), run.terms(u) if run.worst_off else None) or not run.feasible(u)
            or j2(u[:, 1], dt) > j2(best.controls[:, 1], dt) * (1 + 1e-6) + 1e-12):  # a tie: its duals help
        if usable and not isinstance(run.solver, NodeSolver):  # (IPOPT's warm mode also keeps a tiny barrier)
            return Start("level 2", best.controls, prev2, "warm")
        return start
    if usable:
        return Start("level 2", u, prev2, "warm")
    return Start("level 2", u)


def level2_untouched(run: Run, start: Start, bounds: Bounds, previous: Level2Basis) -> bool:
    """Whether level 2's start is the previous plan's converged level-2 point and the change did not
    touch it: the same bound of eq. (16) (J1* as it was) and its J1 as it was (within
    ``UNTOUCHED``); then it is still that minimiser of OCP2 (J2 of eq. 15 does not depend on the
    obstacles), and it is kept as it is."""
    if start.mode != "warm" or start.controls is not previous.controls:
        return False
    if previous.status not in ("optimal", "acceptable"):
        return False
    before, worst_before, _ = principle_bounds(run.tr.principle, previous.J1_level1, previous.worst_level1,
                                               run.scenario.epsilon, run.floor)

    def same(a: float, b: float) -> bool:
        return a == b or abs(a - b) <= UNTOUCHED * max(b, run.floor)

    if not same(run.j1(start.controls), previous.J1_level2) or not same(bounds.total, before):
        return False
    if not run.worst_off:
        return True
    worst = float(np.max(run.terms(start.controls), initial=0.0))
    return same(worst, previous.worst_level2) and same(bounds.worst, worst_before)
