"""Many plans at once: severity sweeps over a grid, where their cells run (a local pool or Dask),
and comparisons of two plans."""
