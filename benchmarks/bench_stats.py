"""Throughput of `slam stats` on 1 and on 2 Dask workers (runs per hour), and memory per worker.

    .venv/bin/python benchmarks/bench_stats.py [--seconds 10] [--runs 4] [--kernel reference]

The flight is the first ``--seconds`` of T1, replayed from a TUM file of its ground truth
(so the whole flight is that short, rendering included). Each configuration runs
``--runs`` repetitions into a fresh results folder through slam.stats.run_stats on its own
LocalCluster (one single-threaded worker process per worker, as `slam stats --workers N`
makes), timed from the first submission to the last record; the workers' CPU time
(user + system, all their threads) per run and per second of wall time says how many
cores the runs kept busy, which is what bounds the speed-up on a shared machine. Memory per worker is the
peak resident set of each worker process after its runs (ru_maxrss), which includes
the worker's Dask and import overhead. The pose cells run on the ``--kernel`` path (the
default config otherwise). Writes benchmarks/results/stats.json.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from hwsim.support import atomic_write_text
from slam.stats import run_stats
from slam.trajectories import load_trajectory, write_tum


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of the flight (first seconds of T1)")
    ap.add_argument("--runs", type=int, default=4, help="repetitions per configuration")
    ap.add_argument("--kernel", default="reference", choices=["reference", "fused"])
    args = ap.parse_args()
    import logging

    from distributed import Client, LocalCluster

    with tempfile.TemporaryDirectory(prefix="bench-stats-") as tmp:
        st = load_trajectory("T1").resample(100.0)
        keep = st.t_s <= args.seconds + 1e-9
        flight = Path(tmp) / "t1-short.tum"
        write_tum(flight, st.t_s[keep], st.position_xyz_m[keep], st.yaw_rad[keep])
        config = {"pose_cells_xyz": {"kernel": args.kernel}, "pose_cells_yaw": {"kernel": args.kernel}}
        results = {}
        for workers in (1, 2):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
            client = Client(cluster)
            try:
                cpu0 = sum(client.run(_cpu_s).values())
                t0 = time.perf_counter()
                r = run_stats(str(flight), args.runs, Path(tmp) / f"w{workers}", scheduler=cluster.scheduler_address,
                              config=config, progress=False)
                wall = time.perf_counter() - t0
                rss = client.run(_peak_rss_mb)
                cpu = sum(client.run(_cpu_s).values()) - cpu0
            finally:
                client.close()
                cluster.close()
            per_run = [rec["metrics"]["wall_time_s"] for rec in r.records]
            results[workers] = dict(workers=workers, runs=args.runs, wall_s=wall,
                                    runs_per_hour=args.runs / wall * 3600.0,
                                    slam_wall_time_per_run_s=float(np.mean(per_run)),
                                    worker_cpu_s_per_run=cpu / args.runs, cores_busy=cpu / wall,
                                    peak_rss_per_worker_mb=sorted(rss.values()))
            print(f"{workers} worker(s): {args.runs} runs of {args.seconds:g} s of T1 in {wall:.1f} s = "
                  f"{args.runs / wall * 3600:.0f} runs/h (slam {np.mean(per_run):.1f} s per run, "
                  f"{cpu / args.runs:.1f} CPU s per run, {cpu / wall:.2f} cores busy), "
                  f"peak memory per worker {', '.join(f'{v:.0f}' for v in sorted(rss.values()))} MB")
        speedup = results[2]["runs_per_hour"] / results[1]["runs_per_hour"]
        print(f"speed-up 2 workers / 1: {speedup:.2f} (load average {os.getloadavg()[0]:.2f} at the end; "
              f"{os.cpu_count()} cores)")
    out = dict(flight=f"T1, first {args.seconds:g} s", kernel=args.kernel, results=list(results.values()),
               speedup_2_over_1=speedup, cpu_count=os.cpu_count(), load_average_end=os.getloadavg()[0],
               client_peak_rss_mb=_peak_rss_mb())
    path = Path(__file__).parent / "results" / "stats.json"
    atomic_write_text(path, json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
