"""The fused network step (numba): many neuron steps of one PC-MLIF network in one call.

:meth:`slam.pose_cells.PoseCellNetwork.step` is the reference: one neuron step in numpy,
the crossbar read and the MLIF update in their own kernels, with a Python round trip
for every step. This module runs the same arithmetic for a whole camera frame in one
compiled loop, serially (the two networks of a frame are coupled through the heading,
and a serial loop does not degrade when the two cores are shared). Each step:

1. router (eqs. 22-25 as changed in slam.pose_cells): expected += displacement; the
   population vector of the last step's spikes; shift the delivery by one cell towards
   the expectation when the packet lags by more than half a cell;
2. the crossbar read of the (shifted) spikes, with the crossbar's own compiled read
   kernel, which ticks the tile counters (eqs. 16, 18, 19);
3. gain control and global inhibition (eqs. 20-21), view injection (eq. 26), rectification;
4. the forward-Euler MLIF step of every cell (eq. 2), with the population's own kernel.

The planar displacement is the body velocity rotated by a heading: either the network's
own third-axis router position (the (x', y', theta') network) or a heading per step given
by the caller (the (x', y', z') network takes the heading network's).

``tests/test_pose_cells.py`` runs this and the reference on the same networks and
requires the same spikes and counters; change one, change the other.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from hwsim._neuron_numba import _euler_block
from hwsim.crossbar import _read

_OPTS = dict(nogil=True, cache=True, error_model="numpy")
_TWO_PI = 2.0 * math.pi


@nb.njit(**_OPTS)
def run_steps(n_steps, shape, spikes, expected, v_fwd, v_left, k_cells, axis2_cells,
              heading_rad, self_heading, heading_offset_rad, n_theta, router_reset_cells,
              cos_tabs, sin_tabs, inj_cells, inj_strength, inj_scale, injecting,
              gain, dt_s, gain_tau_s, target_spikes, bias_a, global_inh_a_per_spike, amps_per_siemens,
              indptr, indices, gdiff, pair_ptr, pair_tile, pair_nnz, pair_ncols, pair_g, tile_ncols,
              c_row, c_cell, c_col, c_syn, c_g, tile_stamp, stamp0,
              v, phi, count, c_f, v_th, v_reset, m0, k, r_on, r_off,
              frame_counts, energy_out):
    """``n_steps`` neuron steps in place; see the module doc.

    ``spikes`` (bool, n cells) and ``expected`` (3) are the network's state; ``heading_rad``
    (n_steps) is written (``self_heading``) or read. ``energy_out`` receives, per step
    summed in order, (source, memristor, reset) and then the last step's three terms.
    Returns (gain, shift_events, spike_total).
    """
    nx, ny, nz = shape[0], shape[1], shape[2]
    n_cells = nx * ny * nz
    n_f = np.empty(3)
    n_f[0], n_f[1], n_f[2] = nx, ny, nz
    rows = np.empty(n_cells, dtype=np.int64)
    current = np.empty(n_cells)
    d = np.empty(3)
    centre = np.empty(3)
    shift = np.zeros(3, dtype=np.int64)
    shift_events = 0
    spike_total = 0
    n_rows = 0
    for j in range(n_cells):  # the rows of the first step; later steps collect them below
        if spikes[j]:
            rows[n_rows] = j
            n_rows += 1
    for step in range(n_steps):
        # the planar displacement: body velocity rotated by the heading (ratslam, eq. 23)
        if self_heading:
            yaw = heading_offset_rad + expected[2] * 2.0 * math.pi / n_theta
            heading_rad[step] = yaw
        else:
            yaw = heading_rad[step]
        c, s = math.cos(yaw), math.sin(yaw)
        d[0] = (c * v_fwd - s * v_left) * k_cells
        d[1] = (s * v_fwd + c * v_left) * k_cells
        d[2] = axis2_cells
        for ax in range(3):
            expected[ax] = (expected[ax] + d[ax]) % n_f[ax]  # % as in Python and numpy: sign of the divisor
        if n_rows > 0:
            # population vector of the step's spikes per axis (cells)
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
                    cs += cos_tabs[ax, i_ax]
                    sn += sin_tabs[ax, i_ax]
                centre[ax] = (math.atan2(sn, cs) % _TWO_PI) * n_f[ax] / _TWO_PI
            any_shift = False
            for ax in range(3):
                if injecting:  # a familiar view is the authority: the router follows the packet
                    expected[ax] = (centre[ax] + d[ax]) % n_f[ax]
                err = (expected[ax] - centre[ax] + n_f[ax] / 2) % n_f[ax] - n_f[ax] / 2
                if abs(err) > router_reset_cells:  # the packet jumped: follow it
                    expected[ax] = centre[ax]
                    err = 0.0
                shift[ax] = 1 if err > 0.5 else (-1 if err < -0.5 else 0)
                if shift[ax] != 0:
                    any_shift = True
            if any_shift:
                for q in range(n_rows):
                    r = rows[q]
                    ix = (r // (ny * nz) + shift[0]) % nx
                    iy = ((r // nz) % ny + shift[1]) % ny
                    iz = (r % nz + shift[2]) % nz
                    rows[q] = (ix * ny + iy) * nz + iz
                shift_events += abs(shift[0]) + abs(shift[1]) + abs(shift[2])
        # eqs. (16), (18), (19): the crossbar read
        current[:] = 0.0
        _read(rows[:n_rows], indptr, indices, gdiff, current, pair_ptr, pair_tile, pair_nnz, pair_ncols,
              pair_g, tile_ncols, c_row, c_cell, c_col, c_syn, c_g, tile_stamp, stamp0 + step + 1)
        # eqs. (20)-(21) as a circuit: gain towards the set point, global inhibition per spike
        gain += dt_s / gain_tau_s * (target_spikes - n_rows) / target_spikes
        gain = min(max(gain, 0.5), 2.0)
        offset = bias_a - global_inh_a_per_spike * n_rows
        # the column circuit only sources current: rectified (slam.pose_cells, step 5)
        if injecting:  # eq. (26)
            for j in range(n_cells):
                current[j] = current[j] * amps_per_siemens * gain + offset
            for q in range(inj_cells.size):
                current[inj_cells[q]] += inj_scale * inj_strength[q]
            for j in range(n_cells):
                current[j] = max(current[j], 0.0)
        else:
            for j in range(n_cells):
                current[j] = max(current[j] * amps_per_siemens * gain + offset, 0.0)
        e_src, e_mem, e_rst = _euler_block(v, phi, current, dt_s, c_f, v_th, v_reset, m0, k, r_on, r_off,
                                           count, 0, n_cells)  # eq. (2)
        energy_out[0] += e_src
        energy_out[1] += e_mem
        energy_out[2] += e_rst
        energy_out[3], energy_out[4], energy_out[5] = e_src, e_mem, e_rst
        n_rows = 0
        for j in range(n_cells):  # the spikes are the next step's rows
            if count[j] > 0:
                rows[n_rows] = j
                n_rows += 1
        for q in range(n_rows):
            frame_counts[rows[q]] += 1
        spike_total += n_rows
    if n_steps > 0:
        spikes[:] = False
        for q in range(n_rows):
            spikes[rows[q]] = True
    return gain, shift_events, spike_total
