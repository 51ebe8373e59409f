"""docs/measurements.md, generated from the benchmark results in benchmarks/results/*.json.

    .venv/bin/python benchmarks/make_measurements.py [--results DIR] [--out FILE] [--check]

Every number on the page is read from a JSON file that a benchmark script wrote; each table
names the script, the command that writes the file and the host the file records (CPU
model, cores, load average, where the script stores them). A file that is missing gives a
line saying so, not an error. The page holds no date and no path of this machine, so the
same JSON files give the same bytes. ``--check`` writes nothing and exits 1 if the page on
disk differs from what the JSON files give (``tests/test_docs.py`` runs it); otherwise the
page is written atomically. Standard library and hwsim only.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hwsim.support import atomic_write_text  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
PAGE = ROOT / "docs" / "measurements.md"
PY = ".venv/bin/python"


class MeasurementsError(RuntimeError):
    """A results file that cannot be read as its script writes it; the message names it."""


# ---------------------------------------------------------------------------------------
# Formatting
# ---------------------------------------------------------------------------------------

def num(x: Any, digits: int = 3) -> str:
    """``x`` with ``digits`` significant digits: 0.0123, 12.3, 1,230, 1.23e8 (no '+')."""
    if x is None:
        return ""
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return f"{x:,}"
    if not isinstance(x, float):
        return str(x)
    if not math.isfinite(x):
        return str(x)
    if x == 0:
        return "0"
    e = math.floor(math.log10(abs(x)))
    if -3 <= e < 5:
        mant = round(x, digits - 1 - e)
        e2 = math.floor(math.log10(abs(mant))) if mant else e
        decimals = max(0, digits - 1 - e2)
        return f"{mant:,.{decimals}f}"
    m = x / 10 ** e
    if round(abs(m), digits - 1) >= 10:
        m, e = m / 10, e + 1
    return f"{m:.{digits - 1}f}e{e}"


def table(header: list[str], rows: list[list[Any]]) -> list[str]:
    """A markdown table; numbers through :func:`num` with 3 significant digits."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for row in rows:
        out.append("| " + " | ".join(v if isinstance(v, str) else num(v) for v in row) + " |")
    return out


def short(x: float) -> str:
    """A parameter as it was set (1 ms, 1.5 uA): the shortest repr, no padding zeros."""
    return f"{x:g}"


def per_us(updates_per_s: float | None) -> str:
    return "" if updates_per_s is None else num(updates_per_s, 2)


def host(d: dict) -> str:
    """What the file records of the machine: CPU model, cores, architecture, load average."""
    parts = []
    if d.get("cpu"):
        parts.append(str(d["cpu"]))
    cores = d.get("cpu_count", d.get("cpus"))
    if cores is not None:
        parts.append(f"{cores} cores")
    if d.get("machine"):
        parts.append(str(d["machine"]))
    if "load_average_start" in d and "load_average_end" in d:
        parts.append(f"load average {num(d['load_average_start'], 2)} at the start, "
                     f"{num(d['load_average_end'], 2)} at the end")
    elif "load_average_end" in d:
        parts.append(f"load average {num(d['load_average_end'], 2)} at the end")
    elif "load_average_1min" in d:
        parts.append(f"load average {num(d['load_average_1min'], 2)}")
    elif isinstance(d.get("load_average"), list) and d["load_average"]:
        parts.append(f"load average {num(d['load_average'][0], 2)}")
    if not parts:
        return "not recorded in the file"
    if not d.get("cpu"):
        parts.insert(0, "CPU model not recorded")
    return ", ".join(parts)


# ---------------------------------------------------------------------------------------
# One section per results file
# ---------------------------------------------------------------------------------------

def sec_neuron(d: dict) -> list[str]:
    shape = "x".join(str(s) for s in d["shape"])
    out = [f"Best of {d['repeats']} repeats of {d['steps']:,} steps of {d['cells']:,} cells ({shape}), "
           f"dt {short(d['dt_s'] * 1e3)} ms, {short(d['drive_a'] * 1e6)} uA each; numba {d.get('numba', '?')}; "
           f"the peer: {d.get('brian2', 'Brian2')}. Neuron-updates per second.", ""]
    rows, floor, ref = [], [], []
    for r in d["results"]:
        if r["backend"] == "numpy":
            ref.append([r["method"], per_us(r["best_updates_per_s"])])
        elif r["method"] == "floor":
            floor.append([r["threads"], per_us(r["best_updates_per_s"]), per_us(r.get("median_updates_per_s")),
                          num(d["target_updates_per_s"] / r["best_updates_per_s"], 2)])
        else:
            rows.append([r["method"], r["threads"], per_us(r["best_updates_per_s"]),
                         per_us(r.get("median_updates_per_s")), per_us(r.get("compiled_loop_best_updates_per_s")),
                         r.get("brian2_peer", ""), per_us(r.get("brian2_best_updates_per_s")),
                         f"{num(r['ratio_memslam_to_brian2'], 3)} ({num(r['ratio_compiled_loop_to_brian2'], 3)})"
                         if "ratio_memslam_to_brian2" in r else ""])
    out += table(["integrator", "threads", "through `step`, best", "median", "one compiled call, best",
                  "Brian2 rule", "Brian2, best", "memslam / Brian2 (one call)"], rows)
    if floor:
        out += ["", "The floor (the affine map of a step at a frozen M, reset on the grid: the least any "
                "integrator does per cell and step; docs/design.md#speed-floor):", ""]
        out += table(["threads", "best", "median", "target / floor"], floor)
    if ref:
        out += ["", "The numpy reference, one thread:", ""]
        out += table(["integrator", "best"], ref)
    agree = d.get("spike_agreement", {})
    if agree:
        out += ["", "Spikes, memslam against Brian2 over the timed steps (the varied case: each cell on its "
                "own current):", ""]
        out += table(["case", "cells with the same count", "spikes memslam", "spikes Brian2",
                      "spikes a step or more apart"],
                     [[k, f"{v['same_count']:,} of {v['cells']:,}", v["spikes_memslam"], v["spikes_brian2"],
                       "" if "spikes_off_by_1" not in v else v["spikes_off_by_1"] + v["spikes_off_by_more"]]
                      for k, v in agree.items()])
    out += ["", f"Target: {num(d['target_updates_per_s'], 2)} neuron-updates/s on {d.get('cpu_count', '?')} "
            "cores (docs/design.md#speed)."]
    return out


def sec_spice(d: dict) -> list[str]:
    out = [f"One neuron, ngspice at a maximum step of {short(d['max_step_s'] * 1e6)} us against the behavioural "
           "reference with every spike time:", ""]
    out += table(["stimulus", "simulated [s]", "ngspice [s per simulated s]", "behavioural [s per simulated s]",
                  "ratio"],
                 [[r["stimulus"], r["simulated_s"], r["spice_s_per_sim_s"], r["behavioural_s_per_sim_s"],
                   r["ratio"]] for r in d["results"]])
    return out


def sec_tile_spice(d: dict) -> list[str]:
    rows = []
    for r in d["results"]:
        ng = r.get("ngspice", {})
        rows.append([f"{r['size']}x{r['size']}", r["simulated_s"], r["spice_s_per_sim_s"], r["behavioural_wall_s"],
                     r["spikes_spice"], r["same_spike_counts"], r["spike_time_max_diff_s"] * 1e6,
                     r["column_current_max_error"], r["energy_rel_error"],
                     int(ng["iterations"]) if "iterations" in ng else "",
                     f"{int(ng['accepted']):,} / {int(ng['rejected']):,}" if "accepted" in ng else "",
                     f"{num(r['load_average_before'], 2)} -> {num(r['load_average_after'], 2)}"
                     if "load_average_before" in r else ""])
    out = ["SPICE tile against its behavioural twin (the seeded tile of tests/test_tile.py; bounds: "
           "docs/design.md#spice-referee):", ""]
    out += table(["tile", "simulated [s]", "ngspice [s per simulated s]", "behavioural [wall s]", "spikes",
                  "same spike counts", "spike times, max diff [us]", "column current error (of the largest)",
                  "energy, relative error", "Newton iterations", "time points accepted / rejected",
                  "load average"], rows)
    return out


def sec_euler(d: list) -> list[str]:
    out = ["Forward Euler (eq. 2) against the exact integrator, constant currents, dt = 1 ms "
           "(docs/errata.md#euler-stability): Euler's intervals fall on whole steps.", ""]
    out += table(["I [uA]", "spikes exact / Euler", "ISI exact [ms]", "ISI Euler [ms]", "Euler - exact [ms]"],
                 [[num(r["current_a"] * 1e6), f"{r['spikes_exact']} / {r['spikes_euler']}",
                   f"{r['isi_exact_s'] * 1e3:.3f}", f"{r['isi_euler_s'] * 1e3:.3f}", f"{r['error_s'] * 1e3:+.2f}"]
                  for r in d])
    return out


def sec_render(d: dict) -> list[str]:
    out = [f"Frames per second of the procedural world's renderer, {d['frames']} frames, best of {d['repeats']}:",
           ""]
    out += table(["flight", "world", "camera", "size [px]", "frames/s"],
                 [[r["flight"], r["world"], r["camera"], f"{r['width_px']}x{r['height_px']}", r["frames_per_s"]]
                  for r in d["results"]])
    if "target_fps_160x120" in d:
        out += ["", f"Target: {num(d['target_fps_160x120'])} frames/s at 160x120."]
    return out


POSE_STEP_TIMES = {
    "read_box_us": "box read (the dense kernel over the packet's box) [us]",
    "crossbar_read_columns_us": "the stored-cell read it equals [us]",
    "crossbar_mark_tiles_us": "tile counters, called from Python [us]",
    "read_box_inside_us": "box read inside a compiled loop [us]",
    "crossbar_mark_tiles_inside_us": "tile counters inside a compiled loop [us]",
    "exact_batch_spiking_us": "exact path of the spiking cells, in passes (`exact_batch`) [us]",
    "exact_batch_plain_spiking_us": "the same cell by cell (`exact_batch_plain`) [us]",
    "incremental_cells_box_us": "incremental step of the box's cells [us]",
    "run_frame_per_step_us": "a whole step inside a frame's compiled call [us]",
    "warp_compiled_ms": "the odometry's warp of a 320x240 down image, compiled [ms]",
    "warp_scipy_ms": "the same with scipy [ms]",
}


def sec_pose_step(d: dict) -> list[str]:
    s = d["step"]
    out = [f"One step of the (x', y', z') network ({s['cells']:,} cells, {s['spikes']} spikes, "
           f"{s['box_cells']:,} cells in the box, {s['kernel_additions']:,} kernel additions, "
           f"{s['tile_visits']:,} tile visits) by part; best of {d['repeats']} repeats of {d['calls']} calls:", ""]
    out += table(["part", "time"], [[POSE_STEP_TIMES.get(k, k), v] for k, v in d["times"].items()])
    return out


SLAM_STAGES = (("render_and_sensors", "rendering and sensors"), ("odometry", "odometry (waiting for its thread)"),
               ("pose_cells", "pose cells"), ("view_match", "view match"), ("experience_map", "experience map"))


def sec_slam(d: dict) -> list[str]:
    rows = [["flight time [s]", d["flight_time_s"]], ["SLAM wall time [s]", d["slam_wall_time_s"]],
            ["real-time factor (flight s per wall s)", d["real_time_factor"]],
            ["real-time factor with rendering", d["real_time_factor_with_render"]],
            ["peak memory [MB]", d["peak_rss_mb"]]]
    rows += [[f"per frame: {label} [ms]", d["time_per_frame_s"][k] * 1e3]
             for k, label in SLAM_STAGES if k in d["time_per_frame_s"]]
    for k, v in d.get("per_frame_work", {}).items():
        rows.append([f"per frame: {k.replace('_', ' ')}, mean / max", f"{num(v['mean'])} / {num(v['max'])}"])
    out = [f"`slam run` on {d['trajectory']}, seed {d['seed']}, both networks at 1 ms "
           "(docs/design.md#cost-of-a-frame):", ""]
    out += table(["quantity", "value"], rows)
    out += ["", "Required: a real-time factor of 2; aim 10 (docs/design.md#speed)."]
    return out


def sec_slam_long(d: dict) -> list[str]:
    rows, tenths, stages = [], [], []
    for f in d["flights"]:
        t = f["time_per_frame_ms_per_tenth"]
        rows.append([f["flight"], f["flight_time_s"], f["slam_wall_time_s"], f["real_time_factor"], f["frames"],
                     f["experiences"], f["view_templates"], f["loop_closures"], f["rmse_m"], f["odometry_rmse_m"],
                     f["peak_rss_mb"], t[-1] / t[0]])
        tenths.append([f["flight"], *[num(x) for x in t]])
        w = f.get("work_per_tenth", {})
        stages.append([f["flight"], *[f["stages_ms_per_frame"].get(k) for k, _ in SLAM_STAGES[1:]],
                       *[f"{num(w[k][0])} -> {num(w[k][-1])}" if k in w else ""
                         for k in ("experiences_examined", "templates_scored")]])
    out = ["Long flights of laps (30 m x 20 m at 5 m), streamed (`simulate_stream`), seed "
           f"{d['flights'][0]['seed']}:", ""]
    out += table(["flight", "flight [s]", "wall [s]", "real-time factor", "frames", "experiences", "templates",
                  "closures", "RMSE [m]", "odometry RMSE [m]", "peak memory [MB]", "last / first tenth"], rows)
    out += ["", "Time per frame in each tenth of the flight [ms]:", ""]
    out += table(["flight", *[str(k) for k in range(1, len(d["flights"][0]["time_per_frame_ms_per_tenth"]) + 1)]],
                 tenths)
    out += ["", "Per frame by stage [ms], and the work of the first tenth -> the last:", ""]
    out += table(["flight", "odometry", "pose cells", "view match", "experience map",
                  "experiences measured", "templates scored"], stages)
    out += ["", "Required: the last tenth within 20 % of the first, under 2 GB; the 60-minute flight in under "
            "10 minutes (docs/design.md#cost-of-a-frame)."]
    return out


def sec_fmu(d: dict) -> list[str]:
    out = [f"One tile FMU through fmpy against `MLIFPopulation` (numba), {d['steps']:,} steps of "
           f"dt {short(d['dt_s'] * 1e3)} ms at {short(d['drive_a'] * 1e6)} uA; neuron-updates per second:", ""]
    out += table(["N", "reset", "integrator", "MLIFPopulation", "FMUPopulation", "hwsim cosim master",
                  "FMU, 10 dt per communication step"],
                 [[r["n_neurons"], r["reset"], r["method"], per_us(r["mlif_numba_updates_per_s"]),
                   per_us(r["fmu_population_updates_per_s"]), per_us(r["cosim_master_updates_per_s"]),
                   per_us(r["fmu_step_10dt_updates_per_s"])] for r in d["results"]])
    if d.get("builds"):
        out += ["", "`hwsim fmu build` (CMake configure, compile, zip):", ""]
        out += table(["N", "build [s]"], [[b["n_neurons"], b["build_s"]] for b in d["builds"]])
    return out


def sec_rtl(d: dict) -> list[str]:
    tools = d.get("tools", {})
    out = ["Icarus Verilog against the Python cycle models, and Yosys' generic cells"
           + (f" ({'; '.join(str(v) for v in tools.values())})" if tools else "") + ":", ""]
    out += table(["module", "parameters", "Icarus, 10,000 cycles [s]", "per 10,000 in a 100,000-cycle run [s]",
                  "Python model, 10,000 cycles [s]", "cells", "flip-flops", "transistors (CMOS estimate)"],
                 [[m["module"], " ".join(f"{k}={v}" for k, v in m["params"].items()), m["vvp_10k_cycles_s"],
                   m["vvp_s_per_10k_cycles_long_run"], m["python_model_10k_cycles_s"], m["cells"], m["flip_flops"],
                   m["transistors_cmos"]] for m in d["modules"]])
    r = d.get("router_model_steps_per_s")
    if r:
        out += ["", f"`hwsim.rtl.RouterModel`: {num(r['step_many'], 2)} steps/s through `step_many`, "
                f"{num(r['step'], 2)} through `step`."]
    return out


def sec_stats(d: dict) -> list[str]:
    out = [f"`slam stats` on {d['flight']}, the `{d['kernel']}` kernel, one single-threaded Dask worker per "
           "process:", ""]
    out += table(["workers", "runs", "wall [s]", "runs per hour", "worker CPU s per run", "cores busy",
                  "peak memory per worker [MB]"],
                 [[r["workers"], r["runs"], r["wall_s"], r["runs_per_hour"], r["worker_cpu_s_per_run"],
                   r["cores_busy"], " / ".join(num(x) for x in r["peak_rss_per_worker_mb"])] for r in d["results"]])
    out += ["", f"2 workers over 1: {num(d['speedup_2_over_1'])} times; the client's peak memory "
            f"{num(d['client_peak_rss_mb'])} MB."]
    return out


def _two(run: dict, key: str, field: str | None = None, digits: int = 3) -> str:
    """A value of both networks, (x', y', z') / (x', y', theta')."""
    v = run[key]
    vals = [v[n] if field is None else v[n][field] for n in ("pose_cells_xyz", "pose_cells_yaw")]
    return " / ".join(num(x, digits) for x in vals)


def sec_drift(d: dict) -> list[str]:
    out = [f"Flight `{d['flight']}`, seed {d['seed']}, with each reset (docs/design.md#memristor-drift, "
           "docs/design.md#alternating-reset); two numbers are (x', y', z') / (x', y', theta'):", ""]
    out += table(["reset", "RMSE [m]", "odometry RMSE [m]", "spikes", "split frames", "silent steps",
                  "spikes per step, last / first minute", "M min [ohm]", "cells that cannot fire", "H-bridge flips",
                  "remedy [J per spike]", "energy [J]", "acceptance"],
                 [[r["reset"], r["rmse_m"], r["odometry_rmse_m"], r["spikes"], _two(r, "split_frames"),
                   _two(r, "silent_steps"), _two(r, "packet_rate_minutes", "last_over_first"),
                   _two(r, "memristor_drift", "m_min_ohm", 5), _two(r, "memristor_drift", "cells_that_cannot_fire"),
                   r["polarity_toggles"], r["remedy_j_per_spike"], r["energy_j"],
                   r["acceptance"] if isinstance(r["acceptance"], str) else "; ".join(r["acceptance"])]
                  for r in d["runs"]])
    out += ["", "![M quantiles and spikes per step of both runs](../benchmarks/results/drift_flight.png)"]
    return out


def sec_mismatch_drift(d: dict) -> list[str]:
    """The packet's drift at rest per neuron-mismatch spread (benchmarks/mismatch_drift.py)."""
    rows = d["rows"]
    r0 = rows[0]
    trim = r0.get("trim_bits", 0)
    out = [f"The {r0['network']} network at rest for {short(r0['seconds'])} s, one spread s for C, M0, R_ON and "
           "R_OFF and s x V_th for the threshold" + (f", thresholds trimmed with {trim} bits" if trim else "")
           + " (docs/devices.md#neuron-mismatch); drift in cells per minute, each seed:", ""]
    body = []
    for s in sorted({r["spread"] for r in rows}):
        these = [r for r in rows if r["spread"] == s]
        fin = [r["drift_cells_per_min"] for r in these if r["drift_cells_per_min"] is not None
               and math.isfinite(r["drift_cells_per_min"])]
        body.append([s, ", ".join(num(r["drift_cells_per_min"], 2) for r in these),
                     num(statistics.median(fin), 2) if fin else "", sum(bool(r["silent"]) for r in these)])
    out += table(["spread s", "drift per seed [cells/min]", "median", "silent"], body)
    png = "mismatch_drift_trim.png" if trim else "mismatch_drift.png"
    out += ["", f"![drift against spread](../benchmarks/results/{png})"]
    return out


def sec_frontier(d: dict) -> list[str]:
    """The energy-accuracy frontier's cheapest designs against the digital profiles (benchmarks/energy_frontier.py)."""
    out = [f"Flight `{d['flight']}` (first {short(d['flight_fraction'] * 100)} %), {d['seeds']} seeds, wires "
           f"{short(d['wire_ohm_per_cell'])} ohm per cell; nominal median RMSE {num(d['nominal_rmse_m'], 3)} m; a "
           f"design keeps the accuracy within {short(d['accuracy_factor'])} x (docs/devices.md#energy-and-accuracy). "
           f"{len(d['designs'])} designs priced, {sum(d['infeasible_by_reason'].values())} refused as infeasible.", ""]
    rows = []
    for key, what in (("cheapest_ideal_wires", "ideal wires"), ("cheapest_with_wires", "with the wires")):
        des = d["designs"][d[key]]
        cmp_ = d["comparison"][key]
        rows.append([what, des["v_read_v"], des["t_pulse_s"], des["range_scale"], des["a"], num(des["rmse_m"], 3),
                     des["energy_j"]["total_j"], cmp_["digital-loihi"]["digital_total_j"],
                     cmp_["digital-loihi-sanafe"]["digital_total_j"]])
    out += table(["cheapest design", "V_read [V]", "t_pulse [s]", "synapse range x", "neuron family a",
                  "median RMSE [m]", "energy per flight [J]", "digital-loihi [J]", "digital-loihi-sanafe [J]"], rows)
    out += ["", "![RMSE against energy per flight](../benchmarks/results/energy_frontier.png)"]
    return out


# (file, title, command that writes it, section)
SECTIONS: tuple[tuple[str, str, str, Callable[[Any], list[str]]], ...] = (
    ("neuron.json", "The neuron step", f"{PY} benchmarks/bench_neuron.py", sec_neuron),
    ("spice.json", "SPICE, one neuron", f"{PY} benchmarks/bench_spice.py", sec_spice),
    ("tile_spice.json", "SPICE, crossbar tiles", f"{PY} benchmarks/bench_tile_spice.py --sizes 8 16 32 "
     "--duration-s 0.1", sec_tile_spice),
    ("euler_isi.json", "Forward Euler against exact", f"{PY} benchmarks/euler_isi.py", sec_euler),
    ("pose_step.json", "One pose-cell step, by part", f"{PY} benchmarks/bench_pose_step.py", sec_pose_step),
    ("slam.json", "The SLAM loop on T1", f"{PY} benchmarks/bench_slam.py", sec_slam),
    ("slam_long.json", "Long flights", f"{PY} benchmarks/bench_slam.py --long --minutes 10 60", sec_slam_long),
    ("render.json", "The renderer", f"{PY} benchmarks/bench_render.py", sec_render),
    ("fmu.json", "The tile FMU", f"{PY} benchmarks/bench_fmu.py", sec_fmu),
    ("rtl.json", "The RTL: simulation and synthesis", f"{PY} benchmarks/bench_rtl.py", sec_rtl),
    ("stats.json", "Repeated runs through Dask", f"{PY} benchmarks/bench_stats.py --kernel fused", sec_stats),
    ("drift_flight.json", "The memristors over a long flight", f"{PY} benchmarks/drift_flight.py", sec_drift),
    ("mismatch_drift.json", "Neuron mismatch: the packet's drift at rest", f"{PY} benchmarks/mismatch_drift.py",
     sec_mismatch_drift),
    ("mismatch_drift_trim.json", "Neuron mismatch with the threshold trim",
     f"{PY} benchmarks/mismatch_drift.py --spreads 0 0.02 0.05 0.1 --trim-bits 6 --name mismatch_drift_trim",
     sec_mismatch_drift),
    ("energy_frontier.json", "Energy against accuracy", f"{PY} benchmarks/energy_frontier.py", sec_frontier),
)

INTRO = """# Measurements

Generated by [`benchmarks/make_measurements.py`](../benchmarks/make_measurements.py) from
[`benchmarks/results/*.json`](../benchmarks/results/): do not edit this page by hand. After a
benchmark, run `.venv/bin/python benchmarks/make_measurements.py`; `--check` says whether
the page matches the JSON files (`tests/test_docs.py` runs it). Each section names the
script, the command that wrote its file, and the host as the file records it. `make bench`
runs most of the scripts; a benchmark needs an idle machine, so the files are not all from
one host or one day.

Measured elsewhere, and not copied here:

- the Rat-SLAM evaluation (T1-T6 and the revisiting flights over seeds 0-4, `make evaluate`):
  [`reports/slam/README.md`](../reports/slam/README.md);
- the reproduction of the paper's figures and Tables 1-3, energy and power per flight and
  hardware profile, the sweeps and the SANA-FE check (`make report`):
  [`reports/REPORT.md`](../reports/REPORT.md);
- the SPICE equivalence of the neuron (`hwsim validate` prints it) and of the tiles
  (`tests/test_tile.py`), with their bounds: docs/design.md#spice-referee;
- the decisions each measurement settled: [`design.md`](design.md)."""


def section(results: Path, fname: str, title: str, command: str, body: Callable[[Any], list[str]]) -> list[str]:
    """One section: its heading, where it comes from, and the tables of its file."""
    script = command.split()[1]
    out = [f"## {title}", "", f"Script [`{script}`](../{script}); command `{command}`; "
           f"results `benchmarks/results/{fname}`."]
    path = results / fname
    if not path.is_file():
        return out + ["", f"Not measured: there is no `benchmarks/results/{fname}`.", ""]
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise MeasurementsError(f"{path}: cannot be read as JSON: {e}") from None
    if isinstance(d, dict):
        out[-1] += f" Host: {host(d)}."
    try:
        return out + [""] + body(d) + [""]
    except (KeyError, TypeError, IndexError, ValueError, ZeroDivisionError) as e:
        raise MeasurementsError(f"{path}: not as {script} writes it ({type(e).__name__}: {e})") from None


def render(results: Path = RESULTS) -> str:
    """The page, from the JSON files in ``results``."""
    lines = [INTRO, ""]
    for fname, title, command, body in SECTIONS:
        lines += section(results, fname, title, command, body)
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=RESULTS, help="the folder of the JSON files")
    ap.add_argument("--out", type=Path, default=PAGE, help="the page (default docs/measurements.md)")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if the page differs")
    args = ap.parse_args(argv)
    try:
        text = render(args.results)
    except MeasurementsError as e:
        print(f"make_measurements: error: {e}", file=sys.stderr)
        return 2
    if args.check:
        current = args.out.read_text(encoding="utf-8") if args.out.is_file() else None
        if current != text:
            print(f"{args.out}: differs from what {args.results}/*.json give; run "
                  "benchmarks/make_measurements.py", file=sys.stderr)
            return 1
        print(f"{args.out}: up to date")
        return 0
    atomic_write_text(args.out, text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
