"""ROS 1 bags of a Hector quadrotor into a :class:`slam.dataset.Dataset` (with ``rosbags``)."""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hwsim.support import MemslamError, ParameterError, check_input_file

from .dataset import Dataset, GroundTruth
from .errors import InputError
from .progress import progress_bar
from .sensors import GpsSamples, ImuSamples, Odometry
from .trajectories import yaw_from_quat_xyzw

__all__ = ["BagTopics", "read_bag"]


@dataclass(frozen=True)
class BagTopics:
    """Topic names of a Hector quadrotor bag (hector_quadrotor_gazebo defaults).

    ``gps`` may be "" for a bag without fixes (the dataset then has no GPS samples).
    ``twist_in_world``: gazebo_ros_p3d publishes the ground-truth twist in the world
    frame (``<frameName>world``); set false if yours is in the body frame.
    """

    front_image: str = "/front_cam/camera/image"
    down_image: str = "/downward_cam/camera/image"
    imu: str = "/raw_imu"
    ground_truth: str = "/ground_truth/state"
    gps: str = "/fix"
    twist_in_world: bool = True


_EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial radius (equirectangular local ENU)


def _stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _image_to_gray(msg, where: str) -> np.ndarray:
    h, w, enc = int(msg.height), int(msg.width), str(msg.encoding).lower()
    data = np.asarray(msg.data, dtype=np.uint8)
    channels = {"mono8": 1, "8uc1": 1, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono16": 2, "16uc1": 2}
    if enc not in channels:
        raise InputError(f"{where}: unsupported image encoding {msg.encoding!r}")
    c = channels[enc]
    step = int(msg.step)
    if step < w * c or data.size < h * step:
        raise InputError(f"{where}: image data of {data.size} bytes is too short for {w}x{h} {enc}")
    rows = data[: h * step].reshape(h, step)[:, : w * c]
    if c == 2:  # 16-bit grayscale: keep the high byte
        words = rows.reshape(h, w, 2).astype(np.uint16)
        big = bool(msg.is_bigendian)
        high = words[..., 0] if big else words[..., 1]
        return high.astype(np.uint8)
    px = rows.reshape(h, w, c).astype(np.float64)
    if c == 1:
        return px[..., 0].astype(np.uint8)
    r, g, b = (px[..., 0], px[..., 1], px[..., 2]) if enc.startswith("rgb") else (px[..., 2], px[..., 1], px[..., 0])
    return np.clip(np.round(0.299 * r + 0.587 * g + 0.114 * b), 0, 255).astype(np.uint8)  # ITU-R BT.601 luma


def read_bag(path: str | os.PathLike, topics: BagTopics = BagTopics(), camera: str = "front",
             progress: bool = False) -> Dataset:
    """Read a ROS 1 bag of a Hector quadrotor into a :class:`Dataset` (with ``rosbags``).

    Frames are the ``camera`` ("front" or "down") images, in header-stamp order; with each
    frame go the ground-truth twist rotated into the body frame and the yaw rate of the
    latest IMU sample. GPS fixes become local ENU metres about the first fix, their
    velocities the central differences of those positions. Times start at 0 at the
    earliest stamp (``metadata["time_origin_s"]``).
    """
    from rosbags.rosbag1 import Reader, ReaderError
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    if camera not in ("front", "down"):
        raise ParameterError(f"camera must be 'front' or 'down', got {camera!r}")
    image_topic = topics.front_image if camera == "front" else topics.down_image
    wanted = {"image": image_topic, "imu": topics.imu, "ground_truth": topics.ground_truth}
    if topics.gps:
        wanted["gps"] = topics.gps
    try:
        check_input_file(p, "file")   # a regular file: a FIFO is refused, never opened
    except MemslamError as exc:
        raise InputError(str(exc)) from None
    store = get_typestore(Stores.ROS1_NOETIC)
    samples: dict[str, list] = {k: [] for k in wanted}
    try:
        with Reader(p) as reader:
            present = {c.topic: c for c in reader.connections}
            for key, topic in wanted.items():
                if topic not in present:
                    raise InputError(f"{p}: topic {topic} not found (bag has: {', '.join(sorted(present)) or 'none'})")
            by_topic = {topic: key for key, topic in wanted.items()}
            conns = [c for c in reader.connections if c.topic in by_topic]
            total = sum(c.msgcount for c in conns)
            it = reader.messages(connections=conns)
            for conn, _, raw in progress_bar(it, total, f"read {p.name}", progress, unit="msg"):
                key = by_topic[conn.topic]
                msg = store.deserialize_ros1(raw, conn.msgtype)
                where = f"{p}: topic {conn.topic} message {len(samples[key])}"
                samples[key].append(_extract(key, msg, where))
    except InputError:
        raise
    except (ReaderError, OSError, EOFError, ValueError, KeyError, IndexError, AssertionError) as exc:
        raise InputError(f"{p}: cannot read ROS 1 bag: {exc}".replace("\n", " ")) from None

    streams = {}
    for key, rows in samples.items():
        topic = wanted[key]
        if len(rows) < (2 if key != "image" else 1):
            raise InputError(f"{p}: topic {topic} has {len(rows)} messages, too few")
        t = np.array([r[0] for r in rows])
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise InputError(f"{p}: topic {topic}: timestamps not increasing at message {k} "
                             f"({t[k]!r} s after {t[k - 1]!r} s)")
        streams[key] = (t, rows)

    t0 = min(s[0][0] for s in streams.values())
    t_img, img_rows = streams["image"]
    shapes = [r[1].shape for r in img_rows]
    if len(set(shapes)) != 1:
        k = next(i for i, sh in enumerate(shapes) if sh != shapes[0])
        raise InputError(f"{p}: topic {image_topic}: image size changes at message {k} "
                         f"({shapes[k][1]}x{shapes[k][0]} after {shapes[0][1]}x{shapes[0][0]})")
    frames = np.stack([r[1] for r in img_rows])
    t_imu, imu_rows = streams["imu"]
    imu = ImuSamples(t_imu - t0, np.array([r[1] for r in imu_rows]), np.array([r[2] for r in imu_rows]))
    t_gt, gt_rows = streams["ground_truth"]
    gt_pos = np.array([r[1] for r in gt_rows])
    gt_yaw = np.array([r[2] for r in gt_rows])
    gt_twist = np.array([r[3] for r in gt_rows])
    gt = GroundTruth(t_gt - t0, gt_pos, gt_yaw)

    # odometry with each frame: ground-truth twist (world -> body) and the latest gyro z
    tf = t_img - t0
    twist = np.stack([np.interp(tf, gt.t_s, gt_twist[:, j]) for j in range(3)], axis=1)
    yaw_f = np.interp(tf, gt.t_s, np.unwrap(gt_yaw))
    if topics.twist_in_world:
        c, s = np.cos(yaw_f), np.sin(yaw_f)
        twist = np.stack([c * twist[:, 0] + s * twist[:, 1], -s * twist[:, 0] + c * twist[:, 1], twist[:, 2]], 1)
    idx = np.clip(np.searchsorted(imu.t_s, tf + 1e-6, side="right") - 1, 0, imu.t_s.size - 1)
    odom = Odometry(tf, twist, imu.gyro_rad_s[idx, 2].copy())

    if "gps" in streams:
        t_gps, gps_rows = streams["gps"]
        lla = np.array([r[1] for r in gps_rows])
        lat0, lon0, alt0 = lla[0]
        enu = np.stack([np.radians(lla[:, 1] - lon0) * _EARTH_RADIUS_M * math.cos(math.radians(lat0)),
                        np.radians(lla[:, 0] - lat0) * _EARTH_RADIUS_M, lla[:, 2] - alt0], axis=1)
        tg = t_gps - t0
        gps = GpsSamples(tg, enu, np.gradient(enu, tg, axis=0))
    else:
        gps = GpsSamples(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
    meta = {"name": p.stem, "source": str(p), "time_origin_s": float(t0), "camera": camera,
            "topics": asdict(topics)}
    return Dataset(p.stem, frames, odom, imu, gps, gt, None, meta)


def _extract(key: str, msg, where: str):
    """(stamp, values...) of one message; NaN or inf anywhere is an error naming it."""
    t = _stamp_s(msg)
    if key == "image":
        out: tuple = (t, _image_to_gray(msg, where))
        numbers = [t]
    elif key == "imu":
        a, w = msg.linear_acceleration, msg.angular_velocity
        out = (t, (a.x, a.y, a.z), (w.x, w.y, w.z))
        numbers = [t, *out[1], *out[2]]
    elif key == "ground_truth":
        pp, q, v = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear
        yaw = float(yaw_from_quat_xyzw(np.array([q.x, q.y, q.z, q.w])))
        out = (t, (pp.x, pp.y, pp.z), yaw, (v.x, v.y, v.z))
        numbers = [t, *out[1], q.x, q.y, q.z, q.w, *out[3]]
    else:
        out = (t, (msg.latitude, msg.longitude, msg.altitude))
        numbers = [t, *out[1]]
    if not all(math.isfinite(float(v)) for v in numbers):
        raise InputError(f"{where}: non-finite value (NaN or inf)")
    return out
