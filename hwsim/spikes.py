"""Spike trains that drive crossbar rows: seeded random trains, CSV files, per-step counts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import MemslamError, ParameterError, StimulusError
from .guard import csv_records, read_text, shown_value
from .params import check_number

__all__ = ["random_spike_train", "read_spike_csv", "spike_steps", "read_input_text"]


def random_spike_train(n_rows: int, duration_s: float, dt_s: float, rate_hz: float, seed: int
                       ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Seeded random spikes on the step grid: each row spikes in a step with p = rate dt."""
    check_number(duration_s, "duration_s", positive=True)
    if not (0 <= rate_hz * dt_s <= 1):
        raise ParameterError(f"rate_hz * dt_s must be in [0, 1], got {rate_hz * dt_s!r}")
    n_steps = int(round(duration_s / dt_s))
    rng = np.random.default_rng(seed)
    hit = rng.random((n_steps, n_rows)) < rate_hz * dt_s
    k, r = np.nonzero(hit)
    return k * dt_s, r.astype(np.int64)


def read_input_text(path: str | Path, what: str) -> str:
    """The UTF-8 text of a stimulus input (a regular file, never a FIFO, of bounded size:
    :func:`hwsim.guard.read_text`); a missing or unreadable file is a StimulusError naming ``what``."""
    try:
        return read_text(path, what)
    except MemslamError as exc:
        raise StimulusError(str(exc)) from None


def read_spike_csv(path: str | Path, n_rows: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Spikes from a CSV of ``time_s,row`` (header optional), times non-decreasing."""
    p = Path(path)
    text = read_input_text(p, "spike file")
    times, rows = [], []
    try:
        records = csv_records(text, p)
    except MemslamError as exc:
        raise StimulusError(str(exc)) from None
    for lineno, rec in records:
        if not rec or all(not c.strip() for c in rec):
            continue
        if lineno == 1 and rec[0].strip().lower() == "time_s":
            continue
        if len(rec) != 2:
            raise StimulusError(f"{p}:{lineno}: expected two fields time_s,row, got {len(rec)}")
        if len(rec[1].strip()) > 18:   # more digits than any row index (and than int() reads)
            raise StimulusError(f"{p}:{lineno}: row {shown_value(rec[1].strip())} is no row index")
        try:
            t, r = float(rec[0]), int(rec[1])
        except ValueError:
            raise StimulusError(f"{p}:{lineno}: not a number pair: {','.join(rec)[:60]!r}") from None
        if not math.isfinite(t) or t < 0:
            raise StimulusError(f"{p}:{lineno}: spike time must be finite and >= 0, got {rec[0]!r}")
        if not 0 <= r < n_rows:
            raise StimulusError(f"{p}:{lineno}: row {r} out of range 0..{n_rows - 1}")
        if times and t < times[-1]:
            raise StimulusError(f"{p}:{lineno}: non-monotonic spike times ({t:g} s after {times[-1]:g} s)")
        times.append(t)
        rows.append(r)
    if not times:
        raise StimulusError(f"{p}: no spikes in the file")
    return np.asarray(times, dtype=np.float64), np.asarray(rows, dtype=np.int64)


def spike_steps(times_s: ArrayLike, rows: ArrayLike, n_rows: int, n_steps: int, dt_s: float
                ) -> NDArray[np.int64]:
    """Spike counts per (step, row); every time must sit on the step grid."""
    t = np.asarray(times_s, dtype=np.float64)
    k = np.rint(t / dt_s).astype(np.int64)
    if np.any(np.abs(k * dt_s - t) > 1e-9 * dt_s + 1e-15):
        raise StimulusError("spike times must lie on the step grid (multiples of dt_s) for the behavioural tile")
    out = np.zeros((n_steps, n_rows), dtype=np.int64)
    keep = k < n_steps
    np.add.at(out, (k[keep], np.asarray(rows)[keep]), 1)
    return out
