"""The README is short and true: its length, its two commands, and the facts most likely to drift
(the examples' controller, the default of a scenario without one, compiled code by default, the
controller list) pinned against the code; its command lines parse and its Python block runs."""
from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from uavtrack.ocp.backends.casadi.codegen import codegen_default
from uavtrack.sim.cli.main import build_parser
from uavtrack.sim.config.examples import example_scenarios
from uavtrack.sim.config.scenario import load_scenario
from uavtrack.sim.config.tables import ControllerTable
from uavtrack.sim.planners import registry

REPO = Path(__file__).resolve().parents[2]
README = (REPO / "README.md").read_text()
FLAT = " ".join(README.split())
DOCS = sorted((REPO / "docs").rglob("*.md"))


def _section(title: str) -> str:
    return README.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


def test_the_readme_is_at_most_150_lines():
    assert len(README.splitlines()) <= 150


def test_the_readme_gives_the_install_and_run_and_the_test_commands_ci_runs():
    assert "pip install . && uavtrack run two_uavs --plot" in README
    assert 'pip install ".[test]" && pytest' in README
    assert 'pip install ".[test]" && pytest' in (REPO / ".ci" / "run").read_text()


def test_the_controller_table_lists_exactly_the_built_in_controllers():
    table = re.findall(r"^\| `(\w+)` \|", _section("Controllers"), flags=re.M)
    built_in = sorted(n for n in registry.known_controllers()
                      if registry.controller_entry(n).factory.__module__ in registry._BUILTIN)
    assert sorted(table) == built_in and len(table) == len(set(table))


def test_the_controllers_the_readme_names_as_defaults_are_the_defaults():
    two = load_scenario(example_scenarios()["two_uavs"])
    assert two.controller == "rti"
    assert "with the `rti` controller" in FLAT and "runs/two_uavs-rti-seed0" in README
    paper = [n for n in example_scenarios() if re.fullmatch(r"(two|three|four|five|ten|twenty)_uavs", n)]
    assert len(paper) == 6 and {load_scenario(example_scenarios()[n]).controller for n in paper} == {"rti"}
    assert "(the bundled examples' controller)" in FLAT
    assert ControllerTable.model_fields["name"].default == "cruise"
    assert "the controller of a scenario without a `[controller]` table" in FLAT.split("`cruise`", 1)[1]


def test_compiled_code_is_the_default_the_readme_states(monkeypatch):
    monkeypatch.delenv("UAVTRACK_CODEGEN", raising=False)
    assert codegen_default() is True
    monkeypatch.setenv("UAVTRACK_CODEGEN", "0")
    assert codegen_default() is False
    assert "compile their functions to C by default" in FLAT and "`UAVTRACK_CODEGEN=0` turns it off" in FLAT


@pytest.mark.parametrize("page", [REPO / "README.md", *DOCS], ids=lambda p: str(p.relative_to(REPO)))
def test_no_page_calls_compiled_code_off_by_default_or_fatrop_still_hanging(page):
    text = " ".join(page.read_text().split())
    assert not re.search(r"codegen[^.]{0,200}off by default|off by default[^.]{0,80}codegen", text), page
    assert "can still hang" not in text
    assert "25 minutes" not in text


def _commands() -> list[list[str]]:
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", README, flags=re.S):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            for part in line.split("&&"):
                words = shlex.split(part)
                if words and words[0] == "uavtrack":
                    lines.append(words[1:])
    return lines


def test_every_uavtrack_command_in_the_readme_parses():
    commands = _commands()
    assert len(commands) >= 6
    parser = build_parser()
    for argv in commands:
        parser.parse_args(argv)      # argparse exits on an unknown option


def test_the_follow_ups_use_the_directory_the_quick_start_writes():
    follow = [c for c in _commands() if c[0] in ("animate", "rerun")]
    assert follow and all(c[1] == "runs/two_uavs-rti-seed0" for c in follow)
    reruns = [c for c in _commands() if c[:2] == ["run", "two_uavs"]][1:]
    # after the quick start, each further run names another directory or replaces with --force
    outs = [c[c.index("--out") + 1] if "--out" in c else
            f"runs/two_uavs-{c[c.index('--controller') + 1] if '--controller' in c else 'rti'}-seed"
            f"{c[c.index('--seed') + 1] if '--seed' in c else 0}" for c in reruns]
    seen = {"runs/two_uavs-rti-seed0"}
    for c, out in zip(reruns, outs):
        assert "--force" in c or out not in seen, c
        seen.add(out)


def test_the_performance_table_names_its_date_commit_and_command():
    perf = _section("Performance")
    date = re.search(r"measured on (\d{4}-\d\d-\d\d) at commit ([0-9a-f]{7,40})", " ".join(perf.split()))
    assert date, perf
    assert subprocess.run(["git", "cat-file", "-e", date.group(2) + "^{commit}"], cwd=REPO).returncode == 0
    assert "`uavtrack bench --backends rti,fatrop,ipopt --uavs 2,5 --steps 100`" in perf
    assert len(re.findall(r"^\|", perf, flags=re.M)) <= 6        # one short table


def test_the_readme_python_block_runs(tmp_path):
    code = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    assert len(code) == 1 and len(code[0].strip().splitlines()) <= 10
    shutil.copytree(REPO / "examples", tmp_path / "examples")
    env = {**os.environ, "MPLBACKEND": "Agg", "UAVTRACK_CODEGEN": "0",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", code[0]], cwd=tmp_path, capture_output=True, text=True,
                          timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "'final'" in proc.stdout
    assert (tmp_path / "runs" / "horizon12" / "trajectories.png").is_file()
