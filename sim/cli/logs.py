"""The command line's logging options: ``-v``, ``-q`` and ``--log-level`` on every command.

The toolkit logs through one logger tree, ``uavtrack`` (``uavtrack.codegen``, ``uavtrack.nmpc``,
...). A script or notebook configures it as any other logger::

    import logging
    logging.getLogger("uavtrack").setLevel(logging.INFO)

The command line gives it one handler on stderr. The default level is ``warning``; ``-v`` lowers
it to ``info`` (``-vv`` to ``debug``), ``-q`` raises it to ``error`` and turns progress off, and
``--log-level LEVEL`` sets it by name.
"""
from __future__ import annotations

import argparse
import contextlib
import logging
import sys
from typing import IO, Iterator, Sequence

from ...core.errors import UavtrackError

LOGGER_NAME = "uavtrack"
LEVELS: dict[str, int] = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
                          "error": logging.ERROR, "critical": logging.CRITICAL}
"""The names ``--log-level`` accepts (in any case), and their levels."""
DEFAULT_LEVEL = logging.WARNING


class LogLevelError(UavtrackError, ValueError):
    """``--log-level`` names no level; ``str(err)`` is one line naming the allowed ones."""


def parse_level(text: str) -> int:
    """The level ``text`` names (``"info"``, ``"DEBUG"``); LogLevelError naming the allowed names."""
    level = LEVELS.get(text.strip().lower())
    if level is None:
        raise LogLevelError(f"--log-level {text!r}: must be one of {', '.join(LEVELS)}")
    return level


def level_of(verbose: int, quiet: bool, log_level: str | None) -> int:
    """The level the options ask for: ``--log-level`` if given, else ``-q`` (error), else
    warning lowered one step per ``-v`` (info, then debug)."""
    if log_level is not None:
        return parse_level(log_level)
    if quiet:
        return logging.ERROR
    return {0: logging.WARNING, 1: logging.INFO}.get(verbose, logging.DEBUG)


def log_level_in(argv: Sequence[str]) -> str | None:
    """The value of the last ``--log-level`` in ``argv`` (``--log-level X`` or ``--log-level=X``),
    found before argparse runs so that a bad one is reported in one line even without a command."""
    found = None
    for i, arg in enumerate(argv):
        if arg == "--":
            break
        if arg == "--log-level" and i + 1 < len(argv):
            found = argv[i + 1]
        elif arg.startswith("--log-level="):
            found = arg.split("=", 1)[1]
    return found


def add_logging_options(parser: argparse.ArgumentParser, *, top: bool = False) -> None:
    """``-v``, ``-q`` and ``--log-level`` on ``parser``. On a sub-command's parser the options have
    no default, so that ``uavtrack -v run ...`` and ``uavtrack run ... -v`` mean the same."""
    group = parser.add_argument_group("logging")
    group.add_argument("-v", "--verbose", action="count", help="more messages on stderr: -v info, -vv debug",
                       default=0 if top else argparse.SUPPRESS)
    group.add_argument("-q", "--quiet", action="store_true", help="no progress, and only errors on stderr",
                       default=False if top else argparse.SUPPRESS)
    group.add_argument("--log-level", metavar="LEVEL", help=f"log level by name: {', '.join(LEVELS)}",
                       default=None if top else argparse.SUPPRESS)


class _Prefixed(logging.Formatter):
    """``uavtrack: message`` (the messages that already say ``uavtrack:`` keep one prefix)."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        return text if text.startswith("uavtrack:") else f"uavtrack: {text}"


@contextlib.contextmanager
def logging_to(level: int, stream: IO[str] | None = None) -> Iterator[logging.Logger]:
    """For the length of a command: the ``uavtrack`` logger at ``level`` with one handler on
    ``stream`` (default: stderr as it is when the command starts). Its level and handlers are put
    back afterwards, so that a script calling :func:`uavtrack.sim.cli.main.main` twice, or a test,
    sees no leftover state. Records still propagate to the root logger's handlers.
    """
    logger = logging.getLogger(LOGGER_NAME)
    before = logger.level
    handler = logging.StreamHandler(stream if stream is not None else sys.stderr)
    handler.setFormatter(_Prefixed("%(message)s"))
    logger.addHandler(handler)
    logger.setLevel(level)
    try:
        yield logger
    finally:
        logger.removeHandler(handler)
        logger.setLevel(before)
