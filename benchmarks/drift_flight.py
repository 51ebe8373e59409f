"""The pose cells over a 10-minute flight with a 2-minute hover, with each reset.

    .venv/bin/python benchmarks/drift_flight.py [--flight laps_hover] [--seed 0] [--out DIR]

Flies ``slam/flights/laps_hover.tum`` (laps, a 2-minute hover at a corner, laps again;
docs/design.md#evaluation-flights) twice, with the alternating reset (the SLAM's default,
docs/design.md#alternating-reset) and with the paper's reset, both networks on their
default integrator, and checks what the drift does to the circuit
(docs/design.md#memristor-drift):

- the packets stay one packet each: no frame split, and the spikes per neuron step of the
  last minute within 20 % of the first minute's;
- no cell drops below the working range: ``memristor_drift.cells_that_cannot_fire`` (cells
  whose V_th / M exceeds the largest drive the network delivers) is 0;
- the energy of the remedy per spike: the H-bridge flips priced by the profile.

Writes DIR/drift_flight.json and DIR/drift_flight.png (M quantiles and spikes per step of
both runs against time). Two runs of about 10 minutes of flight each: with two cores free,
about 5 minutes each, run side by side.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESETS = ("alternating", "paper")
RATE_TOLERANCE = 0.20    # issue 11: the last minute's spikes per step within 20 % of the first's


def fly(flight: str, seed: int, reset: str) -> dict:
    from dataclasses import replace

    from hwsim import energy_report, load_profile
    from slam.datasets import simulate
    from slam.ratslam import run_ratslam
    from slam.run_config import RatSlamConfig, simulation_config_for

    default = RatSlamConfig()
    cfg = replace(default, neuron=replace(default.neuron, reset=reset))
    ds = simulate(str(ROOT / "slam" / "flights" / f"{flight}.tum"), seed=seed, config=simulation_config_for(cfg),
                  progress=False)
    res = run_ratslam(ds, cfg)
    m = res.metrics
    profile = load_profile("memristive-paper")
    rep = energy_report(res.counters, profile)
    toggles = sum(n.polarity_toggles for n in res.counters.networks.values())
    return {"reset": reset, "rmse_m": m["rmse_m"], "odometry_rmse_m": m["odometry_rmse_m"],
            "spikes": m["spikes"], "split_frames": m["split_frames"], "silent_steps": m["silent_steps"],
            "packet_rate_minutes": m["packet_rate_minutes"], "memristor_drift": m["memristor_drift"],
            "polarity_toggles": int(toggles),
            "remedy_j_per_spike": toggles * profile.polarity_toggle_j / max(m["spikes"], 1),
            "energy_j": rep.total_energy_j,
            "drift": {k: np.asarray(v).tolist() for k, v in res.drift.items()}}


def verdict(run: dict) -> list[str]:
    """What the run shows against issue 11's acceptance (an empty list: all held)."""
    bad = []
    for name, rate in run["packet_rate_minutes"].items():
        if rate is None:
            bad.append(f"{name}: flight shorter than 2 minutes")
        elif not abs(rate["last_over_first"] - 1.0) <= RATE_TOLERANCE:
            bad.append(f"{name}: spikes per step {rate['first_minute']:.2f} -> {rate['last_minute']:.2f} "
                       f"(x{rate['last_over_first']:.3f})")
    for name, n in run["split_frames"].items():
        if n:
            bad.append(f"{name}: {n} split frame(s)")
    for name, d in run["memristor_drift"].items():
        if d["cells_that_cannot_fire"]:
            bad.append(f"{name}: {d['cells_that_cannot_fire']} cell(s) cannot fire (M min {d['m_min_ohm']:.0f} ohm)")
    return bad


def plot(runs: list[dict], path: Path, quantiles) -> None:
    from slam.plots import pyplot, save_figure

    plt = pyplot()
    nets = ("pose_cells_xyz", "pose_cells_yaw")
    fig, axes = plt.subplots(2, 2, figsize=(12, 6.4), sharex=True)
    for run, style in zip(runs, ("-", "--")):
        t = np.asarray(run["drift"]["t_s"])
        for j, name in enumerate(nets):
            m = np.asarray(run["drift"][name])
            axes[0][j].plot(t, m[:, 0] * 1e-3, style, lw=1.2, label=f"min, reset = {run['reset']}")
            axes[0][j].plot(t, m[:, list(quantiles).index(0.5)] * 1e-3, style, lw=1.0, alpha=0.6,
                            label=f"median, reset = {run['reset']}")
            axes[1][j].plot(t, np.asarray(run["drift"][f"{name}_spikes_per_step"]), style, lw=0.7,
                            label=f"reset = {run['reset']}")
            axes[0][j].set_title(name)
    axes[0][0].set_ylabel("M [kohm]")
    axes[1][0].set_ylabel("spikes per step")
    for ax in axes[1]:
        ax.set_xlabel("flight time [s]")
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
    axes[0][0].legend(fontsize=7)
    axes[1][0].legend(fontsize=7)
    save_figure(fig, path, "memristance and packet activity over a 10-minute flight with a 2-minute hover", dpi=100)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flight", default="laps_hover")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args()
    from hwsim.support import atomic_write_text, dumps_json
    from slam.run_metrics import DRIFT_QUANTILES

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=len(RESETS)) as pool:
        runs = list(pool.map(fly, [args.flight] * len(RESETS), [args.seed] * len(RESETS), RESETS))
    summary = []
    for run in runs:
        bad = verdict(run)
        run["acceptance"] = bad or "held"
        drift = run["memristor_drift"]
        print(f"reset = {run['reset']}: RMSE {run['rmse_m']:.3f} m (odometry {run['odometry_rmse_m']:.3f} m), "
              f"{run['spikes']} spikes, M min {drift['pose_cells_xyz']['m_min_ohm']:.0f} / "
              f"{drift['pose_cells_yaw']['m_min_ohm']:.0f} ohm, remedy {run['remedy_j_per_spike']:.3g} J per spike; "
              + ("acceptance held" if not bad else "; ".join(bad)))
        summary.append({k: v for k, v in run.items() if k != "drift"})
    plot(runs, out / "drift_flight.png", DRIFT_QUANTILES)
    atomic_write_text(out / "drift_flight.json",
                      dumps_json({"flight": args.flight, "seed": args.seed, "runs": summary}, nan_as_null=True,
                                 indent=1) + "\n")
    print(f"wrote {out / 'drift_flight.json'}, {out / 'drift_flight.png'}")


if __name__ == "__main__":
    main()
