"""The ``hwsim`` command: thin adapters over the hwsim library.

    hwsim validate [--quick]        SPICE vs behavioural neuron, one row per case
    hwsim figures [--out DIR]       the paper's device figures (Fig. 2a, 2b, 4)
    hwsim report --counters FILE    energy and power of a run, per hardware profile
    hwsim profiles                  the hardware profiles and their sources
    hwsim netlist --rows R --cols C -o FILE.cir   an ngspice deck of one crossbar tile
    hwsim rtl synth [--out FILE.json]    Yosys cell counts of the RTL in rtl_models/

    hwsim fmu build [--neurons N] -o tile.fmu     the MLIF tile as an FMI 2.0 co-simulation FMU
    hwsim cosim --fmu tile.fmu --duration-s S -o results.json   step tile FMUs (fmpy master)

Errors a user can cause print one line (``hwsim: error: ...``) and exit with status 2;
a failed validation exits with status 1. Each command checks all its inputs and outputs
first (:mod:`hwsim.preflight`); an existing output is replaced only with ``--force``, a
folder only if memslam wrote it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .cliargs import Parser, add_budget_options, integer, number, run_command
from .errors import MemslamError

#: the default --max-hours of the commands whose work grows with a flag (netlist's
#: --network and --duration-s, cosim's --duration-s): a request estimated longer is refused
MAX_HOURS_DEFAULT = 2.0


def cmd_validate(args: argparse.Namespace) -> int:
    from . import spice
    from .preflight import check_validate
    from .validate import TOLERANCES, run_case

    neuron, memristor, cases, traces = check_validate(args)
    spice.find_libngspice()  # fail before printing a header
    print(f"{'case':24s} {'spikes SPICE/beh':>16s} {'max dt_spike':>13s} {'V rms/V_th':>11s} "
          f"{'max |dM|/M':>11s}  result")
    failed = 0
    spikes = 0
    for case, trace in zip(cases, traces):
        r = run_case(case, spice.simulate_neuron, neuron, memristor, model=trace)
        ok = r.passed()
        failed += not ok
        spikes += r.n_spikes_ref + r.n_spikes_model
        dt = "n/a" if r.max_spike_dt_s != r.max_spike_dt_s else f"{r.max_spike_dt_s * 1e3:.4f} ms"
        print(f"{r.name:24s} {f'{r.n_spikes_ref}/{r.n_spikes_model}':>16s} {dt:>13s} "
              f"{r.v_rms_frac_vth * 100:10.4f}% {r.m_max_rel:11.2e}  {'ok' if ok else 'FAIL'}",
              flush=True)
    if spikes == 0:  # the behavioural check above makes this SPICE's doing, but a pass it is not
        raise MemslamError("no case has a single spike in SPICE or in the model: nothing was compared")
    print(f"{len(cases) - failed} passed, {failed} failed "
          f"(bounds: spike {TOLERANCES['spike_time_s'] * 1e3:g} ms, V rms {TOLERANCES['v_rms_frac_vth']:.0%} "
          f"of V_th, M {TOLERANCES['m_rel']:.1%})")
    return 1 if failed else 0


def cmd_figures(args: argparse.Namespace) -> int:
    from .figures import make_figures
    from .preflight import check_figures

    neuron, memristor = check_figures(args)
    for path in make_figures(args.out, neuron, memristor, overwrite=args.force):
        print(path)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from .preflight import check_report
    from .report import format_reports, plot_reports

    counters, reports = check_report(args)
    text = format_reports(reports, args.format, counters_name=str(args.counters), counters=counters)
    if args.plot is not None:  # before printing: a failed plot leaves no partial output
        plot_reports(reports, args.plot)
    sys.stdout.write(text)
    return 0


def cmd_profiles(args: argparse.Namespace) -> int:
    from .report import format_profiles

    sys.stdout.write(format_profiles())
    return 0


def cmd_netlist(args: argparse.Namespace) -> int:
    from .netlist import write_network_decks, write_tile_deck
    from .preflight import check_netlist

    req = check_netlist(args)
    if req.network:
        index = write_network_decks(
            args.output, grid=args.network, sigma_cells=args.sigma_cells, radius_cells=args.radius_cells,
            rows=req.rows, cols=req.cols, seed=args.seed, duration_s=args.duration_s, profile=args.profile,
            title=args.title, rate_hz=args.rate_hz, spikes=args.spikes, overwrite=args.force)
        print(index)
        return 0
    print(write_tile_deck(args.output, rows=req.rows, cols=req.cols, weights=args.weights,
                          spikes=args.spikes, seed=args.seed, duration_s=args.duration_s,
                          profile=args.profile, title=args.title, rate_hz=args.rate_hz, gain=args.gain))
    return 0


def cmd_rtl_synth(args: argparse.Namespace) -> int:
    from .preflight import check_rtl_synth
    from .rtl_tools import MODULES, synthesise_all

    check_rtl_synth(args)
    modules = args.module or list(MODULES)
    results = synthesise_all(args.out, modules)
    print(f"{'module':14s} {'cells':>6s} {'flip-flops':>10s} {'transistors':>11s}  parameters  (no latch)")
    for name, r in results.items():
        prm = " ".join(f"{k}={v}" for k, v in r.params.items())
        tr = "n/a" if r.transistors_cmos is None else str(r.transistors_cmos)
        print(f"{name:14s} {r.cells:6d} {r.flip_flops:10d} {tr:>11s}  {prm}")
    print(f"generic cells of {next(iter(results.values())).yosys}; transistors: Yosys' stat -tech cmos estimate")
    if args.out is not None:
        print(f"wrote {args.out}")
    return 0


def cmd_fmu_build(args: argparse.Namespace) -> int:
    from .fmu import build_fmu
    from .preflight import check_fmu_build

    neuron, memristor = check_fmu_build(args)
    r = build_fmu(args.output, n_neurons=args.neurons, method=args.method, neuron=neuron, memristor=memristor)
    print(f"wrote {r.path} ({r.n_neurons} neurons, {r.method} integrator by default, built in {r.build_s:.1f} s)")
    return 0


def cmd_cosim(args: argparse.Namespace) -> int:
    from .cosim import run_cosim, write_results, write_spike_events
    from .preflight import check_cosim, check_finite_result

    neuron, memristor = check_cosim(args)  # refuses bad inputs and outputs before the run
    r = run_cosim(args.fmu, duration_s=args.duration_s, tiles=args.tiles, step_s=args.step_s, stimulus=args.stimulus,
                  crossbar=args.crossbar, seed=args.seed, bias_a=args.bias_a, v_read_v=args.v_read_v,
                  method=args.method, neuron=neuron, memristor=memristor)
    d = r.to_dict()
    check_finite_result(d, "cosim results")  # JSON has no NaN or Infinity: a non-finite energy is an error
    sizes = sorted(set(r.tile_sizes))
    print(f"cosim: {len(r.tile_sizes)} tile(s) x {'/'.join(map(str, sizes))} neurons, {r.steps} steps of "
          f"{r.step_s * 1e3:g} ms ({d['duration_s']:g} s), {r.method} integrator, {r.reset} reset")
    per_tile = ", ".join(str(t["spikes"]) for t in d["tiles"][:8]) + (", ..." if len(d["tiles"]) > 8 else "")
    e = d["energy_total_j"]
    print(f"  spikes {d['spikes_total']} (per tile: {per_tile}); energy: source {e['source_j']:.4g} J, "
          f"memristor {e['memristor_j']:.4g} J, reset {e['reset_j']:.4g} J")
    if r.reset == "alternating":
        print(f"  H-bridge flips {d['toggles_total']} ({d['tiles'][0]['clock_ticks']} clock ticks)")
    if r.crossbar is not None:
        print(f"  crossbar: {r.crossbar['synaptic_events']} synaptic events, "
              f"read energy {r.crossbar['read_energy_j']:.4g} J")
    print(f"  {r.neuron_updates_per_s:.3g} neuron-updates/s through the FMUs ({r.wall_s:.2f} s)")
    print(f"wrote {write_results(r, args.output)}")
    if args.spikes is not None:
        print(f"wrote {write_spike_events(r, args.spikes)}")
    return 0


def _force(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--force", action="store_true", help=f"replace an existing {what}")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="hwsim", description="memslam device and circuit layer")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("validate", help="SPICE vs behavioural MLIF neuron equivalence cases")
    p.add_argument("--quick", action="store_true", help="the step, one pulse train and 5 random stimuli")
    p.add_argument("--params", type=Path, help="TOML with [neuron] and [memristor] tables")
    p.add_argument("--max-hours", type=number(positive=True), metavar="H",
                   help="refuse parameters whose SPICE runs are estimated to take longer (default: no limit)")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("figures", help="regenerate the paper's Fig. 2a, 2b and 4 (SPICE over behavioural)")
    p.add_argument("--out", type=Path, default=Path("reports/figures"), help="output folder")
    p.add_argument("--params", type=Path, help="TOML with [neuron] and [memristor] tables")
    _force(p, "figures folder (one memslam wrote)")
    p.set_defaults(func=cmd_figures)

    p = sub.add_parser("report", help="energy and power breakdown of a run's counters, per hardware profile")
    p.add_argument("--counters", type=Path, required=True, help="counters JSON written by a run")
    p.add_argument("--profile", action="append", metavar="NAME",
                   help="profile name or .toml path; repeat for side by side (default: all shipped)")
    p.add_argument("--format", choices=("table", "csv", "json", "markdown"), default="table")
    p.add_argument("--plot", type=Path, metavar="FILE.png", help="also draw the breakdown as a PNG")
    _force(p, "plot file")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("profiles", help="list the hardware profiles and their sources")
    p.set_defaults(func=cmd_profiles)

    p = sub.add_parser("netlist", help="write a self-contained ngspice deck of a crossbar tile (or of every tile)")
    p.add_argument("--rows", type=integer(minimum=1), help="tile rows R (with --network: tile size, default 64)")
    p.add_argument("--cols", type=integer(minimum=1), help="tile columns C (with --network: tile size, default 64)")
    p.add_argument("--weights", type=Path, help="signed R x C weights, .npy or .csv (default: seeded uniform(-1, 1))")
    p.add_argument("--spikes", type=Path, help="CSV of time_s,row (default: a seeded random train)")
    p.add_argument("--rate-hz", type=number(nonneg=True), default=100.0, help="rate of the random train per row")
    p.add_argument("--seed", type=integer(minimum=0), default=0)
    p.add_argument("--duration-s", type=number(positive=True),
                   help="circuit time (default: 100 read steps of the profile)")
    p.add_argument("--profile", default="memristive-paper", help="memristive profile: read pulse and neuron C")
    p.add_argument("--gain", type=number(positive=True),
                   help="neuron current per column current (default: worst column -> 20 uA)")
    p.add_argument("--title", default="", help="a line of text for the deck's header")
    p.add_argument("--network", metavar="NXxNYxNZ", help="one deck per occupied tile of a pose-cell network")
    p.add_argument("--sigma-cells", type=number(positive=True), default=1.0,
                   help="with --network: kernel sigma (eq. 14)")
    p.add_argument("--radius-cells", type=integer(minimum=0), default=1, help="with --network: kernel radius")
    p.add_argument("-o", "--output", type=Path, required=True, help="deck file (with --network: a folder)")
    _force(p, "deck (or network folder that memslam wrote)")
    add_budget_options(p, max_hours=MAX_HOURS_DEFAULT)
    p.set_defaults(func=cmd_netlist)

    p = sub.add_parser("rtl", help="the Verilog of the digital periphery (rtl_models/)")
    rsub = p.add_subparsers(dest="rtl_command", metavar="RTL_COMMAND", required=True)
    q = rsub.add_parser("synth", help="synthesise each module with Yosys to generic cells; fail on a latch")
    q.add_argument("--out", type=Path, help="write the cell counts per module as JSON (e.g. reports/rtl_cells.json)")
    q.add_argument("--module", action="append", choices=("aer_encoder", "event_router", "event_counter"),
                   help="only this module (repeatable; default: all)")
    _force(q, "cell counts file")
    q.set_defaults(func=cmd_rtl_synth)

    from .fmu import FMU_METHODS as METHODS

    p = sub.add_parser("fmu", help="the MLIF tile as an FMI 2.0 co-simulation FMU")
    fsub = p.add_subparsers(dest="fmu_command", metavar="SUBCOMMAND", required=True)
    b = fsub.add_parser("build", help="build the tile FMU with CMake and the system C compiler")
    from .fmu import MAX_NEURONS

    b.add_argument("--neurons", type=integer(1, MAX_NEURONS), default=64, help="neurons N of the tile (default 64)")
    b.add_argument("--method", choices=METHODS, default="incremental", help="the integrator's start value")
    b.add_argument("--params", type=Path, help="TOML with [neuron] and [memristor] tables: the start values")
    b.add_argument("-o", "--output", type=Path, required=True, help="the FMU (.fmu)")
    _force(b, "FMU")
    b.set_defaults(func=cmd_fmu_build)

    p = sub.add_parser("cosim", help="step tile FMUs with a fixed communication step (fmpy master)")
    p.add_argument("--fmu", type=Path, action="append", required=True, help="a tile FMU; repeat for more tiles")
    p.add_argument("--tiles", type=integer(1, 1024), help="instances of the one --fmu (default 1)")
    p.add_argument("--duration-s", type=number(positive=True), required=True, help="simulated time (s)")
    p.add_argument("--step-s", type=number(positive=True), help="communication step (s), a multiple of dt (default dt)")
    p.add_argument("--stimulus", type=Path, help="CSV: time_s, then one column per neuron or per tile and neuron (A)")
    p.add_argument("--crossbar", action="store_true", help="add the read of a seeded random crossbar of the last step's spikes")
    p.add_argument("--seed", type=integer(minimum=0), default=0, help="seed of the crossbar's weights")
    p.add_argument("--v-read-v", type=number(positive=True, maximum=100.0), default=0.1,
                   help="crossbar read voltage (V)")
    p.add_argument("--bias-a", type=number(), default=0.0, help="current added to every neuron (A)")
    p.add_argument("--method", choices=METHODS, help="integrator (default: the FMU's)")
    p.add_argument("--params", type=Path, help="TOML with [neuron] and [memristor] tables")
    p.add_argument("--spikes", type=Path, metavar="FILE.csv", help="also write every spike as time_s,tile,neuron,count")
    p.add_argument("-o", "--output", type=Path, required=True, help="results, .json or .csv")
    _force(p, "results or spike file")
    add_budget_options(p, max_hours=MAX_HOURS_DEFAULT)
    p.set_defaults(func=cmd_cosim)
    return parser



def main(argv: list[str] | None = None) -> int:
    return run_command(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
