"""The frames :func:`slam.ratslam.run_ratslam` iterates: one :class:`FrameInput` per camera
frame, with the odometry of the interval before it (docs/design.md#frame-data-flow).

:class:`FrameSource` reads a :class:`slam.dataset.Dataset` in memory, its odometry on a
thread ahead of the loop (:class:`slam.odometry.OdometryAhead`, ``overlap``) or computed
first (:func:`slam.odometry.compute_odometry`), or a :class:`slam.simulation.FlightStream`,
whose frames are rendered as the loop reads them and whose odometry is computed frame by
frame (:class:`slam.odometry.OdometryStream`). The three give the same frames and the same
track (tested); they differ in memory and in where the time goes.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from typing import Iterator, Mapping, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hwsim.support import params_from_mapping

from .dataset import Dataset
from .odometry import OdometryAhead, OdometryParams, OdometryStream, OdometryTrack, compute_odometry
from .world import DOWN_CAMERA, CameraParams

__all__ = ["FrameInput", "FrameSource", "dataset_down_camera"]


class FrameInput(NamedTuple):
    """What the loop receives with frame k."""

    image: NDArray[np.uint8]                  # front camera
    down_image: NDArray[np.uint8] | None      # down camera (None: the local view uses the front one)
    dt_s: float                               # time since frame k-1 (0 for the first)
    delta_body_m: NDArray[np.float64]         # odometry over the interval (slam.odometry)
    delta_yaw_rad: float


def dataset_down_camera(dataset: Dataset) -> CameraParams | None:
    """The down camera of a dataset with down frames: its recorded [down_camera] settings,
    else Hector's downward camera (:data:`slam.world.DOWN_CAMERA`, e.g. for a bag)."""
    if dataset.down_frames is None:
        return None
    recorded = dataset.metadata.get("config", {}).get("down_camera") if isinstance(dataset.metadata, dict) else None
    if isinstance(recorded, Mapping):
        return params_from_mapping(CameraParams, {**asdict(DOWN_CAMERA), **recorded}, "dataset [down_camera]")
    return DOWN_CAMERA


class FrameSource:
    """A flight's frames in order, each with its odometry (see the module docstring).

    ``timing`` holds the wall time of the odometry (``"odometry"``: its set-up, and the
    loop's wait for it or a stream's per-frame share) and of a stream's rendering
    (``"render"``), seconds; the loop adds its stages to the same dictionary.
    """

    def __init__(self, dataset, odometry: OdometryParams, overlap: bool = True) -> None:
        t0 = time.perf_counter()
        self.dataset = dataset
        self.streamed = not isinstance(dataset, Dataset)
        self._ahead = self._stream = self._track = self._frames = None
        if self.streamed:
            recorded = dataset.down_camera_recorded
            self.down_camera = dataset.config.down_camera if recorded else None
            self._stream = OdometryStream(dataset, odometry, self.down_camera, recorded)
        else:
            self.down_camera = dataset_down_camera(dataset)
            if overlap:   # the odometry on a thread of its own, ahead of the loop (the same track)
                self._ahead = OdometryAhead(dataset, odometry, self.down_camera)
            else:
                self._track = compute_odometry(dataset, odometry, self.down_camera)
        self.timing: dict[str, float] = {"odometry": time.perf_counter() - t0}
        if self.streamed:
            self.timing["render"] = 0.0

    def __len__(self) -> int:
        return len(self.dataset)

    def frames(self, down: bool) -> Iterator[tuple[FrameInput, float]]:
        """Each frame in order, with its down image if ``down`` (the local view uses the down
        camera), and the time its reading began (``time.perf_counter``)."""
        self._frames = self._stream_frames(down) if self.streamed else self._dataset_frames(down)
        return self._frames

    def _dataset_frames(self, down: bool) -> Iterator[tuple[FrameInput, float]]:
        ds, t, timing = self.dataset, self.dataset.t_s, self.timing
        downs = ds.down_frames if down else None
        for i in range(len(ds)):
            t_frame = time.perf_counter()
            if self._ahead is not None:
                delta, dyaw = self._ahead.row(i)
                timing["odometry"] += time.perf_counter() - t_frame   # waiting for it
            else:
                delta, dyaw = self._track.delta_body_m[i], float(self._track.delta_yaw_rad[i])
            yield FrameInput(ds.frames[i], None if downs is None else downs[i],
                             float(t[i] - t[i - 1]) if i else 0.0, delta, dyaw), t_frame

    def _stream_frames(self, down: bool) -> Iterator[tuple[FrameInput, float]]:
        t, timing = self.dataset.t_s, self.timing
        images = self.dataset.frames()
        try:
            for i in range(len(self.dataset)):
                t_frame = time.perf_counter()
                image, down_image = next(images)
                t_read = time.perf_counter()
                delta, dyaw = self._stream.step(i, down_image)
                timing["render"] += t_read - t_frame
                timing["odometry"] += time.perf_counter() - t_read
                yield FrameInput(image, down_image if down else None, float(t[i] - t[i - 1]) if i else 0.0,
                                 delta, dyaw), t_frame
        finally:
            images.close()

    def track(self) -> OdometryTrack:
        """The whole odometry track (after the last frame)."""
        if self._stream is not None:
            return self._stream.track()
        if self._ahead is not None:
            return self._ahead.track()
        return self._track

    def close(self) -> None:
        """End the frames' reading (a stream's renderers, the odometry's thread), also early."""
        if self._frames is not None:
            self._frames.close()
        if self._ahead is not None:
            self._ahead.close()
