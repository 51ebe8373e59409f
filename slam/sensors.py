"""What the drone feels: IMU, GPS, and the odometry that the Rat-SLAM receives.

The error model is the Hector quadrotor's (hector_gazebo_plugins ``sensor_model.h``,
``SensorModelInternalUpdate``): a first-order Gauss-Markov drift plus white noise,

    drift_k = drift_{k-1} - dt * (drift_{k-1} * f + N(0, sqrt(2 f) * sigma_drift))
    error_k = offset + drift_k + N(0, sigma_noise)

with the drift starting at 0 (``SensorModel_::reset``) and f = 1/3600 Hz by default.
Note that the driving noise is multiplied by dt (not sqrt(dt)) as in that code, so the
drift wanders much less than sigma_drift in a flight; we keep Hector's model so that our
numbers compare with the paper's (it flew Hector in Gazebo).

The parameters default to ``quadrotor_sensors.gazebo.xacro`` (hector_quadrotor_gazebo):
IMU at 100 Hz, accelerometer noise 0.35, 0.35, 0.3 m/s^2 and drift 0.5 m/s^2, gyroscope
noise 0.05, 0.05, 0.015 rad/s and drift 0.1 rad/s; GPS at 4 Hz, drift 5 m, noise 0.01 m,
velocity drift 0, velocity noise 0.05 m/s. Do not change a default without a note in
docs/design.md#odometry.

The body is level (4-DoF, see :mod:`slam.trajectories`): the gyroscope measures
(0, 0, yaw rate) plus error and the accelerometer the specific force R^T (a - g), i.e.
+9.80665 m/s^2 on z at hover. GPS positions are local ENU metres from the launch point
(no geodetic conversion); GPS errors are added in the world frame, as Hector does.

Odometry (what the paper's Rat-SLAM consumes, Section 4 and Fig. 5), one sample per
camera frame: body-frame linear velocity with the GPS velocity error model (so its noise
is the GPS velocity noise, 0.05 m/s), and the yaw rate of the latest gyroscope sample.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import NamedTuple

import numpy as np
from scipy.signal import lfilter

from hwsim.support import ParameterError, check_field, check_vector3

from .trajectories import Trajectory, TrajectoryState

__all__ = [
    "ImuParams",
    "GpsParams",
    "AltimeterParams",
    "AltimeterSamples",
    "altimeter_samples",
    "simulate_altimeter",
    "SensorParams",
    "ImuSamples",
    "GpsSamples",
    "Odometry",
    "gauss_markov_error",
    "imu_samples",
    "gps_samples",
    "odometry_samples",
    "simulate_sensors",
    "integrate_odometry",
    "body_from_world",
]

HECTOR_DRIFT_FREQUENCY_HZ = 1.0 / 3600.0  # sensor_model.h: drift_frequency = 1.0/3600.0

# independent random streams per sensor, so that changing one sensor leaves the others
_STREAM_ACCEL, _STREAM_GYRO, _STREAM_GPS_POS, _STREAM_GPS_VEL, _STREAM_ODOM_VEL, _STREAM_ALT = 1, 2, 3, 4, 5, 6


#: the largest sensor rate (Hz) and noise or drift sigma (SI) that make physical sense: a
#: 100 kHz IMU, and sigmas of 1 km (m), 1 km/s^2 or 1000 rad/s
MAX_RATE_HZ = 1e5
MAX_SIGMA = 1e3


def _check(obj) -> None:
    """Every field: a 3-vector of noise or drift (>= 0), or a number (>= 0; a rate > 0),
    within the physical bounds :data:`MAX_RATE_HZ` and :data:`MAX_SIGMA`."""
    for f in fields(obj):
        if isinstance(getattr(obj, f.name), (list, tuple)):
            vec = check_field(obj, f.name, check_vector3, nonneg=True)
            if max(vec) > MAX_SIGMA:
                raise ParameterError(f"{type(obj).__name__}.{f.name}: must be <= {MAX_SIGMA:g}, got {list(vec)!r}")
        else:
            rate = f.name.startswith("rate")
            if f.name == "gravity_m_s2":
                limit = 100.0
            elif rate or f.name.endswith("frequency_hz"):
                limit = MAX_RATE_HZ
            else:
                limit = MAX_SIGMA
            check_field(obj, f.name, positive=rate, nonneg=not rate, maximum=limit)


@dataclass(frozen=True)
class ImuParams:
    """IMU (hector_gazebo_ros_imu) with quadrotor_sensors.gazebo.xacro defaults."""

    rate_hz: float = 100.0                                   # <updateRate>100.0
    accel_noise_m_s2: tuple[float, float, float] = (0.35, 0.35, 0.3)   # <accelGaussianNoise>
    accel_drift_m_s2: tuple[float, float, float] = (0.5, 0.5, 0.5)     # <accelDrift>
    accel_drift_frequency_hz: float = HECTOR_DRIFT_FREQUENCY_HZ
    gyro_noise_rad_s: tuple[float, float, float] = (0.05, 0.05, 0.015)  # <rateGaussianNoise>
    gyro_drift_rad_s: tuple[float, float, float] = (0.1, 0.1, 0.1)      # <rateDrift>
    gyro_drift_frequency_hz: float = HECTOR_DRIFT_FREQUENCY_HZ
    gravity_m_s2: float = 9.80665

    def __post_init__(self) -> None:
        _check(self)


@dataclass(frozen=True)
class GpsParams:
    """GPS (hector_gazebo_ros_gps) with quadrotor_sensors.gazebo.xacro defaults.

    The velocity error model is also the error of the odometry velocities.
    """

    rate_hz: float = 4.0                                        # <updateRate>4.0
    position_noise_m: tuple[float, float, float] = (0.01, 0.01, 0.01)    # <gaussianNoise>
    position_drift_m: tuple[float, float, float] = (5.0, 5.0, 5.0)       # <drift>
    position_drift_frequency_hz: float = HECTOR_DRIFT_FREQUENCY_HZ
    velocity_noise_m_s: tuple[float, float, float] = (0.05, 0.05, 0.05)  # <velocityGaussianNoise>
    velocity_drift_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)     # <velocityDrift>
    velocity_drift_frequency_hz: float = HECTOR_DRIFT_FREQUENCY_HZ

    def __post_init__(self) -> None:
        _check(self)


@dataclass(frozen=True)
class AltimeterParams:
    """A downward range altimeter with the noise model of Hector's sonar plugin.

    hector_gazebo_ros_sonar (sonar_sensor.urdf.xacro: ``<gaussianNoise>0.005``, no drift)
    measures the range to the ground; Hector's sonar reaches 3 m, which the paper's
    flights (4-30 m) leave, so the range here is a lidar altimeter's (docs/design.md#odometry).
    The ground is the plane z = 0 (landmark tops are not seen). Beyond ``max_range_m``
    a reading is NaN.
    """

    rate_hz: float = 10.0
    noise_m: float = 0.005                 # <gaussianNoise>0.005
    drift_m: float = 0.0
    drift_frequency_hz: float = HECTOR_DRIFT_FREQUENCY_HZ
    max_range_m: float = 40.0

    def __post_init__(self) -> None:
        _check(self)
        check_field(self, "max_range_m", positive=True)


@dataclass(frozen=True)
class SensorParams:
    """All sensor models; ``noise_free()`` zeroes every noise and drift."""

    imu: ImuParams = ImuParams()
    gps: GpsParams = GpsParams()
    altimeter: AltimeterParams = AltimeterParams()

    @staticmethod
    def noise_free() -> "SensorParams":
        zero = (0.0, 0.0, 0.0)
        return SensorParams(
            imu=replace(ImuParams(), accel_noise_m_s2=zero, accel_drift_m_s2=zero,
                        gyro_noise_rad_s=zero, gyro_drift_rad_s=zero),
            gps=replace(GpsParams(), position_noise_m=zero, position_drift_m=zero,
                        velocity_noise_m_s=zero, velocity_drift_m_s=zero),
            altimeter=replace(AltimeterParams(), noise_m=0.0, drift_m=0.0))


class ImuSamples(NamedTuple):
    """IMU samples, body frame (FLU)."""

    t_s: np.ndarray          # (n,)
    accel_m_s2: np.ndarray   # (n, 3) specific force
    gyro_rad_s: np.ndarray   # (n, 3) angular rate


class GpsSamples(NamedTuple):
    """GPS fixes, world frame (local ENU from the launch point)."""

    t_s: np.ndarray              # (n,)
    position_xyz_m: np.ndarray   # (n, 3)
    velocity_xyz_m_s: np.ndarray  # (n, 3)


class AltimeterSamples(NamedTuple):
    """Altimeter readings: height of the body above the ground (m; NaN out of range)."""

    t_s: np.ndarray          # (n,)
    height_m: np.ndarray     # (n,)


class Odometry(NamedTuple):
    """What the Rat-SLAM receives with each camera frame."""

    t_s: np.ndarray                # (n,)
    velocity_body_m_s: np.ndarray  # (n, 3) body-frame linear velocity (FLU)
    yaw_rate_rad_s: np.ndarray     # (n,)


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), stream]))


def gauss_markov_error(rng: np.random.Generator, n_steps: int, dt_s: float, noise, drift,
                       drift_frequency_hz, offset=0.0) -> np.ndarray:
    """Errors of ``n_steps`` updates of hector's SensorModel, one column per channel.

    ``noise``, ``drift``, ``drift_frequency_hz`` and ``offset`` broadcast to the channels
    (e.g. 3 axes). Row k is the error after the (k+1)-th ``update(dt)`` from ``reset()``.
    """
    noise, drift, freq, offset = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, float))
                                                       for x in (noise, drift, drift_frequency_hz, offset)))
    m = noise.shape[0]
    # draw order fixed (drift innovations, then white noise) so a seed gives one sequence
    w = rng.standard_normal((n_steps, m)) * (np.sqrt(2.0 * freq) * drift)
    white = rng.standard_normal((n_steps, m)) * noise
    out = np.empty((n_steps, m))
    for j in range(m):
        # drift_k = (1 - dt f) drift_{k-1} - dt w_k  (sensor_model.h), drift_{-1} = 0
        out[:, j] = lfilter([-dt_s], [1.0, -(1.0 - dt_s * freq[j])], w[:, j])
    return offset + out + white


def body_from_world(vectors_xyz: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Rotate world-frame vectors (n, 3) into the level body frame at ``yaw_rad`` (n,)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    v = np.asarray(vectors_xyz, float)
    return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)


def _world_from_body(vectors_xyz: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    return body_from_world(vectors_xyz, -np.asarray(yaw_rad))


def imu_samples(state: TrajectoryState, params: ImuParams, rng_accel: np.random.Generator,
                rng_gyro: np.random.Generator) -> ImuSamples:
    """IMU readings at the times of ``state`` (uniform at ``params.rate_hz``)."""
    n = state.t_s.shape[0]
    dt = 1.0 / params.rate_hz
    specific_force = state.acceleration_xyz_m_s2 + np.array([0.0, 0.0, params.gravity_m_s2])  # a - g
    accel = body_from_world(specific_force, state.yaw_rad)
    accel += gauss_markov_error(rng_accel, n, dt, params.accel_noise_m_s2, params.accel_drift_m_s2,
                                params.accel_drift_frequency_hz)
    gyro = np.zeros((n, 3))
    gyro[:, 2] = state.yaw_rate_rad_s  # level body: the angular rate is the yaw rate
    gyro += gauss_markov_error(rng_gyro, n, dt, params.gyro_noise_rad_s, params.gyro_drift_rad_s,
                               params.gyro_drift_frequency_hz)
    return ImuSamples(state.t_s, accel, gyro)


def gps_samples(state: TrajectoryState, params: GpsParams, rng_pos: np.random.Generator,
                rng_vel: np.random.Generator) -> GpsSamples:
    """GPS fixes at the times of ``state`` (uniform at ``params.rate_hz``)."""
    n = state.t_s.shape[0]
    dt = 1.0 / params.rate_hz
    pos = state.position_xyz_m + gauss_markov_error(rng_pos, n, dt, params.position_noise_m,
                                                    params.position_drift_m, params.position_drift_frequency_hz)
    vel = state.velocity_xyz_m_s + gauss_markov_error(rng_vel, n, dt, params.velocity_noise_m_s,
                                                      params.velocity_drift_m_s, params.velocity_drift_frequency_hz)
    return GpsSamples(state.t_s, pos, vel)


def altimeter_samples(state: TrajectoryState, params: AltimeterParams, rng: np.random.Generator
                      ) -> AltimeterSamples:
    """Altimeter readings at the times of ``state`` (uniform at ``params.rate_hz``)."""
    n = state.t_s.shape[0]
    err = gauss_markov_error(rng, n, 1.0 / params.rate_hz, params.noise_m, params.drift_m,
                             params.drift_frequency_hz)[:, 0]
    h = state.position_xyz_m[:, 2] + err
    h = np.where((state.position_xyz_m[:, 2] > params.max_range_m), np.nan, h)
    return AltimeterSamples(state.t_s, h)


def odometry_samples(state: TrajectoryState, imu: ImuSamples, params: GpsParams, rate_hz: float,
                     rng_vel: np.random.Generator) -> Odometry:
    """Odometry at the frame times of ``state``: noisy body velocity, gyroscope yaw rate."""
    n = state.t_s.shape[0]
    err = gauss_markov_error(rng_vel, n, 1.0 / rate_hz, params.velocity_noise_m_s,
                             params.velocity_drift_m_s, params.velocity_drift_frequency_hz)
    velocity_body = body_from_world(state.velocity_xyz_m_s + err, state.yaw_rad)
    # latest gyroscope sample at or before each frame (1 us slack for float times)
    idx = np.clip(np.searchsorted(imu.t_s, state.t_s + 1e-6, side="right") - 1, 0, imu.t_s.size - 1)
    return Odometry(state.t_s, velocity_body, imu.gyro_rad_s[idx, 2].copy())


def simulate_sensors(trajectory: Trajectory, seed: int, params: SensorParams = SensorParams(),
                     frame_rate_hz: float = 10.0) -> tuple[ImuSamples, GpsSamples, Odometry]:
    """IMU, GPS and odometry of a flight; the same seed gives the same samples
    (the altimeter has its own stream: :func:`simulate_altimeter`)."""
    imu = imu_samples(trajectory.resample(params.imu.rate_hz), params.imu,
                      _rng(seed, _STREAM_ACCEL), _rng(seed, _STREAM_GYRO))
    gps = gps_samples(trajectory.resample(params.gps.rate_hz), params.gps,
                      _rng(seed, _STREAM_GPS_POS), _rng(seed, _STREAM_GPS_VEL))
    odom = odometry_samples(trajectory.resample(frame_rate_hz), imu, params.gps, frame_rate_hz,
                            _rng(seed, _STREAM_ODOM_VEL))
    return imu, gps, odom


def simulate_altimeter(trajectory: Trajectory, seed: int, params: AltimeterParams = AltimeterParams()
                       ) -> AltimeterSamples:
    """The altimeter of a flight, from its own random stream (the other sensors' samples do
    not change when it is added)."""
    return altimeter_samples(trajectory.resample(params.rate_hz), params, _rng(seed, _STREAM_ALT))


def integrate_odometry(odom: Odometry, start_xyz_m=(0.0, 0.0, 0.0), start_yaw_rad: float = 0.0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Dead reckoning: trapezoidal integration of yaw rate, then of world-frame velocity.

    Returns positions (n, 3) and (unwrapped) yaws (n,) at the odometry times.
    """
    t = odom.t_s
    dt = np.diff(t)
    yaw = start_yaw_rad + np.concatenate([[0.0], np.cumsum(0.5 * dt * (odom.yaw_rate_rad_s[1:] + odom.yaw_rate_rad_s[:-1]))])
    v_world = _world_from_body(odom.velocity_body_m_s, yaw)
    steps = 0.5 * dt[:, None] * (v_world[1:] + v_world[:-1])
    pos = np.asarray(start_xyz_m, float) + np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    return pos, yaw
