"""Evaluation of the Rat-SLAM: the paper's six trajectories and memslam's revisiting flights
over several seeds, as one table (not a test; ``make evaluate``).

    .venv/bin/python benchmarks/evaluate_slam.py [--flights T1 ... laps_hover] [--seeds 0 1 2 3 4]
        [--sources visual_inertial] [--workers 2] [--out reports/slam] [--fresh]
        [--config FILE.toml] [--noise-scale S]

Each run simulates the flight (default world, Hector's noise, the down camera the local
view uses), runs :func:`slam.ratslam.run_ratslam` with the default configuration except
``[odometry] source``, and keeps its metrics in OUT/runs/<flight>-<source>-seed<k>.json
(a run already there is not flown again unless --fresh: a killed evaluation resumes).
Seed 0 of each flight also writes its run folder (estimate, map, plots) to
OUT/<flight>-<source>-seed0/. Then, once per flight and source, the same seed-0 flight is
flown with both pose-cell networks silenced (``exc_current_a = 1e-15``, ``bias_a = 0``):
what the circuits contribute (the run ends with the one-line error that names the
network).

``--config`` flies another configuration: a config file as every ``slam`` command takes it
(slam.config_file: the Rat-SLAM's tables and the simulated flight's ``[simulation.imu]`` ...); ``--noise-scale`` multiplies every noise and drift of the IMU and
the GPS (slam.runs.scale_sensor_noise). The runs kept in OUT/runs do not record them: give
each configuration an OUT of its own.

Writes OUT/evaluation.csv (a row per run), OUT/evaluation.md (the table: per flight and
source, SLAM and odometry RMSE as mean and worst over the seeds, closures, false
closures, closure precision and recall as means over the seeds that have them
(docs/design.md#pose-cell-metrics), experiences, the paper's RMSE for T1-T6) and OUT/evaluation.json.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from hwsim.support import atomic_write_text

PAPER_RMSE_M = {"T1": 0.39, "T2": 2.95, "T3": 4.61, "T4": 1.03, "T5": 0.65, "T6": 1.49}
OWN_FLIGHTS = ("crossing", "laps", "hover", "lawnmower", "laps_hover")
SILENCED = {"pose_cells_xyz": {"exc_current_a": 1e-15, "bias_a": 0.0},
            "pose_cells_yaw": {"exc_current_a": 1e-15, "bias_a": 0.0}}
KEEP = ("rmse_m", "odometry_rmse_m", "loop_closures", "false_closures", "closure_true_distance_max_m",
        "experiences", "view_templates", "views_injected", "heading_corrections", "split_frames",
        "silent_steps", "spikes", "frames", "flight_time_s", "wall_time_s", "real_time_factor",
        "experiences_at_minute", "closure_precision", "closure_recall", "packet_error_median_cells",
        "packet_error_p95_cells", "packet_heading_error_p95_cells", "hover_drift_cells_per_min")


def growth_after_minute_5(counts: list[int] | None) -> float:
    """The largest growth of the map in a minute after the fifth, in % of its size at the
    minute's start (issue 10 asks under 10 % per lap on the repeated laps; a lap of the
    `laps` flight is about a minute); NaN for a flight of 6 minutes or less."""
    if not counts or len(counts) < 6:
        return math.nan
    c = np.asarray(counts, dtype=np.float64)
    return float(np.max((c[5:] - c[4:-1]) / c[4:-1]) * 100.0)


def mean_text(runs: list[dict], key: str) -> str:
    """The mean of a metric over the runs that have it (a run without a closure has no
    precision; a run kept before the metric existed has none), as the table prints it; blank if none."""
    vals = [r[key] for r in runs if isinstance(r.get(key), (int, float))]
    return f"{np.mean(vals):.2f}" if vals else ""


def run_key(flight: str, source: str, seed: int, silenced: bool = False) -> str:
    return f"{flight}-{source}-seed{seed}" + ("-silenced" if silenced else "")


def configs(source: str, silenced: bool, tables: dict | None = None, noise_scale: float = 1.0):
    """The Rat-SLAM and flight configs of a run: ``tables`` (a --config file's, the flight's
    under "simulation": slam.config_file) with the odometry ``source``, and the two
    networks silenced if ``silenced``."""
    from slam.config_file import split_config
    from slam.runs import ratslam_config, simulation_config

    ratslam, simulation = split_config(tables)
    mapping = {k: dict(v) for k, v in ratslam.items()}
    mapping["odometry"] = {**mapping.get("odometry", {}), "source": source}
    if silenced:
        for name, values in SILENCED.items():
            mapping[name] = {**mapping.get(name, {}), **values}
    # a run's parameters as slam stats / slam sweep have them (slam.runs)
    params = {"config": mapping, "simulation": simulation, "noise_scale": noise_scale}
    cfg = ratslam_config(params)
    return cfg, simulation_config(params, cfg)


def fly(flight: str, source: str, seed: int, silenced: bool, out: str, tables: dict | None = None,
        noise_scale: float = 1.0, keep_folder: bool = True) -> dict:
    """One run in a worker process: its kept metrics (or the error that ended it); seed 0's
    run folder is written to OUT unless not ``keep_folder``."""
    from slam.loop import NetworkSilent
    from slam.ratslam import run_ratslam
    from slam.run_writer import write_run
    from slam.simulation import simulate_stream

    cfg, sim = configs(source, silenced, tables, noise_scale)
    t0 = time.perf_counter()
    # streamed: each frame is rendered when the loop reads it (the same run as over the
    # dataset, tests/test_ratslam.py), so memory does not grow with the flight and a
    # silenced run, which ends at its first frame, renders one frame, not the whole flight
    ds = simulate_stream(flight, seed=seed, config=sim)
    row = {"flight": flight, "source": source, "seed": seed, "silenced": silenced,
           "simulate_s": time.perf_counter() - t0}
    try:
        res = run_ratslam(ds, cfg, progress=False)
    except NetworkSilent as exc:
        return dict(row, error=str(exc))
    row.update({k: res.metrics[k] for k in KEEP})
    if seed == 0 and not silenced and keep_folder:
        write_run(res, Path(out) / run_key(flight, source, seed), overwrite=True)
    return row


def table(rows: list[dict], flights: list[str], sources: list[str]) -> str:
    """The markdown table: per flight and source, mean and worst over seeds."""
    out = io.StringIO()
    out.write("| flight | odometry source | seeds | RMSE SLAM mean / worst [m] | RMSE odometry mean / worst [m] "
              "| SLAM < odometry | closures | false closures | closure precision | closure recall | experiences "
              "| map growth after minute 5, worst [%/min] | paper [m] | silenced |\n")
    out.write("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n")
    for flight in flights:
        for source in sources:
            runs = [r for r in rows if r["flight"] == flight and r["source"] == source and not r["silenced"]
                    and "error" not in r]
            sil = [r for r in rows if r["flight"] == flight and r["source"] == source and r["silenced"]]
            if not runs:
                continue
            s = np.array([r["rmse_m"] for r in runs])
            o = np.array([r["odometry_rmse_m"] for r in runs])
            better = int(np.sum(s < o))
            sil_txt = sil[0].get("error", f"RMSE {sil[0].get('rmse_m', float('nan')):.2f} m") if sil else "-"
            if len(sil_txt) > 60:
                sil_txt = sil_txt.split(":")[0] + ": silent at " + sil_txt.split("t = ")[-1].split(")")[0]
            paper = PAPER_RMSE_M.get(flight)
            growth = [growth_after_minute_5(r.get("experiences_at_minute")) for r in runs]
            growth = [g for g in growth if not math.isnan(g)]
            growth_txt = f"{max(growth):.1f}" if growth else ""
            out.write(f"| {flight} | {source} | {len(runs)} | {s.mean():.2f} / {s.max():.2f} | "
                      f"{o.mean():.2f} / {o.max():.2f} | {better}/{len(runs)} | "
                      f"{np.mean([r['loop_closures'] for r in runs]):.1f} | "
                      f"{sum(r['false_closures'] for r in runs)} | {mean_text(runs, 'closure_precision')} | "
                      f"{mean_text(runs, 'closure_recall')} | "
                      f"{np.mean([r['experiences'] for r in runs]):.0f} | {growth_txt} | "
                      f"{'' if paper is None else f'{paper:.2f}'} | {sil_txt} |\n")
    return out.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", nargs="+", default=list(PAPER_RMSE_M) + list(OWN_FLIGHTS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--sources", nargs="+", default=["visual_inertial"])
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, default=Path("reports/slam"))
    ap.add_argument("--no-silenced", action="store_true", help="skip the silenced runs")
    ap.add_argument("--fresh", action="store_true", help="fly again runs already kept in OUT/runs")
    ap.add_argument("--config", type=Path, metavar="TOML",
                    help="Rat-SLAM tables, and [simulation.TABLE] overrides of the flight")
    ap.add_argument("--noise-scale", type=float, default=1.0, metavar="S",
                    help="every noise and drift of the IMU and the GPS times S (default 1)")
    args = ap.parse_args()
    tables = None
    try:
        from hwsim.support import MemslamError
        from slam.config_file import read_config

        if args.config is not None:
            tables = read_config(args.config).tables()
        if not (math.isfinite(args.noise_scale) and args.noise_scale >= 0):
            raise MemslamError(f"--noise-scale: must be finite and >= 0, got {args.noise_scale!r}")
        for source in args.sources:
            configs(source, False, tables, args.noise_scale)   # every table and key checked before a run
    except MemslamError as exc:
        where = f"{args.config}: " if args.config is not None and str(args.config) not in str(exc) else ""
        sys.exit(f"evaluate_slam: {where}{exc}")
    runs_dir = args.out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    jobs = [(f, s, k, False) for f in args.flights for s in args.sources for k in args.seeds]
    if not args.no_silenced:
        jobs += [(f, s, min(args.seeds), True) for f in args.flights for s in args.sources]
    rows, todo = [], []
    for job in jobs:
        path = runs_dir / (run_key(*job) + ".json")
        if path.exists() and not args.fresh:
            rows.append(json.loads(path.read_text()))
        else:
            todo.append(job)
    # longest first, so that two workers finish together
    from slam.trajectories import load_trajectory
    durations = {f: load_trajectory(f).duration_s for f in args.flights}
    todo.sort(key=lambda j: (j[3], -durations[j[0]]))
    print(f"{len(rows)} runs kept, {len(todo)} to fly on {args.workers} workers", flush=True)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(args.workers, 1)) as pool:
        futures = {pool.submit(fly, *job, str(args.out), tables, args.noise_scale): job for job in todo}
        for n, fut in enumerate(as_completed(futures), 1):
            job = futures[fut]
            row = fut.result()
            atomic_write_text(runs_dir / (run_key(*job) + ".json"), json.dumps(row, indent=1) + "\n")
            rows.append(row)
            what = row.get("error") or (f"RMSE {row['rmse_m']:.3f} (odometry {row['odometry_rmse_m']:.3f}), "
                                        f"{row['loop_closures']} closures, {row['false_closures']} false, "
                                        f"{row['experiences']} experiences, RTF {row['real_time_factor']:.2f}")
            print(f"[{n}/{len(todo)} {time.perf_counter() - t0:.0f} s] {run_key(*job)}: {what}", flush=True)
    rows.sort(key=lambda r: (r["flight"], r["source"], r["silenced"], r["seed"]))
    text = table(rows, args.flights, args.sources)
    buf = io.StringIO()
    fields = ["flight", "source", "seed", "silenced", "error", "simulate_s", *KEEP]
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: (json.dumps(v) if isinstance(v, dict) else v) for k, v in r.items()})
    atomic_write_text(args.out / "evaluation.csv", buf.getvalue())
    atomic_write_text(args.out / "evaluation.md", text)
    atomic_write_text(args.out / "evaluation.json", json.dumps(rows, indent=1) + "\n")
    sys.stdout.write(text)
    print(f"wrote {args.out / 'evaluation.md'}, evaluation.csv, evaluation.json")


if __name__ == "__main__":
    main()
