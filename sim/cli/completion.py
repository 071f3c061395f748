"""Tab completion of option values (with ``pip install 'uavtrack[completion]'``, see docs/cli.md).

argcomplete calls an action's ``completer(prefix=..., ...)`` for the word being typed. These
completers offer the registered controller names after ``--controller``, the bundled example
names (and ``*.toml`` files) for ``SCENARIO``, backend names inside ``--backends a,b,...``, and
the allowed formats. They import the registries only when asked, so that ``--help`` stays quick.
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Callable, Iterable

Completer = Callable[..., list[str]]


def _matching(prefix: str, names: Iterable[str]) -> list[str]:
    return sorted(n for n in set(names) if n.startswith(prefix))


def controller_names(prefix: str = "", **_: Any) -> list[str]:
    """Registered controller names (plug-ins included) that start with ``prefix``."""
    from ..planners.registry import known_controllers
    return _matching(prefix, known_controllers())


def backend_names() -> list[str]:
    """Registered NMPC backend names."""
    from ...ocp.backends import available_backends
    return available_backends()


def scenarios(prefix: str = "", **_: Any) -> list[str]:
    """Bundled example names and ``*.toml`` files (and folders, to walk into) starting with ``prefix``."""
    from ..config.examples import example_scenarios
    found = list(example_scenarios())
    folder, _sep, stem = prefix.rpartition("/")
    base = Path(folder + "/" if _sep else ".")
    if base.is_dir():
        for entry in base.iterdir():
            if entry.name.startswith(stem) and not entry.name.startswith("."):
                text = (folder + "/" if _sep else "") + entry.name
                if entry.is_dir():
                    found.append(text + "/")
                elif entry.suffix == ".toml":
                    found.append(text)
    return _matching(prefix, found)


def comma_list(names: Callable[[], Iterable[str]]) -> Completer:
    """A completer of comma-separated values: completes the part after the last comma."""
    def complete(prefix: str = "", **_: Any) -> list[str]:
        head, _sep, last = prefix.rpartition(",")
        done = set(head.split(",")) if head else set()
        lead = head + "," if _sep else ""
        return [lead + n for n in _matching(last, names()) if n not in done]
    return complete


def choices(*values: str) -> Completer:
    """A completer of one of ``values``."""
    def complete(prefix: str = "", **_: Any) -> list[str]:
        return _matching(prefix, values)
    return complete


def _sub_parsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


COMPLETERS: dict[tuple[str, str], Completer] = {
    ("run", "scenario"): scenarios, ("run", "controller"): controller_names,
    ("run", "format"): comma_list(lambda: ("png", "pdf", "svg")),
    ("mc", "scenario"): scenarios, ("mc", "controllers"): controller_names,
    ("plot", "format"): comma_list(lambda: ("png", "pdf", "svg")),
    ("report", "format"): comma_list(lambda: ("png", "pdf", "svg")),
    ("animate", "format"): choices("gif", "mp4"),
    ("export", "format"): choices("csv", "netcdf"),
    ("bench", "backends"): comma_list(backend_names),
    ("bench", "uavs"): comma_list(lambda: ("2", "3", "4", "5", "10", "20")),
    ("export-controller", "scenario"): scenarios,
}
"""(command, argument dest) -> its completer."""


def attach(parser: argparse.ArgumentParser) -> None:
    """Set the completers of :data:`COMPLETERS` on the parser's sub-commands (KeyError if one
    names an argument that no longer exists, so that a renamed option cannot lose its completion)."""
    commands = _sub_parsers(parser)
    for (command, dest), completer in COMPLETERS.items():
        action = next((a for a in commands[command]._actions if a.dest == dest), None)
        if action is None:
            raise KeyError(f"uavtrack {command} has no argument {dest!r} to complete")
        action.completer = completer  # type: ignore[attr-defined]
