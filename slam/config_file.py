"""One config file for every ``slam`` command (``--config`` of simulate, run, compare, stats
and sweep), read by :func:`read_config` and written by :func:`config_text`.

Its tables: the Rat-SLAM's at the top (:data:`slam.run_config.RUN_TABLES`: ``[ratslam]``,
``[pose_cells_xyz]``, ...) and the simulated flight's under ``[simulation]``
(:data:`slam.simconfig.SIM_TABLES`: ``[simulation.imu]``, ..., and
``simulation.ground_truth_rate_hz``); ``slam/examples/*.toml`` are examples. Every command
reads and checks the whole file and takes what it uses: ``slam simulate`` the flight,
``slam run`` both (a ``--dataset``'s flight is recorded, so there only the Rat-SLAM's),
``slam compare``, ``stats`` and ``sweep`` both, for every run. Two older shapes read as the
same file: the flight's tables at the top (``[imu]``, as ``slam simulate`` took them) and a
dataset folder's ``dataset.toml`` (its ``[config]``: the flight it recorded).
``slam run`` writes the configuration it ran with as ``config.toml`` (:func:`config_text`);
``--config`` with it flies the same run again (docs/design.md#file-formats).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import tomli_w

from hwsim.support import MemslamError, ParameterError, load_toml_table

from .run_config import RUN_TABLES, RatSlamConfig, ratslam_config_from_mapping, simulation_config_for
from .simconfig import SIM_KEYS, SIM_TABLES, SimulationConfig, simulation_config_from_mapping

__all__ = ["SIMULATION", "ConfigFile", "split_config", "read_config", "config_tables", "config_text"]

#: the table that holds the simulated flight's tables
SIMULATION = "simulation"


@dataclass(frozen=True)
class ConfigFile:
    """A config file's tables as written, split: the Rat-SLAM's and the simulated flight's."""

    ratslam: dict[str, Any] = field(default_factory=dict)
    simulation: dict[str, Any] = field(default_factory=dict)
    source: str = "config"

    def ratslam_config(self) -> RatSlamConfig:
        """The Rat-SLAM's tables over the defaults."""
        return ratslam_config_from_mapping(self.ratslam, self.source)

    def simulation_config(self, base: SimulationConfig | None = None) -> SimulationConfig:
        """The flight's tables over ``base`` (default: :class:`SimulationConfig`; ``slam run``
        flies them over :func:`slam.run_config.simulation_config_for` its Rat-SLAM config)."""
        return simulation_config_from_mapping(self.simulation, self.source, base)

    def tables(self) -> dict[str, Any]:
        """The whole file in the one shape: the Rat-SLAM's tables and ``[simulation]``."""
        return {**self.ratslam, **({SIMULATION: self.simulation} if self.simulation else {})}


def split_config(data: Mapping[str, Any] | None, source: str = "config") -> tuple[dict, dict]:
    """A parsed config file's Rat-SLAM tables and its simulated flight's tables (any shape
    of the module docstring; unknown names are left for the two configs to refuse)."""
    data = dict(data or {})
    if "dataset" in data and "config" in data:   # a dataset.toml: the flight it recorded
        data = {k: v for k, v in data["config"].items()} if isinstance(data["config"], Mapping) else {}
    sim = data.pop(SIMULATION, {})
    if not isinstance(sim, Mapping):
        raise ParameterError(f"{source}: simulation = {sim!r}: [simulation] must hold tables such as "
                             "[simulation.imu]")
    sim = dict(sim)
    for key, value in sim.items():
        if not isinstance(value, Mapping) and key not in SIM_KEYS:
            raise ParameterError(f"{source}: [simulation] {key} = {value!r}: expected a table such as "
                                 "[simulation.imu]")
    for key in [k for k in data if k in SIM_TABLES or k in SIM_KEYS]:   # the flight's tables at the top
        if key in sim:
            raise ParameterError(f"{source}: [{key}] and [simulation.{key}] both set the flight: "
                                 f"keep [simulation.{key}]")
        sim[key] = data.pop(key)
    return data, sim


def read_config(path: str | os.PathLike) -> ConfigFile:
    """The config file at ``path``, split and checked: every table and key of both parts is
    known and valid (a one-line error naming the file, the table and the key)."""
    source = str(path)
    ratslam, sim = split_config(load_toml_table(path), source)
    out = ConfigFile(ratslam, sim, source)
    try:
        cfg = out.ratslam_config()
        out.simulation_config(simulation_config_for(cfg))
    except MemslamError:
        raise
    except (TypeError, ValueError) as exc:   # a value of the wrong type deep in a class
        raise ParameterError(f"{source}: {exc}") from None
    return out


def config_tables(config: RatSlamConfig, simulation: SimulationConfig | None = None) -> dict[str, Any]:
    """Every table of a resolved configuration (all keys, defaults included), in the one
    shape: what ``slam run`` ran with."""
    out: dict[str, Any] = {name: asdict(getattr(config, name)) for name in RUN_TABLES}
    if simulation is not None:
        out[SIMULATION] = simulation.to_dict()
    return out


def config_text(tables: Mapping[str, Any], comment: str = "") -> str:
    """``tables`` (e.g. :func:`config_tables`) as a TOML document that :func:`read_config`
    reads back to the same values, each float to the last digit; ``comment`` lines first."""
    head = "".join(f"# {line}".rstrip() + "\n" for line in comment.splitlines())
    return head + ("\n" if head else "") + tomli_w.dumps(tables)
