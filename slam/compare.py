"""Rat-SLAM against the GPS+IMU EKF on the same flight: Table 3 and Figs. 12-13 (Section 5.4).

``run_compare("T5", out="cmp-T5")`` simulates one flight, runs the Rat-SLAM
(:func:`slam.ratslam.run_ratslam`) and the EKF (:func:`slam.ekf.run_ekf`) on the same
:class:`~slam.datasets.Dataset`, and writes a folder (atomically: a temporary folder
renamed into place)::

    groundtruth.tum        the ground truth at the frame times
    estimate_ratslam.tum   the Rat-SLAM's estimate
    estimate_ekf.tum       the EKF's estimate
    table3.csv             trajectory, seed, rmse_ratslam_m, rmse_ekf_m, rmse_odometry_m,
                           paper_rmse_ratslam_m, paper_rmse_ekf_m (the paper's T5 and T6)
    compare.png            ground truth, EKF and Rat-SLAM: 3-D, x-y, x-z (Figs. 12-13)
    ratslam/               the Rat-SLAM run as `slam run` writes it (metrics, counters, ...)

Both RMSEs are eq. (32) at the frame times, without alignment (both start at the launch
pose of the ground truth).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hwsim.support import atomic_dir, check_output_folder

from .errors import InputError
from .plots import Curve, plot_flights
from .runs import flight_for, normalise_params, ratslam_config
from .stats import PAPER_TABLE3, split_config

__all__ = ["CompareResult", "run_compare", "plot_compare", "table3"]


@dataclass
class CompareResult:
    """The two estimates of one flight and their RMSEs."""

    trajectory: str
    seed: int
    t_s: np.ndarray
    groundtruth_xyz_m: np.ndarray
    ratslam_xyz_m: np.ndarray
    ekf_xyz_m: np.ndarray
    rmse_ratslam_m: float
    rmse_ekf_m: float
    rmse_odometry_m: float
    table3: Any
    out: Path | None


def table3(rows: list[Mapping[str, Any]]):
    """Table 3 (a pandas DataFrame) from rows of trajectory, seed and the RMSEs, with the
    paper's numbers beside (NaN where the paper has none)."""
    import pandas as pd

    out = []
    for r in rows:
        paper = PAPER_TABLE3.get(str(r["trajectory"]).upper(), (math.nan, math.nan))
        out.append({"trajectory": r["trajectory"], "seed": r["seed"], "rmse_ratslam_m": r["rmse_ratslam_m"],
                    "rmse_ekf_m": r["rmse_ekf_m"], "rmse_odometry_m": r.get("rmse_odometry_m", math.nan),
                    "paper_rmse_ratslam_m": paper[0], "paper_rmse_ekf_m": paper[1]})
    return pd.DataFrame(out)


def plot_compare(path, groundtruth_xyz_m, ekf_xyz_m, ratslam_xyz_m, title: str = "") -> Path:
    """Ground truth (red), EKF (green dash-dot) and Rat-SLAM (blue dashed): 3-D, x-y, x-z
    (:func:`slam.plots.plot_flights`)."""
    return plot_flights(path, [Curve(groundtruth_xyz_m, "r-", 1.6, "ground truth"),
                               Curve(ekf_xyz_m, "g-.", 1.2, "EKF"),
                               Curve(ratslam_xyz_m, "b--", 1.2, "Rat-SLAM")], title=title)


def run_compare(trajectory: str, out=None, seed: int = 0, config: Mapping[str, Any] | None = None,
                ekf_params=None, overwrite: bool = False, progress: bool = False) -> CompareResult:
    """Rat-SLAM and EKF on one simulated flight; write the folder ``out`` (if given).

    ``config`` is a parsed ``--config`` TOML (Rat-SLAM tables and ``[simulation.*]``).
    """
    from .ekf import run_ekf
    from .ratslam import rmse_m, run_ratslam, write_run
    from .trajectories import write_tum

    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"--seed must be an integer >= 0, got {seed!r}")
    out_path = Path(out) if out is not None else None
    if out_path is not None:   # before the flight: a folder that cannot be written fails now
        check_output_folder(out_path, force=overwrite)
    cfg_tables, sim_tables = split_config(config)
    params = normalise_params({"trajectory": trajectory, "seed": seed, "config": cfg_tables,
                               "simulation": sim_tables})
    cfg = ratslam_config(params)
    ds = flight_for(params, cfg, progress=progress)
    slam = run_ratslam(ds, cfg, progress=progress)
    ekf = run_ekf(ds, ekf_params)
    gt = ds.position_xyz_m
    r_slam, r_ekf = rmse_m(gt, slam.estimate_xyz_m), rmse_m(gt, ekf.position_xyz_m)
    r_odo = float(slam.metrics.get("odometry_rmse_m", math.nan))
    t3 = table3([{"trajectory": ds.name, "seed": seed, "rmse_ratslam_m": r_slam, "rmse_ekf_m": r_ekf,
                  "rmse_odometry_m": r_odo}])
    if out_path is not None:
        with atomic_dir(out_path, overwrite, error=InputError, kind="compare") as tmp:
            write_tum(tmp / "groundtruth.tum", ds.t_s, gt, ds.yaw_rad)
            write_tum(tmp / "estimate_ratslam.tum", slam.t_s, slam.estimate_xyz_m, slam.estimate_yaw_rad)
            write_tum(tmp / "estimate_ekf.tum", ekf.t_s, ekf.position_xyz_m, ekf.yaw_rad)
            t3.to_csv(tmp / "table3.csv", index=False)
            plot_compare(tmp / "compare.png", gt, ekf.position_xyz_m, slam.estimate_xyz_m,
                         title=f"{ds.name} (seed {seed}): RMSE Rat-SLAM {r_slam:.2f} m, EKF {r_ekf:.2f} m")
            write_run(slam, tmp / "ratslam", plot=False)
    return CompareResult(ds.name, seed, ds.t_s, gt, slam.estimate_xyz_m, ekf.position_xyz_m, r_slam, r_ekf,
                         r_odo, t3, out_path)
