"""Figures of a run of user models: the tracks, and the estimate's error and uncertainty.

What is drawn is computed by :func:`tracking_curves` (tested with numbers); the drawing
functions only draw it, in the toolkit's style (:mod:`uavtrack.sim.report.style`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .style import ESTIMATE_COLOR, TARGET_COLOR, colors, new_figure, save_figure, styled


def tracking_curves(arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The curves of :func:`errors_figure`: time (min), position error (m), its 1-sigma bound from
    the filter's covariance (m), the PCRB's position sigma (m, if stored), entropy (nats) and
    each UAV's in-view indicator (0/1)."""
    P = np.asarray(arrays["position_covariance"])
    out = {"time_min": np.asarray(arrays["t"]) / 60.0, "error_m": np.asarray(arrays["position_error"]),
           "sigma_m": np.sqrt(np.trace(P, axis1=1, axis2=2)), "entropy": np.asarray(arrays["entropy"]),
           "in_view": np.asarray(arrays["in_view"], dtype=float)}
    if "pcrb_position_sigma" in arrays:
        out["pcrb_sigma_m"] = np.asarray(arrays["pcrb_position_sigma"])
    return out


@styled
def tracks_figure(arrays: Mapping[str, np.ndarray], labels: Sequence[str], title: str = ""):
    """The UAVs' tracks, the true target's and the estimate's, in km."""
    fig = new_figure(6.4, 5.2)
    ax = fig.add_subplot(1, 1, 1)
    pose = np.asarray(arrays["pose"]) / 1e3
    for i, c in enumerate(colors(pose.shape[1])):
        ax.plot(pose[:, i, 0], pose[:, i, 1], color=c, label=labels[i])
        ax.plot(pose[0, i, 0], pose[0, i, 1], "o", color=c, ms=4)
    tp, ep = np.asarray(arrays["target_position"]) / 1e3, np.asarray(arrays["estimate_position"]) / 1e3
    ax.plot(tp[:, 0], tp[:, 1], color=TARGET_COLOR, lw=2.0, label="target (truth)")
    ax.plot(ep[:, 0], ep[:, 1], color=ESTIMATE_COLOR, lw=0.8, ls="--", label="estimate")
    ax.set_xlabel("x (km)")
    ax.set_ylabel("y (km)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best")
    if title:
        ax.set_title(title)
    return fig


@styled
def errors_figure(arrays: Mapping[str, np.ndarray], labels: Sequence[str], title: str = ""):
    """Position error with the filter's 1-sigma and the PCRB, entropy, and when each sensor saw the target."""
    c = tracking_curves(arrays)
    fig = new_figure(6.4, 6.4)
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1.2, 1]})
    ax1.semilogy(c["time_min"], np.maximum(c["error_m"], 1e-3), color=ESTIMATE_COLOR, lw=0.9, label="position error")
    ax1.semilogy(c["time_min"], c["sigma_m"], color="0.3", label="filter's sigma (sqrt trace P_pos)")
    if "pcrb_sigma_m" in c:
        ax1.semilogy(c["time_min"], c["pcrb_sigma_m"], color="0.3", ls=":", label="PCRB sigma")
    ax1.set_ylabel("m")
    ax1.legend(loc="upper right")
    ax2.plot(c["time_min"], c["entropy"], color="0.2")
    ax2.set_ylabel("entropy (nats)")
    for i, col in enumerate(colors(c["in_view"].shape[1])):
        ax3.fill_between(c["time_min"], i + 0.1, i + 0.1 + 0.8 * c["in_view"][:, i], color=col, step="post",
                         label=labels[i])
    ax3.set_yticks(np.arange(c["in_view"].shape[1]) + 0.5, [f"UAV {i + 1}" for i in range(c["in_view"].shape[1])])
    ax3.set_ylabel("target in view")
    ax3.set_xlabel("time (min)")
    if title:
        ax1.set_title(title)
    return fig


def plot_model_run(result: Any, directory: str | Path, formats: Sequence[str] = ("png",), dpi: int = 150) -> list[Path]:
    """Write ``tracks`` and ``errors`` of a :class:`~uavtrack.sim.results.model_result.ModelRunResult`
    into ``directory`` in each format; returns the files."""
    scenario = result.meta.get("scenario", {})
    labels = [f"UAV {i + 1}: {u['vehicle']['model']}, {u['sensor']['model']}"
              for i, u in enumerate(scenario.get("uav", []))] or [f"UAV {i + 1}" for i in range(result["pose"].shape[1])]
    title = str(scenario.get("name", ""))
    out = []
    for name, draw in (("tracks", tracks_figure), ("errors", errors_figure)):
        fig = draw(result.arrays, labels, title)
        for fmt in formats:
            out.append(save_figure(fig, Path(directory) / f"{name}.{fmt}", dpi=dpi))
    return out
