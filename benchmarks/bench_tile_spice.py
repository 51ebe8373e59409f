"""ngspice wall time per simulated second for crossbar tiles, with the SPICE-vs-behavioural
agreement of each run (the acceptance budget of issue 3: 1 % column currents, 0.1 ms spike
times, 5 % energy) and ngspice's own account of the run (Newton iterations, time points).

Seeded uniform(-1, 1) weights on the paper's devices, 100 Hz random row spikes on the 1 ms
grid, 1 ms reads at 0.1 V (memristive-paper), the worst column mapped to 80 uA: the cases
of tests/test_tile.py (hwsim.validate.tile_equivalence_case, seed = size), at the tile's own ngspice
settings (hwsim.tile.tile_options) unless --max-step-s / --reltol are given.

    .venv/bin/python benchmarks/bench_tile_spice.py [--sizes 8 16 32] [--duration-s 0.1] [--columns-per-deck K]

``--columns-per-deck K`` runs each tile as decks of K columns (docs/design.md#tile-decks-by-columns);
without it, as the one deck ``hwsim netlist`` writes.

Writes benchmarks/results/tile_spice.json. The machine is shared: the load average before
and after each run is recorded with it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from hwsim import NeuronParams
from hwsim.support import atomic_write_text
from hwsim.tile import simulate_tile_behavioural, simulate_tile_spice, tile_equivalence_case, tile_options


def compare(n: int, duration_s: float, overrides: dict, columns_per_deck: int | None = None) -> dict:
    gp, gm, counts, drive = tile_equivalence_case(n, duration_s, seed=n)
    options = tile_options(NeuronParams(dt_s=drive.dt_s), drive.dt_s, **overrides)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    beh = simulate_tile_behavioural(gp, gm, counts, drive=drive)
    t1 = time.perf_counter()
    stats: dict[str, float] = {}
    ref = simulate_tile_spice(gp, gm, counts, drive=drive, options=options, stats=stats,
                              columns_per_deck=columns_per_deck)
    t2 = time.perf_counter()
    load1 = os.getloadavg()[0]
    err_i = float(np.abs(beh.column_current_a - ref.column_current_a).max() / np.abs(ref.column_current_a).max())
    same = all(a.size == b.size for a, b in zip(beh.spike_times_s, ref.spike_times_s))
    dts = [float(np.abs(a - b).max()) for a, b in zip(beh.spike_times_s, ref.spike_times_s)
           if a.size == b.size and a.size]
    err_e = abs(beh.total_j / ref.total_j - 1)
    n_ref = sum(s.size for s in ref.spike_times_s)
    print(f"{n}x{n} tile, {duration_s * 1e3:g} ms: ngspice {t2 - t1:.1f} s = {(t2 - t1) / duration_s:.0f} s per "
          f"simulated s (load average {load0:.1f} -> {load1:.1f}); behavioural {t1 - t0:.2f} s")
    print(f"  ngspice: {stats.get('iterations', 0):.0f} Newton iterations, {stats.get('accepted', 0):.0f} accepted + "
          f"{stats.get('rejected', 0):.0f} rejected time points, {stats.get('equations', 0):.0f} equations; "
          f"load {stats.get('load_s', 0):.1f} s of {stats.get('analysis_s', 0):.1f} s")
    print(f"  column currents max error {err_i:.2e} of the largest; spikes {n_ref} SPICE / "
          f"{sum(s.size for s in beh.spike_times_s)} behavioural (same per column: {same}), max |dt| "
          f"{max(dts) * 1e3 if dts else float('nan'):.4f} ms; energy {ref.total_j:.4g} J vs {beh.total_j:.4g} J "
          f"({err_e:.2e})", flush=True)
    # conditioning: how far do the behavioural spikes move for a current change the size of
    # the measured current error? A membrane that creeps up to V_th turns a tiny current
    # change into a large time shift.
    nudged = simulate_tile_behavioural(gp, gm, counts, drive=dataclasses.replace(drive, gain=drive.gain * (1 + err_i)))
    shifts = [(j, float(np.abs(a - b).max())) for j, (a, b) in enumerate(zip(beh.spike_times_s, nudged.spike_times_s))
              if a.size == b.size and a.size]
    j_worst, worst = max(shifts, key=lambda x: x[1]) if shifts else (-1, float("nan"))
    print(f"  conditioning: a {err_i:.1e} relative current change moves behavioural spikes by up to "
          f"{worst * 1e3:.4f} ms (column {j_worst})", flush=True)
    return {"size": n, "simulated_s": duration_s, "columns_per_deck": columns_per_deck, "spice_wall_s": t2 - t1, "spice_s_per_sim_s": (t2 - t1) / duration_s,
            "behavioural_wall_s": t1 - t0, "load_average_before": load0, "load_average_after": load1,
            "ngspice": stats, "options": dataclasses.asdict(options),
            "column_current_max_error": err_i, "spikes_spice": n_ref, "same_spike_counts": same,
            "spike_time_max_diff_s": max(dts) if dts else None, "energy_rel_error": err_e,
            "conditioning_shift_s": worst}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--duration-s", type=float, default=0.1)
    ap.add_argument("--max-step-s", type=float, default=None)
    ap.add_argument("--reltol", type=float, default=None)
    ap.add_argument("--columns-per-deck", type=int, default=None)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "tile_spice.json"))
    args = ap.parse_args()
    overrides = {k: v for k, v in (("max_step_s", args.max_step_s), ("reltol", args.reltol)) if v is not None}
    rows = [compare(n, args.duration_s, overrides, args.columns_per_deck) for n in args.sizes]
    cmd = "benchmarks/bench_tile_spice.py " + " ".join(
        ["--sizes", *map(str, args.sizes), "--duration-s", f"{args.duration_s:g}"]
        + [f"--{k.replace('_', '-')} {v:g}" for k, v in overrides.items()]
        + (["--columns-per-deck", str(args.columns_per_deck)] if args.columns_per_deck else []))
    atomic_write_text(args.out, json.dumps({"command": cmd, "cpus": os.cpu_count(), "results": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
