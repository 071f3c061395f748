"""A run in xarray, pandas, CSV and netCDF: named dimensions, units, the same numbers."""
from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from uavtrack.core.optional import MissingDependency
from uavtrack.estimation.metrics import position_error
from uavtrack.sim.cli.main import main as cli_main
from uavtrack.sim.closed_loop.runner import simulate
from uavtrack.sim.results.export import NETCDF_FILE, TIME_CSV, UAV_CSV, export_run
from uavtrack.sim.results.run_result import RESULTS_FILE, RunResult
from uavtrack.sim.results.schema import SCHEMA

REPO = Path(__file__).resolve().parents[2]
TWO_UAVS = REPO / "examples" / "two_uavs.toml"
K = 20   # 10 s at Ts = 0.5 s


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("interop") / "run"
    simulate(TWO_UAVS, "cruise", duration=10.0, seed=2).save(out)
    return out


@pytest.fixture(scope="module")
def result(run_dir):
    return RunResult.load(run_dir)


def test_to_xarray_names_every_dimension_and_keeps_units_and_meta(result):
    xr = pytest.importorskip("xarray")
    ds = result.to_xarray()
    assert isinstance(ds, xr.Dataset)
    assert dict(ds.sizes) == {"time": K + 1, "step": K, "uav": 2, "uav_state_label": 5, "target_state_label": 4,
                              "target_state_col_label": 4, "measurement_label": 2, "control_label": 2}
    assert ds["uav_state"].dims == ("time", "uav", "uav_state_label")
    assert ds["control"].dims == ("step", "uav", "control_label")
    assert ds["target_covariance"].dims == ("time", "target_state_label", "target_state_col_label")
    assert list(ds["uav_state_label"].values) == ["x", "y", "psi", "v", "omega"]
    assert list(ds["uav_state_label_units"].values) == ["m", "m", "rad", "m/s", "rad/s"]
    assert list(ds["uav"].values) == [1, 2]
    assert ds["time"].attrs["units"] == "s" and ds["entropy"].attrs["units"] == "nats"
    for spec in SCHEMA:
        if spec.name in ds:
            assert ds[spec.name].attrs["units"] == spec.units and ds[spec.name].attrs["description"] == spec.doc
    np.testing.assert_array_equal(ds["uav_state"].sel(uav=2, uav_state_label="v").values, result["uav_state"][:, 1, 3])
    np.testing.assert_array_equal(ds["step_time"].values, result["t"][:-1])
    assert json.loads(ds.attrs["meta"])["seed"] == 2 == ds.attrs["seed"]
    assert ds.attrs["controller"] == "cruise" and ds.attrs["git_commit"] == result.meta["environment"]["git_commit"]


def test_to_dataframe_gives_tidy_rows_per_time_and_per_uav(result):
    pytest.importorskip("pandas")
    df = result.to_dataframe()
    assert df.shape[0] == K + 1 and df.index.name == "k"
    np.testing.assert_array_equal(df["t_s"].to_numpy(), result["t"])
    np.testing.assert_array_equal(df["uav2_v_m_s"].to_numpy(), result["uav_state"][:, 1, 3])
    np.testing.assert_array_equal(df["entropy_nats"].to_numpy(), result["entropy"])
    # A per-step column holds step k on row k, and nothing after the last step.
    np.testing.assert_array_equal(df["uav1_u_omega_rad_s"].to_numpy()[:K], result["control"][:, 0, 1])
    assert np.isnan(df["uav1_u_omega_rad_s"].iloc[-1])
    assert df.attrs["meta"]["seed"] == 2
    per_uav = result.to_dataframe("uav")
    assert per_uav.shape[0] == (K + 1) * 2 and list(per_uav.index.names) == ["k", "uav"]
    np.testing.assert_array_equal(per_uav.xs(2, level="uav")["x_m"].to_numpy(), result["uav_state"][:, 1, 0])
    assert {"t_s", "x_m", "psi_rad", "range_m", "bearing_rad", "measurement_status", "u_v_m_s",
            "true_range_m"} <= set(per_uav.columns)
    with pytest.raises(ValueError, match="allowed: 'time', 'uav'"):
        result.to_dataframe("step")


def test_a_missing_data_extra_is_one_line_naming_it(result, monkeypatch):
    monkeypatch.setitem(sys.modules, "xarray", None)
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(MissingDependency, match=r"needs xarray, which is not installed; install it with "
                                                r"pip install 'uavtrack\[data\]'"):
        result.to_xarray()
    with pytest.raises(MissingDependency, match=r"needs pandas.*uavtrack\[data\]"):
        result.to_dataframe()


def test_export_writes_csv_with_the_run_numbers(run_dir, result, tmp_path, capsys):
    out = tmp_path / "csv"
    assert cli_main(["export", str(run_dir), "--format", "csv", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [TIME_CSV, UAV_CSV]
    with open(out / TIME_CSV, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == K + 1
    np.testing.assert_array_equal([float(r["position_error_m"]) for r in rows],
                                  position_error(result["target_state"], result["target_estimate"]))
    assert rows[-1]["uav1_u_v_m_s"] == ""
    with open(out / UAV_CSV, newline="") as fh:
        assert len(list(csv.DictReader(fh))) == (K + 1) * 2
    for p in out.iterdir():
        assert p.stat().st_mode & 0o777 == 0o644
    assert (out.stat().st_mode & 0o777) == 0o755


def test_export_writes_netcdf_readable_by_xarray(run_dir, result, tmp_path):
    xr = pytest.importorskip("xarray")
    out = tmp_path / "nc"
    paths = export_run(run_dir, "netcdf", out)
    assert paths == [out / NETCDF_FILE]
    with xr.open_dataset(out / NETCDF_FILE) as ds:
        np.testing.assert_array_equal(ds["uav_state"].values, result["uav_state"])
        np.testing.assert_array_equal(ds["solver_success"].values.astype(bool), result["solver_success"])
        assert list(ds["solver_status"].values.astype(str)) == list(result["solver_status"])
        assert ds["control"].attrs["units"] == "m/s, rad/s"
        assert json.loads(ds.attrs["meta"])["scenario_name"] == "two_uavs"


@pytest.mark.parametrize("damage", ["truncated", "no_meta"])
def test_export_of_a_damaged_run_is_one_line_and_writes_nothing(run_dir, tmp_path, capsys, damage):
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in run_dir.iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    if damage == "truncated":
        data = (broken / RESULTS_FILE).read_bytes()
        (broken / RESULTS_FILE).write_bytes(data[: len(data) // 3])
    else:
        (broken / "meta.json").unlink()
    before = sorted(p.name for p in broken.iterdir())
    out = tmp_path / "out"
    for fmt in ("csv", "netcdf"):
        assert cli_main(["export", str(broken), "--format", fmt, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("uavtrack: error:") and "\n" not in err and str(broken) in err
    assert sorted(p.name for p in broken.iterdir()) == before and not out.exists()


def test_export_with_an_unknown_format_names_the_allowed_ones(run_dir, tmp_path, capsys):
    assert cli_main(["export", str(run_dir), "--format", "xlsx", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "uavtrack: error: --format xlsx: unknown export format; allowed: csv, netcdf"
    assert not (tmp_path / "x").exists()


def test_a_planar_run_has_no_altitude_dimension_and_a_3d_run_has_its_altitude_columns(result, tmp_path):
    xr = pytest.importorskip("xarray")
    assert "altitude_label" not in result.to_xarray().sizes, "a planar run has no altitude components"
    out = tmp_path / "three_d"
    three_d = simulate(REPO / "examples" / "three_d_two_uavs.toml", "cruise", duration=2.0, seed=1)
    three_d.save(out)
    ds = RunResult.load(out).to_xarray()
    assert isinstance(ds, xr.Dataset)
    assert ds.sizes["altitude_label"] == 2 and list(ds["altitude_label_units"].values) == ["m", "m/s"]
    np.testing.assert_array_equal(ds["uav_altitude"].sel(uav=2, altitude_label="h").values,
                                  three_d["uav_altitude"][:, 1, 0])
    per_uav = three_d.to_dataframe(per="uav")
    for column in ("h_m", "h_dot_m_s", "elevation_rad", "cmd_u_h_m_s", "u_h_m_s"):
        assert column in per_uav.columns, column
    np.testing.assert_array_equal(per_uav.xs(1, level="uav")["h_m"].to_numpy(), three_d["uav_altitude"][:, 0, 0])
    assert np.isnan(per_uav.xs(1, level="uav")["u_h_m_s"].to_numpy()[-1]), "no climb after the last step"
    assert "uav2_h_m" in three_d.to_dataframe().columns
    files = export_run(out, "csv", tmp_path / "csv")
    header = files[1].read_text().splitlines()[0].split(",")
    assert "h_m" in header and "elevation_rad" in header
