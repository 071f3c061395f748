"""What C and C++ code inside CasADi prints: silencing it, flushing it, and reading its errors.

IPOPT, fatrop, qpOASES and CasADi itself write to the process's file descriptors 1 and 2, past
Python's ``sys.stdout``. The backends send that text to a scratch file unless asked to be verbose.
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from typing import Any


@contextlib.contextmanager
def silenced(active: bool, sink=None):
    """Send what C/C++ code writes to stdout/stderr (IPOPT, fatrop, CasADi warnings) to a
    scratch file (``sink``, or a new temporary file) while ``active``."""
    if not active:
        yield
        return
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, ValueError):
            pass
    own = sink is None
    if own:
        sink = tempfile.TemporaryFile(mode="w+b")
    saved = [os.dup(1), os.dup(2)]
    try:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        yield
    finally:
        flush_c_stdio()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        if own:
            sink.close()
        else:
            sink.seek(0)
            sink.truncate()


def flush_c_stdio() -> None:
    """Flush the C library's stdout/stderr buffers (text printed by C code, e.g. qpOASES's banner,
    would otherwise reach the terminal after the redirection ends)."""
    global _libc
    if _libc is None:
        import ctypes
        try:
            _libc = ctypes.CDLL(None)
        except OSError:
            _libc = False
    if _libc:
        _libc.fflush(None)


_libc: Any = None


def first_line(err: Exception) -> str:
    """The informative line of a CasADi error message."""
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    for key in ("Unknown option", "No such", "not supported", "Invalid", "NaN"):
        for ln in lines:
            if key in ln:
                return ln[ln.find(key):] if key != "NaN" else ln
    return lines[-1] if lines else type(err).__name__
