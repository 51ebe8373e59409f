"""HP memristor: bounds, continuity, and the equality of the charge and flux forms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hwsim import MemristorParams
from hwsim.memristor import (charge_from_flux, drive_current, drive_voltage, flux_from_charge,
                             m_from_charge, m_from_flux)

P = MemristorParams()


def test_bounds_saturate():
    q = np.array([10 * P.c1_c, P.c1_c, 0.0, P.c2_c, 10 * P.c2_c])
    assert m_from_charge(q, P).tolist() == pytest.approx([P.r_off_ohm, P.r_off_ohm, P.m0_ohm, P.r_on_ohm, P.r_on_ohm])
    phi = np.array([10 * P.c5_v_s, P.c5_v_s, 0.0, P.c6_v_s, 10 * P.c6_v_s])
    assert m_from_flux(phi, P).tolist() == pytest.approx([P.r_off_ohm, P.r_off_ohm, P.m0_ohm, P.r_on_ohm, P.r_on_ohm])


def test_positive_charge_lowers_m():
    # k < 0 (ERRATA.md): current into the p pin lowers M
    assert m_from_charge(1e-6, P) < P.m0_ohm
    assert m_from_flux(1e-3, P) < P.m0_ohm


@pytest.mark.parametrize("bound, m_bound", [("c5_v_s", "r_off_ohm"), ("c6_v_s", "r_on_ohm")])
def test_flux_form_continuous_at_bounds(bound, m_bound):
    c, m_b = getattr(P, bound), getattr(P, m_bound)
    assert float(m_from_flux(c, P)) == pytest.approx(m_b, rel=1e-12)
    # no jump: across the bound M moves no more than its steepest slope allows,
    # |dM/dphi| = |k|/M (from eq. 11), for steps shrinking by 1e3 each time
    for e in (1e-6, 1e-9, 1e-12):
        step = e * abs(c)
        jump = abs(float(m_from_flux(c - step, P)) - float(m_from_flux(c + step, P)))
        assert jump <= abs(P.k_ohm_per_c) / m_b * step * 1.01


@pytest.mark.parametrize("bound, m_bound", [("c1_c", "r_off_ohm"), ("c2_c", "r_on_ohm")])
def test_charge_form_continuous_at_bounds(bound, m_bound):
    c, m_b = getattr(P, bound), getattr(P, m_bound)
    assert float(m_from_charge(c, P)) == pytest.approx(m_b, rel=1e-12)
    for e in (1e-6, 1e-9, 1e-12):
        step = e * abs(c)
        jump = abs(float(m_from_charge(c - step, P)) - float(m_from_charge(c + step, P)))
        assert jump <= abs(P.k_ohm_per_c) * step * 1.01  # eq. (6): dM/dq = k


def test_flux_charge_maps_invert_each_other():
    # eq. (10) inverts the integral of eq. (9), inside and outside the bounds
    q = np.linspace(3 * P.c1_c, 2 * P.c2_c, 2001)
    phi = flux_from_charge(q, P)
    assert np.all(np.diff(phi) > 0)
    assert np.allclose(charge_from_flux(phi, P), q, rtol=0, atol=1e-12 * abs(P.c2_c))
    # the bounds map onto each other (corrected c5, c6 of ERRATA.md)
    assert flux_from_charge(P.c1_c, P) == pytest.approx(P.c5_v_s, rel=1e-12)
    assert flux_from_charge(P.c2_c, P) == pytest.approx(P.c6_v_s, rel=1e-12)


def _random_history(seed: int, n: int = 12):
    rng = np.random.default_rng(seed)
    durations = rng.uniform(0.05, 0.5, n)
    # currents large enough that some histories cross the bounds and come back
    currents = rng.uniform(-4e-4, 4e-4, n)
    return durations, currents


@pytest.mark.parametrize("seed", range(8))
def test_charge_and_flux_forms_agree_on_random_current_histories(seed):
    """Same current history: charge form (exact q) vs flux form (ODE dphi/dt = M(phi) i).

    The flux form is integrated numerically (DOP853, rtol 1e-13) with no knowledge of q,
    so agreement to 1e-9 relative tests eqs. (8), (11) and the constants c1..c6 together.
    """
    durations, currents = _random_history(seed)
    q, phi = 0.0, 0.0
    crossed = False
    for dur, i in zip(durations, currents):
        sol = solve_ivp(lambda t, y, i=i: [float(m_from_flux(y[0], P)) * i], (0.0, dur), [phi],
                        method="DOP853", rtol=1e-13, atol=1e-16)
        phi = float(sol.y[0, -1])
        q += i * dur
        m_q, m_phi = float(m_from_charge(q, P)), float(m_from_flux(phi, P))
        crossed |= m_q in (P.r_on_ohm, P.r_off_ohm)
        assert abs(m_phi / m_q - 1) < 1e-9, (seed, q, phi)
    # the same statement through the closed-form map
    assert float(m_from_flux(flux_from_charge(q, P), P)) == pytest.approx(float(m_from_charge(q, P)), rel=1e-12)


def test_random_histories_reach_the_bounds():
    # guard for the test above: some of its histories do saturate
    hits = 0
    for seed in range(8):
        _, currents = _random_history(seed)
        q = np.cumsum(currents * _random_history(seed)[0])
        hits += np.any((q <= P.c1_c) | (q >= P.c2_c))
    assert hits >= 2


@pytest.mark.parametrize("seed", range(4))
def test_voltage_drive_flux_form_matches_charge_ode(seed):
    rng = np.random.default_rng(100 + seed)
    dt = 1e-3
    v = np.repeat(rng.uniform(-2.0, 2.0, 20), 50)  # piecewise-constant volts, 1 s
    v = np.concatenate(([0.0], v))
    # drive_voltage integrates v by the trapezoidal rule; use the same path for the ODE
    t = np.arange(v.size) * dt
    _, m_flux = drive_voltage(v, dt, P)
    sol = solve_ivp(lambda tt, y: [np.interp(tt, t, v) / float(m_from_charge(y[0], P))], (0, t[-1]), [0.0],
                    t_eval=t, method="DOP853", rtol=1e-12, atol=1e-18, max_step=dt / 2)
    m_charge = m_from_charge(sol.y[0], P)
    assert np.max(np.abs(m_flux / m_charge - 1)) < 1e-8


def test_current_drive_is_ohmic_at_each_step():
    i = np.full(100, 1e-5)
    v, m = drive_current(i, 1e-3, P)
    assert np.allclose(v, i * m)
    assert np.all(np.diff(m) < 0)
