"""`hwsim report` and `hwsim profiles`: output of every format, and one-line errors.

The commands run in-process through :func:`hwsim.cli.main`; their numbers are compared
with :func:`hwsim.energy.energy_report` on the same counters (the CLI must not compute
anything of its own).
"""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

from hwsim.cli import build_parser, main
from hwsim.crossbar import Crossbar, CrossbarConfig, gaussian_kernel_3d, wraparound_weight_matrix
from hwsim.energy import (COMPONENTS, RunCounters, builtin_profiles, energy_report, load_counters,
                          load_profile, network_counters, save_counters)
from hwsim.neuron import MLIFPopulation

PROFILES = ("memristive-paper", "memristive-scaled", "digital-loihi")
# JSON keeps 17 significant digits, so a number in the report is the ledger's to the bit;
# a recomputation here (a sum, a quotient) differs by a few roundings: 16 u covers them
LEDGER_REL = 16 * float(np.finfo(float).eps) / 2


@pytest.fixture(scope="module")
def counters_file(tmp_path_factory):
    grid = (6, 6, 8)
    w = wraparound_weight_matrix(grid, gaussian_kernel_3d(1.0, 1))
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=16, tile_cols=16))
    pop = MLIFPopulation(grid, backend="numpy")
    spikes = np.random.default_rng(1).random(w.shape[0]) < 0.1
    for _ in range(50):
        spikes = pop.step((50e-6 * xb.read_weighted(spikes) + 2e-6).reshape(grid)).ravel()
        xb.count_output_spikes(spikes)
    path = tmp_path_factory.mktemp("run") / "counters.json"
    save_counters(path, RunCounters(duration_s=pop.t_s, networks={"position": network_counters(xb, pop)}))
    return path


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code, out, err, *words):
    assert code == 2
    assert out == ""  # no partial output
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hwsim: error: ") and "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]


def _args(counters_file, *extra):
    out = ["report", "--counters", str(counters_file)]
    for p in PROFILES:
        out += ["--profile", p]
    return out + list(extra)


def test_json_has_per_profile_totals_power_duration_and_breakdown(capsys, counters_file):
    code, out, err = run(capsys, *_args(counters_file, "--format", "json"))
    assert code == 0, err
    doc = json.loads(out)
    assert list(doc["profiles"]) == list(PROFILES)
    counters = load_counters(counters_file)
    assert doc["spikes"] == counters.spikes() > 0 and doc["row_reads"] == counters.row_reads() > 0
    assert doc["spikes_unseen_fraction"] == 1 - doc["row_reads"] / doc["spikes"]
    for name in PROFILES:
        d = doc["profiles"][name]
        ref = energy_report(counters, load_profile(name))
        assert d["duration_s"] == pytest.approx(0.05, rel=50 * LEDGER_REL)  # 50 steps of 1 ms summed
        assert d["total_energy_j"] == pytest.approx(ref.total_energy_j, rel=LEDGER_REL)
        assert d["average_power_w"] == pytest.approx(ref.total_energy_j / 0.05, rel=LEDGER_REL)
        assert set(d["breakdown_j"]) == set(COMPONENTS)
        assert sum(d["breakdown_j"].values()) == pytest.approx(d["total_energy_j"], rel=LEDGER_REL)
        assert d["energy_per_spike_j"] == pytest.approx(ref.total_energy_j / doc["spikes"], rel=LEDGER_REL)
        assert (d["spikes"], d["row_reads"]) == (doc["spikes"], doc["row_reads"])
    # the profiles disagree: the report is not the same numbers under three names
    totals = [doc["profiles"][n]["total_energy_j"] for n in PROFILES]
    assert len(set(totals)) == 3


def test_csv_is_side_by_side_and_matches_json(capsys, counters_file):
    code, out, _ = run(capsys, *_args(counters_file, "--format", "csv"))
    assert code == 0
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0] == ["quantity", "unit", *PROFILES]
    by_q = {r[0]: r for r in rows[1:]}
    _, js, _ = run(capsys, *_args(counters_file, "--format", "json"))
    doc = json.loads(js)
    for k, name in enumerate(PROFILES):
        assert float(by_q["total_energy"][2 + k]) == doc["profiles"][name]["total_energy_j"]
        assert float(by_q["average_power"][2 + k]) == doc["profiles"][name]["average_power_w"]
        for c in COMPONENTS:
            assert float(by_q[c][2 + k]) == doc["profiles"][name]["breakdown_j"][c]
        assert (int(by_q["spikes"][2 + k]), int(by_q["row_reads"][2 + k])) == (doc["spikes"], doc["row_reads"])


def test_table_and_markdown(capsys, counters_file):
    code, out, _ = run(capsys, *_args(counters_file))
    assert code == 0
    header = [ln for ln in out.splitlines() if ln.strip().startswith(PROFILES[0])]
    assert header and all(p in header[0] for p in PROFILES)
    for label in ("neurons [J]", "synaptic reads [J]", "drivers [J]", "sensing [J]", "routing [J]",
                  "static [J]", "total energy [J]", "average power [W]", "23.6 pJ", "26 pJ"):
        assert label in out
    code, md, _ = run(capsys, *_args(counters_file, "--format", "markdown"))
    table = [ln for ln in md.splitlines() if ln.startswith("|")]
    assert table[0] == "| quantity | " + " | ".join(PROFILES) + " |"
    assert len(table) == 2 + len(COMPONENTS) + 5
    assert all(ln.count("|") == len(PROFILES) + 2 for ln in table)


def test_default_profiles_are_all_shipped_and_duplicates_collapse(capsys, counters_file):
    code, out, _ = run(capsys, "report", "--counters", str(counters_file), "--format", "json")
    assert list(json.loads(out)["profiles"]) == builtin_profiles()
    code, out, _ = run(capsys, "report", "--counters", str(counters_file), "--format", "json",
                       "--profile", "digital-loihi", "--profile", "digital-loihi")
    assert list(json.loads(out)["profiles"]) == ["digital-loihi"]


def test_own_profile_file(capsys, counters_file, tmp_path):
    f = tmp_path / "flat.toml"
    f.write_text('name = "flat"\nkind = "digital"\nsynaptic_event_j = 1e-12\n')
    code, out, _ = run(capsys, "report", "--counters", str(counters_file), "--profile", str(f),
                       "--format", "json")
    d = json.loads(out)
    assert d["profiles"]["flat"]["total_energy_j"] == pytest.approx(d["synaptic_events"] * 1e-12, rel=LEDGER_REL)


def test_plot_is_a_png(capsys, counters_file, tmp_path):
    png = tmp_path / "energy.png"
    code, out, _ = run(capsys, *_args(counters_file, "--plot", str(png)))
    assert code == 0 and out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["energy.png"]  # no temporary left behind


def test_profiles_lists_names_and_sources(capsys):
    code, out, _ = run(capsys, "profiles")
    assert code == 0
    for name in PROFILES:
        assert name in out
    assert "Davies et al. 2018" in out and "Merolla et al. 2014" in out and "Pirozzo et al. 2025" in out


def test_existing_subcommands_are_kept():
    names = build_parser().commands
    assert {"validate", "figures", "report", "profiles"} <= set(names)


def test_missing_counters_file(capsys, tmp_path):
    assert_one_line_error(*run(capsys, "report", "--counters", str(tmp_path / "nope.json")),
                          "nope.json", "not found")


def test_bad_json(capsys, tmp_path):
    f = tmp_path / "bad.json"
    f.write_text("{not json")
    assert_one_line_error(*run(capsys, "report", "--counters", str(f)), "bad.json", "invalid JSON")
    whole = dict.fromkeys(("n_tiles", "tile_rows", "tile_cols", "n_neurons", "row_activations", "cell_reads",
                           "column_integrations", "synaptic_events", "output_spikes", "polarity_toggles",
                           "read_conductance_s", "neuron_c_f", "neuron_source_j", "neuron_memristor_j",
                           "neuron_reset_j"), 0)
    f.write_text(json.dumps({"format": "memslam-counters", "version": 1, "duration_s": 1,
                             "networks": {"a": {**whole, "steps": "ten"}}}))
    assert_one_line_error(*run(capsys, "report", "--counters", str(f)), "steps")


def test_unknown_profile(capsys, counters_file):
    assert_one_line_error(*run(capsys, "report", "--counters", str(counters_file), "--profile", "loihi3"),
                          "unknown profile 'loihi3'", "digital-loihi")


def test_bad_plot_target_leaves_no_output(capsys, counters_file, tmp_path):
    assert_one_line_error(*run(capsys, *_args(counters_file, "--plot", str(tmp_path / "x.jpg"))), "PNG")
    assert_one_line_error(*run(capsys, *_args(counters_file, "--plot", str(tmp_path / "no" / "x.png"))),
                          "does not exist")
    assert not (tmp_path / "x.jpg").exists()


def test_a_version_1_counters_file_is_priced_and_says_its_spikes_were_not_counted(capsys, counters_file, tmp_path):
    doc = json.loads(counters_file.read_text())
    doc["version"] = 1
    for d in doc["networks"].values():
        del d["spikes"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(doc))
    code, out, err = run(capsys, *_args(old))
    assert code == 0, err
    assert "spikes not counted (a counters file of version 1)" in out
    new, old_doc = (json.loads(run(capsys, *_args(f, "--format", "json"))[1]) for f in (counters_file, old))
    assert old_doc["spikes"] is None and old_doc["row_reads"] == new["row_reads"]
    for name in PROFILES:   # the same events, the same prices: the energy does not move
        assert old_doc["profiles"][name]["breakdown_j"] == new["profiles"][name]["breakdown_j"]
        assert old_doc["profiles"][name]["energy_per_spike_j"] is None


def test_slam_run_and_hwsim_report_give_one_spike_count(capsys, tmp_path):
    """The acceptance of `make demo` on a 2 s flight: `slam run` prints and records the
    spikes that `hwsim report` prices, with the same row reads beside them."""
    from slam.cli import main as slam

    flight = tmp_path / "rec.tum"
    flight.write_text("\n".join(f"{0.1 * k!r} {0.3 * k!r} 0.0 2.0 0 0 0 1" for k in range(21)) + "\n")
    out = tmp_path / "run"
    assert slam(["run", "-t", str(flight), "--seed", "0", "--out", str(out), "--no-progress", "--no-plot"]) == 0
    printed = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    code, table, err = run(capsys, "report", "--counters", str(out / "counters.json"))
    assert code == 0, err
    doc = json.loads(run(capsys, "report", "--counters", str(out / "counters.json"), "--format", "json")[1])
    assert doc["spikes"] == metrics["spikes"] > doc["row_reads"] > 0
    line = next(ln.strip() for ln in printed.splitlines() if "row reads" in ln)
    assert line.startswith(f"{metrics['spikes']} spikes, {doc['row_reads']} row reads (") and line in table
    # metrics.json's spike accounting (slam.spike_metrics) says what the report says, per network too
    from slam.spike_metrics import spike_accounting

    acc = spike_accounting(load_counters(out / "counters.json"))
    assert (acc["spikes"], acc["row_reads"], acc["spikes_unseen_fraction"]) == (
        doc["spikes"], doc["row_reads"], doc["spikes_unseen_fraction"])
    nets = acc["networks"].values()
    assert sum(n["spikes"] for n in nets) == acc["spikes"] and all(0 < n["spikes_unseen_fraction"] < 1 for n in nets)
    assert metrics["spike_accounting"] == acc     # written by the run itself


@pytest.mark.parametrize("version", [1, 2])
def test_a_counters_file_missing_a_count_is_refused_not_priced_as_zero(capsys, counters_file, tmp_path, version):
    doc = json.loads(counters_file.read_text())
    doc["version"] = version
    for d in doc["networks"].values():
        if version == 1:
            del d["spikes"]
    for key in ("synaptic_events", "output_spikes", "neuron_source_j", "cell_reads"):
        bad = json.loads(json.dumps(doc))
        del next(iter(bad["networks"].values()))[key]
        f = tmp_path / f"no_{key}.json"
        f.write_text(json.dumps(bad))
        assert_one_line_error(*run(capsys, *_args(f)), f"no_{key}.json", f"missing counter {key!r}")


@pytest.mark.parametrize("duration", [5e-324, 1e-310, 0.0])
def test_a_zero_or_subnormal_duration_is_refused(capsys, counters_file, tmp_path, duration):
    doc = json.loads(counters_file.read_text())
    doc["duration_s"] = duration
    f = tmp_path / "short.json"
    f.write_text(json.dumps(doc))
    assert_one_line_error(*run(capsys, *_args(f, "--format", "json")), "short.json", "duration_s")
