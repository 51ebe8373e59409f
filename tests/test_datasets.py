"""Datasets (issue 4): simulate(), folder round trips, ROS 1 bags, bad input.

Numbers are compared to the rounding of the arithmetic between them (u = eps / 2): times
k / rate, a yaw through a quaternion (a few ulp of pi), bag stamps split into whole
seconds and nanoseconds (0.5 ns), the equirectangular ENU conversion.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hwsim.support import ParameterError
from slam.datasets import (
    BagTopics,
    Dataset,
    SimulationConfig,
    load_config,
    load_dataset,
    read_bag,
    save_dataset,
    simulate,
)
from slam.errors import InputError
from slam.trajectories import builtin_trajectory, quat_xyzw_from_yaw
from slam.world import CameraParams

SMALL = SimulationConfig(camera=CameraParams(width_px=40, height_px=30))
U = float(np.finfo(float).eps) / 2
YAW_TOL = 16 * U * np.pi  # yaw -> quaternion -> yaw: half-angle sin/cos and an atan2, a few ulp each


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _short_tum(path: Path) -> Path:
    """A 3-second recorded flight (TUM, seconds) for quick runs."""
    t = [0.05 * k for k in range(61)]
    lines = [f"{1.7e9 + tt!r} {2 * tt!r} {0.5 * tt!r} {3.0 + 0.2 * tt!r} 0.0 0.0 "
             f"{math.sin(0.1 * tt)!r} {math.cos(0.1 * tt)!r}" for tt in t]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def t4() -> Dataset:
    return simulate("T4", seed=0, config=SMALL)


def test_dataset_api(t4):
    traj = builtin_trajectory("T4")
    n = int(math.floor(traj.duration_s * 10)) + 1
    assert len(t4) == n and t4.frames.shape == (n, 30, 40) and t4.frames.dtype == np.uint8
    # times k / rate (one division) differenced: a few u of the flight's duration
    t_tol = 4 * U * t4.imu.t_s.max()
    np.testing.assert_allclose(np.diff(t4.t_s), 0.1, rtol=0, atol=t_tol)       # camera 10 Hz
    np.testing.assert_allclose(np.diff(t4.imu.t_s), 0.01, rtol=0, atol=t_tol)  # IMU 100 Hz
    np.testing.assert_allclose(np.diff(t4.gps.t_s), 0.25, rtol=0, atol=t_tol)  # GPS 4 Hz
    truth = traj.state(t4.t_s)
    # the frame times are ground-truth sample times, where the interpolation returns the
    # sample (the same evaluation of the flight): equal to the rounding of interp's formula
    np.testing.assert_allclose(t4.position_xyz_m, truth.position_xyz_m, rtol=0,
                               atol=4 * U * np.abs(truth.position_xyz_m).max())
    # the dataset's yaw is wrapped to [-pi, pi): a sum and a remainder of |yaw| + pi
    wrap = 4 * U * (np.abs(truth.yaw_rad).max() + np.pi)
    np.testing.assert_allclose(np.cos(t4.yaw_rad - truth.yaw_rad), 1.0, rtol=0, atol=wrap**2 / 2 + 2 * U)
    assert t4.velocity_body_m_s.shape == (n, 3) and t4.yaw_rate_rad_s.shape == (n,)
    frames = list(t4)
    assert len(frames) == n and frames[7].index == 7 and frames[7].t_s == pytest.approx(0.7, rel=0, abs=t_tol)
    np.testing.assert_array_equal(frames[7].image, t4.frames[7])
    assert frames[7].down_image is None
    assert t4[-1].index == n - 1
    # the frames change as the drone flies (not a constant image)
    assert np.abs(t4.frames[300].astype(int) - t4.frames[100].astype(int)).mean() > 5


def test_same_seed_same_dataset_byte_for_byte(t4, tmp_path):
    again = simulate("T4", seed=0, config=SMALL)
    save_dataset(t4, tmp_path / "a")
    save_dataset(again, tmp_path / "b")
    a, b = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) == len(t4) + 7  # frames + toml, 4 CSV, tum, the .memslam marker
    assert all(a[k] == b[k] for k in a)
    other = simulate("T4", seed=1, config=SMALL)
    save_dataset(other, tmp_path / "c")
    c = _files(tmp_path / "c")
    assert c["imu.csv"] != a["imu.csv"] and c["front/000100.png"] != a["front/000100.png"]
    assert c["groundtruth.tum"] == a["groundtruth.tum"]  # the same flight, other noise and world


def test_folder_round_trip(t4, tmp_path):
    save_dataset(t4, tmp_path / "ds")
    back = load_dataset(tmp_path / "ds")
    np.testing.assert_array_equal(back.frames, t4.frames)
    for x, y in [(back.odometry, t4.odometry), (back.imu, t4.imu), (back.gps, t4.gps),
                 (back.altimeter, t4.altimeter)]:
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)  # 17 significant digits: exact
    np.testing.assert_array_equal(back.ground_truth.position_xyz_m, t4.ground_truth.position_xyz_m)
    # yaw goes through a quaternion in the TUM file: equal to a few ulp
    np.testing.assert_allclose(back.ground_truth.yaw_rad, t4.ground_truth.yaw_rad, rtol=0, atol=YAW_TOL)
    assert back.name == "T4" and back.metadata["seed"] == 0
    # the config travels with the data: dataset.toml reproduces it
    assert load_config(tmp_path / "ds" / "dataset.toml") == SMALL


def test_down_camera_and_replayed_flight(tmp_path):
    cfg = replace(SMALL, down_camera=replace(SMALL.down_camera, width_px=32, height_px=24, enabled=True))
    ds = simulate(_short_tum(tmp_path / "rec.txt"), seed=2, config=cfg)
    assert ds.name == "rec" and len(ds) == 31
    assert ds.down_frames.shape == (31, 24, 32)
    # the recording is linear in t, which its spline reproduces; its times at 1.7e9 s are
    # rounded to u 1.7e9 = 1.9e-7 s (written, read, shifted to 0: three times), which moves
    # a position by the speed (2.06 m/s) times that
    t_round = 3 * U * 1.7e9
    np.testing.assert_allclose(ds.position_xyz_m[-1], [6.0, 1.5, 3.6], rtol=0, atol=2 * 2.06 * t_round)
    save_dataset(ds, tmp_path / "out")
    back = load_dataset(tmp_path / "out")
    np.testing.assert_array_equal(back.down_frames, ds.down_frames)
    assert back[3].down_image.shape == (24, 32)


def test_save_never_leaves_half_a_folder(t4, tmp_path, monkeypatch):
    import slam.folder_io as mod  # the folder writer

    calls = {"n": 0}
    real = mod.png_bytes

    def failing(img):
        calls["n"] += 1
        if calls["n"] > 20:
            raise OSError(28, "No space left on device")
        return real(img)

    monkeypatch.setattr(mod, "png_bytes", failing)
    with pytest.raises(InputError, match="cannot write"):
        save_dataset(t4, tmp_path / "ds")
    assert list(tmp_path.iterdir()) == []  # neither the target nor a temporary folder
    monkeypatch.setattr(mod, "png_bytes", real)
    # an existing folder is kept unless replacing is asked for, and a folder that memslam
    # did not write (no .memslam marker) is kept even then
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "mine.txt").write_text("keep")
    with pytest.raises(InputError, match="not empty"):
        save_dataset(t4, tmp_path / "ds")
    with pytest.raises(InputError, match="not written by memslam"):
        save_dataset(t4, tmp_path / "ds", overwrite=True)
    assert (tmp_path / "ds" / "mine.txt").read_text() == "keep"
    # a dataset memslam wrote is replaced whole: a file added to it goes with it
    save_dataset(t4, tmp_path / "ds2")
    (tmp_path / "ds2" / "mine.txt").write_text("added")
    save_dataset(t4, tmp_path / "ds2", overwrite=True)
    assert not (tmp_path / "ds2" / "mine.txt").exists() and (tmp_path / "ds2" / "imu.csv").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "ds2"]


@pytest.fixture()
def saved(t4, tmp_path) -> Path:
    return save_dataset(t4, tmp_path / "ds")


def _edit_line(path: Path, line_no: int, fn) -> None:
    lines = path.read_text().splitlines()
    lines[line_no - 1] = fn(lines[line_no - 1])
    path.write_text("\n".join(lines) + "\n")


def test_bad_dataset_folders_name_file_and_line(saved):
    imu = saved / "imu.csv"
    text = imu.read_text()
    imu.write_text(text[: len(text) // 2])  # truncated in the middle of a line
    with pytest.raises(InputError, match=r"imu\.csv:\d+: expected 7 fields"):
        load_dataset(saved)
    imu.write_text(text)
    _edit_line(saved / "gps.csv", 12, lambda ln: ",".join(["nan"] + ln.split(",")[1:]))
    with pytest.raises(InputError, match=r"gps\.csv:12: non-finite"):
        load_dataset(saved)


def test_non_monotonic_frames_and_corrupt_png(saved):
    frames = saved / "frames.csv"
    original = frames.read_text()
    _edit_line(frames, 6, lambda ln: ",".join(ln.split(",")[:1] + ["0.1"] + ln.split(",")[2:]))
    with pytest.raises(InputError, match=r"frames\.csv:6: timestamp not increasing"):
        load_dataset(saved)
    frames.write_text(original)
    png = saved / "front" / "000003.png"
    png.write_bytes(png.read_bytes()[:40])
    with pytest.raises(InputError, match=r"000003\.png: unreadable image"):
        load_dataset(saved)
    (saved / "dataset.toml").unlink()
    with pytest.raises(InputError, match=r"dataset\.toml: file not found"):
        load_dataset(saved)


# --------------------------------------------------------------------------------------
# ROS 1 bags, written here with rosbags

LAT0, LON0, R_EARTH = 49.860246, 8.687077, 6378137.0  # Hector's GPS reference point
STAMP_TOL = 0.5e-9 + 4 * U * 1000.0  # a stamp in whole ns, less t0 = 1000 s


def _write_bag(path: Path, n_frames: int = 6, skip: tuple[str, ...] = (), imu_stamp_fn=None,
               imu_nan_at: int | None = None) -> dict:
    """A small Hector-like bag; returns the truth it was made from."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, Q, P = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Point"]
    t0 = 1000.0
    rng = np.random.default_rng(0)

    def header(t, seq):
        sec = int(math.floor(t))
        return Header(seq=seq, stamp=Time(sec=sec, nanosec=int(round((t - sec) * 1e9))), frame_id="base_link")

    def traj(t):  # a slow arc, yaw along it
        return np.array([2.0 * t, 0.5 * t * t, 3.0]), np.array([2.0, 1.0 * t, 0.0]), 0.2 * t

    truth = {"frames": [], "imu": [], "gt": [], "gps": []}
    with Writer(path) as w:
        conns = {}
        for topic, msgtype in [("/front_cam/camera/image", "sensor_msgs/msg/Image"),
                               ("/raw_imu", "sensor_msgs/msg/Imu"),
                               ("/ground_truth/state", "nav_msgs/msg/Odometry"),
                               ("/fix", "sensor_msgs/msg/NavSatFix")]:
            if topic not in skip:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
        events = []
        for k in range(n_frames * 10 + 1):                      # IMU and ground truth at 100 Hz
            t = k * 0.01
            events.append((t, "imu", k))
            events.append((t, "gt", k))
        for k in range(n_frames):
            events.append((k * 0.1 + 0.001, "img", k))
        for k in range(int(n_frames * 0.1 / 0.25) + 1):
            events.append((k * 0.25, "gps", k))
        for t, kind, k in sorted(events):
            stamp = t0 + t
            if kind == "img" and "/front_cam/camera/image" in conns:
                rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
                msg = T["sensor_msgs/msg/Image"](header=header(stamp, k), height=6, width=8, encoding="rgb8",
                                                 is_bigendian=0, step=24, data=rgb.reshape(-1))
                truth["frames"].append((t, rgb))
                topic = "/front_cam/camera/image"
            elif kind == "imu" and "/raw_imu" in conns:
                acc, gyr = rng.normal(size=3), rng.normal(size=3)
                if imu_nan_at == k:
                    acc[1] = float("nan")
                s = imu_stamp_fn(stamp, k) if imu_stamp_fn else stamp
                cov = np.zeros(9)
                msg = T["sensor_msgs/msg/Imu"](header=header(s, k), orientation=Q(x=0, y=0, z=0, w=1),
                                               orientation_covariance=cov, angular_velocity=V3(x=gyr[0], y=gyr[1], z=gyr[2]),
                                               angular_velocity_covariance=cov,
                                               linear_acceleration=V3(x=acc[0], y=acc[1], z=acc[2]),
                                               linear_acceleration_covariance=cov)
                truth["imu"].append((t, acc, gyr))
                topic = "/raw_imu"
            elif kind == "gt" and "/ground_truth/state" in conns:
                pos, vel, yaw = traj(t)
                q = quat_xyzw_from_yaw(np.array(yaw))
                pose = T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](position=P(x=pos[0], y=pos[1], z=pos[2]),
                                                     orientation=Q(x=q[0], y=q[1], z=q[2], w=q[3])),
                    covariance=np.zeros(36))
                twist = T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=V3(x=vel[0], y=vel[1], z=vel[2]),
                                                       angular=V3(x=0.0, y=0.0, z=0.2)),
                    covariance=np.zeros(36))
                msg = T["nav_msgs/msg/Odometry"](header=header(stamp, k), child_frame_id="base_link",
                                                 pose=pose, twist=twist)
                truth["gt"].append((t, pos, vel, yaw))
                topic = "/ground_truth/state"
            elif kind == "gps" and "/fix" in conns:
                pos, _, _ = traj(t)
                lat = LAT0 + math.degrees(pos[1] / R_EARTH)
                lon = LON0 + math.degrees(pos[0] / (R_EARTH * math.cos(math.radians(LAT0))))
                msg = T["sensor_msgs/msg/NavSatFix"](header=header(stamp, k),
                                                     status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                                                     latitude=lat, longitude=lon, altitude=100.0 + pos[2],
                                                     position_covariance=np.zeros(9), position_covariance_type=0)
                truth["gps"].append((t, pos))
                topic = "/fix"
            else:
                continue
            w.write(conns[topic], int(round(stamp * 1e9)), ts.serialize_ros1(msg, msg.__msgtype__))
    return truth


def test_bag_reads_back_the_samples_written(tmp_path):
    bag = tmp_path / "flight.bag"
    truth = _write_bag(bag)
    ds = read_bag(bag)
    assert len(ds) == 6 and ds.frames.shape == (6, 6, 8)
    for i, (t, rgb) in enumerate(truth["frames"]):
        px = rgb.astype(float)
        luma = np.round(0.299 * px[..., 0] + 0.587 * px[..., 1] + 0.114 * px[..., 2])  # BT.601
        np.testing.assert_array_equal(ds.frames[i], luma.astype(np.uint8))
        # times from the earliest stamp: stamps are whole ns (0.5 ns of rounding), less
        # t0 = 1000 s (u of it)
        assert ds.t_s[i] == pytest.approx(t, abs=STAMP_TOL)
    np.testing.assert_allclose(ds.imu.accel_m_s2, [a for _, a, _ in truth["imu"]], atol=0)
    np.testing.assert_allclose(ds.imu.gyro_rad_s, [g for _, _, g in truth["imu"]], atol=0)
    np.testing.assert_allclose(ds.ground_truth.position_xyz_m, [p for _, p, _, _ in truth["gt"]], atol=0)
    np.testing.assert_allclose(ds.ground_truth.yaw_rad, [y for *_, y in truth["gt"]], rtol=0, atol=YAW_TOL)
    # odometry: the world-frame twist rotated into the body frame at each frame time
    # (linear interpolation of a velocity and a yaw linear in t: exact), yaw rate = latest
    # gyro z. What is left: the stamps' 0.5 ns moves the interpolated velocity by |a| (1 m/s^2)
    # and the yaw by its rate (0.2 rad/s, i.e. |v| 0.2 in the rotated velocity), and the
    # rotation's rounding (a few u of |v| <= 2.3 m/s)
    vel_tol = 2 * STAMP_TOL * (1.0 + 0.2 * 2.3) + 16 * U * 2.3
    for i in range(len(ds)):
        t = ds.t_s[i]
        vel, yaw = np.array([2.0, t, 0.0]), 0.2 * t
        body = [math.cos(yaw) * vel[0] + math.sin(yaw) * vel[1], -math.sin(yaw) * vel[0] + math.cos(yaw) * vel[1], 0]
        np.testing.assert_allclose(ds.velocity_body_m_s[i], body, rtol=0, atol=vel_tol)
        k = int(np.searchsorted([tt for tt, _, _ in truth["imu"]], t + 1e-6, side="right") - 1)
        assert ds.yaw_rate_rad_s[i] == truth["imu"][k][2][2]
    # GPS: local ENU about the first fix. The bag was written with the inverse of the
    # reader's equirectangular map, so what is left is rounding: degrees near 50 carry
    # u 50 deg, i.e. u 50 (pi / 180) R = 6e-9 m, a few times over
    gps_tol = 8 * U * 50 * math.pi / 180 * R_EARTH
    np.testing.assert_allclose(ds.gps.position_xyz_m, [p - truth["gps"][0][1] for _, p in truth["gps"]], rtol=0,
                               atol=gps_tol)


def test_bag_with_other_topic_names_and_without_gps(tmp_path):
    bag = tmp_path / "nogps.bag"
    _write_bag(bag, skip=("/fix",))
    with pytest.raises(InputError, match="topic /fix not found"):
        read_bag(bag)
    ds = read_bag(bag, BagTopics(gps=""))
    assert ds.gps.t_s.size == 0 and len(ds) == 6


@pytest.mark.parametrize("case, pattern", [
    ("missing_imu", r"flight\.bag: topic /raw_imu not found"),
    ("non_monotonic", r"flight\.bag: topic /raw_imu: timestamps not increasing at message 31"),
    ("nan", r"flight\.bag: topic /raw_imu message 17: non-finite"),
    ("truncated", r"flight\.bag: cannot read ROS 1 bag"),
    ("not_a_bag", r"flight\.bag: cannot read ROS 1 bag"),
    ("missing_file", r"flight\.bag: file not found"),
])
def test_bad_bags_give_one_line_naming_the_topic(tmp_path, case, pattern):
    bag = tmp_path / "flight.bag"
    if case == "missing_imu":
        _write_bag(bag, skip=("/raw_imu",))
    elif case == "non_monotonic":
        _write_bag(bag, imu_stamp_fn=lambda s, k: s - 0.5 if k == 31 else s)
    elif case == "nan":
        _write_bag(bag, imu_nan_at=17)
    elif case == "truncated":
        _write_bag(bag)
        data = bag.read_bytes()
        bag.write_bytes(data[: len(data) // 2])
    elif case == "not_a_bag":
        bag.write_text("this is not a bag\n")
    with pytest.raises(InputError, match=pattern) as exc:
        read_bag(bag)
    assert "\n" not in str(exc.value)


# --------------------------------------------------------------------------------------
# configs

def test_config_from_toml(tmp_path):
    f = tmp_path / "cfg.toml"
    f.write_text('[camera]\nwidth_px = 160\nheight_px = 120\n[down_camera]\nenabled = true\n'
                 '[world]\nstyle = "rich"\n[imu]\ngyro_noise_rad_s = [0.0, 0.0, 0.01]\n')
    cfg = load_config(f)
    assert cfg.camera.width_px == 160 and cfg.world.style == "rich"
    assert cfg.down_camera.enabled and cfg.down_camera.mount_rpy_deg == (0.0, 90.0, 0.0)  # its defaults kept
    assert cfg.imu.gyro_noise_rad_s == (0.0, 0.0, 0.01) and cfg.imu.accel_noise_m_s2 == (0.35, 0.35, 0.3)
    f.write_text("[camera]\nwidht_px = 160\n")
    with pytest.raises(ParameterError, match="widht_px"):
        load_config(f)
    f.write_text("[lidar]\nrate_hz = 10\n")
    with pytest.raises(ParameterError, match=r"unknown table \[lidar\]"):
        load_config(f)
    f.write_text("[camera\n")
    with pytest.raises(ParameterError, match="invalid TOML"):
        load_config(f)
