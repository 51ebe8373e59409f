"""Atomic output: files and whole folders.

Results are written to a temporary file (or folder) beside the destination and moved
into place with :func:`os.replace`, so a reader (or a killed run) never sees half a file
or a half-written folder. The rules every writer of memslam follows:

- a folder memslam writes holds a marker file, :data:`MARKER` (``.memslam``), and an
  existing non-empty folder is replaced (as a whole) only if it carries the marker: a
  folder memslam did not write is never deleted;
- SIGTERM cleans up like SIGINT: inside :func:`atomic_path` and :func:`atomic_dir` (and
  for a whole command, :func:`hwsim.cliargs.run_command`) it raises :class:`~hwsim.errors.Terminated`,
  a ``KeyboardInterrupt``, so the temporary file or folder is removed;
- created files and folders follow the umask (``tempfile`` alone would make them 0600
  and 0700);
- a write the file system refuses (a full disk, a quota, a read-only file system) is one
  line naming the destination, :func:`write_error`, never the temporary's name.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import shutil
import signal
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterator

from .errors import MemslamError, Terminated

__all__ = ["MARKER", "atomic_path", "atomic_write_text", "atomic_write_bytes", "atomic_dir", "is_memslam_folder",
           "terminate_as_interrupt", "dumps_json", "write_error", "file_mode", "folder_mode", "check_replaceable_folder"]

#: the file that marks a folder as written by memslam (what ``--force`` may replace)
MARKER = ".memslam"


def _umask() -> int:
    """The process's umask (read without changing it where the kernel tells it)."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    mask = os.umask(0o022)  # pragma: no cover - kernels without /proc/self/status
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode a new file gets under the umask (0o666 & ~umask)."""
    return 0o666 & ~_umask()


def folder_mode() -> int:
    """The mode a new folder gets under the umask (0o777 & ~umask)."""
    return 0o777 & ~_umask()


def _raise_terminated(signum, frame):  # noqa: ARG001 - the signal handler's signature
    raise Terminated()


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`~hwsim.errors.Terminated` (a KeyboardInterrupt).

    Only in the main thread and only while nobody else handles SIGTERM; otherwise a no-op.
    """
    if threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _parent(dest: Path) -> Path:
    return dest.parent if str(dest.parent) else Path(".")


#: the errors of a write the file system refuses: a full disk, a quota, a file too large,
#: an I/O error, a read-only file system
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO, errno.EROFS})


def write_error(exc: OSError, path: str | os.PathLike, error: type[MemslamError] = MemslamError) -> MemslamError:
    """A refused write (``exc``, e.g. "No space left on device") as one line naming ``path``
    (an ``error``: callers pass their layer's)."""
    return error(f"{path}: cannot write it: {exc.strerror or exc}"
                 + (" (the disk is full)" if exc.errno == errno.ENOSPC else ""))


def _renamed(exc: BaseException, tmp: Path, dest: Path, error: type[MemslamError]) -> BaseException | None:
    """What a writer's error inside the temporary folder ``tmp`` says of ``dest``: a refused
    write names the file where it would have been, a memslam error that names a file of
    ``tmp`` names it under ``dest``; None: raise ``exc`` as it is."""
    if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:
        where = dest
        if exc.filename:
            with contextlib.suppress(ValueError):
                where = dest / Path(os.fsdecode(exc.filename)).relative_to(tmp)
        return write_error(exc, where, error)
    if isinstance(exc, MemslamError) and str(tmp) in str(exc):
        return type(exc)(str(exc).replace(str(tmp), str(dest)))
    return None


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it onto ``path`` on success.

    On an exception, SIGINT or SIGTERM the temporary file is removed and ``path`` is left
    untouched. ``suffix`` defaults to the suffix of ``path`` (some writers, e.g.
    matplotlib, choose the format from it).
    """
    dest = Path(path)
    parent = _parent(dest)
    if not parent.is_dir():
        raise MemslamError(f"{dest}: folder {parent} does not exist")
    if dest.is_dir():
        raise MemslamError(f"{dest}: is a folder, expected a file name")
    with terminate_as_interrupt():
        try:
            fd, tmp_name = tempfile.mkstemp(
                prefix=f".{dest.name}.", suffix=suffix if suffix is not None else ".tmp" + dest.suffix,
                dir=parent)
        except OSError as exc:
            raise MemslamError(f"{dest}: cannot write into {parent}: {exc.strerror}") from None
        tmp = Path(tmp_name)
        try:
            os.fchmod(fd, file_mode())
            os.close(fd)
            yield tmp
            os.replace(tmp, dest)
        except BaseException as exc:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:
                raise write_error(exc, dest) from None
            raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically and return the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def is_memslam_folder(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a folder that carries memslam's :data:`MARKER`."""
    return (Path(path) / MARKER).is_file()


def check_replaceable_folder(dest: Path, replace: bool, error: type[MemslamError], *, how: str, refused: str) -> None:
    """``dest`` is no file, and a non-empty folder there is replaced only with ``replace``
    (``how`` says how to ask for it) and only if memslam wrote it (``refused`` says what
    then happens); else ``error``."""
    if dest.exists() and not dest.is_dir():
        raise error(f"{dest}: exists and is not a folder")
    if dest.is_dir() and any(dest.iterdir()):
        if not replace:
            raise error(f"{dest}: folder exists and is not empty ({how})")
        if not is_memslam_folder(dest):
            raise error(f"{dest}: folder was not written by memslam (no {MARKER} file in it), so {refused}")


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, overwrite: bool = False, *,
               error: type[MemslamError] = MemslamError, kind: str = "output") -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; rename it onto ``path`` on success.

    The folder gets the :data:`MARKER` file (naming ``kind``, e.g. "dataset"). An existing
    non-empty folder is replaced only with ``overwrite`` and only if it carries the
    marker, and then as a whole; on an exception, SIGINT or SIGTERM the temporary folder
    is removed and ``path`` is left as it was. Problems with ``path`` raise ``error`` (a
    :class:`MemslamError`; callers pass their layer's).
    """
    dest = Path(path)
    parent = _parent(dest)
    if not parent.is_dir():
        raise error(f"{dest}: folder {parent} does not exist")
    check_replaceable_folder(dest, overwrite, error, how="overwrite=True replaces it",
                             refused="it is not replaced: move it away or choose another name")
    with terminate_as_interrupt():
        try:
            tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".tmp", dir=parent))
        except OSError as exc:
            raise error(f"{dest}: cannot write into {parent}: {exc.strerror}") from None
        try:
            os.chmod(tmp, folder_mode())
            (tmp / MARKER).write_text(f"memslam {kind} folder: `--force` replaces it as a whole\n", encoding="utf-8")
            yield tmp
            if dest.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".old", dir=parent))
                os.replace(dest, old / "d")
                os.replace(tmp, dest)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, dest)
        except BaseException as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            said = _renamed(exc, tmp, dest, error)
            if said is not None:
                raise said from None
            raise


def _finite(value: Any, where: str) -> Any:
    """A JSON-ready copy in which a non-finite float is an error naming ``where``."""
    if isinstance(value, dict):
        return {k: _finite(v, f"{where}.{k}" if where else str(k)) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, float) and not math.isfinite(value):
        raise MemslamError(f"{where or 'value'} = {value!r} is not a finite number (JSON has no NaN or Infinity)")
    return value


def dumps_json(doc: Any, what: str = "", *, nan_as_null: bool = False, **kwargs: Any) -> str:
    """``doc`` as valid JSON text (no NaN or Infinity tokens).

    A non-finite float is written as null with ``nan_as_null``, else it is an error that
    names its key (prefixed by ``what``).
    """
    if nan_as_null:
        doc = _nulls(doc)
    else:
        doc = _finite(doc, what)
    return json.dumps(doc, allow_nan=False, **kwargs)


def _nulls(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _nulls(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_nulls(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
