"""The 4-DoF Rat-SLAM loop on memristive hardware: one camera frame at a time.

Per camera frame k (docs/design.md#frame-data-flow), :meth:`RatSlam.process_frame` reads as its
stages:

1. ``integrate``: the odometry of the interval since frame k-1 (:mod:`slam.odometry`)
   moves the experience map's estimate;
2. ``path_integrate``: the two PC-MLIF networks run the interval's neuron steps: the
   heading network (x', y', theta') on the planar velocity rotated by its own decoded
   heading and on the yaw rate, then the (x', y', z') network on the planar velocity
   rotated by the heading network's heading (eq. 23); a familiar view of frame k-1
   injects into both (eq. 26; the heading network at the learnt heading plus the view's
   bearing shift). The pose each network decodes from its spikes is its P (a network
   that falls silent ends the run);
3. ``see``: the local view of frame k (eq. 13), from the downward camera: ring patches
   turned by the estimated heading and sampled at the estimated height;
4. ``map``: the experience map scores (P, V) against its experiences (eq. 28), creates,
   moves or closes a loop (eqs. 29-31); a familiar down view also corrects the
   estimate's heading by its bearing shift (:mod:`slam.heading`);
5. ``learn``: a new view is linked to the packets of both networks (eq. 26;
   :mod:`slam.view_links`).

The estimate starts at the launch pose of the ground truth (known by definition), so the
RMSE of eq. (32) needs no alignment.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hwsim import NeuronMismatch

from .errors import InputError
from .experience_map import ExperienceMap
from .frame_source import FrameInput
from .heading import HeadingFromViews
from .local_view import LocalView, LocalViewParams, ViewResult
from .pose_cells import FrameActivity, PoseCellNetwork
from .run_config import RatSlamConfig
from .run_metrics import WORK_COUNTS, DriftLog
from .view_links import ViewLink, ViewLinks
from .world import CameraParams

__all__ = ["RatSlam", "NetworkSilent", "LEARN_MAX_CLIMB_M_S", "view_camera", "NETWORKS", "network_mismatch"]


class NetworkSilent(InputError):
    """A pose-cell network fell silent: the run has no pose to read."""


#: guard of learn_views_here: it learns only while the estimate's height changes slower than
#: this (m/s) frame to frame; the climbs of the flights run at 0.4-1.4 m/s, and the
#: altimeter's noise lets most level frames through (docs/design.md#views-of-this-place)
LEARN_MAX_CLIMB_M_S = 0.1


def view_camera(params: LocalViewParams, down_camera: CameraParams | None) -> CameraParams | None:
    """The down camera the local view uses (None: the front camera), from ``params.camera``.

    "auto" takes the down camera when the flight has one; "down" without one is an error.
    """
    if params.camera == "front":
        return None
    if params.camera == "down" and down_camera is None:
        raise InputError('local view: camera = "down", but the flight has no down-camera frames '
                         '(record them with [down_camera] enabled = true)')
    return down_camera


#: the loop's pose-cell networks, in the order their neuron mismatch seeds are derived
NETWORKS = ("pose_cells_xyz", "pose_cells_yaw")


def network_mismatch(mismatch: NeuronMismatch, network: str) -> NeuronMismatch:
    """The ``[neuron_mismatch]`` of one network: the same spreads, seed 2 seed + k with k
    the network's place in :data:`NETWORKS` (xyz 0, yaw 1), so that the two networks' cells
    are two different draws, and every table seed gives draws of its own."""
    return replace(mismatch, seed=len(NETWORKS) * mismatch.seed + NETWORKS.index(network))


class RatSlam:
    """The loop's state: local view, two pose-cell networks, the experience map, the views'
    links (:attr:`view_links`) and the heading from the views (:attr:`heading`).

    ``population`` optionally replaces the neuron populations (a factory with the interface
    of :class:`hwsim.MLIFPopulation`, e.g. FMU tiles). ``overlap`` runs the (x', y', z')
    network's steps on a worker thread while this one makes the frame's view (which needs
    only the odometry's estimate).
    """

    def __init__(self, config: RatSlamConfig | None = None, start_xyz_m=(0.0, 0.0, 0.0),
                 start_yaw_rad: float = 0.0, down_camera: CameraParams | None = None,
                 overlap: bool = False, population=None) -> None:
        self.config = cfg = config if config is not None else RatSlamConfig()
        self._worker = None
        if overlap:
            from concurrent.futures import ThreadPoolExecutor

            self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="memslam-pose-cells")
        self.local_view = LocalView(cfg.local_view, view_camera(cfg.local_view, down_camera))
        kw = dict(neuron=cfg.neuron, memristor=cfg.memristor, crossbar=cfg.crossbar, population=population)
        mis = cfg.neuron_mismatch
        mis_xyz, mis_yaw = ((network_mismatch(mis, name) for name in NETWORKS) if not mis.ideal else (None, None))
        self.net_xyz = PoseCellNetwork(cfg.pose_cells_xyz, mismatch=mis_xyz, **kw)
        self.net_yaw = PoseCellNetwork(cfg.pose_cells_yaw, mismatch=mis_yaw, **kw)
        self.dt_s = cfg.neuron.dt_s
        self.n_theta = cfg.pose_cells_yaw.shape[2]
        c_xyz = np.array(cfg.pose_cells_xyz.shape) / 2.0
        c_yaw = np.array(cfg.pose_cells_yaw.shape) / 2.0
        c_yaw[2] = 0.0
        # the packets start in the middle of the x'y'(z') grids, heading cell 0 = launch yaw
        self.net_xyz.inject_packet(c_xyz, 2.0)
        self.net_yaw.inject_packet(c_yaw, 2.0)
        #: P at launch (cells): where the packets were put, the true launch pose in cells
        self.launch_cells = np.concatenate([c_xyz, c_yaw[2:3]])
        #: per frame: the P the map matched (x', y', z', theta'; cells)
        self.decoded_cells: list[NDArray[np.float64]] = []
        self.start_yaw_rad = float(start_yaw_rad)
        grid = list(cfg.pose_cells_xyz.shape) + [self.n_theta]
        self.em = ExperienceMap(grid, cfg.experience_map, start_xyz_m=start_xyz_m, start_yaw_rad=start_yaw_rad,
                                heading_axis=3)
        self._last_view: ViewResult | None = None
        self.view_links = ViewLinks()
        self.heading = HeadingFromViews(cfg.ratslam, self.start_yaw_rad)
        self.split_frames = {"pose_cells_xyz": 0, "pose_cells_yaw": 0}
        self.views_injected = 0
        self.views_learnt_here = 0   # familiar views learnt as templates of this place (learn_views_here)
        #: the estimate's height at the last frame's view (m; None before the first)
        self.last_view_height_m: float | None = None
        self.t_s = 0.0
        self.frame_index = 0
        self.experience_frame = {0: 0}   # experience id -> the frame that made it
        self.closures: list[tuple[int, int]] = []   # (frame, experience closed onto)
        self.drift_log = DriftLog()
        self.work: dict[str, list[int]] = {name: [] for name in WORK_COUNTS}
        # settle the packets before the first frame (200 ms of neuron time, counted)
        for net in (self.net_xyz, self.net_yaw):
            net.start_frame()
            net.run_steps(200, (0.0, 0.0), 0.0, 0.0, heading_rad=np.zeros(200))
            net.end_frame()

    # --- read-only views of the state ----------------------------------------------------
    @property
    def last_view(self) -> ViewResult | None:
        """The last frame's view (None before the first): what injects in the next frame."""
        return self._last_view

    @property
    def networks(self) -> dict[str, PoseCellNetwork]:
        """The two pose-cell networks by their table names."""
        return {"pose_cells_xyz": self.net_xyz, "pose_cells_yaw": self.net_yaw}

    @property
    def heading_corrections(self) -> int:
        """Frames whose familiar view corrected the map's heading."""
        return self.heading.corrections

    @property
    def gyro_bias(self):
        """The gyroscope's bias filter (:class:`slam.gyro_bias.GyroBiasFilter`; None without
        ``gyro_bias_from_views``)."""
        return self.heading.gyro_bias

    @property
    def drift(self) -> dict[str, list]:
        """Per frame: M quantiles and spikes per step of each network (:class:`slam.run_metrics.DriftLog`)."""
        return self.drift_log.series

    # --- the stages of a frame ---------------------------------------------------------
    def process_frame(self, frame: FrameInput, timing: dict[str, float] | None = None):
        """One camera frame; returns ((x, y, z), yaw) of the estimate at this frame's time."""
        clock = _Clock(timing)
        if frame.dt_s > 0:
            frame = frame._replace(delta_yaw_rad=self.heading.yaw_change(frame.dt_s, frame.delta_yaw_rad))
            self.integrate(frame)
            clock.tick("odometry")
            pending = self.path_integrate(frame)
        else:
            pending = None
        clock.tick("pose_cells")
        view = self.see(frame)
        clock.tick("view_match")
        activity = self.finish(pending)
        clock.tick("pose_cells")
        self.map(view, activity)
        clock.tick("experience_map")
        self.learn(view)
        self._last_view = view
        self.work["experiences_examined"].append(self.em.last_examined)
        self.work["experiences_scored"].append(self.em.last_scored)
        self.work["templates_scored"].append(self.local_view.last_scored)
        self.t_s += frame.dt_s
        self.drift_log.record(self.t_s, self.networks)
        self.frame_index += 1
        return self.em.current_pose()

    def integrate(self, frame: FrameInput) -> None:
        """Stage 1: the odometry of the interval moves the estimate (eqs. 29-30)."""
        self.em.integrate(frame.delta_body_m, frame.delta_yaw_rad)

    def injections(self, view: ViewResult | None, mid_turn_rad: float = 0.0, rates=None) -> tuple[Any, Any]:
        """A familiar view (the last frame's), as injections into both networks (eq. 26);
        (None, None) where it does not inject.

        Of the templates the view matches (its look-alikes, ``ViewResult.matches``, within
        the threshold) and learnt within ``inject_max_height_m`` of the estimate's height
        now, the one whose link lies nearest the estimate in the map injects, if within
        ``inject_max_map_m`` of it: in a repetitive world the best match of eq. (13) is any
        place a ground period away, and the map says which (docs/design.md#view-calibration).
        Then the packet gates: within ``inject_max_cells`` of the link on (x', y') (none by
        default) and ``inject_max_z_cells`` on z'. Both networks take the cells linked to
        that template (:meth:`inject_links`)."""
        params = self.config.ratslam
        if view is None or view.is_new or not params.inject_familiar_views:
            return None, None
        pos, dist_m = self.view_links.nearby(view, self.em, self.local_view.n_templates - 1,
                                             params.inject_min_age_templates, params.inject_max_height_m,
                                             self.em.current_pose()[0])
        if not pos:
            return None, None
        best = int(np.argmin(dist_m))
        if not dist_m[best] <= params.inject_max_map_m:
            return None, None
        k = int(view.matches[pos[best]])
        n = np.array(self.config.pose_cells_xyz.shape, dtype=np.float64)
        d = np.abs(self.net_xyz.pose_cells() - self.view_links[k].pose_cells[:3]) % n
        d = np.minimum(d, n - d)
        # the packet gates: x', y' within inject_max_cells, z' within inject_max_z_cells
        if not (math.hypot(d[0], d[1]) <= params.inject_max_cells and d[2] <= params.inject_max_z_cells):
            return None, None
        offset = self.heading.plausible(float(view.match_offsets_rad[pos[best]])) or 0.0
        self.views_injected += 1
        return self.inject_links(k, float(view.activity[view.template_id]), offset, mid_turn_rad, rates)

    def inject_links(self, key, activity: float, offset_rad: float, mid_turn_rad: float = 0.0,
                     rates=None) -> tuple[Any, Any]:
        """The injections of the links learnt for template ``key``: the (x', y', z')
        network's as learnt; the heading network's moved on theta' by the drone's turn since
        the links were learnt, the learnt heading plus the bearing shift (down views; a front
        view faces the way it was learnt). A down patch is cut at the estimate's heading, so
        its offset is the estimate's error now minus its error then, and the estimate's turn
        since then minus the offset is the true turn (docs/design.md#look-alike-views).
        ``mid_turn_rad`` is the estimate's turn over half of the frame the injection runs in,
        to put the pattern where the packet is mid-frame."""
        if self.config.ratslam.inject_registered:
            return self._registered_links(key, activity, offset_rad, mid_turn_rad, rates)
        inj_xyz = self.net_xyz.injection(key, activity)
        shift = int(round(self._turn_cells(key, offset_rad, mid_turn_rad)))
        return inj_xyz, self.net_yaw.injection(key, activity, (0, 0, shift))

    def _turn_cells(self, key, offset_rad: float, back_rad: float) -> float:
        """The drone's turn since template ``key``'s links were learnt, in theta' cells in
        [-n/2, n/2): the estimate's heading ``back_rad`` before now minus the heading then
        minus the view's offset (down views; a front view faces the way it was learnt: 0)."""
        if not self.local_view.heading_invariant:
            return 0.0
        turn = float(self.em.current_pose()[1]) - back_rad - self.view_links[key].yaw_rad - offset_rad
        return ((turn * self.n_theta / (2.0 * math.pi) + self.n_theta / 2) % self.n_theta) - self.n_theta / 2

    def _registered_links(self, key, activity: float, offset_rad: float, mid_turn_rad: float,
                          rates) -> tuple[Any, Any]:
        """:meth:`inject_links` with ``inject_registered``: each network's pattern at
        :meth:`~slam.pose_cells.PoseCellNetwork.registered_shift` for the frame's ``rates``
        (:meth:`_predicted_rates`; None outside a frame: no steps), the heading network's
        plus the estimate's turn since the links were learnt, taken at the frame's start
        (the estimate is already at its end: twice ``mid_turn_rad`` back) in fractions of a cell."""
        rates = rates if rates is not None else (np.zeros((0, 3)), np.zeros((0, 3)))
        inj_xyz = self.net_xyz.injection(key, activity, self.net_xyz.registered_shift(key, rates[0]))
        turn_cells = self._turn_cells(key, offset_rad, 2.0 * mid_turn_rad)
        shift = self.net_yaw.registered_shift(key, rates[1], (0.0, 0.0, turn_cells))
        return inj_xyz, self.net_yaw.injection(key, activity, shift)

    def _predicted_rates(self, n_steps: int, v_xy, k_cells: float, z_rate: float, theta_rate: float):
        """The router rates (cells per step) of the frame's steps, (x', y', z') network's and
        heading network's, (n, 3) each: the planar velocity turned by the heading the
        heading network decodes now, advancing at the yaw rate (what the steps will use,
        to the heading network's error within the frame)."""
        h0 = self.net_yaw.heading_rad(self.start_yaw_rad)
        h = h0 + theta_rate * (2.0 * math.pi / self.n_theta) * np.arange(n_steps)
        c, s = np.cos(h), np.sin(h)
        vx, vy = (c * v_xy[0] - s * v_xy[1]) * k_cells, (s * v_xy[0] + c * v_xy[1]) * k_cells
        return (np.stack([vx, vy, np.full(n_steps, z_rate)], axis=1),
                np.stack([vx, vy, np.full(n_steps, theta_rate)], axis=1))

    def path_integrate(self, frame: FrameInput):
        """Stage 2: the interval's neuron steps of both networks (eq. 23: the rates)."""
        n_steps = max(int(round(frame.dt_s / self.dt_s)), 0)
        dt = n_steps * self.dt_s
        v = np.asarray(frame.delta_body_m, dtype=np.float64) / dt
        yaw_rate = frame.delta_yaw_rad / dt
        k_cells = self.dt_s / self.config.ratslam.cell_size_m          # eq. (23): k = dt / cell size
        k_theta = self.dt_s * self.n_theta / (2.0 * math.pi)
        rates = (self._predicted_rates(n_steps, v[:2], k_cells, v[2] * k_cells, yaw_rate * k_theta)
                 if self.config.ratslam.inject_registered else None)
        inj_xyz, inj_yaw = self.injections(self._last_view, 0.5 * frame.delta_yaw_rad, rates)
        self.net_yaw.start_frame()
        headings = self.net_yaw.run_steps(n_steps, v[:2], k_cells, yaw_rate * k_theta,
                                          heading_offset_rad=self.start_yaw_rad, injection=inj_yaw)
        act_yaw = self.net_yaw.end_frame()
        args = (n_steps, v[:2], k_cells, v[2] * k_cells, headings, inj_xyz)
        if self._worker is not None:
            return act_yaw, self._worker.submit(self._xyz_steps, *args)
        return act_yaw, self._xyz_steps(*args)

    def _xyz_steps(self, n_steps, v_xy, k_cells, axis2_rate, headings, injection) -> FrameActivity:
        self.net_xyz.start_frame()
        self.net_xyz.run_steps(n_steps, v_xy, k_cells, axis2_rate, heading_rad=headings, injection=injection)
        return self.net_xyz.end_frame()

    def finish(self, pending) -> tuple[FrameActivity, FrameActivity] | None:
        """Wait for the (x', y', z') network's steps; a silent network ends the run."""
        if pending is None:
            return None
        act_yaw, xyz = pending
        act_xyz = xyz.result() if hasattr(xyz, "result") else xyz
        for name, act in (("pose_cells_xyz", act_xyz), ("pose_cells_yaw", act_yaw)):
            if act.spikes == 0:
                raise NetworkSilent(f"{name}: the network fell silent (no spike in the frame at t = "
                                    f"{self.t_s:.1f} s): its pose cannot be read")
            self.split_frames[name] += int(act.split)
        return act_xyz, act_yaw

    def see(self, frame: FrameInput) -> ViewResult:
        """Stage 3: the frame's view (eq. 13) at the estimate's heading and height."""
        est_xyz, est_yaw = self.em.current_pose()   # the estimate's heading and height, never the truth
        self.heading.at_view(est_yaw)
        if self.local_view.heading_invariant:
            if frame.down_image is None:
                raise InputError("slam: the local view uses the down camera, but this frame has no down image")
            view = self.local_view.observe_down(frame.down_image, est_yaw, float(est_xyz[2]))
        else:
            view = self.local_view.observe(frame.image)
        # views of this place are learnt at a steady height only: a climb's frames each see
        # the ground at another scale, and a chain of templates learnt up a climb led the
        # heading astray (docs/design.md#views-of-this-place)
        z_now, z_prev = float(est_xyz[2]), self.last_view_height_m
        level = z_prev is None or abs(z_now - z_prev) <= LEARN_MAX_CLIMB_M_S * frame.dt_s
        self.last_view_height_m = z_now
        if (self.config.ratslam.learn_views_here and level and not view.is_new
                and not self.placed_here(view, est_xyz)):
            view = self.local_view.learn_last(view)
            self.views_learnt_here += 1
        return view

    def placed_here(self, view: ViewResult, here_xyz: NDArray[np.float64]) -> bool:
        """Whether a template the view matches (at any age) has its links within
        ``inject_max_map_m`` of the estimate ``here_xyz`` (``learn_views_here``)."""
        params = self.config.ratslam
        _, dist_m = self.view_links.nearby(view, self.em, self.local_view.n_templates - 1, 0,
                                           params.inject_max_height_m, here_xyz)
        return bool(dist_m.size and dist_m.min() <= params.inject_max_map_m)

    def pose_cells(self) -> NDArray[np.float64]:
        """P of eqs. (27)-(28): the (x', y', z') network's pose and the heading network's theta'."""
        return np.concatenate([self.net_xyz.pose_cells(), self.net_yaw.pose_cells()[2:3]])

    def map(self, view: ViewResult, activity) -> None:
        """Stage 4: the experience map (eqs. 27-31) and the heading from a familiar view."""
        pc = self.pose_cells()
        if not np.all(np.isfinite(pc)):
            name = "pose_cells_xyz" if not np.all(np.isfinite(pc[:3])) else "pose_cells_yaw"
            raise NetworkSilent(f"{name}: the network decodes no pose at t = {self.t_s:.1f} s")
        self.decoded_cells.append(pc)
        plausible = self.heading.plausible
        # per match its plausible heading offset, NaN where none (a new or front view: all NaN)
        offsets = [o if plausible(o) is not None else math.nan for o in map(float, view.match_offsets_rad)]
        # the heading's: the view's measurement (against the best template learnt as new)
        offset = plausible(view.heading_offset_rad) if view.heading_measured else None
        upd = self.em.match(pc, view.matches, heading_free=self.local_view.heading_invariant,
                            heading_offset_rad=offsets, view_distance=view.match_view_distances())
        if upd.created:
            self.experience_frame[upd.experience_id] = self.frame_index
        if upd.loop_closure:
            self.closures.append((self.frame_index, upd.experience_id))
        key = view.heading_template_id
        link = self.view_links.get(key)
        self.heading.correct(self.em, offset, key, None if link is None else link.heading_c_rad,
                             self.view_links.age_s(key, self.t_s), self.t_s, upd.loop_closure)

    def learn(self, view: ViewResult) -> None:
        """Stage 5: a new view is linked to the packets of both networks (eq. 26)."""
        if view.is_new:
            self.net_xyz.learn_view(view.template_id)
            self.net_yaw.learn_view(view.template_id)
            xyz, yaw = self.em.current_pose()
            self.view_links.add(view.template_id, ViewLink(self.pose_cells(), float(yaw), float(xyz[2]), self.t_s,
                                                           self.em.current_id, self.heading.c_rad))

    def close(self) -> None:
        """Stop the worker thread."""
        if self._worker is not None:
            self._worker.shutdown()
            self._worker = None


class _Clock:
    """Wall time of the loop's stages, added into ``timing`` (seconds)."""

    def __init__(self, timing: dict[str, float] | None) -> None:
        self.timing, self.t = timing, time.perf_counter()

    def tick(self, name: str) -> None:
        if self.timing is None:
            return
        now = time.perf_counter()
        self.timing[name] = self.timing.get(name, 0.0) + now - self.t
        self.t = now
