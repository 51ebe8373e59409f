"""Evaluation of the Rat-SLAM on the paper's six trajectories (not a test).

    .venv/bin/python benchmarks/evaluate_slam.py [--seed 0] [--trajectories T1 T2 ...] [--out reports/slam]

For each trajectory: simulate the flight (default world and Hector noise, with Hector's
downward camera recorded too, which the local view then uses), run
`slam.ratslam.run_ratslam`, write the run folder under --out, and print a markdown
table of RMSE (eq. 32, no alignment) beside the plain odometry and the paper's figure.
Writes OUT/summary.json. ``--front-camera`` records no down camera (the front-camera
local view of the paper).
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

from hwsim.io import atomic_write_text
from slam.datasets import simulate
from slam.local_view import LocalViewParams
from slam.ratslam import RatSlamConfig, run_ratslam, simulation_config_for, write_run

PAPER_RMSE_M = {"T1": 0.39, "T2": 2.95, "T3": 4.61, "T4": 1.03, "T5": 0.65, "T6": 1.49}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trajectories", nargs="+", default=list(PAPER_RMSE_M))
    ap.add_argument("--out", type=Path, default=Path("reports/slam"))
    ap.add_argument("--front-camera", action="store_true", help="record no down camera: front-camera views")
    args = ap.parse_args()
    run_config = RatSlamConfig(local_view=LocalViewParams(camera="front")) if args.front_camera else RatSlamConfig()
    sim_config = simulation_config_for(run_config)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    print("| trajectory | RMSE SLAM [m] | RMSE odometry [m] | paper [m] | loop closures | experiences | "
          "templates | RTF | frame [ms]: view / pose cells / map |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for name in args.trajectories:
        t0 = time.perf_counter()
        ds = simulate(name, seed=args.seed, config=sim_config, progress=False)
        t_render = time.perf_counter() - t0
        res = run_ratslam(ds, run_config, progress=False)
        write_run(res, args.out / f"{name}-seed{args.seed}", overwrite=True)
        m = dict(res.metrics)
        n = m["frames"]
        per_frame_ms = {k: 1e3 * v / n for k, v in res.timing_s.items()}
        per_frame_ms["render_and_sensors"] = 1e3 * t_render / n
        m.update(paper_rmse_m=PAPER_RMSE_M.get(name), time_per_frame_ms=per_frame_ms)
        rows.append(m)
        print(f"| {name} | {m['rmse_m']:.2f} | {m['odometry_rmse_m']:.2f} | {PAPER_RMSE_M.get(name, float('nan')):.2f} "
              f"| {m['loop_closures']} | {m['experiences']} | {m['view_templates']} ({m['view_camera']}) | "
              f"{m['real_time_factor']:.2f} | "
              f"{per_frame_ms['view_match']:.1f} / {per_frame_ms['pose_cells']:.1f} / {per_frame_ms['experience_map']:.1f} |",
              flush=True)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    atomic_write_text(args.out / "summary.json", json.dumps(dict(seed=args.seed, peak_rss_mb=peak_mb, runs=rows),
                                                             indent=1) + "\n")
    print(f"peak memory {peak_mb:.0f} MB; wrote {args.out / 'summary.json'}")


if __name__ == "__main__":
    main()
