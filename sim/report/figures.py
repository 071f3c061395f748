"""Figures of a closed-loop run: the paper's figure types, drawn to PNG files.

Four figures, each built by a function that takes plain arrays (so Monte
Carlo reports can reuse them on aggregated data) and returns a matplotlib
:class:`~matplotlib.figure.Figure`:

* :func:`trajectories_figure` - UAV tracks with the true and estimated
  target track (paper Fig. 3a, 5a, 6);
* :func:`los_angles_figure` - line-of-sight angles seen from the target
  (Fig. 3b, 5b);
* :func:`speed_yaw_rate_figure` - speed and yaw rate against their bounds
  of eq. (2) (Fig. 3c-d, 5c-d);
* :func:`error_entropy_figure` - position error and entropy of eq. (17)
  against time (Fig. 4b-c, 7);
* :func:`band_figure` - Monte Carlo curves over time with their 5-95 %
  bands over seeds (campaign reports);
* 3-D runs only: :func:`altitude_figure` (altitude and climb rate against time,
  with the band and the altitude that puts the target on the radar horizon) and
  :func:`trajectories_3d_figure` (the tracks in 3-D, mplot3d).

:func:`plot_run` draws the four run figures from a saved run directory, in
PNG, PDF or SVG. Every figure is drawn in the style of
:mod:`uavtrack.sim.report.style` on its own Agg canvas (no pyplot, no
display, no global figure state, the caller's matplotlib backend untouched)
and written atomically.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

if TYPE_CHECKING:
    from ..results.run_result import RunResult

from ...estimation.earth import STANDARD_REFRACTION
from ...estimation.metrics import position_error
from ...estimation.target_model import POSITION_INDEX
from ...estimation.geometry import line_of_sight_bearings, los_angles_to_first
from .content import (below_bound_note, ellipse_points, end_window, optimal_separations_deg,
                      wrap_deg)
from .style import (DEFAULT_DPI, ESTIMATE_COLOR, TARGET_COLOR, check_dpi, colors,
                    figure_bytes, new_figure, parse_formats, save_figure, styled)

__all__ = ["FIGURE_NAMES", "trajectories_figure", "los_angles_figure", "speed_yaw_rate_figure",
           "error_entropy_figure", "band_figure", "altitude_figure", "trajectories_3d_figure", "three_d_figures",
           "run_figures", "figure", "plot_run", "save_figure",
           "continuous_bearings_deg", "uav_labels"]

FIGURE_NAMES = ("trajectories", "los_angles", "speed_yaw_rate", "error_entropy")
"""Stem of each file :func:`plot_run` writes, in order."""
THREE_D_FIGURE_NAMES = ("altitude", "trajectories_3d")
"""The figures :func:`plot_run` adds for a 3-D run (one with ``uav_altitude``)."""

# Above this extent (m) the map axes are drawn in km.
_KM_THRESHOLD = 5000.0
# A zoom panel is added for a part of the map (the UAVs, the target) smaller than this fraction.
_ZOOM_FRACTION = 0.2


def uav_labels(n: int) -> list[str]:
    """``["UAV 1", ..., "UAV n"]``."""
    return [f"UAV {i + 1}" for i in range(n)]


_new_figure = new_figure
_colors = colors


def _figure_legend(fig: Figure, axes) -> None:
    """One legend for the panels of ``fig``, outside on the right, so it hides no data
    and the stacked panels keep equal widths (entries with the same label are merged)."""
    handles, labels = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if handles:
        fig.legend(handles, labels, loc="outside right upper", fontsize="small")


# ------------------------------------------------------------------ geometry
def continuous_bearings_deg(bearings: np.ndarray) -> np.ndarray:
    """Bearings (rad, (K, n)) as continuous curves in degrees: unwrapped along time.

    Each column starts in (-180, 180] and then moves on without jumping at
    +-180 deg, so a UAV circling the target draws a ramp, not a saw-tooth.
    """
    b = np.rad2deg(np.unwrap(np.asarray(bearings, dtype=float), axis=0))
    if b.shape[0]:
        b -= 360.0 * np.round(b[:1] / 360.0)
    return b


def _map_scale(*arrays: np.ndarray | None) -> tuple[float, str]:
    finite = [np.asarray(a, dtype=float).reshape(-1, 2) for a in arrays if a is not None]
    pts = np.concatenate(finite) if finite else np.zeros((1, 2))
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    extent = float(np.max(np.ptp(pts, axis=0))) if len(pts) else 0.0
    return (1e-3, "km") if extent > _KM_THRESHOLD else (1.0, "m")


# ------------------------------------------------------------------ figures
def _extent(*arrays) -> float:
    pts = np.concatenate([np.asarray(a, dtype=float).reshape(-1, 2) for a in arrays if a is not None])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    return float(np.max(np.ptp(pts, axis=0))) if len(pts) else 0.0


# Start and end of every track: the same open black-edged markers on the map and in the legend
# (the colour of the track they sit on says whose they are).
_START = dict(marker="o", ms=6, mfc="white", mec="black", mew=1.0, ls="none", zorder=4)
_END = dict(marker="s", ms=5, mfc="white", mec="black", mew=1.0, ls="none", zorder=4)


def _draw_track(ax, xy, scale, color, label, lw, ls="-"):
    p = xy * scale
    ax.plot(p[:, 0], p[:, 1], color=color, lw=lw, ls=ls, label=label)
    ax.plot(*p[0], **_START)
    ax.plot(*p[-1], **_END)


def _finish_map(ax, unit, title, legend: bool = True, adjustable: str = "datalim"):
    ax.plot([], [], label="start", **_START)
    ax.plot([], [], label="end", **_END)
    ax.set_aspect("equal", adjustable=adjustable)
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel(f"y ({unit})")
    ax.set_title(title)
    if legend:
        ax.legend(loc="best")


def _limits(xy: np.ndarray, pad: float = 0.08) -> tuple[tuple[float, float], tuple[float, float]]:
    """Axis limits around the finite points ``xy`` (..., 2) with a relative margin."""
    pts = np.asarray(xy, dtype=float).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = max(float(np.max(hi - lo)), 1.0)
    m = pad * span + 0.5 * (span - (hi - lo))
    return (lo[0] - m[0], hi[0] + m[0]), (lo[1] - m[1], hi[1] + m[1])


@styled
def trajectories_figure(uav_xy: np.ndarray, target_xy: np.ndarray,
                        estimate_xy: np.ndarray | None = None, *,
                        labels: Sequence[str] | None = None, title: str = "Trajectories",
                        zoom: bool | None = None, estimate_cov: np.ndarray | None = None,
                        probability: float = 0.95) -> Figure:
    """UAV tracks, true target track and (optionally) the estimated target track.

    Parameters
    ----------
    uav_xy : (K, n, 2) UAV positions (m).
    target_xy : (K, 2) true target positions (m).
    estimate_xy : (K, 2) estimated target positions (m), or None.
    labels : n legend labels (default "UAV 1".."UAV n").
    zoom : add zoom panels beside the whole map: one on the UAV tracks and
        one on the target track (where truth and estimate can be told
        apart), each when that part is small (< 20 %) against the whole map,
        as in a short run far from the target. None: decide so; True: at
        least the target panel; False: the whole map only.
    estimate_cov : (2, 2) covariance (m^2) of the final position estimate, or None. Given, the
        target panel shows the end of the run: the final true position, the final estimate and
        the ellipse holding ``probability`` of the estimate's distribution
        (:func:`~uavtrack.sim.report.content.ellipse_points`), in the window of
        :func:`~uavtrack.sim.report.content.end_window`; and the panel is always drawn.

    Circles mark the start of each track, squares its end; dotted lines are
    the final lines of sight. Equal aspect.
    """
    uav_xy = np.asarray(uav_xy, dtype=float)
    target_xy = np.asarray(target_xy, dtype=float)
    estimate_xy = None if estimate_xy is None else np.asarray(estimate_xy, dtype=float)
    n = uav_xy.shape[1]
    labels = list(labels) if labels is not None else uav_labels(n)
    scale, unit = _map_scale(uav_xy.reshape(-1, 2), target_xy, estimate_xy)
    whole = _extent(uav_xy.reshape(-1, 2), target_xy)
    small_target = _extent(target_xy, estimate_xy) < _ZOOM_FRACTION * whole
    small_uavs = _extent(uav_xy.reshape(-1, 2)) < _ZOOM_FRACTION * whole
    zoom_target = (small_target or estimate_cov is not None) if zoom is None else bool(zoom)
    zoom_uavs = small_uavs and zoom is not False
    panels = 1 + zoom_uavs + zoom_target
    fig = _new_figure(6.5 + 4.5 * (panels - 1), 5.5)
    axes = list(fig.subplots(1, panels, width_ratios=[1.4] + [1.0] * (panels - 1), squeeze=False)[0])
    ax = axes[0]
    cols = _colors(n)
    for i, color in enumerate(cols):
        _draw_track(ax, uav_xy[:, i, :], scale, color, labels[i], 1.4)
        ax.plot([uav_xy[-1, i, 0] * scale, target_xy[-1, 0] * scale],
                [uav_xy[-1, i, 1] * scale, target_xy[-1, 1] * scale], color=color, lw=0.6, ls=":")
    _draw_track(ax, target_xy, scale, TARGET_COLOR, "target (true)", 2.0)
    if estimate_xy is not None:
        ep = estimate_xy * scale
        ax.plot(ep[:, 0], ep[:, 1], color=ESTIMATE_COLOR, lw=1.0, ls="--", label="target (estimate)")
    _finish_map(ax, unit, title)
    k = 1
    if zoom_uavs:
        ax = axes[k]
        k += 1
        zscale, zunit = _map_scale(uav_xy.reshape(-1, 2))
        for i, color in enumerate(cols):
            _draw_track(ax, uav_xy[:, i, :], zscale, color, labels[i], 1.4)
            # The line of sight leaves the panel towards the target.
            ax.plot([uav_xy[-1, i, 0] * zscale, target_xy[-1, 0] * zscale],
                    [uav_xy[-1, i, 1] * zscale, target_xy[-1, 1] * zscale], color=color, lw=0.6, ls=":")
        xlim, ylim = _limits(uav_xy * zscale)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        d = target_xy[-1] - uav_xy[-1].mean(axis=0)
        ax.set_title(f"UAVs (zoom); target {np.hypot(*d) / 1e3:.0f} km away, dotted", fontsize="medium")
        _finish_map(ax, zunit, ax.get_title(), legend=False, adjustable="box")
    if zoom_target and estimate_cov is not None and estimate_xy is not None:
        ax = axes[k]
        (x0, x1), (y0, y1) = end_window(target_xy[-1], estimate_xy[-1], estimate_cov, probability)
        origin = target_xy[-1]
        shift = lambda xy: np.asarray(xy, dtype=float) - origin   # noqa: E731  metres from the final truth
        ax.plot(*shift(target_xy).T, color=TARGET_COLOR, lw=1.6, label="target (true)")
        ax.plot(*shift(estimate_xy).T, color=ESTIMATE_COLOR, lw=0.8, label="target (estimate)")
        ax.plot(*shift(target_xy[-1]), **_END)
        ax.plot(*shift(estimate_xy[-1]), "x", color=ESTIMATE_COLOR, ms=8, mew=1.6, label="final estimate")
        ring = shift(ellipse_points(estimate_xy[-1], estimate_cov, probability))
        ax.plot(ring[:, 0], ring[:, 1], color=ESTIMATE_COLOR, lw=1.2, ls="--",
                label=f"{100 * probability:.0f} % ellipse of the estimate")
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x from the final true position (m)")
        ax.set_ylabel("y (m)")
        ax.set_title("The target at the end (zoom)")
        ax.legend(loc="lower right", fontsize="small")
    elif zoom_target:
        ax = axes[k]
        zscale, zunit = _map_scale(target_xy, estimate_xy)
        _draw_track(ax, target_xy, zscale, TARGET_COLOR, "target (true)", 1.6)
        if estimate_xy is not None:
            _draw_track(ax, estimate_xy, zscale, ESTIMATE_COLOR, "target (estimate)", 0.8)
        xlim, ylim = _limits(np.concatenate([target_xy] + ([estimate_xy] if estimate_xy is not None else [])) * zscale)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        _finish_map(ax, zunit, "Target track (zoom)", adjustable="box")
    return fig


@styled
def los_angles_figure(t: np.ndarray, uav_xy: np.ndarray, target_xy: np.ndarray, *,
                      labels: Sequence[str] | None = None) -> Figure:
    """Line-of-sight angles seen from the target against time.

    Top: bearing of each UAV from the target (deg), drawn continuous along time
    (:func:`continuous_bearings_deg`) and labelled as bearings in (-180, 180]
    (:func:`~uavtrack.sim.report.content.wrap_deg`), so a curve crossing south draws on
    without a jump and without a tick such as -190. Bottom (n >= 2): angle at
    the target between UAV i and UAV 1 (deg, 0-180), from
    :func:`~uavtrack.estimation.geometry.los_angles_to_first`, with the angles of an optimal
    geometry (:func:`~uavtrack.sim.report.content.optimal_separations_deg`: 90 deg for two
    UAVs) as reference lines.

    Parameters
    ----------
    t : (K,) time (s). uav_xy : (K, n, 2) (m). target_xy : (K, 2) (m).
    """
    t = np.asarray(t, dtype=float)
    uav_xy = np.asarray(uav_xy, dtype=float)
    n = uav_xy.shape[1]
    labels = list(labels) if labels is not None else uav_labels(n)
    colors = _colors(n)
    bearings = continuous_bearings_deg(line_of_sight_bearings(uav_xy, target_xy))
    fig = _new_figure(9.0, 6.0 if n > 1 else 3.5)
    axes = fig.subplots(2 if n > 1 else 1, 1, sharex=True, squeeze=False)[:, 0]
    ax = axes[0]
    for i in range(n):
        ax.plot(t, bearings[:, i], color=colors[i], label=labels[i])
    ax.set_ylabel("bearing from target (deg)")
    ax.set_title("Line-of-sight angles seen from the target")
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{float(wrap_deg(v)):g}"))
    ax.legend(loc="best", fontsize="small")
    if n > 1:
        sep = np.rad2deg(los_angles_to_first(uav_xy, target_xy))
        ax = axes[1]
        references = optimal_separations_deg(n)
        for j, ref in enumerate(references):
            ax.axhline(ref, color="0.35", lw=1.0, ls="--", zorder=1,
                       label=(f"{ref:g} deg: the optimal geometry" if n == 2 else
                              "evenly spread over 180 deg (an optimal geometry)") if j == 0 else None)
        for i in range(1, n):
            ax.plot(t, sep[:, i - 1], color=colors[i], label=labels[i])   # colour = UAV i, as above
        ax.set_ylabel(f"angle to {labels[0]} at target (deg)")
        ax.set_title(f"Angle at the target between each UAV and {labels[0]}", fontsize="medium")
        top = float(np.nanmax(sep)) if np.any(np.isfinite(sep)) else 180.0
        ax.set_ylim(0, min(180.0, max(10.0, 1.1 * top, 1.1 * max(references, default=0.0))))
        ax.legend(loc="lower right", fontsize="small")
        axes[-1].set_xlabel("time (s)")
    return fig


def _bound_groups(bounds: np.ndarray) -> list[tuple[float, float, list[int]]]:
    """Group UAVs with identical (lower, upper) bounds: [(lo, hi, [uav indices])]."""
    groups: dict[tuple[float, float], list[int]] = {}
    for i, (lo, hi) in enumerate(np.asarray(bounds, dtype=float)):
        groups.setdefault((float(lo), float(hi)), []).append(i)
    return [(lo, hi, idx) for (lo, hi), idx in groups.items()]


@styled
def speed_yaw_rate_figure(t: np.ndarray, uav_state: np.ndarray, control: np.ndarray,
                          control_lower: np.ndarray, control_upper: np.ndarray, *,
                          control_cmd: np.ndarray | None = None,
                          labels: Sequence[str] | None = None) -> Figure:
    """Speed and yaw rate of each UAV, with the commands and the bounds of eq. (2).

    Parameters
    ----------
    t : (K + 1,) time (s) of the states.
    uav_state : (K + 1, n, 5) states ``[x, y, psi, v, omega]``.
    control : (K, n, 2) applied (saturated) commands ``[u_v, u_omega]``,
        held over ``[t[k], t[k+1])`` and drawn as steps.
    control_lower, control_upper : (n, 2) bounds ``[v0 - dv_max, -w_max]``,
        ``[v0 + dv_max, w_max]``.
    control_cmd : (K, n, 2) raw controller output, optional; the number of
        steps at which it was clipped is given in the panel title.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(uav_state, dtype=float)
    u = np.asarray(control, dtype=float)
    lower = np.asarray(control_lower, dtype=float)
    upper = np.asarray(control_upper, dtype=float)
    n = x.shape[1]
    labels = list(labels) if labels is not None else uav_labels(n)
    colors = _colors(n)
    K = u.shape[0]
    # A step plot of u over [t_k, t_{k+1}): repeat the last value at t_K.
    tu = t[:K + 1]
    u_steps = np.concatenate([u, u[-1:]], axis=0) if K else u
    clipped = None
    if control_cmd is not None:
        cmd = np.asarray(control_cmd, dtype=float)
        clipped = np.sum(np.abs(cmd - u) > 1e-9 * (1.0 + np.abs(u)), axis=0)   # (n, 2) steps clipped
    fig = _new_figure(9.0, 6.5)
    axes = fig.subplots(2, 1, sharex=True)
    specs = ((0, 3, "speed v (m/s)", "Speed", ("v0 - dv_max", "v0 + dv_max")),
             (1, 4, "yaw rate omega (rad/s)", "Yaw rate", ("-w_max", "+w_max")))
    for ax, (j, state_index, ylabel, name, bound_names) in zip(axes, specs):
        for i in range(n):
            # The state wide and light underneath, the command thin, dashed and on top, so a
            # command the state follows closely stays visible.
            ax.plot(t, x[:, i, state_index], color=colors[i], lw=3.0, alpha=0.4, zorder=2,
                    solid_capstyle="butt", label=f"{labels[i]}")
            if K:
                ax.plot(tu, u_steps[:, i, j], color=colors[i], lw=1.0, ls=(0, (4, 2)), zorder=3,
                        drawstyle="steps-post", label=f"{labels[i]} command")
        for g, (lo, hi, idx) in enumerate(_bound_groups(np.stack([lower[:, j], upper[:, j]], axis=1))):
            who = "" if len(idx) == n else " (" + ", ".join(labels[i] for i in idx) + ")"
            ax.axhline(lo, color="0.3", lw=1.0, ls=":", label=f"bounds{who}")
            ax.axhline(hi, color="0.3", lw=1.0, ls=":")
        lo_all, hi_all = float(np.min(lower[:, j])), float(np.max(upper[:, j]))
        margin = 0.15 * (hi_all - lo_all)
        data = np.concatenate([x[:, :, state_index].ravel(), u[:, :, j].ravel()])
        data = data[np.isfinite(data)]
        ax.set_ylim(min(lo_all - margin, float(np.min(data)) if data.size else lo_all),
                    max(hi_all + margin, float(np.max(data)) if data.size else hi_all))
        ax.set_ylabel(ylabel)
        ttl = f"{name} against the bounds of eq. (2)"
        if clipped is not None and np.any(clipped[:, j] > 0):
            if n <= 3:
                ttl += "\ncommand clipped at " + ", ".join(
                    f"{labels[i]}: {int(clipped[i, j])}" for i in range(n)) + f" of {K} steps"
            else:
                ttl += f"\ncommand clipped at {int(np.sum(clipped[:, j]))} of {n * K} UAV-steps"
        ax.set_title(ttl, fontsize="medium")
        axes[-1].set_xlabel("time (s)")
    _figure_legend(fig, axes)
    return fig


def _as_series(values, default_label: str) -> dict[str, np.ndarray]:
    if isinstance(values, Mapping):
        return {str(k): np.asarray(v, dtype=float) for k, v in values.items()}
    return {default_label: np.asarray(values, dtype=float)}


@styled
def error_entropy_figure(t: np.ndarray, position_errors, entropies, *,
                         predicted_error=None, error_label: str = "position error (m)",
                         log_error: bool = True) -> Figure:
    """Position error and entropy of eq. (17) against time.

    Parameters
    ----------
    t : (K,) time (s).
    position_errors : (K,) errors (m), or a mapping label -> (K,) to overlay
        several curves (e.g. the RMSE over Monte Carlo runs of two planners).
    entropies : (K,) entropy (nats), or a mapping label -> (K,).
    predicted_error : optional (K,) or mapping: the filter's own error scale,
        e.g. ``sqrt(P_xx + P_yy)`` (m), drawn dashed.
    error_label : y-axis label of the top panel (say "position RMSE (m)" for
        Monte Carlo curves).
    log_error : logarithmic error axis (the error falls over decades).
    """
    t = np.asarray(t, dtype=float)
    errors = _as_series(position_errors, "position error")
    ents = _as_series(entropies, "entropy")
    preds = _as_series(predicted_error, "filter 1-sigma: sqrt(Pxx + Pyy)") if predicted_error is not None else {}
    fig = _new_figure(9.0, 6.0)
    ax_e, ax_h = fig.subplots(2, 1, sharex=True)
    colors = _colors(max(len(errors), len(ents), 1))
    for c, (label, e) in zip(colors, errors.items()):
        ax_e.plot(t, e, color=c, lw=1.2, label=label)
    for c, (label, p) in zip(colors, preds.items()):
        ax_e.plot(t, p, color=c, lw=1.0, ls="--", label=label)
    if log_error:
        positive = [v[np.isfinite(v) & (v > 0)] for v in list(errors.values()) + list(preds.values())]
        if any(p.size for p in positive):
            ax_e.set_yscale("log")
    ax_e.set_ylabel(error_label)
    ax_e.set_title("Target position error")
    ax_e.grid(True, which="both")
    for c, (label, h) in zip(colors, ents.items()):
        ax_h.plot(t, h, color=c, lw=1.2, label=label)
    ax_h.set_ylabel("entropy (nats)")
    ax_h.set_title("Entropy of the target estimate, eq. (17)")
    ax_h.set_xlabel("time (s)")
    _figure_legend(fig, [ax_e, ax_h] if len(ents) > 1 else [ax_e])
    return fig


@styled
def band_figure(t: np.ndarray, curves: Sequence[Mapping[str, object]], *, ylabel: str, title: str,
                log: bool = False, band_label: str = "5-95 % of runs",
                ylim: tuple[float, float] | None = None, note: str | None = None) -> Figure:
    """Monte Carlo curves against time, each with its band over seeds.

    Parameters
    ----------
    t : (K,) time (s).
    curves : one mapping per curve with ``label`` (str), ``center`` ((K,), the solid line, e.g.
        the RMSE or the mean over runs), optional ``low`` and ``high`` ((K,), the band, e.g. the
        5th and 95th percentiles over runs, shaded) and optional ``dashed`` ((K,), a second line
        in the same colour, e.g. the mean error) with ``dashed_label``.
    ylabel, title : axis label and title.
    log : logarithmic y axis.
    band_label : what the shaded bands are; the legend's title says it, and each curve's legend
        entry shows its line over a swatch of its own band's colour.
    ylim : y-axis limits, or None for matplotlib's.
    note : a remark shown as the legend's last entry, or None.
    """
    from matplotlib.patches import Patch

    t = np.asarray(t, dtype=float)
    fig = _new_figure(7.5, 4.5)
    ax = fig.add_subplot()
    handles: list[Any] = []
    texts: list[str] = []
    banded = False
    for color, c in zip(_colors(len(curves)), curves):
        tc = np.asarray(c["t"], dtype=float) if c.get("t") is not None else t
        (line,) = ax.plot(tc, np.asarray(c["center"], dtype=float), color=color, lw=1.6, zorder=3)
        if c.get("low") is not None and c.get("high") is not None:
            ax.fill_between(tc, np.asarray(c["low"], dtype=float), np.asarray(c["high"], dtype=float),
                            color=color, alpha=0.18, lw=0, zorder=1)
            handles.append((Patch(color=color, alpha=0.3, lw=0), line))
            banded = True
        else:
            handles.append(line)
        texts.append(str(c["label"]))
        if c.get("dashed") is not None:
            (dash,) = ax.plot(tc, np.asarray(c["dashed"], dtype=float), color=color, lw=1.0, ls="--", zorder=2)
            if c.get("dashed_label"):
                handles.append(dash)
                texts.append(str(c["dashed_label"]))
    if log:
        ax.set_yscale("log")
        ax.grid(True, which="both")
    if ylim is not None:
        ax.set_ylim(*ylim)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if note:   # the last legend entry, without a symbol, so it never covers the curves or the labels
        from matplotlib.lines import Line2D
        import textwrap
        handles.append(Line2D([], [], ls="none"))
        texts.append(textwrap.fill(note, 60))
    if handles:
        ax.legend(handles, texts, loc="best", fontsize="small", title=f"shaded: {band_label}" if banded else None,
                  title_fontsize="small")
    return fig


@styled
def altitude_figure(t: np.ndarray, altitude: np.ndarray, climb: np.ndarray | None = None, *,
                    band: tuple[float, float] | None = None, horizon_altitude: np.ndarray | None = None,
                    labels: Sequence[str] | None = None) -> Figure:
    """Altitude (and climb rate) of every UAV against time.

    t : (K+1,) s. altitude : (K+1, n) m. climb : (K, n) applied climb rates (m/s) or None.
    band : (h_min, h_max) m, drawn as grey lines. horizon_altitude : (K+1, n) the altitude (m) at which
    the target sits on the radar horizon (dotted): above it the UAV sees the target.
    """
    t = np.asarray(t, dtype=float)
    h = np.asarray(altitude, dtype=float)
    n = h.shape[1]
    labels = list(labels) if labels is not None else uav_labels(n)
    fig = _new_figure(7.5, 5.5 if climb is not None else 3.5)
    axes = fig.subplots(2 if climb is not None else 1, 1, sharex=True, squeeze=False)[:, 0]
    cols = _colors(n)
    ax = axes[0]
    for i, color in enumerate(cols):
        ax.plot(t, h[:, i], color=color, lw=1.4, label=labels[i])
        if horizon_altitude is not None:
            ax.plot(t, np.asarray(horizon_altitude)[:, i], color=color, lw=0.8, ls=":")
    if horizon_altitude is not None:
        ax.plot([], [], color="gray", lw=0.8, ls=":", label="target on the horizon")
    if band is not None:
        for b in band:
            ax.axhline(b, color="gray", lw=0.8, ls="--")
        ax.set_ylim(min(band[0], np.nanmin(h)) - 0.05 * (band[1] - band[0]),
                    max(band[1], np.nanmax(h)) + 0.05 * (band[1] - band[0]))
    ax.set_ylabel("altitude h (m)")
    ax.set_title("Altitude")
    ax.legend(loc="best")
    if climb is not None:
        ax = axes[1]
        c = np.asarray(climb, dtype=float)
        for i, color in enumerate(cols):
            ax.step(t[:-1], c[:, i], where="post", color=color, lw=1.0)
        ax.set_ylabel("climb rate u_h (m/s)")
        ax.set_title("Climb-rate command")
    axes[-1].set_xlabel("time (s)")
    return fig


@styled
def trajectories_3d_figure(uav_xyh: np.ndarray, target_xy: np.ndarray, *,
                           labels: Sequence[str] | None = None, title: str = "Trajectories in 3-D") -> Figure:
    """UAV tracks ``(x, y, h)`` (K, n, 3) m and the target track on the sea surface (K, 2) m, in mplot3d."""
    u = np.asarray(uav_xyh, dtype=float)
    tgt = np.asarray(target_xy, dtype=float)
    n = u.shape[1]
    labels = list(labels) if labels is not None else uav_labels(n)
    scale, unit = _map_scale(u[..., :2].reshape(-1, 2), tgt)
    fig = _new_figure(7.5, 6.0)
    ax = fig.add_subplot(projection="3d")
    for i, color in enumerate(_colors(n)):
        ax.plot(u[:, i, 0] * scale, u[:, i, 1] * scale, u[:, i, 2], color=color, lw=1.4, label=labels[i])
        ax.plot([u[0, i, 0] * scale], [u[0, i, 1] * scale], [u[0, i, 2]], "o", color=color, ms=5)
        ax.plot([u[-1, i, 0] * scale, tgt[-1, 0] * scale], [u[-1, i, 1] * scale, tgt[-1, 1] * scale],
                [u[-1, i, 2], 0.0], color=color, lw=0.6, ls=":")
    ax.plot(tgt[:, 0] * scale, tgt[:, 1] * scale, np.zeros(len(tgt)), color=TARGET_COLOR, lw=2.0,
            label="target (true)")
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel(f"y ({unit})")
    ax.set_zlabel("h (m)")
    ax.set_zlim(bottom=0.0)
    ax.set_title(title)
    ax.legend(loc="upper left")
    return fig


def three_d_figures(result, band: tuple[float, float] | None = None,
                    refraction_k: float = STANDARD_REFRACTION) -> dict[str, Figure]:
    """The figures of :data:`THREE_D_FIGURE_NAMES` of a 3-D run (arrays ``uav_altitude``, ``climb``);
    ``refraction_k`` sets the sphere whose horizon the altitude figure draws."""
    from ...estimation.earth import EARTH_RADIUS_M
    from ...estimation.horizon import horizon_height

    t = np.asarray(result["t"])
    h = np.asarray(result["uav_altitude"])[..., 0]
    uav_xy = np.asarray(result["uav_state"])[..., :2]
    target_xy = np.asarray(result["target_state"])[:, list(POSITION_INDEX)]
    ground = np.hypot(*(uav_xy - target_xy[:, None, :]).transpose(2, 0, 1))
    needed = horizon_height(ground, refraction_k * EARTH_RADIUS_M)   # d_max(h) = ground range, target height 0
    return {"altitude": altitude_figure(t, h, result["climb"] if "climb" in result else None, band=band,
                                        horizon_altitude=needed),
            "trajectories_3d": trajectories_3d_figure(np.concatenate([uav_xy, h[..., None]], axis=-1), target_xy)}


def _band_of(result) -> tuple[float, float] | None:
    three_d = getattr(result, "meta", {}).get("scenario", {}).get("three_d")
    return (three_d["h_min"], three_d["h_max"]) if three_d else None


def run_figures(result, control_lower: np.ndarray, control_upper: np.ndarray) -> dict[str, Figure]:
    """The four figures of one run, keyed by :data:`FIGURE_NAMES` (and, for a 3-D run, the two of
    :data:`THREE_D_FIGURE_NAMES` after them).

    ``result`` is a :class:`~uavtrack.sim.results.run_result.RunResult` (or any mapping with its
    arrays); the bounds are (n, 2) as in :attr:`~uavtrack.sim.config.scenario.Scenario.control_lower`.
    """
    t = np.asarray(result["t"])
    uav_xy = np.asarray(result["uav_state"])[..., :2]
    truth = np.asarray(result["target_state"])
    est = np.asarray(result["target_estimate"])
    pos = list(POSITION_INDEX)
    cov = np.asarray(result["target_covariance"])
    sigma = np.sqrt(cov[:, pos[0], pos[0]] + cov[:, pos[1], pos[1]])
    out = {
        "trajectories": trajectories_figure(uav_xy, truth[:, pos], est[:, pos],
                                            estimate_cov=cov[-1][np.ix_(pos, pos)]),
        "los_angles": los_angles_figure(t, uav_xy, truth[:, pos]),
        "speed_yaw_rate": speed_yaw_rate_figure(t, result["uav_state"], result["control"],
                                                control_lower, control_upper,
                                                control_cmd=result["control_cmd"]),
        "error_entropy": error_entropy_figure(t, position_error(truth, est), result["entropy"],
                                              predicted_error=sigma),
    }
    if "uav_altitude" in result:
        three_d = getattr(result, "meta", {}).get("scenario", {}).get("three_d") or {}
        out.update(three_d_figures(result, _band_of(result), three_d.get("refraction_k", STANDARD_REFRACTION)))
    return out


def _stored_bounds(result, where: str) -> tuple[np.ndarray, np.ndarray]:
    """The (n, 2) command bounds of the scenario stored with a run."""
    from ...core.errors import ConfigError
    from ..config.scenario import Scenario
    from ..results.run_result import ResultsError

    try:
        scenario = Scenario.from_dict(result.meta["scenario"])
    except KeyError:
        raise ResultsError(f"{where}: meta.json has no 'scenario'; cannot read the control bounds") from None
    except ConfigError as err:
        raise ResultsError(f"{where}: the stored scenario is not valid: {err.problems[0]}") from None
    n = result["uav_state"].shape[1]
    if scenario.n_uavs != n:
        raise ResultsError(f"{where}: the stored scenario has {scenario.n_uavs} UAVs but the arrays have {n}")
    return scenario.control_lower, scenario.control_upper


def figure(result: "RunResult", name: str) -> Figure:
    """One figure of a run (a :class:`~uavtrack.sim.results.run_result.RunResult`): ``name`` in :data:`FIGURE_NAMES`."""
    if name not in FIGURE_NAMES + THREE_D_FIGURE_NAMES:
        raise ValueError(f"figure {name!r} is unknown; allowed: {', '.join(FIGURE_NAMES + THREE_D_FIGURE_NAMES)}")
    lower, upper = _stored_bounds(result, "run")
    return run_figures(result, lower, upper)[name]


def plot_run(run: "str | Path | RunResult", out_dir: str | Path | None = None, formats: Sequence[str] | str = ("png",),
             dpi: int = DEFAULT_DPI) -> list[Path]:
    """Draw the figures of a run as PNG, PDF or SVG files.

    Parameters
    ----------
    run : a results directory written by :meth:`~uavtrack.sim.results.run_result.RunResult.save`,
        or a :class:`~uavtrack.sim.results.run_result.RunResult` in memory.
    out_dir : where to write the figures (created if needed); default: the run directory
        (required for a run in memory). Existing figures of the same names are replaced.
    formats : file formats, any of ``png``, ``pdf``, ``svg`` (a sequence or ``"png,pdf"``).
    dpi : resolution of PNG files (dots per inch, 30 to 1200).

    Returns
    -------
    The written paths, figure by figure in the order of :data:`FIGURE_NAMES`, each in the order
    of ``formats``.

    Raises
    ------
    ConfigError : an unknown format or a bad ``dpi`` (one line naming the allowed values).
    ResultsError : the run is missing, incomplete or its stored scenario cannot be read (one line).
    Nothing is written in either case.
    """
    from ..results.io import write_files
    from ..results.run_result import ResultsError, RunResult

    formats = parse_formats(formats, "formats" if not isinstance(formats, str) else "--format")
    dpi = check_dpi(dpi)
    if isinstance(run, RunResult):
        if out_dir is None:
            raise ResultsError("plot_run: give out_dir for a run that is not on disk")
        result, where = run, "run"
    else:
        result, where = RunResult.load(Path(run)), str(run)
        out_dir = out_dir if out_dir is not None else run
    lower, upper = _stored_bounds(result, where)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ResultsError(f"{out}: exists and is not a directory")
    # Every figure is drawn before anything is written: a run that cannot be drawn leaves no
    # figure directory and no partial set of figures behind.
    try:
        figures = run_figures(result, lower, upper)
        images = {(name, fmt): figure_bytes(figures[name], fmt, dpi) for name in figures for fmt in formats}
    except (ValueError, TypeError, IndexError, ArithmeticError, np.linalg.LinAlgError) as err:
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ResultsError(f"{where}: its arrays cannot be drawn ({type(err).__name__}: {text})") from None
    return write_files(out, {f"{name}.{fmt}": images[(name, fmt)] for name in figures for fmt in formats},
                       "the figures")
