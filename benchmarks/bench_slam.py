"""Real-time factor of Rat-SLAM on T1 (both networks at dt = 1 ms), time per frame by module, peak memory;
with --long, long flights: time per frame per tenth of the flight, peak memory, real-time factor.

    .venv/bin/python benchmarks/bench_slam.py [--trajectory T1] [--seed 0]
    .venv/bin/python benchmarks/bench_slam.py --long [--minutes 10 60] [--seed 0]

Required: RTF >= 2 on this 2-core machine; aim 10 (issue 12: T1 RTF >= 10). "render" is the
simulated cameras (front and downward, as `slam run --trajectory` records them) and sensors
(slam.datasets.simulate), the rest is slam.ratslam.run_ratslam.
Writes benchmarks/results/slam.json.

--long flies laps of the 30 m x 20 m rectangle at 5 m of benchmarks/make_flights.py
(slam.trajectories' planner: straight legs, turns on the spot, minimum-jerk profiles),
as many laps as make the flight last at least the given minutes (10: 11 laps, 646 s, the
laps flight of slam/flights; 60: 62 laps, 3,610 s), streamed (slam.simulation.simulate_stream:
each frame rendered when the loop reads it), each flight in a process of its own so that
its peak memory (ru_maxrss) is its own. Per flight: the time per frame (rendering, odometry
and the loop: RunResult.work["frame_wall_s"]) in each tenth of the flight, with
the per-frame work of the map and the view match (docs/design.md#cost-of-a-frame); the peak
memory; the real-time factor without and with
rendering. The targets of issue 12: the last tenth's time per frame within 20 % of the
first tenth's, peak memory < 2 GB, the whole 60-minute flight in < 10 minutes.
Writes benchmarks/results/slam_long.json (keeping the flights of other lengths in it).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hwsim.support import atomic_write_text
from slam.datasets import simulate
from slam.ratslam import run_ratslam
from slam.run_config import simulation_config_for
from slam.run_metrics import WORK_COUNTS
from slam.simulation import simulate_stream

RESULTS = Path(__file__).parent / "results"
LAP_S = 58.125   # one lap of make_flights.laps (11 laps and the climbs: 646 s)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def short_run(args) -> None:
    t0 = time.perf_counter()
    ds = simulate(args.trajectory, seed=args.seed, config=simulation_config_for(), progress=False)  # as `slam run`
    t_render = time.perf_counter() - t0
    res = run_ratslam(ds)
    m = res.metrics
    n = m["frames"]
    split = {"render_and_sensors": t_render / n, **{k: v / n for k, v in res.timing_s.items()}}
    wall = t_render + m["wall_time_s"]
    peak_mb = peak_rss_mb()
    print(f"{args.trajectory}: {m['flight_time_s']:.1f} s of flight, slam {m['wall_time_s']:.1f} s "
          f"(RTF {m['real_time_factor']:.2f}), with rendering {wall:.1f} s (RTF {m['flight_time_s'] / wall:.2f})")
    for k, v in split.items():
        print(f"  {k:20s} {v * 1e3:8.2f} ms per frame")
    print(f"  peak memory {peak_mb:.0f} MB")
    out = dict(trajectory=args.trajectory, seed=args.seed, flight_time_s=m["flight_time_s"],
               slam_wall_time_s=m["wall_time_s"], real_time_factor=m["real_time_factor"],
               real_time_factor_with_render=m["flight_time_s"] / wall, time_per_frame_s=split, peak_rss_mb=peak_mb,
               per_frame_work=m["per_frame_work"])
    path = RESULTS / "slam.json"
    atomic_write_text(path, json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


def laps_flight(minutes: float, out_dir: Path) -> Path:
    """Laps of make_flights.laps lasting at least ``minutes``, as a TUM file at 10 Hz."""
    sys.path.insert(0, str(Path(__file__).parent))
    from make_flights import RATE_HZ, laps

    from slam.trajectories import FlightParams, FlightPlan, write_tum

    flight = FlightParams()
    n_laps = max(1, math.ceil(minutes * 60.0 / LAP_S))
    traj = laps(FlightPlan(flight).hover(flight.hover_s), n_laps=n_laps).hover(flight.hover_s).build(f"laps{n_laps}")
    st = traj.resample(RATE_HZ)
    return write_tum(out_dir / f"laps_{minutes:g}min.tum", st.t_s, st.position_xyz_m, st.yaw_rad)


def tenths(values: np.ndarray) -> list[float]:
    return [float(np.mean(part)) if part.size else math.nan for part in np.array_split(np.asarray(values), 10)]


def long_flight(minutes: float, seed: int) -> dict:
    """One long flight in this process (run by ``--one-flight``), streamed: each frame is
    rendered when the loop reads it (slam.simulation.simulate_stream)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = laps_flight(minutes, Path(tmp))
        stream = simulate_stream(str(path), seed=seed, config=simulation_config_for())
    res = run_ratslam(stream)
    m = res.metrics
    t_render = res.timing_s["render"]
    slam_s = m["wall_time_s"] - t_render
    return {
        "flight": path.stem, "minutes": minutes, "seed": seed, "frames": m["frames"],
        "flight_time_s": m["flight_time_s"], "render_s": t_render, "slam_wall_time_s": slam_s,
        "wall_time_s": m["wall_time_s"], "real_time_factor": m["flight_time_s"] / slam_s,
        "real_time_factor_with_render": m["real_time_factor"],
        "peak_rss_mb": peak_rss_mb(), "experiences": m["experiences"], "view_templates": m["view_templates"],
        "loop_closures": m["loop_closures"], "rmse_m": m["rmse_m"], "odometry_rmse_m": m["odometry_rmse_m"],
        "time_per_frame_ms_per_tenth": [1e3 * v for v in tenths(res.work["frame_wall_s"])],
        "work_per_tenth": {name: tenths(res.work[name]) for name in WORK_COUNTS},
        "stages_ms_per_frame": {k: 1e3 * v / m["frames"] for k, v in res.timing_s.items()},
    }


def long_runs(args) -> None:
    results = []
    for minutes in args.minutes:
        cmd = [sys.executable, __file__, "--one-flight", str(minutes), "--seed", str(args.seed)]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            raise SystemExit(f"the {minutes:g}-minute flight failed")
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        r["process_wall_s"] = time.perf_counter() - t0
        results.append(r)
        per = r["time_per_frame_ms_per_tenth"]
        print(f"{r['flight']}: {r['frames']} frames, {r['flight_time_s']:.0f} s of flight in {r['wall_time_s']:.0f} s; "
              f"waiting for frames {r['render_s']:.0f} s, the rest {r['slam_wall_time_s']:.0f} s (RTF {r['real_time_factor']:.2f}, with rendering "
              f"{r['real_time_factor_with_render']:.2f}); peak memory {r['peak_rss_mb']:.0f} MB")
        print(f"  {r['experiences']} experiences, {r['view_templates']} templates, {r['loop_closures']} closures, "
              f"RMSE {r['rmse_m']:.2f} m (odometry {r['odometry_rmse_m']:.2f} m)")
        print("  time per frame per tenth (ms): " + " ".join(f"{v:.1f}" for v in per)
              + f"  (last / first {per[-1] / per[0]:.2f})")
        for name, v in r["work_per_tenth"].items():
            print(f"  {name:21s} per tenth: " + " ".join(f"{x:.0f}" for x in v))
        print("  stages (ms per frame): " + ", ".join(f"{k} {v:.1f}" for k, v in r["stages_ms_per_frame"].items()))
    path = RESULTS / "slam_long.json"
    try:   # the flights of other lengths measured before stay in the file
        kept = [r for r in json.loads(path.read_text())["flights"] if r["flight"] not in {x["flight"] for x in results}]
    except (OSError, ValueError, KeyError, TypeError):
        kept = []
    flights = sorted(kept + results, key=lambda r: r["minutes"])
    atomic_write_text(path, json.dumps({"flights": flights}, indent=2) + "\n")
    print(f"wrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectory", default="T1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--long", action="store_true", help="the long flights (laps), per tenth")
    ap.add_argument("--minutes", type=float, nargs="+", default=[10.0, 60.0], help="with --long: flight lengths")
    ap.add_argument("--one-flight", type=float, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one_flight is not None:
        print(json.dumps(long_flight(args.one_flight, args.seed)))
    elif args.long:
        long_runs(args)
    else:
        short_run(args)


if __name__ == "__main__":
    main()
