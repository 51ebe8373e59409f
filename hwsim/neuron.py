"""MLIF neuron population: a capacitor in parallel with an HP memristor, reset at V_th.

The membrane node is shared by C and the memristor, so the memristor sees the membrane
voltage: its flux is the integral of V and its charge the integral of V/M
(docs/errata.md#neuron-memristor-voltage). Per cell the state is the membrane voltage ``v_v`` and the
memristor flux ``phi_v_s``; the memristance follows from the flux by eq. (11)
(:func:`hwsim.memristor.m_from_flux`).

    C dV/dt = I - V/M(phi),   dphi/dt = V,   V >= V_th  ->  V := V_reset      (eq. 1)

Resets (``NeuronParams.reset``): ``"paper"`` resets the membrane only; under V >= 0 the
flux then only grows and M falls towards R_ON, about 4 ohm per spike at M0, until the
cell can no longer fire (docs/design.md#memristor-drift). ``"alternating"`` also flips
the memristor's orientation in an H-bridge (dphi/dt = s V, s = -1/+1) at every reset and
at every tick of a slow clock: the membrane sees the same M, and successive intervals
drive the device back and forth (docs/design.md#alternating-reset).

Four integrators (docs/design.md#integrators):

``"series"`` (the default)
    the exact segments below, with M, 1/M and exp(-dt/(M C)) carried from the cell's last
    sync and corrected by series (multiplications only) in a vectorised pass; a single
    threshold crossing also by series (the crossing time by ln q = 2 atanh z), cells at a
    bound of M or far from their carried values by the exact path, which syncs them.
    Agrees with ``"exact"`` to about 1e-13 s in spike times; stable for every M in
    [R_ON, R_OFF].
``"incremental"``
    the same segments with the carried values updated every step (Newton steps); every
    crossing takes the exact path. Agrees with ``"exact"`` to about 4e-9 s; the tile FMU
    (hwsim.fmu) implements this one.
``"exact"``
    accurate within a step: with M frozen over a segment the membrane relaxes
    exponentially towards I M with tau = M C, solved in closed form, as are the flux
    (integral of V) and the energies. M is taken at the segment's midpoint flux (a
    second-order predictor places it), the threshold crossing is located inside the
    step, the cell is reset there and integrated on to the end of the step (several
    spikes per step if the current is large).
``"euler"``
    eq. (2) exactly as the paper: V += dt/(M C) (-V + I M), threshold tested at the end of
    the step, so spikes fall on the step grid. Unstable once dt > 2 M C (M < 556 ohm at
    the paper's C and dt): a step there is refused (docs/errata.md#euler-stability).

Energies (joules, per step, summed over the population):
``source_j`` = int I V dt delivered by the current source, ``memristor_j`` = int V^2/M dt
dissipated in the memristor, ``reset_j`` = C (V^2 - V_reset^2)/2 dumped by each reset.
With the exact integrators source = memristor + reset + change of C V^2/2. The
alternating reset's orientation flips are counted (``MLIFPopulation.toggles``) for the
energy ledger to price.

Two backends run the same mathematics and are tested against each other: ``"numpy"``
(the reference, masked array code) and ``"numba"`` (:mod:`hwsim.kernels`, compiled and
parallel; the default).

References
----------
Pirozzo et al. 2025, Section 3.2, eqs. (1)-(2); docs/errata.md#neuron-memristor-voltage,
docs/errata.md#fig-2a (check values of Fig. 2a).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError, StimulusError
from .kernels import (INCREMENTAL_D_MAX, METHOD_CODES, SERIES_HG_MAX, SERIES_U_MAX, V_SNAP_V, NeuronState,
                      neuron_constants, population_step, sum_of)
from .memristor import m_from_flux
from .mismatch import CellParameters, NeuronMismatch, cell_parameters
from .params import MemristorParams, NeuronParams, check_float_array

__all__ = ["MLIFPopulation", "PopulationBase", "NeuronTrace", "StepEnergy", "simulate_neuron", "METHODS", "BACKENDS",
           "euler_stable_m_ohm"]

METHODS = ("series", "incremental", "exact", "euler")
BACKENDS = ("numpy", "numba")


@dataclass(frozen=True)
class StepEnergy:
    """Energy terms of one step (or a sum of steps), in joules, over the population."""

    source_j: float = 0.0
    memristor_j: float = 0.0
    reset_j: float = 0.0

    def __add__(self, other: "StepEnergy") -> "StepEnergy":
        return StepEnergy(self.source_j + other.source_j, self.memristor_j + other.memristor_j,
                          self.reset_j + other.reset_j)


@dataclass(frozen=True)
class NeuronTrace:
    """Result of :func:`simulate_neuron` (and of :func:`hwsim.spice.simulate_neuron`).

    ``t_s``, ``v_v`` and ``m_ohm`` are sampled on the stimulus grid, t = 0, dt, ..., N dt
    (N + 1 samples; v after any reset at that instant). ``spike_times_s`` holds every
    threshold crossing.
    """

    t_s: NDArray[np.float64]
    v_v: NDArray[np.float64]
    m_ohm: NDArray[np.float64]
    spike_times_s: NDArray[np.float64]
    energy: StepEnergy = StepEnergy()

    @property
    def n_spikes(self) -> int:
        return int(self.spike_times_s.size)


def euler_stable_m_ohm(neuron: NeuronParams) -> float:
    """The smallest M at which eq. (2) is stable, dt / (2 C): 556 ohm at the paper's values."""
    return neuron.dt_s / (2.0 * neuron.c_f)


# ---------------------------------------------------------------------------------------
# Reference kernels (numpy). State arrays are flat and updated in place.
# ---------------------------------------------------------------------------------------

def _segment(v, vinf, tau, m, h):
    """Closed-form relaxation over ``h`` with constant tau and V_inf (eq. 1 with M frozen).

    Returns (v_end, flux = int V dt, dissipation = int V^2/M dt).
    """
    a = v - vinf
    one_minus_e = -np.expm1(-h / tau)
    v_end = vinf + a * (1.0 - one_minus_e)
    flux = vinf * h + a * tau * one_minus_e
    one_minus_e2 = one_minus_e * (2.0 - one_minus_e)  # 1 - exp(-2h/tau)
    diss = (vinf * vinf * h + 2.0 * vinf * a * tau * one_minus_e + 0.5 * a * a * tau * one_minus_e2) / m
    return v_end, flux, diss


def _predict_flux(v, vinf, tau, h):
    """Second-order estimate of the flux over ``h``, used only to place M at the midpoint."""
    return h * (v + 0.5 * (vinf - v) * h / tau)


def _pick(x, idx):
    """``x`` at the cells ``idx``: a per-cell array indexed, a scalar as it is."""
    return x[idx] if isinstance(x, np.ndarray) else x


def _params(npar: NeuronParams, mpar: MemristorParams, cells: CellParameters | None, idx=None):
    """(C, V_th, memristor) of the cells ``idx`` (all when None): the scalars of the
    parameters where ``cells`` is None (nominal), else the per-cell arrays; the memristor is
    anything with m0_ohm, k_ohm_per_c, r_on_ohm and r_off_ohm (what m_from_flux reads)."""
    if cells is None:
        return npar.c_f, npar.v_th_v, mpar
    p = cells if idx is None else CellParameters(*(a[idx] for a in cells))
    return p.c_f, p.v_th_v, p


def _stored_change(c, ok, dv2) -> float:
    """The change of the stored energy C V^2 / 2 summed over the cells ``ok`` (dv2: V_end^2 - V^2)."""
    if isinstance(c, np.ndarray):
        return 0.5 * float(np.sum(np.where(ok, c * dv2, 0.0)))
    return 0.5 * c * float(np.sum(np.where(ok, dv2, 0.0)))


def _exact_numpy(st, i_a, npar: NeuronParams, mpar: MemristorParams, idx=None, spike_log=None, cells=None):
    """Exact step of the cells ``idx`` (all by default), with the per-cell parameters
    ``cells`` (None: the nominal scalars). Returns the three energies (J)."""
    v_reset = npar.v_reset_v
    alternating = npar.reset == "alternating"
    idx = np.arange(st.v.size) if idx is None else np.asarray(idx, dtype=np.intp)
    all_idx = idx
    st.count[idx] = 0
    st.first[idx] = np.nan
    e_src = e_mem = e_rst = 0.0
    h_left = np.full(st.v.size, npar.dt_s)
    t_in = np.zeros(st.v.size)
    while idx.size:
        vv, pp, ii, hl, pol = st.v[idx], st.phi[idx], i_a[idx], h_left[idx], st.polarity[idx]
        c, v_th, mp = _params(npar, mpar, cells, idx)
        # predictor: M at the start; corrector: M at the midpoint flux of the segment
        m = m_from_flux(pp, mp)
        m = m_from_flux(pp + 0.5 * pol * _predict_flux(vv, ii * m, m * c, hl), mp)
        tau, vinf = m * c, ii * m
        v_end, _, _ = _segment(vv, vinf, tau, m, hl)
        # the relaxation is monotonic, so V_th is crossed within the segment iff v_end >= V_th
        spiked = (v_end >= v_th) | (vv >= v_th)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_hit = np.where(vv >= v_th, 0.0, tau * np.log((vinf - vv) / (vinf - v_th)))
        h = np.where(spiked, np.minimum(t_hit, hl), hl)
        v_end, flux, diss = _segment(vv, vinf, tau, m, h)
        v_end = np.where(spiked, np.maximum(vv, v_th), v_end)  # exactly at the crossing
        e_src += float(np.sum(ii * flux))
        e_mem += float(np.sum(diss))
        e_rst += float(np.sum(np.where(spiked, 0.5 * c * (v_end**2 - v_reset**2), 0.0)))
        st.phi[idx] = pp + pol * flux                      # dphi/dt = s V
        st.v[idx] = np.where(spiked, v_reset, v_end)
        if alternating:  # the H-bridge flips at each reset
            st.polarity[idx] = np.where(spiked, -pol, pol)
        t_spk = t_in[idx] + h
        s_idx = idx[spiked]
        st.first[s_idx] = np.where(st.count[s_idx] == 0, t_spk[spiked], st.first[s_idx])
        st.count[s_idx] += 1
        if spike_log is not None:
            spike_log.extend(zip(s_idx.tolist(), t_spk[spiked].tolist()))
        t_in[idx] = t_spk
        h_left[idx] = hl - h
        # cells that spiked go on with the rest of the step; the others are done
        idx = s_idx[h_left[s_idx] > 0.0]
    _snap(st, i_a, all_idx)
    return e_src, e_mem, e_rst


def _snap(st, i_a, idx) -> None:
    """A membrane without input below V_SNAP_V goes to 0 V (hwsim.kernels.V_SNAP_V)."""
    v = st.v[idx]
    st.v[idx] = np.where((i_a[idx] == 0.0) & (np.abs(v) < V_SNAP_V), 0.0, v)


def _sync_numpy(st, npar: NeuronParams, mpar: MemristorParams, idx=None, cells=None) -> None:
    """The incremental integrator's carried M, 1/M and decay factor, from the flux."""
    c, _, mp = _params(npar, mpar, cells, idx)
    idx = slice(None) if idx is None else idx
    m = m_from_flux(st.phi[idx], mp)
    st.m[idx], st.g[idx] = m, 1.0 / m
    st.e[idx] = np.exp(-npar.dt_s / (m * c))


def _incremental_numpy(st, i_a, npar: NeuronParams, mpar: MemristorParams, spike_log=None, cells=None):
    """Incremental step (hwsim.kernels.incremental_block in numpy). Returns the energies (J)."""
    dt = npar.dt_s
    c, v_th, mp = _params(npar, mpar, cells)
    a_c = dt / c
    vv, pp, ii, m, g, e, pol = st.v, st.phi, i_a, st.m, st.g, st.e, st.polarity
    hg = a_c * g
    s_mid = mp.m0_ohm**2 + 2.0 * mp.k_ohm_per_c * (pp + 0.5 * pol * (dt * (vv + 0.5 * (ii * m - vv) * hg)))
    m1 = 0.5 * (m + s_mid * g)                # Newton for sqrt, 1/M carried
    d = m1 * g - 1.0
    g1 = g * (1.0 - d)                        # Newton for 1/M
    x = -hg * d
    e1 = e * (1.0 - x * (1.0 - 0.5 * x))      # exp(-x), second order
    vinf = ii * m1
    av = vv - vinf
    v_end = vinf + av * e1
    flux = vinf * dt + av * (m1 * c) * (1.0 - e1)
    flag = ((v_end >= v_th) | (vv >= v_th) | (np.abs(d) > INCREMENTAL_D_MAX)
            | (s_mid <= mp.r_on_ohm**2) | (s_mid >= mp.r_off_ohm**2))
    quiet = (vv == 0.0) & (ii == 0.0)     # stays as it is, carried values too
    v_end = np.where((ii == 0.0) & (np.abs(v_end) < V_SNAP_V), 0.0, v_end)
    ok = ~flag & ~quiet
    e_src = float(np.sum(np.where(ok, ii * flux, 0.0)))
    e_mem = e_src - _stored_change(c, ok, v_end * v_end - vv * vv)  # energy balance
    st.v[ok], st.phi[ok] = v_end[ok], pp[ok] + pol[ok] * flux[ok]
    st.m[ok], st.g[ok], st.e[ok] = m1[ok], g1[ok], e1[ok]
    st.count[~flag] = 0
    st.first[~flag] = np.nan
    fl = np.flatnonzero(flag)
    e_rst = 0.0
    if fl.size:
        src, mem, e_rst = _exact_numpy(st, i_a, npar, mpar, fl, spike_log, cells)
        e_src += src
        e_mem += mem
        _sync_numpy(st, npar, mpar, fl, cells)
    return e_src, e_mem, e_rst


def _sqrt_series_numpy(s, m_c, g_c):
    """(u, M, 1/M) by series about the carried M (hwsim.kernels._sqrt_series)."""
    u = s * (g_c * g_c) - 1.0
    m = m_c * (1.0 + u * (0.5 + u * (-0.125 + u * (0.0625 - u * 0.0390625))))
    g = g_c * (1.0 + u * (-0.5 + u * (0.375 + u * (-0.3125 + u * 0.2734375))))
    return u, m, g


def _series_m_numpy(pp, vv, ii, h, pol, m_c, g_c, c, m02, k2, ron2, roff2, u_max):
    """(ok, M, 1/M) at a segment's predicted midpoint flux (hwsim.kernels._series_segment_m)."""
    s0 = m02 + k2 * pp
    u0 = s0 * (g_c * g_c) - 1.0
    g_s = g_c * (1.0 + u0 * (-0.5 + u0 * 0.375))   # 1/M at the start, second order in u0
    s = m02 + k2 * (pp + 0.5 * pol * (h * (vv + 0.5 * (ii - vv * g_s) * h / c)))
    u, m, g = _sqrt_series_numpy(s, m_c, g_c)
    ok = (np.abs(u) <= u_max) & (np.minimum(s0, s) > ron2) & (np.maximum(s0, s) < roff2)
    return ok, m, g


def _series_numpy(st, i_a, npar: NeuronParams, mpar: MemristorParams, spike_log=None, cells=None):
    """Series step (hwsim.kernels.series_block in numpy). Returns the energies (J)."""
    dt, v_reset = npar.dt_s, npar.v_reset_v
    c, v_th, mp = _params(npar, mpar, cells)
    a_c = dt / c
    m02, k2 = mp.m0_ohm**2, 2.0 * mp.k_ohm_per_c
    ron2, roff2 = mp.r_on_ohm**2, mp.r_off_ohm**2
    vv, pp, ii, m_c, g_c, e_c, pol = st.v.copy(), st.phi.copy(), i_a, st.m, st.g, st.e, st.polarity.copy()
    # the vectorised pass (eq. 1 over the step, M at the predicted midpoint, by series)
    s0 = m02 + k2 * pp
    u0 = s0 * (g_c * g_c) - 1.0
    g_s = g_c * (1.0 + u0 * (-0.5 + u0 * 0.375))   # 1/M at the start, second order in u0
    s_mid = m02 + k2 * (pp + 0.5 * pol * (dt * (vv + 0.5 * (ii - vv * g_s) * a_c)))
    u, m1, g1 = _sqrt_series_numpy(s_mid, m_c, g_c)
    x = a_c * (g1 - g_c)
    e1 = e_c * (1.0 - x * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0)))))
    vinf = ii * m1
    av = vv - vinf
    v_end = vinf + av * e1
    flux = vinf * dt + av * (m1 * c) * (1.0 - e1)
    flag = ((np.maximum(v_end, vv) >= v_th) | (np.abs(u) > SERIES_U_MAX) | (np.minimum(s0, s_mid) <= ron2)
            | (np.maximum(s0, s_mid) >= roff2))
    v_end = np.where((ii == 0.0) & (np.abs(v_end) < V_SNAP_V), 0.0, v_end)
    ok = ~flag
    e_src = float(np.sum(np.where(ok, ii * flux, 0.0)))
    e_mem = e_src - _stored_change(c, ok, v_end * v_end - vv * vv)  # energy balance
    st.v[ok], st.phi[ok] = v_end[ok], pp[ok] + pol[ok] * flux[ok]
    st.count[ok] = 0
    # the flagged cells: a single crossing by series (hwsim.kernels.series_cross)
    fl = np.flatnonzero(flag)
    f_v, f_p, f_i, f_o, f_m, f_g = vv[fl], pp[fl], ii[fl], pol[fl], m_c[fl], g_c[fl]
    c, v_th, m02, k2, ron2, roff2 = (_pick(x, fl) for x in (c, v_th, m02, k2, ron2, roff2))
    okc, m, g = _series_m_numpy(f_p, f_v, f_i, dt, f_o, f_m, f_g, c, m02, k2, ron2, roff2, SERIES_U_MAX)
    tau, vi = m * c, f_i * m
    den = 2.0 * vi - f_v - v_th
    okc &= (dt * g / c <= SERIES_HG_MAX) & (f_v < v_th) & (vi > v_th) & (den > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(okc, (v_th - f_v) / np.where(okc, den, 1.0), 0.0)
        z2 = z * z
        h = tau * 2.0 * z * (1.0 + z2 * (1.0 / 3.0 + z2 * (1.0 / 5.0 + z2 * (1.0 / 7.0 + z2 * (
            1.0 / 9.0 + z2 / 11.0)))))
        okc &= h <= dt
        ome = np.where(okc, (v_th - f_v) / np.where(okc, vi - f_v, 1.0), 0.0)
    a = f_v - vi
    flux1 = vi * h + a * tau * ome
    mem = (vi * vi * h + 2.0 * vi * a * tau * ome + 0.5 * a * a * tau * ome * (2.0 - ome)) * g
    src = f_i * flux1
    p1 = f_p + f_o * flux1
    o1 = -f_o if npar.reset == "alternating" else f_o
    h_left = dt - h
    ok2, m2, g2 = _series_m_numpy(p1, np.full_like(p1, v_reset), f_i, h_left, o1, f_m, f_g, c, m02, k2, ron2, roff2,
                                  SERIES_U_MAX)
    rest = h_left > 0.0
    okc &= ok2 | ~rest
    y = h_left * g2 / c
    o = y * (1 - y / 2 * (1 - y / 3 * (1 - y / 4 * (1 - y / 5 * (1 - y / 6 * (1 - y / 7 * (1 - y / 8 * (
        1 - y / 9 * (1 - y / 10)))))))))
    vi2 = f_i * m2
    a2 = v_reset - vi2
    v2 = vi2 + a2 * (1.0 - o)
    okc &= ~rest | (v2 < v_th)
    flux2 = np.where(rest, vi2 * h_left + a2 * (m2 * c) * o, 0.0)
    mem = mem + np.where(rest, (vi2 * vi2 * h_left + 2.0 * vi2 * a2 * (m2 * c) * o
                                + 0.5 * a2 * a2 * (m2 * c) * o * (2.0 - o)) * g2, 0.0)
    src = src + f_i * flux2
    v2 = np.where(rest, v2, v_reset)
    v2 = np.where((f_i == 0.0) & (np.abs(v2) < V_SNAP_V), 0.0, v2)
    done = fl[okc]
    st.v[done], st.phi[done], st.polarity[done] = v2[okc], (p1 + o1 * flux2)[okc], o1[okc]
    st.count[done] = 1
    st.first[done] = h[okc]
    if spike_log is not None:
        spike_log.extend(zip(done.tolist(), h[okc].tolist()))
    e_src += float(np.sum(src[okc]))
    e_mem += float(np.sum(mem[okc]))
    rst1 = 0.5 * c * (v_th**2 - v_reset**2)
    e_rst = float(np.sum(rst1[okc])) if isinstance(rst1, np.ndarray) else rst1 * done.size
    # the rest by the exact path, then synced
    ex = fl[~okc]
    if ex.size:
        src, mem, rst = _exact_numpy(st, i_a, npar, mpar, ex, spike_log, cells)
        e_src += src
        e_mem += mem
        e_rst += rst
        _sync_numpy(st, npar, mpar, ex, cells)
    return e_src, e_mem, e_rst


def _euler_numpy(st, i_a, npar: NeuronParams, mpar: MemristorParams, spike_log=None, cells=None):
    """One forward-Euler step, eq. (2); spikes at the end of the step. Returns the energies
    (J) and the smallest M of the step."""
    v_reset, dt = npar.v_reset_v, npar.dt_s
    c, v_th, mp = _params(npar, mpar, cells)
    m = m_from_flux(st.phi, mp)
    v = st.v
    v_new = dt / (m * c) * (-v + i_a * m) + v  # eq. (2)
    e_src = float(np.sum(i_a * v)) * dt
    e_mem = float(np.sum(v * v / m)) * dt
    st.phi[:] += st.polarity * v * dt  # dphi/dt = s V, with the same left-point rule
    spiked = v_new >= v_th
    e_rst = float(np.sum(np.where(spiked, 0.5 * c * (v_new**2 - v_reset**2), 0.0)))
    quiet = (v == 0.0) & (i_a == 0.0)
    st.v[:] = np.where(spiked, v_reset, np.where((i_a == 0.0) & (np.abs(v_new) < V_SNAP_V), 0.0, v_new))
    if npar.reset == "alternating":
        st.polarity[spiked] *= -1.0
    st.count[:] = spiked
    st.first[:] = np.where(spiked, dt, np.nan)
    if spike_log is not None:
        spike_log.extend((int(j), dt) for j in np.flatnonzero(spiked))
    active = m[~quiet]
    return e_src, e_mem, e_rst, float(active.min()) if active.size else math.inf


_NUMPY_KERNELS = {"exact": _exact_numpy, "incremental": _incremental_numpy, "euler": _euler_numpy,
                  "series": _series_numpy}


class PopulationBase:
    """What :class:`MLIFPopulation` and :class:`hwsim.fmu.FMUPopulation` share: the shape,
    the parameters and the integrator's name checked (named by ``who``), the constants of
    the kernels, the alternating reset's clock, and a step's current shaped and checked."""

    def _setup(self, who: str, shape: int | Sequence[int], neuron: NeuronParams | None,
               memristor: MemristorParams | None, method: str, methods: Sequence[str]) -> None:
        self.shape = (int(shape),) if np.isscalar(shape) else tuple(int(s) for s in shape)
        if not self.shape or any(s < 1 for s in self.shape):
            raise ParameterError(f"{who}: shape must be positive, got {self.shape}")
        self.neuron = neuron if neuron is not None else NeuronParams()
        self.memristor = memristor if memristor is not None else MemristorParams()
        if method not in methods:
            raise ParameterError(f"{who}: unknown method {method!r} (choose from {', '.join(methods)})")
        self.method = method
        self.constants = neuron_constants(self.neuron, self.memristor)

    def clock_flips(self, steps: int | None = None) -> bool:
        """Whether the alternating reset's clock flips every orientation before step ``steps``
        (the next step by default)."""
        c, k = self.constants, self.steps if steps is None else steps
        return bool(c.alternating and c.clock_steps > 0 and k > 0 and k % c.clock_steps == 0)

    def _shaped(self, current_a: ArrayLike) -> NDArray[np.float64]:
        """``current_a`` as a flat contiguous float64 array of the population's size (not
        tested for finiteness: :meth:`_current` does, and the compiled step)."""
        i = np.asarray(current_a, dtype=np.float64)
        if i.shape != self.shape:
            try:
                i = np.broadcast_to(i, self.shape)
            except ValueError:
                raise StimulusError(f"current of shape {i.shape} does not match population shape {self.shape}") from None
        i = np.ascontiguousarray(i).ravel()
        # a read-only array (a broadcast scalar, a view of a read-only buffer) is another
        # argument type to numba: the whole integrator would be compiled a second time
        return i if i.flags.writeable else i.copy()

    def _current(self, current_a: ArrayLike) -> NDArray[np.float64]:
        i = self._shaped(current_a)
        # one reduction instead of an elementwise test: any NaN or inf makes the sum non-finite
        # (compiled: a quarter of np.add.reduce's time on a pose-cell network)
        if not math.isfinite(sum_of(i)):
            raise StimulusError("current contains non-finite values")
        return i


class MLIFPopulation(PopulationBase):
    """A population of MLIF cells with per-cell membrane voltage and memristor state.

    Parameters
    ----------
    shape : int or tuple of int
        Shape of the state arrays (e.g. ``(30, 30, 36)`` for a pose-cell network).
    neuron, memristor : parameter dataclasses; the paper's defaults when omitted
        (``neuron.reset`` chooses the paper's reset or the alternating one).
    method : ``"series"`` (default), ``"incremental"``, ``"exact"`` or ``"euler"`` (eq. 2).
    backend : ``"numba"`` (default) or ``"numpy"`` (reference).
    mismatch : :class:`hwsim.NeuronMismatch`, the cell-to-cell spread of C, V_th, M0, R_ON and
        R_OFF (drawn once by :func:`hwsim.cell_parameters`, :attr:`cells`); None or an ideal
        one: every cell the nominal one, stepped with the parameters' scalars
        (docs/devices.md#neuron-mismatch).

    Attributes
    ----------
    v_v : membrane voltages (V), shape ``shape``.
    phi_v_s : memristor flux (V s); ``m_ohm`` is derived from it.
    polarity : orientation (+1 / -1) of each memristor in its H-bridge.
    spike_count : spikes of each cell in the last step.
    spike_offset_s : time of each cell's first spike within the last step (NaN if none).
    energy : :class:`StepEnergy` of the last step; ``energy_total`` since construction.
    t_s : time at the end of the last step; ``steps`` steps so far.
    spike_total, clock_ticks : spikes and clock ticks so far; ``toggles`` the orientation
        flips they made (alternating reset).
    """

    def __init__(self, shape: int | Sequence[int], neuron: NeuronParams | None = None,
                 memristor: MemristorParams | None = None, method: str = "series",
                 backend: str | None = None, mismatch: NeuronMismatch | None = None) -> None:
        self._setup("MLIFPopulation", shape, neuron, memristor, method, METHODS)
        if backend is None:
            backend = "numba"
        if backend not in BACKENDS:
            raise ParameterError(f"MLIFPopulation: unknown backend {backend!r} (choose from {', '.join(BACKENDS)})")
        if mismatch is not None and not isinstance(mismatch, NeuronMismatch):
            raise ParameterError(f"MLIFPopulation: mismatch must be a NeuronMismatch or None, got {mismatch!r}")
        self.backend = backend
        self.mismatch = mismatch
        n = int(np.prod(self.shape))
        cells = cell_parameters(n, self.neuron, self.memristor, mismatch)
        # per cell: the kernels read the cells' arrays; nominal: the constants' scalars, as before
        self._per_cell = mismatch is not None and not mismatch.ideal
        self._cells = cells
        self.constants = self.constants._replace(per_cell=self._per_cell)
        self._state = NeuronState(np.full(n, self.neuron.v_reset_v), np.zeros(n), np.ones(n), np.empty(n),
                                  np.empty(n), np.empty(n), np.zeros(n, dtype=np.int32), np.full(n, np.nan),
                                  cells.c_f, cells.v_th_v, cells.m0_ohm, cells.r_on_ohm, cells.r_off_ohm,
                                  cells.k_ohm_per_c)
        self._sync()
        self.t_s = 0.0
        self.steps = 0
        self.spike_total = 0
        self.clock_ticks = 0
        self.energy = StepEnergy()
        self.energy_total = StepEnergy()
        self.m_min_ohm = float(np.min(cells.m0_ohm)) if self._per_cell else float(self.memristor.m0_ohm)

    @property
    def cells(self) -> CellParameters:
        """The cells' parameters (:class:`hwsim.CellParameters`, flat read-only arrays; the
        nominal values everywhere without mismatch)."""
        views = [a.view() for a in self._cells]
        for a in views:
            a.flags.writeable = False
        return CellParameters(*views)

    @property
    def _numpy_cells(self) -> CellParameters | None:
        """What the numpy kernels take: the cells' parameters, or None for the nominal scalars."""
        return self._cells if self._per_cell else None

    @property
    def toggles(self) -> int:
        """Orientation flips of the alternating reset so far (0 with the paper's reset)."""
        if not self.constants.alternating:
            return 0
        return self.spike_total + self.clock_ticks * self.size

    def _sync(self) -> None:
        """Recompute the incremental integrator's carried values from the flux."""
        _sync_numpy(self._state, self.neuron, self.memristor, cells=self._numpy_cells)

    # state views, shaped like the population
    @property
    def size(self) -> int:
        return self._state.v.size

    @property
    def v_v(self) -> NDArray[np.float64]:
        return self._state.v.reshape(self.shape)

    @v_v.setter
    def v_v(self, value: ArrayLike) -> None:
        self._state.v[:] = np.broadcast_to(np.asarray(value, dtype=np.float64), self.shape).ravel()

    @property
    def phi_v_s(self) -> NDArray[np.float64]:
        return self._state.phi.reshape(self.shape)

    @phi_v_s.setter
    def phi_v_s(self, value: ArrayLike) -> None:
        self._state.phi[:] = np.broadcast_to(np.asarray(value, dtype=np.float64), self.shape).ravel()
        self._sync()

    @property
    def m_ohm(self) -> NDArray[np.float64]:
        return m_from_flux(self._state.phi, self._cells if self._per_cell else self.memristor).reshape(self.shape)

    @property
    def polarity(self) -> NDArray[np.float64]:
        return self._state.polarity.reshape(self.shape)

    @property
    def spike_count(self) -> NDArray[np.int32]:
        return self._state.count.reshape(self.shape)

    @property
    def spike_offset_s(self) -> NDArray[np.float64]:
        if self.method == "euler":  # spikes are reported at the end of the step
            return np.where(self._state.count > 0, self.neuron.dt_s, np.nan).reshape(self.shape)
        return np.where(self._state.count > 0, self._state.first, np.nan).reshape(self.shape)

    def state(self):
        """The live flat state (:class:`hwsim.kernels.NeuronState`), for callers that fuse
        the step into their own compiled loop; they then account their steps with
        :meth:`record_steps` (and call :meth:`check_euler_stable` for Euler)."""
        return self._state

    def record_steps(self, n_steps: int, last: StepEnergy, total: StepEnergy, spikes: int = 0) -> None:
        """Account ``n_steps`` steps made on :meth:`state` outside :meth:`step`:
        ``last`` is the energy of the last of them, ``total`` the new running total,
        ``spikes`` their spikes (the caller flipped the clock where :meth:`clock_flips` said)."""
        if n_steps <= 0:
            return
        self.energy, self.energy_total = last, total
        self.clock_ticks += sum(self.clock_flips(self.steps + i) for i in range(n_steps))
        for _ in range(n_steps):  # one dt at a time, as step() adds it
            self.t_s += self.neuron.dt_s
        self.steps += n_steps
        self.spike_total += int(spikes)

    def check_euler_stable(self, m_min_ohm: float) -> None:
        """Refuse an Euler step taken at M below dt / (2 C), where eq. (2) is unstable (with
        mismatch: C the smallest of the cells', a bound on the safe side)."""
        self.m_min_ohm = min(self.m_min_ohm, float(m_min_ohm))
        n = self.neuron
        c_f = float(np.min(self._cells.c_f)) if self._per_cell else n.c_f
        limit = euler_stable_m_ohm(n) if not self._per_cell else n.dt_s / (2.0 * c_f)
        if self.method == "euler" and m_min_ohm < limit:
            raise ParameterError(
                f"forward Euler (eq. 2) is unstable: dt = {n.dt_s:g} s > 2 M C = {2 * m_min_ohm * c_f:.3g} s "
                f"(M = {m_min_ohm:.4g} ohm, C = {c_f:g} F; stable for M >= {limit:.4g} ohm): "
                f"use method 'incremental' or 'exact'")

    def step(self, current_a: ArrayLike, spike_log: list | None = None) -> NDArray[np.bool_]:
        """Advance one step of ``neuron.dt_s`` with ``current_a`` (A) held constant.

        Returns the boolean array of cells that spiked in the step. ``spike_log``, if a
        list, receives ``(flat_index, offset_s)`` for every spike (numpy backend only).
        """
        if spike_log is not None and self.backend != "numpy":
            raise ParameterError("spike_log needs backend='numpy'")
        st = self._state
        flip = self.clock_flips()
        if self.backend == "numpy":
            i = self._current(current_a)
            if flip:
                np.negative(st.polarity, out=st.polarity)
            e = _NUMPY_KERNELS[self.method](st, i, self.neuron, self.memristor, spike_log=spike_log,
                                            cells=self._numpy_cells)
            spikes = int(st.count.sum())
            spiked = self.spike_count > 0
            if self.method == "euler":
                self.check_euler_stable(e[3])
                e = e[:3]
        else:
            spiked = np.empty(self.shape, dtype=np.bool_)
            # the finiteness test, the step and the count in one compiled call (kernels.population_step)
            finite, e0, e1, e2, m_min, spikes = population_step(st, self._shaped(current_a), self.constants, flip,
                                                                METHOD_CODES[self.method], spiked.reshape(-1))
            if not finite:
                raise StimulusError("current contains non-finite values")
            if self.method == "euler":
                self.check_euler_stable(m_min)
            e = (e0, e1, e2)
        self.energy = StepEnergy(*e)
        self.energy_total = self.energy_total + self.energy
        self.t_s += self.neuron.dt_s
        self.steps += 1
        self.clock_ticks += int(flip)
        self.spike_total += int(spikes)
        return spiked


def _check_stimulus(current_a: ArrayLike, dt_s: float) -> NDArray[np.float64]:
    i = check_float_array(current_a, "current_a", 1, "a 1-D array of samples", error=StimulusError)
    if i.size == 0:
        raise StimulusError("current_a: the stimulus is empty")
    if not np.all(np.isfinite(i)):
        bad = int(np.flatnonzero(~np.isfinite(i))[0])
        raise StimulusError(f"current_a: sample {bad} is not finite ({i[bad]!r})")
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
        raise StimulusError(f"dt_s: must be a positive finite number, got {dt_s!r}")
    return i


def simulate_neuron(current_a: ArrayLike, *, dt_s: float, neuron: NeuronParams | None = None,
                    memristor: MemristorParams | None = None, method: str = "exact") -> NeuronTrace:
    """Simulate one MLIF cell driven by ``current_a`` (A), sampled every ``dt_s``.

    Sample k is held constant on [k dt, (k+1) dt). The cell starts at V_reset with
    M = M0. Returns a :class:`NeuronTrace` on the stimulus grid.
    """
    i = _check_stimulus(current_a, dt_s)
    npar = dataclasses.replace(neuron if neuron is not None else NeuronParams(), dt_s=float(dt_s))
    pop = MLIFPopulation(1, npar, memristor, method=method, backend="numpy")
    n = i.size
    v = np.empty(n + 1)
    m = np.empty(n + 1)
    v[0], m[0] = pop.v_v[0], pop.m_ohm[0]
    spikes: list[float] = []
    log: list = []
    for k in range(n):
        log.clear()
        pop.step(i[k : k + 1], spike_log=log)
        spikes.extend(k * dt_s + off for _, off in log)
        v[k + 1] = pop.v_v[0]
        m[k + 1] = pop.m_ohm[0]
    return NeuronTrace(t_s=np.arange(n + 1) * dt_s, v_v=v, m_ohm=m,
                       spike_times_s=np.asarray(spikes, dtype=np.float64), energy=pop.energy_total)
