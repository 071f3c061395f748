"""``uavtrack animate DIR [--out PATH] [--format gif|mp4]``: a saved run as an animation."""
from __future__ import annotations

import argparse


def _cmd_animate(args: argparse.Namespace) -> int:
    from ...core.errors import ConfigError
    from ..report.animation import ANIMATION_DPI, animate_run, check_animation_format
    from ..report.style import check_dpi

    if args.format is not None:
        check_animation_format(args.format)
    dpi = check_dpi(ANIMATION_DPI if args.dpi is None else args.dpi)
    for option, value, lo, hi in (("--fps", args.fps, 1, 60), ("--max-frames", args.max_frames, 2, 100000)):
        if not isinstance(value, int) or not lo <= value <= hi:
            raise ConfigError(f"{option} {value!r}: must be a whole number from {lo} to {hi}")
    path = animate_run(args.run_dir, args.out, args.format, fps=args.fps, dpi=dpi, max_frames=args.max_frames,
                       force=args.force)
    print(f"animation {path}")
    return 0


def add_parser(subparsers) -> None:
    """Register the ``animate`` sub-command."""
    from .main import _number
    from ..report.animation_defaults import ANIMATION_DPI, DEFAULT_FPS, DEFAULT_MAX_FRAMES

    p = subparsers.add_parser(
        "animate", help="render a saved run as an animation (GIF, MP4)",
        description="Render a saved run frame by frame: the UAVs' and the target's tracks with the lines of "
                    "sight, the estimate with its 95 %% covariance ellipse, the angle between the lines of "
                    "sight and the entropy so far. GIF needs nothing more; MP4 needs ffmpeg (on the PATH, or "
                    "pip install 'uavtrack[video]').")
    p.add_argument("run_dir", metavar="DIR", help="results directory written by 'uavtrack run'")
    p.add_argument("--out", metavar="PATH",
                   help="file to write, or a directory for animation.<format> (default: DIR/animation.<format>)")
    p.add_argument("--format", metavar="FORMAT", help="gif or mp4 (default: the suffix of --out, else gif)")
    p.add_argument("--force", action="store_true", help="replace an existing animation file")
    p.add_argument("--fps", type=_number, default=DEFAULT_FPS, help=f"frames per second (default: {DEFAULT_FPS})")
    p.add_argument("--max-frames", type=_number, default=DEFAULT_MAX_FRAMES, metavar="N",
                   help=f"at most N frames, evenly spaced over the run (default: {DEFAULT_MAX_FRAMES})")
    p.add_argument("--dpi", type=_number, metavar="N",
                   help=f"resolution of the frames, dots per inch, 30 to 1200 (default: {ANIMATION_DPI})")
    p.set_defaults(func=_cmd_animate)
