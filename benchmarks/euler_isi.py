"""Inter-spike-interval error of the paper's forward Euler (eq. 2) against the exact integrator.

    .venv/bin/python benchmarks/euler_isi.py

Constant currents from just above rheobase (V_th / M0 = 1.25 uA) to 3 uA, dt = 1 ms,
2 s of neuron time; the ISI is the mean of the first three intervals (M drifts by a few
ohm per spike, so later intervals lengthen slightly, and near rheobase the cell stops).
Writes benchmarks/results/euler_isi.json and prints a markdown table.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hwsim import simulate_neuron
from hwsim.support import atomic_write_text

CURRENTS_A = (1.26e-6, 1.3e-6, 1.35e-6, 1.4e-6, 1.5e-6, 1.75e-6, 2.0e-6, 2.5e-6, 3.0e-6)


def first_isis(current_a: float, method: str, n: int = 3, duration_s: float = 2.0):
    tr = simulate_neuron(np.full(int(duration_s / 1e-3), current_a), dt_s=1e-3, method=method)
    isi = np.diff(tr.spike_times_s)
    return (float(np.mean(isi[:n])) if isi.size >= n else float("nan")), tr.n_spikes


def main() -> None:
    rows = []
    print("| I [uA] | spikes exact/Euler in 2 s | ISI exact [ms] | ISI Euler [ms] | Euler - exact [ms] | [dt] |")
    print("|---:|---:|---:|---:|---:|---:|")
    for i in CURRENTS_A:
        ex, n_ex = first_isis(i, "exact")
        eu, n_eu = first_isis(i, "euler")
        err = eu - ex
        rows.append(dict(current_a=i, isi_exact_s=ex, isi_euler_s=eu, error_s=err, spikes_exact=n_ex,
                         spikes_euler=n_eu))
        print(f"| {i * 1e6:.2f} | {n_ex}/{n_eu} | {ex * 1e3:.3f} | {eu * 1e3:.3f} | {err * 1e3:+.3f} | {err / 1e-3:+.2f} |")
    path = Path(__file__).parent / "results" / "euler_isi.json"
    atomic_write_text(path, json.dumps(rows, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
