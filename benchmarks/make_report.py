"""memslam's reproduction report: the paper's figures and tables beside memslam's own, with
energy, power and speed (``make report``; not a test).

    .venv/bin/python benchmarks/make_report.py                  # the full report: 100 runs
    .venv/bin/python benchmarks/make_report.py --runs 20        # shorter (make report RUNS=20)

Every number of ``OUT/REPORT.md`` comes from a command this script runs (the report lists
each with its wall time) or, for the benchmark section, from a result file of
``benchmarks/`` that names the script which wrote it; none is typed by hand. The paper's
numbers are the ones ``docs/errata.md#the-papers-numbers-for-side-by-side-reports`` lists,
as the code holds them (``slam.stats.PAPER_TABLE1-3``, ``evaluate_slam.PAPER_RMSE_M``).

The runs go to a work folder (default ``build/report/<commit>-runs<N>``): a killed report
resumes there (``slam stats`` and ``slam sweep`` skip finished runs, a finished flight is
not flown again), and another commit starts afresh. Then ``OUT/REPORT.md`` and the folder
``OUT/report/`` (PNG figures, CSV tables) are replaced at once, atomically.

``--short-s S`` cuts every flight to its first S seconds (written as TUM files into the
work folder) and runs the quick device check: the end-to-end test of the pipeline. Such a
report says so in its first lines; it compares nothing with the paper.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from hwsim import load_profile  # noqa: E402
from hwsim.support import atomic_dir, atomic_write_text  # noqa: E402
from slam.stats import PAPER_TABLE3  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate_slam import PAPER_RMSE_M  # noqa: E402
from stats_report import _fmt, _table  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
FLIGHTS = ("T1", "T2", "T3", "T4", "T5", "T6")
PATH_FLIGHTS = ("T1", "T2", "T3", "T4")          # Figs. 6-9: the estimate against the truth
EKF_FLIGHTS = ("T5", "T6")                        # Figs. 12-13 and Table 3
STATS_FLIGHTS = ("T3", "T4")                      # Tables 1-2, Figs. 10-11
PROFILES = ("memristive-paper", "memristive-scaled", "digital-loihi", "digital-loihi-sanafe",
            "digital-truenorth")
ANCHORS = ("digital-loihi", "digital-truenorth")  # priced from the chips' published per-operation energies
#: the robustness sweeps of T4 (axis, grid): device effects, read disturb, faults, noise, length
SWEEPS = (("crossbar.read_flux_v_s", "0,1e-10,1e-8,1e-6,1e-4"),
          ("crossbar.sigma", "0,0.3,1.0"),
          ("crossbar.stuck_off_rate", "0,0.02,0.2"),
          ("memristor.mu_v_m2_per_v_s", "0.5e-14,1e-14,5e-14"),
          ("noise_scale", "0.5,1,4"),
          ("flight_fraction", "0.5,1"))
SHORT_SWEEPS = (("noise_scale", "0.5,1"),)
#: the benchmark result files the report quotes, each with the script that writes it
BENCHMARKS = (("neuron.json", "benchmarks/bench_neuron.py"), ("slam.json", "benchmarks/bench_slam.py"),
              ("spice.json", "benchmarks/bench_spice.py"), ("tile_spice.json", "benchmarks/bench_tile_spice.py"),
              ("stats.json", "benchmarks/bench_stats.py"))


class ReportError(RuntimeError):
    """A step of the report failed; the message names the command."""


# ---------------------------------------------------------------------------------------
# Running the commands
# ---------------------------------------------------------------------------------------

class Runner:
    """Runs memslam's commands, records each (as typed from the repository root) and its wall time."""

    def __init__(self, work: Path, progress: bool):
        self.work = work
        self.progress = progress
        self.log: list[tuple[str, float, str]] = []   # (command, wall s, what it made)
        self.bin = Path(sys.executable).parent
        self.quiet = [] if progress else ["--no-progress"]

    def _shown(self, args: Sequence[str]) -> str:
        out = []
        for a in args:
            s = str(a)
            for base, name in ((self.work, "$WORK"), (ROOT, ".")):
                try:
                    s = str(Path(name) / Path(s).resolve().relative_to(base.resolve())) if Path(s).is_absolute() else s
                    break
                except ValueError:
                    continue
            out.append(s)
        return " ".join("$WORK" + shlex.quote(a[5:]) if a.startswith("$WORK") else shlex.quote(a) for a in out)

    def run(self, tool: str, args: Sequence[str], what: str, capture: bool = False) -> str:
        exe = self.bin / tool
        if not exe.exists():
            raise ReportError(f"{exe}: not found (install memslam into this environment: make venv)")
        cmd = [str(exe), *map(str, args)]
        shown = self._shown([tool, *map(str, args)])
        if self.progress:
            print(f"[report] {shown}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        # with progress, the command's own progress bar and messages reach the terminal
        p = subprocess.run(cmd, cwd=ROOT, text=True, stdout=subprocess.PIPE if capture else subprocess.DEVNULL,
                           stderr=None if self.progress else subprocess.PIPE)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            last = (p.stderr.strip().splitlines() or ["(no message)"])[-1] if p.stderr else "its message is above"
            raise ReportError(f"`{shown}` failed (exit {p.returncode}): {last}")
        # a resumable command (slam stats, slam sweep) run again adds to the time of its earlier
        # finished runs (a killed one records nothing: its finished runs' time is not counted)
        earlier = self._times().get(shown, 0.0) if tool == "slam" and args[0] in ("stats", "sweep") else 0.0
        self.log.append((shown, earlier + wall, what))
        self._times()[shown] = earlier + wall
        atomic_write_text(self.work / "wall_times.json", json.dumps(self._times(), indent=1))
        return p.stdout if capture else ""

    def _times(self) -> dict[str, float]:
        """Wall time of each command made in this work folder (kept for a resumed report)."""
        if not hasattr(self, "_wall"):
            f = self.work / "wall_times.json"
            self._wall = json.loads(f.read_text()) if f.exists() else {}
        return self._wall

    def skipped(self, shown_args: Sequence[str], what: str) -> None:
        shown = self._shown(shown_args)
        self.log.append((shown, self._times().get(shown, math.nan),
                         what + " (kept: made by an earlier run of the report in this work folder)"))


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, text=True, capture_output=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def commit_label() -> str:
    """The commit the report is made at, ``-dirty`` when the tree has changes."""
    head = _git("rev-parse", "--short=12", "HEAD") or "unknown"
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return head + ("-dirty" if dirty else "")


def short_flights(work: Path, seconds: float, names: Sequence[str] = FLIGHTS) -> dict[str, str]:
    """The first ``seconds`` of the flights ``names`` as TUM files (the pipeline test's flights)."""
    import numpy as np

    from slam.trajectories import builtin_trajectory, write_tum

    out = {}
    folder = work / "short-flights"
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        tr = builtin_trajectory(name)
        t = np.arange(0.0, min(seconds, tr.duration_s) + 1e-9, 0.02)
        s = tr.state(t)
        path = folder / f"{name}-first{seconds:g}s.tum"
        if not path.exists():
            write_tum(path, s.t_s, s.position_xyz_m, s.yaw_rad)
        out[name] = str(path)
    return out


# ---------------------------------------------------------------------------------------
# The steps
# ---------------------------------------------------------------------------------------

def parse_validate(text: str) -> list[dict[str, str]]:
    """The rows of ``hwsim validate``'s table (case, spikes, max spike-time difference, V rms, M, result)."""
    rows = []
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 6 and parts[-1] in ("ok", "FAIL") and "/" in parts[1]:
            dt = " ".join(parts[2:-3])
            rows.append({"case": parts[0], "spikes SPICE/behavioural": parts[1], "max spike-time difference": dt,
                         "V rms / V_th": parts[-3], "max |dM|/M": parts[-2], "result": parts[-1]})
    summary = [ln for ln in text.splitlines() if " passed, " in ln]
    if not rows or not summary:
        raise ReportError("hwsim validate printed no table")
    return rows


def step_device(r: Runner, work: Path, quick: bool) -> dict[str, Any]:
    text_file = work / "validate.txt"
    args = ["validate"] + (["--quick"] if quick else [])
    if text_file.exists():
        r.skipped(["hwsim", *args], "the SPICE-behavioural equivalence table")
        text = text_file.read_text()
    else:
        text = r.run("hwsim", args, "the SPICE-behavioural equivalence table", capture=True)
        atomic_write_text(text_file, text)
    figs = work / "device"
    fig_args = ["figures", "--out", figs, "--force"]
    if (figs / "fig4.png").exists():
        r.skipped(["hwsim", *fig_args], "Figs. 2a, 2b, 4")
    else:
        r.run("hwsim", fig_args, "Figs. 2a, 2b, 4 (SPICE under behavioural)")
    summary = next(ln for ln in text.splitlines() if " passed, " in ln)
    return {"rows": parse_validate(text), "summary": summary.strip(), "figures": figs}


def step_warm_up(r: Runner, work: Path) -> None:
    """A 2-s flight first: numba compiles the kernels (or loads its cache) here, so that the
    wall time and real-time factor of each flight below are the loop's alone."""
    (tum,) = short_flights(work, 2.0, names=("T1",)).values()
    r.run("slam", ["run", "--trajectory", tum, "--seed", "0", "--out", work / "warm-up", "--force", "--no-plot",
                   "--no-progress"], "a 2-s warm-up flight (numba compiles or loads its kernels)")


def step_flights(r: Runner, work: Path, traj: dict[str, str]) -> dict[str, dict]:
    out = {}
    for name in FLIGHTS:
        folder = work / "flights" / name
        folder.parent.mkdir(parents=True, exist_ok=True)
        args = ["run", "--trajectory", traj[name], "--seed", "0", "--out", folder, "--force", *r.quiet]
        if (folder / "metrics.json").exists() and (folder / "counters.json").exists():
            r.skipped(["slam", *args], f"{name}: the estimate against the truth")
        else:
            r.run("slam", args, f"{name}: the estimate against the truth, counters")
        out[name] = {"folder": folder, "metrics": json.loads((folder / "metrics.json").read_text())}
    return out


def step_energy(r: Runner, work: Path, flights: dict[str, dict]) -> dict[str, dict]:
    out = {}
    for name, f in flights.items():
        args = ["report", "--counters", f["folder"] / "counters.json"]
        for p in PROFILES:
            args += ["--profile", p]
        args += ["--format", "json"]
        out[name] = json.loads(r.run("hwsim", args, f"{name}: energy and power on each profile", capture=True))
    return out


def step_compare(r: Runner, work: Path, traj: dict[str, str]) -> dict[str, Path]:
    out = {}
    for name in EKF_FLIGHTS:
        folder = work / f"compare-{name}"
        args = ["compare", "--trajectory", traj[name], "--seed", "0", "--out", folder, "--force", *r.quiet]
        if (folder / "table3.csv").exists():
            r.skipped(["slam", *args], f"{name}: Rat-SLAM against the EKF")
        else:
            r.run("slam", args, f"{name}: Rat-SLAM against the EKF (Table 3)")
        out[name] = folder
    return out


def step_stats(r: Runner, work: Path, traj: dict[str, str], runs: int, workers: int, short: bool) -> dict[str, Path]:
    out = {}
    for name in STATS_FLIGHTS:
        folder = work / f"stats-{name}"
        args = ["stats", "--trajectory", traj[name], "--runs", runs, "--out", folder, "--workers", workers, *r.quiet]
        if short:   # a cut flight has no paper mean to test against: the t-test takes the full flight's
            args += ["--reference", PAPER_RMSE_M[name]]
        r.run("slam", args, f"{name}: {runs} runs (Tables 1-2, box plot)")
        out[name] = folder
    return out


def step_sweeps(r: Runner, work: Path, traj: dict[str, str], seeds: int, workers: int,
                sweeps: Sequence[tuple[str, str]]) -> Path:
    folder = work / "sweep-T4"
    for axis, values in sweeps:
        r.run("slam", ["sweep", "--trajectory", traj["T4"], "--seeds", seeds, "--out", folder, "--workers", workers,
                       "--axis", axis, "--values", values, *r.quiet], f"T4 robustness against {axis}")
    return folder


def step_sanafe() -> dict[str, Any]:
    from hwsim.sanafe_check import sanafe_check

    return sanafe_check()


# ---------------------------------------------------------------------------------------
# Figures and sections
# ---------------------------------------------------------------------------------------

def energy_figure(energy: dict[str, dict], path: Path) -> None:
    """Where the energy goes: per profile, the share of each component, one bar per flight."""
    profiles = list(next(iter(energy.values()))["profiles"])
    comps = list(next(iter(next(iter(energy.values()))["profiles"].values()))["breakdown_j"])
    fig, axes = plt.subplots(1, len(profiles), figsize=(3.0 * len(profiles), 3.2), sharey=True)
    colours = plt.get_cmap("tab10")
    for ax, prof in zip(axes, profiles):
        bottom = [0.0] * len(energy)
        for k, comp in enumerate(comps):
            share = []
            for flight in energy:
                e = energy[flight]["profiles"][prof]
                share.append(e["breakdown_j"][comp] / e["total_energy_j"] * 100 if e["total_energy_j"] > 0 else 0.0)
            ax.bar(list(energy), share, bottom=bottom, color=colours(k), label=comp)
            bottom = [b + s for b, s in zip(bottom, share)]
        ax.set_title(prof, fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].set_ylabel("share of the flight's energy [%]")
    axes[-1].legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _md_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(v) if not isinstance(v, str) else v for v in row) + " |" for row in rows]
    return lines


def _diff(ours: float, paper: float | None) -> Any:
    return "" if paper is None or ours is None or not math.isfinite(ours) else ours - paper


def _copy(src: Path, dst_folder: Path, name: str) -> str:
    shutil.copyfile(src, dst_folder / name)
    return f"report/{name}"


def section_device(dev: dict, figs: Path) -> list[str]:
    out = ["## Device: the MLIF neuron and its memristor (Figs. 2a, 2b, 4)", "",
           "SPICE (ngspice, `netlists/`) drawn under the behavioural model: a gap would show.", ""]
    for name, what in (("fig2a.png", "Fig. 2a: step current"), ("fig2b.png", "Fig. 2b: pulse train"),
                       ("fig4.png", "Fig. 4: memristor pinched hysteresis")):
        out += [f"![{what}]({_copy(dev['figures'] / name, figs, name)})", ""]
    out += ["The equivalence table (`hwsim validate`): " + dev["summary"] + ".", ""]
    rows = [list(row.values()) for row in dev["rows"]]
    out += _md_table(list(dev["rows"][0]), rows) + [""]
    return out


def section_flights(flights: dict, compare: dict[str, Path], figs: Path, short: bool) -> list[str]:
    out = ["## Flights: the estimate against the truth (Figs. 6-9, 12-13)", "",
           "Seed 0 of each flight, the default configuration (visual-inertial odometry, no GPS; "
           "`docs/errata.md#the-papers-rat-slam-does-not-use-gps`). The paper's world and sensors are not "
           "memslam's: like for like in the method, not in the world.", ""]
    rows = []
    for name, f in flights.items():
        m = f["metrics"]
        paper = None if short else PAPER_RMSE_M.get(name)
        rows.append([name, m["rmse_m"], m["odometry_rmse_m"], "" if paper is None else paper, _diff(m["rmse_m"], paper),
                     m["loop_closures"], m["experiences"], m["real_time_factor"]])
    out += _md_table(["flight", "RMSE SLAM [m]", "RMSE odometry [m]", "paper [m]", "SLAM - paper [m]",
                      "closures", "experiences", "real-time factor"], rows) + [""]
    for k, name in enumerate(PATH_FLIGHTS):
        out += [f"![Fig. {6 + k}: {name}]({_copy(flights[name]['folder'] / 'trajectory.png', figs, f'{name}-trajectory.png')})", ""]
    out += ["### Table 3: Rat-SLAM against the GPS+IMU EKF (Figs. 12-13)", ""]
    rows = []
    for name in EKF_FLIGHTS:
        t3 = pd.read_csv(compare[name] / "table3.csv").iloc[0]
        p_slam, p_ekf = (None, None) if short else PAPER_TABLE3.get(name, (None, None))
        rows.append([name, float(t3["rmse_ratslam_m"]), "" if p_slam is None else p_slam,
                     _diff(float(t3["rmse_ratslam_m"]), p_slam), float(t3["rmse_ekf_m"]),
                     "" if p_ekf is None else p_ekf, _diff(float(t3["rmse_ekf_m"]), p_ekf),
                     float(t3["rmse_odometry_m"])])
    out += _md_table(["flight", "Rat-SLAM [m]", "paper", "difference", "EKF [m]", "paper", "difference",
                      "odometry [m]"], rows) + [""]
    for k, name in enumerate(EKF_FLIGHTS):
        out += [f"![Fig. {12 + k}: {name}]({_copy(compare[name] / 'compare.png', figs, f'{name}-compare.png')})", ""]
    return out


def section_stats(stats: dict[str, Path], figs: Path) -> list[str]:
    out = ["## Statistics of repeated runs (Tables 1-2, Figs. 10-11)", ""]
    for k, (name, folder) in enumerate(stats.items()):
        runs = pd.read_parquet(folder / "runs.parquet")
        n = len(runs)
        out += [f"### {name}: {n} runs, seeds {int(runs['seed'].min())}-{int(runs['seed'].max())}", "",
                f"RMSE below the odometry's in {int((runs['rmse_m'] < runs['odometry_rmse_m']).sum())} of {n} runs; "
                f"odometry RMSE median {runs['odometry_rmse_m'].median():.3f} m.", "", "Table 1 (RMSE):", ""]
        t1 = pd.read_csv(folder / "table1.csv")
        t1["difference"] = [_diff(float(v), None if pd.isna(p) else float(p)) for v, p in zip(t1["value"], t1["paper"])]
        out += _table(t1, ["statistic", "unit", "value", "paper", "difference", "note"])
        out += ["", "Table 2:", ""]
        out += _table(pd.read_csv(folder / "table2.csv"), ["test", "statistic", "p_value", "paper_p_value", "n"])
        out += ["", f"![Fig. {10 + k}: {name} box plot]({_copy(folder / 'boxplot.png', figs, f'{name}-boxplot.png')})", ""]
    return out


def section_energy(energy: dict[str, dict], figs: Path) -> list[str]:
    out = ["## Energy and power of each flight on each hardware profile", "",
           "`hwsim report` on the seed-0 run of each flight (its counters.json). The digital profiles are "
           "the anchors: " + ", ".join(f"`{a}`" for a in ANCHORS) + " are priced from the chips' published "
           "per-operation energies, `digital-loihi-sanafe` from SANA-FE's Loihi model. What each profile takes:", ""]
    for name in PROFILES:
        p = load_profile(name)
        out.append(f"- `{name}`: {p.description}" + (f" ({'; '.join(p.sources)})" if p.sources else ""))
    out += ["", "Energy [J] (average power [W]):", ""]
    rows = []
    for flight, e in energy.items():
        rows.append([flight, e["duration_s"]] + [f"{_fmt(e['profiles'][p]['total_energy_j'])} "
                                                 f"({_fmt(e['profiles'][p]['average_power_w'])})" for p in PROFILES])
    out += _md_table(["flight", "network time [s]", *PROFILES], rows) + [""]
    t1 = energy["T1"]["profiles"]
    comps = list(next(iter(t1.values()))["breakdown_j"])
    out += ["Where T1's energy goes [J]:", ""]
    out += _md_table(["component", *PROFILES], [[c] + [t1[p]["breakdown_j"][c] for p in PROFILES] for c in comps]) + [""]
    energy_figure(energy, figs / "energy-breakdown.png")
    out += ["![where the energy goes](report/energy-breakdown.png)", ""]
    return out


def section_sanafe(check: dict[str, Any], t1: dict) -> list[str]:
    run = check["sanafe"]
    out = ["## The digital profile against SANA-FE", "",
           f"SANA-FE (its bundled Loihi architecture) simulates a network of {run['n_neurons']} LIF neurons for "
           f"{run['timesteps']} time steps (`hwsim.sanafe_check.sanafe_check`); memslam's ledger prices SANA-FE's "
           "own event counts of that run. `digital-loihi-sanafe` takes SANA-FE's prices, `digital-loihi` the "
           "minimums of Davies et al. 2018 Table 1; what SANA-FE prices that memslam does not (the spike-out "
           "charge of each firing neuron) is in `docs/design.md#energy-ledger`.", ""]
    rows = [["SANA-FE", check["sanafe_energy_j"], ""],
            [f"memslam, `{check['profile']}`", check["memslam_energy_j"], check["relative_difference"] * 100],
            [f"memslam, `{check['baseline_profile']}`", check["baseline_energy_j"],
             check["baseline_relative_difference"] * 100]]
    out += _md_table(["priced by", "energy [J]", "against SANA-FE [%]"], rows) + [""]
    p = t1["profiles"]
    out += [f"On T1's counts: `digital-loihi` {_fmt(p['digital-loihi']['total_energy_j'])} J, "
            f"`digital-loihi-sanafe` {_fmt(p['digital-loihi-sanafe']['total_energy_j'])} J "
            f"({_fmt(p['digital-loihi-sanafe']['total_energy_j'] / p['digital-loihi']['total_energy_j'])} times).", ""]
    return out


def section_sweeps(folder: Path, figs: Path) -> list[str]:
    out = ["## Robustness sweeps (T4)", "",
           "Median RMSE against each axis; the SLAM breaks where the median exceeds twice the nominal's.", ""]
    for csv_path in sorted(folder.glob("sweep_*.csv")):
        t = pd.read_csv(csv_path)
        axis = str(t["axis"].iloc[0])
        out += [f"### {axis}", ""]
        energy = [c for c in t.columns if c.startswith("energy_median_j.")]
        out += _table(t, ["value", "n", "rmse_median_m", "rmse_min_m", "rmse_max_m", "odometry_rmse_median_m",
                          "loop_closures_mean", "experiences_mean", *energy, "broken"])
        png = csv_path.with_suffix(".png")
        out += ["", f"![{axis}]({_copy(png, figs, 'sweep-' + png.name.removeprefix('sweep_'))})", ""]
    return out


#: the sections made from results committed by their own commands (``make ablation``,
#: ``make tolerance``), not by this pipeline: --update-sections writes them into REPORT.md
ABLATION_MD = ROOT / "reports" / "slam" / "ablation" / "ablation.md"
TOLERANCE_DIR = ROOT / "reports" / "tolerance"
ABLATION_TITLE = "## What the memristive pose cells buy: an ablation per evaluation flight"
TOLERANCE_TITLE = "## Where the pose cells break: device tolerance on closure-dependent flights"


def _shown_path(path: Path) -> str:
    """``path`` relative to the repository where it is inside it."""
    return path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else str(path)


def section_ablation(path: Path = ABLATION_MD) -> list[str]:
    """The ablation table of benchmarks/ablate_slam.py (``make ablation``), as committed."""
    out = [ABLATION_TITLE, "",
           "Per evaluation flight (`make ablation`, `benchmarks/ablate_slam.py`): the odometry alone; with the "
           "digital view heading corrections and gyroscope-bias filter but no loop closure; with the pose cells' "
           "closures but no view heading; everything. The seeds of each flight are its column; an evaluation flight "
           "missing from the table was not flown.", ""]
    if not path.exists():
        return out + [f"Not made yet: `{_shown_path(path)}` is missing.", ""]
    return out + path.read_text(encoding="utf-8").splitlines() + [""]


def section_tolerance(figs: Path, folder: Path = TOLERANCE_DIR) -> list[str]:
    """The tolerance table of benchmarks/tolerance_sweeps.py (``make tolerance``) and its plots,
    copied into the report's figure folder ``figs``."""
    out = [TOLERANCE_TITLE, "",
           "Each non-ideality swept from the ideal device to the end of its physical range on flights whose "
           "accuracy rests on loop closures (`make tolerance`, `benchmarks/tolerance_sweeps.py`; the flights and "
           "the criteria: docs/devices.md#where-the-pose-cells-break). The T4 sweeps below stay as a control.", ""]
    table = folder / "tolerance.md"
    if not table.exists():
        return out + [f"Not made yet: `{_shown_path(table)}` is missing.", ""]
    out += table.read_text(encoding="utf-8").splitlines() + [""]
    for png in sorted(folder.glob("*/sweep_*.png")):
        name = f"tolerance-{png.parent.name}-{png.name.removeprefix('sweep_')}"
        out += [f"![{png.parent.name}: {png.stem.removeprefix('sweep_')}]({_copy(png, figs, name)})", ""]
    return out


def update_sections(text: str, sections: Sequence[list[str]], before: str = "## Robustness sweeps") -> str:
    """REPORT.md's ``text`` with each of ``sections`` (lines, the first its heading) in place of
    the section of the same heading, or inserted before the section whose heading starts
    with ``before`` (at the end if there is none)."""
    lines = text.splitlines()
    for sec in sections:
        starts = [i for i, ln in enumerate(lines) if ln.startswith("## ")]
        here = next((i for i in starts if lines[i] == sec[0]), None)
        if here is not None:
            end = next((i for i in starts if i > here), len(lines))
            lines[here:end] = sec
        else:
            at = next((i for i in starts if lines[i].startswith(before)), len(lines))
            lines[at:at] = sec
    return "\n".join(lines) + "\n"


def _bench_rows() -> list[list[Any]]:
    """Headline numbers of the committed benchmark results, each with its script and date."""
    rows = []
    folder = ROOT / "benchmarks" / "results"
    for fname, script in BENCHMARKS:
        path = folder / fname
        if not path.exists():
            continue
        d = json.loads(path.read_text())
        when = _git("log", "-1", "--format=%cs", "--", str(path.relative_to(ROOT))) or "not committed"
        if fname == "neuron.json":
            for res in d.get("results", []):
                if res.get("backend") == "numba":
                    rows.append([f"neuron-updates/s, {res['method']}, {res['threads']} thread(s), "
                                 f"{'x'.join(map(str, d['shape']))}", res["best_updates_per_s"], script, when])
        elif fname == "slam.json":
            rows.append([f"real-time factor, {d['trajectory']} seed {d['seed']} (SLAM loop)", d["real_time_factor"],
                         script, when])
            rows.append(["real-time factor with rendering", d["real_time_factor_with_render"], script, when])
        elif fname == "spice.json":
            for res in d["results"]:
                rows.append([f"SPICE s per simulated s, one neuron, {res['stimulus']}", res["spice_s_per_sim_s"],
                             script, when])
        elif fname == "tile_spice.json":
            for res in d["results"]:
                rows.append([f"SPICE wall s per simulated s, {res['size']}x{res['size']} tile",
                             res["spice_s_per_sim_s"], script, when])
        elif fname == "stats.json":
            for res in d["results"]:
                rows.append([f"repeated runs per hour ({d['flight']}), {res['workers']} Dask worker(s)",
                             res["runs_per_hour"], script, when])
    return rows


def section_speed(flights: dict, energy: dict) -> list[str]:
    m = flights["T1"]["metrics"]
    e = energy["T1"]
    counters = json.loads((flights["T1"]["folder"] / "counters.json").read_text())
    updates = sum(n["n_neurons"] * n["steps"] for n in counters["networks"].values())
    wall = m["wall_time_s"]
    out = ["## Speed", "",
           f"Measured in this report's T1 run (both networks, the whole loop, after the warm-up flight; wall time "
           f"{wall:.1f} s on this machine, the report's commands one at a time):", ""]
    out += _md_table(["quantity", "value"],
                     [["real-time factor (flight s per wall s)", m["real_time_factor"]],
                      ["neuron-updates per wall second", updates / wall],
                      ["synaptic events per wall second", e["synaptic_events"] / wall],
                      ["spikes per wall second", e["spikes"] / wall]]) + [""]
    out += ["From the benchmark scripts (each run alone on an idle machine; the date is the commit of its result file):", ""]
    out += _md_table(["benchmark", "value", "command", "measured"], _bench_rows()) + [""]
    return out


# ---------------------------------------------------------------------------------------
# Main
# ---------------------------------------------------------------------------------------

def build(args: argparse.Namespace) -> Path:
    t_start = time.perf_counter()
    label = commit_label()
    short = args.short_s is not None
    work = args.work or ROOT / "build" / "report" / (f"{label}-runs{args.runs}" + (f"-short{args.short_s:g}s" if short else ""))
    work.mkdir(parents=True, exist_ok=True)
    r = Runner(work, progress=not args.no_progress)
    traj = short_flights(work, args.short_s) if short else {n: n for n in FLIGHTS}

    dev = step_device(r, work, quick=short)
    step_warm_up(r, work)
    flights = step_flights(r, work, traj)
    energy = step_energy(r, work, flights)
    compare = step_compare(r, work, traj)
    stats = step_stats(r, work, traj, args.runs, args.workers, short)
    sweep = step_sweeps(r, work, traj, args.sweep_seeds, args.workers, SHORT_SWEEPS if short else SWEEPS)
    t0 = time.perf_counter()
    sanafe = step_sanafe()
    r.log.append(("hwsim.sanafe_check.sanafe_check()  (in this process)", time.perf_counter() - t0,
                  "SANA-FE against the digital-loihi-sanafe ledger"))
    total_s = time.perf_counter() - t_start

    out_md = args.out / "REPORT.md"
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    cmd = "make report" + ("" if args.runs == 100 and not short else f" RUNS={args.runs}")
    if short:
        cmd = shlex.join(["python", "benchmarks/make_report.py", *sys.argv[1:]])
    work_s = sum(w for _, w, _ in r.log if math.isfinite(w))
    took = f"in {total_s / 60:.1f} min" + (f" ({work_s / 60:.1f} min of commands in all, with those of an earlier "
                                           "run in the same work folder)" if work_s > total_s * 1.05 else "")
    head = ["# memslam: the reproduction report", "",
            f"Made by `{cmd}` at commit `{label}` on {now}, {took} on {os.cpu_count()} cores "
            f"({args.workers} Dask workers for the repeated runs). Repeated runs: {args.runs} per flight"
            + ("" if args.runs == 100 else " (the full report uses 100)") + ".", ""]
    if short:
        head += [f"**A pipeline check, not a result:** every flight is cut to its first {args.short_s:g} s and the "
                 "device check is the quick one; nothing here compares with the paper.", ""]
    head += ["Regenerate with `make report` (100 runs) or `make report RUNS=20`; the commands below are "
             "what it ran, `$WORK` being its work folder.", ""]
    with atomic_dir(args.out / "report", overwrite=True, kind="report") as figs:
        body = (section_device(dev, figs) + section_flights(flights, compare, figs, short)
                + section_stats(stats, figs) + section_energy(energy, figs) + section_sanafe(sanafe, energy["T1"])
                + section_ablation() + section_tolerance(figs) + section_sweeps(sweep, figs)
                + section_speed(flights, energy))
        log = ["## The commands", "", "| command | wall time | made |", "|---|---:|---|"]
        log += [f"| `{c}` | {'' if math.isnan(w) else f'{w:.0f} s'} | {what} |" for c, w, what in r.log]
        with open(figs / "commands.csv", "w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(["command", "wall_s", "made"])
            wr.writerows(r.log)
        atomic_write_text(out_md, "\n".join(head + body + log) + "\n")
    return out_md


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "reports", help="folder of REPORT.md and report/")
    ap.add_argument("--runs", type=int, default=100, help="repeated runs of T3 and T4; default 100")
    ap.add_argument("--sweep-seeds", type=int, default=2, help="seeds per value of each sweep; default 2")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="Dask workers (0: serial)")
    ap.add_argument("--work", type=Path, default=None, help="work folder of the runs (resumable)")
    ap.add_argument("--short-s", type=float, default=None, help="cut every flight to its first S s (pipeline test)")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--update-sections", action="store_true",
                    help="only rewrite the ablation and tolerance sections of OUT/REPORT.md from their committed "
                         "results (make ablation, make tolerance); nothing is flown")
    args = ap.parse_args(argv)
    if args.update_sections:
        path = args.out / "REPORT.md"
        if not path.exists():
            print(f"make_report: {path}: no report to update (make report first)", file=sys.stderr)
            return 1
        figs = args.out / "report"
        figs.mkdir(exist_ok=True)
        atomic_write_text(path, update_sections(path.read_text(encoding="utf-8"),
                                                [section_ablation(), section_tolerance(figs)]))
        print(f"wrote {path}")
        return 0
    if args.runs < 2:
        ap.error(f"--runs must be at least 2 (the statistics need two), got {args.runs}")
    if args.short_s is not None and not 2.0 <= args.short_s:
        ap.error(f"--short-s must be at least 2 s, got {args.short_s:g}")
    try:
        path = build(args)
    except ReportError as e:
        print(f"make_report: {e}", file=sys.stderr)
        return 1
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
