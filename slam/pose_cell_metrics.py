"""Metrics that see the pose cells: closures against the ground truth, the packet's tracking
error and its drift in a hover (docs/design.md#pose-cell-metrics).

- A **true revisit** (:func:`true_revisits`): the frame's true position within
  :data:`REVISIT_DISTANCE_M` of the true position of an earlier frame at least
  ``min_loop_length_m`` of true path back (the loop's own guard), and, for the front camera,
  its true heading within :data:`REVISIT_FRONT_HEADING_DEG` of that frame's.
- **Precision** (:func:`closure_scores`): true closures / closures; a closure is true when its
  frame's true pose is within those bounds of the true pose of the frame that made the
  experience it closed onto. **Recall**: recalled frames / frames at a true revisit; a frame is
  recalled when the last closure at or before it is true and the map has made no experience
  since (it still follows the old experiences that closure joined).
- **Tracking error** (:func:`torus_offset_cells` of P and the true pose): the decoded P against the true pose in
  cells (the launch cells plus the true displacement over ``cell_size_m``, the true turn over
  the heading cell), wrapped on the torus. The packets integrate the odometry (turned by the
  heading network's heading) and are pulled by familiar views, never moved by closures: the
  error is the packets' own, not the estimate's, and a closure needs the packet back on the
  cells of the first visit (its change between the visits), not on the truth.
- **Hover drift** (:func:`hover_drift`): where the true ground speed stays under
  :data:`HOVER_MAX_SPEED_M_S` for :data:`HOVER_MIN_S` or longer, the change of the tracking
  error over the stretch, in cells per minute.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from .geometry import wrap_angle_rad

__all__ = ["REVISIT_DISTANCE_M", "REVISIT_FRONT_HEADING_DEG", "HOVER_MAX_SPEED_M_S", "HOVER_MIN_S",
           "torus_offset_cells", "true_revisits", "closure_scores", "true_pose_cells",
           "hover_stretches", "hover_drift", "pose_cell_metrics"]

#: a true revisit, and a true closure, is within this of the earlier true position (m), half the
#: 4 m ground period; a closure beyond it is false (slam.run_metrics.FALSE_CLOSURE_M)
REVISIT_DISTANCE_M = 2.0
#: and, with the front camera (hfov 90 deg), within this of the earlier true heading (degrees): a
#: 30 deg turn keeps two thirds of the view; the down camera's views and the map's match are
#: heading-free (ring patches turned by the estimate's heading), so there heading is not bounded
REVISIT_FRONT_HEADING_DEG = 30.0
#: a hover: true ground speed (x, y) under this (m/s) ...
HOVER_MAX_SPEED_M_S = 0.1
#: ... for at least this long (s); longer than the 4-6 s stops of the flights' corners
HOVER_MIN_S = 10.0


def torus_offset_cells(a: NDArray, b: NDArray, n: Sequence[float]) -> NDArray[np.float64]:
    """a - b on a torus of ``n`` cells per axis, the shorter way: each axis in [-n/2, n/2)."""
    n = np.asarray(n, dtype=np.float64)
    return (np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64) + n / 2.0) % n - n / 2.0


#: frames compared at once by :func:`true_revisits` (a block x the frames before it in memory)
_BLOCK = 128


def _path_m(xyz: NDArray) -> NDArray[np.float64]:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])


def true_revisits(gt_xyz_m: NDArray, gt_yaw_rad: NDArray, min_loop_length_m: float,
                  distance_m: float = REVISIT_DISTANCE_M, heading_rad: float = math.inf) -> NDArray[np.bool_]:
    """Per frame: whether it is at a true revisit (module doc): within ``distance_m`` and
    ``heading_rad`` (inf: any heading) of a frame at least ``min_loop_length_m`` of true path back."""
    xyz = np.asarray(gt_xyz_m, dtype=np.float64)
    yaw = np.asarray(gt_yaw_rad, dtype=np.float64)
    s = _path_m(xyz)
    back = np.searchsorted(s, s - float(min_loop_length_m), side="right")   # frames [0, back) are far enough back
    out = np.zeros(len(xyz), dtype=bool)
    for k0 in range(0, len(xyz), _BLOCK):   # a block of frames against the frames before them
        ks = np.arange(k0, min(k0 + _BLOCK, len(xyz)))
        m = int(back[ks].max())
        if m == 0:
            continue
        d2 = np.zeros((ks.size, m))
        for axis in range(3):
            d2 += (xyz[None, :m, axis] - xyz[ks, None, axis]) ** 2
        near = (d2 <= distance_m * distance_m) & (np.arange(m)[None, :] < back[ks, None])
        if math.isfinite(heading_rad):
            near &= np.abs(wrap_angle_rad(yaw[None, :m] - yaw[ks, None])) <= heading_rad
        out[ks] = near.any(axis=1)
    return out


def _true_closure(k: int, i: int, xyz: NDArray, yaw: NDArray, distance_m: float, heading_rad: float) -> bool:
    near = float(np.linalg.norm(xyz[k] - xyz[i])) <= distance_m
    return near and (not math.isfinite(heading_rad) or abs(float(wrap_angle_rad(yaw[k] - yaw[i]))) <= heading_rad)


def closure_scores(closures: Sequence[tuple[int, int]], experience_frame: Mapping[int, int], revisit: NDArray,
                   gt_xyz_m: NDArray, gt_yaw_rad: NDArray, distance_m: float = REVISIT_DISTANCE_M,
                   heading_rad: float = math.inf) -> dict[str, Any]:
    """Closure precision and recall (module doc) of the closures (frame, experience closed
    onto) against the frames at a true revisit (``revisit``, :func:`true_revisits`); None
    where there is no closure (precision) or no true revisit (recall)."""
    xyz = np.asarray(gt_xyz_m, dtype=np.float64)
    yaw = np.asarray(gt_yaw_rad, dtype=np.float64)
    n = len(revisit)
    true = [_true_closure(k, experience_frame[j], xyz, yaw, distance_m, heading_rad) for k, j in closures]
    frames = np.arange(n)
    # per frame: the last closure at or before it, whether it was true, and the last frame
    # that made an experience (-1: none)
    at_closure = np.zeros(n, dtype=bool)
    closure_true = np.zeros(n, dtype=bool)
    for (k, _), ok in zip(closures, true):
        at_closure[k], closure_true[k] = True, ok
    last_closure = np.maximum.accumulate(np.where(at_closure, frames, -1))
    made = np.zeros(n, dtype=bool)
    made[[f for f in experience_frame.values() if f < n]] = True
    last_made = np.maximum.accumulate(np.where(made, frames, -1))
    recalled = ((last_closure >= 0) & closure_true[np.maximum(last_closure, 0)] & (last_made < last_closure)
                & np.asarray(revisit, dtype=bool))
    n_revisit = int(np.count_nonzero(revisit))
    return {"closure_precision": sum(true) / len(true) if true else None,
            "closure_recall": int(np.count_nonzero(recalled)) / n_revisit if n_revisit else None,
            "true_closures": int(sum(true)), "revisit_frames": n_revisit, "recalled_frames": int(np.count_nonzero(recalled))}


def true_pose_cells(gt_xyz_m: NDArray, gt_yaw_rad: NDArray, launch_cells: Sequence[float], cell_size_m: float,
                    n_theta: int) -> NDArray[np.float64]:
    """The true pose in cells per frame, (n, 4) (x', y', z', theta'), unwrapped: the launch
    cells plus the true displacement since the first frame over ``cell_size_m`` and the true
    turn over the heading cell (2 pi / ``n_theta``), as the packets path-integrate (eq. 23)."""
    xyz = np.asarray(gt_xyz_m, dtype=np.float64)
    yaw = np.unwrap(np.asarray(gt_yaw_rad, dtype=np.float64))
    cells = np.empty((len(xyz), 4))
    if not len(xyz):
        return cells
    cells[:, :3] = (xyz - xyz[0]) / cell_size_m
    cells[:, 3] = (yaw - yaw[0]) * n_theta / (2.0 * math.pi)
    return cells + np.asarray(launch_cells, dtype=np.float64)[None, :]


def hover_stretches(t_s: NDArray, gt_xyz_m: NDArray, max_speed_m_s: float = HOVER_MAX_SPEED_M_S,
                    min_s: float = HOVER_MIN_S) -> list[tuple[int, int]]:
    """The hovers of a flight as (first frame, last frame): the longest runs of frame
    intervals whose true ground speed (x, y) is under ``max_speed_m_s``, lasting ``min_s`` or more."""
    t = np.asarray(t_s, dtype=np.float64)
    xy = np.asarray(gt_xyz_m, dtype=np.float64)[:, :2]
    if t.size < 2:
        return []
    dt = np.diff(t)
    slow = np.linalg.norm(np.diff(xy, axis=0), axis=1) < max_speed_m_s * dt
    edges = np.flatnonzero(np.diff(np.concatenate([[0], slow.astype(np.int8), [0]])))
    runs = [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]   # intervals [a, b): frames a .. b
    return [(a, b) for a, b in runs if t[b] - t[a] >= min_s]


def hover_drift(t_s: NDArray, error_cells: NDArray, stretches: Sequence[tuple[int, int]],
                shape: Sequence[float]) -> dict[str, Any] | None:
    """The packet's drift in the hovers: the tracking error's change from the first to the
    last frame of each stretch (wrapped), summed over the stretches and divided by their
    minutes; (x', y', z') as a distance, theta' apart. None without a hover."""
    if not stretches:
        return None
    t = np.asarray(t_s, dtype=np.float64)
    e = np.asarray(error_cells, dtype=np.float64)
    moved = np.array([torus_offset_cells(e[b], e[a], shape) for a, b in stretches])
    minutes = float(sum(t[b] - t[a] for a, b in stretches)) / 60.0
    return {"hover_s": minutes * 60.0, "stretches": len(stretches),
            "xyz_cells_per_min": float(np.linalg.norm(moved[:, :3], axis=1).sum()) / minutes,
            "theta_cells_per_min": float(np.abs(moved[:, 3]).sum()) / minutes}


def _quantiles(x: NDArray) -> dict[str, float | None]:
    if not x.size:
        return {"median": None, "p95": None}
    return {"median": float(np.median(x)), "p95": float(np.quantile(x, 0.95))}


def pose_cell_metrics(t_s: NDArray, gt_xyz_m: NDArray, gt_yaw_rad: NDArray, decoded_cells: NDArray,
                      launch_cells: Sequence[float], shape: Sequence[float], cell_size_m: float,
                      closures: Sequence[tuple[int, int]], experience_frame: Mapping[int, int],
                      min_loop_length_m: float, down_camera: bool) -> dict[str, Any]:
    """metrics.json's pose-cell metrics of a run (module doc): its scalars (which reach the
    sweep tables) and ``pose_cell_metrics`` with the bounds they were measured with."""
    heading = math.inf if down_camera else math.radians(REVISIT_FRONT_HEADING_DEG)
    revisit = true_revisits(gt_xyz_m, gt_yaw_rad, min_loop_length_m, REVISIT_DISTANCE_M, heading)
    scores = closure_scores(closures, experience_frame, revisit, gt_xyz_m, gt_yaw_rad, REVISIT_DISTANCE_M, heading)
    decoded = np.asarray(decoded_cells, dtype=np.float64).reshape(-1, 4)
    m = len(decoded)   # the frames the loop mapped: all of them (a silent network ends the run before its metrics)
    t, xyz, yaw = np.asarray(t_s)[:m], np.asarray(gt_xyz_m)[:m], np.asarray(gt_yaw_rad)[:m]
    err = torus_offset_cells(decoded, true_pose_cells(xyz, yaw, launch_cells, cell_size_m, int(shape[3])), shape)
    xyz_err, theta_err = _quantiles(np.linalg.norm(err[:, :3], axis=1)), _quantiles(np.abs(err[:, 3]))
    drift = hover_drift(t, err, hover_stretches(t, xyz), shape)
    out: dict[str, Any] = {"closure_precision": scores["closure_precision"],
                           "closure_recall": scores["closure_recall"],
                           "packet_error_median_cells": xyz_err["median"], "packet_error_p95_cells": xyz_err["p95"],
                           "packet_heading_error_median_cells": theta_err["median"],
                           "packet_heading_error_p95_cells": theta_err["p95"],
                           "hover_drift_cells_per_min": None if drift is None else drift["xyz_cells_per_min"],
                           "hover_heading_drift_cells_per_min": None if drift is None else drift["theta_cells_per_min"]}
    out["pose_cell_metrics"] = {
        "revisit_distance_m": REVISIT_DISTANCE_M, "revisit_heading_deg": None if down_camera else REVISIT_FRONT_HEADING_DEG,
        "min_loop_length_m": float(min_loop_length_m), "true_closures": scores["true_closures"],
        "revisit_frames": scores["revisit_frames"], "recalled_frames": scores["recalled_frames"],
        "hover_max_speed_m_s": HOVER_MAX_SPEED_M_S, "hover_min_s": HOVER_MIN_S, "hover": drift}
    return out
