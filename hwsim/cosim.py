"""A co-simulation master on fmpy: MLIF tile FMUs stepped with a fixed communication step.

Each communication step of h seconds (a whole number of neuron steps dt) the master sets
every tile's N input currents, calls ``fmi2DoStep`` (the FMU holds the currents over the
step) and reads the spikes of the step. The currents come from

- a stimulus file (:func:`read_stimulus`): CSV with a header, ``time_s`` first, then one
  column per neuron (the same currents for every tile, when the tiles have the same N)
  or one per tile and neuron, tile-major (tile 0's neurons, then tile 1's, ...); amperes.
  Rows are held (zero-order hold) from their time to the next row's; the first row must
  be at time 0;
- and/or the crossbar read of the previous step's spikes: a seeded random weight matrix
  (uniform(-1, 1), as ``hwsim netlist`` draws a tile) over all the tiles' neurons,
  programmed into differential pairs (:class:`hwsim.crossbar.Crossbar`) and read at
  V_read on the rows that spiked (a row read once per spike); the conveyor gain maps the
  largest possible column current onto 20 uA (:func:`hwsim.tile.auto_gain`). The column
  circuit only sources current, so the sum stimulus + bias + read is clipped at 0 A.

The results (per step and tile: spikes and the energies since the start, source,
memristor and reset; per tile: the alternating reset's clock ticks and H-bridge flips; per
tile and neuron: spike totals) are written atomically as JSON or CSV (:func:`write_results`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from .errors import ParameterError, StimulusError
from .fmu import VR, TileInstance, load_fmu
from .io import atomic_write_text
from .params import MemristorParams, NeuronParams
from .spikes import read_input_text

__all__ = ["read_stimulus", "run_cosim", "CosimResult", "write_results", "write_spike_events",
           "COSIM_FORMAT", "CROSSBAR_TARGET_A"]

COSIM_FORMAT = "memslam-cosim"
COSIM_VERSION = 2  # 2: three energy terms (no restore), clock ticks and H-bridge flips per tile
CROSSBAR_TARGET_A = 20e-6  # the largest possible column current maps onto 16x the rheobase
_ENERGY_KEYS = ("source_j", "memristor_j", "reset_j")


def read_stimulus(path: str | os.PathLike, tile_sizes: Sequence[int]) -> tuple[NDArray[np.float64], list[NDArray]]:
    """Read a stimulus CSV for tiles of ``tile_sizes`` neurons.

    Returns the row times (s) and, per tile, the currents (rows x N, A). Errors name the
    file and line.
    """
    p = Path(path)
    text = read_input_text(p, "stimulus file")
    rows = [(no, rec) for no, rec in enumerate(csv.reader(text.splitlines()), start=1)
            if rec and any(c.strip() for c in rec)]
    if not rows or rows[0][1][0].strip().lower() != "time_s":
        raise StimulusError(f"{p}:1: expected a header row starting with time_s")
    n_cols = len(rows[0][1]) - 1
    sizes = [int(s) for s in tile_sizes]
    total = sum(sizes)
    if n_cols == total:
        shared = False
    elif len(set(sizes)) == 1 and n_cols == sizes[0]:
        shared = True
    else:
        expect = f"{total} (per tile and neuron, tile-major)"
        if len(set(sizes)) == 1 and len(sizes) > 1:
            expect = f"{sizes[0]} (one per neuron, the same for every tile) or {expect}"
        raise StimulusError(f"{p}:1: {n_cols} current columns, expected {expect}")
    times: list[float] = []
    values: list[list[float]] = []
    for no, rec in rows[1:]:
        if len(rec) != n_cols + 1:
            raise StimulusError(f"{p}:{no}: expected {n_cols + 1} fields, got {len(rec)}")
        try:
            vals = [float(x) for x in rec]
        except ValueError:
            raise StimulusError(f"{p}:{no}: not a number in {','.join(rec)[:60]!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise StimulusError(f"{p}:{no}: values must be finite")
        if vals[0] < 0 or (times and vals[0] < times[-1]):
            raise StimulusError(f"{p}:{no}: times must be >= 0 and non-decreasing, got {rec[0]!r}")
        times.append(vals[0])
        values.append(vals[1:])
    if not times:
        raise StimulusError(f"{p}: no data rows")
    if times[0] != 0.0:
        raise StimulusError(f"{p}:{rows[1][0]}: the first row must be at time_s = 0 (got {times[0]:g})")
    a = np.asarray(values, dtype=np.float64).reshape(len(times), n_cols)
    if shared:
        per_tile = [a for _ in sizes]
    else:
        edges = np.cumsum([0] + sizes)
        per_tile = [a[:, edges[k]:edges[k + 1]] for k in range(len(sizes))]
    return np.asarray(times), per_tile


@dataclass
class CosimResult:
    """What :func:`run_cosim` collected.

    time_s : end of each communication step (steps,).
    spikes : spikes per step and tile (steps, tiles).
    energy_j : energies since the start at the end of each step (steps, tiles, 3): source,
        memristor, reset.
    spike_counts : per tile, each neuron's spikes over the run.
    clock_ticks, toggles : per tile, the alternating reset's clock ticks and H-bridge flips
        over the run (the FMUs' counters; 0 with the paper's reset).
    events : (step, tile, neuron, count, first-spike offset in the step s), every cell that spiked.
    """

    fmus: list[str]
    tile_sizes: list[int]
    step_s: float
    neuron_steps_per_step: int
    method: str
    reset: str
    time_s: NDArray[np.float64]
    spikes: NDArray[np.int64]
    energy_j: NDArray[np.float64]
    spike_counts: list[NDArray[np.int64]]
    events: list[tuple[int, int, int, int, float]]
    wall_s: float
    clock_ticks: list[int] = dataclasses.field(default_factory=list)
    toggles: list[int] = dataclasses.field(default_factory=list)
    stimulus: str | None = None
    crossbar: dict[str, Any] | None = None
    bias_a: float = 0.0

    @property
    def steps(self) -> int:
        return int(self.time_s.size)

    @property
    def neuron_updates_per_s(self) -> float:
        n = self.steps * self.neuron_steps_per_step * sum(self.tile_sizes)
        return n / self.wall_s if self.wall_s > 0 else math.inf

    def to_dict(self) -> dict[str, Any]:
        last = self.energy_j[-1] if self.steps else np.zeros((len(self.tile_sizes), len(_ENERGY_KEYS)))
        ticks = self.clock_ticks or [0] * len(self.tile_sizes)
        toggles = self.toggles or [0] * len(self.tile_sizes)
        tiles = [{"fmu": f, "neurons": n, "spikes": int(c.sum()),
                  "energy_j": dict(zip(_ENERGY_KEYS, map(float, last[k]))), "clock_ticks": int(ticks[k]),
                  "toggles": int(toggles[k]), "spike_counts": c.tolist()}
                 for k, (f, n, c) in enumerate(zip(self.fmus, self.tile_sizes, self.spike_counts))]
        return {
            "format": COSIM_FORMAT, "version": COSIM_VERSION,
            "communication_step_s": self.step_s, "neuron_steps_per_communication_step": self.neuron_steps_per_step,
            "duration_s": self.steps * self.step_s, "steps": self.steps, "method": self.method, "reset": self.reset,
            "stimulus": self.stimulus, "bias_a": self.bias_a, "crossbar": self.crossbar, "tiles": tiles,
            "spikes_total": int(self.spikes.sum()),
            "energy_total_j": dict(zip(_ENERGY_KEYS, map(float, last.sum(axis=0)))),
            "toggles_total": int(sum(toggles)),
            "wall_time_s": self.wall_s, "neuron_updates_per_s": self.neuron_updates_per_s,
            "per_step": {"time_s": self.time_s.tolist(), "spikes": self.spikes.tolist()},
        }


def _whole(x: float, unit: float, what: str, unit_name: str) -> int:
    if not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0):
        raise ParameterError(f"{what} must be a positive number, got {x!r}")
    k = int(round(x / unit))
    if k < 1 or abs(k * unit - x) > 1e-9 * x:
        raise ParameterError(f"{what} = {x:g} s is not a whole number of {unit_name} = {unit:g} s")
    return k


def run_cosim(fmus: Sequence[str | os.PathLike], *, duration_s: float, tiles: int | None = None,
              step_s: float | None = None, stimulus: str | os.PathLike | None = None, crossbar: bool = False,
              seed: int = 0, bias_a: float = 0.0, v_read_v: float = 0.1, method: str | None = None,
              neuron: NeuronParams | None = None, memristor: MemristorParams | None = None) -> CosimResult:
    """Step the tiles (one per FMU, or ``tiles`` instances of a single FMU) for ``duration_s``.

    ``step_s`` is the communication step (dt by default); ``method`` the integrator (the
    FMU's default when None); ``neuron`` and ``memristor`` the parameters set into every
    tile (the paper's by default). At least one of ``stimulus``, ``crossbar`` or a
    non-zero ``bias_a`` (A, added to every neuron) drives the tiles.
    """
    neuron = neuron if neuron is not None else NeuronParams()
    memristor = memristor if memristor is not None else MemristorParams()
    paths = _tile_paths(fmus, tiles)
    _check_drive(bias_a, v_read_v, seed)
    h = neuron.dt_s if step_s is None else step_s
    k_per = _whole(h, neuron.dt_s, "--step-s", "dt")
    h = k_per * neuron.dt_s
    n_steps = _whole(duration_s, h, "--duration-s", "communication steps")
    loaded = {}
    for p in paths:
        if p not in loaded:
            loaded[p] = load_fmu(p)
    sizes = [loaded[p].n_neurons for p in paths]
    stim_t, stim = (None, None) if stimulus is None else read_stimulus(stimulus, sizes)
    xb, gain, xb_info = _random_crossbar(sizes, seed, v_read_v, memristor) if crossbar else (None, 1.0, None)
    drive = _Drive(bias_a, np.cumsum([0] + sizes), stim_t, stim, xb, gain, v_read_v)
    insts: list[TileInstance] = []
    try:
        for k, p in enumerate(paths):
            insts.append(loaded[p].instantiate(f"tile{k}", neuron, memristor, method))
        used_method = insts[0].method
        spikes, energy, counts, events, wall = _step_tiles(insts, drive, n_steps, h, sizes)
        tile_counters = [inst.counters() for inst in insts]
    finally:
        for inst in insts:
            inst.close()
    if xb is not None:
        tot = xb.counters().totals()
        xb_info.update({key: tot[key] for key in ("row_activations", "cell_reads", "synaptic_events",
                                                  "read_conductance_s")})
        # the rows are driven for the whole communication step: V_read^2 h sum(G+ + G-)
        xb_info["read_energy_j"] = v_read_v * v_read_v * h * tot["read_conductance_s"]
    return CosimResult(fmus=[str(p) for p in paths], tile_sizes=sizes, step_s=h, neuron_steps_per_step=k_per,
                       method=used_method, reset=neuron.reset, time_s=(np.arange(n_steps) + 1) * h, spikes=spikes,
                       energy_j=energy, spike_counts=counts, events=events, wall_s=wall,
                       clock_ticks=[c["clock_ticks"] for c in tile_counters],
                       toggles=[c["toggles"] for c in tile_counters],
                       stimulus=None if stimulus is None else str(stimulus), crossbar=xb_info, bias_a=float(bias_a))


def _tile_paths(fmus: Sequence[str | os.PathLike], tiles: int | None) -> list[Path]:
    """The FMU of each tile: the ones given, or ``tiles`` instances of the single one."""
    paths = [Path(f) for f in fmus]
    if not paths:
        raise ParameterError("give at least one --fmu")
    if tiles is not None:
        if isinstance(tiles, bool) or not isinstance(tiles, int) or not 1 <= tiles <= 1024:
            raise ParameterError(f"--tiles must be an integer in 1..1024, got {tiles!r}")
        if len(paths) != 1:
            raise ParameterError("--tiles instantiates one FMU several times: give a single --fmu")
        paths = paths * tiles
    return paths


def _check_drive(bias_a: float, v_read_v: float, seed: int) -> None:
    if not (isinstance(bias_a, (int, float)) and math.isfinite(bias_a)):
        raise ParameterError(f"--bias-a must be a finite number, got {bias_a!r}")
    if not (isinstance(v_read_v, (int, float)) and math.isfinite(v_read_v) and v_read_v > 0):
        raise ParameterError(f"--v-read-v must be a positive number, got {v_read_v!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParameterError(f"--seed must be an integer >= 0, got {seed!r}")


def _random_crossbar(sizes: Sequence[int], seed: int, v_read_v: float, memristor: MemristorParams):
    """The seeded uniform(-1, 1) crossbar over all the tiles' neurons, the conveyor gain that
    maps its largest possible column current onto CROSSBAR_TARGET_A, and its description."""
    from .crossbar import Crossbar, CrossbarConfig

    total = sum(sizes)
    w = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(total, total))
    tile = sizes[0] if len(set(sizes)) == 1 else 64
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=tile, tile_cols=tile), memristor)
    diff = xb.effective_weights().toarray() * xb.gain_s_per_weight  # G+ - G- (S)
    worst = v_read_v * max(float(np.max(np.maximum(diff, 0).sum(axis=0))),
                           float(np.max(np.maximum(-diff, 0).sum(axis=0))))
    gain = CROSSBAR_TARGET_A / worst if worst > 0 else 1.0
    xb.read_conductance(np.zeros(0, dtype=np.int64))  # compile (or load) the read before the clock runs
    xb.reset_counters()
    info = {"seed": seed, "weights": "uniform(-1, 1)", "v_read_v": float(v_read_v), "gain": gain,
            "target_a": CROSSBAR_TARGET_A, "tiles": xb.n_tiles}
    return xb, gain, info


@dataclass
class _Drive:
    """The currents of a communication step: the bias, the stimulus row held since its time,
    the crossbar read of the last step's spikes (gain x V_read x sum(G+ - G-)), clipped at 0 A."""

    bias_a: float
    edges: NDArray[np.int64]          # tile q's neurons are edges[q]:edges[q + 1]
    stim_t: NDArray[np.float64] | None
    stim: list[NDArray] | None
    xb: Any
    gain: float
    v_read_v: float
    row: int = 0

    def fill(self, current: NDArray[np.float64], t: float, h: float, last_counts: NDArray[np.int64]) -> None:
        current[:] = self.bias_a
        if self.stim is not None:
            while self.row + 1 < self.stim_t.size and self.stim_t[self.row + 1] <= t + 1e-9 * h:
                self.row += 1
            for q in range(len(self.stim)):
                current[self.edges[q]:self.edges[q + 1]] += self.stim[q][self.row]
        if self.xb is not None:
            rows = np.repeat(np.arange(current.size), last_counts)
            current += self.gain * self.v_read_v * self.xb.read_conductance(rows)
            np.maximum(current, 0.0, out=current)


def _step_tiles(insts: Sequence[TileInstance], drive: _Drive, n_steps: int, h: float, sizes: Sequence[int]):
    """The timed loop: ``n_steps`` communication steps of every tile. Returns the spikes per
    step and tile, the energies since the start, each neuron's spike count, the events and
    the wall time (s)."""
    edges = drive.edges
    spikes = np.zeros((n_steps, len(insts)), dtype=np.int64)
    energy = np.zeros((n_steps, len(insts), len(_ENERGY_KEYS)))
    counts = [np.zeros(n, dtype=np.int64) for n in sizes]
    events: list[tuple[int, int, int, int, float]] = []
    all_counts = np.zeros(int(edges[-1]), dtype=np.int64)
    current = np.zeros(int(edges[-1]))
    t0 = time.perf_counter()
    for k in range(n_steps):
        drive.fill(current, k * h, h, all_counts)
        for q, inst in enumerate(insts):
            c = inst.step(current[edges[q]:edges[q + 1]], h)
            all_counts[edges[q]:edges[q + 1]] = c
            energy[k, q] = inst.get_real(range(VR.E_SOURCE, VR.E_RESET + 1))
            s = int(c.sum())
            spikes[k, q] = s
            if s:
                counts[q] += c
                off = inst.get_array(VR.SPIKE_OFFSET)
                for j in np.flatnonzero(c):
                    events.append((k, q, int(j), int(c[j]), float(off[j])))
    return spikes, energy, counts, events, time.perf_counter() - t0


def write_results(result: CosimResult, path: str | os.PathLike) -> Path:
    """Write ``result`` atomically: ``.json`` (everything) or ``.csv`` (one row per step and tile)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".json":
        return atomic_write_text(p, json.dumps(result.to_dict(), indent=1) + "\n")
    if suffix == ".csv":
        lines = ["time_s,tile,spikes," + ",".join(_ENERGY_KEYS)]
        for k in range(result.steps):
            for q in range(len(result.tile_sizes)):
                e = ",".join(repr(float(x)) for x in result.energy_j[k, q])
                lines.append(f"{float(result.time_s[k])!r},{q},{int(result.spikes[k, q])},{e}")
        return atomic_write_text(p, "\n".join(lines) + "\n")
    raise ParameterError(f"{p}: the results file must end in .json or .csv")


def write_spike_events(result: CosimResult, path: str | os.PathLike) -> Path:
    """Every spiking cell of every step as CSV ``time_s,tile,neuron,count`` (time of its first spike)."""
    p = Path(path)
    if p.suffix.lower() != ".csv":
        raise ParameterError(f"{p}: the spike file must end in .csv")
    lines = ["time_s,tile,neuron,count"]
    for k, q, j, c, off in result.events:
        lines.append(f"{float(k * result.step_s + off)!r},{q},{j},{c}")
    return atomic_write_text(p, "\n".join(lines) + "\n")
