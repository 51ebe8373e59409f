"""Shared set-up: the tools the suite needs, and a matplotlib that prints nothing.

`make test` runs the suite with ``MEMSLAM_REQUIRE_ALL=1``: every test the README
promises must run, so a missing tool (the ngspice library, the ``ngspice`` program, evo)
fails each test that needs it with a message naming the tool, any other skip fails too,
and the summary lists what is missing. Without it (``make test-quick``, a bare
``pytest``) those tests are skipped and the summary says which tool was missing.

Markers: ``spice`` (needs libngspice, through PySpice), ``ngspice_program`` (runs
``ngspice -b``). evo is imported where it is used.

matplotlib writes a font cache into its config folder on first use and may say so on
stderr ("building the font cache"), which would break the tests that require one line of
stderr. The session therefore uses a config folder of its own, prepared here before any
test runs.
"""

from __future__ import annotations

import atexit
import importlib.util
import os
import shutil
import tempfile

import pytest

REQUIRE_ALL = os.environ.get("MEMSLAM_REQUIRE_ALL", "").strip() not in ("", "0")

_MPL_DIR = tempfile.mkdtemp(prefix="memslam-mplconfig-")
atexit.register(shutil.rmtree, _MPL_DIR, ignore_errors=True)
os.environ["MPLCONFIGDIR"] = _MPL_DIR  # inherited by the CLI subprocesses too
os.environ.setdefault("MPLBACKEND", "Agg")
import matplotlib.font_manager  # noqa: E402,F401  (builds the cache now, outside any test's output)

from hwsim import spice  # noqa: E402
from hwsim.errors import SpiceError  # noqa: E402


def _find_tools() -> dict[str, str]:
    """Each missing tool -> why it counts as missing (an empty dict: all present)."""
    missing = {}
    try:
        spice.find_libngspice()
    except SpiceError as exc:
        missing["ngspice (libngspice)"] = str(exc)
    if shutil.which("ngspice") is None:
        missing["ngspice (the ngspice program)"] = "`ngspice` is not on PATH"
    if importlib.util.find_spec("evo") is None:
        missing["evo"] = "the Python package evo is not installed (pip install -e '.[test]')"
    for tool in ("iverilog", "vvp", "yosys"):
        if shutil.which(tool) is None:
            missing[f"{tool} (RTL)"] = f"`{tool}` is not on PATH"
    return missing


MISSING = _find_tools()
_NEEDS = {"spice": ("ngspice (libngspice)",), "ngspice_program": ("ngspice (the ngspice program)",),
          "rtl": ("iverilog (RTL)", "vvp (RTL)", "yosys (RTL)")}


def pytest_report_header(config):
    mode = ("MEMSLAM_REQUIRE_ALL=1: a missing tool fails the tests that need it" if REQUIRE_ALL
            else "a missing tool skips the tests that need it (MEMSLAM_REQUIRE_ALL=1 makes it fail)")
    found = "all found" if not MISSING else "MISSING " + ", ".join(MISSING)
    return f"memslam tools (ngspice library and program, evo, iverilog, yosys): {found}; {mode}"


def pytest_runtest_setup(item):
    for marker, tools in _NEEDS.items():
        for tool in tools:
            if marker in item.keywords and tool in MISSING:
                message = f"{tool} is missing: {MISSING[tool]}"
                if REQUIRE_ALL:
                    pytest.fail(f"`make test` runs every test, and this one needs {tool}, which is missing: "
                                f"{MISSING[tool]}", pytrace=False)
                pytest.skip(f"{message} (run `make test`, which installs it)")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    # under `make test` nothing may be skipped: a skip (e.g. an importorskip of evo) fails
    outcome = yield
    report = outcome.get_result()
    if REQUIRE_ALL and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"skipped, but `make test` (MEMSLAM_REQUIRE_ALL=1) runs every test: {reason}"


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not MISSING:
        return
    verb = "failed" if REQUIRE_ALL else "were skipped"
    terminalreporter.section("memslam: missing tools", sep="=", red=True, bold=True)
    for tool, why in MISSING.items():
        terminalreporter.write_line(f"MISSING {tool}: {why}", red=True, bold=True)
    terminalreporter.write_line(f"the tests that need them {verb}; `make test` installs ngspice "
                                "(Debian: ngspice, libngspice0), iverilog, yosys and evo", red=True)


#: the test files that take longest (benchmarks of `make test`, whole seconds on 2 cores),
#: handed out first: pytest-xdist gives whole files to its workers (``--dist loadfile``,
#: ``--no-loadscope-reorder``), and a long file that starts last leaves the other worker idle
#: (longest-processing-time-first). An order, not a selection: every file still runs.
LONGEST_FIRST = ("test_ratslam.py", "test_equivalence.py", "test_report.py", "test_tile.py",
                 "test_pose_cells.py", "test_stats.py", "test_rtl.py", "test_fmu.py", "test_hwsim_cli.py",
                 "test_local_view.py", "test_slam_cli.py", "test_hostile.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable: a file keeps its order
