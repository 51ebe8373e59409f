"""One crossbar tile as an ngspice deck: the drive parameters, the settings, the text.

The circuit of a tile of R rows x C columns:

- row drivers: voltage sources, V_read during a pulse of t_pulse after each spike of the
  row (pulses that touch merge), 0 V otherwise; edges are ramps centred on the pulse ends,
  so the flux a device sees per pulse is exactly V_read t_pulse;
- the crossbar: two HP memristors per cell (``hp_memristor_x`` of
  ``netlists/hp_memristor.lib``: the flux-controlled device of eq. (11) from compiled
  XSPICE blocks, about 2x cheaper per Newton iteration at 2,048 devices than the B-source
  reference ``hp_memristor``, which the neurons keep), G+ from the row to the column's positive
  line and G- to its negative line, each programmed to M(0) = 1/G (the conductances of
  :class:`hwsim.crossbar.Crossbar`);
- sensing: each column line is held at virtual ground by a 0 V source (an ideal current
  conveyor), which is how a cell sees V_read and not V_read minus the membrane voltage;
  the column's neuron receives gain x (I+ - I-) from a current-controlled current source;
- one MLIF neuron per column (``netlists/mlif_neuron.lib``), its reset switch driven by a
  comparator so that ngspice closes it at the threshold crossing itself.
- optionally, the row and column wires as one resistor per device segment
  (docs/devices.md#wire-resistance), and each column's neuron with its own C, V_th, M0,
  R_ON, R_OFF (a neuron mismatch, docs/devices.md#neuron-mismatch).

What ngspice spends its time on (measured, ``benchmarks/bench_tile_spice.py``): evaluating
the crossbar's 2 R C devices at every Newton iteration (ngspice cannot skip an idle
device), and most iterations belong to the neuron resets: each costs ~200 iterations
(~65 accepted and ~27 rejected time points: the steps close in on the crossing, then
resolve the 9 ns discharge and grow back), against ~2 per plain 100 us step. Hence the
tile's own settings (:func:`tile_options`): ngspice's charge tolerance set so that a
discharging membrane is held to 10 uV per step instead of to 1e-6 of its own (vanishing)
voltage, which needed ~1 ns steps all the way down; and compiled devices.

Two physical facts decide whether the behavioural tile (:mod:`hwsim.tile_twin`) equals
this circuit:

1. The column node is not the membrane node: with the virtual-ground stage every cell
   sees exactly V_read during its row's pulse, whatever the membrane does. Without it
   the cell would see V_read - V_mem (up to V_th = 20 mV), a 20 % error at V_read = 0.1 V.
2. Read disturb: an HP linear-drift device has no threshold, so every read moves it. The
   behavioural twin therefore tracks the flux of every device (V_read t_pulse per read)
   and takes its charge from the closed form of eqs. (6) and (11): with M^2 = 2 k phi + M0^2,
   dq = dphi / M = dM / k, so a read delivers q = (M_after - M_before) / k (Delta phi / R_ON
   once the device has reached R_ON).

Decks hold only element lines, ``.options``, ``.tran``, ``.save`` and ``.end``; user text
(the title) goes into comment lines only, after :func:`check_text`.

References
----------
Pirozzo et al. 2025, eqs. (1), (6), (11); docs/errata.md#memristor-constants (k < 0, c5 and c6).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import __version__
from .crossbar import MAX_WIRE_OHM
from .errors import ParameterError, StimulusError
from .mismatch import CellParameters
from .params import MemristorParams, NeuronParams, check_field, check_number
from .spice import SpiceOptions, fmt, library_text, neuron_params_text, options_text

__all__ = ["TileDrive", "check_text", "check_conductances", "check_wire", "column_neurons", "auto_gain", "tile_options", "tile_deck"]

_MAX_TEXT = 200


def check_text(text: str, what: str = "text") -> str:
    """Validate free text (a title) before it goes into a deck's comment lines.

    Refused: line breaks and other control characters, text that starts like a
    dot-command, and the word ``shell`` (an ngspice control command) anywhere.
    """
    if not isinstance(text, str):
        raise ParameterError(f"{what}: expected text, got {type(text).__name__}")
    if len(text) > _MAX_TEXT:
        raise ParameterError(f"{what}: longer than {_MAX_TEXT} characters")
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in text):
        raise ParameterError(f"{what} {text!r}: contains a line break or control character")
    if re.search(r"(^|\s)\.[A-Za-z]", text):
        raise ParameterError(f"{what} {text!r}: looks like a SPICE dot-command")
    if re.search(r"\bshell\b", text, flags=re.IGNORECASE):
        raise ParameterError(f"{what} {text!r}: the word 'shell' is not allowed in deck text")
    return text


@dataclass(frozen=True)
class TileDrive:
    """How a tile is read and how its columns drive the neurons.

    Attributes
    ----------
    v_read_v : row voltage during a read pulse (V).
    t_pulse_s : read pulse width (s); at most ``dt_s``.
    dt_s : step grid of the spike trains and of the behavioural neuron (s).
    gain : neuron input current per ampere of column current (A/A), the current conveyor's ratio.
    """

    v_read_v: float = 0.1
    t_pulse_s: float = 1e-3
    dt_s: float = 1e-3
    gain: float = 1e-3

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            check_field(self, f.name, positive=True)
        if self.t_pulse_s > self.dt_s * (1 + 1e-12):
            raise ParameterError(f"TileDrive: t_pulse_s ({self.t_pulse_s:g}) must not exceed dt_s ({self.dt_s:g})")


def _pulse_pwl(times_s: NDArray, t_pulse_s: float, v_v: float, edge_s: float) -> str:
    """PWL of pulses [t, t + t_pulse) at ``v_v``, merged where they touch; centred ramps."""
    if times_s.size == 0:
        return "DC 0"
    starts = np.unique(times_s)
    intervals: list[list[float]] = []
    for a in starts:
        b = a + t_pulse_s
        if intervals and a <= intervals[-1][1] + edge_s:
            intervals[-1][1] = max(intervals[-1][1], b)
        else:
            intervals.append([a, b])
    half = 0.5 * edge_s
    pts = [(0.0, 0.0)]
    for a, b in intervals:
        if a - half <= 0.0:
            pts = [(0.0, v_v)] if a <= 0.0 else [(0.0, 0.0), (a + half, v_v)]
        else:
            pts += [(a - half, 0.0), (a + half, v_v)]
        pts += [(b - half, v_v), (b + half, 0.0)]
    words = [f"{fmt(t)} {fmt(v)}" for t, v in pts]
    lines = [" ".join(words[j:j + 4]) for j in range(0, len(words), 4)]
    return "PWL(" + "\n+ ".join(lines) + ")"


def check_conductances(gp_s: ArrayLike, gm_s: ArrayLike, memristor: MemristorParams
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two matrices of one shape (rows x cols), finite and inside [1/R_OFF, 1/R_ON]."""
    gp = np.asarray(gp_s, dtype=np.float64)
    gm = np.asarray(gm_s, dtype=np.float64)
    if gp.ndim != 2 or gp.shape != gm.shape:
        raise ParameterError(f"tile conductances: expected two matrices of one shape, got {gp.shape} and {gm.shape}")
    if gp.shape[0] < 1 or gp.shape[1] < 1:
        raise ParameterError(f"tile: rows and cols must be >= 1, got {gp.shape[0]} x {gp.shape[1]}")
    g_lo, g_hi = 1.0 / memristor.r_off_ohm, 1.0 / memristor.r_on_ohm
    for g in (gp, gm):
        if not np.all(np.isfinite(g)):
            raise ParameterError("tile conductances: contain NaN or infinite values")
        if g.min() < g_lo * (1 - 1e-9) or g.max() > g_hi * (1 + 1e-9):
            raise ParameterError(f"tile conductances: outside [1/R_OFF, 1/R_ON] = [{g_lo:g}, {g_hi:g}] S")
    return gp, gm


def auto_gain(gp_s: ArrayLike, gm_s: ArrayLike, v_read_v: float, target_a: float = 20e-6) -> float:
    """Conveyor gain that maps the largest possible column current (every row with a
    positive differential reading at once) onto ``target_a`` (16x the 1.25 uA rheobase)."""
    diff = np.asarray(gp_s) - np.asarray(gm_s)
    worst = v_read_v * max(float(np.max(np.maximum(diff, 0).sum(axis=0))),
                           float(np.max(np.maximum(-diff, 0).sum(axis=0))))
    return target_a / worst if worst > 0 else 1.0


def tile_options(neuron: NeuronParams | None = None, dt_s: float = 1e-3, lte_floor_v: float = 10e-6,
                 **overrides: float) -> SpiceOptions:
    """ngspice settings of a tile deck for a neuron (C) on a ``dt_s`` step grid.

    Maximum step dt / 10 (100 us at 1 ms: spike times do not depend on it, because the
    comparator makes ngspice step onto each threshold crossing; the column currents are
    read from the points to ~4e-4, see :func:`charge_at`), reltol 1e-6, and a charge
    tolerance that puts the truncation-error floor reltol x chgtol at ``lte_floor_v``
    (10 uV = V_th / 2000) of membrane per step: the membrane is held in volts, not relative
    to its own voltage, which after a reset is ~0 and forced ~1 ns steps for nothing.
    """
    n = neuron if neuron is not None else NeuronParams()
    reltol = float(overrides.pop("reltol", 1e-6))
    base = dict(max_step_s=dt_s / 10, reltol=reltol, chgtol_c=n.c_f * lte_floor_v / reltol,
                edge_s=min(10e-9, dt_s / 1000))
    base.update(overrides)
    return SpiceOptions(**base)


def check_wire(wire_ohm: float) -> float:
    """Wire resistance per cell (ohm), a finite number in 0..100 (:data:`hwsim.crossbar.MAX_WIRE_OHM`)."""
    return check_number(wire_ohm, "wire_ohm", minimum=0.0, maximum=MAX_WIRE_OHM)


def _crossbar_lines(gp: NDArray, gm: NDArray, m: MemristorParams, wire: float) -> list[str]:
    """The devices, and with ``wire`` > 0 ohm the wire segments (the layout of
    :mod:`hwsim.wire`: device column 2j holds G+ of cell j, 2j + 1 its G-; row i's driver
    before device column 0, every column line's sense node below the last row)."""
    n_rows, n_cols = gp.shape
    lines = ["* crossbar: G+ to the positive column line, G- to the negative one"]
    if wire > 0:
        lines.append(f"* wires: {fmt(wire)} ohm per device segment of a row or column line")
    for i in range(n_rows):
        for j in range(n_cols):
            for tag, g, p in (("p", gp[i, j], 2 * j), ("m", gm[i, j], 2 * j + 1)):
                m0 = min(max(1.0 / g, m.r_on_ohm), m.r_off_ohm)
                row_node, col_node = (f"a{i}_{p}", f"b{tag}{j}_{i}") if wire > 0 else (f"r{i}", f"c{tag}{j}")
                lines.append(f"X{tag}{i}_{j} {row_node} {col_node} hp_memristor_x r_on={fmt(m.r_on_ohm)} "
                             f"r_off={fmt(m.r_off_ohm)} m0={fmt(m0)} mu_v={fmt(m.mu_v_m2_per_v_s)} "
                             f"d={fmt(m.d_m)} phi0=0.0")
    if wire > 0:
        for i in range(n_rows):  # row wire: driver, then one segment per device column
            lines += [f"Rw{i}_{p} {f'a{i}_{p - 1}' if p else f'r{i}'} a{i}_{p} {fmt(wire)}" for p in range(2 * n_cols)]
        for j in range(n_cols):  # column lines: one segment per row, the last into the sense node
            for tag in ("p", "m"):
                lines += [f"Rc{tag}{j}_{i} b{tag}{j}_{i} {f'b{tag}{j}_{i + 1}' if i + 1 < n_rows else f'c{tag}{j}'} "
                          f"{fmt(wire)}" for i in range(n_rows)]
    return lines


def column_neurons(cells: CellParameters | None, n_cols: int, neuron: NeuronParams, memristor: MemristorParams
                   ) -> list[tuple[NeuronParams, MemristorParams]]:
    """Each column neuron's (NeuronParams, MemristorParams): the nominal pair, or column j's
    C, V_th, M0, R_ON and R_OFF of ``cells`` (:class:`hwsim.CellParameters` of ``n_cols``
    cells, docs/devices.md#neuron-mismatch), checked by the two classes as every
    parameter set is (finite, C and V_th - V_reset > 0, R_ON < M0 < R_OFF)."""
    if cells is None:
        return [(neuron, memristor)] * n_cols
    if not isinstance(cells, CellParameters):
        raise ParameterError(f"cells: expected hwsim.CellParameters, got {type(cells).__name__}")
    arrays = [np.asarray(a, dtype=np.float64) for a in cells]
    if any(a.shape != (n_cols,) for a in arrays):
        raise ParameterError(f"cells: expected {n_cols} cells (one per column), got shapes "
                             f"{[a.shape for a in arrays]}")
    out = []
    for j in range(n_cols):
        n_j = dataclasses.replace(neuron, c_f=float(cells.c_f[j]), v_th_v=float(cells.v_th_v[j]))
        m_j = dataclasses.replace(memristor, m0_ohm=float(cells.m0_ohm[j]), r_on_ohm=float(cells.r_on_ohm[j]),
                                  r_off_ohm=float(cells.r_off_ohm[j]))
        out.append((n_j, m_j))
    return out


def tile_deck(gp_s: ArrayLike, gm_s: ArrayLike, times_s: ArrayLike, rows: ArrayLike, *, duration_s: float,
              drive: TileDrive | None = None, neuron: NeuronParams | None = None,
              memristor: MemristorParams | None = None, options: SpiceOptions | None = None,
              title: str = "", header: dict[str, Any] | None = None, wire_ohm: float = 0.0,
              cells: CellParameters | None = None) -> str:
    """A self-contained ngspice deck of one tile driven by the spikes (``times_s``, ``rows``).

    ``wire_ohm`` (ohm per device segment, 0..100; 0: ideal wires, the deck without wire
    resistors) puts the row and column wires in as resistors (docs/devices.md#wire-resistance).
    ``cells`` (one per column; None: every neuron nominal) gives each column's neuron its
    own C, V_th, M0, R_ON, R_OFF (:func:`column_neurons`); the crossbar's devices keep
    ``memristor``.
    """
    m = memristor if memristor is not None else MemristorParams()
    gp, gm = check_conductances(gp_s, gm_s, m)
    wire = check_wire(wire_ohm)
    d = drive if drive is not None else TileDrive()
    n = neuron if neuron is not None else NeuronParams(dt_s=d.dt_s)
    o = options if options is not None else tile_options(n, d.dt_s)
    check_text(title, "title")
    check_number(duration_s, "duration_s", positive=True)
    t = np.asarray(times_s, dtype=np.float64)
    r = np.asarray(rows, dtype=np.int64)
    n_rows, n_cols = gp.shape
    neurons = column_neurons(cells, n_cols, n, m)
    if t.shape != r.shape or t.ndim != 1:
        raise StimulusError("spike times and rows must be two 1-D arrays of one length")
    if r.size and (r.min() < 0 or r.max() >= n_rows):
        raise StimulusError(f"spike rows out of range 0..{n_rows - 1}")
    if t.size and (not np.all(np.isfinite(t)) or t.min() < 0 or np.any(np.diff(t) < 0)):
        raise StimulusError("spike times must be finite, >= 0 and non-decreasing")
    step = min(o.max_step_s, d.t_pulse_s)
    if duration_s / step > 2e6:
        raise ParameterError(f"duration {duration_s:g} s at a {step:g} s time step is more than 2e6 SPICE steps; "
                             "shorten duration_s")
    i_max = d.gain * d.v_read_v * max(np.maximum(gp - gm, 0).sum(axis=0).max(),
                                       np.maximum(gm - gp, 0).sum(axis=0).max())
    if i_max >= o.v_release_v / o.r_switch_ohm:
        raise ParameterError(f"worst-case neuron input {i_max:.3g} A is above what the reset switch releases "
                             f"({o.v_release_v / o.r_switch_ohm:.3g} A); lower the gain")

    out = [f"* memslam {__version__}: crossbar tile {n_rows} x {n_cols}, differential HP memristor pairs, "
           f"MLIF neuron per column"]
    if title:
        out.append(f"* title: {title}")
    params = {"rows": n_rows, "cols": n_cols, "duration_s": float(duration_s), "n_spikes": int(t.size)}
    if wire > 0:
        params["wire_ohm_per_cell"] = wire
    if cells is not None:
        params["neuron_mismatch"] = "per column, on the Xn lines"
    params.update(header or {})
    for key, value in params.items():
        out.append(f"* {key}: {value}")
    out.append(f"* drive: {dataclasses.asdict(d)}")
    out.append(f"* neuron: {dataclasses.asdict(n)}")
    out.append(f"* memristor: {dataclasses.asdict(m)}")
    out.append(f"* spice: {dataclasses.asdict(o)}")
    out.append("* columns at virtual ground (0 V sense sources); neuron input = gain * (I+ - I-)")
    text = "\n".join(out) + "\n" + options_text(o) + library_text("hp_memristor.lib", "mlif_neuron.lib")
    lines = ["* row drivers"]
    for i in range(n_rows):
        lines.append(f"Vr{i} r{i} 0 {_pulse_pwl(t[r == i], d.t_pulse_s, d.v_read_v, o.edge_s)}")
    lines += _crossbar_lines(gp, gm, m, wire)
    lines.append("* sensing and neurons")
    for j in range(n_cols):
        lines.append(f"Vsp{j} cp{j} 0 DC 0")
        lines.append(f"Vsm{j} cm{j} 0 DC 0")
        lines.append(f"Fp{j} 0 n{j} Vsp{j} {fmt(d.gain)}")
        lines.append(f"Fm{j} n{j} 0 Vsm{j} {fmt(d.gain)}")
        lines.append(f"Xn{j} n{j} mlif_neuron {neuron_params_text(*neurons[j], o)}")
    saves = [f"v(n{j}) i(vsp{j}) i(vsm{j}) i(v.xn{j}.vrst)" for j in range(n_cols)]
    saves += [f"v(r{i}) i(vr{i})" for i in range(n_rows)]
    lines += [".save " + s for s in saves]
    # batch mode (`ngspice -b deck.cir`) runs only with an output line; -r FILE.raw keeps the .save vectors
    lines.append(".print tran v(n0)")
    lines.append(f".tran {fmt(step)} {fmt(float(duration_s))} 0 {fmt(step)} uic")
    lines.append(".end")
    return text + "\n".join(lines) + "\n"
