"""Where the memristive pose cells break: every non-ideality swept on closure-dependent flights
(not a test; ``make tolerance``).

    .venv/bin/python benchmarks/tolerance_sweeps.py [--effects sigma stuck_off ...]
        [--flights eight box_laps lawnmower] [--seeds 5] [--workers 2] [--out reports/tolerance]

Each effect of :data:`EFFECTS` (its config key, a grid over its physical range from the ideal
device to the range's end, and the typical published value, docs/devices.md) is flown with
``slam sweep`` (:func:`slam.sweep.run_sweep`) on each flight, ``--seeds`` seeds per value,
into OUT/<flight>/ (one resumable store per flight: the nominal runs are shared by every
effect). A value breaks (docs/devices.md#where-the-pose-cells-break) where the median RMSE
is over 1.5 x the nominal's, the median closure precision under 0.8 or the median recall
under half the nominal's. Writes OUT/tolerance.json (per effect and flight: the grid's
medians, the first breaking value above the nominal and what broke) and OUT/tolerance.md
(the table the report shows). ``--table-only`` rebuilds the two from the stores.

The flights: ``eight`` and ``box_laps`` (benchmarks/make_tolerance_flights.py: flights of
memslam's own that nothing was tuned on) and ``lawnmower`` (slam/flights); ``T1`` (not
closure-dependent) is there for effects that silence the networks at launch, which no
flight survives.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hwsim.support import atomic_write_text  # noqa: E402

#: a value breaks where the median RMSE exceeds this times the nominal's (issue's criterion)
BREAK_FACTOR = 1.5
FLIGHT_FILES = {"eight": "benchmarks/tolerance_flights/eight.tum",
                "box_laps": "benchmarks/tolerance_flights/box_laps.tum", "lawnmower": "lawnmower",
                # a short flight for the effects that silence the network at launch, whatever it flies
                "T1": "T1"}


class Effect(NamedTuple):
    """One non-ideality: its sweep axis, grid (nominal first) and typical published value."""

    axis: str
    values: tuple
    typical: str
    unit: str = ""


EFFECTS = {
    "sigma": Effect("crossbar.sigma", (0.0, 0.3, 1.0, 2.0, 5.0), "0.1-1 (lognormal)"),
    "stuck_off": Effect("crossbar.stuck_off_rate", (0.0, 0.05, 0.2, 0.5, 1.0), "1e-3-1e-2"),
    "stuck_on": Effect("crossbar.stuck_on_rate", (0.0, 0.01, 0.05, 0.2, 1.0), "1e-3-1e-2"),
    "levels": Effect("crossbar.levels", (0, 64, 16, 4, 2), "8-64 levels"),
    "read_flux": Effect("crossbar.read_flux_v_s", (0.0, 1e-5, 1e-4, 1e-3, 1e-2, 1.0), "1e-4 (memristive-paper)",
                        "V s"),
    "wire": Effect("crossbar.wire_ohm_per_cell", (0.0, 1.0, 3.0, 10.0, 30.0, 100.0), "1-10 ohm per cell", "ohm"),
    "v_th_offset": Effect("neuron_mismatch.v_th_sigma_v", (0.0, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2), "a few mV", "V"),
    "c_mismatch": Effect("neuron_mismatch.c_sigma", (0.0, 0.01, 0.03, 0.1, 0.3), "0.1-1 %"),
    "m0_spread": Effect("neuron_mismatch.m0_sigma", (0.0, 0.03, 0.1, 0.3, 1.0), "0.1-0.5 (lognormal)"),
    "r_on_spread": Effect("neuron_mismatch.r_on_sigma", (0.0, 0.1, 0.3, 1.0), "0.1-0.5 (lognormal)"),
    "r_off_spread": Effect("neuron_mismatch.r_off_sigma", (0.0, 0.1, 0.3, 1.0), "0.1-0.5 (lognormal)"),
}


def mechanism(row: dict, nominal: dict) -> str:
    """What broke, in words, from a broken row's medians against the nominal's: the network
    fell silent, false closures or lost closures (the criteria ``broken_by`` names,
    slam.sweep.broken_by), a packet that slipped (tracking error p95 over twice the
    nominal's) or split (more split frames)."""
    out = []
    reasons = (row.get("broken_by") or "").split(",")
    if row.get("silent", 0):
        out.append(f"{row['silent']} of {row['n']} runs fell silent")
    if "precision" in reasons:
        out.append(f"false closures (precision {row['closure_precision_median']:.2f})")
    if "recall" in reasons:
        out.append(f"closures lost (recall {row['closure_recall_median']:.2f} vs "
                   f"{nominal['closure_recall_median']:.2f})")
    e, e0 = row.get("packet_error_p95_cells_median"), nominal.get("packet_error_p95_cells_median")
    if isinstance(e, float) and isinstance(e0, float) and e > 2 * e0:
        out.append(f"packet slipped (p95 {e:.1f} vs {e0:.1f} cells)")
    s, s0 = row.get("split_frames_median"), nominal.get("split_frames_median")
    if isinstance(s, float) and isinstance(s0, float) and s > 2 * s0 + 10:
        out.append(f"packet split ({s:.0f} vs {s0:.0f} split frames)")
    return "; ".join(out) or "RMSE only"


def clean(v: Any) -> Any:
    """A JSON-ready value: NaN to None, numpy scalars to Python's."""
    if hasattr(v, "item"):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else v
    return v


def sweep_one(name: str, flight: str, seeds: int, workers: int, out: Path) -> dict:
    """One effect on one flight through slam sweep; its tolerance entry."""
    from slam.sweep import run_sweep

    eff = EFFECTS[name]
    res = run_sweep(eff.axis, list(eff.values), seeds, FLIGHT_FILES[flight], out / flight, workers=workers,
                    break_factor=BREAK_FACTOR, progress=True)
    keep = ["value", "n", "silent", "rmse_median_m", "odometry_rmse_median_m", "loop_closures_mean",
            "closure_precision_median", "closure_recall_median", "packet_error_p95_cells_median",
            "split_frames_median", "silent_steps_median", "broken", "broken_by"]
    rows = [{k: clean(r[k]) for k in keep if k in r} for r in res.table.to_dict("records")]
    nominal = next(r for r in rows if r["value"] == res.nominal_value)
    # the grids run from the ideal device outwards: the break above the nominal (slam sweep's)
    above = [b for b in res.breaks if b != res.nominal_value]
    hit = next((r for r in rows if above and r["value"] == above[-1]), None)
    return {"effect": name, "axis": eff.axis, "flight": flight, "seeds": seeds, "typical": eff.typical,
            "unit": eff.unit, "nominal_value": res.nominal_value, "rows": rows,
            "breaks_at": None if hit is None else hit["value"],
            "broken_by": None if hit is None else hit["broken_by"],
            "mechanism": None if hit is None else mechanism(hit, nominal),
            "end_of_range": eff.values[-1]}


def table(entries: list[dict]) -> str:
    """The tolerance table: a line per effect and flight."""
    out = io.StringIO()
    out.write("| effect | key | flight | seeds | nominal | typical | nominal RMSE [m] | breaks at | "
              "criterion | what broke |\n|---|---|---|---:|---:|---|---:|---|---|---|\n")
    for e in entries:
        nom = next(r for r in e["rows"] if r["value"] == e["nominal_value"])
        brk = (f"{e['breaks_at']:g}" if isinstance(e["breaks_at"], (int, float)) else str(e["breaks_at"])) \
            if e["breaks_at"] is not None else f"not up to {e['end_of_range']:g} (end of range)"
        out.write(f"| {e['effect']} | `{e['axis']}` | {e['flight']} | {e['seeds']} | {e['nominal_value']:g} | "
                  f"{e['typical']} | {nom['rmse_median_m']:.2f} | {brk} | {e['broken_by'] or ''} | "
                  f"{e['mechanism'] or ''} |\n")
    out.write("\nBreaks: median RMSE over %g x the nominal's, median closure precision under 0.8, or median recall "
              "under half the nominal's (docs/devices.md#where-the-pose-cells-break).\n" % BREAK_FACTOR)
    return out.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--effects", nargs="+", default=list(EFFECTS), choices=list(EFFECTS))
    ap.add_argument("--flights", nargs="+", default=["eight", "box_laps", "lawnmower"], choices=list(FLIGHT_FILES))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("reports/tolerance"))
    ap.add_argument("--values", metavar="V1,V2,...",
                    help="the grid of the one effect given (a coarser one than EFFECTS'; nominal first)")
    args = ap.parse_args()
    if args.values is not None:
        if len(args.effects) != 1:
            ap.error("--values needs exactly one --effects")
        from slam.sweep import parse_values

        eff = EFFECTS[args.effects[0]]
        EFFECTS[args.effects[0]] = eff._replace(values=tuple(parse_values(args.values)))
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "tolerance.json"
    done = {(e["effect"], e["flight"]): e for e in (json.loads(path.read_text()) if path.exists() else [])}
    t0 = time.perf_counter()
    for flight in args.flights:
        for name in args.effects:
            t1 = time.perf_counter()
            done[(name, flight)] = sweep_one(name, flight, args.seeds, args.workers, args.out)
            print(f"[{time.perf_counter() - t0:.0f} s] {name} on {flight}: breaks at "
                  f"{done[(name, flight)]['breaks_at']} ({time.perf_counter() - t1:.0f} s)", flush=True)
            # merged with what other sweeps wrote meanwhile (two may run side by side)
            now = {(e["effect"], e["flight"]): e for e in (json.loads(path.read_text()) if path.exists() else [])}
            done = {**now, **{k: v for k, v in done.items() if k not in now or k == (name, flight)}}
            entries = [done[k] for k in sorted(done)]
            atomic_write_text(path, json.dumps(entries, indent=1) + "\n")
            atomic_write_text(args.out / "tolerance.md", table(entries))
    sys.stdout.write(table([done[k] for k in sorted(done)]))


if __name__ == "__main__":
    main()
