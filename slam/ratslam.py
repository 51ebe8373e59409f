"""A Rat-SLAM run over a flight: :func:`run_ratslam`, and the public names of a run.

The run reads a flight's frames (:mod:`slam.frame_source`), feeds them to the loop
(:mod:`slam.loop`: local view, two PC-MLIF networks, experience map; the heading from the
views in :mod:`slam.heading`, the views' links in :mod:`slam.view_links`), and measures it
(:mod:`slam.run_metrics`); :func:`write_run` writes its folder (:mod:`slam.run_writer`).
What it is configured by is :mod:`slam.run_config`; a config file is :mod:`slam.config_file`.
"""

from __future__ import annotations

import time

import numpy as np

from .frame_source import FrameSource, dataset_down_camera
from .loop import RatSlam
from .odometry import integrate_track
from .run_config import RatSlamConfig, RatSlamParams, simulation_config_for
from .run_metrics import RunResult, rmse_m, run_metrics
from .run_writer import write_run

#: what a run's users take from here (the rest lives in the modules named above)
__all__ = ["run_ratslam", "RunResult", "RatSlamConfig", "RatSlamParams", "write_run", "rmse_m",
           "simulation_config_for", "dataset_down_camera"]


def run_ratslam(dataset, config: RatSlamConfig | None = None, progress: bool = False,
                overlap: bool = True, population=None) -> RunResult:
    """Run the loop over a dataset; returns the estimate, the odometry reference and the counters.

    ``dataset`` is a :class:`slam.dataset.Dataset` or a :class:`slam.simulation.FlightStream`
    (rendered as the loop reads it, in memory that does not grow with the flight; its wall
    time then includes the rendering, ``timing_s["render"]``): the same run (tested).
    ``overlap`` runs the (x', y', z') network beside the view and a dataset's odometry on a
    thread ahead of the loop (``timing_s["odometry"]`` is then the loop's wait for it); the
    results are the same as without it (tested). ``population`` replaces the neurons (e.g.
    the FMU tiles, :func:`hwsim.fmu.population_factory`).
    """
    cfg = config if config is not None else RatSlamConfig()
    t_wall = time.perf_counter()
    gt_xyz, gt_yaw = dataset.position_xyz_m, dataset.yaw_rad
    n, t = len(dataset), dataset.t_s
    est_xyz, est_yaw, frame_wall = np.empty((n, 3)), np.empty(n), np.empty(n)
    source, slam = FrameSource(dataset, cfg.odometry, overlap), None
    try:
        slam = RatSlam(cfg, start_xyz_m=gt_xyz[0], start_yaw_rad=float(gt_yaw[0]), down_camera=source.down_camera,
                       overlap=overlap, population=population)
        frames = source.frames(slam.local_view.heading_invariant)
        if progress:
            from .progress import progress_bar

            frames = progress_bar(frames, n, f"slam {dataset.name}", True)
        for i, (frame, t_frame) in enumerate(frames):
            est_xyz[i], est_yaw[i] = slam.process_frame(frame, source.timing)
            frame_wall[i] = time.perf_counter() - t_frame
    finally:
        if slam is not None:
            slam.close()
        source.close()   # ends its threads if the loop stopped early
    odo_xyz, odo_yaw = integrate_track(source.track(), gt_xyz[0], float(gt_yaw[0]))
    metrics, counters, work = run_metrics(dataset.name, slam, cfg, t, gt_xyz, est_xyz, odo_xyz,
                                          time.perf_counter() - t_wall, gt_yaw)
    work["frame_wall_s"] = frame_wall
    drift = {k: np.asarray(v, dtype=np.float64) for k, v in slam.drift.items()}
    return RunResult(t, est_xyz, est_yaw, odo_xyz, odo_yaw, gt_xyz, gt_yaw, slam.em, counters, metrics,
                     source.timing, drift, work)
