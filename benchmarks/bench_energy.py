"""Energy per spike and per synaptic event of each hardware profile, beside Loihi and TrueNorth.

Runs the torus of docs/design.md#router-findings (24 x 24 x 24 MLIF cells, 7x7x7 Gaussian excitation of sigma
1.5 cells through a 64 x 64-tile crossbar, 300 uA per unit of kernel weight, global
inhibition 1 uA per spike of the last step, bias 0.25 uA) for one second from a seeded
packet, writes its counters, and prices them with every shipped profile. Also prints the
neuron's own energy per spike for the paper's 1.5 uA step (Fig. 2a).

    python benchmarks/bench_energy.py [--duration-s T] [--counters FILE.json]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hwsim import (Crossbar, CrossbarConfig, MLIFPopulation, RunCounters, gaussian_kernel_3d, network_counters,
                   save_counters, simulate_neuron, wraparound_weight_matrix)
from hwsim.report import build_reports, format_reports

GRID = (24, 24, 24)
EXC_A_PER_WEIGHT = 300e-6
INH_A_PER_SPIKE = 1e-6
BIAS_A = 0.25e-6


def run_torus(duration_s: float) -> tuple[RunCounters, MLIFPopulation]:
    w = wraparound_weight_matrix(GRID, gaussian_kernel_3d(1.5, 3))
    xb = Crossbar.from_weights(w, CrossbarConfig())
    pop = MLIFPopulation(GRID)
    x, y, z = np.unravel_index(np.arange(w.shape[0]), GRID)
    spikes = ((x - 12) ** 2 + (y - 12) ** 2 + (z - 12) ** 2) <= 4  # seed packet
    n_steps = int(round(duration_s / pop.neuron.dt_s))
    for _ in range(n_steps):
        i_a = EXC_A_PER_WEIGHT * xb.read_weighted(spikes) - INH_A_PER_SPIKE * spikes.sum() + BIAS_A
        spikes = pop.step(i_a.reshape(GRID)).ravel()
        xb.count_output_spikes(spikes)
    return RunCounters(duration_s=n_steps * pop.neuron.dt_s, networks={"position": network_counters(xb, pop)}), pop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=1.0)
    ap.add_argument("--counters", help="also write the run's counters (JSON) here")
    args = ap.parse_args()

    tr = simulate_neuron(np.full(1000, 1.5e-6), dt_s=1e-3)
    print(f"single MLIF cell, 1.5 uA step for 1 s (Fig. 2a): {tr.n_spikes} spikes, "
          f"{tr.energy.source_j / tr.n_spikes * 1e9:.3f} nJ per spike from the source "
          f"(memristor {tr.energy.memristor_j / tr.n_spikes * 1e9:.3f} nJ, reset {tr.energy.reset_j / tr.n_spikes * 1e9:.3f} nJ)")

    t0 = time.perf_counter()
    counters, pop = run_torus(args.duration_s)
    wall = time.perf_counter() - t0
    n = counters.networks["position"]
    e = pop.energy_total
    print(f"torus {GRID}: {n.output_spikes} spikes in {counters.duration_s:g} s "
          f"({n.output_spikes / n.steps:.1f} per step), {n.synaptic_events} synaptic events, "
          f"{n.n_tiles} tiles; simulated in {wall:.1f} s")
    print(f"  neuron energy {e.source_j:.3g} J from the sources: memristors {e.memristor_j:.3g} J, "
          f"resets {e.reset_j:.3g} J (the global inhibition holds the quiet cells far below 0 V)")
    if args.counters:
        save_counters(args.counters, counters)
        print(f"  counters written to {args.counters}")
    print()
    print(format_reports(build_reports(counters), "table", counters_name=args.counters or "(in memory)",
                         counters=counters), end="")


if __name__ == "__main__":
    main()
