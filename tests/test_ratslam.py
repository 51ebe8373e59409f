"""The Rat-SLAM loop and `slam run`: outputs, evo agreement, determinism, bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from slam.datasets import simulate
from slam.ratslam import RatSlamConfig, config_from_mapping, rmse_m, run_ratslam, write_run
from slam.trajectories import write_tum
from hwsim.errors import ParameterError
from hwsim.energy import load_counters


@pytest.fixture(scope="module")
def short_flight(tmp_path_factory):
    """A 6 s flight: 4 m forward with a 45 degree turn and a 1 m climb, as a TUM file."""
    t = np.linspace(0.0, 6.0, 61)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 6.0)  # smooth 0 -> 1
    xyz = np.stack([4.0 * s, 1.0 * s**2, 1.0 + 1.0 * s], axis=1)
    yaw = np.pi / 4 * s
    path = tmp_path_factory.mktemp("flight") / "short.tum"
    write_tum(path, t, xyz, yaw)
    return path


@pytest.fixture(scope="module")
def short_run(short_flight, tmp_path_factory):
    ds = simulate(str(short_flight), seed=0, progress=False)
    res = run_ratslam(ds)
    out = write_run(res, tmp_path_factory.mktemp("run") / "out")
    return ds, res, out


def test_outputs_are_written(short_run):
    _, res, out = short_run
    names = sorted(p.name for p in out.iterdir())
    assert names == ["counters.json", "estimate.tum", "experience_links.csv", "experience_map.csv",
                     "groundtruth.tum", "metrics.json", "odometry.tum", "trajectory.png"]
    m = json.loads((out / "metrics.json").read_text())
    for key in ("rmse_m", "odometry_rmse_m", "loop_closures", "experiences", "frames", "flight_time_s",
                "wall_time_s"):
        assert key in m
    assert m["frames"] == 61 and m["experiences"] >= 1
    # counters are what `hwsim report` reads: both networks, neuron steps at dt = 1 ms
    c = load_counters(out / "counters.json")
    assert set(c.networks) == {"pose_cells_xyz", "pose_cells_yaw"}
    assert c.networks["pose_cells_xyz"].steps == m["neuron_steps"] == 200 + 6000  # settling + 60 frames
    assert c.total("output_spikes") == m["spikes"] > 0


def test_rmse_equals_evo_without_alignment(short_run):
    evo_file = pytest.importorskip("evo.tools.file_interface")
    from evo.core import metrics, sync

    _, _, out = short_run
    ref = evo_file.read_tum_trajectory_file(str(out / "groundtruth.tum"))
    est = evo_file.read_tum_trajectory_file(str(out / "estimate.tum"))
    ref, est = sync.associate_trajectories(ref, est)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    m = json.loads((out / "metrics.json").read_text())
    assert abs(ape.get_statistic(metrics.StatisticsType.rmse) - m["rmse_m"]) < 1e-6


def test_estimate_tracks_the_short_flight(short_run):
    ds, res, _ = short_run
    # no revisit: the estimate is the odometry chained through experiences; Hector noise
    # (0.05 m/s on the velocities) over 6 s leaves a few centimetres
    assert res.metrics["rmse_m"] < 0.2
    assert rmse_m(ds.position_xyz_m, res.estimate_xyz_m) == pytest.approx(res.metrics["rmse_m"])


def test_run_is_deterministic(short_flight):
    a = run_ratslam(simulate(str(short_flight), seed=1, progress=False))
    b = run_ratslam(simulate(str(short_flight), seed=1, progress=False))
    assert np.array_equal(a.estimate_xyz_m, b.estimate_xyz_m)
    assert a.metrics["spikes"] == b.metrics["spikes"]
    assert a.counters.to_dict() == b.counters.to_dict()


def test_config_keys_are_checked():
    with pytest.raises(ParameterError, match="unknown table \\[pose_cell\\]"):
        config_from_mapping({"pose_cell": {}})
    with pytest.raises(ParameterError, match="unknown key 'sigma'"):
        config_from_mapping({"pose_cells_xyz": {"sigma": 1.0}})
    cfg = config_from_mapping({"pose_cells_yaw": {"bias_a": 0.9e-6}})
    assert cfg.pose_cells_yaw.shape == RatSlamConfig().pose_cells_yaw.shape and cfg.pose_cells_yaw.bias_a == 0.9e-6


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "slam.cli", *args], capture_output=True, text=True, timeout=600,
                          env=dict(os.environ))


@pytest.mark.parametrize("make_args, word", [
    (lambda d: ["run", "--trajectory", "T9", "--out", str(d / "o")], "unknown trajectory"),
    (lambda d: ["run", "--dataset", str(d / "missing"), "--out", str(d / "o")], "missing"),
    (lambda d: ["run", "--trajectory", "T1", "--config", str(d / "bad.toml"), "--out", str(d / "o")], "unknown key"),
])
def test_bad_input_is_one_line(tmp_path, make_args, word):
    (tmp_path / "bad.toml").write_text("[ratslam]\ncell_size = 2.0\n")
    proc = _run_cli(*make_args(tmp_path))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("slam: error:") and word in lines[0], proc.stderr
    assert not (tmp_path / "o").exists()
