"""Odometry (slam.odometry): phase correlation, dead reckoning, the visual-inertial source.

Every check of the visual-inertial source is paired with an ablation that must change its
result (blank down frames, no gyroscope yaw, a gyroscope bias, no swing correction, a scaled
altimeter, a blank frame without the min_peak guard), so that a check which cannot fail is
noticed. Tolerances follow docs/design.md#test-bounds: float rounding (u = eps / 2), the
structure of the sub-pixel estimator (a vertex within half a pixel of the true shift), the
renderer's texel sampling (one texel), the sensor noise of the flight (4 standard
deviations) and, for the statistical check, 4 standard errors.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage

from hwsim.support import MemslamError
from slam.dataset import GroundTruth
from slam.datasets import simulate
from slam.errors import InputError
from slam import odometry as odometry_module
from slam.odometry import (OdometryParams, OdometryTrack, VisualInertialOdometry, compute_odometry, gyro_yaw,
                           imu_track, integrate_track, phase_correlation_shift, warp_bilinear_nearest, warp_reference)
from slam.ratslam import dataset_down_camera, simulation_config_for
from slam.sensors import AltimeterParams, AltimeterSamples, ImuParams, ImuSamples, Odometry, gauss_markov_error
from slam.trajectories import write_tum
from slam.world import DOWN_CAMERA, World, WorldParams, make_world, render

U = float(np.finfo(float).eps) / 2
N_SE = 4.0
G = 9.80665   # the gravity imu_track removes


# --------------------------------------------------------------------------------------
# phase correlation

def _dirichlet(x: np.ndarray, n: int) -> np.ndarray:
    """(1/n) sum_k exp(2 pi i k x / n) over the n integer frequencies of an odd n: the
    inverse DFT of a pure phase ramp, i.e. the phase-correlation surface of an exact shift."""
    x = np.asarray(x, dtype=np.float64)
    out = np.ones_like(x)
    nz = np.abs(np.sin(np.pi * x / n)) > 1e-300
    out[nz] = np.sin(np.pi * x[nz]) / (n * np.sin(np.pi * x[nz] / n))
    return out


def _fourier_shift(img: np.ndarray, s) -> np.ndarray:
    """img moved by s = (rows, cols) as a periodic band-limited signal: b(x) = a(x - s).
    Odd sizes have no Nyquist bin, so the result is real (to rounding)."""
    h, w = img.shape
    ramp = np.exp(-2j * np.pi * (np.fft.fftfreq(h)[:, None] * s[0] + np.fft.fftfreq(w)[None, :] * s[1]))
    return np.real(np.fft.ifft2(np.fft.fft2(img) * ramp))


def _three_point(c: float, m: float, p: float) -> float:
    """The estimator the docstring of phase_correlation_shift states: the vertex of the
    parabola through the logarithms when all three are positive, else through the values."""
    if m > 0 and p > 0 and c > 0:
        lm, lc, lp = math.log(m), math.log(c), math.log(p)
        return 0.5 * (lm - lp) / (lm - 2 * lc + lp)
    return 0.5 * (m - p) / (m - 2 * c + p)


@pytest.mark.parametrize("shift", [(0.3, -0.3), (2.25, 1.5), (-4.7, 0.1), (6.4, -2.2), (0.5, -0.5)])
def test_subpixel_shift_gives_the_dirichlet_peak_and_its_vertex(shift):
    # a periodic white texture of odd size moved by an exact (Fourier) sub-pixel shift: the
    # normalised cross-power spectrum is then exactly the phase ramp, so the correlation
    # surface is the product of two Dirichlet kernels centred on the shift. The returned
    # peak height and the refined shift must be that kernel's and the stated three-point
    # vertex of it, to rounding: the FFTs err by ~u log2(n) per value (~3e-15 here) and the
    # vertex divides by a curvature of at least 0.5 (the kernel's, at these shifts), so
    # 1e-12 leaves two orders of magnitude.
    h, w = 63, 81
    a = np.random.default_rng(3).standard_normal((h, w))
    b = _fourier_shift(a, shift)
    si, sj, peak = phase_correlation_shift(a, b, np.ones((h, w)), radius_px=12.0)
    i, j = round(shift[0] + 1e-9), round(shift[1] + 1e-9)   # the integer peak (0.5 ties go up)
    dr, dc = _dirichlet(np.array([i - 1, i, i + 1]) - shift[0], h), _dirichlet(np.array([j - 1, j, j + 1]) - shift[1], w)
    assert peak == pytest.approx(dr[1] * dc[1], abs=1e-12)
    expect_r = i + _three_point(dr[1], dr[0], dr[2])
    expect_c = j + _three_point(dc[1], dc[0], dc[2])
    assert si == pytest.approx(expect_r, abs=1e-12) and sj == pytest.approx(expect_c, abs=1e-12)
    # the vertex lies on the side of the larger neighbour, within half a pixel of the integer
    # peak, and so is within half a pixel of the shift. The Dirichlet peak is no Gaussian:
    # the vertex is pulled towards the integer (by 0.11 px at a fraction of 0.3); at a
    # fraction of exactly 0.5 the kernel is symmetric about the vertex and it is exact
    for est, s in ((si, shift[0]), (sj, shift[1])):
        assert abs(est - s) <= 0.5
        if abs(abs(s - round(s)) - 0.5) < 1e-12:
            assert est == pytest.approx(s, abs=1e-12)
        else:
            assert (est - round(s)) * (s - round(s)) >= 0      # moved towards the shift


def _crop(big: np.ndarray, shape, shift):
    """The window of ``big`` at its centre, and the same window with the scene moved by an
    integer ``shift``: b(x) = a(x - s), new content entering at the edges (true translation)."""
    h, w = shape
    r0, c0 = (big.shape[0] - h) // 2, (big.shape[1] - w) // 2
    a = big[r0:r0 + h, c0:c0 + w]
    b = big[r0 - shift[0]:r0 - shift[0] + h, c0 - shift[1]:c0 - shift[1] + w]
    return a, b


@pytest.mark.parametrize("shift", [(3, -5), (-7, 2), (0, 9), (0, 0)])
def test_integer_translation_and_sign_with_the_hann_window(shift):
    # the odometry's own setting: the Hann window, a 240 x 320 view of a larger scene moved
    # by whole pixels (content enters at the edges). For a symmetric peak the vertex lies
    # within half a pixel of the shift (test above), so the estimate must round to it; the
    # sign convention is b(x) = a(x - s): swapping the images negates the shift
    big = ndimage.gaussian_filter(np.random.default_rng(5).standard_normal((300, 380)), 1.5)   # a ground-like scene
    a, b = _crop(big, (240, 320), shift)
    window = np.outer(np.hanning(240), np.hanning(320))
    si, sj, peak = phase_correlation_shift(a, b, window, radius_px=20.0)
    assert abs(si - shift[0]) <= 0.5 and abs(sj - shift[1]) <= 0.5, (si, sj)
    assert peak > OdometryParams().min_peak
    ri, rj, _ = phase_correlation_shift(b, a, window, radius_px=20.0)
    assert abs(ri + shift[0]) <= 0.5 and abs(rj + shift[1]) <= 0.5, (ri, rj)


def test_search_radius_keeps_the_peak_near_zero():
    # the odometry searches only the motion the drone can make in a frame, because the
    # repetitive ground aliases: a shift of 8 px is found with a 12 px radius and not with
    # a 5 px one (then the best peak inside the disc is returned, within 5 px + the vertex's
    # half pixel)
    rng = np.random.default_rng(8)
    a = rng.standard_normal((63, 81))
    b = np.roll(a, (8, 0), axis=(0, 1))
    ones = np.ones(a.shape)
    si, sj, _ = phase_correlation_shift(a, b, ones, radius_px=12.0)
    assert abs(si - 8) <= 0.5 and abs(sj) <= 0.5
    si, sj, _ = phase_correlation_shift(a, b, ones, radius_px=5.0)
    assert math.hypot(si, sj) <= 5.0 + 0.5 * math.sqrt(2)


# --------------------------------------------------------------------------------------
# dead reckoning of a track and the gyroscope's yaw

def test_integrate_track_is_exact_for_a_constant_turn():
    # body velocity (vx, vy) constant in the body frame, yaw rate w: over an interval of h
    # the displacement is R(mid-interval yaw) (sin(w h / 2) / (w h / 2)) (vx, vy) h, so a
    # track of those chords integrates to the circle p0 + (1/w) [int R] (vx, vy) exactly,
    # up to rounding: sums of n terms of size |v| h (n^2 u |v| h) and yaws summed to
    # n w h (n u w h n |v| h): ~2e-12 here, 1e-9 is the bound
    n, h, w = 200, 0.1, 0.5
    vx, vy, vz = 2.0, -0.5, 0.3
    p0, psi0 = np.array([1.0, -2.0, 3.0]), 0.7
    sinc = math.sin(w * h / 2) / (w * h / 2)
    t = np.arange(n + 1) * h
    delta = np.zeros((n + 1, 3))
    delta[1:] = [sinc * vx * h, sinc * vy * h, vz * h]
    dyaw = np.r_[0.0, np.full(n, w * h)]
    track = OdometryTrack(t, delta, dyaw, np.r_[False, np.ones(n, bool)])
    pos, yaw = integrate_track(track, p0, psi0)

    psi = psi0 + w * t
    ix = (np.sin(psi) - math.sin(psi0)) / w       # int cos
    iy = (math.cos(psi0) - np.cos(psi)) / w       # int sin
    exact = p0 + np.stack([ix * vx - iy * vy, iy * vx + ix * vy, vz * t], axis=1)
    tol = 1e-9
    np.testing.assert_allclose(yaw, psi, rtol=0, atol=1e-12)
    assert np.abs(pos - exact).max() <= tol
    # ablation: the arc (v h) instead of the chord over-reads every step by 1 / sinc, so
    # the circle grows by that factor about p0 (1e-4 of the distance from p0: up to 1e-3 m)
    arc = track._replace(delta_body_m=np.r_[[[0, 0, 0]], np.tile([vx * h, vy * h, vz * h], (n, 1))])
    pos_arc, _ = integrate_track(arc, p0, psi0)
    grown = np.linalg.norm((exact - p0)[:, :2], axis=1) * (1 / sinc - 1)
    np.testing.assert_allclose(np.linalg.norm((pos_arc - exact)[:, :2], axis=1), grown, rtol=0, atol=tol)
    assert grown.max() > 100 * tol


def _imu(t, accel_body, gyro_z):
    gyro = np.zeros((t.size, 3))
    gyro[:, 2] = gyro_z
    return ImuSamples(t, np.asarray(accel_body, float), gyro)


def test_gyro_yaw_is_the_trapezoid_rule_at_the_imu_rate():
    # rate c + a t sampled at 100 Hz: the trapezoid rule integrates it exactly, read at the
    # 10 Hz frames from the first frame. The rectangle rule (the ablation: each sample held
    # over its interval, as before) falls short by h a t / 2, half a sample of the turn's
    # rate change; through a turn that is 0.25 degrees at 50 deg/s, and the views measure it
    # (docs/design.md#gyro-bias-from-views).
    h, c, a = 0.01, 0.2, 0.05
    ti = np.arange(1001) * h
    imu = _imu(ti, np.zeros((ti.size, 3)), c + a * ti)
    frames = ti[30::10]                                 # frames from 0.3 s, on the IMU grid
    yaw = gyro_yaw(imu, frames)
    exact = c * (frames - frames[0]) + a * (frames**2 - frames[0] ** 2) / 2
    # sums of 1000 terms of size <= 0.25 h: 1000 u 2.5 ~ 3e-13
    np.testing.assert_allclose(yaw, exact, rtol=0, atol=1e-11)
    gz = imu.gyro_rad_s[:, 2]
    rect = np.interp(frames, ti, np.concatenate([[0.0], np.cumsum(gz[:-1] * h)]))
    short = exact - (rect - rect[0])
    np.testing.assert_allclose(short, a * h * (frames - frames[0]) / 2, rtol=0, atol=1e-11)
    assert short.max() > 1e-4


def test_imu_source_is_exact_for_held_accelerations():
    # accelerations held over each 10 ms sample (what the rectangle rule assumes) make the
    # strapdown exact: velocity the sum of a h, position the trapezoid of a piecewise linear
    # velocity. The flight: 1 s forward at +a, 1 s at -a (1 m, stopped), a 90 degree turn on
    # the spot at a constant rate, the same again: it ends at (1, 1, 0) m if the second leg
    # was turned to world +y. Rounding: sums of 600 terms of size <= a h (600^2 u a h ~ 4e-13)
    h, a0 = 0.01, 1.0
    i = np.arange(601)
    ti = i * h
    ax = np.select([i < 100, i < 200, i < 300, i < 400, i < 500], [a0, -a0, 0.0, a0, -a0], 0.0)
    gz = np.where((i >= 200) & (i < 300), (math.pi / 2) / (100 * h), 0.0)

    def leg(tt):      # distance along a leg of +a for 1 s then -a for 1 s, from its start
        tt = np.clip(tt, 0.0, 2.0)
        return np.where(tt < 1, a0 * tt**2 / 2, a0 / 2 + a0 * (tt - 1) - a0 * (tt - 1) ** 2 / 2)

    frames = ti[::10]
    for turn, side in ((1.0, 1.0), (-1.0, -1.0)):      # left turn: +y; the ablation, right: -y
        imu = _imu(ti, np.stack([ax, np.zeros_like(ax), np.full_like(ax, G)], axis=1), turn * gz)
        yaw = gyro_yaw(imu, frames)
        delta = imu_track(imu, frames, yaw)
        track = OdometryTrack(frames, delta, np.r_[0.0, np.diff(yaw)], np.ones(frames.size, bool))
        pos, psi = integrate_track(track, (0.0, 0.0, 0.0), 0.0)
        exact = np.stack([leg(frames), side * leg(frames - 3.0), np.zeros_like(frames)], axis=1)
        assert np.abs(pos - exact).max() <= 1e-10, np.abs(pos - exact).max()
        assert psi[-1] == pytest.approx(turn * math.pi / 2, abs=1e-12)


def test_imu_only_drift_is_the_accelerometer_noise_integrated_twice():
    # at rest for 60 s with Hector's white accelerometer noise (sigma 0.35 m/s^2 in x, y;
    # drift left out) the strapdown's position is linear in the noise: sample i enters the
    # velocity of every later sample (h a_i) and the trapezoid of those, so at sample N it
    # weighs h^2 (N - i - 1/2) and the variance per axis is sigma^2 h^4 sum (N - i - 1/2)^2.
    # The gyroscope's noise turns the noise, which is isotropic in x, y. 200 runs x 2 axes:
    # the sample variance's standard error is sqrt(2 / 400) = 7 %
    p = ImuParams()
    h, n_s, runs = 1.0 / p.rate_hz, 6000, 200
    ti = np.arange(n_s + 1) * h
    frames = ti[::10]
    sigma = p.accel_noise_m_s2[0]
    k = np.arange(n_s)
    predicted = sigma**2 * h**4 * np.sum((n_s - k - 0.5) ** 2)
    # "drift by metres within a minute": ~9 m (1 sigma) after 60 s
    assert math.sqrt(predicted) > 5.0
    ends = []
    for seed in range(runs):
        rng = np.random.default_rng(seed)
        acc = np.array([0.0, 0.0, G]) + gauss_markov_error(rng, ti.size, h, p.accel_noise_m_s2, 0.0,
                                                          p.accel_drift_frequency_hz)
        gyro_z = gauss_markov_error(rng, ti.size, h, p.gyro_noise_rad_s[2], 0.0, p.gyro_drift_frequency_hz)[:, 0]
        imu = _imu(ti, acc, gyro_z)
        yaw = gyro_yaw(imu, frames)
        track = OdometryTrack(frames, imu_track(imu, frames, yaw), np.r_[0.0, np.diff(yaw)],
                              np.ones(frames.size, bool))
        ends.append(integrate_track(track, (0.0, 0.0, 0.0), 0.0)[0][-1, :2])
    var = float(np.mean(np.array(ends) ** 2))     # about the known mean, 0
    assert var == pytest.approx(predicted, rel=N_SE * math.sqrt(2 / (2 * runs)))


# --------------------------------------------------------------------------------------
# one frame of the visual-inertial odometry, on rendered down views
#
# The renderer shows each pixel the ground texel its ray hits. Two views of the same ground
# sample its texels at unrelated sub-texel phases, so any patch of the second view sits
# where the motion puts it to within one texel per axis (the difference of two roundings);
# the texture itself is smooth (band-limited at 0.2-0.8 m), so that is all the sampling
# does. A frame's measured image motion is then within half a pixel (the vertex, tests
# above) plus one texel of the truth, per axis. 8 mm texels (a quarter pixel at 4 m) keep
# that term below the vertex's; at the default 3.1 cm it is a pixel at 4 m.

TEXEL_M = 0.008


def _world_params():
    return WorldParams(texel_m=TEXEL_M)


def _texel_m(world_params):
    """The texel the world really has (its texture side is a power of two)."""
    return world_params.ground_tile_m / make_world(world_params, seed=0).ground_texture.shape[0]


@pytest.fixture(scope="module")
def ground():
    """Fine-texel ground of seed 0 without its landmarks (the odometry assumes a plane; a
    3-8 m landmark at the edge of the view moves by parallax), the downward camera (0.4 m
    ahead of the body), and a renderer of it."""
    world = make_world(_world_params(), seed=0)
    world = World(world.params, world.seed, world.ground_texture, world.landmarks.select(np.zeros(0, dtype=np.intp)))
    camera = replace(DOWN_CAMERA, enabled=True)
    return camera, lambda xy, z, yaw: render(world, camera, (xy[0], xy[1], z), yaw)


def _frame(camera, view, pose0, pose1, camera_for_odometry=None, dyaw=None, height_scale=1.0):
    """VisualInertialOdometry over one frame between two rendered poses ((x, y), z, yaw);
    returns (measured, true body displacement in the first pose's axes, ok)."""
    (xy0, z0, yaw0), (xy1, z1, yaw1) = pose0, pose1
    vo = VisualInertialOdometry(camera_for_odometry or camera)
    vo.update(view(xy0, z0, yaw0), z0 * height_scale, 0.0, 0.1)
    d, ok = vo.update(view(xy1, z1, yaw1), z1 * height_scale, yaw1 - yaw0 if dyaw is None else dyaw, 0.1)
    c, s = math.cos(yaw0), math.sin(yaw0)
    dx, dy = xy1[0] - xy0[0], xy1[1] - xy0[1]
    return d, np.array([c * dx + s * dy, -s * dx + c * dy]), ok


def _frame_bound(camera, z, dyaw, texel_m):
    """Per axis (m): half a pixel at height z, one texel, and what the first-order swing
    (dyaw mount_x, sideways) leaves out of the camera's chord mount_x (cos - 1, sin)."""
    mx = camera.mount_xyz_m[0]
    base = 0.5 * z / camera.focal_px + texel_m
    return np.array([base + mx * (1 - math.cos(dyaw)), base + mx * abs(dyaw - math.sin(dyaw))])


# poses ((x, y), z, yaw): forward-left at 2.3 m/s with a turn of 0.15 rad (the quadrotor's
# 90 deg/s at 10 Hz), backwards, sideways to the right while turning, a turn on the spot,
# and from 8 m
FRAMES = [(((1.0, 2.0), 4.0, 0.3), ((1.2, 2.1), 4.0, 0.45)),
          (((1.0, 2.0), 4.0, 0.3), ((0.8, 2.2), 4.0, 0.3)),
          (((-3.0, 5.0), 4.0, 1.0), ((-2.85, 4.75), 4.0, 1.1)),
          (((1.0, 2.0), 4.0, 0.3), ((1.0, 2.0), 4.0, 0.15)),
          (((2.0, -1.0), 8.0, -2.0), ((1.6, -1.3), 8.0, -1.9))]


@pytest.mark.parametrize("pose0, pose1", FRAMES)
def test_one_frame_measures_the_body_displacement(ground, pose0, pose1):
    # image rows run backwards along the body's x, columns along -y; the new image is turned
    # back by the gyroscope's yaw and the camera's swing about the body is subtracted: the
    # body's displacement (in the first frame's axes) within the bound of each axis
    camera, view = ground
    d, truth, ok = _frame(camera, view, pose0, pose1)
    bound = _frame_bound(camera, pose0[1], pose1[2] - pose0[2], _texel_m(_world_params()))
    assert ok
    assert np.all(np.abs(d - truth) <= bound), (d, truth, bound)


def test_one_frame_ablations_leave_the_bound(ground):
    camera, view = ground
    pose0, pose1 = FRAMES[0]
    dyaw = pose1[2] - pose0[2]
    bound = _frame_bound(camera, pose0[1], dyaw, _texel_m(_world_params()))
    # the image not turned back (no gyroscope): the views are 0.15 rad apart, the peak falls
    # to about min_peak; either the frame is not trusted or its shift is wrong
    d, truth, ok = _frame(camera, view, pose0, pose1, dyaw=0.0)
    assert not ok or np.any(np.abs(d - truth) > bound)
    # the camera's swing not subtracted (a camera model at the body's centre): off by
    # mount_x sin(dyaw) = 6 cm sideways
    d, truth, ok = _frame(camera, view, pose0, pose1, camera_for_odometry=replace(camera, mount_xyz_m=(0.0, 0.0, 0.0)))
    assert ok and abs(d[1] - truth[1]) > bound[1]
    # the altimeter 25 % high: every displacement 25 % long (5 cm on this 0.2 m)
    d, truth, ok = _frame(camera, view, pose0, pose1, height_scale=1.25)
    assert ok and abs(d[0] - truth[0]) > bound[0]


def test_one_frame_with_a_climb_is_scaled_by_the_old_height(ground):
    # the new image is zoomed to the old height, so its shift is in pixels of the old height;
    # an exaggerated climb (0.8 m in a frame) makes the bias of the mid-interval height's
    # scale (dh / (2 h0): 4 cm) larger than the bound
    camera, view = ground
    d, truth, ok = _frame(camera, view, ((1.0, 2.0), 4.0, 0.0), ((1.4, 2.1), 4.8, 0.0))
    assert ok and np.all(np.abs(d - truth) <= _frame_bound(camera, 4.0, 0.0, _texel_m(_world_params()))), (d, truth)


# --------------------------------------------------------------------------------------
# the visual-inertial source on a simulated flight

FLIGHT_S = 7.0
FLIGHT_XY_M = (8.0, 3.0)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A 7 s flight with the downward camera: 1 s hover at (0, 0, 4), then a straight line
    to (8, 3, 4.5) in 5 s (minimum jerk, 3.2 m/s peak) while turning from 0 to -0.8 rad,
    so that the body moves forward and sideways; 1 s hover. Flown as `slam run` flies it,
    over the fine-texel ground (see above)."""
    t = np.arange(0.0, FLIGHT_S + 1e-9, 0.01)
    u = np.clip((t - 1.0) / 5.0, 0.0, 1.0)
    s = u**3 * (10 - 15 * u + 6 * u**2)
    xyz = np.stack([FLIGHT_XY_M[0] * s, FLIGHT_XY_M[1] * s, 4.0 + 0.5 * s], axis=1)
    path = tmp_path_factory.mktemp("odometry") / "line.tum"
    write_tum(path, t, xyz, -0.8 * s)
    config = simulation_config_for()
    assert config.down_camera.enabled          # the default run records the downward camera
    ds = simulate(str(path), seed=0, config=replace(config, world=_world_params()))
    camera = dataset_down_camera(ds)
    return ds, camera, compute_odometry(ds, OdometryParams(), camera)


def _errors(ds, track):
    pos, yaw = integrate_track(track, ds.position_xyz_m[0], float(ds.yaw_rad[0]))
    return np.linalg.norm(pos - ds.position_xyz_m, axis=1), yaw


def _budget(ds, camera):
    """Worst-case error (m) of the visual-inertial odometry anywhere on a flight, from its
    numerics, summed over the frames (a norm: sqrt 2 times the per-axis bounds):

    - image motion: the per-frame bound above (half a pixel at the frame's height, from the
      altimeter + 4 sigma; one texel; the first-order swing's neglected terms at the true
      yaw change of the frame);
    - the swing subtracted with the gyroscope's yaw of the frame: mount_x x 4 sigma of the
      noise of that yaw;
    - the altimeter scales each displacement: 4 sigma of its noise over the lowest height;
    - yaw: 4 sigma of the gyroscope's white noise and drift integrated over the flight
      (Hector's model: white variance (sigma h)^2 N; drift variance h^4 2 f sigma_d^2 times
      sum_j (N - j)^2, its Gauss-Markov decay left out, which only shrinks it), plus the
      rectangle rule's error (at most h TV(yaw rate)), turning the whole path;
    - z: the altimeter's difference since the start (2 x 4 sigma).
    """
    imu_p, alt_p = ImuParams(), AltimeterParams()
    h_imu = 1.0 / imu_p.rate_hz
    n_imu = int(round((ds.t_s[-1] - ds.t_s[0]) / h_imu))
    gt = ds.position_xyz_m
    step = np.linalg.norm(np.diff(gt[:, :2], axis=0), axis=1)
    dyaw = np.diff(np.unwrap(ds.yaw_rad))
    mx = camera.mount_xyz_m[0]
    heights = 0.5 * (gt[1:, 2] + gt[:-1, 2]) + N_SE * alt_p.noise_m
    texel = _texel_m(_world_params())
    per_axis = 0.5 * heights / camera.focal_px + texel + mx * np.maximum(1 - np.cos(dyaw), np.abs(dyaw - np.sin(dyaw)))
    image = float(np.sum(math.sqrt(2) * per_axis))
    sg, sd, f = imu_p.gyro_noise_rad_s[2], imu_p.gyro_drift_rad_s[2], imu_p.gyro_drift_frequency_hz
    per_frame = int(round(1.0 / (camera.rate_hz * h_imu)))
    swing = (ds.t_s.size - 1) * mx * N_SE * sg * h_imu * math.sqrt(per_frame)
    path = float(step.sum())
    alt = path * N_SE * alt_p.noise_m / gt[:, 2].min() + 2 * N_SE * alt_p.noise_m
    var_yaw = (sg * h_imu) ** 2 * n_imu + h_imu**4 * 2 * f * sd**2 * n_imu * (n_imu + 1) * (2 * n_imu + 1) / 6
    rate = np.diff(np.unwrap(ds.ground_truth.yaw_rad)) / np.diff(ds.ground_truth.t_s)
    yaw_bound = N_SE * math.sqrt(var_yaw) + h_imu * float(np.abs(np.diff(rate)).sum())
    return image + swing + alt + path * yaw_bound


def _true_track(ds):
    """The ground truth as an odometry track: each frame's displacement in the body frame at
    the mid-interval yaw (what integrate_track takes), exact up to rounding."""
    p, yaw = ds.position_xyz_m, np.unwrap(ds.yaw_rad)
    dp, dyaw = np.diff(p, axis=0), np.diff(yaw)
    mid = yaw[:-1] + 0.5 * dyaw
    c, s = np.cos(mid), np.sin(mid)
    delta = np.zeros_like(p)
    delta[1:] = np.stack([c * dp[:, 0] + s * dp[:, 1], -s * dp[:, 0] + c * dp[:, 1], dp[:, 2]], axis=1)
    return OdometryTrack(ds.t_s, delta, np.r_[0.0, dyaw], np.ones(p.shape[0], bool))


@pytest.mark.parametrize("seed", range(4))
def test_compiled_warp_is_scipys_bit_for_bit(seed):
    """slam._warp_numba.warp_bilinear_nearest against scipy's affine_transform (order 1,
    edges extended), which the odometry ran before: the same doubles in every pixel, for
    rotations small (a frame's yaw) and large, zooms near 1 (a climb) and far from it (taps
    past every edge), shifted centres, and images from 1 x 1 to the down camera's 320 x 240.
    The same arithmetic in numpy is scipy's too; the ablation, each product of a tap and its
    two weights in the other order, changes pixels: the check sees one rounding."""
    rng = np.random.default_rng(seed)
    for trial in range(40):
        h, w = ((240, 320) if trial % 4 == 0 else
                (int(rng.integers(1, 60)), int(rng.integers(1, 60))))
        img = rng.integers(0, 256, (h, w)).astype(np.float64) / 255.0
        ang = rng.normal(0.0, 0.05 if trial % 2 else 1.0)
        zoom = rng.uniform(0.9, 1.1) if trial % 3 else rng.uniform(0.3, 3.0)
        c, sn = math.cos(ang), math.sin(ang)
        mat = np.array([[c, -sn], [sn, c]]) / zoom
        centre = np.array([(h - 1) / 2, (w - 1) / 2]) + rng.normal(0.0, 3.0, 2)
        off = centre - mat @ centre
        assert np.array_equal(warp_bilinear_nearest(img, mat, off), warp_reference(img, mat, off)), (trial, h, w)
    # the ablation: the same taps and weights with each product taken in the other order,
    # (p w_b) w_a, not (p w_a) w_b
    img = rng.random((240, 320))
    mat = np.array([[math.cos(0.03), -math.sin(0.03)], [math.sin(0.03), math.cos(0.03)]]) / 1.01
    off = np.array([119.5, 159.5]) - mat @ np.array([119.5, 159.5])
    ii, jj = np.meshgrid(np.arange(240.0), np.arange(320.0), indexing="ij")
    c0, c1 = off[0] + ii * mat[0, 0] + jj * mat[0, 1], off[1] + ii * mat[1, 0] + jj * mat[1, 1]
    f0, f1 = np.floor(c0), np.floor(c1)
    wa0, wb0 = 1.0 - (c0 - f0), 1.0 - (c1 - f1)
    wa1, wb1 = 1.0 - wa0, 1.0 - wb0
    a0, b0 = np.clip(f0.astype(int), 0, 239), np.clip(f1.astype(int), 0, 319)
    a1, b1 = np.clip(f0.astype(int) + 1, 0, 239), np.clip(f1.astype(int) + 1, 0, 319)
    same = img[a0, b0] * wa0 * wb0 + img[a0, b1] * wa0 * wb1 + img[a1, b0] * wa1 * wb0 + img[a1, b1] * wa1 * wb1
    other = img[a0, b0] * wb0 * wa0 + img[a0, b1] * wb1 * wa0 + img[a1, b0] * wb0 * wa1 + img[a1, b1] * wb1 * wa1
    assert np.array_equal(same, warp_reference(img, mat, off))
    assert not np.array_equal(other, warp_reference(img, mat, off))


def test_odometry_with_the_compiled_warp_is_the_same_track(flight, monkeypatch):
    """The whole visual-inertial track of the test flight with scipy's warp in place of the
    compiled one: the same doubles (the warp feeds the phase correlation, so one rounding
    would show in a displacement)."""
    ds, camera, track = flight
    monkeypatch.setattr(odometry_module, "warp_bilinear_nearest", warp_reference)
    ref = compute_odometry(ds, OdometryParams(), camera)
    assert np.array_equal(ref.delta_body_m, track.delta_body_m)
    assert np.array_equal(ref.trusted, track.trusted) and np.array_equal(ref.delta_yaw_rad, track.delta_yaw_rad)
    assert track.trusted.sum() > 0.9 * track.trusted.size   # the warped images were compared


def test_visual_inertial_odometry_is_within_its_error_budget(flight):
    ds, camera, track = flight
    err, _ = _errors(ds, track)
    bound = _budget(ds, camera)
    chord = float(np.linalg.norm(ds.position_xyz_m[-1, :2] - ds.position_xyz_m[0, :2]))
    print(f"visual-inertial: end error {err[-1]:.3f} m, max {err.max():.3f} m over {chord:.2f} m; "
          f"budget {bound:.2f} m")
    assert track.trusted[1:].all() and not track.trusted[0]
    assert err.max() <= bound
    # the budget must be able to fail: the true track with either body axis reversed (an
    # odometry with that sign wrong errs at least that much less the budget) ends more than
    # twice the budget away
    truth = _true_track(ds)
    end = integrate_track(truth, ds.position_xyz_m[0], float(ds.yaw_rad[0]))[0][-1]
    np.testing.assert_allclose(end, ds.position_xyz_m[-1], rtol=0, atol=1e-9)   # exact chords: rounding only
    for axis in (0, 1):
        flipped = truth.delta_body_m.copy()
        flipped[:, axis] *= -1
        off = integrate_track(truth._replace(delta_body_m=flipped), ds.position_xyz_m[0], float(ds.yaw_rad[0]))[0][-1]
        assert np.linalg.norm(off - end) > 2 * bound, axis
    # ablation: blank down frames measure nothing (peak 0 < min_peak, the last velocity,
    # zero, is kept), so the odometry stays at the start: it errs by the whole chord
    blank = compute_odometry(replace(ds, down_frames=np.zeros_like(ds.down_frames)), OdometryParams(), camera)
    err_blank, _ = _errors(ds, blank)
    assert not blank.trusted.any()
    np.testing.assert_array_equal(blank.delta_body_m[:, :2], 0.0)
    assert err_blank[-1] >= chord > 2 * bound


def test_yaw_is_the_gyroscope_and_a_gyro_bias_leaves_the_budget(flight):
    ds, camera, track = flight
    b = 0.3   # rad/s: 2.1 rad by the end
    imu = ds.imu
    gyro = imu.gyro_rad_s.copy()
    gyro[:, 2] += b
    biased = compute_odometry(replace(ds, imu=ImuSamples(imu.t_s, imu.accel_m_s2, gyro)), OdometryParams(), camera)
    # the yaw is the gyroscope's integral: a constant bias adds exactly b (t - t0) (a linear
    # function is interpolated exactly; sums of ~700 terms: ~1e-13)
    np.testing.assert_allclose(np.cumsum(biased.delta_yaw_rad) - np.cumsum(track.delta_yaw_rad),
                               b * (ds.t_s - ds.t_s[0]), rtol=0, atol=1e-10)
    # and it turns the path: the true displacements turned by the extra yaw at mid-interval
    # err by |sum (R(beta_k) - I) w_k|; the biased run's own image motion keeps within the
    # budget, plus b T mount_x for the camera swing it subtracts with the biased yaw
    err_b, _ = _errors(ds, biased)
    w = np.diff(ds.position_xyz_m[:, :2], axis=0)
    beta = b * (0.5 * (ds.t_s[1:] + ds.t_s[:-1]) - ds.t_s[0])
    turned = np.stack([np.cos(beta) * w[:, 0] - np.sin(beta) * w[:, 1],
                       np.sin(beta) * w[:, 0] + np.cos(beta) * w[:, 1]], axis=1)
    bound = _budget(ds, camera)
    lower = float(np.linalg.norm((turned - w).sum(axis=0))) - bound - b * (ds.t_s[-1] - ds.t_s[0]) * camera.mount_xyz_m[0]
    print(f"gyro bias {b} rad/s: end error {err_b[-1]:.2f} m (lower bound {lower:.2f}, budget {bound:.2f})")
    assert lower > bound
    assert err_b[-1] >= lower


def test_translation_is_scaled_by_the_altimeter(flight):
    # image shifts are turned into metres by the altimeter's height (h / f) and the zoom
    # between frames by the ratio of heights: heights x k leave every shift and peak as
    # they were and scale each displacement by k, except the camera's swing (dyaw mount_x,
    # subtracted in metres) which stays. Rounding only: ~1e-15 relative, 1e-12 m bound
    ds, camera, track = flight
    k = 1.25
    alt = ds.altimeter
    scaled = compute_odometry(replace(ds, altimeter=AltimeterSamples(alt.t_s, alt.height_m * k)), OdometryParams(),
                              camera)
    np.testing.assert_array_equal(scaled.trusted, track.trusted)
    dy, mx = track.delta_yaw_rad, camera.mount_xyz_m[0]
    swing = np.stack([np.sin(0.5 * dy) * dy * mx, np.cos(0.5 * dy) * dy * mx], axis=1)   # R(-dy/2) (0, dy mx)
    np.testing.assert_allclose(scaled.delta_body_m[:, :2], k * track.delta_body_m[:, :2] + (k - 1) * swing,
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(scaled.delta_body_m[:, 2], k * track.delta_body_m[:, 2], rtol=0, atol=1e-12)
    assert np.abs(scaled.delta_body_m[:, :2] - track.delta_body_m[:, :2]).max() > 0.05   # the ablation changes it


def test_odometry_uses_no_ground_truth_nor_recorded_velocity(flight):
    # the visual-inertial source reads the IMU, the down frames and the altimeter only:
    # moving the ground truth, the recorded (GPS) body velocity and yaw rate, the GPS and
    # the front frames changes nothing, bit for bit
    ds, camera, track = flight
    gt, odo, gps = ds.ground_truth, ds.odometry, ds.gps
    moved = replace(ds, ground_truth=GroundTruth(gt.t_s, gt.position_xyz_m * 1.5 + 3.0, -gt.yaw_rad),
                    odometry=Odometry(odo.t_s, odo.velocity_body_m_s * -2.0, odo.yaw_rate_rad_s + 1.0),
                    gps=gps._replace(position_xyz_m=gps.position_xyz_m + 7.0, velocity_xyz_m_s=-gps.velocity_xyz_m_s),
                    frames=255 - ds.frames)
    assert not np.allclose(moved.position_xyz_m, ds.position_xyz_m)
    again = compute_odometry(moved, OdometryParams(), camera)
    for a, b in zip(track, again):
        np.testing.assert_array_equal(a, b)
    # ablation: the same change does reach compute_odometry (the GPS-velocity source reads it)
    gps_a = compute_odometry(ds, OdometryParams(source="gps_velocity"), camera)
    gps_b = compute_odometry(moved, OdometryParams(source="gps_velocity"), camera)
    assert not np.allclose(gps_a.delta_body_m, gps_b.delta_body_m)


def _undo_mid(track, k):
    """Displacement k in the axes of the frame it started from (compute_odometry turns it
    by half the interval's yaw change)."""
    ang = 0.5 * track.delta_yaw_rad[k]
    d = track.delta_body_m[k]
    return np.array([math.cos(ang) * d[0] - math.sin(ang) * d[1], math.sin(ang) * d[0] + math.cos(ang) * d[1]])


def test_blank_frame_keeps_the_last_velocity(flight):
    # a frame whose correlation peak is below min_peak is not trusted: the last measured
    # velocity carries both intervals that touch a blank frame (its peak is exactly 0)
    ds, camera, track = flight
    k = 30                                     # mid-flight, moving at ~3 m/s
    frames = ds.down_frames.copy()
    frames[k] = 0
    hole = compute_odometry(replace(ds, down_frames=frames), OdometryParams(), camera)
    expect_trusted = track.trusted.copy()
    expect_trusted[[k, k + 1]] = False
    np.testing.assert_array_equal(hole.trusted, expect_trusted)
    v = _undo_mid(hole, k - 1) / (ds.t_s[k - 1] - ds.t_s[k - 2])
    for j in (k, k + 1):
        np.testing.assert_allclose(_undo_mid(hole, j), v * (ds.t_s[j] - ds.t_s[j - 1]), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(hole.delta_body_m[k + 2:], track.delta_body_m[k + 2:])
    # ablation: without the guard the blank frame's peak 0 passes, and its shift is the
    # argmax of an all-zero surface, (0, 0): the interval reads as no image motion
    unguarded = compute_odometry(replace(ds, down_frames=frames), OdometryParams(min_peak=0.0), camera)
    assert unguarded.trusted[k]
    assert np.linalg.norm(_undo_mid(unguarded, k)) < 0.1 * np.linalg.norm(_undo_mid(hole, k))


def test_altimeter_gap_keeps_the_last_velocity_and_height(flight):
    # a reading out of the altimeter's range is NaN: the two intervals touching it keep the
    # last velocity (not trusted) and add no height
    ds, camera, track = flight
    k = 40
    alt = ds.altimeter
    heights = alt.height_m.copy()
    heights[k] = np.nan
    gap = compute_odometry(replace(ds, altimeter=AltimeterSamples(alt.t_s, heights)), OdometryParams(), camera)
    assert not gap.trusted[k] and not gap.trusted[k + 1] and gap.trusted[k + 2:].all()
    assert gap.delta_body_m[k, 2] == 0.0 and gap.delta_body_m[k + 1, 2] == 0.0
    assert np.all(np.isfinite(gap.delta_body_m))
    v = _undo_mid(gap, k - 1) / (ds.t_s[k - 1] - ds.t_s[k - 2])
    np.testing.assert_allclose(_undo_mid(gap, k), v * (ds.t_s[k] - ds.t_s[k - 1]), rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------------------
# bad input

def test_visual_inertial_source_needs_the_down_camera_and_the_altimeter(flight):
    ds, camera, _ = flight
    for data, cam, word in [(replace(ds, down_frames=None), camera, "downward camera"),
                            (ds, None, "downward camera"),
                            (replace(ds, altimeter=None), camera, "altimeter")]:
        with pytest.raises(InputError, match=word) as info:
            compute_odometry(data, OdometryParams(), cam)
        assert "\n" not in str(info.value)
    # the other sources need neither
    for source in ("imu", "gps_velocity"):
        compute_odometry(replace(ds, down_frames=None, altimeter=None), OdometryParams(source=source), None)


def test_bad_parameters_and_images_are_one_line_errors():
    with pytest.raises(InputError, match="source") as info:
        OdometryParams(source="lidar")
    assert "visual_inertial" in str(info.value)
    for key, value in [("max_speed_m_s", 0.0), ("search_margin_m", -1.0), ("min_peak", float("nan"))]:
        with pytest.raises(MemslamError, match=key):
            OdometryParams(**{key: value})
    cam = replace(DOWN_CAMERA, enabled=True)
    vo = VisualInertialOdometry(cam)
    with pytest.raises(InputError, match="down image") as info:
        vo.update(np.zeros((cam.height_px, cam.width_px + 1), np.uint8), 4.0, 0.0, 0.1)
    assert "\n" not in str(info.value)


def test_non_finite_imu_is_refused_before_the_odometry(flight):
    # compute_odometry does not check the IMU itself: a Dataset cannot hold a NaN sample
    ds, _, _ = flight
    gyro = ds.imu.gyro_rad_s.copy()
    gyro[123, 2] = np.nan
    with pytest.raises(InputError, match="imu: non-finite value in sample 123"):
        replace(ds, imu=ds.imu._replace(gyro_rad_s=gyro))


def test_one_frame_gives_a_zero_track(flight):
    # too short to move: one frame has no interval; every source gives the zero row,
    # not trusted, and dead reckoning stays at the start
    ds, camera, _ = flight
    odo = ds.odometry
    one = replace(ds, frames=ds.frames[:1], down_frames=ds.down_frames[:1],
                  odometry=Odometry(odo.t_s[:1], odo.velocity_body_m_s[:1], odo.yaw_rate_rad_s[:1]))
    for source in ("visual_inertial", "imu", "gps_velocity"):
        track = compute_odometry(one, OdometryParams(source=source), camera)
        assert track.delta_body_m.shape == (1, 3) and not track.trusted[0]
        np.testing.assert_array_equal(track.delta_body_m, 0.0)
        pos, yaw = integrate_track(track, (1.0, 2.0, 3.0), 0.5)
        np.testing.assert_array_equal(pos, [[1.0, 2.0, 3.0]])
        assert yaw[0] == 0.5
