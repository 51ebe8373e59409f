"""What each part of the Rat-SLAM buys, per evaluation flight (not a test; ``make ablation``).

    .venv/bin/python benchmarks/ablate_slam.py [--flights T1 ... laps_hover] [--seeds 0 1 2]
        [--long-seeds 0] [--workers 1] [--evaluation reports/slam] [--out reports/slam/ablation] [--fresh]

Four rungs per flight and seed (docs/design.md#pose-cell-metrics names the closure metrics):

``odometry``
    the visual-inertial odometry alone: the evaluation run's ``odometry_rmse_m``;
``views``
    + the digital heading corrections of the familiar down views and the gyroscope-bias
    filter, without any loop closure (``[experience_map] min_loop_length_m`` beyond any
    flight: no match ever closes a loop);
``closures``
    + the loop closures the pose cells decide, without the view heading corrections and the
    bias filter (``[ratslam] heading_gain = 0``, ``gyro_bias_from_views = false``);
``everything``
    the default configuration: the evaluation's own run (``reports/slam/runs``), flown by
    ``benchmarks/evaluate_slam.py`` with the same seed.

``views`` and ``closures`` are flown here (evaluate_slam.fly, the same streamed flight and
metrics); a run already kept in OUT/runs is not flown again unless --fresh. The long
revisit flights (``laps``, ``laps_hover``, about 5 minutes of computing a run) fly only
``--long-seeds``. Writes OUT/ablation.md (per flight: RMSE mean over the seeds of each
rung, closures and closure precision of the closure rungs, and what the memristive
networks add: everything minus views) and OUT/ablation.json (a row per flight and rung).
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate_slam import OWN_FLIGHTS, PAPER_RMSE_M, configs, fly, run_key  # noqa: E402

from hwsim.support import atomic_write_text  # noqa: E402

#: no flight is this long: a match never closes a loop (m of odometric path)
NO_CLOSURE_M = 1e12
#: the config tables of the two rungs flown here, over the default configuration
RUNGS = {
    "views": {"experience_map": {"min_loop_length_m": NO_CLOSURE_M}},
    "closures": {"ratslam": {"heading_gain": 0.0, "gyro_bias_from_views": False}},
}
LONG_FLIGHTS = ("laps", "laps_hover")
ORDER = ("odometry", "views", "closures", "everything")


def evaluate_slam_configs(rung: str):
    """The (Rat-SLAM, flight) configs a rung's runs fly (evaluate_slam.configs)."""
    return configs("visual_inertial", False, RUNGS[rung])


def rung_rows(flight: str, seeds: list[int], evaluation: list[dict], flown: dict[tuple, dict]) -> dict[str, list]:
    """Per rung, the kept rows of ``flight`` over ``seeds`` (runs that ended in an error left out):
    odometry and everything from the evaluation's rows, views and closures from ``flown``
    ((flight, rung, seed) -> row)."""
    nominal = {r["seed"]: r for r in evaluation
               if r["flight"] == flight and not r["silenced"] and "error" not in r}
    out: dict[str, list] = {rung: [] for rung in ORDER}
    for seed in seeds:
        if seed not in nominal:
            continue
        out["everything"].append(nominal[seed])
        out["odometry"].append({"rmse_m": nominal[seed]["odometry_rmse_m"]})
        for rung in RUNGS:
            row = flown.get((flight, rung, seed))
            if row is not None and "error" not in row:
                out[rung].append(row)
    return out


def mean_of(runs: list[dict], key: str, rung: str) -> float:
    """The mean of ``key`` over the runs; NaN for none, or for the odometry rung (no map)."""
    return float(np.mean([r[key] for r in runs])) if runs and rung != "odometry" else math.nan


def summary(flight: str, rungs: dict[str, list]) -> list[dict]:
    """Rows of ablation.json for one flight: per rung the seeds, RMSE mean / worst, closures
    and false closures (means), closure precision (mean of the runs that closed a loop)."""
    rows = []
    for rung in ORDER:
        runs = rungs[rung]
        rmse = np.array([r["rmse_m"] for r in runs], dtype=np.float64)
        prec = [r["closure_precision"] for r in runs if isinstance(r.get("closure_precision"), (int, float))]
        rows.append({
            "flight": flight, "rung": rung, "seeds": len(runs),
            "rmse_mean_m": float(rmse.mean()) if runs else math.nan,
            "rmse_worst_m": float(rmse.max()) if runs else math.nan,
            "loop_closures": mean_of(runs, "loop_closures", rung),
            "false_closures": mean_of(runs, "false_closures", rung),
            "closure_precision": float(np.mean(prec)) if prec else math.nan,
        })
    return rows


def table(rows: list[dict]) -> str:
    """The markdown table of ablation.json's rows: a line per flight."""
    def cell(r: dict) -> str:
        if not r["seeds"]:
            return ""
        txt = f"{r['rmse_mean_m']:.2f} / {r['rmse_worst_m']:.2f}"
        if r["rung"] in ("closures", "everything") and not math.isnan(r["loop_closures"]):
            txt += f" ({r['loop_closures']:.1f} closures, {r['false_closures']:.1f} false)"
        return txt

    out = io.StringIO()
    out.write("| flight | seeds | odometry [m] | + views (heading, bias), no closure [m] "
              "| + closures (pose cells), no view heading [m] | everything [m] | closures add [m] | paper [m] |\n")
    out.write("|---|---:|---:|---:|---:|---:|---:|---:|\n")
    flights = list(dict.fromkeys(r["flight"] for r in rows))
    for flight in flights:
        by = {r["rung"]: r for r in rows if r["flight"] == flight}
        gain = by["everything"]["rmse_mean_m"] - by["views"]["rmse_mean_m"]
        paper = PAPER_RMSE_M.get(flight)
        out.write(f"| {flight} | {by['everything']['seeds']} | {cell(by['odometry'])} | {cell(by['views'])} | "
                  f"{cell(by['closures'])} | {cell(by['everything'])} | "
                  f"{'' if math.isnan(gain) else f'{gain:+.2f}'} | {'' if paper is None else f'{paper:.2f}'} |\n")
    out.write("\nRMSE as mean / worst over the seeds; \"closures add\" is everything minus views "
              "(negative: the pose cells' closures lower the error).\n")
    return out.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", nargs="+", default=list(PAPER_RMSE_M) + list(OWN_FLIGHTS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--long-seeds", nargs="+", type=int, default=[0],
                    help=f"seeds of {', '.join(LONG_FLIGHTS)} (default 0)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--evaluation", type=Path, default=Path("reports/slam"),
                    help="folder of evaluate_slam.py's evaluation.json (the odometry and everything rungs)")
    ap.add_argument("--out", type=Path, default=Path("reports/slam/ablation"))
    ap.add_argument("--fresh", action="store_true", help="fly again runs already kept in OUT/runs")
    args = ap.parse_args()
    source = args.evaluation / "evaluation.json"
    try:
        evaluation = json.loads(source.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        sys.exit(f"ablate_slam: {source}: cannot read the evaluation ({exc}); run make evaluate first")
    runs_dir = args.out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    seeds_of = {f: (args.long_seeds if f in LONG_FLIGHTS else args.seeds) for f in args.flights}
    jobs = [(f, rung, k) for f in args.flights for rung in RUNGS for k in seeds_of[f]]
    flown, todo = {}, []
    for job in jobs:
        path = runs_dir / f"{run_key(job[0], 'visual_inertial', job[2])}-{job[1]}.json"
        if path.exists() and not args.fresh:
            flown[job] = json.loads(path.read_text(encoding="utf-8"))
        else:
            todo.append(job)
    from slam.trajectories import load_trajectory
    durations = {f: load_trajectory(f).duration_s for f in args.flights}
    todo.sort(key=lambda j: (durations[j[0]], j[2], j[1]))   # the short flights' numbers first
    print(f"{len(flown)} runs kept, {len(todo)} to fly on {args.workers} workers", flush=True)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(args.workers, 1)) as pool:
        futures = {pool.submit(fly, f, "visual_inertial", k, False, str(args.out), RUNGS[rung], 1.0, False): (f, rung, k)
                   for f, rung, k in todo}
        for n, fut in enumerate(as_completed(futures), 1):
            job = futures[fut]
            row = dict(fut.result(), rung=job[1])
            path = runs_dir / f"{run_key(job[0], 'visual_inertial', job[2])}-{job[1]}.json"
            atomic_write_text(path, json.dumps(row, indent=1) + "\n")
            flown[job] = row
            what = row.get("error") or f"RMSE {row['rmse_m']:.3f}, {row['loop_closures']} closures"
            print(f"[{n}/{len(todo)} {time.perf_counter() - t0:.0f} s] {path.stem}: {what}", flush=True)
    rows = [r for f in args.flights for r in summary(f, rung_rows(f, seeds_of[f], evaluation, flown))]
    text = table(rows)
    atomic_write_text(args.out / "ablation.json", json.dumps(rows, indent=1) + "\n")
    atomic_write_text(args.out / "ablation.md", text)
    sys.stdout.write(text)
    print(f"wrote {args.out / 'ablation.md'}, ablation.json")


if __name__ == "__main__":
    main()
