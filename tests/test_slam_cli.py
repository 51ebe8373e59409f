"""The ``slam simulate`` command (issue 4): outputs, progress, one-line errors; the one
config file of every command (slam.config_file), its shipped examples, and the config.toml
that ``slam run`` writes."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

import slam
from hwsim.support import ParameterError
from slam.cli import main
from slam.config_file import config_tables, config_text, read_config, split_config
from slam.datasets import load_dataset
from slam.run_config import RatSlamConfig, RatSlamParams, simulation_config_for

EXAMPLES = sorted((Path(slam.__file__).resolve().parent / "examples").glob("*.toml"))
#: the fields of metrics.json that are wall times (they differ from run to run)
TIMINGS = ("wall_time_s", "real_time_factor", "time_per_frame_s")


@pytest.fixture()
def small_config(tmp_path) -> Path:
    f = tmp_path / "small.toml"
    f.write_text("[simulation.camera]\nwidth_px = 32\nheight_px = 24\n")
    return f


@pytest.fixture()
def short_flight(tmp_path) -> Path:
    """A 2-second recorded flight (TUM) so that the command runs in well under a second."""
    f = tmp_path / "rec.tum"
    f.write_text("\n".join(f"{0.1 * k!r} {0.3 * k!r} 0.0 2.0 0 0 0 1" for k in range(21)) + "\n")
    return f


def test_simulate_writes_a_dataset_folder(tmp_path, small_config):
    # the command as a user runs it, with tqdm's progress bar forced on: TQDM_DISABLE and
    # the other TQDM_* settings of the calling shell are left out of its environment
    out = tmp_path / "t4"
    env = {k: v for k, v in os.environ.items() if not k.startswith("TQDM_")}
    proc = subprocess.run([sys.executable, "-m", "slam.cli", "simulate", "--trajectory", "T4", "--seed", "0",
                           "--out", str(out), "--config", str(small_config)],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "render T4" in proc.stderr            # progress bar on stderr
    assert f"wrote {out}" in proc.stdout and "T4:" in proc.stdout
    ds = load_dataset(out)
    assert ds.frames.shape[1:] == (24, 32) and len(ds) > 500
    assert math.dist(ds.ground_truth.position_xyz_m[0], ds.ground_truth.position_xyz_m[-1]) < 1.0


def test_plot_with_and_without_a_dataset(tmp_path, small_config, short_flight, capsys, monkeypatch):
    out = tmp_path / "ds"
    assert main(["simulate", "-t", str(short_flight), "--out", str(out), "-c", str(small_config),
                 "--plot", "--no-progress"]) == 0
    png = out / "trajectory.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert capsys.readouterr().err == ""          # --no-progress: stderr stays empty
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "-t", "T5", "--plot"]) == 0   # the figure only, no rendering
    assert (tmp_path / "T5_trajectory.png").stat().st_size > 10_000
    assert main(["simulate", "-t", "T2", "--plot", str(tmp_path / "fig.png")]) == 0
    assert (tmp_path / "fig.png").exists()


def test_existing_folder_needs_force(tmp_path, small_config, short_flight, capsys):
    out = tmp_path / "ds"
    args = ["simulate", "-t", str(short_flight), "--out", str(out), "-c", str(small_config), "--no-progress"]
    assert main(args) == 0
    before = (out / "imu.csv").read_bytes()
    assert main(args + ["--seed", "4"]) == 2
    assert "use --force" in capsys.readouterr().err
    assert (out / "imu.csv").read_bytes() == before
    assert main(args + ["--seed", "4", "--force"]) == 0
    assert (out / "imu.csv").read_bytes() != before


@pytest.mark.parametrize("trajectory, config_text, pattern", [
    ("T7", None, "unknown trajectory 'T7'"),
    ("BAD", None, r"bad\.tum:2: timestamp not increasing"),
    ("T1", "[simulation.camera]\nwidht_px = 3\n", "unknown key 'widht_px'"),
    ("T1", "[camera]\nwidht_px = 3\n", "unknown key 'widht_px'"),      # the flight's tables at the top
    ("T1", "[imu]\naccel_noise_m_s2 = [0.1, nan, 0.1]\n", "accel_noise_m_s2"),
    ("T1", "[ratslam]\nheading_gain = 2.0\n", "heading_gain"),         # every table is checked
    ("missing.txt", None, r"missing\.txt: file not found"),
])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, trajectory, config_text, pattern):
    args = ["simulate", "--out", str(tmp_path / "out"), "--no-progress"]
    if trajectory == "BAD":
        bad = tmp_path / "bad.tum"
        bad.write_text("0 0 0 0 0 0 0 1\n0 1 0 0 0 0 0 1\n")
        trajectory = str(bad)
    elif trajectory == "missing.txt":
        trajectory = str(tmp_path / "missing.txt")
    args += ["--trajectory", trajectory]
    if config_text is not None:
        (tmp_path / "c.toml").write_text(config_text)
        args += ["--config", str(tmp_path / "c.toml")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("slam: error: ") and err.count("\n") == 1
    import re
    assert re.search(pattern, err)
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]  # no temporaries


def test_nothing_to_do_is_an_error(capsys):
    assert main(["simulate", "-t", "T1"]) == 2
    assert "nothing to do" in capsys.readouterr().err


def test_command_line_has_no_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "slam.cli", "simulate", "-t", "T9", "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.startswith("slam: error: unknown trajectory") and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stdout == ""
    assert not (tmp_path / "x").exists()


def _metrics(folder: Path) -> dict:
    m = json.loads((folder / "metrics.json").read_text())
    return {k: v for k, v in m.items() if k not in TIMINGS}


def test_the_config_shapes_read_as_one(tmp_path):
    """One shape: the Rat-SLAM's tables and the flight's under [simulation]; the flight's
    tables at the top (the shape `slam simulate` took) and a dataset.toml read as the same
    file; a table given both ways, or a [simulation] that holds no tables, is refused in
    one line naming the file."""
    body = "[ratslam]\nheading_gain = 0.2\n"
    files = {"new": body + "[simulation.imu]\ngyro_noise_rad_s = [0.0, 0.0, 0.02]\n",
             "top": body + "[imu]\ngyro_noise_rad_s = [0.0, 0.0, 0.02]\n"}
    read = {}
    for name, text in files.items():
        (tmp_path / f"{name}.toml").write_text(text)
        read[name] = read_config(tmp_path / f"{name}.toml")
    assert read["new"].tables() == read["top"].tables() == {
        "ratslam": {"heading_gain": 0.2}, "simulation": {"imu": {"gyro_noise_rad_s": [0.0, 0.0, 0.02]}}}
    assert read["new"].ratslam_config().ratslam.heading_gain == 0.2
    assert read["top"].simulation_config().imu.gyro_noise_rad_s == (0.0, 0.0, 0.02)
    recorded = {"dataset": {"name": "T1"}, "config": {"ground_truth_rate_hz": 50.0, "gps": {"rate_hz": 2.0}}}
    assert split_config(recorded) == ({}, {"ground_truth_rate_hz": 50.0, "gps": {"rate_hz": 2.0}})
    for text, words in (("[imu]\nrate_hz = 50.0\n[simulation.imu]\nrate_hz = 50.0\n", "keep [simulation.imu]"),
                        ("simulation = 3\n", "[simulation] must hold tables"),
                        ("[simulation]\nimu = 3\n", "expected a table"),
                        ("[simulation.lidar]\nrate_hz = 1.0\n", "unknown table [lidar]"),
                        ("[lidar]\nrate_hz = 1.0\n", "unknown table [lidar]")):
        (tmp_path / "bad.toml").write_text(text)
        with pytest.raises(ParameterError) as exc:
            read_config(tmp_path / "bad.toml")
        assert words in str(exc.value) and "bad.toml" in str(exc.value) and "\n" not in str(exc.value)


def test_config_text_reads_back_to_the_same_values(tmp_path):
    """config_text writes every table of a resolved configuration; read back, it is the same
    configuration to the last digit: floats, inf (a gate that is off), vectors, strings."""
    cfg = RatSlamConfig(ratslam=RatSlamParams(heading_gain=0.1 + 0.2, inject_max_cells=math.inf))
    sim = simulation_config_for(cfg)
    path = tmp_path / "c.toml"
    path.write_text(config_text(config_tables(cfg, sim), "a comment\nof two lines"))
    assert path.read_text().startswith("# a comment\n# of two lines\n")
    back = read_config(path)
    assert back.ratslam_config() == cfg and back.ratslam_config().ratslam.heading_gain == 0.1 + 0.2
    assert back.simulation_config(simulation_config_for(cfg)) == sim
    assert back.simulation_config() == sim      # every key is written: the base does not matter


def test_slam_run_writes_the_config_that_flies_the_same_run(tmp_path, short_flight, capsys):
    """`slam run` writes config.toml: every table it ran with (here the RTL router of
    --router), the flight's included; `slam run --config config.toml` with the same flight
    and seed is the same run (metrics but the wall times, estimate, counters) and writes the
    same config.toml. A run of a dataset folder writes no [simulation] (its flight is recorded)."""
    first, again = tmp_path / "first", tmp_path / "again"
    flight = ["run", "-t", str(short_flight), "--seed", "3", "--no-progress", "--no-plot"]
    assert main(flight + ["--router", "rtl", "--out", str(first)]) == 0, capsys.readouterr().err
    text = (first / "config.toml").read_text()
    assert text.startswith(f"# memslam: the configuration `slam run --trajectory {short_flight} --seed 3` ran with")
    assert text.count('router = "rtl"') == 2 and "[simulation.imu]" in text and "inject_max_cells = inf" in text
    assert main(flight + ["--config", str(first / "config.toml"), "--out", str(again)]) == 0, capsys.readouterr().err
    assert (again / "config.toml").read_text() == text
    assert _metrics(again) == _metrics(first) and _metrics(first)["router"]["pose_cells_xyz"] == "rtl"
    for name in ("estimate.tum", "counters.json", "experience_map.csv"):
        assert (again / name).read_bytes() == (first / name).read_bytes(), name
    ds = tmp_path / "ds"
    (tmp_path / "down.toml").write_text("[simulation.down_camera]\nenabled = true\n")
    assert main(["simulate", "-t", str(short_flight), "-c", str(tmp_path / "down.toml"), "--out", str(ds),
                 "--no-progress"]) == 0
    assert main(["run", "-d", str(ds), "--out", str(tmp_path / "d"), "--no-progress", "--no-plot"]) == 0
    text = (tmp_path / "d" / "config.toml").read_text()
    assert "[simulation" not in text and f"--dataset {ds}" in text and "[pose_cells_yaw]" in text


def test_the_examples_ship():
    """slam/examples/*.toml ship with the package (pyproject's package-data) and cover the
    flight's tables, the Rat-SLAM's, an ablation and the RTL periphery."""
    names = {p.stem for p in EXAMPLES}
    assert {"quick", "rtl_periphery", "noisy_imu", "no_view_corrections", "front_camera"} <= names
    pyproject = (Path(slam.__file__).resolve().parent.parent / "pyproject.toml").read_text()
    assert '"examples/*.toml"' in pyproject


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.stem)
def test_an_example_config_flies(example, tmp_path, short_flight, capsys):
    """Each shipped example is a config of every command: `slam run` flies the 2 s flight with
    it, and the run's config.toml is the example resolved (its settings over the defaults);
    `slam simulate` takes it too."""
    tables = read_config(example)
    out = tmp_path / "run"
    assert main(["run", "-t", str(short_flight), "-c", str(example), "--out", str(out), "--no-progress",
                 "--no-plot"]) == 0, capsys.readouterr().err
    assert _metrics(out)["frames"] == 21
    cfg = tables.ratslam_config()
    resolved = read_config(out / "config.toml")
    assert resolved.ratslam_config() == cfg
    assert resolved.simulation_config() == tables.simulation_config(simulation_config_for(cfg))
    assert main(["simulate", "-t", str(short_flight), "-c", str(example), "--plot", str(tmp_path / "f.png")]) == 0
