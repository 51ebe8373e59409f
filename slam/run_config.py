"""What a Rat-SLAM run is configured by: the loop's own settings and one table per part.

A config file (:mod:`slam.config_file`) holds these tables at its top, ``[ratslam]``
(:class:`RatSlamParams`), ``[odometry]``, ``[neuron]``, ``[memristor]``, ``[neuron_mismatch]``
(:class:`hwsim.NeuronMismatch`: the cell-to-cell spread of both networks' neurons), ``[crossbar]``,
``[pose_cells_xyz]``, ``[pose_cells_yaw]``, ``[local_view]`` and ``[experience_map]``
(:data:`RUN_TABLES`), beside the simulated flight's ``[simulation.*]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

from hwsim import CrossbarConfig, MemristorParams, NeuronMismatch, NeuronParams
from hwsim.support import ParameterError, check_bool, check_field, check_integer, params_from_mapping

from .errors import InputError
from .experience_map import ExperienceMapParams
from .local_view import LocalViewParams
from .odometry import OdometryParams
from .pose_cells import PoseCellParams
from .simconfig import SIM_TABLES, SimulationConfig

__all__ = ["RatSlamParams", "RatSlamConfig", "RUN_TABLES", "ratslam_config_from_mapping", "simulation_config_for",
           "with_router"]


@dataclass(frozen=True)
class RatSlamParams:
    """The loop's own settings (``[ratslam]``; the loop: :mod:`slam.loop`).

    Attributes
    ----------
    cell_size_m : edge of a pose cell in x', y', z' (m, > 0); the torus wraps every shape x
        cell size. 1 m: a quarter of the world's 4 m ground period (docs/design.md#pose-cell-parameters).
    inject_familiar_views : ablation switch (on): a familiar view injects into the pose cells
        (eq. 26); off, only path integration moves the packets (docs/design.md#view-calibration).
    inject_min_age_templates : only templates older than this many newer ones inject (integer
        >= 0); 10: the template of the place just left is familiar too (docs/design.md#view-calibration).
    inject_max_map_m : of a view's look-alike templates the one linked nearest the estimate in
        the map injects, if within this (m on x, y; > 0); 2 m: half the ground period, as the
        map's own match gate (docs/design.md#map-chooses-the-view).
    inject_max_cells : gate on the packet's (x', y') distance from the view's link (cells, > 0;
        inf: no gate, the default, so a slipped packet is pulled back; 2 is the gate of before,
        kept as an ablation) (docs/design.md#repeated-laps).
    inject_max_z_cells : gate on the packet's z' distance from the link (cells, > 0); 1.5: a view
        learnt a cell off on z' still pulls z' back, two cells off it does not (docs/design.md#repeated-laps).
    inject_max_height_m : guard: a view injects only while the estimate's height is within this
        of the height its links were learnt at (m, > 0); half a cell (docs/design.md#repeated-laps).
    heading_gain : fraction of a familiar down view's bearing shift that corrects the estimate's
        heading each frame ([0, 1]; 0: only closures correct it); with ``heading_by_age`` the
        most it corrects. 0.3 (docs/design.md#heading-from-views).
    heading_by_age : option (off): weigh each heading measurement by the Kalman gain of the
        gyroscope's error since its template (:func:`slam.heading.heading_weight`); off because it
        lost on T2 what it won on T5 and T6 (docs/design.md#heading-by-age).
    heading_view_sd_deg : standard deviation of a view's heading measurement (degrees, > 0; R of
        the weight and of the bias filter); 0.17: measured at 5 m (docs/design.md#heading-by-age).
    gyro_bias_from_views : estimate the z gyroscope's bias from the familiar down views and take
        it off the yaw rate the loop integrates (:mod:`slam.gyro_bias`); on, off is its ablation
        (docs/design.md#gyro-bias-from-views).
    gyro_bias_prior_sd_deg_s : the bias's standard deviation at launch (deg/s, >= 0); 0: the
        default gyroscope model starts without one; a real IMU's turn-on bias goes here
        (docs/design.md#gyro-bias-from-views).
    gyro_bias_gate_sd : guard: a bias measurement whose innovation is beyond this many standard
        deviations is refused as a false match (> 0; inf: none); 3 (docs/design.md#gyro-bias-from-views).
    max_heading_offset_deg : guard: a bearing shift beyond this is taken for a false match and
        not used (degrees, >= 0); 10: corrected every frame the error stays under 1 degree, and a
        tighter gate shut out a heading error once it grew (docs/design.md#heading-from-views).
    inject_registered : option (off): move a view's pattern, by fractions of a cell, to where the
        frame's spikes stand for the linked pose; off because the repeated laps did not gain by it
        (docs/design.md#registered-injection).
    learn_views_here : a familiar view whose templates are all linked elsewhere is learnt as a
        template of this place, at a steady height only (:data:`slam.loop.LEARN_MAX_CLIMB_M_S`);
        on, off is its ablation (docs/design.md#views-of-this-place).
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


def _slam_neuron() -> NeuronParams:
    # the SLAM's cells keep their memristors in range (docs/design.md#alternating-reset)
    return NeuronParams(reset="alternating")


@dataclass(frozen=True)
class RatSlamConfig:
    """Everything a run is configured by, one table of :data:`RUN_TABLES` each."""

    ratslam: RatSlamParams = field(default_factory=RatSlamParams)
    odometry: OdometryParams = field(default_factory=OdometryParams)
    neuron: NeuronParams = field(default_factory=_slam_neuron)
    memristor: MemristorParams = field(default_factory=MemristorParams)
    neuron_mismatch: NeuronMismatch = field(default_factory=NeuronMismatch)
    crossbar: CrossbarConfig = field(default_factory=CrossbarConfig)
    pose_cells_xyz: PoseCellParams = field(default_factory=PoseCellParams)
    pose_cells_yaw: PoseCellParams = field(default_factory=lambda: PoseCellParams(shape=(24, 24, 36)))
    local_view: LocalViewParams = field(default_factory=LocalViewParams)
    experience_map: ExperienceMapParams = field(default_factory=ExperienceMapParams)


#: the Rat-SLAM's tables of a config file, by name: the class of each
RUN_TABLES = {"ratslam": RatSlamParams, "odometry": OdometryParams, "neuron": NeuronParams,
              "memristor": MemristorParams, "neuron_mismatch": NeuronMismatch, "crossbar": CrossbarConfig, "pose_cells_xyz": PoseCellParams,
              "pose_cells_yaw": PoseCellParams, "local_view": LocalViewParams, "experience_map": ExperienceMapParams}


def ratslam_config_from_mapping(data: Mapping[str, Any], source: str = "config") -> RatSlamConfig:
    """A :class:`RatSlamConfig` from the Rat-SLAM tables of a parsed config file, each over
    its default (the tables of :data:`RUN_TABLES`); an unknown table or key is refused by name."""
    unknown = sorted(set(data) - set(RUN_TABLES))
    if unknown:
        raise ParameterError(f"{source}: unknown table [{unknown[0]}] (known: {', '.join(sorted(RUN_TABLES))}; "
                             f"the simulated flight's under [simulation]: {', '.join(sorted(SIM_TABLES))})")
    default = RatSlamConfig()
    kw = {}
    for name, cls in RUN_TABLES.items():
        if name in data:
            base = {f: getattr(getattr(default, name), f) for f in cls.__dataclass_fields__}
            table = data[name]
            if not isinstance(table, Mapping):
                raise InputError(f"{source}: [{name}] must be a table")
            merged = {**base, **table}  # unknown keys stay unknown and are named
            kw[name] = params_from_mapping(cls, merged, f"{source} [{name}]")
    return RatSlamConfig(**kw)


def simulation_config_for(config: RatSlamConfig | None = None) -> SimulationConfig:
    """The simulated flight a run needs: the default one, with the downward camera recorded
    unless the local view is set to the front camera and the odometry does not need it
    (``slam run --trajectory``, the benchmarks and the evaluation fly the same)."""
    cfg = config if config is not None else RatSlamConfig()
    sim = SimulationConfig()
    down = cfg.local_view.camera != "front" or cfg.odometry.source == "visual_inertial"
    return replace(sim, down_camera=replace(sim.down_camera, enabled=down))


def with_router(config: RatSlamConfig, router: str) -> RatSlamConfig:
    """``config`` with both networks' router set (``slam run --router``)."""
    return replace(config, pose_cells_xyz=replace(config.pose_cells_xyz, router=router),
                   pose_cells_yaw=replace(config.pose_cells_yaw, router=router))
