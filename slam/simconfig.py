"""The configuration of a simulated flight: world, cameras, flight limits, sensor noise.

A config file sets it in ``[simulation.world]``, ``[simulation.camera]``,
``[simulation.down_camera]``, ``[simulation.flight]``, ``[simulation.imu]``, ``[simulation.gps]``,
``[simulation.altimeter]`` and ``simulation.ground_truth_rate_hz`` (:mod:`slam.config_file`: the
one file shape of every ``slam`` command); unknown tables and keys are errors that name them. A
dataset folder's ``dataset.toml`` carries the same tables under ``[config]``.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Mapping

from hwsim.support import ParameterError, check_field, params_from_mapping

from .sensors import AltimeterParams, GpsParams, ImuParams, SensorParams
from .trajectories import FlightParams
from .world import DOWN_CAMERA, FRONT_CAMERA, CameraParams, WorldParams

__all__ = ["SimulationConfig", "SIM_TABLES", "SIM_KEYS", "simulation_config_from_mapping", "load_config"]


@dataclass(frozen=True)
class SimulationConfig:
    """Everything a simulated flight depends on besides the trajectory and the seed.

    One field per table of :data:`SIM_TABLES`, and ``ground_truth_rate_hz`` (Hz; Hector's p3d
    plugin: 100). Both cameras are sampled at ``camera.rate_hz``; the down camera only when enabled.
    """

    world: WorldParams = WorldParams()
    camera: CameraParams = FRONT_CAMERA
    down_camera: CameraParams = DOWN_CAMERA
    flight: FlightParams = FlightParams()
    imu: ImuParams = ImuParams()
    gps: GpsParams = GpsParams()
    altimeter: AltimeterParams = AltimeterParams()
    ground_truth_rate_hz: float = 100.0

    def __post_init__(self) -> None:
        check_field(self, "ground_truth_rate_hz", positive=True, maximum=1e5)

    @property
    def sensors(self) -> SensorParams:
        return SensorParams(imu=self.imu, gps=self.gps, altimeter=self.altimeter)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"ground_truth_rate_hz": self.ground_truth_rate_hz}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "ground_truth_rate_hz":
                out[f.name] = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(value).items()}
        return out


#: the tables of a simulated flight, by name (``[simulation.NAME]`` in a config file)
SIM_TABLES = {"world": WorldParams, "camera": CameraParams, "down_camera": CameraParams,
              "flight": FlightParams, "imu": ImuParams, "gps": GpsParams, "altimeter": AltimeterParams}
#: the one key of a simulated flight that is not a table
SIM_KEYS = ("ground_truth_rate_hz",)


def simulation_config_from_mapping(data: Mapping[str, Any], source: str = "",
                                   base: SimulationConfig | None = None) -> SimulationConfig:
    """``base`` (default :class:`SimulationConfig`) with the tables of ``data`` laid over it,
    key by key; an unknown table or key is refused by name."""
    base = base if base is not None else SimulationConfig()
    where = f"{source}: " if source else ""
    unknown = sorted(set(data) - set(SIM_TABLES) - set(SIM_KEYS))
    if unknown:
        raise ParameterError(f"{where}unknown table [{unknown[0]}] of the simulated flight "
                             f"(known: {', '.join(sorted(SIM_TABLES))}, {', '.join(SIM_KEYS)})")
    kwargs: dict[str, Any] = {}
    for name, cls in SIM_TABLES.items():
        if name in data:
            table = data[name]
            if not isinstance(table, Mapping):
                raise ParameterError(f"{where}[{name}] must be a table, got {table!r}")
            # unknown keys stay in and are reported by name
            merged = {**asdict(getattr(base, name)), **table}
            kwargs[name] = params_from_mapping(cls, merged, f"{source} [{name}]" if source else f"[{name}]")
    if "ground_truth_rate_hz" in data:
        kwargs["ground_truth_rate_hz"] = data["ground_truth_rate_hz"]
    try:
        return replace(base, **kwargs)
    except (TypeError, ParameterError) as exc:  # ground_truth_rate_hz, or a value of the wrong type
        raise ParameterError(f"{where}{exc}") from None



def load_config(path: str | os.PathLike) -> SimulationConfig:
    """The simulated flight of a config file (any shape :func:`slam.config_file.read_config`
    reads, a ``dataset.toml`` too) over the default :class:`SimulationConfig`."""
    from .config_file import read_config

    return read_config(path).simulation_config()
