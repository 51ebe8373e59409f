"""The checks a command runs on its inputs before any work.

Small pure functions, each raising a one-line :class:`~hwsim.errors.MemslamError` that
names the input (a path, or a flag and its value):

- input files: :func:`read_text` and :func:`read_bytes` (a regular file, checked with
  ``os.stat`` before it is opened, so a FIFO never blocks; UTF-8; not too large),
  :func:`check_input_file`; :func:`csv_records` (a CSV's records, its errors naming the
  line) and :func:`plain_limit_message` (the interpreter's limits worded for a user);
- output paths: :func:`check_output_file` and :func:`check_output_folder` (the parent
  exists and is writable, a folder is not where a file is expected, an existing output is
  replaced only with ``--force``, and a folder only if memslam wrote it,
  :data:`hwsim.io.MARKER`); :func:`check_not_input` (no output is, holds or lies inside
  an input: ``--force`` replaces outputs, never inputs);
- budgets: :func:`check_memory`, :func:`check_disk` and :func:`check_time` compare an
  estimate of the request with the machine and with a ``--max-*`` limit, and refuse with
  the estimate.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import re
import shutil
import tempfile
from pathlib import Path

from .errors import MemslamError, ParameterError
from .io import check_replaceable_folder

__all__ = ["read_text", "read_bytes", "csv_records", "plain_limit_message", "plain_limits", "shown_value", "check_input_file", "check_output_file", "check_output_folder", "probe_writable",
           "memory_total_bytes", "check_not_input", "resolved", "check_memory", "check_disk", "check_time", "format_bytes", "format_seconds",
           "MAX_TEXT_BYTES"]

#: the largest text input read whole (configs, trajectories, CSVs): 256 MiB
MAX_TEXT_BYTES = 256 * 2**20


def _parent(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def check_input_file(path: str | os.PathLike, what: str = "file") -> Path:
    """``path`` is an existing regular file (not a folder, a device or a pipe)."""
    p = Path(path)
    try:
        p.stat()
    except FileNotFoundError:
        raise MemslamError(f"{p}: {what} not found") from None
    except OSError as exc:
        raise MemslamError(f"{p}: cannot read the {what}: {exc.strerror}") from None
    if p.is_dir():
        raise MemslamError(f"{p}: is a folder, expected a {what}")
    if not p.is_file():
        raise MemslamError(f"{p}: not a regular file, expected a {what}")
    return p


def read_bytes(path: str | os.PathLike, what: str = "file", max_bytes: int = MAX_TEXT_BYTES) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; a folder, a FIFO, a device (never
    opened: checked with ``os.stat`` first), a missing or huge file is one line."""
    p = check_input_file(path, what)
    size = p.stat().st_size
    if size > max_bytes:
        raise MemslamError(f"{p}: {format_bytes(size)}, larger than the {format_bytes(max_bytes)} a {what} may be")
    try:
        with open(p, "rb") as fh:
            data = fh.read(max_bytes + 1)   # a file that grows while it is read is still bounded
    except OSError as exc:
        raise MemslamError(f"{p}: cannot read the {what}: {exc.strerror}") from None
    if len(data) > max_bytes:
        raise MemslamError(f"{p}: larger than the {format_bytes(max_bytes)} a {what} may be")
    return data


def read_text(path: str | os.PathLike, what: str = "file", max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The text of a UTF-8 file; anything else (missing, a folder, binary, huge) is one line."""
    p = Path(path)
    data = read_bytes(p, what, max_bytes)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MemslamError(f"{p}: not a text file (not UTF-8: byte 0x{data[exc.start]:02x} at offset "
                           f"{exc.start}); save the {what} as UTF-8") from None
    if "\x00" in text:
        raise MemslamError(f"{p}: holds a NUL byte at offset {text.index(chr(0))}: not a text file")
    return text.removeprefix("\ufeff")


def shown_value(text: str, most: int = 40) -> str:
    """``text`` as an error quotes it: whole when short, else its start and its length."""
    return repr(text) if len(text) <= most else f"{text[:most - 10]!r}... ({len(text)} characters)"


_INTERPRETER_LIMITS = (
    (re.compile(r"Exceeds the limit \((\d+) digits\) for integer string conversion(?:: value has (\d+) digits)?"
                r"(?:; use sys\.set_int_max_str_digits\(\) to increase the limit)?"),
     lambda m: f"an integer of {m.group(2) or 'more'} digits (at most {m.group(1)} are read)"),
    (re.compile(r"field larger than field limit \((\d+)\)"),
     lambda m: f"a field longer than {int(m.group(1)):,} characters (the most a CSV field may hold)"),
)


def plain_limits(text: str) -> str:
    """``text`` with the interpreter's limits said for a user (an integer of 5,000 digits, a
    CSV field over the csv module's limit), without its advice to programmers."""
    for pattern, said in _INTERPRETER_LIMITS:
        text = pattern.sub(said, text)
    return text


def plain_limit_message(exc: BaseException) -> str:
    """An exception's message, one line of at most 200 characters, its limits :func:`plain_limits`."""
    return plain_limits(" ".join(str(exc).split()))[:200]


def csv_records(text: str, path: str | os.PathLike) -> list[tuple[int, list[str]]]:
    """(line number, fields) of each record of a CSV text; a malformed one (a field over the
    csv module's limit, a NUL) is a one-line error naming ``path`` and the line."""
    reader = csv.reader(text.splitlines())
    out = []
    try:
        for rec in reader:
            out.append((reader.line_num, rec))
    except csv.Error as exc:
        raise MemslamError(f"{path}:{reader.line_num}: {plain_limit_message(exc)}") from None
    return out


def probe_writable(folder: Path, what: str) -> None:
    """Refuse ``folder`` if a file cannot be created in it (tried, then removed)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".memslam-probe-", dir=folder)
    except OSError as exc:
        raise MemslamError(f"{what}: cannot write into {folder}: {exc.strerror}") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(name)


def _check_parent(p: Path) -> Path:
    parent = _parent(p)
    if not parent.is_dir():
        if parent.exists():
            raise MemslamError(f"{p}: {parent} is a file, not a folder")
        raise MemslamError(f"{p}: folder {parent} does not exist")
    return parent


def check_output_file(path: str | os.PathLike, *, force: bool, suffixes: tuple[str, ...] = (),
                      what: str = "output file") -> Path:
    """An output file that can be written: its folder exists and is writable, it is not a
    folder, and if it exists it is replaced only with ``force``."""
    p = Path(path)
    if not p.name or str(path).endswith(os.sep):
        raise MemslamError(f"{path}: expected a file name for the {what}")
    if suffixes and p.suffix.lower() not in suffixes:
        raise MemslamError(f"{p}: the {what} must end in {' or '.join(suffixes)}")
    parent = _check_parent(p)
    if p.is_dir():
        raise MemslamError(f"{p}: is a folder, expected a file name for the {what}")
    if p.exists() or p.is_symlink():
        if not p.is_file():
            raise MemslamError(f"{p}: exists and is not a regular file")
        if not force:
            raise MemslamError(f"{p}: exists (use --force to replace it)")
    probe_writable(parent, str(p))
    return p


def check_output_folder(path: str | os.PathLike, *, force: bool, what: str = "output folder") -> Path:
    """An output folder that can be written as a whole: its parent exists and is writable,
    it is not a file, and an existing non-empty folder is replaced only with ``force``
    and only if memslam wrote it (it holds :data:`hwsim.io.MARKER`)."""
    p = Path(path)
    if not str(path).strip():
        raise MemslamError(f"{path!r}: expected a folder name for the {what}")
    parent = _check_parent(p)
    check_replaceable_folder(p, force, MemslamError, how="use --force to replace it",
                             refused="--force does not replace it: move it away or choose another folder")
    probe_writable(parent, str(p))
    return p


def resolved(path: str | os.PathLike, what: str = "path") -> Path:
    """``path`` made absolute with its links followed; a symlink loop is a one-line error."""
    try:
        return Path(path).resolve()
    except RuntimeError:   # "Symlink loop from ..." (Python < 3.13)
        raise MemslamError(f"{path}: the {what} is a symlink loop (a link that leads back to itself)") from None
    except OSError as exc:
        raise MemslamError(f"{path}: cannot resolve the {what}: {exc.strerror or exc}") from None


def _same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    with contextlib.suppress(OSError):
        return os.path.samefile(a, b)   # hard links too
    return False


def check_not_input(output: str | os.PathLike, inputs, *, what: str = "output", folder: bool = False) -> None:
    """Refuse an output path that resolves to an input: the same file (or folder), a folder
    output that holds an input (``folder``: the command writes or replaces it as a whole),
    or an output inside an input folder (writing there changes the input).

    ``inputs``: (flag, path) pairs; a path that is None or names nothing on disk (a built-in
    name such as ``T1``) is passed over. ``--force`` replaces outputs, never inputs.
    """
    out = resolved(output, what)
    for flag, path in inputs:
        if path is None or str(path) == "" or not os.path.lexists(path):
            continue
        inp = resolved(path, f"input {flag}")
        if out == inp or _same_file(output, path):
            raise MemslamError(f"{output}: the {what} is the input {flag} {path}: choose another name "
                               "(--force replaces outputs, never inputs)")
        if folder and inp.is_relative_to(out):
            raise MemslamError(f"{output}: the {what} holds the input {flag} {path}: writing it would replace "
                               "the input; choose another folder")
        if out.is_relative_to(inp) and inp.is_dir():
            raise MemslamError(f"{output}: the {what} lies inside the input {flag} {path}: writing there would "
                               "change the input; choose a path outside it")


# ---------------------------------------------------------------------------------------
# Budgets: an estimate of the request against the machine and a --max-* limit
# ---------------------------------------------------------------------------------------

def format_bytes(n: float) -> str:
    """``31997050880`` -> ``"29.8 GiB"``."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"  # pragma: no cover


def format_seconds(s: float) -> str:
    """``5400`` -> ``"1.5 h"``."""
    if not math.isfinite(s):
        return "forever"
    if s < 120:
        return f"{s:.3g} s"
    if s < 2 * 3600:
        return f"{s / 60:.3g} min"
    if s < 3 * 86400:
        return f"{s / 3600:.3g} h"
    if s < 3 * 365 * 86400:
        return f"{s / 86400:.3g} days"
    return f"{s / (365.25 * 86400):.3g} years"


def memory_total_bytes() -> int:
    """The machine's physical memory (bytes)."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) * 1024
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):  # pragma: no cover - no way to tell: no limit from the machine
        return 2**62


def check_memory(need_bytes: float, what: str, max_gb: float | None = None) -> None:
    """Refuse ``what`` if its estimated memory exceeds ``--max-memory-gb`` or the machine's."""
    total = memory_total_bytes()
    if max_gb is not None and need_bytes > max_gb * 2**30:
        raise ParameterError(f"{what} needs about {format_bytes(need_bytes)} of memory, more than "
                             f"--max-memory-gb {max_gb:g}")
    if not need_bytes <= total:
        raise ParameterError(f"{what} needs about {format_bytes(need_bytes)} of memory, more than this "
                             f"machine has ({format_bytes(total)})")


def check_disk(need_bytes: float, folder: str | os.PathLike, what: str) -> None:
    """Refuse ``what`` if its estimated output does not fit on the disk of ``folder``."""
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return
    if not need_bytes <= free:
        raise ParameterError(f"{what} writes about {format_bytes(need_bytes)}, more than the "
                             f"{format_bytes(free)} free in {folder}")


def check_time(need_s: float, what: str, max_hours: float | None = None) -> None:
    """Refuse ``what`` if its estimated run time exceeds ``--max-hours``."""
    if max_hours is not None and not need_s <= max_hours * 3600:
        raise ParameterError(f"{what} takes about {format_seconds(need_s)} on this machine, more than "
                             f"--max-hours {max_hours:g}")
