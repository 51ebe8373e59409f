"""Cross-check of the ``digital-loihi-sanafe`` profile against SANA-FE itself.

Builds a small spiking network in SANA-FE (the ``sanafe`` package, 2.2.9) on its bundled
Loihi architecture (``sanafe/examples/loihi.yaml``), runs it, and prices SANA-FE's own
event counts with memslam's ledger (:func:`hwsim.energy.energy_report`):

    SANA-FE event (run summary)                 memslam counter        price (profile)
    neurons x timesteps (soma accesses)         neuron_steps           neuron_step_j
    "spikes" (synapse lookups)                  synaptic_events        synaptic_event_j
    "packets_sent" (axon messages)              row_activations        routing_delivery_j + mean hops x routing_hop_j
    "neurons_fired"                             output_spikes          not priced by memslam

Every neuron is forced to update every step (``force_update``), as memslam's neurons do,
so SANA-FE's neuron updates equal memslam's neuron steps. The input layer sits on tile 0
and the output layer on the tile one east and one north of it, so every message makes one
east-west and one north-south hop: the 2 mean hops of the profile, at the mean of the two
hop prices. What SANA-FE prices and memslam does not is its soma's spike-out energy, once
per neuron that fires (docs/design.md#energy-ledger).

``sanafe`` is imported inside the functions: hwsim imports without it.
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any, Iterator, Mapping

import numpy as np

from .energy import NetworkCounters, RunCounters, energy_report, load_profile
from .errors import MemslamError
from .params import check_integer

__all__ = ["run_sanafe_network", "counters_from_sanafe", "sanafe_check"]

#: the tile of the output layer: SANA-FE's tile 5 on the 8 x 4 Loihi mesh is at x = 1, y = 1
#: (tile id = x * height + y), one east-west and one north-south hop from tile 0
_OUTPUT_TILE = 5


def _import_sanafe():
    try:
        import sanafe  # noqa: F401
        import sanafecpp
    except ImportError as exc:
        raise MemslamError(f"SANA-FE is missing (the Python package sanafe: pip install sanafe==2.2.9): {exc}") from None
    return sanafe, sanafecpp


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence file descriptor 1 (SANA-FE's C++ kernel prints its progress there)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def run_sanafe_network(n_inputs: int = 128, n_outputs: int = 128, timesteps: int = 100,
                       seed: int = 0) -> dict[str, Any]:
    """Run a two-layer LIF network on SANA-FE's bundled Loihi; its energies (J) and event counts.

    The ``n_inputs`` input neurons integrate a bias each (drawn from [0.15, 0.5) per step,
    threshold 1: one spike every 2 to 7 steps); each projects densely to all ``n_outputs``
    output neurons (weights uniform in [0, 0.1), leak 0.9, threshold 2). At most 1024
    neurons per layer: one Loihi core each.
    """
    n_inputs = check_integer(n_inputs, "n_inputs", minimum=1, maximum=1024)
    n_outputs = check_integer(n_outputs, "n_outputs", minimum=1, maximum=1024)
    timesteps = check_integer(timesteps, "timesteps", minimum=1, maximum=100_000)
    sanafe, sf = _import_sanafe()
    rng = np.random.default_rng(seed)
    arch = sanafe.load_loihi()
    net = sf.Network()
    inp = net.create_neuron_group("in", n_inputs, model_attributes={
        "threshold": 1.0, "leak_decay": 1.0, "reset": 0.0, "force_update": True})
    out = net.create_neuron_group("out", n_outputs, model_attributes={
        "threshold": 2.0, "leak_decay": 0.9, "reset": 0.0, "bias": 0.0, "force_update": True})
    for neuron, bias in zip(inp.neurons, rng.uniform(0.15, 0.5, n_inputs)):
        neuron.set_attributes(model_attributes={"bias": float(bias)})
    weights = rng.uniform(0.0, 0.1, n_inputs * n_outputs)
    inp.connect_neurons_dense(out, {"weight": weights.tolist()})
    inp.map_to_core(arch.tiles[0].cores[0])
    out.map_to_core(arch.tiles[_OUTPUT_TILE].cores[0])
    chip = sf.SpikingChip(arch)
    with _quiet_stdout():
        chip.load(net)
        res = chip.sim(timesteps=timesteps, processing_threads=1, message_trace=True)
    sent = [m for step in res["message_trace"] for m in step if not m["placeholder"]]
    hops = sum(int(m["hops"]) for m in sent)
    ew = sum(abs(int(m["dest_x"]) - int(m["src_x"])) for m in sent)
    energy = res["energy"]
    return {
        "timesteps": int(res["timesteps_executed"]),
        "n_neurons": n_inputs + n_outputs,
        "sim_time_s": float(res["sim_time"]),
        "energy_j": {k: float(energy[k]) for k in ("total", "soma", "synapse", "dendrite", "network")},
        "neuron_updates": int(res["neurons_updated"]),
        "synaptic_events": int(res["spikes"]),      # SANA-FE's "spikes": synapse lookups
        "messages": int(res["packets_sent"]),
        "neurons_fired": int(res["neurons_fired"]),
        "hops": hops,
        "east_west_hops": ew,
        "north_south_hops": hops - ew,
        "mean_hops": hops / len(sent) if sent else 0.0,
    }


def counters_from_sanafe(run: Mapping[str, Any]) -> RunCounters:
    """A SANA-FE run (:func:`run_sanafe_network`) as memslam counters, one network."""
    # n_tiles: the two Loihi cores used (priced by static power only, 0 in both Loihi profiles)
    n = NetworkCounters(n_tiles=2, steps=run["timesteps"], n_neurons=run["n_neurons"],
                        row_activations=run["messages"], synaptic_events=run["synaptic_events"],
                        output_spikes=run["neurons_fired"])
    return RunCounters(duration_s=run["sim_time_s"], networks={"sanafe": n})


def sanafe_check(n_inputs: int = 128, n_outputs: int = 128, timesteps: int = 100, seed: int = 0,
                 profile: str = "digital-loihi-sanafe", baseline: str = "digital-loihi") -> dict[str, Any]:
    """SANA-FE's total energy against memslam's ledger on the same counts.

    Returns a plain dict: ``sanafe_energy_j``, ``memslam_energy_j`` (``profile``),
    ``relative_difference`` ((memslam - SANA-FE) / SANA-FE), the same for ``baseline``
    (``baseline_energy_j``, ``baseline_relative_difference``), SANA-FE's breakdown and
    counts (``sanafe``) and memslam's breakdowns (``memslam_breakdown_j``,
    ``baseline_breakdown_j``). Raises :class:`~hwsim.errors.MemslamError` if sanafe is
    not installed.
    """
    run = run_sanafe_network(n_inputs=n_inputs, n_outputs=n_outputs, timesteps=timesteps, seed=seed)
    counters = counters_from_sanafe(run)
    ref = run["energy_j"]["total"]
    mine = energy_report(counters, load_profile(profile))
    base = energy_report(counters, load_profile(baseline))
    return {
        "profile": mine.profile,
        "baseline_profile": base.profile,
        "sanafe_energy_j": ref,
        "memslam_energy_j": mine.total_energy_j,
        "relative_difference": (mine.total_energy_j - ref) / ref,
        "baseline_energy_j": base.total_energy_j,
        "baseline_relative_difference": (base.total_energy_j - ref) / ref,
        "memslam_breakdown_j": dict(mine.components_j),
        "baseline_breakdown_j": dict(base.components_j),
        "counters": counters.to_dict(),
        "sanafe": run,
    }
