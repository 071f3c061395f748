"""The stored form of a run of user models (:func:`~uavtrack.sim.closed_loop.model_loop.run_model_loop`).

Its arrays are sized by the models: a team may mix vehicles with different state and command
lengths and sensors with different measurements, so per-UAV arrays are padded with NaN to the
longest (``uav_state``, ``measurement``, ``control``), and ``meta["models"]`` names every
component. What every run has in common is kept in fixed shapes: ``pose`` (K+1, n, 4)
``[x, y, h, heading]``, the true and estimated target ``position`` (K+1, 2), the entropy and the
position error. Written and read like a paper run (atomic directory, no pickles), with
``meta["run_kind"] = "models"``.
"""
from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ...estimation.consistency import anees_band
from .run_result import ResultsError, RunResult

MODEL_RUN_KIND = "models"

MODEL_ARRAYS: dict[str, str] = {
    "t": "s, time t[k] = k Ts (K+1,)",
    "pose": "m, m, m, rad: every UAV's [x, y, h, heading] (K+1, n, 4)",
    "uav_state": "every UAV's state, NaN-padded to the longest (K+1, n, max nx); names in meta['models']",
    "target_state": "the true target state (K+1, nx of the truth model)",
    "target_position": "m, the true target position (K+1, 2)",
    "target_estimate": "the filter's posterior mean after fusing measurement[k] (K+1, nx of the filter model)",
    "target_covariance": "its covariance (K+1, nx, nx)",
    "estimate_position": "m, the estimated target position (K+1, 2)",
    "position_covariance": "m^2, the covariance of the estimated position (K+1, 2, 2)",
    "position_error": "m, |estimated - true position| (K+1,)",
    "entropy": "nats, entropy of the posterior (K+1,)",
    "measurement": "what each sensor returned, NaN-padded (K+1, n, max dim); NaN where none",
    "measurement_status": "0 used, 1 missing, 2 non-finite, 3 gated, 4 too close (K+1, n) int8",
    "in_view": "the sensor could see the true target (its exact validity rule) (K+1, n) bool",
    "control_cmd": "the planner's commands, NaN-padded (K, n, max nu)",
    "control": "the commands applied after the vehicle's admissible_control (K, n, max nu)",
    "solver_success": "(K,) bool", "fallback": "(K,) bool", "solver_iterations": "(K,) int64",
    "solver_status": "(K,) text", "objective": "(K,) Phi of the returned plan",
    "solve_time": "s, wall time of the controller call (K,)", "solver_time": "s, inside the solver (K,)",
}
OPTIONAL = ("pcrb_position_sigma", "nees")


class ModelRunResult(RunResult):
    """Arrays and metadata of one run of user models (see the module docstring)."""

    run_kind: ClassVar[str] = MODEL_RUN_KIND

    @property
    def steps(self) -> int:
        return int(self.arrays["control"].shape[0])

    @classmethod
    def check_schema(cls, arrays: dict[str, np.ndarray], where: str) -> None:
        missing = sorted(k for k in MODEL_ARRAYS if k not in arrays and k not in ("solve_time", "solver_time"))
        if missing:
            raise ResultsError(f"{where}: the model run lacks the array {missing[0]!r}")
        K1 = arrays["t"].shape[0]
        for key in ("pose", "target_position", "estimate_position", "entropy", "position_error",
                    "measurement_status", "in_view"):
            if arrays[key].shape[0] != K1:
                raise ResultsError(f"{where}: {key} has {arrays[key].shape[0]} sample times, t has {K1}")
        for key in ("control", "control_cmd", "solver_success", "fallback"):
            if arrays[key].shape[0] != K1 - 1:
                raise ResultsError(f"{where}: {key} has {arrays[key].shape[0]} steps, expected {K1 - 1}")
        for key in ("pose", "target_position", "estimate_position", "entropy", "target_estimate"):
            if not np.all(np.isfinite(arrays[key])):
                raise ResultsError(f"{where}: {key} holds NaN or infinite values")

    def summary(self) -> dict[str, Any]:
        """Position error, entropy, consistency, how often each sensor saw the target, solver record."""
        a = self.arrays
        err = a["position_error"]
        status = a["measurement_status"]
        out: dict[str, Any] = {
            "steps": self.steps, "duration_s": float(a["t"][-1]),
            "final_position_error_m": float(err[-1]), "mean_position_error_m": float(np.mean(err)),
            "position_rmse_m": float(np.sqrt(np.mean(err ** 2))),
            "entropy_initial": float(a["entropy"][0]), "entropy_final": float(a["entropy"][-1]),
            "measurements_used": int(np.sum(status == 0)), "measurements_gated": int(np.sum(status == 3)),
            "in_view_fraction": [float(v) for v in np.mean(a["in_view"], axis=0)],
            "solver_failures": int(np.sum(~a["solver_success"])), "fallbacks": int(np.sum(a["fallback"])),
        }
        if "nees" in a:
            nees = a["nees"][np.isfinite(a["nees"])]
            lo, hi = anees_band(len(nees), 2)
            out.update({"anees_position": float(np.mean(nees)) if nees.size else float("nan"),
                        "anees_band": [lo, hi]})
        if "pcrb_position_sigma" in a:
            out["pcrb_position_sigma_final_m"] = float(a["pcrb_position_sigma"][-1])
        if "solve_time" in a:
            out["controller_time_median_ms"] = float(np.median(a["solve_time"]) * 1e3)
        return out
