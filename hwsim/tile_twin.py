"""The behavioural twin of a crossbar tile: read disturb tracked per device, MLIF columns.

The same circuit as :func:`hwsim.tile_deck.tile_deck`: every cell sees V_read during its
row's pulse (the columns are at virtual ground), and every read moves an HP device (no
threshold), so each device's flux is tracked and its charge taken from the closed form
of eqs. (6) and (11): with M^2 = 2 k phi + M0^2, dq = dphi / M = dM / k, so a read
delivers q = (M_after - M_before) / k (Delta phi / R_ON once the device is at R_ON).

With wire resistance the columns deliver the crossbar's IR-drop model and the devices move
by their exact voltages in the resistive tile (docs/devices.md#wire-resistance); with a
neuron mismatch the columns' neurons are an MLIFPopulation with that mismatch
(docs/devices.md#neuron-mismatch), the same cells as the SPICE tile's.

References
----------
Pirozzo et al. 2025, eqs. (1), (6), (11).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError, StimulusError
from .mismatch import NeuronMismatch
from .neuron import MLIFPopulation, StepEnergy
from .params import MemristorParams, NeuronParams
from .tile_deck import TileDrive, check_conductances, check_wire
from .wire import cell_columns, device_columns, device_voltages_v, neglected_bound_a, wire_load

__all__ = ["TileResult", "read_charge_c", "memristance_ohm", "simulate_tile_behavioural"]


@dataclass(frozen=True)
class TileResult:
    """Per-step mean column current during the read pulse (A, steps x cols), spike times
    per column (s), and energies (J): ``read_j`` delivered by the row drivers, ``neuron``
    the neurons' terms (source = energy delivered by the conveyors)."""

    column_current_a: NDArray[np.float64]
    spike_times_s: list[NDArray[np.float64]]
    read_j: float
    neuron: StepEnergy
    #: with wire resistance, the behavioural tile's bound on what its IR-drop model neglects,
    #: per step and column (A, like ``column_current_a``; :func:`hwsim.wire.neglected_bound_a`
    #: and the freezing of the wires' load over a sub-step); None otherwise
    wire_bound_a: NDArray[np.float64] | None = None

    @property
    def total_j(self) -> float:
        return self.read_j + self.neuron.source_j


def read_charge_c(phi_v_s: NDArray, m0_ohm: NDArray, memristor: MemristorParams) -> NDArray[np.float64]:
    """Charge that has passed a device after flux ``phi_v_s`` >= 0 from M(0) = ``m0_ohm``.

    From eq. (11), M^2 = 2 k phi + M0^2, so dq = dphi/M = dM/k (eq. 6): q = (M - M0)/k,
    until M reaches R_ON at phi_c = (R_ON^2 - M0^2)/(2k); beyond, q grows as dphi/R_ON.
    """
    k, r_on = memristor.k_ohm_per_c, memristor.r_on_ohm
    phi = np.asarray(phi_v_s, dtype=np.float64)
    m0 = np.asarray(m0_ohm, dtype=np.float64)
    phi_c = (r_on**2 - m0**2) / (2.0 * k)
    m = np.sqrt(np.maximum(2.0 * k * np.minimum(phi, phi_c) + m0**2, r_on**2))  # eq. (11)
    return (m - m0) / k + np.maximum(phi - phi_c, 0.0) / r_on  # eq. (6), then the R_ON branch


def memristance_ohm(phi_v_s: NDArray, m0_ohm: NDArray, memristor: MemristorParams) -> NDArray[np.float64]:
    """M after flux ``phi_v_s`` from M(0) = ``m0_ohm``: eq. (11), held at R_ON."""
    return np.sqrt(np.maximum(2.0 * memristor.k_ohm_per_c * phi_v_s + m0_ohm**2, memristor.r_on_ohm**2))  # eq. (11)


def _wired_step(phi: NDArray, m0: NDArray, active: NDArray, dphi_sub: NDArray, m: MemristorParams, wire: float,
                v_read_v: float) -> tuple[NDArray, NDArray, float]:
    """One step of the tile with wire resistance (docs/devices.md#wire-resistance), ``phi``
    (2, rows, cols) updated in place. Each sub-step every device takes the flux of its
    exact voltage in the resistive tile at the sub-step's start (:func:`hwsim.wire.device_voltages_v`;
    the undriven rows' devices too, which see the column lines' small voltages), its charge
    from the closed form; the columns deliver what the crossbar's model does, G / (1 + w) V
    per device of a driven row, with G the device's mean conductance over the sub-step
    (its charge over its flux) and w = r L G at the sub-step's start. Returns the column
    charges per sub-step, the bound per column on the sub-steps' mean current (A) and the
    read energy (V_read times the driven devices' charges, the drivers' currents)."""
    substeps, n_cols = dphi_sub.size, phi.shape[2]
    q_sub = np.zeros((substeps, n_cols))
    bound_q = np.zeros(n_cols)
    v_row = np.zeros(phi.shape[1])
    v_row[active] = v_read_v
    driven = (v_row > 0)[None, :, None]
    read_j = 0.0
    g = device_columns(*(1.0 / memristance_ohm(phi, m0, m)))
    for s_, dphi in enumerate(dphi_sub):
        if dphi == 0:
            continue
        dt_s = dphi / v_read_v
        w0 = wire_load(g, wire)
        u = np.stack(cell_columns(device_voltages_v(g, v_row, wire)))         # (2, rows, cols)
        q_prev = read_charge_c(phi, m0, m)
        phi += u * dt_s
        q = read_charge_c(phi, m0, m) - q_prev
        g_start = np.stack(cell_columns(g))
        moved = np.abs(u) * dt_s > 1e-12 * dphi
        g_mean = np.where(moved, q / np.where(moved, u * dt_s, 1.0), g_start)
        delivered = np.where(driven, g_mean * v_read_v * dt_s / (1.0 + np.stack(cell_columns(w0))), 0.0)
        q_sub[s_] = delivered[0].sum(axis=0) - delivered[1].sum(axis=0)
        read_j += v_read_v * float(q[:, active].sum())
        g = device_columns(*(1.0 / memristance_ohm(phi, m0, m)))   # G grows under reads: g >= the sub-step's
        w1 = wire_load(g, wire)
        freeze = (g * v_row[:, None] * np.abs(1.0 / (1.0 + w0) - 1.0 / (1.0 + w1))).sum(axis=0)
        bnd = neglected_bound_a(np.maximum(g, device_columns(*g_start)), wire, v_row) + freeze
        bound_q += (bnd[0::2] + bnd[1::2]) * dt_s
    return q_sub, bound_q, read_j


def _check_offset(input_offset_a: ArrayLike | None, shape: tuple[int, int]) -> NDArray[np.float64] | None:
    """``input_offset_a`` as finite float64 of ``shape`` (steps x cols), or None."""
    if input_offset_a is None:
        return None
    offset = np.asarray(input_offset_a, dtype=np.float64)
    if offset.shape != shape or not np.all(np.isfinite(offset)):
        raise ParameterError(f"input_offset_a: expected finite values of shape {shape}, got {offset.shape}")
    return offset


def simulate_tile_behavioural(gp_s: ArrayLike, gm_s: ArrayLike, counts: ArrayLike, *,
                              drive: TileDrive | None = None, neuron: NeuronParams | None = None,
                              memristor: MemristorParams | None = None, read_disturb: bool = True,
                              substeps: int = 10, wire_ohm: float = 0.0,
                              mismatch: NeuronMismatch | None = None,
                              input_offset_a: ArrayLike | None = None) -> TileResult:
    """The behavioural tile: ``counts`` (steps x rows) spikes on the step grid.

    Each step is integrated in ``substeps`` parts, each with the exact charge the cells
    deliver in it: read disturb makes the column current grow during a pulse, and a
    neuron fed the step's mean current would fire up to ~0.1 ms late. ``wire_ohm`` (ohm
    per device segment, 0..100): the columns deliver the IR-drop model of the crossbar
    (:mod:`hwsim.wire`), G / (1 + w) from the devices' conductances at each sub-step,
    while read disturb moves every device by its exact voltage in the resistive tile
    (read disturb on); the result then carries the model's bound (:attr:`TileResult.wire_bound_a`).
    ``mismatch``: the column neurons as an :class:`MLIFPopulation` with that mismatch
    (its ``cells``, the same as the SPICE tile's; docs/devices.md#neuron-mismatch).
    ``input_offset_a`` (steps x cols, A; None: none), for sensitivity studies: added to each
    column's current during the read pulses of the steps in which a row is driven, as the
    neurons see it (not to ``column_current_a``): e.g. the wire model's bound, to see which
    spikes it can move.
    """
    m = memristor if memristor is not None else MemristorParams()
    gp, gm = check_conductances(gp_s, gm_s, m)
    wire = check_wire(wire_ohm)
    d = drive if drive is not None else TileDrive()
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ParameterError(f"substeps must be an integer >= 1, got {substeps!r}")
    if wire > 0 and not read_disturb:
        raise ParameterError("wire_ohm: the behavioural tile with wires tracks read disturb (read_disturb=True)")
    h = d.dt_s / substeps
    n = dataclasses.replace(neuron if neuron is not None else NeuronParams(), dt_s=h)
    c = np.asarray(counts)
    if c.ndim != 2 or c.shape[1] != gp.shape[0]:
        raise StimulusError(f"spike counts: expected (steps, {gp.shape[0]}), got {c.shape}")
    if np.any(c > 1):
        raise StimulusError("a row spikes at most once per step in the behavioural tile")
    m0 = np.clip(1.0 / np.stack([gp, gm]), m.r_on_ohm, m.r_off_ohm)  # (2, rows, cols)
    phi = np.zeros_like(m0)
    # flux each sub-interval of a step adds to a device on a driven row (virtual ground)
    edges = np.minimum(np.arange(substeps + 1) * h, d.t_pulse_s)
    dphi_sub = d.v_read_v * np.diff(edges)
    pop = MLIFPopulation(gp.shape[1], n, m, method="exact", backend="numpy", mismatch=mismatch)
    n_steps, n_cols = c.shape[0], gp.shape[1]
    offset = _check_offset(input_offset_a, (n_steps, n_cols))
    i_col = np.zeros((n_steps, n_cols))
    bound = np.zeros((n_steps, n_cols)) if wire > 0 else None
    read_j = 0.0
    spikes: list[list[float]] = [[] for _ in range(n_cols)]
    log: list = []
    zero = np.zeros(n_cols)
    for k in range(n_steps):
        active = np.flatnonzero(c[k])
        q_sub = np.zeros((substeps, n_cols))
        if active.size and wire > 0:
            q_sub, bound_q, e_j = _wired_step(phi, m0, active, dphi_sub, m, wire, d.v_read_v)
            read_j += e_j
            bound[k] = bound_q / d.t_pulse_s
            i_col[k] = q_sub.sum(axis=0) / d.t_pulse_s
        elif active.size:
            ph = phi[:, active]
            m0a = m0[:, active]
            q_prev = read_charge_c(ph, m0a, m) if read_disturb else None
            for s_, dphi in enumerate(dphi_sub):
                if dphi == 0:
                    continue
                if read_disturb:
                    ph = ph + dphi
                    q_now = read_charge_c(ph, m0a, m)
                    q = q_now - q_prev  # (2, n_active, cols)
                    q_prev = q_now
                else:
                    q = dphi / m0a
                q_sub[s_] = q[0].sum(axis=0) - q[1].sum(axis=0)
                read_j += d.v_read_v * float(q.sum())  # int V I dt at constant V_read
            if read_disturb:
                phi[:, active] = ph
            i_col[k] = q_sub.sum(axis=0) / d.t_pulse_s
        if offset is not None and active.size:
            q_sub = q_sub + np.diff(edges)[:, None] * offset[k]
        for s_ in range(substeps):
            log.clear()
            # the neuron sees the conveyor's copy, as the mean current of each sub-interval
            pop.step(d.gain * q_sub[s_] / h if active.size else zero, spike_log=log)
            for j, off in log:
                spikes[j].append(k * d.dt_s + s_ * h + off)
    return TileResult(column_current_a=i_col, spike_times_s=[np.asarray(sp_) for sp_ in spikes],
                      read_j=read_j, neuron=pop.energy_total, wire_bound_a=bound)
