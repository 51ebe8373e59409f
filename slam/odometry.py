"""Odometry: what the Rat-SLAM integrates between two camera frames, from the drone's sensors.

The paper's Rat-SLAM localises from the camera and the IMU (Section 4, Fig. 5; the EKF of
Table 3 is the only user of GPS, docs/errata.md#no-gps; docs/design.md#odometry). Three sources
(``[odometry] source``):

``"visual_inertial"`` (the default)
    yaw from the gyroscope, integrated at its full rate (100 Hz) over the frame interval;
    translation from the downward camera's image motion, scaled by the height from the
    altimeter (:class:`slam.sensors.AltimeterParams`). Between frames k-1 and k the new
    image is turned back by the gyroscope's yaw change and scaled by the ratio of the
    heights (about the principal point; the camera looks straight down), then phase
    correlation (the normalised cross-power spectrum of the two Hann-windowed images)
    gives its shift (s_r, s_c) in pixels, refined to sub-pixel by a three-point Gaussian
    fit of the peak and its neighbours (a parabola where one of them is not positive).
    The peak is searched only within the image motion the quadrotor can make in one frame
    (``max_speed_m_s``), because the repetitive ground repeats every few metres and its
    period would alias the shift. The camera's
    displacement is (s_r, s_c) h / f (image rows run backwards along the body's x, columns
    along -y; the sign is fixed by tests/test_odometry.py against the ground truth), and
    the body's is that minus the camera's swing about the body's centre, dpsi x mount.
``"imu"``
    the accelerometer integrated twice (gravity removed, rotated by the integrated yaw),
    from rest at the start; Hector's accelerometer noise (0.35 m/s^2) makes it drift by
    metres within a minute: a lower bound for the other sources.
``"gps_velocity"``
    the recorded per-frame body velocity (GPS velocity noise, 0.05 m/s, no drift) and the
    integrated gyroscope; not the paper's premise, kept to compare.

Each gives, per frame interval, the displacement in the level body frame at the start of
the interval turned by half the interval's yaw change (what
:meth:`slam.experience_map.ExperienceMap.integrate` takes), and the yaw change.

References
----------
Pirozzo et al. 2025, Sections 4-5; C. D. Kuglin and D. C. Hines, "The phase correlation
image alignment method", IEEE Conf. Cybernetics and Society (1975); hector_gazebo_plugins
(sensor noise).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import ndimage

from hwsim.support import check_field

from ._warp_numba import warp_bilinear_nearest
from .errors import InputError
from .world import CameraParams

__all__ = ["ODOMETRY_SOURCES", "OdometryParams", "OdometryTrack", "OdometryStream", "OdometryAhead",
           "VisualInertialOdometry",
           "compute_odometry", "gyro_yaw", "imu_track", "phase_correlation_shift", "integrate_track",
           "warp_reference", "warp_bilinear_nearest"]

ODOMETRY_SOURCES = ("visual_inertial", "imu", "gps_velocity")


@dataclass(frozen=True)
class OdometryParams:
    """Odometry (``[odometry]``; docs/design.md#odometry).

    Attributes
    ----------
    source : "visual_inertial" (the paper's camera and IMU), "imu" (a lower bound) or
        "gps_velocity" (a comparison, not the paper's premise): the module docstring.
    max_speed_m_s : fastest horizontal motion the phase correlation searches for between
        frames, in m/s, > 0; 5, above the flights' 4 m/s cruise (the ground's period aliases).
    search_margin_m : added to that distance for the jitter of the estimate, in m, >= 0; 0.2.
    min_peak : guard: a correlation peak (0..1) below this is not trusted, and the frame
        keeps the last good velocity, >= 0; 0.02.
    """

    source: str = "visual_inertial"
    max_speed_m_s: float = 5.0
    search_margin_m: float = 0.2
    min_peak: float = 0.02

    def __post_init__(self) -> None:
        if self.source not in ODOMETRY_SOURCES:
            raise InputError(f"OdometryParams.source: expected one of {', '.join(map(repr, ODOMETRY_SOURCES))}, "
                             f"got {self.source!r}")
        check_field(self, "max_speed_m_s", positive=True)
        check_field(self, "search_margin_m", nonneg=True)
        check_field(self, "min_peak", nonneg=True)


class OdometryTrack(NamedTuple):
    """Per frame k (row 0 is zero): what happened over the interval from frame k-1 to k."""

    t_s: np.ndarray               # (n,) frame times
    delta_body_m: np.ndarray      # (n, 3) displacement, body frame at mid-interval yaw
    delta_yaw_rad: np.ndarray     # (n,) yaw change
    trusted: np.ndarray           # (n,) bool: the frame's measurement was used


def warp_reference(img: np.ndarray, matrix: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The odometry's image warp as scipy computes it (bilinear, edges extended): the
    reference of the compiled :func:`slam._warp_numba.warp_bilinear_nearest` that
    :class:`VisualInertialOdometry` runs (the same doubles, tested)."""
    return ndimage.affine_transform(img, matrix, offset=offset, order=1, mode="nearest")


def phase_correlation_shift(a: np.ndarray, b: np.ndarray, window: np.ndarray, radius_px: float
                            ) -> tuple[float, float, float]:
    """Shift (rows, cols) of ``b`` against ``a`` (b(x) = a(x - s)) and the peak height.

    The peak of the normalised cross-power spectrum's inverse is searched within
    ``radius_px`` of zero and refined along each axis by a three-point Gaussian fit (a
    parabola where one of the three is not positive).
    """
    fa = np.fft.rfft2(a * window)
    fb = np.fft.rfft2(b * window)
    cross = fb * np.conj(fa)
    cross /= np.abs(cross) + 1e-12
    r = np.fft.irfft2(cross, s=a.shape)
    h, w = r.shape
    ii = np.fft.fftfreq(h) * h
    jj = np.fft.fftfreq(w) * w
    masked = np.where(ii[:, None] ** 2 + jj[None, :] ** 2 > radius_px**2, -np.inf, r)
    i, j = np.unravel_index(int(np.argmax(masked)), r.shape)

    def vertex(c, m, p):
        # the windowed peak is close to a Gaussian: the vertex of the parabola through the
        # logarithms (the three-point Gaussian fit of particle image velocimetry), or
        # through the values where a neighbour is not positive
        if m > 0.0 and p > 0.0 and c > 0.0:
            lm, lc, lp = math.log(m), math.log(c), math.log(p)
            den = lm - 2.0 * lc + lp
            return 0.5 * (lm - lp) / den if den < 0.0 else 0.0
        den = m - 2.0 * c + p
        return 0.5 * (m - p) / den if den != 0.0 else 0.0

    si = i + vertex(r[i, j], r[(i - 1) % h, j], r[(i + 1) % h, j])
    sj = j + vertex(r[i, j], r[i, (j - 1) % w], r[i, (j + 1) % w])
    if si > h / 2:
        si -= h
    if sj > w / 2:
        sj -= w
    return float(si), float(sj), float(r[i, j])


class VisualInertialOdometry:
    """The "visual_inertial" source, one frame at a time (streaming: keeps only the last image).

    Parameters
    ----------
    camera : the downward camera (image top forward, looking straight down).
    params : :class:`OdometryParams`.
    """

    def __init__(self, camera: CameraParams, params: OdometryParams = OdometryParams()) -> None:
        self.camera, self.params = camera, params
        self.focal_px = camera.focal_px
        cx, cy = camera.principal_point_px
        self._centre = np.array([cy, cx])
        self._window = np.outer(np.hanning(camera.height_px), np.hanning(camera.width_px))
        self._last: np.ndarray | None = None
        self._last_h = math.nan
        self._last_v = np.zeros(2)

    def update(self, image: np.ndarray, height_m: float, dyaw_rad: float, dt_s: float
               ) -> tuple[np.ndarray, bool]:
        """The body's horizontal displacement (2,) since the last frame and whether it was measured."""
        img = np.asarray(image, dtype=np.float64) * (1.0 / 255.0)
        if img.shape != (self.camera.height_px, self.camera.width_px):
            raise InputError(f"odometry: down image {img.shape[1]}x{img.shape[0]}, expected "
                             f"{self.camera.width_px}x{self.camera.height_px}")
        last, h0 = self._last, self._last_h
        self._last, self._last_h = img, height_m
        if last is None or not (math.isfinite(height_m) and math.isfinite(h0)) or dt_s <= 0:
            return self._last_v * max(dt_s, 0.0), False
        # the new image turned back by the gyroscope's yaw and seen from the old height
        zoom = max(height_m, 0.05) / max(h0, 0.05)
        c, s = math.cos(-dyaw_rad), math.sin(-dyaw_rad)
        mat = np.array([[c, -s], [s, c]]) / zoom
        warped = warp_bilinear_nearest(img, mat, self._centre - mat @ self._centre)
        h_mid = 0.5 * (height_m + h0)
        p = self.params
        radius = min((p.max_speed_m_s * dt_s + p.search_margin_m) * self.focal_px / max(h_mid, 0.05),
                     0.45 * min(img.shape))
        si, sj, peak = phase_correlation_shift(last, warped, self._window, radius)
        if peak < p.min_peak:
            return self._last_v * dt_s, False
        # the shift is in pixels of the old image (the new one was zoomed to the old height)
        scale = max(h0, 0.05) / self.focal_px
        # image rows run backwards along the body's x, columns along -y (camera image top
        # forward); the camera sits mount_x ahead of the centre, so a yaw swings it sideways
        d = np.array([si * scale, sj * scale - dyaw_rad * self.camera.mount_xyz_m[0]])
        self._last_v = d / dt_s
        return d, True


def gyro_yaw(imu, t_frames: np.ndarray) -> np.ndarray:
    """The yaw (rad) the gyroscope's z rate gives at the frame times ``t_frames``: integrated
    at its full rate (trapezoid rule between samples), 0 at the first frame."""
    gz = imu.gyro_rad_s[:, 2]
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (gz[:-1] + gz[1:]) * np.diff(imu.t_s))])
    yaw = np.interp(t_frames, imu.t_s, cum)
    return yaw - yaw[0]


def _check_visual_inputs(name: str, has_down_frames: bool, down_camera: CameraParams | None,
                         altimeter) -> None:
    """The visual-inertial source needs the downward camera's frames and the altimeter."""
    if not has_down_frames or down_camera is None:
        raise InputError(f"{name}: [odometry] source = \"visual_inertial\" needs the downward camera "
                         "(record it with [down_camera] enabled = true)")
    if altimeter is None:
        raise InputError(f"{name}: [odometry] source = \"visual_inertial\" needs the altimeter "
                         "(altimeter.csv; simulated flights record it)")


def compute_odometry(dataset, params: OdometryParams = OdometryParams(), down_camera: CameraParams | None = None
                     ) -> OdometryTrack:
    """The odometry of a whole dataset from its sensors (:class:`OdometryTrack`); the
    visual-inertial source runs :class:`OdometryStream` over its down frames."""
    t = dataset.t_s
    if params.source == "visual_inertial":
        stream = OdometryStream(dataset, params, down_camera, dataset.down_frames is not None)
        for k in range(t.size):
            stream.step(k, dataset.down_frames[k])
        return stream.track()
    yaw = gyro_yaw(dataset.imu, t)
    dyaw = np.concatenate([[0.0], np.diff(yaw)])
    trusted = np.ones(t.size, dtype=bool)
    trusted[0] = False
    if params.source == "gps_velocity":
        v = dataset.velocity_body_m_s
        dt = np.diff(t)
        delta = np.zeros((t.size, 3))
        # trapezoid of the body velocity (each sample in its own body frame) over the interval
        delta[1:] = 0.5 * (_rotate3(v[:-1], -0.5 * dyaw[1:]) + _rotate3(v[1:], 0.5 * dyaw[1:])) * dt[:, None]
    else:  # imu
        delta = imu_track(dataset.imu, t, yaw)
    return OdometryTrack(t.copy(), delta, dyaw, trusted)


class OdometryAhead:
    """:class:`OdometryStream` over a dataset's down frames on a thread of its own, ahead of
    the loop that reads it: :meth:`row` waits for frame k's row and returns it, :meth:`track`
    the whole track (:func:`compute_odometry`'s, as the stream's is; tested). The image
    motion is the odometry's largest part, and the loop's main thread waits for the
    (x', y', z') network in each frame: there the odometry of the next frames runs
    (docs/design.md#frame-data-flow). An error of the odometry (a bad down image) is raised
    by the :meth:`row` of its frame or a later one; :meth:`close` ends the thread early.
    """

    def __init__(self, dataset, params: OdometryParams, down_camera: CameraParams | None) -> None:
        self._stream = OdometryStream(dataset, params, down_camera, dataset.down_frames is not None)
        self._n = dataset.t_s.size
        self._rows: list[tuple[np.ndarray, float]] = []
        self._error: BaseException | None = None
        self._stop = False
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._run, args=(dataset.down_frames,), name="memslam-odometry",
                                        daemon=True)
        self._thread.start()

    def _run(self, frames) -> None:
        try:
            for k in range(self._n):
                if self._stop:
                    return
                delta, dyaw = self._stream.step(k, None if frames is None else frames[k])
                with self._cond:
                    self._rows.append((delta.copy(), dyaw))
                    self._cond.notify_all()
        except BaseException as exc:  # handed to the reader: raised by row() or track()
            with self._cond:
                self._error = exc
                self._cond.notify_all()

    def row(self, k: int) -> tuple[np.ndarray, float]:
        """Frame k's displacement (3,) and yaw change: the track's row k."""
        with self._cond:
            self._cond.wait_for(lambda: len(self._rows) > k or self._error is not None)
            if len(self._rows) <= k:
                raise self._error
            return self._rows[k]

    def track(self) -> OdometryTrack:
        """The whole track (waits for the last frame)."""
        self.row(self._n - 1)
        self._thread.join()
        return self._stream.track()

    def close(self) -> None:
        """End the thread (after its current frame)."""
        self._stop = True
        self._thread.join()

    @property
    def alive(self) -> bool:
        """Whether the odometry thread is still running (False after :meth:`close`)."""
        return self._thread.is_alive()


class OdometryStream:
    """:func:`compute_odometry` one frame at a time, for a flight whose frames are read once
    (:class:`slam.simulation.FlightStream`): :meth:`step` takes frame k's down image and
    returns its row of the track. :func:`compute_odometry` runs it over a whole dataset, so
    there is one copy of the per-frame step; the sources that need no image are computed at
    once.

    ``source`` has ``name``, ``t_s``, ``imu``, ``altimeter`` and ``velocity_body_m_s`` (a
    :class:`slam.dataset.Dataset` or a stream); ``has_down_frames``: the flight recorded the
    downward camera.
    """

    def __init__(self, source, params: OdometryParams, down_camera: CameraParams | None,
                 has_down_frames: bool) -> None:
        self.params = params
        t = source.t_s
        n = t.size
        self._t = t
        self._track: OdometryTrack | None = None
        if params.source != "visual_inertial":
            self._track = compute_odometry(source, params, down_camera)
            return
        _check_visual_inputs(source.name, has_down_frames, down_camera, source.altimeter)
        yaw = gyro_yaw(source.imu, t)
        self._dyaw = np.concatenate([[0.0], np.diff(yaw)])
        self._h = np.interp(t, source.altimeter.t_s, source.altimeter.height_m)
        self._vo = VisualInertialOdometry(down_camera, params)
        self._delta = np.zeros((n, 3))
        self._trusted = np.ones(n, dtype=bool)
        self._trusted[0] = False

    def step(self, k: int, down_image: np.ndarray | None) -> tuple[np.ndarray, float]:
        """Frame k's displacement (3,) and yaw change (frames in order, k = 0, 1, ...)."""
        if self._track is not None:
            return self._track.delta_body_m[k], float(self._track.delta_yaw_rad[k])
        t, h, dyaw, delta = self._t, self._h, self._dyaw, self._delta
        dt = float(t[k] - t[k - 1]) if k else 0.0
        d, ok = self._vo.update(down_image, float(h[k]), float(dyaw[k]), dt)
        if k:
            delta[k, :2], self._trusted[k] = d, ok
            delta[k, 2] = h[k] - h[k - 1] if math.isfinite(h[k]) and math.isfinite(h[k - 1]) else 0.0
        # the image displacement is in the old frame's axes: turn it to mid-interval
        delta[k:k + 1, :2] = _rotate2(delta[k:k + 1, :2], -0.5 * dyaw[k:k + 1])
        return delta[k], float(dyaw[k])

    def track(self) -> OdometryTrack:
        """The whole track (after the last frame's :meth:`step`)."""
        if self._track is not None:
            return self._track
        return OdometryTrack(self._t.copy(), self._delta, self._dyaw, self._trusted)


def _rotate2(xy: np.ndarray, ang: np.ndarray) -> np.ndarray:
    c, s = np.cos(ang), np.sin(ang)
    return np.stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]], axis=1)


def _rotate3(v: np.ndarray, ang: np.ndarray) -> np.ndarray:
    out = v.copy()
    out[:, :2] = _rotate2(v[:, :2], ang)
    return out


def imu_track(imu, t: np.ndarray, yaw_frames: np.ndarray) -> np.ndarray:
    """The "imu" source's displacements (n, 3) at frame times ``t``: specific force to world
    acceleration (level body, the gyroscope's yaw by the rectangle rule), minus gravity
    (9.80665 m/s^2), integrated twice from rest; per frame interval, in the mid-interval
    body frame of the frames' yaws ``yaw_frames`` (:func:`gyro_yaw`); row 0 is zero."""
    ti = imu.t_s
    gz = imu.gyro_rad_s[:, 2]
    yaw = np.concatenate([[0.0], np.cumsum(gz[:-1] * np.diff(ti))])
    a = imu.accel_m_s2
    c, s = np.cos(yaw), np.sin(yaw)
    aw = np.stack([c * a[:, 0] - s * a[:, 1], s * a[:, 0] + c * a[:, 1], a[:, 2] - 9.80665], axis=1)
    dt = np.diff(ti)
    vel = np.concatenate([np.zeros((1, 3)), np.cumsum(aw[:-1] * dt[:, None], axis=0)])
    pos = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (vel[1:] + vel[:-1]) * dt[:, None], axis=0)])
    p = np.stack([np.interp(t, ti, pos[:, j]) for j in range(3)], axis=1)
    dw = np.diff(p, axis=0)
    yaw_f = yaw_frames + np.interp(t[0], ti, yaw)
    mid = 0.5 * (yaw_f[1:] + yaw_f[:-1])
    out = np.zeros((t.size, 3))
    out[1:, :2] = _rotate2(dw[:, :2], -mid)
    out[1:, 2] = dw[:, 2]
    return out


def integrate_track(track: OdometryTrack, start_xyz_m, start_yaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Dead reckoning of a track: positions (n, 3) and yaws (n,) at the frame times."""
    yaw = start_yaw_rad + np.cumsum(track.delta_yaw_rad)
    mid = yaw - 0.5 * track.delta_yaw_rad
    d = track.delta_body_m
    c, s = np.cos(mid), np.sin(mid)
    world = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    return np.asarray(start_xyz_m, dtype=np.float64) + np.cumsum(world, axis=0), yaw
