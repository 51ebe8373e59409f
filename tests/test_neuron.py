"""Behavioural MLIF neuron: analytic checks, integrators, backends, energy, bad input.

Bounds come from the numerics they check: the comparison principle (with M(t) between
two frozen values the membrane lies between the two closed forms), the error of the
exact integrator's frozen-M segments (:func:`exact_error_bound`), the quantisation of
forward Euler onto its grid, and float rounding (u = eps / 2 per operation).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hwsim import MemristorParams, MLIFPopulation, NeuronParams, simulate_neuron
from hwsim.errors import ParameterError, StimulusError
from hwsim.memristor import m_from_flux
from hwsim.validate import TOLERANCES, random_stimulus, step_current

N, M = NeuronParams(), MemristorParams()
TAU_S = M.m0_ohm * N.c_f  # 14.4 ms
K = abs(M.k_ohm_per_c)
U = float(np.finfo(float).eps) / 2  # unit roundoff


def analytic_first_spike_s(i_a: float, m_ohm: float = M.m0_ohm) -> float:
    """tau ln(V_inf / (V_inf - V_th)) with M frozen (docs/errata.md#fig-2a: 25.8 ms at 1.5 uA, M0)."""
    v_inf = i_a * m_ohm
    return m_ohm * N.c_f * math.log(v_inf / (v_inf - N.v_th_v))


def d_first_spike_d_m(i_a: float, m_ohm: float = M.m0_ohm) -> float:
    """dT/dM of :func:`analytic_first_spike_s`: C (ln(V_inf/(V_inf - V_th)) - V_th/(V_inf - V_th)) (s/ohm)."""
    v_inf = i_a * m_ohm
    return N.c_f * (math.log(v_inf / (v_inf - N.v_th_v)) - N.v_th_v / (v_inf - N.v_th_v))


def exact_error_bound(i_a: float, m_min_ohm: float, isi_max_s: float, h_s: float = N.dt_s) -> tuple[float, float]:
    """Bound on the exact integrator's error per interspike interval: (dV in V, dt in s).

    The model holds M frozen over each segment, at the flux midpoint predicted for the
    whole step. Within a step M falls by at most dM_h = |k| V_th h / M (eq. 6; V <= V_th),
    which changes dV/dt by V (M(t) - M_used) / (C M^2):
    - a plain step: M_used is the midpoint, so the first order cancels; what is left is
      (I/C) dM_h h^2 / (12 C M^2) (the second-order term of the midpoint rule);
    - the segment that ends at a crossing: M_used is the midpoint of the whole step, off by
      up to dM_h / 2 over a segment of at most min(h, ISI): V_th dM_h min(h, ISI) / (2 C M^2).
    Errors are summed without the membrane's contraction (an upper bound); the spike
    time moves by dV over the slowest slope at the crossing, (I M - V_th) / (M C).
    """
    c = N.c_f
    dm_h = K * N.v_th_v * h_s / m_min_ohm
    plain = (i_a / c) * dm_h * h_s**2 / (12 * c * m_min_ohm**2)
    crossing = N.v_th_v * dm_h * min(h_s, isi_max_s) / (2 * c * m_min_ohm**2)
    dv = max(isi_max_s / h_s - 1, 0.0) * plain + crossing
    slope = (i_a * m_min_ohm - N.v_th_v) / (m_min_ohm * c)
    return dv, dv / slope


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
    # the errata print 25.8 ms: three significant figures, so within half a unit, 0.05 ms
    assert analytic_first_spike_s(1.5e-6) == pytest.approx(25.8e-3, abs=0.05e-3)
    # the device layer's acceptance value (docs/errata.md#fig-2a): 25.8 ms +- 0.1 ms
    assert tr.spike_times_s[0] == pytest.approx(25.8e-3, abs=TOLERANCES["spike_time_s"])
    # comparison principle: M only falls (V >= 0), so M0 >= M(t) >= M(T) on the climb and
    # the spike lies between the closed forms at M0 and at M after the spike (T is
    # decreasing in M); the exact model adds its own segment error (exact_error_bound)
    t0 = tr.spike_times_s[0]
    m_after = tr.m_ohm[int(np.ceil(t0 / 1e-3))]
    _, model_err = exact_error_bound(1.5e-6, m_after, t0)
    assert analytic_first_spike_s(1.5e-6) - model_err < t0 <= analytic_first_spike_s(1.5e-6, m_after) + model_err
    assert t0 > analytic_first_spike_s(1.5e-6)  # the drift does delay it (7 us, against ~1e-8 s of model error)


def test_exact_steady_period_drifts_by_m():
    tr = simulate_neuron(step_current(duration_s=1.0), dt_s=1e-3)
    isi = np.diff(tr.spike_times_s)
    # docs/errata.md#fig-2a: steady period about 25.8 ms; M falls by a few ohm per spike, so
    # V_inf falls and each interval is slightly longer than the last. Each interval starts
    # at V = 0 with M between M at the grid point before its first spike and after its
    # last, so (comparison principle) it lies between the closed forms at those two M,
    # widened by the model's own error per interval
    t, m = tr.spike_times_s, tr.m_ohm
    before = m[np.floor(t[:-1] / 1e-3).astype(int)]
    after = m[np.ceil(t[1:] / 1e-3).astype(int)]
    _, model_err = exact_error_bound(1.5e-6, m.min(), isi.max())
    lo = np.array([analytic_first_spike_s(1.5e-6, mm) for mm in before]) - model_err
    hi = np.array([analytic_first_spike_s(1.5e-6, mm) for mm in after]) + model_err
    assert np.all((lo <= isi) & (isi <= hi))
    # about 25.8 ms: from T(M0) = 25.80 ms up to T at the lowest M of the run
    assert np.all((analytic_first_spike_s(1.5e-6) - model_err <= isi)
                  & (isi <= analytic_first_spike_s(1.5e-6, m.min()) + model_err))
    # each interval is longer than the last by |dT/dM| times the fall of M in an interval
    # (~3 us), far above the model's error per interval
    assert abs(d_first_spike_d_m(1.5e-6)) * (m[0] - m[-1]) / tr.n_spikes > 100 * model_err
    assert np.all(np.diff(isi) > 0)
    # the fall of M per spike: eq. (6) with the charge of one climb, int V dt / M, and
    # int_0^T V dt = V_inf T - tau V_th for the closed form (V_inf (1 - e^(-T/tau)) = V_th).
    # The run ends with a partial climb, so the mean over n spikes lies between the charge
    # of a climb at the run's highest and lowest M and (n + 1)/n of it. Within one climb M
    # moves by dM/M ~ 3e-4 (4 ohm of 16 kohm), which changes the frozen-M charge by a few
    # times that: 1 % is the margin
    def dm_per_climb(mm):
        t_climb = analytic_first_spike_s(1.5e-6, mm)
        return K * (1.5e-6 * mm * t_climb - mm * N.c_f * N.v_th_v) / mm
    climbs = [dm_per_climb(m[0]), dm_per_climb(m.min())]
    dm_per_spike = -np.diff(tr.m_ohm[[0, -1]])[0] / tr.n_spikes
    assert 0.99 * min(climbs) < dm_per_spike < 1.01 * max(climbs) * (tr.n_spikes + 1) / tr.n_spikes


def test_euler_isi_within_one_dt_of_exact_for_fig2a():
    ex = simulate_neuron(step_current(), dt_s=1e-3, method="exact")
    eu = simulate_neuron(step_current(), dt_s=1e-3, method="euler")
    isi_ex, isi_eu = np.diff(ex.spike_times_s), np.diff(eu.spike_times_s)
    n = min(isi_ex.size, isi_eu.size)
    assert n >= 8
    # Euler on V' = (V_inf - V)/tau from V = 0 reaches V_th at the continuous step count
    # ln(1 - V_th/V_inf) / ln(1 - h/tau), i.e. at T_E = T (h/tau) / -ln(1 - h/tau), earlier
    # than the exact T by about T h / (2 tau); it reports the spike at the end of that
    # step, so T_E <= t_Euler < T_E + h. Hence t_Euler - T lies in [T_E - T, T_E - T + h).
    # The two models' M drift apart by a few ohm, which moves T by |dT/dM| per ohm
    h = 1e-3
    m_lo = min(ex.m_ohm.min(), eu.m_ohm.min())

    def euler_window(mm):
        t_exact = analytic_first_spike_s(1.5e-6, mm)
        ratio = (h / (mm * N.c_f)) / -math.log1p(-h / (mm * N.c_f))
        return t_exact * ratio - t_exact, t_exact * ratio - t_exact + h

    drift = abs(d_first_spike_d_m(1.5e-6, m_lo)) * np.max(np.abs(ex.m_ohm - eu.m_ohm))
    _, model_err = exact_error_bound(1.5e-6, m_lo, isi_ex.max())
    lo, hi = euler_window(m_lo)
    lo0, hi0 = euler_window(M.m0_ohm)
    bound = max(-min(lo, lo0), max(hi, hi0)) + drift + model_err
    assert bound <= 1e-3  # within one dt, as the paper's method should be at 1.5 uA
    assert np.max(np.abs(isi_ex[:n] - isi_eu[:n])) <= bound
    # and the first spike, which includes the climb from 0 V
    assert abs(ex.spike_times_s[0] - eu.spike_times_s[0]) <= bound


def test_euler_is_eq2_by_hand():
    pop = MLIFPopulation(3, method="euler", backend="numpy")
    pop.v_v = [0.0, 0.01, 0.019]
    pop.phi_v_s = [0.0, 1e-3, 2e-3]
    i = np.array([1e-6, 2e-6, 3e-6])
    m = m_from_flux(pop.phi_v_s, M)
    expected = N.dt_s / (m * N.c_f) * (-pop.v_v + i * m) + pop.v_v  # eq. (2)
    phi_expected = pop.phi_v_s + pop.v_v * N.dt_s
    spikes = pop.step(i)
    # eq. (2) in another order of operations: each side rounds each of its four operations
    # once, on terms no larger than |V| + dt/(M C) (|V| + I M)
    r = N.dt_s / (m * N.c_f)
    tol_v = 8 * U * (np.abs(pop_v := np.array([0.0, 0.01, 0.019])) + r * (pop_v + i * m))
    assert np.all(np.abs(np.where(spikes, N.v_reset_v, expected) - pop.v_v) <= np.where(spikes, 0.0, tol_v))
    # no cell lies within that rounding of V_th, so the spike decisions cannot differ
    assert np.all(np.abs(expected - N.v_th_v) > tol_v)
    assert spikes.tolist() == (expected >= N.v_th_v).tolist()
    # phi + V dt: one product and one sum on each side
    assert np.all(np.abs(pop.phi_v_s - phi_expected) <= 4 * U * (np.abs(phi_expected) + pop_v * N.dt_s))


@pytest.mark.parametrize("i_a", [1.3e-6, 1.5e-6, 2e-6, 3e-6, 20e-6])
def test_exact_matches_ode_reference(i_a):
    """Exact (1 ms steps) against the event-detected ODE solution, over 300 ms."""
    ex = simulate_neuron(np.full(300, i_a), dt_s=1e-3, method="exact")
    ref_spikes, ref_v = ode_reference(i_a, 0.3, ex.t_s)
    assert ex.n_spikes == ref_spikes.size > 0
    # exact_error_bound per interval, summed over the spikes (each spike time is the sum
    # of the intervals before it); the reference's own error (rtol 1e-11 on V ~ V_th, i.e.
    # 2e-13 V over the same slope) is far below it
    isi = np.diff(np.r_[0.0, ref_spikes])
    dv, dt = exact_error_bound(i_a, ex.m_ohm.min(), isi.max())
    bound_t = np.arange(1, ref_spikes.size + 1) * dt
    assert np.all(np.abs(ex.spike_times_s - ref_spikes) <= bound_t)
    # away from the spikes (by more than the spike-time bound, so both traces are on the
    # same side of every reset) V differs by the segment error plus the spike-time offset
    # carried into the next climb at its steepest slope, I / C
    far = np.min(np.abs(ex.t_s[:, None] - ref_spikes[None, :]), axis=1) > bound_t[-1]
    assert np.max(np.abs(ex.v_v - ref_v)[far]) <= dv + bound_t[-1] * i_a / N.c_f


def test_several_spikes_within_one_step():
    # 40 uA: V_inf = 0.64 V, the interval is ~0.46 ms, so 2 or 3 spikes per 1 ms step
    pop = MLIFPopulation(1, backend="numpy")
    log: list = []
    pop.step(np.array([40e-6]), spike_log=log)
    m = M.m0_ohm
    v_inf = 40e-6 * m
    isi = m * N.c_f * math.log(v_inf / (v_inf - N.v_th_v))
    # 1 ms / ISI = 2.17: the count is far from a rounding edge
    assert pop.spike_count[0] == int(1e-3 // isi) == len(log)
    # the k-th spike: k intervals, each off the frozen-M0 interval by the fall of M within
    # the step (|dT/dM| dM_h) and by the model's own segment error
    dm_h = K * N.v_th_v * 1e-3 / m
    _, model_err = exact_error_bound(40e-6, m - dm_h, isi)
    per_spike = abs(d_first_spike_d_m(40e-6)) * dm_h + model_err
    assert [t for _, t in log] == pytest.approx([isi * (k + 1) for k in range(len(log))],
                                                abs=len(log) * per_spike)


def test_energy_balance_exact():
    """source = memristor dissipation + reset dumps + stored C V^2 / 2 (to rounding)."""
    tr = simulate_neuron(random_stimulus(7), dt_s=1e-3)
    e = tr.energy
    stored = 0.5 * N.c_f * tr.v_v[-1] ** 2
    assert e.source_j > 0 and e.memristor_j > 0 and e.reset_j > 0
    # with M frozen over a segment the closed forms satisfy the balance identically, so
    # only rounding is left: each segment's flux and dissipation are sums of terms up to
    # 2 tau / h larger than the result (V_inf h and a tau (1 - e^-h/tau) cancel), each
    # rounded a few times (16 u covers them), and the run's sums add u per term
    n_terms = tr.t_s.size + 2 * tr.n_spikes  # segments: one per step, one more per spike
    two_tau_over_h = 2 * tr.m_ohm.max() * N.c_f / 1e-3
    assert e.source_j == pytest.approx(e.memristor_j + e.reset_j + stored,
                                       rel=(16 * two_tau_over_h + 3 * n_terms) * U)
    # each reset dumps C (V_th^2 - V_reset^2) / 2 with V set exactly to V_th: n equal
    # terms summed, u each
    assert e.reset_j == pytest.approx(tr.n_spikes * 0.5 * N.c_f * N.v_th_v**2, rel=(tr.n_spikes + 4) * U)


@pytest.mark.parametrize("reset", ["paper", "alternating"])
@pytest.mark.parametrize("method", ["exact", "euler"])
def test_numba_backend_equals_numpy_reference(method, reset):
    rng = np.random.default_rng(3)
    shape = (7, 5, 6)
    neuron = NeuronParams(reset=reset)  # alternating: 300 steps cross two ticks of its 0.1 s clock
    ref = MLIFPopulation(shape, neuron, method=method, backend="numpy")
    fast = MLIFPopulation(shape, neuron, method=method, backend="numba")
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
        assert np.array_equal(ref.polarity, fast.polarity)  # the same flips, resets and ticks
        n_spikes += int(ref.spike_count.sum())
    assert n_spikes > 1000
    assert ref.toggles == fast.toggles == (n_spikes + 2 * ref.size if reset == "alternating" else 0)
    # the backends do the same arithmetic, except that numba may reassociate and fuse
    # (fastmath reassoc, contract) and takes expm1, log and sqrt from libm instead of
    # numpy's SIMD loops (each within a few ulp). Per step that is a few u (16 u) of the
    # closed forms' terms, which cancel by up to 2 tau / h; V forgets old errors with
    # e^(-h/tau) per step (a sum of at most tau / h steps), phi adds them up over the run.
    # The spike decisions are equal because no V comes that close to V_th (they are equal)
    steps, h = 300, 1e-3
    tau_max = ref.m_ohm.max() * N.c_f
    per_step = 16 * U * (2 * tau_max / h)
    tol_v = per_step * N.v_th_v * (tau_max / h)
    tol_phi = steps * (per_step * N.v_th_v * h + 2 * U * np.abs(ref.phi_v_s).max())
    assert np.max(np.abs(ref.v_v - fast.v_v)) <= tol_v
    assert np.max(np.abs(ref.phi_v_s - fast.phi_v_s)) <= tol_phi
    # a spike offset moves by the V difference over the slope at its crossing
    # ((I M - V_th) / tau with the last step's current), plus a few ulp of itself
    spiked = ~np.isnan(ref.spike_offset_s)
    slope = (i * ref.m_ohm - N.v_th_v) / (ref.m_ohm * N.c_f)
    tol_off = tol_v / slope[spiked] + 16 * U * h
    assert np.array_equal(spiked, ~np.isnan(fast.spike_offset_s))
    assert np.all(np.abs(ref.spike_offset_s[spiked] - fast.spike_offset_s[spiked]) <= tol_off)
    # the energies sum one term per cell, step and segment: the per-step difference plus
    # u per term for a different summation order
    n_terms = steps * ref.v_v.size * 4
    for name in ("source_j", "memristor_j", "reset_j"):
        assert getattr(fast.energy_total, name) == pytest.approx(getattr(ref.energy_total, name),
                                                                 rel=per_step + n_terms * U)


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


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("n_cells", [100, 20_000])  # one thread; blocks in parallel (hwsim.kernels.SERIAL_MAX_CELLS)
def test_a_non_finite_current_is_refused_before_the_step(backend, n_cells):
    """The compiled step (hwsim.kernels.population_step) tests the current before it steps:
    a NaN in the last cell leaves every state array, the clock and the counters as they were."""
    pop = MLIFPopulation(n_cells, backend=backend)
    drive = np.full(n_cells, 2e-6)
    for _ in range(30):
        pop.step(drive)
    before = [a.copy() for a in pop.state()]
    spikes = pop.spike_total
    bad = drive.copy()
    bad[-1] = np.nan
    with pytest.raises(StimulusError, match="non-finite"):
        pop.step(bad)
    for a, b in zip(pop.state(), before):
        assert np.array_equal(a, b, equal_nan=True)
    assert (pop.steps, pop.spike_total) == (30, spikes)
    assert pop.step(drive).shape == (n_cells,)   # and it steps on
    assert pop.steps == 31


def test_a_read_only_current_compiles_no_second_integrator():
    """A broadcast scalar (one cell) or a read-only array is another argument type to numba:
    passed as it is, the whole compiled step (four integrators) would be compiled again.
    The population hands the kernel a writable copy: one signature, the same doubles."""
    from hwsim.kernels import population_step

    ro = np.full(3, 2e-6)
    ro.setflags(write=False)
    a, b = MLIFPopulation(3, method="series"), MLIFPopulation(3, method="series")
    one = MLIFPopulation(1, method="exact")
    for _ in range(40):
        a.step(ro)
        b.step(np.full(3, 2e-6))
        one.step(2e-6)
    assert np.array_equal(a.v_v, b.v_v) and np.array_equal(a.spike_total, b.spike_total)
    assert one.spike_total > 0
    kinds = {sig[1].mutable for sig in population_step.signatures}
    assert kinds == {True}, population_step.signatures
    assert not ro.flags.writeable and np.all(ro == 2e-6)    # the caller's array is not touched
