"""The result schema: every array a run stores, in one table.

One row per array: its name, its dimensions, its dtype, its units, the file that holds it and
what index k means. The table drives the runner's allocation (:func:`allocate`), the loader's
checks of names, shapes and dtypes (:func:`check_arrays`), the table of docs/records.md
(:func:`markdown_table`) and the dimension names of ``RunResult.to_xarray``.

Dimensions: ``time`` (K+1 sample times t[k] = k Ts), ``step`` (K control steps), ``uav`` (n),
``uav_state`` (5: x, y, psi, v, omega), ``target_state`` and ``target_state_col`` (4: x, vx, y,
vy), ``measurement`` (2: range, bearing), ``control`` (2: u_v, u_omega), ``altitude`` (2: h, h_dot; 3-D
runs only).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ...core.errors import UavtrackError
from ...estimation.innovations import MeasurementStatus
from ...estimation.target_model import TARGET_STATE_LABELS
from ...ocp.uav_model import CONTROL_LABELS, UAV_STATE_LABELS
from ...ocp.uav_model_3d import ALTITUDE_LABELS

RESULTS_FILE = "results.npz"
TIMING_FILE = "timing.npz"
STAT_PREFIX = "stat_"

LABELS: dict[str, tuple[str, ...]] = {
    "uav_state": UAV_STATE_LABELS, "target_state": TARGET_STATE_LABELS, "target_state_col": TARGET_STATE_LABELS,
    "measurement": ("range", "bearing"), "control": CONTROL_LABELS, "altitude": ALTITUDE_LABELS,
}
"""Coordinate labels of the fixed-size dimensions."""


@dataclass(frozen=True)
class ArraySpec:
    """One stored array: ``dims`` name its axes, ``dtype`` its numpy dtype (``kind`` is checked)."""

    name: str
    dims: tuple[str, ...]
    dtype: str
    units: str
    file: str
    doc: str
    required: bool = True


SCHEMA: tuple[ArraySpec, ...] = (
    ArraySpec("t", ("time",), "float64", "s", RESULTS_FILE, "time t[k] = k Ts"),
    ArraySpec("uav_state", ("time", "uav", "uav_state"), "float64", "m, m, rad, m/s, rad/s", RESULTS_FILE,
              "true UAV state [x, y, psi, v, omega] at t[k]"),
    ArraySpec("target_state", ("time", "target_state"), "float64", "m, m/s, m, m/s", RESULTS_FILE,
              "true target state [x, vx, y, vy] at t[k]"),
    ArraySpec("measurement", ("time", "uav", "measurement"), "float64", "m, rad", RESULTS_FILE,
              "[range, bearing] taken at t[k]; NaN where none was taken or the sensor does not measure it"),
    ArraySpec("measurement_status", ("time", "uav"), "int8", "", RESULTS_FILE,
              "0 used, 1 missing, 2 non-finite (skipped), 3 rejected by the gate, 4 closer than min_range, "
              "5 beyond the radar horizon (3-D runs)"),
    ArraySpec("target_estimate", ("time", "target_state"), "float64", "m, m/s, m, m/s", RESULTS_FILE,
              "EIF posterior mean at t[k], after fusing measurement[k]"),
    ArraySpec("target_covariance", ("time", "target_state", "target_state_col"), "float64", "(m, m/s)^2",
              RESULTS_FILE, "EIF posterior covariance at t[k]"),
    ArraySpec("target_information", ("time", "target_state", "target_state_col"), "float64", "(m, m/s)^-2",
              RESULTS_FILE, "EIF posterior information Y = P^-1 at t[k]", required=False),
    ArraySpec("entropy", ("time",), "float64", "nats", RESULTS_FILE, "entropy of eq. (17) of that posterior"),
    ArraySpec("pcrb_information", ("time", "target_state", "target_state_col"), "float64", "(m, m/s)^-2",
              RESULTS_FILE, "posterior Cramer-Rao bound J_k at the true target along the flown trajectories, "
              "counting the measurements the filter fused", required=False),
    ArraySpec("pcrb_position_sigma", ("time",), "float64", "m",
              RESULTS_FILE, "sqrt(trace of the position block of J_k^-1): the floor of the position RMSE", required=False),
    ArraySpec("control_cmd", ("step", "uav", "control"), "float64", "m/s, rad/s", RESULTS_FILE,
              "[u_v, u_omega] computed at t[k] from the posterior at t[k]"),
    ArraySpec("control", ("step", "uav", "control"), "float64", "m/s, rad/s", RESULTS_FILE,
              "the same after saturation to eq. (2), applied over [t[k], t[k+1])"),
    ArraySpec("solver_iterations", ("step",), "int64", "", RESULTS_FILE, "the controller's iterations at step k"),
    ArraySpec("solver_status", ("step",), "<U32", "", RESULTS_FILE, "the controller's status text at step k"),
    ArraySpec("solver_success", ("step",), "bool", "", RESULTS_FILE, "the controller's solve succeeded"),
    ArraySpec("fallback", ("step",), "bool", "", RESULTS_FILE, "the command is not a fresh plan's first command"),
    ArraySpec("objective", ("step",), "float64", "", RESULTS_FILE, "Phi of the returned plan (NaN if none)",
              required=False),
    ArraySpec("solve_time", ("step",), "float64", "s", TIMING_FILE,
              "wall time of the whole controller call, Python included", required=False),
    ArraySpec("solver_time", ("step",), "float64", "s", TIMING_FILE, "wall time inside the solver",
              required=False),
    # 3-D runs only (a [three_d] table): the altitude channel and the elevation column
    ArraySpec("uav_altitude", ("time", "uav", "altitude"), "float64", "m, m/s", RESULTS_FILE,
              "3-D runs: true UAV altitude [h, h_dot] at t[k]", required=False),
    ArraySpec("measurement_elevation", ("time", "uav"), "float64", "rad", RESULTS_FILE,
              "3-D runs: elevation of the line of sight taken at t[k] (NaN where none or not measured)",
              required=False),
    ArraySpec("climb_cmd", ("step", "uav"), "float64", "m/s", RESULTS_FILE,
              "3-D runs: climb-rate command u_h computed at t[k]", required=False),
    ArraySpec("climb", ("step", "uav"), "float64", "m/s", RESULTS_FILE,
              "3-D runs: the same after saturation to abs(u_h) <= climb_max", required=False),
)
BY_NAME: dict[str, ArraySpec] = {a.name: a for a in SCHEMA}
THREE_D_ARRAYS: tuple[str, ...] = ("uav_altitude", "measurement_elevation", "climb_cmd", "climb")
"""Arrays only 3-D runs hold; :func:`allocate` makes them only when asked by name."""
FINITE: tuple[str, ...] = ("t", "uav_state", "target_state", "target_estimate", "target_covariance",
                           "target_information", "entropy", "control_cmd", "control")
"""Arrays that are finite in every run the runner writes (an aborted run ends at its last sane state)."""
TIMING_KEYS: tuple[str, ...] = tuple(a.name for a in SCHEMA if a.file == TIMING_FILE)
REQUIRED: tuple[str, ...] = tuple(a.name for a in SCHEMA if a.required and a.file == RESULTS_FILE)
STAT_SPEC = ArraySpec(STAT_PREFIX + "*", ("step",), "float64", "", RESULTS_FILE,
                      "further per-step scalars of the controller, e.g. stat_bound_violation, stat_J_hold, "
                      "stat_sigma (NaN where a step lacks it)", required=False)


class SchemaError(UavtrackError, ValueError):
    """Arrays that do not fit the schema; ``str(err)`` is one line naming the array."""


def spec_of(name: str) -> ArraySpec | None:
    """The schema row of array ``name`` (``stat_*`` included), or None if it is not in the schema."""
    if name in BY_NAME:
        return BY_NAME[name]
    return STAT_SPEC if name.startswith(STAT_PREFIX) else None


def dim_sizes(steps: int, n_uavs: int) -> dict[str, int]:
    """The size of every dimension for K = ``steps`` and n = ``n_uavs``."""
    return {"time": steps + 1, "step": steps, "uav": n_uavs, **{d: len(v) for d, v in LABELS.items()}}


def allocate(steps: int, n_uavs: int, names: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """Uninitialised arrays of the schema (all of it, or ``names``) for a run of K steps and n UAVs."""
    sizes = dim_sizes(steps, n_uavs)
    out = {}
    for spec in SCHEMA:
        if (names is None and spec.name not in THREE_D_ARRAYS) or (names is not None and spec.name in names):
            out[spec.name] = np.empty(tuple(sizes[d] for d in spec.dims), dtype=spec.dtype)
    return out


def check_arrays(arrays: Mapping[str, np.ndarray], where: str = "") -> tuple[int, int]:
    """Check names, dtypes and shapes against the schema; return (K, n).

    SchemaError (one line naming ``where`` and the array) if a required array is missing, an
    array has the wrong kind of dtype, or its shape disagrees with the others' (for instance a
    ``control`` of another length than ``t`` minus one), an array of :data:`FINITE` holds NaN
    or infinity, ``t`` does not start at 0 and increase, or a measurement status is unknown.
    """
    lead = f"{where}: " if where else ""
    for name, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise SchemaError(f"{lead}array {name!r} has dtype object; refusing to pickle")
    missing = [name for name in REQUIRED if name not in arrays]
    if missing:
        raise SchemaError(f"{lead}missing arrays {', '.join(missing)}")
    t = np.asarray(arrays["t"])
    x = np.asarray(arrays["uav_state"])
    if t.ndim != 1 or t.shape[0] < 2:
        raise SchemaError(f"{lead}array 't' has shape {t.shape}; expected (K+1,) with K >= 1 steps")
    if x.ndim != 3 or x.shape[0] != t.shape[0] or x.shape[1] < 1:
        raise SchemaError(f"{lead}array 'uav_state' has shape {x.shape}; expected ({t.shape[0]}, n, 5)")
    steps, n = t.shape[0] - 1, x.shape[1]
    sizes = dim_sizes(steps, n)
    for name, value in arrays.items():
        spec = spec_of(name)
        if spec is None:
            continue
        a = np.asarray(value)
        expected = tuple(sizes[d] for d in spec.dims)
        if a.shape != expected:
            raise SchemaError(f"{lead}array {name!r} has shape {a.shape}; expected {expected} "
                              f"({', '.join(spec.dims)}) for K = {steps} steps and n = {n} UAVs")
        want = np.dtype(spec.dtype)
        if a.dtype.kind != want.kind and not (want.kind == "f" and a.dtype.kind in "iu"):
            raise SchemaError(f"{lead}array {name!r} has dtype {a.dtype}; expected {want}")
    for name in FINITE:
        if name in arrays and not np.isfinite(arrays[name]).all():
            raise SchemaError(f"{lead}array {name!r} holds NaN or infinite values; a run's {name} is always finite")
    if t[0] != 0 or not np.all(np.diff(t) > 0):
        raise SchemaError(f"{lead}array 't' must start at 0 and increase")
    status = np.asarray(arrays["measurement_status"])
    top = int(max(MeasurementStatus))
    if status.size and (status.min() < 0 or status.max() > top):
        raise SchemaError(f"{lead}array 'measurement_status' holds codes outside 0..{top}")
    return steps, n


def markdown_table() -> str:
    """The table of result arrays in docs/records.md."""
    rows = ["| array | file | dims | units | meaning at index k |", "|---|---|---|---|---|"]
    for spec in SCHEMA + (STAT_SPEC,):
        rows.append(f"| `{spec.name}` | {spec.file} | ({', '.join(spec.dims)}) | {spec.units} | {spec.doc} |")
    return "\n".join(rows)
