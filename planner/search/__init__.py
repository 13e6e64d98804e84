"""The global stage of level 1: control profiles rolled out and scored before any local solve
(:mod:`planner.search.global_stage`), and the manoeuvre seeds of the multi-start search."""
