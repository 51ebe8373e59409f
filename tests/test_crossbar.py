"""Crossbar mapping and event-driven read (hwsim.crossbar).

Tolerances are float rounding (u = eps / 2 per operation, :func:`_map_tol`): a weight
becomes G = G_min + dG w / w_scale, a difference G+ - G- and a quotient by the gain, four
roundings of terms up to G_max, i.e. 4 u w_scale G_max / dG; a column sum of n such
terms adds u per term of at most n w_scale. Quantisation errors are bounded by half a
level; counts of random events by 5 standard deviations of their binomial law.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.ndimage as ndi
import scipy.sparse as sp

from hwsim.crossbar import (FAULT_NONE, FAULT_STUCK_OFF, FAULT_STUCK_ON, Crossbar, CrossbarConfig,
                            gaussian_kernel_1d, gaussian_kernel_3d, wraparound_weight_matrix,
                            wraparound_weight_matrix_reference)
from hwsim.errors import MemslamError, ParameterError, StimulusError
from hwsim.params import MemristorParams

GRID = (6, 6, 8)
U = float(np.finfo(float).eps) / 2


def _map_tol(xb: Crossbar, n_terms: int = 1) -> float:
    """Rounding bound of a sum of ``n_terms`` effective weights of ``xb`` (see the module docstring)."""
    dg = xb.g_max_s - xb.g_min_s
    return n_terms * (4 * xb.g_max_s / dg + n_terms) * U * xb.w_scale


def _spikes(rng, n, p=0.15):
    return rng.random(n) < p


def _occupied_tiles_dense(w, r, c):
    """Independent count: blocks of the dense matrix that hold a nonzero."""
    d = w.toarray() if sp.issparse(w) else np.asarray(w)
    return sum(bool(np.any(d[i:i + r, j:j + c])) for i in range(0, d.shape[0], r)
               for j in range(0, d.shape[1], c))


def test_gaussian_kernel_is_eq14_with_sigma_as_standard_deviation():
    k = gaussian_kernel_1d(2.0, 40)
    i = np.arange(-40, 41)
    # a normal density of s.d. 2 cells: unit area and variance 4 (docs/errata.md#eq-14: "var"
    # is a s.d.). On the integers the sampled density sums to 1 + 2 exp(-2 pi^2 sigma^2)
    # (Poisson summation: 1e-34 at sigma = 2) and its second moment is sigma^2 to the same
    # order; the cut at 20 s.d. drops exp(-200). What is left is rounding: each term's exp
    # (a few ulp) and quotient (8 u covers them), and the sum of 81 terms (81 u)
    assert k.sum() == pytest.approx(1.0, abs=(81 + 8) * U)
    assert (k * i**2).sum() == pytest.approx(4.0, rel=(81 + 8 + 2) * U)
    k3 = gaussian_kernel_3d((1.0, 1.5, 2.0), (2, 3, 4))
    assert k3.shape == (5, 7, 9)
    np.testing.assert_allclose(k3[1, 2, 3], gaussian_kernel_1d(1.0, 2)[1] * gaussian_kernel_1d(1.5, 3)[2]
                               * gaussian_kernel_1d(2.0, 4)[3], rtol=4 * U)  # eq. (15): two products


@pytest.mark.parametrize("grid", [GRID, (5, 7, 9), (8, 4, 6)])
@pytest.mark.parametrize("tile", [(64, 64), (16, 16), (7, 13), (1, 1)])
def test_event_driven_read_equals_wraparound_convolution(grid, tile):
    rng = np.random.default_rng(sum(grid) + tile[0])
    # a random, asymmetric kernel catches flipped offsets and axis order; eq. (19) signed
    kernel = rng.normal(size=(3, 3, 5)) if grid[2] >= 5 else rng.normal(size=(3, 3, 3))
    w = wraparound_weight_matrix(grid, kernel)
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=tile[0], tile_cols=tile[1]))
    for _ in range(3):
        s = _spikes(rng, w.shape[0])
        ref = ndi.convolve(s.reshape(grid).astype(float), kernel, mode="wrap").ravel()
        # each column sums at most kernel.size weights; the reference sums the same terms
        # (exact products of 0/1 spikes) in another order
        n = kernel.size
        tol = _map_tol(xb, n) + n * U * n * np.abs(kernel).max()
        np.testing.assert_allclose(xb.read_weighted(s), ref, rtol=0, atol=tol)
    assert xb.n_tiles == _occupied_tiles_dense(w, *tile)


def test_gaussian_excitation_minus_inhibition_read_equals_fft_convolution():
    rng = np.random.default_rng(3)
    exc = gaussian_kernel_3d(1.0, 2)  # eqs. (14)-(16)
    inh = np.zeros_like(exc)
    inh[1:4, 1:4, 1:4] = 3.0 * gaussian_kernel_3d(2.0, 1)  # eq. (18): psi, subtracted (eq. 19)
    kernel = exc - inh
    w = wraparound_weight_matrix(GRID, kernel)
    assert w.min() < 0 < w.max()
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=32, tile_cols=32))
    s = _spikes(rng, w.shape[0]).reshape(GRID).astype(float)
    # circular convolution by FFT: the kernel centred at index 0 of a grid-sized array
    padded = np.zeros(GRID)
    padded[:5, :5, :5] = kernel
    padded = np.roll(padded, (-2, -2, -2), axis=(0, 1, 2))
    ref = np.real(np.fft.ifftn(np.fft.fftn(s) * np.fft.fftn(padded))).ravel()
    # a radix-2 FFT round trip errs by about u log2(N) per pass on sums no larger than
    # ||s||_1 ||kernel||_1 (three passes: two forward, one inverse; 5 u log2(N) covers them)
    n_cells = s.size
    fft_tol = 5 * U * math.log2(n_cells) * 3 * s.sum() * np.abs(kernel).sum()
    tol = _map_tol(xb, kernel.size) + fft_tol
    np.testing.assert_allclose(xb.read_weighted(s.ravel() > 0), ref, atol=tol)
    # currents in amperes follow from the gain and the read voltage (two more products)
    i_a = xb.read(s.ravel() > 0, v_read_v=0.1)
    np.testing.assert_allclose(i_a, 0.1 * xb.gain_s_per_weight * ref,
                               atol=0.1 * xb.gain_s_per_weight * (tol + 4 * U * np.abs(ref).max()))


def test_read_counts_every_spike_and_repeated_rows():
    w = wraparound_weight_matrix(GRID, gaussian_kernel_3d(1.0, 1))
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=16, tile_cols=16))
    once = xb.read_weighted(np.array([5]))
    twice = xb.read_weighted(np.array([5, 5]))
    # 0 + g + g = 2 g and (2 g) / c = 2 (g / c) are exact in binary floating point
    np.testing.assert_array_equal(twice, 2 * once)
    c = xb.counters()
    assert c.steps == 2
    assert c.synaptic_events.sum() == 3 * 27  # three spikes of a 3x3x3 kernel
    xb.reset_counters()
    assert xb.counters().synaptic_events.sum() == 0 and xb.counters().steps == 0


def test_counters_against_a_hand_count():
    # 4 x 6 matrix in 2 x 3 tiles: tiles (0,0), (0,1), (1,1) hold weights; (1,0) is empty
    w = np.zeros((4, 6))
    w[0, 0] = 1.0
    w[0, 4] = -0.5
    w[1, 5] = 0.25
    w[3, 3] = 2.0
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=2, tile_cols=3))
    assert xb.n_tiles == 3
    assert sorted(map(tuple, xb.tiles.tolist())) == [(0, 0), (0, 1), (1, 1)]
    xb.read_conductance(np.array([0, 1, 2]))  # row 2 has no weight: routed nowhere
    xb.read_conductance(np.array([3]))
    c = xb.counters()
    t = {tuple(rc): k for k, rc in enumerate(xb.tiles.tolist())}
    assert c.row_activations[t[0, 0]] == 1 and c.row_activations[t[0, 1]] == 2
    assert c.row_activations[t[1, 1]] == 1
    assert c.cell_reads.sum() == 4 * 3  # four driven 3-cell segments
    assert c.column_integrations.sum() == 3 * 3  # step 1: two tiles, step 2: one tile
    assert c.synaptic_events.sum() == 4
    g0, g1 = xb.g_min_s, xb.g_max_s
    dg = (g1 - g0) / 2.0  # w_scale = 2
    # G+ + G- over the 12 cells read: 24 devices at G_min, plus one device per weight
    expected_g = 24 * g0 + (1.0 + 0.5 + 0.25 + 2.0) * dg
    # about 30 terms summed in either order: 30 u each, plus the mapping's 4 u per device
    assert c.read_conductance_s.sum() == pytest.approx(expected_g, rel=(2 * 30 + 4) * U)
    xb.count_output_spikes(np.array([1, 0, 0, 2, 0, 1]))
    assert xb.counters().output_spikes.tolist() == [1, 3]


def test_sparse_and_dense_weights_give_the_same_crossbar():
    rng = np.random.default_rng(5)
    d = rng.normal(size=(40, 30)) * (rng.random((40, 30)) < 0.1)
    a = Crossbar.from_weights(d, CrossbarConfig(tile_rows=8, tile_cols=8))
    b = Crossbar.from_weights(sp.csc_matrix(d), CrossbarConfig(tile_rows=8, tile_cols=8))
    assert a.n_tiles == b.n_tiles == _occupied_tiles_dense(d, 8, 8)
    np.testing.assert_array_equal(a.gdiff_s, b.gdiff_s)
    np.testing.assert_allclose(a.effective_weights().toarray(), d, atol=_map_tol(a))


@pytest.mark.parametrize("levels", [2, 5, 16, 256])
def test_program_then_read_within_quantisation_error(levels):
    rng = np.random.default_rng(levels)
    w = rng.uniform(-1.5, 1.5, size=(50, 70)) * (rng.random((50, 70)) < 0.3)
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=16, tile_cols=32, levels=levels))
    half_level = xb.w_scale / (levels - 1) / 2
    err = np.abs(xb.effective_weights().toarray() - w)
    # half a level, plus the rounding of the level arithmetic (rint of a quotient, a
    # product and a sum: four more roundings of G_max-sized terms) and of the mapping
    q_tol = _map_tol(xb) + 4 * U * xb.w_scale * xb.g_max_s / (xb.g_max_s - xb.g_min_s)
    assert err.max() <= half_level + q_tol
    # the bound is tight, i.e. quantisation did happen: with ~1000 weights uniform over
    # the levels the largest error is below 0.2 half-levels with probability 0.2^1000
    assert err.max() > 0.2 * half_level
    # conductances sit on the L levels inside [1/R_OFF, 1/R_ON]: the level index is L - 1
    # times a quotient of G_max-sized terms, so it rounds by ~4 u (L - 1) G_max / dG
    k = (xb.gp_s - xb.g_min_s) / (xb.g_max_s - xb.g_min_s) * (levels - 1)
    np.testing.assert_allclose(k, np.rint(k), atol=8 * U * (levels - 1) * xb.g_max_s / (xb.g_max_s - xb.g_min_s))
    # reading one row at a time returns the programmed row
    for r in rng.choice(50, 5, replace=False):
        np.testing.assert_allclose(xb.read_weighted(np.array([r])), w[r], atol=half_level + q_tol)


def test_analog_mapping_is_exact_and_in_range():
    rng = np.random.default_rng(11)
    w = rng.normal(size=(20, 20))
    mem = MemristorParams()
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=8, tile_cols=8), mem)
    np.testing.assert_allclose(xb.effective_weights().toarray(), w, atol=_map_tol(xb))
    for g in (xb.gp_s, xb.gm_s):
        # G_min + a non-negative term is >= G_min exactly; G_min + dG rounds to G_max
        # within one rounding of the sum and one of dG: 2 u
        assert g.min() >= 1 / mem.r_off_ohm and g.max() <= 1 / mem.r_on_ohm * (1 + 4 * U)
    # one device of each pair stays at G_min: a differential pair, not two active devices
    assert np.all(np.minimum(xb.gp_s, xb.gm_s) == xb.g_min_s)
    assert xb.gp_s.max() == pytest.approx(1 / mem.r_on_ohm, rel=4 * U)  # the largest |W| maps to R_ON


def _nonideal(seed, sigma=0.2, on=0.02, off=0.03):
    w = wraparound_weight_matrix(GRID, gaussian_kernel_3d(1.0, 1))
    return Crossbar.from_weights(w, CrossbarConfig(tile_rows=16, tile_cols=16, sigma=sigma,
                                                   stuck_on_rate=on, stuck_off_rate=off, seed=seed))


def test_variability_and_faults_are_reproducible_per_seed():
    a, b, c = _nonideal(7), _nonideal(7), _nonideal(8)
    np.testing.assert_array_equal(a.gp_s, b.gp_s)
    np.testing.assert_array_equal(a.gm_s, b.gm_s)
    np.testing.assert_array_equal(a.fault_p, b.fault_p)
    assert not np.array_equal(a.gp_s, c.gp_s)
    assert not np.array_equal(a.fault_m, c.fault_m)


def test_faults_have_the_requested_rates_and_values():
    xb = _nonideal(1, sigma=0.0, on=0.05, off=0.10)
    faults = np.concatenate([xb.fault_p, xb.fault_m])
    g = np.concatenate([xb.gp_s, xb.gm_s])
    n = faults.size
    # every device of the driven word-line segments, empty cells included (16-cell tiles)
    w = wraparound_weight_matrix(GRID, gaussian_kernel_3d(1.0, 1))
    segments = {(i, j // 16) for i, j in zip(*w.nonzero())}
    assert n == 2 * 16 * len(segments)
    # binomial bounds: 5 standard deviations
    for code, p in ((FAULT_STUCK_ON, 0.05), (FAULT_STUCK_OFF, 0.10)):
        k = np.count_nonzero(faults == code)
        assert abs(k - n * p) < 5 * np.sqrt(n * p * (1 - p))
    assert np.all(g[faults == FAULT_STUCK_ON] == xb.g_max_s)
    assert np.all(g[faults == FAULT_STUCK_OFF] == xb.g_min_s)


def test_lognormal_variability_statistics():
    xb = _nonideal(2, sigma=0.1, on=0.0, off=0.0)
    # the kernel is positive, so every G- is nominally G_min: the median-preserving lognormal
    # puts half of them below G_min, where the device's range clips them
    ratio = xb.gm_s / xb.g_min_s
    # median-preserving, clipped below: each device is clipped with p = 1/2 (binomial,
    # 5 standard deviations of the fraction)
    n = ratio.size
    assert np.mean(ratio == 1.0) == pytest.approx(0.5, abs=5 * math.sqrt(0.25 / n))
    log_up = np.log(ratio[ratio > 1.0])
    # a half-normal of s.d. 0.1 has mean 0.1 sqrt(2/pi) and s.d. 0.1 sqrt(1 - 2/pi):
    # the sample mean is within 5 standard errors
    se = 0.1 * math.sqrt(1 - 2 / math.pi) / math.sqrt(log_up.size)
    assert log_up.mean() == pytest.approx(0.1 * np.sqrt(2 / np.pi), abs=5 * se)


def test_no_variability_no_faults_means_ideal_devices():
    w = wraparound_weight_matrix(GRID, gaussian_kernel_3d(1.0, 1))
    ideal = Crossbar.from_weights(w, CrossbarConfig(tile_rows=16, tile_cols=16, seed=3))
    other_seed = Crossbar.from_weights(w, CrossbarConfig(tile_rows=16, tile_cols=16, seed=4))
    np.testing.assert_array_equal(ideal.gdiff_s, other_seed.gdiff_s)
    assert np.all(ideal.fault_p == FAULT_NONE) and np.all(ideal.fault_m == FAULT_NONE)
    np.testing.assert_allclose(ideal.effective_weights().toarray(), w.toarray(), atol=_map_tol(ideal))
    # with variability the read departs from the convolution; the empty cells now count too:
    # a lognormal of s.d. 0.1 moves a device by ~10 %, i.e. a read by ~1e-2 of the weights,
    # 1e10 times the rounding
    noisy = _nonideal(0, sigma=0.1, on=0.0, off=0.0)
    s = np.zeros(w.shape[0], dtype=bool)
    s[[0, 100, 200]] = True
    assert not np.allclose(noisy.read_weighted(s), ideal.read_weighted(s), atol=1e6 * _map_tol(ideal, 27))
    assert noisy.counters().cell_reads.sum() == ideal.counters().cell_reads.sum()


def test_tile_conductances_match_the_stored_devices():
    rng = np.random.default_rng(9)
    w = rng.normal(size=(20, 12)) * (rng.random((20, 12)) < 0.5)
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=8, tile_cols=5))
    dense_p = np.full(w.shape, xb.g_min_s)
    dense_m = dense_p.copy()
    for t, (tr, tc) in enumerate(xb.tiles.tolist()):
        gp, gm = xb.tile_conductances(t)
        dense_p[tr * 8:tr * 8 + gp.shape[0], tc * 5:tc * 5 + gp.shape[1]] = gp
        dense_m[tr * 8:tr * 8 + gm.shape[0], tc * 5:tc * 5 + gm.shape[1]] = gm
    np.testing.assert_allclose((dense_p - dense_m) / xb.gain_s_per_weight, w, atol=_map_tol(xb))
    with pytest.raises(ParameterError):
        xb.tile_conductances(xb.n_tiles)


@pytest.mark.parametrize("bad, match", [
    (np.array([[1.0, np.nan]]), "NaN"),
    (np.ones(5), "2-D"),
    (np.ones((0, 3)), "at least one row"),
    ([["a"]], "numeric"),
    (sp.csr_matrix(np.array([[np.inf, 0.0]])), "NaN or infinite"),
])
def test_bad_weights_are_one_line_errors(bad, match):
    with pytest.raises(ParameterError, match=match) as exc:
        Crossbar.from_weights(bad)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("kwargs, match", [
    (dict(tile_rows=0), "tile rows and cols must be in 1..4096"),
    (dict(tile_cols=-3), "tile rows and cols must be in 1..4096"),
    (dict(tile_rows=10**30), "tile rows and cols must be in 1..4096"),
    (dict(seed=-1), "seed: must be >= 0"),
    (dict(sigma=1e300), "sigma"),
    (dict(levels=10**30), "levels"),
    (dict(levels=1), "levels"),
    (dict(sigma=-0.1), "sigma"),
    (dict(stuck_on_rate=0.6, stuck_off_rate=0.6), "<= 1"),
    (dict(tile_rows=2.5), "integer"),
    (dict(read_flux_v_s=-1e-4), "read_flux_v_s: must be a finite number >= 0"),
    (dict(read_flux_v_s=float("nan")), "read_flux_v_s"),
    (dict(read_flux_v_s=2.0), "read_flux_v_s: at most 1 V s"),
])
def test_bad_config(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        CrossbarConfig(**kwargs)


def test_bad_spike_input():
    xb = Crossbar.from_weights(np.eye(4))
    with pytest.raises(StimulusError, match="out of range"):
        xb.read_conductance(np.array([4]))
    with pytest.raises(StimulusError, match="boolean mask"):
        xb.read_conductance(np.ones(3, dtype=bool))
    with pytest.raises(StimulusError, match="indices"):
        xb.read_conductance(np.array([0.5]))
    assert isinstance(StimulusError("x"), MemslamError)
    np.testing.assert_array_equal(xb.read_weighted(np.array([], dtype=np.int64)), np.zeros(4))


def test_kernel_must_fit_the_grid():
    with pytest.raises(ParameterError, match="odd and fit"):
        wraparound_weight_matrix((4, 4, 4), np.ones((5, 1, 1)))
    with pytest.raises(ParameterError, match="odd and fit"):
        wraparound_weight_matrix((4, 4, 4), np.ones((2, 1, 1)))


def _pose_cell_kernel():
    """eq. (19) with PoseCellParams' defaults: excitation minus inhibition, 7^3 offsets."""
    exc, inh = gaussian_kernel_3d(1.5, 3), gaussian_kernel_3d(3.0, 3)
    return 4.5e-6 * exc / exc.max() - 0.5e-6 * inh / inh.max()


def _with_zeros(rng, shape):
    k = rng.normal(size=shape)
    k.flat[rng.choice(k.size, k.size // 3, replace=False)] = 0.0   # offsets that store no cell
    return k


def _wraparound_cases():
    rng = np.random.default_rng(11)
    return [((24, 24, 24), _pose_cell_kernel()), ((24, 24, 36), _pose_cell_kernel()),
            ((5, 7, 9), _with_zeros(rng, (3, 5, 9))), ((7, 7, 7), rng.normal(size=(7, 7, 7))),   # kernel = grid
            ((4, 9), _with_zeros(rng, (3, 9))), ((11,), rng.normal(size=(5,))), ((4, 4, 4), np.zeros((3, 3, 3)))]


@pytest.mark.parametrize("case", range(7))
def test_wraparound_matrix_from_offsets_equals_the_coo_construction(case):
    """The CSR built from the kernel's offsets (per-axis sorted coordinates) and the plain
    COO -> CSR construction: the same indptr, indices and data, bit for bit and dtype for
    dtype (the weights are copied, never computed), sorted and canonical alike."""
    grid, kernel = _wraparound_cases()[case]
    a, b = wraparound_weight_matrix(grid, kernel), wraparound_weight_matrix_reference(grid, kernel)
    assert a.shape == b.shape
    for name in ("indptr", "indices", "data"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    assert a.has_sorted_indices and b.has_sorted_indices and a.has_canonical_format and b.has_canonical_format


def _assert_same_crossbar(a: Crossbar, b: Crossbar) -> None:
    va, vb = vars(a), vars(b)
    assert set(va) == set(vb)
    for name, x in va.items():
        if name == "wraparound_gdiff_s":
            continue
        y = vb[name]
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), name
        else:
            assert x == y, name


@pytest.mark.parametrize("case,config", [
    (0, CrossbarConfig()), (1, CrossbarConfig()), (0, CrossbarConfig(levels=16)),
    (2, CrossbarConfig(tile_rows=7, tile_cols=13)), (2, CrossbarConfig(tile_rows=1, tile_cols=1, levels=3)),
    (3, CrossbarConfig(tile_rows=16, tile_cols=5, w_scale=10.0)), (4, CrossbarConfig(tile_rows=3, tile_cols=4)),
    (5, CrossbarConfig(tile_rows=4, tile_cols=4)), (6, CrossbarConfig()),
    (2, CrossbarConfig(tile_rows=8, tile_cols=8, sigma=0.3, stuck_on_rate=0.01, seed=2)),
    (2, CrossbarConfig(tile_rows=7, tile_cols=13, read_flux_v_s=1e-6))])
def test_crossbar_from_offsets_equals_the_mapping_of_the_matrix(case, config):
    """Crossbar.from_wraparound (G+, G- once per offset, gathered; routing pairs from the
    sorted rows) and Crossbar.from_weights of the reference matrix: every array and number
    the same, bit for bit (each cell's conductances are the same expressions of the same
    weight; the segment sums add the same values in the same order). The default pose-cell
    networks, a quantised one (levels 16: some weights round to a cancelling pair), tiles that
    cut rows anywhere, a kernel the size of its grid, a varied crossbar (mapped by
    from_weights itself) and one whose reads disturb it (stored cells only, as an ideal one)."""
    grid, kernel = _wraparound_cases()[case]
    a = Crossbar.from_wraparound(grid, kernel, config)
    b = Crossbar.from_weights(wraparound_weight_matrix_reference(grid, kernel), config)
    _assert_same_crossbar(a, b)
    if config.ideal and np.any(kernel):
        # the per-offset G+ - G-: what every row holds, at the offset each cell is at
        side = np.array(kernel.shape)
        r = (side - 1) // 2
        n = np.array(grid)
        rows = np.repeat(np.arange(b.n_in), np.diff(b.indptr))
        off = (np.array(np.unravel_index(b.indices, grid)) - np.array(np.unravel_index(rows, grid))
               + r[:, None]) % n[:, None]
        assert np.array_equal(a.wraparound_gdiff_s[tuple(off)], b.gdiff_s)
        assert np.count_nonzero(a.wraparound_gdiff_s[kernel == 0]) == 0
    else:
        assert a.wraparound_gdiff_s is None


# --- read disturb -----------------------------------------------------------------------

def _disturbed(flux=1e-6, **kw):
    rng = np.random.default_rng(5)
    w = rng.normal(size=(40, 30)) * (rng.random((40, 30)) < 0.3)
    return Crossbar.from_weights(w, CrossbarConfig(tile_rows=8, tile_cols=8, read_flux_v_s=flux, **kw))


def _eq11(g0_s, n_reads, flux, mem=MemristorParams()):
    """A device after n reads of flux phi from G0, eq. (11): M^2 = M0^2 + 2 k n phi, held at R_ON."""
    return 1.0 / np.sqrt(np.maximum(1.0 / g0_s**2 + 2.0 * mem.k_ohm_per_c * flux * n_reads, mem.r_on_ohm**2))


def test_read_disturb_follows_eq11_per_row_read():
    """Each device of a row read n times sits at eq. (11) after n phi_read of flux (to a few
    roundings of M^2); rows never read keep their programmed devices bit for bit; a read
    crossbar is not ideal (it takes the stored-cell read). The read energy's G+ + G- per
    segment is the sum of its moved devices."""
    xb = _disturbed()
    assert not xb.config.ideal
    gp0, gm0 = xb.gp_s.copy(), xb.gm_s.copy()
    for rows in ([1, 1, 5, 7], [5], [1]):
        xb.read_conductance(rows)
    assert xb.row_reads[[1, 5, 7, 2]].tolist() == [3, 2, 1, 0]
    assert xb.apply_read_disturb() == 3 and xb.apply_read_disturb() == 0   # nothing new
    for r, n in ((1, 3), (5, 2), (7, 1), (2, 0), (0, 0)):
        c = slice(xb.indptr[r], xb.indptr[r + 1])
        if n == 0:
            assert np.array_equal(xb.gp_s[c], gp0[c]) and np.array_equal(xb.gm_s[c], gm0[c])
            continue
        for g, g0 in ((xb.gp_s[c], gp0[c]), (xb.gm_s[c], gm0[c])):
            expect = _eq11(g0, n, 1e-6)
            np.testing.assert_allclose(g, expect, rtol=8 * U * (1 / g0.min()) ** 2 / (1 / g0.max()) ** 2, atol=0)
            assert np.all(g > g0)   # k < 0: every read lowers M
        np.testing.assert_array_equal(xb.gdiff_s[c], xb.gp_s[c] - xb.gm_s[c])
    # the segments as the compiled read sees them: an unvaried crossbar stores a segment's
    # programmed cells (pair_nnz), the others are G_min pairs
    ra = xb.read_arrays()
    assert not xb.config.varied
    seg = np.add.reduceat(xb.gp_s + xb.gm_s, np.concatenate([[0], np.cumsum(ra.pair_nnz)[:-1]]))
    seg += (ra.pair_ncols - ra.pair_nnz) * 2.0 * xb.g_min_s
    np.testing.assert_allclose(ra.pair_g, seg, rtol=32 * U)
    # the next read prices the moved devices
    before = xb.counters().read_conductance_s.sum()
    xb.read_conductance([1])
    pairs = slice(ra.pair_ptr[1], ra.pair_ptr[2])
    assert xb.counters().read_conductance_s.sum() - before == pytest.approx(ra.pair_g[pairs].sum(), rel=1e-12)


def test_read_disturb_of_an_unvaried_crossbar_moves_only_its_stored_cells():
    """Without variability the crossbar stores its programmed cells only, disturbed or not
    (the other cells of a segment are G_min pairs that move alike: no current), and its
    reads equal the varied-layout crossbar's with every cell stored, to rounding: the same
    devices after the same reads."""
    rng = np.random.default_rng(5)
    w = rng.normal(size=(40, 30)) * (rng.random((40, 30)) < 0.3)
    a = Crossbar.from_weights(w, CrossbarConfig(tile_rows=8, tile_cols=8, read_flux_v_s=1e-4))
    b = Crossbar.from_weights(w, CrossbarConfig(tile_rows=8, tile_cols=8, read_flux_v_s=1e-4,
                                                stuck_off_rate=1e-300))   # varied: every cell stored
    assert a.gp_s.size == np.count_nonzero(w) < b.gp_s.size
    rows = rng.integers(0, 40, 500)
    for xb in (a, b):
        for chunk in np.array_split(rows, 5):
            xb.read_conductance(chunk)
            xb.apply_read_disturb()
    probe = np.arange(40)
    np.testing.assert_allclose(a.read_conductance(probe), b.read_conductance(probe), rtol=1e-9,
                               atol=1e-12 * a.g_max_s)
    # the energy of the unstored G_min pairs stays at G_min in a: a lower bound of b's
    assert a.counters().read_conductance_s.sum() <= b.counters().read_conductance_s.sum()


def test_read_disturb_in_batches_equals_one_read_at_a_time():
    """M^2 is linear in the flux: applying ten reads at once lands where ten single
    applications do (to rounding), and a zero flux leaves every device as programmed."""
    a, b = _disturbed(), _disturbed()
    for _ in range(10):
        a.read_conductance([3, 4])
        a.apply_read_disturb()
        b.read_conductance([3, 4])
    b.apply_read_disturb()
    np.testing.assert_allclose(a.gp_s, b.gp_s, rtol=1e-12)
    np.testing.assert_allclose(a.gm_s, b.gm_s, rtol=1e-12)
    off = _disturbed(flux=0.0)
    g0 = off.gp_s.copy()
    off.read_conductance([3, 4])
    assert off.apply_read_disturb() == 0 and np.array_equal(off.gp_s, g0)


def test_read_disturb_saturates_at_r_on_and_spares_stuck_devices():
    """The paper's read (0.1 V for 1 ms, 1e-4 V s) drives a device below ~200 ohm to R_ON in
    one read (2 k phi = -4e4 ohm^2); a thousand reads take most devices there; a stuck
    device does not move."""
    xb = _disturbed(flux=1e-4, stuck_on_rate=0.1, stuck_off_rate=0.1, seed=2)
    g0 = xb.gp_s.copy()
    xb.read_conductance(np.repeat(np.arange(xb.n_in), 1000))
    xb.apply_read_disturb()
    stuck = xb.fault_p != FAULT_NONE
    assert stuck.any() and np.array_equal(xb.gp_s[stuck], g0[stuck])
    free = ~stuck
    assert np.all(xb.gp_s[free] <= xb.g_max_s * (1 + 1e-12))
    m0 = 1.0 / g0[free]
    gone = m0**2 + 2 * MemristorParams().k_ohm_per_c * 1e-4 * 1000 <= 100.0**2
    assert gone.any() and np.allclose(xb.gp_s[free][gone], xb.g_max_s, rtol=1e-12)
