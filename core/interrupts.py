"""Interrupts that interrupt: SIGINT and SIGTERM stop a run, a campaign or a benchmark.

Inside :func:`handle_interrupts` (the command line and :func:`~uavtrack.sim.closed_loop.runner.run_closed_loop`
enter it), SIGINT (Ctrl-C) and SIGTERM do two things in the main thread: they *record* the request
and raise :class:`Interrupted`, a :class:`KeyboardInterrupt` that knows its signal (exit status
130 for SIGINT, 143 for SIGTERM). Python code stops at once. Code that may swallow the exception
(a solver library that turns Ctrl-C into a failed solve and returns) is followed by one call::

    from .interrupts import raise_if_interrupted

    solution = solver(x0=..., p=...)
    raise_if_interrupted()        # a signal during the solve stops the run; it is no solver failure

which raises :class:`Interrupted` if a signal arrived since the handler was installed, so the
interrupted step is never recorded as a failure. :func:`interrupt_requested` asks without
raising (for a solver's iteration callback that wants to return "stop"). Both are a read of one
module variable: they cost nothing measurable and may be called at every iteration.

A short critical section that must either complete or not happen at all (swapping a finished
run into place) runs in :func:`deferred_interrupts`: a signal inside it is recorded and takes
effect when the section ends.

The handler is installed only in the main thread (Python delivers signals there); elsewhere
(a Dask worker thread) these functions are harmless no-ops. Leaving the outermost
:func:`handle_interrupts` restores the previous handlers and forgets the request.

A solver that never returns control to Python (C code in an endless loop) cannot be stopped
this way; it has to run where it can be stopped (a watchdog), see docs/reliability.md.
"""
from __future__ import annotations

import contextlib
import functools
import signal
import sys
import threading
from typing import Callable, Iterator, TypeVar

HANDLED_SIGNALS: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)

_requested: int | None = None     # the first signal received while the handler is installed
_installed = 0                    # nesting depth of handle_interrupts in the main thread
_deferred = 0                     # nesting depth of deferred_interrupts

F = TypeVar("F", bound=Callable)


class Interrupted(KeyboardInterrupt):
    """The run was stopped by a signal; ``signum`` is the signal, ``exit_status`` 128 + signum."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def signal_name(self) -> str:
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"

    @property
    def exit_status(self) -> int:
        """The shell's convention: 128 + the signal number (130 for SIGINT, 143 for SIGTERM)."""
        return 128 + self.signum

    def __str__(self) -> str:
        return f"interrupted by {self.signal_name}"


def interrupt_requested() -> bool:
    """True once SIGINT or SIGTERM arrived inside :func:`handle_interrupts` (and until it is left)."""
    return _requested is not None


def raise_if_interrupted() -> None:
    """Raise :class:`Interrupted` if a signal arrived; call it after code that may swallow one."""
    if _requested is not None:
        raise Interrupted(_requested)


def _handler(signum: int, frame) -> None:
    global _requested
    if _requested is None:
        _requested = signum
    if _deferred == 0:
        raise Interrupted(_requested)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def handle_interrupts() -> Iterator[None]:
    """Install the SIGINT/SIGTERM handler for the block (re-entrant; a no-op outside the main thread)."""
    global _installed, _requested
    if _installed or not _in_main_thread():
        yield
        return
    previous = {}
    try:
        for sig in HANDLED_SIGNALS:
            previous[sig] = signal.signal(sig, _handler)
    except (ValueError, OSError):      # not allowed here (e.g. an embedded interpreter): leave them be
        for sig, old in previous.items():
            signal.signal(sig, old)
        yield
        return
    _installed = 1
    _requested = None
    previous_hook = sys.unraisablehook
    sys.unraisablehook = _quiet_about_interrupts(previous_hook)
    try:
        yield
    finally:
        _installed = 0
        sys.unraisablehook = previous_hook
        for sig, old in previous.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)
        _requested = None


def _quiet_about_interrupts(previous):
    """An unraisable-exception hook that drops :class:`Interrupted`: a signal that lands inside a
    garbage-collector callback or a ``__del__`` cannot propagate from there (Python would print it
    as "Exception ignored in ..."), but it is recorded, and the next :func:`raise_if_interrupted`
    raises it where it can stop the command."""
    def hook(unraisable):
        if isinstance(unraisable.exc_value, Interrupted):
            return
        previous(unraisable)
    return hook


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """A critical section: a signal inside it is recorded and raises :class:`Interrupted` at its end."""
    global _deferred
    with handle_interrupts():
        _deferred += 1
        try:
            yield
        finally:
            _deferred -= 1
        if _deferred == 0:
            raise_if_interrupted()


def interruptible(func: F) -> F:
    """Decorator: run ``func`` inside :func:`handle_interrupts`."""
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with handle_interrupts():
            return func(*args, **kwargs)
    return wrapper  # type: ignore[return-value]


# ---------------------------------------------------- files to remove if the command is killed
CLEANUP_FD_ENV = "UAVTRACK_CLEANUP_FD"
"""Set by the ``uavtrack`` supervisor (sim/cli/entry.py) in the command's process: ``FD:PID``, a pipe to
the supervisor that only the process ``PID`` writes to."""


def _tell_supervisor(line: str) -> None:
    import os

    fd, _, pid = os.environ.get(CLEANUP_FD_ENV, "").partition(":")
    if not (fd.isdigit() and pid == str(os.getpid())):   # only the command itself, never a worker it started
        return
    try:
        os.write(int(fd), (line + "\n").encode("utf-8", "surrogateescape"))
    except OSError:
        pass


def remove_if_killed(path) -> None:
    """Ask the supervisor to remove the file ``path`` (which this process made) should it have to kill the
    command (a command that does not stop within its grace time); a no-op without a supervisor."""
    import os
    _tell_supervisor("+" + os.path.abspath(os.fspath(path)))


def removed(path) -> None:
    """``path`` was removed by this process: the supervisor has nothing to do for it any more."""
    import os
    _tell_supervisor("-" + os.path.abspath(os.fspath(path)))

