"""What a user of the command line reaches for: --version, help texts, --json, bundled examples,
progress off a terminal, figure formats and resolution, animations, and backends left alone."""
from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path

import matplotlib
import numpy as np
import pytest

from uavtrack.core.progress import Progress, plural
from uavtrack.sim.cli.main import build_parser, main as cli_main
from uavtrack.sim.closed_loop.runner import simulate
from uavtrack.sim.config.examples import example_scenarios, examples_dir, resolve_scenario
from uavtrack.sim.results.provenance import toolkit_version

REPO = Path(__file__).resolve().parents[2]
TWO_UAVS = REPO / "examples" / "two_uavs.toml"


@pytest.fixture(scope="module")
def run20(tmp_path_factory):
    """A 20 s run (41 samples)."""
    out = tmp_path_factory.mktemp("polish") / "run"
    simulate(TWO_UAVS, "cruise", duration=20.0).save(out)
    return out


def _one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert "\n" not in err and err.startswith("uavtrack: error: ") and "Traceback" not in err, err
    return err[len("uavtrack: error: "):]


def test_version_prints_the_toolkit_version_and_commit(capsys):
    with pytest.raises(SystemExit) as stop:
        cli_main(["--version"])
    assert stop.value.code == 0
    out = capsys.readouterr().out.strip()
    v = toolkit_version()
    assert out.startswith(f"uavtrack {v['version']} (commit {v['git_commit']}")
    import uavtrack
    assert uavtrack.__version__ == v["version"]


def test_version_from_the_program_loads_no_numerical_library():
    """``uavtrack --version`` answers before the supervisor forks and before numpy, scipy or casadi load."""
    import subprocess

    code = ("import sys; from uavtrack.sim.cli.entry import run; status = run(['--version']); "
            "print(status, sorted(m for m in ('numpy', 'scipy', 'casadi') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith("uavtrack ") and lines[-1] == "0 []", out.stdout + out.stderr


def test_every_command_has_a_description_in_its_help():
    parser = build_parser()
    assert parser.description
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = [name for name, p in sub.choices.items() if not (p.description and len(p.description) > 30)]
    assert not missing, f"commands without a description: {missing}"
    helps = {a.dest: a.help for a in sub._choices_actions}
    assert all(helps.get(name) for name in sub.choices), helps


def test_run_json_prints_one_json_object_and_nothing_else(tmp_path, capsys):
    assert cli_main(["run", str(TWO_UAVS), "--controller", "cruise", "--duration", "3", "--json",
                     "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    obj = json.loads(out)   # the whole of stdout is one JSON document
    assert isinstance(obj, dict) and out.count("\n") == 1
    assert obj["controller"] == "cruise" and obj["steps"] == 6 and obj["results_dir"] == str(tmp_path / "r")
    assert set(obj["position_error_m"]) == {"final", "mean", "rmse", "max"}


def test_run_finds_a_bundled_example_by_name(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)   # no examples/ here
    assert cli_main(["run", "two_uavs", "--controller", "cruise", "--duration", "1", "--quiet"]) == 0
    assert (tmp_path / "runs" / "two_uavs-cruise-seed0" / "results.npz").is_file()
    assert {"two_uavs", "three_uavs", "four_uavs", "five_uavs"} <= set(example_scenarios())
    assert resolve_scenario("two_uavs.toml") == examples_dir() / "two_uavs.toml"
    assert cli_main(["run", "seven_uavs", "--quiet"]) == 2
    err = _one_error_line(capsys)
    assert err.startswith("seven_uavs: no such scenario file") and "two_uavs" in err


def test_counts_are_in_the_singular_for_one():
    assert plural(1, "worker") == "1 worker" and plural(2, "worker") == "2 workers"
    assert plural(0, "run") == "0 runs"
    for module in ("mc", "report"):
        text = (REPO / "sim" / "cli" / f"{module}.py").read_text()
        assert "(s)" not in text.replace("_summary(s)", "") and "workers)" not in text, module


def test_progress_off_a_terminal_is_a_line_every_few_seconds():
    stream = io.StringIO()
    with Progress(100, "two_uavs/ipopt", stream=stream, interval=0.0) as p:
        for _ in range(100):
            p.update()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 100   # 99 progress lines (interval 0) and the closing line
    assert lines[0].startswith("two_uavs/ipopt: 1/100 steps (1 %)") and "left" in lines[0]
    assert lines[-1].startswith("two_uavs/ipopt: 100/100 steps in ")
    quiet = io.StringIO()
    with Progress(100, "x", stream=quiet) as p:   # the default interval: nothing for a quick job
        p.update(100)
    assert quiet.getvalue() == ""


def test_a_run_shows_progress_on_stderr_when_not_on_a_terminal(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("uavtrack.core.progress.LINE_INTERVAL", 0.0)
    assert cli_main(["run", str(TWO_UAVS), "--controller", "cruise", "--duration", "5", "--json",
                     "--out", str(tmp_path / "r")]) == 0
    captured = capsys.readouterr()
    json.loads(captured.out)
    assert "two_uavs/cruise: 1/10 steps" in captured.err and "10/10 steps in" in captured.err


@pytest.mark.parametrize("argv", [["plot", "{run}", "--dpi", "0"], ["plot", "{run}", "--dpi", "72.5"],
                                  ["plot", "{run}", "--format", "png,jpg"], ["animate", "{run}", "--dpi", "0"],
                                  ["animate", "{run}", "--format", "avi"], ["animate", "{run}", "--fps", "0"]])
def test_bad_figure_options_are_one_line_naming_the_allowed_values_and_write_nothing(run20, argv, capsys):
    before = sorted(p.name for p in run20.iterdir())
    assert cli_main([a.format(run=run20) for a in argv]) == 2
    err = _one_error_line(capsys)
    if "--dpi" in argv:
        assert "from 30 to 1200" in err
    elif argv[0] == "plot":
        assert "jpg" in err and "allowed: png, pdf, svg" in err
    elif "--format" in argv:
        assert "allowed: gif, mp4" in err
    else:
        assert "from 1 to 60" in err
    assert sorted(p.name for p in run20.iterdir()) == before


@pytest.mark.slow   # 12 figures; the default run writes PNGs (tests/sim/test_plots.py) and SVGs (the report below)
def test_plot_writes_png_pdf_and_svg_at_the_asked_resolution(run20, tmp_path):
    from matplotlib.image import imread
    out = tmp_path / "figs"
    assert cli_main(["plot", str(run20), "--out", str(out), "--format", "png,pdf,svg", "--dpi", "60"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(f"{n}.{f}" for n in ("trajectories", "los_angles", "speed_yaw_rate", "error_entropy")
                           for f in ("png", "pdf", "svg"))
    assert (out / "los_angles.pdf").read_bytes()[:5] == b"%PDF-"
    assert b"<svg" in (out / "los_angles.svg").read_bytes()[:1000]
    # the PNG is the figure's size in inches times the asked dpi
    from uavtrack.sim.report.figures import figure
    from uavtrack.sim.results.run_result import RunResult
    width_in, height_in = figure(RunResult.load(run20), "los_angles").get_size_inches()
    small = imread(out / "los_angles.png")
    assert small.shape[:2] == (round(height_in * 60), round(width_in * 60))


def test_a_short_run_zooms_on_the_uavs_and_the_target(run20):
    from uavtrack.sim.report.figures import figure
    from uavtrack.sim.results.run_result import RunResult
    fig = figure(RunResult.load(run20), "trajectories")
    titles = [ax.get_title() for ax in fig.axes]
    assert len(fig.axes) == 3 and titles[1].startswith("UAVs (zoom)") and titles[2] == "The target at the end (zoom)"
    uav_panel = fig.axes[1]
    span = np.ptp(np.asarray(uav_panel.get_xlim()))
    assert span < 10_000.0, "the UAV panel shows the UAVs' few km, not the 113 km to the target"


def test_animate_writes_a_gif_with_one_frame_per_sample_of_a_20_s_run(run20, tmp_path, capsys):
    from PIL import Image
    out = tmp_path / "anim.gif"
    assert cli_main(["animate", str(run20), "--out", str(out), "--dpi", "40"]) == 0
    assert capsys.readouterr().out.strip() == f"animation {out}"
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 41
        assert im.size == (440, 220)
    assert out.stat().st_mode & 0o777 == 0o644
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "no temporary file left"
    assert cli_main(["animate", str(run20), "--out", str(tmp_path / "few"), "--dpi", "30", "--max-frames", "5"]) == 0
    with Image.open(tmp_path / "few" / "animation.gif") as im:
        assert im.n_frames == 5


def test_animate_mp4_without_ffmpeg_is_one_line_and_writes_nothing(run20, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("shutil.which", lambda name, *a, **k: None)
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    assert cli_main(["animate", str(run20), "--format", "mp4", "--out", str(tmp_path / "a")]) == 2
    err = _one_error_line(capsys)
    assert err.startswith("--format mp4 needs ffmpeg") and "uavtrack[video]" in err and "--format gif" in err
    assert not (tmp_path / "a").exists()


def test_animate_writes_mp4_where_ffmpeg_exists(run20, tmp_path):
    from uavtrack.sim.report.animation import _ffmpeg_path
    if _ffmpeg_path() is None:
        pytest.skip("no ffmpeg on this machine (install ffmpeg or uavtrack[video])")
    assert cli_main(["animate", str(run20), "--format", "mp4", "--dpi", "40", "--max-frames", "6",
                     "--out", str(tmp_path / "a.mp4")]) == 0
    assert (tmp_path / "a.mp4").read_bytes()[4:8] == b"ftyp"


def test_figures_reports_and_animations_leave_the_matplotlib_backend_and_settings_alone(run20, tmp_path):
    from distributed import Client

    from uavtrack.sim.campaign.execute import run_campaign
    from uavtrack.sim.campaign.plan import plan_campaign
    from uavtrack.sim.config.scenario import load_scenario
    from uavtrack.sim.report.campaign_report import write_report
    from uavtrack.sim.report.figures import plot_run

    scenario = load_scenario(TWO_UAVS)
    plan = plan_campaign(scenario, 3, ["cruise"], 5.0)
    with Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None,
                set_as_default=False) as client:
        run_campaign(plan, tmp_path / "mc", client=client, progress=False)
    original = matplotlib.get_backend()
    rc_before = dict(matplotlib.rcParams)
    try:
        matplotlib.use("svg")
        _, written = write_report(tmp_path / "mc", formats="png,svg")
        plot_run(run20, tmp_path / "figs")
        from uavtrack.sim.report.animation import animate_run
        animate_run(run20, tmp_path / "a.gif", dpi=30, max_frames=3)
        assert matplotlib.get_backend() == "svg"
        # (matplotlib.use itself sets backend and backend_fallback)
        rc_after = {k: v for k, v in matplotlib.rcParams.items() if not k.startswith("backend")}
        assert rc_after == {k: v for k, v in rc_before.items() if not k.startswith("backend")}
    finally:
        matplotlib.use(original)
    names = {p.name for p in written}
    assert {"position_rmse.png", "position_rmse.svg", "entropy.svg", "runs.csv"} <= names
    source = (REPO / "sim" / "report" / "campaign_report.py").read_text()
    assert "matplotlib.use" not in source
