"""Datasets of a flight: the public names, gathered from the modules that implement them.

- :mod:`slam.simconfig`: :class:`SimulationConfig`, :func:`load_config`;
- :mod:`slam.dataset`: :class:`Dataset`, :class:`Frame`, :class:`GroundTruth` (in memory, no I/O);
- :mod:`slam.simulation`: :func:`simulate` (a flight through the simulated world);
- :mod:`slam.folder_io`: :func:`save_dataset`, :func:`load_dataset` (dataset folders);
- :mod:`slam.bag_io`: :class:`BagTopics`, :func:`read_bag` (ROS 1 bags of a Hector quadrotor);
- :mod:`slam.plots`: :func:`plot_trajectory`.

Example::

    ds = simulate("T1", seed=0)
    save_dataset(ds, "t1")
    assert load_dataset("t1").frames.shape == ds.frames.shape
"""

from __future__ import annotations

from .bag_io import BagTopics, read_bag
from .dataset import Dataset, Frame, GroundTruth
from .folder_io import FORMAT_VERSION, load_dataset, save_dataset
from .plots import plot_trajectory
from .simconfig import SimulationConfig, load_config, simulation_config_from_mapping
from .simulation import simulate

__all__ = [
    "SimulationConfig",
    "simulation_config_from_mapping",
    "load_config",
    "GroundTruth",
    "Frame",
    "Dataset",
    "simulate",
    "save_dataset",
    "load_dataset",
    "BagTopics",
    "read_bag",
    "plot_trajectory",
    "FORMAT_VERSION",
]
