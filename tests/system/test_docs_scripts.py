"""The Python scripts shown in the docs run as written."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.dask_cluster import without_interpreter_bin

REPO = Path(__file__).resolve().parents[2]


def python_blocks(doc: Path) -> list[str]:
    """The ```python blocks of a markdown file, in order."""
    return re.findall(r"```python\n(.*?)```", doc.read_text(), flags=re.S)


def run_script(code: str, cwd: Path, timeout: float = 300.0, env: dict | None = None) -> subprocess.CompletedProcess:
    script = cwd / "script.py"
    script.write_text(code)
    # the checkout under test comes first, whatever copy of uavtrack the environment has installed
    path = os.pathsep.join([str(REPO)] + [p for p in [os.environ.get("PYTHONPATH", "")] if p])
    full_env = {**without_interpreter_bin(dict(os.environ)), "MPLBACKEND": "Agg", "PYTHONPATH": path, **(env or {})}
    return subprocess.run([sys.executable, str(script)], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=full_env)


def test_the_api_page_script_flies_two_uavs_with_fatrop_and_plots_the_entropy(tmp_path):
    first = python_blocks(REPO / "docs" / "api.md")[0]
    shutil.copytree(REPO / "examples", tmp_path / "examples")
    proc = run_script(first, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "entropy.png").stat().st_size > 1000
    assert "'final'" in proc.stdout


def test_the_controllers_page_script_registers_and_flies_its_planner(tmp_path):
    script = python_blocks(REPO / "docs" / "controllers.md")[0]
    shutil.copytree(REPO / "examples", tmp_path / "examples")
    proc = run_script(script, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "'angles'" in proc.stdout


@pytest.mark.slow   # 14 s: two worker processes and a report; the campaign machinery is in tests/sim/test_campaign.py
def test_the_campaigns_page_script_runs_a_small_campaign_and_leaves_a_report(tmp_path):
    # the local-cluster example (the page also shows a SLURM one, tested in test_cluster_recipes.py)
    script = next(b for b in python_blocks(REPO / "docs" / "campaigns.md") if "workers=2" in b)
    shutil.copytree(REPO / "examples", tmp_path / "examples")
    proc = run_script(script, tmp_path, env={"OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    assert "0 already complete, 4 run now, 0 failed" in proc.stdout
    assert (tmp_path / "mc" / "two_uavs" / "report" / "summary.json").is_file()
