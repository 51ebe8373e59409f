"""The SPICE subcircuits and the ngspice runner."""

from __future__ import annotations

import re

import numpy as np
import pytest

from hwsim import MemristorParams, NeuronParams, spice
from hwsim.errors import ParameterError, SpiceError
from hwsim.figures import FIG4_FREQUENCIES_HZ, lobe_area, sine_iv, spice_memristor_sine
from hwsim.validate import random_stimulus, step_current

pytestmark = pytest.mark.spice


def test_fig2a_first_spike_spice():
    tr = spice.simulate_neuron(step_current(), dt_s=1e-3)
    # ERRATA.md: tau ln(V_inf/(V_inf - V_th)) = 25.8 ms, +- 0.1 ms
    assert tr.spike_times_s[0] == pytest.approx(25.8e-3, abs=0.1e-3)
    # the switch reopens after every reset: a 300 ms step gives a regular train
    assert tr.n_spikes == 11
    assert np.all(np.abs(np.diff(tr.spike_times_s) - 25.8e-3) < 0.3e-3)


def test_reset_returns_to_zero_without_ringing():
    deck = spice.neuron_deck(step_current(2.5e-6, 0.1), dt_s=1e-3)
    vec = spice.run_deck(deck, ["mem", "v.x1.vrst#branch"])
    v = vec["mem"]
    closed = np.abs(vec["v.x1.vrst#branch"]) > 1e-5
    assert closed.any()
    # Gear integration of the 9 ns discharge: no undershoot below V_reset = 0 beyond 1 nV
    assert v.min() > -1e-9
    # right after each reset the membrane is within the release margin (1 uV) of 0 V
    after = np.flatnonzero(closed[:-1] & ~closed[1:]) + 1
    assert after.size >= 5
    assert np.all(np.abs(v[after]) < 2e-6)


def test_deck_is_self_contained_and_has_no_control_block():
    deck = spice.neuron_deck(random_stimulus(0), dt_s=1e-3)
    lines = [ln.strip().lower() for ln in deck.splitlines() if not ln.startswith("*")]
    assert not any(ln.startswith((".control", ".include", ".lib", ".endc")) for ln in lines)
    assert re.search(r"^\.subckt mlif_neuron", deck, re.M) and re.search(r"^\.subckt hp_memristor", deck, re.M)
    assert deck.rstrip().endswith(".end")


def test_run_deck_refuses_control_blocks():
    with pytest.raises(SpiceError, match=r"\.control"):
        spice.run_deck("t\nR1 a 0 1\n.control\nshell rm -rf /\n.endc\n.end\n")


def test_non_convergence_is_one_line_error_and_runner_recovers():
    bad = "t\nB1 0 a I = 1e-3*exp(100*V(a))\nC1 a 0 1p\n.tran 1u 1m 0 1u uic\n.end\n"
    with pytest.raises(SpiceError, match="[Tt]imestep too small") as info:
        spice.run_deck(bad)
    assert "\n" not in str(info.value)
    # the shared library is still usable afterwards
    tr = spice.simulate_neuron(step_current(1.5e-6, 0.05), dt_s=1e-3)
    assert tr.n_spikes == 1


def test_refused_deck_names_the_problem():
    with pytest.raises(SpiceError, match="unknown subckt"):
        spice.run_deck("t\nX1 a 0 nosuchcell\n.tran 1u 1m\n.end\n")


def test_current_above_switch_release_is_refused():
    with pytest.raises(ParameterError, match="reset switch"):
        spice.simulate_neuron(np.full(10, 1e-3), dt_s=1e-3)


def test_euler_is_not_a_spice_method():
    with pytest.raises(ParameterError, match="method"):
        spice.simulate_neuron(np.full(10, 1e-6), dt_s=1e-3, method="euler")


@pytest.mark.parametrize("name", ["a b", "x\nshell", "shell", ".control", "", "1abc", "a.b"])
def test_check_name_refuses_unsafe_text(name):
    with pytest.raises(ParameterError):
        spice.check_name(name)


def test_fmt_refuses_non_finite():
    with pytest.raises(ParameterError):
        spice.fmt(float("nan"))
    assert float(spice.fmt(1.2345678901234567e-7)) == 1.2345678901234567e-7


def test_missing_library_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("MEMSLAM_LIBNGSPICE", "/nonexistent/libngspice.so.0")
    with pytest.raises(SpiceError, match="MEMSLAM_LIBNGSPICE=/nonexistent/libngspice.so.0: no such file"):
        spice.find_libngspice()


def test_memristor_sine_pinched_loop_area_falls_with_frequency():
    areas_spice, areas_beh = [], []
    for f in FIG4_FREQUENCIES_HZ:
        t, v, i, m = spice_memristor_sine(f)
        tb, vb, ib, mb = sine_iv(f)
        # pinched: at each zero of the voltage the current is zero too
        zeros = np.flatnonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0)
        assert zeros.size >= 3
        assert np.max(np.abs(i[zeros])) < np.max(np.abs(v[zeros])) / 100.0 + 1e-12
        # SPICE memristance equals the flux-controlled model (eq. 11) along the drive
        assert np.max(np.abs(np.interp(tb, t, m) / mb - 1)) < 1e-4
        areas_spice.append(lobe_area(v, i))
        areas_beh.append(lobe_area(vb, ib))
    assert all(a > 0 for a in areas_spice)
    assert all(a > b for a, b in zip(areas_spice, areas_spice[1:]))
    assert all(a > b for a, b in zip(areas_beh, areas_beh[1:]))
    assert np.allclose(areas_spice, areas_beh, rtol=2e-2)


def test_custom_parameters_reach_the_deck():
    n, m = NeuronParams(c_f=4.5e-7, v_th_v=0.03), MemristorParams(m0_ohm=10e3)
    tr = spice.simulate_neuron(np.full(100, 4e-6), dt_s=1e-3, neuron=n, memristor=m)
    tau = 10e3 * 4.5e-7
    first = tau * np.log(0.04 / (0.04 - 0.03))
    assert tr.spike_times_s[0] == pytest.approx(first, abs=0.05e-3)


def _two_memristors_deck(m: MemristorParams, phi0_v_s: float = 0.0) -> str:
    # +1 V for 1 s (past R_ON), -1 V for 2 s (back through, past R_OFF), +1 V for 1 s
    pwl = "PWL(0 0 1e-6 1 1 1 1.000002 -1 3 -1 3.000002 1 4 1)"
    params = spice.memristor_params_text(m, phi0_v_s)
    return ("* hp_memristor (B-sources) and hp_memristor_x (XSPICE) side by side\n"
            ".options method=gear reltol=1e-7 abstol=1e-15 vntol=1e-9\n"
            + spice.library_text("hp_memristor.lib")
            + f"V1 p1 0 {pwl}\nV2 p2 0 {pwl}\n"
            + f"X1 p1 0 hp_memristor {params}\nX2 p2 0 hp_memristor_x {params}\n"
            + ".save i(v1) i(v2) v(x1.m) v(x2.m) v(x1.phi)\n"
            + ".tran 1e-3 4 0 1e-3 uic\n.end\n")


@pytest.mark.parametrize("phi0", [0.0, 0.2])
def test_compiled_memristor_equals_the_reference_through_both_bounds(phi0):
    m = MemristorParams()
    vec = spice.run_deck(_two_memristors_deck(m, phi0))
    m_ref, m_x = vec["x1.m"][1:], vec["x2.m"][1:] * m.r_on_ohm  # x2.m holds M / R_ON
    # the drive takes the device to R_ON, then to R_OFF, and back: both bounds are hit
    assert m_ref.min() == pytest.approx(m.r_on_ohm, rel=1e-9)
    assert m_ref.max() == pytest.approx(m.r_off_ohm, rel=1e-9)
    np.testing.assert_allclose(m_x, m_ref, rtol=1e-7)
    i1, i2 = vec["v1#branch"][1:], vec["v2#branch"][1:]
    np.testing.assert_allclose(i2, i1, rtol=1e-6, atol=1e-6 * np.abs(i1).max())
    # and both follow eq. (11) of the flux the reference integrated
    phi = vec["x1.phi"][1:]
    k = m.k_ohm_per_c
    eq11 = np.minimum(np.sqrt(np.maximum(2 * k * phi + m.m0_ohm**2, m.r_on_ohm**2)), m.r_off_ohm)
    np.testing.assert_allclose(m_x, eq11, rtol=1e-7)


def test_reset_switch_closes_at_the_threshold_crossing():
    # near rheobase the membrane creeps up to V_th; with 100 us steps the switch must still
    # close at the crossing, not a step before or after it
    n = NeuronParams()
    opts = spice.SpiceOptions(max_step_s=1e-4)
    deck = spice.neuron_deck(np.full(300, 1.3e-6), dt_s=1e-3, options=opts)
    vec = spice.run_deck(deck, ["mem", "v.x1.vrst#branch"])
    t, v, i_sw = vec["time"], vec["mem"], vec["v.x1.vrst#branch"]
    closed = np.abs(i_sw) > 0.5 * opts.v_release_v / opts.r_switch_ohm
    onsets = np.flatnonzero(closed[1:] & ~closed[:-1]) + 1
    assert onsets.size >= 2
    # the last open point sits on the threshold (to the comparator's 0.5 uV), just before the switch closes
    assert np.all(np.abs(v[onsets - 1] - n.v_th_v) < 1e-6)
    assert np.all(t[onsets] - t[onsets - 1] < 1e-6)
