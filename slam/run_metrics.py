"""What a Rat-SLAM run measured: :class:`RunResult`, and the metrics of metrics.json.

eq. (32)'s RMSE (:func:`rmse_m`), the closures against the ground truth
(:func:`closure_check`), the map's growth (:func:`experiences_at_minute`), the memristors'
drift and the packets' rate (:class:`DriftLog`, :func:`network_drift`,
:func:`packet_rate_minutes`; docs/design.md#memristor-drift), the RTL counters
(:func:`rtl_counter_readings`), the energy ledger's counts (:func:`run_counters`) and the
metrics that see the pose cells (:mod:`slam.pose_cell_metrics`: closure precision and recall,
the packet's tracking error and hover drift; docs/design.md#pose-cell-metrics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from hwsim import RunCounters, network_counters

from .experience_map import ExperienceMap
from .pose_cell_metrics import REVISIT_DISTANCE_M, pose_cell_metrics
from .pose_cells import PoseCellNetwork
from .spike_metrics import spike_accounting

__all__ = ["RunResult", "WORK_COUNTS", "DRIFT_QUANTILES", "FALSE_CLOSURE_M", "NETWORKS", "rmse_m", "DriftLog",
           "network_drift", "packet_rate_minutes", "experiences_at_minute", "closure_check", "rtl_counter_readings",
           "run_counters", "run_metrics"]

#: what one frame's map and view match worked on: experiences whose distance to the estimate
#: was measured (the match's search), experiences within the gate scored by eq. (28), and
#: templates compared by eq. (13) (docs/design.md#cost-of-a-frame)
WORK_COUNTS = ("experiences_examined", "experiences_scored", "templates_scored")
#: quantiles of M reported per network and frame (docs/design.md#memristor-drift)
DRIFT_QUANTILES = (0.0, 0.01, 0.05, 0.5)
#: a closure more than this from where its experience was made is false (m): the true revisit's bound
FALSE_CLOSURE_M = REVISIT_DISTANCE_M
#: the two pose-cell networks, by their table names
NETWORKS = ("pose_cells_xyz", "pose_cells_yaw")


@dataclass
class RunResult:
    """A run's estimate, odometry and ground truth per frame, its map, counters and metrics."""

    t_s: NDArray[np.float64]
    estimate_xyz_m: NDArray[np.float64]
    estimate_yaw_rad: NDArray[np.float64]
    odometry_xyz_m: NDArray[np.float64]
    odometry_yaw_rad: NDArray[np.float64]
    groundtruth_xyz_m: NDArray[np.float64]
    groundtruth_yaw_rad: NDArray[np.float64]
    experience_map: ExperienceMap
    counters: RunCounters
    metrics: dict[str, Any]
    timing_s: dict[str, float]
    drift: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    #: per frame: the work of the map's search and of the view match (:data:`WORK_COUNTS`)
    #: and the wall time of the frame in the loop (``frame_wall_s``; a stream's includes
    #: rendering the frame and its odometry)
    work: dict[str, NDArray] = field(default_factory=dict)


def rmse_m(gt_xyz_m: NDArray, est_xyz_m: NDArray) -> float:
    """eq. (32): sqrt(mean |GT_i - EP_i|^2) over the estimates, no alignment."""
    d = np.asarray(gt_xyz_m, dtype=np.float64) - np.asarray(est_xyz_m, dtype=np.float64)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


class DriftLog:
    """Per frame and network: M quantiles (:data:`DRIFT_QUANTILES`), and the frame's spikes
    per neuron step (a packet that fades or splits shows in the rate); ``series`` holds them
    as lists by name, with the frames' times ``t_s``."""

    def __init__(self) -> None:
        self.series: dict[str, list] = {"t_s": [], **{name: [] for name in NETWORKS},
                                        **{f"{name}_spikes_per_step": [] for name in NETWORKS}}
        self._last: dict[str, tuple[int, int]] = {}

    def record(self, t_s: float, networks: Mapping[str, PoseCellNetwork]) -> None:
        """The networks at the end of the frame at ``t_s``."""
        self.series["t_s"].append(t_s)
        for name, net in networks.items():
            self.series[name].append(np.quantile(net.pop.m_ohm, DRIFT_QUANTILES))
            spikes, steps = net.spike_total, net.steps
            last_spikes, last_steps = self._last.get(name, (spikes, steps))
            rate = (spikes - last_spikes) / (steps - last_steps) if steps > last_steps else math.nan
            self.series[f"{name}_spikes_per_step"].append(rate)
            self._last[name] = (spikes, steps)


def network_drift(net: PoseCellNetwork) -> dict[str, Any]:
    """The memristors of a network at the end of a run: M quantiles, and the cells that can no
    longer fire at the largest drive the network delivers (V_th / M above it)."""
    m = net.pop.m_ohm.ravel()
    p = net.params
    peak = p.exc_current_a * 2.0 * p.target_spikes / 10.0 + p.view_current_a  # generous upper bound
    dead = int(np.count_nonzero(net.neuron.v_th_v / m > peak))
    q = np.quantile(m, DRIFT_QUANTILES)
    return {"m_min_ohm": float(q[0]), "m_p1_ohm": float(q[1]), "m_p5_ohm": float(q[2]), "m_median_ohm": float(q[3]),
            "cells_below_1kohm": int(np.count_nonzero(m < 1e3)), "cells_that_cannot_fire": dead}


def packet_rate_minutes(drift: dict[str, list]) -> dict[str, Any]:
    """Each network's spikes per neuron step, mean over the first and the last minute of
    the flight, and their ratio (a packet that fades with the memristors' drift, or
    splits, changes its rate; docs/design.md#memristor-drift). None for a flight under 2 min."""
    t = np.asarray(drift["t_s"], dtype=np.float64)
    out: dict[str, Any] = {}
    for name in NETWORKS:
        r = np.asarray(drift[f"{name}_spikes_per_step"], dtype=np.float64)
        if t.size == 0 or t[-1] - t[0] < 120.0:
            out[name] = None
            continue
        first = float(np.nanmean(r[t <= t[0] + 60.0]))
        last = float(np.nanmean(r[t >= t[-1] - 60.0]))
        out[name] = {"first_minute": first, "last_minute": last, "last_over_first": last / first if first else None}
    return out


def experiences_at_minute(experience_frame: dict[int, int], t_s: NDArray) -> list[int]:
    """The map's size at each whole minute of the flight (60 s, 120 s, ... after its first
    frame): how the map grows with the flight time (docs/design.md#look-alike-views)."""
    t_s = np.asarray(t_s, dtype=np.float64)
    if t_s.size == 0:
        return []
    made = np.sort(t_s[np.fromiter(experience_frame.values(), dtype=np.int64)] - t_s[0])
    minutes = np.arange(1, int((t_s[-1] - t_s[0]) // 60.0) + 1) * 60.0
    return [int(v) for v in np.searchsorted(made, minutes, side="right")]


def closure_check(closures: list[tuple[int, int]], experience_frame: dict[int, int],
                  groundtruth_xyz_m: NDArray[np.float64]) -> dict[str, Any]:
    """How far each closure really was from the place its experience was made (ground truth
    at the closing frame against ground truth at the experience's first frame)."""
    d = np.array([np.linalg.norm(groundtruth_xyz_m[k] - groundtruth_xyz_m[experience_frame[j]])
                  for k, j in closures])
    return {"closure_true_distance_max_m": float(d.max()) if d.size else 0.0,
            "false_closures": int(np.count_nonzero(d > FALSE_CLOSURE_M))}


def rtl_counter_readings(net: PoseCellNetwork) -> dict[str, Any]:
    """A network's RTL event_counter registers (router = "rtl"), read tile by tile through
    the register map ({tile, kind}, hwsim.rtl.EventCounterModel.read) and summed, with the
    router's saturated steps and whether a counter reached its top."""
    model = net.rtl_counters
    reg = np.array([[model.read(tile, kind) for kind in range(3)] for tile in range(model.n_tiles)], dtype=np.int64)
    out = {kind: int(reg[:, k].sum()) for k, kind in enumerate(model.KINDS)}
    out.update(counter_bits=model.cnt_w, saturated=bool(np.any(reg >= model.max_count)),
               router_saturated_steps=int(net.router_saturated_steps))
    return out


def run_counters(networks: Mapping[str, PoseCellNetwork], duration_s: float,
                 rtl: Mapping[str, Any]) -> RunCounters:
    """The energy ledger's counts of the networks; with the RTL periphery (``rtl``, their
    :func:`rtl_counter_readings` by name) a network's row activations and output spikes are
    what its event_counter registers read."""
    out = {}
    for name, net in networks.items():
        counters = network_counters(net.crossbar, net.pop)
        if name in rtl:
            counters = replace(counters, row_activations=rtl[name]["row_activations"],
                               output_spikes=rtl[name]["spikes"])
        out[name] = counters
    return RunCounters(duration_s=duration_s, networks=out)


def run_metrics(name: str, slam, config, t_s: NDArray, gt_xyz_m: NDArray, est_xyz_m: NDArray,
                odo_xyz_m: NDArray, wall_s: float,
                gt_yaw_rad: NDArray) -> tuple[dict[str, Any], RunCounters, dict[str, NDArray]]:
    """metrics.json's metrics, the counters and the per-frame work of a finished loop
    (``slam``, a :class:`slam.loop.RatSlam`) over the flight ``name`` of frames at ``t_s``
    with the true pose ``gt_xyz_m``, ``gt_yaw_rad``."""
    n = len(t_s)
    flight = float(t_s[-1] - t_s[0]) if n > 1 else 0.0
    nets = slam.networks
    pops = (slam.net_xyz.pop, slam.net_yaw.pop)
    rtl = {k: rtl_counter_readings(net) for k, net in nets.items() if net.rtl_counters is not None}
    counters = run_counters(nets, max(pops[0].steps * slam.dt_s, slam.dt_s), rtl)
    metrics = {
        "trajectory": name,
        "rmse_m": rmse_m(gt_xyz_m, est_xyz_m),
        "odometry_rmse_m": rmse_m(gt_xyz_m, odo_xyz_m),
        "odometry_source": config.odometry.source,
        "loop_closures": int(slam.em.loop_closures),
        "experiences": int(slam.em.n_experiences),
        "view_templates": int(slam.local_view.n_templates),
        "view_camera": "down" if slam.local_view.heading_invariant else "front",
        "views_injected": int(slam.views_injected),
        "views_learnt_here": int(slam.views_learnt_here),
        "heading_corrections": int(slam.heading_corrections),
        "frames": int(n),
        "flight_time_s": flight,
        "wall_time_s": wall_s,
        "real_time_factor": flight / wall_s if wall_s > 0 else math.inf,
        "neuron_steps": int(pops[0].steps),  # per network, including the 200 settling steps
        "spikes": int(slam.net_xyz.spike_total + slam.net_yaw.spike_total),
        "spike_accounting": spike_accounting(counters),   # spikes, the crossbars' row reads, the fraction unseen
        "silent_steps": {k: int(net.silent_steps) for k, net in nets.items()},
        "split_frames": dict(slam.split_frames),
        "neuron_reset": config.neuron.reset,
        "router": {"pose_cells_xyz": config.pose_cells_xyz.router, "pose_cells_yaw": config.pose_cells_yaw.router},
        "memristor_drift": {k: network_drift(net) for k, net in nets.items()},
    }
    work = {k: np.asarray(v, dtype=np.int64) for k, v in slam.work.items()}
    metrics["per_frame_work"] = {k: {"mean": float(v.mean()) if v.size else 0.0, "max": int(v.max(initial=0))}
                                 for k, v in work.items()}
    if rtl:
        metrics["rtl_event_counters"] = rtl
    bias = slam.heading.metrics()
    if bias is not None:
        metrics["gyro_bias"] = bias
    metrics.update(closure_check(slam.closures, slam.experience_frame, gt_xyz_m))
    metrics["experiences_at_minute"] = experiences_at_minute(slam.experience_frame, t_s)
    metrics["packet_rate_minutes"] = packet_rate_minutes(slam.drift)
    shape = (*config.pose_cells_xyz.shape, slam.n_theta)
    metrics.update(pose_cell_metrics(t_s, gt_xyz_m, gt_yaw_rad, np.asarray(slam.decoded_cells), slam.launch_cells,
                                     shape, config.ratslam.cell_size_m, slam.closures, slam.experience_frame,
                                     config.experience_map.min_loop_length_m, slam.local_view.heading_invariant))
    return metrics, counters, work
