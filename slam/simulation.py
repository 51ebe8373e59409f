"""A simulated flight: one of the paper's trajectories (or a replayed one) through the world.

:func:`simulate` flies the trajectory, samples the Hector quadrotor's sensors
(:mod:`slam.sensors`) and renders the camera frames (:mod:`slam.world`) into a
:class:`slam.dataset.Dataset`; :func:`simulate_stream` renders them as the loop reads them,
for flights whose frames do not fit in memory (a 60-minute flight: 5.5 GB). Everything
random comes from the seed.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Iterator

import numpy as np

from hwsim.support import ParameterError

from .dataset import Dataset, GroundTruth
from .geometry import wrap_angle_rad
from .progress import progress_bar
from .sensors import simulate_altimeter, simulate_sensors
from .simconfig import SimulationConfig
from .trajectories import load_trajectory
from .world import clear_path, make_world, render

__all__ = ["simulate", "simulate_stream", "FlightStream"]


def _flight(trajectory_name_or_path, seed, config: SimulationConfig):
    """What a simulated flight is made of, but its frames: the sensors, the world, the poses
    at the frame times and a function that renders frame i (front, down)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError(f"seed must be an integer >= 0, got {seed!r}")
    seed = int(seed)
    if not config.camera.enabled:
        raise ParameterError("[camera] enabled = false: the front camera gives the frames and cannot be "
                             "disabled (set [down_camera] enabled = true to record the down camera too)")
    traj = load_trajectory(trajectory_name_or_path, config.flight)
    cam, down = config.camera, config.down_camera
    imu, gps, odom = simulate_sensors(traj, seed, config.sensors, frame_rate_hz=cam.rate_hz)
    altimeter = simulate_altimeter(traj, seed, config.altimeter)
    world = clear_path(make_world(config.world, seed), traj.resample(10.0).position_xyz_m)
    at_frames = traj.state(odom.t_s)

    def render_frame(i: int) -> tuple[np.ndarray, np.ndarray | None]:  # a pure function of the frame's pose
        pos, yaw = at_frames.position_xyz_m[i], float(at_frames.yaw_rad[i])
        return render(world, cam, pos, yaw), render(world, down, pos, yaw) if down.enabled else None

    gt_state = traj.resample(config.ground_truth_rate_hz)
    gt = GroundTruth(gt_state.t_s, gt_state.position_xyz_m, wrap_angle_rad(gt_state.yaw_rad))
    metadata = {"name": traj.name, "source": traj.source if traj.source != "builtin" else traj.name,
                "seed": seed, "duration_s": traj.duration_s, "config": config.to_dict()}
    return traj, imu, gps, odom, altimeter, gt, metadata, render_frame


def _workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def simulate(trajectory_name_or_path: str | os.PathLike, seed: int = 0,
             config: SimulationConfig = SimulationConfig(), progress: bool = False) -> Dataset:
    """Fly a trajectory (T1..T6, or a TUM / EuRoC file) in the simulated world.

    Everything random comes from ``seed``: the world's jitter, every sensor's noise.
    All frames are rendered into memory (:func:`simulate_stream` renders them as they are read).
    """
    traj, imu, gps, odom, altimeter, gt, metadata, render_frame = _flight(trajectory_name_or_path, seed, config)
    cam, down = config.camera, config.down_camera
    n = odom.t_s.size
    frames = np.empty((n, cam.height_px, cam.width_px), np.uint8)
    down_frames = np.empty((n, down.height_px, down.width_px), np.uint8) if down.enabled else None

    def store(i: int) -> int:
        frames[i], d = render_frame(i)
        if down_frames is not None:
            down_frames[i] = d
        return i

    # numpy releases the GIL in the renderer's array passes: on two cores two threads
    # render T1's front and down frames in 9.5 ms per frame instead of 15.5, and every
    # frame is the same as rendered alone (tests/test_datasets.py: same seed, same bytes)
    with ThreadPoolExecutor(max_workers=_workers()) as pool:
        for _ in progress_bar(pool.map(store, range(n)), n, f"render {traj.name}", progress):
            pass
    return Dataset(traj.name, frames, odom, imu, gps, gt, down_frames, metadata, altimeter=altimeter)


class FlightStream:
    """A simulated flight whose frames are rendered as they are read (:func:`simulate_stream`).

    Everything of a :class:`slam.dataset.Dataset` but the frame arrays: ``name``, ``t_s``,
    ``odometry``, ``imu``, ``gps``, ``ground_truth``, ``altimeter``, ``metadata``, the ground
    truth at the frame times (``position_xyz_m``, ``yaw_rad``) and ``down_camera_recorded``;
    :meth:`frames` yields (front, down) in order, the same bytes as :func:`simulate` renders.
    Memory holds a few chunks of frames, whatever the flight's length.
    """

    def __init__(self, trajectory_name_or_path, seed: int, config: SimulationConfig, chunk: int = 16) -> None:
        traj, imu, gps, odom, altimeter, gt, metadata, self._render = _flight(trajectory_name_or_path, seed, config)
        self.name, self.odometry, self.imu, self.gps, self.ground_truth = traj.name, odom, imu, gps, gt
        self.altimeter, self.metadata, self.config = altimeter, metadata, config
        self.down_camera_recorded = bool(config.down_camera.enabled)
        self.chunk = max(1, int(chunk))
        # the ground truth at the frame times, as a Dataset interpolates it (no frames held)
        from .dataset import _interpolate_pose

        self.position_xyz_m, self.yaw_rad = _interpolate_pose(gt, odom.t_s)

    def __len__(self) -> int:
        return int(self.odometry.t_s.size)

    @property
    def t_s(self) -> np.ndarray:
        return self.odometry.t_s

    def frames(self) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
        """(front, down) of each frame in order, rendered on two threads a chunk ahead."""
        n = len(self)
        with ThreadPoolExecutor(max_workers=_workers()) as pool:
            ahead = [pool.submit(self._render, i) for i in range(min(self.chunk, n))]
            for start in range(0, n, self.chunk):
                current = ahead
                nxt = range(start + self.chunk, min(start + 2 * self.chunk, n))
                ahead = [pool.submit(self._render, i) for i in nxt]
                for fut in current:
                    yield fut.result()


def simulate_stream(trajectory_name_or_path: str | os.PathLike, seed: int = 0,
                    config: SimulationConfig = SimulationConfig()) -> FlightStream:
    """:func:`simulate` without the frame arrays: a :class:`FlightStream` that renders each
    frame when the loop reads it (``slam.ratslam.run_ratslam`` takes either)."""
    return FlightStream(trajectory_name_or_path, seed, config)
