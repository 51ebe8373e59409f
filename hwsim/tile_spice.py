"""A crossbar tile run in ngspice, read back into the behavioural twin's result type.

Column currents are read from ngspice's sampled sense currents by a cubic fit of their
charge (:func:`charge_at`); spike times are the threshold crossings before each reset;
energies are integrated from element voltages and currents.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .neuron import StepEnergy
from .errors import ParameterError
from .mismatch import CellParameters, NeuronMismatch, cell_parameters
from .params import MemristorParams, NeuronParams, check_integer
from .spice import SpiceOptions, detect_resets, run_deck
from .tile_deck import TileDrive, check_wire, tile_deck, tile_options
from .tile_twin import TileResult

__all__ = ["charge_at", "simulate_tile_spice"]


def charge_at(t_s: NDArray, i_a: NDArray, at_s: NDArray) -> NDArray[np.float64]:
    """Charge int_0^t i dt of a sampled current at the times ``at_s`` (C).

    Piecewise-cubic Hermite (PCHIP) through ngspice's points: fourth-order where the
    current is smooth, and monotone (no overshoot) across the pulse edges and the kink
    where a device reaches R_ON. The trapezoidal rule is second order: with 50 us steps
    it misread the read-disturbed column currents by ~1.8e-4 of their largest value.
    """
    from scipy.interpolate import PchipInterpolator

    keep = np.concatenate(([True], np.diff(t_s) > 0))  # ngspice may repeat a time point
    # scipy's slope mean overflows to inf where a secant is subnormal, then takes 1/inf = 0,
    # the flat slope it means: no warning for that
    with np.errstate(over="ignore"):
        q = PchipInterpolator(t_s[keep], i_a[keep], extrapolate=True).antiderivative()
    return q(at_s) - q(t_s[0])


def simulate_tile_spice(gp_s: ArrayLike, gm_s: ArrayLike, counts: ArrayLike, *, drive: TileDrive | None = None,
                        neuron: NeuronParams | None = None, memristor: MemristorParams | None = None,
                        options: SpiceOptions | None = None, stats: dict[str, float] | None = None,
                        columns_per_deck: int | None = None, wire_ohm: float = 0.0,
                        mismatch: NeuronMismatch | None = None) -> TileResult:
    """The same tile in ngspice; energies integrated from element voltages and currents.

    ``columns_per_deck`` (None: the whole tile in one deck, the deck ``hwsim netlist``
    writes) runs the tile as decks of that many columns each, all rows in every deck. It is
    the same circuit: the rows are ideal voltage sources and every column line is held at
    virtual ground, so no column's devices or neuron see another column, and a row's read
    energy is the sum of what each deck's row source delivers; only ngspice's time steps
    differ, and the results agree with the one deck within the tiles' bounds (tested).
    It is faster because each neuron reset makes ngspice take ~200 Newton iterations of
    every device in its deck (docs/design.md#tile-decks-by-columns): split by columns, a
    reset costs only its own column's devices. ``stats``, when given, receives ngspice's
    account of the run (see :func:`hwsim.spice.run_deck`), summed over the decks.
    ``wire_ohm`` (ohm per device segment, 0..100) puts the wires in as resistors
    (docs/devices.md#wire-resistance); the columns are then coupled through the rows, and a
    ``columns_per_deck`` narrower than the tile is refused. ``mismatch``: each column's
    neuron its own C, V_th, M0, R_ON, R_OFF, the cells :func:`hwsim.cell_parameters` draws
    for the tile's columns (those of the behavioural tile's population).
    """
    m = memristor if memristor is not None else MemristorParams()
    d = drive if drive is not None else TileDrive()
    n = dataclasses.replace(neuron if neuron is not None else NeuronParams(), dt_s=d.dt_s)
    o = options if options is not None else tile_options(n, d.dt_s)
    gp = np.asarray(gp_s, dtype=np.float64)
    gm = np.asarray(gm_s, dtype=np.float64)
    c = np.asarray(counts)
    n_cols = gp.shape[1]
    width = n_cols if columns_per_deck is None else check_integer(columns_per_deck, "columns_per_deck", minimum=1)
    wire = check_wire(wire_ohm)
    if wire > 0 and width < n_cols:
        raise ParameterError(f"columns_per_deck: {width} of {n_cols} columns with wire_ohm = {wire:g}: the wires "
                             "couple the columns through the rows, the tile runs as one deck")
    if mismatch is not None and not isinstance(mismatch, NeuronMismatch):
        raise ParameterError(f"mismatch: expected a NeuronMismatch or None, got {mismatch!r}")
    cells = None if mismatch is None or mismatch.ideal else cell_parameters(n_cols, n, m, mismatch)
    parts = []
    for j0 in range(0, n_cols, width):
        part_stats: dict[str, float] = {}
        part_cells = None if cells is None else CellParameters(*(a[j0:j0 + width] for a in cells))
        parts.append(_simulate_columns(gp[:, j0:j0 + width], gm[:, j0:j0 + width], c, d, n, m, o, part_stats, wire,
                                       part_cells))
        if stats is not None:
            for key, value in part_stats.items():
                stats[key] = stats.get(key, 0.0) + value
    return TileResult(column_current_a=np.concatenate([p.column_current_a for p in parts], axis=1),
                      spike_times_s=[s for p in parts for s in p.spike_times_s],
                      read_j=sum(p.read_j for p in parts),
                      neuron=StepEnergy(source_j=sum(p.neuron.source_j for p in parts),
                                        memristor_j=sum(p.neuron.memristor_j for p in parts),
                                        reset_j=sum(p.neuron.reset_j for p in parts)))


def _simulate_columns(gp: NDArray, gm: NDArray, c: NDArray, d: TileDrive, n: NeuronParams, m: MemristorParams,
                      o: SpiceOptions, stats: dict[str, float], wire: float = 0.0,
                      cells: CellParameters | None = None) -> TileResult:
    """One deck of the tile's columns ``gp.shape[1]``, all rows driven by the counts ``c``."""
    k, r = np.nonzero(c)
    order = np.argsort(k, kind="stable")
    n_steps, n_rows = c.shape
    n_cols = gp.shape[1]
    deck = tile_deck(gp, gm, k[order] * d.dt_s, r[order], duration_s=n_steps * d.dt_s, drive=d,
                     neuron=n, memristor=m, options=o, wire_ohm=wire, cells=cells)
    vec = run_deck(deck, stats=stats)
    t = vec["time"]
    if t[0] > 0:  # ngspice's first saved point is just after t = 0
        vec = {key: np.concatenate(([0.0], val)) for key, val in vec.items()}
        t = vec["time"]
    edges = np.arange(n_steps + 1) * d.dt_s
    i_col = np.zeros((n_steps, n_cols))
    spikes = []
    src = mem = rst = 0.0
    closed = 0.5 * o.v_release_v / o.r_switch_ohm
    for j in range(n_cols):
        i_diff = vec[f"vsp{j}#branch"] - vec[f"vsm{j}#branch"]
        i_col[:, j] = np.diff(charge_at(t, i_diff, edges)) / d.t_pulse_s
        v = vec[f"n{j}"]
        i_sw = vec[f"v.xn{j}.vrst#branch"]
        v_th = n.v_th_v if cells is None else float(cells.v_th_v[j])
        spikes.append(detect_resets(t, v, i_sw, v_th, closed))
        src += float(np.trapezoid(d.gain * i_diff * v, t))
        rst += float(np.trapezoid(np.abs(i_sw * (v - n.v_reset_v)), t))
    read_j = 0.0
    for i in range(n_rows):
        read_j += float(np.trapezoid(-vec[f"vr{i}#branch"] * vec[f"r{i}"], t))
    return TileResult(column_current_a=i_col, spike_times_s=spikes, read_j=read_j,
                      neuron=StepEnergy(source_j=src, memristor_j=mem, reset_j=rst))
