"""cProfile of one simulated flight through Rat-SLAM: where a run's time goes (not a test).

    .venv/bin/python benchmarks/profile_slam.py [--trajectory T1 | --short] [--seed 0] [--top 40]

``--short`` flies the 6 s flight of tests/test_ratslam.py (4 m forward, a 45 degree turn,
a 1 m climb), where the construction of the two pose-cell networks dominates; a
trajectory (T1..T6, a TUM file) shows the per-frame stages. The flight is simulated as
`slam run --trajectory` does (:func:`slam.run_config.simulation_config_for`), and both the
simulation and :func:`slam.ratslam.run_ratslam` are profiled. Prints the wall time of
each, the loop's stage times (``timing_s``) and the profile's top entries by cumulative
and by own time. Run it twice after a change of a compiled kernel: the first run
compiles it into numba's cache.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import tempfile
import time
from pathlib import Path

import numpy as np

from slam.datasets import simulate
from slam.ratslam import run_ratslam
from slam.run_config import simulation_config_for
from slam.trajectories import write_tum


def short_flight(path: Path) -> Path:
    """The 6 s flight of tests/test_ratslam.py, as a TUM file."""
    t = np.linspace(0.0, 6.0, 61)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 6.0)
    xyz = np.stack([4.0 * s, 1.0 * s**2, 1.0 + 1.0 * s], axis=1)
    return write_tum(path, t, xyz, np.pi / 4 * s)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectory", default="T1")
    ap.add_argument("--short", action="store_true", help="the 6 s flight of tests/test_ratslam.py")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--top", type=int, default=40)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        name = str(short_flight(Path(tmp) / "short.tum")) if args.short else args.trajectory
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        ds = simulate(name, seed=args.seed, config=simulation_config_for(), progress=False)
        t1 = time.perf_counter()
        res = run_ratslam(ds)
        prof.disable()
        t2 = time.perf_counter()
    m = res.metrics
    print(f"{m['trajectory']}: {m['frames']} frames, {m['flight_time_s']:.1f} s of flight; simulate {t1 - t0:.2f} s, "
          f"run_ratslam {t2 - t1:.2f} s (profiled)")
    print("  stages (s): " + ", ".join(f"{k} {v:.2f}" for k, v in res.timing_s.items()))
    print(f"  experiences {m['experiences']}, templates {m['view_templates']}, closures {m['loop_closures']}, "
          f"RMSE {m['rmse_m']:.3f} m")
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out)
    stats.sort_stats("cumulative").print_stats(args.top)
    stats.sort_stats("tottime").print_stats(args.top)
    print(out.getvalue())


if __name__ == "__main__":
    main()
