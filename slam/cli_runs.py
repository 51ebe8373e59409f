"""The ``slam compare``, ``slam stats`` and ``slam sweep`` commands (thin adapters).

Each parses nothing itself (the parsers are in :mod:`slam.cli`), calls one library
function (:func:`slam.compare.run_compare`, :func:`slam.stats.run_stats`,
:func:`slam.sweep.run_sweep`) and prints its result.
"""

from __future__ import annotations

import argparse
import math

__all__ = ["cmd_compare", "cmd_stats", "cmd_sweep"]



def _or_dash(x: float, width: int) -> str:
    """``x`` with two decimals in ``width`` characters, or "-" where it is NaN (no closure, no revisit)."""
    return f"{x:{width}.2f}" if x == x else f"{'-':>{width}s}"

def cmd_compare(args: argparse.Namespace) -> int:
    """``slam compare``: Rat-SLAM and the GPS+IMU EKF on one flight (Table 3, Figs. 12-13)."""
    from .compare import run_compare
    from .preflight import check_compare

    tables = check_compare(args)
    r = run_compare(args.trajectory, args.out, seed=args.seed, config=tables,
                    overwrite=args.force, progress=not args.no_progress)
    row = r.table3.iloc[0]
    paper = "" if math.isnan(row["paper_rmse_ratslam_m"]) else (
        f" (paper: {row['paper_rmse_ratslam_m']:.2f} m and {row['paper_rmse_ekf_m']:.2f} m)")
    print(f"{r.trajectory} seed {r.seed}: RMSE Rat-SLAM {r.rmse_ratslam_m:.3f} m, EKF {r.rmse_ekf_m:.3f} m"
          f"{paper}, odometry {r.rmse_odometry_m:.3f} m")
    print(f"wrote {args.out}")
    return 0


def cmd_stats(args: argparse.Namespace) -> int:
    """``slam stats``: repetitions with independent seeds; Tables 1 and 2, the box plot."""
    from .preflight import check_stats
    from .stats import run_stats

    tables = check_stats(args)
    r = run_stats(args.trajectory, args.runs, args.out, workers=args.workers, scheduler=args.scheduler,
                  seed0=args.seed0, reference=args.reference, config=tables,
                  progress=not args.no_progress, connect_timeout_s=args.connect_timeout_s)
    t1 = r.table1.set_index("statistic")["value"]
    print(f"{args.trajectory}: {len(r.records)} runs ({r.new_runs} new, {r.skipped_runs} already in {args.out})"
          + (f"; {r.silent_runs} ended with a silent pose-cell network, left out of the tables" if r.silent_runs else ""))
    print(f"  RMSE mean {t1['mean']:.3f} m, median {t1['median']:.3f} m, sd {t1['std']:.3f} m, "
          f"min {t1['min']:.3f} m, max {t1['max']:.3f} m, IQR {t1['iqr']:.3f} m, "
          f"kurtosis {t1['kurtosis']:.2f}, skewness {t1['skewness']:.2f}")
    for _, row in r.table2.iterrows():
        print(f"  {row['label']}: {row['statistic_name']} = {row['statistic']:.3g}, p = {row['p_value']:.3g}"
              + (f" ({row['note']})" if row["note"] else ""))
    for key in ("parquet", "table1", "table2", "boxplot"):
        print(f"wrote {r.paths[key]}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """``slam sweep``: RMSE, loop closures and energy against one axis."""
    from .preflight import check_sweep
    from .sweep import run_sweep

    tables = check_sweep(args)
    profiles = args.profile or ["memristive-paper"]
    r = run_sweep(args.axis, args.values, args.seeds, args.trajectory, args.out, workers=args.workers,
                  scheduler=args.scheduler, seed0=args.seed0, config=tables,
                  profiles=profiles, break_factor=args.break_factor, progress=not args.no_progress,
                  connect_timeout_s=args.connect_timeout_s, min_precision=args.min_precision,
                  min_recall_fraction=args.min_recall_fraction)
    t = r.table
    print(f"{args.trajectory}, {r.axis.name}: {len(t)} values x {args.seeds} seeds "
          f"({r.new_runs} new runs, {r.skipped_runs} already in {args.out})")
    print(f"  {'value':>12s} {'RMSE median [m]':>16s} {'loop closures':>14s} {'precision':>9s} {'recall':>6s} "
          f"{'energy [J]':>11s}")
    for _, row in t.iterrows():
        mark = "  nominal" if row["nominal"] else (f"  broken ({row['broken_by']})" if row["broken"] else "")
        e = row.get(f"energy_median_j.{profiles[0]}", float("nan"))
        print(f"  {str(row['value']):>12s} {row['rmse_median_m']:16.3f} {row['loop_closures_mean']:14.2f} "
              f"{_or_dash(row['closure_precision_median'], 9)} {_or_dash(row['closure_recall_median'], 6)} "
              f"{e:11.3g}{mark}")
    nominal = t.attrs.get("nominal_rmse_median_m", float("nan"))
    where = ", ".join(str(b) for b in r.breaks) if r.breaks else "nowhere on this grid"
    print(f"  breaks (median RMSE > {args.break_factor:g} x the nominal {nominal:.3f} m, closure precision "
          f"< {args.min_precision:g} or recall < {args.min_recall_fraction:g} x the nominal's): {where}")
    for key in ("parquet", "table", "plot"):
        print(f"wrote {r.paths[key]}")
    return 0
