"""Real-time factor of Rat-SLAM on T1 (both networks at dt = 1 ms), time per frame by module, peak memory.

    .venv/bin/python benchmarks/bench_slam.py [--trajectory T1] [--seed 0]

Required: RTF >= 2 on this 2-core machine; aim 10. "render" is the simulated cameras
(front and downward, as `slam run --trajectory` records them) and sensors
(slam.datasets.simulate), the rest is slam.ratslam.run_ratslam.
Writes benchmarks/results/slam.json.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

from hwsim.io import atomic_write_text
from slam.datasets import simulate
from slam.ratslam import run_ratslam, simulation_config_for


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectory", default="T1")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    t0 = time.perf_counter()
    ds = simulate(args.trajectory, seed=args.seed, config=simulation_config_for(), progress=False)  # as `slam run`
    t_render = time.perf_counter() - t0
    res = run_ratslam(ds)
    m = res.metrics
    n = m["frames"]
    split = {"render_and_sensors": t_render / n, **{k: v / n for k, v in res.timing_s.items()}}
    wall = t_render + m["wall_time_s"]
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{args.trajectory}: {m['flight_time_s']:.1f} s of flight, slam {m['wall_time_s']:.1f} s "
          f"(RTF {m['real_time_factor']:.2f}), with rendering {wall:.1f} s (RTF {m['flight_time_s'] / wall:.2f})")
    for k, v in split.items():
        print(f"  {k:20s} {v * 1e3:8.2f} ms per frame")
    print(f"  peak memory {peak_mb:.0f} MB")
    out = dict(trajectory=args.trajectory, seed=args.seed, flight_time_s=m["flight_time_s"],
               slam_wall_time_s=m["wall_time_s"], real_time_factor=m["real_time_factor"],
               real_time_factor_with_render=m["flight_time_s"] / wall, time_per_frame_s=split, peak_rss_mb=peak_mb)
    path = Path(__file__).parent / "results" / "slam.json"
    atomic_write_text(path, json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
