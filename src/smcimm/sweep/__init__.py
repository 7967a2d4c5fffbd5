"""Monte Carlo sweeps of scenario variants: the grid, the dask cluster, the results table, the runner."""
