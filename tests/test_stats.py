"""Repeated runs through Dask, the resumable results store, Tables 1-2 and sweeps (issue 14).

Most tests use a fake run (the seam slam.runs.run_one's contract: params -> {"metrics",
"counters"}); the Dask-against-serial test flies a real 2 s flight with the pose cells on
the numpy reference path (the fused kernel's module does not import on this branch's
base) and 8^3 grids, about 3 s a run.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cloudpickle
import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from slam.cli import main
from slam.errors import InputError
from slam.runs import RunsFailed, normalise_params, run_many, run_one, first_fraction, scale_sensor_noise
from slam.runstore import RunStore, run_id
from slam.stats import describe, runs_test, run_stats, table1, table2
from slam.sweep import find_breaks, parse_axis, parse_values, run_sweep

# the fakes below go to Dask workers, which cannot import this test module: ship them by value
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def fake_metrics(params) -> dict:
    """A cheap deterministic stand-in for a flight: RMSE from the seed and the axes."""
    s = params["seed"]
    from slam.pose_cells import PoseCellParams

    nominal = PoseCellParams().exc_current_a
    ex = params["config"].get("pose_cells_xyz", {}).get("exc_current_a", nominal)
    rmse = (1.0 + 0.1 * ((7 * s) % 5)) * (1.0 + params["noise_scale"] ** 2) / 2.0 * (nominal / ex)
    return {"rmse_m": rmse, "odometry_rmse_m": 1.5 * rmse, "loop_closures": int(params["noise_scale"] < 2),
            "experiences": 10 + s, "wall_time_s": 0.01}


def fake_run(params) -> dict:
    return {"metrics": fake_metrics(params)}


def failing_run(fail_seeds):
    def run(params):
        if params["seed"] in fail_seeds:
            raise RuntimeError(f"worker lost on seed {params['seed']}")
        return fake_run(params)
    return run


# ---------------------------------------------------------------------------------------
# the statistics, by hand

def test_describe_matches_hand_values():
    """x = 1, 2, 3, 4, 10 (n = 5). By hand: mean 4; deviations -3 -2 -1 0 6; sum of squares
    50, so var = 50/4 = 12.5 and sd = 3.5355; quartiles by linear interpolation at
    positions 1 and 3 of the sorted sample: 2 and 4, IQR 2. Moments about the mean:
    m2 = 50/5 = 10, m3 = (-27 - 8 - 1 + 216)/5 = 36, m4 = (81 + 16 + 1 + 1296)/5 = 278.8;
    g1 = 36 / 10^1.5 = 1.138420, G1 = g1 sqrt(n(n-1))/(n-2) = 1.697056;
    g2 = 278.8/100 - 3 = -0.212, G2 = ((n+1) g2 + 6)(n-1)/((n-2)(n-3)) = 3.152."""
    d = describe([1, 2, 3, 4, 10])
    assert (d["min"], d["max"], d["mean"], d["median"]) == (1.0, 10.0, 4.0, 3.0)
    assert d["var"] == pytest.approx(12.5, abs=1e-12)
    assert d["std"] == pytest.approx(math.sqrt(12.5), abs=1e-12)
    assert d["iqr"] == pytest.approx(2.0, abs=1e-12)
    assert d["skewness"] == pytest.approx(1.697056, abs=1e-6)
    assert d["kurtosis"] == pytest.approx(3.152, abs=1e-9)


def test_table1_puts_the_papers_values_beside():
    t = table1([1, 2, 3, 4, 10], "T3").set_index("statistic")
    assert list(t.index) == ["min", "max", "mean", "median", "std", "var", "iqr", "kurtosis", "skewness"]
    assert t.loc["mean", "value"] == 4.0 and t.loc["mean", "paper"] == 4.61
    # docs/errata.md#table-1-variance: the printed variance repeats the median; its sd squared is used
    assert t.loc["var", "paper"] == pytest.approx(0.57 ** 2)
    assert table1([1, 2, 3], "T4").set_index("statistic").loc["iqr", "paper"] == 0.11
    assert math.isnan(table1([1, 2, 3], "T1").loc[0, "paper"])


def test_runs_test_matches_the_real_statistics_worked_example():
    """Real Statistics Using Excel (C. Zaiontz), "One Sample Runs Test", Example 1: 40 people
    in the order MMFFF FMFFM MFMMM MFFMM FMFFM MMMF FMFMM FFMMMF; the page counts 22 men,
    18 women and 20 runs, and with its formulas mu = 2 n1 n2/(n1 + n2) + 1 = 20.8 and
    sigma = sqrt(2 n1 n2 (2 n1 n2 - n1 - n2)/((n1 + n2)^2 (n1 + n2 - 1))) = sqrt(9.5446)
    = 3.0894, so z = -0.8/3.0894 = -0.2589 and the two-sided p = 0.796: randomness is not
    rejected, the page's conclusion."""
    seq = "MMFFF FMFFM MFMMM MFFMM FMFFM MMMF FMFMM FFMMMF".replace(" ", "")
    r = runs_test([1.0 if c == "M" else -1.0 for c in seq], cutoff=0.0)
    assert (r.n_above, r.n_below, r.runs) == (22, 18, 20)
    assert r.expected_runs == pytest.approx(20.8, abs=1e-12)
    assert r.sd_runs == pytest.approx(3.0894, abs=1e-4)
    assert r.z == pytest.approx(-0.2589, abs=1e-4)
    assert r.p_value == pytest.approx(0.796, abs=1e-3)


def test_runs_test_about_the_median_by_hand():
    """60 values, 30 above and 30 below the median, in 22 runs (11 of each sign, lengths
    3,3,3,3,3,3,3,3,2,2,2). By hand: E[R] = 2*30*30/60 + 1 = 31, Var[R] = 2*900*(1800 - 60)
    / (3600 * 59) = 14.7458, sd 3.8400, z = (22 - 31)/3.84 = -2.3437, p = 2 Phi(-2.3437)
    = 0.0191. With an odd n the median itself is a sample value, equal to the median, and
    dropped."""
    lengths = [3] * 8 + [2] * 3
    seq, k = [], 0
    for i in range(22):                       # runs alternate: above, below, above, ...
        sign = 1.0 if i % 2 == 0 else -1.0
        for _ in range(lengths[i // 2]):
            k += 1
            seq.append(sign * (100.0 + k))    # distinct values; the median (0) is none of them
    assert len(seq) == 60
    r = runs_test(seq)
    assert (r.n_above, r.n_below, r.runs) == (30, 30, 22)
    assert r.expected_runs == 31.0
    assert r.sd_runs ** 2 == pytest.approx(2 * 900 * 1740 / (3600 * 59), abs=1e-12)
    assert r.z == pytest.approx(-2.3437, abs=1e-4)
    assert r.p_value == pytest.approx(0.0191, abs=1e-4)
    odd = runs_test([1.0, 5.0, 2.0, 4.0, 3.0])     # the median 3 is dropped: - + - +, 4 runs
    assert (odd.n_above, odd.n_below, odd.runs) == (2, 2, 4)


def test_table2_tests_and_the_papers_p_values():
    """Shapiro-Wilk on Shapiro and Wilk's (1965, Sec. 4) example, the weights of 11 men
    (148 ... 236 lb): the paper gives W = 0.79, significant at 1 %. The t-test by hand on
    1, 2, 3, 4, 10 against 2: t = (4 - 2)/(3.5355/sqrt 5) = 1.2649, 4 degrees of freedom."""
    weights = [148, 154, 158, 160, 161, 162, 166, 170, 182, 195, 236]
    t = table2(weights, "T4", reference=170.0).set_index("test")
    assert t.loc["shapiro_wilk", "statistic"] == pytest.approx(0.79, abs=0.005)
    assert t.loc["shapiro_wilk", "p_value"] < 0.01
    assert t.loc["shapiro_wilk", "paper_p_value"] == 0.0001 and t.loc["runs", "paper_p_value"] == 0.0001
    t = table2([1, 2, 3, 4, 10], "T1", reference=2.0).set_index("test")
    assert t.loc["mean", "statistic"] == pytest.approx(2.0 / (math.sqrt(12.5) / math.sqrt(5.0)), abs=1e-12)
    assert t.loc["mean", "p_value"] == pytest.approx(2 * sps.t.sf(1.2649111, 4), abs=1e-6)
    # T3's default reference is the paper's mean, 4.61 m; a trajectory without one runs no mean test
    assert table2([4.0, 4.5, 5.0], "T3").set_index("test").loc["mean", "note"] == "reference 4.61 m"
    assert math.isnan(table2([1.0, 2.0, 3.0], "T1").set_index("test").loc["mean", "p_value"])


# ---------------------------------------------------------------------------------------
# the results store

def test_run_id_is_the_parameters_not_their_order():
    a = normalise_params({"trajectory": "T3", "seed": 4, "config": {"x": {"a": 1, "b": 2}}})
    b = normalise_params({"config": {"x": {"b": 2, "a": 1}}, "seed": 4, "trajectory": "T3"})
    assert run_id(a) == run_id(b)
    assert run_id(a) != run_id(dict(a, seed=5)) != run_id(dict(a, noise_scale=2.0))
    assert normalise_params({"seed": np.int64(3)})["seed"] == 3
    with pytest.raises(Exception, match="unknown key 'sede'"):
        normalise_params({"sede": 3})


def test_store_appends_reads_back_and_refuses_a_second_writer(tmp_path):
    store = RunStore(tmp_path / "r")
    p = normalise_params({"trajectory": "T3", "seed": 1})
    with store:
        store.append(p, fake_run(p))
        store.append(p, fake_run(p))              # the same run again is not written twice
        other = RunStore(tmp_path / "r")
        with pytest.raises(InputError, match="another slam stats/sweep"):
            other.lock()
    assert (tmp_path / "r" / "runs.jsonl").read_text().count("\n") == 1
    again = RunStore(tmp_path / "r")
    assert len(again) == 1 and again.get(run_id(p))["metrics"]["rmse_m"] == fake_metrics(p)["rmse_m"]


@pytest.mark.parametrize("damage", ["garbage line", "torn last line", "tampered params", "duplicate"])
def test_a_corrupt_results_file_is_named_and_never_overwritten(tmp_path, damage, capsys):
    out = tmp_path / "r"
    run_stats("T3", 3, out, workers=0, run=fake_run, progress=False)
    path = out / "runs.jsonl"
    lines = path.read_bytes().splitlines(keepends=True)
    if damage == "garbage line":
        data = lines[0] + b"not json\n" + b"".join(lines[1:])
    elif damage == "torn last line":
        data = b"".join(lines) + lines[0][:40]
    elif damage == "tampered params":
        rec = json.loads(lines[1])
        rec["params"]["seed"] = 99
        data = lines[0] + json.dumps(rec).encode() + b"\n" + lines[2]
    else:
        data = b"".join(lines) + lines[1]
    path.write_bytes(data)
    rc = main(["stats", "-t", "T3", "--runs", "5", "--out", str(out), "--workers", "0", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("slam: error: ") and "Traceback" not in err
    assert "corrupt results file" in err and "runs.jsonl:" in err
    assert path.read_bytes() == data                   # left exactly as it was


def test_runs_parquet_has_one_row_per_run_with_the_parameters(tmp_path):
    run_stats("T3", 4, tmp_path / "r", workers=0, run=fake_run, progress=False,
              config={"pose_cells_xyz": {"exc_current_a": 4e-6}})
    df = pd.read_parquet(tmp_path / "r" / "runs.parquet")
    assert sorted(df["seed"]) == [0, 1, 2, 3] and df["run_id"].is_unique
    for col in ("rmse_m", "odometry_rmse_m", "loop_closures", "experiences", "wall_time_s",
                "param.config.pose_cells_xyz.exc_current_a", "param.noise_scale", "param.flight_fraction"):
        assert col in df.columns, col
    assert (df["param.config.pose_cells_xyz.exc_current_a"] == 4e-6).all()
    assert math.isnan(df["energy_j.memristive-paper"].iloc[0])     # a fake run has no counters


# ---------------------------------------------------------------------------------------
# Dask against serial, on a real flight

TINY = {"pose_cells_xyz": {"kernel": "reference", "shape": [8, 8, 8], "kernel_radius_cells": 2},
        "pose_cells_yaw": {"kernel": "reference", "shape": [8, 8, 12], "kernel_radius_cells": 2}}
TINY_SIM = {"camera": {"width_px": 32, "height_px": 24}, "down_camera": {"width_px": 32, "height_px": 24}}


@pytest.fixture()
def tiny_flight(tmp_path) -> Path:
    """2 s: accelerate along x at 0.5 m/s^2 at 1 m, yawing at 0.1 rad/s."""
    t = [0.1 * k for k in range(21)]
    f = tmp_path / "tiny.tum"
    f.write_text("\n".join(f"{tk!r} {0.25 * tk * tk!r} 0.0 1.0 0 0 {math.sin(0.05 * tk)!r} {math.cos(0.05 * tk)!r}"
                           for tk in t) + "\n")
    return f


def test_two_worker_cluster_gives_the_serial_results_run_for_run(tmp_path, tiny_flight):
    """4 repetitions of a real (tiny) flight on a 2-worker LocalCluster and serially in
    this process: every metric and every counter equal, run for run (a run is a pure
    function of its parameters; only the wall time differs)."""
    cfg = {**TINY, "simulation": TINY_SIM}
    par = run_stats(str(tiny_flight), 4, tmp_path / "dask", workers=2, config=cfg, progress=False)
    ser = run_stats(str(tiny_flight), 4, tmp_path / "serial", workers=0, config=cfg, progress=False)
    assert par.new_runs == ser.new_runs == 4
    by_seed = lambda recs: {r["params"]["seed"]: r for r in recs}  # noqa: E731
    a, b = by_seed(par.records), by_seed(ser.records)
    assert sorted(a) == sorted(b) == [0, 1, 2, 3]
    timing = {"wall_time_s", "real_time_factor"}
    for seed in a:
        assert a[seed]["run_id"] == b[seed]["run_id"]
        ma = {k: v for k, v in a[seed]["metrics"].items() if k not in timing}
        mb = {k: v for k, v in b[seed]["metrics"].items() if k not in timing}
        assert ma == mb
        assert a[seed]["counters"] == b[seed]["counters"]
    assert len({r["metrics"]["rmse_m"] for r in par.records}) == 4      # the seeds do differ
    assert par.table1.equals(ser.table1)


# ---------------------------------------------------------------------------------------
# killed and failed sweeps

def test_a_failed_sweep_resumes_without_losing_or_duplicating_runs(tmp_path):
    """Two runs of eight raise on a 2-worker cluster; the six others are recorded, and
    the same command again runs exactly the two and leaves the six lines as they were."""
    out = tmp_path / "r"
    with pytest.raises(RunsFailed, match="2 of 8 runs failed .*worker lost on seed"):
        run_stats("T3", 8, out, workers=2, run=failing_run({2, 5}), progress=False)
    first = (out / "runs.jsonl").read_bytes()
    assert first.count(b"\n") == 6
    assert sorted(json.loads(x)["params"]["seed"] for x in first.splitlines()) == [0, 1, 3, 4, 6, 7]
    assert len(pd.read_parquet(out / "runs.parquet")) == 6          # runs.parquet has every finished run
    again = run_stats("T3", 8, out, workers=2, run=fake_run, progress=False)
    assert (again.new_runs, again.skipped_runs) == (2, 6)
    data = (out / "runs.jsonl").read_bytes()
    assert data.startswith(first)
    seeds = [json.loads(x)["params"]["seed"] for x in data.splitlines()]
    assert sorted(seeds) == list(range(8))
    assert len(pd.read_parquet(out / "runs.parquet")) == 8


def test_a_killed_sweep_loses_no_finished_run(tmp_path):
    """SIGKILL of a sweep in the middle: every run recorded before the kill is kept (each
    line is fsync'ed as its run finishes), the rerun completes the rest, no run twice."""
    out = tmp_path / "r"
    script = tmp_path / "sweep.py"
    script.write_text(textwrap.dedent(f"""
        import time
        from slam.stats import run_stats
        def slow(params):
            time.sleep(0.2)
            return {{"metrics": {{"rmse_m": 1.0 + params["seed"], "odometry_rmse_m": 1.0,
                                 "loop_closures": 0, "experiences": 1, "wall_time_s": 0.2}}}}
        run_stats("T3", 30, {str(out)!r}, workers=0, run=slow, progress=False)
    """))
    proc = subprocess.Popen([sys.executable, str(script)])
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            path = out / "runs.jsonl"
            if path.exists() and path.read_bytes().count(b"\n") >= 3:
                break
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    before = (out / "runs.jsonl").read_bytes()
    n_before = before.count(b"\n")
    assert 3 <= n_before < 30
    RunStore(out)                       # what the kill left reads back as a valid store
    again = run_stats("T3", 30, out, workers=0, run=lambda p: {"metrics": {
        "rmse_m": 1.0 + p["seed"], "odometry_rmse_m": 1.0, "loop_closures": 0, "experiences": 1,
        "wall_time_s": 0.0}}, progress=False)
    assert (again.new_runs, again.skipped_runs) == (30 - n_before, n_before)
    data = (out / "runs.jsonl").read_bytes()
    assert data.startswith(before)
    seeds = [json.loads(x)["params"]["seed"] for x in data.splitlines()]
    assert sorted(seeds) == list(range(30))


# ---------------------------------------------------------------------------------------
# bad input at the command line

def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    cases = [
        (["stats", "-t", "T3", "--runs", "0", "--out", str(tmp_path / "a")], "--runs must be an integer >= 1"),
        (["stats", "-t", "T3", "--runs", "2", "--out", str(tmp_path / "b"), "--scheduler", "tcp://127.0.0.1:9",
          "--connect-timeout-s", "1"], "cannot reach the Dask scheduler at tcp://127.0.0.1:9"),
        (["stats", "-t", "T9", "--runs", "2", "--out", str(tmp_path / "c"), "--workers", "0"], "unknown trajectory"),
        (["stats", "-t", "T3", "--runs", "2", "--out", str(tmp_path / "no" / "d")], "does not exist"),
        (["sweep", "-a", "pose_cells_xyz.no_such_key", "-v", "1,2", "--seeds", "1", "-t", "T3",
          "--out", str(tmp_path / "e"), "--workers", "0"], "unknown key 'no_such_key'"),
        (["sweep", "-a", "nonsense", "-v", "1", "--seeds", "1", "-t", "T3", "--out", str(tmp_path / "f")],
         "expected TABLE.KEY"),
        (["sweep", "-a", "noise_scale", "-v", "1,x y", "--seeds", "1", "-t", "T3", "--out", str(tmp_path / "g")],
         "cannot read"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("slam: error: "), err
        assert message in err and "Traceback" not in err, err
    assert not (tmp_path / "a").exists()     # nothing is created for a refused command


def test_stats_cli_prints_the_tables_and_resumes(tmp_path, monkeypatch, capsys):
    import slam.runs

    monkeypatch.setattr(slam.runs, "run_one", fake_run)     # the seam, for the command line
    out = tmp_path / "s"
    assert main(["stats", "-t", "T4", "--runs", "5", "--out", str(out), "--workers", "0", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "T4: 5 runs (5 new, 0 already in" in printed and "Shapiro-Wilk" in printed
    for name in ("runs.jsonl", "runs.parquet", "table1.csv", "table2.csv", "boxplot.png"):
        assert (out / name).is_file()
    t1 = pd.read_csv(out / "table1.csv").set_index("statistic")
    rmse = [fake_metrics(normalise_params({"trajectory": "T4", "seed": s}))["rmse_m"] for s in range(5)]
    assert t1.loc["mean", "value"] == pytest.approx(np.mean(rmse)) and t1.loc["mean", "paper"] == 1.03
    assert main(["stats", "-t", "T4", "--runs", "7", "--out", str(out), "--workers", "0", "--no-progress"]) == 0
    assert "T4: 7 runs (2 new, 5 already in" in capsys.readouterr().out


# ---------------------------------------------------------------------------------------
# sweeps

def test_sweep_marks_where_the_slam_breaks(tmp_path):
    """The fake's median RMSE is 0.6 (1 + s^2) at noise scale s; the nominal (s = 1) is 1.2,
    so the median exceeds twice that (2.4) first at s = 2 (3.0), not at 1.5 (1.95)."""
    r = run_sweep("noise_scale", "0,0.5,1,1.5,2,4", 3, "T3", tmp_path / "w", workers=0, run=fake_run,
                  progress=False)
    t = r.table.set_index("value")
    assert t.loc[1.0, "nominal"] and t.attrs["nominal_rmse_median_m"] == pytest.approx(1.2)
    assert list(t["broken"]) == [False, False, False, False, True, True]
    assert r.breaks == [2.0] and r.nominal_value == 1.0
    assert t.loc[2.0, "loop_closures_mean"] == 0 and t.loc[0.5, "loop_closures_mean"] == 1
    assert (tmp_path / "w" / "sweep_noise_scale.png").is_file()
    csv = pd.read_csv(tmp_path / "w" / "sweep_noise_scale.csv")
    assert list(csv["broken"]) == [False, False, False, False, True, True]
    # the same sweep again runs nothing; a second axis in the same folder reuses the nominal runs
    assert run_sweep("noise_scale", "0,0.5,1,1.5,2,4", 3, "T3", tmp_path / "w", workers=0, run=fake_run,
                     progress=False).new_runs == 0
    from slam.pose_cells import PoseCellParams

    nominal = PoseCellParams().exc_current_a       # the default: its runs are the nominal runs
    values = sorted({nominal / 4, nominal, nominal * 2})
    r2 = run_sweep("pose_cells_xyz.exc_current_a", ",".join(f"{v!r}" for v in values), 3, "T3", tmp_path / "w",
                   workers=0, run=fake_run, progress=False)
    assert (r2.new_runs, r2.skipped_runs) == (6, 3)
    assert r2.breaks == [values[0]] and r2.nominal_value == nominal


def test_sweep_energy_comes_from_the_counters(tmp_path):
    from hwsim import RunCounters, energy_report, load_profile
    from hwsim import NetworkCounters

    def run_with_counters(params):
        n = 1000 * (1 + params["seed"])
        counters = RunCounters(2.0, {"net": NetworkCounters(n_tiles=4, steps=2000, n_neurons=512,
                                                            row_activations=n, cell_reads=10 * n,
                                                            column_integrations=n, synaptic_events=10 * n,
                                                            output_spikes=n, read_conductance_s=1e-3 * n,
                                                            neuron_c_f=0.9e-6, neuron_source_j=1e-6 * n)})
        return {"metrics": fake_metrics(params), "counters": counters.to_dict()}

    r = run_sweep("flight_fraction", "0.5,1", 2, "T3", tmp_path / "w", workers=0, run=run_with_counters,
                  profiles=["memristive-scaled"], progress=False)
    from hwsim import counters_from_dict

    expected = [energy_report(counters_from_dict(run_with_counters(normalise_params({"seed": s}))["counters"]),
                              load_profile("memristive-scaled")).total_energy_j for s in (0, 1)]
    assert r.table["energy_median_j.memristive-scaled"].iloc[0] == pytest.approx(np.median(expected), rel=1e-12)


def test_axis_names_and_values():
    assert parse_axis("noise_scale").kind == "dataset"
    assert parse_axis("crossbar.stuck_on_rate").path == ("crossbar", "stuck_on_rate")   # generic over tables
    assert parse_axis("simulation.gps.position_drift_m").kind == "simulation"
    with pytest.raises(InputError):
        parse_axis("a.b.c")
    assert parse_values('0.1,2,true,"exact",euler,[1,2,3]') == [0.1, 2, True, "exact", "euler", [1, 2, 3]]
    with pytest.raises(InputError, match="twice"):
        parse_values("1,1")
    assert find_breaks([0.5, 1, 2, 4], [True, False, True, True], 1) == [0.5, 2]
    assert find_breaks(["a", "b", "c"], [False, False, True], "a") == ["c"]


def test_simulation_axis_applies_a_number_to_a_vector(tmp_path):
    seen = []

    def spy(params):
        seen.append(params["simulation"])
        return fake_run(params)

    run_sweep("simulation.gps.position_drift_m", "0,5", 1, "T3", tmp_path / "w", workers=0, run=spy, progress=False)
    assert {"gps": {"position_drift_m": [0, 0, 0]}} in seen
    assert {} in seen          # 5 m is Hector's default: the nominal run carries no override


# ---------------------------------------------------------------------------------------
# dataset-level axes on a real (tiny) flight

def test_noise_scale_and_flight_fraction():
    from slam.datasets import SimulationConfig, simulate
    from slam.world import CameraParams

    sim = SimulationConfig()
    half = scale_sensor_noise(sim, 0.5)
    assert half.imu.accel_noise_m_s2 == (0.175, 0.175, 0.15) and half.gps.position_drift_m == (2.5, 2.5, 2.5)
    assert half.gps.velocity_noise_m_s == (0.025,) * 3 and half.imu.gyro_drift_rad_s == (0.05,) * 3
    assert half.imu.gyro_drift_frequency_hz == sim.imu.gyro_drift_frequency_hz and half.imu.rate_hz == 100.0
    ds = simulate("T1", 2, SimulationConfig(camera=CameraParams(width_px=8, height_px=6)))
    cut = first_fraction(ds, 0.25)
    t_cut = ds.t_s[0] + 0.25 * (ds.t_s[-1] - ds.t_s[0])
    assert cut.t_s[-1] <= t_cut + 1e-9 < ds.t_s[len(cut)]
    n = len(cut)
    assert np.array_equal(cut.frames, ds.frames[:n]) and np.array_equal(cut.position_xyz_m, ds.position_xyz_m[:n])
    k = cut.imu.t_s.size
    assert np.array_equal(cut.imu.accel_m_s2, ds.imu.accel_m_s2[:k]) and cut.imu.t_s[-1] <= t_cut + 1e-9
    assert cut.gps.t_s[-1] <= t_cut + 1e-9 and cut.ground_truth.t_s[-1] <= t_cut + 1e-9
    # the altimeter too: the default visual-inertial odometry needs it (the cut once dropped it)
    assert ds.altimeter is not None and cut.altimeter is not None
    j = cut.altimeter.t_s.size
    assert 0 < j < ds.altimeter.t_s.size and cut.altimeter.t_s[-1] <= t_cut + 1e-9
    assert np.array_equal(cut.altimeter.height_m, ds.altimeter.height_m[:j], equal_nan=True)
    assert first_fraction(ds, 1.0) is ds


def test_run_one_is_a_pure_function_of_its_parameters(tiny_flight):
    p = {"trajectory": str(tiny_flight), "seed": 1, "config": TINY, "simulation": TINY_SIM}
    a, b = run_one(p), run_one(p)
    for r in (a, b):
        r["metrics"].pop("wall_time_s")
        r["metrics"].pop("real_time_factor")
    assert a == b
    assert {"rmse_m", "odometry_rmse_m", "loop_closures", "experiences"} <= set(a["metrics"])
    assert "networks" in a["counters"]


def test_a_silent_network_is_a_result_not_a_failure(tiny_flight, tmp_path):
    """run_one records a run whose pose cells fall silent (no RMSE, which network and when)
    instead of failing the sweep; slam stats leaves such runs out of the tables and counts
    them; a sweep counts them as infinitely wrong, so a value where they are the majority
    breaks. Ablation: the same tiny flight with working cells has an RMSE."""
    from slam.runs import finite_rmse, run_one, silent_record

    silent_cfg = {**TINY, "pose_cells_xyz": {**TINY.get("pose_cells_xyz", {}), "exc_current_a": 1e-15,
                                             "bias_a": 0.0}}
    rec = run_one({"trajectory": str(tiny_flight), "seed": 1, "config": silent_cfg, "simulation": TINY_SIM})
    assert rec["metrics"]["rmse_m"] is None and rec["counters"] is None
    assert rec["metrics"]["network_silent"].startswith("pose_cells_xyz: ")
    ok = run_one({"trajectory": str(tiny_flight), "seed": 1, "config": TINY, "simulation": TINY_SIM})
    assert isinstance(ok["metrics"]["rmse_m"], float) and "network_silent" not in ok["metrics"]
    assert finite_rmse([rec, ok]) == ([ok["metrics"]["rmse_m"]], 1)

    def sometimes_silent(params):
        if params["seed"] % 3 == 0:
            return silent_record(params, "pose_cells_yaw: the network fell silent")
        return fake_run(params)

    r = run_stats("T3", 6, tmp_path / "s", workers=0, run=sometimes_silent, progress=False)
    assert r.silent_runs == 2
    t1 = r.table1.set_index("statistic")["value"]
    kept = [fake_metrics({"seed": s, "noise_scale": 1.0, "config": {}})["rmse_m"] for s in (1, 2, 4, 5)]
    assert t1["max"] == pytest.approx(max(kept)) and t1["mean"] == pytest.approx(np.mean(kept))

    def silent_when_noisy(params):
        if params["noise_scale"] >= 4:
            return silent_record(params, "pose_cells_xyz: the network fell silent")
        return fake_run(params)

    w = run_sweep("noise_scale", "1,4", 3, "T3", tmp_path / "w", workers=0, run=silent_when_noisy, progress=False)
    t = w.table.set_index("value")
    assert t.loc[4.0, "silent"] == 3 and t.loc[1.0, "silent"] == 0
    assert t.loc[4.0, "broken"] and not t.loc[1.0, "broken"] and w.breaks == [4.0]
    assert (tmp_path / "w" / "sweep_noise_scale.png").is_file()


def test_sweep_and_stats_tables_have_the_pose_cell_metrics(tmp_path):
    """The sweep's table gives each pose-cell metric's median over a value's runs, NaN where
    no run has one (a run without closures has no precision: None in its metrics); the stats'
    runs.parquet has them per run (docs/design.md#pose-cell-metrics)."""
    from slam.sweep import POSE_CELL_COLUMNS

    def run(params):
        m = fake_metrics(params)
        closes = params["noise_scale"] < 2
        m.update({key: 0.1 * (1 + params["seed"]) for key in POSE_CELL_COLUMNS},
                 closure_precision=1.0 - 0.25 * params["seed"] if closes else None, hover_drift_cells_per_min=None)
        return {"metrics": m}

    t = run_sweep("noise_scale", "1,2", 3, "T3", tmp_path / "w", workers=0, run=run, progress=False).table
    t = t.set_index("value")
    assert t.loc[1.0, "closure_precision_median"] == pytest.approx(0.75)       # seeds 0, 1, 2: 1, 0.75, 0.5
    assert math.isnan(t.loc[2.0, "closure_precision_median"])
    assert t.loc[2.0, "packet_error_p95_cells_median"] == pytest.approx(0.2)
    assert t["hover_drift_cells_per_min_median"].isna().all()
    csv = pd.read_csv(tmp_path / "w" / "sweep_noise_scale.csv")
    assert {f"{key}_median" for key in POSE_CELL_COLUMNS} <= set(csv.columns)
    run_stats("T3", 2, tmp_path / "s", workers=0, run=run, progress=False)
    df = pd.read_parquet(tmp_path / "s" / "runs.parquet")
    assert df["closure_precision"].tolist() == [1.0, 0.75] and df["closure_recall"].tolist() == [0.1, 0.2]


def test_sweep_breaks_where_closures_turn_false_or_are_lost():
    """broken_by: each criterion alone breaks a value, and its ablation (the same row with
    that metric back at the nominal's) does not; a value without closures has no precision
    to break, but its recall (0) breaks against a nominal that recalled."""
    from slam.sweep import broken_by

    nominal = {"rmse_median_m": 1.0, "closure_precision_median": 1.0, "closure_recall_median": 0.8}
    assert broken_by(dict(nominal), nominal) == []
    assert broken_by(dict(nominal, rmse_median_m=2.01), nominal) == ["rmse"]
    assert broken_by(dict(nominal, rmse_median_m=1.6), nominal, break_factor=1.5) == ["rmse"]
    assert broken_by(dict(nominal, rmse_median_m=1.4), nominal, break_factor=1.5) == []
    assert broken_by(dict(nominal, rmse_median_m=math.inf), nominal) == ["rmse"]        # all silent
    assert broken_by(dict(nominal, closure_precision_median=0.79), nominal) == ["precision"]
    assert broken_by(dict(nominal, closure_precision_median=0.8), nominal) == []
    assert broken_by(dict(nominal, closure_recall_median=0.39), nominal) == ["recall"]
    assert broken_by(dict(nominal, closure_recall_median=0.4), nominal) == []
    no_closure = dict(nominal, closure_precision_median=math.nan, closure_recall_median=0.0)
    assert broken_by(no_closure, nominal) == ["recall"]
    # a flight without true revisits (nominal recall NaN or 0) cannot break on recall
    assert broken_by(no_closure, dict(nominal, closure_recall_median=math.nan)) == []
    assert broken_by(dict(nominal, rmse_median_m=3.0, closure_precision_median=0.5), nominal) == ["rmse", "precision"]
