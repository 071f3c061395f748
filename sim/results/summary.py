"""The summary of one run: the few numbers a user reads first, computed in one place.

:func:`run_summary` is what ``uavtrack run`` prints, what ``meta.json`` records under
``"summary"``, what a campaign keeps of each run and what ``uavtrack bench`` reports.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ...estimation.geometry import pairwise_los_angles
from ...estimation.innovations import MeasurementStatus
from ...estimation.metrics import position_error
from ...estimation.target_model import POSITION_INDEX, TARGET_STATE_LABELS

VELOCITY_INDEX = tuple(TARGET_STATE_LABELS.index(k) for k in ("vx", "vy"))
"""Indices of the velocity components in the target state."""


def time_stats_ms(seconds: np.ndarray | None) -> dict[str, float | None]:
    """Median, p95, p99, max and mean (ms) of per-step wall times (s); None entries if there are none."""
    x = np.asarray(seconds if seconds is not None else [], dtype=float) * 1e3
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": None, "p95": None, "p99": None, "max": None, "mean": None}
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)),
            "p99": float(np.percentile(x, 99)), "max": float(np.max(x)),
            "mean": float(np.mean(x))}


def qp_cap_hits(status: np.ndarray) -> int:
    """How many steps' QP stopped at its iteration cap (status :data:`~uavtrack.ocp.protocol.QP_CAP_STATUS`)."""
    from ...ocp.protocol import QP_CAP_STATUS

    return int(np.sum(np.char.startswith(np.asarray(status).astype(str), QP_CAP_STATUS)))


def run_summary(arrays: Mapping[str, np.ndarray], timing: bool = True) -> dict[str, Any]:
    """The summary of a run's arrays (see :mod:`uavtrack.sim.results.schema` for their meaning).

    ``position_error_m``: the final error, the time average of |p - p_hat|, the RMSE over time
    ``sqrt(mean_k |p_k - p_hat_k|^2)`` and the largest; ``velocity_error_m_s``: the same for
    |v - v_hat|; ``filter_sigma_m``: the filter's own position error scale ``sqrt(P_xx + P_yy)``,
    final and time average; ``entropy_nats``: initial, final, time average and least;
    ``final_los_angles_deg``: the angle at the true target between every pair of UAVs at the
    last sample (pairs 1-2, 1-3, ..., 2-3, ...); ``solver``: failures, fallbacks, the median,
    mean and largest iterations and the count of each status text; ``controller_time_ms``:
    per-step wall time of the controller call; ``measurements``: the count of each measurement
    status. ``timing=False`` leaves out the wall-clock figures, which differ between otherwise
    identical runs.
    """
    t = np.asarray(arrays["t"])
    err = position_error(arrays["target_state"], arrays["target_estimate"])
    dv = np.asarray(arrays["target_state"])[:, list(VELOCITY_INDEX)] - \
        np.asarray(arrays["target_estimate"])[:, list(VELOCITY_INDEX)]
    verr = np.sqrt(np.sum(dv ** 2, axis=1))
    cov = np.asarray(arrays["target_covariance"])
    sigma = np.sqrt(cov[:, POSITION_INDEX[0], POSITION_INDEX[0]] + cov[:, POSITION_INDEX[1], POSITION_INDEX[1]])
    iterations = np.asarray(arrays["solver_iterations"])
    statuses, counts = np.unique(np.asarray(arrays["solver_status"]).astype(str), return_counts=True)
    entropy = np.asarray(arrays["entropy"], dtype=float)
    status = np.asarray(arrays["measurement_status"])
    success = np.asarray(arrays["solver_success"], dtype=bool)
    uav_xy = np.asarray(arrays["uav_state"])[-1, :, :2]
    target_xy = np.asarray(arrays["target_state"])[-1, list(POSITION_INDEX)]
    n = uav_xy.shape[0]
    i, j = np.triu_indices(n, k=1)
    out = {
        "steps": int(t.shape[0] - 1),
        "duration_s": float(t[-1] - t[0]),
        "n_uavs": int(n),
        "position_error_m": {"final": float(err[-1]), "mean": float(np.mean(err)),
                             "rmse": float(np.sqrt(np.mean(err ** 2))), "max": float(np.max(err))},
        "velocity_error_m_s": {"final": float(verr[-1]), "mean": float(np.mean(verr)),
                               "rmse": float(np.sqrt(np.mean(verr ** 2))), "max": float(np.max(verr))},
        "filter_sigma_m": {"final": float(sigma[-1]), "mean": float(np.mean(sigma))},
        "entropy_nats": {"initial": float(entropy[0]), "final": float(entropy[-1]),
                         "time_average": float(np.mean(entropy)), "min": float(np.min(entropy))},
        "final_los_angles_deg": {"pairs": [[int(a) + 1, int(b) + 1] for a, b in zip(i, j)],
                                 "angles": np.degrees(pairwise_los_angles(uav_xy, target_xy)).tolist()},
        "solver": {"failures": int(np.sum(~success)), "fallbacks": int(np.sum(arrays["fallback"])),
                   "qp_cap_hits": qp_cap_hits(arrays["solver_status"]),
                   "iterations_median": float(np.median(iterations)),
                   "iterations_mean": float(np.mean(iterations)), "iterations_max": int(np.max(iterations)),
                   "status_counts": {str(k): int(v) for k, v in zip(statuses, counts)}},
        "measurements": {s.name.lower(): int(np.sum(status == s.value)) for s in MeasurementStatus},
        "consistency": _consistency(arrays, t, status),
    }
    if timing:
        out["controller_time_ms"] = time_stats_ms(arrays.get("solve_time"))
    return out


def _consistency(arrays: Mapping[str, np.ndarray], t: np.ndarray, status: np.ndarray) -> dict[str, Any]:
    """``lost_at_s``: when the estimate first counts as having lost the target (None: never; see
    :func:`~uavtrack.estimation.consistency.lost_target_step`); ``worst_gated_share`` and
    ``worst_window_nees``: the largest share of gated measurements and mean position NEES in a window."""
    from ...estimation.consistency import LOST_WINDOW, lost_target_step, position_nees

    values = position_nees(arrays["target_state"], arrays["target_estimate"], arrays["target_covariance"])
    k, share, worst = lost_target_step(status, values)
    return {"lost_at_s": None if k is None else float(t[k]), "worst_gated_share": share,
            "worst_window_nees": worst, "window_steps": LOST_WINDOW}


def futile_run_problem(summary: Mapping[str, Any]) -> str | None:
    """Why a run's commands were none of them planned, or None: every solve failed, or every command
    was a fallback (the exit status of ``uavtrack run`` and a campaign's failed runs say so)."""
    steps, s = summary["steps"], summary["solver"]
    if steps < 1 or (s["failures"] < steps and s["fallbacks"] < steps):
        return None
    counts = s.get("status_counts") or {}
    common = max(counts, key=lambda k: counts[k]) if counts else "?"
    what = f"all {steps} solves failed" if s["failures"] >= steps else f"all {steps} commands were fallbacks"
    return f"{what} (most common status: {common!r})"


def summary_lines(summary: Mapping[str, Any]) -> list[str]:
    """The summary as the lines ``uavtrack run`` prints."""
    e, h, s = summary["position_error_m"], summary["entropy_nats"], summary["solver"]
    c = summary.get("controller_time_ms", {"median": None})
    lines = [
        f"steps                {summary['steps']} ({summary['duration_s']:g} s)",
        f"final position error {e['final']:.2f} m",
        f"mean position error  {e['mean']:.2f} m (time average of |p - p_hat|)",
        f"position RMSE        {e['rmse']:.2f} m (over time)",
        f"entropy              {h['initial']:.3f} -> {h['final']:.3f} nats",
    ]
    if c["median"] is not None:
        lines.append(f"controller time      mean {c['mean']:.2f} ms, median {c['median']:.2f} ms, "
                     f"max {c['max']:.2f} ms per step")
    if summary["n_uavs"] > 1:
        a = summary["final_los_angles_deg"]
        lines.append("final LOS angles     " + ", ".join(f"{p}-{q} {v:.1f} deg" for (p, q), v in
                                                      zip(a["pairs"], a["angles"])))
    capped = s.get("qp_cap_hits", 0)
    lines.append(f"solver failures      {s['failures']}, fallbacks {s['fallbacks']}"
                 + (f" ({capped} at the QP iteration cap)" if capped else ""))
    lost = (summary.get("consistency") or {}).get("lost_at_s")
    if lost is not None:
        c = summary["consistency"]
        lines.append(f"ESTIMATE LOST        at t = {lost:g} s (worst 10 s window: {c['worst_gated_share']:.0%} of "
                     f"the measurements gated, mean NEES {c['worst_window_nees']:.3g}); do not trust this estimate")
    skipped = {k: v for k, v in summary["measurements"].items() if k != "used" and v}
    if skipped:
        lines.append("measurements skipped " + ", ".join(f"{k} {v}" for k, v in skipped.items()))
    return lines
