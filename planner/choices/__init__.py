"""Severity constants estimated from choices between two planned paths (a conjoint study on real paths).

:mod:`~planner.choices.groups` regroups eq. (12) by the constants to estimate,
:mod:`~planner.choices.model` is the logit choice model and its fit, and
:mod:`~planner.choices.design` plans the pool of paths and picks the pairs (fixed or adaptive).
"""
