"""metrics.json's spike accounting: the neurons' spikes against the synapses' row reads.

A crossbar reads a spiking row once per 1 ms step, so a cell's second spike in a step is
not seen by the synapses (docs/design.md#energy-ledger). :func:`spike_accounting` states
the fraction per network and for the flight, from the run's counters.
"""

from __future__ import annotations

from typing import Any

from hwsim import RunCounters, unseen_fraction

__all__ = ["spike_accounting"]


def spike_accounting(counters: RunCounters) -> dict[str, Any]:
    """``{"spikes", "row_reads", "spikes_unseen_fraction", "networks": {name: the same}}``:
    the neurons' spikes, the crossbars' row reads (``output_spikes``) and the fraction of
    spikes the synapses do not see, for the flight and per network."""
    nets = {name: {"spikes": n.spikes, "row_reads": int(n.output_spikes),
                   "spikes_unseen_fraction": unseen_fraction(n.spikes, int(n.output_spikes))}
            for name, n in counters.networks.items()}
    spikes, rows = counters.spikes(), counters.row_reads()
    return {"spikes": spikes, "row_reads": rows, "spikes_unseen_fraction": unseen_fraction(spikes, rows), "networks": nets}
