"""Many plans at once: severity sweeps over a grid and comparisons of two plans.

A sweep's request is :mod:`~planner.studies.sweep_spec`, its records :mod:`~planner.studies.sweep_result`;
:mod:`~planner.studies.sweep_cells` plans cells, :mod:`~planner.studies.executor` runs blocks of them
(a local process pool or Dask), :mod:`~planner.studies.sweep` ties them together (``run_sweep``).
:mod:`~planner.studies.compare` sets two plans side by side.  Figures are drawn in :mod:`planner.io`.
"""
