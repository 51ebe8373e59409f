"""The input-checking layer of each ``slam`` command, run before any work.

``check_<command>(args)`` reads every input (configs, trajectories, dataset folders) as
what it should be, checks the output paths (:mod:`hwsim.support`), estimates the memory,
disk and time of the request from its sizes and refuses it with the estimate when it is
beyond the machine or a ``--max-*`` limit. It returns what it loaded, so that the work
reads nothing twice. Errors are one line and name the input.

The estimates use rates measured on the project's 2-core machine (docs/measurements.md):
rendering about 1e7 pixels/s, the pose cells about 1.5 ns per recurrent weight and frame,
and about 110 bytes of memory per recurrent weight (``slam run`` T1: 1.1 GB).
"""

from __future__ import annotations

import argparse
import math
import os
import re
from pathlib import Path
from typing import Any

from hwsim.support import (check_disk, check_input_file, check_memory, check_not_input, check_output_file,
                           check_output_folder, check_time, resolved)
from hwsim.guard import shown_value

from .errors import InputError

__all__ = ["flight_budget", "network_budget", "check_simulate", "check_run", "check_compare", "check_stats",
           "check_sweep", "check_results_folder", "RENDER_PIXELS_PER_S", "POSE_CELL_S_PER_WEIGHT_FRAME",
           "BYTES_PER_WEIGHT"]

RENDER_PIXELS_PER_S = 1e7
POSE_CELL_S_PER_WEIGHT_FRAME = 1.5e-9
BYTES_PER_WEIGHT = 110
PNG_BYTES_PER_PIXEL = 0.6      # the 8-bit frames of the procedural world compress to about this
STREAM_BYTES_PER_SAMPLE = 400  # a sample of a 100 Hz stream: the arrays, its CSV line, temporaries
RUN_RECORD_BYTES = 4096        # a run's record in runs.jsonl and in memory
#: the most cells a pose-cell network may have before its budget is estimated (1e12 cells of
#: 27 weights each are 3 PB of weights: beyond any machine, and within a float's integers)
MAX_CELLS = 10**12
#: the most runs one command plans (each is checked before the first starts): 1e5 runs
#: of 30 s each are 35 days of one core
MAX_RUNS = 100_000


def flight_budget(duration_s: float, sim) -> tuple[int, float, float, float]:
    """(frames, memory bytes, dataset bytes on disk, seconds) of a simulated flight."""
    frames = int(math.floor(duration_s * sim.camera.rate_hz)) + 1
    pixels = sim.camera.width_px * sim.camera.height_px
    if sim.down_camera.enabled:
        pixels += sim.down_camera.width_px * sim.down_camera.height_px
    samples = duration_s * (sim.imu.rate_hz + sim.gps.rate_hz + sim.altimeter.rate_hz + sim.ground_truth_rate_hz
                            + sim.camera.rate_hz)
    memory = frames * pixels + samples * STREAM_BYTES_PER_SAMPLE
    disk = frames * pixels * PNG_BYTES_PER_PIXEL + samples * 120
    return frames, memory, disk, frames * pixels / RENDER_PIXELS_PER_S


def network_budget(config, frames: int = 1, source: str | None = None) -> tuple[float, float]:
    """(memory bytes, seconds per frame) of a Rat-SLAM config over ``frames`` frames: the two
    pose-cell networks (their weights, the decoded poses they keep) and the local view's
    templates (at most one per frame) and sampling grid. ``source``: the config file, named
    in an error."""
    weights = 0
    memory = 0.0
    for name in ("pose_cells_xyz", "pose_cells_yaw"):
        p = getattr(config, name)
        cells = math.prod(p.shape)
        if cells > MAX_CELLS:   # an integer beyond a float (a TOML value of 400 digits) is said so, not raised
            raise InputError(f"{source + ' ' if source else ''}[{name}] shape = {shown_value(str(list(p.shape)))}: {shown_value(str(cells), 20)} cells, "
                             f"more than the {MAX_CELLS:.0e} any machine holds")
        weights += cells * (2 * p.kernel_radius_cells + 1) ** 3
        memory += 2 * 8 * 3 * float(p.decode_steps)
    lv = config.local_view
    ring = float(lv.ring_count) * float(lv.bearing_count)
    memory += frames * 8 * (ring + float(lv.profile_width_px)) + 4 * 8 * ring * float(lv.ring_samples) ** 2
    return weights * BYTES_PER_WEIGHT + memory, weights * POSE_CELL_S_PER_WEIGHT_FRAME


def _check_trajectory_file(trajectory: Any) -> None:
    """A trajectory given as a path is a regular file (checked with ``os.stat``: a FIFO is
    refused, never opened); a built-in name (T1, laps, ...) wins over a file of that name."""
    from .trajectories import TRAJECTORY_NAMES, evaluation_flights

    text = str(trajectory)
    if os.path.lexists(text) and text.upper() not in TRAJECTORY_NAMES and text.lower() not in evaluation_flights():
        check_input_file(text, "trajectory file")


def _load_flight(trajectory: str, sim):
    from .trajectories import load_trajectory

    _check_trajectory_file(trajectory)
    return load_trajectory(trajectory, sim.flight)


#: a trajectory file this large is sized from its two ends before it is read whole
_SPAN_FROM_BYTES = 2**20
_END_BYTES = 4096
#: the share of the span from the file's ends that the early budget prices: it refuses only
#: what the exact budget (after the whole file is read) refuses too
_SPAN_SHARE = 0.9


def _stamp_s(lines) -> float | None:
    """The time (s) of the first data line among ``lines`` (bytes): float seconds, or the
    integer nanoseconds of EuRoC (from 1e12); None where the unit is not plain."""
    for raw in lines:
        line = raw.decode("utf-8", "replace").strip()
        if not line or line.startswith("#"):
            continue
        token = re.split(r"[,\s]+", line)[0]
        if re.fullmatch(r"[+-]?\d+", token):   # integers: s or ns by the file's steps: only ns from 1e12 is sure
            return int(token) / 1e9 if len(token) >= 13 else None
        try:
            value = float(token)
        except ValueError:
            continue   # a header line
        return value if math.isfinite(value) else None
    return None


def span_from_ends(trajectory: Any) -> float | None:
    """The time (s) from a large trajectory file's first data line to its last, read from its
    two ends only: a flight of hours (10^6 lines) is refused by its budget before it is parsed.
    None for a built-in flight, a small file, or stamps whose unit is not plain."""
    text = str(trajectory)
    if not os.path.isfile(text):
        return None
    with open(text, "rb") as fh:
        size = fh.seek(0, os.SEEK_END)
        if size < _SPAN_FROM_BYTES:
            return None
        fh.seek(0)
        head = fh.read(_END_BYTES).splitlines()[:-1]   # the last piece may be cut
        fh.seek(size - _END_BYTES)
        tail = fh.read(_END_BYTES).splitlines()[1:]     # the first piece may be cut
    first, last = _stamp_s(head), _stamp_s(reversed(tail))
    return last - first if first is not None and last is not None and last > first else None


def _flight_budget(duration_s: float, sim, what: str, args: argparse.Namespace, config=None,
                   out: Path | None = None) -> None:
    """The memory, disk and time of a flight of ``duration_s`` (and of the run on it) checked."""
    frames, memory, disk, seconds = flight_budget(duration_s, sim)
    if config is not None:
        net_memory, per_frame = network_budget(config, frames, getattr(args, "config", None))
        memory += net_memory
        seconds += frames * per_frame
    check_memory(memory, f"{what} ({frames} frames)", args.max_memory_gb)
    if out is not None:
        check_disk(disk, out.parent if str(out.parent) else ".", what)
    check_time(seconds, f"{what} ({frames} frames)", args.max_hours)


def _check_flight(trajectory: str, sim, what: str, args: argparse.Namespace, config=None,
                  out: Path | None = None) -> Any:
    """The trajectory loaded, and the flight's (and the run's) budget checked: first from the
    span of a large file's ends (:func:`span_from_ends`), then from the flight read."""
    _check_trajectory_file(trajectory)
    span = span_from_ends(trajectory)
    if span is not None:
        _flight_budget(span * _SPAN_SHARE, sim, what, args, config)
    traj = _load_flight(trajectory, sim)
    _flight_budget(traj.duration_s, sim, what, args, config, out)
    return traj


def _inputs(args: argparse.Namespace) -> list[tuple[str, Any]]:
    """The input paths of a slam command (flag, path), for :func:`hwsim.guard.check_not_input`
    (a trajectory named T1..T6 names no file and is passed over)."""
    return [(flag, getattr(args, name, None)) for flag, name in
            (("--trajectory", "trajectory"), ("--dataset", "dataset"), ("--config", "config"))]


def _seed(value: int) -> None:
    if value < 0:
        raise InputError(f"--seed must be >= 0, got {value}")


def check_simulate(args: argparse.Namespace):
    """``slam simulate``: (config, plot path or None); the flight's budget checked."""
    from .config_file import ConfigFile, read_config

    if args.out is None and args.plot is None:
        raise InputError("nothing to do: give --out DIR (a dataset folder) and/or --plot [PNG]")
    out = Path(args.out) if args.out is not None else None
    inputs = _inputs(args)
    if out is not None:
        check_not_input(out, inputs, what="dataset folder", folder=True)
        check_output_folder(out, force=args.force, what="dataset folder")
    config = (read_config(args.config) if args.config is not None else ConfigFile()).simulation_config()
    if not config.camera.enabled:
        raise InputError(f"{args.config} [simulation.camera]: enabled = false: the front camera gives the frames "
                         "and cannot be disabled (set [simulation.down_camera] enabled = true to record the down "
                         "camera too)")
    if out is not None:
        traj = _check_flight(args.trajectory, config, f"slam simulate {args.trajectory}", args, out=out)
    else:
        traj = _load_flight(args.trajectory, config)
        samples = traj.duration_s * config.ground_truth_rate_hz
        check_memory(samples * STREAM_BYTES_PER_SAMPLE, f"the ground truth of {args.trajectory}", args.max_memory_gb)
    plot = None
    if args.plot is not None:
        if args.plot:
            check_not_input(args.plot, inputs, what="PNG figure")
            plot = check_output_file(args.plot, force=args.force, suffixes=(".png",), what="PNG figure")
        elif out is None:
            plot = check_output_file(f"{traj.name}_trajectory.png", force=args.force, what="PNG figure")
        else:
            plot = out / "trajectory.png"   # inside the new folder
        if out is not None and resolved(plot).parent == resolved(out).parent and plot.name == out.name:
            raise InputError(f"{plot}: the figure and the dataset folder have the same name")
    return config, plot


def check_run(args: argparse.Namespace):
    """``slam run``: (Rat-SLAM config, the simulated flight's config or None, dataset or
    None): a ``--dataset`` folder is read here, in full (its flight is recorded: the
    config file's ``[simulation]`` does not apply); ``--router`` is applied."""
    from .config_file import ConfigFile, read_config
    from .folder_io import load_dataset
    from .run_config import simulation_config_for, with_router

    if args.dataset and args.trajectory:
        raise InputError(f"give --trajectory or --dataset, not both: --trajectory {args.trajectory} and "
                         f"--dataset {args.dataset} name two flights")
    if not args.dataset and not args.trajectory:
        raise InputError("give --trajectory T1..T6|FILE or --dataset DIR")
    check_not_input(args.out, _inputs(args), what="run folder", folder=True)
    out = check_output_folder(args.out, force=args.force, what="run folder")
    tables = read_config(args.config) if args.config else ConfigFile()
    config = tables.ratslam_config()
    if args.router:
        config = with_router(config, args.router)
    if args.dataset:
        net_memory, per_frame = network_budget(config, source=args.config)
        check_memory(net_memory, f"{args.config or 'the default config'}: its pose cells and local view",
                     args.max_memory_gb)
        ds = load_dataset(args.dataset, progress=not args.no_progress, max_memory_gb=args.max_memory_gb)
        net_memory, per_frame = network_budget(config, len(ds), args.config)
        check_memory(net_memory + ds.frames.nbytes * (1 + (ds.down_frames is not None)),
                     f"slam run on {args.dataset} ({len(ds)} frames)", args.max_memory_gb)
        check_time(len(ds) * per_frame, f"slam run on {args.dataset} ({len(ds)} frames)", args.max_hours)
        return config, None, ds
    sim = tables.simulation_config(simulation_config_for(config))
    _check_flight(args.trajectory, sim, f"slam run {args.trajectory}", args, config)
    return config, sim, None


def _config_tables(path) -> dict | None:
    """A ``--config`` file's tables in the one shape (:func:`slam.config_file.read_config`:
    every table and key checked, errors naming the file); None without one."""
    from .config_file import read_config

    return read_config(path).tables() if path else None


def _run_plan(params_list: list[dict], early=None) -> list[tuple[dict, Any, Any]]:
    """Every run checked as ``slam.runs.check_params`` does, with its Rat-SLAM and flight configs.

    ``early(plan, durations)``: the budget of the plan, called with the spans of the large
    trajectory files (:func:`span_from_ends`) before ``check_params`` reads them whole.
    """
    from .runs import check_params, normalise_params

    spans = {}
    for trajectory in {str(p.get("trajectory")) for p in params_list if isinstance(p, dict)}:
        _check_trajectory_file(trajectory)
        spans[trajectory] = span_from_ends(trajectory)
    if early is not None and any(s is not None for s in spans.values()):
        plan = _with_configs([normalise_params(p) for p in params_list])
        early(plan, {(p["trajectory"], sim.flight): spans[str(p["trajectory"])] * _SPAN_SHARE
                     for p, _, sim in plan if spans.get(str(p["trajectory"])) is not None})
    return _with_configs(check_params(params_list))


def _with_configs(plist: list[dict]) -> list[tuple[dict, Any, Any]]:
    """Each run with its Rat-SLAM and flight configs (built once per distinct config)."""
    from .runs import ratslam_config, simulation_config
    from .runstore import run_id

    configs: dict[str, tuple[Any, Any]] = {}
    out = []
    for p in plist:
        key = run_id({"c": p["config"], "s": p["simulation"], "n": p["noise_scale"]})
        if key not in configs:
            cfg = ratslam_config(p)
            configs[key] = (cfg, simulation_config(p, cfg))
        out.append((p, *configs[key]))
    return out


def check_compare(args: argparse.Namespace) -> dict | None:
    """``slam compare``: the config's tables; the flight and the run checked and sized."""
    from .config_file import split_config
    from .runs import normalise_params

    _seed(args.seed)
    check_not_input(args.out, _inputs(args), what="compare folder", folder=True)
    out = check_output_folder(args.out, force=args.force, what="compare folder")
    tables = _config_tables(args.config)
    cfg_tables, sim_tables = split_config(tables)
    params = normalise_params({"trajectory": args.trajectory, "seed": args.seed, "config": cfg_tables,
                               "simulation": sim_tables})
    what = f"slam compare {args.trajectory}"

    def early(plan, durations):
        [(p, cfg, sim)] = plan
        if (p["trajectory"], sim.flight) in durations:
            _flight_budget(durations[p["trajectory"], sim.flight], sim, what, args, cfg)
    [(_, cfg, sim)] = _run_plan([params], early)
    _check_flight(args.trajectory, sim, f"slam compare {args.trajectory}", args, cfg, out=out)
    return tables


def check_results_folder(path: str | os.PathLike) -> Path:
    """A results folder of ``slam stats`` / ``slam sweep``: new, empty, or one memslam
    wrote (a ``.memslam`` marker or a ``runs.jsonl``): it is resumed, never replaced."""
    from hwsim.support import is_memslam_folder, probe_writable

    from .runstore import RECORDS_FILE

    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{p}: folder {parent} does not exist" if not parent.exists()
                         else f"{p}: {parent} is a file, not a folder")
    if p.exists() and not p.is_dir():
        raise InputError(f"{p}: exists and is not a folder")
    if p.is_dir() and any(p.iterdir()) and not (is_memslam_folder(p) or (p / RECORDS_FILE).is_file()):
        raise InputError(f"{p}: folder is not empty and is not a results folder of slam stats or slam sweep "
                         "(no .memslam or runs.jsonl in it): choose a new or empty folder")
    probe_writable(p if p.is_dir() else parent, str(p))
    return p


def _runs_budget(plan: list[tuple[dict, Any, Any]], args: argparse.Namespace, what: str,
                 durations: dict[tuple[str, Any], float] | None = None) -> None:
    """Memory of the workers and of the plan, disk of the records, time of the runs
    (``durations``: the flights' durations known already, by trajectory and flight)."""
    durations = {} if durations is None else dict(durations)
    biggest_memory = total_s = 0.0
    most_frames = 0
    for p, cfg, sim in plan:
        key = (p["trajectory"], sim.flight)
        if key not in durations:
            durations[key] = _load_flight(p["trajectory"], sim).duration_s
        frames, flight_memory, _, flight_s = flight_budget(durations[key] * p["flight_fraction"], sim)
        net_memory, per_frame = network_budget(cfg, frames, args.config)
        biggest_memory = max(biggest_memory, flight_memory + net_memory)
        total_s += flight_s + frames * per_frame
        most_frames = max(most_frames, frames)
    local = args.scheduler is None
    workers = (args.workers if args.workers is not None else (os.cpu_count() or 1)) if local else 0
    parallel = max(1, min(workers, os.cpu_count() or 1)) if local else 1
    check_memory(max(workers, 1) * biggest_memory + len(plan) * RUN_RECORD_BYTES,
                 f"{what} ({max(workers, 1)} worker(s) of one run each)" if local else what, args.max_memory_gb)
    check_disk(len(plan) * RUN_RECORD_BYTES * 2, Path(args.out).parent if str(Path(args.out).parent) else ".", what)
    check_time(total_s / parallel, f"{what} ({len(plan)} runs of up to {most_frames} frames)", args.max_hours)


def check_stats(args: argparse.Namespace) -> dict | None:
    """``slam stats``: the plan of runs checked and sized, the results folder usable."""
    from .config_file import split_config
    from .stats import stats_params

    if args.reference is not None and not math.isfinite(args.reference):
        raise InputError(f"--reference must be a finite number, got {args.reference!r}")
    tables = _config_tables(args.config)
    cfg_tables, sim_tables = split_config(tables)
    if args.runs > MAX_RUNS:
        raise InputError(f"--runs {args.runs}: more than {MAX_RUNS} runs in one command")
    what = f"slam stats -t {args.trajectory} --runs {args.runs}"
    plan = _run_plan(stats_params(args.trajectory, args.runs, args.seed0, cfg_tables, sim_tables),
                     lambda early, durations: _runs_budget(early, args, what, durations))
    check_not_input(args.out, _inputs(args), what="results folder")
    check_results_folder(args.out)
    _runs_budget(plan, args, what)
    return tables


def _check_axis(axis) -> None:
    """A config or simulation axis names a table and a key that exist (worded as --axis)."""
    import dataclasses

    from .run_config import RUN_TABLES
    from .simconfig import SIM_TABLES

    if axis.kind == "dataset":
        return
    tables = RUN_TABLES if axis.kind == "config" else SIM_TABLES
    table, key = axis.path
    if table not in tables:
        raise InputError(f"--axis {axis.name}: unknown table [{table}] (known: {', '.join(sorted(tables))})")
    keys = sorted(f.name for f in dataclasses.fields(tables[table]))
    if key not in keys:
        raise InputError(f"--axis {axis.name}: unknown key {key!r} of [{table}] (known: {', '.join(keys)})")


def check_sweep(args: argparse.Namespace) -> dict | None:
    """``slam sweep``: axis, values, profiles and every run of the grid checked and sized."""
    from hwsim import load_profile

    from .sweep import parse_axis, parse_values, sweep_params

    if not args.break_factor > 1:
        raise InputError(f"--break-factor must be a number > 1, got {args.break_factor!r}")
    for name in args.profile or ["memristive-paper"]:
        load_profile(name)
    tables = _config_tables(args.config)
    axis = parse_axis(args.axis)
    _check_axis(axis)
    values = parse_values(args.values)
    if len(values) * args.seeds > MAX_RUNS:
        raise InputError(f"--values x --seeds: {len(values)} x {args.seeds} runs, more than {MAX_RUNS} in one command")
    all_runs, _, _ = sweep_params(axis, values, args.seeds, args.trajectory, args.seed0, tables)
    what = f"slam sweep -t {args.trajectory} --axis {args.axis}"
    plan = _run_plan(all_runs, lambda early, durations: _runs_budget(early, args, what, durations))
    check_not_input(args.out, _inputs(args) + [("--profile", name) for name in args.profile or []],
                    what="results folder")
    check_results_folder(args.out)
    _runs_budget(plan, args, what)
    return tables

