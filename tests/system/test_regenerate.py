"""docs/regenerate.py: every image the docs show is made by an entry of its table and recorded in the
manifest; the script skips what is current, reruns with --force, skips heavy entries with --quick,
and stops with one line when a command fails."""
from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
IMAGE = re.compile(r"!\[[^\]]*\]\(([^)\s]+)\)|<img[^>]+src=\"([^\"]+)\"")


def _regenerate():
    spec = importlib.util.spec_from_file_location("regenerate", ROOT / "docs" / "regenerate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["regenerate"] = module
    spec.loader.exec_module(module)
    return module


REGEN = _regenerate()


def shown_images() -> set[str]:
    """Every local image README.md and the pages of docs/ show, as a path from the repository root."""
    shown = set()
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for m in IMAGE.finditer(page.read_text()):
            target = m.group(1) or m.group(2)
            if target.startswith(("http://", "https://")):
                continue
            shown.add((page.parent / target).resolve().relative_to(ROOT).as_posix())
    return shown


def test_the_docs_show_images_and_each_exists():
    images = shown_images()
    assert len(images) >= 15 and "docs/img/two_uavs_rti_trajectories.png" in images
    assert all((ROOT / p).exists() for p in images), sorted(p for p in images if not (ROOT / p).exists())


def test_every_image_the_docs_show_is_an_output_of_an_entry():
    outputs = {o for e in REGEN.ENTRIES for o in e.outputs}
    assert shown_images() <= outputs, sorted(shown_images() - outputs)


def test_every_image_the_docs_show_has_a_manifest_record_naming_its_commit_and_command():
    manifest = json.loads((ROOT / "docs" / "figures" / "manifest.json").read_text())
    recorded = {}
    for name, record in manifest["entries"].items():
        assert record["status"] in ("done", "imported"), (name, record["status"])
        assert re.fullmatch(r"[0-9a-f]{7,40}", record["commit"]) and record["commands"] and record["date"]
        for o in record["outputs"]:
            recorded[o] = name
    missing = shown_images() - set(recorded)
    assert not missing, sorted(missing)


def test_entry_names_are_unique_and_their_scripts_and_scenarios_exist():
    names = [e.name for e in REGEN.ENTRIES]
    assert len(names) == len(set(names))
    for e in REGEN.ENTRIES:
        for command in e.commands:
            for part in command.split():
                if part.endswith((".py", ".toml")) and not part.startswith("{"):
                    assert (ROOT / part).exists(), (e.name, part)


def _toy_repo(tmp_path: Path) -> Path:
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "a.txt").write_text("a\n")
    subprocess.run(["git", "-C", str(tmp_path), "add", "a.txt"], check=True)
    subprocess.run(["git", "-C", str(tmp_path), "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "a"],
                   check=True)
    return tmp_path


def _counting(out: str, heavy: bool = False, name: str = "toy"):
    code = f"import pathlib; p = pathlib.Path('{out}'); p.write_text(str(len(p.read_text()) + 1 if p.exists() else 1))"
    return REGEN.Entry(name, ("{python} -c " + json.dumps(code),), (out,), ("docs/x.md",), heavy=heavy)


def test_an_entry_runs_once_per_commit_and_again_with_force(tmp_path):
    root = _toy_repo(tmp_path)
    manifest = root / "manifest.json"
    entries = [_counting("out.txt")]
    assert REGEN.main([], entries=entries, root=root, manifest_path=manifest) == 0
    record = json.loads(manifest.read_text())["entries"]["toy"]
    commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    assert record["status"] == "done" and record["commit"] == commit and record["dirty_tree"] is False
    assert record["commands"] == list(entries[0].commands) and "load_average_before" in record
    assert (root / "out.txt").read_text() == "1"
    REGEN.main([], entries=entries, root=root, manifest_path=manifest)          # current: skipped
    assert (root / "out.txt").read_text() == "1"
    REGEN.main(["--force"], entries=entries, root=root, manifest_path=manifest)
    assert (root / "out.txt").read_text() == "2"
    # a changed tracked file that is no entry's output makes the tree dirty; a changed output does not
    (root / "a.txt").write_text("changed\n")
    REGEN.main(["--force"], entries=entries, root=root, manifest_path=manifest)
    assert json.loads(manifest.read_text())["entries"]["toy"]["dirty_tree"] is True
    subprocess.run(["git", "-C", str(root), "checkout", "-q", "a.txt"], check=True)
    m = json.loads(manifest.read_text())
    assert m["one_commit"] is True and m["commits"] == [commit]


def test_an_output_removed_or_a_new_commit_makes_the_entry_run_again(tmp_path):
    root = _toy_repo(tmp_path)
    manifest = root / "manifest.json"
    entries = [_counting("out.txt")]
    REGEN.main([], entries=entries, root=root, manifest_path=manifest)
    (root / "out.txt").unlink()
    REGEN.main([], entries=entries, root=root, manifest_path=manifest)
    assert (root / "out.txt").read_text() == "1"
    (root / "a.txt").write_text("b\n")
    subprocess.run(["git", "-C", str(root), "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qam", "b"],
                   check=True)
    REGEN.main([], entries=entries, root=root, manifest_path=manifest)
    assert (root / "out.txt").read_text() == "2"


def test_quick_skips_heavy_entries_and_only_picks_one(tmp_path, capsys):
    root = _toy_repo(tmp_path)
    manifest = root / "manifest.json"
    entries = [_counting("light.txt", name="light"), _counting("heavy.txt", heavy=True, name="heavy")]
    REGEN.main(["--quick"], entries=entries, root=root, manifest_path=manifest)
    assert (root / "light.txt").exists() and not (root / "heavy.txt").exists()
    REGEN.main(["--only", "heavy"], entries=entries, root=root, manifest_path=manifest)
    assert (root / "heavy.txt").exists()
    with pytest.raises(SystemExit):
        REGEN.main(["--only", "nothing"], entries=entries, root=root, manifest_path=manifest)
    assert "--only nothing: no such entry" in capsys.readouterr().err


def test_a_failing_command_stops_with_one_line_and_is_recorded_as_failed(tmp_path):
    root = _toy_repo(tmp_path)
    manifest = root / "manifest.json"
    bad = REGEN.Entry("bad", ("{python} -c \"raise SystemExit(3)\"",), ("never.txt",), ("docs/x.md",))
    with pytest.raises(SystemExit) as err:
        REGEN.main([], entries=[bad], root=root, manifest_path=manifest)
    assert "entry 'bad'" in str(err.value) and "exited with 3" in str(err.value) and "\n" not in str(err.value)
    assert json.loads(manifest.read_text())["entries"]["bad"]["status"] == "failed"
