"""How a plan runs: :func:`planner.runtime.pipeline.plan` (global stage, local solves, level 2) and
:func:`~planner.runtime.pipeline.follow` for live drags.

``pipeline`` (the two entry points and the result) reads top-down through ``run`` (what every
stage shares), ``level1`` (the starts and the search, eq. 12), ``local_solves`` (one start's
solves), ``replan`` (what a re-plan takes from the previous plan), ``answer`` (the level-1 answer
and its tie rule), ``level2`` (eqs. 15-16) and ``tasks`` (the work on helper processes of the
generic pool ``parallel``); ``problem_cache`` keeps the process's compiled problems and the global
stage's caches per ego; ``memory`` holds the allocator settings of a planning process."""
