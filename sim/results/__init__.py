"""Run results: the array schema, the run directory on disk, summaries."""
