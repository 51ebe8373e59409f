"""The fused network step (numba): a frame's neuron steps of one PC-MLIF network in one call.

:meth:`slam.pose_cells.PoseCellNetwork.step` is the reference: one neuron step in numpy
with a Python round trip per step. This module runs the same arithmetic, in the same
order, for a whole camera frame in one compiled loop, serially (the two networks of a
frame are coupled through the heading, and a serial loop does not degrade when the two
cores are shared). Each step, as the reference:

1. the router (``slam.pose_cells.router_shift``): phase += rate, a shift of the delivery
   where the phase passes +-1/2; with ``router_frac`` > 0 the rate is first rounded to the
   RTL ``event_router``'s word (:func:`hwsim.rtl.rate_words`, saturated as
   :func:`hwsim.rtl.saturate_rate_words`), after which the float rule is the integer one
   exactly (phase and rate are multiples of 2^-frac below 1 in size: every sum is exact);
2. the crossbar read of the (shifted) spikes with hwsim's compiled read
   (:func:`hwsim.kernels.crossbar_read`), which ticks the tile counters (eqs. 16, 18, 19);
3. gain control and global inhibition (eqs. 20-21), view injection (eq. 26), rectification;
4. the MLIF step of every cell with hwsim's block kernel (:mod:`hwsim.kernels`);
5. the population vector of the new spikes plus the phase: the step's decoded pose.

The planar rate is the body velocity rotated by a heading: the network's own decoded
third axis at the step before (the (x', y', theta') network) or a heading per step given
by the caller (the (x', y', z') network takes the heading network's).

``tests/test_pose_cells.py`` runs this and the reference on the same networks and
requires the same spikes and counters; change one, change the other.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from hwsim.kernels import (clock_flip, crossbar_count_rows, crossbar_mark_tiles, crossbar_read_columns, euler_block,
                           euler_cells, exact_block, exact_cells, flip_all, incremental_block, incremental_cells,
                           series_block, series_cells)

_OPTS = dict(nogil=True, cache=True, error_model="numpy")
_TWO_PI = 2.0 * math.pi


class NetworkArrays(NamedTuple):
    """The network's live arrays (updated in place)."""

    shape: np.ndarray          # (3,) int64
    spikes: np.ndarray         # (n,) bool: the last step's spikes
    phase: np.ndarray          # (3,) the router's remainder
    decoded: np.ndarray        # (3,) the last decoded pose (cells)
    cos_tab: np.ndarray        # (3, max n) cos of the cell angles per axis
    sin_tab: np.ndarray
    frame_counts: np.ndarray   # (n,) int32
    decoded_steps: np.ndarray  # (n_steps, 3) out: each step's decoded pose (NaN if silent)
    inj_cells: np.ndarray      # (k,) int64 cells of the view injection (eq. 26)
    inj_current: np.ndarray    # (k,) currents (A)
    headings: np.ndarray       # (n_steps,) in (given) or out (own heading)
    energy: np.ndarray         # (6,) in: totals (source, memristor, reset); out: + the last step's
    kernel: np.ndarray         # (2r+1,)*3 G+ - G- per offset when every row holds the same (else empty)
    box: np.ndarray            # (n,) scratch of the dense read, zero
    router_sat: np.ndarray     # (1,) int64: steps whose rate the fixed-point router saturated


class FrameControl(NamedTuple):
    """The frame's scalars."""

    v_fwd: float
    v_left: float
    cells_per_m: float         # planar rate per m/s (cells per step)
    axis2_rate: float          # third-axis rate (cells per step)
    cells_per_shift: float     # the path-integration gain
    own_heading: bool
    heading_offset_rad: float
    gain: float
    gain_tau_s: float
    target_spikes: float
    bias_a: float
    global_inh_a_per_spike: float
    amps_per_siemens: float
    stamp0: int                # crossbar read stamp before the frame
    step0: int                 # the population's steps before the frame (for its clock)
    method: int                # 0 incremental, 1 exact, 2 euler, 3 series
    router_frac: int           # 0: float64 router; > 0: the RTL router's fractional bits


@nb.njit(inline="always", **_OPTS)
def _wrap_delta(x, o, n):
    """((x - o + n // 2) % n) - n // 2 for 0 <= x, o < n (the offset on the torus, in
    [-n // 2, n - n // 2)), without a division."""
    d = x - o
    h = n // 2
    if d < -h:
        d += n
    elif d >= n - h:
        d -= n
    return d


@nb.njit(**_OPTS)
def read_box(rows, n_rows, shape, kernel, box, current, mark, work):
    """The crossbar read of a translation-invariant crossbar (every row holds the same
    G+ - G- per offset, as an ideal or quantised one does), as a dense box around the
    spikes: each spike adds the kernel into the box, in row order, so every column sums
    the same terms in the same order as the stored-cell read (:func:`hwsim.kernels.crossbar_read`).
    Writes the sums into ``current``, lists the box's columns in ``work`` (marked); returns
    their count, or -1 (nothing written) when the spikes span more than an axis.

    The integer work takes one division per spike and none per column (wraps by compare),
    and the kernel's rows are added as slices, so that the additions (the same in number
    and order as the stored-cell read's) are most of the work."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    nyz = ny * nz
    rad = kernel.shape[0] // 2
    if n_rows == 0:
        return 0
    r0 = rows[0]
    ox, oy, oz = r0 // nyz, (r0 // nz) % ny, r0 % nz
    lo_x = hi_x = lo_y = hi_y = lo_z = hi_z = 0
    dxs = np.empty(n_rows, dtype=np.int64)   # each spike's offset from the first, per axis
    dys = np.empty(n_rows, dtype=np.int64)
    dzs = np.empty(n_rows, dtype=np.int64)
    for q in range(n_rows):
        r = rows[q]
        x = r // nyz
        rem = r - x * nyz
        y = rem // nz
        dx = _wrap_delta(x, ox, nx)
        dy = _wrap_delta(y, oy, ny)
        dz = _wrap_delta(rem - y * nz, oz, nz)
        dxs[q], dys[q], dzs[q] = dx, dy, dz
        lo_x, hi_x = min(lo_x, dx), max(hi_x, dx)
        lo_y, hi_y = min(lo_y, dy), max(hi_y, dy)
        lo_z, hi_z = min(lo_z, dz), max(hi_z, dz)
    sx, sy, sz = hi_x - lo_x + 2 * rad + 1, hi_y - lo_y + 2 * rad + 1, hi_z - lo_z + 2 * rad + 1
    if sx > nx or sy > ny or sz > nz:
        return -1
    k = 2 * rad + 1
    k_rows = kernel.reshape(k * k, k)
    for q in range(n_rows):
        bx = dxs[q] - lo_x
        by = dys[q] - lo_y
        bz = dzs[q] - lo_z
        for a in range(k):
            for b in range(k):
                base = ((bx + a) * sy + (by + b)) * sz + bz
                seg = box[base:base + k]
                k_row = k_rows[a * k + b]
                for c in range(k):
                    seg[c] += k_row[c]
    n_work = 0
    fx = (ox + lo_x - rad) % nx
    fy0 = (oy + lo_y - rad) % ny
    fz0 = (oz + lo_z - rad) % nz
    for i in range(sx):
        fy = fy0
        for j in range(sy):
            base = (i * sy + j) * sz
            f_row = (fx * ny + fy) * nz
            fz = fz0
            for c in range(sz):
                f = f_row + fz
                current[f] = box[base + c]
                box[base + c] = 0.0
                mark[f] = True
                work[n_work] = f
                n_work += 1
                fz = fz + 1 if fz + 1 < nz else 0
            fy = fy + 1 if fy + 1 < ny else 0
        fx = fx + 1 if fx + 1 < nx else 0
    return n_work


@nb.njit(**_OPTS)
def run_frame(n_steps, net, ctl, xb, st, cst):
    """``n_steps`` neuron steps in place; see the module doc.

    Only the cells that can change are stepped: those the read or a view reaches and those
    whose membrane is not yet at 0 V; every other cell has no input and 0 V, and stays
    exactly as it is (:mod:`hwsim.kernels`), as in the reference's step of every cell.
    Returns (gain, shift_events, spikes, silent_steps, smallest M of the Euler steps).
    """
    nx, ny, nz = net.shape[0], net.shape[1], net.shape[2]
    n_cells = nx * ny * nz
    n_f = np.empty(3)
    n_f[0], n_f[1], n_f[2] = nx, ny, nz
    rows = np.empty(n_cells, dtype=np.int64)       # the cells that spiked: the next step's rows
    current = np.zeros(n_cells)
    mark = np.zeros(n_cells, dtype=np.bool_)
    work = np.empty(n_cells, dtype=np.int64)       # the cells stepped this step
    live = np.empty(n_cells, dtype=np.int64)       # cells not at 0 V after the last step
    row_counts = np.zeros(n_cells, dtype=np.int64)  # deliveries per row, for the tile counters
    rate = np.empty(3)
    shift = np.zeros(3, dtype=np.int64)
    shift_events = 0
    spike_total = 0
    silent = 0
    m_min = math.inf
    gain = ctl.gain
    spikes, phase, decoded = net.spikes, net.phase, net.decoded
    n_rows = 0
    n_live = 0
    for j in range(n_cells):  # the rows of the first step and the cells not at rest
        if spikes[j]:
            rows[n_rows] = j
            n_rows += 1
        if st.v[j] != 0.0:
            live[n_live] = j
            n_live += 1
    dt_s = cst.dt_s
    for step in range(n_steps):
        # the planar rate: the body velocity rotated by the heading (eq. 23)
        if ctl.own_heading:
            yaw = ctl.heading_offset_rad + _TWO_PI * decoded[2] / n_f[2]
            net.headings[step] = yaw
        else:
            yaw = net.headings[step]
        c, s = math.cos(yaw), math.sin(yaw)
        rate[0] = (c * ctl.v_fwd - s * ctl.v_left) * ctl.cells_per_m / ctl.cells_per_shift
        rate[1] = (s * ctl.v_fwd + c * ctl.v_left) * ctl.cells_per_m / ctl.cells_per_shift
        rate[2] = ctl.axis2_rate / ctl.cells_per_shift
        if ctl.router_frac > 0:  # the RTL router's rate word (hwsim.rtl.rate_words, saturate_rate_words)
            scale = 2.0 ** ctl.router_frac
            lim = 2.0 ** (ctl.router_frac - 1) - 1.0
            saturated = False
            for ax in range(3):
                w = np.rint(rate[ax] * scale)
                if w > lim or w < -lim:
                    w = lim if w > 0 else -lim
                    saturated = True
                rate[ax] = w / scale
            if saturated:
                net.router_sat[0] += 1
        # 1. the router (slam.pose_cells.router_shift)
        any_shift = False
        for ax in range(3):
            phase[ax] += rate[ax]
            shift[ax] = 1 if phase[ax] >= 0.5 else (-1 if phase[ax] < -0.5 else 0)
            phase[ax] -= shift[ax]
            if shift[ax] != 0:
                any_shift = True
                shift_events += 1
        if any_shift:
            for q in range(n_rows):
                r = rows[q]
                ix = (r // (ny * nz) + shift[0]) % nx
                iy = ((r // nz) % ny + shift[1]) % ny
                iz = (r % nz + shift[2]) % nz
                rows[q] = (ix * ny + iy) * nz + iz
        # 2. eqs. (16), (18), (19): the crossbar read (columns now, tile counters per frame)
        n_work = -1
        if net.kernel.size:
            n_work = read_box(rows, n_rows, net.shape, net.kernel, net.box, current, mark, work)
        if n_work < 0:
            n_work = crossbar_read_columns(rows, n_rows, xb, current, mark, work, 0)
        crossbar_mark_tiles(rows, n_rows, xb, ctl.stamp0 + step + 1)
        for q in range(n_rows):
            row_counts[rows[q]] += 1
        # 3. eqs. (20)-(21) as a circuit: gain towards the set point, global inhibition per spike
        gain += dt_s / ctl.gain_tau_s * (ctl.target_spikes - n_rows) / ctl.target_spikes
        gain = min(max(gain, 0.5), 2.0)
        offset = ctl.bias_a - ctl.global_inh_a_per_spike * n_rows
        for q in range(net.inj_cells.size):  # the cells a view reaches are stepped too
            j = net.inj_cells[q]
            if not mark[j]:
                mark[j] = True
                work[n_work] = j
                n_work += 1
        full = offset > 0.0   # every cell has input: step them all
        if full:
            for j in range(n_cells):
                current[j] = current[j] * ctl.amps_per_siemens * gain + offset
        else:
            for q in range(n_work):
                j = work[q]
                current[j] = current[j] * ctl.amps_per_siemens * gain + offset
        for q in range(net.inj_cells.size):  # 4. eq. (26)
            current[net.inj_cells[q]] += net.inj_current[q]
        # 5. the column circuit only sources current
        if full:
            for j in range(n_cells):
                current[j] = max(current[j], 0.0)
        else:
            for q in range(n_work):
                j = work[q]
                current[j] = max(current[j], 0.0)
            for q in range(n_live):  # at rest but not at 0 V: stepped with no input
                j = live[q]
                if not mark[j]:
                    mark[j] = True
                    work[n_work] = j
                    n_work += 1
        # 6. the MLIF step
        if clock_flip(cst, ctl.step0 + step):
            flip_all(st)
        if full:
            if ctl.method == 0:
                e = incremental_block(st, current, cst, 0, n_cells, False)
            elif ctl.method == 3:
                e = series_block(st, current, cst, 0, n_cells, False)
            elif ctl.method == 1:
                e = exact_block(st, current, cst, 0, n_cells, False)
            else:
                e4 = euler_block(st, current, cst, 0, n_cells, False)
                e = (e4[0], e4[1], e4[2])
                m_min = min(m_min, e4[3])
        else:
            if ctl.method == 0:
                e = incremental_cells(st, current, cst, work, n_work)
            elif ctl.method == 3:
                e = series_cells(st, current, cst, work, n_work)
            elif ctl.method == 1:
                e = exact_cells(st, current, cst, work, n_work)
            else:
                e4 = euler_cells(st, current, cst, work, n_work)
                e = (e4[0], e4[1], e4[2])
                m_min = min(m_min, e4[3])
        for k in range(3):
            net.energy[k] += e[k]
            net.energy[3 + k] = e[k]
        # the spikes are the next step's rows, in cell order as the reference collects them
        n_rows = 0
        n_live = 0
        if full:
            for j in range(n_cells):
                if st.count[j] > 0:
                    rows[n_rows] = j
                    n_rows += 1
                    spike_total += st.count[j]
                if st.v[j] != 0.0:
                    live[n_live] = j
                    n_live += 1
                current[j] = 0.0
                mark[j] = False
        else:
            for q in range(n_work):
                j = work[q]
                if st.count[j] > 0:
                    rows[n_rows] = j
                    n_rows += 1
                    spike_total += st.count[j]
                elif st.count[j] < 0:
                    st.count[j] = 0
                if st.v[j] != 0.0:
                    live[n_live] = j
                    n_live += 1
                current[j] = 0.0
                mark[j] = False
            rows[:n_rows].sort()
        for q in range(n_rows):
            net.frame_counts[rows[q]] += 1
        # 7. decode: population vector of the step's spikes, plus the router's phase
        if n_rows > 0:
            for ax in range(3):
                cs = 0.0
                sn = 0.0
                for q in range(n_rows):
                    r = rows[q]
                    if ax == 0:
                        i_ax = r // (ny * nz)
                    elif ax == 1:
                        i_ax = (r // nz) % ny
                    else:
                        i_ax = r % nz
                    cs += net.cos_tab[ax, i_ax]
                    sn += net.sin_tab[ax, i_ax]
                centre = (math.atan2(sn, cs) % _TWO_PI) * n_f[ax] / _TWO_PI
                decoded[ax] = (centre + phase[ax]) % n_f[ax]
                net.decoded_steps[step, ax] = decoded[ax]
        else:
            silent += 1
            for ax in range(3):
                net.decoded_steps[step, ax] = math.nan
    crossbar_count_rows(row_counts, xb)
    if n_steps > 0:
        # as the reference leaves them: the last step's spikes and counts, 0 elsewhere
        spikes[:] = False
        for q in range(n_rows):
            spikes[rows[q]] = True
        for j in range(n_cells):
            if not spikes[j]:
                st.count[j] = 0
    return gain, shift_events, spike_total, silent, m_min
