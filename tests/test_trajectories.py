"""The paper's six flights (issue 4 acceptance) and the TUM / EuRoC readers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hwsim.errors import MemslamError, ParameterError
from slam.errors import InputError
from slam.trajectories import (
    FlightParams,
    TRAJECTORY_NAMES,
    builtin_trajectory,
    load_trajectory,
    quat_xyzw_from_yaw,
    read_euroc_groundtruth,
    read_tum,
    trajectory_from_poses,
    write_tum,
    yaw_from_quat_xyzw,
)

RATE_HZ = 100.0  # the IMU rate: every sample a dataset can contain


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
    assert np.ptp(st.position_xyz_m[cruising, 2]) < 1e-9        # zig-zag at one altitude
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
    # continuity: no sample-to-sample jump larger than the acceleration limits allow
    # (1 % margin for the discrete step)
    dv = np.linalg.norm(np.diff(st.velocity_xyz_m_s, axis=0), axis=1)
    assert dv.max() <= 1.01 * flight.max_accel_m_s2 * dt
    assert np.abs(np.diff(st.yaw_rad)).max() <= 1.01 * math.radians(flight.cruise_yaw_rate_deg_s) * dt
    assert np.abs(np.diff(st.yaw_rate_rad_s)).max() <= 1.01 * math.radians(flight.max_yaw_accel_deg_s2) * dt
    # the velocities are the derivatives of the positions: central differences with
    # h = 1 ms agree to h^2 * max|jerk| / 6, far below 1e-4 m/s for these flights
    t = np.linspace(0.01, flights[name].duration_s - 0.01, 2000)
    h = 1e-3
    fd = (flights[name].state(t + h).position_xyz_m - flights[name].state(t - h).position_xyz_m) / (2 * h)
    assert np.abs(fd - flights[name].state(t).velocity_xyz_m_s).max() < 1e-4
    fd_yaw = (flights[name].state(t + h).yaw_rad - flights[name].state(t - h).yaw_rad) / (2 * h)
    assert np.abs(fd_yaw - flights[name].state(t).yaw_rate_rad_s).max() < 1e-4
    fd_v = (flights[name].state(t + h).velocity_xyz_m_s - flights[name].state(t - h).velocity_xyz_m_s) / (2 * h)
    assert np.abs(fd_v - flights[name].state(t).acceleration_xyz_m_s2).max() < 1e-3


def test_faster_flight_is_shorter_but_same_path():
    slow = builtin_trajectory("T4", FlightParams(cruise_speed_m_s=2.0))
    fast = builtin_trajectory("T4", FlightParams(cruise_speed_m_s=5.0))
    assert fast.duration_s < slow.duration_s
    np.testing.assert_allclose(fast.state(fast.duration_s).position_xyz_m,
                               slow.state(slow.duration_s).position_xyz_m, atol=1e-9)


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
    # cubic spline through 20 Hz samples: error ~ h^4 |p''''| / 384 ~ 1e-10 m inside;
    # the end conditions dominate: 1 mm and 1 cm/s are generous bounds
    assert np.abs(st.position_xyz_m - ref_pos).max() < 1e-3
    assert np.abs(st.velocity_xyz_m_s[10:-10] - ref_vel[10:-10]).max() < 1e-2
    assert np.abs(st.yaw_rad - ref_yaw).max() < 1e-3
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
    # float64 at 1.7e9 s resolves 2.4e-7 s
    np.testing.assert_allclose(a.t_s - a.t_s[0], t, atol=1e-6)
    np.testing.assert_allclose(b.t_s - b.t_s[0], t, atol=1e-6)
    np.testing.assert_allclose(a.position_xyz_m, pos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(yaw_from_quat_xyzw(b.quat_xyzw), np.angle(np.exp(1j * yaw)), atol=1e-12)
    # sim time in ns from 0 (small integers) is detected by its step size
    f_sim = tmp_path / "sim.txt"
    _write_tum_text(f_sim, [str(int(round(v * 1e9))) for v in t], pos, yaw)
    np.testing.assert_allclose(read_tum(f_sim).t_s, t, atol=1e-9)
    np.testing.assert_allclose(read_tum(f_sim, time_unit="ns").t_s, t, atol=1e-9)


def test_write_tum_round_trip(tmp_path):
    t = np.arange(0.0, 2.0, 0.1)
    pos, _, yaw = _circle(t)
    write_tum(tmp_path / "gt.tum", t, pos, yaw)
    back = read_tum(tmp_path / "gt.tum", time_unit="s")
    np.testing.assert_array_equal(back.t_s, t)
    np.testing.assert_array_equal(back.position_xyz_m, pos)
    np.testing.assert_allclose(yaw_from_quat_xyzw(back.quat_xyzw), np.angle(np.exp(1j * yaw)), atol=1e-12)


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
    np.testing.assert_allclose(s.t_s - s.t_s[0], t, atol=1e-6)
    np.testing.assert_allclose(s.position_xyz_m, pos, atol=1e-12)
    np.testing.assert_allclose(yaw_from_quat_xyzw(s.quat_xyzw), np.angle(np.exp(1j * yaw)), atol=1e-12)
    traj = load_trajectory(f)
    assert traj.name == "data" and traj.duration_s == pytest.approx(t[-1], abs=1e-6)
    np.testing.assert_allclose(traj.state(2.0).position_xyz_m[0], _circle(np.array([2.0]))[0][0], atol=1e-3)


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
