"""A run's arrays for the scientific Python stack: xarray, pandas, CSV and netCDF.

* :func:`to_xarray` gives an ``xarray.Dataset`` whose dimensions are those of the result schema
  (:mod:`uavtrack.sim.results.schema`): ``time`` (K+1 sample times), ``step`` (K control steps),
  ``uav`` (n, numbered from 1) and the labelled component dimensions, named after the schema's
  with ``_label`` appended (an array and a dimension cannot share a name in a dataset):
  ``uav_state_label`` (x, y, psi, v, omega), ``target_state_label`` and ``target_state_col_label``
  (x, vx, y, vy), ``measurement_label`` (range, bearing) and ``control_label`` (u_v, u_omega).
  Every array keeps its units and meaning as attributes; the run's metadata is in the dataset's
  attributes.
* :func:`time_columns` and :func:`uav_columns` give the same data as flat columns (one row per
  sample time, or per sample time and UAV); :func:`to_dataframe` wraps them in a
  ``pandas.DataFrame``, :func:`~uavtrack.sim.results.export.export_run` writes them as CSV.

xarray and pandas are optional (``pip install 'uavtrack[data]'``); CSV export needs neither.
"""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ...core.optional import require
from ...estimation.metrics import position_error
from ...estimation.target_model import POSITION_INDEX
from .io import strict_json
from .schema import LABELS, spec_of

EXPORT_FORMATS = ("csv", "netcdf")
"""Formats of :func:`~uavtrack.sim.results.export.export_run`."""

TIME_CSV = "timeseries.csv"
UAV_CSV = "uav_timeseries.csv"
NETCDF_FILE = "run.nc"

# Units of each component of the labelled dimensions, for column names and coordinates.
COMPONENT_UNITS: dict[str, tuple[str, ...]] = {
    "uav_state": ("m", "m", "rad", "m/s", "rad/s"),
    "target_state": ("m", "m/s", "m", "m/s"),
    "measurement": ("m", "rad"),
    "control": ("m/s", "rad/s"),
    "altitude": ("m", "m/s"),          # 3-D runs only: [h, h_dot]
}

# Scalars of meta.json copied to top-level dataset attributes (the whole meta is in attrs["meta"]).
_META_ATTRS = ("scenario_name", "seed", "duration", "steps", "n_uavs", "schema_version")


def xarray_dim(dim: str) -> str:
    """The dataset's name of schema dimension ``dim``: ``time``, ``step`` and ``uav`` as they are,
    the component dimensions with ``_label`` appended (``uav_state`` -> ``uav_state_label``)."""
    return dim if dim in ("time", "step", "uav") else f"{dim}_label"


def _unit_suffix(unit: str) -> str:
    return unit.replace("/", "_").replace("^", "").replace(" ", "")


def _meta_attrs(meta: Mapping[str, Any]) -> dict[str, Any]:
    """netCDF-safe attributes: a few scalars, and the whole metadata as JSON text."""
    attrs: dict[str, Any] = {}
    for key in _META_ATTRS:
        value = meta.get(key)
        if isinstance(value, (bool, np.bool_)):
            attrs[key] = int(value)
        elif isinstance(value, (int, float, str)):
            attrs[key] = value
    controller = meta.get("controller")
    if isinstance(controller, Mapping) and isinstance(controller.get("name"), str):
        attrs["controller"] = controller["name"]
    env = meta.get("environment")
    if isinstance(env, Mapping):
        for key, name in (("uavtrack", "uavtrack_version"), ("git_commit", "git_commit")):
            if isinstance(env.get(key), str):
                attrs[name] = env[key]
    attrs["meta"] = strict_json(dict(meta), sort_keys=True)
    return attrs


def to_xarray(result) -> Any:
    """The run as an ``xarray.Dataset`` with the schema's named dimensions.

    Parameters
    ----------
    result : a :class:`~uavtrack.sim.results.run_result.RunResult`.

    Returns
    -------
    ``xarray.Dataset`` with coordinates ``time`` (s, K+1), ``step`` (k = 0..K-1, with
    ``step_time``: t[k] in s), ``uav`` (1..n) and the component labels (``uav_state_label`` =
    x, y, psi, v, omega; ``target_state_label`` = x, vx, y, vy; ``measurement_label`` = range,
    bearing; ``control_label`` = u_v, u_omega; in 3-D runs ``altitude_label`` = h, h_dot; each
    component dimension only where a stored array has it, with the units of every component in a
    ``<dim>_units`` coordinate, e.g. ``uav_state_label_units``). One data variable per
    stored array, with attributes ``units`` and ``description`` from the schema. Dataset
    attributes: ``scenario_name``, ``controller``, ``seed``, ``duration``, ``steps``, ``n_uavs``,
    ``uavtrack_version``, ``git_commit`` and ``meta`` (the whole ``meta.json``, as JSON text;
    ``json.loads(ds.attrs["meta"])`` gives it back).

    Raises
    ------
    MissingDependency : xarray is not installed (one line naming ``uavtrack[data]``).
    """
    xr = require("xarray", "data", "RunResult.to_xarray()")
    arrays = result.arrays
    t = np.asarray(arrays["t"], dtype=float)
    K, n = t.shape[0] - 1, np.asarray(arrays["uav_state"]).shape[1]
    coords: dict[str, Any] = {
        "time": ("time", t, {"units": "s", "description": "sample time t[k] = k Ts"}),
        "step": ("step", np.arange(K), {"description": "control step k, applied over [t[k], t[k+1])"}),
        "step_time": ("step", t[:-1], {"units": "s", "description": "start t[k] of control step k"}),
        "uav": ("uav", np.arange(1, n + 1), {"description": "UAV number, from 1"}),
    }
    used = {d for name in arrays if (spec := spec_of(name)) is not None for d in spec.dims}
    for dim, labels in LABELS.items():
        if dim not in used:   # e.g. the altitude components of a planar run
            continue
        coords[xarray_dim(dim)] = (xarray_dim(dim), list(labels))
        units = COMPONENT_UNITS.get(dim if dim != "target_state_col" else "target_state")
        if units:
            coords[f"{xarray_dim(dim)}_units"] = (xarray_dim(dim), list(units))
    data_vars = {}
    for name, value in arrays.items():
        spec = spec_of(name)
        if spec is None:
            continue
        data_vars[name] = (tuple(xarray_dim(d) for d in spec.dims), np.asarray(value),
                           {"units": spec.units, "description": spec.doc})
    return xr.Dataset(data_vars, coords=coords, attrs=_meta_attrs(result.meta))


def _steps_padded(values: np.ndarray, K: int) -> np.ndarray:
    """A (K, ...) per-step array on the K+1 sample-time rows: the last row has none (NaN)."""
    v = np.asarray(values)
    if v.dtype.kind == "b" or v.dtype.kind in "iu":
        out = np.full((K + 1,) + v.shape[1:], np.nan)
        out[:K] = v.astype(float)
        return out
    if v.dtype.kind in "US":
        out = np.full((K + 1,) + v.shape[1:], "", dtype=v.dtype)
        out[:K] = v
        return out
    out = np.full((K + 1,) + v.shape[1:], np.nan)
    out[:K] = v
    return out


def time_columns(result) -> dict[str, np.ndarray]:
    """One column per quantity, one row per sample time t[k] (K+1 rows); units in the names.

    Columns: ``k``, ``t_s``; the true target and its estimate (``target_x_m``, ``target_vx_m_s``,
    ..., ``estimate_x_m``, ...), ``position_error_m``, ``filter_sigma_m`` (``sqrt(P_xx + P_yy)``),
    ``entropy_nats``; per UAV i (from 1) its state (``uav1_x_m``, ``uav1_psi_rad``, ...), its
    measurement and status, its command and applied control; the per-step solver columns
    (``solver_iterations``, ``solver_status``, ``solver_success``, ``fallback``, ``objective``,
    ``solve_time_s``, ``solver_time_s``, ``stat_*``). A per-step column holds step k on row k;
    its last row (t[K], after the last step) is empty (NaN, or "" for the status text).
    """
    a = result.arrays
    t = np.asarray(a["t"], dtype=float)
    K = t.shape[0] - 1
    n = np.asarray(a["uav_state"]).shape[1]
    cols: dict[str, np.ndarray] = {"k": np.arange(K + 1), "t_s": t}
    for prefix, key in (("target", "target_state"), ("estimate", "target_estimate")):
        for j, (label, unit) in enumerate(zip(LABELS["target_state"], COMPONENT_UNITS["target_state"])):
            cols[f"{prefix}_{label}_{_unit_suffix(unit)}"] = np.asarray(a[key])[:, j]
    cols["position_error_m"] = position_error(a["target_state"], a["target_estimate"])
    cov = np.asarray(a["target_covariance"])
    i, j = POSITION_INDEX
    cols["filter_sigma_m"] = np.sqrt(cov[:, i, i] + cov[:, j, j])
    cols["entropy_nats"] = np.asarray(a["entropy"], dtype=float)
    for u in range(n):
        for c in _uav_columns_of(a, u, K).items():
            cols[f"uav{u + 1}_{c[0]}"] = c[1]
    for name in ("solver_iterations", "solver_status", "solver_success", "fallback", "objective"):
        if name in a:
            cols[name] = _steps_padded(a[name], K)
    for name in ("solve_time", "solver_time"):
        if name in a:
            cols[f"{name}_s"] = _steps_padded(a[name], K)
    for name in sorted(k for k in a if k.startswith("stat_")):
        cols[name] = _steps_padded(a[name], K)
    return cols


def _uav_columns_of(a: Mapping[str, np.ndarray], u: int, K: int) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for j, (label, unit) in enumerate(zip(LABELS["uav_state"], COMPONENT_UNITS["uav_state"])):
        out[f"{label}_{_unit_suffix(unit)}"] = np.asarray(a["uav_state"])[:, u, j]
    for j, (label, unit) in enumerate(zip(LABELS["measurement"], COMPONENT_UNITS["measurement"])):
        out[f"{label}_{_unit_suffix(unit)}"] = np.asarray(a["measurement"])[:, u, j]
    out["measurement_status"] = np.asarray(a["measurement_status"])[:, u]
    for prefix, key in (("cmd_", "control_cmd"), ("", "control")):
        for j, (label, unit) in enumerate(zip(LABELS["control"], COMPONENT_UNITS["control"])):
            out[f"{prefix}{label}_{_unit_suffix(unit)}"] = _steps_padded(np.asarray(a[key])[:, u, j], K)
    # 3-D runs: altitude and climb rate, the elevation measured, the climb command and climb applied
    if "uav_altitude" in a:
        for j, (label, unit) in enumerate(zip(LABELS["altitude"], COMPONENT_UNITS["altitude"])):
            out[f"{label}_{_unit_suffix(unit)}"] = np.asarray(a["uav_altitude"])[:, u, j]
    if "measurement_elevation" in a:
        out["elevation_rad"] = np.asarray(a["measurement_elevation"])[:, u]
    for name, key in (("cmd_u_h_m_s", "climb_cmd"), ("u_h_m_s", "climb")):
        if key in a:
            out[name] = _steps_padded(np.asarray(a[key])[:, u], K)
    return out


def uav_columns(result) -> dict[str, np.ndarray]:
    """One row per sample time and UAV ((K+1) n rows, time-major): ``k``, ``t_s``, ``uav`` (from
    1), the UAV's state, measurement, status, command and applied control (names as in
    :func:`time_columns` without the ``uav<i>_`` prefix), and the range and LOS bearing to the
    true target (``true_range_m``, ``true_bearing_rad``)."""
    a = result.arrays
    t = np.asarray(a["t"], dtype=float)
    K = t.shape[0] - 1
    n = np.asarray(a["uav_state"]).shape[1]
    per = [_uav_columns_of(a, u, K) for u in range(n)]
    target = np.asarray(a["target_state"])[:, list(POSITION_INDEX)]
    d = target[:, None, :] - np.asarray(a["uav_state"])[:, :, :2]
    cols: dict[str, np.ndarray] = {"k": np.repeat(np.arange(K + 1), n), "t_s": np.repeat(t, n),
                                   "uav": np.tile(np.arange(1, n + 1), K + 1)}
    for name in per[0]:
        cols[name] = np.stack([p[name] for p in per], axis=1).reshape(-1)
    cols["true_range_m"] = np.hypot(d[..., 0], d[..., 1]).reshape(-1)
    cols["true_bearing_rad"] = np.arctan2(d[..., 1], d[..., 0]).reshape(-1)
    return cols


def to_dataframe(result, per: str = "time") -> Any:
    """The run as a tidy ``pandas.DataFrame``.

    ``per="time"``: one row per sample time (:func:`time_columns`, indexed by ``k``);
    ``per="uav"``: one row per sample time and UAV (:func:`uav_columns`, indexed by ``k, uav``).
    Units are in the column names (``t_s``, ``position_error_m``, ``uav1_v_m_s``); the run's
    metadata is in ``df.attrs["meta"]``.

    Raises
    ------
    ValueError : ``per`` is not ``"time"`` or ``"uav"``.
    MissingDependency : pandas is not installed (one line naming ``uavtrack[data]``).
    """
    if per not in ("time", "uav"):
        raise ValueError(f"per = {per!r}: allowed: 'time', 'uav'")
    pd = require("pandas", "data", "RunResult.to_dataframe()")
    cols = time_columns(result) if per == "time" else uav_columns(result)
    df = pd.DataFrame(cols)
    df = df.set_index(["k"] if per == "time" else ["k", "uav"])
    df.attrs["meta"] = json.loads(strict_json(dict(result.meta)))
    return df


def columns_csv(cols: Mapping[str, np.ndarray]) -> str:
    """Columns as CSV text (header row; floats in full precision with ``repr``, NaN empty)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = list(cols)
    w.writerow(names)
    data = [np.asarray(cols[c]) for c in names]
    for row in zip(*data):
        out = []
        for v in row:
            if isinstance(v, (float, np.floating)):
                out.append("" if not np.isfinite(v) else repr(float(v)))
            elif isinstance(v, (np.bool_, bool)):
                out.append("1" if v else "0")
            elif isinstance(v, (np.integer, int)):
                out.append(str(int(v)))
            else:
                out.append(str(v))
        w.writerow(out)
    return buf.getvalue()


def netcdf_bytes(result, path: Path) -> bytes:
    """The dataset as netCDF, written by xarray to a temporary file (any installed engine)."""
    ds = to_xarray(result)
    for name, var in list(ds.data_vars.items()):
        if var.dtype.kind == "b":   # netCDF 3 has no boolean type
            ds[name] = var.astype("i1").assign_attrs(var.attrs, flag_values="0 1", flag_meanings="false true")
    engine = None
    try:
        import netCDF4  # noqa: F401
    except ImportError:
        try:
            import h5netcdf  # noqa: F401
            engine = "h5netcdf"
        except ImportError:
            engine = "scipy"   # netCDF 3 (64-bit offset), through scipy.io
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / path.name
        ds.to_netcdf(f, engine=engine)
        return f.read_bytes()
