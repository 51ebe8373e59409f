"""The paper's six flights (issue 4 acceptance) and the TUM / EuRoC readers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hwsim.support import MemslamError, ParameterError
from slam.errors import InputError
from slam.trajectories import (
    FlightParams,
    TRAJECTORY_NAMES,
    builtin_trajectory,
    flight_statistics,
    load_trajectory,
    quat_xyzw_from_yaw,
    read_euroc_groundtruth,
    read_tum,
    trajectory_from_poses,
    write_tum,
    yaw_from_quat_xyzw,
)

RATE_HZ = 100.0  # the IMU rate: every sample a dataset can contain
U = float(np.finfo(float).eps) / 2


def _max_jerks(traj, step_s: float = 1e-4) -> tuple[float, float]:
    """Largest |d^3 p/dt^3| (m/s^3) and |d^3 yaw/dt^3| (rad/s^3) of a flight.

    Differences of the acceleration and of the yaw rate's derivative on a fine grid; a
    difference over one step returns the jerk somewhere inside it, so the grid misses the
    maximum by at most step x max|snap| (snap <= 360 L / T^4 for a minimum-jerk piece of
    length L and duration T, under 1e-3 of the jerk here): 1 % covers it.
    """
    t = np.arange(0.0, traj.duration_s, step_s)
    st = traj.state(t)
    jerk = np.linalg.norm(np.diff(st.acceleration_xyz_m_s2, axis=0), axis=1) / step_s
    yaw_acc = np.diff(st.yaw_rate_rad_s) / step_s
    yaw_jerk = np.abs(np.diff(yaw_acc)) / step_s
    return 1.01 * float(jerk.max()), 1.01 * float(yaw_jerk.max())


@pytest.fixture(scope="module")
def flights():
    return {name: builtin_trajectory(name) for name in TRAJECTORY_NAMES}


def test_six_named_flights():
    assert TRAJECTORY_NAMES == ("T1", "T2", "T3", "T4", "T5", "T6")
    assert builtin_trajectory("spiral").name == "T5"
    assert builtin_trajectory("t4").name == "T4"


@pytest.mark.parametrize("name", ["T2", "T4", "T6"])
def test_return_flights_end_within_1m_of_launch(flights, name):
    st = flights[name].resample(RATE_HZ)
    assert np.linalg.norm(st.position_xyz_m[-1] - st.position_xyz_m[0]) < 1.0  # issue 4: 1 m


def test_t5_climbs_above_30m(flights):
    st = flights["T5"].resample(RATE_HZ)
    assert st.position_xyz_m[:, 2].max() > 30.0
    # a spiral: x, y and z change together (Fig. 12): yaw turns through >= 2 full turns
    assert np.ptp(st.yaw_rad) > 4 * math.pi


def test_t3_ends_far_from_start(flights):
    st = flights["T3"].resample(RATE_HZ)
    assert np.linalg.norm(st.position_xyz_m[-1, :2] - st.position_xyz_m[0, :2]) > 50.0


def test_t1_is_a_zigzag_at_constant_altitude(flights):
    st = flights["T1"].resample(RATE_HZ)
    speed_xy = np.hypot(st.velocity_xyz_m_s[:, 0], st.velocity_xyz_m_s[:, 1])
    cruising = speed_xy > 0.1
    # zig-zag at one altitude: a level leg adds u * 0.0 to the start height, exactly
    assert np.ptp(st.position_xyz_m[cruising, 2]) == 0.0
    heading = np.arctan2(st.velocity_xyz_m_s[cruising, 1], st.velocity_xyz_m_s[cruising, 0])
    assert np.sum(np.abs(np.diff(np.sign(heading))) > 0) >= 4   # alternating legs


@pytest.mark.parametrize("name", TRAJECTORY_NAMES)
def test_within_quadrotor_limits_and_size(flights, name):
    st = flights[name].resample(RATE_HZ)
    speed = np.linalg.norm(st.velocity_xyz_m_s, axis=1)
    assert speed.max() <= 5.0                                   # m/s, issue 4
    assert np.abs(st.yaw_rate_rad_s).max() <= math.radians(90.0)  # 90 deg/s, issue 4
    assert speed.max() > 1.0                                    # it does fly
    extent = np.ptp(st.position_xyz_m[:, :2], axis=0).max()
    assert 10.0 <= extent <= 200.0                              # tens of metres, like the figures


@pytest.mark.parametrize("name", TRAJECTORY_NAMES)
def test_smooth_velocity_and_yaw(flights, name):
    flight = FlightParams()
    dt = 1.0 / RATE_HZ
    st = flights[name].resample(RATE_HZ)
    # continuity: no sample-to-sample jump larger than the limits allow. The durations are
    # chosen so that |a| <= max_accel, |yaw rate| <= cruise rate and |yaw acceleration| <=
    # max yaw acceleration everywhere (peaks 1.875 L / T and 5.77 L / T^2, centripetal v^2 / r);
    # the change over dt is the integral of the derivative, so at most the limit times dt,
    # plus the rounding of the differenced values (a few u of the largest)
    pos_scale = np.abs(st.velocity_xyz_m_s).max() + np.abs(st.yaw_rad).max() + np.abs(st.yaw_rate_rad_s).max()
    slack = 8 * U * pos_scale
    dv = np.linalg.norm(np.diff(st.velocity_xyz_m_s, axis=0), axis=1)
    assert dv.max() <= flight.max_accel_m_s2 * dt + slack
    assert np.abs(np.diff(st.yaw_rad)).max() <= math.radians(flight.cruise_yaw_rate_deg_s) * dt + slack
    assert np.abs(np.diff(st.yaw_rate_rad_s)).max() <= math.radians(flight.max_yaw_accel_deg_s2) * dt + slack
    # the velocities are the derivatives of the positions. Position and yaw are C^2 with a
    # bounded (piecewise continuous) third derivative, so a central difference over +-h
    # errs by at most h^2 max|jerk| / 6; the velocity is only C^1 (the jerk jumps where
    # pieces meet), so its central difference errs by at most h max|jerk| / 2. Rounding:
    # u |p| / h for each difference
    t = np.linspace(0.01, flights[name].duration_s - 0.01, 2000)
    h = 1e-3
    jerk, yaw_jerk = _max_jerks(flights[name])
    at = flights[name].state(t)
    rnd = 4 * U * (np.abs(at.position_xyz_m).max() + np.abs(at.yaw_rad).max() + pos_scale) / h
    fd = (flights[name].state(t + h).position_xyz_m - flights[name].state(t - h).position_xyz_m) / (2 * h)
    assert np.abs(fd - at.velocity_xyz_m_s).max() <= h**2 * jerk / 6 + rnd
    fd_yaw = (flights[name].state(t + h).yaw_rad - flights[name].state(t - h).yaw_rad) / (2 * h)
    assert np.abs(fd_yaw - at.yaw_rate_rad_s).max() <= h**2 * yaw_jerk / 6 + rnd
    fd_v = (flights[name].state(t + h).velocity_xyz_m_s - flights[name].state(t - h).velocity_xyz_m_s) / (2 * h)
    assert np.abs(fd_v - at.acceleration_xyz_m_s2).max() <= h * jerk / 2 + rnd


def test_faster_flight_is_shorter_but_same_path():
    slow = builtin_trajectory("T4", FlightParams(cruise_speed_m_s=2.0))
    fast = builtin_trajectory("T4", FlightParams(cruise_speed_m_s=5.0))
    assert fast.duration_s < slow.duration_s
    # every leg ends snapped onto its intended point; the min-jerk u(1) = 1 to rounding:
    # the same sums of the same deltas, a few u of the coordinates (tens of metres)
    end = slow.state(slow.duration_s).position_xyz_m
    np.testing.assert_allclose(fast.state(fast.duration_s).position_xyz_m, end,
                               atol=16 * U * (np.abs(end).max() + 100.0))


def test_flight_params_enforce_limits():
    with pytest.raises(ParameterError, match="5 m/s"):
        FlightParams(cruise_speed_m_s=6.0)
    with pytest.raises(ParameterError, match="90 deg/s"):
        FlightParams(cruise_yaw_rate_deg_s=120.0)


def test_unknown_trajectory_name():
    with pytest.raises(InputError, match="unknown trajectory 'T7'") as exc:
        load_trajectory("T7")
    assert isinstance(exc.value, MemslamError)
    assert "\n" not in str(exc.value)


# --------------------------------------------------------------------------------------
# replayed flights

def _circle(t_s):
    """Analytic reference: a circle of 10 m at 1 m/s, yaw along the tangent."""
    w = 0.1
    pos = np.stack([10 * np.cos(w * t_s), 10 * np.sin(w * t_s), 2 + 0.1 * t_s], axis=1)
    vel = np.stack([-np.sin(w * t_s), np.cos(w * t_s), 0.1 + 0 * t_s], axis=1)
    return pos, vel, w * t_s + math.pi / 2


def test_replay_resamples_the_recorded_flight():
    t = np.arange(0.0, 30.0, 0.05)  # 20 Hz recording
    pos, vel, yaw = _circle(t)
    traj = trajectory_from_poses("circle", t + 1000.0, pos, yaw)
    st = traj.resample(100.0)
    ref_pos, ref_vel, ref_yaw = _circle(st.t_s)
    # cubic spline through samples h = 0.05 s apart. Inside, its error is (5/384) h^4
    # max|d4p/dt4|; the not-a-knot ends join the first two intervals into one cubic, whose
    # error is at most that of a cubic through four points, h^4 max|d4p/dt4| / 24 (the node
    # polynomial is at most h^4 on the end interval), and in slope 6 h^3 / 24 of it. On the
    # circle |d4p/dt4| = w^4 r = 1e-3 m/s^4 (z and yaw are linear: exact); times shifted
    # from 1000 s carry u 1000 s of rounding, which moves a value by |p'| (1 m/s) times that
    d4 = 0.1**4 * 10.0
    t_round = 2 * U * 1000.0
    assert np.abs(st.position_xyz_m - ref_pos).max() <= 0.05**4 * d4 / 24 + t_round + 16 * U * 10
    assert np.abs(st.velocity_xyz_m_s[10:-10] - ref_vel[10:-10]).max() <= 0.05**3 * d4 / 4 + t_round / 0.05
    assert np.abs(st.yaw_rad - ref_yaw).max() <= 0.1 * t_round + 16 * U * 10
    assert traj.duration_s == pytest.approx(t[-1] - t[0])


def _write_tum_text(path, t_tokens, pos, yaw):
    q = quat_xyzw_from_yaw(yaw)
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for tok, p, qq in zip(t_tokens, pos, q):
        lines.append(" ".join([tok] + [repr(float(v)) for v in (*p, *qq)]))
    path.write_text("\n".join(lines) + "\n")


def test_read_tum_seconds_and_nanoseconds(tmp_path):
    t = np.arange(0.0, 5.0, 0.1)
    pos, _, yaw = _circle(t)
    f_s = tmp_path / "s.txt"
    _write_tum_text(f_s, [repr(float(1.7e9 + v)) for v in t], pos, yaw)
    f_ns = tmp_path / "ns.txt"
    _write_tum_text(f_ns, [str(1_700_000_000_000_000_000 + int(round(v * 1e9))) for v in t], pos, yaw)
    a, b = read_tum(f_s), read_tum(f_ns)
    # float64 at 1.7e9 s resolves u 1.7e9 = 1.9e-7 s: the written 1.7e9 + v, the stamp
    # read back and its difference from the first carry it three times
    t_res = 3 * U * 1.7e9
    np.testing.assert_allclose(a.t_s - a.t_s[0], t, rtol=0, atol=t_res)
    np.testing.assert_allclose(b.t_s - b.t_s[0], t, rtol=0, atol=t_res)
    # repr() round-trips a float exactly
    np.testing.assert_array_equal(a.position_xyz_m, pos)
    # yaw -> quaternion -> yaw: sin/cos of half the angle and an atan2 of products, a few
    # ulp each; the quaternion is renormalised (16 u of pi covers them)
    np.testing.assert_allclose(yaw_from_quat_xyzw(b.quat_xyzw), np.angle(np.exp(1j * yaw)), rtol=0,
                               atol=16 * U * np.pi)
    # sim time in ns from 0 (small integers) is detected by its step size: integer ns to
    # seconds is one division, and round(v * 1e9) moved v by at most 0.5 ns
    f_sim = tmp_path / "sim.txt"
    _write_tum_text(f_sim, [str(int(round(v * 1e9))) for v in t], pos, yaw)
    np.testing.assert_allclose(read_tum(f_sim).t_s, t, rtol=0, atol=0.5e-9 + 4 * U * t.max())
    np.testing.assert_allclose(read_tum(f_sim, time_unit="ns").t_s, t, rtol=0, atol=0.5e-9 + 4 * U * t.max())


def test_write_tum_round_trip(tmp_path):
    t = np.arange(0.0, 2.0, 0.1)
    pos, _, yaw = _circle(t)
    write_tum(tmp_path / "gt.tum", t, pos, yaw)
    back = read_tum(tmp_path / "gt.tum", time_unit="s")
    np.testing.assert_array_equal(back.t_s, t)
    np.testing.assert_array_equal(back.position_xyz_m, pos)
    # through a quaternion and back: a few ulp of the angle (see test_read_tum_seconds_and_nanoseconds)
    np.testing.assert_allclose(yaw_from_quat_xyzw(back.quat_xyzw), np.angle(np.exp(1j * yaw)), rtol=0,
                               atol=16 * U * np.pi)


def test_read_euroc_groundtruth(tmp_path):
    t = np.arange(0.0, 5.0, 0.05)
    pos, vel, yaw = _circle(t)
    rows = ["#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], "
            "q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1]"]
    for tt, p, y, v in zip(t, pos, yaw, vel):
        values = [*p, math.cos(y / 2), 0.0, 0.0, math.sin(y / 2), *v]
        rows.append(",".join([str(1403636579758555392 + int(round(tt * 1e9)))] + [repr(float(x)) for x in values]))
    f = tmp_path / "data.csv"
    f.write_text("\n".join(rows) + "\n")
    s = read_euroc_groundtruth(f)
    # integer ns are split into whole seconds and a fraction, so the times are exact to
    # the fraction's division and the sums (u of 1.4e9 s) and to round(t * 1e9) (0.5 ns)
    t_res = 0.5e-9 + 4 * U * 1.4e9
    np.testing.assert_allclose(s.t_s - s.t_s[0], t, rtol=0, atol=t_res)
    np.testing.assert_array_equal(s.position_xyz_m, pos)  # repr() round-trips exactly
    np.testing.assert_allclose(yaw_from_quat_xyzw(s.quat_xyzw), np.angle(np.exp(1j * yaw)), rtol=0,
                               atol=16 * U * np.pi)
    traj = load_trajectory(f)
    assert traj.name == "data" and traj.duration_s == pytest.approx(t[-1], abs=t_res)
    # the spline through 20 Hz samples: h^4 max|d4p/dt4| / 24 (as in the replay test) plus
    # the times' rounding times the speed (1 m/s)
    np.testing.assert_allclose(traj.state(2.0).position_xyz_m[0], _circle(np.array([2.0]))[0][0],
                               atol=0.05**4 * 0.1**4 * 10.0 / 24 + 2 * t_res)


@pytest.mark.parametrize("body, where, what", [
    ("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n0.5 2 0 0 0 0 0 1\n", ":3:", "not increasing"),
    ("0 0 0 0 0 0 0 1\n1 nan 0 0 0 0 0 1\n", ":2:", "non-finite"),
    ("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n2 2 0\n", ":3:", "truncated"),
    ("0 0 0 0 0 0 0 1\n1 x 0 0 0 0 0 1\n", ":2:", "not a number"),
    ("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 3\n", ":2:", "quaternion"),
    ("# empty\n", "", "at least 2"),
])
def test_bad_tum_files_name_file_and_line(tmp_path, body, where, what):
    f = tmp_path / "bad.txt"
    f.write_text(body)
    with pytest.raises(InputError) as exc:
        load_trajectory(f)
    msg = str(exc.value)
    assert f"{f}{where}" in msg and what in msg and "\n" not in msg


def test_unreadable_files(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_trajectory(tmp_path / "missing.txt")
    binary = tmp_path / "blob.txt"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    with pytest.raises(InputError, match="not a text file"):
        read_tum(binary)


def test_flight_statistics_of_a_sampled_circle():
    # one turn of the 10 m circle at 1 m/s (z climbing 0.1 m/s), sampled every h = 0.01 s.
    # A chord of the helix falls short of its arc by at most (w h)^2 / 24 relative; the
    # sums of n steps round by n u; the yaw rate is the difference of yaws up to 8 rad over h
    h, w = 0.01, 0.1
    t = np.arange(0.0, 2 * math.pi / w + 1e-9, h)
    pos, _, yaw = _circle(t)
    st = flight_statistics(t, pos, yaw)
    speed = math.hypot(1.0, 0.1)
    chord = (w * h) ** 2 / 24
    n = t.size
    assert st.duration_s == pytest.approx(t[-1], rel=4 * U)
    assert st.path_length_m == pytest.approx(speed * t[-1], rel=chord + n * U)
    assert st.max_speed_m_s == pytest.approx(speed, rel=chord + 16 * U * 10 / h)
    assert st.max_yaw_rate_rad_s == pytest.approx(w, rel=16 * U * 8 / (w * h))
    # the last sample stops short of the full turn by at most h, i.e. r w h = 0.01 m in x-y,
    # which adds at most gap^2 / (2 dz) to the climb dz
    dz = 0.1 * t[-1]
    gap = 10 * w * (2 * math.pi / w - t[-1])
    assert dz <= st.end_from_launch_m <= dz + gap**2 / (2 * dz) + 16 * U * 10
    assert st.max_altitude_m == pytest.approx(2 + dz, rel=4 * U)
