"""The input-checking layer of each ``hwsim`` command, run before any work.

``check_<command>(args)`` reads every input file as what it should be (UTF-8, schema,
finite numbers, physical ranges), checks the output paths (:mod:`hwsim.guard`), estimates
the memory, disk and time of the request and refuses it with the estimate when it is
beyond the machine or a ``--max-*`` limit; it returns what it loaded, so that the work
reads nothing twice. Errors are one line and name the input; the command line words them
as its flags.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import MemslamError, ParameterError
from .guard import (check_disk, check_input_file, check_memory, check_not_input, check_output_file,
                    check_output_folder, check_time, resolved, shown_value)
from .params import MemristorParams, NeuronParams, load_device_params

__all__ = ["device_params", "check_spice_twin", "check_validate", "check_figures", "check_report", "check_netlist",
           "check_rtl_synth", "check_fmu_build", "check_fmu_file", "check_stimulus_file", "check_cosim",
           "check_finite_result", "MAX_NEURON_CURRENT_A",
           "NetlistRequest", "SPICE_S_PER_SIMULATED_S", "SPICE_S_PER_SPIKE", "MAX_SPICE_STEPS"]

# the time estimate of a SPICE run (benchmarks/bench_spice.py on a 2-core machine): ngspice
# spends about 1.1 s per simulated second of one neuron, and each reset about 200 Newton
# iterations (3.6 ms: 25 s for 6,900 spikes of a 1 nF neuron)
SPICE_S_PER_SIMULATED_S = 1.1
SPICE_S_PER_SPIKE = 3.6e-3
#: the most SPICE time steps a deck may ask for (hwsim.tile_deck refuses more)
MAX_SPICE_STEPS = 2e6
# bytes per line of a tile deck (a device line is ~110 characters) and per kernel weight
# while the wrap-around matrix is built (row, column, value and two temporaries)
_DECK_BYTES_PER_DEVICE = 120
_BYTES_PER_WEIGHT = 64
# a network's decks per kernel weight with 64 x 64 tiles (12x12x12: 173 MB, 12x12x24: 385 MB:
# each occupied tile's deck holds all its devices), and the rate decks are written at (about
# 14 MB/s of deck text on a 2-core machine, both measured with hwsim netlist)
_NETWORK_DECK_BYTES_PER_WEIGHT = 4100
DECK_BYTES_PER_S = 1.4e7


def device_params(path: str | Path | None) -> tuple[NeuronParams, MemristorParams]:
    """Neuron and memristor from ``--params FILE.toml`` (the paper's without it)."""
    if not path:
        return NeuronParams(), MemristorParams()
    return load_device_params(path)


#: resets with a SPICE twin: the paper's (netlists/mlif_neuron.lib) and the alternating
#: reset's H-bridge (netlists/mlif_neuron_alt.lib)
SPICE_RESETS = ("paper", "alternating")


def check_spice_twin(neuron: NeuronParams, source: str | None) -> None:
    """Refuse a reset that has no SPICE subcircuit: SPICE and the behavioural model would
    be two different circuits."""
    if neuron.reset not in SPICE_RESETS:
        where = f"{source} [neuron]: " if source else ""
        raise ParameterError(f"{where}reset = {neuron.reset!r}: no SPICE neuron has this reset "
                             f"(SPICE has {', '.join(map(repr, SPICE_RESETS))})")


def _behavioural(cases, neuron: NeuronParams, memristor: MemristorParams, source: str | None) -> list:
    """The behavioural "exact" traces of the cases; a non-finite trace is an error."""
    from .neuron import simulate_neuron

    where = f"{source}: " if source else ""
    traces = []
    with np.errstate(all="ignore"):
        for case in cases:
            n = neuron if case.reset is None else dataclasses.replace(neuron, reset=case.reset)
            tr = simulate_neuron(case.current_a, dt_s=case.dt_s, neuron=n, memristor=memristor, method="exact")
            if not (np.all(np.isfinite(tr.v_v)) and np.all(np.isfinite(tr.m_ohm))
                    and np.all(np.isfinite(tr.spike_times_s))):
                raise ParameterError(f"{where}these parameters give a non-finite membrane voltage or memristance "
                                     f"in case {case.name} (an overflow: check the magnitudes)")
            traces.append(tr)
    return traces


def check_validate(args: argparse.Namespace):
    """``hwsim validate``: (neuron, memristor, cases, behavioural traces)."""
    from .validate import equivalence_cases

    neuron, memristor = device_params(args.params)
    check_spice_twin(neuron, args.params and str(args.params))
    cases = list(equivalence_cases(quick=args.quick))
    traces = _behavioural(cases, neuron, memristor, args.params and str(args.params))
    spikes = sum(t.n_spikes for t in traces)
    if spikes == 0:
        rheobase = neuron.v_th_v / memristor.m0_ohm
        peak = max(float(np.max(c.current_a)) for c in cases)
        raise ParameterError(
            f"{args.params or 'the default parameters'}: no case spikes in the behavioural model (rheobase "
            f"V_th / M0 = {rheobase:.3g} A, the largest stimulus {peak:.3g} A), so SPICE and the model would be "
            "compared on no spike at all: nothing would be validated")
    seconds = sum(c.current_a.size * c.dt_s for c in cases) * SPICE_S_PER_SIMULATED_S + spikes * SPICE_S_PER_SPIKE
    check_time(seconds, f"hwsim validate ({len(cases)} cases, {spikes} spikes)", args.max_hours)
    return neuron, memristor, cases, traces


def check_figures(args: argparse.Namespace) -> tuple[NeuronParams, MemristorParams]:
    """``hwsim figures``: the device parameters; the output folder."""
    from .figures import FIG4_FREQUENCIES_HZ, sine_iv
    from .validate import Case, pulse_train, step_current

    neuron, memristor = device_params(args.params)
    source = args.params and str(args.params)
    check_spice_twin(neuron, source)
    check_not_input(args.out, [("--params", args.params)], what="figures folder", folder=True)
    check_output_folder(args.out, force=args.force)
    _behavioural([Case("fig2a", step_current()), Case("fig2b", pulse_train())], neuron, memristor, source)
    with np.errstate(all="ignore"):
        for f in FIG4_FREQUENCIES_HZ:
            _, _, i, m = sine_iv(f, memristor=memristor)
            if not (np.all(np.isfinite(i)) and np.all(np.isfinite(m))):
                raise ParameterError(f"{source or 'parameters'}: the memristor's current under Fig. 4's sine "
                                     "is not finite (an overflow: check the magnitudes)")
    return neuron, memristor


def check_report(args: argparse.Namespace):
    """``hwsim report``: (counters, reports); every energy finite, the plot path writable."""
    from .energy import load_counters
    from .report import build_reports

    counters = load_counters(args.counters)
    reports = build_reports(counters, args.profile, str(args.counters))  # every profile loaded, every energy finite
    if args.plot is not None:
        inputs = [("--counters", args.counters)] + [("--profile", name) for name in args.profile or []]
        check_not_input(args.plot, inputs, what="PNG plot")
        check_output_file(args.plot, force=args.force, suffixes=(".png",), what="PNG plot")
    return counters, reports


@dataclass(frozen=True)
class NetlistRequest:
    """What ``hwsim netlist`` will write: the checked flags."""

    network: tuple[int, int, int] | None
    rows: int
    cols: int


def check_netlist(args: argparse.Namespace) -> NetlistRequest:
    """``hwsim netlist``: flags, input files, output path, and the deck's size and SPICE steps."""
    from .netlist import drive_from_profile, parse_grid
    from .tile_deck import check_text

    check_text(args.title, "--title")
    drive, _, opts = drive_from_profile(args.profile, 1.0)
    duration = 100 * drive.dt_s if args.duration_s is None else args.duration_s
    step = min(opts.max_step_s, drive.t_pulse_s)
    if duration / step > MAX_SPICE_STEPS:
        raise ParameterError(f"--duration-s {duration:g}: at the profile's {step:g} s time step that is "
                             f"{duration / step:.3g} SPICE steps, more than 2e6 SPICE steps; shorten it")
    if not 0 <= args.rate_hz * drive.dt_s <= 1:
        raise ParameterError(f"--rate-hz {args.rate_hz:g}: a row spikes at most once per read step of "
                             f"{drive.dt_s:g} s, so the rate must be in 0..{1 / drive.dt_s:g} Hz")
    n_steps = int(round(duration / drive.dt_s))
    if n_steps < 1:
        raise ParameterError(f"--duration-s {duration:g}: shorter than one read step of {drive.dt_s:g} s: the deck "
                             "would simulate nothing")
    check_not_input(args.output, [("--weights", args.weights), ("--spikes", args.spikes), ("--profile", args.profile)],
                    what="network folder" if args.network else "deck", folder=bool(args.network))
    for flag, path in (("--weights", args.weights), ("--spikes", args.spikes)):
        if path is not None:
            check_text(str(path), f"{flag} path")
            check_input_file(path, "weights file" if flag == "--weights" else "spike file")
    if args.network:
        if args.weights is not None:
            raise MemslamError("--network builds the weights from the kernel: drop --weights")
        if args.gain is not None:
            raise MemslamError("--network maps the network's worst column to 20 uA: drop --gain")
        if len(args.network) > 64:   # no grid has numbers of more digits than int() reads
            raise MemslamError(f"--network {shown_value(args.network)}: expected NXxNYxNZ with positive integers, "
                               "e.g. 6x6x8")
        grid = parse_grid(args.network)
        rows = args.rows if args.rows is not None else 64
        cols = args.cols if args.cols is not None else 64
        if any(2 * args.radius_cells + 1 > g for g in grid):
            raise ParameterError(f"--radius-cells {args.radius_cells}: the kernel spans {2 * args.radius_cells + 1} "
                                 f"cells, more than the grid {args.network} has on an axis")
        n = math.prod(grid)
        if args.spikes is not None:
            _check_spike_file(args.spikes, n, duration)
        nnz = n * (2 * args.radius_cells + 1) ** 3
        what = f"hwsim netlist --network {args.network}"
        check_memory(nnz * _BYTES_PER_WEIGHT + n_steps * n * 9, what, args.max_memory_gb)
        deck_bytes = nnz * _NETWORK_DECK_BYTES_PER_WEIGHT * (rows * cols / 4096)
        out_dir = check_output_folder(args.output, force=args.force, what="network folder")
        check_disk(deck_bytes, out_dir.parent if str(out_dir.parent) else ".", what)
        check_time(deck_bytes / DECK_BYTES_PER_S, f"{what} ({nnz:.3g} weights)", args.max_hours)
        return NetlistRequest(grid, rows, cols)
    if args.rows is None or args.cols is None:
        raise MemslamError("--rows and --cols are required (or --network GRID)")
    cells = args.rows * args.cols
    what = f"a {args.rows} x {args.cols} tile deck"
    if args.weights is not None:
        from .netlist import load_weights

        check_memory(3 * Path(args.weights).stat().st_size, f"the weights {args.weights}", args.max_memory_gb)
        w = load_weights(args.weights)
        if w.shape != (args.rows, args.cols):
            raise ParameterError(f"{args.weights}: weights of shape {w.shape} do not match --rows {args.rows}, "
                                 f"--cols {args.cols} (rows={args.rows}, cols={args.cols})")
    if args.spikes is not None:
        _check_spike_file(args.spikes, args.rows, duration)
    check_memory(cells * (8 * 8 + 3 * _DECK_BYTES_PER_DEVICE) + n_steps * args.rows * 9, what, args.max_memory_gb)
    out = check_output_file(args.output, force=args.force, what="deck")
    check_disk(2 * cells * _DECK_BYTES_PER_DEVICE, out.parent if str(out.parent) else ".", what)
    check_time(2 * cells * _DECK_BYTES_PER_DEVICE / DECK_BYTES_PER_S, what, args.max_hours)
    return NetlistRequest(None, args.rows, args.cols)


def _check_spike_file(path: Path, rows: int, duration_s: float) -> None:
    """A spike file of ``time_s,row`` for ``rows`` rows, every spike inside the deck's time."""
    from .guard import read_text
    from .netlist import check_spikes_in_time
    from .spikes import read_spike_csv

    read_text(path, "spike file")   # UTF-8, a regular file, not too large
    t, _ = read_spike_csv(path, rows)
    check_spikes_in_time(t, duration_s, path)


def check_rtl_synth(args: argparse.Namespace) -> None:
    """``hwsim rtl synth``: the output file."""
    if args.out is not None:
        from .rtl_tools import rtl_dir

        check_not_input(args.out, [("(the Verilog sources)", rtl_dir())], what="cell counts file")
        check_output_file(args.out, force=args.force, suffixes=(".json",), what="cell counts file")


def check_fmu_build(args: argparse.Namespace) -> tuple[NeuronParams, MemristorParams]:
    """``hwsim fmu build``: the device parameters and the output file."""
    neuron, memristor = device_params(args.params)
    check_not_input(args.output, [("--params", args.params)], what="FMU")
    check_output_file(args.output, force=args.force, suffixes=(".fmu",), what="FMU")
    return neuron, memristor


def check_fmu_file(path: str | Path) -> Path:
    """A file that can be an FMU: an existing regular file that is a zip archive."""
    p = check_input_file(path, "FMU")
    if not zipfile.is_zipfile(p):
        raise MemslamError(f"{p}: not an FMU (not a zip archive)")
    return p


#: the largest current (A) a stimulus or --bias-a may drive a neuron with: a cell of the
#: paper fires at 1.25 uA, and the SPICE reset switch releases only below 100 uA
MAX_NEURON_CURRENT_A = 1.0


def check_stimulus_file(path: str | Path) -> float:
    """A stimulus CSV as ``hwsim cosim`` reads it (header, numbers, times), currents within
    +-:data:`MAX_NEURON_CURRENT_A`; its column count is matched to the FMUs when they load.
    Returns its largest current (A)."""
    from .cosim import read_stimulus
    from .guard import csv_records, read_text

    text = read_text(path, "stimulus file")
    csv_records(text, path)   # a field over the csv module's limit is named by its line
    first = next((ln for ln in text.splitlines() if ln.strip()), "")
    n_cols = len(first.split(",")) - 1
    if first.split(",")[0].strip().lower() == "time_s" and n_cols < 1:
        raise MemslamError(f"{path}:1: no current columns after time_s")
    _, per_tile = read_stimulus(path, [max(n_cols, 1)])
    big = np.flatnonzero(np.abs(per_tile[0]).max(axis=1) > MAX_NEURON_CURRENT_A)
    if big.size:
        raise MemslamError(f"{path}: data row {big[0] + 1} drives a neuron with more than "
                           f"{MAX_NEURON_CURRENT_A:g} A: currents are in amperes (1.5e-6 for 1.5 uA)")
    return float(per_tile[0].max()) if per_tile[0].size else 0.0


def check_cosim(args: argparse.Namespace) -> tuple[NeuronParams, MemristorParams]:
    """``hwsim cosim``: FMUs, stimulus, parameters, outputs, and the size of the request."""
    for f in args.fmu:
        check_fmu_file(f)
    if args.tiles is not None and len(args.fmu) != 1:
        raise MemslamError("--tiles instantiates one FMU several times: give a single --fmu")
    peak_a = check_stimulus_file(args.stimulus) if args.stimulus is not None else 0.0
    if abs(args.bias_a) > MAX_NEURON_CURRENT_A:
        raise MemslamError(f"--bias-a {args.bias_a:g}: more than {MAX_NEURON_CURRENT_A:g} A per neuron "
                           "(currents are in amperes: 1.5e-6 for 1.5 uA)")
    if args.stimulus is None and not args.crossbar and args.bias_a == 0.0:
        raise MemslamError("nothing drives the tiles: give --stimulus FILE.csv, --crossbar or --bias-a")
    if not args.crossbar and not peak_a + args.bias_a > 0:
        # a neuron integrates towards a positive threshold from rest: without a positive
        # current none can fire, and a run of 0 spikes would be priced as a result
        parts = [f"--stimulus {args.stimulus} (largest current {peak_a:g} A)"] if args.stimulus is not None else []
        if args.bias_a or not parts:
            parts.append(f"--bias-a {args.bias_a:g}")
        raise MemslamError(f"{' with '.join(parts)}: no neuron is ever driven by a positive current, so none can spike: "
                           "nothing would be counted")
    neuron, memristor = device_params(args.params)
    inputs = [("--fmu", f) for f in args.fmu] + [("--stimulus", args.stimulus), ("--params", args.params)]
    check_not_input(args.output, inputs, what="results file")
    out = check_output_file(args.output, force=args.force, suffixes=(".json", ".csv"), what="results file")
    if args.spikes is not None:
        check_not_input(args.spikes, inputs, what="spike file")
        spikes = check_output_file(args.spikes, force=args.force, suffixes=(".csv",), what="spike file")
        if resolved(spikes) == resolved(out):
            raise MemslamError(f"{args.spikes}: the spike file and the results file (-o) are the same file")
    h = neuron.dt_s if args.step_s is None else args.step_s
    steps = args.duration_s / h
    if round(steps) < 1:
        raise ParameterError(f"--duration-s {args.duration_s:g}: shorter than one communication step of {h:g} s "
                             "(--step-s, or the neuron's dt_s): nothing would be simulated")
    tiles = args.tiles or len(args.fmu)
    # per step and tile: spikes and 4 energies (8 bytes each) and the JSON text of the step;
    # the FMUs' neuron count is not known before they are loaded: 4096 cells at most per tile
    what = f"hwsim cosim ({steps:.3g} steps x {tiles} tile(s))"
    check_time(steps * tiles * 15e-6, what, args.max_hours)   # ~15 us of ctypes calls per FMU step
    check_memory(steps * tiles * 80 + (tiles * 4096) ** 2 * 24 * bool(args.crossbar), what, args.max_memory_gb)
    check_disk(steps * (24 + 8 * tiles) * (2 if out.suffix.lower() == ".json" else tiles),
               out.parent if str(out.parent) else ".", what)
    return neuron, memristor


def check_finite_result(doc: Any, what: str) -> None:
    """A result document (JSON-ready) whose numbers are all finite; else an error naming the key."""
    from .io import dumps_json

    dumps_json(doc, what)
