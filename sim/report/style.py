"""The one figure style of the toolkit: sizes, fonts, colours, file formats and resolution.

Every figure (run figures, campaign reports, animations) is drawn inside :func:`styled`, which
applies :data:`STYLE` through ``matplotlib.rc_context`` for the drawing only: the caller's
matplotlib settings and backend are left as they were (no ``matplotlib.use``, no pyplot).
Figures are drawn on the Agg canvas and written by :func:`save_figure` in PNG, PDF or SVG with
fixed metadata, so the same figure gives the same bytes.
"""
from __future__ import annotations

import functools
import io
from pathlib import Path
from typing import Any, Callable, Iterable, Literal, TypeVar, cast

from matplotlib import rc_context
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ...core.errors import ConfigError
from ..results.io import atomic_write_bytes

FIGURE_FORMATS = ("png", "pdf", "svg")
"""File formats of the figures."""

DEFAULT_DPI = 150
"""Resolution of raster (PNG) figures and animation frames, dots per inch."""

DPI_RANGE = (30, 1200)
"""Accepted resolutions (dots per inch), inclusive."""

# Okabe & Ito's colour-blind-safe palette (black is kept for the target).
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442")

TARGET_COLOR = "black"
ESTIMATE_COLOR = "#D62728"

STYLE = {
    "font.size": 10.0,
    "axes.titlesize": 11.0,
    "axes.labelsize": 10.0,
    "legend.fontsize": 8.5,
    "xtick.labelsize": 9.0,
    "ytick.labelsize": 9.0,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.6,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "lines.linewidth": 1.4,
    "legend.frameon": False,
    "figure.dpi": DEFAULT_DPI,
    "savefig.dpi": DEFAULT_DPI,
    "svg.hashsalt": "uavtrack",      # stable SVG element ids, so SVG bytes are reproducible
    "svg.fonttype": "none",          # text stays text in SVG
    "pdf.fonttype": 42,              # TrueType fonts in PDF (editable, accepted by journals)
    "axes.formatter.useoffset": False,
}
"""matplotlib settings of every figure (applied with ``rc_context`` while drawing)."""

_F = TypeVar("_F", bound=Callable)


def styled(function: _F) -> _F:
    """Run ``function`` (which draws a figure) inside ``rc_context(STYLE)``."""
    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with rc_context(STYLE):
            return function(*args, **kwargs)
    return wrapper  # type: ignore[return-value]


def new_figure(width: float, height: float,
               layout: Literal["constrained", "compressed", "tight"] | None = "constrained") -> Figure:
    """A figure of ``width`` x ``height`` inches on its own Agg canvas (no pyplot, no display)."""
    fig = Figure(figsize=(width, height), dpi=DEFAULT_DPI, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def colors(n: int) -> list:
    """``n`` distinct line colours of the palette (cycling past its length)."""
    return [PALETTE[i % len(PALETTE)] for i in range(n)]


def parse_formats(text: str | Iterable[str], option: str = "--format") -> tuple[str, ...]:
    """Figure formats from ``"png,pdf"`` (or a sequence); ConfigError naming the allowed ones."""
    items = [s.strip().lower() for s in (text.split(",") if isinstance(text, str) else text)]
    items = [s for s in items if s]
    if not items:
        raise ConfigError(f"{option} {text!r}: give at least one format; allowed: {', '.join(FIGURE_FORMATS)} "
                          "(comma-separated, e.g. png,pdf)")
    bad = [s for s in items if s not in FIGURE_FORMATS]
    if bad:
        raise ConfigError(f"{option} {','.join(bad)}: unknown figure format; allowed: {', '.join(FIGURE_FORMATS)} "
                          "(comma-separated, e.g. png,pdf)")
    return tuple(dict.fromkeys(items))


def check_dpi(dpi, option: str = "--dpi") -> int:
    """``dpi`` as an int, or ConfigError unless it is a whole number within :data:`DPI_RANGE`."""
    lo, hi = DPI_RANGE
    if isinstance(dpi, bool) or not isinstance(dpi, (int, float)) or dpi != int(dpi) or not lo <= dpi <= hi:
        raise ConfigError(f"{option} {dpi!r}: must be a whole number of dots per inch from {lo} to {hi}")
    return int(dpi)


_METADATA = {"png": {"Software": None}, "pdf": {"Creator": None, "Producer": None, "CreationDate": None},
             "svg": {"Creator": None, "Date": None}}


def figure_bytes(fig: Figure, fmt: str = "png", dpi: int = DEFAULT_DPI) -> bytes:
    """``fig`` encoded as ``fmt`` (png, pdf or svg) at ``dpi``, with no time stamp in the file."""
    if fmt not in FIGURE_FORMATS:
        raise ValueError(f"format {fmt!r}: allowed: {', '.join(FIGURE_FORMATS)}")
    buf = io.BytesIO()
    with rc_context(cast(Any, STYLE)):
        fig.savefig(buf, format=fmt, dpi=dpi, metadata=_METADATA[fmt])
    return buf.getvalue()


def save_figure(fig: Figure, path: str | Path, dpi: int = DEFAULT_DPI) -> Path:
    """Write ``fig`` to ``path`` atomically (mode 0644); the format is the file's suffix."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    if not path.suffix:
        path = path.with_suffix(".png")
    return atomic_write_bytes(path, figure_bytes(fig, fmt, dpi))
