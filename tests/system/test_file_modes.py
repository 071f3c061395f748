"""Every file the toolkit writes is 0644 and every directory it makes 0755, whatever the umask.

A run with its figures, an export in both formats, an animation, a campaign on a local Dask
cluster and its report are written under a umask of 077 (which would make everything private);
then every file and directory below the output is checked.
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from uavtrack.sim.cli.main import main as cli_main

REPO = Path(__file__).resolve().parents[2]
TWO_UAVS = str(REPO / "examples" / "two_uavs.toml")


@pytest.fixture
def private_umask():
    old = os.umask(0o077)
    try:
        yield
    finally:
        os.umask(old)


def _modes(top: Path) -> list[str]:
    wrong = []
    for path in [top, *sorted(top.rglob("*"))]:
        mode = stat.S_IMODE(path.lstat().st_mode)
        want = 0o755 if path.is_dir() else 0o644
        if not path.is_symlink() and mode != want:
            wrong.append(f"{path.relative_to(top.parent)}: {mode:o}, not {want:o}")
    return wrong


@pytest.mark.slow   # 12 s of writing everything; the figure and animation tests check their files' modes by default
def test_runs_figures_exports_animations_campaigns_and_reports_are_0644_in_0755(tmp_path, private_umask, capsys):
    out = tmp_path / "out"
    run = out / "run"
    assert cli_main(["run", TWO_UAVS, "--controller", "cruise", "--duration", "3", "--quiet",
                     "--out", str(run)]) == 0
    assert cli_main(["plot", str(run), "--format", "pdf", "--out", str(out / "figures" / "pdf")]) == 0
    assert cli_main(["export", str(run), "--format", "csv", "--out", str(out / "tables" / "csv")]) == 0
    assert cli_main(["export", str(run), "--format", "netcdf", "--out", str(out / "tables" / "nc")]) == 0
    assert cli_main(["animate", str(run), "--max-frames", "3", "--dpi", "30", "--out", str(out / "anim")]) == 0
    assert cli_main(["mc", TWO_UAVS, "--runs", "2", "--controller", "cruise", "--duration", "2", "--workers", "1",
                     "--quiet", "--out", str(out / "mc")]) == 0
    assert cli_main(["report", str(out / "mc"), "--format", "pdf"]) == 0
    written = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    for expected in ("run/results.npz", "run/meta.json", "figures/pdf/los_angles.pdf",
                     "tables/csv/timeseries.csv", "tables/nc/run.nc", "anim/animation.gif", "mc/campaign.json",
                     "mc/runs/cruise/seed_0000/results.npz", "mc/report/runs.csv", "mc/report/entropy.pdf"):
        assert expected in written, f"{expected} was not written"
    assert _modes(out) == []


def test_the_mode_check_sees_a_private_file(tmp_path):
    d = tmp_path / "d"
    d.mkdir(mode=0o755)
    d.chmod(0o755)
    f = d / "x"
    f.write_text("x")
    f.chmod(0o600)
    assert _modes(d) == ["d/x: 600, not 644"]
