"""The append-safe results store of repeated runs (``slam stats``, ``slam sweep``).

A folder holds ``runs.jsonl``, one JSON object per finished run, one line each::

    {"format": 1, "run_id": "3f2a...", "params": {...}, "metrics": {...}, "counters": {...},
     "memslam_version": "0.1.0"}

A run is identified by its parameters (trajectory, seed, config overrides, dataset-level
axes): ``run_id`` is the SHA-256 of their canonical JSON (sorted keys), so the same
parameters in any order are the same run. A record is appended as one ``write`` of the
whole line, then flushed and fsync'ed before the next run is recorded: a killed sweep
loses at most the runs still in flight, and a rerun skips every run already in the file.

The store never rewrites ``runs.jsonl``. A line that is not a complete record (a torn
last line after a power cut, an edited file) stops every command with a one-line error
naming the line, and the file is left as it is for the user to repair. Two commands on
one folder at the same time are refused (an exclusive ``flock`` on ``.runs.lock``).

``runs.parquet`` is derived: one row per record (every metric, the energy per profile,
the parameters flattened as ``param.<name>``), rewritten atomically from the JSON lines.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

from hwsim.support import write_error

from .errors import InputError

__all__ = ["RunStore", "run_id", "canonical_json", "FORMAT", "RECORDS_FILE", "PARQUET_FILE"]

FORMAT = 1
RECORDS_FILE = "runs.jsonl"
PARQUET_FILE = "runs.parquet"
LOCK_FILE = ".runs.lock"


def _plain(value: Any) -> Any:
    """JSON-ready copy: tuples become lists, numpy scalars numbers, non-finite floats None."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):   # numpy scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def canonical_json(params: Mapping[str, Any]) -> str:
    """The parameters as canonical JSON (sorted keys, no spaces): what identifies a run."""
    return json.dumps(_plain(params), sort_keys=True, separators=(",", ":"), allow_nan=False)


def run_id(params: Mapping[str, Any]) -> str:
    """The identity of a run: SHA-256 (first 16 hex digits) of its canonical parameters."""
    return hashlib.sha256(canonical_json(params).encode("utf-8")).hexdigest()[:16]


class RunStore:
    """The records in ``folder/runs.jsonl``; see the module docstring.

    Use as a context manager to hold the folder's lock while appending.
    """

    def __init__(self, folder: str | os.PathLike, create: bool = True) -> None:
        from hwsim.support import MARKER, folder_mode, is_memslam_folder

        self.folder = Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise InputError(f"{self.folder}: exists and is not a folder")
        if not self.folder.is_dir():
            parent = self.folder.parent if str(self.folder.parent) else Path(".")
            if not create or not parent.is_dir():
                raise InputError(f"{self.folder}: folder does not exist"
                                 + (f" (nor its parent {parent})" if create else ""))
            self.folder.mkdir(mode=folder_mode())
        elif (any(self.folder.iterdir()) and not is_memslam_folder(self.folder)
              and not (self.folder / RECORDS_FILE).is_file()):
            raise InputError(f"{self.folder}: folder is not empty and is not a results folder of slam stats or "
                             f"slam sweep (no {MARKER} or {RECORDS_FILE} in it): choose a new or empty folder")
        if create and not is_memslam_folder(self.folder):
            with contextlib.suppress(OSError):   # a read-only folder is still read
                (self.folder / MARKER).write_text("memslam results folder: runs.jsonl is appended to, never "
                                                 "replaced\n", encoding="utf-8")
        self.path = self.folder / RECORDS_FILE
        self._lock_fd: int | None = None
        self._records: dict[str, dict] = {}
        self._load()

    # -- reading -----------------------------------------------------------------------

    def _load(self) -> None:
        self._records = {}
        if not self.path.exists():
            return
        try:
            data = self.path.read_bytes()
        except OSError as exc:
            raise InputError(f"{self.path}: cannot read ({exc.strerror})") from None
        lines = data.split(b"\n")
        for no, raw in enumerate(lines, start=1):
            if not raw.strip():
                continue
            where = f"{self.path}:{no}"
            torn = no == len(lines) and not data.endswith(b"\n")
            try:
                rec = json.loads(raw.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError):
                what = "an incomplete last line (a write was cut short)" if torn else "not a JSON record"
                raise InputError(f"{where}: corrupt results file, {what}; it is left untouched: "
                                 f"repair or move it, then run again") from None
            problem = self._check(rec)
            if problem:
                raise InputError(f"{where}: corrupt results file, {problem}; it is left untouched: "
                                 f"repair or move it, then run again")
            if rec["run_id"] in self._records:
                raise InputError(f"{where}: corrupt results file, run {rec['run_id']} recorded twice; "
                                 f"it is left untouched: repair or move it, then run again")
            self._records[rec["run_id"]] = rec

    @staticmethod
    def _check(rec: Any) -> str:
        if not isinstance(rec, dict):
            return "a line is not a JSON object"
        if rec.get("format") != FORMAT:
            return f"unknown record format {rec.get('format')!r} (expected {FORMAT})"
        for key, kind in (("run_id", str), ("params", dict), ("metrics", dict)):
            if not isinstance(rec.get(key), kind):
                return f"record without a valid {key!r}"
        if run_id(rec["params"]) != rec["run_id"]:
            return f"run_id {rec['run_id']} does not match its parameters"
        return ""

    def __len__(self) -> int:
        return len(self._records)

    def __contains__(self, rid: str) -> bool:
        return rid in self._records

    def get(self, rid: str) -> dict | None:
        return self._records.get(rid)

    def records(self, ids: Iterable[str] | None = None) -> list[dict]:
        """Records in file order, or those of ``ids`` (in that order; missing ids skipped)."""
        if ids is None:
            return list(self._records.values())
        return [self._records[i] for i in ids if i in self._records]

    # -- writing -----------------------------------------------------------------------

    def __enter__(self) -> "RunStore":
        self.lock()
        return self

    def __exit__(self, *exc) -> None:
        self.unlock()

    def lock(self) -> None:
        """Take the folder's exclusive lock (refused while another command holds it)."""
        if self._lock_fd is not None:
            return
        fd = os.open(self.folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise InputError(f"{self.folder}: another slam stats/sweep is writing to this folder") from None
        self._lock_fd = fd
        self._load()   # what the other command may have added before it let go

    def unlock(self) -> None:
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    def append(self, params: Mapping[str, Any], result: Mapping[str, Any]) -> dict:
        """Record one finished run (``result`` has ``metrics`` and optionally ``counters``).

        The line is written with one ``write`` on an ``O_APPEND`` descriptor, then fsync'ed.
        A run already recorded is not written again (its record is returned).
        """
        rid = run_id(params)
        if rid in self._records:
            return self._records[rid]
        rec = {"format": FORMAT, "run_id": rid, "params": _plain(params),
               "metrics": _plain(result.get("metrics", {})), "counters": _plain(result.get("counters"))}
        rec["memslam_version"] = _version()
        line = (json.dumps(rec, sort_keys=True, separators=(",", ":"), allow_nan=False) + "\n").encode("utf-8")
        self._ensure_newline_at_end()
        created = not self.path.exists()
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)   # the umask applies
        except OSError as exc:
            raise write_error(exc, self.path) from None
        size = os.fstat(fd).st_size
        try:
            view = memoryview(line)
            while view:                   # a regular file takes it in one write; loop for safety
                n = os.write(fd, view)
                view = view[n:]
            os.fsync(fd)
        except OSError as exc:            # a full disk: no torn line is left, the file is named
            with contextlib.suppress(OSError):
                os.ftruncate(fd, size)
            raise write_error(exc, self.path) from None
        finally:
            os.close(fd)
        if created:                       # the new file's directory entry is durable too
            dfd = os.open(self.folder, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        self._records[rid] = rec
        return rec

    def _ensure_newline_at_end(self) -> None:
        """Refuse to append after a torn last line (which :meth:`_load` would have named)."""
        try:
            size = self.path.stat().st_size
        except FileNotFoundError:
            return
        if size:
            with self.path.open("rb") as fh:
                fh.seek(size - 1)
                if fh.read(1) != b"\n":
                    raise InputError(f"{self.path}: corrupt results file, an incomplete last line; "
                                     f"it is left untouched: repair or move it, then run again")

    # -- the derived table ---------------------------------------------------------------

    def write_parquet(self, profiles: Iterable[str] = ()) -> Path:
        """Rewrite ``runs.parquet`` (atomically) from every record; returns its path."""
        from hwsim.support import atomic_path

        frame = records_frame(self.records(), profiles)
        out = self.folder / PARQUET_FILE
        with atomic_path(out, suffix=".parquet") as tmp:
            frame.to_parquet(tmp, engine="pyarrow", index=False)
        return out


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("memslam")
    except Exception:  # pragma: no cover - not installed as a package
        return "unknown"


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, Mapping):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, list):
        out[prefix] = json.dumps(value)
    else:
        out[prefix] = value


def record_energy_j(rec: Mapping[str, Any], profile) -> float:
    """Total energy (J) of a record's counters on a hardware profile (a name, a TOML path
    or a :class:`hwsim.Profile`); NaN for a record without counters."""
    from hwsim import Profile, counters_from_dict, energy_report, load_profile

    if not rec.get("counters"):
        return math.nan
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    counters = counters_from_dict(rec["counters"], f"run {rec.get('run_id')}")
    return float(energy_report(counters, prof).total_energy_j)


def records_frame(records: list[dict], profiles: Iterable[str] = ()):
    """One row per record: run_id, every metric, ``energy_j.<profile>``, ``param.<name>``.

    ``seed`` and ``trajectory`` are columns of their own (they are parameters of every run).
    """
    import pandas as pd

    from hwsim import load_profile

    profiles = {name: load_profile(name) for name in profiles}
    rows = []
    for rec in records:
        row: dict[str, Any] = {"run_id": rec["run_id"], "seed": rec["params"].get("seed"),
                               "trajectory": rec["params"].get("trajectory")}
        for k, v in rec["metrics"].items():
            if isinstance(v, (int, float, str, bool)) or v is None:
                row[k] = v
        for name, prof in profiles.items():
            row[f"energy_j.{name}"] = record_energy_j(rec, prof)
        params: dict[str, Any] = {}
        _flatten("", {k: v for k, v in rec["params"].items() if k not in ("seed", "trajectory")}, params)
        for k, v in params.items():
            row[f"param.{k}"] = v
        rows.append(row)
    frame = pd.DataFrame(rows)
    if frame.empty:
        frame = pd.DataFrame(columns=["run_id", "seed", "trajectory"])
    # a column mixing numbers and text (e.g. a parameter that is a number in one run and a
    # string in another) cannot be one Parquet type: store such columns as text
    for col in frame.columns:
        kinds = {type(v) for v in frame[col] if v is not None and not (isinstance(v, float) and math.isnan(v))}
        if str in kinds and len(kinds) > 1:
            frame[col] = frame[col].map(lambda v: None if v is None else str(v))
    return frame


@contextlib.contextmanager
def opened(folder: str | os.PathLike) -> Iterator[RunStore]:
    """A locked :class:`RunStore` of ``folder`` (created if missing)."""
    store = RunStore(folder)
    with store:
        yield store
