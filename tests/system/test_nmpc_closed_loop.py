"""The NMPC in the closed loop: geometry, entropy against cruise, and the command line."""
from __future__ import annotations

import numpy as np

from uavtrack.sim.cli.main import main
from uavtrack.sim.closed_loop.runner import build_controller
from uavtrack.estimation.geometry import los_angle
from uavtrack.sim.closed_loop.runner import run_closed_loop
from uavtrack.sim.config.scenario import load_scenario
from tests.conftest import EXAMPLES


def test_two_uavs_open_the_line_of_sight_angle_near_the_kinematic_limit_and_end_below_cruise():
    """One test for the two checks of one pair of 200 s runs (ipopt and cruise): a module fixture
    shared by two tests would be flown twice whenever the tests land on different workers."""
    sc = load_scenario(EXAMPLES / "two_uavs.toml")
    out = {}
    for name in ("ipopt", "cruise"):
        s = sc.replace(controller=name)
        out[name] = run_closed_loop(s, build_controller(s), duration=200.0, progress=False)
    r = out["ipopt"]
    tpos = r["target_state"][:, [0, 2]]
    los = np.degrees(los_angle(r["uav_state"][:, 0, :2], r["uav_state"][:, 1, :2], tpos))
    rng = np.mean(np.hypot(*(r["uav_state"][:, :, :2].mean(axis=1) - tpos).T))
    v_max = max(u.params.v0 + u.params.dv_max for u in sc.uavs)
    limit = np.degrees(2 * v_max / rng)                 # deg/s: both fly apart across the LOS at v_max
    rate = (los[-1] - los[0]) / 200.0
    assert 0.11 < limit < 0.12
    assert rate >= 0.8 * limit, (rate, limit)
    assert np.all(np.diff(los[20:]) > 0)                 # it keeps opening

    assert out["ipopt"]["entropy"][-1] < out["cruise"]["entropy"][-1]
    assert not np.any(out["ipopt"]["fallback"])
    lo, hi = sc.control_lower, sc.control_upper
    assert np.all(out["ipopt"]["control_cmd"] >= lo - 1e-9) and np.all(out["ipopt"]["control_cmd"] <= hi + 1e-9)


def test_cli_runs_the_nmpc(tmp_path, capsys):
    rc = main(["run", str(EXAMPLES / "two_uavs.toml"), "--controller", "ipopt", "--duration", "5",
               "--out", str(tmp_path / "run"), "--quiet"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "controller ipopt" in out and "solver failures      0" in out


def test_cli_refuses_an_unknown_controller_in_one_line(capsys):
    rc = main(["run", str(EXAMPLES / "two_uavs.toml"), "--controller", "ipot", "--duration", "5"])
    err = capsys.readouterr().err
    assert rc == 2 and "ipot" in err and "ipopt" in err and len(err.strip().splitlines()) == 1
