"""The ``slam`` command (thin adapter over the slam library): its parsers, and the
``simulate`` and ``run`` commands (``compare``, ``stats``, ``sweep``: :mod:`slam.cli_runs`)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from hwsim.support import Parser, add_budget_options, integer, number, run_command

from .cli_runs import cmd_compare, cmd_stats, cmd_sweep

#: the ``--config`` of every command: one file shape (slam.config_file)
CONFIG_HELP = ("config file: the Rat-SLAM's tables ([ratslam] [pose_cells_xyz] [local_view] ...) and the "
               "simulated flight's ([simulation.imu] [simulation.camera] ...); examples in slam/examples/")


def add_flight_options(p: argparse.ArgumentParser, required: bool = True, seed: bool = True) -> None:
    """``--trajectory`` (and ``--seed``): the flight of every command."""
    p.add_argument("--trajectory", "-t", required=required, metavar="NAME|FILE",
                   help="T1..T6, a revisiting flight of slam/flights (laps, crossing, ...), or a TUM "
                        "(.txt/.tum) or EuRoC (.csv) ground-truth file")
    if seed:
        p.add_argument("--seed", type=integer(minimum=0), default=0,
                       help="random seed of the simulated flight (world jitter, sensor noise); default 0")


def add_config_option(p: argparse.ArgumentParser, note: str = "") -> None:
    """``--config``: the one config file (:data:`CONFIG_HELP`, and what the command takes of it)."""
    p.add_argument("--config", "-c", metavar="TOML", help=CONFIG_HELP + note)


def add_run_options(p: argparse.ArgumentParser, replaces: str | None = None) -> None:
    """``--force`` (when the command ``replaces`` an output), ``--no-progress``, and the budget."""
    if replaces is not None:
        p.add_argument("--force", action="store_true", help=f"replace {replaces}")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_budget_options(p)


def add_cluster_options(p: argparse.ArgumentParser) -> None:
    """The options of ``slam stats`` and ``slam sweep``: the results folder, where the runs
    go (Dask), the first seed, the config file."""
    p.add_argument("--out", "-o", required=True, metavar="DIR", help="results folder (created; reused to resume)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=integer(minimum=0), metavar="N",
                   help="worker processes of a local Dask cluster (default: one per core; 0: run here, serially)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--connect-timeout-s", type=number(positive=True, maximum=3600), default=10.0,
                   help="to reach --scheduler; default 10")
    p.add_argument("--seed0", type=integer(minimum=0), default=0, help="seed of the first repetition; default 0")
    add_config_option(p)
    add_run_options(p)


def _cmd_simulate(args: argparse.Namespace) -> int:
    """``slam simulate``: fly a trajectory, write a dataset folder and/or a figure."""
    from .folder_io import save_dataset
    from .plots import plot_trajectory
    from .preflight import check_simulate
    from .simulation import simulate
    from .trajectories import flight_statistics, load_trajectory

    config, plot_path = check_simulate(args)   # every input, the outputs and the budget, before any work
    out = Path(args.out) if args.out is not None else None
    progress = not args.no_progress

    if out is not None:
        ds = simulate(args.trajectory, args.seed, config, progress=progress)
        save_dataset(ds, out, overwrite=args.force, progress=progress)
        name, t, pos, yaw = ds.name, ds.ground_truth.t_s, ds.ground_truth.position_xyz_m, ds.ground_truth.yaw_rad
        counts = (f"{len(ds)} frames {ds.frames.shape[2]}x{ds.frames.shape[1]}"
                  f"{' + down camera' if ds.down_frames is not None else ''}, {ds.imu.t_s.size} IMU, "
                  f"{ds.gps.t_s.size} GPS, {t.size} ground-truth poses")
    else:
        traj = load_trajectory(args.trajectory, config.flight)
        st = traj.resample(config.ground_truth_rate_hz)
        name, t, pos, yaw = traj.name, st.t_s, st.position_xyz_m, st.yaw_rad
        counts = f"{t.size} ground-truth poses"
    stats = flight_statistics(t, pos, yaw)
    print(f"{name}: {stats.duration_s:.1f} s, {counts}")
    print(f"  path {stats.path_length_m:.1f} m, max speed {stats.max_speed_m_s:.2f} m/s, "
          f"max yaw rate {math.degrees(stats.max_yaw_rate_rad_s):.1f} deg/s, "
          f"end {stats.end_from_launch_m:.2f} m from launch, max altitude {stats.max_altitude_m:.1f} m")
    if out is not None:
        print(f"wrote {out}")
    if plot_path is not None:
        plot_trajectory(plot_path, pos, title=f"{name} (seed {args.seed})" if out is not None else name)
        print(f"wrote {plot_path}")
    return 0


def _simulate_options(p: argparse.ArgumentParser) -> None:
    add_flight_options(p)
    p.add_argument("--out", "-o", metavar="DIR", help="dataset folder to write")
    add_config_option(p, " (the flight's [simulation.*] tables are flown; a dataset.toml works too)")
    p.add_argument("--plot", nargs="?", const="", default=None, metavar="PNG",
                   help="also write a figure of the trajectory (3-D, x-y, x-z); "
                        "default DIR/trajectory.png, or NAME_trajectory.png without --out")
    add_run_options(p, "a dataset folder (one memslam wrote) or figure")


def check_fmu_methods(config) -> None:
    """``slam run --backend fmu``: both networks' integrators must be ones the tile FMU's C
    code has (hwsim.fmu.FMU_METHODS; not "series"), said before anything is built or flown."""
    from hwsim.fmu import FMU_METHODS
    from hwsim.support import ParameterError

    for name in ("pose_cells_xyz", "pose_cells_yaw"):
        method = getattr(config, name).method
        if method not in FMU_METHODS:
            raise ParameterError(f"[{name}] method = {method!r}: the tile FMU (--backend fmu) has "
                                 f"{', '.join(FMU_METHODS)}")


def _run_config_toml(args: argparse.Namespace, config, sim) -> str:
    """config.toml of ``slam run``: every table it ran with, the flight's too (none for a
    ``--dataset``, whose flight is recorded), headed by the command that flies it again."""
    from .config_file import config_tables, config_text

    flight = f"--dataset {args.dataset}" if sim is None else f"--trajectory {args.trajectory} --seed {args.seed}"
    flight += "" if args.backend == "behavioural" else f" --backend {args.backend}"
    return config_text(config_tables(config, sim), f"memslam: the configuration `slam run {flight}` ran with, "
                       f"every key.\n`slam run --config config.toml {flight}` flies the same run.")


def _cmd_run(args: argparse.Namespace) -> int:
    """``slam run``: Rat-SLAM on a simulated flight or a dataset folder; write the outputs."""
    from hwsim.fmu import population_factory

    from .preflight import check_run
    from .ratslam import run_ratslam, write_run
    from .simulation import simulate

    config, sim, ds = check_run(args)   # a --dataset folder is read (and verified) here
    if args.backend == "fmu":
        check_fmu_methods(config)
    population = population_factory(args.backend)   # an FMU that cannot be built fails before the flight
    out = Path(args.out)
    progress = not args.no_progress
    if ds is None:
        ds = simulate(args.trajectory, args.seed, sim, progress=progress)
    result = run_ratslam(ds, config, progress=progress, population=population)
    write_run(result, out, overwrite=args.force, plot=not args.no_plot, config_toml=_run_config_toml(args, config, sim))
    m = result.metrics
    print(f"{m['trajectory']}: {m['frames']} frames, {m['flight_time_s']:.1f} s of flight in "
          f"{m['wall_time_s']:.1f} s ({m['real_time_factor']:.2f}x real time)")
    print(f"  RMSE {m['rmse_m']:.3f} m (odometry {m['odometry_rmse_m']:.3f} m), "
          f"{m['experiences']} experiences, {m['loop_closures']} loop closures")
    print(f"  {result.counters.spike_line()}")
    print(f"wrote {out}")
    return 0


def _run_options(p: argparse.ArgumentParser) -> None:
    add_flight_options(p, required=False)
    p.add_argument("--dataset", "-d", metavar="DIR", help="a dataset folder written by `slam simulate`")
    add_config_option(p, " (a --dataset's flight is recorded: [simulation.*] does not apply to it)")
    p.add_argument("--out", "-o", required=True, metavar="DIR", help="output folder")
    p.add_argument("--backend", choices=("behavioural", "fmu"), default="behavioural",
                   help="the pose cells' neurons: behavioural (MLIFPopulation, default) or fmu (the MLIF "
                        "tile FMUs through fmpy, built with CMake and the C compiler)")
    p.add_argument("--router", choices=("float", "rtl"),
                   help="the path-integration router and event counters of both networks: float (float64, "
                        "default) or rtl (the event_router's fixed-point words and the event_counter "
                        "registers, hwsim.rtl; overrides [pose_cells_*] router)")
    p.add_argument("--no-plot", action="store_true", help="skip trajectory.png")
    add_run_options(p, "an output folder (one memslam wrote)")


def _compare_options(p: argparse.ArgumentParser) -> None:
    add_flight_options(p)
    add_config_option(p)
    p.add_argument("--out", "-o", required=True, metavar="DIR", help="output folder")
    add_run_options(p, "an output folder (one memslam wrote)")


def _stats_options(p: argparse.ArgumentParser) -> None:
    add_flight_options(p, seed=False)
    p.add_argument("--runs", "-n", type=integer(minimum=1), required=True, help="number of repetitions")
    p.add_argument("--reference", type=number(), metavar="M",
                   help="mean RMSE (m) the t-test compares with; default the paper's mean (T3, T4)")
    add_cluster_options(p)


def _sweep_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--axis", "-a", required=True, metavar="NAME",
                   help="TABLE.KEY (e.g. pose_cells_xyz.exc_current_a), simulation.TABLE.KEY, "
                        "noise_scale or flight_fraction")
    p.add_argument("--values", "-v", required=True, metavar="V1,V2,...", help="the grid, TOML literals")
    p.add_argument("--seeds", type=integer(minimum=1), required=True, help="seeds per value")
    add_flight_options(p, seed=False)
    p.add_argument("--profile", action="append", metavar="NAME|TOML",
                   help="hardware profile of the energy (repeatable; default memristive-paper)")
    p.add_argument("--break-factor", type=number(positive=True), default=2.0,
                   help="the SLAM breaks where the median RMSE exceeds this times the nominal's; default 2")
    p.add_argument("--min-precision", type=number(nonneg=True), default=0.8,
                   help="it breaks where the median closure precision falls below this; default 0.8")
    p.add_argument("--min-recall-fraction", type=number(nonneg=True), default=0.5,
                   help="and where the median closure recall falls below this times the nominal's; default 0.5")
    add_cluster_options(p)


#: the subcommands: name, what it runs, its one-line help, its description, its options
COMMANDS = (
    ("simulate", _cmd_simulate, "fly a trajectory in the simulated world; write a dataset folder",
     "Fly one of the paper's trajectories (T1..T6) or a replayed TUM/EuRoC ground truth in the procedural "
     "world, with Hector-quadrotor sensor noise, and write a dataset folder (PNG frames, CSV sensors, TUM "
     "ground truth).", _simulate_options),
    ("run", _cmd_run, "4-DoF Rat-SLAM on the memristive pose cells; write estimate, metrics, counters",
     "Run the Rat-SLAM (local view, two PC-MLIF networks, experience map) on a simulated flight or a dataset "
     "folder and write estimate.tum, groundtruth.tum, odometry.tum, experience_map.csv, metrics.json, "
     "counters.json, trajectory.png and config.toml (the configuration it ran with: --config config.toml "
     "flies it again).", _run_options),
    ("compare", cmd_compare, "Rat-SLAM against a GPS+IMU EKF on the same flight (Table 3)",
     "Simulate one flight, run the Rat-SLAM and the EKF (GPS position and velocity, IMU accelerometer and "
     "gyroscope) on it, and write both estimates (TUM), table3.csv beside the paper's numbers and "
     "compare.png (3-D, x-y, x-z).", _compare_options),
    ("stats", cmd_stats, "repeat a flight with independent seeds through Dask; Tables 1-2 and box plot",
     "Fly a trajectory --runs times with seeds seed0, seed0+1, ... (each run on a Dask worker), append every "
     "finished run to DIR/runs.jsonl at once, and write DIR/runs.parquet, table1.csv, table2.csv and "
     "boxplot.png. Running the same command again skips the finished runs.", _stats_options),
    ("sweep", cmd_sweep, "robustness: RMSE, loop closures and energy against one parameter",
     "Fly a trajectory with --seeds seeds at every value of one axis (a Rat-SLAM config key TABLE.KEY, "
     "simulation.TABLE.KEY, noise_scale or flight_fraction) through Dask, into the same resumable results "
     "folder as `slam stats`, and plot RMSE, loop closures and energy against the axis with the point where "
     "the SLAM breaks (median RMSE above --break-factor times the nominal's) marked.", _sweep_options),
)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="slam", description="memslam: simulated flights and Rat-SLAM")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, func, help_, description, options in COMMANDS:
        p = sub.add_parser(name, help=help_, description=description)
        options(p)
        p.set_defaults(func=func)
    return parser


def main(argv: list[str] | None = None) -> int:
    return run_command(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
