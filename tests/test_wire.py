"""Wire resistance (IR drop, docs/devices.md#wire-resistance) and the SPICE Monte Carlo tile.

The static model (hwsim.wire) is held to the exact resistive network, solved here by
nodal analysis, within its derived bound on the neglected remainder; the crossbar and the
behavioural tile hold the same model; the deck carries the wires and the per-column neuron
mismatch. The Monte Carlo cases run ngspice on an 8 x 8 tile for 40 ms (about 2-3 s
each) with drawn devices, wires and neuron mismatch, and compare it with the behavioural
tile within the tiles' acceptance list plus the model's bound; the ablations show that the
comparison fails when the behavioural tile ignores the wires or the mismatch.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from hwsim import NeuronMismatch, cell_parameters
from hwsim.crossbar import Crossbar, CrossbarConfig, gaussian_kernel_3d
from hwsim.errors import ParameterError
from hwsim.params import MemristorParams, NeuronParams
from hwsim.tile import TileDrive, simulate_tile_behavioural, simulate_tile_spice, tile_deck
from hwsim.validate import TILE_TOLERANCES, tile_equivalence_case
from hwsim.wire import (cell_columns, device_columns, device_voltages_v, effective_conductance, neglected_bound_a,
                        share_apply)

U = float(np.finfo(float).eps) / 2


def exact_line_currents(g, v_row, r_ohm, cond=False):
    """The sense currents (A) of every device column of the resistive tile (the layout of
    hwsim.wire), by nodal analysis: row nodes a, column nodes b, a segment of r_ohm between
    neighbours, row i's driver at v_row[i] before a(i, 0), every line's sense at 0 V below b(R-1)."""
    R, P = g.shape
    n = R * P
    a = np.arange(n).reshape(R, P)
    b = n + a
    gw = 1.0 / r_ohm
    rows, cols, vals = [], [], []
    rhs = np.zeros(2 * n)

    def link(x, y, gg):
        rows.extend([x, y, x, y])
        cols.extend([x, y, y, x])
        vals.extend([gg, gg, -gg, -gg])

    for i in range(R):
        rows.append(a[i, 0]), cols.append(a[i, 0]), vals.append(gw)
        rhs[a[i, 0]] += gw * v_row[i]
        for p in range(P):
            link(a[i, p], b[i, p], g[i, p])
            if p + 1 < P:
                link(a[i, p], a[i, p + 1], gw)
            if i + 1 < R:
                link(b[i, p], b[i + 1, p], gw)
    for p in range(P):
        rows.append(b[R - 1, p]), cols.append(b[R - 1, p]), vals.append(gw)
    matrix = sp.csc_matrix((vals, (rows, cols)), shape=(2 * n, 2 * n))
    x = spl.spsolve(matrix, rhs)
    if cond:   # the 2-norm condition number: a direct solve's relative error is within a small multiple of it times u
        return x[b[R - 1]] * gw, float(np.linalg.cond(matrix.toarray()))
    return x[b[R - 1]] * gw


def _random_tile(rng, rows, cells, mem=MemristorParams()):
    w = rng.uniform(-1, 1, (rows, cells))
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=rows, tile_cols=cells), mem)
    return xb.tile_conductances(0)


# --- the static model ---------------------------------------------------------------------------

def test_share_apply_counts_the_shared_segments():
    rng = np.random.default_rng(0)
    R, P = 4, 6
    x = rng.random((R, P))
    i, p = np.meshgrid(np.arange(R), np.arange(P), indexing="ij")
    expect = np.zeros((R, P))
    for a in range(R):
        for c in range(P):
            expect[a, c] = ((np.minimum(c, p[a]) + 1) * x[a]).sum() + ((R - np.maximum(a, i[:, c])) * x[:, c]).sum()
    # sums of at most R + P positive terms, each rounded: (R + P) u of the total
    np.testing.assert_allclose(share_apply(x), expect, rtol=2 * (R + P) * U)
    assert device_columns(x[:, 0::2], x[:, 1::2]).tolist() == x.tolist()
    assert [a.tolist() for a in cell_columns(x)] == [x[:, 0::2].tolist(), x[:, 1::2].tolist()]


@pytest.mark.parametrize("r_ohm", [0.01, 0.3, 3.0, 30.0])
def test_model_against_the_exact_network_within_its_bound(r_ohm):
    rng = np.random.default_rng(int(r_ohm * 100))
    gp, gm = _random_tile(rng, 8, 8)
    g = device_columns(gp, gm)
    for n_driven in (1, 3, 8):
        v = np.zeros(8)
        v[rng.choice(8, n_driven, replace=False)] = 0.1
        exact = exact_line_currents(g, v, r_ohm)
        model = (effective_conductance(g, r_ohm) * v[:, None]).sum(axis=0)
        bound = neglected_bound_a(g, r_ohm, v)
        ideal = (g * v[:, None]).sum(axis=0)
        # the exact solve rounds by ~cond x u of the currents; the bound is on the remainder
        assert np.all(np.abs(exact - model) <= bound + 1e-9 * ideal.max()), (r_ohm, n_driven)
        if r_ohm <= 0.3:
            # the model is informative: what it neglects is a fraction of the wires' effect
            assert bound.max() < 0.5 * np.abs(exact - ideal).max()


def test_device_voltages_are_the_exact_network():
    # the vectorised nodal solve of hwsim.wire against the plain one here: the same sense
    # currents (sum over a line of G u), to the solves' rounding
    rng = np.random.default_rng(9)
    g = device_columns(*_random_tile(rng, 5, 4))
    v = np.array([0.1, 0.0, 0.1, 0.1, 0.0])
    for r_ohm in (0.05, 2.0):
        u = device_voltages_v(g, v, r_ohm)
        exact, kappa = exact_line_currents(g, v, r_ohm, cond=True)
        err = 8 * kappa * U   # two solves of the same system, each within a few kappa u of the node voltages
        assert np.all(np.abs(u) <= 0.1 * (1 + err))   # every node between the drivers' 0 and V
        np.testing.assert_allclose((g * u).sum(axis=0), exact, rtol=0, atol=err * 0.1 * g.sum())


def test_model_is_first_order():
    # halving r quarters the model's error (the remainder is r^2 L G L G u): at small r
    # within 10 % of the ratio 4, the third-order terms being r w of the second
    rng = np.random.default_rng(5)
    g = device_columns(*_random_tile(rng, 6, 6))
    v = np.full(6, 0.1)
    errs = [np.abs(exact_line_currents(g, v, r) - (effective_conductance(g, r) * v[:, None]).sum(axis=0)).max()
            for r in (0.02, 0.01)]
    assert 3.6 < errs[0] / errs[1] < 4.4
    assert np.array_equal(effective_conductance(g, 0.0), g)
    assert not np.any(neglected_bound_a(g, 0.0, v))


# --- the crossbar -----------------------------------------------------------------------------------

def test_crossbar_holds_the_model_per_device():
    rng = np.random.default_rng(2)
    w = rng.uniform(-1, 1, (10, 7))
    w[rng.random(w.shape) < 0.5] = 0.0
    R, C, r_ohm = 4, 3, 0.7
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=R, tile_cols=C, wire_ohm_per_cell=r_ohm))
    ideal = Crossbar.from_weights(w, CrossbarConfig(tile_rows=R, tile_cols=C))
    eff = xb.effective_weights().toarray() * xb.gain_s_per_weight
    for t in range(xb.n_tiles):
        gp, gm = xb.tile_conductances(t)   # the devices as programmed
        rows, cols = gp.shape
        full_p, full_m = np.zeros((R, C)), np.zeros((R, C))   # positions beyond the matrix: no device
        full_p[:rows, :cols], full_m[:rows, :cols] = gp, gm
        ep, em = cell_columns(effective_conductance(device_columns(full_p, full_m), r_ohm))
        tr, tc = xb.tiles[t]
        block = eff[tr * R:tr * R + rows, tc * C:tc * C + cols]
        stored = block != 0
        # the same arithmetic on the same tile, but summed in another order
        np.testing.assert_allclose(block[stored], (ep - em)[:rows, :cols][stored], rtol=0, atol=64 * U * xb.g_max_s)
    # the read is the model's: every spiked row's G+/(1+w) - G-/(1+w), per column
    spiked = np.array([0, 3, 4, 9])
    expect = eff[spiked].sum(axis=0) * 0.1
    np.testing.assert_allclose(xb.read(spiked, 0.1), expect, rtol=0, atol=64 * U * 0.1 * xb.g_max_s)
    assert np.abs(xb.read(spiked, 0.1) - ideal.read(spiked, 0.1)).max() > 1e-3 * np.abs(expect).max()


def test_wire_config_checked_and_non_ideal():
    cfg = CrossbarConfig(wire_ohm_per_cell=2.0)
    assert cfg.varied and not cfg.ideal
    assert CrossbarConfig().ideal and not CrossbarConfig(wire_ohm_per_cell=0.0).varied
    for bad in (-1.0, 100.5, float("nan"), float("inf"), True, "2"):
        with pytest.raises(ParameterError, match=re.escape("CrossbarConfig.wire_ohm_per_cell") + ".*" +
                           re.escape(repr(bad))):
            CrossbarConfig(wire_ohm_per_cell=bad)
    with pytest.raises(ParameterError, match="read_flux_v_s"):
        CrossbarConfig(wire_ohm_per_cell=1.0, read_flux_v_s=1e-4)


def test_wraparound_crossbar_with_wires_is_the_general_mapping():
    # a row no longer holds its neighbours' conductances: from_wraparound maps by
    # from_weights, and the dense-kernel shortcut (wraparound_gdiff_s) is not offered
    kernel = gaussian_kernel_3d(1.0, 1)
    cfg = CrossbarConfig(tile_rows=16, tile_cols=16, wire_ohm_per_cell=1.0)
    a = Crossbar.from_wraparound((4, 4, 4), kernel, cfg)
    from hwsim.crossbar import wraparound_weight_matrix
    b = Crossbar.from_weights(wraparound_weight_matrix((4, 4, 4), kernel), cfg)
    assert a.wraparound_gdiff_s is None
    assert np.array_equal(a.gdiff_s, b.gdiff_s) and np.array_equal(a.indices, b.indices)
    per_offset = {}
    rows = np.repeat(np.arange(a.n_in), np.diff(a.indptr))
    for r, c, g in zip(rows, a.indices, a.gdiff_s):
        per_offset.setdefault((c - r) % 64, set()).add(g)
    assert any(len(s) > 1 for s in per_offset.values())   # the same offset, different conductances


# --- the deck ------------------------------------------------------------------------------------------

def test_deck_carries_the_wires():
    rng = np.random.default_rng(3)
    gp, gm = _random_tile(rng, 3, 2)
    plain = tile_deck(gp, gm, [0.0], [1], duration_s=0.003)
    assert tile_deck(gp, gm, [0.0], [1], duration_s=0.003, wire_ohm=0.0) == plain
    text = tile_deck(gp, gm, [0.0], [1], duration_s=0.003, wire_ohm=2.5)
    lines = text.splitlines()
    row_r = [ln for ln in lines if re.match(r"Rw\d+_\d+ ", ln)]
    col_r = [ln for ln in lines if re.match(r"Rc[pm]\d+_\d+ ", ln)]
    assert len(row_r) == 3 * 4 and len(col_r) == 4 * 3 and all(ln.endswith(" 2.5") for ln in row_r + col_r)
    assert "Rw1_0 r1 a1_0 2.5" in lines and "Rw1_3 a1_2 a1_3 2.5" in lines
    assert "Rcm1_2 bm1_2 cm1 2.5" in lines and "Rcp0_0 bp0_0 bp0_1 2.5" in lines
    assert any(ln.startswith("Xm2_1 a2_3 bm1_2 hp_memristor_x ") for ln in lines)
    for bad in (-0.1, 101.0, float("nan"), "1"):
        with pytest.raises(ParameterError, match="wire_ohm"):
            tile_deck(gp, gm, [0.0], [1], duration_s=0.003, wire_ohm=bad)


def test_deck_carries_each_columns_neuron():
    rng = np.random.default_rng(4)
    gp, gm = _random_tile(rng, 2, 3)
    mm = NeuronMismatch(c_sigma=0.05, v_th_sigma_v=2e-3, m0_sigma=0.3, r_on_sigma=0.1, r_off_sigma=0.1, seed=7)
    cells = cell_parameters(3, NeuronParams(), MemristorParams(), mm)
    text = tile_deck(gp, gm, [0.0], [1], duration_s=0.003, cells=cells)
    for j in range(3):
        ln = next(ln for ln in text.splitlines() if ln.startswith(f"Xn{j} "))
        values = dict(re.findall(r"(\w+)=(\S+)", ln))
        for key, arr in (("c", cells.c_f), ("v_th", cells.v_th_v), ("m0", cells.m0_ohm), ("r_on", cells.r_on_ohm),
                         ("r_off", cells.r_off_ohm)):
            assert float(values[key]) == pytest.approx(arr[j], rel=1e-12), (j, key)
    bad = cells._replace(m0_ohm=cells.r_off_ohm * 2)
    with pytest.raises(ParameterError, match="m0_ohm"):
        tile_deck(gp, gm, [0.0], [1], duration_s=0.003, cells=bad)
    with pytest.raises(ParameterError, match="3 cells"):
        tile_deck(gp, gm, [0.0], [1], duration_s=0.003, cells=cell_parameters(2, mismatch=mm))
    with pytest.raises(ParameterError, match="c_f"):
        tile_deck(gp, gm, [0.0], [1], duration_s=0.003, cells=cells._replace(c_f=np.full(3, np.nan)))


def test_wires_refuse_columns_per_deck():
    gp, gm, counts, drive = tile_equivalence_case(4, 0.01, 4)
    with pytest.raises(ParameterError, match="columns_per_deck.*wire"):
        simulate_tile_spice(gp, gm, counts, drive=drive, columns_per_deck=1, wire_ohm=1.0)


# --- the behavioural tile ---------------------------------------------------------------------------------

def test_behavioural_tile_with_wires_is_the_crossbar_read():
    # 11 ns reads move no device measurably (tests/test_tile.py: a drift under |k| V t / R_ON^2
    # per read): the behavioural tile's column currents are then the crossbar's G/(1+w) read
    rng = np.random.default_rng(6)
    w = rng.uniform(-1, 1, (6, 5))
    r_ohm = 0.5
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=6, tile_cols=5, wire_ohm_per_cell=r_ohm))
    gp, gm = xb.tile_conductances(0)
    drive = TileDrive(v_read_v=0.1, t_pulse_s=1.1e-8, dt_s=1.1e-8, gain=1e-3)
    counts = (rng.random((12, 6)) < 0.4).astype(np.int64)
    res = simulate_tile_behavioural(gp, gm, counts, drive=drive, wire_ohm=r_ohm)
    mem = MemristorParams()
    reads = int(counts.sum(axis=0).max())
    drift = reads * abs(mem.k_ohm_per_c) * 0.1 * 1.1e-8 / mem.r_on_ohm**2
    col_scale = 0.1 * (gp + gm).sum(axis=0).max()
    for k in range(12):
        np.testing.assert_allclose(res.column_current_a[k], xb.read(counts[k] > 0, 0.1), rtol=0,
                                   atol=(drift + 64 * U) * col_scale)
    assert res.wire_bound_a is not None and res.wire_bound_a.shape == res.column_current_a.shape
    v = 0.1 * (counts[0] > 0)
    b = neglected_bound_a(device_columns(gp, gm), r_ohm, v)
    assert res.wire_bound_a[0] == pytest.approx(b[0::2] + b[1::2], rel=drift + 1e-9)
    with pytest.raises(ParameterError, match="wire_ohm"):
        simulate_tile_behavioural(gp, gm, counts, drive=drive, wire_ohm=-1.0)
    with pytest.raises(ParameterError, match="input_offset_a"):
        simulate_tile_behavioural(gp, gm, counts, drive=drive, input_offset_a=np.zeros((12, 4)))
    # an offset moves what the neurons see, not the column currents
    shifted = simulate_tile_behavioural(gp, gm, counts, drive=drive, wire_ohm=r_ohm,
                                        input_offset_a=np.full((12, 5), 1e-6))
    assert np.array_equal(shifted.column_current_a, res.column_current_a)
    assert shifted.neuron.source_j != res.neuron.source_j


# --- SPICE Monte Carlo: devices, wires and neuron mismatch drawn per case -----------------------------------

DURATION_S = 0.04


def _case(seed, r_ohm=None):
    """The drawn tile: the seeded 8 x 8 tile of hwsim.validate (uniform weights on the
    paper's devices), wires of r_ohm (drawn uniform in 0.1..0.3 ohm when None: with HP
    devices of R_ON = 100 ohm the wires' load w = r L G reaches 0.05-0.4 there, where the
    first-order model holds) and a neuron mismatch drawn around typical spreads."""
    rng = np.random.default_rng(1000 + seed)
    r = float(rng.uniform(0.1, 0.3)) if r_ohm is None else r_ohm
    mm = NeuronMismatch(c_sigma=rng.uniform(0.02, 0.05), v_th_sigma_v=rng.uniform(1e-3, 3e-3),
                        m0_sigma=rng.uniform(0.1, 0.3), r_on_sigma=rng.uniform(0.05, 0.2),
                        r_off_sigma=rng.uniform(0.05, 0.2), seed=seed)
    gp, gm, counts, drive = tile_equivalence_case(8, DURATION_S, seed, target_a=80e-6)
    return gp, gm, counts, drive, r, mm


def current_excess(beh, ref, bound):
    """The largest amount (fraction of the largest SPICE column current) by which the
    behavioural currents leave the acceptance list's 1 % plus the model's bound; <= 0 passes."""
    scale = np.abs(ref.column_current_a).max()
    err = np.abs(beh.column_current_a - ref.column_current_a)
    return float(((err - bound) / scale).max() - TILE_TOLERANCES["column_current_frac"])


def _early(times, duration_s):
    # a spike within the tolerance of the run's end is not compared: an error within the
    # tolerance may put it after the end in the other simulation
    return times[times < duration_s - TILE_TOLERANCES["spike_time_s"]]


def spike_check(run, bound_a, ref, duration_s):
    """SPICE's spikes against the behavioural tile's, column by column.

    ``run(offset)`` is the behavioural tile with ``offset`` added to the neurons' input
    (:func:`simulate_tile_behavioural`'s ``input_offset_a``); run at -bound, 0 and +bound
    (the wire model's bound), it gives each spike's envelope under what the model
    neglects. A column is resolved when the three agree in their count of spikes; then
    SPICE must have that count and every spike within the envelope widened by the
    acceptance list's 0.1 ms. Returns (resolved columns with spikes, spiking columns,
    the columns that fail)."""
    tol = TILE_TOLERANCES["spike_time_s"]
    runs = [run(sign * bound_a) for sign in (-1.0, 0.0, 1.0)]
    resolved = spiking = 0
    failing = []
    for j, b in enumerate(ref.spike_times_s):
        trains = [_early(r.spike_times_s[j], duration_s) for r in runs]
        b = _early(b, duration_s)
        spiking += bool(b.size or trains[1].size)
        if len({t.size for t in trains}) != 1:
            continue
        resolved += bool(b.size)
        lo, hi = np.min(trains, axis=0) - tol, np.max(trains, axis=0) + tol
        if b.size != trains[0].size or np.any(b < lo) or np.any(b > hi):
            failing.append(j)
    return resolved, spiking, failing


@pytest.mark.spice
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_monte_carlo_tile_spice_vs_behavioural(seed):
    gp, gm, counts, drive, r, mm = _case(seed)
    ref = simulate_tile_spice(gp, gm, counts, drive=drive, wire_ohm=r, mismatch=mm)
    beh = simulate_tile_behavioural(gp, gm, counts, drive=drive, wire_ohm=r, mismatch=mm)
    assert current_excess(beh, ref, beh.wire_bound_a) <= 0

    def twin(offset, mismatch=mm):
        return simulate_tile_behavioural(gp, gm, counts, drive=drive, wire_ohm=r, mismatch=mismatch,
                                         input_offset_a=offset)

    resolved, spiking, failing = spike_check(twin, beh.wire_bound_a, ref, DURATION_S)
    assert not failing and 2 * resolved >= spiking > 0, (resolved, spiking, failing)
    # the read energy: the drivers' currents, from the devices' exact voltages
    assert beh.total_j == pytest.approx(ref.total_j, rel=TILE_TOLERANCES["energy_rel"])
    # ablations: the behavioural tile that ignores the wires leaves the currents' bound,
    # the one that ignores the mismatch the spike times
    ideal_wires = simulate_tile_behavioural(gp, gm, counts, drive=drive, mismatch=mm)
    assert current_excess(ideal_wires, ref, beh.wire_bound_a) > 0
    assert spike_check(lambda offset: twin(offset, None), beh.wire_bound_a, ref, DURATION_S)[2]


@pytest.mark.spice
def test_monte_carlo_tile_at_large_wire_resistance():
    # 3 ohm per cell (nanoscale Cu, on devices of 100 ohm: w up to ~10): the bound holds
    # but is loose (above the largest current), while the model itself still errs by only
    # ~12 % of it (measured); the currents are checked against the bound alone
    gp, gm, counts, drive, r, mm = _case(101, r_ohm=3.0)
    ref = simulate_tile_spice(gp, gm, counts, drive=drive, wire_ohm=r, mismatch=mm)
    beh = simulate_tile_behavioural(gp, gm, counts, drive=drive, wire_ohm=r, mismatch=mm)
    assert current_excess(beh, ref, beh.wire_bound_a) <= 0
    scale = np.abs(ref.column_current_a).max()
    assert beh.wire_bound_a.max() > scale   # loose: the first-order model's regime is left
    err = np.abs(beh.column_current_a - ref.column_current_a).max()
    ideal_wires = simulate_tile_behavioural(gp, gm, counts, drive=drive, mismatch=mm)
    assert np.abs(ideal_wires.column_current_a - ref.column_current_a).max() > 2 * err  # the model still helps
