"""The Rat-SLAM loop and `slam run`: outputs, evo agreement, determinism, bad input."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from slam.datasets import SimulationConfig, simulate
from slam.errors import InputError
from slam.local_view import LocalViewParams
from slam.ratslam import RatSlamConfig, config_from_mapping, rmse_m, run_ratslam, write_run
from slam.trajectories import write_tum
from slam.world import DOWN_CAMERA
from hwsim.errors import ParameterError
from hwsim.energy import load_counters

WITH_DOWN_CAMERA = SimulationConfig(down_camera=replace(DOWN_CAMERA, enabled=True))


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
    assert m["view_camera"] == "front"    # no down frames recorded: the front camera's views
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


def _polygon_flight(corners_xy, z_m, leg_s=3.0, turn_s=2.0, hover_s=1.0, rate_hz=100.0):
    """Hover, fly straight legs through the corners at z_m turning on the spot at each, hover.

    Each leg and turn is a minimum-jerk move; returns (t, xyz, yaw) for a TUM file.
    """
    pts = np.asarray(corners_xy, dtype=float)
    heads = np.unwrap([math.atan2(b[1] - a[1], b[0] - a[0]) for a, b in zip(pts[:-1], pts[1:])])
    keys = [(0.0, pts[0], heads[0]), (hover_s, pts[0], heads[0])]
    for k, head in enumerate(heads):
        if k:
            keys.append((keys[-1][0] + turn_s, pts[k], head))
        keys.append((keys[-1][0] + leg_s, pts[k + 1], head))
    keys.append((keys[-1][0] + hover_s, pts[-1], heads[-1]))
    t = np.arange(0.0, keys[-1][0] + 1e-9, 1.0 / rate_hz)
    xyz, yaw = np.full((t.size, 3), float(z_m)), np.empty(t.size)
    for (ta, pa, ya), (tb, pb, yb) in zip(keys[:-1], keys[1:]):
        m = (t >= ta) & (t <= tb)
        u = (t[m] - ta) / (tb - ta)
        u = u**3 * (10 - 15 * u + 6 * u**2)
        xyz[m, :2] = pa + (pb - pa) * u[:, None]
        yaw[m] = ya + (yb - ya) * u
    return t, xyz, yaw


@pytest.fixture(scope="module")
def triangle_runs(tmp_path_factory):
    """Two 15 s flights at 4 m with the down camera, both leaving (0, 0) facing +x.

    "home" flies a triangle (24 m) back to (0, 0) and hovers there facing -120 degrees;
    "look-alike" flies one (21 m) to (0, 4): one ground tile of the repetitive world
    (4 m) from the start, where the ground below looks the same as at the start.
    """
    out = {}
    for name, corners in [("home", [(0, 0), (8, 0), (4, 7), (0, 0)]),
                          ("look-alike", [(0, 0), (8, 0), (4, 7), (0, 4)])]:
        path = tmp_path_factory.mktemp("triangle") / f"{name}.tum"
        write_tum(path, *_polygon_flight(corners, 4.0))
        ds = simulate(str(path), seed=0, config=WITH_DOWN_CAMERA)
        out[name] = (ds, run_ratslam(ds))
    return out


def test_revisit_with_the_same_view_closes_a_loop(triangle_runs):
    ds, res = triangle_runs["home"]
    m = res.metrics
    end_err = float(np.linalg.norm(res.estimate_xyz_m[-1] - ds.position_xyz_m[-1]))
    odo_err = float(np.linalg.norm(res.odometry_xyz_m[-1] - ds.position_xyz_m[-1]))
    print(f"home: {m['loop_closures']} loop closure(s), {m['experiences']} experiences, {m['view_templates']} "
          f"templates; end error {end_err:.3f} m (odometry {odo_err:.3f} m); RMSE {m['rmse_m']:.3f} m "
          f"(odometry {m['odometry_rmse_m']:.3f} m)")
    assert m["view_camera"] == "down"
    # home facing 120 degrees away from the departure: the front camera could not close this
    assert m["loop_closures"] >= 1
    # the closure puts the estimate back on the launch experiences (anchored at the known
    # launch pose); only the last second's hover odometry adds to their error
    assert end_err < 0.1
    assert m["rmse_m"] <= m["odometry_rmse_m"]


def test_look_alike_place_elsewhere_closes_no_loop(triangle_runs):
    ds, res = triangle_runs["look-alike"]
    m = res.metrics
    views = res.experience_map.view_ids
    print(f"look-alike: {m['loop_closures']} loop closures; views of the first experiences "
          f"{views[:3].tolist()}, of the last {views[-3:].tolist()}")
    # the view does take the place 4 m away for the start (else this proves nothing) ...
    assert set(views[-3:].tolist()) & set(views[:3].tolist())
    # ... but the packets are 4 cells away and the map 4 m: no match, no closure
    assert m["loop_closures"] == 0
    # and without a closure the estimate is the odometry (same samples, same trapezoid)
    assert abs(m["rmse_m"] - m["odometry_rmse_m"]) < 0.01


def test_down_view_without_down_frames_is_an_input_error(short_flight):
    ds = simulate(str(short_flight), seed=0, progress=False)
    cfg = RatSlamConfig(local_view=LocalViewParams(camera="down"))
    with pytest.raises(InputError, match="no down-camera frames") as exc:
        run_ratslam(ds, cfg)
    assert "\n" not in str(exc.value)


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


@pytest.mark.parametrize("camera_toml, expected", [(None, "down"), ('[local_view]\ncamera = "front"\n', "front")])
def test_slam_run_flies_with_the_camera_its_views_need(short_flight, tmp_path, camera_toml, expected):
    args = ["run", "--trajectory", str(short_flight), "--out", str(tmp_path / "o"), "--no-progress", "--no-plot"]
    if camera_toml is not None:
        (tmp_path / "front.toml").write_text(camera_toml)
        args += ["--config", str(tmp_path / "front.toml")]
    proc = _run_cli(*args)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert metrics["view_camera"] == expected


def test_overlapped_networks_give_the_same_run(short_flight):
    """run_ratslam's two-thread pipeline (the (x', y', z') network a frame behind on a worker)
    against the plain sequential loop: the same estimate, spikes, counters and energy."""
    ds = simulate(str(short_flight), seed=2, config=WITH_DOWN_CAMERA, progress=False)
    a = run_ratslam(ds, overlap=False)
    b = run_ratslam(ds, overlap=True)
    assert np.array_equal(a.estimate_xyz_m, b.estimate_xyz_m) and np.array_equal(a.estimate_yaw_rad, b.estimate_yaw_rad)
    assert a.metrics["spikes"] == b.metrics["spikes"] > 0
    assert a.counters.to_dict() == b.counters.to_dict()
