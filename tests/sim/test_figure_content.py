"""What the figures show, computed by tested functions (sim/report/content.py), and that the
figures draw exactly that: the 90-degree line, wrapped bearing labels, the ellipse of the final
estimate, the NEES band on a linear axis, the note where the RMSE falls below its bound, the
band swatches in the curves' colours, the commands above the states, the fading trail."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgba

from uavtrack.sim.report import content
from uavtrack.sim.report.figures import (band_figure, los_angles_figure, speed_yaw_rate_figure,
                                         trajectories_figure)


def test_bearings_wrap_into_minus_180_to_180():
    got = content.wrap_deg(np.array([-190.0, -180.0, 180.0, 190.0, 540.0, 0.0, np.nan]))
    assert np.allclose(got[:-1], [170.0, 180.0, 180.0, -170.0, 180.0, 0.0]) and np.isnan(got[-1])


def test_the_optimal_geometry_is_90_degrees_for_two_uavs_and_even_spread_beyond():
    assert content.optimal_separations_deg(1) == ()
    assert content.optimal_separations_deg(2) == (90.0,)
    assert content.optimal_separations_deg(3) == (60.0, 120.0)
    for n in (2, 3, 4, 5):   # the condition the docstring states: sum of exp(2 i theta) = 0
        theta = np.deg2rad((0.0,) + content.optimal_separations_deg(n))
        assert abs(np.sum(np.exp(2j * theta))) < 1e-12


def test_the_ellipse_radii_are_the_chi_square_quantile_times_the_standard_deviations():
    cov = np.array([[9.0, 0.0], [0.0, 4.0]])
    a, b, angle = content.confidence_ellipse(cov, 0.95)
    r = math.sqrt(5.991464547107979)          # chi-square 2 dof, 95 %
    assert a == pytest.approx(3.0 * r) and b == pytest.approx(2.0 * r)
    assert math.isclose(abs(math.cos(angle)), 1.0, abs_tol=1e-12)
    rot = np.array([[math.cos(0.5), -math.sin(0.5)], [math.sin(0.5), math.cos(0.5)]])
    a2, b2, angle2 = content.confidence_ellipse(rot @ cov @ rot.T, 0.95)
    assert (a2, b2) == pytest.approx((a, b)) and math.tan(angle2) == pytest.approx(math.tan(0.5))
    pts = content.ellipse_points([100.0, -50.0], rot @ cov @ rot.T, 0.95, points=40) - [100.0, -50.0]
    inv = np.linalg.inv(rot @ cov @ rot.T)
    assert np.allclose(np.einsum("ki,ij,kj->k", pts, inv, pts), r * r)    # on the 95 % contour
    with pytest.raises(ValueError):
        content.confidence_ellipse(np.eye(3))
    with pytest.raises(ValueError):
        content.confidence_ellipse(np.eye(2), 1.0)


def test_the_end_window_holds_the_estimate_and_its_ellipse():
    cov = np.diag([25.0, 1.0])
    (x0, x1), (y0, y1) = content.end_window([0.0, 0.0], [30.0, 0.0], cov)
    ring = content.ellipse_points([30.0, 0.0], cov)
    assert x0 < ring[:, 0].min() and ring[:, 0].max() < x1 and y0 < ring[:, 1].min() and ring[:, 1].max() < y1
    assert (x1 - x0) == pytest.approx(y1 - y0)
    assert content.end_window([0, 0], [0, 0], np.diag([1e-8, 1e-8]))[0] == (-5.0, 5.0)   # the floor


def test_the_nees_axis_is_linear_from_zero_above_the_band():
    lo, hi = content.nees_axis_limits((2.4, 5.9), [np.array([3.0, 4.0, 100.0] + [4.0] * 997)])
    assert lo == 0.0 and 1.25 * 5.9 < hi < 10.0          # one spike of 100 does not set the axis
    assert content.nees_axis_limits(None, [np.array([1.0, 2.0])])[1] == pytest.approx(1.05 * np.percentile([1, 2], 99.5))


def test_the_note_where_the_rmse_falls_below_the_bound():
    bound = np.full(11, 10.0)
    rmse = np.concatenate([[99.0], np.full(5, 9.0), np.full(5, 11.0)])   # the prior sample is left out
    assert content.share_below_bound(rmse, bound) == 0.5
    assert content.share_below_bound(np.full(11, 11.0), bound) == 0.0
    assert content.below_bound_note(0.0, 10) is None
    note = content.below_bound_note(0.5, 10)
    assert "50 % of the steps" in note and "10 runs" in note and "22 %" in note


def test_the_trail_fades_from_old_to_new():
    a = content.trail_alphas(5, floor=0.2)
    assert a[0] == pytest.approx(0.2) and a[-1] == 1.0 and np.all(np.diff(a) > 0)
    assert content.trail_alphas(0).size == 0 and content.trail_alphas(1).tolist() == [1.0]


def _two_uav_geometry(k=50):
    t = np.linspace(0.0, 49.0, k)
    uav = np.zeros((k, 2, 2))
    uav[:, 0, 0] = -1000.0 - 10 * t
    uav[:, 1, 1] = -1000.0 - 10 * t
    target = np.zeros((k, 2))
    return t, uav, target


def test_the_los_figure_draws_the_reference_line_and_labels_bearings_wrapped():
    t, uav, target = _two_uav_geometry()
    fig = los_angles_figure(t, uav, target)
    top, bottom = fig.axes
    lines = [l for l in bottom.get_lines() if np.allclose(l.get_ydata(), 90.0) and l.get_linestyle() == "--"]
    assert len(lines) == 1 and "90 deg" in lines[0].get_label()
    fmt = top.yaxis.get_major_formatter()
    assert fmt(-190.0, 0) == "170" and fmt(-100.0, 0) == "-100"
    assert top.get_legend() is not None and bottom.get_legend() is not None


def test_the_trajectories_zoom_draws_the_ellipse_of_the_final_estimate():
    t, uav, target = _two_uav_geometry()
    estimate = target + [3.0, -2.0]
    cov = np.array([[16.0, 3.0], [3.0, 9.0]])
    fig = trajectories_figure(uav, target, estimate, estimate_cov=cov)
    zoom = fig.axes[-1]
    ring = [l for l in zoom.get_lines() if "ellipse" in l.get_label()]
    assert len(ring) == 1
    xy = np.column_stack(ring[0].get_data()) + target[-1]
    expected = content.ellipse_points(estimate[-1], cov, 0.95)
    assert np.allclose(xy, expected)
    # start and end markers: the same open markers on the map and in the legend
    main = fig.axes[0]
    handles = {h.get_label(): h for h in main.get_legend().legend_handles}
    starts = [l for l in main.get_lines() if l.get_marker() == "o" and l.get_label().startswith("_")]
    assert starts and all(l.get_markerfacecolor() == handles["start"].get_markerfacecolor() == "white" for l in starts)


def test_the_commands_are_drawn_above_the_states():
    k = 20
    t = np.arange(k + 1) * 0.5
    state = np.zeros((k + 1, 1, 5))
    state[:, 0, 3] = 100.0
    control = np.zeros((k, 1, 2))
    control[:, 0, 0] = 100.0
    fig = speed_yaw_rate_figure(t, state, control, np.array([[90.0, -0.35]]), np.array([[110.0, 0.35]]))
    ax = fig.axes[0]
    state_line = next(l for l in ax.get_lines() if l.get_label() == "UAV 1")
    cmd_line = next(l for l in ax.get_lines() if l.get_label() == "UAV 1 command")
    assert cmd_line.get_zorder() > state_line.get_zorder() and cmd_line.get_linewidth() < state_line.get_linewidth()


def test_band_legend_swatches_have_their_bands_colours():
    t = np.arange(10.0)
    curves = [{"label": "a", "center": t, "low": t - 1, "high": t + 1},
              {"label": "b", "center": 2 * t, "low": 2 * t - 1, "high": 2 * t + 1}]
    fig = band_figure(t, curves, ylabel="y", title="x", ylim=(0.0, 30.0), note="a remark")
    ax = fig.axes[0]
    legend = ax.get_legend()
    bands = [c for c in ax.collections]
    patches = [h for h in legend.legend_handles if h.__class__.__name__ == "Rectangle"]
    assert len(bands) == 2 and len(patches) >= 2
    for band, patch in zip(bands, patches):
        assert to_rgba(band.get_facecolor()[0])[:3] == pytest.approx(to_rgba(patch.get_facecolor())[:3])
    assert ax.get_ylim() == (0.0, 30.0) and legend.get_title().get_text() == "shaded: 5-95 % of runs"
    assert [x.get_text() for x in legend.get_texts()][-1] == "a remark"


def test_the_animation_keeps_one_fixed_legend_and_fades_the_trail(tmp_path):
    from uavtrack.sim.closed_loop.runner import simulate
    from uavtrack.sim.report.animation import TRAIL_FRAMES, _Frames, frame_indices
    from pathlib import Path

    result = simulate(Path(__file__).resolve().parents[2] / "examples" / "two_uavs.toml", "cruise", duration=20.0)
    frames = frame_indices(result.arrays["t"].shape[0], 30)
    drawing = _Frames(result, None, "x", frames)
    assert all(ax.get_legend() is None for ax in drawing.fig.axes) and drawing.fig.legends == [drawing.legend]
    drawing.draw(int(frames[-1]))
    colours = drawing.est_track.get_colors()
    assert len(colours) == TRAIL_FRAMES
    assert np.allclose(colours[:, 3], content.trail_alphas(TRAIL_FRAMES))
    drawing.draw(int(frames[2]))
    assert len(drawing.est_track.get_segments()) == 2       # a trail of the frames so far
    refs = [l for l in drawing.fig.axes[2].get_lines() if np.allclose(l.get_ydata(), 90.0)]
    assert len(refs) == 1


def test_the_documentation_animation_is_under_one_megabyte():
    gif = Path(__file__).resolve().parents[2] / "docs" / "img" / "two_uavs_rti_animation.gif"
    assert gif.is_file() and gif.stat().st_size < 1_000_000


def test_the_front_keeps_the_settings_no_other_beats_in_both():
    costs = np.array([1.0, 2.0, 3.0, 2.5, 0.5, 3.0])
    misses = np.array([1e-2, 1e-4, 1e-7, 1e-3, 1e-1, 1e-7])
    assert content.pareto_front(costs, misses).tolist() == [4, 0, 1, 2]   # 3 is beaten by 1, 5 equals 2
    assert content.missed_share(1.0000247) == 1e-7 and content.missed_share(0.99) == pytest.approx(0.01)
    assert content.missed_share(-38.7) == 1.0        # worse than holding course: all of the gain missed
