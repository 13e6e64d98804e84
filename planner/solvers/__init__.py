"""Local solvers of the two-level problem behind one interface (:mod:`planner.solvers.local`):
the stage-structured SQP (:mod:`planner.solvers.stage_sqp`, the default) and IPOPT on the node
grid (:mod:`planner.solvers.node_grid`, :mod:`planner.solvers.node_solve`).
"""
