"""What the planner is about: the scenario, the severity constants (Table 1), collision severity
(eqs. 1-6), the ego's kinematic bicycle model (eqs. 7-11) and the drivable area.

Imports numpy, CasADi and pydantic only: nothing of the solvers or the search.
"""
