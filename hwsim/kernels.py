"""Compiled kernels of hwsim (numba), public so that other packages can fuse them.

Two families, each with a plain reference elsewhere that the tests hold it to:

- MLIF neuron steps (:mod:`hwsim.neuron` has the numpy reference): ``exact_step``,
  ``incremental_step`` and ``euler_step`` over a whole population, and the per-block
  ``exact_block`` / ``incremental_block`` / ``euler_block`` that a caller's own compiled
  loop may call (``slam._pose_cells_numba`` does); ``population_step`` is the whole of
  ``MLIFPopulation.step`` in one call. Arguments are bundles, not long
  positional lists: the state arrays of a population (:class:`NeuronState`) and its
  constants (:class:`NeuronConstants`, from :func:`neuron_constants`).
- The event-driven crossbar read (:mod:`hwsim.crossbar`): ``crossbar_read`` with the
  arrays of :class:`ReadArrays` (from ``Crossbar.read_arrays()``).

The neuron (docs/errata.md#neuron-memristor-voltage): C dV/dt = I - V/M(phi), dphi/dt = s V across the
memristor, s = +1; V >= V_th resets the membrane to V_reset. With ``reset =
"alternating"`` (docs/design.md#alternating-reset) the memristor sits in an H-bridge whose
orientation s = -1/+1 flips at every reset and at every tick of a slow clock shared by
the tile: the membrane sees the same M either way, and successive intervals drive the
device in opposite directions, so its flux stays near zero instead of growing with every
spike.

Integrators (docs/design.md#integrators):

``exact``
    closed-form exponential relaxation per segment with M at the segment's midpoint flux,
    threshold crossing located inside the step (eq. 1 solved, not eq. 2).
``incremental``
    the same segments, with the square root of eq. (11), 1/M and exp(-dt/(M C)) carried
    from step to step and corrected by multiplications only: a Newton step for
    M = sqrt(M0^2 + 2 k phi_mid) and one for 1/M, and a second-order Taylor factor for the
    decay exp(-dt/(M C)), which telescopes (e_n = e_0 prod exp(-a dg) = exp(-a g_n)). A
    cell whose M moved too far for that (:data:`INCREMENTAL_D_MAX`), that sits at a bound
    or crosses V_th takes the ``exact`` path for that step, and its carried values are
    recomputed from its flux (tests/test_integrators.py holds the two together).
``euler``
    eq. (2), the paper's, spikes on the step grid.

The exact path of many cells at once (every cell of ``exact``, the flagged ones of
``incremental``) runs in :func:`exact_batch`: exact_cell's arithmetic in passes over
chunks of cells, so that the square roots and divisions vectorise and the calls of exp,
expm1 and log overlap, with the same doubles as :func:`exact_batch_plain`, exact_cell
cell by cell (tests/test_integrators.py; docs/design.md#speed).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

__all__ = ["NeuronConstants", "NeuronState", "ReadArrays", "neuron_constants", "m_from_flux", "exact_cell",
           "exact_block", "exact_step", "incremental_block", "incremental_step", "euler_block", "euler_step",
           "clock_flip", "flip_all", "sync_cache", "crossbar_read", "crossbar_read_columns", "crossbar_mark_tiles",
           "crossbar_count_rows", "incremental_cells", "exact_cells", "euler_cells", "exact_batch", "exact_batch_plain",
           "sum_of", "INCREMENTAL_D_MAX", "series_block", "series_step", "series_cells",
           "series_cross", "SERIES_U_MAX", "SERIES_HG_MAX",
           "SERIAL_MAX_CELLS", "V_SNAP_V", "population_step", "SERIES", "INCREMENTAL", "EXACT", "EULER",
           "METHOD_CODES", "BLOCK", "expm1_neg_series", "ln_series"]

_OPTS = dict(nogil=True, cache=True, fastmath=False, error_model="numpy")
# the fast loops: selects instead of branches and reductions that may be reassociated,
# so that LLVM vectorises them; contraction to FMA changes results by rounding only
_FAST = dict(nogil=True, cache=True, fastmath={"reassoc", "contract", "nsz"}, error_model="numpy")
# cells per block of the parallel steps (``*_step``, one block a task); public for callers
# that step in the same blocks (benchmarks/bench_neuron.py's floor)
BLOCK = 4096
# populations up to this size are stepped by one thread: a parallel launch costs more
# than it saves there, and much more when the cores are shared (a step of 4 cells took
# 2 ms with another process on the second core)
SERIAL_MAX_CELLS = 2 * BLOCK

# accuracy guard of the incremental path: a cell takes the exact path when M moved by more
# than this (relative) since the carried value. One Newton step for sqrt leaves d^2 / 2 in M
# (1/M: d^2), so M is within 4.5e-10 of the exact path's; the decay factor's second-order
# Taylor term leaves (x^3 / 6, x = dt/(M C) d <= 11 d) below 6e-12. Typical d at M0 is
# 1e-5 (V ~ 20 mV), so only cells far below M0 or at a bound take the exact path.
INCREMENTAL_D_MAX = 3e-5
# a membrane without input that has relaxed below this is set to 0 V: it then stays exactly
# where it is, so a caller may skip it (1 nV, far below any circuit's noise; the flux it
# would still have gained is under tau x 1 nV = 1.4e-11 V s, 1e-6 of one interval's)
V_SNAP_V = 1e-9


class NeuronConstants(NamedTuple):
    """Constants of an MLIF population, SI (see :func:`neuron_constants`)."""

    dt_s: float
    c_f: float
    v_th_v: float
    v_reset_v: float
    m0_ohm: float
    k_ohm_per_c: float
    r_on_ohm: float
    r_off_ohm: float
    alternating: bool    # reset = "alternating": the memristor's orientation flips at each reset
    clock_steps: int     # the alternating reset's clock flips every cell every this many steps (0: none)
    # dt / C (s/F), computed here and not in the kernels: under reassociation LLVM rewrites
    # (dt / C) * x as (dt * x) / C, a division per cell in the vectorised loops
    dt_over_c: float
    # the cells have parameters of their own (NeuronState's c_f ... k_ohm_per_c, hwsim.mismatch):
    # the kernels read those instead of c_f, v_th_v, m0_ohm, k_ohm_per_c, r_on_ohm, r_off_ohm above
    per_cell: bool = False


class NeuronState(NamedTuple):
    """The flat state arrays of a population, updated in place by the kernels.

    v, phi : membrane voltage (V), memristor flux (V s);
    polarity : orientation s = +1 / -1 of each memristor in its H-bridge (alternating reset);
    m, g, e : carried M (ohm), 1/M (S) and exp(-dt/(M C)) of the incremental integrator
        (kept consistent with phi by :func:`sync_cache`);
    count, first : spikes of each cell in the last step, offset of the first (s; only
        meaningful where count > 0);
    c_f, v_th_v, m0_ohm, r_on_ohm, r_off_ohm, k_ohm_per_c : each cell's parameters
        (:class:`hwsim.CellParameters`), read where the constants say ``per_cell``.
    """

    v: np.ndarray
    phi: np.ndarray
    polarity: np.ndarray
    m: np.ndarray
    g: np.ndarray
    e: np.ndarray
    count: np.ndarray
    first: np.ndarray
    c_f: np.ndarray
    v_th_v: np.ndarray
    m0_ohm: np.ndarray
    r_on_ohm: np.ndarray
    r_off_ohm: np.ndarray
    k_ohm_per_c: np.ndarray


def neuron_constants(neuron, memristor, per_cell: bool = False) -> NeuronConstants:
    """The kernel constants of :class:`hwsim.NeuronParams` and :class:`hwsim.MemristorParams`
    (``per_cell``: the cells' own parameters in the state are read instead)."""
    clock = int(round(neuron.clock_period_s / neuron.dt_s)) if neuron.clock_period_s > 0 else 0
    return NeuronConstants(float(neuron.dt_s), float(neuron.c_f), float(neuron.v_th_v), float(neuron.v_reset_v),
                           float(memristor.m0_ohm), float(memristor.k_ohm_per_c), float(memristor.r_on_ohm),
                           float(memristor.r_off_ohm), neuron.reset == "alternating", clock,
                           float(neuron.dt_s) / float(neuron.c_f), bool(per_cell))


@nb.njit(inline="always", **_OPTS)
def clock_flip(cst, step_index):
    """Whether the alternating reset's clock flips every orientation before step ``step_index``."""
    return cst.alternating and cst.clock_steps > 0 and step_index > 0 and step_index % cst.clock_steps == 0


# ---------------------------------------------------------------------------------------
# the device
# ---------------------------------------------------------------------------------------

@nb.njit(inline="always", **_OPTS)
def m_from_flux(phi, m0, k, r_on, r_off):
    """eq. (11) with the corrected bounds c5, c6 (docs/errata.md#memristor-constants)."""
    arg = 2.0 * k * phi + m0 * m0
    if arg < r_on * r_on:
        return r_on
    m = math.sqrt(arg)
    return r_off if m > r_off else m


# ---------------------------------------------------------------------------------------
# the exact path: one cell over one step
# ---------------------------------------------------------------------------------------

@nb.njit(**_OPTS)
def exact_cell(vv, pp, pol, ii, h_left, cst):
    """One cell over ``h_left`` seconds, exactly (eq. 1 in closed form per segment).

    Returns (v, phi, polarity, count, first, source_j, memristor_j, reset_j).
    """
    return _exact_cell_of(vv, pp, pol, ii, h_left, cst.c_f, cst.v_th_v, cst.v_reset_v, cst.m0_ohm, cst.k_ohm_per_c,
                          cst.r_on_ohm, cst.r_off_ohm, cst.alternating)


@nb.njit(inline="always", **_OPTS)
def _exact_cell_of(vv, pp, pol, ii, h_left, c_f, v_th, v_reset, m0, k, r_on, r_off, alternating):
    """:func:`exact_cell` with the cell's parameters as arguments (per-cell parameters)."""
    t_in = 0.0
    cnt = 0
    fst = math.nan
    src = 0.0
    mem = 0.0
    rst = 0.0
    while h_left > 0.0:
        m = m_from_flux(pp, m0, k, r_on, r_off)
        # predictor (second order) of the flux, to take M at the segment's midpoint
        flux = h_left * (vv + 0.5 * (ii * m - vv) * h_left / (m * c_f))
        m = m_from_flux(pp + 0.5 * pol * flux, m0, k, r_on, r_off)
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
        pp += pol * flux
        t_in += h
        h_left -= h
        if spiked:
            v_end = max(vv, v_th)
            rst += 0.5 * c_f * (v_end * v_end - v_reset * v_reset)
            vv = v_reset
            if cnt == 0:
                fst = t_in
            cnt += 1
            if alternating:  # the H-bridge flips at the reset
                pol = -pol
        else:
            vv = v_end
            break
    if ii == 0.0 and abs(vv) < V_SNAP_V:
        vv = 0.0
    return vv, pp, pol, cnt, fst, src, mem, rst


# cells per chunk of :func:`exact_batch`: its scratch arrays (20 x 8 bytes per cell) stay
# in the first-level cache
_CHUNK = 128


@nb.njit(**_OPTS)
def exact_batch(st, current, cst, idx, lo, n, sync, e_src, e_mem, e_rst):
    """The exact path (:func:`exact_cell` over one step) of n cells in place, in passes over
    chunks of cells, with the same result bit for bit as :func:`exact_batch_plain`.

    The cells are idx[:n], or lo..lo+n-1 when ``idx`` is empty. ``sync``: recompute the
    incremental integrator's carried values afterwards. The energies of the cells are added
    to (e_src, e_mem, e_rst) one cell after the other, in the cells' order, as the plain
    loop adds them; returns the three sums.

    exact_cell is a chain of dependent scalar operations per segment (two square roots,
    four divisions, two expm1 and a log for a segment that ends in a reset): latency-bound,
    about 150 ns a segment. Here each operation of a segment runs over the chunk's cells
    that are still in the step before the next operation: the square roots and divisions
    vectorise (IEEE-exact, so the same doubles), the calls of expm1 and log are independent
    from one cell to the next and overlap. A pass is one segment of every such cell; a
    cell leaves the passes when its segment ends without a reset or at the step's end, so
    a cell that fires k times in the step takes k or k + 1 passes (a spiking pose cell of a
    packet fires 1.9 times in a 1 ms step on average, up to 5: benchmarks/bench_pose_step.py).
    The expressions and their order are exact_cell's, compiled without fast-math:
    tests/test_integrators.py holds the two equal bit for bit. Cells with parameters of
    their own (``cst.per_cell``) take :func:`exact_cell`'s loop cell by cell.
    """
    if cst.per_cell:
        return _exact_batch_cells(st, current, cst, idx, lo, n, sync, e_src, e_mem, e_rst)
    c_f, v_th, v_reset = cst.c_f, cst.v_th_v, cst.v_reset_v
    m0, k, r_on, r_off = cst.m0_ohm, cst.k_ohm_per_c, cst.r_on_ohm, cst.r_off_ohm
    alternating = cst.alternating
    use_idx = idx.size > 0
    cells = np.empty(_CHUNK, dtype=np.intp)
    act = np.empty(_CHUNK, dtype=np.intp)     # the chunk's cells still in the step, compacted
    # per cell of the chunk: the state exact_cell carries through its loop
    vv, pp, pol, ii, hl, t_in = (np.empty(_CHUNK), np.empty(_CHUNK), np.empty(_CHUNK), np.empty(_CHUNK),
                                 np.empty(_CHUNK), np.empty(_CHUNK))
    cnt = np.empty(_CHUNK, dtype=np.int64)
    fst, src, mem, rst = np.empty(_CHUNK), np.empty(_CHUNK), np.empty(_CHUNK), np.empty(_CHUNK)
    # per active cell of a pass: the segment's values
    m, tau, vinf, a, ome, vend, h1 = (np.empty(_CHUNK), np.empty(_CHUNK), np.empty(_CHUNK), np.empty(_CHUNK),
                                      np.empty(_CHUNK), np.empty(_CHUNK), np.empty(_CHUNK))
    spk = np.empty(_CHUNK, dtype=np.bool_)
    for c0 in range(0, n, _CHUNK):
        nc = min(_CHUNK, n - c0)
        for q in range(nc):  # gather
            j = idx[c0 + q] if use_idx else lo + c0 + q
            cells[q] = j
            vv[q] = st.v[j]
            pp[q] = st.phi[j]
            pol[q] = st.polarity[j]
            ii[q] = current[j]
            hl[q] = cst.dt_s
            t_in[q] = 0.0
            cnt[q] = 0
            fst[q] = math.nan
            src[q] = 0.0
            mem[q] = 0.0
            rst[q] = 0.0
            act[q] = q
        n_act = nc
        while n_act > 0:  # one segment of exact_cell's loop per pass
            for r in range(n_act):  # M at the predicted midpoint flux
                q = act[r]
                h_left = hl[q]
                vq = vv[q]
                mq = m_from_flux(pp[q], m0, k, r_on, r_off)
                flux = h_left * (vq + 0.5 * (ii[q] * mq - vq) * h_left / (mq * c_f))
                mq = m_from_flux(pp[q] + 0.5 * pol[q] * flux, m0, k, r_on, r_off)
                m[r] = mq
                tau[r] = mq * c_f
                vinf[r] = ii[q] * mq
                a[r] = vq - vinf[r]
            for r in range(n_act):
                ome[r] = -math.expm1(-hl[act[r]] / tau[r])
            for r in range(n_act):
                q = act[r]
                v_end = vinf[r] + a[r] * (1.0 - ome[r])
                vend[r] = v_end
                spk[r] = v_end >= v_th or vv[q] >= v_th
                h1[r] = hl[q]
            for r in range(n_act):  # the crossing: its time (log) and the decay up to it (expm1)
                q = act[r]
                if spk[r]:
                    t_hit = 0.0 if vv[q] >= v_th else tau[r] * math.log((vinf[r] - vv[q]) / (vinf[r] - v_th))
                    h = min(t_hit, hl[q])
                    h1[r] = h
                    ome[r] = -math.expm1(-h / tau[r])
            n_next = 0
            for r in range(n_act):  # the segment's flux and energies; the reset
                q = act[r]
                fired = spk[r]
                h = h1[r]
                o = ome[r]
                flux = vinf[r] * h + a[r] * tau[r] * o
                o2 = o * (2.0 - o)
                mem[q] += (vinf[r] * vinf[r] * h + 2.0 * vinf[r] * a[r] * tau[r] * o
                           + 0.5 * a[r] * a[r] * tau[r] * o2) / m[r]
                src[q] += ii[q] * flux
                pp[q] += pol[q] * flux
                t_in[q] += h
                hl[q] -= h
                if fired:
                    ve = max(vv[q], v_th)
                    rst[q] += 0.5 * c_f * (ve * ve - v_reset * v_reset)
                    vv[q] = v_reset
                    if cnt[q] == 0:
                        fst[q] = t_in[q]
                    cnt[q] += 1
                    if alternating:  # the H-bridge flips at the reset
                        pol[q] = -pol[q]
                    if hl[q] > 0.0:
                        act[n_next] = q
                        n_next += 1
                else:
                    vv[q] = vend[r]
            n_act = n_next
        for q in range(nc):  # scatter, in order
            j = cells[q]
            v1 = vv[q]
            if ii[q] == 0.0 and abs(v1) < V_SNAP_V:
                v1 = 0.0
            st.v[j] = v1
            st.phi[j] = pp[q]
            st.polarity[j] = pol[q]
            st.count[j] = cnt[q]
            st.first[j] = fst[q]
            if sync:
                _sync_one(st, j, cst)
            e_src += src[q]
            e_mem += mem[q]
            e_rst += rst[q]
    return e_src, e_mem, e_rst


@nb.njit(**_OPTS)
def exact_batch_plain(st, current, cst, idx, lo, n, sync, e_src, e_mem, e_rst):
    """The reference of :func:`exact_batch`: :func:`exact_cell` cell by cell."""
    if cst.per_cell:
        return _exact_batch_cells(st, current, cst, idx, lo, n, sync, e_src, e_mem, e_rst)
    use_idx = idx.size > 0
    for q in range(n):
        j = idx[q] if use_idx else lo + q
        vv, pp, pol, cnt, fst, src, mem, rst = exact_cell(st.v[j], st.phi[j], st.polarity[j], current[j], cst.dt_s, cst)
        st.v[j] = vv
        st.phi[j] = pp
        st.polarity[j] = pol
        st.count[j] = cnt
        st.first[j] = fst
        if sync:
            _sync_one(st, j, cst)
        e_src += src
        e_mem += mem
        e_rst += rst
    return e_src, e_mem, e_rst


@nb.njit(inline="always", **_OPTS)
def _sync_one(st, j, cst):
    m = m_from_flux(st.phi[j], cst.m0_ohm, cst.k_ohm_per_c, cst.r_on_ohm, cst.r_off_ohm)
    st.m[j] = m
    st.g[j] = 1.0 / m
    st.e[j] = math.exp(-cst.dt_s / (m * cst.c_f))


@nb.njit(**_OPTS)
def sync_cache(st, cst):
    """Recompute the carried M, 1/M and decay factor of every cell from its flux."""
    for j in range(st.phi.size):
        if cst.per_cell:
            _sync_cell(st, j, cst.dt_s)
        else:
            _sync_one(st, j, cst)


# ---------------------------------------------------------------------------------------
# cells with parameters of their own (hwsim.mismatch; cst.per_cell): the same updates per
# cell with the cell's C, V_th, M0, k, R_ON, R_OFF read from the state, in plain loops.
# The nominal kernels above do not read them (the scalars of the constants, as before).
# ---------------------------------------------------------------------------------------

@nb.njit(inline="always", **_OPTS)
def _sync_cell(st, j, dt):
    """:func:`_sync_one` with the cell's own parameters."""
    m = m_from_flux(st.phi[j], st.m0_ohm[j], st.k_ohm_per_c[j], st.r_on_ohm[j], st.r_off_ohm[j])
    st.m[j] = m
    st.g[j] = 1.0 / m
    st.e[j] = math.exp(-dt / (m * st.c_f[j]))


@nb.njit(**_OPTS)
def _exact_batch_cells(st, current, cst, idx, lo, n, sync, e_src, e_mem, e_rst):
    """:func:`exact_batch_plain` with each cell's own parameters."""
    use_idx = idx.size > 0
    for q in range(n):
        j = idx[q] if use_idx else lo + q
        vv, pp, pol, cnt, fst, src, mem, rst = _exact_cell_of(
            st.v[j], st.phi[j], st.polarity[j], current[j], cst.dt_s, st.c_f[j], st.v_th_v[j], cst.v_reset_v,
            st.m0_ohm[j], st.k_ohm_per_c[j], st.r_on_ohm[j], st.r_off_ohm[j], cst.alternating)
        st.v[j] = vv
        st.phi[j] = pp
        st.polarity[j] = pol
        st.count[j] = cnt
        st.first[j] = fst
        if sync:
            _sync_cell(st, j, cst.dt_s)
        e_src += src
        e_mem += mem
        e_rst += rst
    return e_src, e_mem, e_rst


@nb.njit(inline="always", **_FAST)
def _cell_constants(st, j, dt):
    """The cell's (C, V_th, dt / C, M0^2, 2 k, R_ON^2, R_OFF^2), as the nominal kernels take them."""
    c_f = st.c_f[j]
    m0, r_on, r_off = st.m0_ohm[j], st.r_on_ohm[j], st.r_off_ohm[j]
    return c_f, st.v_th_v[j], dt / c_f, m0 * m0, 2.0 * st.k_ohm_per_c[j], r_on * r_on, r_off * r_off


@nb.njit(inline="always", **_OPTS)
def _flip_range(st, lo, hi):
    for j in range(lo, hi):
        st.polarity[j] = -st.polarity[j]


@nb.njit(**_FAST)
def _incremental_of_cells(st, current, cst, idx, lo, n, skip_quiet):
    """The incremental step of cells idx[:n] (lo..lo+n-1 when ``idx`` is empty) with their
    own parameters: :func:`incremental_block` (``skip_quiet`` False) or
    :func:`incremental_cells` (True) per cell. Returns (source, memristor, reset) J."""
    dt = cst.dt_s
    use_idx = idx.size > 0
    flagged = np.empty(max(n, 1), dtype=np.intp)
    n_flag = 0
    e_src = 0.0
    e_mem = 0.0
    for q in range(n):
        j = idx[q] if use_idx else lo + q
        vv, ii = st.v[j], current[j]
        if skip_quiet and vv == 0.0 and ii == 0.0:
            st.count[j] = 0
            continue
        c_f, v_th, a_c, m02, k2, ron2, roff2 = _cell_constants(st, j, dt)
        v1, p1, m1, g1, e1, flag, src, cap = _incremental_update(vv, st.phi[j], ii, st.m[j], st.g[j], st.e[j],
                                                                 st.polarity[j], dt, c_f, v_th, a_c, m02, k2, ron2,
                                                                 roff2)
        if flag:
            flagged[n_flag] = j
            n_flag += 1
            continue
        st.v[j], st.phi[j], st.m[j], st.g[j], st.e[j] = v1, p1, m1, g1, e1
        st.count[j] = 0
        e_src += src
        e_mem += src - 0.5 * c_f * cap   # the closed form conserves energy
    return exact_batch(st, current, cst, flagged, 0, n_flag, True, e_src, e_mem, 0.0)


@nb.njit(**_FAST)
def _series_of_cells(st, current, cst, idx, lo, n, skip_quiet):
    """The series step of cells idx[:n] (lo..lo+n-1 when ``idx`` is empty) with their own
    parameters, as :func:`series_block` / :func:`series_cells` per cell: the pass, a single
    crossing by series, the rest by the exact path (synced). Returns the three energies (J)."""
    dt, v_reset = cst.dt_s, cst.v_reset_v
    flip_on_spike = -1.0 if cst.alternating else 1.0
    use_idx = idx.size > 0
    flagged = np.empty(max(n, 1), dtype=np.intp)
    n_exact = 0
    e_src = 0.0
    e_mem = 0.0
    e_rst = 0.0
    for q in range(n):
        j = idx[q] if use_idx else lo + q
        vv, pp, ii, pol = st.v[j], st.phi[j], current[j], st.polarity[j]
        if skip_quiet and vv == 0.0 and ii == 0.0:
            st.count[j] = 0
            continue
        c_f, v_th, a_c, m02, k2, ron2, roff2 = _cell_constants(st, j, dt)
        v1, p1, flag, src, cap = _series_update(vv, pp, ii, st.m[j], st.g[j], st.e[j], pol, dt, c_f, v_th, a_c,
                                                m02, k2, ron2, roff2)
        if not flag:
            st.v[j], st.phi[j] = v1, p1
            st.count[j] = 0
            e_src += src
            e_mem += src - 0.5 * c_f * cap
            continue
        ok, v1, p1, o1, h, src, mem = _series_cross_lane(vv, pp, pol, ii, st.m[j], st.g[j], dt, c_f, v_th, v_reset,
                                                         m02, k2, ron2, roff2, flip_on_spike)
        if ok:
            st.v[j], st.phi[j], st.polarity[j] = v1, p1, o1
            st.count[j] = 1
            st.first[j] = h
            e_src += src
            e_mem += mem
            e_rst += 0.5 * c_f * (v_th * v_th - v_reset * v_reset)
        else:
            flagged[n_exact] = j
            n_exact += 1
    return exact_batch(st, current, cst, flagged, 0, n_exact, True, e_src, e_mem, e_rst)


@nb.njit(**_FAST)
def _euler_of_cells(st, current, cst, idx, lo, n):
    """The forward-Euler step (eq. 2) of cells idx[:n] (lo..lo+n-1 when ``idx`` is empty)
    with their own parameters, as :func:`euler_block` per cell. Returns the three energies
    (J) and the smallest M of the cells it integrated."""
    dt, v_reset = cst.dt_s, cst.v_reset_v
    flip_on_spike = -1.0 if cst.alternating else 1.0
    use_idx = idx.size > 0
    e_src = 0.0
    e_mem = 0.0
    e_rst = 0.0
    m_min = math.inf
    for q in range(n):
        j = idx[q] if use_idx else lo + q
        c_f, v_th, a_c, m02, k2, ron2, _ = _cell_constants(st, j, dt)
        v1, p1, o1, s, src, mem, rst, m, quiet = _euler_update(st.v[j], st.phi[j], current[j], st.polarity[j], dt,
                                                                 a_c, v_th, v_reset, m02, k2, ron2, st.r_off_ohm[j],
                                                                 flip_on_spike)
        st.v[j], st.phi[j], st.polarity[j] = v1, p1, o1
        st.count[j] = np.int32(1) if s else np.int32(0)
        e_src += src
        e_mem += mem
        e_rst += c_f * rst
        m_min = m_min if quiet else min(m_min, m)
    return e_src * dt, e_mem * dt, 0.5 * e_rst, m_min


@nb.njit(**_OPTS)
def exact_block(st, current, cst, lo, hi, flip):
    """Exact step of cells lo..hi-1 in place (``flip``: the clock flips the orientations
    first); returns (source, memristor, reset) J."""
    if flip:
        for j in range(lo, hi):
            st.polarity[j] = -st.polarity[j]
    return exact_batch(st, current, cst, np.empty(0, dtype=np.intp), lo, hi - lo, False, 0.0, 0.0, 0.0)


@nb.njit(parallel=True, **_OPTS)
def exact_step(st, current, cst, flip):
    """Exact step of every cell, blocks in parallel; returns the three energies (J)."""
    n = st.v.size
    n_blocks = (n + BLOCK - 1) // BLOCK
    acc = np.zeros((n_blocks, 3))
    for b in nb.prange(n_blocks):
        lo = b * BLOCK
        e = exact_block(st, current, cst, lo, min(n, lo + BLOCK), flip)
        acc[b, 0], acc[b, 1], acc[b, 2] = e[0], e[1], e[2]
    return acc[:, 0].sum(), acc[:, 1].sum(), acc[:, 2].sum()


# ---------------------------------------------------------------------------------------
# the incremental path: a vectorised pass of multiplications, the exact path for the few
# ---------------------------------------------------------------------------------------

@nb.njit(inline="always", **_FAST)
def _incremental_update(vv, pp, ii, m, g, e, pol, dt, c_f, v_th, a_c, m02, k2, ron2, roff2):
    """One cell's incremental step: (v, phi, M, 1/M, decay, flag, source J, 2/C x stored-energy change).

    flag: the cell must take the exact path (the others' results are returned as they are).
    A quiet cell (V = 0, I = 0) is returned unchanged, its carried values too.
    """
    hg = a_c * g                                    # dt / tau
    # M^2 at the step's midpoint flux (eq. 11), the predictor of the exact path
    s_mid = m02 + k2 * (pp + 0.5 * pol * (dt * (vv + 0.5 * (ii * m - vv) * hg)))
    m1 = 0.5 * (m + s_mid * g)                      # Newton for sqrt(s_mid), 1/M carried
    d = m1 * g - 1.0                                # relative change of M since the carried one
    g1 = g * (1.0 - d)                              # Newton for 1/M
    x = -hg * d                                     # dt/C (g1 - g)
    e1 = e * (1.0 - x * (1.0 - 0.5 * x))            # exp(-x), second order: the decay telescopes
    vinf = ii * m1
    av = vv - vinf
    v_end = vinf + av * e1
    flux = vinf * dt + av * (m1 * c_f) * (1.0 - e1)  # int V dt over the step
    flag = (v_end >= v_th) | (vv >= v_th) | (abs(d) > INCREMENTAL_D_MAX) | (s_mid <= ron2) | (s_mid >= roff2)
    quiet = (vv == 0.0) & (ii == 0.0)
    keep = flag | quiet
    snap = (ii == 0.0) & (abs(v_end) < V_SNAP_V)
    v_out = vv if keep else (0.0 if snap else v_end)
    p_out = pp if keep else pp + pol * flux
    m_out = m if keep else m1
    g_out = g if keep else g1
    e_out = e if keep else e1
    src = 0.0 if keep else ii * flux
    cap = 0.0 if keep else v_out * v_out - vv * vv
    return v_out, p_out, m_out, g_out, e_out, flag, src, cap


@nb.njit(**_FAST)
def incremental_block(st, current, cst, lo, hi, flip):
    """Incremental step of cells lo..hi-1 in place; returns (source, memristor, reset) J.

    A vectorised pass of multiplications over every cell; the cells it flags (count -1:
    crossing V_th, at a bound of M, or moving too fast for the carried values) keep their
    state and take the exact path in a second pass.
    """
    if cst.per_cell:
        if flip:
            _flip_range(st, lo, hi)
        return _incremental_of_cells(st, current, cst, np.empty(0, dtype=np.intp), lo, hi - lo, False)
    dt, c_f, v_th = cst.dt_s, cst.c_f, cst.v_th_v
    a_c = cst.dt_over_c                   # dt / (M C) = a_c g
    m02, k2 = cst.m0_ohm * cst.m0_ohm, 2.0 * cst.k_ohm_per_c
    ron2, roff2 = cst.r_on_ohm * cst.r_on_ohm, cst.r_off_ohm * cst.r_off_ohm
    sgn = -1.0 if flip else 1.0
    # slices indexed from 0: LLVM vectorises these loops, not range(lo, hi) on full arrays
    vs, ps, os_, ms, gs, es = st.v[lo:hi], st.phi[lo:hi], st.polarity[lo:hi], st.m[lo:hi], st.g[lo:hi], st.e[lo:hi]
    cs, ins = st.count[lo:hi], current[lo:hi]
    e_src = 0.0
    e_cap = 0.0
    n_flag = 0
    if flip:  # the clock's tick (the orientations are stored only then)
        for j in range(hi - lo):
            os_[j] = sgn * os_[j]
    for j in range(hi - lo):
        pol = os_[j]
        v1, p1, m1, g1, e1, flag, src, cap = _incremental_update(vs[j], ps[j], ins[j], ms[j], gs[j], es[j], pol,
                                                                 dt, c_f, v_th, a_c, m02, k2, ron2, roff2)
        vs[j], ps[j], ms[j], gs[j], es[j] = v1, p1, m1, g1, e1
        cs[j] = -1 if flag else 0
        n_flag += 1 if flag else 0
        e_src += src
        e_cap += cap
    # the closed form conserves energy: source = memristor + change of C V^2 / 2
    e_mem = e_src - 0.5 * c_f * e_cap
    e_rst = 0.0
    if n_flag:
        flagged = np.empty(n_flag, dtype=np.intp)
        q = 0
        for j in range(hi - lo):
            if cs[j] < 0:
                flagged[q] = lo + j
                q += 1
        e_src, e_mem, e_rst = exact_batch(st, current, cst, flagged, 0, n_flag, True, e_src, e_mem, e_rst)
    return e_src, e_mem, e_rst


@nb.njit(**_FAST)
def incremental_cells(st, current, cst, idx, n):
    """Incremental step of the cells idx[:n] (no clock: see :func:`flip_all`), the same
    arithmetic per cell as :func:`incremental_block`; a caller that knows which cells can
    change (the others are quiet) steps only those. Returns (source, memristor, reset) J.
    ``idx`` is reordered: the cells that took the exact path come first (not with per-cell
    parameters)."""
    if cst.per_cell:
        return _incremental_of_cells(st, current, cst, idx, 0, n, True)
    dt, c_f, v_th = cst.dt_s, cst.c_f, cst.v_th_v
    a_c = cst.dt_over_c
    m02, k2 = cst.m0_ohm * cst.m0_ohm, 2.0 * cst.k_ohm_per_c
    ron2, roff2 = cst.r_on_ohm * cst.r_on_ohm, cst.r_off_ohm * cst.r_off_ohm
    v, phi, pol_, mm, gg, ee, cnt = st.v, st.phi, st.polarity, st.m, st.g, st.e, st.count
    e_inc = 0.0          # sources of the cells that took the incremental path
    e_cap = 0.0
    n_flag = 0
    for q in range(n):
        j = idx[q]
        vv = v[j]
        ii = current[j]
        if vv == 0.0 and ii == 0.0:  # quiet: stays as it is (as in the block kernel)
            cnt[j] = 0
            continue
        v1, p1, m1, g1, e1, flag, src, cap = _incremental_update(vv, phi[j], ii, mm[j], gg[j], ee[j], pol_[j], dt, c_f,
                                                                 v_th, a_c, m02, k2, ron2, roff2)
        if flag:
            idx[q] = idx[n_flag]   # keep the flagged cells at the front for the exact pass
            idx[n_flag] = j
            n_flag += 1
        else:
            v[j], phi[j], mm[j], gg[j], ee[j] = v1, p1, m1, g1, e1
            cnt[j] = 0
            e_inc += src
            e_cap += cap
    e_src, e_mem, e_rst = exact_batch(st, current, cst, idx, 0, n_flag, True, 0.0, 0.0, 0.0)
    return e_src + e_inc, e_mem + e_inc - 0.5 * c_f * e_cap, e_rst


@nb.njit(parallel=True, **_FAST)
def incremental_step(st, current, cst, flip):
    """Incremental step of every cell, blocks in parallel; returns the three energies (J)."""
    n = st.v.size
    n_blocks = (n + BLOCK - 1) // BLOCK
    acc = np.zeros((n_blocks, 3))
    for b in nb.prange(n_blocks):
        lo = b * BLOCK
        e = incremental_block(st, current, cst, lo, min(n, lo + BLOCK), flip)
        acc[b, 0], acc[b, 1], acc[b, 2] = e[0], e[1], e[2]
    return acc[:, 0].sum(), acc[:, 1].sum(), acc[:, 2].sum()


# ---------------------------------------------------------------------------------------
# the series path: the incremental path's segments with M, 1/M and the decay carried from
# the cell's last sync, a vectorised pass with unconditional stores, the crossing by series
# ---------------------------------------------------------------------------------------

# accuracy guard of the series path (docs/design.md#integrators): a cell is synced (exact path, carried values
# recomputed) once u = M^2 / M_c^2 - 1 leaves [-SERIES_U_MAX, SERIES_U_MAX]. The series of
# sqrt(1 + u) and 1/sqrt(1 + u) to u^4 leave 7 u^5 / 256 and 63 u^5 / 256 (6.0e-14 at
# 3e-3) relative; the decay's exp(-x), x = dt/C (1/M - 1/M_c), to x^4 leaves x^5 / 120 with
# |x| <= 11 u / 2 = 0.0165 (dt / (M C) <= 11 at R_ON): 1.0e-11. At M0 and 1.5 uA u grows by about
# 2.3e-5 per step, so a cell that fires every 26 steps is synced every ~130 steps.
SERIES_U_MAX = 3e-3
# accuracy guard of a series crossing: taken by series when dt / (M C) <= SERIES_HG_MAX (M >= 3.7 kohm at the
# paper's C): ln q = 2 atanh(z) to z^11 with z <= tanh(0.3 / 2) = 0.149 leaves
# z^12 / (13 (1 - z^2)) (9.3e-12) relative, and -expm1(-y) to y^10 with y <= 0.3 leaves
# y^10 / 11! (1.5e-13) relative
SERIES_HG_MAX = 0.3


@nb.njit(inline="always", **_FAST)
def _sqrt_series(s, m_c, g_c):
    """(u, M, 1/M) for M^2 = s (eq. 11 inside its bounds), by series about the carried
    M_c = 1 / g_c: u = s / M_c^2 - 1, sqrt(1 + u) and 1 / sqrt(1 + u) to u^4."""
    u = s * (g_c * g_c) - 1.0
    m = m_c * (1.0 + u * (0.5 + u * (-0.125 + u * (0.0625 - u * 0.0390625))))
    g = g_c * (1.0 + u * (-0.5 + u * (0.375 + u * (-0.3125 + u * 0.2734375))))
    return u, m, g


@nb.njit(inline="always", **_FAST)
def _series_update(vv, pp, ii, m_c, g_c, e_c, pol, dt, c_f, v_th, a_c, m02, k2, ron2, roff2):
    """One cell's series step: (v, phi, flag, source J, 2/C x stored-energy change).

    The exact path's arithmetic (exact_cell) with its square roots, divisions and exp
    replaced by series about the carried values; ``flag``: the cell crosses V_th, sits at
    a bound of M or is due a sync, and its results are to be discarded. A quiet cell (V = 0,
    I = 0) comes back unchanged (V_inf = 0, flux 0).
    """
    s0 = m02 + k2 * pp                                # M^2 at the step's start (eq. 11)
    # the exact path's second-order predictor of the flux, h (V + (I M - V) h / (2 M C)),
    # is h (V + (I - V / M) h / (2 C)): it needs 1/M at the start only, here to second
    # order in u0 (5 u0^3 / 16 = 8.4e-9 relative at SERIES_U_MAX, on a term of under
    # dt / (2 M C) of the predicted flux: spike times within 1e-13 s of exact's,
    # tests/test_integrators.py)
    u0 = s0 * (g_c * g_c) - 1.0
    g_s = g_c * (1.0 + u0 * (-0.5 + u0 * 0.375))
    s_mid = m02 + k2 * (pp + 0.5 * pol * (dt * (vv + 0.5 * (ii - vv * g_s) * a_c)))
    u, m1, g1 = _sqrt_series(s_mid, m_c, g_c)
    x = a_c * (g1 - g_c)                              # e = e_c exp(-x)
    e1 = e_c * (1.0 - x * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0)))))
    vinf = ii * m1
    av = vv - vinf
    v_end = vinf + av * e1
    flux = vinf * dt + av * (m1 * c_f) * (1.0 - e1)  # int V dt over the step
    s_lo = min(s0, s_mid)
    s_hi = max(s0, s_mid)
    flag = (max(v_end, vv) >= v_th) | (abs(u) > SERIES_U_MAX) | (s_lo <= ron2) | (s_hi >= roff2)
    snap = (ii == 0.0) & (abs(v_end) < V_SNAP_V)
    v_out = 0.0 if snap else v_end
    src = 0.0 if flag else ii * flux
    cap = 0.0 if flag else v_out * v_out - vv * vv
    return v_out, pp + pol * flux, flag, src, cap


@nb.njit(inline="always", **_FAST)
def expm1_neg_series(y):
    """1 - exp(-y) to y^10, Horner (0 <= y <= SERIES_HG_MAX)."""
    return y * (1.0 - y * (1.0 / 2.0) * (1.0 - y * (1.0 / 3.0) * (1.0 - y * (1.0 / 4.0) * (1.0 - y * (1.0 / 5.0) * (
        1.0 - y * (1.0 / 6.0) * (1.0 - y * (1.0 / 7.0) * (1.0 - y * (1.0 / 8.0) * (1.0 - y * (1.0 / 9.0) * (
            1.0 - y * (1.0 / 10.0))))))))))


@nb.njit(inline="always", **_FAST)
def ln_series(z):
    """ln q = 2 atanh(z), z = (q - 1) / (q + 1), to z^11 (0 <= z <= tanh(SERIES_HG_MAX / 2))."""
    z2 = z * z
    return 2.0 * z * (1.0 + z2 * (1.0 / 3.0 + z2 * (1.0 / 5.0 + z2 * (1.0 / 7.0 + z2 * (
        1.0 / 9.0 + z2 * (1.0 / 11.0))))))


@nb.njit(inline="always", **_FAST)
def _series_segment_m(pp, vv, ii, h, pol, m_c, g_c, c_f, m02, k2, ron2, roff2):
    """M and 1/M at the predicted midpoint flux of a segment of ``h`` from (V, phi), as
    exact_cell places them, by series (the predictor as in :func:`_series_update`); ok =
    False where a bound or the series' range is left."""
    s0 = m02 + k2 * pp
    u0 = s0 * (g_c * g_c) - 1.0
    g_s = g_c * (1.0 + u0 * (-0.5 + u0 * 0.375))
    s = m02 + k2 * (pp + 0.5 * pol * (h * (vv + 0.5 * (ii - vv * g_s) * h / c_f)))
    u, m, g = _sqrt_series(s, m_c, g_c)
    ok = (abs(u) <= SERIES_U_MAX) & (min(s0, s) > ron2) & (max(s0, s) < roff2)
    return ok, m, g


@nb.njit(inline="always", **_FAST)
def _series_cross_lane(vv, pp, pol, ii, m_c, g_c, dt, c_f, v_th, v_reset, m02, k2, ron2, roff2, flip_on_spike):
    """:func:`series_cross` without branches (every quantity computed, ``ok`` says whether
    to use them), so that a loop over many cells vectorises."""
    ok, m, g = _series_segment_m(pp, vv, ii, dt, pol, m_c, g_c, c_f, m02, k2, ron2, roff2)
    tau = m * c_f
    vinf = ii * m
    a = vv - vinf
    # the crossing: exp(-t/tau) = (V_inf - V_th) / (V_inf - V) = 1 / q, ln q = 2 atanh(z)
    den = 2.0 * vinf - vv - v_th
    ok = ok & (dt * g <= SERIES_HG_MAX * c_f) & (vv < v_th) & (vinf > v_th) & (den > 0.0)
    den = den if ok else 1.0
    h = tau * ln_series((v_th - vv) / den)
    ok = ok & (h <= dt)      # the end-of-step test said crossing; the log must agree
    h = h if ok else 0.0
    ome = (v_th - vv) / (vinf - vv if ok else 1.0)   # 1 - exp(-h / tau) at the crossing
    flux = vinf * h + a * tau * ome
    mem = (vinf * vinf * h + 2.0 * vinf * a * tau * ome + 0.5 * a * a * tau * (ome * (2.0 - ome))) * g
    src = ii * flux
    pp = pp + pol * flux
    pol = pol * flip_on_spike                 # the alternating reset's H-bridge flips
    h_left = dt - h
    ok2, m2, g2 = _series_segment_m(pp, v_reset, ii, h_left, pol, m_c, g_c, c_f, m02, k2, ron2, roff2)
    tau2 = m2 * c_f
    vinf2 = ii * m2
    a2 = v_reset - vinf2
    o = expm1_neg_series(h_left * g2 / c_f)
    v_end = vinf2 + a2 * (1.0 - o)
    ok = ok & ok2 & (v_end < v_th)            # no second crossing in the step
    flux2 = vinf2 * h_left + a2 * tau2 * o
    mem += (vinf2 * vinf2 * h_left + 2.0 * vinf2 * a2 * tau2 * o + 0.5 * a2 * a2 * tau2 * (o * (2.0 - o))) * g2
    src += ii * flux2
    pp = pp + pol * flux2
    v_end = 0.0 if (ii == 0.0) & (abs(v_end) < V_SNAP_V) else v_end
    return ok, v_end, pp, pol, h, src, mem


@nb.njit(**_FAST)
def series_cross(vv, pp, pol, ii, m_c, g_c, cst):
    """One step of a cell that crosses V_th once, by series: exact_cell's two segments (to
    the crossing with M at the step's predicted midpoint, then from V_reset to the step's
    end with M at that segment's), the crossing time by ln q = 2 atanh(z) and the second
    segment's decay by 1 - exp(-y) to y^10.

    Returns (ok, v, phi, polarity, first, source_j, memristor_j, reset_j); ok = False (and
    the rest meaningless) where the series' ranges are left (dt / (M C) > SERIES_HG_MAX, u
    beyond SERIES_U_MAX, a bound of M, V >= V_th at the start, a second crossing in the
    step): the caller then takes the exact path.
    """
    m02, k2 = cst.m0_ohm * cst.m0_ohm, 2.0 * cst.k_ohm_per_c
    ron2, roff2 = cst.r_on_ohm * cst.r_on_ohm, cst.r_off_ohm * cst.r_off_ohm
    flip_on_spike = -1.0 if cst.alternating else 1.0
    ok, v1, p1, o1, h, src, mem = _series_cross_lane(vv, pp, pol, ii, m_c, g_c, cst.dt_s, cst.c_f, cst.v_th_v,
                                                     cst.v_reset_v, m02, k2, ron2, roff2, flip_on_spike)
    rst = 0.5 * cst.c_f * (cst.v_th_v * cst.v_th_v - cst.v_reset_v * cst.v_reset_v)
    return ok, v1, p1, o1, h, src, mem, rst


# cells per chunk of the series crossings: gathered, stepped in one vectorised loop, scattered
_XCHUNK = 64


@nb.njit(**_FAST)
def _series_lanes(buf, dt, c_f, v_th, v_reset, m02, k2, ron2, roff2, flip_on_spike):
    """:func:`_series_cross_lane` over the _XCHUNK lanes of ``buf`` (rows of _XCHUNK: v, phi,
    polarity, I, carried M, carried 1/M; then ok as 1.0 / 0.0, v, phi, polarity, first,
    source, memristor). A function of its own over rows of one array with a fixed trip
    count, so that LLVM proves the rows apart and vectorises the loop: inside
    _series_flagged, over thirteen arrays of their own, it stayed scalar (docs/design.md#speed)."""
    x = _XCHUNK
    for q in range(x):
        ok, v1, p1, o1, h, src, mem = _series_cross_lane(buf[q], buf[x + q], buf[2 * x + q], buf[3 * x + q],
                                                         buf[4 * x + q], buf[5 * x + q], dt, c_f, v_th, v_reset,
                                                         m02, k2, ron2, roff2, flip_on_spike)
        buf[6 * x + q] = 1.0 if ok else 0.0
        buf[7 * x + q], buf[8 * x + q], buf[9 * x + q] = v1, p1, o1
        buf[10 * x + q], buf[11 * x + q], buf[12 * x + q] = h, src, mem


@nb.njit(**_FAST)
def _series_flagged(st, current, cst, flagged, n_flag, base, e_src, e_mem, e_rst):
    """The flagged cells of a series pass (cells base + flagged[:n_flag], still in their state
    at the step's start): the single crossings by series (:func:`_series_lanes` over chunks
    of cells), the rest (and where that declines) by the exact path with a sync. Returns the
    three energies added to (e_src, e_mem, e_rst)."""
    dt, c_f, v_th, v_reset = cst.dt_s, cst.c_f, cst.v_th_v, cst.v_reset_v
    m02, k2 = cst.m0_ohm * cst.m0_ohm, 2.0 * cst.k_ohm_per_c
    ron2, roff2 = cst.r_on_ohm * cst.r_on_ohm, cst.r_off_ohm * cst.r_off_ohm
    flip_on_spike = -1.0 if cst.alternating else 1.0
    rst1 = 0.5 * c_f * (v_th * v_th - v_reset * v_reset)
    x = _XCHUNK
    buf = np.zeros(13 * x)   # rows of _XCHUNK: 0-5 the gathered inputs, 6-12 the results
    n_exact = 0
    for c0 in range(0, n_flag, x):
        nc = min(x, n_flag - c0)
        for q in range(nc):  # gather (the lanes past nc keep the finite values of before)
            j = base + flagged[c0 + q]
            buf[q], buf[x + q], buf[2 * x + q] = st.v[j], st.phi[j], st.polarity[j]
            buf[3 * x + q], buf[4 * x + q], buf[5 * x + q] = current[j], st.m[j], st.g[j]
        _series_lanes(buf, dt, c_f, v_th, v_reset, m02, k2, ron2, roff2, flip_on_spike)
        for q in range(nc):  # scatter, in order
            j = base + flagged[c0 + q]
            if buf[6 * x + q] != 0.0:
                st.v[j], st.phi[j], st.polarity[j] = buf[7 * x + q], buf[8 * x + q], buf[9 * x + q]
                st.count[j] = 1
                st.first[j] = buf[10 * x + q]
                e_src += buf[11 * x + q]
                e_mem += buf[12 * x + q]
                e_rst += rst1
            else:
                flagged[n_exact] = j   # n_exact <= c0 + q: an entry already read
                n_exact += 1
    return exact_batch(st, current, cst, flagged, 0, n_exact, True, e_src, e_mem, e_rst)


@nb.njit(**_FAST)
def series_block(st, current, cst, lo, hi, flip):
    """Series step of cells lo..hi-1 in place; returns (source, memristor, reset) J.

    A vectorised pass over every cell that stores unconditionally: the new state or, where
    the cell is flagged, its start state again (a select: a store kept conditional costs
    LLVM the vectorisation, half the speed). Then the flagged cells, listed
    branch-free, are stepped by :func:`_series_flagged`.
    """
    if cst.per_cell:
        if flip:
            _flip_range(st, lo, hi)
        return _series_of_cells(st, current, cst, np.empty(0, dtype=np.intp), lo, hi - lo, False)
    dt, c_f, v_th = cst.dt_s, cst.c_f, cst.v_th_v
    a_c = cst.dt_over_c
    m02, k2 = cst.m0_ohm * cst.m0_ohm, 2.0 * cst.k_ohm_per_c
    ron2, roff2 = cst.r_on_ohm * cst.r_on_ohm, cst.r_off_ohm * cst.r_off_ohm
    n = hi - lo
    vs, ps, os_, ms, gs, es = st.v[lo:hi], st.phi[lo:hi], st.polarity[lo:hi], st.m[lo:hi], st.g[lo:hi], st.e[lo:hi]
    cs, ins = st.count[lo:hi], current[lo:hi]
    if flip:  # the clock's tick
        for j in range(n):
            os_[j] = -os_[j]
    e_src = 0.0
    e_cap = 0.0
    n_flag = 0
    for j in range(n):
        vv, pp = vs[j], ps[j]
        v1, p1, flag, src, cap = _series_update(vv, pp, ins[j], ms[j], gs[j], es[j], os_[j], dt, c_f, v_th, a_c,
                                                m02, k2, ron2, roff2)
        vs[j] = vv if flag else v1   # a flagged cell keeps its start state (a select: it vectorises)
        ps[j] = pp if flag else p1
        cs[j] = np.int32(-1) if flag else np.int32(0)
        n_flag += 1 if flag else 0
        e_src += src
        e_cap += cap
    e_mem = e_src - 0.5 * c_f * e_cap    # the closed form conserves energy
    if n_flag == 0:
        return e_src, e_mem, 0.0
    flagged = np.empty(n_flag + 1, dtype=np.intp)
    q = 0
    for j in range(n):  # branch-free: write every index, advance past the flagged ones
        flagged[min(q, n_flag)] = j
        q += 1 if cs[j] < 0 else 0
    return _series_flagged(st, current, cst, flagged, n_flag, lo, e_src, e_mem, 0.0)


@nb.njit(**_FAST)
def series_cells(st, current, cst, idx, n):
    """Series step of the cells idx[:n] (no clock: see :func:`flip_all`), the same arithmetic
    per cell as :func:`series_block`. Returns (source, memristor, reset) J. ``idx`` is
    reordered: the cells that took the exact path come first (not with per-cell parameters)."""
    if cst.per_cell:
        return _series_of_cells(st, current, cst, idx, 0, n, True)
    dt, c_f, v_th = cst.dt_s, cst.c_f, cst.v_th_v
    a_c = cst.dt_over_c
    m02, k2 = cst.m0_ohm * cst.m0_ohm, 2.0 * cst.k_ohm_per_c
    ron2, roff2 = cst.r_on_ohm * cst.r_on_ohm, cst.r_off_ohm * cst.r_off_ohm
    v, phi, pol_, mm, gg, ee, cnt = st.v, st.phi, st.polarity, st.m, st.g, st.e, st.count
    e_inc = 0.0          # sources of the cells that took the vectorisable pass
    e_cap = 0.0
    e_src = 0.0          # energies of the crossings by series
    e_mem = 0.0
    e_rst = 0.0
    n_exact = 0
    for q in range(n):
        j = idx[q]
        vv, pp, ii = v[j], phi[j], current[j]
        if vv == 0.0 and ii == 0.0:  # quiet: stays as it is
            cnt[j] = 0
            continue
        v1, p1, flag, src, cap = _series_update(vv, pp, ii, mm[j], gg[j], ee[j], pol_[j], dt, c_f, v_th, a_c,
                                                m02, k2, ron2, roff2)
        if not flag:
            v[j], phi[j] = v1, p1
            cnt[j] = 0
            e_inc += src
            e_cap += cap
            continue
        ok, v1, p1, o1, fst, s1, m1, r1 = series_cross(vv, pp, pol_[j], ii, mm[j], gg[j], cst)
        if ok:
            v[j], phi[j], pol_[j] = v1, p1, o1
            cnt[j] = 1
            st.first[j] = fst
            e_src += s1
            e_mem += m1
            e_rst += r1
        else:
            idx[q] = idx[n_exact]   # keep the exact path's cells at the front
            idx[n_exact] = j
            n_exact += 1
    e_src += e_inc
    e_mem += e_inc - 0.5 * c_f * e_cap
    return exact_batch(st, current, cst, idx, 0, n_exact, True, e_src, e_mem, e_rst)


@nb.njit(parallel=True, **_FAST)
def series_step(st, current, cst, flip):
    """Series step of every cell, blocks in parallel; returns the three energies (J)."""
    n = st.v.size
    n_blocks = (n + BLOCK - 1) // BLOCK
    acc = np.zeros((n_blocks, 3))
    for b in nb.prange(n_blocks):
        lo = b * BLOCK
        e = series_block(st, current, cst, lo, min(n, lo + BLOCK), flip)
        acc[b, 0], acc[b, 1], acc[b, 2] = e[0], e[1], e[2]
    return acc[:, 0].sum(), acc[:, 1].sum(), acc[:, 2].sum()


# ---------------------------------------------------------------------------------------
# forward Euler, eq. (2)
# ---------------------------------------------------------------------------------------

@nb.njit(inline="always", **_FAST)
def _euler_update(vv, pp, ii, pol, dt, a, v_th, v_reset, m02, k2, lo2, r_off, flip_on_spike):
    """One cell's Euler step: (v, phi, polarity, spiked, I V, V^2/M, V_new^2 - V_reset^2 if spiked, M, quiet)."""
    m = min(math.sqrt(max(k2 * pp + m02, lo2)), r_off)  # eq. (11)
    g = 1.0 / m
    v_new = vv + a * (ii - vv * g)  # eq. (2): V + dt/(M C) (-V + I M)
    p_new = pp + pol * vv * dt      # dphi/dt = s V, left-point rule as eq. (2)
    s = v_new >= v_th
    snap = (ii == 0.0) & (abs(v_new) < V_SNAP_V)
    v_out = v_reset if s else (0.0 if snap else v_new)
    quiet = (vv == 0.0) & (ii == 0.0)
    return (v_out, p_new, pol * flip_on_spike if s else pol, s, ii * vv, vv * vv * g,
            (v_new * v_new - v_reset * v_reset) if s else 0.0, m, quiet)


@nb.njit(**_FAST)
def euler_block(st, current, cst, lo, hi, flip):
    """Forward-Euler step (eq. 2) of cells lo..hi-1 in place.

    Returns (source, memristor, reset) J and the smallest M of the cells it integrated (the
    caller refuses a step with dt > 2 M C, where eq. 2 is unstable).
    """
    if cst.per_cell:
        if flip:
            _flip_range(st, lo, hi)
        return _euler_of_cells(st, current, cst, np.empty(0, dtype=np.intp), lo, hi - lo)
    dt, c_f, v_th, v_reset = cst.dt_s, cst.c_f, cst.v_th_v, cst.v_reset_v
    a = cst.dt_over_c
    lo2, m02, k2 = cst.r_on_ohm * cst.r_on_ohm, cst.m0_ohm * cst.m0_ohm, 2.0 * cst.k_ohm_per_c
    sgn = -1.0 if flip else 1.0
    flip_on_spike = -1.0 if cst.alternating else 1.0
    vs, ps, os_, cs, ins = st.v[lo:hi], st.phi[lo:hi], st.polarity[lo:hi], st.count[lo:hi], current[lo:hi]
    e_src = 0.0
    e_mem = 0.0
    e_rst = 0.0
    # M of each cell (inf if quiet) into a scratch array, its minimum in a second pass over
    # the bits: positive doubles order as their int64 patterns, and an integer minimum
    # vectorises where a floating-point one (NaN rules) keeps the whole loop scalar
    ms = np.empty(hi - lo)
    for j in range(hi - lo):
        v1, p1, o1, s, src, mem, rst, m, quiet = _euler_update(vs[j], ps[j], ins[j], sgn * os_[j], dt, a, v_th,
                                                                 v_reset, m02, k2, lo2, cst.r_off_ohm, flip_on_spike)
        vs[j], ps[j], os_[j] = v1, p1, o1
        cs[j] = np.int32(1) if s else np.int32(0)
        e_src += src
        e_mem += mem
        e_rst += rst
        ms[j] = math.inf if quiet else m
    bits = ms.view(np.int64)
    b_min = bits[0] if hi > lo else np.int64(0x7FF0000000000000)
    for j in range(hi - lo):
        b_min = min(b_min, bits[j])
    m_min = np.array([b_min]).view(np.float64)[0]
    return e_src * dt, e_mem * dt, 0.5 * c_f * e_rst, m_min


@nb.njit(**_FAST)
def euler_cells(st, current, cst, idx, n):
    """Forward-Euler step of the cells idx[:n] (no clock), as :func:`euler_block` per cell."""
    if cst.per_cell:
        return _euler_of_cells(st, current, cst, idx, 0, n)
    dt, c_f, v_th, v_reset = cst.dt_s, cst.c_f, cst.v_th_v, cst.v_reset_v
    a = cst.dt_over_c
    lo2, m02, k2 = cst.r_on_ohm * cst.r_on_ohm, cst.m0_ohm * cst.m0_ohm, 2.0 * cst.k_ohm_per_c
    flip_on_spike = -1.0 if cst.alternating else 1.0
    e_src = 0.0
    e_mem = 0.0
    e_rst = 0.0
    m_min = math.inf
    for q in range(n):
        j = idx[q]
        v1, p1, o1, s, src, mem, rst, m, quiet = _euler_update(st.v[j], st.phi[j], current[j], st.polarity[j], dt, a,
                                                                 v_th, v_reset, m02, k2, lo2, cst.r_off_ohm,
                                                                 flip_on_spike)
        st.v[j], st.phi[j], st.polarity[j] = v1, p1, o1
        st.count[j] = np.int32(1) if s else np.int32(0)
        e_src += src
        e_mem += mem
        e_rst += rst
        m_min = m_min if quiet else min(m_min, m)
    return e_src * dt, e_mem * dt, 0.5 * c_f * e_rst, m_min


@nb.njit(**_OPTS)
def exact_cells(st, current, cst, idx, n):
    """Exact step of the cells idx[:n] (no clock), as :func:`exact_block` per cell."""
    if n == 0:
        return 0.0, 0.0, 0.0
    return exact_batch(st, current, cst, idx, 0, n, False, 0.0, 0.0, 0.0)


@nb.njit(**_FAST)
def sum_of(x):
    """The sum of a float array (vectorised; MLIFPopulation.step's test that a current is
    finite: NaN or inf anywhere makes it non-finite)."""
    s = 0.0
    for j in range(x.size):
        s += x[j]
    return s


@nb.njit(**_FAST)
def flip_all(st):
    """The alternating reset's clock tick: every memristor's orientation flips."""
    for j in range(st.polarity.size):
        st.polarity[j] = -st.polarity[j]


@nb.njit(parallel=True, **_FAST)
def euler_step(st, current, cst, flip):
    """Forward-Euler step of every cell; returns the three energies (J) and the smallest M."""
    n = st.v.size
    n_blocks = (n + BLOCK - 1) // BLOCK
    acc = np.zeros((n_blocks, 4))
    for b in nb.prange(n_blocks):
        lo = b * BLOCK
        e = euler_block(st, current, cst, lo, min(n, lo + BLOCK), flip)
        acc[b, 0], acc[b, 1], acc[b, 2], acc[b, 3] = e[0], e[1], e[2], e[3]
    return acc[:, 0].sum(), acc[:, 1].sum(), acc[:, 2].sum(), acc[:, 3].min()


# MLIFPopulation.step's integrators, by code (population_step's ``method``)
SERIES, INCREMENTAL, EXACT, EULER = 0, 1, 2, 3
METHOD_CODES = {"series": SERIES, "incremental": INCREMENTAL, "exact": EXACT, "euler": EULER}


@nb.njit(**_FAST)
def population_step(st, current, cst, flip, method, spiked):
    """One step of a whole population, as MLIFPopulation.step makes it, in one compiled call:
    the test that the current is finite (before any state changes), the integrator's step
    (one thread up to SERIAL_MAX_CELLS cells, blocks in parallel above), the spikes counted
    and ``spiked`` set to the cells that fired.

    Returns (finite, source J, memristor J, reset J, smallest M of an Euler step (inf
    otherwise), spikes); where ``finite`` is False nothing else was done. One call instead
    of three (sum, step, count): the Python between them was a quarter of a pose-cell
    network's step (docs/design.md#speed).
    """
    if not math.isfinite(sum_of(current)):
        return False, 0.0, 0.0, 0.0, math.inf, 0
    n = st.v.size
    m_min = math.inf
    serial = n <= SERIAL_MAX_CELLS
    if method == EULER:
        e4 = euler_block(st, current, cst, 0, n, flip) if serial else euler_step(st, current, cst, flip)
        e0, e1, e2, m_min = e4[0], e4[1], e4[2], e4[3]
    else:
        if method == SERIES:
            e = series_block(st, current, cst, 0, n, flip) if serial else series_step(st, current, cst, flip)
        elif method == INCREMENTAL:
            e = incremental_block(st, current, cst, 0, n, flip) if serial else incremental_step(st, current, cst, flip)
        else:
            e = exact_block(st, current, cst, 0, n, flip) if serial else exact_step(st, current, cst, flip)
        e0, e1, e2 = e[0], e[1], e[2]
    spikes = 0
    for j in range(n):
        c = st.count[j]
        spikes += c
        spiked[j] = c > 0
    return True, e0, e1, e2, m_min, spikes


# ---------------------------------------------------------------------------------------
# the crossbar read (hwsim.crossbar)
# ---------------------------------------------------------------------------------------

class ReadArrays(NamedTuple):
    """The arrays of one crossbar's event-driven read (``Crossbar.read_arrays()``).

    indptr, indices, gdiff : stored cells per row (CSR), G+ - G- (S);
    pair_ptr, pair_tile, pair_nnz, pair_ncols, pair_g : the (row, tile) routing pairs of
        each row: tile index, programmed cells, cells on the segment, sum of G+ + G- (S);
    tile_ncols : columns of each tile;
    c_row, c_cell, c_col, c_syn, c_g : live per-tile counters (row activations, cells
        read, column integrations, synaptic events, conductance read);
    tile_stamp : read number at which each tile last integrated its columns;
    row_reads : reads of each row since the crossbar was built (read disturb).
    """

    indptr: np.ndarray
    indices: np.ndarray
    gdiff: np.ndarray
    pair_ptr: np.ndarray
    pair_tile: np.ndarray
    pair_nnz: np.ndarray
    pair_ncols: np.ndarray
    pair_g: np.ndarray
    tile_ncols: np.ndarray
    c_row: np.ndarray
    c_cell: np.ndarray
    c_col: np.ndarray
    c_syn: np.ndarray
    c_g: np.ndarray
    tile_stamp: np.ndarray
    row_reads: np.ndarray


def crossbar_read_py(rows, xb, out, stamp):  # pragma: no cover - the compiled one runs
    """Add sum of G+ - G- over ``rows`` (one entry per spike) into ``out``; tick counters."""
    for r in rows:
        xb.row_reads[r] += 1
        for p in range(xb.indptr[r], xb.indptr[r + 1]):
            out[xb.indices[p]] += xb.gdiff[p]
        for q in range(xb.pair_ptr[r], xb.pair_ptr[r + 1]):
            t = xb.pair_tile[q]
            xb.c_row[t] += 1
            xb.c_cell[t] += xb.pair_ncols[q]
            xb.c_syn[t] += xb.pair_nnz[q]
            xb.c_g[t] += xb.pair_g[q]
            if xb.tile_stamp[t] != stamp:  # all columns of a driven tile integrate once per read
                xb.tile_stamp[t] = stamp
                xb.c_col[t] += xb.tile_ncols[t]


crossbar_read = nb.njit(cache=True, nogil=True)(crossbar_read_py)


@nb.njit(**_OPTS)
def crossbar_read_columns(rows, n_rows, xb, out, mark, touched, n_touched):
    """The column sums of :func:`crossbar_read` without its counters: add G+ - G- of the
    stored cells of rows[:n_rows] into ``out``, and list each column reached for the
    first time (``mark`` False) in ``touched`` from ``n_touched`` on. Returns the new count."""
    for q in range(n_rows):
        r = rows[q]
        for p in range(xb.indptr[r], xb.indptr[r + 1]):
            c = xb.indices[p]
            out[c] += xb.gdiff[p]
            if not mark[c]:
                mark[c] = True
                touched[n_touched] = c
                n_touched += 1
    return n_touched


@nb.njit(**_OPTS)
def crossbar_mark_tiles(rows, n_rows, xb, stamp):
    """The per-read part of the counters: every column of a tile that a row of rows[:n_rows]
    drives integrates once in this read (number ``stamp``)."""
    for q in range(n_rows):
        r = rows[q]
        for k in range(xb.pair_ptr[r], xb.pair_ptr[r + 1]):
            t = xb.pair_tile[k]
            if xb.tile_stamp[t] != stamp:
                xb.tile_stamp[t] = stamp
                xb.c_col[t] += xb.tile_ncols[t]


@nb.njit(**_OPTS)
def crossbar_count_rows(row_counts, xb):
    """The per-row part of the counters for many reads at once: row r driven row_counts[r]
    times (row activations, cells read, synaptic events, conductance read per tile).
    With :func:`crossbar_mark_tiles` per read, the counters equal :func:`crossbar_read`'s."""
    for r in range(row_counts.size):
        c = row_counts[r]
        if c == 0:
            continue
        xb.row_reads[r] += c
        for k in range(xb.pair_ptr[r], xb.pair_ptr[r + 1]):
            t = xb.pair_tile[k]
            xb.c_row[t] += c
            xb.c_cell[t] += c * xb.pair_ncols[k]
            xb.c_syn[t] += c * xb.pair_nnz[k]
            xb.c_g[t] += c * xb.pair_g[k]
