"""Event-driven crossbar read throughput, in synaptic events per second.

A pose-cell network of 30 x 30 x 36 = 32,400 cells with a 7x7x7 wrap-around Gaussian
kernel (343 synapses per cell, 11.1 M in all) on 64 x 64 tiles; each step reads the rows
of 70 spiking cells (the packet size seen in the torus of docs/design.md#router-findings), drawn at random over the
network (``--pattern random``, the worst case for the caches) or from a slowly moving
activity packet (``--pattern packet``, what the SLAM loop does).
One synaptic event = one programmed cell delivered to its column.

    python benchmarks/bench_crossbar.py [--steps N] [--spikes-per-step K]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from hwsim import Crossbar, CrossbarConfig, gaussian_kernel_3d, wraparound_weight_matrix


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--spikes-per-step", type=int, default=70)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pattern", choices=("random", "packet"), default="random",
                    help="random rows each step (worst case for caches) or a moving activity packet")
    args = ap.parse_args()

    grid = (30, 30, 36)
    t0 = time.perf_counter()
    w = wraparound_weight_matrix(grid, gaussian_kernel_3d(1.5, 3))
    xb = Crossbar.from_weights(w, CrossbarConfig())
    t_build = time.perf_counter() - t0
    rng = np.random.default_rng(args.seed)
    n = w.shape[0]
    if args.pattern == "random":
        spikes = [rng.choice(n, size=args.spikes_per_step, replace=False) for _ in range(args.steps)]
    else:  # an activity packet: cells within 3 cells of a centre that moves one cell per 100 steps
        offs = np.argwhere(np.ones((7, 7, 7), dtype=bool)) - 3
        offs = offs[(offs**2).sum(axis=1) <= 9]
        spikes = []
        for k in range(args.steps):
            centre = np.array([k // 100, (k // 200), (k // 300)])
            cells = np.ravel_multi_index(tuple(((centre + offs) % grid).T), grid)
            spikes.append(rng.choice(cells, size=min(args.spikes_per_step, cells.size), replace=False))
    xb.read_conductance(spikes[0])  # compile / load the cached kernel
    xb.reset_counters()
    t0 = time.perf_counter()
    for rows in spikes:
        xb.read_conductance(rows)
    wall = time.perf_counter() - t0
    c = xb.counters().totals()
    print(f"network {grid} = {n} cells, {w.nnz} synapses, {xb.n_tiles} occupied 64x64 tiles "
          f"(mapped in {t_build:.1f} s); cores available: {os.cpu_count()}")
    print(f"pattern {args.pattern}: {args.steps} steps x {args.spikes_per_step} spikes: {c['synaptic_events']} synaptic events, "
          f"{c['cell_reads']} cell reads in {wall:.3f} s")
    print(f"throughput: {c['synaptic_events'] / wall:.3e} synaptic events/s "
          f"({c['cell_reads'] / wall:.3e} cell reads/s, {wall / args.steps * 1e6:.1f} us per step)")


if __name__ == "__main__":
    main()
