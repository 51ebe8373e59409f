"""Sensor models (issue 4): Hector's error model, IMU, GPS and odometry for the Rat-SLAM.

Statistical checks allow ``N_SE`` = 4 standard errors of the estimate they test (the
standard error from the sample size: sd / sqrt(n) for a mean, sd sqrt(2 / n) relative
for a variance, 1 / sqrt(2 n) relative for a standard deviation, 1 / sqrt(n) for a
correlation), a two-sided false-alarm rate of 6e-5 per check for a new seed.
Deterministic checks are bounded by quadrature error and rounding (u = eps / 2).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hwsim.support import ParameterError
from slam.sensors import (
    GpsParams,
    ImuParams,
    SensorParams,
    body_from_world,
    gauss_markov_error,
    imu_samples,
    integrate_odometry,
    odometry_samples,
    simulate_sensors,
)
from slam.trajectories import FlightParams, builtin_trajectory

FRAME_HZ = 10.0
N_SE = 4.0
U = float(np.finfo(float).eps) / 2


@pytest.fixture(scope="module")
def t1():
    return builtin_trajectory("T1")


def test_defaults_are_the_hector_quadrotor_values():
    # quadrotor_sensors.gazebo.xacro; these numbers are what makes ours compare with the paper
    imu, gps = ImuParams(), GpsParams()
    assert imu.rate_hz == 100.0 and gps.rate_hz == 4.0
    assert imu.accel_noise_m_s2 == (0.35, 0.35, 0.3) and imu.accel_drift_m_s2 == (0.5, 0.5, 0.5)
    assert imu.gyro_noise_rad_s == (0.05, 0.05, 0.015) and imu.gyro_drift_rad_s == (0.1, 0.1, 0.1)
    assert gps.position_drift_m == (5.0, 5.0, 5.0) and gps.position_noise_m == (0.01, 0.01, 0.01)
    assert gps.velocity_noise_m_s == (0.05, 0.05, 0.05) and gps.velocity_drift_m_s == (0.0, 0.0, 0.0)
    assert imu.accel_drift_frequency_hz == gps.position_drift_frequency_hz == 1.0 / 3600.0


def test_noise_free_odometry_integrates_to_the_ground_truth_of_t1(t1):
    _, _, odom = simulate_sensors(t1, seed=0, params=SensorParams.noise_free(), frame_rate_hz=FRAME_HZ)
    truth = t1.state(odom.t_s)
    pos, yaw = integrate_odometry(odom, truth.position_xyz_m[0], truth.yaw_rad[0])
    assert np.linalg.norm(pos - truth.position_xyz_m, axis=1).max() < 0.01   # issue 4's requirement: 1 cm
    # trapezoidal yaw through the turns at h = 0.1 s. By its Peano kernel the trapezoid's
    # error up to a frame is (h^2/12) (r'(t) - r'(0)) plus at most h^3 / (72 sqrt 3) times
    # the total variation of r'' (the kernel's antiderivative, jumps of r'' included), with
    # r the yaw rate: r' is the yaw acceleration (at most the limit), TV(r'') is measured on
    # a fine grid
    h = 1 / FRAME_HZ
    tf = np.arange(0.0, t1.duration_s, 1e-4)
    rate = t1.state(tf).yaw_rate_rad_s
    r2 = np.diff(rate, 2) / 1e-4**2
    bound = h**2 / 12 * math.radians(FlightParams().max_yaw_accel_deg_s2) + h**3 / (72 * math.sqrt(3)) * np.abs(
        np.diff(r2)).sum()
    assert np.abs(yaw - truth.yaw_rad).max() <= bound
    # and the velocities really are body-frame: forward flight shows as +x in the body. On
    # the legs the body faces the direction of travel, so x carries the whole horizontal
    # speed (to the rounding of a rotation, a few u)
    moving = np.linalg.norm(truth.velocity_xyz_m_s[:, :2], axis=1) > 1.0
    speed = np.linalg.norm(truth.velocity_xyz_m_s[moving, :2], axis=1)
    assert np.all(odom.velocity_body_m_s[moving, 0] >= speed * (1 - 16 * U))


def test_noise_free_imu_measures_specific_force_and_yaw_rate(t1):
    imu, gps, _ = simulate_sensors(t1, seed=0, params=SensorParams.noise_free())
    truth = t1.state(imu.t_s)
    hover = np.linalg.norm(truth.velocity_xyz_m_s, axis=1) + np.linalg.norm(truth.acceleration_xyz_m_s2, axis=1) == 0
    assert hover.any()
    # R^T (a - g) with a = 0: a rotation of (0, 0, g), exact on z and a few u of g elsewhere
    g_tol = 16 * U * 9.80665
    np.testing.assert_allclose(imu.accel_m_s2[hover], np.tile([0, 0, 9.80665], (hover.sum(), 1)), rtol=0, atol=g_tol)
    # rotating the specific force back to the world and adding g gives the acceleration:
    # two rotations and two sums of terms up to |a| + g, a few u each
    world = body_from_world(imu.accel_m_s2, -truth.yaw_rad) - [0, 0, 9.80665]
    a_scale = np.abs(truth.acceleration_xyz_m_s2).max() + 9.80665
    np.testing.assert_allclose(world, truth.acceleration_xyz_m_s2, rtol=0, atol=16 * U * a_scale)
    np.testing.assert_allclose(imu.gyro_rad_s[:, 2], truth.yaw_rate_rad_s, atol=0)
    assert np.all(imu.gyro_rad_s[:, :2] == 0)
    # times k / rate: one division each, differences of values up to the duration
    t_tol = 4 * U * imu.t_s.max()
    np.testing.assert_allclose(np.diff(imu.t_s), 0.01, rtol=0, atol=t_tol)
    np.testing.assert_allclose(np.diff(gps.t_s), 0.25, rtol=0, atol=t_tol)
    np.testing.assert_allclose(gps.position_xyz_m, t1.state(gps.t_s).position_xyz_m, atol=0)


def test_white_noise_has_the_configured_sigma():
    rng = np.random.default_rng(7)
    n = 20000
    e = gauss_markov_error(rng, n, 0.01, noise=(0.35, 0.35, 0.3), drift=0.0, drift_frequency_hz=1 / 3600)
    # sample sd: standard error 1 / sqrt(2 n) = 0.5 % relative
    np.testing.assert_allclose(e.std(axis=0), [0.35, 0.35, 0.3], rtol=N_SE / math.sqrt(2 * n))
    # sample mean: standard error sd / sqrt(n)
    assert np.all(np.abs(e.mean(axis=0)) <= N_SE * np.array([0.35, 0.35, 0.3]) / math.sqrt(n))
    assert abs(np.corrcoef(e[:-1, 0], e[1:, 0])[0, 1]) < N_SE / math.sqrt(n)  # white: no lag-1 correlation


@pytest.mark.parametrize("freq_hz", [1.0 / 3600.0, 0.5])
def test_drift_variance_follows_the_gauss_markov_recursion(freq_hz):
    # drift_k = a drift_{k-1} - dt w_k, w ~ N(0, 2 f sigma_d^2), a = 1 - dt f, drift_-1 = 0:
    # Var(drift_k) = dt^2 2 f sigma_d^2 (1 - a^(2(k+1))) / (1 - a^2)   (sensor_model.h)
    dt, sigma_d, n, m = 0.01, 0.5, 1500, 4000
    e = gauss_markov_error(np.random.default_rng(1), n, dt, noise=np.zeros(m), drift=sigma_d,
                           drift_frequency_hz=freq_hz)
    a = 1.0 - dt * freq_hz
    for k in (99, 499, 1499):
        predicted = dt**2 * 2 * freq_hz * sigma_d**2 * (1 - a ** (2 * (k + 1))) / (1 - a * a)
        # 4000 channels: the sample variance's standard error is sqrt(2 / 4000) = 2.2 %
        assert e[k].var() == pytest.approx(predicted, rel=N_SE * math.sqrt(2 / m))


def _trapezoid_weights(n: int, dt: float) -> np.ndarray:
    w = np.full(n, dt)
    w[0] = w[-1] = dt / 2
    return w


def test_velocity_noise_drift_grows_as_predicted(t1):
    # odometry velocity error is white (GPS velocity noise 0.05 m/s, velocity drift 0), so
    # the dead-reckoned position error after n frames has Var = sigma^2 sum(w_j^2) per axis
    # (w = trapezoid weights): a random walk, growing like sqrt(t)
    params = replace(SensorParams.noise_free(), gps=GpsParams())
    truth = t1.resample(FRAME_HZ)
    imu, _, _ = simulate_sensors(t1, 0, params)
    n_seeds = 600
    ends = {k: [] for k in (100, 250, truth.t_s.size - 1)}
    for seed in range(n_seeds):
        odom = odometry_samples(truth, imu, params.gps, FRAME_HZ, np.random.default_rng(seed))
        pos, _ = integrate_odometry(odom, truth.position_xyz_m[0], truth.yaw_rad[0])
        for k in ends:
            ends[k].append(pos[k] - truth.position_xyz_m[k])
    for k, errs in ends.items():
        predicted = 0.05**2 * np.sum(_trapezoid_weights(k + 1, 1 / FRAME_HZ) ** 2)
        # 600 runs: the sample variance's standard error is sqrt(2 / 600) = 5.8 %
        np.testing.assert_allclose(np.var(errs, axis=0), predicted, rtol=N_SE * math.sqrt(2 / n_seeds))


def test_gyro_noise_and_drift_give_the_predicted_yaw_error(t1):
    # the yaw error of dead reckoning is linear in the gyro's Gaussian innovations, so its
    # variance follows from the model: white part sigma_n^2 sum(c_j^2), drift part
    # sum_i (dt sum_{j: k_j >= i} c_j a^(k_j - i))^2 2 f sigma_d^2, with c_j the trapezoid
    # weights of the frames and k_j their IMU sample index. A large drift makes it count.
    imu_p = replace(ImuParams(), gyro_drift_rad_s=(0.0, 0.0, 0.5), gyro_drift_frequency_hz=0.2,
                    accel_noise_m_s2=(0, 0, 0), accel_drift_m_s2=(0, 0, 0))
    params = replace(SensorParams.noise_free(), imu=imu_p)
    imu_state = t1.resample(imu_p.rate_hz)
    truth = t1.resample(FRAME_HZ)
    n_frames = truth.t_s.size
    k_j = np.round(truth.t_s * imu_p.rate_hz).astype(int)
    c = _trapezoid_weights(n_frames, 1 / FRAME_HZ)
    dt, f = 1 / imu_p.rate_hz, imu_p.gyro_drift_frequency_hz
    a = 1 - dt * f
    sigma_n, sigma_d = imu_p.gyro_noise_rad_s[2], imu_p.gyro_drift_rad_s[2]
    i = np.arange(k_j[-1] + 1)
    coeff = np.array([dt * np.sum(c[k_j >= ii] * a ** (k_j[k_j >= ii] - ii)) for ii in i])
    predicted = sigma_n**2 * np.sum(c**2) + np.sum(coeff**2) * 2 * f * sigma_d**2
    errs = []
    n_runs = 500
    for seed in range(n_runs):
        rng = np.random.default_rng(seed)
        imu = imu_samples(imu_state, imu_p, np.random.default_rng(10_000 + seed), rng)
        odom = odometry_samples(truth, imu, params.gps, FRAME_HZ, rng)
        _, yaw = integrate_odometry(odom, truth.position_xyz_m[0], truth.yaw_rad[0])
        errs.append(yaw[-1] - truth.yaw_rad[-1])
    # 500 runs: the sample variance's standard error is sqrt(2 / 500) = 6.3 %. The
    # noise-free part (trapezoid error, ~1e-3 rad) is far below the predicted sd (~1 rad).
    assert np.var(errs) == pytest.approx(predicted, rel=N_SE * math.sqrt(2 / n_runs))
    assert np.sum(coeff**2) * 2 * f * sigma_d**2 > sigma_n**2 * np.sum(c**2)  # the drift dominates


def test_seeded_and_independent_streams(t1):
    a = simulate_sensors(t1, seed=5)
    b = simulate_sensors(t1, seed=5)
    c = simulate_sensors(t1, seed=6)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)
    assert not np.array_equal(a[0].accel_m_s2, c[0].accel_m_s2)
    # changing the GPS model leaves the IMU samples as they were
    d = simulate_sensors(t1, seed=5, params=SensorParams(gps=GpsParams(position_drift_m=(1, 1, 1))))
    np.testing.assert_array_equal(a[0].accel_m_s2, d[0].accel_m_s2)


def test_gps_velocity_noise_is_the_odometry_noise(t1):
    _, gps, odom = simulate_sensors(t1, seed=3)
    truth_gps = t1.state(gps.t_s)
    truth_odom = t1.state(odom.t_s)
    err_gps = gps.velocity_xyz_m_s - truth_gps.velocity_xyz_m_s
    err_odom = odom.velocity_body_m_s - body_from_world(truth_odom.velocity_xyz_m_s, truth_odom.yaw_rad)
    # sample sd: standard error 1 / sqrt(2 n) relative (~200 GPS and ~500 frame samples)
    np.testing.assert_allclose(err_gps.std(axis=0), 0.05, rtol=N_SE / math.sqrt(2 * err_gps.shape[0]))
    np.testing.assert_allclose(err_odom.std(axis=0), 0.05, rtol=N_SE / math.sqrt(2 * err_odom.shape[0]))


def test_sensor_params_are_validated():
    with pytest.raises(ParameterError, match="accel_noise_m_s2"):
        ImuParams(accel_noise_m_s2=(0.1, 0.2))
    with pytest.raises(ParameterError, match="rate_hz"):
        GpsParams(rate_hz=0)
    with pytest.raises(ParameterError, match="gyro_drift_frequency_hz"):
        ImuParams(gyro_drift_frequency_hz=float("nan"))
