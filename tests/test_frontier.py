"""The energy-accuracy frontier (benchmarks/energy_frontier.py, docs/devices.md#energy-and-accuracy):
the neuron family a keeps every spike and scales the energy terms as derived, the read
knobs are priced from the counters' decomposition, an infeasible design is refused, and the
Pareto selection keeps exactly the undominated points."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import energy_frontier as ef  # noqa: E402
from hwsim.energy import energy_report, load_profile, network_counters, RunCounters  # noqa: E402
from slam.pose_cells import PoseCellNetwork, PoseCellParams  # noqa: E402

SHAPE = (12, 12, 12)


def _flown(a: float):
    """A 12^3 network of the family a, packet injected, 200 steps moving (2 frames of 100)."""
    neuron, memristor = ef.neuron_family(a)
    base = PoseCellParams(shape=SHAPE)
    p = replace(base, **{f: getattr(base, f) * a for f in ef.CURRENT_FIELDS})
    net = PoseCellNetwork(p, neuron=neuron, memristor=memristor)
    net.inject_packet((4, 5, 6), 2.0)
    spikes = []
    for _ in range(2):
        net.start_frame()
        net.run_steps(100, (2.5, -1.0), 1e-3, 1e-3, heading_offset_rad=0.4)
        spikes.append(net.frame_counts.copy())
        net.end_frame()
    return net, spikes


@pytest.fixture(scope="module")
def family():
    return {a: _flown(a) for a in (1.0, 2.0 ** -3)}


def test_the_neuron_family_keeps_every_spike_to_the_bit(family):
    (n1, s1), (na, sa) = family[1.0], family[2.0 ** -3]
    assert sum(int(s.sum()) for s in s1) > 0
    for f1, fa in zip(s1, sa):
        assert np.array_equal(f1, fa)
    assert np.array_equal(n1.pop.v_v, na.pop.v_v)          # the membrane: the same doubles
    assert np.array_equal(n1.pop.phi_v_s, na.pop.phi_v_s)   # the flux too, so M -> M / a
    assert n1.spike_total == na.spike_total and n1.crossbar.counters().totals()["cell_reads"] == \
        na.crossbar.counters().totals()["cell_reads"]


def test_the_family_scales_the_neuron_energy_and_the_read_conductance_by_a(family):
    a = 2.0 ** -3
    (n1, _), (na, _) = family[1.0], family[a]
    e1, ea = n1.pop.energy_total, na.pop.energy_total
    for x1, xa in ((e1.source_j, ea.source_j), (e1.memristor_j, ea.memristor_j), (e1.reset_j, ea.reset_j)):
        assert x1 > 0 and xa == a * x1   # a power of two: exact
    g1 = n1.crossbar.counters().totals()["read_conductance_s"]
    ga = na.crossbar.counters().totals()["read_conductance_s"]
    assert ga == pytest.approx(a * g1, rel=1e-12)   # the shared memristor table: G -> a G
    # the ledger: the profile's C ratio prices the family (hwsim.energy.network_energy)
    run = RunCounters(0.2, {"n": network_counters(n1.crossbar, n1.pop)})
    paper = load_profile("memristive-paper")
    scaled = replace(paper, neuron_c_f=a * paper.neuron_c_f)
    assert energy_report(run, scaled).components_j["neurons"] == pytest.approx(
        a * energy_report(run, paper).components_j["neurons"], rel=1e-15)


def test_the_read_sum_decomposes_into_g_min_and_weight_parts(family):
    n1, _ = family[1.0]
    t = n1.crossbar.counters().totals()
    xb = n1.crossbar
    g_min_n, weight_a = ef.read_sums(t["read_conductance_s"], t["cell_reads"], xb.g_min_s, xb.gain_s_per_weight)
    assert g_min_n == 2 * xb.g_min_s * t["cell_reads"]
    # every cell read holds |W| <= W_max, and the sum of |W| is positive
    assert 0 < weight_a <= t["cell_reads"] * ef.w_max_a(1.0) * (1 + 1e-9)
    # re-priced at the run's own mapping it gives the run's own sum back
    assert g_min_n + xb.gain_s_per_weight * weight_a == pytest.approx(t["read_conductance_s"], rel=1e-12)


def test_feasibility_refuses_a_design_outside_the_device_range():
    w1 = ef.w_max_a(1.0)
    assert ef.feasibility(ef.Design(), w1) == ""          # the paper's read uses 0.4 % of the range
    assert ef.used_fraction(ef.Design(), w1) == pytest.approx(10.0 * 4e-6 / (1 / 100 - 1 / 20e3), rel=1e-12)
    # 10 mV for 10 ns needs G = 4 uA x 1 ms / 1e-10 V s = 40 S per cell: over 1/R_ON
    why = ef.feasibility(ef.Design(v_read_v=0.01, t_pulse_s=1e-8), w1)
    assert "synapse range" in why
    # the same read fits a 2^-8 neuron family on the paper's range? 40 S x 2^-8 = 0.16 S: no
    assert ef.feasibility(ef.Design(v_read_v=0.01, t_pulse_s=1e-8, a=2.0 ** -8), w1) != ""
    assert "longer than the step" in ef.feasibility(ef.Design(t_pulse_s=2e-3), w1)
    assert "1 nA floor" in ef.feasibility(ef.Design(a=1e-4), w1)
    # the edge: a design that uses exactly the whole range is feasible
    edge = ef.Design(t_pulse_s=1e-3 * ef.used_fraction(ef.Design(), w1))
    assert ef.used_fraction(edge, w1) == pytest.approx(1.0, rel=1e-12) and ef.feasibility(edge, w1) == ""


def test_pareto_front_of_a_synthetic_set():
    energy = [5.0, 1.0, 3.0, 2.0, 4.0, 1.0, 6.0]
    rmse = [0.1, 0.9, 0.3, 0.5, 0.35, 1.0, 0.1]
    # 0: (5, .1) kept; 1: (1, .9) kept; 2: (3, .3) kept; 3: (2, .5) kept; 4: dominated by 2;
    # 5: dominated by 1 (same energy, worse rmse); 6: dominated by 0 (same rmse, more energy)
    assert ef.pareto_front(energy, rmse) == [1, 3, 2, 0]
    assert ef.pareto_front([1.0, 1.0], [0.5, 0.5]) == [0]      # a tie is kept once
    assert ef.cheapest_within(energy, rmse, nominal_rmse=0.3, factor=1.1) == 2
    assert ef.cheapest_within(energy, rmse, nominal_rmse=0.01, factor=1.1) is None


def test_a_design_is_priced_by_the_derived_scaling_of_each_term(family):
    n1, _ = family[1.0]
    run = RunCounters(0.2, {"n": network_counters(n1.crossbar, n1.pop)})
    w1 = ef.w_max_a(1.0)
    d = ef.Design(v_read_v=0.05, t_pulse_s=1e-4, range_scale=10.0, a=0.25)
    assert ef.feasibility(d, w1) == ""
    got = ef.price(run, d, None, w1)
    base = ef.price(run, ef.Design(), None, w1)
    n = run.networks["n"]
    xb = n1.crossbar
    _, weight_a = ef.read_sums(n.read_conductance_s, n.cell_reads, xb.g_min_s, xb.gain_s_per_weight)
    g_min_syn = 1.0 / (10.0 * 20e3)
    reads = 0.05**2 * 1e-4 * 2 * g_min_syn * n.cell_reads + 0.05 * 1e-3 * 0.25 * weight_a   # V^2 t 2 G_min N + V dt a sum|W|
    assert got["synaptic_reads"] == pytest.approx(reads, rel=1e-12)
    assert got["neurons"] == pytest.approx(0.25 * base["neurons"], rel=1e-12)            # C ratio: x a
    assert got["sensing"] == pytest.approx(0.1 * base["sensing"], rel=1e-12)            # x t_pulse
    assert got["drivers"] == pytest.approx(0.25 * base["drivers"], rel=1e-12)            # C_wl V^2: x (V / 0.1)^2
    for k in ("routing", "h_bridges", "static"):                                         # no knob moves these
        assert got[k] == base[k]
