"""``uavtrack bench`` runs the backends side by side and writes its figures as JSON."""
from __future__ import annotations

import json

from uavtrack.sim.cli.main import main


def test_bench_writes_figures_for_every_backend_and_fleet_size(tmp_path, capsys):
    out = tmp_path / "bench.json"
    rc = main(["bench", "--uavs", "2", "--steps", "4", "--backends", "ipopt,cruise", "--out", str(out)])
    assert rc == 0
    data = json.loads(out.read_text())
    for key in ("ipopt/2", "cruise/2"):
        s = data["median_over_repeats"][key]
        assert s["step_median_ms"] > 0 and s["failures"] == 0
    assert "ipopt" in capsys.readouterr().out


def test_bench_refuses_unknown_backends_and_existing_output(tmp_path, capsys):
    assert main(["bench", "--uavs", "2", "--steps", "2", "--backends", "ipot"]) == 2
    assert "ipot" in capsys.readouterr().err
    out = tmp_path / "x.json"
    out.write_text("{}")
    assert main(["bench", "--uavs", "2", "--steps", "2", "--backends", "cruise", "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert out.read_text() == "{}"
