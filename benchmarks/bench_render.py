"""Rendering speed of the numpy ray caster (frames per second), never a timed test.

    .venv/bin/python benchmarks/bench_render.py [--frames 200] [--repeats 3]

Renders the frames of a flight (T1 at 5 m, T5 up to 32 m) with the front camera (hfov
90 deg) and the down camera (hfov 100 deg) at 320x240 (Hector's front camera) and at
160x120 (a SLAM template size), in the repetitive and the rich world. Reports the median
over repeats. Target: at least 100 frames/s at 160x120, so that the renderer is never the
bottleneck. Writes benchmarks/results/render.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hwsim.support import atomic_write_text
from slam.trajectories import builtin_trajectory
from slam.world import DOWN_CAMERA, FRONT_CAMERA, WorldParams, clear_path, make_world, render


def measure(world, camera, poses, repeats: int) -> float:
    positions, yaws = poses
    render(world, camera, positions[0], yaws[0])  # warm the ray cache
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for p, y in zip(positions, yaws):
            render(world, camera, p, float(y))
        rates.append(len(yaws) / (time.perf_counter() - t0))
    return statistics.median(rates)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200, help="frames per measurement")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rows = []
    print(f"{'flight':6s} {'world':10s} {'camera':6s} {'size':>8s} {'frames/s':>9s}")
    for flight in ("T1", "T5"):
        traj = builtin_trajectory(flight)
        st = traj.state(np.linspace(0.0, traj.duration_s, args.frames))
        poses = (st.position_xyz_m, st.yaw_rad)
        for style in ("repetitive", "rich"):
            world = clear_path(make_world(WorldParams(style=style), seed=0), traj.resample(10.0).position_xyz_m)
            for cam_name, cam in (("front", FRONT_CAMERA), ("down", DOWN_CAMERA)):
                for w, h in ((320, 240), (160, 120)):
                    fps = measure(world, replace(cam, width_px=w, height_px=h), poses, args.repeats)
                    rows.append(dict(flight=flight, world=style, camera=cam_name, width_px=w, height_px=h,
                                     frames_per_s=fps))
                    print(f"{flight:6s} {style:10s} {cam_name:6s} {f'{w}x{h}':>8s} {fps:9.1f}", flush=True)
    out = dict(cpu_count=os.cpu_count(), machine=platform.machine(), target_fps_160x120=100.0,
               frames=args.frames, repeats=args.repeats, results=rows)
    path = Path(__file__).parent / "results" / "render.json"
    atomic_write_text(path, json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
