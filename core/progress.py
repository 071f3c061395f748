"""Progress of long work: a tqdm bar on a terminal or in a Jupyter notebook (``tqdm.auto``: a
widget there), one plain line every few seconds otherwise (a log file, a batch job, CI), so that
a run is never silent and a log is never flooded. Also the plural helper the command line uses
for its counts."""
from __future__ import annotations

import sys
import time
from typing import IO

LINE_INTERVAL = 5.0
"""Seconds between two progress lines when stderr is not a terminal."""


def plural(count: int, word: str, plural_form: str | None = None) -> str:
    """``"1 run"``, ``"2 runs"``; ``plural_form`` for irregular words."""
    return f"{count} {word if count == 1 else (plural_form or word + 's')}"


def _duration(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


class Progress:
    """Progress over ``total`` items (steps, runs), on ``stream`` (default stderr).

    On a terminal or in a notebook it is a ``tqdm.auto`` bar (cleared when done); elsewhere a line such as
    ``two_uavs/ipopt: 1200/3000 steps (40 %), 12 s, about 18 s left`` at most every
    :data:`LINE_INTERVAL` s, and a last line when the work that printed lines ends.
    ``time_on_close=False`` leaves the duration out of that last line (for a caller that reports
    the whole job's duration itself). ``enabled=False`` shows nothing. Use as a context manager or call :meth:`close`.
    """

    def __init__(self, total: int, desc: str, unit: str = "step", *, enabled: bool = True,
                 stream: IO[str] | None = None, interval: float | None = None, leave: bool = False,
                 time_on_close: bool = True):
        self.total, self.desc, self.unit = int(total), desc, unit
        self.stream = stream if stream is not None else sys.stderr
        self.interval = float(LINE_INTERVAL if interval is None else interval)
        self.count = 0
        self.time_on_close = bool(time_on_close)
        self._bar = None
        self._lines = 0
        self._start = time.monotonic()
        self._last = self._start
        self.enabled = bool(enabled)
        if self.enabled and (in_notebook() or _is_terminal(self.stream)):
            from tqdm.auto import tqdm
            self._bar = tqdm(total=self.total, desc=desc, unit=unit, leave=leave, mininterval=0.5,
                             smoothing=0.1, file=self.stream)

    def update(self, n: int = 1) -> None:
        """``n`` more items are done."""
        self.count += n
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(n)
            return
        now = time.monotonic()
        if now - self._last >= self.interval and self.count < self.total:
            self._last = now
            self._line(now)

    def _line(self, now: float, done: bool = False) -> None:
        elapsed = now - self._start
        units = f"{self.unit}s" if self.total != 1 else self.unit
        if done:
            text = f"{self.desc}: {self.count}/{self.total} {units}"
            text += f" in {_duration(elapsed)}" if self.time_on_close else " done"
        else:
            pct = 100.0 * self.count / self.total if self.total else 100.0
            left = elapsed * (self.total - self.count) / self.count if self.count else float("nan")
            text = f"{self.desc}: {self.count}/{self.total} {units} ({pct:.0f} %), {_duration(elapsed)}"
            if left == left:
                text += f", about {_duration(left)} left"
        self.stream.write(text + "\n")
        self.stream.flush()
        self._lines += 1

    def close(self) -> None:
        """End the display (a last line if progress lines were printed)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.enabled and self._lines:
            self._line(time.monotonic(), done=True)
        self.enabled = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def in_notebook() -> bool:
    """True inside a Jupyter kernel (IPython's ``IPKernelApp``), where a bar is a widget."""
    ipython = sys.modules.get("IPython")
    if ipython is None:
        return False
    try:
        shell = ipython.get_ipython()
    except Exception:   # an IPython too old or too broken to ask
        return False
    return shell is not None and "IPKernelApp" in getattr(shell, "config", {})


def _is_terminal(stream: IO[str]) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False
