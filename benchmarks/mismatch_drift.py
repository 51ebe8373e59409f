"""The packet's drift at rest against neuron mismatch (not a test; the drift curve of
docs/devices.md#neuron-mismatch).

    .venv/bin/python benchmarks/mismatch_drift.py [--spreads 0 0.01 0.02 0.05 0.1 0.2] [--seeds 0 1 2]
        [--seconds 30] [--network xyz|yaw] [--workers 2] [--out benchmarks/results]
        [--trim-bits B] [--trim-range-v 0.01] [--trim-current-a 46e-6] [--name mismatch_drift]
        [--compare RESULTS.json] [--plot-only]

A pose-cell network of the Rat-SLAM (its default parameters and the loop's alternating
reset) holds a packet injected at its centre with no velocity, as in a hover, for
``--seconds`` of neuron time. Its neurons are drawn with one relative spread s for every
parameter of :class:`hwsim.NeuronMismatch`: C, M0, R_ON and R_OFF with sigma s, the threshold
with s x V_th. A continuous attractor of identical cells holds the packet where it was put;
cells that differ pull it towards the favoured ones (the known weakness of continuous
attractors), so the decoded pose walks. The drift is the decoded pose's displacement on the
torus from the end of the first second to the end, in cells per minute (x', y', z' as a
distance; the yaw network's third axis is its heading), and that displacement itself
(cells: a packet that moves once to a favoured site and stays there has a drift that falls
as 1 / seconds, a walking one a drift that does not). A run whose packet dies has no
drift (NaN) and is counted as silent.

With ``--trim-bits B`` (> 0) every comparator is trimmed at calibration (the remedy,
docs/devices.md#remedy-threshold-trim): a B-bit DAC over ``--trim-range-v`` sets each
threshold so that the cell's time to threshold at ``--trim-current-a`` is the nominal's.

Writes OUT/NAME.json (per spread and seed: drift, silent, spikes per step, the trim) and
OUT/NAME.png (drift against spread, each seed and the median); NAME is ``--name``
(mismatch_drift).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

#: decoded once per this many neuron steps (the loop's frames are 8-10 steps; the pose is
#: averaged over the last decode_steps in any case)
FRAME_STEPS = 50
#: the packet settles for this long before the drift is measured (s)
SETTLE_S = 1.0


def mismatch_of(spread: float, seed: int, v_th_v: float, trim: dict | None = None):
    """One relative spread for every parameter of NeuronMismatch (the threshold's in volts),
    with the trim's fields ``trim`` (trim_bits, trim_range_v, trim_current_a; none: no trim)."""
    from hwsim import NeuronMismatch

    return NeuronMismatch(c_sigma=spread, v_th_sigma_v=spread * v_th_v, m0_sigma=spread, r_on_sigma=spread,
                          r_off_sigma=spread, seed=seed, **(trim or {}))


def hold(spread: float, seed: int, seconds: float, network: str, trim: dict | None = None) -> dict:
    """One network at rest for ``seconds``: its drift (cells/min), whether it fell silent."""
    from slam.pose_cell_metrics import torus_offset_cells
    from slam.pose_cells import PoseCellNetwork
    from slam.run_config import RatSlamConfig

    cfg = RatSlamConfig()
    params = cfg.pose_cells_xyz if network == "xyz" else cfg.pose_cells_yaw
    mis = mismatch_of(spread, seed, cfg.neuron.v_th_v, trim)
    net = PoseCellNetwork(params, neuron=cfg.neuron, memristor=cfg.memristor, crossbar=cfg.crossbar,
                          mismatch=None if mis.ideal else mis)
    shape = np.array(params.shape, dtype=np.float64)
    net.inject_packet(shape / 2.0, 2.0)
    n_frames = int(round(seconds / (FRAME_STEPS * cfg.neuron.dt_s)))
    poses, spikes = [], 0
    t0 = time.perf_counter()
    for _ in range(n_frames):
        net.start_frame()
        net.run_steps(FRAME_STEPS, (0.0, 0.0), 0.0, 0.0, heading_rad=np.zeros(FRAME_STEPS))
        act = net.end_frame()
        spikes += act.spikes
        poses.append(act.pose_cells)
    poses = np.array(poses)
    settle = int(round(SETTLE_S / (FRAME_STEPS * cfg.neuron.dt_s)))
    silent = bool(np.any(np.isnan(poses[settle:])))
    drift = displacement = math.nan
    if not silent:
        steps = np.array([torus_offset_cells(b, a, shape) for a, b in zip(poses[settle:-1], poses[settle + 1:])])
        moved = steps.sum(axis=0)          # the walk unwrapped frame by frame
        minutes = (n_frames - settle) * FRAME_STEPS * cfg.neuron.dt_s / 60.0
        displacement = float(np.linalg.norm(moved))
        drift = displacement / minutes
    return {"spread": spread, "seed": seed, "network": network, "seconds": seconds, "silent": silent,
            "drift_cells_per_min": drift, "displacement_cells": displacement,
            "spikes_per_step": spikes / (n_frames * FRAME_STEPS),
            "wall_s": time.perf_counter() - t0, "trim_bits": mis.trim_bits, "trim_range_v": mis.trim_range_v,
            "trim_current_a": mis.trim_current_a}


def _trim_label(row: dict) -> str:
    bits = row.get("trim_bits", 0)
    return (f"threshold trim {bits} bits over {1e3 * row['trim_range_v']:g} mV at {1e6 * row['trim_current_a']:g} uA"
            if bits else "no trim")


def _medians(ax, rows: list[dict], color: str, label: str, style: str = "-o") -> None:
    spreads = sorted({r["spread"] for r in rows})
    med = []
    for s in spreads:
        d = [r["drift_cells_per_min"] for r in rows if r["spread"] == s]
        ax.plot([s] * len(d), d, ".", color=color, alpha=0.6)
        fin = [x for x in d if math.isfinite(x)]
        med.append(float(np.median(fin)) if fin else math.nan)
    ax.plot(spreads, med, style, color=color, label=label)


def plot(rows: list[dict], path: Path, compare: list[dict] | None = None) -> None:
    """Drift against spread (each seed and the median), with ``compare``'s rows (e.g. the
    untrimmed run) for reference."""
    from slam.plots import pyplot, save_figure

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    if compare:
        _medians(ax, compare, "tab:gray", f"median, {_trim_label(compare[0])}", "--o")
    _medians(ax, rows, "tab:blue", f"median over seeds, {_trim_label(rows[0])}")
    ax.set_xlabel("neuron mismatch s (sigma of C, M0, R_ON, R_OFF; V_th: s x V_th)")
    ax.set_ylabel("packet drift at rest [cells/min]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path, f"drift of the {rows[0]['network']} network's packet at rest, {rows[0]['seconds']:g} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spreads", nargs="+", type=float, default=[0.0, 0.01, 0.02, 0.05, 0.1, 0.2])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--network", choices=("xyz", "yaw"), default="xyz")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--trim-bits", type=int, default=0, help="threshold trim DAC bits (0: no trim)")
    ap.add_argument("--trim-range-v", type=float, default=None, help="the trim's full range (V)")
    ap.add_argument("--trim-current-a", type=float, default=None, help="the trim's reference drive I_ref (A)")
    ap.add_argument("--name", default="mismatch_drift", help="stem of the output files")
    ap.add_argument("--compare", type=Path, default=None, help="a results JSON drawn for reference (grey)")
    ap.add_argument("--plot-only", action="store_true", help="redraw OUT/NAME.png from OUT/NAME.json")
    args = ap.parse_args()
    from hwsim.support import atomic_write_text

    compare = json.loads(args.compare.read_text())["rows"] if args.compare else None
    if args.plot_only:
        plot(json.loads((args.out / f"{args.name}.json").read_text())["rows"], args.out / f"{args.name}.png", compare)
        return

    trim = {"trim_bits": args.trim_bits}
    trim.update({k: v for k, v in (("trim_range_v", args.trim_range_v), ("trim_current_a", args.trim_current_a))
                 if v is not None})
    jobs = [(s, k, args.seconds, args.network, trim) for s in args.spreads for k in args.seeds]
    with ProcessPoolExecutor(max_workers=max(args.workers, 1)) as pool:
        rows = list(pool.map(hold, *zip(*jobs)))
    for r in rows:
        print(f"spread {r['spread']:g} seed {r['seed']}: drift {r['drift_cells_per_min']:.3f} cells/min "
              f"(moved {r['displacement_cells']:.4f} cells), "
              f"{r['spikes_per_step']:.1f} spikes/step{' SILENT' if r['silent'] else ''} ({r['wall_s']:.0f} s)")
    args.out.mkdir(parents=True, exist_ok=True)
    doc = {"script": "benchmarks/mismatch_drift.py", "command": " ".join(["python", *sys.argv]),
           "date": time.strftime("%Y-%m-%d"), "rows": rows}
    atomic_write_text(args.out / f"{args.name}.json", json.dumps(doc, indent=1) + "\n")
    plot(rows, args.out / f"{args.name}.png", compare)
    print(f"wrote {args.out / (args.name + '.json')}, {args.name}.png")


if __name__ == "__main__":
    main()
