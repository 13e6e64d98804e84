"""How a plan runs: :func:`planner.runtime.pipeline.plan` (global stage, local solves, level 2),
re-plans and :func:`~planner.runtime.pipeline.follow`, helper processes and memory settings."""
