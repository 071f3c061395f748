"""The ``uavtrack`` program: the command line, run so that SIGINT and SIGTERM always stop it.

Inside the command, :mod:`uavtrack.core.interrupts` turns SIGINT and SIGTERM into a clean stop:
Python code stops at once, a run checks after every controller call, the command prints one
line and exits 130 or 143. That needs the interpreter to get control back. A solver stuck in C
code that neither returns nor lets a signal handler run (the fatrop fly-over hang) would keep
the process alive, and would now even ignore SIGTERM, which kills a plain process.

So :func:`run` runs the command in a child process (``os.fork``, before any numerical library
is loaded) and the parent only waits:

* a SIGINT or SIGTERM to the parent (a terminal's Ctrl-C reaches only the parent: the child
  has its own process group) is passed on to the child, which normally stops cleanly at once;
* if the child has not ended :data:`GRACE` s later, or on a second signal, the parent kills the
  child's whole process group (Dask workers included) with SIGKILL, prints one line and exits
  130 / 143. Nothing half-written remains: a run directory appears only complete (one rename),
  and what an interrupted save left next to it is cleaned up by the next save there;
* the parent exits with the child's exit status; the child gets SIGTERM if the parent dies
  (Linux).

Where there is no ``fork`` (Windows), or with ``UAVTRACK_NO_SUPERVISOR=1``, the command runs
in the process itself. This module imports only the standard library.
"""
from __future__ import annotations

import contextlib
import os
import signal
import sys
import time

GRACE = 3.0
"""s a signalled command has to end by itself before it is killed."""
_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _EarlyStop(KeyboardInterrupt):
    """A signal to the child before the command installed its own handler (while importing)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)


def _early_stop(signum, frame):
    raise _EarlyStop(signum)


class _Wake(Exception):
    """Raised by the parent's signal handler to leave a blocking wait."""


def _can_supervise() -> bool:
    return hasattr(os, "fork") and hasattr(os, "setpgid") and os.environ.get("UAVTRACK_NO_SUPERVISOR", "") != "1"


def run(argv: list[str] | None = None) -> int:
    """The ``uavtrack`` entry point: :func:`uavtrack.sim.cli.main.main` under the supervisor."""
    if (sys.argv[1:] if argv is None else argv) == ["--version"]:   # answered at once: no fork, no numpy
        from ..results.provenance import toolkit_version_text
        print(toolkit_version_text())
        return 0
    if not _can_supervise():
        from .main import main
        return main(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    cleanup_r, cleanup_w = os.pipe()     # the command names files to remove should it be killed
    # SIGINT and SIGTERM wait, blocked, until each side has its handler: a signal between the fork
    # and the supervisor's handler would otherwise kill the supervisor and leave the command alone.
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    pid = os.fork()
    if pid == 0:
        for sig in _SIGNALS:
            signal.signal(sig, _early_stop)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        os.close(cleanup_r)
        os.environ["UAVTRACK_CLEANUP_FD"] = f"{cleanup_w}:{os.getpid()}"
        _become_child()
        os._exit(_child_main(argv))
    os.close(cleanup_w)
    try:
        return _supervise(pid, cleanup_r, mask)
    finally:
        with contextlib.suppress(OSError):
            os.close(cleanup_r)


def _child_main(argv: list[str] | None) -> int:
    """The command, in the child: its exit status, never an exception.

    The child leaves with ``os._exit`` (the rule after ``fork``: the parent's exit handlers are
    not run twice, and a loaded machine does not spend the grace time tearing down the
    interpreter's modules); files are complete before that, so only the standard streams need
    flushing. A signal that arrives while the command's modules are still being imported,
    before the command installed its handler, ends it with the same one line.
    """
    code = 1
    for sig in _SIGNALS:
        signal.signal(sig, _early_stop)
    try:
        from .main import main
        code = main(argv)
    except KeyboardInterrupt as err:
        signum = err.signum if isinstance(err, _EarlyStop) else int(signal.SIGINT)
        print(f"uavtrack: interrupted by {signal.Signals(signum).name}; stopped, nothing was saved",
              file=sys.stderr)
        code = 128 + signum
    except SystemExit as err:          # argparse's --help / --version, or a usage error
        code = err.code if isinstance(err.code, int) else (0 if err.code is None else 2)
        if err.code is not None and not isinstance(err.code, int):
            print(err.code, file=sys.stderr)
    except BaseException:              # a bug: show it as the interpreter would, then exit 1
        import traceback
        traceback.print_exc()
        code = 1
    for sig in _SIGNALS:               # the command is over; a late signal must not interrupt the exit
        signal.signal(sig, signal.SIG_IGN)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    return int(code) & 0xFF if code >= 0 else 1


def _become_child() -> None:
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)            # a terminal's Ctrl-C goes to the parent only, which passes it on once
    try:                            # Linux: SIGTERM when the parent dies, so the child never outlives it
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _supervise(pid: int, cleanup_fd: int | None = None, mask=None) -> int:
    with contextlib.suppress(OSError):
        os.setpgid(pid, pid)        # also here: whichever of the two runs first
    received: list[int] = []
    deadline: list[float] = []

    def handler(signum, frame):
        if not received:
            received.append(signum)
            deadline.append(time.monotonic() + GRACE)
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signum)
        else:
            deadline[0] = time.monotonic()    # a second signal: do not wait any longer
        raise _Wake

    previous = {sig: signal.signal(sig, handler) for sig in _SIGNALS}
    try:
        while True:
            try:
                if mask is not None:     # the handler is in place: let a waiting signal through
                    unblock, mask = mask, None
                    signal.pthread_sigmask(signal.SIG_SETMASK, unblock)
                if not received:
                    _, status = os.waitpid(pid, 0)
                    return _exit_status(status)
                done, status = os.waitpid(pid, os.WNOHANG)
                if done:
                    return _exit_status(status)
                if time.monotonic() >= deadline[0]:
                    return _kill(pid, received[0], cleanup_fd)
                time.sleep(0.02)
            except _Wake:
                continue
            except ChildProcessError:
                return 128 + received[0] if received else 1
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _kill(pid: int, signum: int, cleanup_fd: int | None = None) -> int:
    for sig in _SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    for target in (lambda: os.killpg(pid, signal.SIGKILL), lambda: os.kill(pid, signal.SIGKILL)):
        with contextlib.suppress(OSError):
            target()
    with contextlib.suppress(ChildProcessError):
        os.waitpid(pid, 0)
    if cleanup_fd is not None:
        _remove_named(cleanup_fd)
    name = signal.Signals(signum).name
    print(f"uavtrack: interrupted by {name}; the command did not stop within {GRACE:g} s and was killed; "
          "unfinished runs were not saved", file=sys.stderr, flush=True)
    return 128 + signum


def _remove_named(fd: int) -> None:
    """Remove the files the killed command named (``+path``) and had not removed itself (``-path``)."""
    os.set_blocking(fd, False)
    data = b""
    with contextlib.suppress(OSError):
        while chunk := os.read(fd, 65536):
            data += chunk
    pending: dict[str, None] = {}
    for line in data.decode("utf-8", "surrogateescape").splitlines():
        if line[:1] == "+":
            pending[line[1:]] = None
        elif line[:1] == "-":
            pending.pop(line[1:], None)
    for path in pending:
        if os.path.isfile(path) and not os.path.islink(path):
            with contextlib.suppress(OSError):
                os.unlink(path)


def _exit_status(status: int) -> int:
    code = os.waitstatus_to_exitcode(status)
    return code if code >= 0 else 128 - code
