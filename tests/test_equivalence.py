"""SPICE (ngspice) vs behavioural "exact" MLIF neuron: the device layer's central claim.

Bounds: the device layer's acceptance list, :data:`hwsim.validate.TOLERANCES` (the same
number of spikes, every spike time within 0.1 ms, membrane RMS difference below 1 % of
V_th with the samples within 0.1 ms of a spike left out, see hwsim.validate.compare,
memristance within 0.1 %). They are requirements, not error estimates; the numerics sit
far inside them (spike times 9 us, RMS 0.018 % of V_th, M 1.6e-7). `hwsim validate`
prints the same table. The energy terms are bounded by what those differences, and
ngspice's tolerances, can move them (:func:`energy_bounds`).

The alternating reset (``NeuronParams.reset = "alternating"``, ``mlif_neuron_alt``) has
short cases among the others, and a long history (``long_alternating_case``: 20 s, about
2,000 spikes, 200 clock ticks), run once for the slow tests below beside the same
history with the paper's reset: the remedy, measured in SPICE.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hwsim import MemristorParams, MLIFPopulation, NeuronParams, spice
from hwsim.neuron import NeuronTrace
from hwsim.validate import TOLERANCES, Case, equivalence_cases, long_alternating_case, run_case, run_case_traces

pytestmark = pytest.mark.spice

LONG = long_alternating_case()
CASES = [c for c in equivalence_cases(quick=False, n_random=24) if c.name != LONG.name]


def energy_bounds(ref: NeuronTrace, model: NeuronTrace, case: Case, neuron: NeuronParams) -> dict[str, float]:
    """How far each SPICE energy term (``ref``) may be from the behavioural one (``model``), in J.

    - A spike that comes |dt_k| apart in the two traces leaves, for |dt_k|, one membrane
      near V_th and the other near V_reset: the source's power I V differs there by at
      most I_max V_th, the memristor's V^2 / M by V_th^2 / M_min.
    - Elsewhere the membranes differ by dV, the memristances by dM: by Cauchy-Schwarz
      int |dV| dt <= T rms(dV), so the source differs by I_max T rms(dV) and the memristor
      by (2 V_th T rms(dV) + V_th^2 T max|dM / M|) / M_min. rms(dV) is taken over every
      grid sample (near spikes too, which only adds); the grid stands for the continuous
      membranes, whose difference varies on their time scale (tau >= M_min C, 14 ms at
      M0) against 1 ms samples: a factor 2 covers the sampling.
    - ngspice's trapezoid over steps h <= max_step of a membrane with tau >= tau_min errs
      by (h / tau_min)^2 / 12 of each term.
    - Each reset dumps C (V_th^2 - V_reset^2) / 2 in the model. The SPICE switch closes at
      V_th plus at most 50 mV / g_cmp (ngspice's step control through the comparator) and
      its Newton tolerance (reltol V_th + vntol), and the membrane restarts within
      v_release of V_reset: C V_th (50 mV / g_cmp + reltol V_th + vntol) + C v_rel^2 / 2 per reset.
    """
    o = spice.options_for(neuron)
    v_th, c = neuron.v_th_v, neuron.c_f
    t_run = case.duration_s
    i_max = float(np.max(np.abs(case.current_a)))
    m_min = float(min(ref.m_ohm.min(), model.m_ohm.min()))
    dt_sum = float(np.sum(np.abs(ref.spike_times_s - model.spike_times_s)))
    rms_all = 2.0 * float(np.sqrt(np.mean((ref.v_v - model.v_v) ** 2)))
    m_rel = float(np.max(np.abs(model.m_ohm / ref.m_ohm - 1.0)))
    quad = (o.max_step_s / (m_min * c)) ** 2 / 12
    e = model.energy
    per_reset = c * v_th * (50e-3 / o.comparator_gain + o.reltol * v_th + o.vntol_v) + 0.5 * c * o.v_release_v**2
    return {
        "source_j": i_max * (v_th * dt_sum + t_run * rms_all) + quad * e.source_j,
        "memristor_j": (v_th**2 * dt_sum + 2 * v_th * t_run * rms_all + v_th**2 * t_run * m_rel) / m_min
        + quad * e.memristor_j,
        "reset_j": model.n_spikes * per_reset,
    }


def assert_energies_match(ref: NeuronTrace, model: NeuronTrace, case: Case, neuron: NeuronParams) -> None:
    bounds = energy_bounds(ref, model, case, neuron)
    for name, bound in bounds.items():
        x, y = getattr(ref.energy, name), getattr(model.energy, name)
        assert abs(x - y) <= bound, f"{name}: SPICE {x:.6g} J, behavioural {y:.6g} J, bound {bound:.3g} J"
    # and ngspice's own books balance: source = memristor + resets + C V^2 / 2 left at the end,
    # to the trapezoid's error of the first two
    e = ref.energy
    stored = 0.5 * neuron.c_f * ref.v_v[-1] ** 2
    assert abs(e.source_j - e.memristor_j - e.reset_j - stored) <= bounds["source_j"] + bounds["memristor_j"]


def test_there_are_enough_cases():
    assert sum(c.name.startswith("random") for c in CASES) >= 20
    assert sum(c.reset == "alternating" for c in CASES) >= 3
    assert LONG.name in [c.name for c in equivalence_cases(quick=False)]  # hwsim validate runs it


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_spice_equals_behavioural(case):
    # the alternating cases also check, after every reset and tick, their bridge's orientation
    r, ref, model = run_case_traces(case, spice.simulate_neuron)
    v_th = NeuronParams().v_th_v
    assert r.n_spikes_ref == r.n_spikes_model
    if r.n_spikes_ref:
        assert r.max_spike_dt_s <= TOLERANCES["spike_time_s"]
    assert r.v_rms_v < TOLERANCES["v_rms_frac_vth"] * v_th
    assert r.m_max_rel < TOLERANCES["m_rel"]
    assert r.passed()
    assert_energies_match(ref, model, case, NeuronParams(reset=case.reset or "paper"))


def test_spiking_cases_do_spike():
    # guard: the comparison above is about spike timing, so most cases must spike
    spiking = [run_case(c, spice.simulate_neuron).n_spikes_ref for c in CASES[:4]]
    assert sum(n > 3 for n in spiking) >= 3


# ---------------------------------------------------------------------------------------
# the alternating reset over a long history, and the paper's reset over the same one
# ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def long_history():
    """The long case in SPICE and in the exact model, with each reset: {reset: (comparison, SPICE, model)}."""
    return {reset: run_case_traces(dataclasses.replace(LONG, reset=reset), spice.simulate_neuron)
            for reset in ("alternating", "paper")}


@pytest.mark.slow
def test_alternating_reset_equals_behavioural_over_a_long_history(long_history):
    r, ref, model = long_history["alternating"]
    assert LONG.duration_s >= 20.0
    assert r.n_spikes_ref >= 2000  # thousands of spikes
    assert r.n_spikes_ref == r.n_spikes_model  # every spike matched, in order
    assert r.max_spike_dt_s <= TOLERANCES["spike_time_s"]
    assert r.v_rms_frac_vth < TOLERANCES["v_rms_frac_vth"]
    assert r.m_max_rel < TOLERANCES["m_rel"]
    assert_energies_match(ref, model, LONG, NeuronParams(reset="alternating"))


@pytest.mark.slow
def test_the_remedy_holds_the_memristor_in_spice(long_history):
    m0 = MemristorParams().m0_ohm
    _, alt, alt_model = long_history["alternating"]
    r, paper, paper_model = long_history["paper"]
    # The claim, in numbers: the paper's reset takes M far from M0 (more than 10 %; the
    # model says 20 %: the flux only grows, by V_th T / 2 or so per interval of T), the
    # alternating one keeps it near M0 (within 1 %, and within a twentieth of the paper's
    # fall: successive intervals drive the device back and forth, so M moves by about one
    # interval's flux, |k| V_th T / (2 M0) = 3 ohm at T = 25 ms, plus the slow walk of the
    # differences between neighbouring intervals; the model says 0.25 %).
    fall = m0 - paper.m_ohm[-1]
    assert fall > 0.1 * m0
    # SPICE drifts as the model does: M is the integral of the membrane, and it stays within
    # the device layer's bound although the paper deck's spike times wander further
    assert np.max(np.abs(paper_model.m_ohm / paper.m_ohm - 1.0)) < TOLERANCES["m_rel"]
    dev = np.max(np.abs(alt.m_ohm - m0))
    assert dev < 0.01 * m0
    assert dev < fall / 20
    assert np.max(np.abs(alt_model.m_ohm - m0)) < 0.01 * m0
    assert r.n_spikes_ref < long_history["alternating"][0].n_spikes_ref  # the drift costs spikes


@pytest.mark.slow
def test_paper_reset_energy_over_the_long_history(long_history):
    r, ref, model = long_history["paper"]
    assert r.n_spikes_ref == r.n_spikes_model
    assert_energies_match(ref, model, LONG, NeuronParams())


@pytest.mark.slow
def test_the_bridge_flips_are_the_ledgers_toggles(long_history):
    """spice.simulate_neuron checked the orientation after every reset and every tick of the
    SPICE run (it raises otherwise), so the bridge flipped once per spike and per tick;
    MLIFPopulation counts the same flips for the energy ledger (polarity_toggles)."""
    _, ref, _ = long_history["alternating"]
    neuron = NeuronParams(reset="alternating")
    ticks = spice.clock_ticks(LONG.current_a.size, neuron)
    assert ticks.size == int(LONG.duration_s / neuron.clock_period_s) - 1  # none at the end of the run
    pop = MLIFPopulation(1, neuron, method="exact")
    for i in LONG.current_a:
        pop.step(np.array([i]))
    assert pop.spike_total == ref.n_spikes
    assert pop.toggles == ref.n_spikes + ticks.size


@pytest.mark.slow
@pytest.mark.parametrize("reset", ["alternating", "paper"])
def test_default_series_integrator_equals_spice_over_the_long_history(long_history, reset):
    """The default integrator ("series", hwsim.kernels) against the same SPICE run as
    "exact", within the device layer's bounds, and against "exact" within the series'
    own budget (tests/test_integrators.py: 1e-9 s over 20 s): what the SLAM's pose cells
    step with is held to SPICE directly, not only through "exact"."""
    from hwsim.neuron import simulate_neuron
    from hwsim.validate import compare

    r_ex, ref, model_ex = long_history[reset]
    neuron = NeuronParams(reset=reset)
    model = simulate_neuron(LONG.current_a, dt_s=LONG.dt_s, neuron=neuron, method="series")
    r = compare(LONG.name, ref, model, neuron.v_th_v)
    assert r.n_spikes_ref == r.n_spikes_model == r_ex.n_spikes_model > 1000
    if reset == "alternating":
        assert r.max_spike_dt_s <= TOLERANCES["spike_time_s"]
        assert r.v_rms_frac_vth < TOLERANCES["v_rms_frac_vth"]
    else:
        # the paper deck's spike times wander past the device bound for "exact" too
        # (test_the_remedy_holds_the_memristor_in_spice): the same comparison as exact's
        assert abs(r.max_spike_dt_s - r_ex.max_spike_dt_s) < 1e-9
    assert r.m_max_rel < TOLERANCES["m_rel"]
    assert np.max(np.abs(model.spike_times_s - model_ex.spike_times_s)) < 1e-9
    assert_energies_match(ref, model, LONG, neuron)
