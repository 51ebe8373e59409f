"""The MLIF integrators over long histories: series and incremental against exact,
stability, resets.

The series integrator (the default) carries M, 1/M and the decay factor from a cell's
last sync and corrects them by series; the incremental one carries them from step to
step (hwsim.kernels). Every bound below follows from the integrator's error budget,
written where it is used.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hwsim import MemristorParams, MLIFPopulation, NeuronParams
from hwsim.errors import ParameterError
from hwsim import kernels
from hwsim.kernels import INCREMENTAL_D_MAX, SERIES_HG_MAX, SERIES_U_MAX
from hwsim.memristor import charge_from_flux, m_from_flux
from hwsim.neuron import euler_stable_m_ohm

N = NeuronParams()
# a device five times more mobile than the paper's, so that 20 s of firing take M from M0
# to R_ON (the paper's device needs minutes): c6 = (R_ON^2 - M0^2) / (2 k) = 0.129 V s
FAST_DEVICE = MemristorParams(mu_v_m2_per_v_s=5e-14)


def flux_for_m(m_ohm, p: MemristorParams):
    """The flux at which eq. (11) gives ``m_ohm`` (inside the bounds)."""
    return (np.asarray(m_ohm, dtype=np.float64) ** 2 - p.m0_ohm**2) / (2.0 * p.k_ohm_per_c)


def drifting_stimulus(n_steps: int, seed: int, neuron: NeuronParams, memristor: MemristorParams):
    """Piecewise-constant currents (50 ms pieces) of 0.8-3 times each cell's present
    rheobase V_th / M, generated along an exact run so that the cell keeps firing while M
    falls from M0 to R_ON. Returns the currents (n_steps, 4)."""
    rng = np.random.default_rng(seed)
    pop = MLIFPopulation(4, neuron, memristor, method="exact")
    cur = np.empty((n_steps, 4))
    for k in range(n_steps):
        if k % 50 == 0:
            level = rng.uniform(0.8, 3.0, 4) * neuron.v_th_v / pop.m_ohm
        cur[k] = level
        pop.step(level)
    return cur


def run_spikes(method: str, currents, neuron, memristor):
    """Spike counts and first-spike times (s, NaN without a spike) of every step."""
    pop = MLIFPopulation(currents.shape[1], neuron, memristor, method=method)
    counts = np.empty(currents.shape, dtype=np.int32)
    first = np.empty(currents.shape)
    for k, row in enumerate(currents):
        pop.step(row)
        counts[k] = pop.spike_count
        first[k] = k * neuron.dt_s + pop.spike_offset_s
    return counts, first, pop


@pytest.mark.parametrize("reset", ["paper", "alternating"])
def test_incremental_matches_exact_spike_times_over_20s_of_drift(reset):
    """20 s, four cells, M from M0 to near R_ON (paper reset) or held near M0 (alternating).

    Budget: the incremental M differs from the exact path's by at most d^2/2 relative with
    d <= INCREMENTAL_D_MAX = 3e-5 (4.5e-10), the decay factor by (x^3/6, x <= 11 d) below
    6e-12; an interval's relative error is then below 1e-9, so 20 s of intervals drift by
    at most 20 s x 1e-9 = 20 ns, far inside the acceptance bound of 10 us. Every spike of
    a step is compared through the step's count and the time of its first spike (the
    later ones of a step follow from the same state).
    """
    neuron = dataclasses.replace(N, reset=reset)
    cur = drifting_stimulus(20_000, seed=7, neuron=neuron, memristor=FAST_DEVICE)
    c_ex, t_ex, pop_ex = run_spikes("exact", cur, neuron, FAST_DEVICE)
    c_in, t_in, pop_in = run_spikes("incremental", cur, neuron, FAST_DEVICE)
    assert c_ex.sum() > 2000  # thousands of spikes
    assert np.array_equal(c_ex, c_in)
    fired = c_ex > 0
    err = np.abs(t_ex[fired] - t_in[fired])
    assert err.max() < 10e-6
    assert err.max() < 1e-7  # the budget above, with margin for rounding
    m_end = pop_ex.m_ohm
    if reset == "paper":
        # the drift the test is for: every cell went from 16 kohm to under 1 kohm
        assert np.all(m_end < 1000.0)
    else:
        # the alternating reset drives each device back in every other interval: M stays
        # near M0 (the flux of one interval and of one clock period at most)
        assert np.all(np.abs(m_end - FAST_DEVICE.m0_ohm) < 0.05 * FAST_DEVICE.m0_ohm)
    assert np.allclose(pop_in.phi_v_s, pop_ex.phi_v_s, rtol=0, atol=1e-9)


@pytest.mark.parametrize("reset", ["paper", "alternating"])
def test_series_matches_exact_spike_times_over_20s_of_drift(reset):
    """The default integrator over the same 20 s as the incremental one above.

    Budget (hwsim.kernels, SERIES_U_MAX = 3e-3): M and 1/M by series to u^4 leave 6e-14
    relative, the decay factor x^5 / 120 <= 1.0e-11, the predictor's 1/M to second order
    8.4e-9 on a term of dt / (2 M C) <= 0.5 of the predicted flux's correction, which
    places M at the midpoint: below 1e-11 relative on M; the crossing's ln q and the second
    segment's 1 - exp(-y) 9.3e-12 and 1.5e-13 relative. An interval's relative error is
    below 3e-11, 20 s of intervals drift by at most 20 s x 3e-11 = 0.6 ns: 1 ns is the bound.
    """
    neuron = dataclasses.replace(N, reset=reset)
    cur = drifting_stimulus(20_000, seed=7, neuron=neuron, memristor=FAST_DEVICE)
    c_ex, t_ex, pop_ex = run_spikes("exact", cur, neuron, FAST_DEVICE)
    c_se, t_se, pop_se = run_spikes("series", cur, neuron, FAST_DEVICE)
    assert MLIFPopulation(1).method == "series"  # the default
    assert c_ex.sum() > 2000
    assert np.array_equal(c_ex, c_se)
    fired = c_ex > 0
    err = np.abs(t_ex[fired] - t_se[fired])
    assert err.max() < 10e-6   # the acceptance bound
    assert err.max() < 1e-9    # the budget above
    assert np.allclose(pop_se.phi_v_s, pop_ex.phi_v_s, rtol=0, atol=1e-10)
    if reset == "paper":
        assert np.all(pop_ex.m_ohm < 1000.0)  # the drift to near R_ON happened


@settings(max_examples=200, deadline=None)
@given(m_ohm=st.floats(3000.0, 19900.0), v0=st.floats(0.0, 0.0199), over=st.floats(1.0005, 3.0),
       du=st.floats(-2e-3, 2e-3), alternating=st.booleans())
def test_series_crossing_equals_the_exact_cell(m_ohm, v0, over, du, alternating):
    """series_cross against exact_cell on one step of a cell that crosses V_th: where it
    accepts (dt / (M C) <= SERIES_HG_MAX, u inside SERIES_U_MAX, one crossing), the same
    state, spike time and energies to the series' truncation (3e-12 relative, see
    hwsim.kernels) and rounding; where it declines, it says so (the caller then takes the
    exact path). The carried values are a sync at a flux where M^2 differs by du."""
    mem = MemristorParams()
    neuron = dataclasses.replace(N, reset="alternating" if alternating else "paper")
    cst = kernels.neuron_constants(neuron, mem)
    phi = float(flux_for_m(m_ohm, mem))
    m_c = math.sqrt(m_ohm**2 * (1.0 + du))
    m_c = min(max(m_c, mem.r_on_ohm), mem.r_off_ohm)
    i_a = over * neuron.v_th_v / m_ohm / -math.expm1(-neuron.dt_s / (m_ohm * neuron.c_f))  # crosses in the step
    i_a = max(i_a, 1.001 * (neuron.v_th_v - v0 * math.exp(-neuron.dt_s / (m_ohm * neuron.c_f)))
              / (m_ohm * -math.expm1(-neuron.dt_s / (m_ohm * neuron.c_f))))
    ok, v, p, o, first, src, memj, rst = kernels.series_cross(v0, phi, 1.0, i_a, m_c, 1.0 / m_c, cst)
    ve, pe, oe, cnt, fe, se, me, re = kernels.exact_cell(v0, phi, 1.0, i_a, neuron.dt_s, cst)
    hg = neuron.dt_s / (m_ohm * neuron.c_f)
    if not ok:
        # declined only where a range is left: dt / (M C), a bound, u, or a second crossing
        assert hg > 0.9 * SERIES_HG_MAX or abs(du) > 0.9 * SERIES_U_MAX or cnt != 1 or m_c in (mem.r_on_ohm,
                                                                                              mem.r_off_ohm)
        return
    assert cnt == 1
    # the crossing time to the log's truncation, under 1e-11 of dt; V after the reset moves
    # with it by V_inf / tau x dt_err <= 0.25 V x 0.3 x 1e-11 = 7.5e-13 V
    assert first == pytest.approx(fe, rel=1e-10, abs=1e-14)
    assert v == pytest.approx(ve, rel=1e-9, abs=1e-12)
    assert p == pytest.approx(pe, rel=1e-12, abs=1e-16)
    assert o == oe
    for a, b in ((src, se), (memj, me), (rst, re)):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-20)


def test_series_crossings_are_taken_by_series_at_m0():
    """The ablation of the crossing by series: at M0 (dt / (M C) = 0.07) every single
    crossing is accepted by series_cross, so the exact path (its log and expm1 calls) is
    not what steps the firing cells; near R_ON (dt / (M C) = 11) it declines."""
    mem = MemristorParams()
    cst = kernels.neuron_constants(N, mem)
    i_a = np.linspace(1.3e-6, 1.0e-5, 50)
    for i in i_a:
        v0 = N.v_th_v * 0.999
        ok = kernels.series_cross(v0, 0.0, 1.0, float(i), mem.m0_ohm, 1.0 / mem.m0_ohm, cst)[0]
        assert ok
    phi_lo = float(flux_for_m(101.0, mem))
    assert not kernels.series_cross(0.019, phi_lo, 1.0, 3e-4, 101.0, 1.0 / 101.0, cst)[0]


@settings(max_examples=100, deadline=None)
@given(y=st.floats(0.0, SERIES_HG_MAX), q=st.floats(1.0, math.exp(SERIES_HG_MAX)))
def test_series_of_log_and_expm1_within_their_truncation(y, q):
    """1 - exp(-y) to y^10 (truncation y^10 / 11! <= 1.5e-13 relative) and ln q = 2 atanh z
    to z^11 (z^12 / (13 (1 - z^2)) <= 9.3e-12 relative) in the ranges the series path uses
    them; the bounds add rounding (a few 1e-16)."""
    assert kernels.expm1_neg_series(y) == pytest.approx(-math.expm1(-y), rel=2e-13, abs=1e-300)
    z = (q - 1.0) / (q + 1.0)
    assert kernels.ln_series(z) == pytest.approx(math.log(q), rel=1e-11, abs=1e-300)


def test_incremental_takes_the_fast_path_where_it_is_accurate():
    """At M0 and sub-threshold drive almost no cell needs the exact path, and the
    carried M stays within the Newton budget of eq. (11)."""
    pop = MLIFPopulation(500, method="incremental", backend="numpy")
    rng = np.random.default_rng(1)
    cur = rng.uniform(0.0, 1.2e-6, 500)  # below rheobase V_th / M0 = 1.25 uA
    for _ in range(300):
        pop.step(cur)
    st_ = pop.state()
    exact_m = m_from_flux(st_.phi, pop.memristor)
    # the carried M is M at the last step's midpoint flux: within one step's change
    # (d <= 3e-5 relative) of M at the present flux
    assert np.max(np.abs(st_.m / exact_m - 1)) < INCREMENTAL_D_MAX
    assert np.allclose(st_.g * st_.m, 1.0, rtol=0, atol=INCREMENTAL_D_MAX**2)
    assert np.allclose(st_.e, np.exp(-N.dt_s * st_.g / N.c_f), rtol=1e-12, atol=0)


@pytest.mark.parametrize("method", ["series", "incremental", "exact", "euler"])
@pytest.mark.parametrize("reset", ["paper", "alternating"])
@pytest.mark.parametrize("n_cells", [1000, 10_000])  # one block serially; blocks in parallel
def test_compiled_kernels_equal_the_numpy_reference(method, reset, n_cells):
    """hwsim.kernels against hwsim.neuron's numpy code: same spikes, state to rounding.

    Both evaluate the same expressions; numba may contract a*b+c into one FMA, which
    changes a result by at most one rounding (2^-53 relative) per operation, about 30
    operations per step on values below 0.03 V: 1e-15 V per step, not compounding
    (the relaxation contracts errors by exp(-dt/tau) < 1), so 1e-13 V covers 500 steps.
    """
    neuron = dataclasses.replace(N, reset=reset)
    pops = [MLIFPopulation(n_cells, neuron, method=method, backend=b) for b in ("numba", "numpy")]
    rng = np.random.default_rng(2)
    for k in range(500 if n_cells < 5000 else 100):
        cur = rng.uniform(0.0, 3e-6, n_cells) * (1.0 + 10.0 * (k % 50 < 5))
        out = [p.step(cur) for p in pops]
        assert np.array_equal(out[0], out[1])
    a, b = pops
    assert np.max(np.abs(a.v_v - b.v_v)) < 1e-13
    assert np.max(np.abs(a.phi_v_s - b.phi_v_s)) < 1e-15
    assert np.array_equal(a.polarity, b.polarity)
    assert a.toggles == b.toggles
    for name in ("source_j", "memristor_j", "reset_j"):
        x, y = getattr(a.energy_total, name), getattr(b.energy_total, name)
        assert x == pytest.approx(y, rel=1e-10, abs=1e-18)


@pytest.mark.parametrize("reset", ["paper", "alternating"])
@pytest.mark.parametrize("mobility", [1e-14, 1e-12])  # the paper's device; one whose flux spans both bounds
@pytest.mark.parametrize("sync", [True, False])       # as the incremental integrator calls it, and exact
def test_batched_exact_path_equals_the_plain_loop_bit_for_bit(reset, mobility, sync):
    """hwsim.kernels.exact_batch, the exact path in passes over chunks of cells (what the
    integrators run), against exact_batch_plain, exact_cell cell by cell (what they ran
    before): the same doubles in every state array and in the three energy sums, which
    both add cell after cell onto the same running totals.

    The cells cover each branch of exact_cell: membranes at and above V_th at the start
    (a crossing at t = 0), no current (the snap to 0 V), large currents (a second crossing
    in the step, which takes more passes of the batch), fluxes past both bounds of eq. (11),
    both orientations; 2,000 cells by index (in a shuffled order) and by range, more
    than a chunk."""
    from hwsim import kernels as K

    neuron = dataclasses.replace(N, reset=reset)
    mem = MemristorParams(mu_v_m2_per_v_s=mobility)
    n = 2000
    rng = np.random.default_rng(11)
    pop = MLIFPopulation(n, neuron, mem)
    st0 = pop.state()
    st0.v[:] = rng.uniform(-0.005, 0.025, n)
    st0.v[rng.random(n) < 0.1] = 0.0
    st0.v[rng.random(n) < 0.05] = neuron.v_th_v
    flux_span = np.array([mem.c5_v_s, mem.c6_v_s])
    st0.phi[:] = rng.uniform(1.5 * flux_span.min(), 1.5 * flux_span.max(), n)
    st0.polarity[:] = rng.choice([-1.0, 1.0], n)
    cur = rng.uniform(0.0, 3e-6, n) * np.where(rng.random(n) < 0.1, 100.0, 1.0)
    cur[rng.random(n) < 0.1] = 0.0
    pop.phi_v_s = st0.phi  # the carried values of the incremental path, from the flux
    idx = rng.permutation(n)[: 3 * n // 4].astype(np.intp)
    none = np.empty(0, dtype=np.intp)
    for cells, lo, count in ((idx, 0, idx.size), (none, 7, n - 7)):
        a, b = (K.NeuronState(*[x.copy() for x in st0]) for _ in range(2))
        e_a = K.exact_batch(a, cur, pop.constants, cells, lo, count, sync, 1e-3, 2e-3, 3e-3)
        e_b = K.exact_batch_plain(b, cur, pop.constants, cells, lo, count, sync, 1e-3, 2e-3, 3e-3)
        assert e_a == e_b
        for name, x, y in zip(K.NeuronState._fields, a, b):
            assert np.array_equal(x, y, equal_nan=True), name
        # the branches were taken
        assert np.sum(b.count >= 2) > 10 and np.sum(b.count == 1) > 100 and np.sum(b.count == 0) > 100
        assert np.sum(b.v == 0.0) > 10 and np.sum(b.first == 0.0) > 10
    if mobility > 1e-13:
        m = m_from_flux(b.phi, mem)
        assert np.sum(m == mem.r_on_ohm) > 10 and np.sum(m == mem.r_off_ohm) > 10


@settings(max_examples=60, deadline=None)
@given(m_ohm=st.floats(100.0, 20000.0), i_a=st.lists(st.floats(0.0, 3e-4), min_size=1, max_size=20),
       v0=st.floats(0.0, 0.0199), method=st.sampled_from(["series", "incremental", "exact"]),
       reset=st.sampled_from(["paper", "alternating"]))
def test_membrane_never_below_zero_under_non_negative_input(m_ohm, i_a, v0, method, reset):
    """The exact relaxation stays between V and I M, and resets go to V_reset = 0: with
    I >= 0 and V >= 0 the membrane cannot go negative, for any M in [R_ON, R_OFF]."""
    mem = MemristorParams()
    pop = MLIFPopulation(1, dataclasses.replace(N, reset=reset), mem, method=method)
    pop.phi_v_s = flux_for_m(min(max(m_ohm, mem.r_on_ohm), mem.r_off_ohm), mem)
    pop.v_v = v0
    for i in i_a:
        pop.step(np.array([i]))
        assert pop.v_v[0] >= 0.0
        assert pop.v_v[0] < N.v_th_v


@settings(max_examples=40, deadline=None)
@given(m_ohm=st.floats(1200.0, 20000.0), i_a=st.lists(st.floats(0.0, 3e-5), min_size=1, max_size=20))
def test_euler_never_below_zero_where_it_is_stable(m_ohm, i_a):
    """Eq. (2) is a convex combination of V and I M while dt / (M C) <= 1, i.e. M >= dt/C
    = 1111 ohm (between dt/(2C) and dt/C it is stable but undershoots). 20 steps add at
    most 20 V_th dt = 4e-4 V s of flux, which lowers M^2 by 2 |k| 4e-4 = 1.6e5 ohm^2: from
    1200 ohm, M stays above 1131 ohm."""
    mem = MemristorParams()
    pop = MLIFPopulation(1, N, mem, method="euler")
    pop.phi_v_s = flux_for_m(m_ohm, mem)
    for i in i_a:
        pop.step(np.array([i]))
        assert pop.v_v[0] >= 0.0


def test_euler_is_refused_where_it_is_unstable():
    mem = MemristorParams()
    pop = MLIFPopulation(4, N, mem, method="euler")
    limit = euler_stable_m_ohm(N)
    assert limit == pytest.approx(N.dt_s / (2 * N.c_f))
    pop.phi_v_s = flux_for_m([16e3, 16e3, 0.9 * limit, 16e3], mem)
    with pytest.raises(ParameterError) as exc:
        pop.step(np.full(4, 1e-6))
    msg = str(exc.value)
    assert "dt = 0.001 s" in msg and "C = 9e-07 F" in msg and "M = 500" in msg
    assert "\n" not in msg
    # the series, incremental and exact integrators take the same state
    for method in ("series", "incremental", "exact"):
        p = MLIFPopulation(4, N, mem, method=method)
        p.phi_v_s = flux_for_m([16e3, 16e3, 0.9 * limit, 16e3], mem)
        p.step(np.full(4, 1e-6))


def test_euler_overshoots_below_zero_where_it_is_refused():
    """The reason for the refusal: at M < dt/(2C) eq. (2) rings, measured on one cell."""
    mem = MemristorParams()
    n = NeuronParams()
    m = 0.8 * euler_stable_m_ohm(n)
    v = 0.01
    for _ in range(20):  # eq. (2) with I = 0 and M frozen: V <- V (1 - dt/(M C))
        v = v * (1.0 - n.dt_s / (m * n.c_f))
    assert abs(v) > 0.01  # it grows: |1 - dt/(M C)| = 1.5 > 1


def test_alternating_reset_holds_the_device_near_m0():
    """Each reset flips the memristor's orientation (and the clock flips every cell every
    clock period), so successive intervals drive it back and forth; the membrane's account
    is the paper's (source = memristor + reset + C V^2 / 2) and the flips are counted."""
    mem = MemristorParams()
    alt = MLIFPopulation(1, dataclasses.replace(N, reset="alternating"), mem, method="exact", backend="numpy")
    paper = MLIFPopulation(1, N, mem, method="exact", backend="numpy")
    spikes = 0
    for _ in range(5000):  # 5 s at 1.5 uA: about 190 spikes
        alt.step(np.array([1.5e-6]))
        paper.step(np.array([1.5e-6]))
        spikes += int(alt.spike_count[0])
    assert spikes > 150
    # the paper's reset lets M fall ~4 ohm per spike (tests/test_neuron.py); the
    # alternating one keeps the flux within one interval's, 25 ms x < 20 mV = 5e-4 V s,
    # plus one clock period's, 0.1 s x 20 mV = 2e-3 V s: |dM| < |k| 2.5e-3 / M0 = 31 ohm
    assert paper.m_ohm[0] < mem.m0_ohm - 2.0 * spikes
    assert abs(alt.m_ohm[0] - mem.m0_ohm) < abs(mem.k_ohm_per_c) * 2.5e-3 / mem.m0_ohm
    e = alt.energy_total
    stored = 0.5 * N.c_f * alt.v_v[0] ** 2
    assert e.source_j == pytest.approx(e.memristor_j + e.reset_j + stored, rel=1e-9)
    assert alt.toggles == spikes + alt.clock_ticks and alt.clock_ticks == 5000 // 100 - 1 + (5000 % 100 > 0)
    assert paper.toggles == 0


def test_alternating_reset_flips_at_the_crossing():
    """Within the step of a spike, the flux goes one way up to the crossing and the other
    way after it: against the paper's reset, the difference is twice the flux after it."""
    neuron = dataclasses.replace(N, reset="alternating", clock_period_s=0.0)
    pop = MLIFPopulation(1, neuron, method="exact", backend="numpy")
    ref = MLIFPopulation(1, dataclasses.replace(neuron, reset="paper"), method="exact", backend="numpy")
    i_a = 3e-6
    while not pop.spike_count[0]:
        pop.step(np.array([i_a]))
        ref.step(np.array([i_a]))
    assert pop.polarity[0] == -1.0 and ref.polarity[0] == 1.0
    # after the reset (V = 0) the membrane relaxes towards I M: int_0^h V = I M (h - tau (1 - e^-h/tau))
    h = neuron.dt_s - pop.spike_offset_s[0]
    m = float(pop.m_ohm[0])
    tau = m * neuron.c_f
    after = i_a * m * (h - tau * -math.expm1(-h / tau))
    # M differs from M0 by ~3 ohm here, so the closed form is good to 2e-4 relative
    assert ref.phi_v_s[0] - pop.phi_v_s[0] == pytest.approx(2.0 * after, rel=1e-3)
    # the membrane sees the same M either way (to the few ohm the fluxes differ by)
    assert pop.v_v[0] == pytest.approx(ref.v_v[0], rel=1e-6)


@pytest.mark.parametrize("method", ["series", "incremental", "exact", "euler"])
def test_cell_list_kernels_equal_the_block_kernels(method):
    """The kernels the fused pose-cell loop steps its active cells with (hwsim.kernels
    *_cells over a list of cells) against the block kernels over the whole population,
    with every cell outside the list quiet (V = 0, I = 0, which the block leaves as it is):
    the same spikes, V and flux to a few roundings (the list kernels gather, the block
    kernels run on slices; contraction to FMA may differ by one rounding per operation)."""
    n = 3000
    rng = np.random.default_rng(4)
    active = np.sort(rng.choice(n, n // 2, replace=False))
    neuron = dataclasses.replace(N, reset="alternating", clock_period_s=0.0)
    block = MLIFPopulation(n, neuron, method=method)
    cells = MLIFPopulation(n, neuron, method=method)
    st, cst = cells.state(), cells.constants
    kern = {"series": kernels.series_cells, "incremental": kernels.incremental_cells,
            "exact": kernels.exact_cells, "euler": kernels.euler_cells}[method]
    spikes = 0
    for k in range(400):
        cur = np.zeros(n)
        cur[active] = rng.uniform(0.0, 3e-6, active.size) * (1.0 + 10.0 * (k % 50 < 5))
        block.step(cur)
        kern(st, cur, cst, active.copy(), active.size)
        assert np.array_equal(np.maximum(block.spike_count, 0), np.maximum(cells.spike_count, 0))
        spikes += int(block.spike_count.sum())
    assert spikes > 1000
    assert np.max(np.abs(block.v_v - cells.v_v)) < 1e-13
    assert np.max(np.abs(block.phi_v_s - cells.phi_v_s)) < 1e-15
    assert np.all(cells.v_v[np.setdiff1d(np.arange(n), active)] == 0.0)
