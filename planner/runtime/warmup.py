"""Compile ahead of the first plan: a plan of each given scenario builds its problem's compiled
functions (the stage SQP's, level 2's and the global stage's kernels), which later plans of scenes
with the same layout reuse in this process, and the C kernels, which every process reuses from the
kernel cache on disk (:mod:`planner.native`).

``csplan warmup`` runs it ahead of time (a Docker build step, a workshop laptop before the room
arrives); ``csplan serve`` runs it in the background at start (:mod:`app.warmup`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from planner.model.scenario import Scenario, load_scenario
from planner.options import PlannerOptions
from planner.result import PlanResult
from planner.runtime.pipeline import plan


@dataclass(frozen=True)
class WarmedScenario:
    """One scenario warmed: its name, the plan's status and how long the plan took [s]."""

    name: str
    status: str
    seconds: float


def default_scenarios(folder: str | Path) -> list[tuple[str, Scenario]]:
    """The scenario files at the top of ``folder`` (the built-in ones: the paper's), by file name."""
    return [(path.stem, load_scenario(path)) for path in sorted(Path(folder).glob("*.json"))]


PlanFn = Callable[[Scenario], PlanResult]


def warm_up(scenarios: Iterable[tuple[str, Scenario]], options: PlannerOptions | None = None,
            on_done: Callable[[WarmedScenario], None] | None = None, plan_fn: PlanFn | None = None
            ) -> list[WarmedScenario]:
    """Plan each of ``scenarios`` once, in order (``plan_fn``: the plan to run, by default
    :func:`planner.plan` with ``options``); ``on_done`` hears of each as it ends."""
    run: PlanFn = plan_fn or (lambda sc: plan(sc, options=options))
    out: list[WarmedScenario] = []
    for name, scenario in scenarios:
        t0 = time.perf_counter()
        result = run(scenario)
        done = WarmedScenario(name, result.status, time.perf_counter() - t0)
        out.append(done)
        if on_done is not None:
            on_done(done)
    return out
