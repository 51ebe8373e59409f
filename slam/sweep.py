"""Robustness sweeps: RMSE, loop closures and energy against one parameter (``slam sweep``).

The paper left its robustness analysis pending; memslam can change the devices. A sweep
flies one trajectory with ``seeds`` seeds at every value of one axis, through the same
Dask path and the same resumable results store as ``slam stats`` (:mod:`slam.runs`,
:mod:`slam.runstore`), and writes, per axis, ``sweep_<axis>.csv`` (per value: RMSE, closures,
energy and the medians of the pose-cell metrics, :data:`POSE_CELL_COLUMNS`) and ``sweep_<axis>.png``.

Axes (the name given to ``--axis``):

- ``TABLE.KEY``: any key of the Rat-SLAM config, applied through
  :func:`slam.run_config.ratslam_config_from_mapping` as ``{TABLE: {KEY: value}}`` on top of the base
  ``--config``: e.g. ``pose_cells_xyz.exc_current_a``, and whatever tables the config has
  (device variability, stuck-at faults, read disturb, neuron and memristor parameters):
  an unknown table or key is refused by name before any run starts.
- ``simulation.TABLE.KEY``: a key of the simulated flight (``[imu]``, ``[gps]``,
  ``[camera]``, ``[flight]``, ``[world]``...); a number given for a 3-vector applies to all
  three axes (e.g. ``simulation.gps.position_drift_m``).
- ``noise_scale``: every noise and drift of the IMU and GPS times the value
  (:mod:`slam.runs`); 1 is Hector's, 0 noise-free.
- ``flight_fraction``: the first fraction of the flight's duration (:mod:`slam.runs`).

Values are TOML literals separated by commas (``0.5,1,2`` or ``"euler","exact"``).

The nominal run of each seed is the base configuration with the axis left alone (for
``noise_scale`` and ``flight_fraction``, the value 1); it is run too if no value of the
grid is the default. **The SLAM breaks** at a value where the median RMSE over the seeds
is more than ``break_factor`` (default 2) times the nominal median RMSE, or where its pose
cells close loops wrongly or miss them (docs/design.md#pose-cell-metrics): the median
closure precision under ``min_precision`` (default 0.8), or the median closure recall under
``min_recall_fraction`` (default 1/2) of the nominal's. The table's ``broken_by`` names
which criteria a value broke ("rmse", "precision", "recall"). The plot marks the first
broken value on each side of the nominal, walking away from it along the axis (in the
order given, for values that are not numbers).
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from hwsim import load_profile
from hwsim.support import ParameterError, atomic_path

from .config_file import split_config
from .errors import InputError
from .runs import RunFunction, normalise_params, ratslam_config, run_many, simulation_config
from .runstore import RunStore, record_energy_j, run_id

__all__ = ["Axis", "parse_axis", "parse_values", "sweep_params", "summarise", "broken_by", "find_breaks", "plot_sweep",
           "SweepResult", "run_sweep", "DATASET_AXES", "POSE_CELL_COLUMNS"]

DATASET_AXES = ("noise_scale", "flight_fraction")
#: the pose-cell metrics a sweep's table gives as the median over a value's runs (``<key>_median``;
#: NaN where no run has it, e.g. no closure or no hover; docs/design.md#pose-cell-metrics)
POSE_CELL_COLUMNS = ("closure_precision", "closure_recall", "packet_error_median_cells", "packet_error_p95_cells",
                     "packet_heading_error_p95_cells", "hover_drift_cells_per_min", "false_closures",
                     "split_frames", "silent_steps")
_NO_DEFAULT = object()


@dataclass(frozen=True)
class Axis:
    """One sweep axis: its name, kind ("dataset", "config" or "simulation") and path."""

    name: str
    kind: str
    path: tuple[str, ...]

    @property
    def slug(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", self.name)


def parse_axis(name: str) -> Axis:
    """An :class:`Axis` from ``--axis`` (see the module docstring for the names)."""
    text = str(name).strip()
    if text in DATASET_AXES:
        return Axis(text, "dataset", (text,))
    parts = text.split(".")
    if any(not p for p in parts):
        raise InputError(f"--axis {name!r}: expected TABLE.KEY, simulation.TABLE.KEY, "
                         f"{' or '.join(DATASET_AXES)}")
    if parts[0] == "simulation":
        if len(parts) != 3:
            raise InputError(f"--axis {name!r}: expected simulation.TABLE.KEY (e.g. simulation.imu.rate_hz)")
        return Axis(text, "simulation", tuple(parts[1:]))
    if len(parts) != 2:
        raise InputError(f"--axis {name!r}: expected TABLE.KEY (e.g. pose_cells_xyz.exc_current_a), "
                         f"simulation.TABLE.KEY, {' or '.join(DATASET_AXES)}")
    return Axis(text, "config", tuple(parts))


def _split_top_level(text: str) -> list[str]:
    out, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = ""
            continue
        if ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur))
    return [s.strip() for s in out]


def parse_values(values: str | Sequence[Any]) -> list[Any]:
    """The grid of ``--values``: TOML literals separated by commas; a bare word is a string."""
    if not isinstance(values, str):
        items = list(values)
    else:
        items = []
        for token in _split_top_level(values):
            if not token:
                raise InputError(f"--values {values!r}: an empty value")
            try:
                items.append(tomllib.loads(f"v = {token}")["v"])
            except tomllib.TOMLDecodeError:
                if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_-]*", token):
                    items.append(token)
                else:
                    raise InputError(f"--values: cannot read {token!r} (numbers, true/false, \"text\", [lists])") from None
    if not items:
        raise InputError("--values: give at least one value")
    keys = [repr(v) for v in items]
    if len(set(keys)) != len(keys):
        raise InputError(f"--values: a value is given twice ({values})")
    return items


def _default_of(axis: Axis, base: Mapping[str, Any]) -> Any:
    """The axis's value in the base run (``_NO_DEFAULT`` if it has none we can read)."""
    if axis.kind == "dataset":
        return 1.0
    try:
        if axis.kind == "config":
            obj = getattr(ratslam_config(base), axis.path[0])
            return getattr(obj, axis.path[1])
        sim = simulation_config(base)
        return getattr(getattr(sim, axis.path[0]), axis.path[1])
    except (AttributeError, ParameterError):
        return _NO_DEFAULT


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, tuple):
        a = list(a)
    if isinstance(b, tuple):
        b = list(b)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) \
            and not isinstance(b, bool):
        return float(a) == float(b)
    return a == b


def _with_value(axis: Axis, base: Mapping[str, Any], value: Any, default: Any) -> dict:
    p = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in base.items()}
    if axis.kind == "dataset":
        p[axis.path[0]] = value
        return normalise_params(p)
    if default is not _NO_DEFAULT and isinstance(default, tuple) and isinstance(value, (int, float)) \
            and not isinstance(value, bool):
        value = [value] * len(default)   # a number for a vector: every component
    if default is not _NO_DEFAULT and _same(value, default):
        return normalise_params(p)       # the default itself: the nominal run, no override
    where = "config" if axis.kind == "config" else "simulation"
    table, key = axis.path
    tables = {k: dict(v) for k, v in p[where].items()}
    tables[table] = {**tables.get(table, {}), key: value}
    p[where] = tables
    return normalise_params(p)


def sweep_params(axis: Axis, values: Sequence[Any], seeds: int, trajectory: str, seed0: int = 0,
                 config: Mapping[str, Any] | None = None) -> tuple[list[dict], list[tuple[Any, list[dict]]], list[dict]]:
    """The runs of a sweep: (all runs, [(value, its runs)], the nominal runs)."""
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise InputError(f"--seeds must be an integer >= 1, got {seeds!r}")
    if isinstance(seed0, bool) or not isinstance(seed0, int) or seed0 < 0:
        raise InputError(f"--seed0 must be an integer >= 0, got {seed0!r}")
    cfg, sim = split_config(config)
    bases = [normalise_params({"trajectory": trajectory, "seed": seed0 + k, "config": cfg, "simulation": sim})
             for k in range(seeds)]
    default = _default_of(axis, bases[0])
    if axis.kind == "dataset":
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InputError(f"--axis {axis.name}: values must be numbers, got {v!r}")
    grid = [(v, [_with_value(axis, b, v, default) for b in bases]) for v in values]
    all_runs, seen = [], set()
    for _, runs in grid:
        for p in runs:
            rid = run_id(p)
            if rid not in seen:
                seen.add(rid)
                all_runs.append(p)
    for b in bases:
        if run_id(b) not in seen:
            seen.add(run_id(b))
            all_runs.append(b)
    return all_runs, grid, bases


def _json_value(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _numbers(recs: list[dict], key: str) -> list[float]:
    """The records' metric ``key`` where it is a number (not None, absent in a silent run)."""
    return [r["metrics"][key] for r in recs if isinstance(r["metrics"].get(key), (int, float))]


def broken_by(row: Mapping[str, Any], nominal: Mapping[str, Any], break_factor: float = 2.0,
              min_precision: float = 0.8, min_recall_fraction: float = 0.5) -> list[str]:
    """The break criteria (module docstring) a sweep value's ``row`` meets against the
    ``nominal`` row: "rmse" (median RMSE above break_factor x the nominal's; a value whose
    runs all fell silent has an infinite RMSE), "precision" (median closure precision below
    min_precision, where the value's runs closed loops) and "recall" (median closure recall
    below min_recall_fraction x the nominal's, where the nominal's is a positive number)."""
    def number(r: Mapping[str, Any], key: str) -> float:
        v = r.get(key)
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan

    out = []
    threshold = break_factor * number(nominal, "rmse_median_m")
    if math.isfinite(threshold) and number(row, "rmse_median_m") > threshold:
        out.append("rmse")
    if number(row, "closure_precision_median") < min_precision:   # NaN (no closure) compares False
        out.append("precision")
    recall0 = number(nominal, "closure_recall_median")
    if recall0 > 0 and not number(row, "closure_recall_median") >= min_recall_fraction * recall0:
        out.append("recall")
    return out


def summarise(axis: Axis, grid, nominal_runs, store: RunStore, profiles: Sequence[str] = ("memristive-paper",),
              break_factor: float = 2.0, min_precision: float = 0.8, min_recall_fraction: float = 0.5):
    """The per-value table of a sweep (a pandas DataFrame), with ``broken`` and ``broken_by``
    (:func:`broken_by`) per value."""
    import pandas as pd

    profs = {name: load_profile(name) for name in profiles}

    def agg(runs: list[dict]) -> dict[str, Any]:
        recs = store.records([run_id(p) for p in runs])
        # a run whose pose cells fell silent has no estimate: it counts as infinitely wrong
        rmse = np.array([r["metrics"]["rmse_m"] if r["metrics"].get("rmse_m") is not None else math.inf
                         for r in recs], float)
        row = {"n": len(recs), "silent": int(np.count_nonzero(np.isinf(rmse))),
               "rmse_median_m": float(np.median(rmse)) if rmse.size else math.nan,
               "rmse_mean_m": float(rmse.mean()) if rmse.size else math.nan,
               "rmse_std_m": float(rmse.std(ddof=1)) if rmse.size > 1 and np.all(np.isfinite(rmse)) else math.nan,
               "rmse_min_m": float(rmse.min()) if rmse.size else math.nan,
               "rmse_max_m": float(rmse.max()) if rmse.size else math.nan}
        vals = _numbers(recs, "odometry_rmse_m")
        row["odometry_rmse_median_m"] = float(np.median(vals)) if vals else math.nan
        for key in ("loop_closures", "experiences"):
            vals = _numbers(recs, key)
            row[f"{key}_mean"] = float(np.mean(vals)) if vals else math.nan
        for key in POSE_CELL_COLUMNS:
            vals = _numbers(recs, key)
            row[f"{key}_median"] = float(np.median(vals)) if vals else math.nan
        for name, prof in profs.items():
            e = [record_energy_j(r, prof) for r in recs]
            e = [x for x in e if math.isfinite(x)]
            row[f"energy_median_j.{name}"] = float(np.median(e)) if e else math.nan
        row["rmse_all_m"] = rmse.tolist()
        row["loop_closures_all"] = [r["metrics"].get("loop_closures", math.nan) for r in recs]
        row["energy_all_j"] = [record_energy_j(r, next(iter(profs.values()))) for r in recs] if profs else []
        return row

    nominal = agg(nominal_runs)
    nominal_ids = {run_id(p) for p in nominal_runs}
    rows = []
    for value, runs in grid:
        row = {"axis": axis.name, "value": _json_value(value),
               "nominal": {run_id(p) for p in runs} == nominal_ids, **agg(runs)}
        rows.append(row)
    threshold = break_factor * nominal["rmse_median_m"]
    for row in rows:
        reasons = broken_by(row, nominal, break_factor, min_precision, min_recall_fraction)
        row["broken"], row["broken_by"] = bool(reasons), ",".join(reasons)
    table = pd.DataFrame(rows)
    table.attrs.update(nominal_rmse_median_m=nominal["rmse_median_m"], threshold_m=threshold,
                       break_factor=break_factor, min_precision=min_precision,
                       min_recall_fraction=min_recall_fraction,
                       nominal_closure_recall_median=nominal.get("closure_recall_median", math.nan))
    return table, nominal


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def find_breaks(values: Sequence[Any], broken: Sequence[bool], nominal_value: Any) -> list[Any]:
    """The first broken value on each side of the nominal, walking away from it.

    Numeric axes are walked in numeric order from the nominal value; other axes in the
    order given, from the start (or from the nominal if it is on the grid).
    """
    vals, flags = list(values), list(broken)
    if _numeric(vals) and isinstance(nominal_value, (int, float)) and not isinstance(nominal_value, bool):
        order = sorted(range(len(vals)), key=lambda i: vals[i])
        above = [i for i in order if vals[i] > nominal_value]
        below = [i for i in reversed(order) if vals[i] < nominal_value]
        out = []
        for side in (below, above):
            hit = next((i for i in side if flags[i]), None)
            if hit is not None:
                out.append(vals[hit])
        return out
    start = next((i for i, v in enumerate(vals) if _same(v, nominal_value)), 0)
    hit = next((i for i in range(start, len(vals)) if flags[i]), None)
    return [] if hit is None else [vals[hit]]


def plot_sweep(path, table, axis: Axis, breaks: Sequence[Any], profile: str | None, nominal_value: Any) -> Path:
    """RMSE (each seed and the median), loop closures and energy against the axis, with the
    nominal, the break threshold and the break points marked."""
    from .plots import pyplot, save_figure

    plt = pyplot()
    values = list(table["value"])
    numeric = _numeric(values)
    xs = np.array(values, float) if numeric else np.arange(len(values), dtype=float)
    order = np.argsort(xs)
    log_x = numeric and np.all(xs > 0) and xs.max() / xs.min() >= 100
    positive = xs[xs > 0] if numeric else xs[:0]
    # a grid of decades that starts at 0 (e.g. 0, 1e-10, ..., 1e-4): linear below the smallest
    symlog_x = (numeric and not log_x and np.all(xs >= 0) and positive.size >= 2
                and positive.max() / positive.min() >= 100)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    ax_r, ax_l, ax_e = axes
    finite_all = [y for ys in table["rmse_all_m"] for y in ys if math.isfinite(y)]
    top = 1.15 * max(finite_all) if finite_all else 1.0
    for x, ys in zip(xs, table["rmse_all_m"]):
        ax_r.plot([x] * len(ys), ys, ".", color="tab:blue", alpha=0.5, ms=5)
        n_silent = sum(1 for y in ys if not math.isfinite(y))
        if n_silent:   # no estimate: drawn above the others
            ax_r.plot([x], [top], "x", color="tab:red", ms=8)
            ax_r.annotate(f"{n_silent} silent", (x, top), textcoords="offset points", xytext=(3, -10),
                          color="tab:red", fontsize=7)
    ax_r.plot(xs[order], table["rmse_median_m"].to_numpy()[order], "-o", color="tab:blue", label="median RMSE")
    nominal_rmse = table.attrs.get("nominal_rmse_median_m", math.nan)
    threshold = table.attrs.get("threshold_m", math.nan)
    if math.isfinite(nominal_rmse):
        ax_r.axhline(nominal_rmse, color="k", ls="--", lw=1, label=f"nominal {nominal_rmse:.3g} m")
        ax_r.axhline(threshold, color="tab:red", ls=":", lw=1.2,
                     label=f"breaks: > {table.attrs.get('break_factor', 2):g} x nominal")
    for b in breaks:
        xb = float(b) if numeric else float(values.index(b))
        for ax in axes:
            ax.axvline(xb, color="tab:red", lw=1.5, alpha=0.8)
        ax_r.annotate(f"breaks at {b:g}" if numeric else f"breaks at {b}", (xb, threshold),
                      textcoords="offset points", xytext=(4, 6), color="tab:red", fontsize=8)
    if numeric and isinstance(nominal_value, (int, float)) and not isinstance(nominal_value, bool):
        for ax in axes:
            ax.axvline(float(nominal_value), color="k", ls="--", lw=0.8, alpha=0.5)
    ax_r.set_ylabel("RMSE [m]")
    ax_r.legend(fontsize=7, loc="best")
    for x, ys in zip(xs, table["loop_closures_all"]):
        ax_l.plot([x] * len(ys), ys, ".", color="tab:green", alpha=0.5, ms=5)
    ax_l.plot(xs[order], table["loop_closures_mean"].to_numpy()[order], "-o", color="tab:green")
    ax_l.set_ylabel("loop closures (mean over seeds)")
    col = f"energy_median_j.{profile}" if profile else None
    if col and col in table and np.any(np.isfinite(table[col].to_numpy(float))):
        energy = table[col].to_numpy(float)
        ax_e.plot(xs[order], energy[order], "-o", color="tab:purple", label=profile)
        finite = energy[np.isfinite(energy) & (energy > 0)]
        if finite.size and finite.max() / finite.min() > 10:
            ax_e.set_yscale("log")
        ax_e.legend(fontsize=7, loc="best")
    else:
        ax_e.text(0.5, 0.5, "no counters", ha="center", va="center", transform=ax_e.transAxes)
    ax_e.set_ylabel("energy (median) [J]")
    for ax in axes:
        ax.set_xlabel(axis.name)
        ax.grid(True, alpha=0.3)
        if log_x:
            ax.set_xscale("log")
        elif symlog_x:
            ax.set_xscale("symlog", linthresh=float(positive.min()))
            ax.set_xlim(-0.1 * float(positive.min()), 2.0 * float(positive.max()))
        if not numeric:
            ax.set_xticks(xs)
            ax.set_xticklabels([str(v) for v in values], rotation=30, fontsize=8)
    return save_figure(fig, path, f"sweep of {axis.name}: {int(table['n'].min())} seed(s) per value")


@dataclass
class SweepResult:
    """What :func:`run_sweep` did and wrote."""

    axis: Axis
    table: Any
    breaks: list[Any]
    nominal_value: Any
    new_runs: int
    skipped_runs: int
    paths: dict[str, Path]


def run_sweep(axis: str, values, seeds: int, trajectory: str, out, workers: int | None = None,
              scheduler: str | None = None, seed0: int = 0, config: Mapping[str, Any] | None = None,
              profiles: Sequence[str] = ("memristive-paper",), break_factor: float = 2.0, progress: bool = True,
              run: RunFunction | None = None, connect_timeout_s: float = 10.0, min_precision: float = 0.8,
              min_recall_fraction: float = 0.5) -> SweepResult:
    """A robustness sweep into folder ``out`` (resumable; see the module docstring)."""
    if not (isinstance(break_factor, (int, float)) and math.isfinite(break_factor) and break_factor > 1):
        raise InputError(f"--break-factor must be a number > 1, got {break_factor!r}")
    for name, v in (("--min-precision", min_precision), ("--min-recall-fraction", min_recall_fraction)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
            raise InputError(f"{name} must be a number in [0, 1], got {v!r}")
    profiles = list(profiles) or ["memristive-paper"]
    for name in profiles:
        load_profile(name)            # an unknown profile fails before any run
    ax = parse_axis(axis)
    vals = parse_values(values)
    all_runs, grid, nominal_runs = sweep_params(ax, vals, seeds, trajectory, seed0, config)
    store = RunStore(out)
    with store:
        before = sum(1 for p in all_runs if run_id(p) in store)
        try:
            run_many(all_runs, store, run=run, workers=workers, scheduler=scheduler, progress=progress,
                     desc=f"sweep {ax.name}", connect_timeout_s=connect_timeout_s)
        finally:
            parquet = store.write_parquet(profiles)
        table, _ = summarise(ax, grid, nominal_runs, store, profiles, break_factor, min_precision,
                             min_recall_fraction)
    default = _default_of(ax, nominal_runs[0])
    nominal_value = None if default is _NO_DEFAULT else _json_value(default)
    breaks = find_breaks(list(table["value"]), list(table["broken"]), nominal_value)
    folder = Path(out)
    paths = {"records": store.path, "parquet": parquet, "table": folder / f"sweep_{ax.slug}.csv",
             "plot": folder / f"sweep_{ax.slug}.png"}
    csv = table.drop(columns=["rmse_all_m", "loop_closures_all", "energy_all_j"])
    csv["value"] = csv["value"].map(lambda v: v if isinstance(v, (int, float, str)) else str(v))
    with atomic_path(paths["table"], suffix=".csv") as tmp:
        csv.to_csv(tmp, index=False)
    plot_sweep(paths["plot"], table, ax, breaks, profiles[0], nominal_value)
    return SweepResult(ax, table, breaks, nominal_value, len(all_runs) - before, before, paths)

