"""The remedy for neuron mismatch: threshold trim at calibration (hwsim.mismatch.trim_thresholds;
docs/devices.md#remedy-threshold-trim). The trim's arithmetic against the closed form, the
DAC's quantisation and clipping, trimmed populations against untrimmed ones at I_ref and far
from it (the ablation), the SPICE twin of trimmed cells, the config and the Rat-SLAM loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hwsim import MemristorParams, MLIFPopulation, NeuronMismatch, NeuronParams, ParameterError, cell_parameters
from hwsim.mismatch import (MAX_TRIM_BITS, TRIM_CURRENT_A, TRIM_RANGE_V, V_TH_MIN_FRACTION, threshold_for_time_v,
                            threshold_time_s, trim_codes, trim_thresholds)

ALT = NeuronParams(reset="alternating")
MEM = MemristorParams()
#: the benchmark's s = 0.05 (benchmarks/mismatch_drift.py): every spread 5 %, the threshold 1 mV
S05 = NeuronMismatch(c_sigma=0.05, v_th_sigma_v=0.001, m0_sigma=0.05, r_on_sigma=0.05, r_off_sigma=0.05, seed=3)
T_NOM = float(threshold_time_s(ALT.c_f, MEM.m0_ohm, ALT.v_th_v, ALT.v_reset_v, TRIM_CURRENT_A))


def _untrimmed(mis: NeuronMismatch, n: int):
    return cell_parameters(n, ALT, MEM, dataclasses.replace(mis, trim_bits=0))


def _dt_dvth_s_per_v(cells, current_a, v_th_v):
    """dT/dV_th of eq. (1)'s time to threshold: M0 C / (I M0 - V_th) (> 0)."""
    return cells.m0_ohm * cells.c_f / (current_a * cells.m0_ohm - v_th_v)


def _trim_bound_s(cells, mis: NeuronMismatch):
    """|T_j - T_nominal| after the trim, to first order: |dT/dV_th| x LSB / 2, dT/dV_th taken
    at the larger end of the half-LSB interval (it grows with V_th)."""
    half_lsb = 0.5 * mis.trim_range_v / 2.0**mis.trim_bits
    return _dt_dvth_s_per_v(cells, mis.trim_current_a, cells.v_th_v + half_lsb) * half_lsb


# ---------------------------------------------------------------------------------------
# the arithmetic
# ---------------------------------------------------------------------------------------

def test_threshold_time_is_eq1_solved_and_inverted():
    """T solves V(T) = V_th for V(t) = I M0 (1 - e^{-t/(M0 C)}) + V_reset e^{-t/(M0 C)}
    (checked in math, scalar by scalar, with a non-zero V_reset too), and
    threshold_for_time_v is its inverse; below the rheobase T is infinite."""
    for v_reset in (0.0, -0.005):
        for i_a, m0, c, v_th in ((46e-6, 16e3, 9e-7, 0.02), (3e-6, 12e3, 1.1e-6, 0.018), (1.3e-6, 16e3, 9e-7, 0.02)):
            t = float(threshold_time_s(c, m0, v_th, v_reset, i_a))
            v_t = i_a * m0 * (1.0 - math.exp(-t / (m0 * c))) + v_reset * math.exp(-t / (m0 * c))
            assert v_t == pytest.approx(v_th, rel=1e-12)
            assert float(threshold_for_time_v(c, m0, v_reset, i_a, t)) == pytest.approx(v_th, rel=1e-12)
    assert threshold_time_s(9e-7, 16e3, 0.02, 0.0, 1.25e-6) == np.inf     # I M0 = V_th: never
    assert threshold_time_s(9e-7, 16e3, 0.02, 0.0, 1.0e-6) == np.inf


def test_the_trim_is_the_closed_form_quantised():
    """Each code is round((V_th' - V_th,j) / LSB) with V_th' from the closed form (computed here
    in math, cell by cell), and the trimmed threshold V_th,j + code LSB; after the trim each
    cell's time to threshold at I_ref is the nominal's within |dT/dV_th| LSB / 2."""
    mis = dataclasses.replace(S05, trim_bits=8)
    raw = _untrimmed(mis, 300)
    lsb = mis.trim_range_v / 2**8
    codes = trim_codes(raw, ALT, mis.trim_current_a, 8, mis.trim_range_v, memristor=MEM)
    t_nom = MEM.m0_ohm * ALT.c_f * math.log(TRIM_CURRENT_A * MEM.m0_ohm / (TRIM_CURRENT_A * MEM.m0_ohm - ALT.v_th_v))
    for j in range(0, 300, 7):
        m0, c = float(raw.m0_ohm[j]), float(raw.c_f[j])
        target = TRIM_CURRENT_A * m0 * (1.0 - math.exp(-t_nom / (m0 * c)))      # V_reset = 0
        assert codes[j] == round((target - float(raw.v_th_v[j])) / lsb)
    trimmed = cell_parameters(300, ALT, MEM, mis)
    assert np.array_equal(trimmed.v_th_v, raw.v_th_v + codes * lsb)
    for name in ("c_f", "m0_ohm", "r_on_ohm", "r_off_ohm", "k_ohm_per_c"):     # the trim touches V_th only
        assert np.array_equal(getattr(trimmed, name), getattr(raw, name))
    t = threshold_time_s(trimmed.c_f, trimmed.m0_ohm, trimmed.v_th_v, 0.0, TRIM_CURRENT_A)
    t_raw = threshold_time_s(raw.c_f, raw.m0_ohm, raw.v_th_v, 0.0, TRIM_CURRENT_A)
    assert np.all(np.abs(t - t_nom) <= _trim_bound_s(trimmed, mis) * (1 + 1e-9))
    assert np.mean(np.abs(t_raw - t_nom) > _trim_bound_s(raw, mis)) > 0.9     # the ablation: untrimmed do not


def test_quantisation_and_clipping_of_the_dac():
    """Codes lie in [-2^(b-1), 2^(b-1) - 1]; an unclipped cell is within LSB / 2 of its
    target, a clipped one at the end of the range on the side of its target; a 1-bit DAC
    has the codes -1 and 0 only; the threshold never goes under the draw's floor."""
    wide = NeuronMismatch(c_sigma=0.2, v_th_sigma_v=0.005, m0_sigma=0.2, seed=4)
    raw = cell_parameters(2000, ALT, MEM, wide)
    t_nom = threshold_time_s(ALT.c_f, MEM.m0_ohm, ALT.v_th_v, 0.0, TRIM_CURRENT_A)
    target = threshold_for_time_v(raw.c_f, raw.m0_ohm, 0.0, TRIM_CURRENT_A, t_nom)
    for bits in (1, 4, 6, MAX_TRIM_BITS):
        lsb = TRIM_RANGE_V / 2**bits
        codes = trim_codes(raw, ALT, TRIM_CURRENT_A, bits, TRIM_RANGE_V, memristor=MEM)
        lo, hi = -(2 ** (bits - 1)), 2 ** (bits - 1) - 1
        assert codes.dtype == np.int64 and codes.min() == lo and codes.max() == hi    # both ends reached
        v = raw.v_th_v + codes * lsb
        inner = (codes > lo) & (codes < hi)
        assert np.all(np.abs(v[inner] - target[inner]) <= 0.5 * lsb * (1 + 1e-9))
        assert np.all(target[codes == lo] <= v[codes == lo] + 0.5 * lsb)
        assert np.all(target[codes == hi] >= v[codes == hi] - 0.5 * lsb)
        if bits == 1:
            assert set(codes.tolist()) == {-1, 0}
    # near the rheobase a cell of small M0 has a target under the floor (V_th' < I M0); a
    # coarse trim as wide as the swing would take it there: it is held at the floor
    low = cell_parameters(2000, ALT, MEM, NeuronMismatch(v_th_sigma_v=0.01, m0_sigma=1.0, seed=4, trim_bits=1,
                                                         trim_range_v=0.02, trim_current_a=1.3e-6))
    floor = ALT.v_reset_v + V_TH_MIN_FRACTION * (ALT.v_th_v - ALT.v_reset_v)
    assert np.all(low.v_th_v >= floor) and np.any(low.v_th_v == floor)


def test_the_default_draw_is_unchanged_and_nominal_cells_stay_nominal():
    """trim_bits = 0 (the default) is the draw as before; a trim of nominal cells is code 0."""
    mis = NeuronMismatch()
    assert (mis.trim_bits, mis.trim_range_v, mis.trim_current_a) == (0, TRIM_RANGE_V, TRIM_CURRENT_A)
    a = cell_parameters(50, ALT, MEM, S05)
    b = cell_parameters(50, ALT, MEM, dataclasses.replace(S05, trim_range_v=0.004, trim_current_a=5e-6))
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    nominal = cell_parameters(9, ALT, MEM, None)
    assert not np.any(trim_codes(nominal, ALT, TRIM_CURRENT_A, 12, TRIM_RANGE_V, memristor=MEM))
    assert np.array_equal(trim_thresholds(nominal, ALT, TRIM_CURRENT_A, 12, TRIM_RANGE_V, memristor=MEM).v_th_v,
                          nominal.v_th_v)
    assert NeuronMismatch(trim_bits=8).ideal


# ---------------------------------------------------------------------------------------
# the behavioural cells: spike counts at I_ref and far from it (the ablation)
# ---------------------------------------------------------------------------------------

def _counts(mis: NeuronMismatch, n: int, current_a: float, n_steps: int):
    pop = MLIFPopulation(n, ALT, MEM, mismatch=mis)
    total = np.zeros(n, dtype=np.int64)
    for _ in range(n_steps):
        pop.step(current_a)
        total += np.maximum(pop.spike_count.ravel(), 0)
    return pop, total


def test_trimmed_cells_fire_alike_at_i_ref_and_untrimmed_do_not():
    """400 cells at s = 0.05 under a uniform I_ref for D = 0.2 s (from V = V_reset): the
    nominal cell fires floor(D / T) times. Trimmed, each cell's count is within
    D |T_j - T| / T_j^2 + 1 (the trim's bound, first order, plus the count's rounding) of it;
    M is held (the alternating reset: each interval's flux is taken back by the next;
    a relative move of M of order |k| V_th T / M0^2 = 3e-6 changes T by less, far under one
    count). Untrimmed, the counts spread ~ D / T x 7 % (C and V_th 5 % each): most cells
    break the bound."""
    n, n_steps = 400, 200
    duration = n_steps * ALT.dt_s
    mis = dataclasses.replace(S05, trim_bits=6)
    _, nominal = _counts(None, 4, TRIM_CURRENT_A, n_steps)
    assert np.ptp(nominal) == 0 and nominal[0] == math.floor(duration / T_NOM)
    pop, trimmed = _counts(mis, n, TRIM_CURRENT_A, n_steps)
    t_j = T_NOM + _trim_bound_s(pop.cells, mis)
    bound = duration * _trim_bound_s(pop.cells, mis) / (T_NOM - _trim_bound_s(pop.cells, mis))**2 + 1.0
    assert np.all(np.abs(trimmed - nominal[0]) <= bound), (np.abs(trimmed - nominal[0]).max(), bound.min())
    assert np.all(t_j > 0)
    _, untrimmed = _counts(dataclasses.replace(mis, trim_bits=0), n, TRIM_CURRENT_A, n_steps)
    assert np.mean(np.abs(untrimmed - nominal[0]) > bound) > 0.5
    assert np.std(untrimmed) > 10 * np.std(trimmed)


def test_far_from_i_ref_the_residual_spread_is_the_f_i_curves():
    """At 3 uA (x = V_th / (I M0) = 0.42, against 0.027 at I_ref) the trimmed cells' f-I
    curves no longer meet: T = M0 C ln(1 / (1 - x)) depends on M0 beyond the product C V_th
    the trim fixed. Each cell's count over 0.4 s is the closed form's floor(D / T_j) with
    its trimmed V_th (+-1, the rounding; M moves by |k| V_th T / M0 ~ 1 ohm per interval
    and is taken back, 6e-5 relative, under 0.01 count), and the residual spread is not zero:
    with M0 spread 20 % it is several counts, where at I_ref it is within one."""
    n, n_steps, i_far = 200, 400, 3e-6
    duration = n_steps * ALT.dt_s
    mis = NeuronMismatch(c_sigma=0.05, v_th_sigma_v=0.001, m0_sigma=0.2, seed=6, trim_bits=8)
    pop, counts = _counts(mis, n, i_far, n_steps)
    c = pop.cells
    predicted = np.floor(duration / threshold_time_s(c.c_f, c.m0_ohm, c.v_th_v, 0.0, i_far))
    assert np.all(np.abs(counts - predicted) <= 1)
    assert np.std(predicted) > 1.5 and np.ptp(counts) >= 5
    at_ref = threshold_time_s(c.c_f, c.m0_ohm, c.v_th_v, 0.0, TRIM_CURRENT_A)
    assert np.all(np.abs(at_ref - T_NOM) <= _trim_bound_s(c, mis) * (1 + 1e-9))


# ---------------------------------------------------------------------------------------
# SPICE: trimmed cells in ngspice
# ---------------------------------------------------------------------------------------

@pytest.mark.spice
def test_trimmed_cells_in_spice_reach_threshold_in_the_nominal_time():
    """Four drawn cells (s = 0.1), each as its own NeuronParams / MemristorParams in ngspice's
    alternating deck, under I_ref for 5 ms (12 spikes): the k-th spike of a trimmed cell lies
    within k |dT/dV_th| LSB / 2 (the trim, 6 bits over 10 mV: 1.6 us per interval) plus the
    single-neuron SPICE bound (hwsim.validate.TOLERANCES, 100 us) of k T_nominal; the same
    cells untrimmed do not (the ablation; their closed-form deviation is checked to exceed
    the bound first)."""
    from hwsim import spice
    from hwsim.validate import TOLERANCES, step_current

    mis = NeuronMismatch(c_sigma=0.1, v_th_sigma_v=0.002, m0_sigma=0.1, r_on_sigma=0.1, r_off_sigma=0.1, seed=2,
                         trim_bits=6)
    n = 12
    raw, trimmed = _untrimmed(mis, n), cell_parameters(n, ALT, MEM, mis)
    codes = trim_codes(raw, ALT, mis.trim_current_a, 6, mis.trim_range_v, memristor=MEM)
    stim = step_current(mis.trim_current_a, 0.005)
    n_spikes = math.floor(stim.size * ALT.dt_s / T_NOM)
    k = np.arange(1, n_spikes + 1)
    t_raw = threshold_time_s(raw.c_f, raw.m0_ohm, raw.v_th_v, 0.0, mis.trim_current_a)
    per_spike = _trim_bound_s(trimmed, mis)
    bound_last = n_spikes * per_spike + TOLERANCES["spike_time_s"]
    # cells the 6-bit trim reaches (unclipped) whose untrimmed trains leave the bound by 2x
    chosen = [j for j in range(n) if abs(codes[j]) < 31 and n_spikes * abs(t_raw[j] - T_NOM) > 2 * bound_last[j]]
    assert len(chosen) >= 4, chosen
    for j in chosen[:4]:
        for cells, trim in ((trimmed, True), (raw, False)):
            neuron = dataclasses.replace(ALT, c_f=float(cells.c_f[j]), v_th_v=float(cells.v_th_v[j]))
            mem = MemristorParams(r_on_ohm=float(cells.r_on_ohm[j]), r_off_ohm=float(cells.r_off_ohm[j]),
                                  m0_ohm=float(cells.m0_ohm[j]))
            spikes = spice.simulate_neuron(stim, dt_s=ALT.dt_s, neuron=neuron, memristor=mem).spike_times_s
            m = min(spikes.size, n_spikes)
            err = np.abs(spikes[:m] - k[:m] * T_NOM)
            bound = k[:m] * per_spike[j] + TOLERANCES["spike_time_s"]
            if trim:
                assert spikes.size == n_spikes and np.all(err <= bound), (j, err.max(), bound.max())
            else:
                assert spikes.size != n_spikes or np.any(err > bound), (j, err.max())


# ---------------------------------------------------------------------------------------
# the config and the loop
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("field,value", [("trim_bits", 13), ("trim_bits", -1), ("trim_bits", 1.5),
                                         ("trim_bits", True), ("trim_range_v", 0.0), ("trim_range_v", 0.03),
                                         ("trim_range_v", math.nan), ("trim_current_a", 0.0),
                                         ("trim_current_a", 2e-3), ("trim_current_a", "4e-5")])
def test_out_of_range_trim_is_refused_by_name(field, value):
    with pytest.raises(ParameterError) as err:
        NeuronMismatch(**{field: value})
    assert f"NeuronMismatch.{field}" in str(err.value) and repr(value) in str(err.value)


def test_a_reference_drive_under_the_rheobase_is_refused():
    with pytest.raises(ParameterError, match=r"NeuronMismatch\.trim_current_a.*rheobase"):
        cell_parameters(5, ALT, MEM, dataclasses.replace(S05, trim_bits=4, trim_current_a=1.2e-6))


def test_trim_bits_in_the_config_reaches_the_loop_s_cells(tmp_path):
    """`[neuron_mismatch] trim_bits` read from a config file through slam.run_config reaches
    both pose-cell networks (slam.loop.network_mismatch, as slam.loop.RatSlam builds them):
    their cells are the draw trimmed; out of range it is refused by name."""
    from slam.config_file import read_config
    from slam.loop import NETWORKS, network_mismatch
    from slam.pose_cells import PoseCellNetwork

    path = tmp_path / "trim.toml"
    path.write_text("[neuron_mismatch]\nc_sigma = 0.02\nv_th_sigma_v = 0.001\nseed = 3\ntrim_bits = 6\n"
                    "trim_range_v = 0.008\n[pose_cells_xyz]\nshape = [8, 8, 8]\n[pose_cells_yaw]\nshape = [8, 8, 9]\n")
    cfg = read_config(path).ratslam_config()
    assert (cfg.neuron_mismatch.trim_bits, cfg.neuron_mismatch.trim_range_v) == (6, 0.008)
    for name in NETWORKS:
        mis = network_mismatch(cfg.neuron_mismatch, name)
        assert mis.trim_bits == 6
        params = getattr(cfg, name)
        net = PoseCellNetwork(params, neuron=cfg.neuron, memristor=cfg.memristor, crossbar=cfg.crossbar,
                              mismatch=mis)
        n = int(np.prod(params.shape))
        raw = cell_parameters(n, cfg.neuron, cfg.memristor, dataclasses.replace(mis, trim_bits=0))
        expect = trim_thresholds(raw, cfg.neuron, mis.trim_current_a, 6, 0.008, memristor=cfg.memristor)
        assert np.array_equal(net.pop.cells.v_th_v, expect.v_th_v)
        assert not np.array_equal(net.pop.cells.v_th_v, raw.v_th_v)
    path.write_text("[neuron_mismatch]\ntrim_bits = 13\n")
    with pytest.raises(ParameterError, match="NeuronMismatch.trim_bits"):
        read_config(path).ratslam_config()
