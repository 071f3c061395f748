"""The documentation speaks to users, every figure in it has its command, and the site builds.

* no internal-process sentences (branches, merges, who fills in what) in README.md and docs/;
* every Python example that starts a campaign guards its entry point (Dask imports the script);
* every picture the docs show exists, comes with the command that makes it, and every file in
  docs/img and docs/figures is shown or linked somewhere;
* links between the pages point at files that exist;
* CITATION.cff is valid CFF that credits the paper;
* ``mkdocs build --strict`` (the site with its API reference) succeeds without a warning.
"""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs"
PAGES = sorted(DOCS.rglob("*.md")) + [REPO / "README.md"]

INTERNAL = re.compile(
    r"for the lead|the lead will|after the merge|before the merge|once the .{0,40} (?:are|is) on main"
    r"|on this branch|this branch|until the branches|to be filled|fill in the figure|to be measured"
    r"|\bTODO\b|\bFIXME\b|\bTBD\b|(?:was|were|is|are) not (?:yet )?on main|when this was written", re.IGNORECASE)
IMAGE = re.compile(r"!\[[^\]]*\]\(([^)\s]+)\)")
LINK = re.compile(r"(?<!!)\[[^\]]+\]\(([^)\s#]+)(#[^)\s]*)?\)")
FENCE = re.compile(r"```(\w*)\n(.*?)```", re.DOTALL)


def _rel(page: Path) -> str:
    return str(page.relative_to(REPO))


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_pages_have_no_internal_process_sentences(page):
    hits = [f"{_rel(page)}:{n}: {line.strip()}" for n, line in enumerate(page.read_text().splitlines(), 1)
            if INTERNAL.search(line)]
    assert not hits, "\n".join(hits)


def test_the_internal_sentence_check_catches_what_it_is_for():
    for line in ("Changes to shared files (for the lead)", "python x.py   # after the merge",
                 "On this branch the figure", "the lead will fill in the figure", "is to be measured",
                 "The NMPC was not on main when this was written"):
        assert INTERNAL.search(line), line
    assert not INTERNAL.search("Every run is merged into the report; the leading column is campaign")


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_campaign_examples_guard_their_entry_point(page):
    for lang, code in FENCE.findall(page.read_text()):
        if lang == "python" and re.search(r"run_campaign\(|LocalCluster\(|SLURMCluster\(", code):
            assert 'if __name__ == "__main__":' in code, f"{_rel(page)}: a campaign example without the guard:\n{code}"


def _images():
    for page in PAGES:
        lines = page.read_text().splitlines()
        for n, line in enumerate(lines):
            for target in IMAGE.findall(line):
                if not target.startswith(("http://", "https://")):
                    yield page, n, lines, target


def test_every_picture_in_the_docs_exists_and_comes_with_its_command():
    seen = 0
    for page, n, lines, target in _images():
        seen += 1
        path = (page.parent / target).resolve()
        assert path.is_file(), f"{_rel(page)}:{n + 1}: {target} does not exist"
        # The command that makes it: in the lines around the picture, or in the section that
        # holds it ("Regenerate them with ..."), a uavtrack command or an example script.
        near = "\n".join(lines[max(0, n - 25): n + 25])
        # or a page whose opening says that everything below comes from one command
        intro = "\n".join(lines[:15]) if re.search(r"everything below", "\n".join(lines[:15]), re.I) else ""
        section = _section_of(page, path)
        assert re.search(r"uavtrack (run|plot|animate|report|mc)|python (examples|benchmarks)/",
                         near + intro + section), \
            f"{_rel(page)}:{n + 1}: {target} has no command beside it"
    assert seen >= 5


def _section_of(page: Path, picture: Path) -> str:
    """Text of the docs/plots.md section that names the picture's file (where README pictures are made)."""
    text = (DOCS / "plots.md").read_text()
    out = []
    for block in re.split(r"\n(?=## )", text):
        if picture.name in block:
            out.append(block)
    return "\n".join(out)


def test_every_file_in_docs_img_and_docs_figures_is_shown_or_linked():
    text = "\n".join(p.read_text() for p in PAGES)
    for folder in (DOCS / "img", DOCS / "figures"):
        for f in sorted(folder.rglob("*")):
            if f.is_file() and f.suffix in (".png", ".gif", ".svg", ".pdf", ".mp4"):
                rel = f.relative_to(DOCS).as_posix()
                assert rel in text or f.name in text, f"{rel} is not shown or named in any page"


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_links_between_pages_point_at_files_that_exist(page):
    for target, _anchor in LINK.findall(page.read_text()):
        if "://" in target or target.startswith("mailto:"):
            continue
        assert (page.parent / target).exists(), f"{_rel(page)}: link to {target} which does not exist"


def test_citation_file_is_valid_cff_and_credits_the_paper():
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((REPO / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["message"] and cff["title"] and cff["authors"]
    assert cff["license"] == "MIT" and (REPO / "LICENSE").read_text().startswith("MIT License")
    paper = cff["preferred-citation"]
    assert paper["type"] == "article" and paper["authors"]
    title = paper["title"]
    assert title == "Trajectory Optimization of Multi-UAVs for Marine Target Tracking during Approaching Stage"
    assert title in " ".join((REPO / "README.md").read_text().split()), "the README names the paper"


def test_the_documentation_site_builds_without_a_warning(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    pytest.importorskip("material")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=REPO, capture_output=True, text=True, timeout=1200,
                          env={**__import__("os").environ, "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    site = tmp_path / "site"
    reference = (site / "reference" / "results" / "index.html").read_text()
    for name in ("RunResult", "to_xarray", "to_dataframe", "export_run"):
        assert name in reference
    for page in sorted(DOCS.glob("*.md")):
        html = site / ("index.html" if page.stem == "index" else f"{page.stem}/index.html")
        assert html.is_file(), f"{page.name} is not in the site"
