"""The tile FMU: neuron-updates per second through fmpy against MLIFPopulation, and build time.

    .venv/bin/python benchmarks/bench_fmu.py [--sizes 64 1024] [--steps 3000] [--resets paper alternating]

Per tile size N, reset and integrator, at dt = 1 ms with a constant 1.5 uA drive (every
cell spikes about every 26 steps, so the exact path of the incremental integrator runs
too; with the alternating reset the clock of 0.1 s flips every H-bridge each 100 steps):

- ``MLIFPopulation`` (numba, the default backend), one ``step`` per dt;
- ``FMUPopulation``, the same interface on one FMU instance: per dt one fmi2SetReal of the
  N currents, one fmi2DoStep, one fmi2GetInteger of the N spike counts (fmpy, ctypes);
- ``hwsim cosim``'s master (``run_cosim``): the same calls plus the tile's energies and
  the spike offsets each step;
- the FMU with a communication step of 10 dt: the C kernels with the master's cost
  spread over ten neuron steps.

Also the time of ``hwsim fmu build`` (CMake configure, compile, zip) per N. The machine is
shared, so each figure is the median of 5 repeats. Writes benchmarks/results/fmu.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from hwsim import MLIFPopulation, NeuronParams
from hwsim.cosim import run_cosim
from hwsim.fmu import FMUPopulation, build_fmu, load_fmu
from hwsim.support import atomic_write_text

DRIVE_A = 1.5e-6


def rate_population(pop, steps: int, repeats: int = 5) -> float:
    current = np.full(pop.size, DRIVE_A)
    for _ in range(50):
        pop.step(current)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            pop.step(current)
        rates.append(pop.size * steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def rate_long_steps(fmu_path: Path, neuron: NeuronParams, method: str, steps: int, k: int = 10,
                    repeats: int = 5) -> float:
    tile = load_fmu(fmu_path).instantiate("bench", neuron=neuron, method=method)
    current = np.full(tile.n, DRIVE_A)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(max(steps // k, 1)):
            tile.step(current, k * 1e-3)
        rates.append(tile.n * k * max(steps // k, 1) / (time.perf_counter() - t0))
    tile.close()
    return statistics.median(rates)


def rate_cosim(fmu_path: Path, neuron: NeuronParams, method: str, steps: int, repeats: int = 5) -> float:
    return statistics.median(run_cosim([fmu_path], duration_s=steps * 1e-3, bias_a=DRIVE_A, method=method,
                                       neuron=neuron).neuron_updates_per_s for _ in range(repeats))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 1024])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--methods", nargs="+", default=["incremental", "exact", "euler"])
    ap.add_argument("--resets", nargs="+", default=["paper", "alternating"])
    args = ap.parse_args()
    rows, builds = [], []
    with tempfile.TemporaryDirectory(prefix="memslam-bench-fmu-") as tmp:
        for n in args.sizes:
            times = [build_fmu(Path(tmp) / f"tile{n}_{r}.fmu", n).build_s for r in range(3)]
            builds.append(dict(n_neurons=n, build_s=statistics.median(times)))
            print(f"hwsim fmu build --neurons {n}: {statistics.median(times):.2f} s (median of 3)", flush=True)
            path = Path(tmp) / f"tile{n}_0.fmu"
            for reset, method in ((r, m) for r in args.resets for m in args.methods):
                nr = NeuronParams(reset=reset)
                fmu_pop = FMUPopulation(n, nr, method=method, fmu=path)
                r = dict(n_neurons=n, reset=reset, method=method,
                         mlif_numba_updates_per_s=rate_population(MLIFPopulation(n, nr, method=method), args.steps),
                         fmu_population_updates_per_s=rate_population(fmu_pop, args.steps),
                         cosim_master_updates_per_s=rate_cosim(path, nr, method, args.steps),
                         fmu_step_10dt_updates_per_s=rate_long_steps(path, nr, method, args.steps))
                fmu_pop.close()
                rows.append(r)
                print(f"N = {n:5d} {reset:11s} {method:11s}  MLIFPopulation {r['mlif_numba_updates_per_s']:9.3e}  "
                      f"FMUPopulation {r['fmu_population_updates_per_s']:9.3e}  "
                      f"cosim {r['cosim_master_updates_per_s']:9.3e}  "
                      f"FMU h = 10 dt {r['fmu_step_10dt_updates_per_s']:9.3e}  neuron-updates/s", flush=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    out = dict(dt_s=1e-3, drive_a=DRIVE_A, steps=args.steps, cpu_count=os.cpu_count(), machine=platform.machine(),
               load_average_1min=load, builds=builds, results=rows)
    path = Path(__file__).parent / "results" / "fmu.json"
    atomic_write_text(path, json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
