"""benchmarks/evaluate_slam.py (``make evaluate``): the configuration of its runs, and its
refusal of a bad ``--config`` before any run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from script_helpers import load_benchmark

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "evaluate_slam.py"


@pytest.fixture(scope="module")
def evaluate():
    return load_benchmark("evaluate_slam")


def test_a_config_reaches_the_loop_and_the_flight(evaluate):
    """--config's Rat-SLAM tables and [simulation.*] overrides, the odometry source and the
    silenced networks all reach the run's configs, without one overwriting another."""
    tables = {"ratslam": {"gyro_bias_from_views": False}, "pose_cells_xyz": {"target_spikes": 40},
              "odometry": {"source": "imu"}, "simulation": {"imu": {"gyro_noise_rad_s": [0.05, 0.05, 0.03]}}}
    cfg, sim = evaluate.configs("visual_inertial", True, tables, noise_scale=2.0)
    assert cfg.ratslam.gyro_bias_from_views is False and cfg.odometry.source == "visual_inertial"
    assert cfg.pose_cells_xyz.target_spikes == 40 and cfg.pose_cells_xyz.exc_current_a == 1e-15
    assert cfg.pose_cells_yaw.bias_a == 0.0
    assert sim.imu.gyro_noise_rad_s[2] == pytest.approx(0.06)   # the override, then the noise scale
    assert sim.down_camera.enabled                              # what the default odometry needs
    from slam.run_config import RatSlamConfig

    default_cfg, default_sim = evaluate.configs("visual_inertial", False)   # no --config: the defaults
    assert default_cfg.ratslam == RatSlamConfig().ratslam and default_sim.imu.gyro_noise_rad_s[2] == 0.015


@pytest.mark.parametrize("text, names", [('[ratslam]\ngyro_bias_from_views = "yes"\n', "gyro_bias_from_views"),
                                         ("[simulation.imu]\ngyro_nois = 1\n", "gyro_nois"),
                                         ("[ratslam\n", "bad.toml")])
def test_a_bad_config_is_refused_in_one_line_before_any_run(tmp_path, text, names):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, str(SCRIPT), "--config", str(path), "--out", str(out), "--flights", "T1"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and names in p.stderr
    assert not out.exists()


def test_the_table_has_closure_precision_and_recall(evaluate):
    """A column each for closure precision and recall: the mean over the seeds that have one
    (a run without a closure has no precision; a run kept before the metric has neither)."""
    base = {"flight": "laps", "source": "visual_inertial", "silenced": False, "rmse_m": 0.2, "odometry_rmse_m": 1.0,
            "loop_closures": 3, "false_closures": 0, "experiences": 100, "experiences_at_minute": [1]}
    rows = [dict(base, seed=0, closure_precision=1.0, closure_recall=0.25),
            dict(base, seed=1, closure_precision=0.5, closure_recall=0.75),
            dict(base, seed=2, closure_precision=None, closure_recall=0.5),
            dict(base, seed=3)]                                    # kept before the metrics existed
    head, rule, row = evaluate.table(rows, ["laps"], ["visual_inertial"]).splitlines()
    cells = [c.strip() for c in row.strip("|").split("|")]
    names = [c.strip() for c in head.strip("|").split("|")]
    assert len(names) == len(cells) == rule.count("|") - 1
    assert cells[names.index("closure precision")] == "0.75" and cells[names.index("closure recall")] == "0.50"
    assert set(evaluate.KEEP) >= {"closure_precision", "closure_recall", "packet_error_p95_cells"}
    assert evaluate.mean_text([dict(base)], "closure_precision") == ""


@pytest.fixture(scope="module")
def ablate():
    return load_benchmark("ablate_slam")


def test_ablation_rungs_switch_off_what_they_name(ablate):
    """benchmarks/ablate_slam.py's rungs reach the loop's configs: "views" keeps the view
    heading and the bias filter and closes no loop (the match that closes one under the
    default does not, the mechanism), "closures" keeps the closures and drops the two."""
    from test_experience_map import _square_off_by_two_metres

    from slam.run_config import RatSlamConfig

    default = RatSlamConfig()
    views, _ = ablate.evaluate_slam_configs("views")
    assert views.ratslam == default.ratslam and views.experience_map.min_loop_length_m == ablate.NO_CLOSURE_M
    closures, _ = ablate.evaluate_slam_configs("closures")
    assert closures.experience_map == default.experience_map
    assert closures.ratslam.heading_gain == 0.0 and closures.ratslam.gyro_bias_from_views is False
    for cfg, closes in ((default, True), (closures, True), (views, False)):   # 18 m flown, then the match
        em, r = _square_off_by_two_metres(cfg.experience_map)
        assert r.experience_id == 0 and r.loop_closure is closes and em.loop_closures == int(closes)


def test_ablation_table_takes_the_evaluation_and_the_flown_rungs(ablate):
    """The four rungs of a flight: odometry and everything from the evaluation's rows (the same
    seeds), views and closures from the rungs flown; "closures add" = everything - views;
    a seed the evaluation lacks is left out of every rung, a run that ended in an error too."""
    evaluation = [{"flight": "F", "seed": k, "silenced": False, "rmse_m": 1.0 + k, "odometry_rmse_m": 4.0 + k,
                   "loop_closures": 3, "false_closures": 1, "closure_precision": 0.5} for k in (0, 1)]
    evaluation.append({"flight": "F", "seed": 0, "silenced": True, "error": "silent"})
    flown = {("F", "views", 0): {"rmse_m": 2.0, "loop_closures": 0, "false_closures": 0},
             ("F", "views", 1): {"rmse_m": 4.0, "loop_closures": 0, "false_closures": 0},
             ("F", "closures", 0): {"error": "silent"},
             ("F", "closures", 1): {"rmse_m": 3.5, "loop_closures": 2, "false_closures": 0, "closure_precision": 1.0},
             ("F", "views", 7): {"rmse_m": 99.0, "loop_closures": 0, "false_closures": 0}}
    rows = ablate.summary("F", ablate.rung_rows("F", [0, 1, 7], evaluation, flown))
    by = {r["rung"]: r for r in rows}
    assert [r["rung"] for r in rows] == list(ablate.ORDER)
    assert by["odometry"]["rmse_mean_m"] == 4.5 and by["odometry"]["seeds"] == 2
    assert by["views"]["rmse_mean_m"] == 3.0 and by["views"]["rmse_worst_m"] == 4.0
    assert by["closures"]["seeds"] == 1 and by["closures"]["closure_precision"] == 1.0
    assert by["everything"]["rmse_mean_m"] == 1.5 and by["everything"]["false_closures"] == 1.0
    text = ablate.table(rows)
    line = next(s for s in text.splitlines() if s.startswith("| F |"))
    assert "| 4.50 / 5.00 |" in line and "| 3.00 / 4.00 |" in line and "| -1.50 |" in line


def test_tolerance_mechanism_names_what_broke():
    """benchmarks/tolerance_sweeps.py: the mechanism of a break follows its criteria
    (slam.sweep.broken_by) and the pose-cell medians; a row broken by RMSE alone says so."""
    tol = load_benchmark("tolerance_sweeps")
    nominal = {"closure_recall_median": 0.9, "packet_error_p95_cells_median": 1.0, "split_frames_median": 0.0}
    row = {"n": 3, "silent": 0, "broken_by": "recall", "closure_recall_median": 0.3,
           "closure_precision_median": 1.0, "packet_error_p95_cells_median": 5.0, "split_frames_median": 0.0}
    text = tol.mechanism(row, nominal)
    assert "closures lost (recall 0.30 vs 0.90)" in text and "packet slipped" in text and "false" not in text
    assert tol.mechanism(dict(row, broken_by="rmse", packet_error_p95_cells_median=1.5), nominal) == "RMSE only"
    assert tol.mechanism(dict(row, broken_by="rmse", silent=3), nominal).startswith("3 of 3 runs fell silent")
