"""Compiled MLIF kernels (numba): the same mathematics as the numpy reference in
:mod:`hwsim.neuron`, one cell per loop iteration, parallel over cells.

``tests/test_neuron.py`` runs both backends on the same random inputs and requires
agreement to rounding; change one, change the other.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_OPTS = dict(nogil=True, cache=True, fastmath=False)


@nb.njit(inline="always", **_OPTS)
def _m_from_flux(phi, m0, k, r_on, r_off):
    arg = 2.0 * k * phi + m0 * m0  # eq. (11)
    if arg < r_on * r_on:
        return r_on
    m = math.sqrt(arg)
    return r_off if m > r_off else m


@nb.njit(parallel=True, **_OPTS)
def exact_step(v, phi, i_a, dt_s, c_f, v_th, v_reset, m0, k, r_on, r_off, count, first):
    """Exact step of every cell in place; returns (source_j, memristor_j, reset_j)."""
    n = v.size
    e_src = 0.0
    e_mem = 0.0
    e_rst = 0.0
    for j in nb.prange(n):
        vv = v[j]
        pp = phi[j]
        ii = i_a[j]
        h_left = dt_s
        t_in = 0.0
        cnt = 0
        fst = math.nan
        src = 0.0
        mem = 0.0
        rst = 0.0
        while h_left > 0.0:
            m = _m_from_flux(pp, m0, k, r_on, r_off)
            # predictor (second order) of the flux, to take M at the segment's midpoint
            flux = h_left * (vv + 0.5 * (ii * m - vv) * h_left / (m * c_f))
            m = _m_from_flux(pp + 0.5 * flux, m0, k, r_on, r_off)
            tau = m * c_f
            vinf = ii * m
            a = vv - vinf
            ome = -math.expm1(-h_left / tau)
            v_end = vinf + a * (1.0 - ome)
            spiked = v_end >= v_th or vv >= v_th
            h = h_left
            if spiked:
                t_hit = 0.0 if vv >= v_th else tau * math.log((vinf - vv) / (vinf - v_th))
                h = min(t_hit, h_left)
                ome = -math.expm1(-h / tau)
            flux = vinf * h + a * tau * ome
            ome2 = ome * (2.0 - ome)
            mem += (vinf * vinf * h + 2.0 * vinf * a * tau * ome + 0.5 * a * a * tau * ome2) / m
            src += ii * flux
            pp += flux
            t_in += h
            h_left -= h
            if spiked:
                v_end = max(vv, v_th)
                rst += 0.5 * c_f * (v_end * v_end - v_reset * v_reset)
                vv = v_reset
                if cnt == 0:
                    fst = t_in
                cnt += 1
            else:
                vv = v_end
                break
        v[j] = vv
        phi[j] = pp
        count[j] = cnt
        first[j] = fst
        e_src += src
        e_mem += mem
        e_rst += rst
    return e_src, e_mem, e_rst


# Euler is the fast path: the loop body is written so that LLVM vectorises it (selects
# instead of branches, one division, reductions that may be reassociated), and cells are
# cut into blocks, one prange iteration each, so that each thread runs a plain SIMD loop.
_FAST = dict(nogil=True, cache=True, fastmath={"reassoc", "contract"}, error_model="numpy")
_BLOCK = 4096


@nb.njit(**_FAST)
def _euler_block(v, phi, i_a, dt_s, c_f, v_th, v_reset, m0, k, r_on, r_off, count, lo, hi):
    e_src = 0.0
    e_mem = 0.0
    e_rst = 0.0
    a = dt_s / c_f
    lo2 = r_on * r_on
    m02 = m0 * m0
    k2 = 2.0 * k
    vr2 = v_reset * v_reset
    # slices indexed from 0: with ``range(lo, hi)`` on the full arrays LLVM does not
    # vectorise the loop (measured: 7.9 against 4.0 ns per cell)
    vs, ps, cs, ins = v[lo:hi], phi[lo:hi], count[lo:hi], i_a[lo:hi]
    for j in range(hi - lo):
        vv = vs[j]
        m = min(math.sqrt(max(k2 * ps[j] + m02, lo2)), r_off)  # eq. (11)
        g = 1.0 / m
        ii = ins[j]
        v_new = vv + a * (ii - vv * g)  # eq. (2): V + dt/(M C) (-V + I M)
        e_src += ii * vv
        e_mem += vv * vv * g
        ps[j] = ps[j] + vv * dt_s
        s = v_new >= v_th
        sf = 1.0 if s else 0.0
        e_rst += sf * (v_new * v_new - vr2)
        vs[j] = v_reset if s else v_new
        cs[j] = np.int32(1) if s else np.int32(0)
    return e_src * dt_s, e_mem * dt_s, 0.5 * c_f * e_rst


@nb.njit(parallel=True, **_FAST)
def euler_step(v, phi, i_a, dt_s, c_f, v_th, v_reset, m0, k, r_on, r_off, count, first):
    """Forward-Euler step, eq. (2), in place; returns (source_j, memristor_j, reset_j).

    ``first`` is not written: for Euler a spike's offset is always dt (the caller derives
    it from ``count``).
    """
    n = v.size
    n_blocks = (n + _BLOCK - 1) // _BLOCK
    acc = np.zeros((n_blocks, 3))
    for b in nb.prange(n_blocks):
        lo = b * _BLOCK
        hi = min(n, lo + _BLOCK)
        e = _euler_block(v, phi, i_a, dt_s, c_f, v_th, v_reset, m0, k, r_on, r_off, count, lo, hi)
        acc[b, 0] = e[0]
        acc[b, 1] = e[1]
        acc[b, 2] = e[2]
    return acc[:, 0].sum(), acc[:, 1].sum(), acc[:, 2].sum()


def warm_up() -> None:
    """Compile both kernels (numba caches them on disk after the first call)."""
    z = np.zeros(2)
    c = np.zeros(2, dtype=np.int32)
    for kern in (exact_step, euler_step):
        kern(z.copy(), z.copy(), z.copy(), 1e-3, 9e-7, 0.02, 0.0, 16e3, -2e8, 100.0, 2e4, c, np.zeros(2))
