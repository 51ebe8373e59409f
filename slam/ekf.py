"""The baseline of Table 3: an extended Kalman filter fusing GPS and IMU (Section 5.4).

The paper compares its Rat-SLAM with "an EKF ... through the fusion of GPS and IMU
measurements" without writing the filter down; this is ours, for the level 4-DoF body of
:mod:`slam.trajectories` (roll = pitch = 0) and the Hector sensor models of
:mod:`slam.sensors`. It runs on the same :class:`~slam.datasets.Dataset` as the Rat-SLAM
(``dataset.imu``, ``dataset.gps``) and returns its estimate at the frame times.

State (11), world frame ENU, SI units::

    x = [p (3, m), v (3, m/s), psi (rad, unwrapped), b (gyro z bias, rad/s), d (3, GPS drift, m)]

Process model (continuous time; f is the accelerometer's specific force in the body
frame FLU, omega_z the gyroscope's yaw rate, g e_z gravity):

    dp/dt   = v
    dv/dt   = R_z(psi) (f - n_a) - g e_z          (level body: f = R_z^T (a + g e_z))
    dpsi/dt = omega_z - b - n_g
    db/dt   = -f_b b + w_b                        (Hector's drift: Gauss-Markov, f_b = 1/3600 Hz)
    dd/dt   = -f_d d + w_d                        (the GPS position drift, the same model)

discretised between consecutive events (IMU samples, GPS fixes, frames) over dt with the
IMU linearly interpolated to the interval's midpoint (a trapezoid over each IMU interval)
and the heading at the midpoint, psi_m = psi + (omega_z - b) dt / 2:

    psi' = psi + (omega_z - b) dt,     a = R_z(psi_m) f - g e_z
    p'   = p + v dt + a dt^2 / 2,      v' = v + a dt,
    b'   = (1 - f_b dt) b,             d' = (1 - f_d dt) d.

F = dx'/dx has dp'/dv = I dt, dp'/dpsi = R_z'(psi_m) f dt^2 / 2, dv'/dpsi = R_z'(psi_m) f dt,
dp'/db and dv'/db = the same times -dt/2, dpsi'/db = -dt. The process noise is that of
white noise held per IMU sample, written as a spectral density so that any split of an
interval gives the same covariance: q_a = sigma_a^2 / rate_imu (per body axis, rotated
into the world: Q_vv = R q_a R^T dt, Q_pv = ... dt^2/2, Q_pp = ... dt^3/3),
q_g = sigma_g^2 / rate_imu (Q_psipsi = q_g dt). The bias and drift walks follow Hector's
``sensor_model.h``, whose drift innovation per update of period T is T sqrt(2 f) sigma_drift:
q_b = T_imu 2 f_b sigma_bdrift^2, q_d = T_gps 2 f_d sigma_ddrift^2 (Q = q dt).

Measurement model (each GPS fix):

    z_p = p + d + n_p,   R_p = sigma_p^2          (Hector: 0.01 m white, 5 m drift in d)
    z_v = v + n_v,       R_v = sigma_v^2          (Hector: 0.05 m/s white, no drift)

with a floor of ``min_sigma`` on each sigma (1 mm, 1 mm/s) so that a noise-free dataset
still gives a well-conditioned innovation covariance; the update uses the Joseph form.
GPS velocity is fused unless ``use_gps_velocity`` is false (a receiver without Doppler).

Initial state: the launch pose of the ground truth (known by definition, as for the
Rat-SLAM), the first fix's velocity, b = 0 and d = 0 (Hector resets its drifts to 0, and
the GPS of a bag is local ENU about its first fix).

The noise parameters come from the sensors the dataset was flown with
(:meth:`EkfParams.for_dataset`: its recorded ``[imu]`` and ``[gps]`` tables, else
Hector's defaults). The accelerometer's drift (0.5 m/s^2 in Hector, but it wanders by
about 0.01 m/s^2 in a minute, see :mod:`slam.sensors`) is not modelled.

References: Hector's ``sensor_model.h`` and ``quadrotor_sensors.gazebo.xacro``; the EKF
as in Thrun, Burgard and Fox, Probabilistic Robotics (2005), Table 3.3; Joseph form,
Bucy and Joseph (1968).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hwsim.support import ParameterError, params_from_mapping

from .errors import InputError
from .sensors import GpsParams, ImuParams
from .trajectories import wrap_angle_rad

__all__ = ["EkfParams", "EkfResult", "run_ekf", "STATE_NAMES"]

STATE_NAMES = ("px_m", "py_m", "pz_m", "vx_m_s", "vy_m_s", "vz_m_s", "yaw_rad", "gyro_bias_rad_s",
               "gps_drift_x_m", "gps_drift_y_m", "gps_drift_z_m")
_P, _V, _PSI, _B, _D = slice(0, 3), slice(3, 6), 6, 7, slice(8, 11)
_N = 11
_TIME_TOL_S = 1e-9   # events closer than this are one event (frame and IMU grids coincide)


def _vec3(obj, name: str) -> None:
    value = getattr(obj, name)
    try:
        vec = tuple(float(v) for v in (value if isinstance(value, (list, tuple)) else (value,) * 3))
    except (TypeError, ValueError):
        raise ParameterError(f"EkfParams.{name}: expected 3 numbers, got {value!r}") from None
    if len(vec) != 3 or not all(math.isfinite(v) and v >= 0 for v in vec):
        raise ParameterError(f"EkfParams.{name}: expected 3 finite numbers >= 0, got {value!r}")
    object.__setattr__(obj, name, vec)


@dataclass(frozen=True)
class EkfParams:
    """Noise model of the filter (defaults: Hector's sensors, :mod:`slam.sensors`).

    Attributes
    ----------
    imu_rate_hz, gps_rate_hz : sample rates (Hz, > 0), which turn the per-sample noise into densities.
    accel_noise_m_s2 : white noise of each accelerometer sample, body x, y, z (m/s^2, >= 0).
    gyro_noise_rad_s : white noise of each gyroscope z sample (rad/s, >= 0).
    gyro_drift_rad_s, gyro_drift_frequency_hz : Hector's drift of the gyroscope z (the bias b).
    gps_position_noise_m, gps_position_drift_m, gps_drift_frequency_hz : GPS position
        white noise and drift (the state d), per world axis.
    gps_velocity_noise_m_s : GPS velocity white noise, per world axis.
    use_gps_velocity : ablation switch: fuse the GPS velocity too; False is a receiver
        without Doppler.
    min_sigma : guard: floor on every measurement sigma (m, m/s), > 0; 1e-3 keeps the
        innovation covariance of a noise-free dataset well conditioned.
    gravity_m_s2 : g (m/s^2), Hector's.
    """

    imu_rate_hz: float = 100.0
    gps_rate_hz: float = 4.0
    accel_noise_m_s2: tuple[float, float, float] = (0.35, 0.35, 0.3)
    gyro_noise_rad_s: float = 0.015
    gyro_drift_rad_s: float = 0.1
    gyro_drift_frequency_hz: float = 1.0 / 3600.0
    gps_position_noise_m: tuple[float, float, float] = (0.01, 0.01, 0.01)
    gps_position_drift_m: tuple[float, float, float] = (5.0, 5.0, 5.0)
    gps_drift_frequency_hz: float = 1.0 / 3600.0
    gps_velocity_noise_m_s: tuple[float, float, float] = (0.05, 0.05, 0.05)
    use_gps_velocity: bool = True
    min_sigma: float = 1e-3
    gravity_m_s2: float = 9.80665

    def __post_init__(self) -> None:
        for name in ("accel_noise_m_s2", "gps_position_noise_m", "gps_position_drift_m", "gps_velocity_noise_m_s"):
            _vec3(self, name)
        for name in ("imu_rate_hz", "gps_rate_hz", "gyro_noise_rad_s", "gyro_drift_rad_s",
                     "gyro_drift_frequency_hz", "gps_drift_frequency_hz", "min_sigma", "gravity_m_s2"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ParameterError(f"EkfParams.{name}: expected a finite number >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        for name in ("imu_rate_hz", "gps_rate_hz", "min_sigma"):
            if getattr(self, name) <= 0:
                raise ParameterError(f"EkfParams.{name}: must be > 0, got {getattr(self, name)!r}")
        if not isinstance(self.use_gps_velocity, bool):
            raise ParameterError("EkfParams.use_gps_velocity: expected true or false")

    @staticmethod
    def from_sensors(imu: ImuParams = ImuParams(), gps: GpsParams = GpsParams(), **overrides: Any) -> "EkfParams":
        """The filter matched to the sensor models a flight was simulated with."""
        base = EkfParams(
            imu_rate_hz=imu.rate_hz, gps_rate_hz=gps.rate_hz, accel_noise_m_s2=imu.accel_noise_m_s2,
            gyro_noise_rad_s=imu.gyro_noise_rad_s[2], gyro_drift_rad_s=imu.gyro_drift_rad_s[2],
            gyro_drift_frequency_hz=imu.gyro_drift_frequency_hz, gps_position_noise_m=gps.position_noise_m,
            gps_position_drift_m=gps.position_drift_m, gps_drift_frequency_hz=gps.position_drift_frequency_hz,
            gps_velocity_noise_m_s=tuple(math.hypot(n, d) for n, d in zip(gps.velocity_noise_m_s,
                                                                           gps.velocity_drift_m_s)))
        return replace(base, **overrides)

    @staticmethod
    def for_dataset(dataset, **overrides: Any) -> "EkfParams":
        """:meth:`from_sensors` with the ``[imu]`` and ``[gps]`` tables a dataset recorded
        (a simulated flight or its folder), else Hector's defaults (e.g. a bag)."""
        cfg = dataset.metadata.get("config", {}) if isinstance(dataset.metadata, dict) else {}
        tables = {}
        for name, cls in (("imu", ImuParams), ("gps", GpsParams)):
            table = cfg.get(name) if isinstance(cfg, Mapping) else None
            tables[name] = (params_from_mapping(cls, dict(table), f"dataset [{name}]")
                            if isinstance(table, Mapping) else cls())
        return EkfParams.from_sensors(tables["imu"], tables["gps"], **overrides)


class EkfResult(NamedTuple):
    """The filter's estimate at the frame times."""

    t_s: NDArray[np.float64]                 # (n,)
    position_xyz_m: NDArray[np.float64]      # (n, 3)
    velocity_xyz_m_s: NDArray[np.float64]    # (n, 3)
    yaw_rad: NDArray[np.float64]             # (n,), in [-pi, pi)
    position_sigma_m: NDArray[np.float64]    # (n, 3), sqrt of the covariance diagonal
    yaw_sigma_rad: NDArray[np.float64]       # (n,)
    gyro_bias_rad_s: NDArray[np.float64]     # (n,)


def _rot(psi: float) -> NDArray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _drot(psi: float) -> NDArray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])


def _merge_times(*arrays: NDArray) -> NDArray:
    t = np.sort(np.concatenate([np.asarray(a, float) for a in arrays]))
    keep = np.concatenate([[True], np.diff(t) > _TIME_TOL_S])
    return t[keep]


def _index_at(events: NDArray, t: NDArray) -> NDArray:
    """Index into ``events`` of each time in ``t`` (each is within tolerance of one)."""
    i = np.clip(np.searchsorted(events, t - _TIME_TOL_S), 0, events.size - 1)
    return i


class _Noise(NamedTuple):
    """The filter's noise, from :class:`EkfParams` (the module docstring): process densities
    q_a (3, body axes), q_g, q_b, q_d (3); the measurement matrix h and covariance r; and
    r_vel, the GPS velocity's variance (3), which also sets the initial velocity's."""

    q_a: NDArray
    q_g: float
    q_b: float
    q_d: NDArray
    h: NDArray
    r: NDArray
    r_vel: NDArray


def _noise(p: EkfParams) -> _Noise:
    q_a = np.square(p.accel_noise_m_s2) / p.imu_rate_hz
    q_g = p.gyro_noise_rad_s ** 2 / p.imu_rate_hz
    q_b = (2.0 * p.gyro_drift_frequency_hz * p.gyro_drift_rad_s ** 2) / p.imu_rate_hz
    q_d = (2.0 * p.gps_drift_frequency_hz * np.square(p.gps_position_drift_m)) / p.gps_rate_hz
    r_pos = np.maximum(np.asarray(p.gps_position_noise_m), p.min_sigma) ** 2
    r_vel = np.maximum(np.asarray(p.gps_velocity_noise_m_s), p.min_sigma) ** 2
    if p.use_gps_velocity:
        h = np.zeros((6, _N))
        h[0:3, _P] = np.eye(3)
        h[0:3, _D] = np.eye(3)
        h[3:6, _V] = np.eye(3)
        r = np.diag(np.concatenate([r_pos, r_vel]))
    else:
        h = np.zeros((3, _N))
        h[:, _P] = np.eye(3)
        h[:, _D] = np.eye(3)
        r = np.diag(r_pos)
    return _Noise(q_a, q_g, q_b, q_d, h, r, r_vel)


def _predict(x: NDArray, cov: NDArray, f_mat: NDArray, dt: float, f_b: NDArray, w: float, p: EkfParams,
             noise: _Noise) -> tuple[NDArray, NDArray]:
    """One interval of the process model (the module docstring): the state and covariance
    after ``dt`` with specific force ``f_b`` and yaw rate ``w`` at its midpoint; ``f_mat``
    is scratch space for F."""
    g = np.array([0.0, 0.0, p.gravity_m_s2])
    rate = w - x[_B]
    psi_m = x[_PSI] + 0.5 * rate * dt
    rot, drot = _rot(psi_m), _drot(psi_m)
    acc = rot @ f_b - g
    d_acc = drot @ f_b                            # d a / d psi
    x_new = x.copy()
    x_new[_P] = x[_P] + x[_V] * dt + 0.5 * acc * dt * dt
    x_new[_V] = x[_V] + acc * dt
    x_new[_PSI] = x[_PSI] + rate * dt
    x_new[_B] = (1.0 - p.gyro_drift_frequency_hz * dt) * x[_B]
    x_new[_D] = (1.0 - p.gps_drift_frequency_hz * dt) * x[_D]
    f_mat[:] = np.eye(_N)
    f_mat[_P, _V] = np.eye(3) * dt
    f_mat[_P, _PSI] = 0.5 * dt * dt * d_acc
    f_mat[_P, _B] = 0.5 * dt * dt * d_acc * (-0.5 * dt)
    f_mat[_V, _PSI] = dt * d_acc
    f_mat[_V, _B] = dt * d_acc * (-0.5 * dt)
    f_mat[_PSI, _B] = -dt
    f_mat[_B, _B] = 1.0 - p.gyro_drift_frequency_hz * dt
    f_mat[_D, _D] = np.eye(3) * (1.0 - p.gps_drift_frequency_hz * dt)
    qa_w = rot @ np.diag(noise.q_a) @ rot.T       # accelerometer noise in the world frame
    q = np.zeros((_N, _N))
    q[_P, _P] = qa_w * dt ** 3 / 3.0
    q[_P, _V] = qa_w * dt ** 2 / 2.0
    q[_V, _P] = q[_P, _V]
    q[_V, _V] = qa_w * dt
    q[_PSI, _PSI] = noise.q_g * dt
    q[_B, _B] = noise.q_b * dt
    q[_D, _D] = np.diag(noise.q_d * dt)
    return x_new, f_mat @ cov @ f_mat.T + q


def _update(x: NDArray, cov: NDArray, z: NDArray, noise: _Noise) -> tuple[NDArray, NDArray]:
    """A GPS fix ``z`` (position, and velocity if fused): the Kalman update, Joseph form."""
    h, r = noise.h, noise.r
    innovation = z - h @ x
    s = h @ cov @ h.T + r
    k_gain = np.linalg.solve(s, h @ cov).T          # K = P H^T S^-1 (S symmetric)
    x = x + k_gain @ innovation
    a = np.eye(_N) - k_gain @ h
    cov = a @ cov @ a.T + k_gain @ r @ k_gain.T    # Joseph form
    return x, 0.5 * (cov + cov.T)


def run_ekf(dataset, params: EkfParams | None = None) -> EkfResult:
    """Run the EKF over a dataset's IMU and GPS; the estimate at the frame times.

    ``params`` defaults to :meth:`EkfParams.for_dataset`. Frames before the first IMU
    sample or after the last are propagated with the nearest sample.
    """
    p = params if params is not None else EkfParams.for_dataset(dataset)
    imu, gps = dataset.imu, dataset.gps
    if gps.t_s.size == 0:
        raise InputError(f"{dataset.name}: no GPS fixes; the EKF fuses GPS and IMU and needs both")
    if imu.t_s.size < 2:
        raise InputError(f"{dataset.name}: need at least 2 IMU samples for the EKF, got {imu.t_s.size}")
    t_frames = np.asarray(dataset.t_s, float)
    t0 = float(t_frames[0])
    gps_keep = gps.t_s >= t0 - _TIME_TOL_S
    t_gps, z_pos, z_vel = gps.t_s[gps_keep], gps.position_xyz_m[gps_keep], gps.velocity_xyz_m_s[gps_keep]
    events = _merge_times(imu.t_s[imu.t_s > t0], t_gps, t_frames)
    events = events[events >= t0 - _TIME_TOL_S]
    gps_at = np.zeros(events.size, dtype=np.int64) - 1
    gps_at[_index_at(events, t_gps)] = np.arange(t_gps.size)
    frame_at = np.zeros(events.size, dtype=np.int64) - 1
    frame_at[_index_at(events, t_frames)] = np.arange(t_frames.size)

    # the IMU at each interval's midpoint (linear between samples: a trapezoid per sample pair)
    mid = 0.5 * (events[1:] + events[:-1])
    f_mid = np.stack([np.interp(mid, imu.t_s, imu.accel_m_s2[:, j]) for j in range(3)], axis=1)
    w_mid = np.interp(mid, imu.t_s, imu.gyro_rad_s[:, 2])
    dts = np.diff(events)
    noise = _noise(p)

    x = np.zeros(_N)
    x[_P] = dataset.position_xyz_m[0]
    x[_PSI] = float(dataset.yaw_rad[0])
    first_fix = int(np.searchsorted(t_gps, t0 + _TIME_TOL_S, side="right")) - 1
    if first_fix >= 0 and abs(t_gps[first_fix] - t0) <= _TIME_TOL_S:
        x[_V] = z_vel[first_fix]
    cov = np.zeros((_N, _N))
    cov[_P, _P] = np.eye(3) * p.min_sigma ** 2                 # the launch pose is known
    cov[_V, _V] = np.diag(noise.r_vel if x[_V].any() else np.full(3, 1.0))
    cov[_PSI, _PSI] = (1e-3) ** 2
    cov[_B, _B] = max(p.gyro_drift_rad_s * 1e-2, 1e-6) ** 2
    cov[_D, _D] = np.eye(3) * p.min_sigma ** 2

    n = t_frames.size
    out_p, out_v = np.empty((n, 3)), np.empty((n, 3))
    out_yaw, out_b, out_sp, out_sy = np.empty(n), np.empty(n), np.empty((n, 3)), np.empty(n)
    f_mat = np.eye(_N)
    for i in range(events.size):
        if i > 0:
            x, cov = _predict(x, cov, f_mat, float(dts[i - 1]), f_mid[i - 1], float(w_mid[i - 1]), p, noise)
        j = int(gps_at[i])
        if j >= 0:
            x, cov = _update(x, cov, np.concatenate([z_pos[j], z_vel[j]]) if p.use_gps_velocity else z_pos[j], noise)
        k = int(frame_at[i])
        if k >= 0:
            out_p[k], out_v[k], out_yaw[k], out_b[k] = x[_P], x[_V], x[_PSI], x[_B]
            out_sp[k] = np.sqrt(np.diag(cov)[_P])
            out_sy[k] = math.sqrt(cov[_PSI, _PSI])
    return EkfResult(t_frames.copy(), out_p, out_v, wrap_angle_rad(out_yaw), out_sp, out_sy, out_b)
