"""Logging and progress: one ``uavtrack`` logger, -v / -q / --log-level on every command, a bad
level refused in one line, progress as a tqdm.auto bar in a notebook, no bare prints in the library."""
from __future__ import annotations

import argparse
import ast
import io
import logging
import sys
import types
from pathlib import Path

import pytest

from uavtrack.core import progress as progress_module
from uavtrack.core.progress import Progress
from uavtrack.sim.cli.logs import level_of, log_level_in, parse_level
from uavtrack.sim.cli.main import build_parser, main as cli_main
from uavtrack.sim.closed_loop.runner import simulate

REPO = Path(__file__).resolve().parents[2]
TWO_UAVS = REPO / "examples" / "two_uavs.toml"


@pytest.mark.parametrize("argv", [["--log-level", "nonsense"], ["run", "two_uavs", "--log-level=nonsense"],
                                  ["controllers", "--log-level", "loud"]])
def test_a_bad_log_level_is_one_line_and_exit_2(argv, capsys):
    assert cli_main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and captured.err.startswith("uavtrack: error: --log-level"), captured.err
    assert "debug, info, warning, error, critical" in captured.err


def test_every_command_takes_the_logging_options():
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, parser in sub.choices.items():
        options = {s for a in parser._actions for s in a.option_strings}
        assert {"-v", "--verbose", "-q", "--quiet", "--log-level"} <= options, name


def test_the_level_the_options_ask_for():
    assert level_of(0, False, None) == logging.WARNING
    assert level_of(1, False, None) == logging.INFO
    assert level_of(2, False, None) == logging.DEBUG
    assert level_of(0, True, None) == logging.ERROR
    assert level_of(2, True, "Warning") == logging.WARNING    # the named level wins
    assert parse_level(" CRITICAL ") == logging.CRITICAL
    assert log_level_in(["run", "--log-level", "info", "x"]) == "info"
    assert log_level_in(["run", "--", "--log-level=x"]) is None


def _run(tmp_path, *options, name="r"):
    return cli_main(["run", str(TWO_UAVS), "--controller", "cruise", "--duration", "2",
                     "--out", str(tmp_path / name), *options])


def test_the_log_level_changes_what_a_run_says_on_stderr(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(progress_module, "LINE_INTERVAL", 0.0)
    assert _run(tmp_path, name="default") == 0
    default = capsys.readouterr().err
    assert _run(tmp_path, "-v", name="verbose") == 0
    verbose = capsys.readouterr().err
    assert _run(tmp_path, "-vv", name="debug") == 0
    debug = capsys.readouterr().err
    assert _run(tmp_path, "-q", name="quiet") == 0
    quiet = capsys.readouterr().err
    info_line = "uavtrack: two_uavs: controller cruise, seed 0, 2 s"
    assert info_line not in default and info_line in verbose and info_line in debug
    assert "controller built" in debug and "controller built" not in verbose
    assert "steps" in default and quiet == ""                 # -q: no progress lines either
    assert logging.getLogger("uavtrack").level == logging.NOTSET and not logging.getLogger("uavtrack").handlers


class _FakeBar:
    made: list["_FakeBar"] = []

    def __init__(self, total=None, **kwargs):
        self.total, self.n, self.closed = total, 0, False
        _FakeBar.made.append(self)

    def update(self, n=1):
        self.n += n

    def close(self):
        self.closed = True


@pytest.fixture
def notebook(monkeypatch):
    """A Jupyter kernel as IPython reports one, and tqdm.auto's bar replaced by a recorder."""
    shell = types.SimpleNamespace(config={"IPKernelApp": {}})
    monkeypatch.setitem(sys.modules, "IPython", types.SimpleNamespace(get_ipython=lambda: shell))
    import tqdm.auto
    monkeypatch.setattr(tqdm.auto, "tqdm", _FakeBar)
    _FakeBar.made.clear()
    return _FakeBar.made


def test_a_notebook_gets_a_tqdm_auto_bar_though_stderr_is_no_terminal(notebook):
    stream = io.StringIO()
    assert progress_module.in_notebook()
    with Progress(10, "x", stream=stream) as p:
        p.update(10)
    assert len(notebook) == 1 and notebook[0].n == 10 and notebook[0].closed and stream.getvalue() == ""


def test_simulate_with_progress_true_updates_the_bar_once_per_step(notebook):
    result = simulate(TWO_UAVS, "cruise", duration=3.0, progress=True)
    assert len(notebook) == 1 and notebook[0].total == result.steps == notebook[0].n


def test_outside_a_notebook_no_bar_is_made(monkeypatch):
    monkeypatch.setitem(sys.modules, "IPython", types.SimpleNamespace(get_ipython=lambda: None))
    assert not progress_module.in_notebook()
    stream = io.StringIO()
    with Progress(3, "x", stream=stream, interval=0.0) as p:
        for _ in range(3):
            p.update()
    assert stream.getvalue().splitlines() == ["x: 1/3 steps (33 %), 0 s, about 0 s left",
                                              "x: 2/3 steps (67 %), 0 s, about 0 s left", "x: 3/3 steps in 0 s"]


def test_a_progress_line_without_its_time_when_the_caller_reports_the_duration():
    stream = io.StringIO()
    with Progress(2, "c", unit="run", stream=stream, interval=0.0, time_on_close=False) as p:
        p.update(1)
        p.update(1)
    assert stream.getvalue().splitlines()[-1] == "c: 2/2 runs done"


def _prints_outside_commands(path: Path) -> list[int]:
    """Lines of print() calls in ``path`` that are not inside a function named main."""
    tree = ast.parse(path.read_text())
    allowed: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef) and node.name == "main":
            allowed |= {id(n) for n in ast.walk(node)}
    return [n.lineno for n in ast.walk(tree)
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "print"
            and id(n) not in allowed]


def test_the_library_prints_only_in_its_commands():
    """print() only in the command line (sim/cli) and in the main() of a module run as a script;
    everything else logs through the uavtrack logger or writes the stream it was given."""
    found = {}
    for folder in ("core", "estimation", "ocp", "sim"):
        for path in (REPO / folder).rglob("*.py"):
            if "cli" in path.relative_to(REPO).parts:
                continue
            lines = _prints_outside_commands(path)
            if lines:
                found[str(path.relative_to(REPO))] = lines
    assert not found, found
