"""Hostile input (issue 13): each example of the issue, as a user met it, refused or harmless.

Every refusal is exit status 2 and one line on stderr naming the input, with no traceback,
before any work (the work functions are replaced by a stub that fails the test if
reached, :func:`hostile_helpers.no_work`), and with no file left or changed. The
data-loss examples check that nothing is lost; the signal tests run the command as a
process and kill it while it writes. The generated cases are in ``test_fuzz_cli.py``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from hostile_helpers import assert_refused, call, chdir, no_work, shown_lines, snapshot, unwritable_folder
from hwsim.cli import main as hwsim
from slam.cli import main as slam

TINY_TUM = "".join(f"{0.1 * k!r} {0.25 * (0.1 * k) ** 2!r} 0.0 2.0 0 0 0 1\n" for k in range(21))
SMALL_SIM = "[simulation.camera]\nwidth_px = 32\nheight_px = 24\n"
SMALL_RUN = "[pose_cells_xyz]\nshape = [12, 12, 12]\n[pose_cells_yaw]\nshape = [12, 12, 12]\n"
COUNTERS = {"format": "memslam-counters", "version": 1, "duration_s": 1.0,   # a whole version-1 file
            "networks": {"a": {"n_tiles": 1, "tile_rows": 64, "tile_cols": 64, "steps": 1000, "n_neurons": 64,
                               "row_activations": 10, "cell_reads": 640, "column_integrations": 10,
                               "synaptic_events": 640, "output_spikes": 12, "polarity_toggles": 0,
                               "read_conductance_s": 0.5, "neuron_c_f": 9e-7, "neuron_source_j": 1e-9,
                               "neuron_memristor_j": 0.0, "neuron_reset_j": 0.0}}}


@pytest.fixture()
def work(tmp_path):
    """A folder with the usual inputs, as the current folder; no command may start its work."""
    (tmp_path / "tiny.tum").write_text(TINY_TUM)
    (tmp_path / "small.toml").write_text(SMALL_SIM)
    (tmp_path / "run.toml").write_text(SMALL_RUN)
    (tmp_path / "c.json").write_text(json.dumps(COUNTERS))
    with chdir(tmp_path), no_work():
        yield tmp_path


def refused(main, argv, prog, *names, root: Path | None = None):
    """Run ``argv``; it must be refused (one line naming ``names``) and leave ``root`` as it was."""
    before = snapshot(root) if root is not None else None
    line = assert_refused(call(main, argv), prog, *names)
    if root is not None:
        assert snapshot(root) == before, "a refused command left or changed a file"
    return line


def hw(work, *argv, names=()):
    return refused(hwsim, list(argv), "hwsim", *names, root=work)


def sl(work, *argv, names=()):
    return refused(slam, list(argv), "slam", *names, root=work)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A small dataset folder written by `slam simulate` (2 s, 21 frames of 32 x 24, down camera)."""
    d = tmp_path_factory.mktemp("ds")
    (d / "tiny.tum").write_text(TINY_TUM)
    (d / "c.toml").write_text(SMALL_SIM + "[simulation.down_camera]\nenabled = true\nwidth_px = 32\nheight_px = 24\n")
    with chdir(d):
        assert call(slam, ["simulate", "-t", "tiny.tum", "--out", "ds", "-c", "c.toml", "--no-progress"])[0] == 0
    return d / "ds"


# ---------------------------------------------------------------------------------------
# Tracebacks, now one line

LATIN1 = "[neuron]\n# capacitor of the caf\xe9\nc_f = 1e-6\n".encode("latin-1")


@pytest.mark.parametrize("argv", [
    ["validate", "--params", "bad.toml"],
    ["figures", "--params", "bad.toml", "--out", "figs"],
    ["fmu", "build", "--params", "bad.toml", "-o", "t.fmu"],
])
def test_a_config_that_is_not_utf8_is_one_line(work, argv):
    (work / "bad.toml").write_bytes(LATIN1)
    hw(work, *argv, names=("bad.toml", "UTF-8"))


@pytest.mark.parametrize("argv", [
    ["simulate", "-t", "T1", "--config", "bad.toml", "--out", "o"],
    ["run", "-t", "T1", "--config", "bad.toml", "--out", "o"],
    ["compare", "-t", "T1", "--config", "bad.toml", "--out", "o"],
    ["stats", "-t", "T1", "--runs", "2", "--config", "bad.toml", "--out", "o"],
    ["sweep", "-t", "T1", "-a", "noise_scale", "-v", "1", "--seeds", "1", "--config", "bad.toml", "--out", "o"],
])
def test_a_slam_config_that_is_not_utf8_is_one_line(work, argv):
    (work / "bad.toml").write_bytes(LATIN1)
    sl(work, *argv, names=("bad.toml", "UTF-8"))


@pytest.mark.parametrize("table, words", [
    ("[memristor]\nmu_v_m2_per_v_s = 1e300\n", ["mu_v_m2_per_v_s"]),
    ("[memristor]\nd_m = 1e-300\n", ["d_m"]),
    ("[memristor]\nr_on_ohm = 1e-300\n", ["r_on_ohm"]),
    ("[neuron]\nv_th_v = 1e300\n", ["v_th_v"]),
    ("[neuron]\ndt_s = 5e-324\n", ["dt_s"]),
])
def test_numeric_extremes_are_refused_by_name(work, table, words):
    (work / "p.toml").write_text(table)
    hw(work, "validate", "--params", "p.toml", names=("p.toml", *words))


def test_counters_beyond_a_64_bit_count_are_refused(work):
    doc = json.loads(json.dumps(COUNTERS))
    doc["networks"]["a"]["synaptic_events"] = 10**400
    (work / "big.json").write_text(json.dumps(doc))
    hw(work, "report", "--counters", "big.json", names=("big.json", "synaptic_events"))
    (work / "digits.json").write_text('{"format": "memslam-counters", "duration_s": ' + "9" * 5000 + "}")
    hw(work, "report", "--counters", "digits.json", names=("digits.json", "invalid JSON"))


def test_netlist_seed_minus_one(work):
    hw(work, "netlist", "--rows", "4", "--cols", "4", "--seed", "-1", "-o", "t.cir", names=("--seed",))


def test_netlist_duration_1e6_is_refused_with_the_estimate(work):
    t0 = time.perf_counter()
    line = hw(work, "netlist", "--rows", "4", "--cols", "4", "--duration-s", "1e6", "-o", "t.cir",
              names=("--duration-s", "SPICE steps"))
    assert "1e+11" in line and time.perf_counter() - t0 < 5
    hw(work, "netlist", "--rows", "100000", "--cols", "100000", "-o", "t.cir", names=("memory", "TiB"))
    hw(work, "netlist", "--network", "1000x1000x1000", "-o", "net", names=("memory",))


def test_an_output_path_that_is_a_folder_or_cannot_be_written(work):
    (work / "adir").mkdir()
    hw(work, "netlist", "--rows", "2", "--cols", "2", "-o", "adir", names=("adir", "is a folder"))
    ro = unwritable_folder(work)
    hw(work, "netlist", "--rows", "2", "--cols", "2", "-o", str(ro / "t.cir"), names=(str(ro), "cannot write"))
    hw(work, "report", "--counters", "c.json", "--plot", "adir", names=("adir",))
    sl(work, "simulate", "-t", "tiny.tum", "--out", str(ro / "ds"), names=(str(ro), "cannot write"))
    sl(work, "run", "-t", "T1", "--out", str(ro / "r"), names=(str(ro), "cannot write"))


@pytest.mark.parametrize("command, text, words", [
    ("simulate", '[camera]\nwidth_px = "a"\n', ["width_px"]),
    ("simulate", "[imu]\ngyro_noise_rad_s = [1, 2]\n", ["gyro_noise_rad_s"]),
    ("simulate", "camera = 3\n", ["camera"]),
    ("run", "[pose_cells_xyz]\nshape = 24\n", ["shape"]),
    ("run", "[pose_cells_xyz]\nshape = [inf, 24, 24]\n", ["shape", "inf"]),
    ("run", "[pose_cells_yaw]\nshape = [24, nan, 36]\n", ["shape", "nan"]),
    ("run", "[pose_cells_yaw]\nshape = [24, 24, -inf]\n", ["shape", "-inf"]),
    ("run", "[neuron]\nc_f = [1]\n", ["c_f"]),
    ("run", "[local_view]\ncamera = 7\n", ["camera"]),
])
def test_config_values_of_the_wrong_type_or_shape(work, command, text, words):
    (work / "bad.toml").write_text(text)
    sl(work, command, "-t", "T1", "--config", "bad.toml", "--out", "o", names=("bad.toml", *words))


# ---------------------------------------------------------------------------------------
# A hang, now refused at once

def test_a_capacitor_of_1e300_farad_is_refused_not_simulated(work):
    (work / "big.toml").write_text("[neuron]\nc_f = 1e300\n")
    t0 = time.perf_counter()
    for argv in (["validate", "--params", "big.toml"], ["figures", "--params", "big.toml", "--out", "f"],
                 ["cosim", "--fmu", "big.toml", "--duration-s", "1", "--bias-a", "1e-6", "-o", "r.json"]):
        hw(work, *argv, names=("big.toml",))
    sl(work, "run", "-t", "T1", "-c", "big.toml", "--out", "o", names=("big.toml", "c_f"))
    assert time.perf_counter() - t0 < 10


# ---------------------------------------------------------------------------------------
# Nonsense accepted, now refused

def test_validate_with_no_spike_in_any_case_is_not_a_pass(work):
    (work / "high.toml").write_text("[neuron]\nv_th_v = 10.0\n")   # 10 V: 3 uA through 16 kohm never get there
    line = hw(work, "validate", "--quick", "--params", "high.toml", names=("high.toml", "no case spikes"))
    assert "rheobase" in line


def test_validate_refuses_a_reset_no_neuron_has(work):
    # both resets have a SPICE twin (netlists/mlif_neuron.lib, mlif_neuron_alt.lib); a third
    # would compare nothing with something
    (work / "alt.toml").write_text('[neuron]\nreset = "sideways"\n')
    hw(work, "validate", "--params", "alt.toml", names=("alt.toml", "reset"))


def test_a_deck_whose_stimulus_lies_outside_its_time(work):
    (work / "late.csv").write_text("time_s,row\n0.001,0\n5.0,1\n")
    hw(work, "netlist", "--rows", "2", "--cols", "2", "--spikes", "late.csv", "--duration-s", "0.01", "-o", "t.cir",
       names=("late.csv", "outside the simulated time"))
    hw(work, "netlist", "--network", "3x3x3", "--spikes", "late.csv", "--duration-s", "0.01", "-o", "net",
       names=("late.csv", "outside the simulated time"))


def test_reports_are_json_without_infinity(work, capsys):
    # a profile whose prices make the energy overflow: an error naming it, not "Infinity"
    doc = json.loads(json.dumps(COUNTERS))
    doc["duration_s"] = 1e300
    doc["networks"]["a"]["n_tiles"] = 2**62
    (work / "huge.json").write_text(json.dumps(doc))
    (work / "hot.toml").write_text('name = "hot"\nkind = "memristive"\nstatic_tile_w = 1000.0\n')
    hw(work, "report", "--counters", "huge.json", "--profile", "hot.toml", "--format", "json",
       names=("hot", "static", "not a finite number"))
    # a read conductance no device has is refused as a counter
    doc = json.loads(json.dumps(COUNTERS))
    doc["networks"]["a"]["read_conductance_s"] = 1e308
    (work / "siemens.json").write_text(json.dumps(doc))
    hw(work, "report", "--counters", "siemens.json", names=("siemens.json", "read_conductance_s"))
    # a counters file with NaN or Infinity is not JSON
    (work / "inf.json").write_text(json.dumps(COUNTERS).replace("1.0,", "Infinity,", 1))
    hw(work, "report", "--counters", "inf.json", names=("inf.json", "JSON"))
    # a report without events has no per-event figures: null, never NaN
    empty = json.loads(json.dumps(COUNTERS))
    empty["networks"]["a"].update(synaptic_events=0, output_spikes=0)
    (work / "empty.json").write_text(json.dumps(empty))
    code, out, err = call(hwsim, ["report", "--counters", "empty.json", "--format", "json"])
    assert code == 0, err

    def strict(name):
        raise ValueError(f"{name} in the output")

    doc = json.loads(out, parse_constant=strict)
    assert doc["profiles"]["digital-loihi"]["energy_per_spike_j"] is None


def test_json_writers_refuse_non_finite_numbers(tmp_path):
    from hwsim import RunCounters, save_counters
    from hwsim import NetworkCounters
    from hwsim.support import MemslamError, ParameterError, dumps_json

    assert dumps_json({"a": [1.0, math.nan]}, nan_as_null=True) == '{"a": [1.0, null]}'
    with pytest.raises(MemslamError, match=r"x\.a\[1\] = nan"):
        dumps_json({"a": [1.0, math.nan]}, "x")
    with pytest.raises(ParameterError, match="finite"):
        RunCounters(duration_s=math.inf, networks={"a": NetworkCounters()})
    save_counters(tmp_path / "c.json", RunCounters(duration_s=1.0, networks={"a": NetworkCounters()}))
    assert "NaN" not in (tmp_path / "c.json").read_text()


def test_a_flight_at_1e9_metres_per_second(work):
    (work / "fast.tum").write_text("0 0 0 1 0 0 0 1\n1e-9 1 0 1 0 0 0 1\n1 2 0 1 0 0 0 1\n")
    sl(work, "simulate", "-t", "fast.tum", "--out", "o", names=("fast.tum", "m/s"))
    (work / "far.tum").write_text("0 0 0 1 0 0 0 1\n1 1e9 0 1 0 0 0 1\n")
    sl(work, "simulate", "-t", "far.tum", "--out", "o", names=("far.tum", "from the origin"))


@pytest.mark.parametrize("main, prog, argv, names", [
    (slam, "slam", ["run", "-t", "T1", "-c", "grid.toml", "--out", "o"], ["grid.toml", "shape"]),
    (slam, "slam", ["simulate", "-t", "T1", "-c", "width.toml", "--out", "o"], ["width.toml", "width_px"]),
    (hwsim, "hwsim", ["netlist", "--network", "6.5x6x8", "-o", "net"], ["6.5x6x8"]),
    (hwsim, "hwsim", ["netlist", "--rows", "2.5", "--cols", "2", "-o", "t.cir"], ["--rows"]),
    (hwsim, "hwsim", ["netlist", "--network", "6x6x8", "--radius-cells", "1.5", "-o", "net"], ["--radius-cells"]),
    (hwsim, "hwsim", ["fmu", "build", "--neurons", "64.5", "-o", "t.fmu"], ["--neurons"]),
])
def test_fractional_grid_sizes(work, main, prog, argv, names):
    (work / "grid.toml").write_text("[pose_cells_xyz]\nshape = [24.5, 24, 24]\n")
    (work / "width.toml").write_text("[camera]\nwidth_px = 32.5\n")
    refused(main, argv, prog, *names, root=work)


@pytest.mark.parametrize("main, prog, argv, names", [
    (slam, "slam", ["run", "-t", "T1", "-c", "nan.toml", "--out", "o"], ["nan.toml", "exc_current_a"]),
    (slam, "slam", ["simulate", "-t", "T1", "-c", "imu.toml", "--out", "o"], ["imu.toml", "rate_hz"]),
    (hwsim, "hwsim", ["validate", "--params", "cf.toml"], ["cf.toml", "c_f"]),
    (hwsim, "hwsim", ["netlist", "--rows", "2", "--cols", "2", "--gain", "nan", "-o", "t.cir"], ["--gain"]),
    (hwsim, "hwsim", ["cosim", "--fmu", "t.fmu", "--duration-s", "nan", "--bias-a", "1e-6", "-o", "r.json"],
     ["--duration-s"]),
])
def test_nan_parameters(work, main, prog, argv, names):
    (work / "nan.toml").write_text("[pose_cells_xyz]\nexc_current_a = nan\n")
    (work / "imu.toml").write_text("[imu]\nrate_hz = nan\n")
    (work / "cf.toml").write_text("[neuron]\nc_f = nan\n")
    refused(main, argv, prog, *names, root=work)


def test_run_with_a_dataset_and_a_trajectory_is_ambiguous(work, dataset):
    sl(work, "run", "--dataset", str(dataset), "--trajectory", "T1", "--out", "o",
       names=("--trajectory T1", f"--dataset {dataset}"))


# ---------------------------------------------------------------------------------------
# Data loss, now impossible

def test_force_replaces_only_a_folder_memslam_wrote(work):
    mine = work / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("three years of work")
    for argv in (["simulate", "-t", "tiny.tum", "--out", "mine", "--force"],
                 ["run", "-t", "T1", "--out", "mine", "--force"],
                 ["compare", "-t", "T1", "--out", "mine", "--force"]):
        sl(work, *argv, names=("mine", "not written by memslam"))
    for argv in (["figures", "--out", "mine", "--force"],
                 ["netlist", "--network", "3x3x3", "-o", "mine", "--force"]):
        hw(work, *argv, names=("mine", "not written by memslam"))
    for argv in (["stats", "-t", "T1", "--runs", "2", "--out", "mine"],
                 ["sweep", "-t", "T1", "-a", "noise_scale", "-v", "1", "--seeds", "1", "--out", "mine"]):
        sl(work, *argv, names=("mine", "not a results folder"))
    assert (mine / "thesis.tex").read_text() == "three years of work"


def test_force_replaces_a_dataset_memslam_wrote_as_a_whole(tmp_path):
    (tmp_path / "tiny.tum").write_text(TINY_TUM)
    (tmp_path / "c.toml").write_text(SMALL_SIM)
    with chdir(tmp_path):
        args = ["simulate", "-t", "tiny.tum", "-c", "c.toml", "--out", "ds", "--no-progress"]
        assert call(slam, args)[0] == 0
        (tmp_path / "ds" / "stale.txt").write_text("x")
        assert_refused(call(slam, args), "slam", "ds", "--force")
        assert call(slam, args + ["--force", "--seed", "3"])[0] == 0
    assert not (tmp_path / "ds" / "stale.txt").exists() and (tmp_path / "ds" / ".memslam").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "ds", "tiny.tum"]   # no temporaries


def test_a_network_is_replaced_as_a_whole(tmp_path):
    with chdir(tmp_path):
        assert call(hwsim, ["netlist", "--network", "6x6x8", "--rows", "16", "--cols", "16",
                            "--duration-s", "0.002", "-o", "net"])[0] == 0
        first = sorted(p.name for p in (tmp_path / "net").glob("tile_*.cir"))
        before = snapshot(tmp_path)
        # without --force an earlier network is kept as it is
        assert_refused(call(hwsim, ["netlist", "--network", "3x3x3", "--rows", "9", "--cols", "9",
                                    "--duration-s", "0.002", "-o", "net"]), "hwsim", "net", "--force")
        assert snapshot(tmp_path) == before
        assert call(hwsim, ["netlist", "--network", "3x3x3", "--rows", "9", "--cols", "9",
                            "--duration-s", "0.002", "-o", "net", "--force"])[0] == 0
    decks = sorted(p.name for p in (tmp_path / "net").glob("tile_*.cir"))
    index = (tmp_path / "net" / "index.csv").read_text().splitlines()[1:]
    assert decks == sorted(ln.split(",")[0] for ln in index)   # no stale deck beside the new index
    assert len(first) > len(decks)


@pytest.mark.parametrize("main, prog, argv, target", [
    (hwsim, "hwsim", ["netlist", "--rows", "2", "--cols", "2", "-o", "out.cir"], "out.cir"),
    (hwsim, "hwsim", ["report", "--counters", "c.json", "--plot", "out.png"], "out.png"),
    (hwsim, "hwsim", ["rtl", "synth", "--out", "out.json"], "out.json"),
    (hwsim, "hwsim", ["fmu", "build", "-o", "out.fmu"], "out.fmu"),
    (hwsim, "hwsim", ["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--bias-a", "1e-6", "-o", "out.json"],
     "out.json"),
    (hwsim, "hwsim", ["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--bias-a", "1e-6", "-o", "r.json",
                      "--spikes", "out.csv"], "out.csv"),
    (slam, "slam", ["simulate", "-t", "T1", "--plot", "out.png"], "out.png"),
])
def test_no_command_overwrites_a_file_without_force(work, main, prog, argv, target):
    import zipfile

    with zipfile.ZipFile(work / "t.fmu", "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
    (work / target).write_bytes(b"the user's own file")
    refused(main, argv, prog, target, "--force", root=work)


@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_while_writing_leaves_no_partial_folder(tmp_path, sig, status):
    (tmp_path / "c.toml").write_text("[camera]\nwidth_px = 160\nheight_px = 120\n"
                                     "[down_camera]\nenabled = true\nwidth_px = 160\nheight_px = 120\n")
    proc = subprocess.Popen([sys.executable, "-m", "slam.cli", "simulate", "-t", "T1", "--out", "out",
                             "-c", "c.toml", "--no-progress"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while proc.poll() is None and not list(tmp_path.glob(".out.*.tmp")) and time.monotonic() < deadline:
        time.sleep(0.005)
    assert proc.poll() is None, "the command ended before it started writing"
    time.sleep(0.2)   # well inside the writing of about 1,000 PNG files
    assert any(p.is_dir() for p in tmp_path.glob(".out.*.tmp")), "no longer writing: the test cannot check"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"], "a partial output was left"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_inside_a_file_writer_removes_its_temporary(tmp_path, sig):
    script = textwrap.dedent(f"""
        import sys, time
        from hwsim.support import atomic_path
        with atomic_path({str(tmp_path / 'out.txt')!r}) as tmp:
            tmp.write_text("half")
            print("writing", flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "writing"
    assert [p.name for p in tmp_path.iterdir()][0].startswith(".out.txt.")
    proc.send_signal(sig)
    proc.communicate(timeout=30)
    assert proc.returncode != 0 and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_created_files_and_folders_follow_the_umask(tmp_path, umask):
    (tmp_path / "tiny.tum").write_text(TINY_TUM)
    (tmp_path / "c.toml").write_text(SMALL_SIM)
    old = os.umask(umask)
    try:
        with chdir(tmp_path):
            assert call(hwsim, ["netlist", "--rows", "2", "--cols", "2", "-o", "t.cir"])[0] == 0
            assert call(slam, ["simulate", "-t", "tiny.tum", "-c", "c.toml", "--out", "ds",
                               "--no-progress"])[0] == 0
    finally:
        os.umask(old)
    assert (tmp_path / "t.cir").stat().st_mode & 0o777 == 0o666 & ~umask
    assert (tmp_path / "ds").stat().st_mode & 0o777 == 0o777 & ~umask
    for name in ("dataset.toml", "groundtruth.tum", "front/000000.png", ".memslam"):
        assert (tmp_path / "ds" / name).stat().st_mode & 0o777 == 0o666 & ~umask, name


# ---------------------------------------------------------------------------------------
# Truncated or changed data, now refused by name

def _copy(dataset: Path, tmp_path: Path) -> Path:
    d = tmp_path / "ds"
    shutil.copytree(dataset, d)
    return d


def _edit_last_digit(path: Path, line: int) -> None:
    """Change the last digit of a line: the file still parses, its numbers differ."""
    lines = path.read_text().splitlines(keepends=True)
    text = lines[line].rstrip("\n")
    lines[line] = text[:-1] + ("1" if text[-1] != "1" else "2") + "\n"
    path.write_text("".join(lines))


def _truncate_lines(path: Path, keep: int) -> None:
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:keep]))


@pytest.mark.parametrize("damage, words", [
    (lambda d: _truncate_lines(d / "frames.csv", 12), ["frames.csv", "holds 11 rows", "frames = 21"]),
    (lambda d: _truncate_lines(d / "imu.csv", 150), ["imu.csv", "holds 149 rows", "imu_samples = 201"]),
    (lambda d: _truncate_lines(d / "gps.csv", 5), ["gps.csv", "gps_samples"]),
    (lambda d: _truncate_lines(d / "altimeter.csv", 5), ["altimeter.csv", "altimeter_samples"]),
    (lambda d: _truncate_lines(d / "groundtruth.tum", 100), ["groundtruth.tum", "ground_truth_samples"]),
    (lambda d: (d / "front" / "000004.png").write_bytes((d / "front" / "000005.png").read_bytes()),
     ["000004.png", "SHA-256"]),
    (lambda d: (d / "down" / "000002.png").unlink(), ["000002.png", "not found"]),
    (lambda d: _edit_last_digit(d / "imu.csv", 10), ["imu.csv", "SHA-256"]),
    (lambda d: (d / "dataset.toml").write_text((d / "dataset.toml").read_text().replace("frames = 21", "frames = 30")),
     ["frames.csv", "frames = 30"]),
])
def test_a_dataset_that_does_not_match_its_declaration_is_refused(tmp_path, dataset, damage, words):
    d = _copy(dataset, tmp_path)
    damage(d)
    with chdir(tmp_path), no_work():
        sl(tmp_path, "run", "--dataset", "ds", "--out", "r", names=words)


def test_an_old_dataset_without_checksums_is_read_with_a_warning(tmp_path, dataset):
    import tomllib

    import tomli_w

    from slam.datasets import load_dataset

    d = _copy(dataset, tmp_path)
    doc = tomllib.loads((d / "dataset.toml").read_text())
    del doc["files"]
    doc["dataset"]["format_version"] = 1
    (d / "dataset.toml").write_text(tomli_w.dumps(doc))
    from hwsim.support import MemslamWarning

    with pytest.warns(MemslamWarning, match="no checksums"):
        ds = load_dataset(d)
    assert len(ds) == 21
    _truncate_lines(d / "imu.csv", 150)   # its counts are still checked
    with pytest.raises(Exception, match="imu_samples"), pytest.warns(MemslamWarning):
        load_dataset(d)
    # from the command line the warning is one line
    with chdir(tmp_path), no_work():
        code, _, err = call(slam, ["run", "--dataset", "ds", "--out", "r"])
    assert code == 2 and shown_lines(err)[0].startswith("slam: warning: ") and len(shown_lines(err)) == 2


def test_frame_names_must_stay_inside_the_folder(tmp_path, dataset):
    d = _copy(dataset, tmp_path)
    (d / "frames.csv").write_text((d / "frames.csv").read_text().replace("front/000003.png", "../../x.png"))
    with chdir(tmp_path), no_work():
        sl(tmp_path, "run", "--dataset", "ds", "--out", "r", names=("../../x.png",))


# ---------------------------------------------------------------------------------------
# Late errors, now early

def test_the_output_is_checked_before_the_run(work):
    ro = unwritable_folder(work)
    sl(work, "run", "-t", "T1", "--out", str(ro / "out"), names=(str(ro),))   # no_work(): before any flight
    sl(work, "compare", "-t", "T1", "--out", str(ro / "out"), names=(str(ro),))
    hw(work, "cosim", "--fmu", "c.json", "--duration-s", "1", "--bias-a", "1e-6", "-o", str(ro / "r.json"),
       names=("c.json",))


def test_a_parameter_that_makes_the_energy_infinite_is_refused_before_the_run(work):
    (work / "e.toml").write_text("[neuron]\nc_f = 1e300\n")
    sl(work, "run", "-t", "T1", "-c", "e.toml", "--out", "o", names=("e.toml", "c_f"))
    (work / "m.toml").write_text("[memristor]\nmu_v_m2_per_v_s = 1e300\n")
    sl(work, "stats", "-t", "T1", "--runs", "3", "-c", "m.toml", "--out", "o", "--workers", "0",
       names=("m.toml", "mu_v_m2_per_v_s"))


def test_requests_beyond_the_machine_are_refused_with_the_estimate(work):
    line = sl(work, "stats", "-t", "T1", "--runs", "4", "--workers", "512", "--out", "o", names=("memory", "512"))
    assert "GiB" in line or "TiB" in line
    sl(work, "simulate", "-t", "T1", "--out", "o", "--max-memory-gb", "0.01", names=("--max-memory-gb", "MiB"))
    sl(work, "stats", "-t", "T1", "--runs", "1000", "--out", "o", "--max-hours", "1", names=("--max-hours",))
    (work / "long.tum").write_text("0.0 0 0 1 0 0 0 1\n1000000.0 1 0 1 0 0 0 1\n")
    sl(work, "simulate", "-t", "long.tum", "--out", "o", names=("long.tum", "memory"))
    (work / "huge.toml").write_text("[pose_cells_xyz]\nshape = [500, 500, 500]\n")
    sl(work, "run", "-t", "T1", "-c", "huge.toml", "--out", "o", names=("memory",))
    hw(work, "cosim", "--fmu", "c.json", "--duration-s", "1", "--bias-a", "1e-6", "-o", "r.json",
       names=("c.json", "not an FMU"))


# ---------------------------------------------------------------------------------------
# Usage errors are one line too

@pytest.mark.parametrize("main, prog, argv, names", [
    (hwsim, "hwsim", ["profiles", "extra"], ["extra"]),
    (hwsim, "hwsim", ["netlist", "--bogus", "-o", "x.cir"], ["--bogus"]),
    (hwsim, "hwsim", ["nonsense"], ["nonsense"]),
    (hwsim, "hwsim", ["rtl"], ["RTL_COMMAND"]),
    (slam, "slam", ["stats", "-t", "T1", "--runs", "1e9", "--out", "o"], ["--runs"]),
    (slam, "slam", ["stats", "-t", "T1", "--runs", "2", "--out", "o", "--workers", "-1"], ["--workers"]),
    (slam, "slam", ["simulate"], ["--trajectory"]),
])
def test_usage_errors_are_one_line(work, main, prog, argv, names):
    refused(main, argv, prog, *names, root=work)


# ---------------------------------------------------------------------------------------
# Found here in the parameters of the SLAM loop and the neuron: each was once accepted (or
# crashed) and is now refused with a ParameterError (or runs)

@pytest.mark.parametrize("key", ["exc_current_a", "bias_a", "view_current_a", "global_inh_a_per_spike"])
def test_pose_cells_refuse_currents_beyond_any_circuit(key):
    from slam.errors import InputError
    from slam.run_config import ratslam_config_from_mapping

    with pytest.raises((InputError, ValueError)):
        ratslam_config_from_mapping({"pose_cells_xyz": {key: 1e300}})


@pytest.mark.parametrize("key, value", [("ring_count", 1e300), ("bearing_count", 10**30),
                                        ("ring_samples", 1e300), ("profile_width_px", 1e300)])
def test_local_view_refuses_absurd_sizes(key, value):
    from slam.run_config import ratslam_config_from_mapping

    with pytest.raises(ValueError):
        ratslam_config_from_mapping({"local_view": {key: value}})


@pytest.mark.parametrize("table, key, value", [("pose_cells_xyz", "decode_steps", 10**30),
                                               ("experience_map", "relaxation_loops", 1e300)])
def test_loop_counts_must_be_sane_integers(table, key, value):
    from slam.run_config import ratslam_config_from_mapping

    with pytest.raises(ValueError):
        ratslam_config_from_mapping({table: {key: value}})


def test_run_metrics_are_valid_json(tmp_path):
    from hwsim import RunCounters
    from hwsim import NetworkCounters
    from slam.run_metrics import RunResult
    from slam.run_writer import write_run

    class Map:
        def to_csv(self, path):
            Path(path).write_text("id\n")

        def links_to_csv(self, path):
            Path(path).write_text("a,b\n")

    z = np.zeros((2, 3))
    r = RunResult(np.array([0.0, 0.1]), z, np.zeros(2), z, np.zeros(2), z, np.zeros(2), Map(),
                  RunCounters(duration_s=0.2, networks={"a": NetworkCounters()}),
                  {"trajectory": "x", "frames": 2, "rmse_m": math.nan, "odometry_rmse_m": 0.0}, {})
    write_run(r, tmp_path / "run", plot=False)

    def strict(name):
        raise ValueError(name)

    json.loads((tmp_path / "run" / "metrics.json").read_text(), parse_constant=strict)


def test_the_euler_reference_path_runs():
    from hwsim import simulate_neuron

    simulate_neuron(np.full(5, 1.5e-6), dt_s=1e-3, method="euler")


# ---------------------------------------------------------------------------------------
# Issue 33: an output that resolves to an input is refused, with or without --force, and
# nothing fed in changes on disk

def _memslam_folder(path: Path) -> Path:
    path.mkdir()
    (path / ".memslam").write_text("memslam output folder\n")
    return path


def test_a_run_folder_that_holds_its_dataset_is_refused_even_with_force(work, dataset):
    res = _memslam_folder(work / "res")
    shutil.copytree(dataset, res / "ds")
    sl(work, "run", "--dataset", "res/ds", "--out", "res", "--force", names=("res", "--dataset res/ds", "holds"))
    sl(work, "run", "--dataset", "res/ds", "--out", "res/ds", "--force", names=("--dataset res/ds", "is the input"))
    sl(work, "run", "--dataset", "res/ds", "--out", "res/ds/run", names=("--dataset res/ds", "inside"))
    (work / "link").symlink_to("res")   # through a link, the same folder
    sl(work, "run", "--dataset", "res/ds", "--out", "link", "--force", names=("link", "--dataset res/ds"))


@pytest.mark.parametrize("argv, names", [
    (["simulate", "-t", "res/flight.tum", "--out", "res", "--force"], ("--trajectory res/flight.tum", "holds")),
    (["simulate", "-t", "tiny.tum", "-c", "res/c.toml", "--out", "res", "--force"], ("--config res/c.toml",)),
    (["run", "-t", "res/flight.tum", "--out", "res", "--force"], ("--trajectory res/flight.tum",)),
    (["compare", "-t", "T1", "-c", "res/c.toml", "--out", "res", "--force"], ("--config res/c.toml",)),
    (["simulate", "-t", "tiny.tum", "--out", "tiny.tum", "--force"], ("--trajectory tiny.tum", "is the input")),
    (["stats", "-t", "T1", "--runs", "2", "-c", "run.toml", "--out", "run.toml"], ("--config run.toml",)),
    (["sweep", "-t", "tiny.tum", "-a", "noise_scale", "-v", "1", "--seeds", "1", "--out", "tiny.tum"],
     ("--trajectory tiny.tum",)),
])
def test_slam_outputs_never_replace_their_inputs(work, argv, names):
    res = _memslam_folder(work / "res")
    (res / "flight.tum").write_text(TINY_TUM)
    (res / "c.toml").write_text(SMALL_SIM)
    sl(work, *argv, names=names)


def _link(work: Path, kind: str, target: str, name: str) -> str:
    (os.link if kind == "hard" else os.symlink)(work / target if kind == "hard" else target, work / name)
    return name


@pytest.mark.parametrize("kind", ["same", "symlink", "hard"])
@pytest.mark.parametrize("argv, target, names", [
    (["netlist", "--rows", "2", "--cols", "2", "--weights", "w.csv", "-o", "OUT", "--force"], "w.csv", ("--weights",)),
    (["netlist", "--rows", "2", "--cols", "2", "--spikes", "s.csv", "-o", "OUT", "--force"], "s.csv", ("--spikes",)),
    (["report", "--counters", "c.json", "--plot", "OUT", "--force"], "c.json", ("--counters",)),
    (["fmu", "build", "--params", "p.toml", "-o", "OUT", "--force"], "p.toml", ("--params",)),
    (["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--stimulus", "s.csv", "-o", "r.json", "--spikes", "OUT",
      "--force"], "s.csv", ("--stimulus",)),
    (["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--stimulus", "s.csv", "-o", "OUT", "--force"], "s.csv",
     ("--stimulus",)),
])
def test_hwsim_outputs_never_replace_their_inputs(work, kind, argv, target, names):
    import zipfile

    with zipfile.ZipFile(work / "t.fmu", "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
    (work / "w.csv").write_text("1,0\n0,1\n")
    (work / "s.csv").write_text("time_s,row\n0.001,0\n" if argv[0] == "netlist" else "time_s,n0\n0,1e-6\n")
    (work / "p.toml").write_text("[neuron]\nc_f = 1e-6\n")
    suffix = {"report": ".png", "fmu": ".fmu"}.get(argv[0], ".csv" if "--spikes" in argv[-3:] else ".cir")
    out = target if kind == "same" else _link(work, kind, target, "out" + suffix)
    hw(work, *[out if a == "OUT" else a for a in argv], names=(out, *names))


def test_folders_of_hwsim_never_hold_or_lie_in_their_inputs(work, monkeypatch):
    net = _memslam_folder(work / "net")
    (net / "s.csv").write_text("time_s,row\n0.001,0\n")
    hw(work, "netlist", "--network", "3x3x3", "--spikes", "net/s.csv", "-o", "net", "--force",
       names=("net", "--spikes net/s.csv", "holds"))
    figs = _memslam_folder(work / "figs")
    (figs / "p.toml").write_text("[neuron]\nc_f = 1e-6\n")
    hw(work, "figures", "--params", "figs/p.toml", "--out", "figs", "--force", names=("figs", "--params figs/p.toml"))
    rtl = work / "rtl"
    rtl.mkdir()
    (rtl / "event_router.v").write_text("module event_router; endmodule\n")
    monkeypatch.setenv("MEMSLAM_RTL", str(rtl))
    hw(work, "rtl", "synth", "--out", "rtl/cells.json", names=("rtl/cells.json", "inside", "Verilog"))


def test_a_forced_run_replaces_its_output_and_no_input(tmp_path):
    (tmp_path / "w.csv").write_text("1,0\n0,1\n")
    (tmp_path / "t.cir").write_text("* an old deck\n")
    before = snapshot(tmp_path)
    with chdir(tmp_path):
        code, _, err = call(hwsim, ["netlist", "--rows", "2", "--cols", "2", "--weights", "w.csv", "-o", "t.cir",
                                    "--force"])
    assert code == 0, err
    after = snapshot(tmp_path)
    assert {k for k in before if before[k] != after.get(k)} == {"t.cir"} and set(after) == set(before)


@pytest.mark.parametrize("main, prog, argv", [
    (slam, "slam", ["run", "-t", "T1", "--out", "loop"]),
    (slam, "slam", ["simulate", "-t", "tiny.tum", "--out", "loop"]),
    (slam, "slam", ["stats", "-t", "T1", "--runs", "2", "--out", "loop"]),
    (hwsim, "hwsim", ["netlist", "--network", "3x3x3", "-o", "loop"]),
    (hwsim, "hwsim", ["netlist", "--rows", "2", "--cols", "2", "-o", "loop"]),
    (hwsim, "hwsim", ["figures", "--out", "loop"]),
    (hwsim, "hwsim", ["report", "--counters", "c.json", "--plot", "loop.png"]),
    (hwsim, "hwsim", ["report", "--counters", "loop.json"]),
])
def test_an_output_or_input_that_is_a_symlink_loop(work, main, prog, argv):
    (work / "loop").symlink_to("loop")
    (work / "loop.png").symlink_to("loop.png")
    (work / "loop.json").symlink_to("loop.json")
    refused(main, argv, prog, "loop", root=work)


# ---------------------------------------------------------------------------------------
# Issue 33: a result that counts or prices nothing that was asked for is an error

def _fmu(work: Path) -> None:
    import zipfile

    with zipfile.ZipFile(work / "t.fmu", "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")


@pytest.mark.parametrize("stimulus, extra, names", [
    ("time_s,n0,n1\n0,-1e-6,-2e-6\n0.5,0,-1e-6\n", [], ("s.csv", "positive current")),
    ("time_s,n0\n0,0\n", [], ("s.csv", "0 A")),
    ("time_s,n0\n0,1e-6\n", ["--bias-a=-2e-6"], ("s.csv", "--bias-a -2e-06")),
    (None, ["--bias-a=-1e-6"], ("--bias-a -1e-06", "positive current")),
])
def test_a_cosim_that_no_positive_current_drives_is_refused(work, stimulus, extra, names):
    _fmu(work)
    if stimulus is not None:
        (work / "s.csv").write_text(stimulus)
        extra = ["--stimulus", "s.csv", *extra]
    hw(work, "cosim", "--fmu", "t.fmu", "--duration-s", "0.01", *extra, "-o", "r.json", names=names)


@pytest.mark.parametrize("duration", ["5e-324", "1e-300", "1e-9", "0.0004"])
def test_a_duration_shorter_than_one_step_is_refused(work, duration):
    _fmu(work)
    hw(work, "cosim", "--fmu", "t.fmu", "--duration-s", duration, "--bias-a", "1e-6", "-o", "r.json",
       names=("--duration-s", "shorter than one communication step"))
    hw(work, "netlist", "--rows", "2", "--cols", "2", "--duration-s", duration, "-o", "t.cir",
       names=("--duration-s", "shorter than one read step"))


@pytest.mark.parametrize("duration, names", [(5e-324, ("duration_s", "subnormal")), (0.0, ("duration_s",)),
                                             (1e-310, ("duration_s", "subnormal"))])
def test_a_counters_duration_that_makes_the_power_infinite(work, duration, names):
    doc = json.loads(json.dumps(COUNTERS))
    doc["duration_s"] = duration
    (work / "short.json").write_text(json.dumps(doc))
    hw(work, "report", "--counters", "short.json", names=("short.json", *names))
    doc["duration_s"] = 3e-308   # normal, but a joule over it is beyond any power a double holds
    doc["networks"]["a"]["neuron_source_j"] = 1e3
    (work / "short.json").write_text(json.dumps(doc))
    hw(work, "report", "--counters", "short.json", names=("short.json", "duration_s = 3e-308", "average power"))


# ---------------------------------------------------------------------------------------
# Issue 33: inputs are opened only if they are regular files, read with limits, and their
# numbers parsed without the interpreter's limits leaking

@contextlib.contextmanager
def _within(seconds: float):
    """Fail (instead of hanging the suite) if the block blocks longer than ``seconds``."""
    def expired(signum, frame):  # noqa: ARG001
        raise TimeoutError(f"blocked for more than {seconds} s")
    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


@pytest.mark.parametrize("main, prog, argv", [
    (hwsim, "hwsim", ["validate", "--params", "ff.toml"]),
    (hwsim, "hwsim", ["report", "--counters", "ff.json"]),
    (hwsim, "hwsim", ["report", "--counters", "c.json", "--profile", "ff.toml"]),
    (hwsim, "hwsim", ["netlist", "--rows", "2", "--cols", "2", "--weights", "ff.csv", "-o", "t.cir"]),
    (hwsim, "hwsim", ["netlist", "--rows", "2", "--cols", "2", "--spikes", "ff.csv", "-o", "t.cir"]),
    (hwsim, "hwsim", ["cosim", "--fmu", "ff.fmu", "--duration-s", "0.01", "--bias-a", "1e-6", "-o", "r.json"]),
    (slam, "slam", ["simulate", "-t", "ff.tum", "--out", "o"]),
    (slam, "slam", ["simulate", "-t", "ff", "--plot", "p.png"]),
    (slam, "slam", ["run", "-t", "T1", "-c", "ff.toml", "--out", "o"]),
    (slam, "slam", ["compare", "-t", "ff.tum", "--out", "o"]),
    (slam, "slam", ["stats", "-t", "ff.tum", "--runs", "2", "--out", "o"]),
    (slam, "slam", ["sweep", "-t", "ff", "-a", "noise_scale", "-v", "1", "--seeds", "1", "--out", "o"]),
])
def test_a_fifo_in_place_of_an_input_is_refused_not_waited_on(work, main, prog, argv):
    name = next(a for a in argv if a.startswith("ff"))
    os.mkfifo(work / name)
    with _within(20):
        refused(main, argv, prog, name, "not a regular file", root=work)


@pytest.mark.parametrize("member", ["imu.csv", "front/000003.png", "down/000001.png", "dataset.toml", "frames.csv"])
def test_a_fifo_inside_a_dataset_is_refused_not_waited_on(tmp_path, dataset, member):
    d = _copy(dataset, tmp_path)
    (d / member).unlink()
    os.mkfifo(d / member)
    with chdir(tmp_path), no_work(), _within(20):
        sl(tmp_path, "run", "--dataset", "ds", "--out", "r", names=(member.split("/")[-1], "not a regular file"))


DIGITS = "9" * 5000


@pytest.mark.parametrize("argv, files, names", [
    (["netlist", "--rows", DIGITS, "--cols", "2", "-o", "t.cir"], {}, ("--rows", "5000 characters")),
    (["netlist", "--rows", "2", "--cols", "2", "--seed", DIGITS, "-o", "t.cir"], {}, ("--seed",)),
    (["netlist", "--rows", "2", "--cols", "2", "--rate-hz", DIGITS, "-o", "t.cir"], {}, ("--rate-hz",)),
    (["netlist", "--network", f"6x6x{DIGITS}", "-o", "net"], {}, ("--network",)),
    (["netlist", "--rows", "2", "--cols", "2", "--spikes", "s.csv", "-o", "t.cir"],
     {"s.csv": f"time_s,row\n0.0,{DIGITS}\n"}, ("s.csv:2", "row")),
    (["netlist", "--rows", "2", "--cols", "2", "--spikes", "s.csv", "-o", "t.cir"],
     {"s.csv": "time_s,row\n0.0,0\n0.1," + "1" * 200_000 + "\n"}, ("s.csv:3", "131,072 characters")),
    (["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--stimulus", "s.csv", "-o", "r.json"],
     {"s.csv": "time_s,n0\n0," + "1" * 200_000 + "\n"}, ("s.csv:2", "131,072 characters")),
    (["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--stimulus", "s.csv", "-o", "r.json"],
     {"s.csv": f"time_s,n0\n0,{DIGITS}\n"}, ("s.csv:2", "finite")),
    (["report", "--counters", "d.json"], {"d.json": '{"format": "memslam-counters", "duration_s": ' + DIGITS + "}"},
     ("d.json", "5000 digits")),
    (["validate", "--params", "p.toml"], {"p.toml": "[neuron]\nc_f = 1" + "0" * 400 + "\n"}, ("p.toml", "c_f")),
])
def test_numbers_beyond_the_interpreter_are_refused_by_name(work, argv, files, names):
    _fmu(work)
    for name, text in files.items():
        (work / name).write_text(text)
    line = hw(work, *argv, names=names)
    assert "set_int_max_str_digits" not in line, line
    assert len(line) < 400 or argv[0] == "validate", line   # [neuron] c_f quotes its value (hwsim.params)


@pytest.mark.parametrize("table, names", [
    ("[pose_cells_xyz]\nshape = [1" + "0" * 400 + ", 24, 24]\n", ("shape", "pose_cells_xyz", "cells")),
    ("[pose_cells_yaw]\nshape = [36, 36, 1" + "0" * 30 + "]\n", ("shape", "pose_cells_yaw")),
    ("[pose_cells_xyz]\nexc_current_a = 1" + "0" * 400 + "\n", ("exc_current_a",)),
    ("[simulation.camera]\nwidth_px = 1" + "0" * 400 + "\n", ("width_px",)),
])
def test_a_toml_integer_too_large_for_a_float_is_refused_by_name(work, table, names):
    (work / "big.toml").write_text(table)
    sl(work, "run", "-t", "T1", "-c", "big.toml", "--out", "o", names=("big.toml", *names))
    sl(work, "stats", "-t", "T1", "--runs", "2", "-c", "big.toml", "--out", "o", names=("big.toml", *names))


def test_a_dataset_toml_integer_of_5000_digits(tmp_path, dataset):
    d = _copy(dataset, tmp_path)
    (d / "dataset.toml").write_text((d / "dataset.toml").read_text().replace("frames = 21", f"frames = {DIGITS}"))
    with chdir(tmp_path), no_work():
        line = sl(tmp_path, "run", "--dataset", "ds", "--out", "r", names=("dataset.toml", "5000 digits"))
    assert "set_int_max_str_digits" not in line


# ---------------------------------------------------------------------------------------
# Issue 33: a full disk is named by the file it could not write; nothing partial is left

def _full_disk(monkeypatch, method: str, *, with_name: bool = False):
    """Make ``Path.<method>`` fail as a full disk does (the error of a write names no file)."""
    import errno

    def full(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", *([str(self)] if with_name else []))
    monkeypatch.setattr(Path, method, full)


def test_a_full_disk_names_the_deck_and_leaves_nothing(tmp_path, monkeypatch):
    _full_disk(monkeypatch, "write_bytes")
    with chdir(tmp_path):
        line = assert_refused(call(hwsim, ["netlist", "--rows", "2", "--cols", "2", "-o", "t.cir"]), "hwsim",
                              "t.cir", "No space left on device")
    assert "tmp" not in line and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("with_name", [False, True])
def test_a_full_disk_names_the_network_folder_not_its_temporary(tmp_path, monkeypatch, with_name):
    _full_disk(monkeypatch, "write_bytes", with_name=with_name)
    with chdir(tmp_path):
        line = assert_refused(call(hwsim, ["netlist", "--network", "3x3x3", "--rows", "9", "--cols", "9",
                                           "--duration-s", "0.002", "-o", "net"]), "hwsim", "net", "No space left")
    assert ".tmp" not in line and list(tmp_path.iterdir()) == []


def test_a_full_disk_names_the_dataset_file(tmp_path, monkeypatch):
    (tmp_path / "tiny.tum").write_text(TINY_TUM)
    (tmp_path / "c.toml").write_text(SMALL_SIM)
    before = snapshot(tmp_path)
    _full_disk(monkeypatch, "write_bytes", with_name=True)
    with chdir(tmp_path):
        line = assert_refused(call(slam, ["simulate", "-t", "tiny.tum", "-c", "c.toml", "--out", "ds",
                                          "--no-progress"]), "slam", "ds/", "No space left on device")
    assert ".tmp" not in line and snapshot(tmp_path) == before


def test_a_full_disk_while_recording_a_run_leaves_no_torn_line(tmp_path, monkeypatch):
    import errno

    from hwsim.support import MemslamError
    from slam.runstore import RECORDS_FILE, RunStore

    store = RunStore(tmp_path / "res")
    store.append({"seed": 0}, {"metrics": {"rmse_m": 0.1}})
    before = (tmp_path / "res" / RECORDS_FILE).read_bytes()
    real = os.write

    def half(fd, data):
        real(fd, bytes(data[:7]))
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(os, "write", half)
    with pytest.raises(MemslamError, match=r"runs\.jsonl: cannot write it: No space left on device"):
        store.append({"seed": 1}, {"metrics": {"rmse_m": 0.2}})
    monkeypatch.undo()
    assert (tmp_path / "res" / RECORDS_FILE).read_bytes() == before
    assert len(RunStore(tmp_path / "res")) == 1


# ---------------------------------------------------------------------------------------
# Issue 33: work that grows with a flag is estimated before it starts and refused against
# --max-hours (with a default)

@pytest.mark.parametrize("argv, names", [
    (["netlist", "--network", "24x24x36", "-o", "net", "--max-hours", "0.01"], ("--max-hours 0.01", "24x24x36", "min")),
    (["netlist", "--network", "12x12x12", "--rows", "128", "--cols", "128", "-o", "net", "--max-hours", "0.001"],
     ("--max-hours 0.001",)),
    (["netlist", "--rows", "5000", "--cols", "5000", "-o", "t.cir", "--max-hours", "0.001"], ("--max-hours", "5000")),
    (["cosim", "--fmu", "t.fmu", "--duration-s", "1e6", "--bias-a", "1e-6", "-o", "r.json"], ("--max-hours 2", "h")),
    (["cosim", "--fmu", "t.fmu", "--duration-s", "1e4", "--bias-a", "1e-6", "-o", "r.json", "--max-hours", "0.01"],
     ("--max-hours 0.01", "1e+07 steps")),
    (["cosim", "--fmu", "t.fmu", "--tiles", "1024", "--duration-s", "100", "--bias-a", "1e-6", "-o", "r.json",
      "--max-hours", "0.1"], ("--max-hours 0.1", "1024 tile")),
])
def test_long_hwsim_work_is_refused_with_its_estimate(work, argv, names):
    _fmu(work)
    hw(work, *argv, names=names)


def test_the_long_hwsim_commands_have_a_default_max_hours():
    from hwsim.cli import MAX_HOURS_DEFAULT, build_parser

    parser = build_parser()
    for argv in (["netlist", "--rows", "2", "--cols", "2", "-o", "t.cir"],
                 ["cosim", "--fmu", "t.fmu", "--duration-s", "1", "-o", "r.json"]):
        assert parser.parse_args(argv).max_hours == MAX_HOURS_DEFAULT


def _long_flight(path: Path, *, euroc: bool = False) -> Path:
    """A 2.4-hour flight of two poses, padded past 1 MiB with comments: sized from its ends."""
    pad = "# padding\n" * 110_000
    if euroc:
        path.write_text("#timestamp,p_x,p_y,p_z,q_w,q_x,q_y,q_z\n1403636579758555392,0,0,2,1,0,0,0\n" + pad
                        + f"{1403636579758555392 + 8640 * 10**9},1,0,2,1,0,0,0\n")
    else:
        path.write_text("0.0 0 0 2 0 0 0 1\n" + pad + "8640.0 1 0 2 0 0 0 1\n")
    return path


@pytest.mark.parametrize("name", ["long.tum", "long.csv"])
@pytest.mark.parametrize("argv", [
    ["run", "-t", "FLIGHT", "--out", "o"], ["simulate", "-t", "FLIGHT", "--out", "o"],
    ["compare", "-t", "FLIGHT", "--out", "o"], ["stats", "-t", "FLIGHT", "--runs", "2", "--out", "o"],
    ["sweep", "-t", "FLIGHT", "-a", "noise_scale", "-v", "1", "--seeds", "1", "--out", "o"],
])
def test_a_flight_of_hours_is_refused_by_its_budget_before_it_is_read(work, monkeypatch, argv, name):
    import slam.trajectories as trajectories

    _long_flight(work / name, euroc=name.endswith(".csv"))

    def parsed(*args, **kwargs):
        raise AssertionError("the whole trajectory file was parsed before its budget was checked")
    monkeypatch.setattr(trajectories, "read_tum", parsed)
    monkeypatch.setattr(trajectories, "read_euroc_groundtruth", parsed)
    line = sl(work, *[name if a == "FLIGHT" else a for a in argv], "--max-hours", "0.01", names=(name,))
    assert "--max-hours 0.01" in line or "of memory" in line, line   # the memory is checked first


def test_the_span_of_a_trajectory_file_is_read_from_its_ends_only_when_sure(tmp_path):
    from slam.preflight import span_from_ends

    assert span_from_ends(_long_flight(tmp_path / "f.tum")) == 8640.0
    assert span_from_ends(_long_flight(tmp_path / "f.csv", euroc=True)) == pytest.approx(8640.0)
    small = tmp_path / "small.tum"
    small.write_text(TINY_TUM)
    assert span_from_ends(small) is None and span_from_ends("T1") is None
    ints = tmp_path / "ints.tum"   # integer stamps below 1e12: seconds or nanoseconds by their steps
    ints.write_text("0 0 0 2 0 0 0 1\n" + "# x\n" * 300_000 + "100000 1 0 2 0 0 0 1\n")
    assert span_from_ends(ints) is None


@pytest.mark.parametrize("main, prog, argv, table", [
    (hwsim, "hwsim", ["validate", "--params", "d.toml"], "[neuron]\nc_f = {}\n"),
    (hwsim, "hwsim", ["fmu", "build", "--params", "d.toml", "-o", "t.fmu"], "[memristor]\nd_m = {}\n"),
    (hwsim, "hwsim", ["report", "--counters", "c.json", "--profile", "d.toml"], 'name = "d"\nstatic_tile_w = {}\n'),
    (slam, "slam", ["run", "-t", "T1", "-c", "d.toml", "--out", "o"], "[imu]\nrate_hz = {}\n"),
    (slam, "slam", ["simulate", "-t", "T1", "-c", "d.toml", "--out", "o"], "[simulation.camera]\nwidth_px = {}\n"),
])
def test_a_toml_integer_of_5000_digits_is_said_for_a_user(work, main, prog, argv, table):
    (work / "d.toml").write_text(table.format(DIGITS))
    line = refused(main, argv, prog, "d.toml", "5000 digits", root=work)
    assert "set_int_max_str_digits" not in line, line
