"""Behavioural MLIF neuron: analytic checks, integrators, backends, energy, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hwsim import MemristorParams, MLIFPopulation, NeuronParams, simulate_neuron
from hwsim.errors import ParameterError, StimulusError
from hwsim.memristor import m_from_flux
from hwsim.validate import random_stimulus, step_current

N, M = NeuronParams(), MemristorParams()
TAU_S = M.m0_ohm * N.c_f  # 14.4 ms


def analytic_first_spike_s(i_a: float) -> float:
    """tau ln(V_inf / (V_inf - V_th)) with M = M0 (ERRATA.md: 25.8 ms at 1.5 uA)."""
    v_inf = i_a * M.m0_ohm
    return TAU_S * math.log(v_inf / (v_inf - N.v_th_v))


def ode_reference(i_a: float, t_end_s: float, grid_s: np.ndarray):
    """The MLIF ODE (V and flux) solved by DOP853 at rtol 1e-11, reset by event detection.

    Independent of hwsim.neuron's closed-form segments. Returns (spike_times, v_on_grid).
    """
    def rhs(_t, y):
        m = float(m_from_flux(y[1], M))
        return [(i_a - y[0] / m) / N.c_f, y[0]]

    def hit(_t, y):
        return y[0] - N.v_th_v
    hit.terminal, hit.direction = True, 1
    t0, y0, spikes = 0.0, [N.v_reset_v, 0.0], []
    v_grid = np.full(grid_s.size, np.nan)
    while t0 < t_end_s:
        sol = solve_ivp(rhs, (t0, t_end_s), y0, method="DOP853", rtol=1e-11, atol=1e-15,
                        events=hit, dense_output=True)
        t1 = sol.t[-1]
        sel = (grid_s >= t0) & (grid_s < t1)
        if sel.any():
            v_grid[sel] = sol.sol(grid_s[sel])[0]
        if sol.status == 1:  # threshold reached: reset, go on
            spikes.append(t1)
            y0 = [N.v_reset_v, sol.y[1, -1]]
        else:
            v_grid[grid_s >= t1] = sol.y[0, -1]
        t0 = t1
    return np.array(spikes), v_grid


def test_fig2a_first_spike_exact():
    tr = simulate_neuron(step_current(), dt_s=1e-3, method="exact")
    assert analytic_first_spike_s(1.5e-6) == pytest.approx(25.8e-3, abs=0.05e-3)
    # ERRATA.md: 25.8 ms +- 0.1 ms
    assert tr.spike_times_s[0] == pytest.approx(25.8e-3, abs=0.1e-3)
    # the closed form with M frozen at M0 is 7 us early: M drifts by ~2.5 ohm on the climb
    assert 0 < tr.spike_times_s[0] - analytic_first_spike_s(1.5e-6) < 10e-6


def test_exact_steady_period_drifts_by_m():
    tr = simulate_neuron(step_current(duration_s=1.0), dt_s=1e-3)
    isi = np.diff(tr.spike_times_s)
    # ERRATA.md: steady period about 25.8 ms; M falls by a few ohm per spike, so V_inf
    # falls and each interval is slightly longer than the last
    assert np.all(np.abs(isi - 25.8e-3) < 0.5e-3)
    assert np.all(np.diff(isi) > 0)
    dm_per_spike = -np.diff(tr.m_ohm[[0, -1]])[0] / tr.n_spikes
    assert 1.0 < dm_per_spike < 6.0


def test_euler_isi_within_one_dt_of_exact_for_fig2a():
    ex = simulate_neuron(step_current(), dt_s=1e-3, method="exact")
    eu = simulate_neuron(step_current(), dt_s=1e-3, method="euler")
    isi_ex, isi_eu = np.diff(ex.spike_times_s), np.diff(eu.spike_times_s)
    n = min(isi_ex.size, isi_eu.size)
    assert n >= 8
    assert np.max(np.abs(isi_ex[:n] - isi_eu[:n])) <= 1e-3
    # and the first spike, which includes the climb from 0 V
    assert abs(ex.spike_times_s[0] - eu.spike_times_s[0]) <= 1e-3


def test_euler_is_eq2_by_hand():
    pop = MLIFPopulation(3, method="euler", backend="numpy")
    pop.v_v = [0.0, 0.01, 0.019]
    pop.phi_v_s = [0.0, 1e-3, 2e-3]
    i = np.array([1e-6, 2e-6, 3e-6])
    m = m_from_flux(pop.phi_v_s, M)
    expected = N.dt_s / (m * N.c_f) * (-pop.v_v + i * m) + pop.v_v  # eq. (2)
    phi_expected = pop.phi_v_s + pop.v_v * N.dt_s
    spikes = pop.step(i)
    assert np.allclose(np.where(spikes, N.v_reset_v, expected), pop.v_v, rtol=1e-14, atol=0)
    assert spikes.tolist() == (expected >= N.v_th_v).tolist()
    assert np.allclose(pop.phi_v_s, phi_expected, rtol=1e-14)


@pytest.mark.parametrize("i_a", [1.3e-6, 1.5e-6, 2e-6, 3e-6, 20e-6])
def test_exact_matches_ode_reference(i_a):
    """Exact (1 ms steps) against the event-detected ODE solution, over 300 ms."""
    ex = simulate_neuron(np.full(300, i_a), dt_s=1e-3, method="exact")
    ref_spikes, ref_v = ode_reference(i_a, 0.3, ex.t_s)
    assert ex.n_spikes == ref_spikes.size > 0
    # midpoint-M segments: the error is second order in the drift of M. Measured: worst
    # near rheobase, where the crossing is shallow (1.3 uA: +28 ns per spike, 0.17 us after
    # 6 spikes); 1 us is still 100x inside the SPICE-equivalence bound of 0.1 ms
    assert np.max(np.abs(ex.spike_times_s - ref_spikes)) < 1e-6
    far = np.min(np.abs(ex.t_s[:, None] - ref_spikes[None, :]), axis=1) > 1e-6
    # the spike-time offset carries into the next climb: 0.2 us x 1.4 V/s = 0.3 uV
    assert np.max(np.abs(ex.v_v - ref_v)[far]) < 1e-4 * N.v_th_v


def test_several_spikes_within_one_step():
    # 40 uA: V_inf = 0.64 V, the interval is ~0.46 ms, so 2 or 3 spikes per 1 ms step
    pop = MLIFPopulation(1, backend="numpy")
    log: list = []
    pop.step(np.array([40e-6]), spike_log=log)
    m = M.m0_ohm
    v_inf = 40e-6 * m
    isi = m * N.c_f * math.log(v_inf / (v_inf - N.v_th_v))
    assert pop.spike_count[0] == int(1e-3 // isi) == len(log)
    assert [t for _, t in log] == pytest.approx([isi * (k + 1) for k in range(len(log))], rel=1e-3)


def test_energy_balance_exact():
    """source = memristor dissipation + reset dumps + stored C V^2 / 2 (to rounding)."""
    tr = simulate_neuron(random_stimulus(7), dt_s=1e-3)
    e = tr.energy
    stored = 0.5 * N.c_f * tr.v_v[-1] ** 2
    assert e.source_j > 0 and e.memristor_j > 0 and e.reset_j > 0
    assert e.source_j == pytest.approx(e.memristor_j + e.reset_j + stored, rel=1e-9)
    # each reset dumps C V_th^2 / 2
    assert e.reset_j == pytest.approx(tr.n_spikes * 0.5 * N.c_f * N.v_th_v**2, rel=1e-9)


@pytest.mark.parametrize("method", ["exact", "euler"])
def test_numba_backend_equals_numpy_reference(method):
    rng = np.random.default_rng(3)
    shape = (7, 5, 6)
    ref = MLIFPopulation(shape, method=method, backend="numpy")
    fast = MLIFPopulation(shape, method=method, backend="numba")
    init_v = rng.uniform(0, 0.019, shape)
    init_phi = rng.uniform(-0.1, 0.5, shape)
    for pop in (ref, fast):
        pop.v_v, pop.phi_v_s = init_v, init_phi
    n_spikes = 0
    for _ in range(300):
        i = rng.uniform(0, 40e-6, shape)  # includes several spikes per step
        s_ref, s_fast = ref.step(i), fast.step(i)
        assert np.array_equal(s_ref, s_fast)
        assert np.array_equal(ref.spike_count, fast.spike_count)
        n_spikes += int(ref.spike_count.sum())
    assert n_spikes > 1000
    assert np.allclose(ref.v_v, fast.v_v, rtol=1e-12, atol=1e-15)
    assert np.allclose(ref.phi_v_s, fast.phi_v_s, rtol=1e-12, atol=1e-15)
    assert np.allclose(ref.spike_offset_s, fast.spike_offset_s, rtol=1e-12, equal_nan=True)
    for name in ("source_j", "memristor_j", "reset_j"):
        assert getattr(fast.energy_total, name) == pytest.approx(getattr(ref.energy_total, name), rel=1e-10)


def test_population_state_shapes():
    pop = MLIFPopulation((4, 3, 2))
    assert pop.v_v.shape == pop.m_ohm.shape == pop.spike_count.shape == (4, 3, 2)
    assert np.all(pop.m_ohm == M.m0_ohm)
    spikes = pop.step(1e-6)  # a scalar current broadcasts
    assert spikes.shape == (4, 3, 2) and spikes.dtype == bool


@pytest.mark.parametrize("current, word", [
    (np.array([1e-6, np.nan]), "sample 1 is not finite"),
    (np.array([]), "empty"),
    (np.zeros((2, 2)), "1-D"),
    ("abc", "not a numeric array"),
])
def test_bad_stimulus(current, word):
    with pytest.raises(StimulusError, match=word):
        simulate_neuron(current, dt_s=1e-3)


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan")])
def test_bad_dt(dt):
    with pytest.raises(StimulusError, match="dt_s"):
        simulate_neuron(np.ones(3) * 1e-6, dt_s=dt)


def test_bad_population_arguments():
    with pytest.raises(ParameterError, match="method"):
        MLIFPopulation(3, method="rk4")
    with pytest.raises(ParameterError, match="backend"):
        MLIFPopulation(3, backend="cuda")
    with pytest.raises(ParameterError, match="shape"):
        MLIFPopulation((3, 0))
    pop = MLIFPopulation((2, 2))
    with pytest.raises(StimulusError, match="does not match"):
        pop.step(np.ones(3))
    with pytest.raises(StimulusError, match="non-finite"):
        pop.step(np.array([[1.0, np.inf], [0, 0]]))
