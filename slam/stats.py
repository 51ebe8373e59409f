"""The statistics of repeated runs: Tables 1 and 2 and Figs. 10-11 of the paper (Section 5.3).

``run_stats("T3", runs=100, out="stats-T3")`` flies the trajectory with seeds
``seed0 .. seed0 + runs - 1`` (independent noise and world jitter, everything else equal),
through :func:`slam.runs.run_many` (Dask), records each run in ``out/runs.jsonl`` and
writes:

- ``runs.parquet``: one row per run (seed, rmse_m, odometry_rmse_m, loop_closures,
  experiences, wall_time_s, every other scalar metric, energy per hardware profile, and
  the parameters as ``param.<name>``);
- ``table1.csv``: descriptive statistics of the RMSE (Table 1) beside the paper's;
- ``table2.csv``: Shapiro-Wilk, the runs test about the median, and the one-sample t-test
  of the mean (Table 2) beside the paper's p-values;
- ``boxplot.png``: the RMSE as Figs. 10-11 draw it.

Conventions (the paper does not state them): standard deviation and variance with
ddof = 1; interquartile range Q3 - Q1 with numpy's linear interpolation
(``scipy.stats.iqr``); skewness G1 and excess kurtosis G2 with the small-sample
correction (``scipy.stats.skew(bias=False)``, ``kurtosis(bias=False)``), as SPSS, Excel
and pandas report them. The runs test (Wald and Wolfowitz 1940) counts the runs above and
below the median in the order of the repetitions; values equal to the median are dropped
(Siegel and Castellan 1988, Sec. 4.5); two-sided p from the normal approximation
without continuity correction. The mean test is Student's one-sample t-test
(``scipy.stats.ttest_1samp``, two-sided) against ``reference`` (default: the paper's
mean for the trajectory).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .config_file import split_config
from .errors import InputError
from .runs import RunFunction, finite_rmse, normalise_params, run_many, run_one
from .runstore import RunStore, run_id

__all__ = ["run_one", "describe", "runs_test", "table1", "table2", "PAPER_TABLE1", "PAPER_TABLE2", "PAPER_TABLE3",
           "plot_box", "StatsResult", "run_stats", "stats_params", "DEFAULT_PROFILES"]

# Table 1 of the paper, with the variance from the printed standard deviations
# (docs/errata.md#table-1-variance: the printed variances 4.58 and 0.96 repeat the medians)
PAPER_TABLE1: dict[str, dict[str, float]] = {
    "T3": {"min": 3.47, "max": 6.07, "mean": 4.61, "median": 4.58, "std": 0.57, "var": 0.57 ** 2,
           "iqr": 0.83, "kurtosis": -0.39, "skewness": 0.47},
    "T4": {"min": 0.74, "max": 2.01, "mean": 1.03, "median": 0.96, "std": 0.21, "var": 0.21 ** 2,
           "iqr": 0.11, "kurtosis": 5.51, "skewness": 2.14},
}
PAPER_TABLE2: dict[str, dict[str, float]] = {
    "T3": {"shapiro_wilk": 0.02, "runs": 0.07, "mean": 0.0001},
    "T4": {"shapiro_wilk": 0.0001, "runs": 0.0001, "mean": 0.0001},
}
# Table 3: RMSE of the Rat-SLAM and of the EKF (m)
PAPER_TABLE3: dict[str, tuple[float, float]] = {"T5": (0.65, 0.77), "T6": (1.49, 0.68)}

_TABLE1_ROWS = [("min", "Min.", "m"), ("max", "Max.", "m"), ("mean", "Mean", "m"), ("median", "Median", "m"),
                ("std", "Standard deviation", "m"), ("var", "Variance", "m^2"),
                ("iqr", "Interquartile range", "m"), ("kurtosis", "Kurtosis (excess, G2)", "1"),
                ("skewness", "Skewness (G1)", "1")]
DEFAULT_PROFILES = ("memristive-paper", "memristive-scaled", "digital-loihi")


def _sample(x: Sequence[float]) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).ravel()
    if a.size == 0:
        raise InputError("no finished runs to compute statistics of")
    if not np.all(np.isfinite(a)):
        raise InputError("a run's RMSE is not finite")
    return a


def describe(x: Sequence[float]) -> dict[str, float]:
    """Table 1's statistics of a sample (see the module docstring for the conventions)."""
    from scipy import stats

    a = _sample(x)
    n = a.size
    nan = math.nan
    return {"n": n, "min": float(a.min()), "max": float(a.max()), "mean": float(a.mean()),
            "median": float(np.median(a)),
            "std": float(a.std(ddof=1)) if n > 1 else nan, "var": float(a.var(ddof=1)) if n > 1 else nan,
            "iqr": float(stats.iqr(a)),
            # the bias-corrected forms need n > 3 (kurtosis) and n > 2 (skewness)
            "kurtosis": float(stats.kurtosis(a, fisher=True, bias=False)) if n > 3 else nan,
            "skewness": float(stats.skew(a, bias=False)) if n > 2 else nan}


@dataclass(frozen=True)
class RunsTest:
    """Result of the Wald-Wolfowitz runs test."""

    runs: int
    n_above: int
    n_below: int
    expected_runs: float
    sd_runs: float
    z: float
    p_value: float


def runs_test(x: Sequence[float], cutoff: float | str = "median") -> RunsTest:
    """Wald-Wolfowitz runs test of the order of ``x`` about ``cutoff`` (two-sided).

    With n1 values above and n2 below the cutoff (values equal to it dropped) and R runs:
    E[R] = 2 n1 n2 / n + 1, Var[R] = 2 n1 n2 (2 n1 n2 - n) / (n^2 (n - 1)), n = n1 + n2,
    z = (R - E[R]) / sqrt(Var[R]), p = 2 (1 - Phi(|z|)).
    """
    from scipy.stats import norm

    a = np.asarray(x, dtype=np.float64).ravel()
    c = float(np.median(a)) if cutoff == "median" else float(cutoff)
    signs = np.sign(a - c)
    signs = signs[signs != 0]
    n1, n2 = int(np.sum(signs > 0)), int(np.sum(signs < 0))
    n = n1 + n2
    runs = int(1 + np.count_nonzero(signs[1:] != signs[:-1])) if n else 0
    if n1 == 0 or n2 == 0 or n < 3:
        return RunsTest(runs, n1, n2, math.nan, math.nan, math.nan, math.nan)
    mu = 2.0 * n1 * n2 / n + 1.0
    var = 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n * n * (n - 1.0))
    sd = math.sqrt(var)
    z = (runs - mu) / sd
    return RunsTest(runs, n1, n2, mu, sd, z, float(2.0 * norm.sf(abs(z))))


def table1(x: Sequence[float], trajectory: str) -> "pd.DataFrame":  # noqa: F821
    """Table 1: the descriptive statistics of the RMSE beside the paper's (when it has them)."""
    import pandas as pd

    d = describe(x)
    paper = PAPER_TABLE1.get(str(trajectory).upper(), {})
    rows = []
    for key, label, unit in _TABLE1_ROWS:
        note = ""
        if key == "var" and paper:
            note = "paper: from its standard deviation (the printed value repeats the median)"
        rows.append({"statistic": key, "label": label, "unit": unit, "trajectory": trajectory, "n": d["n"],
                     "value": d[key], "paper": paper.get(key, math.nan), "note": note})
    return pd.DataFrame(rows)


def table2(x: Sequence[float], trajectory: str, reference: float | None = None) -> "pd.DataFrame":  # noqa: F821
    """Table 2: Shapiro-Wilk, the runs test about the median, the t-test of the mean
    against ``reference`` (default: the paper's mean for the trajectory, else not run)."""
    import pandas as pd
    from scipy import stats

    a = _sample(x)
    traj = str(trajectory).upper()
    paper = PAPER_TABLE2.get(traj, {})
    if reference is None and traj in PAPER_TABLE1:
        reference = PAPER_TABLE1[traj]["mean"]
    rows = []
    if a.size >= 3:
        w = stats.shapiro(a)
        rows.append(("shapiro_wilk", "Shapiro-Wilk", "W", float(w.statistic), float(w.pvalue), ""))
    else:
        rows.append(("shapiro_wilk", "Shapiro-Wilk", "W", math.nan, math.nan, "needs 3 runs or more"))
    r = runs_test(a)
    rows.append(("runs", "Runs test (about the median)", "z", r.z, r.p_value,
                 f"{r.runs} runs, {r.n_above} above and {r.n_below} below the median"))
    if reference is not None and a.size >= 2:
        t = stats.ttest_1samp(a, float(reference))
        rows.append(("mean", "Mean test (one-sample t)", "t", float(t.statistic), float(t.pvalue),
                     f"reference {float(reference):g} m"))
    else:
        rows.append(("mean", "Mean test (one-sample t)", "t", math.nan, math.nan,
                     "no reference given" if reference is None else "needs 2 runs or more"))
    return pd.DataFrame([{"test": k, "label": lab, "statistic_name": sn, "statistic": s, "p_value": pv,
                          "paper_p_value": paper.get(k, math.nan), "trajectory": trajectory, "n": int(a.size),
                          "note": note} for k, lab, sn, s, pv, note in rows])


def plot_box(path, values: Sequence[float], title: str = "", ylabel: str = "RMSE [m]") -> Path:
    """A box plot as Figs. 10-11: box and whiskers (1.5 IQR), the mean as an orange dotted
    line, the runs as points, their histogram in blue, outliers as black circles."""
    from .plots import pyplot, save_figure

    plt = pyplot()
    a = np.asarray(values, dtype=np.float64)
    fig, (ax, axh) = plt.subplots(1, 2, figsize=(6.4, 4.2), sharey=True, gridspec_kw={"width_ratios": [1.3, 1]})
    ax.boxplot(a, widths=0.5, showmeans=True, meanline=True, whis=1.5,
               meanprops={"color": "tab:orange", "linestyle": ":", "linewidth": 2},
               medianprops={"color": "k"},
               flierprops={"marker": "o", "markerfacecolor": "none", "markeredgecolor": "k", "markersize": 6})
    jitter = np.random.default_rng(0).uniform(-0.12, 0.12, a.size)   # fixed: the same figure each time
    ax.plot(1.45 + jitter, a, ".", color="tab:blue", alpha=0.5, ms=4)
    ax.set_xlim(0.5, 1.75)
    ax.set_xticks([1])
    ax.set_xticklabels([f"{a.size} runs"])
    ax.set_ylabel(ylabel)
    ax.grid(True, axis="y", alpha=0.3)
    bins = max(5, min(30, int(math.ceil(math.sqrt(a.size)))))
    axh.hist(a, bins=bins, orientation="horizontal", color="tab:blue", alpha=0.7)
    axh.axhline(float(a.mean()), color="tab:orange", linestyle=":", linewidth=2, label=f"mean {a.mean():.3g}")
    axh.set_xlabel("runs")
    axh.legend(loc="best", fontsize=8)
    return save_figure(fig, path, title)


@dataclass
class StatsResult:
    """What :func:`run_stats` did and wrote."""

    records: list[dict]
    table1: Any
    table2: Any
    new_runs: int
    skipped_runs: int
    paths: dict[str, Path]
    silent_runs: int = 0      # runs whose pose cells fell silent: left out of the tables


def stats_params(trajectory: str, runs: int, seed0: int = 0, config: Mapping[str, Any] | None = None,
                 simulation: Mapping[str, Any] | None = None) -> list[dict]:
    """The runs of a repetition study: the same flight with seeds seed0 .. seed0 + runs - 1."""
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise InputError(f"--runs must be an integer >= 1, got {runs!r}")
    if isinstance(seed0, bool) or not isinstance(seed0, int) or seed0 < 0:
        raise InputError(f"--seed0 must be an integer >= 0, got {seed0!r}")
    return [normalise_params({"trajectory": trajectory, "seed": seed0 + k, "config": dict(config or {}),
                              "simulation": dict(simulation or {})}) for k in range(runs)]


def run_stats(trajectory: str, runs: int, out, workers: int | None = None, scheduler: str | None = None,
              seed0: int = 0, reference: float | None = None, config: Mapping[str, Any] | None = None,
              progress: bool = True, run: RunFunction | None = None, connect_timeout_s: float = 10.0,
              profiles: Sequence[str] = DEFAULT_PROFILES) -> StatsResult:
    """The repetition study of Section 5.3 into folder ``out`` (resumable; see the module doc).

    ``config`` is a parsed config file (:mod:`slam.config_file`): Rat-SLAM tables, and the
    simulated flight's ``[simulation.TABLE]``. ``run`` replaces :func:`slam.runs.run_one` (tests).
    """
    from hwsim.support import atomic_path

    if reference is not None and not math.isfinite(float(reference)):
        raise InputError(f"--reference must be a finite number, got {reference!r}")
    cfg, sim = split_config(config)
    plist = stats_params(trajectory, runs, seed0, cfg, sim)
    store = RunStore(out)
    with store:
        before = sum(1 for p in plist if run_id(p) in store)
        try:
            records = run_many(plist, store, run=run, workers=workers, scheduler=scheduler, progress=progress,
                               desc=f"stats {trajectory}", connect_timeout_s=connect_timeout_s)
        finally:   # every finished run, also when some failed or the sweep was interrupted
            parquet = store.write_parquet(profiles)
    rmse, silent = finite_rmse(records)
    if not rmse:
        raise InputError(f"stats {trajectory}: every one of the {len(records)} runs ended with a silent pose-cell "
                         f"network ({records[0]['metrics'].get('network_silent') if records else ''}): "
                         f"no RMSE to describe")
    t1, t2 = table1(rmse, trajectory), table2(rmse, trajectory, reference)
    folder = Path(out)
    paths = {"records": store.path, "parquet": parquet, "table1": folder / "table1.csv",
             "table2": folder / "table2.csv", "boxplot": folder / "boxplot.png"}
    for key in ("table1", "table2"):
        with atomic_path(paths[key], suffix=".csv") as tmp:
            (t1 if key == "table1" else t2).to_csv(tmp, index=False)
    name = records[0]["metrics"].get("trajectory", trajectory) if records else trajectory
    plot_box(paths["boxplot"], rmse, title=f"{name}: RMSE of {len(rmse)} runs (seeds {seed0}-{seed0 + runs - 1})")
    return StatsResult(records, t1, t2, len(plist) - before, before, paths, silent)
