"""Behavioural throughput of MLIFPopulation.step (neuron-updates per second).

    .venv/bin/python benchmarks/bench_neuron.py [--shape 30 30 36] [--steps 2000]

A 30x30x36 pose-cell population at dt = 1 ms with a constant 1.5 uA drive (every cell
spikes about every 26 steps, so the reset path is exercised). Target: >= 1e9
neuron-updates/s on 2 cores. Peer: Brian2's C++ standalone target, same equations and
size, about 6.7e8/s on this machine (figure from the issue, not re-measured here).
Writes benchmarks/results/neuron.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from hwsim import MLIFPopulation
from hwsim.io import atomic_write_text


def measure(shape, method, backend, steps, repeats=5):
    pop = MLIFPopulation(shape, method=method, backend=backend)
    current = np.full(shape, 1.5e-6)
    for _ in range(20):  # compile, warm caches
        pop.step(current)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            pop.step(current)
        rates.append(pop.size * steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", type=int, nargs="+", default=[30, 30, 36])
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args()
    shape = tuple(args.shape)
    rows = []
    for backend in ("numba", "numpy"):
        for method in ("euler", "exact"):
            steps = args.steps if backend == "numba" else max(args.steps // 20, 20)
            rate = measure(shape, method, backend, steps)
            rows.append(dict(backend=backend, method=method, updates_per_s=rate))
            print(f"{backend:6s} {method:6s} {rate:10.3e} neuron-updates/s "
                  f"({rate * 1e-3 / np.prod(shape):8.1f} x real time at dt = 1 ms)", flush=True)
    out = dict(shape=shape, dt_s=1e-3, cpu_count=os.cpu_count(), machine=platform.machine(),
               target_updates_per_s=1e9, brian2_cpp_standalone_updates_per_s=6.7e8, results=rows)
    path = Path(__file__).parent / "results" / "neuron.json"
    atomic_write_text(path, json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
