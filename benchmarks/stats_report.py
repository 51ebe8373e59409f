"""The statistics page: Tables 1-3 and the sweeps, as Markdown, from the folders the commands wrote.

    .venv/bin/python benchmarks/stats_report.py reports/stats

reads, under the given folder, every ``stats-*/`` (``slam stats``: table1.csv, table2.csv,
runs.parquet), ``compare-*/`` (``slam compare``: table3.csv) and ``sweep-*/`` (``slam
sweep``: sweep_<axis>.csv) and writes ``README.md`` beside them (atomically). Every
number on the page comes from those files; the commands that made them are listed in
``commands.txt`` in the same folder, which the page quotes.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pandas as pd

from hwsim.support import atomic_write_text


def _fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e-3 or abs(v) >= 1e4 else f"{v:.{digits}f}".rstrip("0").rstrip(".")
    return str(v)


def _table(df: pd.DataFrame, columns: list[str]) -> list[str]:
    cols = [c for c in columns if c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in df.iterrows():
        lines.append("| " + " | ".join(_fmt(row[c]) for c in cols) + " |")
    return lines


def _stats_section(folder: Path) -> list[str]:
    out = [f"### {folder.name}", ""]
    runs = pd.read_parquet(folder / "runs.parquet")
    n = len(runs)
    wall = runs["wall_time_s"].astype(float)
    out.append(f"{n} runs, seeds {int(runs['seed'].min())}-{int(runs['seed'].max())}; SLAM wall time per run "
               f"{wall.median():.1f} s median (the loop only, on a worker). RMSE below odometry in "
               f"{int((runs['rmse_m'] < runs['odometry_rmse_m']).sum())} of {n} runs; odometry RMSE median "
               f"{runs['odometry_rmse_m'].median():.3f} m; loop closures per run "
               f"{runs['loop_closures'].mean():.2f} mean.")
    out += ["", "Table 1 (RMSE, m):", ""]
    out += _table(pd.read_csv(folder / "table1.csv"), ["statistic", "value", "paper", "note"])
    out += ["", "Table 2:", ""]
    t2 = pd.read_csv(folder / "table2.csv")
    out += _table(t2, ["test", "statistic", "p_value", "paper_p_value", "reference_m", "n"])
    out += ["", f"![box plot]({folder.name}/boxplot.png)", ""]
    return out


def _compare_section(folders: list[Path]) -> list[str]:
    if not folders:
        return []
    t3 = pd.concat([pd.read_csv(f / "table3.csv") for f in folders], ignore_index=True)
    out = ["## Table 3: Rat-SLAM against the GPS+IMU EKF", ""]
    out += _table(t3, ["trajectory", "seed", "rmse_ratslam_m", "rmse_ekf_m", "rmse_odometry_m",
                       "paper_rmse_ratslam_m", "paper_rmse_ekf_m"])
    out += [""] + [f"![{f.name}]({f.name}/compare.png)" for f in folders] + [""]
    return out


def _sweep_section(folder: Path) -> list[str]:
    out = [f"## Robustness sweeps ({folder.name})", ""]
    for csv in sorted(folder.glob("sweep_*.csv")):
        t = pd.read_csv(csv)
        axis = str(t["axis"].iloc[0])
        nominal = t[t["nominal"].astype(bool)]
        nom = float(nominal["rmse_median_m"].iloc[0]) if len(nominal) else math.nan
        broken = t[t["broken"].astype(bool)]
        breaks = ", ".join(_fmt(v) for v in broken["value"]) or "none in the grid"
        out += [f"### {axis}", "",
                f"Nominal median RMSE {nom:.3f} m; broken (median RMSE > 2 x nominal) at: {breaks}.", ""]
        energy = [c for c in t.columns if c.startswith("energy_median_j.")]
        out += _table(t, ["value", "n", "rmse_median_m", "rmse_min_m", "rmse_max_m", "odometry_rmse_median_m",
                          "loop_closures_mean", "experiences_mean", *energy, "broken"])
        png = csv.with_suffix(".png").name
        out += ["", f"![{axis}]({folder.name}/{png})", ""]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    args = ap.parse_args()
    root = args.folder
    lines = ["# Statistics, EKF comparison and robustness sweeps", "",
             "Written by `benchmarks/stats_report.py` from the folders beside this page; the commands "
             "that made them:", "", "```text"]
    cmds = root / "commands.txt"
    lines += cmds.read_text().strip().splitlines() if cmds.exists() else ["(commands.txt missing)"]
    lines += ["```", ""]
    meta = root / "timing.json"
    if meta.exists():
        m = json.loads(meta.read_text())
        lines += ["Wall time of each command (2-core machine, 2 workers): "
                  + "; ".join(f"{k} {v}" for k, v in m.items()) + ".", ""]
    stats = sorted(root.glob("stats-*"))
    if stats:
        lines += ["## Tables 1-2: repeated runs", ""]
        for f in stats:
            lines += _stats_section(f)
    lines += _compare_section(sorted(root.glob("compare-*")))
    for f in sorted(root.glob("sweep-*")):
        lines += _sweep_section(f)
    atomic_write_text(root / "README.md", "\n".join(lines) + "\n")
    print(f"wrote {root / 'README.md'}")


if __name__ == "__main__":
    main()
