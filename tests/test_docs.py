"""The repository's own documentation: every citation of docs/*.md points at a section.

The code cites its notes by markdown anchor (``docs/<file>.md#<anchor>``);
``benchmarks/check_doc_anchors.py`` lists every citation and the anchors the docs define,
and fails on a citation whose file or section does not exist. Fast (text only).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from script_helpers import load_benchmark

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "check_doc_anchors.py"


def _checker():
    return load_benchmark("check_doc_anchors")


def test_every_citation_of_the_docs_resolves():
    out = subprocess.run([sys.executable, str(SCRIPT), "--quiet"], capture_output=True, text=True, timeout=60)
    dangling = [line for line in out.stdout.splitlines() if line.startswith("DANGLING")]
    assert out.returncode == 0 and not dangling, "\n".join(dangling) or out.stderr
    assert out.stdout.strip().endswith("0 dangling")


@pytest.mark.parametrize("heading, slug", [
    ("Eq. (10) gives the charge, not the flux", "eq-10-gives-the-charge-not-the-flux"),
    ("Eqs. (20)-(21): activity below zero is clipped", "eqs-20-21-activity-below-zero-is-clipped"),
    ("The `hp_memristor` device", "the-hp_memristor-device"),
    ("Scale-out with Dask", "scale-out-with-dask"),
    ("[Link](somewhere) text", "link-text"),
])
def test_github_slugs(heading, slug):
    assert _checker().github_slug(heading) == slug


def test_the_checker_names_each_dangling_citation(tmp_path):
    """A tree with one good and three bad citations: the bad ones are named by file and
    line (the cited names are built at run time, so that this file cites nothing)."""
    design, errata = "design" + ".md", "ERR" + "ATA.md"
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / design).write_text(
        "# Notes\n\n<a id=\"kept\"></a>\n## A heading, with punctuation!\n\n"
        "## A heading, with punctuation!\n\nSee #kept and #gone.\n\n```\n## not a heading\n```\n",
        encoding="utf-8")
    src = tmp_path / "pkg" / "mod.py"
    src.parent.mkdir()
    src.write_text(f"# docs/{design}#kept\n# docs/{design}#a-heading-with-punctuation-1\n"
                   f"# {design}#not-a-heading\n# {errata}\n", encoding="utf-8")
    cites, bad = _checker().check(tmp_path)
    assert len(cites) == 6
    named = sorted((c.path, c.line, c.anchor, why.split()[0]) for c, why in bad)
    assert named == [("docs/" + design, 8, "gone", "no"), ("pkg/mod.py", 3, "not-a-heading", "no"),
                     ("pkg/mod.py", 4, "", "no")]
    out = subprocess.run([sys.executable, str(SCRIPT), "--root", str(tmp_path)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1
    assert "DANGLING pkg/mod.py:4: docs/" + errata + ": no file docs/" + errata in out.stdout
    assert "DANGLING pkg/mod.py:3: docs/" + design + "#not-a-heading" in out.stdout
