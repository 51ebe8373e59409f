"""Dataset folders: :func:`save_dataset` and :func:`load_dataset`.

A dataset folder holds::

    dataset.toml       name, source, seed, sample counts, and the full [config]
    frames.csv         index, t_s, body velocity, yaw rate, image file names
    front/NNNNNN.png   8-bit grayscale frames (down/NNNNNN.png for the down camera)
    imu.csv            t_s, specific force (m/s^2), angular rate (rad/s), body frame
    gps.csv            t_s, position (m) and velocity (m/s), local ENU
    altimeter.csv      t_s, height above the ground (m; nan out of range), when recorded
    groundtruth.tum    TUM trajectory (t tx ty tz qx qy qz qw), readable by evo

Floats are written with 17 significant digits, so a folder reads back to the same
numbers; nothing in it depends on the clock, so the same seed gives the same bytes.
A folder is written into a temporary folder beside the target and renamed into place
(:func:`hwsim.support.atomic_dir`, which also leaves its ``.memslam`` marker).

A folder carries what it declares: ``dataset.toml`` records the number of frames, IMU,
GPS, altimeter and ground-truth samples and, under ``[files]``, the SHA-256 of every
other file (format version 2). :func:`load_dataset` refuses a folder whose files do not
match, by name: a truncated ``frames.csv`` or ``imu.csv``, a changed PNG, a missing file.
A version-1 folder (memslam before the checksums) is read with its counts checked and a
warning that its file contents cannot be: its data are still what it declares in size,
and the same seed writes it again with checksums.
"""

from __future__ import annotations

import hashlib
import io
import math
import os
import re
import tomllib
import warnings
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import tomli_w
from PIL import Image

from hwsim.guard import check_input_file, plain_limit_message, read_bytes
from hwsim.support import MARKER, MemslamError, MemslamWarning, atomic_dir, check_memory, read_text

from .dataset import Dataset, GroundTruth
from .errors import InputError
from .progress import progress_bar
from .sensors import AltimeterSamples, GpsSamples, ImuSamples, Odometry
from .trajectories import read_text_lines, read_tum, write_tum, yaw_from_quat_xyzw

__all__ = ["FORMAT_VERSION", "save_dataset", "load_dataset", "png_bytes"]

FORMAT_VERSION = 2
#: the format versions :func:`load_dataset` reads (1: without checksums)
READ_VERSIONS = (1, 2)
#: a frame's body velocity beyond this is not a flight (the fastest racing drones: ~100 m/s)
MAX_SPEED_M_S = 100.0

_FRAMES_HEADER = ["index", "t_s", "vx_body_m_s", "vy_body_m_s", "vz_body_m_s", "yaw_rate_rad_s", "image"]
_IMU_HEADER = ["t_s", "ax_m_s2", "ay_m_s2", "az_m_s2", "gx_rad_s", "gy_rad_s", "gz_rad_s"]
_GPS_HEADER = ["t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s"]
_ALT_HEADER = ["t_s", "height_m"]


def _csv_text(header: list[str], columns: list[np.ndarray], extra: list[list[str]] | None = None) -> str:
    lines = [",".join(header)]
    n = columns[0].shape[0]
    cols = [np.asarray(c, dtype=float).reshape(n, -1) for c in columns]
    table = np.concatenate(cols, axis=1)
    int_first = header[0] == "index"
    for i in range(n):
        row = [repr(float(v)) for v in table[i]]
        if int_first:
            row[0] = str(int(table[i, 0]))
        if extra is not None:
            row += extra[i]
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def png_bytes(img: np.ndarray) -> bytes:
    """An 8-bit grayscale frame as the bytes of its PNG file (the same image, the same bytes)."""
    buf = io.BytesIO()
    Image.fromarray(img, mode="L").save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def save_dataset(dataset: Dataset, out_dir: str | os.PathLike, overwrite: bool = False,
                 progress: bool = False) -> Path:
    """Write ``dataset`` as a folder (layout in the module docstring), atomically."""
    out = Path(out_dir)
    try:
        return _save_dataset(dataset, out, overwrite, progress)
    except OSError as exc:
        raise InputError(f"{exc.filename or out}: cannot write: {exc.strerror or exc}") from None


def _save_dataset(dataset: Dataset, out: Path, overwrite: bool, progress: bool) -> Path:
    with atomic_dir(out, overwrite, error=InputError, kind="dataset") as tmp:
        (tmp / "front").mkdir()
        names = [[f"front/{i:06d}.png"] for i in range(len(dataset))]
        header = list(_FRAMES_HEADER)
        if dataset.down_frames is not None:
            (tmp / "down").mkdir()
            header.append("down_image")
            for i, row in enumerate(names):
                row.append(f"down/{i:06d}.png")
        for i in progress_bar(range(len(dataset)), len(dataset), "write frames", progress):
            (tmp / names[i][0]).write_bytes(png_bytes(dataset.frames[i]))
            if dataset.down_frames is not None:
                (tmp / names[i][1]).write_bytes(png_bytes(dataset.down_frames[i]))
        od = dataset.odometry
        (tmp / "frames.csv").write_text(_csv_text(header, [np.arange(len(dataset)), od.t_s, od.velocity_body_m_s,
                                                           od.yaw_rate_rad_s], names))
        (tmp / "imu.csv").write_text(_csv_text(_IMU_HEADER, [dataset.imu.t_s, dataset.imu.accel_m_s2,
                                                             dataset.imu.gyro_rad_s]))
        (tmp / "gps.csv").write_text(_csv_text(_GPS_HEADER, [dataset.gps.t_s, dataset.gps.position_xyz_m,
                                                             dataset.gps.velocity_xyz_m_s]))
        if dataset.altimeter is not None:
            (tmp / "altimeter.csv").write_text(_csv_text(_ALT_HEADER, [dataset.altimeter.t_s,
                                                                       dataset.altimeter.height_m]))
        gt = dataset.ground_truth
        write_tum(tmp / "groundtruth.tum", gt.t_s, gt.position_xyz_m, gt.yaw_rad)
        files = {path.relative_to(tmp).as_posix(): _sha256(path.read_bytes())
                 for path in sorted(tmp.rglob("*")) if path.is_file() and path.name != MARKER}
        meta = {k: v for k, v in dataset.metadata.items() if k not in ("config", "files")}
        doc: dict[str, Any] = {"dataset": {
            **meta, "format_version": FORMAT_VERSION, "name": dataset.name,
            "frames": len(dataset), "frame_size_px": [int(dataset.frames.shape[2]), int(dataset.frames.shape[1])],
            "down_camera": dataset.down_frames is not None,
            "imu_samples": int(dataset.imu.t_s.size), "gps_samples": int(dataset.gps.t_s.size),
            **({"altimeter_samples": int(dataset.altimeter.t_s.size)} if dataset.altimeter is not None else {}),
            "ground_truth_samples": int(gt.t_s.size)}}
        if "config" in dataset.metadata:
            doc["config"] = dataset.metadata["config"]
        doc["files"] = files
        (tmp / "dataset.toml").write_text(tomli_w.dumps(doc))
    return out


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _read_csv(path: Path, header: list[str], min_rows: int = 0, nan_ok: tuple[str, ...] = (),
              lines: list[str] | None = None) -> tuple[np.ndarray, list[list[str]]]:
    """Numbers of a CSV with the given leading header; trailing text columns are returned as text.

    Columns named in ``nan_ok`` may hold nan (a reading out of a sensor's range). ``lines``
    are the file's lines when they were read already."""
    if lines is None:
        lines = read_text_lines(path)
    if not lines or [h.strip() for h in lines[0].split(",")][:len(header)] != header:
        raise InputError(f"{path}:1: expected the header {','.join(header)}")
    n_cols = len(lines[0].split(","))
    n_num = len(header) - sum(1 for h in header if h in ("image", "down_image"))
    rows, texts = [], []
    for no, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        tokens = line.split(",")
        if len(tokens) != n_cols:
            raise InputError(f"{path}:{no}: expected {n_cols} fields, got {len(tokens)} (truncated?)")
        try:
            values = [float(tok) for tok in tokens[:n_num]]
        except ValueError:
            raise InputError(f"{path}:{no}: not a number in {line[:60]!r}") from None
        if not all(math.isfinite(v) or (math.isnan(v) and name in nan_ok) for v, name in zip(values, header)):
            raise InputError(f"{path}:{no}: non-finite value (NaN or inf)")
        if rows and values[header.index("t_s")] <= rows[-1][header.index("t_s")]:
            raise InputError(f"{path}:{no}: timestamp not increasing "
                             f"({values[header.index('t_s')]!r} s after {rows[-1][header.index('t_s')]!r} s)")
        rows.append(values)
        texts.append([tok.strip() for tok in tokens[n_num:]])
    if len(rows) < min_rows:
        raise InputError(f"{path}: need at least {min_rows} rows, found {len(rows)}")
    return np.array(rows, dtype=float).reshape(len(rows), n_num), texts


def _bytes(path: Path, what: str) -> bytes:
    """The bytes of a dataset's file: a regular file (a FIFO is refused, never opened), of
    bounded size (:func:`hwsim.guard.read_bytes`)."""
    try:
        return read_bytes(path, what)
    except MemslamError as exc:
        raise InputError(str(exc)) from None


def _read_png(path: Path, shape: tuple[int, int] | None, data: bytes | None = None) -> np.ndarray:
    try:
        if data is None:
            data = _bytes(path, "PNG image")
        with Image.open(io.BytesIO(data)) as im:
            if im.width * im.height > 8192 * 8192:
                raise InputError(f"{path}: image of {im.width}x{im.height} pixels, more than a camera of 8192x8192")
            im.load()
            arr = np.asarray(im.convert("L") if im.mode != "L" else im, dtype=np.uint8)
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, expected a PNG image") from None
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as exc:
        raise InputError(f"{path}: unreadable image ({' '.join(str(exc).split())[:200]})") from None
    if shape is not None and arr.shape != shape:
        raise InputError(f"{path}: image is {arr.shape[1]}x{arr.shape[0]}, expected {shape[1]}x{shape[0]}")
    return arr


class _Files:
    """The files of a dataset folder, each checked against ``dataset.toml`` (when it has checksums)."""

    def __init__(self, root: Path, meta_path: Path, checksums: dict[str, str] | None) -> None:
        self.root, self.meta_path, self.checksums = root, meta_path, checksums

    def path(self, name: str, where: str) -> Path:
        """The file ``name`` (a relative path from a folder's own lists) inside the folder."""
        pure = PurePosixPath(name)
        if not name or pure.is_absolute() or ".." in pure.parts or "\\" in name:
            raise InputError(f"{where}: file name {name!r} is not a path inside the dataset folder")
        if self.checksums is not None and name not in self.checksums:
            raise InputError(f"{where}: {name} is not among the files dataset.toml lists ([files])")
        return self.root / pure

    def read(self, name: str, where: str) -> bytes:
        """The bytes of ``name`` (checked with :meth:`verify` once they are parsed)."""
        p = self.path(name, where)
        if not (p.exists() or p.is_symlink()):
            raise InputError(f"{p}: file not found (dataset.toml lists it)")
        return _bytes(p, "file")

    def verify(self, name: str, data: bytes) -> None:
        if self.checksums is not None and _sha256(data) != self.checksums[name]:
            raise InputError(f"{self.root / name}: its SHA-256 does not match the one in {self.meta_path.name}: "
                             "the file changed after `slam simulate` wrote it")

    def lines(self, name: str) -> tuple[Path, list[str]]:
        p = self.path(name, str(self.meta_path))
        if not (p.exists() or p.is_symlink()):
            raise InputError(f"{p}: file not found" + (" (dataset.toml lists it)" if self.checksums else ""))
        try:
            check_input_file(p, "file")   # a regular file (os.stat first: a FIFO is refused, never opened)
        except MemslamError as exc:
            raise InputError(str(exc)) from None
        return p, read_text_lines(p)

    def verify_file(self, name: str) -> None:
        """Verify the checksum of a file read (and parsed) already."""
        if self.checksums is not None:
            self.verify(name, _bytes(self.root / name, "file"))


def _read_frame(files: _Files, name: str, where: str, shape: tuple[int, int] | None) -> np.ndarray:
    """A frame's PNG: decoded (an unreadable image is named as such), then its checksum verified."""
    data = files.read(name, where)
    img = _read_png(files.path(name, where), shape, data)
    files.verify(name, data)
    return img


def _declared_count(meta: dict, key: str, meta_path: Path, minimum: int = 0) -> int:
    v = meta.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise InputError(f"{meta_path}: [dataset] {key} must be an integer >= {minimum}, got {v!r}")
    return v


def _check_count(path: Path, found: int, declared: int, key: str) -> None:
    if found != declared:
        raise InputError(f"{path}: holds {found} rows, but dataset.toml declares {key} = {declared} "
                         f"({'truncated' if found < declared else 'rows added'}?)")


def _read_meta(root: Path) -> tuple[Path, dict, dict]:
    meta_path = root / "dataset.toml"
    if not meta_path.exists():
        raise InputError(f"{meta_path}: file not found (not a dataset folder?)")
    try:
        doc = tomllib.loads(read_text(meta_path, "dataset.toml"))
    except MemslamError as exc:
        raise InputError(str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{meta_path}: invalid TOML: {exc}") from None
    except (ValueError, RecursionError) as exc:   # an integer of more digits than the interpreter reads
        raise InputError(f"{meta_path}: invalid TOML: {plain_limit_message(exc)}") from None
    meta = doc.get("dataset")
    if not isinstance(meta, dict):
        raise InputError(f"{meta_path}: no [dataset] table (not a dataset folder?)")
    version = meta.get("format_version")
    if isinstance(version, bool) or version not in READ_VERSIONS:
        raise InputError(f"{meta_path}: unknown format_version {version!r} "
                         f"(this memslam reads {', '.join(map(str, READ_VERSIONS))})")
    return meta_path, doc, dict(meta)


def _checksums(doc: dict, meta: dict, meta_path: Path, root: Path) -> dict[str, str] | None:
    if meta["format_version"] < 2:
        warnings.warn(MemslamWarning(
            f"{root}: a dataset of format version {meta['format_version']} has no checksums: its counts are "
            "checked, its file contents cannot be (`slam simulate` with the same seed writes it again with them)"),
            stacklevel=3)
        return None
    files = doc.get("files")
    if not isinstance(files, dict) or not files:
        raise InputError(f"{meta_path}: no [files] table of checksums (format version 2 has one)")
    for name, digest in files.items():
        if not (isinstance(digest, str) and re.fullmatch(r"[0-9a-f]{64}", digest)):
            raise InputError(f"{meta_path}: [files] {name!r}: expected a SHA-256 as 64 hex digits, got {digest!r}")
    return dict(files)


def load_dataset(folder: str | os.PathLike, progress: bool = False, max_memory_gb: float | None = None) -> Dataset:
    """Read a dataset folder written by :func:`save_dataset`; a file that does not match
    what ``dataset.toml`` declares (counts, checksums) is refused by name.

    The memory the frames need (from the declared counts and frame size) is checked before
    any frame is read, against the machine and ``max_memory_gb``.
    """
    root = Path(folder)
    if not root.is_dir():
        raise InputError(f"{root}: not a dataset folder ({'not a folder' if root.exists() else 'no such folder'})")
    meta_path, doc, meta = _read_meta(root)
    files = _Files(root, meta_path, _checksums(doc, meta, meta_path, root))
    n_frames = _declared_count(meta, "frames", meta_path, minimum=1)
    counts = {key: _declared_count(meta, key, meta_path)
              for key in ("imu_samples", "gps_samples", "ground_truth_samples") if key in meta or files.checksums}
    if "altimeter_samples" in meta:
        counts["altimeter_samples"] = _declared_count(meta, "altimeter_samples", meta_path)
    size = meta.get("frame_size_px")
    if not (isinstance(size, list) and len(size) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and 2 <= v <= 8192 for v in size)):
        raise InputError(f"{meta_path}: [dataset] frame_size_px must be [width, height] in pixels (2..8192), "
                         f"got {size!r}")
    down = meta.get("down_camera", False)
    if not isinstance(down, bool):
        raise InputError(f"{meta_path}: [dataset] down_camera must be true or false, got {down!r}")
    # the frames as arrays and as decoded images, before any is read
    check_memory(n_frames * size[0] * size[1] * (2 if down else 1) * 2, f"the dataset {root}", max_memory_gb)

    header = list(_FRAMES_HEADER) + (["down_image"] if down else [])
    fr_path, fr_lines = files.lines("frames.csv")
    fr, names = _read_csv(fr_path, header, min_rows=1, lines=fr_lines)
    _check_count(fr_path, fr.shape[0], n_frames, "frames")
    for k, row in enumerate(names):   # every frame's file inside the folder, before any is read
        for name in row:
            files.path(name, f"{fr_path}:{k + 2}")
    files.verify_file("frames.csv")
    _check_frames_table(fr_path, fr)
    shape = (size[1], size[0])
    frames, downs = [], []
    for k in progress_bar(range(fr.shape[0]), fr.shape[0], "read frames", progress):
        where = f"{fr_path}:{k + 2}"
        frames.append(_read_frame(files, names[k][0], where, shape))
        if down:
            downs.append(_read_frame(files, names[k][1], where, downs[0].shape if downs else None))
    streams = {}
    for name, header_, key in (("imu.csv", _IMU_HEADER, "imu_samples"), ("gps.csv", _GPS_HEADER, "gps_samples")):
        path, lines = files.lines(name)
        streams[name], _ = _read_csv(path, header_, lines=lines)
        if key in counts:
            _check_count(path, streams[name].shape[0], counts[key], key)
        files.verify_file(name)
    imu, gps = streams["imu.csv"], streams["gps.csv"]
    altimeter = None
    if "altimeter_samples" in counts:
        path, lines = files.lines("altimeter.csv")
        alt, _ = _read_csv(path, _ALT_HEADER, nan_ok=("height_m",), lines=lines)
        _check_count(path, alt.shape[0], counts["altimeter_samples"], "altimeter_samples")
        files.verify_file("altimeter.csv")
        altimeter = AltimeterSamples(alt[:, 0], alt[:, 1])
    gt_path = files.path("groundtruth.tum", str(meta_path))
    tum = read_tum(gt_path, time_unit="s")
    if "ground_truth_samples" in counts:
        _check_count(gt_path, tum.t_s.size, counts["ground_truth_samples"], "ground_truth_samples")
    files.verify_file("groundtruth.tum")
    gt = GroundTruth(tum.t_s, tum.position_xyz_m, yaw_from_quat_xyzw(tum.quat_xyzw))
    if "config" in doc:
        meta["config"] = doc["config"]
    return Dataset(
        name=str(meta.get("name", root.name)),
        frames=np.stack(frames),
        odometry=Odometry(fr[:, 1], fr[:, 2:5], fr[:, 5]),
        imu=ImuSamples(imu[:, 0], imu[:, 1:4], imu[:, 4:7]),
        gps=GpsSamples(gps[:, 0], gps[:, 1:4], gps[:, 4:7]),
        ground_truth=gt,
        down_frames=np.stack(downs) if downs else None,
        metadata=meta,
        altimeter=altimeter,
    )


def _check_frames_table(path: Path, fr: np.ndarray) -> None:
    """frames.csv: indices 0, 1, 2, ... and body velocities a drone can fly."""
    bad = np.flatnonzero(fr[:, 0] != np.arange(fr.shape[0]))
    if bad.size:
        raise InputError(f"{path}:{bad[0] + 2}: frame index {fr[bad[0], 0]:g}, expected {bad[0]}")
    speed = np.linalg.norm(fr[:, 2:5], axis=1)
    fast = np.flatnonzero(speed > MAX_SPEED_M_S)
    if fast.size:
        raise InputError(f"{path}:{fast[0] + 2}: body velocity of {speed[fast[0]]:.3g} m/s, faster than a "
                         f"quadrotor flies ({MAX_SPEED_M_S:g} m/s)")
