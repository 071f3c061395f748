"""Tab completion of option values: controller names, example names, backend lists, formats;
and the controllers table fitted to its longest name."""
from __future__ import annotations

import argparse

import pytest

from uavtrack.ocp.backends import available_backends
from uavtrack.sim.cli import completion
from uavtrack.sim.cli.main import build_parser, main as cli_main
from uavtrack.sim.config.examples import example_scenarios
from uavtrack.sim.planners.registry import known_controllers


def _action(parser, command, dest):
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return next(a for a in sub.choices[command]._actions if a.dest == dest)


def test_every_completer_lands_on_an_existing_argument():
    parser = build_parser()
    completion.attach(parser)
    for (command, dest), completer in completion.COMPLETERS.items():
        assert _action(parser, command, dest).completer is completer


def test_controller_names_complete_from_the_registry():
    assert completion.controller_names("") == sorted(known_controllers())
    assert completion.controller_names("f") == ["fatrop"]
    assert {"rti", "deadline"} <= set(completion.controller_names(""))
    assert completion.controller_names("zz") == []


def test_scenario_names_complete_bundled_examples_and_toml_files(tmp_path, monkeypatch):
    (tmp_path / "mine.toml").write_text("")
    (tmp_path / "notes.txt").write_text("")
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path)
    names = completion.scenarios("")
    assert set(example_scenarios()) <= set(names)
    assert "mine.toml" in names and "sub/" in names and "notes.txt" not in names
    assert completion.scenarios("two") == ["two_uavs"]
    (tmp_path / "sub" / "deep.toml").write_text("")
    assert completion.scenarios("sub/") == ["sub/deep.toml"]


def test_a_comma_list_completes_its_last_item_and_skips_the_ones_given():
    complete = completion.comma_list(available_backends)
    assert complete("") == sorted(available_backends())
    assert complete("ipopt,f") == ["ipopt,fatrop"]
    assert "ipopt,ipopt" not in complete("ipopt,")
    assert completion.choices("csv", "netcdf")("n") == ["netcdf"]


def test_the_controllers_table_is_as_wide_as_its_longest_name(capsys, monkeypatch):
    from uavtrack.sim.planners import registry
    monkeypatch.setattr(registry, "controller_descriptions",
                        lambda: {"a": "first", "a_rather_long_plugin_name": "second"})
    assert cli_main(["controllers"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == ["a                          first", "a_rather_long_plugin_name  second"]


def test_the_bench_tables_are_as_wide_as_their_longest_setting(capsys):
    from uavtrack.sim.cli.bench import _print_tables, setting_width
    row = {"step_median_ms": 1.0, "step_p95_ms": 2.0, "step_cpu_median_ms": 0.5, "cpu_per_step_ms": 0.7,
           "iterations_median": 1, "failures": 0, "objective_median": -1.0, "run_wall_s": 0.1}
    result = {"median_over_repeats": {"rti/2": row, "ipopt:iterations=3:codegen=true/2": row}}
    assert setting_width(result) == len("ipopt:iterations=3:codegen=true")
    assert setting_width({"median_over_repeats": {"rti/2": row}}) == len("setting")
    _print_tables(result)
    lines = capsys.readouterr().out.splitlines()
    starts = {line.index(" 2 ") for line in lines[1:]}
    assert len(starts) == 1 and lines[0].index("UAVs") < min(starts) + 3
