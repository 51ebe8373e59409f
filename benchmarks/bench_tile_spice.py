"""ngspice wall time per simulated second for crossbar tiles, with the SPICE-vs-behavioural
agreement of each run (the acceptance budget of issue 3: 1 % column currents, 0.1 ms spike
times, 5 % energy).

Seeded uniform(-1, 1) weights on the paper's devices, 100 Hz random row spikes on the 1 ms
grid, 1 ms reads at 0.1 V (memristive-paper), the worst column mapped to 80 uA.

    python benchmarks/bench_tile_spice.py [--sizes 16 32] [--duration-s 0.1]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from hwsim.spice import SpiceOptions
from hwsim.tile import equivalence_case, simulate_tile_behavioural, simulate_tile_spice


def compare(n: int, duration_s: float, options: SpiceOptions) -> None:
    gp, gm, counts, drive = equivalence_case(n, duration_s, seed=n)
    t0 = time.perf_counter()
    beh = simulate_tile_behavioural(gp, gm, counts, drive=drive)
    t1 = time.perf_counter()
    ref = simulate_tile_spice(gp, gm, counts, drive=drive, options=options)
    t2 = time.perf_counter()
    err_i = np.abs(beh.column_current_a - ref.column_current_a).max() / np.abs(ref.column_current_a).max()
    same = all(a.size == b.size for a, b in zip(beh.spike_times_s, ref.spike_times_s))
    dts = [np.abs(a - b).max() for a, b in zip(beh.spike_times_s, ref.spike_times_s) if a.size == b.size and a.size]
    print(f"{n}x{n} tile, {duration_s * 1e3:g} ms (max step {options.max_step_s:g} s, reltol {options.reltol:g}): "
          f"ngspice {t2 - t1:.1f} s = {(t2 - t1) / duration_s:.0f} s per simulated s; behavioural {t1 - t0:.2f} s")
    print(f"  column currents max error {err_i:.2e} of the largest; spikes "
          f"{sum(s.size for s in ref.spike_times_s)} SPICE / {sum(s.size for s in beh.spike_times_s)} behavioural "
          f"(same per column: {same}), max |dt| {max(dts) * 1e3 if dts else float('nan'):.4f} ms; "
          f"energy {ref.total_j:.4g} J vs {beh.total_j:.4g} J ({abs(beh.total_j / ref.total_j - 1):.2e})", flush=True)
    # conditioning: how far do the behavioural spikes move for a current change the size of
    # the measured error? A membrane that creeps up to V_th turns a tiny current error
    # into a large time shift; that is physics, not a model difference.
    nudged = simulate_tile_behavioural(gp, gm, counts, drive=dataclasses.replace(drive, gain=drive.gain * (1 + err_i)))
    shifts = [(j, np.abs(a - b).max()) for j, (a, b) in enumerate(zip(beh.spike_times_s, nudged.spike_times_s))
              if a.size == b.size and a.size]
    j_worst, worst = max(shifts, key=lambda x: x[1]) if shifts else (-1, float("nan"))
    print(f"  conditioning: a {err_i:.1e} relative current change moves behavioural spikes by up to "
          f"{worst * 1e3:.4f} ms (column {j_worst})", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[16, 32])
    ap.add_argument("--duration-s", type=float, default=0.1)
    ap.add_argument("--max-step-s", type=float, default=5e-5)
    ap.add_argument("--reltol", type=float, default=1e-5)
    args = ap.parse_args()
    opts = SpiceOptions(max_step_s=args.max_step_s, reltol=args.reltol)
    for n in args.sizes:
        compare(n, args.duration_s, opts)


if __name__ == "__main__":
    main()
