"""Figures: a saved run is drawn to valid PNGs; the angle helpers compute the right geometry."""
from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib.image import imread

from uavtrack.sim.cli.main import main
from uavtrack.estimation.geometry import line_of_sight_bearings
from uavtrack.sim.report.figures import (FIGURE_NAMES, continuous_bearings_deg, error_entropy_figure,
                                         los_angles_figure, plot_run, speed_yaw_rate_figure, trajectories_figure)
from uavtrack.sim.results.run_result import META_FILE, ResultsError
from uavtrack.sim.closed_loop.runner import run_closed_loop
from uavtrack.sim.config.scenario import Scenario
from tests.scenario_data import ScriptedController, close_range_raw

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    sc = Scenario.from_dict(close_range_raw(3, duration=30.0))
    turning = ScriptedController(lambda k, n: np.column_stack([np.full(n, 130.0), np.linspace(-1, 1, n)]))
    out = tmp_path_factory.mktemp("plots") / "run"
    run_closed_loop(sc, turning, seed=1, progress=False).save(out)
    return out


def _assert_valid_png(path):
    assert path.is_file() and path.read_bytes()[:8] == PNG_SIGNATURE, path
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert np.ptp(img[..., :3]) > 0.5, "the image is not blank"


def test_plot_run_writes_the_four_figures_as_valid_pngs(run_dir):
    paths = plot_run(run_dir)
    assert [p.name for p in paths] == [f"{n}.png" for n in FIGURE_NAMES]
    for p in paths:
        assert p.parent == run_dir
        _assert_valid_png(p)
        assert p.stat().st_mode & 0o044 == 0o044, "figures are readable by others"
    assert not [p for p in run_dir.iterdir() if p.name.startswith(".")], "no temporary files left"


def test_plot_command_writes_into_out_dir(run_dir, tmp_path, capsys):
    out = tmp_path / "figs" / "nested"
    assert main(["plot", str(run_dir), "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed == [f"figure {out / (n + '.png')}" for n in FIGURE_NAMES]
    for n in FIGURE_NAMES:
        _assert_valid_png(out / f"{n}.png")


def test_plot_refuses_a_run_without_a_scenario(run_dir, tmp_path):
    broken = tmp_path / "run"
    broken.mkdir()
    for f in run_dir.iterdir():
        if f.suffix in (".npz", ".json"):
            (broken / f.name).write_bytes(f.read_bytes())
    meta = json.loads((broken / META_FILE).read_text())
    meta["scenario"]["Ts"] = -1.0
    (broken / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(ResultsError, match="stored scenario is not valid: Ts = -1.0"):
        plot_run(broken)
    del meta["scenario"]
    (broken / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(ResultsError, match="no 'scenario'"):
        plot_run(broken)
    assert not list(broken.glob("*.png"))


def test_continuous_bearings_do_not_jump_at_180_degrees():
    # A UAV circling the target twice: wrapped bearings jump by 360 deg twice.
    phi = np.linspace(0.0, 4.0 * np.pi, 400)
    uav = np.stack([np.cos(phi), np.sin(phi)], axis=-1)[:, None, :] * 1000.0
    wrapped = line_of_sight_bearings(uav, np.zeros((400, 2)))
    assert np.max(np.abs(np.diff(wrapped[:, 0]))) > np.pi
    cont = continuous_bearings_deg(wrapped)
    assert np.max(np.abs(np.diff(cont[:, 0]))) < 2.0
    np.testing.assert_allclose(cont[:, 0], np.rad2deg(phi), atol=1e-9)


def test_figure_helpers_take_plain_arrays_for_any_fleet_size():
    rng = np.random.default_rng(0)
    for n in (1, 5):
        K = 40
        t = np.arange(K + 1) * 0.5
        x = np.zeros((K + 1, n, 5))
        x[..., :2] = np.cumsum(rng.normal(0, 50, (K + 1, n, 2)), axis=0)
        x[..., 3] = 100.0
        u = np.tile([105.0, 0.1], (K, n, 1))
        lo, hi = np.tile([90.0, -0.35], (n, 1)), np.tile([110.0, 0.35], (n, 1))
        target = np.cumsum(rng.normal(0, 5, (K + 1, 2)), axis=0) + 5000.0
        figs = [trajectories_figure(x[..., :2], target, target + 3.0),
                los_angles_figure(t, x[..., :2], target),
                speed_yaw_rate_figure(t, x, u, lo, hi, control_cmd=u * 2.0)]
        assert len(figs[1].axes) == (1 if n == 1 else 2)
        labels = [tx.get_text() for tx in figs[0].axes[0].get_legend().get_texts()]
        assert labels[:n] == [f"UAV {i + 1}" for i in range(n)]
        # Every command was doubled, so clipping is reported in both panels.
        assert all("clipped" in ax.get_title() for ax in figs[2].axes)
        assert figs[2].axes[0].get_ylabel() == "speed v (m/s)"


def test_error_entropy_figure_overlays_labelled_curves():
    t = np.arange(50) * 0.5
    fig = error_entropy_figure(t, {"IE-NMPC": np.full(50, 6.5), "LVFG": np.full(50, 16.6)},
                               {"IE-NMPC": np.linspace(9, 8, 50), "LVFG": np.linspace(9, 8.5, 50)},
                               error_label="position RMSE (m)")
    ax_e, ax_h = fig.axes
    assert [tx.get_text() for tx in fig.legends[0].get_texts()] == ["IE-NMPC", "LVFG"]
    assert ax_e.get_ylabel() == "position RMSE (m)" and ax_h.get_ylabel() == "entropy (nats)"
    assert ax_h.get_xlabel() == "time (s)"
    np.testing.assert_array_equal(ax_e.lines[1].get_ydata(), np.full(50, 16.6))
