"""The error types: one base, UavtrackError, that catches every mistake the command line reports,
each subclass also the built-in that fits (ValueError, FileNotFoundError, ImportError)."""
from __future__ import annotations

import pickle
from pathlib import Path

import pytest

import uavtrack
from uavtrack.core.errors import UavtrackError
from uavtrack.core.optional import require
from uavtrack.sim.cli import main as cli

REPO = Path(__file__).resolve().parents[2]
TWO_UAVS = REPO / "examples" / "two_uavs.toml"


@pytest.mark.parametrize("name, builtin", [
    ("ConfigError", ValueError), ("ScenarioNotFoundError", FileNotFoundError),
    ("StorageError", ValueError), ("ResultsError", ValueError), ("ResultsNotFoundError", FileNotFoundError),
    ("CampaignError", ValueError), ("CampaignNotFoundError", FileNotFoundError),
    ("MissingDependency", ImportError), ("RunAborted", RuntimeError),
])
def test_every_exported_error_is_a_uavtrack_error_and_its_builtin(name, builtin):
    cls = getattr(uavtrack, name)
    assert issubclass(cls, uavtrack.UavtrackError) and issubclass(cls, builtin)
    err = cls("somewhere: something is wrong")
    assert str(err) == "somewhere: something is wrong"
    assert str(pickle.loads(pickle.dumps(err))) == str(err)     # Dask sends them between processes
    tblib = pytest.importorskip("tblib.pickling_support")       # as Dask's workers pickle them
    tblib.install(cls)
    again = pickle.loads(pickle.dumps(err))
    assert type(again) is cls and str(again) == str(err)


def test_a_missing_scenario_file_is_a_file_not_found_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="scenario file not found") as info:
        uavtrack.load_scenario(tmp_path / "nope.toml")
    assert isinstance(info.value, uavtrack.ConfigError)


def test_a_missing_results_directory_is_a_file_not_found_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such results directory") as info:
        uavtrack.RunResult.load(tmp_path / "nope")
    assert isinstance(info.value, uavtrack.ResultsError)


def test_a_missing_campaign_directory_is_a_file_not_found_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a campaign directory") as info:
        uavtrack.write_report(tmp_path / "nope")
    assert isinstance(info.value, uavtrack.CampaignError)


def test_a_missing_extra_is_an_import_error_naming_the_extra():
    with pytest.raises(ImportError, match=r"pip install 'uavtrack\[data\]'") as info:
        require("uavtrack_no_such_module", "data", "a feature")
    assert isinstance(info.value, UavtrackError) and not isinstance(info.value, ValueError)


@pytest.mark.parametrize("argv", [
    ["run", "no_such_example"],
    ["run", str(TWO_UAVS), "--controller", "no_such_controller"],
    ["run", str(TWO_UAVS), "--duration", "0"],
    ["plot", "/nonexistent/run"],
    ["rerun", "/nonexistent/run"],
    ["report", "/nonexistent/campaign"],
    ["export", "/nonexistent/run", "--format", "csv"],
])
def test_every_error_the_cli_reports_in_one_line_is_a_uavtrack_error(argv, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("uavtrack: error: ") and err.count("\n") == 1, err
    args = cli.build_parser().parse_args(argv)     # the same command outside main's handler
    with pytest.raises(uavtrack.UavtrackError):
        args.func(args)


def test_an_error_that_is_not_a_uavtrack_error_is_not_reported_as_a_user_mistake(monkeypatch):
    def broken(args):
        raise ValueError("a bug, not a user mistake")

    monkeypatch.setattr(cli, "_cmd_controllers", broken)
    with pytest.raises(ValueError, match="a bug"):
        cli.main(["controllers"])
