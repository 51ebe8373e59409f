"""The reproduction report (``make report``, benchmarks/make_report.py) end to end at a tiny
size: every flight cut to its first 6 s, 3 repeated runs, one sweep of two values, the quick
device check. The test checks that every figure and table the report promises is written
and non-empty, that its numbers are the runs' (none typed), and that a failed step leaves
no report behind."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from script_helpers import load_benchmark

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "make_report.py"

pytestmark = [pytest.mark.spice]   # hwsim validate and hwsim figures run ngspice

#: every figure the issue asks for, as the report names them
FIGURES = ["fig2a.png", "fig2b.png", "fig4.png", "T1-trajectory.png", "T2-trajectory.png", "T3-trajectory.png",
           "T4-trajectory.png", "T5-compare.png", "T6-compare.png", "T3-boxplot.png", "T4-boxplot.png",
           "energy-breakdown.png", "sweep-noise_scale.png"]
#: every section heading (the tables of each)
SECTIONS = ["## Device", "## Flights", "### Table 3", "## Statistics", "### T3", "### T4", "## Energy and power",
            "## The digital profile against SANA-FE", "## What the memristive pose cells buy",
            "## Where the pose cells break", "## Robustness sweeps", "## Speed", "## The commands"]


def _tables(md: str) -> list[list[str]]:
    """The Markdown tables of ``md``, each as its lines."""
    tables, cur = [], []
    for line in md.splitlines():
        if line.startswith("|"):
            cur.append(line)
        elif cur:
            tables.append(cur)
            cur = []
    return tables + ([cur] if cur else [])


@pytest.fixture(scope="module")
def tiny_report(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    out, work = base / "out", base / "work"
    out.mkdir()
    p = subprocess.run([sys.executable, str(SCRIPT), "--short-s", "6", "--runs", "3", "--sweep-seeds", "1",
                        "--workers", "0", "--work", str(work), "--out", str(out), "--no-progress"],
                       capture_output=True, text=True, timeout=1800)
    assert p.returncode == 0, p.stderr[-2000:]
    return out, work


def test_every_promised_figure_and_table_is_written(tiny_report):
    out, _ = tiny_report
    md = (out / "REPORT.md").read_text()
    for heading in SECTIONS:
        assert heading in md, heading
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    for name in FIGURES:
        assert f"report/{name}" in links, name
    for link in links:                      # every image the page shows is there and is a PNG
        data = (out / link).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000, link
    tables = _tables(md)
    assert len(tables) >= 12
    for t in tables:                        # a header, the rule, at least one row, no empty row
        assert len(t) >= 3, t
        assert all(cell.strip() for row in t[2:] for cell in row.strip("|").split("|")[:1]), t
    assert "A pipeline check, not a result" in md   # a cut flight says so
    assert (out / "report" / "commands.csv").stat().st_size > 0


def test_the_numbers_are_the_runs(tiny_report):
    """The flight table quotes each run's metrics.json; the energy table hwsim report's JSON."""
    out, work = tiny_report
    md = (out / "REPORT.md").read_text()
    flights = next(t for t in _tables(md) if t[0].startswith("| flight | RMSE SLAM"))
    for row in flights[2:]:
        cells = [c.strip() for c in row.strip("|").split("|")]
        m = json.loads((work / "flights" / cells[0] / "metrics.json").read_text())
        assert float(cells[1]) == pytest.approx(m["rmse_m"], abs=5e-4)      # _fmt keeps 3 decimals
        assert float(cells[2]) == pytest.approx(m["odometry_rmse_m"], abs=5e-4)
        assert int(cells[5]) == m["loop_closures"] and int(cells[6]) == m["experiences"]
    assert "3 runs, seeds 0-2" in md
    # a cut flight is not the paper's: no paper number beside it
    assert "| 0.39 |" not in flights[2]


def _load_script():
    return load_benchmark("make_report", "make_report_under_test")


def test_a_failed_step_leaves_no_report(tmp_path, capsys, tiny_report):
    """The same tiny report with its last step failing: exit 1, one line naming the step, and
    neither REPORT.md nor report/ written (the work folder of the tiny run is resumed, so
    nothing is flown again)."""
    _, work = tiny_report
    mod = _load_script()

    def broken(*args, **kw):
        raise mod.ReportError("`slam sweep --axis noise_scale` failed (exit 1): test")

    mod.step_sweeps = broken
    out = tmp_path / "out"
    out.mkdir()
    rc = mod.main(["--short-s", "6", "--runs", "3", "--sweep-seeds", "1", "--workers", "0", "--work", str(work),
                   "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert err[-1].startswith("make_report: `slam sweep")
    assert list(out.iterdir()) == []


def test_the_committed_sections_are_updated_in_place(tmp_path):
    """--update-sections: the ablation and tolerance sections go before the T4 sweeps once, and
    a second update replaces them (no copy); the sections are the committed files' tables."""
    report = load_benchmark("make_report")
    (tmp_path / "ablation.md").write_text("| flight | x |\n|---|---|\n| T1 | 1 |\n")
    text = "# r\n\n## Energy\n\ne\n\n## Robustness sweeps (T4)\n\ns\n\n## Speed\n\nv\n"
    sec = report.section_ablation(tmp_path / "ablation.md")
    once = report.update_sections(text, [sec, report.section_tolerance(tmp_path, tmp_path / "none")])
    heads = [ln for ln in once.splitlines() if ln.startswith("## ")]
    assert heads == ["## Energy", report.ABLATION_TITLE, report.TOLERANCE_TITLE, "## Robustness sweeps (T4)",
                     "## Speed"]
    assert "| T1 | 1 |" in once and "Not made yet" in once
    (tmp_path / "ablation.md").write_text("| flight | x |\n|---|---|\n| T1 | 2 |\n")
    twice = report.update_sections(once, [report.section_ablation(tmp_path / "ablation.md")])
    assert twice.count(report.ABLATION_TITLE) == 1 and "| T1 | 2 |" in twice and "| T1 | 1 |" not in twice
    assert twice.splitlines()[-1] == "v"
