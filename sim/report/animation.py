"""An animation of a run: the geometry building up, frame by frame, to GIF (pillow) or MP4 (ffmpeg).

Each frame shows, at one sample time t[k]:

* the whole map: every UAV's track so far, the true target's, and the lines of sight from the
  UAVs to the target;
* a zoom on the target: the estimated position with a short trail of the estimates of the
  frames before it, fading with age (:func:`~uavtrack.sim.report.content.trail_alphas`), and the
  95 % ellipse of the estimate's position covariance (eq. 17's Gaussian, P_xx, P_xy, P_yy);
* the angle at the target between each UAV's line of sight and UAV 1's, so far (deg; the paper's
  90 deg for two UAVs);
* the entropy of the estimate (eq. 17, nats), so far.

One legend for all panels sits under them and does not move between frames; the text is set
larger than in the static figures (:data:`ANIMATION_STYLE`), so that a frame reads at the width
of a README page. Frames are drawn in the toolkit's figure style on an Agg canvas (the caller's
backend is untouched) and written by matplotlib's animation writers to a temporary file that is renamed
into place (mode 0644).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Sequence, cast

import numpy as np
from matplotlib import rc_context
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgba
from matplotlib.lines import Line2D
from matplotlib.patches import Ellipse

from ...core.optional import MissingDependency
from ...estimation.geometry import los_angles_to_first
from ...estimation.target_model import POSITION_INDEX
from .content import optimal_separations_deg, trail_alphas
from .figures import _map_scale, uav_labels
from .style import (ESTIMATE_COLOR, STYLE, TARGET_COLOR, check_dpi, colors, new_figure)
from ..results.io import FILE_MODE, make_dirs, probe_writable, remove_empty_dirs, write_error

from .animation_defaults import ANIMATION_DPI, ANIMATION_FORMATS, DEFAULT_FPS, DEFAULT_MAX_FRAMES  # noqa: E402

ELLIPSE_CHI2_95 = 5.991464547107979
"""The 0.95 quantile of the chi-square distribution with 2 degrees of freedom."""
TRAIL_FRAMES = 12
"""Estimates of this many frames before the current one form the fading trail in the zoom."""
ANIMATION_STYLE = {"font.size": 12.0, "axes.titlesize": 12.5, "axes.labelsize": 11.5, "legend.fontsize": 11.0,
                   "xtick.labelsize": 10.5, "ytick.labelsize": 10.5, "lines.linewidth": 1.8}
"""Text sizes of the animation's frames, over the figure style (pt; a frame is 11 x 5.5 in)."""


def frame_indices(samples: int, max_frames: int = DEFAULT_MAX_FRAMES) -> np.ndarray:
    """Sample indices shown as frames: all ``samples`` if there are at most ``max_frames``, else
    ``max_frames`` evenly spaced ones, always with the first and the last sample."""
    if max_frames < 2:
        raise ValueError(f"max_frames = {max_frames}: must be at least 2")
    if samples <= max_frames:
        return np.arange(samples)
    return np.unique(np.round(np.linspace(0, samples - 1, max_frames)).astype(int))


def covariance_ellipse(cov_xy: np.ndarray, chi2: float = ELLIPSE_CHI2_95) -> tuple[float, float, float]:
    """(width, height, angle in deg) of the ellipse ``d^T P^-1 d = chi2`` of a 2x2 covariance (m^2)."""
    vals, vecs = np.linalg.eigh(0.5 * (cov_xy + cov_xy.T))
    vals = np.clip(vals, 0.0, None)
    angle = float(np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1])))
    return 2.0 * float(np.sqrt(chi2 * vals[1])), 2.0 * float(np.sqrt(chi2 * vals[0])), angle


def _ffmpeg_path() -> str | None:
    """An ffmpeg executable: on the PATH, else the one of imageio-ffmpeg if installed."""
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg
        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception:   # not installed, or its binary is missing
        return None


def check_animation_format(fmt: str, option: str = "--format") -> str:
    """``fmt`` if it can be written here; ConfigError/MissingDependency (one line) otherwise."""
    from ...core.errors import ConfigError
    if fmt not in ANIMATION_FORMATS:
        raise ConfigError(f"{option} {fmt}: unknown animation format; allowed: {', '.join(ANIMATION_FORMATS)}")
    if fmt == "mp4" and _ffmpeg_path() is None:
        raise MissingDependency(f"{option} mp4 needs ffmpeg, which was not found on the PATH; install ffmpeg "
                                f"or pip install 'uavtrack[video]', or use {option} gif")
    return fmt


class _Frames:
    """The artists of the animation and how to move them to sample k."""

    def __init__(self, result, labels: Sequence[str] | None, title: str, frames: np.ndarray | None = None):
        a = result.arrays
        self.t = np.asarray(a["t"], dtype=float)
        self.uav = np.asarray(a["uav_state"])[..., :2]
        pos = list(POSITION_INDEX)
        self.truth = np.asarray(a["target_state"])[:, pos]
        self.est = np.asarray(a["target_estimate"])[:, pos]
        cov = np.asarray(a["target_covariance"])
        self.cov = cov[:, pos][:, :, pos]
        self.entropy = np.asarray(a["entropy"], dtype=float)
        n = self.uav.shape[1]
        self.n = n
        self.sep = np.degrees(los_angles_to_first(self.uav, self.truth)) if n > 1 else None
        labels = list(labels) if labels is not None else uav_labels(n)
        cols = colors(n)

        self.frames = np.arange(self.t.shape[0]) if frames is None else np.asarray(frames, dtype=int)
        self.fig = new_figure(11.0, 5.5)
        grid = self.fig.add_gridspec(2, 3, width_ratios=[1.25, 1.0, 1.15])
        ax_map = self.fig.add_subplot(grid[:, 0])
        ax_zoom = self.fig.add_subplot(grid[:, 1])
        ax_sep = self.fig.add_subplot(grid[0, 2])
        ax_ent = self.fig.add_subplot(grid[1, 2], sharex=ax_sep)
        self.fig.suptitle(title)

        # Whole map, fixed limits over the run.
        s, unit = _map_scale(self.uav.reshape(-1, 2), self.truth)
        self.s = s
        pts = np.concatenate([self.uav.reshape(-1, 2), self.truth]) * s
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 0.06 * max(float(np.max(hi - lo)), 1e-9)
        ax_map.set_xlim(lo[0] - pad, hi[0] + pad)
        ax_map.set_ylim(lo[1] - pad, hi[1] + pad)
        ax_map.set_aspect("equal", adjustable="box")
        ax_map.set_xlabel(f"x ({unit})")
        ax_map.set_ylabel(f"y ({unit})")
        ax_map.set_title("UAVs and lines of sight")
        self.tracks = [ax_map.plot([], [], color=c, lw=1.8, label=lab)[0] for c, lab in zip(cols, labels)]
        self.heads = [ax_map.plot([], [], "o", color=c, ms=6)[0] for c in cols]
        self.los = [ax_map.plot([], [], color=c, lw=0.9, ls=":")[0] for c in cols]
        self.target_track = ax_map.plot([], [], color=TARGET_COLOR, lw=2.2, label="target (true)")[0]
        self.target_head = ax_map.plot([], [], "s", color=TARGET_COLOR, ms=6)[0]

        # Zoom on the target: a window that holds every frame's 95 % ellipse and the estimate.
        half = np.array([max(covariance_ellipse(c)[:2]) / 2.0 for c in self.cov])
        off = np.max(np.abs(self.est - self.truth), axis=1)
        window = float(np.percentile(np.maximum(half, off), 90)) * 1.3 + 1.0
        self.window = window
        self.zs, self.zunit = (1e-3, "km") if window > 5000.0 else (1.0, "m")
        ax_zoom.set_aspect("equal", adjustable="box")
        ax_zoom.set_xlabel(f"x - x_target ({self.zunit})")
        ax_zoom.set_ylabel(f"y - y_target ({self.zunit})")
        ax_zoom.set_title("Estimate around the target")
        w = window * self.zs
        ax_zoom.set_xlim(-w, w)
        ax_zoom.set_ylim(-w, w)
        ax_zoom.plot([0.0], [0.0], "s", color=TARGET_COLOR, ms=7)
        self.trail_rgba = np.array([to_rgba(ESTIMATE_COLOR, a) for a in trail_alphas(TRAIL_FRAMES)])
        self.est_track = LineCollection([], linewidths=1.6, capstyle="round")
        ax_zoom.add_collection(self.est_track)
        self.est_head = ax_zoom.plot([], [], "x", color=ESTIMATE_COLOR, ms=10, mew=2.4)[0]
        self.ellipse = Ellipse((0.0, 0.0), 0.0, 0.0, fill=False, color=ESTIMATE_COLOR, lw=1.6)
        ax_zoom.add_patch(self.ellipse)
        self.zoom_axes = ax_zoom

        # Angles and entropy so far, on the axes of the whole run.
        tmax = float(self.t[-1]) if self.t[-1] > 0 else 1.0
        ax_sep.set_xlim(0.0, tmax)
        if self.sep is not None:
            top = float(np.nanmax(self.sep)) if np.any(np.isfinite(self.sep)) else 90.0
            ax_sep.set_ylim(0.0, min(180.0, max(10.0, 1.1 * top)))
            for ref in optimal_separations_deg(n):   # the optimal geometry, as in the static figure
                ax_sep.axhline(ref, color="0.35", lw=1.0, ls="--", zorder=1)
            self.sep_lines = [ax_sep.plot([], [], color=cols[i])[0] for i in range(1, n)]
            ax_sep.set_ylabel("deg")
            ax_sep.set_title(f"Angle at the target to {labels[0]}", fontsize="medium")
        else:
            self.sep_lines = []
            ax_sep.set_title("One UAV: no angle between lines of sight", fontsize="medium")
        finite = self.entropy[np.isfinite(self.entropy)]
        if finite.size:
            lo_h, hi_h = float(np.min(finite)), float(np.max(finite))
            m = 0.05 * max(hi_h - lo_h, 1e-6)
            ax_ent.set_ylim(lo_h - m, hi_h + m)
        self.ent_line = ax_ent.plot([], [], color="0.2")[0]
        ax_ent.set_ylabel("nats")
        ax_ent.set_xlabel("time (s)")
        ax_ent.set_title("Entropy of the estimate", fontsize="medium")
        self.clock = ax_map.text(0.03, 0.03, "", transform=ax_map.transAxes, fontsize="medium",
                                 bbox=dict(facecolor="white", edgecolor="none", alpha=0.8, pad=2))
        # One legend for every panel, under them: it never moves and covers no data.
        handles = [Line2D([], [], color=c, lw=1.8, marker="o", ms=6, label=lab) for c, lab in zip(cols, labels)]
        handles += [Line2D([], [], color=TARGET_COLOR, lw=2.2, marker="s", ms=6, label="target (true)"),
                    Line2D([], [], color=ESTIMATE_COLOR, lw=1.6, marker="x", ms=9, mew=2.2,
                           label="estimate, with its recent trail"),
                    Line2D([], [], color=ESTIMATE_COLOR, lw=1.6, label="95 % ellipse of the estimate")]
        self.legend = self.fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 6),
                                      frameon=False, handlelength=2.0, columnspacing=1.4)

    def moving_artists(self) -> list:
        """The artists :meth:`draw` changes, in drawing order."""
        return [*self.tracks, *self.los, *self.heads, self.target_track, self.target_head,
                self.est_track, self.est_head, self.ellipse, *self.sep_lines, self.ent_line, self.clock]

    def draw(self, k: int) -> None:
        s, zs = self.s, self.zs
        for i in range(self.n):
            self.tracks[i].set_data(self.uav[:k + 1, i, 0] * s, self.uav[:k + 1, i, 1] * s)
            self.heads[i].set_data([self.uav[k, i, 0] * s], [self.uav[k, i, 1] * s])
            self.los[i].set_data([self.uav[k, i, 0] * s, self.truth[k, 0] * s],
                                 [self.uav[k, i, 1] * s, self.truth[k, 1] * s])
        self.target_track.set_data(self.truth[:k + 1, 0] * s, self.truth[:k + 1, 1] * s)
        self.target_head.set_data([self.truth[k, 0] * s], [self.truth[k, 1] * s])
        # The trail: the estimates at the frames before this one (relative to the truth there).
        shown = self.frames[self.frames <= k][-(TRAIL_FRAMES + 1):]
        if shown.size == 0 or shown[-1] != k:
            shown = np.append(shown, k)[-(TRAIL_FRAMES + 1):]
        rel = (self.est[shown] - self.truth[shown]) * zs
        segments = np.stack([rel[:-1], rel[1:]], axis=1)
        self.est_track.set_segments(list(segments))
        self.est_track.set_color(list(self.trail_rgba[-len(segments):]) if len(segments) else "none")
        self.est_head.set_data([rel[-1, 0]], [rel[-1, 1]])
        width, height, angle = covariance_ellipse(self.cov[k])
        self.ellipse.set_center((rel[-1, 0], rel[-1, 1]))
        self.ellipse.set_width(width * zs)
        self.ellipse.set_height(height * zs)
        self.ellipse.set_angle(angle)
        if self.sep is not None:
            for i, line in enumerate(self.sep_lines):
                line.set_data(self.t[:k + 1], self.sep[:k + 1, i])
        self.ent_line.set_data(self.t[:k + 1], self.entropy[:k + 1])
        self.clock.set_text(f"t = {self.t[k]:.0f} s")


def _write_gif(drawing: "_Frames", frames: np.ndarray, path: str, fps: int) -> None:
    """Draw each frame on the Agg canvas and write them as one looping GIF (pillow, 64 colours).

    The axes, ticks, labels and titles do not change between frames, so they are drawn once and
    each frame restores that background and draws only the moving artists (then the legends, so
    that they stay on top): about a tenth of the time of a full redraw per frame.
    """
    from PIL import Image

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = drawing.fig.canvas
    assert isinstance(canvas, FigureCanvasAgg)   # new_figure puts every figure on an Agg canvas
    moving = drawing.moving_artists()
    legends = [lg for lg in (ax.get_legend() for ax in drawing.fig.axes) if lg is not None]
    for artist in (*moving, *legends):
        artist.set_animated(True)
    try:
        canvas.draw()
        background = canvas.copy_from_bbox(drawing.fig.bbox)
        size = canvas.get_width_height()
        images = []
        for k in frames:
            drawing.draw(int(k))
            canvas.restore_region(background)
            for artist in (*moving, *legends):
                artist.axes.draw_artist(artist)   # type: ignore[union-attr]  # every one sits on axes
            rgb = Image.frombuffer("RGBA", size, bytes(canvas.buffer_rgba()), "raw", "RGBA", 0, 1).convert("RGB")
            images.append(rgb.quantize(colors=64, method=Image.Quantize.MEDIANCUT))
    finally:
        for artist in (*moving, *legends):
            artist.set_animated(False)
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], loop=0,
                   duration=int(round(1000 / fps)), optimize=True)


def animate_run(run, out: str | Path | None = None, fmt: str | None = None, *, fps: int = DEFAULT_FPS,
                dpi: int = ANIMATION_DPI, max_frames: int = DEFAULT_MAX_FRAMES,
                labels: Sequence[str] | None = None, force: bool = False) -> Path:
    """Render a run as an animation; returns the written file.

    Parameters
    ----------
    run : a results directory, or a :class:`~uavtrack.sim.results.run_result.RunResult`.
    out : the file to write (its suffix, if any, must be ``.<fmt>``), or a directory (the file is
        ``animation.<fmt>`` in it); default: the run directory (required for a run in memory).
    fmt : ``"gif"`` (pillow) or ``"mp4"`` (ffmpeg on the PATH, or from ``uavtrack[video]``);
        default: the suffix of ``out``, else gif.
    fps : frames per second of the file.
    dpi : resolution of the frames (the frame is 11 x 5.5 in; 30 to 1200).
    max_frames : at most this many frames, evenly spaced over the run (first and last
        included, :func:`frame_indices`); a run with fewer samples gets one frame per sample.

    Raises
    ------
    ConfigError : an unknown format, a bad ``dpi``, ``fps`` or ``max_frames`` (one line naming
        the allowed values); MissingDependency: ``mp4`` without ffmpeg; ResultsError: a damaged
        run directory, or a file at the target without ``force``; WriteError: the disk or the
        permissions refused the file. Nothing is written in any of these cases.
    force : replace an existing file (never a directory).
    """
    from matplotlib import animation

    from ...core.errors import ConfigError
    from ..results.run_result import ResultsError, RunResult

    suffix = Path(out).suffix.lower() if out is not None and not Path(out).is_dir() else ""
    if fmt is None:
        fmt = suffix[1:] if suffix else "gif"
    fmt = check_animation_format(fmt, "format")
    if suffix and suffix != f".{fmt}":
        raise ConfigError(f"out {out}: its suffix {suffix} does not match the format {fmt}; name the file "
                          f"{Path(str(out)).stem}.{fmt}, or ask for format {suffix[1:]}")
    dpi = check_dpi(dpi, "dpi")
    if isinstance(fps, bool) or not isinstance(fps, int) or not 1 <= fps <= 60:
        raise ConfigError(f"fps {fps!r}: must be a whole number of frames per second from 1 to 60")
    if isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 2:
        raise ConfigError(f"max_frames {max_frames!r}: must be a whole number >= 2")
    if isinstance(run, RunResult):
        if out is None:
            raise ResultsError("animate_run: give out for a run that is not on disk")
        result = run
        title = str(run.meta.get("scenario_name", "run"))
    else:
        result = RunResult.load(Path(run))
        out = out if out is not None else run
        title = str(result.meta.get("scenario_name", Path(run).name))
    controller = (result.meta.get("controller") or {}).get("name")
    if controller:
        title += f", {controller}"
    target = Path(out)
    if target.is_dir() or not target.suffix:
        target = target / f"animation.{fmt}"
    else:
        target = target.with_suffix(f".{fmt}")
    if target.parent.exists() and not target.parent.is_dir():
        raise ResultsError(f"{target.parent}: exists and is not a directory")
    if target.is_symlink() or (target.exists() and not target.is_file()):
        raise ResultsError(f"{target}: exists and is not a regular file; refusing to replace it")
    if target.exists() and not force:
        raise ResultsError(f"{target}: already exists; use --force (force=True) to replace it, or choose another --out")
    probe_writable(target.parent, "the animation")

    frames = frame_indices(result.arrays["t"].shape[0], max_frames)
    rc: dict[str, Any] = {**STYLE, **ANIMATION_STYLE}
    if fmt == "mp4":
        rc["animation.ffmpeg_path"] = _ffmpeg_path()
    with rc_context(cast(Any, rc)):
        drawing = _Frames(result, labels, title, frames)
        drawing.fig.set_dpi(dpi)
        try:
            created = make_dirs(target.parent)
        except OSError as err:
            raise write_error(err, target, "the animation") from None
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.tmp-", suffix=target.suffix, dir=target.parent)
        except OSError as err:
            remove_empty_dirs(created)
            raise write_error(err, target, "the animation") from None
        os.close(fd)
        try:
            # Lay the panels out once, on the last frame's labels, then keep them fixed: a layout
            # per frame would cost much of the time and make the panels jitter.
            drawing.draw(int(frames[-1]))
            drawing.fig.canvas.draw()
            drawing.fig.set_layout_engine("none")
            if fmt == "gif":
                _write_gif(drawing, frames, tmp, fps)
            else:
                writer = animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
                with writer.saving(drawing.fig, tmp, dpi):
                    for k in frames:
                        drawing.draw(int(k))
                        writer.grab_frame()
            os.chmod(tmp, FILE_MODE)
            os.replace(tmp, target)
        except BaseException as err:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            remove_empty_dirs(created)
            if isinstance(err, OSError):
                raise write_error(err, target, "the animation") from None
            raise
    return target
