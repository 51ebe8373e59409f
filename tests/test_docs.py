"""The repository's own documentation: every citation of docs/*.md points at a section, and
docs/measurements.md is what benchmarks/results/*.json give.

The code cites its notes by markdown anchor (``docs/<file>.md#<anchor>``);
``benchmarks/check_doc_anchors.py`` lists every citation and the anchors the docs define,
and fails on a citation whose file or section does not exist. ``benchmarks/make_measurements.py``
generates the measurements page from the benchmark results. Fast (text only).
"""

from __future__ import annotations

import json
import shutil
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


# ---------------------------------------------------------------------------------------
# docs/measurements.md is generated from benchmarks/results/*.json
# ---------------------------------------------------------------------------------------

MEASUREMENTS = ROOT / "benchmarks" / "make_measurements.py"
RESULTS = ROOT / "benchmarks" / "results"
PAGE = ROOT / "docs" / "measurements.md"


def test_the_measurements_page_is_what_the_results_give():
    """The committed page equals the generator's output, byte for byte, and --check says so."""
    assert PAGE.read_text(encoding="utf-8") == load_benchmark("make_measurements").render(RESULTS)
    out = subprocess.run([sys.executable, str(MEASUREMENTS), "--check"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


def test_a_changed_result_changes_the_page(tmp_path):
    """One number of one JSON file altered in a copy of the results: the page differs where that
    number is shown, and --check against the committed page fails."""
    gen = load_benchmark("make_measurements")
    results = tmp_path / "results"
    shutil.copytree(RESULTS, results)
    d = json.loads((results / "slam.json").read_text(encoding="utf-8"))
    d["real_time_factor"] = 123.456
    (results / "slam.json").write_text(json.dumps(d), encoding="utf-8")
    page = gen.render(results)
    assert page != gen.render(RESULTS)
    assert "| real-time factor (flight s per wall s) | 123 |" in page
    out = subprocess.run([sys.executable, str(MEASUREMENTS), "--check", "--results", str(results)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert "differs" in out.stderr


def test_the_measurements_page_says_what_is_missing(tmp_path):
    """A results folder without a file: its section says it was not measured; --out writes the page."""
    gen = load_benchmark("make_measurements")
    page = gen.render(tmp_path)
    assert "Not measured: there is no `benchmarks/results/neuron.json`." in page
    out = tmp_path / "page.md"
    run = subprocess.run([sys.executable, str(MEASUREMENTS), "--results", str(tmp_path), "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert out.read_text(encoding="utf-8") == page


def test_a_damaged_result_is_named(tmp_path):
    """A results file that is not what its script writes: exit 2, naming the file."""
    (tmp_path / "slam.json").write_text('{"trajectory": "T1"}', encoding="utf-8")
    run = subprocess.run([sys.executable, str(MEASUREMENTS), "--results", str(tmp_path), "--out",
                          str(tmp_path / "page.md")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert "slam.json" in run.stderr and "Traceback" not in run.stderr
    assert not (tmp_path / "page.md").exists()
