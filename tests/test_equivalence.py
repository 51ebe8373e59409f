"""SPICE (ngspice) vs behavioural "exact" MLIF neuron: the device layer's central claim.

Bounds (from the acceptance list): the same number of spikes, every spike time within
0.1 ms, membrane RMS difference below 1 % of V_th (samples within 0.1 ms of a spike left
out, see hwsim.validate.compare), memristance within 0.1 %. Measured margins are about
10x (spike times) to 50x (RMS) inside them; `hwsim validate` prints the same table.
"""

from __future__ import annotations

import pytest

from hwsim import NeuronParams, spice
from hwsim.validate import equivalence_cases, run_case

pytestmark = pytest.mark.spice

CASES = list(equivalence_cases(quick=False, n_random=24))


def test_there_are_enough_cases():
    assert sum(c.name.startswith("random") for c in CASES) >= 20


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_spice_equals_behavioural(case):
    r = run_case(case, spice.simulate_neuron)
    v_th = NeuronParams().v_th_v
    assert r.n_spikes_ref == r.n_spikes_model
    if r.n_spikes_ref:
        assert r.max_spike_dt_s <= 0.1e-3
    assert r.v_rms_v < 0.01 * v_th
    assert r.m_max_rel < 1e-3


def test_spiking_cases_do_spike():
    # guard: the comparison above is about spike timing, so most cases must spike
    spiking = [run_case(c, spice.simulate_neuron).n_spikes_ref for c in CASES[:4]]
    assert sum(n > 3 for n in spiking) >= 3
