"""The global stage of level 1 (:mod:`planner.search.global_stage`, reusing work through
:mod:`planner.search.stage_cache`) and the manoeuvre seeds of the multi-start search
(:mod:`planner.search.seeds`); the ``_``-modules are the stage's parts (roll-out, controls, road,
beam, polish)."""
