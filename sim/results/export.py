"""Export a saved run as CSV or netCDF (``uavtrack export``).

The conversions are :mod:`uavtrack.sim.results.interop`'s; this module loads the run and writes the
files, all or nothing.
"""
from __future__ import annotations

from pathlib import Path

from .interop import (EXPORT_FORMATS, NETCDF_FILE, TIME_CSV, UAV_CSV, columns_csv, netcdf_bytes, time_columns,
                      uav_columns)
from .io import write_files
from .run_result import ResultsError, RunResult


def export_run(directory: str | Path, fmt: str, out: str | Path | None = None) -> list[Path]:
    """Write a saved run as CSV or netCDF.

    Parameters
    ----------
    directory : a results directory (see :meth:`RunResult.save`).
    fmt : ``"csv"``: ``timeseries.csv`` (one row per sample time, :func:`~uavtrack.sim.results.interop.time_columns`) and
        ``uav_timeseries.csv`` (one row per sample time and UAV, :func:`~uavtrack.sim.results.interop.uav_columns`);
        ``"netcdf"``: ``run.nc`` (:func:`~uavtrack.sim.results.interop.to_xarray`; netCDF4 through netCDF4 or h5netcdf if
        installed, else netCDF 3 through scipy).
    out : where to write (created if needed); default: ``directory``.

    Returns
    -------
    list of Path
        the written files.

    Raises
    ------
    ResultsError
        the run cannot be read, or ``out`` cannot be written (one line).
    ValueError
        ``fmt`` is unknown (the message names the allowed formats).
    MissingDependency
        xarray is needed for netCDF and is not installed.

    Nothing is written when one of these is raised.
    """
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"format {fmt!r} is unknown; allowed: {', '.join(EXPORT_FORMATS)}")
    result = RunResult.load(directory)
    dest = Path(out) if out is not None else Path(directory)
    if dest.exists() and not dest.is_dir():
        raise ResultsError(f"{dest}: exists and is not a directory")
    if fmt == "csv":
        files = {TIME_CSV: columns_csv(time_columns(result)).encode(),
                 UAV_CSV: columns_csv(uav_columns(result)).encode()}
    else:
        files = {NETCDF_FILE: netcdf_bytes(result, dest / NETCDF_FILE)}
    return write_files(dest, files, "the export")
