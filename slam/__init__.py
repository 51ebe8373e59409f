"""memslam's algorithm layer: the simulated flight and the 4-DoF Rat-SLAM.

The flight: :mod:`slam.world`, :mod:`slam.trajectories`, :mod:`slam.sensors`,
:mod:`slam.simconfig` (its configuration), :mod:`slam.simulation`; a flight's data:
:mod:`slam.dataset`, :mod:`slam.folder_io`, :mod:`slam.bag_io` (gathered in :mod:`slam.datasets`).

A Rat-SLAM run (:func:`slam.ratslam.run_ratslam`): :mod:`slam.frame_source` feeds the frames
to :mod:`slam.loop` (the stages of a frame), which drives :mod:`slam.local_view`,
:mod:`slam.pose_cells`, :mod:`slam.experience_map`, :mod:`slam.heading` (with
:mod:`slam.gyro_bias`) and :mod:`slam.view_links`, on :mod:`slam.odometry`; it is configured
by :mod:`slam.run_config`, measured by :mod:`slam.run_metrics` and written by
:mod:`slam.run_writer`.

One config file for every command: :mod:`slam.config_file` (examples in ``slam/examples``).
Many runs: :mod:`slam.runs`, :mod:`slam.runstore`, :mod:`slam.stats`, :mod:`slam.sweep`,
:mod:`slam.compare` (against :mod:`slam.ekf`). The ``slam`` command: :mod:`slam.cli`,
:mod:`slam.cli_runs`, :mod:`slam.preflight`.

Uses :mod:`hwsim` only through ``hwsim`` and ``hwsim.support`` (and the public modules
hwsim's docstring names).
"""

__version__ = "0.1.0"
