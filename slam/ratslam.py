"""The 4-DoF Rat-SLAM loop on memristive hardware, and the plain odometry it must beat.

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
   estimate's heading by its bearing shift;
5. ``learn``: a new view is linked to the packets of both networks (eq. 26).

The estimate starts at the launch pose of the ground truth (known by definition), so the
RMSE of eq. (32) needs no alignment.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Mapping, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hwsim import MemristorParams, NeuronParams
from hwsim.crossbar import CrossbarConfig
from hwsim.energy import RunCounters, network_counters
from hwsim.params import check_field, params_from_mapping

from .dataset import Dataset
from .errors import InputError
from .experience_map import ExperienceMap, ExperienceMapParams
from .geometry import wrap_angle_rad
from .gyro_bias import GyroBiasFilter, bias_noise_of
from .local_view import LocalView, LocalViewParams, ViewResult
from .odometry import (OdometryAhead, OdometryParams, OdometryStream, OdometryTrack, compute_odometry,
                       integrate_track)
from .pose_cells import FrameActivity, PoseCellNetwork, PoseCellParams
from .sensors import ImuParams
from .world import DOWN_CAMERA, CameraParams

__all__ = ["RatSlamParams", "RatSlamConfig", "RunResult", "RatSlam", "run_ratslam", "rmse_m", "simulation_config_for",
           "config_from_mapping", "NetworkSilent"]


class NetworkSilent(InputError):
    """A pose-cell network fell silent: the run has no pose to read."""


@dataclass(frozen=True)
class RatSlamParams:
    """The loop's own settings (``[ratslam]``).

    Attributes
    ----------
    cell_size_m : edge of a pose cell in x', y', z' (m); the torus wraps every shape x cell_size.
    inject_familiar_views : a familiar view injects into the pose cells (eq. 26).
    inject_min_age_templates : only templates older than this many newer ones inject (the
        template of the place just left is familiar too).
    inject_max_map_m : of the templates a familiar view matches, the one whose link lies
        nearest the estimate in the map injects, if within this (m, on x, y). Where a link
        lies: the experience the loop was at when the template was made, where the map has
        it now (relaxed). In a repetitive world a template is a texture phase, and its
        look-alikes lie a ground period (4 m) apart; the map's estimate, kept within
        0.2-0.7 m of the truth by the closures, tells them apart where the packet, which
        slips, did not: choosing by the packet (the loop before) let a packet a cell off
        take the look-alike beside it and stay registered a period off, and the map then
        grew with the flight time (laps, seed 3: 2,791 experiences, up to 24 % in a minute
        after the fifth; chosen by the map 1,156 and 8.4 %). 2 m: half the ground period,
        as the map's own match gate (``ExperienceMapParams.max_match_distance_m``)
        (docs/design.md#map-chooses-the-view).
    inject_max_cells : and only into a packet within this many cells (on the (x', y')
        torus) of the place the template was linked at. ``inf`` (the default): no gate, a
        packet that slipped is pulled back to where its views were learnt (RatSlam's
        relocalisation), because the map already refused the look-alikes. 2 was the gate
        while the packet chose among the look-alikes (half the ground period at 1 m cells;
        the hover flight's e = 0.8 m made 3.5 cells take a look-alike place 3.98 m away);
        with the map choosing, the 2-cell gate shut a slipped packet out of every view
        (docs/design.md#repeated-laps).
    inject_max_z_cells : and within this many cells on z'. A gate of its own, not a part
        of one distance over (x', y', z'): the packet's z' can slip by a cell while the
        drone holds its height (laps flight, seed 0: at 357-359 s, after a corner, with no
        view injecting), and inside one 2-cell distance that cell left the packet beyond
        reach of every view it had, so nothing brought z' back and the map grew by 17-46 %
        a lap from then on. With 1.5 cells a view learnt a cell off on z' injects and
        pulls z' back; a view two cells off does not (docs/design.md#repeated-laps).
    inject_max_height_m : and only while the estimate's height (the altimeter's, eqs.
        29-30) is within this of the height the view's links were learnt at. A down patch
        is cut to the ground's scale, so over the same ground a template of the climb
        looks like one of the cruise, and its link is at another z'. Half a cell: a link
        within it is in the packet's z' cell. A guard, not a measured fix: on the laps
        flight (seeds 0 and 3, with the one-distance gate of before) it changed nothing
        (docs/design.md#repeated-laps).
    heading_gain : fraction of a familiar down view's bearing shift that corrects the
        estimate's heading each frame (0: only loop closures correct heading); with
        ``heading_by_age`` the most it corrects.
    heading_by_age : weigh each heading measurement by the Kalman gain of the heading
        error the gyroscope has added since its template was learnt (:func:`heading_weight`,
        docs/design.md#heading-by-age): a template of the last second measures mostly the
        view's own noise, one of a minute ago the drift. Off (the default), every
        measurement corrects by ``heading_gain``. Flown over the whole evaluation it closed
        T6 seed 2's loop (0.725 m against the odometry's 0.902; off 0.933, no closure) and
        brought T5 from 0.80 to 0.73 m mean, but cost T2 (0.455 -> 0.517 m mean; seed 0
        0.687 against the odometry's 0.599): the young measurements it quiets do carry
        heading there. Kept an option.
    heading_view_sd_deg : standard deviation of a view's heading measurement (R of
        :func:`heading_weight` and of the bias filter): 0.17 degrees measured over 300
        random places of the default world at 5 m, turns of up to 1 degree, the estimate up
        to 5 cm off (tests).
    gyro_bias_from_views : estimate the z gyroscope's bias from the familiar down views and
        take it off the yaw rate the loop integrates (:class:`slam.gyro_bias.GyroBiasFilter`,
        docs/design.md#gyro-bias-from-views): a view's offset less the corrections the loop
        made since its template is the gyroscope's own error over the template's age. With
        ``heading_by_age`` the weight's gyroscope error is the filter's (the bias's
        remaining variance), not the drift's since launch. True (the default): over the
        whole evaluation (seeds 0-4) T6 beats its odometry on 5 seeds of 5 (4 without; seed
        2 0.583 m against 0.900), T3 0.77 -> 0.53 m mean, the other flights within 0.04 m.
    gyro_bias_prior_sd_deg_s : the bias's standard deviation at launch (deg/s). 0, the
        default gyroscope model's: Hector's drift starts at 0 and its variance grows by
        q_b t, as the filter's does (the filter takes its noise from the same model). A
        real IMU's turn-on bias left after calibration goes here. 0.2 deg/s, tried on the
        default model, let the first short runs of views (a white-noise walk of 0.1-0.2
        degrees over 2 s) set a bias of 0.13 deg/s that the flight did not have (T3 seed 0:
        2.0 m against the odometry's 1.05; with 0: 0.14 m).
    gyro_bias_gate_sd : a bias measurement whose innovation is beyond this many standard
        deviations is refused (a false match).
    max_heading_offset_deg : a bearing shift beyond this is taken for a false match and not
        used (the gyroscope drifts a few degrees a minute; corrected every frame the
        estimate's error stays under 1 degree, docs/design.md#heading-from-views). 10: at
        3 the laps flight (seed 0) lost its heading for good at 380 s: the error passed 3
        degrees in 10 s, the views measured it (-4.4 degrees against -4.0) and the gate
        refused every measurement from then on; 15 degrees by 470 s, 71 false closures.
    inject_registered : move a view's linked pattern, by a fraction of a cell where need
        be, to where the frame's spikes stand for the linked pose: a step's spikes sit at
        the decoded pose minus the router's remainder, which was another when the pattern
        was learnt, and the frame's shifted deliveries move them on
        (:meth:`slam.pose_cells.PoseCellNetwork.registered_shift`). False (the default):
        the pattern as learnt, the heading network's moved by the whole cells of its turn,
        which brings the decoded pose back up to a cell off the linked pose. Not the
        default because the repeated laps did not gain by it: RMSE 0.30 -> 0.28 m mean
        over `laps` seeds 0-4, but the worst minute's growth after the fifth rose on
        three seeds (to 17.2, 18.7, 14.0 %) and `laps_hover` seed 3 went 0.36 -> 0.46 m
        (docs/design.md#registered-injection).
    learn_views_here : a familiar view none of whose templates (within the threshold, and
        learnt within ``inject_max_height_m`` of the height now) has its links within
        ``inject_max_map_m`` of the estimate is learnt as a new template of this place
        (:meth:`slam.local_view.LocalView.learn_last`). In a repetitive world the first
        pass matches look-alikes a ground period away at most places and learns nothing
        there, so no view of those places can ever inject (docs/design.md#views-of-this-place).
        Only at a steady height (:data:`LEARN_MAX_CLIMB_M_S`). True (the default): over the
        whole evaluation (seeds 0-4) the worst minute's growth after the fifth is 4.2 % on
        `laps` (13.5 without) and 4.4 % on `laps_hover` (27.6).
    """

    cell_size_m: float = 1.0
    inject_familiar_views: bool = True
    inject_min_age_templates: int = 10
    inject_max_map_m: float = 2.0
    inject_max_cells: float = math.inf
    inject_max_z_cells: float = 1.5
    inject_max_height_m: float = 0.5
    heading_gain: float = 0.3
    heading_by_age: bool = False
    heading_view_sd_deg: float = 0.17
    gyro_bias_from_views: bool = True
    gyro_bias_prior_sd_deg_s: float = 0.0
    gyro_bias_gate_sd: float = 3.0
    max_heading_offset_deg: float = 10.0
    inject_registered: bool = False
    learn_views_here: bool = True

    def __post_init__(self) -> None:
        from hwsim.params import check_bool, check_integer

        check_field(self, "cell_size_m", positive=True)
        check_field(self, "inject_familiar_views", check_bool)
        check_field(self, "inject_registered", check_bool)
        check_field(self, "learn_views_here", check_bool)
        check_field(self, "inject_min_age_templates", check_integer, minimum=0)
        check_field(self, "heading_gain", nonneg=True)
        check_field(self, "heading_by_age", check_bool)
        check_field(self, "heading_view_sd_deg", positive=True)
        check_field(self, "gyro_bias_from_views", check_bool)
        check_field(self, "gyro_bias_prior_sd_deg_s", nonneg=True)
        check_field(self, "gyro_bias_gate_sd", positive=True)
        check_field(self, "inject_max_map_m", positive=True)
        check_field(self, "inject_max_cells", positive=True, allow_inf=True)
        check_field(self, "inject_max_z_cells", positive=True)
        check_field(self, "inject_max_height_m", positive=True)
        check_field(self, "max_heading_offset_deg", nonneg=True)
        if not self.heading_gain <= 1:
            raise InputError(f"RatSlamParams.heading_gain: must be in [0, 1], got {self.heading_gain!r}")


#: learn_views_here learns only while the estimate's height changes slower than this (m/s),
#: frame to frame: the climbs of T2, T5, `hover` and `laps` run at a median 0.4-1.4 m/s,
#: and the altimeter's noise (0.005 m, a frame difference of 0.07 m/s s.d. at 10 Hz) lets
#: about 85 % of level frames through (docs/design.md#views-of-this-place)
LEARN_MAX_CLIMB_M_S = 0.1


def _slam_neuron() -> NeuronParams:
    # the SLAM's cells keep their memristors in range (docs/design.md#alternating-reset)
    return NeuronParams(reset="alternating")


@dataclass(frozen=True)
class RatSlamConfig:
    """Everything a run is configured by, one TOML table each."""

    ratslam: RatSlamParams = field(default_factory=RatSlamParams)
    odometry: OdometryParams = field(default_factory=OdometryParams)
    neuron: NeuronParams = field(default_factory=_slam_neuron)
    memristor: MemristorParams = field(default_factory=MemristorParams)
    crossbar: CrossbarConfig = field(default_factory=CrossbarConfig)
    pose_cells_xyz: PoseCellParams = field(default_factory=PoseCellParams)
    pose_cells_yaw: PoseCellParams = field(default_factory=lambda: PoseCellParams(shape=(24, 24, 36)))
    local_view: LocalViewParams = field(default_factory=LocalViewParams)
    experience_map: ExperienceMapParams = field(default_factory=ExperienceMapParams)


_TABLES = {"ratslam": RatSlamParams, "odometry": OdometryParams, "neuron": NeuronParams,
           "memristor": MemristorParams, "crossbar": CrossbarConfig, "pose_cells_xyz": PoseCellParams,
           "pose_cells_yaw": PoseCellParams, "local_view": LocalViewParams, "experience_map": ExperienceMapParams}


def config_from_mapping(data: Mapping[str, Any], source: str = "config") -> RatSlamConfig:
    """A :class:`RatSlamConfig` from parsed TOML; unknown tables and keys are named."""
    unknown = sorted(set(data) - set(_TABLES))
    if unknown:
        raise InputError(f"{source}: unknown table [{unknown[0]}] (known: {', '.join(sorted(_TABLES))})")
    default = RatSlamConfig()
    kw = {}
    for name, cls in _TABLES.items():
        if name in data:
            base = {f: getattr(getattr(default, name), f) for f in cls.__dataclass_fields__}
            table = data[name]
            if not isinstance(table, Mapping):
                raise InputError(f"{source}: [{name}] must be a table")
            merged = {**base, **table}  # unknown keys stay unknown and are named
            kw[name] = params_from_mapping(cls, merged, f"{source} [{name}]")
    return RatSlamConfig(**kw)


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


def dataset_down_camera(dataset: Dataset) -> CameraParams | None:
    """The down camera of a dataset with down frames: its recorded [down_camera] settings,
    else Hector's downward camera (:data:`slam.world.DOWN_CAMERA`, e.g. for a bag)."""
    if dataset.down_frames is None:
        return None
    recorded = dataset.metadata.get("config", {}).get("down_camera") if isinstance(dataset.metadata, dict) else None
    if isinstance(recorded, Mapping):
        return params_from_mapping(CameraParams, {**asdict(DOWN_CAMERA), **recorded}, "dataset [down_camera]")
    return DOWN_CAMERA


# (q_w, q_d) of heading_weight and the bias filter for the default z gyroscope; once, not
# per frame: ImuParams validates every field when it is made
_GYRO_HEADING_Q = bias_noise_of(ImuParams())


def heading_weight(age_s: float, t_s: float, view_sd_deg: float, gyro_bias: GyroBiasFilter | None = None) -> float:
    """The weight of a familiar view's heading measurement against a template learnt
    ``age_s`` ago, ``t_s`` into the flight: the Kalman gain P / (P + R) of the heading error
    the gyroscope has added since the template (docs/design.md#heading-by-age).

    P = q_w a + q_d t a^2: the gyroscope's white noise integrated over the age a (q_w =
    sigma_z^2 / rate, rad^2/s) and its drift (Hector's Gauss-Markov rate drift, started at
    0 at launch: variance 2 f sigma_d^2 t / rate after t, turning the heading by the drift
    times a), with the default sensor model's z gyroscope (slam.sensors.ImuParams); R the
    variance of a view's heading measurement, ``view_sd_deg`` (measured: 0.17 degrees, tests).
    An age that is not finite (a template without a link time) weighs 1. With the bias
    filter (``gyro_bias``, ``gyro_bias_from_views``) P + R is the filter's innovation
    variance (:meth:`slam.gyro_bias.GyroBiasFilter.innovation_var`): the drift's term is the
    bias left after the filter, P = q_w a + (var_b + q_d a / 3) a^2."""
    if not math.isfinite(age_s):
        return 1.0
    a = max(float(age_s), 0.0)
    r = math.radians(view_sd_deg) ** 2
    if gyro_bias is not None:
        return max(1.0 - r / gyro_bias.innovation_var(a), 0.0) if a > 0 else 0.0
    q_w, q_d = _GYRO_HEADING_Q
    p = q_w * a + q_d * max(float(t_s), 0.0) * a * a
    return p / (p + r)


def simulation_config_for(config: RatSlamConfig | None = None):
    """The simulated flight a run needs: the default one, with the downward camera recorded
    unless the local view is set to the front camera and the odometry does not need it
    (``slam run --trajectory``, the benchmarks and the evaluation fly the same)."""
    from .simconfig import SimulationConfig

    cfg = config if config is not None else RatSlamConfig()
    sim = SimulationConfig()
    down = cfg.local_view.camera != "front" or cfg.odometry.source == "visual_inertial"
    return replace(sim, down_camera=replace(sim.down_camera, enabled=down))


def rmse_m(gt_xyz_m: NDArray, est_xyz_m: NDArray) -> float:
    """eq. (32): sqrt(mean |GT_i - EP_i|^2) over the estimates, no alignment."""
    d = np.asarray(gt_xyz_m, dtype=np.float64) - np.asarray(est_xyz_m, dtype=np.float64)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


@dataclass
class RunResult:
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


class FrameInput(NamedTuple):
    """What the loop receives with frame k."""

    image: NDArray[np.uint8]                  # front camera
    down_image: NDArray[np.uint8] | None      # down camera
    dt_s: float                               # time since frame k-1 (0 for the first)
    delta_body_m: NDArray[np.float64]         # odometry over the interval (slam.odometry)
    delta_yaw_rad: float


#: what one frame's map and view match worked on: experiences whose distance to the estimate
#: was measured (the match's search), experiences within the gate scored by eq. (28), and
#: templates compared by eq. (13) (docs/design.md#cost-of-a-frame)
WORK_COUNTS = ("experiences_examined", "experiences_scored", "templates_scored")

# quantiles of M reported per network and frame (docs/design.md#memristor-drift)
DRIFT_QUANTILES = (0.0, 0.01, 0.05, 0.5)


class RatSlam:
    """The loop's state: local view, two pose-cell networks, the experience map.

    ``population`` optionally replaces the neuron populations (a factory with the interface
    of :class:`hwsim.MLIFPopulation`, e.g. FMU tiles).
    """

    def __init__(self, config: RatSlamConfig | None = None, start_xyz_m=(0.0, 0.0, 0.0),
                 start_yaw_rad: float = 0.0, down_camera: CameraParams | None = None,
                 overlap: bool = False, population=None) -> None:
        self.config = cfg = config if config is not None else RatSlamConfig()
        # overlap: the (x', y', z') network's steps run on a worker thread while this one
        # makes the frame's view (which needs only the odometry's estimate)
        self._worker = None
        if overlap:
            from concurrent.futures import ThreadPoolExecutor

            self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="memslam-pose-cells")
        self.local_view = LocalView(cfg.local_view, view_camera(cfg.local_view, down_camera))
        kw = dict(neuron=cfg.neuron, memristor=cfg.memristor, crossbar=cfg.crossbar, population=population)
        self.net_xyz = PoseCellNetwork(cfg.pose_cells_xyz, **kw)
        self.net_yaw = PoseCellNetwork(cfg.pose_cells_yaw, **kw)
        self.dt_s = cfg.neuron.dt_s
        self.n_theta = cfg.pose_cells_yaw.shape[2]
        c_xyz = np.array(cfg.pose_cells_xyz.shape) / 2.0
        c_yaw = np.array(cfg.pose_cells_yaw.shape) / 2.0
        c_yaw[2] = 0.0
        # the packets start in the middle of the x'y'(z') grids, heading cell 0 = launch yaw
        self.net_xyz.inject_packet(c_xyz, 2.0)
        self.net_yaw.inject_packet(c_yaw, 2.0)
        self.start_yaw_rad = float(start_yaw_rad)
        grid = list(cfg.pose_cells_xyz.shape) + [self.n_theta]
        self.em = ExperienceMap(grid, cfg.experience_map, start_xyz_m=start_xyz_m, start_yaw_rad=start_yaw_rad,
                                heading_axis=3)
        self._last_view: ViewResult | None = None
        self._link_pose: dict[int, NDArray[np.float64]] = {}   # P where each view was linked
        self._link_yaw: dict[int, float] = {}   # the estimate's heading when each was linked (rad)
        self._link_height: dict[int, float] = {}   # the estimate's height when each was linked (m)
        self._link_time: dict[int, float] = {}     # when each was linked (s)
        self._link_experience: dict[int, int] = {}   # the experience the loop was at then
        self.split_frames = {"pose_cells_xyz": 0, "pose_cells_yaw": 0}
        self.views_injected = 0
        self.views_learnt_here = 0   # familiar views learnt as templates of this place (learn_views_here)
        self._z_prev: float | None = None   # the estimate's height at the last frame's view
        self.heading_corrections = 0
        # gyro_bias_from_views: the raw gyroscope's yaw since launch, the estimate's heading
        # less it at this frame's view (c of slam.gyro_bias) and at each template's
        r = cfg.ratslam
        self.gyro_bias = (GyroBiasFilter(*_GYRO_HEADING_Q, math.radians(r.heading_view_sd_deg) ** 2,
                                         math.radians(r.gyro_bias_prior_sd_deg_s), r.gyro_bias_gate_sd)
                          if r.gyro_bias_from_views else None)
        self._gyro_yaw = 0.0
        self._c_see = 0.0
        self._link_c: dict[int, float] = {}
        self._bias_pending: tuple[int, float, float] | None = None   # (template, y, age) of the run going on
        self._bias_used: dict[int, tuple[float, float]] = {}          # (y, age) last given per template
        self.t_s = 0.0
        self.frame_index = 0
        self.experience_frame = {0: 0}   # experience id -> the frame that made it
        self.closures: list[tuple[int, int]] = []   # (frame, experience closed onto)
        self.drift: dict[str, list] = {"t_s": [], "pose_cells_xyz": [], "pose_cells_yaw": [],
                                       "pose_cells_xyz_spikes_per_step": [], "pose_cells_yaw_spikes_per_step": []}
        self._drift_last: dict[str, tuple[int, int]] = {}
        self.work: dict[str, list[int]] = {name: [] for name in WORK_COUNTS}
        # settle the packets before the first frame (200 ms of neuron time, counted)
        for net in (self.net_xyz, self.net_yaw):
            net.start_frame()
            net.run_steps(200, (0.0, 0.0), 0.0, 0.0, heading_rad=np.zeros(200))
            net.end_frame()

    # --- the stages of a frame ---------------------------------------------------------
    def process_frame(self, frame: FrameInput, timing: dict[str, float] | None = None):
        """One camera frame; returns ((x, y, z), yaw) of the estimate at this frame's time."""
        clock = _Clock(timing)
        if frame.dt_s > 0:
            frame = self._unbiased(frame)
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
        self._record_drift()
        self.frame_index += 1
        return self.em.current_pose()

    def _unbiased(self, frame: FrameInput) -> FrameInput:
        """The frame with the bias filter's estimate taken off its yaw change
        (``gyro_bias_from_views``; the frame as it is otherwise), the raw yaw counted."""
        self._gyro_yaw += float(frame.delta_yaw_rad)
        if self.gyro_bias is None:
            return frame
        self.gyro_bias.predict(frame.dt_s)
        return frame._replace(delta_yaw_rad=float(frame.delta_yaw_rad) - self.gyro_bias.bias_rad_s * frame.dt_s)

    def integrate(self, frame: FrameInput) -> None:
        """Stage 1: the odometry of the interval moves the estimate (eqs. 29-30)."""
        self.em.integrate(frame.delta_body_m, frame.delta_yaw_rad)

    def _injections(self, mid_turn_rad: float = 0.0, rates=None) -> tuple[Any, Any]:
        """The familiar view of the last frame, as injections into both networks (eq. 26).

        Of the templates the view matches (its look-alikes, ``ViewResult.matches``, within
        the threshold) and learnt within ``inject_max_height_m`` of the estimate's height
        now, the one whose link lies nearest the estimate in the map injects, if within
        ``inject_max_map_m`` of it: in a repetitive world the best match of eq. (13) is any
        place a ground period away, and the map says which (docs/design.md#view-calibration).
        Then the packet gates: within ``inject_max_cells`` of the link on (x', y') (none by
        default) and ``inject_max_z_cells`` on z'. Both networks take the cells linked to
        that template, the heading network's moved on theta' by the drone's turn since they
        were learnt (:meth:`_inject_links`)."""
        cfg, view = self.config, self._last_view
        if view is None or view.is_new or not cfg.ratslam.inject_familiar_views:
            return None, None
        pos, dist_m = self._linked_matches(view, cfg.ratslam.inject_min_age_templates)
        if not pos:
            return None, None
        best = int(np.argmin(dist_m))
        if not dist_m[best] <= cfg.ratslam.inject_max_map_m:
            return None, None
        k = int(view.matches[pos[best]])
        n = np.array(self.config.pose_cells_xyz.shape, dtype=np.float64)
        d = np.abs(self.net_xyz.pose_cells() - self._link_pose[k][:3]) % n
        d = np.minimum(d, n - d)
        # the packet gates: x', y' within inject_max_cells, z' within inject_max_z_cells
        if not (math.hypot(d[0], d[1]) <= cfg.ratslam.inject_max_cells and d[2] <= cfg.ratslam.inject_max_z_cells):
            return None, None
        offset = self._plausible(float(view.match_offsets_rad[pos[best]])) or 0.0
        self.views_injected += 1
        return self._inject_links(k, float(view.activity[view.template_id]), offset, mid_turn_rad, rates)

    def _linked_matches(self, view: ViewResult, min_age: int,
                        here_xyz: NDArray[np.float64] | None = None) -> tuple[list[int], NDArray[np.float64]]:
        """Of the view's matches within the threshold, those with links, at least
        ``min_age`` templates old and learnt within ``inject_max_height_m`` of the height
        now: their positions in ``view.matches`` and the map distance (x, y) from the
        estimate (``here_xyz``, the map's present pose by default) to where their links
        were learnt (m)."""
        if here_xyz is None:
            here_xyz = self.em.current_pose()[0]
        height = float(here_xyz[2])
        newest = self.local_view.n_templates - 1
        gate = self.config.ratslam.inject_max_height_m
        pos = [i for i, j in enumerate(view.matches[: view.close_matches])
               if newest - j >= min_age and int(j) in self._link_pose and abs(height - self._link_height[int(j)]) <= gate]
        if not pos:
            return pos, np.zeros(0)
        where = self._link_places([int(view.matches[i]) for i in pos])
        return pos, np.hypot(where[:, 0] - here_xyz[0], where[:, 1] - here_xyz[1])

    def _link_places(self, ids: list[int]) -> NDArray[np.float64]:
        """Where in the map each template's links were learnt (k, 3): the experience the
        loop was at then (:meth:`learn` runs after :meth:`map`), as relaxed since."""
        return self.em.positions_of([self._link_experience[j] for j in ids])

    def _inject_links(self, key, activity: float, offset_rad: float, mid_turn_rad: float = 0.0,
                      rates=None) -> tuple[Any, Any]:
        """The injections of the links learnt for template ``key``:
        the (x', y', z') network's as learnt; the heading network's moved on theta' by the
        drone's turn since the links were learnt: the learnt heading plus the bearing shift
        (down views; a front view faces the way it was learnt, so its heading is the learnt
        one).

        A down patch is cut at the estimate's heading, so its offset is the estimate's
        error now minus its error then; the estimate's turn since then minus the offset is
        the true turn (docs/design.md#look-alike-views). Not the network's heading now
        minus the offset: that pins the packet where it is (measured: hovering at a
        corner while turning, the heading network stayed behind by a cell a frame, 90
        degrees in 10 s). ``mid_turn_rad`` is the estimate's turn over half of the frame
        the injection runs in, meant to put the pattern where the packet is mid-frame. Not
        shown to matter: on the 3-lap square of tests/test_ratslam.py the heading network's
        largest error was 12.7 degrees with it and 9.1 without (the same experiences, RMSE
        0.044 m both); kept because reports/slam was flown with it (docs/design.md#look-alike-views)."""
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
        turn = float(self.em.current_pose()[1]) - back_rad - self._link_yaw[key] - offset_rad
        return ((turn * self.n_theta / (2.0 * math.pi) + self.n_theta / 2) % self.n_theta) - self.n_theta / 2

    def _registered_links(self, key, activity: float, offset_rad: float, mid_turn_rad: float,
                          rates) -> tuple[Any, Any]:
        """:meth:`_inject_links` with ``inject_registered``: each network's pattern at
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
        inj_xyz, inj_yaw = self._injections(0.5 * frame.delta_yaw_rad, rates)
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
        self._c_see = float(wrap_angle_rad(est_yaw - self.start_yaw_rad - self._gyro_yaw))
        if self.local_view.heading_invariant:
            if frame.down_image is None:
                raise InputError("slam: the local view uses the down camera, but this frame has no down image")
            view = self.local_view.observe_down(frame.down_image, est_yaw, float(est_xyz[2]))
        else:
            view = self.local_view.observe(frame.image)
        # views of this place are learnt at a steady height only: a climb's frames each see
        # the ground at another scale, and a chain of templates learnt up a climb led the
        # heading astray (docs/design.md#views-of-this-place)
        z_now = float(est_xyz[2])
        level = self._z_prev is None or abs(z_now - self._z_prev) <= LEARN_MAX_CLIMB_M_S * frame.dt_s
        self._z_prev = z_now
        if (self.config.ratslam.learn_views_here and level and not view.is_new
                and not self._placed_here(view, est_xyz)):
            view = self.local_view.learn_last(view)
            self.views_learnt_here += 1
        return view

    def _placed_here(self, view: ViewResult, here_xyz: NDArray[np.float64]) -> bool:
        """Whether a template the view matches has its links within ``inject_max_map_m`` of
        the estimate ``here_xyz`` (:meth:`_linked_matches` at any age; ``learn_views_here``)."""
        _, dist_m = self._linked_matches(view, 0, here_xyz)
        return bool(dist_m.size and dist_m.min() <= self.config.ratslam.inject_max_map_m)

    def pose_cells(self) -> NDArray[np.float64]:
        """P of eqs. (27)-(28): the (x', y', z') network's pose and the heading network's theta'."""
        pc = np.concatenate([self.net_xyz.pose_cells(), self.net_yaw.pose_cells()[2:3]])
        return pc

    def _plausible(self, offset_rad: float) -> float | None:
        """A measured heading offset within ``max_heading_offset_deg``, else None."""
        if not abs(offset_rad) <= math.radians(self.config.ratslam.max_heading_offset_deg):
            return None   # NaN (none measured) included
        return offset_rad

    def map(self, view: ViewResult, activity) -> None:
        """Stage 4: the experience map (eqs. 27-31) and the heading from a familiar view."""
        pc = self.pose_cells()
        if not np.all(np.isfinite(pc)):
            name = "pose_cells_xyz" if not np.all(np.isfinite(pc[:3])) else "pose_cells_yaw"
            raise NetworkSilent(f"{name}: the network decodes no pose at t = {self.t_s:.1f} s")
        free = self.local_view.heading_invariant
        # per match its plausible heading offset, NaN where none (a new or front view: all NaN)
        offsets = [o if self._plausible(o) is not None else math.nan for o in map(float, view.match_offsets_rad)]
        # the heading's: the view's measurement (against the best template learnt as new)
        offset = self._plausible(view.heading_offset_rad) if view.heading_measured else None
        vdist = view.match_view_distances()
        upd = self.em.match(pc, view.matches, heading_free=free, heading_offset_rad=offsets, view_distance=vdist)
        if upd.created:
            self.experience_frame[upd.experience_id] = self.frame_index
        if upd.loop_closure:
            self.closures.append((self.frame_index, upd.experience_id))
        gain = self.config.ratslam.heading_gain
        age = self.t_s - self._link_time.get(view.heading_template_id, -math.inf)
        if self.gyro_bias is not None:
            self._bias_measurement(view.heading_template_id, offset, age)
        if offset is not None and self.config.ratslam.heading_by_age:
            gain *= heading_weight(age, self.t_s, self.config.ratslam.heading_view_sd_deg, self.gyro_bias)
        if offset is not None and not upd.loop_closure and gain > 0:
            self.em.correct_heading(offset, gain)
            self.heading_corrections += 1

    def _bias_measurement(self, key: int, offset_rad: float | None, age_s: float) -> None:
        """The frame's heading measurement against template ``key`` (``offset_rad`` None: none) for the bias
        filter (docs/design.md#gyro-bias-from-views): the view's offset less the loop's own
        turns since the template is the gyroscope's error over ``age_s``, y = g_now - g_T.

        Successive frames measured against one template share g_T: their white noise is one
        random walk from T, and the last of a run of them (the oldest age) holds what the
        run says of the bias (for a random walk with drift the end point is sufficient).
        So a run is given to the filter once, when it ends, and a later run against a
        template already used gives only its increment since the last one (independent of
        what the filter has had)."""
        pending = self._bias_pending
        if offset_rad is not None and key in self._link_c:
            y = offset_rad - float(wrap_angle_rad(self._c_see - self._link_c[key]))
            if pending is not None and pending[0] != key:
                self._bias_flush(*pending)
            self._bias_pending = (key, y, age_s)
        elif pending is not None:
            self._bias_flush(*pending)
            self._bias_pending = None

    def _bias_flush(self, key: int, y_rad: float, age_s: float) -> None:
        """One run of measurements against template ``key``, ending at (y, age), to the filter."""
        y0, a0 = self._bias_used.get(key, (0.0, 0.0))
        if age_s > a0:
            self.gyro_bias.update(y_rad - y0, age_s - a0)
            self._bias_used[key] = (y_rad, age_s)

    def learn(self, view: ViewResult) -> None:
        """Stage 5: a new view is linked to the packets of both networks (eq. 26)."""
        if view.is_new:
            self.net_xyz.learn_view(view.template_id)
            self.net_yaw.learn_view(view.template_id)
            self._link_pose[view.template_id] = self.pose_cells()
            xyz, yaw = self.em.current_pose()
            self._link_yaw[view.template_id] = float(yaw)
            self._link_height[view.template_id] = float(xyz[2])
            self._link_time[view.template_id] = self.t_s
            self._link_c[view.template_id] = self._c_see
            self._link_experience[view.template_id] = self.em.current_id

    def _record_drift(self) -> None:
        """Per frame and network: M quantiles, and the frame's spikes per neuron step (a
        packet that fades or splits shows in the rate, docs/design.md#memristor-drift)."""
        self.drift["t_s"].append(self.t_s)
        for name, net in (("pose_cells_xyz", self.net_xyz), ("pose_cells_yaw", self.net_yaw)):
            self.drift[name].append(np.quantile(net.pop.m_ohm, DRIFT_QUANTILES))
            spikes, steps = net.spike_total, net.steps
            last_spikes, last_steps = self._drift_last.get(name, (spikes, steps))
            rate = (spikes - last_spikes) / (steps - last_steps) if steps > last_steps else math.nan
            self.drift[f"{name}_spikes_per_step"].append(rate)
            self._drift_last[name] = (spikes, steps)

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
    for name in ("pose_cells_xyz", "pose_cells_yaw"):
        r = np.asarray(drift[f"{name}_spikes_per_step"], dtype=np.float64)
        if t.size == 0 or t[-1] - t[0] < 120.0:
            out[name] = None
            continue
        first = float(np.nanmean(r[t <= t[0] + 60.0]))
        last = float(np.nanmean(r[t >= t[-1] - 60.0]))
        out[name] = {"first_minute": first, "last_minute": last, "last_over_first": last / first if first else None}
    return out


FALSE_CLOSURE_M = 2.0   # issue 10: a closure more than 2 m from where its experience was made is false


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


def _network_counters(net: PoseCellNetwork, registers: Mapping[str, Any] | None):
    """The energy ledger's counts of a network; with the RTL periphery (``registers``, its
    :func:`rtl_counter_readings`) its row activations and output spikes are what the
    event_counter registers read."""
    counters = network_counters(net.crossbar, net.pop)
    if registers is None:
        return counters
    return replace(counters, row_activations=registers["row_activations"], output_spikes=registers["spikes"])


def with_router(config: RatSlamConfig, router: str) -> RatSlamConfig:
    """``config`` with both networks' router set (``slam run --router``)."""
    return replace(config, pose_cells_xyz=replace(config.pose_cells_xyz, router=router),
                   pose_cells_yaw=replace(config.pose_cells_yaw, router=router))


def run_ratslam(dataset, config: RatSlamConfig | None = None, progress: bool = False,
                overlap: bool = True, population=None) -> RunResult:
    """Run the loop over a dataset; returns the estimate, the odometry reference and the counters.

    ``dataset`` is a :class:`slam.dataset.Dataset` (its odometry is computed before the loop)
    or a :class:`slam.simulation.FlightStream`, whose frames are rendered as the loop reads
    them and whose odometry is computed frame by frame (:class:`slam.odometry.OdometryStream`):
    the same run (tested), in memory that does not grow with the flight's frames; its wall
    time then includes the rendering (``timing_s["render"]``).
    ``overlap`` runs the (x', y', z') network beside the view (RatSlam's ``overlap``) and a
    dataset's odometry on a thread ahead of the loop (:class:`slam.odometry.OdometryAhead`;
    ``timing_s["odometry"]`` is then the loop's wait for it); the results are the same as
    without it (tested).
    """
    cfg = config if config is not None else RatSlamConfig()
    t_wall = time.perf_counter()
    gt_xyz, gt_yaw = dataset.position_xyz_m, dataset.yaw_rad
    streamed = not isinstance(dataset, Dataset)
    if streamed:
        down_cam = dataset.config.down_camera if dataset.down_camera_recorded else None
        odometry = OdometryStream(dataset, cfg.odometry, down_cam, dataset.down_camera_recorded)
        track = None
    else:
        down_cam = dataset_down_camera(dataset)
        if overlap:   # the odometry on a thread of its own, ahead of the loop (the same track)
            ahead = OdometryAhead(dataset, cfg.odometry, down_cam)
            track = None
        else:
            ahead = None
            track = compute_odometry(dataset, cfg.odometry, down_cam)
    t_odo = time.perf_counter() - t_wall
    slam = RatSlam(cfg, start_xyz_m=gt_xyz[0], start_yaw_rad=float(gt_yaw[0]), down_camera=down_cam,
                   overlap=overlap, population=population)
    use_down = slam.local_view.heading_invariant
    down = dataset.down_frames if use_down and not streamed else None
    n = len(dataset)
    t = dataset.t_s
    est_xyz = np.empty((n, 3))
    est_yaw = np.empty(n)
    timing: dict[str, float] = {"odometry": t_odo}
    if streamed:
        timing["render"] = 0.0
        images = dataset.frames()
    frame_wall = np.empty(n)
    frames = range(n)
    if progress:
        from .progress import progress_bar

        frames = progress_bar(frames, n, f"slam {dataset.name}", True)
    try:
        for i in frames:
            t_frame = time.perf_counter()
            if streamed:
                image, down_image = next(images)
                t_read = time.perf_counter()
                delta, dyaw = odometry.step(i, down_image)
                timing["render"] += t_read - t_frame
                timing["odometry"] += time.perf_counter() - t_read
                frame = FrameInput(image, down_image if use_down else None, float(t[i] - t[i - 1]) if i else 0.0,
                                   delta, dyaw)
            else:
                if ahead is not None:
                    delta, dyaw = ahead.row(i)
                    timing["odometry"] += time.perf_counter() - t_frame   # waiting for it
                else:
                    delta, dyaw = track.delta_body_m[i], float(track.delta_yaw_rad[i])
                frame = FrameInput(dataset.frames[i], None if down is None else down[i],
                                   float(t[i] - t[i - 1]) if i else 0.0, delta, dyaw)
            est_xyz[i], est_yaw[i] = slam.process_frame(frame, timing)
            frame_wall[i] = time.perf_counter() - t_frame
    finally:
        slam.close()
        if streamed:
            images.close()
        elif ahead is not None:
            ahead.close()   # ends its thread if the loop stopped early
    if streamed:
        track = odometry.track()
    elif ahead is not None:
        track = ahead.track()
    odo_xyz, odo_yaw = integrate_track(track, gt_xyz[0], float(gt_yaw[0]))
    wall = time.perf_counter() - t_wall
    flight = float(t[-1] - t[0]) if n > 1 else 0.0
    pops = (slam.net_xyz.pop, slam.net_yaw.pop)
    duration = max(pops[0].steps * slam.dt_s, slam.dt_s)
    nets = {"pose_cells_xyz": slam.net_xyz, "pose_cells_yaw": slam.net_yaw}
    rtl = {name: rtl_counter_readings(net) for name, net in nets.items() if net.rtl_counters is not None}
    counters = RunCounters(duration_s=duration, networks={name: _network_counters(net, rtl.get(name))
                                                          for name, net in nets.items()})
    metrics = {
        "trajectory": dataset.name,
        "rmse_m": rmse_m(gt_xyz, est_xyz),
        "odometry_rmse_m": rmse_m(gt_xyz, odo_xyz),
        "odometry_source": cfg.odometry.source,
        "loop_closures": int(slam.em.loop_closures),
        "experiences": int(slam.em.n_experiences),
        "view_templates": int(slam.local_view.n_templates),
        "view_camera": "down" if slam.local_view.heading_invariant else "front",
        "views_injected": int(slam.views_injected),
        "views_learnt_here": int(slam.views_learnt_here),
        "heading_corrections": int(slam.heading_corrections),
        "frames": int(n),
        "flight_time_s": flight,
        "wall_time_s": wall,
        "real_time_factor": flight / wall if wall > 0 else math.inf,
        "neuron_steps": int(pops[0].steps),  # per network, including the 200 settling steps
        "spikes": int(slam.net_xyz.spike_total + slam.net_yaw.spike_total),
        "silent_steps": {"pose_cells_xyz": int(slam.net_xyz.silent_steps),
                         "pose_cells_yaw": int(slam.net_yaw.silent_steps)},
        "split_frames": dict(slam.split_frames),
        "neuron_reset": cfg.neuron.reset,
        "router": {"pose_cells_xyz": cfg.pose_cells_xyz.router, "pose_cells_yaw": cfg.pose_cells_yaw.router},
        "memristor_drift": {"pose_cells_xyz": network_drift(slam.net_xyz),
                            "pose_cells_yaw": network_drift(slam.net_yaw)},
    }
    work = {name: np.asarray(v, dtype=np.int64) for name, v in slam.work.items()}
    metrics["per_frame_work"] = {name: {"mean": float(v.mean()) if v.size else 0.0, "max": int(v.max(initial=0))}
                                 for name, v in work.items()}
    work["frame_wall_s"] = frame_wall
    if rtl:
        metrics["rtl_event_counters"] = rtl
    if slam.gyro_bias is not None:
        b = slam.gyro_bias
        metrics["gyro_bias"] = {"estimate_rad_s": b.bias_rad_s, "sd_rad_s": math.sqrt(b.var_rad2_s2),
                                "updates": b.updates, "refused": b.refused}
    metrics.update(closure_check(slam.closures, slam.experience_frame, gt_xyz))
    metrics["experiences_at_minute"] = experiences_at_minute(slam.experience_frame, t)
    metrics["packet_rate_minutes"] = packet_rate_minutes(slam.drift)
    drift = {k: np.asarray(v, dtype=np.float64) for k, v in slam.drift.items()}
    return RunResult(t, est_xyz, est_yaw, odo_xyz, odo_yaw, gt_xyz, gt_yaw, slam.em, counters, metrics, timing,
                     drift, work)


def write_run(result: RunResult, out_dir, overwrite: bool = False, plot: bool = True):
    """Write a run's outputs into ``out_dir`` atomically (a temporary folder renamed into place).

    estimate.tum, groundtruth.tum, odometry.tum (so ``evo_ape tum groundtruth.tum
    estimate.tum`` works), experience_map.csv, experience_links.csv, metrics.json,
    counters.json (what ``hwsim report`` reads), drift.csv (M quantiles per frame and
    network), trajectory.png and drift.png.
    """
    from pathlib import Path

    from hwsim.energy import save_counters
    from hwsim.io import atomic_dir, atomic_write_text, dumps_json

    from .plots import plot_drift, plot_trajectory
    from .trajectories import write_tum

    out = Path(out_dir)
    with atomic_dir(out, overwrite, error=InputError) as tmp:
        write_tum(tmp / "estimate.tum", result.t_s, result.estimate_xyz_m, result.estimate_yaw_rad)
        write_tum(tmp / "groundtruth.tum", result.t_s, result.groundtruth_xyz_m, result.groundtruth_yaw_rad)
        write_tum(tmp / "odometry.tum", result.t_s, result.odometry_xyz_m, result.odometry_yaw_rad)
        result.experience_map.to_csv(tmp / "experience_map.csv")
        result.experience_map.links_to_csv(tmp / "experience_links.csv")
        metrics = dict(result.metrics, time_per_frame_s={k: v / max(result.metrics["frames"], 1)
                                                         for k, v in result.timing_s.items()})
        # a metric that is not a number (an RMSE of no frame) is null: valid JSON
        atomic_write_text(tmp / "metrics.json", dumps_json(metrics, nan_as_null=True, indent=1) + "\n")
        save_counters(tmp / "counters.json", result.counters)
        if result.drift:
            atomic_write_text(tmp / "drift.csv", _drift_csv(result.drift))
        if plot:
            plot_trajectory(tmp / "trajectory.png", result.groundtruth_xyz_m,
                            title=f"{result.metrics['trajectory']}: RMSE {result.metrics['rmse_m']:.2f} m "
                                  f"(odometry {result.metrics['odometry_rmse_m']:.2f} m)",
                            estimate_xyz_m=result.estimate_xyz_m)
            if result.drift:
                plot_drift(tmp / "drift.png", result.drift, DRIFT_QUANTILES,
                           title=f"{result.metrics['trajectory']}: memristance of the pose cells "
                                 f"(reset = {result.metrics.get('neuron_reset', '?')})")
    return out


def _drift_csv(drift: dict[str, NDArray]) -> str:
    nets = ("pose_cells_xyz", "pose_cells_yaw")
    names = [f"{net}_m_q{q:g}_ohm" for net in nets for q in DRIFT_QUANTILES]
    rates = [f"{net}_spikes_per_step" for net in nets if f"{net}_spikes_per_step" in drift]
    lines = [",".join(["t_s"] + names + rates)]
    for k, t in enumerate(drift["t_s"]):
        row = ([repr(float(t))] + [repr(float(v)) for net in nets for v in drift[net][k]]
               + ["" if not math.isfinite(drift[r][k]) else repr(float(drift[r][k])) for r in rates])
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def load_run_config(path) -> RatSlamConfig:
    """A :class:`RatSlamConfig` from a TOML file (tables as in :data:`_TABLES`)."""
    from hwsim.params import load_toml_table

    return config_from_mapping(load_toml_table(path), str(path))
