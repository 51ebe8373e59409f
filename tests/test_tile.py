"""Tile decks (hwsim.tile, `hwsim netlist`): validation, batch ngspice, SPICE vs behavioural.

Equivalence budget, the tiles' acceptance list (:data:`hwsim.validate.TILE_TOLERANCES`):
per-step column currents within 1 % of the largest column current, output spike times
within 0.1 ms, total energy within 5 %; these are requirements, not error estimates. The
other bounds are derived in place (quadrature error, rounding with u = eps / 2, the
device's own read disturb). The behavioural tile tracks read disturb (every read moves an HP device, eqs. 6 and 11) and the deck holds
its columns at virtual ground, so the two describe the same circuit; what is left is
ngspice's integration error, the reading of its sampled currents, the 10 ns edges of the
read pulses and the ~90 ns a reset takes in the circuit.
"""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from hwsim.cli import main
from hwsim.crossbar import Crossbar, CrossbarConfig
from hwsim.errors import ParameterError, StimulusError
from hwsim.params import MemristorParams
from hwsim.validate import TILE_TOLERANCES
from hwsim.tile import (TileDrive, auto_gain, charge_at, check_text, random_spike_train, read_charge_c,
                        read_spike_csv, simulate_tile_behavioural, simulate_tile_spice, spike_steps, tile_deck)
from hwsim.validate import tile_equivalence_case

NGSPICE = shutil.which("ngspice")  # the tests that run it are marked ngspice_program (see conftest.py)
U = float(np.finfo(float).eps) / 2


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code, out, err, *words):
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hwsim: error: ") and "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]


# --- text validation -----------------------------------------------------------------------

@pytest.mark.parametrize("text", ["a\nb", "x\r", ".control", "run .include /etc/passwd", "do shell rm",
                                  "SHELL", "tab\there", "x" * 201])
def test_check_text_refuses(text):
    with pytest.raises(ParameterError):
        check_text(text, "title")


@pytest.mark.parametrize("text", ["", "tile 3 of the position network", "sigma=1.5 cells, 100 Hz", "shells-x"])
def test_check_text_accepts(text):
    assert check_text(text, "title") == text


@pytest.mark.parametrize("title", ["two\nlines", ".endc", "x .control", "call shell"])
def test_netlist_refuses_bad_titles_and_writes_nothing(capsys, tmp_path, title):
    out = tmp_path / "t.cir"
    assert_one_line_error(*run(capsys, "netlist", "--rows", "2", "--cols", "2", "--title", title,
                               "-o", str(out)), "title")
    assert list(tmp_path.iterdir()) == []


# --- deck content ----------------------------------------------------------------------------

def _deck(tmp_path, capsys, *extra, name="t.cir"):
    out = tmp_path / name
    code, stdout, err = run(capsys, "netlist", *extra, "-o", str(out))
    assert code == 0, err
    return out.read_text()


def test_deck_structure(tmp_path, capsys):
    text = _deck(tmp_path, capsys, "--rows", "3", "--cols", "2", "--seed", "4", "--title", "my tile")
    lines = text.splitlines()
    assert lines[0].startswith("* memslam 0.1.0: crossbar tile 3 x 2")
    assert "* title: my tile" in lines
    assert sum(bool(re.match(r"Vr\d+ ", ln)) for ln in lines) == 3
    assert sum(bool(re.match(r"X[pm]\d+_\d+ ", ln)) for ln in lines) == 2 * 3 * 2  # a pair per cell
    # the crossbar uses the compiled device, the neurons the B-source reference
    assert all(" hp_memristor_x " in ln for ln in lines if re.match(r"X[pm]\d+_\d+ ", ln))
    assert any(ln.startswith(".subckt hp_memristor_x ") for ln in lines)
    assert re.search(r"^\.options .*chgtol=", text, re.M)
    assert sum(bool(re.match(r"Xn\d+ ", ln)) for ln in lines) == 2
    assert sum(ln.startswith(("Vsp", "Vsm")) for ln in lines) == 4
    assert lines[-1] == ".end"
    assert not any(ln.strip().lower().startswith(".control") for ln in lines)
    for key in ("seed: 4", "profile: memristive-paper", "drive:", "neuron:", "memristor:", "spice:"):
        assert any(key in ln for ln in lines if ln.startswith("*")), key
    # every non-comment line with user-influenced text is absent: the title lives in a comment
    assert all("my tile" not in ln for ln in lines if not ln.startswith("*"))


def test_deck_conductances_are_the_crossbar_mapping(tmp_path, capsys):
    w = np.array([[1.0, -0.5], [0.0, 0.25]])
    f = tmp_path / "w.npy"
    np.save(f, w)
    text = _deck(tmp_path, capsys, "--rows", "2", "--cols", "2", "--weights", str(f))
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=2, tile_cols=2))
    gp, gm = xb.tile_conductances(0)
    m0 = {}
    for ln in text.splitlines():
        if re.match(r"X[pm]\d+_\d+ ", ln):
            name = ln.split()[0]
            m0[name] = float(ln.split("m0=")[1].split()[0])
    for i in range(2):
        for j in range(2):
            assert m0[f"Xp{i}_{j}"] == pytest.approx(1 / gp[i, j], rel=1e-12)
            assert m0[f"Xm{i}_{j}"] == pytest.approx(1 / gm[i, j], rel=1e-12)


def test_deck_is_reproducible_per_seed(tmp_path, capsys):
    a = _deck(tmp_path, capsys, "--rows", "4", "--cols", "4", "--seed", "1", name="a.cir")
    b = _deck(tmp_path, capsys, "--rows", "4", "--cols", "4", "--seed", "1", name="b.cir")
    c = _deck(tmp_path, capsys, "--rows", "4", "--cols", "4", "--seed", "2", name="c.cir")
    assert a == b and a != c


def test_spike_file_drives_the_rows(tmp_path, capsys):
    f = tmp_path / "s.csv"
    f.write_text("time_s,row\n0.002,1\n0.005,0\n0.006,0\n")
    text = _deck(tmp_path, capsys, "--rows", "2", "--cols", "2", "--spikes", str(f), "--duration-s", "0.01")
    joined = text.replace("\n+ ", " ").splitlines()  # undo the continuation lines
    vr0 = next(ln for ln in joined if ln.startswith("Vr0 "))
    vr1 = next(ln for ln in joined if ln.startswith("Vr1 "))
    # row 0: two touching pulses merge into one from 5 ms to 7 ms; row 1: one pulse at 2 ms
    assert "0.004999995 0.0 0.005000005 0.1" in vr0 and "0.006999995 0.1 0.007000005 0.0" in vr0
    assert "0.001999995 0.0 0.002000005 0.1" in vr1


@pytest.mark.parametrize("argv, words", [
    (["--rows", "0", "--cols", "2"], ["--rows must be an integer >= 1"]),
    (["--rows", "2", "--cols", "-1"], ["--cols must be an integer >= 1"]),
    (["--cols", "2"], ["--rows and --cols are required"]),
    (["--rows", "2", "--cols", "2", "--profile", "digital-loihi"], ["not a memristive profile"]),
    (["--rows", "2", "--cols", "2", "--profile", "nope"], ["unknown profile 'nope'"]),
    (["--rows", "2", "--cols", "2", "--duration-s", "0"], ["--duration-s must be a positive number"]),
    (["--rows", "2", "--cols", "2", "--duration-s", "100"], ["more than 2e6 SPICE steps"]),
    (["--network", "6x6", "--rows", "8", "--cols", "8"], ["network grid '6x6'"]),
])
def test_netlist_bad_arguments(capsys, tmp_path, argv, words):
    assert_one_line_error(*run(capsys, "netlist", *argv, "-o", str(tmp_path / "x.cir")), *words)
    assert list(tmp_path.iterdir()) == []


def test_netlist_bad_weights(capsys, tmp_path):
    out = tmp_path / "x.cir"
    f = tmp_path / "w.npy"
    np.save(f, np.ones((3, 2)))
    assert_one_line_error(*run(capsys, "netlist", "--rows", "2", "--cols", "2", "--weights", str(f), "-o", str(out)),
                          "shape (3, 2)", "rows=2, cols=2")
    np.save(f, np.array([[1.0, np.nan], [0.0, 1.0]]))
    assert_one_line_error(*run(capsys, "netlist", "--rows", "2", "--cols", "2", "--weights", str(f), "-o", str(out)),
                          "NaN")
    c = tmp_path / "w.csv"
    c.write_text("1,2\n3,x\n")
    assert_one_line_error(*run(capsys, "netlist", "--rows", "2", "--cols", "2", "--weights", str(c), "-o", str(out)),
                          "cannot read the weights")
    assert_one_line_error(*run(capsys, "netlist", "--rows", "2", "--cols", "2", "--weights",
                               str(tmp_path / "none.npy"), "-o", str(out)), "weights file not found")
    assert not out.exists()


@pytest.mark.parametrize("content, words", [
    (None, ["spike file not found"]),
    ("time_s,row\n0.002,1\n0.001,0\n", ["non-monotonic spike times", ":3:"]),
    ("0.001,5\n", ["row 5 out of range"]),
    ("0.001,a\n", ["not a number pair"]),
    ("-0.001,0\n", [">= 0"]),
    ("0.001,0,3\n", ["two fields"]),
    ("time_s,row\n", ["no spikes"]),
])
def test_netlist_bad_spike_files(capsys, tmp_path, content, words):
    f = tmp_path / "s.csv"
    if content is not None:
        f.write_text(content)
    out = tmp_path / "x.cir"
    assert_one_line_error(*run(capsys, "netlist", "--rows", "2", "--cols", "2", "--spikes", str(f), "-o", str(out)),
                          *words)
    assert not out.exists()


def test_network_writes_one_deck_per_occupied_tile(capsys, tmp_path):
    code, out, err = run(capsys, "netlist", "--network", "4x4x4", "--rows", "16", "--cols", "16",
                         "--duration-s", "0.005", "-o", str(tmp_path))
    assert code == 0, err
    index = (tmp_path / "index.csv").read_text().splitlines()
    assert index[0] == "file,tile_row,tile_col,row0,rows,col0,cols,n_weights"
    from hwsim.crossbar import gaussian_kernel_3d, wraparound_weight_matrix
    w = wraparound_weight_matrix((4, 4, 4), gaussian_kernel_3d(1.0, 1))
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=16, tile_cols=16))
    assert len(index) - 1 == xb.n_tiles
    decks = sorted(p.name for p in tmp_path.glob("tile_*.cir"))
    assert decks == sorted(ln.split(",")[0] for ln in index[1:])
    assert sum(int(ln.split(",")[-1]) for ln in index[1:]) == w.nnz
    # every tile is mapped at the network's scale: the same weight gives the same device
    first = (tmp_path / decks[0]).read_text()
    assert "network_w_scale" in first and "network: 4x4x4" in first


# --- behavioural tile: read disturb ----------------------------------------------------------

def test_read_charge_is_the_integral_of_v_over_m():
    mem = MemristorParams()
    m0 = np.array([100.0, 150.0, 1000.0, 20000.0])
    phi = np.linspace(0, 2e-3, 20001)
    h = phi[1] - phi[0]
    k = mem.k_ohm_per_c
    for m0_i in m0:
        m = np.sqrt(np.maximum(2 * k * phi + m0_i**2, mem.r_on_ohm**2))  # eq. (11)
        q_num = np.concatenate(([0.0], np.cumsum(np.diff(phi) * 0.5 * (1 / m[1:] + 1 / m[:-1]))))
        # the trapezoid's error on f = 1/M: phi h^2 max|f''| / 12 with f'' = 3 k^2 / M^5
        # (eq. 11) at the smallest M, plus h^2 |f'| / 8 for the one panel with the kink
        # where M reaches R_ON (f' jumps from k / R_ON^3 to 0); the sums round by u per term
        m_lo = m.min()
        quad = phi * h**2 * 3 * k**2 / m_lo**5 / 12 + h**2 * abs(k) / mem.r_on_ohm**3 / 8
        rounding = 2 * phi.size * U * np.abs(q_num) + 1e-30
        np.testing.assert_allclose(read_charge_c(phi, np.full_like(phi, m0_i), mem), q_num, rtol=0,
                                   atol=float((quad + rounding).max()))


def test_behavioural_tile_without_disturb_is_the_crossbar_read():
    rng = np.random.default_rng(0)
    w = rng.uniform(-1, 1, (6, 5))
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=6, tile_cols=5))
    gp, gm = xb.tile_conductances(0)
    drive = TileDrive(v_read_v=0.1, t_pulse_s=1e-3, dt_s=1e-3, gain=auto_gain(gp, gm, 0.1))
    t, r = random_spike_train(6, 0.02, 1e-3, 200.0, seed=3)
    counts = spike_steps(t, r, 6, 20, 1e-3)
    res = simulate_tile_behavioural(gp, gm, counts, drive=drive, read_disturb=False)
    # the same conductances both ways: V dt / (1/G) over 10 sub-steps and 6 rows summed,
    # against V sum(G+ - G-): (6 + 10 + 8) roundings of terms up to the largest column
    # term sum V (G+ + G-)
    col_scale = 0.1 * (gp + gm).sum(axis=0)
    for k in range(20):
        np.testing.assert_allclose(res.column_current_a[k], xb.read(counts[k] > 0, 0.1), rtol=0,
                                   atol=24 * U * col_scale.max())
    # an 11 ns pulse (memristive-scaled) moves no device measurably: disturb is off in effect.
    # A read moves M by at most |k| V t / M (eq. 6 with q = V t / M), i.e. G by |k| V t / M^2
    # relative, largest at M = R_ON; after the most-read row's reads every column's charge
    # is off by at most that fraction of V t sum (G+ + G-)
    short = TileDrive(v_read_v=0.1, t_pulse_s=1.1e-8, dt_s=1.1e-8, gain=drive.gain)
    a = simulate_tile_behavioural(gp, gm, counts, drive=short, neuron=None)
    b = simulate_tile_behavioural(gp, gm, counts, drive=short, read_disturb=False)
    mem = MemristorParams()
    reads = int(counts.sum(axis=0).max())
    drift = reads * abs(mem.k_ohm_per_c) * 0.1 * 1.1e-8 / mem.r_on_ohm**2
    np.testing.assert_allclose(a.column_current_a, b.column_current_a, rtol=0,
                               atol=drift * col_scale.max() + 24 * U * col_scale.max())
    assert drift < 1e-3  # "not measurably": under a tenth of the tile comparison's 1 % budget
    # a 1 ms pulse at 0.1 V does: the same estimate gives |k| V t / R_ON^2 = 2 per read, so
    # a device near R_ON saturates in one read and the currents depart from the mapping
    with_disturb = simulate_tile_behavioural(gp, gm, counts, drive=drive)
    assert np.abs(with_disturb.column_current_a - res.column_current_a).max() > 0.1 * np.abs(res.column_current_a).max()


def test_read_disturb_drives_devices_towards_r_on():
    mem = MemristorParams()
    m0 = np.array([200.0, 2000.0, 20000.0])
    dphi = 0.1 * 1e-3  # one 1 ms read at 0.1 V
    q = [read_charge_c(np.full(3, n * dphi), m0, mem) for n in range(6)]
    per_read = np.diff(np.array(q), axis=0)  # charge of each successive read
    grows = np.diff(per_read, axis=0)
    # every read passes more charge; the saturated device's equal reads differ only by the
    # rounding of the differences of charges up to 6 dphi / R_ON (a few u of them)
    q_max = float(np.max(np.abs(q)))
    assert np.all(grows[:, 1:] > 0) and np.all(grows[:, 0] >= -8 * U * q_max)
    # a 200 ohm device reaches R_ON within its first read: its charge is then dphi / R_ON,
    # a difference of two charges up to 6 times larger (two roundings each)
    assert per_read[-1, 0] == pytest.approx(dphi / mem.r_on_ohm, rel=4 * 6 * U * 2)
    # the 20 kohm device moves by about k dphi / M per read (eq. 11 linearised), ~0.005 %;
    # (M - M0)/k times k plus M0 gives M back to a few u, and the square root's argument
    # 2 k dphi + M0^2 rounds by u M0^2 (half of that relative in M)
    m_after = 20000.0 + mem.k_ohm_per_c * per_read[0, 2]  # eq. (6)
    assert m_after == pytest.approx(np.sqrt(2 * mem.k_ohm_per_c * dphi + 20000.0**2), rel=16 * U)


def test_charge_at_reads_sampled_currents_better_than_the_trapezoid():
    mem = MemristorParams()
    k = mem.k_ohm_per_c
    rng = np.random.default_rng(1)
    t = np.sort(np.r_[0.0, 1e-3, rng.uniform(0, 1e-3, 19)])  # ~50 us steps, as ngspice takes them
    for m0 in (1000.0, 16000.0):  # smooth read-disturbed currents, eq. (11)
        i = 0.1 / np.sqrt(2 * k * 0.1 * t + m0**2)
        exact = float(read_charge_c(np.array(1e-4), np.array(m0), mem))
        q = charge_at(t, i, np.array([1e-3]))[0]
        # the trapezoid errs by at most T h^2 max|i''| / 12, i'' = 3 k^2 V^3 / M^5 (eq. 11)
        # at the smallest M; the cubic must do better than the trapezoid does
        h = np.diff(t).max()
        m_lo = np.sqrt(2 * k * 0.1 * 1e-3 + m0**2)
        trap_bound = 1e-3 * h**2 * 3 * k**2 * 0.1**3 / m_lo**5 / 12 / exact
        trap = abs(np.trapezoid(i, t) / exact - 1)
        assert trap <= trap_bound
        assert abs(q / exact - 1) < 0.5 * trap_bound
        assert abs(q / exact - 1) < 0.5 * trap
    # a pulse with 10 ns ramps, sampled at its corners as ngspice's breakpoints are: the cubic
    # rounds each corner by ~(5 ns)^2 x slope / 12, 2e-6 of the pulse's charge, and never overshoots
    edge = 10e-9
    tt = np.unique(np.r_[np.linspace(0, 1e-3 - edge, 7), np.linspace(1e-3 - edge, 1e-3 + edge, 5),
                         np.linspace(1e-3 + edge, 2e-3 - edge, 9), np.linspace(2e-3 - edge, 2e-3 + edge, 5),
                         np.linspace(2e-3 + edge, 3e-3, 4)])
    ii = np.interp(tt, [0, 1e-3 - edge / 2, 1e-3 + edge / 2, 2e-3 - edge / 2, 2e-3 + edge / 2, 3e-3],
                   [0, 0, 1e-3, 1e-3, 0, 0])
    q = charge_at(tt, ii, np.array([1e-3, 2e-3, 3e-3]))
    # the exact charges: from the middle of the rising ramp to the middle of the falling
    # one, 1 uC less a quarter of a ramp's (I edge / 4); after it, the half ramp (I edge / 8).
    # At a corner the cubic's slope is 0 (the harmonic mean with the flat side), so on the
    # ramp interval beside it the integral errs by h^2 s / 12 (h = edge / 2 the spacing, s
    # the ramp's slope); each query point splits a ramp, leaving one such interval per end
    i_top, h, slope = 1e-3, edge / 2, 1e-3 / edge
    exact = [1e-6 - i_top * edge / 4, i_top * edge / 8]
    np.testing.assert_allclose(np.diff(q), exact, rtol=0, atol=2 * h**2 * slope / 12 + 16 * U * 1e-6)
    assert np.all(np.diff(charge_at(tt, ii, tt)) >= 0)


def test_tile_inputs_validated():
    g = np.full((2, 2), 1e-4)
    with pytest.raises(ParameterError, match="outside"):
        tile_deck(np.full((2, 2), 1.0), g, [], [], duration_s=0.01)
    with pytest.raises(ParameterError, match="NaN"):
        tile_deck(np.array([[np.nan, 1e-4], [1e-4, 1e-4]]), g, [], [], duration_s=0.01)
    with pytest.raises(StimulusError, match="non-decreasing"):
        tile_deck(g, g, [0.002, 0.001], [0, 1], duration_s=0.01)
    with pytest.raises(StimulusError, match="step grid"):
        spike_steps([0.0015], [0], 2, 10, 1e-3)
    with pytest.raises(ParameterError, match="reset switch"):
        tile_deck(np.full((2, 2), 1e-2), g, [], [], duration_s=0.01, drive=TileDrive(gain=1.0))
    with pytest.raises(ParameterError, match="t_pulse_s"):
        TileDrive(t_pulse_s=2e-3, dt_s=1e-3)


# --- ngspice -b runs every deck ----------------------------------------------------------------

@pytest.mark.spice
@pytest.mark.ngspice_program
@pytest.mark.parametrize("argv", [
    ["--rows", "2", "--cols", "3", "--duration-s", "0.01"],
    ["--rows", "4", "--cols", "4", "--profile", "memristive-scaled"],  # 100 steps of 11 ns
])
def test_written_decks_run_in_batch_ngspice(capsys, tmp_path, argv):
    out = tmp_path / "t.cir"
    code, _, err = run(capsys, "netlist", *argv, "--title", "batch check", "-o", str(out))
    assert code == 0, err
    proc = subprocess.run([NGSPICE, "-b", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    log = (proc.stdout + proc.stderr).lower()
    assert "error" not in log and "no simulations run" not in log
    assert "transient analysis" in log


@pytest.mark.spice
@pytest.mark.ngspice_program
def test_network_decks_run_in_batch_ngspice(capsys, tmp_path):
    code, _, err = run(capsys, "netlist", "--network", "3x3x3", "--rows", "9", "--cols", "9",
                       "--duration-s", "0.003", "-o", str(tmp_path))
    assert code == 0, err
    decks = sorted(tmp_path.glob("tile_*.cir"))
    assert decks
    for deck in decks:
        proc = subprocess.run([NGSPICE, "-b", str(deck)], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0 and "error" not in (proc.stdout + proc.stderr).lower(), deck.name


# --- SPICE vs behavioural ------------------------------------------------------------------------

def _within_tile_tolerances(beh, ref, what="behavioural"):
    """``beh`` against the SPICE tile ``ref`` within the tiles' acceptance list."""
    scale = np.abs(ref.column_current_a).max()
    err_i = np.abs(beh.column_current_a - ref.column_current_a).max() / scale
    tol = TILE_TOLERANCES
    assert err_i < tol["column_current_frac"], f"{what}: column currents differ by {err_i:.2%} of the largest"
    n_spk = sum(s.size for s in ref.spike_times_s)
    assert n_spk > 0, "no output spikes: the timing check would be empty"
    for j, (a, b) in enumerate(zip(beh.spike_times_s, ref.spike_times_s, strict=True)):
        assert a.size == b.size, f"{what}, column {j}: {a.size} vs {b.size} SPICE spikes"
        if a.size:
            assert np.abs(a - b).max() < tol["spike_time_s"], \
                f"{what}, column {j}: spike times differ by {np.abs(a - b).max():.2e} s"
    assert beh.total_j == pytest.approx(ref.total_j, rel=tol["energy_rel"])


def _equivalence(n, duration_s, seed, columns_per_deck=None):
    # the worst column at 80 uA, under the switch's 100 uA release current: columns fire
    gp, gm, counts, drive = tile_equivalence_case(n, duration_s, seed, target_a=80e-6)
    beh = simulate_tile_behavioural(gp, gm, counts, drive=drive)
    ref = simulate_tile_spice(gp, gm, counts, drive=drive, columns_per_deck=columns_per_deck)
    _within_tile_tolerances(beh, ref)
    return beh, ref


# The full 100 ms for every size, at the tile's own ngspice settings (hwsim.tile.tile_options).
# ngspice's wall time per simulated second is measured by benchmarks/bench_tile_spice.py.
# The 8x8 tile runs as the one deck `hwsim netlist` writes, and the partition is held to it
# (test_tile_by_columns_is_the_tile_in_one_deck); the 16x16 and 32x32 tiles run as one deck
# per column (exact: rows are ideal sources, columns at virtual ground), which ngspice solves
# 10-30x faster, since a neuron reset then steps only its own column's devices.

@pytest.mark.spice
def test_spice_vs_behavioural_tile_8x8():
    _equivalence(8, 0.1, seed=8)


@pytest.mark.spice
def test_spice_vs_behavioural_tile_16x16():
    _equivalence(16, 0.1, seed=16, columns_per_deck=1)


@pytest.mark.spice
@pytest.mark.slow
def test_spice_vs_behavioural_tile_32x32():
    _equivalence(32, 0.1, seed=32, columns_per_deck=1)


@pytest.mark.spice
@pytest.mark.parametrize("columns_per_deck", [1, 3])
def test_tile_by_columns_is_the_tile_in_one_deck(columns_per_deck):
    # the partition is the same circuit: within the acceptance list of the whole deck, and
    # every column's spikes the same count. 3 columns a deck leaves a deck of 2 (8 = 3 + 3 + 2)
    gp, gm, counts, drive = tile_equivalence_case(8, 0.1, 8, target_a=80e-6)
    whole = simulate_tile_spice(gp, gm, counts, drive=drive)
    stats = {}
    split = simulate_tile_spice(gp, gm, counts, drive=drive, columns_per_deck=columns_per_deck, stats=stats)
    assert split.column_current_a.shape == whole.column_current_a.shape
    _within_tile_tolerances(split, whole, what=f"{columns_per_deck} column(s) a deck")
    assert split.read_j == pytest.approx(whole.read_j, rel=TILE_TOLERANCES["energy_rel"])
    assert stats["iterations"] > 0 and stats["time_points"] > 0   # summed over the decks


@pytest.mark.spice
def test_tile_by_columns_keeps_each_column_its_own():
    # ablation of the partition's bookkeeping: a column whose weights are zeroed in the
    # whole tile is zero in its own deck, and only there
    gp, gm, counts, drive = tile_equivalence_case(4, 0.02, 4, target_a=80e-6)
    gp, gm = gp.copy(), gm.copy()
    gm[:, 2] = gp[:, 2]                               # column 2: G+ = G-, no differential current
    split = simulate_tile_spice(gp, gm, counts, drive=drive, columns_per_deck=1)
    scale = np.abs(split.column_current_a).max()
    assert np.abs(split.column_current_a[:, 2]).max() < 1e-3 * scale
    assert all(np.abs(split.column_current_a[:, j]).max() > 0.1 * scale for j in (0, 1, 3))


def test_columns_per_deck_is_checked():
    gp, gm, counts, drive = tile_equivalence_case(2, 0.01, 2, target_a=80e-6)
    with pytest.raises(ParameterError, match="columns_per_deck"):
        simulate_tile_spice(gp, gm, counts, drive=drive, columns_per_deck=0)


def test_read_spike_csv_accepts_header_blank_lines_and_equal_times(tmp_path):
    f = tmp_path / "s.csv"
    f.write_text("time_s,row\n\n0.001,2\n0.001,0\n0.004,1\n")
    t, r = read_spike_csv(f, 3)
    np.testing.assert_array_equal(t, [0.001, 0.001, 0.004])
    np.testing.assert_array_equal(r, [2, 0, 1])
