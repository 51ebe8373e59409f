"""A run's output folder (``slam run --out``), written whole or not at all."""

from __future__ import annotations

import math
from pathlib import Path

from numpy.typing import NDArray

from hwsim import save_counters
from hwsim.support import atomic_dir, atomic_write_text, dumps_json

from .errors import InputError
from .run_metrics import DRIFT_QUANTILES, NETWORKS, RunResult

__all__ = ["write_run", "drift_csv"]


def write_run(result: RunResult, out_dir, overwrite: bool = False, plot: bool = True,
              config_toml: str | None = None) -> Path:
    """Write a run's outputs into ``out_dir`` atomically (a temporary folder renamed into place).

    estimate.tum, groundtruth.tum, odometry.tum (so ``evo_ape tum groundtruth.tum
    estimate.tum`` works), experience_map.csv, experience_links.csv, metrics.json,
    counters.json (what ``hwsim report`` reads), drift.csv (M quantiles per frame and
    network), trajectory.png and drift.png; and config.toml, the configuration the run
    flew (``config_toml``, :func:`slam.config_file.config_text`), when given.
    """
    from .plots import plot_drift, plot_trajectory
    from .trajectories import write_tum

    out = Path(out_dir)
    with atomic_dir(out, overwrite, error=InputError) as tmp:
        write_tum(tmp / "estimate.tum", result.t_s, result.estimate_xyz_m, result.estimate_yaw_rad)
        write_tum(tmp / "groundtruth.tum", result.t_s, result.groundtruth_xyz_m, result.groundtruth_yaw_rad)
        write_tum(tmp / "odometry.tum", result.t_s, result.odometry_xyz_m, result.odometry_yaw_rad)
        result.experience_map.to_csv(tmp / "experience_map.csv")
        result.experience_map.links_to_csv(tmp / "experience_links.csv")
        metrics = dict(result.metrics, time_per_frame_s={k: v / max(result.metrics["frames"], 1)
                                                         for k, v in result.timing_s.items()})
        # a metric that is not a number (an RMSE of no frame) is null: valid JSON
        atomic_write_text(tmp / "metrics.json", dumps_json(metrics, nan_as_null=True, indent=1) + "\n")
        save_counters(tmp / "counters.json", result.counters)
        if config_toml is not None:
            atomic_write_text(tmp / "config.toml", config_toml)
        if result.drift:
            atomic_write_text(tmp / "drift.csv", drift_csv(result.drift))
        if plot:
            plot_trajectory(tmp / "trajectory.png", result.groundtruth_xyz_m,
                            title=f"{result.metrics['trajectory']}: RMSE {result.metrics['rmse_m']:.2f} m "
                                  f"(odometry {result.metrics['odometry_rmse_m']:.2f} m)",
                            estimate_xyz_m=result.estimate_xyz_m)
            if result.drift:
                plot_drift(tmp / "drift.png", result.drift, DRIFT_QUANTILES,
                           title=f"{result.metrics['trajectory']}: memristance of the pose cells "
                                 f"(reset = {result.metrics.get('neuron_reset', '?')})")
    return out


def drift_csv(drift: dict[str, NDArray]) -> str:
    """drift.csv: per frame its time, each network's M quantiles and spikes per step."""
    names = [f"{net}_m_q{q:g}_ohm" for net in NETWORKS for q in DRIFT_QUANTILES]
    rates = [f"{net}_spikes_per_step" for net in NETWORKS if f"{net}_spikes_per_step" in drift]
    lines = [",".join(["t_s"] + names + rates)]
    for k, t in enumerate(drift["t_s"]):
        row = ([repr(float(t))] + [repr(float(v)) for net in NETWORKS for v in drift[net][k]]
               + ["" if not math.isfinite(drift[r][k]) else repr(float(drift[r][k])) for r in rates])
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"
