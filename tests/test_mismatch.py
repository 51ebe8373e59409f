"""Per-cell neuron mismatch (hwsim.mismatch; docs/devices.md#neuron-mismatch): the draw, the
integrators with each cell's own C, V_th, M0, R_ON, R_OFF (compiled against the numpy
reference), what the mismatch changes (the ablation), the SPICE twin of drawn cells, and the
``[neuron_mismatch]`` table of the Rat-SLAM loop."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from hwsim import (CellParameters, MemristorParams, MLIFPopulation, NeuronMismatch, NeuronParams, ParameterError,
                   cell_parameters, kernels)
from hwsim.mismatch import M0_MARGIN, R_OFF_MIN_GAP, V_TH_MIN_FRACTION, Z_MAX
from hwsim.neuron import NeuronTrace

N = NeuronParams()
MEM = MemristorParams()
ALT = NeuronParams(reset="alternating")
#: a typical chip (docs/devices.md#neuron-mismatch): 1 % C, 2 mV offsets, 0.2 device spread
TYPICAL = NeuronMismatch(c_sigma=0.01, v_th_sigma_v=0.002, m0_sigma=0.2, r_on_sigma=0.2, r_off_sigma=0.2, seed=7)
#: every spread at the top of its range
WIDEST = NeuronMismatch(c_sigma=0.3, v_th_sigma_v=0.01, m0_sigma=1.0, r_on_sigma=1.0, r_off_sigma=1.0, seed=1)


# ---------------------------------------------------------------------------------------
# the parameters and the draw
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("field,value", [("c_sigma", 0.31), ("c_sigma", -0.01), ("v_th_sigma_v", 0.02),
                                         ("m0_sigma", 1.5), ("r_on_sigma", math.nan), ("r_off_sigma", "0.1"),
                                         ("seed", -1), ("seed", 1.5), ("seed", True)])
def test_out_of_range_is_refused_by_name(field, value):
    with pytest.raises(ParameterError) as err:
        NeuronMismatch(**{field: value})
    assert f"NeuronMismatch.{field}" in str(err.value) and repr(value) in str(err.value)


def test_the_default_is_the_ideal_cell():
    m = NeuronMismatch()
    assert m.ideal and not TYPICAL.ideal
    assert dataclasses.replace(m, seed=5).ideal
    pop = MLIFPopulation(7)
    for cells in (cell_parameters(7, N, MEM, m), cell_parameters(7, N, MEM, None), pop.cells,
                  MLIFPopulation(7, mismatch=m).cells):
        assert isinstance(cells, CellParameters)
        assert [a.tolist() for a in cells] == [[x] * 7 for x in (N.c_f, N.v_th_v, MEM.m0_ohm, MEM.r_on_ohm,
                                                                   MEM.r_off_ohm, MEM.k_ohm_per_c)]
    assert all(a.dtype == np.float64 for a in pop.cells)
    with pytest.raises(ValueError):
        pop.cells.c_f[0] = 1.0      # read-only


def test_the_draw_is_reproducible_and_seeded():
    a, b = cell_parameters(50, N, MEM, TYPICAL), cell_parameters(50, N, MEM, TYPICAL)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    c = cell_parameters(50, N, MEM, dataclasses.replace(TYPICAL, seed=8))
    assert not np.array_equal(a.v_th_v, c.v_th_v)
    # a spread set to zero leaves the others' draws as they were (five blocks of deviates)
    d = cell_parameters(50, N, MEM, dataclasses.replace(TYPICAL, c_sigma=0.0))
    assert np.all(d.c_f == N.c_f) and np.array_equal(d.v_th_v, a.v_th_v) and np.array_equal(d.m0_ohm, a.m0_ohm)
    assert np.array_equal(MLIFPopulation(50, mismatch=TYPICAL).cells.r_off_ohm, a.r_off_ohm)


def test_every_drawn_cell_is_physical_and_k_is_eq6_per_cell():
    cells = cell_parameters(20_000, N, MEM, WIDEST)
    assert np.all(cells.c_f >= N.c_f * (1.0 - WIDEST.c_sigma * Z_MAX) - 1e-22) and np.all(cells.c_f > 0)
    assert np.all(cells.v_th_v >= N.v_reset_v + V_TH_MIN_FRACTION * (N.v_th_v - N.v_reset_v))
    assert np.all(cells.r_off_ohm >= (1.0 + R_OFF_MIN_GAP) * cells.r_on_ohm)
    assert np.all(cells.m0_ohm >= (1.0 + M0_MARGIN) * cells.r_on_ohm * (1 - 1e-15))
    assert np.all(cells.m0_ohm * (1.0 + M0_MARGIN) <= cells.r_off_ohm * (1 + 1e-15))
    for j in (0, 1, 2, 9999):   # eq. (6) of each cell's own device, as MemristorParams computes it
        dev = MemristorParams(r_on_ohm=cells.r_on_ohm[j], r_off_ohm=cells.r_off_ohm[j], m0_ohm=cells.m0_ohm[j])
        assert cells.k_ohm_per_c[j] == pytest.approx(dev.k_ohm_per_c, rel=4e-16)


def test_the_spreads_are_the_ones_asked_for():
    """Sample standard deviations of 20,000 cells against the sigmas: the standard error of a
    sample s.d. is sigma / sqrt(2 n) (0.5 %), bound 5 of them, plus the truncation at 3 sigma
    (the s.d. of a normal truncated at +-3 is 0.9866 sigma); M0 and R_OFF are clipped too
    (the nominal M0 = 16 kohm sits 0.22 ln units under R_OFF), so only their medians are checked."""
    n = 20_000
    m = NeuronMismatch(c_sigma=0.01, v_th_sigma_v=0.003, m0_sigma=0.05, r_on_sigma=0.3, r_off_sigma=0.05, seed=2)
    cells = cell_parameters(n, N, MEM, m)
    se = 5.0 / math.sqrt(2 * n)
    for x, sigma in ((cells.c_f / N.c_f, m.c_sigma), (cells.v_th_v, m.v_th_sigma_v),
                     (np.log(cells.r_on_ohm), m.r_on_sigma)):
        assert abs(np.std(x) / sigma - 0.9866) < se + 0.002
    assert np.median(cells.m0_ohm) == pytest.approx(MEM.m0_ohm, rel=0.01)
    assert np.median(cells.r_off_ohm) == pytest.approx(MEM.r_off_ohm, rel=0.01)


# ---------------------------------------------------------------------------------------
# the integrators with per-cell parameters
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["series", "incremental", "exact", "euler"])
@pytest.mark.parametrize("reset", ["paper", "alternating"])
def test_compiled_kernels_equal_the_numpy_reference_with_mismatch(method, reset):
    """As tests/test_integrators.py's test of the nominal kernels, with every cell its own
    (the widest spreads; for Euler narrower ones of C and M0, which keep every cell's
    dt < 2 M C, where eq. 2 is stable): the same spikes every step, the state within the same
    bounds (one rounding per operation from FMA contraction, 1e-15 V per step not compounding)."""
    n = 600
    neuron = dataclasses.replace(N, reset=reset)
    mis = WIDEST if method != "euler" else dataclasses.replace(WIDEST, c_sigma=0.05, m0_sigma=0.2)
    pops = [MLIFPopulation(n, neuron, method=method, backend=b, mismatch=mis) for b in ("numba", "numpy")]
    assert all(np.array_equal(x, y) for x, y in zip(pops[0].cells, pops[1].cells))
    rng = np.random.default_rng(2)
    spikes = 0
    for k in range(300):
        cur = rng.uniform(0.0, 3e-6, n) * (1.0 + 10.0 * (k % 50 < 5))
        out = [p.step(cur) for p in pops]
        assert np.array_equal(out[0], out[1])
        spikes += int(out[0].sum())
    a, b = pops
    assert spikes > 5000
    assert np.max(np.abs(a.v_v - b.v_v)) < 1e-13
    assert np.max(np.abs(a.phi_v_s - b.phi_v_s)) < 1e-15
    assert np.array_equal(a.polarity, b.polarity) and a.toggles == b.toggles
    assert np.array_equal(np.nan_to_num(a.spike_offset_s), np.nan_to_num(b.spike_offset_s)) or method != "euler"
    for name in ("source_j", "memristor_j", "reset_j"):
        assert getattr(a.energy_total, name) == pytest.approx(getattr(b.energy_total, name), rel=1e-10, abs=1e-18)


def test_the_parallel_blocks_step_mismatched_cells_too():
    """Above SERIAL_MAX_CELLS the population is stepped in blocks in parallel (*_step): the
    same spikes as the numpy reference."""
    n = kernels.SERIAL_MAX_CELLS + 300
    pops = [MLIFPopulation(n, ALT, backend=b, mismatch=TYPICAL) for b in ("numba", "numpy")]
    rng = np.random.default_rng(5)
    for _ in range(40):
        cur = rng.uniform(1e-6, 3e-6, n)
        assert np.array_equal(*[p.step(cur) for p in pops])
    assert np.max(np.abs(pops[0].v_v - pops[1].v_v)) < 1e-13


@pytest.mark.parametrize("method", ["series", "incremental", "exact", "euler"])
def test_cell_list_kernels_equal_the_block_kernels_with_mismatch(method):
    """The kernels of the fused pose-cell loop (*_cells over a list) against the block
    kernels, with every cell its own: the same spikes, V and flux to rounding."""
    n = 1000
    rng = np.random.default_rng(4)
    active = np.sort(rng.choice(n, n // 2, replace=False))
    neuron = dataclasses.replace(N, reset="alternating", clock_period_s=0.0)
    block = MLIFPopulation(n, neuron, method=method, mismatch=TYPICAL)
    cells = MLIFPopulation(n, neuron, method=method, mismatch=TYPICAL)
    st, cst = cells.state(), cells.constants
    assert cst.per_cell and not MLIFPopulation(3).constants.per_cell
    kern = {"series": kernels.series_cells, "incremental": kernels.incremental_cells,
            "exact": kernels.exact_cells, "euler": kernels.euler_cells}[method]
    for k in range(200):
        cur = np.zeros(n)
        cur[active] = rng.uniform(0.0, 3e-6, active.size) * (1.0 + 10.0 * (k % 50 < 5))
        block.step(cur)
        kern(st, cur, cst, active.copy(), active.size)
        assert np.array_equal(np.maximum(block.spike_count, 0), np.maximum(cells.spike_count, 0))
    assert np.max(np.abs(block.v_v - cells.v_v)) < 1e-13
    assert np.max(np.abs(block.phi_v_s - cells.phi_v_s)) < 1e-15


def test_ideal_mismatch_is_the_nominal_population_bit_for_bit():
    """NeuronMismatch() (all spreads zero) steps the nominal kernels: the same doubles."""
    rng = np.random.default_rng(6)
    pops = [MLIFPopulation(500, ALT), MLIFPopulation(500, ALT, mismatch=NeuronMismatch(seed=3))]
    for _ in range(200):
        cur = rng.uniform(0.0, 3e-6, 500)
        assert np.array_equal(*[p.step(cur) for p in pops])
    a, b = pops
    assert np.array_equal(a.v_v, b.v_v) and np.array_equal(a.phi_v_s, b.phi_v_s)
    assert a.energy_total == b.energy_total


# ---------------------------------------------------------------------------------------
# the ablation: what the mismatch changes
# ---------------------------------------------------------------------------------------

def _first_spike_s(pop, i_a, n_steps):
    """Each cell's first spike time (s; NaN if none) under the constant current ``i_a``."""
    first = np.full(pop.size, np.nan)
    for k in range(n_steps):
        pop.step(i_a)
        new = np.isnan(first) & (pop.spike_count.ravel() > 0)
        first[new] = k * pop.neuron.dt_s + pop.spike_offset_s.ravel()[new]
    return first


def test_threshold_offsets_spread_the_spike_counts_and_a_higher_threshold_fires_later():
    """A population driven uniformly (3 uA from V = 0): nominal, every cell fires the same
    count; with threshold offsets the counts spread, and the first spike comes later the
    higher the cell's threshold. With M frozen, V(t) = I M (1 - exp(-t / (M C))) crosses V_th at

        t* = M C ln(I M / (I M - V_th)),   dt*/dV_th = M C / (I M - V_th) > 0          (*)

    M moves during the interval (M0 to M_1 at the first spike, M_1 < M0 since the flux grows
    and k < 0), and dV/dt = (I - V / M) / C grows with M (V > 0): by comparison, the crossing
    lies between t*(M0) and t*(M_1) of (*), which bracket the simulated time (plus the
    integrator's own error, 1e-13 s for series: docs/design.md#integrators)."""
    i_a, n = 3e-6, 400
    nominal = MLIFPopulation(n, mismatch=None)
    spread = MLIFPopulation(n, mismatch=NeuronMismatch(v_th_sigma_v=0.002, seed=11))
    counts = []
    for pop in (nominal, spread):
        total = np.zeros(n, dtype=np.int64)
        for _ in range(300):
            total += pop.step(i_a)
        counts.append(total)
    assert np.ptp(counts[0]) == 0 and np.std(counts[1]) > 0.5
    pop = MLIFPopulation(n, mismatch=NeuronMismatch(v_th_sigma_v=0.002, seed=11))
    first = _first_spike_s(pop, i_a, 60)
    v_th = pop.cells.v_th_v
    assert np.all(np.isfinite(first))
    order = np.argsort(v_th)
    assert np.all(np.diff(first[order]) > 0)            # strictly later with a higher threshold
    # the closed form (*) brackets each cell's first spike; M_1 from the flux at the crossing
    c_f, m0 = pop.cells.c_f, pop.cells.m0_ohm
    t_m0 = m0 * c_f * np.log(i_a * m0 / (i_a * m0 - v_th))
    # an upper bound of M's fall by the first spike: the flux int V dt <= V_th t*
    phi_max = v_th * first
    m1 = np.sqrt(m0**2 + 2.0 * pop.cells.k_ohm_per_c * phi_max)
    t_m1 = m1 * c_f * np.log(i_a * m1 / (i_a * m1 - v_th))
    assert np.all(first >= t_m0 - 1e-12) and np.all(first <= t_m1 + 1e-12)
    assert np.all(t_m1 - t_m0 < 1e-3 * t_m0)   # M moved little: the bracket is tight


def test_capacitor_and_device_spread_change_the_spikes():
    """Each of the spreads alone changes the population's spikes (and none is ignored)."""
    rng = np.random.default_rng(9)
    cur = rng.uniform(1.5e-6, 3e-6, 200)
    ref = MLIFPopulation(200)
    pops = {f: MLIFPopulation(200, mismatch=NeuronMismatch(**{f: s}, seed=4))
            for f, s in (("c_sigma", 0.01), ("v_th_sigma_v", 0.001), ("m0_sigma", 0.05), ("r_on_sigma", 0.3),
                         ("r_off_sigma", 0.05))}
    differs = dict.fromkeys(pops, False)
    for _ in range(120):
        a = ref.step(cur)
        for f, p in pops.items():
            differs[f] |= not np.array_equal(a, p.step(cur)) or not np.array_equal(ref.v_v, p.v_v)
    assert all(differs.values()), differs


# ---------------------------------------------------------------------------------------
# SPICE: drawn cells in ngspice
# ---------------------------------------------------------------------------------------

def _population_trace(pop: MLIFPopulation, current_a, j: int) -> NeuronTrace:
    """Cell ``j``'s trace of a numpy population driven by ``current_a`` (every cell), as
    hwsim.simulate_neuron samples it."""
    n = current_a.size
    dt = pop.neuron.dt_s
    v, m, spikes, log = np.empty(n + 1), np.empty(n + 1), [], []
    v[0], m[0] = pop.v_v[j], pop.m_ohm[j]
    for k in range(n):
        log.clear()
        pop.step(current_a[k], spike_log=log)
        spikes.extend(k * dt + off for cell, off in log if cell == j)
        v[k + 1], m[k + 1] = pop.v_v[j], pop.m_ohm[j]
    return NeuronTrace(t_s=np.arange(n + 1) * dt, v_v=v, m_ohm=m, spike_times_s=np.asarray(spikes),
                       energy=pop.energy_total)


@pytest.mark.spice
def test_drawn_cells_in_spice_equal_the_behavioural_cells():
    """Three cells of a widely mismatched population (their own C, V_th, M0, R_ON, R_OFF),
    each as a NeuronParams / MemristorParams in ngspice's deck, against the same cell of the
    population's per-cell "exact" step: within the device layer's bounds
    (hwsim.validate.TOLERANCES, as tests/test_equivalence.py holds the nominal cell)."""
    from hwsim import spice
    from hwsim.validate import TOLERANCES, compare, step_current

    mis = NeuronMismatch(c_sigma=0.1, v_th_sigma_v=0.003, m0_sigma=0.2, r_on_sigma=0.3, r_off_sigma=0.2, seed=5)
    pop = MLIFPopulation(3, method="exact", backend="numpy", mismatch=mis)
    cells = pop.cells
    stim = step_current(2.5e-6, 0.15)
    spiking = 0
    for j in range(3):
        model = _population_trace(MLIFPopulation(3, method="exact", backend="numpy", mismatch=mis), stim, j)
        neuron = dataclasses.replace(N, c_f=float(cells.c_f[j]), v_th_v=float(cells.v_th_v[j]))
        mem = MemristorParams(r_on_ohm=float(cells.r_on_ohm[j]), r_off_ohm=float(cells.r_off_ohm[j]),
                              m0_ohm=float(cells.m0_ohm[j]))
        ref = spice.simulate_neuron(stim, dt_s=N.dt_s, neuron=neuron, memristor=mem)
        r = compare(f"cell{j}", ref, model, neuron.v_th_v)
        assert r.passed(TOLERANCES), r
        spiking += r.n_spikes_ref > 2
    assert spiking == 3
    # the test can fail: the nominal deck is not these cells
    nominal = spice.simulate_neuron(stim, dt_s=N.dt_s)
    assert not compare("nominal", nominal, model, float(cells.v_th_v[2])).passed(TOLERANCES)
    assert len({float(x) for x in cells.v_th_v}) == 3


# ---------------------------------------------------------------------------------------
# the Rat-SLAM loop: [neuron_mismatch]
# ---------------------------------------------------------------------------------------

def _network(mismatch, kernel):
    from slam.pose_cells import PoseCellNetwork, PoseCellParams

    net = PoseCellNetwork(PoseCellParams(shape=(12, 12, 12), kernel=kernel), neuron=ALT, mismatch=mismatch)
    net.inject_packet((4, 5, 6), 2.0)
    return net


def _frames(net, n_frames=5):
    spikes = []
    for _ in range(n_frames):
        net.start_frame()
        net.run_steps(100, (1.5, -0.5), 1e-3, 1e-3, heading_offset_rad=0.3)
        net.end_frame()
        spikes.append(net.frame_counts.copy())
    return np.array(spikes)


def test_a_mismatched_network_fused_equals_its_reference_steps():
    """The fused frame loop (slam._pose_cells_numba, the block and cell-list kernels) against
    PoseCellNetwork's reference steps (MLIFPopulation.step) with mismatched cells: the same
    spikes, frame by frame, and the same state."""
    ref, fused = _network(TYPICAL, "reference"), _network(TYPICAL, "fused")
    for _ in range(4):
        a, b = _frames(ref, 1), _frames(fused, 1)
        assert np.array_equal(a, b)
    assert np.array_equal(ref.pop.v_v, fused.pop.v_v) and np.array_equal(ref.pop.phi_v_s, fused.pop.phi_v_s)


def test_mismatch_changes_a_network_s_spikes_and_zero_mismatch_does_not():
    """The ablation on a pose-cell network: a typical chip's mismatch changes the spikes of
    the packet; NeuronMismatch() (zero) reproduces the nominal network's doubles."""
    nominal = _frames(_network(None, "fused"))
    zero = _network(NeuronMismatch(seed=9), "fused")
    assert np.array_equal(_frames(zero), nominal)
    mismatched = _frames(_network(TYPICAL, "fused"))
    assert nominal.sum() > 100 and not np.array_equal(mismatched, nominal)


def test_the_two_networks_draw_their_own_cells():
    from slam.loop import NETWORKS, network_mismatch

    seeds = [network_mismatch(TYPICAL, name).seed for name in NETWORKS]
    assert seeds == [14, 15]
    assert network_mismatch(dataclasses.replace(TYPICAL, seed=8), NETWORKS[0]).seed not in seeds


def test_slam_run_with_a_neuron_mismatch_table(tmp_path, capsys):
    """`slam run` of a 2 s flight with [neuron_mismatch]: it runs, its config.toml holds the
    table as given, and the mismatch changes the spikes (the counters) against an all-zero
    table, which steps the nominal cells (tests the doubles above and the T4 check)."""
    from slam.cli import main
    from slam.config_file import read_config

    flight = tmp_path / "rec.tum"
    flight.write_text("\n".join(f"{0.1 * k!r} {0.3 * k!r} 0.0 2.0 0 0 0 1" for k in range(21)) + "\n")
    (tmp_path / "mis.toml").write_text("[neuron_mismatch]\nv_th_sigma_v = 0.002\nm0_sigma = 0.2\nseed = 3\n")
    (tmp_path / "zero.toml").write_text("[neuron_mismatch]\nseed = 3\n")
    run = ["run", "-t", str(flight), "--seed", "1", "--no-progress", "--no-plot", "--out"]
    for name in ("zero", "mis"):
        assert main(run + [str(tmp_path / name), "-c", str(tmp_path / f"{name}.toml")]) == 0, capsys.readouterr().err
    cfg = read_config(tmp_path / "mis" / "config.toml").ratslam_config()
    assert cfg.neuron_mismatch == NeuronMismatch(v_th_sigma_v=0.002, m0_sigma=0.2, seed=3)
    assert read_config(tmp_path / "zero" / "config.toml").ratslam_config().neuron_mismatch.ideal
    assert json.loads((tmp_path / "mis" / "metrics.json").read_text())["frames"] == 21
    assert (tmp_path / "mis" / "counters.json").read_bytes() != (tmp_path / "zero" / "counters.json").read_bytes()
