"""`python -m slam.warmup`: the numba kernels compiled before the suite (make test) or the demo."""

from __future__ import annotations

import subprocess
import sys

from slam import warmup


def _run(*argv):
    return subprocess.run([sys.executable, "-m", "slam.warmup", *argv], capture_output=True, text=True, timeout=600)


def test_warmup_compiles_or_loads_each_group_and_says_how_long():
    # `make test` ran it before the suite: here every kernel loads from the cache
    p = _run("--jobs", "1")
    assert p.returncode == 0, p.stderr
    assert p.stderr == ""
    line = p.stdout.strip()
    assert line.startswith("numba kernels compiled or loaded in ")
    assert all(f"{name} " in line for name in warmup.GROUPS)


def test_warmup_refuses_a_bad_job_count_in_one_line():
    for bad in ("0", "3", "two"):
        p = _run("--jobs", bad)
        assert p.returncode == 2, (bad, p.stderr)
        assert p.stdout == "" and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert "--jobs" in p.stderr and "Traceback" not in p.stderr
