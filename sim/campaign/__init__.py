"""Monte Carlo campaigns: many seeded runs per controller on Dask distributed."""
