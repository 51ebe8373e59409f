"""The SPICE subcircuits and the ngspice runner.

Bounds come from ngspice's settings (``SpiceOptions``: reltol, vntol, the time step it
took, read from the trace) and from the order of its method (Gear, order 2: on a flux
node driven by a known voltage the local error of a step h is (2/9) h^3 |v''|, so
(2/9) h^2 T max|v''| over a run of T), from the device's bounds (M >= R_ON), and from the
device layer's acceptance list (:data:`hwsim.validate.TOLERANCES`) where a value is a
requirement rather than an error.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from hwsim import MemristorParams, MLIFPopulation, NeuronParams, spice
from hwsim.errors import ParameterError, SpiceError
from hwsim.figures import FIG4_FREQUENCIES_HZ, lobe_area, sine_iv, spice_memristor_sine
from hwsim.validate import TOLERANCES, random_stimulus, step_current

pytestmark = pytest.mark.spice


def _first_spike_s(i_a: float, m_ohm: float, n: NeuronParams = NeuronParams()) -> float:
    """tau ln(V_inf / (V_inf - V_th)) with M frozen at ``m_ohm``."""
    v_inf = i_a * m_ohm
    return m_ohm * n.c_f * np.log(v_inf / (v_inf - n.v_th_v))


def test_fig2a_first_spike_spice():
    tr = spice.simulate_neuron(step_current(), dt_s=1e-3)
    # docs/errata.md#fig-2a: tau ln(V_inf/(V_inf - V_th)) = 25.8 ms, the acceptance bound
    # of the device layer is +- 0.1 ms
    assert tr.spike_times_s[0] == pytest.approx(25.8e-3, abs=TOLERANCES["spike_time_s"])
    # the switch reopens after every reset: a 300 ms step gives a regular train. With M
    # between M0 and the lowest M of the trace each interval lies between the closed forms
    # at those two values (comparison principle), widened by SPICE's timing error, which
    # the equivalence cases bound by TOLERANCES["spike_time_s"] per spike (two per interval)
    lo = _first_spike_s(1.5e-6, MemristorParams().m0_ohm) - 2 * TOLERANCES["spike_time_s"]
    hi = _first_spike_s(1.5e-6, tr.m_ohm.min()) + 2 * TOLERANCES["spike_time_s"]
    isi = np.diff(tr.spike_times_s)
    assert np.all((lo <= isi) & (isi <= hi))
    # 11 spikes: the 11th interval ends before 300 ms and a 12th cannot (by the same bounds)
    assert tr.spike_times_s[0] + 10 * lo < 0.3 < 12 * lo
    assert tr.n_spikes == 11


def test_reset_returns_to_zero_without_ringing():
    deck = spice.neuron_deck(step_current(2.5e-6, 0.1), dt_s=1e-3)
    vec = spice.run_deck(deck, ["mem", "v.x1.vrst#branch"])
    v, t = vec["mem"], vec["time"]
    o = spice.SpiceOptions()
    # closed: the switch carries more than half what it carries at the release voltage
    closed = np.abs(vec["v.x1.vrst#branch"]) > 0.5 * o.v_release_v / o.r_switch_ohm
    assert closed.any()
    # Gear integration of the 9 ns discharge: no ringing, so V_reset = 0 is undershot by no
    # more than ngspice's voltage tolerance (vntol + reltol |V| with V ~ 0)
    assert v.min() >= -(o.vntol_v + o.reltol * o.v_release_v)
    # right after each reset the membrane is within the release margin of 0 V: the switch
    # reopens at v_release, late by what ngspice lets its control overshoot (50 mV per step
    # through the comparator's gain) and the Newton tolerance, and the 2.5 uA input has
    # charged C for one step since
    after = np.flatnonzero(closed[:-1] & ~closed[1:]) + 1
    assert after.size >= 5
    bound = (o.v_release_v * (1 + o.reltol) + 50e-3 / o.comparator_gain + o.vntol_v
             + 2.5e-6 * (t[after] - t[after - 1]) / NeuronParams().c_f)
    assert np.all(np.abs(v[after]) <= bound)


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
    # the shared library is still usable afterwards: over 50 ms at 1.5 uA one spike (at
    # 25.8 ms; a second would need 51.6 ms, 1.6 ms more than the run, against a 0.1 ms budget)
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


def _coarse_area_error(v, i):
    """Discretisation error of lobe_area (a second-order rule): a third of the change when
    every other sample is dropped (Richardson), doubled for the asymptotic estimate."""
    return 2 * abs(lobe_area(v[::2], i[::2]) - lobe_area(v, i)) / 3


def test_memristor_sine_pinched_loop_area_falls_with_frequency():
    mem = MemristorParams()
    k = abs(mem.k_ohm_per_c)
    areas_spice, areas_beh, area_tol = [], [], []
    for f in FIG4_FREQUENCIES_HZ:
        t, v, i, m = spice_memristor_sine(f)
        tb, vb, ib, mb = sine_iv(f)
        # pinched: at each zero of the voltage the current is zero too: |i| = |v| / M with
        # M >= R_ON at the samples beside the zero, to ngspice's relative and current tolerances
        zeros = np.flatnonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0)
        assert zeros.size >= 3
        assert np.max(np.abs(i[zeros])) <= np.max(np.abs(v[zeros])) / mem.r_on_ohm * (1 + 1e-7) + 1e-15
        # SPICE memristance equals the flux-controlled model (eq. 11) along the drive. The
        # flux node integrates the source voltage (linear, so Newton is exact): Gear-2's
        # error (2/9) h^2 T max|v''| at ngspice's largest step h; the behavioural flux is the
        # trapezoid rule on its grid, error (1/12) hb^2 T max|v''|; the linear interpolation
        # of SPICE's M onto that grid errs by h^2 max|M''| / 8, with |M''| <= |k| |v'| / M
        # + k^2 v^2 / M^3 (eq. 11). A flux error moves M by |k| dphi / M^2
        w = 2 * np.pi * f
        amp = np.max(np.abs(v))
        h, hb, t_run = np.diff(t).max(), np.diff(tb).max(), t[-1]
        dphi = (2 / 9) * h**2 * t_run * amp * w**2 + (1 / 12) * hb**2 * t_run * amp * w**2
        m_lo = min(m.min(), mb.min())
        m2 = k * amp * w / m_lo + k**2 * amp**2 / m_lo**3
        m_tol = k * dphi / m_lo**2 + h**2 * m2 / 8 / m_lo + 1e-7
        assert np.max(np.abs(np.interp(tb, t, m) / mb - 1)) <= m_tol
        areas_spice.append(lobe_area(v, i))
        areas_beh.append(lobe_area(vb, ib))
        # the areas differ by the current's relative error (that of M) and by each
        # polygon's discretisation
        area_tol.append(m_tol * areas_beh[-1] + _coarse_area_error(v, i) + _coarse_area_error(vb, ib))
    assert all(a > 0 for a in areas_spice)
    assert all(a > b for a, b in zip(areas_spice, areas_spice[1:]))
    assert all(a > b for a, b in zip(areas_beh, areas_beh[1:]))
    assert np.all(np.abs(np.array(areas_spice) - areas_beh) <= area_tol)
    # the model and SPICE agree to 2 %: a guard on the bound above
    assert np.allclose(areas_spice, areas_beh, rtol=2e-2)


def test_custom_parameters_reach_the_deck():
    n, m = NeuronParams(c_f=4.5e-7, v_th_v=0.03), MemristorParams(m0_ohm=10e3)
    tr = spice.simulate_neuron(np.full(100, 4e-6), dt_s=1e-3, neuron=n, memristor=m)
    # comparison principle: the first spike lies between the closed forms at M0 and at the
    # M after it, widened by SPICE's spike-time budget (TOLERANCES)
    m_after = tr.m_ohm[int(np.ceil(tr.spike_times_s[0] / 1e-3))]
    first = _first_spike_s(4e-6, 10e3, n)
    assert first == pytest.approx(10e3 * 4.5e-7 * np.log(0.04 / (0.04 - 0.03)), rel=1e-15)
    assert first - TOLERANCES["spike_time_s"] <= tr.spike_times_s[0] <= _first_spike_s(4e-6, m_after, n) \
        + TOLERANCES["spike_time_s"]
    # and the parameters did arrive: the default neuron would fire at 25.8 ms, not here
    assert abs(tr.spike_times_s[0] - _first_spike_s(4e-6, 16e3)) > 4 * TOLERANCES["spike_time_s"]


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
    # the drive takes the device to R_ON, then to R_OFF, and back: both bounds are hit.
    # Past a bound both devices clip M exactly; ngspice prints it to 1e-9 of itself
    assert m_ref.min() == pytest.approx(m.r_on_ohm, rel=1e-9)
    assert m_ref.max() == pytest.approx(m.r_off_ohm, rel=1e-9)
    # the deck runs at reltol 1e-7: each device's M is a converged node voltage, good to
    # reltol |M| + vntol (1e-9 V on an M of 100 ohm and up, i.e. 1e-11): 1e-7 for their
    # difference (both err in the same direction at most; the two solve one circuit)
    np.testing.assert_allclose(m_x, m_ref, rtol=1e-7)
    # the currents V/M then differ by the same relative error, to 1e-6 of the largest for
    # abstol and the source's own convergence
    i1, i2 = vec["v1#branch"][1:], vec["v2#branch"][1:]
    np.testing.assert_allclose(i2, i1, rtol=1e-6, atol=1e-6 * np.abs(i1).max())
    # and both follow eq. (11) of the flux the reference integrated (reltol again)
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
    # the last open point sits on the threshold, just before the switch closes: ngspice lets
    # a switch's control overshoot by 50 mV per step, which the comparator's gain turns into
    # 50 mV / gain of membrane (0.5 uV), plus the Newton tolerance
    v_tol = 50e-3 / opts.comparator_gain + opts.reltol * n.v_th_v + opts.vntol_v
    assert np.all(np.abs(v[onsets - 1] - n.v_th_v) <= v_tol)
    # and the closing step is short: the membrane climbs at most (I M - V) / (M C) <= I / C,
    # so covering v_tol takes at most v_tol C / I (0.7 us at 1.3 uA)
    assert np.all(t[onsets] - t[onsets - 1] <= v_tol * n.c_f / 1.3e-6)


# ---------------------------------------------------------------------------------------
# the alternating reset's neuron (netlists/mlif_neuron_alt.lib)
# ---------------------------------------------------------------------------------------

ALT = NeuronParams(reset="alternating")


def test_clock_ticks_are_the_behavioural_clock_flips():
    # the behavioural population flips every orientation before steps 100, 200, 300 of a
    # 350-step run (0.1 s clock, 1 ms steps); the deck's clock ticks at those instants
    pop = MLIFPopulation(1, ALT)
    flips = [k for k in range(350) if pop.clock_flips(k)]
    np.testing.assert_array_equal(spice.clock_ticks(350, ALT), np.array(flips) * 1e-3)
    assert spice.clock_ticks(300, ALT).tolist() == pytest.approx([0.1, 0.2])  # none at the end of the run
    assert spice.clock_ticks(350, NeuronParams()).size == 0
    assert spice.clock_ticks(350, NeuronParams(reset="alternating", clock_period_s=0.0)).size == 0


def test_alternating_deck_is_self_contained_with_its_clock():
    deck = spice.neuron_deck(np.full(350, 1.5e-6), dt_s=1e-3, neuron=ALT)
    lines = [ln.strip().lower() for ln in deck.splitlines() if not ln.startswith("*")]
    assert not any(ln.startswith((".control", ".include", ".lib", ".endc")) for ln in lines)
    assert re.search(r"^\.subckt mlif_neuron_alt in clk", deck, re.M) and re.search(r"^\.subckt hp_memristor ", deck, re.M)
    assert re.search(r"^X1 mem clk mlif_neuron_alt ", deck, re.M)
    # the clock: 0 V, then one ramp of edge_s per tick, centred on it, alternately up and down
    text = re.search(r"^Vclk clk 0 PWL\((.*?)\)", deck, re.M | re.S).group(1).replace("\n+", " ")
    pts = np.array(text.split(), dtype=float).reshape(-1, 2)
    e = spice.options_for(ALT).edge_s
    np.testing.assert_allclose(pts[1::2, 0] + e / 2, [0.1, 0.2, 0.3], rtol=0, atol=1e-15)
    np.testing.assert_allclose(pts[2::2, 0] - e / 2, [0.1, 0.2, 0.3], rtol=0, atol=1e-15)
    assert pts[:, 1].tolist() == [0, 0, 1, 1, 0, 0, 1]
    # without a clock the pin is held low
    deck0 = spice.neuron_deck(np.full(350, 1.5e-6), dt_s=1e-3, neuron=NeuronParams(reset="alternating", clock_period_s=0.0))
    assert re.search(r"^Vclk clk 0 DC 0$", deck0, re.M)
    # the paper's reset keeps its own subcircuit, without a clock
    assert "mlif_neuron_alt" not in spice.neuron_deck(np.full(10, 1e-6), dt_s=1e-3)


def test_check_orientation_names_a_missed_flip():
    # node s: 0 V before the first event, then the parity of the events so far
    events = np.array([0.01, 0.1, 0.13])
    t = np.linspace(0.0, 0.2, 20001)
    s = (np.searchsorted(events + 20e-9, t) % 2).astype(float)  # each flip 20 ns after its event
    assert spice.check_orientation(t, s, events[[0, 2]], events[[1]]) == 3
    s_missed = np.where(t > 0.1, 1.0 - s, s)  # the flip after the tick at 0.1 s did not happen
    with pytest.raises(SpiceError, match=r"after the event at t = 0\.1 s") as info:
        spice.check_orientation(t, s_missed, events[[0, 2]], events[[1]])
    assert "\n" not in str(info.value)


def test_bridge_reverses_the_flux_at_each_tick_and_the_membrane_does_not_see_it():
    # 1.2 uA stays below the rheobase (V_th / M0 = 1.25 uA): only the clock flips the bridge
    cur = np.full(350, 1.2e-6)
    vec = spice.run_deck(spice.neuron_deck(cur, dt_s=1e-3, neuron=ALT), ["mem", "x1.xm.phi", "x1.s"])
    t, v, phi, s = vec["time"], vec["mem"], vec["x1.xm.phi"], vec["x1.s"]
    ticks = spice.clock_ticks(cur.size, ALT)
    assert spice.check_orientation(t, s, np.zeros(0), ticks) == 3
    # the device integrates s V: (1 - 2 s) V(in) through the bridge. ngspice's Gear-2 on the
    # flux node errs by (2/9) h^2 T max|v''| and the trapezoid below by (1/12) h^2 T max|v''|,
    # with |v''| <= (I / C) / (M0 C) below the rheobase; during each flip the bridge's
    # break-before-make gap and the ramp of s (t_logic = 1 ns) differ by at most V_th x 1 ns;
    # the bridge's switches take 2 r_br / M (2.5e-9 with 10 uohm) of V
    sign = 1.0 - 2.0 * s
    integral = np.concatenate(([0.0], np.cumsum(0.5 * (sign[1:] * v[1:] + sign[:-1] * v[:-1]) * np.diff(t))))
    h, t_run = np.diff(t).max(), t[-1]
    v2 = (1.2e-6 / ALT.c_f) / (MemristorParams().m0_ohm * ALT.c_f)
    tol = (2 / 9 + 1 / 12) * h**2 * t_run * v2 + ticks.size * ALT.v_th_v * 1e-9 + 2.5e-9 * np.abs(integral).max()
    assert np.max(np.abs(phi - integral)) <= tol
    # so the flux climbs before the first tick and falls after it, and so on
    for a, b, direction in ((0.02, 0.09, 1), (0.11, 0.19, -1), (0.21, 0.29, 1), (0.31, 0.349, -1)):
        assert direction * (phi[np.searchsorted(t, b)] - phi[np.searchsorted(t, a)]) > 0
    # the membrane sees M either way: across a flip it moves only as its slope (<= I / C)
    # allows in 2 us; had both pairs of switches been closed at once it would have been
    # shorted to ground
    for tick in ticks:
        j0, j1 = np.searchsorted(t, tick - 1e-6), np.searchsorted(t, tick + 1e-6)
        assert abs(v[j1] - v[j0]) <= (t[j1] - t[j0]) * 1.2e-6 / ALT.c_f


def test_alternating_reset_restarts_at_v_reset():
    # mlif_neuron_alt discharges towards v_reset - v_rel and reopens as the membrane passes
    # v_reset: the membrane restarts between the two (it cannot pass the source it discharges
    # to), and above v_reset by no more than ngspice's Newton tolerance (reltol |V| + vntol)
    o = spice.options_for(ALT)
    vec = spice.run_deck(spice.neuron_deck(np.full(100, 2.5e-6), dt_s=1e-3, neuron=ALT), ["mem", "v.x1.vrst#branch"])
    v, i_sw = vec["mem"], vec["v.x1.vrst#branch"]
    closed = np.abs(i_sw) > 0.5 * o.v_release_v / o.r_switch_ohm
    after = np.flatnonzero(closed[:-1] & ~closed[1:]) + 1
    assert after.size >= 8
    assert np.all(v[after] >= ALT.v_reset_v - o.v_release_v)
    assert np.all(v[after] <= ALT.v_reset_v + o.reltol * o.v_release_v + o.vntol_v)
    assert v.min() >= ALT.v_reset_v - o.v_release_v - o.vntol_v


def test_a_missed_flip_is_an_error():
    # with a sense filter of 10 ns the 1.3 ns closure of the reset switch never reaches the
    # flip-flop's threshold: the bridge does not flip at resets, and the check says so
    cur = random_stimulus(0, 0.2)
    o = spice.options_for(ALT)
    deck = spice.neuron_deck(cur, dt_s=1e-3, neuron=ALT)
    slow = re.sub(r"^(X1 mem clk mlif_neuron_alt .*)$", r"\1 t_sense=1e-08", deck, flags=re.M)
    assert slow != deck
    vec = spice.run_deck(slow, ["mem", "v.x1.vrst#branch", "x1.s"])
    onsets = spice.switch_onsets(vec["v.x1.vrst#branch"], 0.5 * o.v_release_v / o.r_switch_ohm)
    assert onsets.size >= 3
    with pytest.raises(SpiceError, match="orientation is wrong"):
        spice.check_orientation(vec["time"], vec["x1.s"], vec["time"][onsets], spice.clock_ticks(cur.size, ALT))
