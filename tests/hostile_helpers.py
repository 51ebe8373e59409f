"""Helpers of the hostile-input tests: run a command in-process, snapshot a folder, stub the work.

``call(main, argv)`` runs ``hwsim.cli.main`` or ``slam.cli.main`` in this process and
returns (exit status, stdout, stderr); :func:`assert_refused` is what every refusal must
look like (exit 2, one line naming the input, no traceback); :func:`snapshot` records
every file and folder under a root (so a test can assert that nothing was left or
changed); :data:`WORK` lists the functions that do a command's work, which the tests
replace with :func:`reached_work`, so that an input that passes the checks fails the
test at once instead of running for minutes.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
from pathlib import Path


class ReachedWork(Exception):
    """A command got past its input checks to its work (which a refused input must not)."""


def reached_work(*args, **kwargs):
    raise ReachedWork("the input passed every check and the command started its work")


#: module, attribute: the work of each command (the CLIs import them when they run)
WORK = [
    ("hwsim.validate", "run_case"),
    ("hwsim.figures", "make_figures"),
    ("hwsim.netlist", "write_tile_deck"),
    ("hwsim.netlist", "write_network_decks"),
    ("hwsim.rtl_tools", "synthesise_all"),
    ("hwsim.fmu", "build_fmu"),
    ("hwsim.cosim", "run_cosim"),
    ("slam.simulation", "simulate"),
    ("slam.ratslam", "run_ratslam"),
    ("slam.compare", "run_compare"),
    ("slam.stats", "run_stats"),
    ("slam.sweep", "run_sweep"),
]


@contextlib.contextmanager
def no_work():
    """Replace every function of :data:`WORK` with :func:`reached_work` (restored after)."""
    import importlib

    saved = []
    try:
        for mod_name, attr in WORK:
            mod = importlib.import_module(mod_name)
            saved.append((mod, attr, getattr(mod, attr)))
            setattr(mod, attr, reached_work)
        yield
    finally:
        for mod, attr, fn in saved:
            setattr(mod, attr, fn)


def call(main, argv: list[str]) -> tuple[int, str, str]:
    """Run a command's ``main(argv)`` here; (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def assert_refused(result: tuple[int, str, str], prog: str, *names: str) -> str:
    """Exit 2, nothing on stdout, one line on stderr that starts ``PROG: error:`` and names
    each of ``names``; no traceback. Returns the line."""
    code, out, err = result
    assert "Traceback" not in err, err
    assert code == 2, f"exit {code}, stderr: {err!r}, stdout: {out[-300:]!r}"
    lines = shown_lines(err)
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), err
    assert out == "", out
    for name in names:
        assert name in lines[0], f"{name!r} not named in {lines[0]!r}"
    return lines[0]


def shown_lines(text: str) -> list[str]:
    """The lines of ``text`` as a terminal shows them: a progress bar redrawn with carriage
    returns (and cleared) is not a line."""
    shown = [ln.split("\r")[-1] for ln in text.split("\n")]
    return [ln for ln in shown if ln.strip()]


def snapshot(root: str | os.PathLike) -> dict[str, tuple]:
    """Every file (size, mode, SHA-256), folder (mode) and FIFO (mode) under ``root``, by relative path."""
    root = Path(root)
    state = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            state[rel] = ("link", os.readlink(p))
        elif p.is_dir():
            state[rel] = ("dir", p.stat().st_mode)
        elif not p.is_file():   # a FIFO or a device: never opened (it would block)
            state[rel] = ("special", p.stat().st_mode)
        else:
            st = p.stat()
            state[rel] = ("file", st.st_size, st.st_mode, hashlib.sha256(p.read_bytes()).hexdigest())
    return state


@contextlib.contextmanager
def chdir(path: str | os.PathLike):
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


def unwritable_folder(tmp: Path) -> Path:
    """A folder in which no file can be created: a read-only one, or /sys for root (whom
    file modes do not stop)."""
    if os.geteuid() == 0:
        return Path("/sys")
    d = tmp / "read-only"
    d.mkdir()
    d.chmod(0o555)
    return d
