"""The Rat-SLAM loop and `slam run`: outputs, evo agreement, determinism, closures and their
ablations, silenced networks, bad input."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from slam.datasets import simulate
from slam.errors import InputError
from slam.local_view import LocalViewParams
from slam.odometry import OdometryParams
from slam.frame_source import FrameInput
from slam.loop import NetworkSilent, RatSlam
from slam.ratslam import run_ratslam
from slam.run_config import RatSlamConfig, RatSlamParams, ratslam_config_from_mapping, simulation_config_for
from slam.run_metrics import rmse_m
from slam.run_writer import write_run
from slam.trajectories import write_tum
from hwsim import counters_from_dict
from hwsim.support import ParameterError

#: what `slam run --trajectory` flies: the default odometry ("visual_inertial") needs the
#: downward camera and the altimeter
SIM = simulation_config_for()
#: a network whose cells cannot fire: no excitation to speak of, no bias (issue 10's config)
SILENT = {"exc_current_a": 1e-15, "bias_a": 0.0}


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
def short_dataset(short_flight):
    """The short flight simulated once (seed 0, the down camera and the altimeter)."""
    return simulate(str(short_flight), seed=0, config=SIM, progress=False)


@pytest.fixture(scope="module")
def short_run(short_dataset, tmp_path_factory):
    ds = short_dataset
    res = run_ratslam(ds)
    out = write_run(res, tmp_path_factory.mktemp("run") / "out")
    return ds, res, out


def test_outputs_are_written(short_run):
    _, res, out = short_run
    names = sorted(p.name for p in out.iterdir() if p.name != ".memslam")
    assert names == ["counters.json", "drift.csv", "drift.png", "estimate.tum", "experience_links.csv",
                     "experience_map.csv", "groundtruth.tum", "metrics.json", "odometry.tum", "trajectory.png"]
    m = json.loads((out / "metrics.json").read_text())
    for key in ("rmse_m", "odometry_rmse_m", "odometry_source", "loop_closures", "false_closures",
                "closure_true_distance_max_m", "experiences", "frames", "flight_time_s", "wall_time_s",
                "neuron_reset", "silent_steps", "split_frames", "memristor_drift", "views_injected",
                "views_learnt_here", "heading_corrections"):
        assert key in m, key
    assert m["frames"] == 61 and m["experiences"] >= 1
    assert m["odometry_source"] == "visual_inertial" and m["neuron_reset"] == "alternating"
    assert m["view_camera"] == "down"    # the flight recorded the down camera (the odometry needs it)
    # counters are what `hwsim report` reads: both networks, neuron steps at dt = 1 ms
    c = counters_from_dict(json.loads((out / "counters.json").read_text()))
    assert set(c.networks) == {"pose_cells_xyz", "pose_cells_yaw"}
    assert c.networks["pose_cells_xyz"].steps == m["neuron_steps"] == 200 + 6000  # settling + 60 frames
    # the crossbar counts a row once per step in which its cell fired (one read pulse); the
    # spike count also counts a second reset within a step
    assert 0 < c.total("output_spikes") <= m["spikes"]
    # one drift row per frame and network: M quantiles within the device's range
    rows = (out / "drift.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 61 and rows[0].startswith("t_s,pose_cells_xyz_m_q0_ohm,")
    head = rows[0].split(",")
    assert head[-2:] == ["pose_cells_xyz_spikes_per_step", "pose_cells_yaw_spikes_per_step"]
    # every frame after the first ran neuron steps and both packets spiked in them
    assert all(float(r.split(",")[-1]) > 0 and float(r.split(",")[-2]) > 0 for r in rows[2:])
    assert m["packet_rate_minutes"] == {"pose_cells_xyz": None, "pose_cells_yaw": None}   # a 6 s flight


def test_packet_rate_compares_the_first_and_the_last_minute():
    from slam.run_metrics import packet_rate_minutes

    t = np.arange(0.0, 180.0, 0.1)
    fading = np.where(t <= 60.0, 2.0, np.where(t > 120.0, 1.0, 1.5))
    drift = {"t_s": t, "pose_cells_xyz_spikes_per_step": fading,
             "pose_cells_yaw_spikes_per_step": np.full(t.size, 3.0)}
    r = packet_rate_minutes(drift)
    assert r["pose_cells_xyz"]["first_minute"] == pytest.approx(2.0)
    # the last minute (from 119.9 s) holds a sample or two of the middle level: 1 % of 600
    assert r["pose_cells_xyz"]["last_over_first"] == pytest.approx(0.5, rel=0.01)
    assert r["pose_cells_yaw"]["last_over_first"] == pytest.approx(1.0)


def test_rmse_equals_evo_without_alignment(short_run):
    # evo is a test dependency (pyproject.toml [test]): a missing install fails, not skips
    from evo.core import metrics, sync
    from evo.tools import file_interface as evo_file

    _, _, out = short_run
    ref = evo_file.read_tum_trajectory_file(str(out / "groundtruth.tum"))
    est = evo_file.read_tum_trajectory_file(str(out / "estimate.tum"))
    ref, est = sync.associate_trajectories(ref, est)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    m = json.loads((out / "metrics.json").read_text())
    # the TUM files keep 9 decimals of a metre (slam.trajectories.write_tum)
    assert abs(ape.get_statistic(metrics.StatisticsType.rmse) - m["rmse_m"]) < 1e-6


def test_estimate_tracks_the_short_flight(short_run):
    ds, res, _ = short_run
    # no revisit: the estimate is the visual-inertial odometry chained through experiences.
    # Its speed comes from the down camera's image motion (phase correlation, a fraction of
    # a pixel per frame: at 1-2 m a pixel of the 64 px down image is 2-4 cm) scaled by the
    # altimeter; 60 frames of a quarter-pixel error each leave well under 0.2 m
    assert res.metrics["rmse_m"] < 0.2
    assert rmse_m(ds.position_xyz_m, res.estimate_xyz_m) == pytest.approx(res.metrics["rmse_m"])
    # and the odometry does not read the ground truth: the estimate's error is not zero
    assert res.metrics["odometry_rmse_m"] > 0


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


def _triangle(tmp_path_factory, name):
    corners = {"home": [(0, 0), (8, 0), (4, 7), (0, 0)], "look-alike": [(0, 0), (8, 0), (4, 7), (0, 4)]}[name]
    path = tmp_path_factory.mktemp("triangle") / f"{name}.tum"
    write_tum(path, *_polygon_flight(corners, 4.0))
    return simulate(str(path), seed=0, config=SIM)


@pytest.fixture(scope="module")
def triangle_runs(tmp_path_factory):
    """Two 15 s flights at 4 m with the down camera, both leaving (0, 0) facing +x.

    "home" flies a triangle (24 m) back to (0, 0) and hovers there facing -120 degrees;
    "look-alike" flies one (21 m) to (0, 4): one ground tile of the repetitive world
    (4 m) from the start, where the ground below looks the same as at the start.
    """
    out = {}
    for name in ("home", "look-alike"):
        ds = _triangle(tmp_path_factory, name)
        out[name] = (ds, run_ratslam(ds))
    return out


def _end_error_m(ds, xyz):
    return float(np.linalg.norm(xyz[-1] - ds.position_xyz_m[-1]))


def test_revisit_with_the_same_view_closes_a_loop(triangle_runs):
    ds, res = triangle_runs["home"]
    m = res.metrics
    end_err, odo_err = _end_error_m(ds, res.estimate_xyz_m), _end_error_m(ds, res.odometry_xyz_m)
    print(f"home: {m['loop_closures']} loop closure(s), {m['experiences']} experiences, {m['view_templates']} "
          f"templates; end error {end_err:.3f} m (odometry {odo_err:.3f} m); RMSE {m['rmse_m']:.3f} m "
          f"(odometry {m['odometry_rmse_m']:.3f} m)")
    assert m["view_camera"] == "down"
    # home facing 120 degrees away from the departure: the front camera could not close this
    assert m["loop_closures"] >= 1 and m["false_closures"] == 0
    assert m["closure_true_distance_max_m"] <= 2.0
    # the closure puts the estimate back on the launch experiences (anchored at the known
    # launch pose): the end error is a fraction of the odometry's (a 24 m loop's drift)
    assert end_err < 0.5 * odo_err
    assert m["rmse_m"] < m["odometry_rmse_m"]


def test_look_alike_place_elsewhere_closes_no_loop(triangle_runs):
    ds, res = triangle_runs["look-alike"]
    m = res.metrics
    from slam.local_view import LocalView

    print(f"look-alike: {m['loop_closures']} loop closures, {m['views_injected']} views injected")
    # the view does take the place 4 m away for the start (else this proves nothing): seen
    # at the true heading and height, the last frame matches the first frame's template ...
    lv = LocalView(LocalViewParams(), SIM.down_camera)
    first = lv.observe_down(ds.down_frames[0], float(ds.yaw_rad[0]), float(ds.position_xyz_m[0, 2]))
    last = lv.observe_down(ds.down_frames[-1], float(ds.yaw_rad[-1]), float(ds.position_xyz_m[-1, 2]))
    assert first.is_new and not last.is_new and first.template_id in last.matches
    # ... but the packets are 4 cells away and the map 4 m: no match, no closure, and no
    # injection (the view's place is 4 m from the estimate, beyond inject_max_map_m)
    assert m["loop_closures"] == 0 and m["false_closures"] == 0


def test_the_pose_cell_metrics_of_a_run(short_run, triangle_runs):
    """metrics.json's pose-cell metrics (docs/design.md#pose-cell-metrics): the short flight
    revisits nothing and hovers nowhere (null, not NaN); its packet tracks the true pose in
    cells to well under a cell (60 frames of a visual odometry within 0.2 m, at 1 m a cell).
    The home triangle's closure is true (precision 1) and recalls some of its revisit
    frames; the look-alike flight has no closure (no precision) and no revisit (no recall)."""
    _, res, out = short_run
    m = json.loads((out / "metrics.json").read_text())
    assert m["closure_precision"] is None and m["closure_recall"] is None
    assert m["hover_drift_cells_per_min"] is None and m["pose_cell_metrics"]["hover"] is None
    assert m["packet_error_p95_cells"] < 0.5 and m["packet_heading_error_p95_cells"] < 0.5
    home = triangle_runs["home"][1].metrics
    assert home["closure_precision"] == 1.0 and 0.0 < home["closure_recall"] <= 1.0
    assert home["pose_cell_metrics"]["true_closures"] == home["loop_closures"]
    alike = triangle_runs["look-alike"][1].metrics
    assert alike["closure_precision"] is None and alike["closure_recall"] is None


def test_a_run_gives_no_warning(short_dataset):
    """No Python warning reaches the user (warnings as errors through a whole run, its
    metrics included); the loop logs the P the map matched at every frame."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        slam = RatSlam(down_camera=SIM.down_camera)
        res = run_ratslam(short_dataset)
    assert res.metrics["frames"] == 61 and res.metrics["packet_error_median_cells"] is not None
    assert slam.launch_cells.tolist() == [12.0, 12.0, 12.0, 0.0] and slam.decoded_cells == []
    slam.close()


def _restart_packet(net, offset_cells) -> None:
    """The packet restarted ``offset_cells`` from where it is, as the launch starts it (no
    charge left on the old packet's membranes)."""
    here = net.pose_cells()
    net.pop.v_v[...] = net.neuron.v_reset_v
    net.inject_packet(here + np.asarray(offset_cells, dtype=np.float64), 2.0)


def test_the_pose_cells_decide_the_closure(tmp_path_factory, monkeypatch):
    """Ablation: the home triangle again, with the (x', y', z') packet moved by 3 cells
    (3 m) at the end of the second leg. The experience-map position still agrees with the
    launch place; the packet does not. With the views' injection off (both runs), the
    closure onto the launch experiences is gone: eq. (28) needs the packet. With it on (the
    default), the familiar views of the third leg, chosen by the map, pull the packet back
    to where they were learnt (no gate on the packet's (x', y') distance) and the closure
    returns (relocalisation). Ablation of the open gate: with the 2-cell gate on the packet
    of before, those views are refused and no true closure is left (before the map chose,
    the packet met a look-alike view of a place 4 m along the first leg instead: a false
    closure)."""
    ds = _triangle(tmp_path_factory, "home")
    blind = RatSlamConfig(ratslam=RatSlamParams(inject_familiar_views=False))
    base, base_blind = run_ratslam(ds), run_ratslam(ds, blind)
    orig = RatSlam.process_frame

    def displaced(self, frame, timing=None):
        if self.frame_index == int(0.6 * len(ds)):
            _restart_packet(self.net_xyz, (3.0, 0.0, 0.0))
        return orig(self, frame, timing)

    monkeypatch.setattr(RatSlam, "process_frame", displaced)
    gated = RatSlamConfig(ratslam=RatSlamParams(inject_max_cells=2.0))   # the packet gate of before
    moved, moved_blind, moved_gated = run_ratslam(ds), run_ratslam(ds, blind), run_ratslam(ds, gated)
    print(f"closures (false): base {base.metrics['loop_closures']} ({base.metrics['false_closures']}), moved "
          f"{moved.metrics['loop_closures']} ({moved.metrics['false_closures']}); without injection: base "
          f"{base_blind.metrics['loop_closures']} ({base_blind.metrics['false_closures']}), moved "
          f"{moved_blind.metrics['loop_closures']} ({moved_blind.metrics['false_closures']}); moved, 2-cell "
          f"packet gate: {moved_gated.metrics['loop_closures']} ({moved_gated.metrics['false_closures']})")
    for run in (base, base_blind):
        assert run.metrics["loop_closures"] >= 1 and run.metrics["false_closures"] == 0
    # without the views: no true closure is left (none at all, or only false ones)
    assert moved_blind.metrics["loop_closures"] == moved_blind.metrics["false_closures"]
    assert not np.array_equal(base_blind.estimate_xyz_m, moved_blind.estimate_xyz_m)
    # with them: the packet is pulled back, the closure is true again
    assert moved.metrics["loop_closures"] >= 1 and moved.metrics["false_closures"] == 0
    # because no gate on the packet's (x', y') distance shuts it out: with the 2-cell gate
    # of before, the views 3 cells off do not inject and no true closure is left
    assert moved_gated.metrics["loop_closures"] == moved_gated.metrics["false_closures"]
    assert moved_gated.metrics["views_injected"] < moved.metrics["views_injected"]


def test_heading_from_views_matters(triangle_runs, tmp_path_factory):
    """Ablation: heading_gain = 0 (only closures correct heading) changes the estimate of
    the home triangle; the views' bearing shifts corrected it every frame."""
    ds, res = triangle_runs["home"]
    assert res.metrics["heading_corrections"] > 0
    cfg = RatSlamConfig(ratslam=RatSlamParams(heading_gain=0.0))
    off = run_ratslam(ds, cfg)
    assert off.metrics["heading_corrections"] == 0
    assert not np.allclose(off.estimate_yaw_rad, res.estimate_yaw_rad)


def test_down_view_without_down_frames_is_an_input_error(short_flight):
    ds = simulate(str(short_flight), seed=0, progress=False)   # no down camera recorded
    cfg = RatSlamConfig(local_view=LocalViewParams(camera="down"), odometry=OdometryParams(source="gps_velocity"))
    with pytest.raises(InputError, match="no down-camera frames") as exc:
        run_ratslam(ds, cfg)
    assert "\n" not in str(exc.value)
    # the default odometry needs the down camera as well, and says so
    with pytest.raises(InputError, match="needs the downward camera"):
        run_ratslam(ds)


def test_run_is_deterministic(short_flight):
    a = run_ratslam(simulate(str(short_flight), seed=1, config=SIM, progress=False))
    b = run_ratslam(simulate(str(short_flight), seed=1, config=SIM, progress=False))
    assert np.array_equal(a.estimate_xyz_m, b.estimate_xyz_m)
    assert a.metrics["spikes"] == b.metrics["spikes"]
    assert a.counters.to_dict() == b.counters.to_dict()


def test_config_keys_are_checked():
    with pytest.raises((InputError, ParameterError), match="unknown table \\[pose_cell\\]"):
        ratslam_config_from_mapping({"pose_cell": {}})
    with pytest.raises((InputError, ParameterError), match="unknown key 'sigma'"):
        ratslam_config_from_mapping({"pose_cells_xyz": {"sigma": 1.0}})
    cfg = ratslam_config_from_mapping({"pose_cells_yaw": {"bias_a": 0.9e-6}})
    assert cfg.pose_cells_yaw.shape == RatSlamConfig().pose_cells_yaw.shape and cfg.pose_cells_yaw.bias_a == 0.9e-6


def test_a_silenced_heading_network_ends_the_run(short_flight):
    ds = simulate(str(short_flight), seed=0, config=SIM, progress=False)
    cfg = ratslam_config_from_mapping({"pose_cells_yaw": SILENT})
    with pytest.raises(NetworkSilent, match="^pose_cells_yaw: ") as exc:
        run_ratslam(ds, cfg)
    assert "\n" not in str(exc.value)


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


@pytest.mark.parametrize("camera_toml, expected, router", [(None, "down", None),
                                                         ('[local_view]\ncamera = "front"\n', "front", None),
                                                         (None, "down", "rtl")])
def test_slam_run_flies_with_the_camera_its_views_need(short_flight, tmp_path, camera_toml, expected, router):
    args = ["run", "--trajectory", str(short_flight), "--out", str(tmp_path / "o"), "--no-progress", "--no-plot"]
    if router is not None:
        args += ["--router", router]
    if camera_toml is not None:
        (tmp_path / "front.toml").write_text(camera_toml)
        args += ["--config", str(tmp_path / "front.toml")]
    proc = _run_cli(*args)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert metrics["view_camera"] == expected
    assert metrics["router"] == {"pose_cells_xyz": router or "float", "pose_cells_yaw": router or "float"}
    assert ("rtl_event_counters" in metrics) == (router == "rtl")


def test_a_silenced_network_ends_slam_run_with_one_line(short_flight, tmp_path):
    (tmp_path / "silent.toml").write_text("[pose_cells_xyz]\n" + "".join(f"{k} = {v!r}\n" for k, v in SILENT.items()))
    proc = _run_cli("run", "--trajectory", str(short_flight), "--config", str(tmp_path / "silent.toml"),
                    "--out", str(tmp_path / "o"), "--no-progress", "--no-plot")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("slam: error: pose_cells_xyz: "), proc.stderr
    assert not (tmp_path / "o").exists()


def _with_frac(config, frac):
    from dataclasses import replace

    return replace(config, pose_cells_xyz=replace(config.pose_cells_xyz, router_frac_bits=frac),
                   pose_cells_yaw=replace(config.pose_cells_yaw, router_frac_bits=frac))


def test_rtl_periphery_gives_the_float_run(short_run):
    """router = "rtl" (the event_router's 26-bit words and the event_counter registers)
    against the float64 router on the 6 s flight: the same spikes frame by frame, the same
    counters and estimate. Why equal: the two phases differ by at most 2^-25 cells per
    step (half an LSB of rate rounding, tests/test_pose_cells.py), 6,000 steps make
    1.8e-4 cells, and no shift of this flight falls that close to the +-1/2 boundary (on
    T1 the first such step comes at 17.0 s: docs/design.md#rtl-router-in-the-loop). The
    energy ledger's counts are the registers' readings. Ablation: an 8-bit fraction
    (LSB 1/256 cell per step, 3.9 m/s at 1 ms steps) rounds the commanded rates to 0:
    other spikes."""
    from slam.run_config import with_router

    ds, flt, _ = short_run
    rtl = run_ratslam(ds, with_router(RatSlamConfig(), "rtl"))
    assert rtl.metrics["router"] == {"pose_cells_xyz": "rtl", "pose_cells_yaw": "rtl"}
    for name in ("pose_cells_xyz_spikes_per_step", "pose_cells_yaw_spikes_per_step"):
        np.testing.assert_array_equal(np.asarray(rtl.drift[name]), np.asarray(flt.drift[name]))
    assert rtl.metrics["spikes"] == flt.metrics["spikes"]
    assert rtl.counters.to_dict() == flt.counters.to_dict()
    np.testing.assert_array_equal(rtl.estimate_xyz_m, flt.estimate_xyz_m)
    for name, reg in rtl.metrics["rtl_event_counters"].items():
        c = rtl.counters.networks[name]
        assert (reg["row_activations"], reg["spikes"], reg["dropped"]) == (c.row_activations, c.output_spikes, 0)
        assert reg["spikes"] > 0 and not reg["saturated"] and reg["router_saturated_steps"] == 0
    coarse = run_ratslam(ds, _with_frac(with_router(RatSlamConfig(), "rtl"), 8))
    frames = np.asarray(coarse.drift["pose_cells_xyz_spikes_per_step"]) != np.asarray(
        flt.drift["pose_cells_xyz_spikes_per_step"])
    assert np.count_nonzero(frames) > len(frames) // 4   # measured: 47 of 61


def test_overlapped_networks_give_the_same_run(short_flight):
    """run_ratslam's pipeline (the (x', y', z') network on a worker beside the view, the
    odometry on a thread ahead of the loop: slam.odometry.OdometryAhead) against the plain
    sequential loop: the same estimate, odometry, spikes, counters and energy."""
    ds = simulate(str(short_flight), seed=2, config=SIM, progress=False)
    a = run_ratslam(ds, overlap=False)
    b = run_ratslam(ds, overlap=True)
    assert np.array_equal(a.estimate_xyz_m, b.estimate_xyz_m) and np.array_equal(a.estimate_yaw_rad, b.estimate_yaw_rad)
    assert a.metrics["spikes"] == b.metrics["spikes"] > 0
    assert a.counters.to_dict() == b.counters.to_dict()
    assert np.array_equal(a.odometry_xyz_m, b.odometry_xyz_m) and np.array_equal(a.odometry_yaw_rad, b.odometry_yaw_rad)


def test_odometry_ahead_is_the_track_row_by_row(short_flight, monkeypatch):
    """slam.odometry.OdometryAhead, the odometry stream on a thread ahead of the loop: each
    row it hands the loop is compute_odometry's row bit for bit, and its track is
    compute_odometry's, for every source. An error of the
    odometry in frame 20 is raised by row 20 with compute_odometry's message, not before and not
    lost; close() ends and joins the thread."""
    from dataclasses import replace as dc_replace

    from slam.odometry import OdometryAhead, VisualInertialOdometry, compute_odometry

    ds = simulate(str(short_flight), seed=3, config=SIM, progress=False)
    for source in ("visual_inertial", "imu", "gps_velocity"):
        params = OdometryParams(source=source)
        whole = compute_odometry(ds, params, SIM.down_camera)
        ahead = OdometryAhead(ds, params, SIM.down_camera)
        for k in range(len(ds)):
            delta, dyaw = ahead.row(k)
            assert np.array_equal(delta, whole.delta_body_m[k]) and dyaw == whole.delta_yaw_rad[k], (source, k)
        for x, y in zip(whole, ahead.track()):
            assert np.array_equal(x, y), source
        ahead.close()
    frames = ds.down_frames.copy()
    frames[20] = 0
    bad = dc_replace(ds, down_frames=frames)
    params = OdometryParams()
    update = VisualInertialOdometry.update

    def refuse_blank(self, image, *args):   # a frame the odometry cannot take
        if not np.any(image):
            raise InputError("odometry: a blank down image")
        return update(self, image, *args)

    monkeypatch.setattr(VisualInertialOdometry, "update", refuse_blank)
    with pytest.raises(InputError) as want:
        compute_odometry(bad, params, SIM.down_camera)
    ahead = OdometryAhead(bad, params, SIM.down_camera)
    for k in range(20):
        ahead.row(k)
    with pytest.raises(InputError) as got:
        ahead.row(20)
    assert str(got.value) == str(want.value)
    with pytest.raises(InputError):
        ahead.track()
    early = OdometryAhead(ds, params, SIM.down_camera)
    early.row(3)
    early.close()    # as run_ratslam's loop does when a frame raises
    assert not early.alive


@pytest.mark.parametrize("flight", ["short", "home"])
def test_indexed_map_gives_the_run_of_the_plain_search(flight, short_flight, triangle_runs, monkeypatch):
    """The experience map's grid index (slam.experience_map._GridIndex) against the distance
    to every experience, and the down views' pruned comparison (LocalView.match_down)
    against every template, on the 6 s flight and on the triangle that comes home and closes
    a loop: the same closures, experiences and estimate, bit for bit; the per-frame work is
    in the metrics (the search measures fewer experiences than the map holds, the view
    compares at most every template)."""
    import functools

    import slam.loop as loop
    from slam.experience_map import ExperienceMap
    from slam.local_view import LocalView

    if flight == "short":
        ds = simulate(str(short_flight), seed=0, config=SIM, progress=False)
        indexed = run_ratslam(ds)
    else:
        ds, indexed = triangle_runs[flight]
    monkeypatch.setattr(loop, "ExperienceMap", functools.partial(ExperienceMap, spatial_index=False))
    monkeypatch.setattr(loop, "LocalView", functools.partial(LocalView, prune=False))
    plain = run_ratslam(ds)
    assert not plain.experience_map.spatial_index and indexed.experience_map.spatial_index
    assert np.array_equal(indexed.estimate_xyz_m, plain.estimate_xyz_m)
    assert np.array_equal(indexed.estimate_yaw_rad, plain.estimate_yaw_rad)
    for name in ("loop_closures", "experiences", "view_templates", "views_injected", "heading_corrections"):
        assert indexed.metrics[name] == plain.metrics[name], name
    assert np.array_equal(indexed.experience_map.positions_xyz_m, plain.experience_map.positions_xyz_m)
    for name, v in indexed.experience_map.links.items():
        assert np.array_equal(v, plain.experience_map.links[name]), name
    if flight == "home":
        assert indexed.metrics["loop_closures"] >= 1
    w_idx, w_plain = indexed.work, plain.work
    assert np.array_equal(w_idx["experiences_scored"], w_plain["experiences_scored"])
    assert np.all(w_idx["templates_scored"] <= w_plain["templates_scored"])
    assert np.array_equal(w_plain["templates_scored"][1:], np.maximum.accumulate(w_plain["templates_scored"])[1:])
    n_exp = indexed.metrics["experiences"]
    assert w_plain["experiences_examined"][-1] >= n_exp - 1   # every experience (but one the frame made)
    if flight == "home":   # 24 m of flight: the search reads the cells near the launch place only
        assert w_idx["experiences_examined"][-1] < 0.5 * w_plain["experiences_examined"][-1]
    work = indexed.metrics["per_frame_work"]
    assert set(work) == {"experiences_examined", "experiences_scored", "templates_scored"}
    assert work["templates_scored"]["max"] <= indexed.metrics["view_templates"]
    assert indexed.work["frame_wall_s"].shape == (indexed.metrics["frames"],)


def test_streamed_flight_gives_the_run_of_the_dataset(short_flight):
    """slam.simulation.simulate_stream renders each frame when the loop reads it and the
    odometry is computed frame by frame (slam.odometry.OdometryStream): the same frames as
    simulate's, the same odometry track, estimate, map, spikes and counters as the run over
    the dataset in memory."""
    from slam.odometry import OdometryStream, compute_odometry
    from slam.simulation import simulate_stream

    ds = simulate(str(short_flight), seed=3, config=SIM, progress=False)
    stream = simulate_stream(str(short_flight), seed=3, config=SIM)
    stream.chunk = 7   # chunks that do not divide the 61 frames
    assert len(stream) == len(ds) and np.array_equal(stream.t_s, ds.t_s)
    for k, (front, down) in enumerate(stream.frames()):
        assert np.array_equal(front, ds.frames[k]) and np.array_equal(down, ds.down_frames[k])
    assert k == len(ds) - 1
    assert np.array_equal(stream.position_xyz_m, ds.position_xyz_m) and np.array_equal(stream.yaw_rad, ds.yaw_rad)
    a, b = run_ratslam(ds), run_ratslam(stream)
    assert np.array_equal(a.estimate_xyz_m, b.estimate_xyz_m) and np.array_equal(a.estimate_yaw_rad, b.estimate_yaw_rad)
    assert np.array_equal(a.odometry_xyz_m, b.odometry_xyz_m) and np.array_equal(a.odometry_yaw_rad, b.odometry_yaw_rad)
    # the visual track from the stream's frames, rendered in chunks as the loop reads them,
    # row by row, against the dataset's stored frames at once (compute_odometry runs the
    # same OdometryStream: what differs is where the frames come from; the sources that read
    # no image have nothing to differ in)
    params = OdometryParams(source="visual_inertial")
    whole = compute_odometry(ds, params, SIM.down_camera)
    rows = OdometryStream(stream, params, SIM.down_camera, True)
    for k, (_, down) in enumerate(stream.frames()):
        rows.step(k, down)
    for x, y in zip(whole, rows.track(), strict=True):
        assert np.array_equal(x, y)
    assert np.array_equal(a.experience_map.positions_xyz_m, b.experience_map.positions_xyz_m)
    for name in ("loop_closures", "experiences", "view_templates", "spikes", "views_injected", "rmse_m"):
        assert a.metrics[name] == b.metrics[name], name
    assert a.counters.to_dict() == b.counters.to_dict()
    assert "render" in b.timing_s and "render" not in a.timing_s


def _old_heading_target(self, key, activity, offset_rad, mid_turn_rad=0.0, rates=None):
    """The heading injection before docs/design.md#look-alike-views: the linked pattern at
    the heading the network decodes now minus the view's offset."""
    inj_xyz = self.net_xyz.injection(key, activity)
    target = float(self.net_yaw.pose_cells()[2]) - offset_rad * self.n_theta / (2.0 * math.pi)
    shift = int(round(((target - self.view_links[key].pose_cells[3] + self.n_theta / 2) % self.n_theta)
                      - self.n_theta / 2))
    return inj_xyz, self.net_yaw.injection(key, activity, (0, 0, shift))


def _best_match_injects(orig):
    """The injection of a view's best template only (ablation of the nearest-linked match)."""
    def injections(self, view, mid_turn_rad=0.0, rates=None):
        if view is not None:
            view = view._replace(close_matches=min(1, view.close_matches))
        return orig(self, view, mid_turn_rad, rates)
    return injections


def _square_laps(tmp_path_factory, monkeypatch_target=None, laps=3, config=None, injections=None):
    """Laps of an 8 m square at 4 m (20 s each), turning on the spot at each corner; per
    frame the heading network's decoded heading and the map's size."""
    corners = [(0, 0), (8, 0), (8, 8), (0, 8)] * laps + [(0, 0)]
    path = tmp_path_factory.mktemp("square") / "square.tum"
    write_tum(path, *_polygon_flight(corners, 4.0))
    ds = simulate(str(path), seed=0, config=SIM)
    rows = []
    orig = RatSlam.process_frame

    def logged(self, frame, timing=None):
        out = orig(self, frame, timing)
        rows.append((self.start_yaw_rad + 2 * math.pi * self.net_yaw.pose_cells()[2] / self.n_theta,
                     self.em.n_experiences))
        return out

    mp = pytest.MonkeyPatch()
    try:
        mp.setattr(RatSlam, "process_frame", logged)
        if monkeypatch_target is not None:
            mp.setattr(RatSlam, "inject_links", monkeypatch_target)
        if injections is not None:
            mp.setattr(RatSlam, "injections", injections(RatSlam.injections))
        res = run_ratslam(ds, config)
    finally:
        mp.undo()
    heading, n_exp = np.array(rows).T
    err = (heading - ds.yaw_rad + math.pi) % (2 * math.pi) - math.pi
    lap = [(ds.t_s >= 1.0 + 20.0 * k) & (ds.t_s < 1.0 + 20.0 * (k + 1)) for k in range(laps)]
    made = [int(n_exp[m].max() - n_exp[m].min()) for m in lap]
    return res, np.degrees(np.abs(err)), made, n_exp


@pytest.fixture(scope="module")
def square_laps(tmp_path_factory):
    # the ablation shows on the second lap: two laps of it
    return {"now": _square_laps(tmp_path_factory),
            # views of this place off: with a template at every place the views hold the
            # (x', y', z') packet on the first lap's cells even with the heading network lost
            # (measured: 0 experiences made in the second lap at 180 deg off)
            "old": _square_laps(tmp_path_factory, _old_heading_target, laps=2,
                                config=RatSlamConfig(ratslam=RatSlamParams(learn_views_here=False))),
            "best only": _square_laps(tmp_path_factory,
                                      config=RatSlamConfig(local_view=LocalViewParams(match_threshold_ratio=1.0))),
            "best injects": _square_laps(tmp_path_factory, injections=_best_match_injects)}


def test_views_keep_the_heading_network_through_turns_on_the_spot(square_laps):
    """A familiar view while the drone turns on the spot injects the heading network at the
    heading the view was learnt at plus the drone's turn since (the estimate's turn minus
    the view's offset). Bound: two heading cells (20 deg): the injected pattern is rounded
    to a cell (5 deg), and the packet trails a turn of up to 45 deg/s by the decode's
    20-step average and a frame of injection that holds still (0.1 s: 4.5 deg). Ablation:
    injecting at the network's own heading minus the offset pins the packet while the
    drone turns (measured: 95 deg off)."""
    res, err_deg, made, _ = square_laps["now"]
    _, old_err_deg, old_made, _ = square_laps["old"]
    print(f"heading network error: max {err_deg.max():.1f} deg (old target {old_err_deg.max():.1f} deg); "
          f"experiences made per lap {made} (old {old_made}); RMSE {res.metrics['rmse_m']:.3f} m, "
          f"odometry {res.metrics['odometry_rmse_m']:.3f} m, {res.metrics['views_injected']} injections")
    assert res.metrics["views_injected"] > 0
    # of a view's close matches the one linked nearest the packet injects; the best template
    # alone is linked out of reach more often (measured: 122 injections against 130)
    assert square_laps["best injects"][0].metrics["views_injected"] < res.metrics["views_injected"]
    assert err_deg.max() < 20.0
    assert old_err_deg.max() > 45.0


def test_revisited_laps_reuse_their_experiences(square_laps):
    """Laps over the same square re-use the experiences of the first: the second and third
    laps each add under 10 % of the map (issue 10's bound for repeated laps), with no false
    closure; the SLAM estimate is better than the odometry. Ablation: the heading network
    lost through the turns (the old target) makes the packet disagree with the first lap's
    experiences, and the second lap maps the square again; and with a view's matches only
    within the new-template threshold the map makes more experiences (measured: 115
    against 99). The first ablation runs without ``learn_views_here``: with it the views of
    every place hold the packet on the first lap's cells whatever the heading network does
    (docs/design.md#views-of-this-place)."""
    res, _, made, n_exp = square_laps["now"]
    _, _, old_made, _ = square_laps["old"]
    best_only = square_laps["best only"][0]
    after_first = n_exp[np.searchsorted(res.t_s, 21.0)]
    assert made[1] < 0.1 * after_first and made[2] < 0.1 * after_first
    assert res.metrics["false_closures"] == 0 and res.metrics["loop_closures"] > 0
    assert res.metrics["rmse_m"] < res.metrics["odometry_rmse_m"]
    assert old_made[1] > 0.3 * after_first
    # matches within the threshold only (match_threshold_ratio = 1): a place seen again is
    # matched with its experience's template less often, and more experiences are made
    assert best_only.metrics["experiences"] > res.metrics["experiences"]


def test_experiences_at_minute_counts_the_map_at_each_whole_minute():
    """metrics.json's experiences_at_minute: experiences made up to 60 s, 120 s, ... after
    the first frame (an experience made at exactly a minute counts in it)."""
    from slam.run_metrics import experiences_at_minute

    t = 5.0 + np.arange(2000) * 0.1           # 199.9 s from t = 5 s
    made = {0: 0, 1: 5, 2: 600, 3: 700, 4: 1300, 5: 1999}
    assert experiences_at_minute(made, t) == [3, 4, 5]
    assert experiences_at_minute({0: 0}, t[:500]) == []


def _one_view_learnt(ds, params: RatSlamParams, t_s: float = 0.0):
    """A loop that has learnt the first frame's down view at ``t_s`` (the first experience
    made with it, as a frame's map and learn stages do), that view's template id, and the
    view seen again as a familiar one: what :meth:`RatSlam.injections` decides on."""
    slam = RatSlam(RatSlamConfig(ratslam=params), start_xyz_m=ds.position_xyz_m[0],
                   start_yaw_rad=float(ds.yaw_rad[0]), down_camera=SIM.down_camera)
    slam.t_s = t_s
    xyz, yaw = slam.em.current_pose()
    view = slam.local_view.observe_down(ds.down_frames[0], float(yaw), float(xyz[2]))
    assert view.is_new
    slam.map(view, None)
    slam.learn(view)
    familiar = view._replace(is_new=False, matches=np.array([view.template_id]), close_matches=1,
                             match_offsets_rad=np.array([math.nan]))
    return slam, view.template_id, familiar


@pytest.mark.parametrize("gate_m, rise_m, injects", [(0.5, 0.0, True), (0.5, 0.3, True), (0.5, 1.0, False),
                                                      (1e6, 1.0, True)])
def test_a_view_learnt_at_another_height_does_not_inject(short_dataset, gate_m, rise_m, injects):
    """A down template is cut to the ground's scale, so a view learnt on a climb looks like
    the cruise's over the same ground; its link is at another z' and would drag the packet
    there (docs/design.md#repeated-laps). With the packet where the view was learnt and
    only the estimate's height (the altimeter's) moved by ``rise_m``: the view injects
    within ``inject_max_height_m`` and not beyond it; without the gate (1e6 m) it injects
    a metre up as well (the ablation: the packet's distance alone lets it through)."""
    slam, _, familiar = _one_view_learnt(short_dataset, RatSlamParams(inject_min_age_templates=0,
                                                                      inject_max_height_m=gate_m))
    z0 = slam.em.current_pose()[0][2]
    slam.em.integrate([0.0, 0.0, rise_m], 0.0)
    assert slam.em.current_pose()[0][2] == pytest.approx(z0 + rise_m)
    inj_xyz, inj_yaw = slam.injections(familiar)
    assert (inj_xyz is not None) == injects and (inj_yaw is not None) == injects
    assert slam.views_injected == int(injects)


@pytest.mark.parametrize("gate_cells, off_cells, injects", [
    (2.0, (1.9, 0.0, 1.4), True), (2.0, (0.0, 0.0, 1.0), True), (2.0, (2.1, 0.0, 0.0), False),
    (2.0, (0.0, 0.0, 2.0), False), (2.0, (1.3, -1.3, 0.5), True),
    (math.inf, (6.0, -5.0, 1.4), True), (math.inf, (6.0, -5.0, 2.0), False)])
def test_views_inject_within_the_packet_gates(short_dataset, gate_cells, off_cells, injects):
    """The packet gates are one on (x', y') (``inject_max_cells``) and one on z'
    (``inject_max_z_cells``, 1.5), not one distance over the three axes: a packet whose
    z' slipped a cell is still within reach of its views, which pull it back
    (docs/design.md#repeated-laps). (1.9, 0, 1.4) cells is 2.36 cells in one distance,
    which the gate of before refused. With the default (x', y') gate (none, inf) a packet
    7.8 cells off its view's link is pulled back; the z' gate holds."""
    slam, key, familiar = _one_view_learnt(short_dataset, RatSlamParams(inject_min_age_templates=0,
                                                                        inject_max_cells=gate_cells))
    slam.view_links[key].pose_cells[:3] += np.array(off_cells)
    assert (slam.injections(familiar)[0] is not None) == injects


@pytest.mark.parametrize("registered", [True, False])
def test_registered_injection_moves_the_pattern_by_the_remainders(short_dataset, registered):
    """``inject_registered``: the (x', y', z') pattern moves by its offset from the pose it
    was learnt at minus the router's remainder now (no steps ahead: no whole shifts), by
    fractions of a cell (docs/design.md#registered-injection); off (the default), it is
    injected as learnt. The weighted mean of the pattern's cells (it lies mid-grid, away
    from the wrap) moves by exactly the shift under linear interpolation: to rounding."""
    slam, key, familiar = _one_view_learnt(short_dataset, RatSlamParams(inject_min_age_templates=0,
                                                                        inject_registered=registered))
    net = slam.net_xyz
    shape = net.params.shape

    def mean_cell(inj):
        cells, cur = inj
        return (np.array(np.unravel_index(cells, shape)).T * cur[:, None]).sum(axis=0) / cur.sum()

    base = mean_cell(net.injection(key, 1.0))
    net.phase[:] = [0.3, -0.2, 0.1]
    moved = mean_cell(slam.injections(familiar)[0])
    want = net.links.offset[key] - net.phase if registered else np.zeros(3)
    assert np.all(np.abs(want[:2]) > 0.05) or not registered   # a shift to see
    np.testing.assert_allclose(moved - base, want, atol=1e-9)


@pytest.mark.parametrize("here, moved_m, learnt", [(True, 1.9, False), (True, 2.1, True), (False, 2.1, False)])
def test_a_view_of_another_place_is_learnt_here(short_dataset, here, moved_m, learnt):
    """``learn_views_here``: the frame of the learnt view, seen again with the estimate
    moved ``moved_m`` in the map, matches its template exactly; within ``inject_max_map_m``
    (2 m) of the template's links it is that template (and would inject), beyond it the
    template belongs to another place, and the frame is learnt as a new template of this
    one, linked to the packets here (docs/design.md#views-of-this-place). Off (the
    ablation), the look-alike is taken and nothing is learnt."""
    slam, key, _ = _one_view_learnt(short_dataset, RatSlamParams(inject_min_age_templates=0, learn_views_here=here))
    slam.em.integrate([moved_m, 0.0, 0.0], 0.0)
    frame = FrameInput(None, short_dataset.down_frames[0], 0.1, np.zeros(3), 0.0)
    view = slam.see(frame)
    assert view.difference == 0.0   # the same image at the same heading and height
    assert view.is_new == learnt and slam.views_learnt_here == int(learnt)
    if learnt:   # a frame is learnt once
        with pytest.raises(InputError, match="learn_last"):
            slam.local_view.learn_last(view)
    assert slam.local_view.n_templates == 1 + int(learnt)
    assert view.template_id == (1 if learnt else key) and list(view.matches) == [view.template_id]
    slam.map(view, None)
    slam.learn(view)
    if learnt:   # its links are where the loop is now: the next frame here finds it placed
        assert slam.placed_here(slam.see(frame), slam.em.current_pose()[0]) and slam.local_view.n_templates == 2


@pytest.mark.parametrize("measured", [True, False])
def test_a_view_learnt_here_corrects_the_heading_it_measured(short_dataset, measured):
    """A frame learnt as a template of this place keeps the heading offset it measured
    against the look-alike (``LocalView.learn_last``), and the map's heading is corrected by
    it as by any familiar view's: by -heading_gain x offset (docs/design.md#views-of-this-place;
    without it `laps` seed 0 was 0.505 m against 0.207). The ablation: the same new view
    without a measurement leaves the heading alone."""
    slam, _, familiar = _one_view_learnt(short_dataset, RatSlamParams(inject_min_age_templates=0))
    new = familiar._replace(is_new=True, template_id=7, matches=np.array([7]),
                                   heading_offset_rad=0.05, heading_measured=measured)
    yaw0 = float(slam.em.current_pose()[1])
    slam.map(new, None)
    turned = float(slam.em.current_pose()[1]) - yaw0
    assert slam.heading_corrections == int(measured)
    assert turned == pytest.approx(-slam.config.ratslam.heading_gain * 0.05 if measured else 0.0, abs=1e-12)


@pytest.mark.parametrize("climb_m, learnt", [(0.005, True), (0.05, False)])
def test_views_of_this_place_are_learnt_at_a_steady_height(short_dataset, climb_m, learnt):
    """``learn_views_here`` learns only while the estimate's height changes by at most
    ``LEARN_MAX_CLIMB_M_S`` (0.1 m/s) from the last frame's view: the frame that would be
    learnt 2.1 m from the template's links (test above), its last view ``climb_m`` lower,
    0.1 s before: 0.05 m/s is level (learnt), 0.5 m/s a climb (not learnt, the view taken
    as the look-alike's)."""
    from slam.loop import LEARN_MAX_CLIMB_M_S

    assert 0.005 / 0.1 < LEARN_MAX_CLIMB_M_S < 0.05 / 0.1
    slam, key, _ = _one_view_learnt(short_dataset, RatSlamParams(inject_min_age_templates=0, learn_views_here=True))
    slam.em.integrate([2.1, 0.0, 0.0], 0.0)
    slam.last_view_height_m = float(slam.em.current_pose()[0][2]) - climb_m
    view = slam.see(FrameInput(None, short_dataset.down_frames[0], 0.1, np.zeros(3), 0.0))
    assert view.is_new == learnt and slam.views_learnt_here == int(learnt)
    assert view.template_id == (1 if learnt else key)


@pytest.mark.parametrize("moved_m, injects", [(0.0, True), (1.9, True), (2.1, False)])
def test_the_map_chooses_which_look_alike_injects(short_dataset, moved_m, injects):
    """Of a view's look-alike templates, the one linked nearest the estimate in the map
    injects, within ``inject_max_map_m`` (2 m) of it: with the packet where the view was
    learnt, the estimate moved ``moved_m`` in the map decides (a look-alike place a ground
    period away is 4 m off). And of two templates the view matches, the one learnt nearer
    where the map is now injects, whichever is nearer the packet: the second template here
    (a look-alike) is linked where the packet is, the first a cell off, but the second was
    learnt at an experience 4 m on; it injects only where the estimate is nearer that
    experience (chosen by the packet, the rule before, it would inject every time)."""
    slam, key, familiar = _one_view_learnt(short_dataset, RatSlamParams(inject_min_age_templates=0))
    # a look-alike: a second template, learnt at the experience made 4 m on along the heading
    xyz, yaw = slam.em.current_pose()
    slam.em.integrate([4.0, 0.0, 0.0], 0.0)
    second = slam.local_view.observe_down(short_dataset.down_frames[-1], float(yaw), float(xyz[2]))
    assert second.is_new
    slam.map(second, None)
    slam.learn(second)
    twin = second.template_id
    assert {k: link.experience_id for k, link in slam.view_links.items()} == {key: 0, twin: 1}
    np.testing.assert_allclose(slam.em.positions_of([1])[0] - slam.em.positions_of([0])[0],
                               [4.0 * math.cos(yaw), 4.0 * math.sin(yaw), 0.0], atol=1e-12)
    slam.em.integrate([moved_m - 4.0, 0.0, 0.0], 0.0)   # the estimate moved_m from the first
    assert (slam.injections(familiar)[0] is not None) == injects
    # the packet: the twin's links where it is (learnt without a step between), the first's a cell off
    links = slam.view_links
    assert np.array_equal(links[twin].pose_cells, links[key].pose_cells)
    links[key].pose_cells = links[key].pose_cells + np.array([1.0, 0.0, 0.0, 0.0])
    both = familiar._replace(matches=np.array([key, twin]), close_matches=2,
                             match_offsets_rad=np.array([math.nan, math.nan]))
    chosen = []
    orig = slam.net_xyz.injection
    slam.net_xyz.injection = lambda k, *a: (chosen.append(k), orig(k, *a))[1]
    slam.injections(both)
    assert chosen == [key if moved_m < 2.0 else twin]
    slam.em.integrate([4.0 - moved_m, 0.0, 0.0], 0.0)   # the estimate where the twin was learnt
    slam.injections(both)
    assert chosen[-1] == twin


def _z_after_a_slip(ds, params: RatSlamParams, slip_frame: int):
    """The (x', y', z') packet's decoded z' per frame, with the packet moved up one cell on
    z' at ``slip_frame`` (restarted there, as in the displaced-packet ablation)."""
    rows = []
    orig = RatSlam.process_frame

    def slipped(self, frame, timing=None):
        if self.frame_index == slip_frame:
            net = self.net_xyz
            _restart_packet(net, (0.0, 0.0, 1.0))
            # and the decode of the last steps with it, as in a slip (the injection gate
            # of this frame reads the decoded pose)
            net.shift_decoded((0.0, 0.0, 1.0))
        out = orig(self, frame, timing)
        rows.append(self.net_xyz.pose_cells()[2])
        return out

    mp = pytest.MonkeyPatch()
    try:
        mp.setattr(RatSlam, "process_frame", slipped)
        res = run_ratslam(ds, RatSlamConfig(ratslam=params))
    finally:
        mp.undo()
    return res, np.array(rows)


def test_views_pull_a_slipped_z_back(tmp_path_factory):
    """The claim of the separate z' gate, on a flight: two laps of an 8 m square at 4 m,
    the packet moved up a cell on z' at the start of the second lap (a slip, as the laps
    flight's at 357 s). With the z' gate of 1.5 cells the second lap's familiar views
    inject and bring z' back to its cell (bound: half a cell, the packet's z' is a whole
    cell or the next); with a z' gate of half a cell (the ablation: a cell's slip shuts
    the packet out, as the one 2-cell distance did with x', y' error) it stays a cell up."""
    corners = [(0, 0), (8, 0), (8, 8), (0, 8)] * 2 + [(0, 0)]
    path = tmp_path_factory.mktemp("slip") / "square.tum"
    write_tum(path, *_polygon_flight(corners, 4.0))
    ds = simulate(str(path), seed=0, config=SIM)
    slip = int(np.searchsorted(ds.t_s, 21.0))
    runs = {gate: _z_after_a_slip(ds, RatSlamParams(inject_max_z_cells=gate), slip) for gate in (1.5, 0.5)}
    before = float(np.median(runs[1.5][1][slip - 20:slip]))
    end = {gate: float(np.median(z[-30:])) - before for gate, (_, z) in runs.items()}
    print(f"z' after the slip, relative to before: gate 1.5 {end[1.5]:+.2f} cells, gate 0.5 {end[0.5]:+.2f}; "
          f"injections {runs[1.5][0].metrics['views_injected']} / {runs[0.5][0].metrics['views_injected']}")
    assert abs(end[1.5]) < 0.5
    assert abs(end[0.5] - 1.0) < 0.5


def test_heading_weight_is_the_gain_of_the_gyro_error_since_the_template():
    """slam.heading.heading_weight: P / (P + R) with P = q_w a + q_d t a^2 from the default
    z gyroscope (white noise 0.015 rad/s at 100 Hz, Hector's drift 0.1 rad/s at 1/3600 Hz)
    and R = (0.17 degrees)^2: by hand at one point; 0 at age 0, rising with the age and with
    the time flown (the drift grows from launch), 1 where the age is unknown."""
    from slam.heading import heading_weight

    q_w = 0.015**2 / 100.0
    q_d = 2.0 / 3600.0 * 0.1**2 / 100.0
    p = q_w * 2.0 + q_d * 50.0 * 4.0
    assert heading_weight(2.0, 50.0, 0.17) == pytest.approx(p / (p + math.radians(0.17) ** 2), rel=1e-12)
    assert heading_weight(0.0, 50.0, 0.17) == 0.0
    ages = [0.1, 0.5, 1.0, 3.0, 10.0, 100.0]
    w = [heading_weight(a, 50.0, 0.17) for a in ages]
    assert all(x < y for x, y in zip(w, w[1:])) and w[0] < 0.05 and w[-1] > 0.999
    assert heading_weight(1.0, 10.0, 0.17) < heading_weight(1.0, 600.0, 0.17)
    assert heading_weight(1.0, 50.0, 0.1) > heading_weight(1.0, 50.0, 0.3)    # a sharper view weighs more
    assert heading_weight(math.inf, 50.0, 0.17) == 1.0


@pytest.mark.parametrize("by_age, age_s, bias", [(True, 0.2, False), (True, 60.0, False), (False, 0.2, False),
                                                (True, 0.2, True), (True, 60.0, True)])
def test_a_young_template_corrects_the_heading_less(short_dataset, by_age, age_s, bias):
    """heading_by_age (docs/design.md#heading-by-age): a familiar view measures the heading
    against its template; learnt ``age_s`` ago, the map turns by -heading_gain x weight x
    offset, weight = heading_weight(age, t): 0.2 s a few per cent, a minute nearly all. The
    ablation: off, the full -heading_gain x offset whatever the age. With the bias filter
    (``bias``) the weight's drift term is the filter's variance (#gyro-bias-from-views)."""
    from slam.heading import heading_weight

    slam, key, familiar = _one_view_learnt(short_dataset, RatSlamParams(
        inject_min_age_templates=0, heading_by_age=by_age, gyro_bias_from_views=bias), t_s=70.0 - age_s)
    slam.t_s = 70.0
    assert slam.view_links.age_s(key, slam.t_s) == pytest.approx(age_s, abs=1e-12)
    view = familiar._replace(heading_offset_rad=0.05, heading_measured=True, heading_template_id=key)
    yaw0 = float(slam.em.current_pose()[1])
    slam.map(view, None)
    turned = float(slam.em.current_pose()[1]) - yaw0
    gain = slam.config.ratslam.heading_gain
    w = heading_weight(age_s, slam.t_s, slam.config.ratslam.heading_view_sd_deg,
                       slam.gyro_bias if bias else None) if by_age else 1.0
    if bias and by_age:   # by hand: P = q_w a + (var_b + q_d a / 3) a^2, the filter's
        q_w, q_d = 0.015**2 / 100.0, 2.0 / 3600.0 * 0.1**2 / 100.0
        p = q_w * age_s + (slam.gyro_bias.var_rad2_s2 + q_d * age_s / 3.0) * age_s**2
        assert w == pytest.approx(p / (p + math.radians(0.17) ** 2), rel=1e-9)
    assert turned == pytest.approx(-gain * w * 0.05, rel=1e-9, abs=1e-15)
    if by_age:
        assert (w < 0.1) if age_s < 1 else (w > 0.95)


@pytest.fixture(scope="module")
def offset_gyro_dataset(tmp_path_factory):
    """The "home" triangle (15 s at 4 m) with a z gyroscope of no noise and no drift but a
    constant bias of 0.005 rad/s (0.29 deg/s, 4.3 degrees over the flight)."""
    import dataclasses

    sim = dataclasses.replace(SIM, imu=dataclasses.replace(SIM.imu, gyro_noise_rad_s=(0.05, 0.05, 0.0),
                                                           gyro_drift_rad_s=(0.1, 0.1, 0.0)))
    path = tmp_path_factory.mktemp("triangle") / "home.tum"
    write_tum(path, *_polygon_flight([(0, 0), (8, 0), (4, 7), (0, 0)], 4.0))
    ds = simulate(str(path), seed=0, config=sim)
    gyro = ds.imu.gyro_rad_s.copy()
    gyro[:, 2] += 0.005
    return dataclasses.replace(ds, imu=ds.imu._replace(gyro_rad_s=gyro))


@pytest.fixture(scope="module")
def offset_gyro_triangle(offset_gyro_dataset):
    """:func:`offset_gyro_dataset` flown with the bias filter (a prior of 0.5 deg/s) and without."""
    # the gyroscope has a bias at launch, so the filter is told so (the default prior is the
    # default model's: no bias at launch)
    return {on: run_ratslam(offset_gyro_dataset, RatSlamConfig(ratslam=RatSlamParams(
        gyro_bias_from_views=on, gyro_bias_prior_sd_deg_s=0.5))) for on in (True, False)}


def test_a_bias_measurement_is_free_of_the_loops_own_turns(offset_gyro_dataset):
    """gyro_bias_from_views (docs/design.md#gyro-bias-from-views): a familiar view's offset
    measures the estimate's error now minus its error at the template, and the loop takes
    off what it turned the estimate itself since then. The map turned by +0.03 rad after
    the template was learnt, the same ground seen again with the gyroscope still: the view
    measures about +0.03 (its noise: 0.17 degrees), the filter is given the offset less
    0.03 exactly, about 0 (no bias)."""
    ds = offset_gyro_dataset   # at 4 m: the down view is centred on the nadir and measures its heading
    slam, key, _ = _one_view_learnt(ds, RatSlamParams(inject_min_age_templates=0, gyro_bias_from_views=True))
    given = []
    update = slam.gyro_bias.update
    slam.gyro_bias.update = lambda y, a: given.append((y, a)) or update(y, a)
    slam.em.correct_heading(-0.03, 1.0)
    slam.t_s += 2.0
    view = slam.see(FrameInput(ds.frames[0], ds.down_frames[0], 0.1, np.zeros(3), 0.0))
    assert view.heading_measured and view.heading_template_id == key
    slam.map(view, None)
    assert not given    # a run of measurements against one template is given when it ends
    slam.map(view._replace(heading_measured=False), None)
    noise = 3.0 * math.radians(0.17)
    assert abs(view.heading_offset_rad - 0.03) < noise
    assert len(given) == 1 and given[0][1] == pytest.approx(2.0, abs=1e-12)
    assert given[0][0] == pytest.approx(view.heading_offset_rad - 0.03, abs=1e-12) and abs(given[0][0]) < noise


def test_a_run_of_measurements_against_one_template_counts_once(short_dataset):
    """Successive frames measured against one template share its g_T, so their white noise
    is one random walk: the filter is given a run once, its last (oldest) measurement, when
    the run ends (another template measured, or none), and a later run against the same
    template only its increment since then. The ablation of the idea is the filter fed
    every frame: each of a run's frames would count as news (docs/design.md#gyro-bias-from-views)."""
    slam, key, _ = _one_view_learnt(short_dataset, RatSlamParams(gyro_bias_from_views=True))
    given = []
    slam.gyro_bias.update = lambda y, a: given.append((y, a)) or True
    heading, c = slam.heading, slam.view_links[key].heading_c_rad   # a second template at the same c
    for age in (0.1, 0.2, 0.3):          # a run against the template: nothing yet
        heading.bias_measurement(key, c, 0.001 * age, age)
    assert given == []
    heading.bias_measurement(key + 1, c, 0.0, 0.1)   # another template: the first run ends, once
    assert given == [(pytest.approx(0.0003), pytest.approx(0.3))]
    heading.bias_measurement(-1, None, None, math.nan)   # no measurement: the second run ends
    assert len(given) == 2 and given[1] == (pytest.approx(0.0), pytest.approx(0.1))
    heading.bias_measurement(key, c, 0.0010, 1.0)          # the first template again, later
    heading.bias_measurement(-1, None, None, math.nan)
    assert given[2] == (pytest.approx(0.0010 - 0.0003), pytest.approx(1.0 - 0.3))
    heading.bias_measurement(-1, None, None, math.nan)    # nothing pending: nothing given
    assert len(given) == 3


@pytest.mark.parametrize("on", [True, False])
def test_the_loop_takes_the_bias_off_the_yaw_rate(short_dataset, on):
    """With gyro_bias_from_views the frame's yaw change less the filter's bias times the
    interval turns the map's estimate (and drives the heading network); off (the
    ablation), the gyroscope's yaw change as it is."""
    slam = RatSlam(RatSlamConfig(ratslam=RatSlamParams(gyro_bias_from_views=on)),
                   start_xyz_m=short_dataset.position_xyz_m[0], start_yaw_rad=0.0, down_camera=SIM.down_camera)
    if on:
        slam.gyro_bias.bias_rad_s = 0.01
    ds = short_dataset
    slam.process_frame(FrameInput(ds.frames[0], ds.down_frames[0], 0.0, np.zeros(3), 0.0))
    yaw0 = float(slam.em.current_pose()[1])
    slam.process_frame(FrameInput(ds.frames[1], ds.down_frames[1], 0.1, np.zeros(3), 0.02))
    turned = float(slam.em.current_pose()[1]) - yaw0
    assert turned == pytest.approx(0.02 - (0.01 * 0.1 if on else 0.0), abs=1e-12)
    assert slam.heading.gyro_yaw_rad == pytest.approx(0.02, abs=1e-15)   # the raw yaw is counted either way


def test_the_views_find_a_gyro_bias(offset_gyro_triangle):
    """The filter's estimate at the end is within 3 of its own standard deviations of the
    0.005 rad/s bias put in (measured: 0.00479 +- 0.00023), and the map's largest heading
    error is smaller with it than without (the ablation; measured 0.70 against 1.57 degrees:
    off, the young views' corrections hold the heading only as far as a bias lets them)."""
    err = {}
    for on, res in offset_gyro_triangle.items():
        e = (res.estimate_yaw_rad - res.groundtruth_yaw_rad + math.pi) % (2 * math.pi) - math.pi
        err[on] = float(np.degrees(np.abs(e)).max())
    b = offset_gyro_triangle[True].metrics["gyro_bias"]
    print(f"bias {b['estimate_rad_s']:.5f} +- {b['sd_rad_s']:.5f} rad/s ({b['updates']} updates, "
          f"{b['refused']} refused); largest heading error {err[True]:.2f} deg with it, {err[False]:.2f} without")
    assert abs(b["estimate_rad_s"] - 0.005) < 3.0 * b["sd_rad_s"] and b["sd_rad_s"] < 0.001
    assert err[True] < err[False]
    assert "gyro_bias" not in offset_gyro_triangle[False].metrics
