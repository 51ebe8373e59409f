"""ngspice seconds per simulated second for one MLIF neuron, and the SPICE/behavioural ratio.

    .venv/bin/python benchmarks/bench_spice.py [--duration-s 1.0]

Stimuli: the Fig. 2a step (1.5 uA) and a seeded random piecewise-constant current,
both over --duration-s. The behavioural side is hwsim.simulate_neuron ("exact", the
numpy reference that records every spike time) on the same stimulus.
Writes benchmarks/results/spice.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from hwsim import simulate_neuron, spice
from hwsim.support import atomic_write_text
from hwsim.validate import random_stimulus, step_current


def timed(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=1.0)
    args = ap.parse_args()
    d = args.duration_s
    rows = []
    spice.simulate_neuron(step_current(duration_s=0.01), dt_s=1e-3)  # load the library
    for name, current in (("step-1.5uA", step_current(duration_s=d)), ("random-seed0", random_stimulus(0, duration_s=d))):
        t_spice = timed(lambda: spice.simulate_neuron(current, dt_s=1e-3))
        t_beh = timed(lambda: simulate_neuron(current, dt_s=1e-3))
        rows.append(dict(stimulus=name, simulated_s=d, spice_s_per_sim_s=t_spice / d,
                         behavioural_s_per_sim_s=t_beh / d, ratio=t_spice / t_beh))
        print(f"{name:14s} ngspice {t_spice / d:7.3f} s per simulated s, behavioural {t_beh / d * 1e3:7.2f} ms "
              f"per simulated s, ratio {t_spice / t_beh:6.1f}", flush=True)
    path = Path(__file__).parent / "results" / "spice.json"
    atomic_write_text(path, json.dumps(dict(max_step_s=spice.SpiceOptions().max_step_s, results=rows), indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
