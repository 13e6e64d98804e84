"""Local solvers of the two-level problem behind one interface (:mod:`planner.solvers.local`).

``stage_solver`` / ``stage_sqp`` (the default): the Gauss–Newton SQP over N stages, with its parts
``stage_eval`` (the iterate: roll-out, pruned severity pairs, stage derivatives), ``stage_road``
(the drivable-area rows), ``stage_qp`` (the condensed QP and DAQP) and ``stage_kernel`` (the
compiled stage functions); ``stage_reference`` is IPOPT on the same NLP, for tests and benchmarks.
``node_solve`` / ``node_grid``: IPOPT on the node-grid transcription.  Each solver reads the
problem from :mod:`planner.formulation` and imports no other solver.
"""
