"""Memristive crossbar tiles: signed weights -> differential conductance pairs, event-driven read.

A signed weight matrix ``W`` (n_in rows x n_out columns; row i is the presynaptic cell,
column j the postsynaptic one) is stored as pairs of devices per cell,

    G+ = G_min + dG max(W, 0) / w_scale,   G- = G_min + dG max(-W, 0) / w_scale,
    G_min = 1/R_OFF,  G_max = 1/R_ON,  dG = G_max - G_min,

so that a read with voltage V_read on the rows that spiked gives the column currents
I_j = V_read sum_i (G+_ij - G-_ij) = V_read (dG / w_scale) sum_i W_ij (eq. 16 and eq. 18,
with the inhibitory kernel as the negative part of one signed matrix, eq. 19).

The matrix is cut into tiles of ``tile_rows`` x ``tile_cols``; only tiles holding a weight
are instantiated. A spike of row i is routed to the tiles where row i has a weight, and
there drives the row's word-line segment: every cell of that segment is read (also cells
that hold no weight, whose pair G_min - G_min cancels), every column of a driven tile is
integrated once per step.

Non-ideal devices: optional quantisation to L conductance levels, seeded lognormal
device-to-device variability (median-preserving, clipped to [G_min, G_max]) and
stuck-at-G_max / stuck-at-G_min faults. Variability and faults are applied to every device
of every driven word-line segment (the empty cells are materialised then, since their
pairs no longer cancel); the ideal mapping stores only the programmed cells. Wire
resistance (IR drop, docs/devices.md#wire-resistance) is held the same way: the read of
every stored device is G / (1 + w), its first-order share of the tile's wires
(:mod:`hwsim.wire`), while ``gp_s`` and ``gm_s`` stay the devices as programmed.

References
----------
Pirozzo et al. 2025, Section 4, eqs. (14)-(19); docs/errata.md#eq-14 (eq. 14's "var" is a
standard deviation), docs/errata.md#eq-17 (eq. 17 is the wrap-around distance (x' - i) mod n);
docs/design.md#crossbar-tiles, docs/design.md#read-disturb.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError, StimulusError
from .kernels import ReadArrays, crossbar_read
from .params import MemristorParams, check_float_array
from .wire import cell_columns, device_columns, effective_conductance

__all__ = [
    "CrossbarConfig",
    "Crossbar",
    "TileCounters",
    "gaussian_kernel_1d",
    "gaussian_kernel_3d",
    "wraparound_weight_matrix",
    "wraparound_weight_matrix_reference",
    "wraparound_structure",
    "FAULT_NONE",
    "FAULT_STUCK_ON",
    "FAULT_STUCK_OFF",
]

FAULT_NONE, FAULT_STUCK_ON, FAULT_STUCK_OFF = 0, 1, 2


# ---------------------------------------------------------------------------------------
# Kernels of the pose-cell network (eqs. 14-18)
# ---------------------------------------------------------------------------------------

def gaussian_kernel_1d(sigma_cells: float, radius_cells: int) -> NDArray[np.float64]:
    """eq. (14) on offsets -radius..radius; ``sigma_cells`` is the paper's "var" (a s.d.)."""
    if not (math.isfinite(sigma_cells) and sigma_cells > 0):
        raise ParameterError(f"gaussian kernel: sigma_cells must be > 0, got {sigma_cells!r}")
    if int(radius_cells) != radius_cells or radius_cells < 0:
        raise ParameterError(f"gaussian kernel: radius_cells must be an integer >= 0, got {radius_cells!r}")
    i = np.arange(-int(radius_cells), int(radius_cells) + 1, dtype=np.float64)
    return np.exp(-(i**2) / (2.0 * sigma_cells**2)) / (sigma_cells * math.sqrt(2.0 * math.pi))  # eq. (14)


def gaussian_kernel_3d(sigma_cells: float | Sequence[float], radius_cells: int | Sequence[int]
                       ) -> NDArray[np.float64]:
    """eq. (15): eps_abc = eps_a eps_b eps_c, one sigma and radius per axis (or one for all)."""
    sig = np.broadcast_to(np.asarray(sigma_cells, dtype=np.float64), (3,))
    rad = np.broadcast_to(np.asarray(radius_cells), (3,))
    ea, eb, ec = (gaussian_kernel_1d(float(s), int(r)) for s, r in zip(sig, rad))
    return ea[:, None, None] * eb[None, :, None] * ec[None, None, :]  # eq. (15)


def _check_wraparound(grid_shape: Sequence[int], kernel: ArrayLike) -> tuple[tuple[int, ...], NDArray[np.float64]]:
    shape = tuple(int(n) for n in grid_shape)
    k = np.asarray(kernel, dtype=np.float64)
    if len(shape) != k.ndim or not shape:
        raise ParameterError(f"kernel of {k.ndim} dimensions for a grid of shape {shape}")
    if any(n < 1 for n in shape):
        raise ParameterError(f"grid shape must be positive, got {shape}")
    if any(m % 2 == 0 or m > n for m, n in zip(k.shape, shape)):
        raise ParameterError(f"kernel shape {k.shape} must be odd and fit in the grid {shape}")
    if not np.all(np.isfinite(k)):
        raise ParameterError("kernel contains non-finite values")
    return shape, k


def _index_dtype(maxval: int) -> type:
    """The index dtype scipy gives a CSR matrix whose indices reach ``maxval``."""
    return np.int32 if maxval <= np.iinfo(np.int32).max else np.int64


def wraparound_structure(grid_shape: Sequence[int], kernel: ArrayLike
                         ) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """The stored cells of :func:`wraparound_weight_matrix`, from the kernel's offsets.

    Returns (columns, offsets, per_row): for every row i in C order, its ``per_row`` columns
    in increasing order (``columns[i * per_row : (i + 1) * per_row]``) and the flat index into
    ``kernel`` of the weight each holds, so that the matrix's data is ``kernel.ravel()[offsets]``.

    The weights are translation invariant on the torus (eq. 17's (x' - i) mod n), so no cell
    list is sorted: along one axis of n cells, the coordinates x + d (mod n) of the offsets
    d = -r..r are sorted by a permutation that depends on x alone, and a flat column index
    in C order increases with its coordinates taken lexicographically, so a row's columns in
    increasing order are the product of the per-axis sorted coordinates. Each kernel axis
    fits in its grid axis (m <= n), so no two offsets of a row land on one column.
    """
    shape, k = _check_wraparound(grid_shape, kernel)
    d = len(shape)
    n_cells = int(np.prod(shape))
    cols = np.zeros((1,) * (2 * d), dtype=np.int64)
    offs = np.zeros((1,) * (2 * d), dtype=np.int64)
    stride = 1
    k_stride = 1
    for ax in range(d - 1, -1, -1):
        n, m = shape[ax], k.shape[ax]
        coord = (np.arange(n)[:, None] + np.arange(m)[None, :] - (m - 1) // 2) % n   # eq. (17)
        order = np.argsort(coord, axis=1, kind="stable")
        view = [1] * (2 * d)
        view[ax], view[d + ax] = n, m
        cols = cols + (np.take_along_axis(coord, order, axis=1) * stride).reshape(view)
        offs = offs + (order * k_stride).reshape(view)
        stride *= n
        k_stride *= m
    cols, offs = cols.reshape(n_cells, -1), offs.reshape(n_cells, -1)
    flat = k.ravel()
    keep = flat[offs[0]] != 0  # row 0's offsets in its column order; zeros are not stored
    if keep.all():
        return cols.ravel(), offs.ravel(), int(k.size)
    # every row holds the same offsets, in an order of its own: keep the nonzero ones
    nonzero = flat[offs] != 0
    return cols[nonzero], offs[nonzero], int(np.count_nonzero(flat))


def wraparound_weight_matrix(grid_shape: Sequence[int], kernel: ArrayLike) -> sp.csr_matrix:
    """Weight matrix W (N x N, N = prod(grid_shape)) of a wrap-around convolution.

    ``W[i, j] = kernel[d + r]`` with d = (x_j - x_i) wrapped into [-r, r] per axis
    (eqs. 16-18 with eq. 17's (x' - i) mod n), so that ``s @ W`` for a flat spike vector
    ``s`` equals ``scipy.ndimage.convolve(s.reshape(grid_shape), kernel, mode="wrap")``.
    Cells are flattened in C order. Each kernel axis must be odd and no longer than the grid.
    Built in CSR from the kernel's offsets (:func:`wraparound_structure`); the same arrays
    as :func:`wraparound_weight_matrix_reference` (tested).
    """
    shape, k = _check_wraparound(grid_shape, kernel)
    n_cells = int(np.prod(shape))
    cols, offs, per_row = wraparound_structure(shape, k)
    dtype = _index_dtype(max(cols.size, n_cells))
    indptr = np.arange(n_cells + 1, dtype=dtype) * dtype(per_row) if per_row else np.zeros(n_cells + 1, dtype)
    w = sp.csr_matrix((k.ravel()[offs], cols.astype(dtype), indptr), shape=(n_cells, n_cells))
    w.has_sorted_indices = True   # by construction, and no duplicates
    return w


def wraparound_weight_matrix_reference(grid_shape: Sequence[int], kernel: ArrayLike) -> sp.csr_matrix:
    """The plain construction of :func:`wraparound_weight_matrix` (one COO entry per cell and
    kernel offset, converted to CSR), kept as its reference (tests/test_crossbar.py: the same
    arrays). Weight matrix W (N x N, N = prod(grid_shape)) of a wrap-around convolution.

    ``W[i, j] = kernel[d + r]`` with d = (x_j - x_i) wrapped into [-r, r] per axis
    (eqs. 16-18 with eq. 17's (x' - i) mod n), so that ``s @ W`` for a flat spike vector
    ``s`` equals ``scipy.ndimage.convolve(s.reshape(grid_shape), kernel, mode="wrap")``.
    Cells are flattened in C order. Each kernel axis must be odd and no longer than the grid.
    """
    shape, k = _check_wraparound(grid_shape, kernel)
    n_cells = int(np.prod(shape))
    src = np.unravel_index(np.arange(n_cells), shape)
    offsets = np.argwhere(k != 0)  # kernel indices; offset d = index - r
    radius = np.array([(m - 1) // 2 for m in k.shape])
    rows = np.tile(np.arange(n_cells, dtype=np.int64), len(offsets))
    cols = np.zeros(rows.size, dtype=np.int64)
    vals = np.repeat(k[tuple(offsets.T)], n_cells)
    stride = 1
    for ax in range(len(shape) - 1, -1, -1):
        d = np.repeat(offsets[:, ax] - radius[ax], n_cells)
        coord = (np.tile(src[ax], len(offsets)) + d) % shape[ax]  # eq. (17), wrap-around
        cols += coord * stride
        stride *= shape[ax]
    w = sp.coo_matrix((vals, (rows, cols)), shape=(n_cells, n_cells)).tocsr()  # duplicates summed
    w.sort_indices()
    return w


# ---------------------------------------------------------------------------------------
# Configuration and counters
# ---------------------------------------------------------------------------------------

#: input guard: the largest tile side (cells); real crossbar tiles are 64 to 1024 a side
MAX_TILE_SIDE = 4096
#: input guard: the largest lognormal device-to-device spread; measured devices show 0.1 to 1
MAX_SIGMA = 5.0
#: input guard: the largest wire resistance per cell (ohm); nanoscale Cu lines show 1 to 10
MAX_WIRE_OHM = 100.0


@dataclass(frozen=True)
class CrossbarConfig:
    """How weights become devices (docs/design.md#crossbar-tiles); the defaults are the ideal
    devices of the paper, analog and alike.

    Attributes
    ----------
    tile_rows, tile_cols : tile size R x C (cells, 1..4096); 64 x 64, the tile of the design.
    levels : programmable conductance levels L (2..2^32); 0 (default): analog, as the paper's devices.
    sigma : lognormal sigma of the device-to-device spread (0..5; measured devices 0.1-1);
        0 (default): no spread.
    stuck_on_rate, stuck_off_rate : probability that a device is stuck at G_max / G_min
        (each >= 0, their sum <= 1); 0 (default): no faults.
    seed : seed of the spread and fault draws (>= 0).
    w_scale : the weight mapped to G_max - G_min (0..1e30); 0 (default): max |W|, so the
        largest weight uses the devices' whole range.
    read_flux_v_s : flux a read adds to every device of a driven row (V_read x t_pulse, V s,
        0..1); 0 (default): reads leave the devices as programmed; the memristive-paper
        profile's read is 1e-4 V s (docs/design.md#read-disturb-in-the-loop).
    wire_ohm_per_cell : resistance of one device's segment of a row or column wire (ohm,
        0..100; a cell's G+ and G- are two devices, so a pair spans two row segments);
        0 (default): ideal wires. Nanoscale Cu lines: about 1-10 ohm per cell
        (docs/devices.md#wire-resistance). The read then sees G / (1 + w) per device
        (:mod:`hwsim.wire`); not modelled together with ``read_flux_v_s``.
    """

    tile_rows: int = 64
    tile_cols: int = 64
    levels: int = 0
    sigma: float = 0.0
    stuck_on_rate: float = 0.0
    stuck_off_rate: float = 0.0
    seed: int = 0
    w_scale: float = 0.0
    read_flux_v_s: float = 0.0
    wire_ohm_per_cell: float = 0.0

    def __post_init__(self) -> None:
        for name in ("tile_rows", "tile_cols", "levels", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ParameterError(f"CrossbarConfig.{name}: expected an integer, got {v!r}")
        if not (1 <= self.tile_rows <= MAX_TILE_SIDE and 1 <= self.tile_cols <= MAX_TILE_SIDE):
            raise ParameterError(f"CrossbarConfig: tile rows and cols must be in 1..{MAX_TILE_SIDE}, got "
                                 f"{self.tile_rows} x {self.tile_cols}")
        if self.levels == 1 or not 0 <= self.levels <= 2**32:
            raise ParameterError(f"CrossbarConfig.levels: need 0 (analog) or 2..2^32, got {self.levels}")
        if self.seed < 0:
            raise ParameterError(f"CrossbarConfig.seed: must be >= 0, got {self.seed}")
        for name in ("sigma", "stuck_on_rate", "stuck_off_rate", "w_scale", "read_flux_v_s", "wire_ohm_per_cell"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ParameterError(f"CrossbarConfig.{name}: must be a finite number >= 0, got {v!r}")
        if self.sigma > MAX_SIGMA:
            raise ParameterError(f"CrossbarConfig.sigma: a lognormal spread of at most {MAX_SIGMA:g} (a factor "
                                 f"e^{MAX_SIGMA:g} per standard deviation), got {self.sigma!r}")
        if self.read_flux_v_s > 1.0:
            raise ParameterError(f"CrossbarConfig.read_flux_v_s: at most 1 V s per read (1 V for 1 s), got "
                                 f"{self.read_flux_v_s!r}")
        if self.wire_ohm_per_cell > MAX_WIRE_OHM:
            raise ParameterError(f"CrossbarConfig.wire_ohm_per_cell: at most {MAX_WIRE_OHM:g} ohm per cell, got "
                                 f"{self.wire_ohm_per_cell!r}")
        if self.wire_ohm_per_cell > 0 and self.read_flux_v_s > 0:
            raise ParameterError(f"CrossbarConfig.wire_ohm_per_cell: {self.wire_ohm_per_cell!r} with read_flux_v_s > 0 "
                                 "is not modelled (the IR drop is computed once, from the programmed devices)")
        if self.w_scale > 1e30:
            raise ParameterError(f"CrossbarConfig.w_scale: must be <= 1e30, got {self.w_scale!r}")
        if self.stuck_on_rate + self.stuck_off_rate > 1:
            raise ParameterError("CrossbarConfig: stuck_on_rate + stuck_off_rate must be <= 1")

    @property
    def ideal(self) -> bool:
        """No variability, no faults and no read disturb (quantisation may still apply)."""
        return not self.varied and self.read_flux_v_s == 0

    @property
    def varied(self) -> bool:
        """Devices that differ per device (variability, faults, or wire resistance, under
        which a device's current depends on where it sits): every cell of a driven segment
        is then stored, the empty ones too, whose G_min pairs no longer cancel."""
        return (self.sigma != 0 or self.stuck_on_rate != 0 or self.stuck_off_rate != 0
                or self.wire_ohm_per_cell != 0)


@dataclass(frozen=True)
class TileCounters:
    """Event counts of a crossbar since construction or the last reset.

    Per-tile arrays are indexed like :attr:`Crossbar.tiles`; ``output_spikes`` is per
    column band (the neurons sit at the foot of each tile column, after the partial
    column currents of the band's tiles are summed). These are row reads, not spikes: a
    neuron that fired in a step is one row read at the next step, however often it fired
    (docs/design.md#energy-ledger).
    """

    tile_rows: int
    tile_cols: int
    tiles: NDArray[np.int64]                 # (n_tiles, 2): tile row, tile column
    steps: int
    n_neurons: int
    row_activations: NDArray[np.int64]       # word-line segments driven
    cell_reads: NDArray[np.int64]            # cells on driven segments
    column_integrations: NDArray[np.int64]   # columns integrated (all columns of a driven tile, per step)
    synaptic_events: NDArray[np.int64]       # programmed cells read (nonzero weights delivered)
    read_conductance_s: NDArray[np.float64]  # sum of G+ + G- over the cells read (S)
    output_spikes: NDArray[np.int64]         # per column band: row reads (a neuron that fired, once per step)

    @property
    def n_tiles(self) -> int:
        return int(self.tiles.shape[0])

    def totals(self) -> dict[str, Any]:
        return {
            "tile_rows": self.tile_rows, "tile_cols": self.tile_cols, "n_tiles": self.n_tiles,
            "steps": self.steps, "n_neurons": self.n_neurons,
            "row_activations": int(self.row_activations.sum()),
            "cell_reads": int(self.cell_reads.sum()),
            "column_integrations": int(self.column_integrations.sum()),
            "synaptic_events": int(self.synaptic_events.sum()),
            "read_conductance_s": float(self.read_conductance_s.sum()),
            "output_spikes": int(self.output_spikes.sum()),
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: totals plus the per-tile arrays as lists."""
        d = self.totals()
        d["per_tile"] = {
            "tile_row": self.tiles[:, 0].tolist(), "tile_col": self.tiles[:, 1].tolist(),
            "row_activations": self.row_activations.tolist(), "cell_reads": self.cell_reads.tolist(),
            "column_integrations": self.column_integrations.tolist(),
            "synaptic_events": self.synaptic_events.tolist(),
            "read_conductance_s": self.read_conductance_s.tolist(),
        }
        d["output_spikes_per_column_band"] = self.output_spikes.tolist()
        return d


# ---------------------------------------------------------------------------------------
# Mapping
# ---------------------------------------------------------------------------------------

def _as_csr(weights: Any) -> sp.csr_matrix:
    if sp.issparse(weights):
        w = sp.csr_matrix(weights, dtype=np.float64)
        data = w.data
    else:
        data = check_float_array(weights, "weights", 2, "a 2-D matrix (n_in x n_out)", noun="matrix")
        w = None
    if not np.all(np.isfinite(data)):
        raise ParameterError("weights: contain NaN or infinite values")
    if w is None:
        w = sp.csr_matrix(data)
    if w.shape[0] < 1 or w.shape[1] < 1:
        raise ParameterError(f"weights: expected at least one row and one column, got shape {w.shape}")
    w = w.copy()
    w.sum_duplicates()
    w.eliminate_zeros()
    w.sort_indices()
    return w


def _ranges(starts: NDArray[np.int64], stops: NDArray[np.int64]) -> NDArray[np.int64]:
    """The concatenation of arange(start, stop) over the pairs (starts, stops)."""
    lens = stops - starts
    if lens.sum() == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.zeros(lens.size, dtype=np.int64)
    np.cumsum(lens[:-1], out=offsets[1:])
    return np.repeat(starts - offsets, lens) + np.arange(int(lens.sum()), dtype=np.int64)


def _quantise(g_s: NDArray, g_min_s: float, g_max_s: float, levels: int) -> NDArray:
    """Round to the nearest of L equally spaced conductance levels in [G_min, G_max]."""
    steps = levels - 1
    return g_min_s + (g_max_s - g_min_s) * np.rint((g_s - g_min_s) / (g_max_s - g_min_s) * steps) / steps


def _pair_conductances(w: NDArray, g_min_s: float, g_max_s: float, w_scale: float, levels: int
                       ) -> tuple[NDArray, NDArray]:
    """(G+, G-) of weights ``w``: G_min + dG max(+-W, 0) / w_scale, quantised to ``levels`` (0: analog)."""
    dg = g_max_s - g_min_s
    gp = g_min_s + dg * np.maximum(w, 0.0) / w_scale
    gm = g_min_s + dg * np.maximum(-w, 0.0) / w_scale
    if levels:
        gp = _quantise(gp, g_min_s, g_max_s, levels)
        gm = _quantise(gm, g_min_s, g_max_s, levels)
    return gp, gm


class Crossbar:
    """A weight matrix programmed into differential memristor pairs, in tiles.

    Build with :meth:`from_weights` (or, for a wrap-around convolution's matrix, with
    :meth:`from_wraparound`, which builds the same arrays from the kernel's offsets). State
    lives in CSR-ordered arrays over the stored cells (``indptr``, ``indices``, ``gp_s``,
    ``gm_s``); counters tick on every read.

    Attributes
    ----------
    n_in, n_out : matrix shape.
    g_min_s, g_max_s : 1/R_OFF and 1/R_ON (S).
    w_scale : weight that maps to a differential conductance of G_max - G_min.
    tiles : (n_tiles, 2) tile row and column of each instantiated tile.
    gp_s, gm_s, gdiff_s : per stored cell, G+ and G- as programmed and what the read takes,
        G+ - G- (through the wires, G+/(1 + w) - G-/(1 + w), when ``wire_ohm_per_cell`` > 0).
    wraparound_gdiff_s : built by :meth:`from_wraparound` as an ideal crossbar: G+ - G- per
        kernel offset, which every row holds; else None.
    """

    def __init__(self) -> None:  # use from_weights
        raise TypeError("use Crossbar.from_weights(weights, config, memristor)")

    @classmethod
    def from_weights(cls, weights: Any, config: CrossbarConfig | None = None,
                     memristor: MemristorParams | None = None) -> "Crossbar":
        """Map ``weights`` (dense array or scipy.sparse, n_in x n_out) onto tiles."""
        cfg = config if config is not None else CrossbarConfig()
        mem = memristor if memristor is not None else MemristorParams()
        w = _as_csr(weights)
        self = cls._new(cfg, mem, w.shape, float(np.max(np.abs(w.data))) if w.nnz else 0.0)
        C = cfg.tile_cols

        # (row, tile) routing pairs of the programmed cells, in CSR order
        nz_row = np.repeat(np.arange(self.n_in, dtype=np.int64), np.diff(w.indptr))
        nz_tcol = w.indices.astype(np.int64) // C
        key = nz_row * self.n_tile_cols + nz_tcol
        new_pair = np.ones(key.size, dtype=bool)
        new_pair[1:] = key[1:] != key[:-1]
        pair_first = np.flatnonzero(new_pair)
        pair_row = nz_row[pair_first]
        pair_tcol = nz_tcol[pair_first]
        pair_nnz = np.diff(np.append(pair_first, key.size)).astype(np.int64)
        pair_ncols = self._route(pair_row, pair_tcol, pair_nnz)

        if not cfg.varied:
            indptr, indices, w_cell = w.indptr.astype(np.int64), w.indices.astype(np.int64), w.data
            seg_start, seg_len = pair_first, pair_nnz
        else:
            # materialise every cell of every driven segment: empty pairs no longer cancel
            seg_len = pair_ncols
            total = int(seg_len.sum())
            seg_start = np.zeros(seg_len.size, dtype=np.int64)
            np.cumsum(seg_len[:-1], out=seg_start[1:])
            cell_row = np.repeat(pair_row, seg_len)
            cell_col = np.repeat(pair_tcol * C, seg_len) + (np.arange(total) - np.repeat(seg_start, seg_len))
            pos = np.searchsorted(cell_row * self.n_out + cell_col,
                                  nz_row * self.n_out + w.indices.astype(np.int64))
            w_cell = np.zeros(total)
            w_cell[pos] = w.data
            indices = cell_col
            indptr = np.zeros(self.n_in + 1, dtype=np.int64)
            np.cumsum(np.bincount(cell_row, minlength=self.n_in), out=indptr[1:])

        gp, gm = _pair_conductances(w_cell, self.g_min_s, self.g_max_s, self.w_scale, cfg.levels)
        self.fault_p = np.zeros(gp.size, dtype=np.int8)
        self.fault_m = np.zeros(gm.size, dtype=np.int8)
        if cfg.varied:
            rng = np.random.default_rng(cfg.seed)
            if cfg.sigma > 0:  # median-preserving lognormal, bounded by the device's range
                gp = np.clip(gp * np.exp(cfg.sigma * rng.standard_normal(gp.size)), self.g_min_s, self.g_max_s)
                gm = np.clip(gm * np.exp(cfg.sigma * rng.standard_normal(gm.size)), self.g_min_s, self.g_max_s)
            for g, fault in ((gp, self.fault_p), (gm, self.fault_m)):
                u = rng.random(g.size)
                on = u < cfg.stuck_on_rate
                off = ~on & (u < cfg.stuck_on_rate + cfg.stuck_off_rate)
                g[on], g[off] = self.g_max_s, self.g_min_s
                fault[on], fault[off] = FAULT_STUCK_ON, FAULT_STUCK_OFF
        self.indptr, self.indices = indptr, indices
        self.gp_s, self.gm_s = gp, gm
        gp_read, gm_read = self._wire_conductances() if cfg.wire_ohm_per_cell > 0 else (gp, gm)
        self.gdiff_s = gp_read - gm_read

        self.wraparound_gdiff_s = None
        self._finish(np.add.reduceat(gp_read + gm_read, seg_start) if seg_start.size else np.zeros(0), seg_len,
                     pair_ncols)
        return self

    def _wire_conductances(self, chunk_cells: int = 1 << 21) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(G+, G-) each stored device delivers through the wires: G / (1 + w) of
        :func:`hwsim.wire.effective_conductance` on its tile (docs/devices.md#wire-resistance).

        Every tile is a full R x C array whose sense nodes sit below its last row; its cells
        not stored are programmed G_min pairs (they load the wires), its positions beyond
        the matrix hold no device. Tiles are taken in chunks of about ``chunk_cells`` cells.
        """
        R, C = self.config.tile_rows, self.config.tile_cols
        r_ohm = float(self.config.wire_ohm_per_cell)
        cell_row = np.repeat(np.arange(self.n_in, dtype=np.int64), np.diff(self.indptr))
        cell_col = self.indices.astype(np.int64)
        tile_keys = self.tiles[:, 0] * self.n_tile_cols + self.tiles[:, 1]
        cell_tile = np.searchsorted(tile_keys, (cell_row // R) * self.n_tile_cols + cell_col // C)
        local_r, local_c = cell_row % R, cell_col % C
        order = np.argsort(cell_tile, kind="stable")
        bounds = np.searchsorted(cell_tile[order], np.arange(self.n_tiles + 1))
        gp_out, gm_out = np.empty_like(self.gp_s), np.empty_like(self.gm_s)
        ii, jj = np.arange(R)[:, None], np.arange(C)[None, :]
        step = max(1, chunk_cells // (R * C))
        for t0 in range(0, self.n_tiles, step):
            t1 = min(t0 + step, self.n_tiles)
            tr, tc = self.tiles[t0:t1, 0], self.tiles[t0:t1, 1]
            present = (((tr[:, None, None] * R + ii) < self.n_in)
                       & ((tc[:, None, None] * C + jj) < self.n_out))
            gp = np.where(present, self.g_min_s, 0.0)
            gm = gp.copy()
            sel = order[bounds[t0]:bounds[t1]]
            at = (cell_tile[sel] - t0, local_r[sel], local_c[sel])
            gp[at], gm[at] = self.gp_s[sel], self.gm_s[sel]
            gp_eff, gm_eff = cell_columns(effective_conductance(device_columns(gp, gm), r_ohm))
            gp_out[sel], gm_out[sel] = gp_eff[at], gm_eff[at]
        return gp_out, gm_out

    @classmethod
    def from_wraparound(cls, grid_shape: Sequence[int], kernel: ArrayLike, config: CrossbarConfig | None = None,
                        memristor: MemristorParams | None = None) -> "Crossbar":
        """The crossbar of ``wraparound_weight_matrix(grid_shape, kernel)`` (eqs. 16-19), built
        from the kernel's offsets: the same arrays as :meth:`from_weights` of that matrix (tested).

        Every cell holds a kernel weight, and the mapping of a weight to its pair (and to its
        quantised levels) is the same for every cell, so an ideal crossbar's G+, G- and
        G+ - G- are computed once per offset and gathered into the cells; the routing pairs
        follow from the rows' sorted columns (:func:`wraparound_structure`). Sets
        :attr:`wraparound_gdiff_s`, G+ - G- per kernel offset (0 where no cell is stored).
        A non-ideal crossbar draws variability and faults per device, on the materialised
        segments: it is mapped by :meth:`from_weights`.
        """
        cfg = config if config is not None else CrossbarConfig()
        mem = memristor if memristor is not None else MemristorParams()
        shape, k = _check_wraparound(grid_shape, kernel)
        flat = k.ravel()
        if cfg.varied or not np.any(flat):
            return cls.from_weights(wraparound_weight_matrix(shape, k), cfg, mem)
        cols, offs, per_row = wraparound_structure(shape, k)
        n = int(np.prod(shape))
        self = cls._new(cfg, mem, (n, n), float(np.max(np.abs(flat))))
        C = cfg.tile_cols

        # (row, tile) routing pairs: runs of one column band within a row (rows hold per_row cells)
        total = cols.size
        tcol = cols // C
        new_pair = np.empty(total, dtype=bool)
        new_pair[0] = True
        np.not_equal(tcol[1:], tcol[:-1], out=new_pair[1:])
        new_pair[::per_row] = True
        pair_first = np.flatnonzero(new_pair)
        pair_row = pair_first // per_row
        pair_tcol = tcol[pair_first]
        pair_nnz = np.diff(np.append(pair_first, total)).astype(np.int64)
        pair_ncols = self._route(pair_row, pair_tcol, pair_nnz)

        # one pair per offset, the mapping of from_weights on the kernel's weights
        gp_k, gm_k = _pair_conductances(flat, self.g_min_s, self.g_max_s, self.w_scale, cfg.levels)
        gdiff_k = gp_k - gm_k
        self.indptr = np.arange(n + 1, dtype=np.int64) * per_row
        self.indices = cols
        self.gp_s, self.gm_s, self.gdiff_s = gp_k[offs], gm_k[offs], gdiff_k[offs]
        self.fault_p = np.zeros(total, dtype=np.int8)
        self.fault_m = np.zeros(total, dtype=np.int8)
        # rows hold the same G+ - G- per offset until reads disturb them
        self.wraparound_gdiff_s = np.where(flat != 0, gdiff_k, 0.0).reshape(k.shape) if cfg.ideal else None
        self._finish(np.add.reduceat((gp_k + gm_k)[offs], pair_first), pair_nnz, pair_ncols)
        return self

    # --- the steps both constructors share ----------------------------------------------
    @classmethod
    def _new(cls, cfg: CrossbarConfig, mem: MemristorParams, shape: tuple[int, int], w_abs_max: float
             ) -> "Crossbar":
        """A crossbar of ``shape`` with its device range and weight scale (max |W| when
        ``cfg.w_scale`` is 0, 1 for an all-zero matrix), the tile grid not yet routed."""
        self = object.__new__(cls)
        self.config, self.memristor = cfg, mem
        self.n_in, self.n_out = shape
        self.g_min_s, self.g_max_s = 1.0 / mem.r_off_ohm, 1.0 / mem.r_on_ohm
        self.w_scale = float(cfg.w_scale) if cfg.w_scale > 0 else (w_abs_max if w_abs_max > 0 else 1.0)
        if w_abs_max > self.w_scale * (1 + 1e-12):
            raise ParameterError(f"weights: max |W| = {w_abs_max:g} exceeds w_scale = {self.w_scale:g}")
        self.n_tile_rows = -(-self.n_in // cfg.tile_rows)
        self.n_tile_cols = -(-self.n_out // cfg.tile_cols)
        return self

    def _route(self, pair_row: NDArray[np.int64], pair_tcol: NDArray[np.int64], pair_nnz: NDArray[np.int64]
               ) -> NDArray[np.int64]:
        """The tiles and the (row, tile) routing pairs from each pair's row, tile column and
        programmed cells (pairs in row order); returns each pair's columns on its tile."""
        R, C = self.config.tile_rows, self.config.tile_cols
        tile_of_pair = (pair_row // R) * self.n_tile_cols + pair_tcol
        tile_keys = np.unique(tile_of_pair)
        self.tiles = np.stack([tile_keys // self.n_tile_cols, tile_keys % self.n_tile_cols], axis=1)
        pair_tile = np.searchsorted(tile_keys, tile_of_pair)
        self.tile_ncols = (np.minimum((self.tiles[:, 1] + 1) * C, self.n_out) - self.tiles[:, 1] * C
                           ).astype(np.int64)
        self._pair_ptr = np.zeros(self.n_in + 1, dtype=np.int64)
        np.cumsum(np.bincount(pair_row, minlength=self.n_in), out=self._pair_ptr[1:])
        self._pair_tile = pair_tile.astype(np.int64)
        self._pair_nnz = pair_nnz
        return self.tile_ncols[pair_tile]

    def _finish(self, seg_g: NDArray[np.float64], seg_len: NDArray[np.int64], pair_ncols: NDArray[np.int64]) -> None:
        """Each driven segment's G+ + G- from ``seg_g`` over its ``seg_len`` stored cells (the
        cells not stored being G_min pairs); read disturb and the counters set up."""
        self._pair_g_s = seg_g + (pair_ncols - seg_len) * 2.0 * self.g_min_s
        self._pair_ncols = pair_ncols
        self._init_read_disturb(seg_len)
        self.reset_counters()

    # --- geometry ------------------------------------------------------------------------
    @property
    def n_tiles(self) -> int:
        return int(self.tiles.shape[0])

    @property
    def gain_s_per_weight(self) -> float:
        """Differential conductance per unit weight, (G_max - G_min) / w_scale (S)."""
        return (self.g_max_s - self.g_min_s) / self.w_scale

    def effective_weights(self) -> sp.csr_matrix:
        """The weights the devices hold: (G+ - G-) / gain, as a sparse matrix."""
        m = sp.csr_matrix((self.gdiff_s / self.gain_s_per_weight, self.indices, self.indptr),
                          shape=(self.n_in, self.n_out))
        return m

    def tile_conductances(self, tile: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Dense (G+, G-) of tile ``tile`` (index into :attr:`tiles`), cells without a device pair at G_min."""
        if not 0 <= tile < self.n_tiles:
            raise ParameterError(f"tile index {tile} out of range (0..{self.n_tiles - 1})")
        R, C = self.config.tile_rows, self.config.tile_cols
        tr, tc = (int(x) for x in self.tiles[tile])
        r0, r1 = tr * R, min((tr + 1) * R, self.n_in)
        c0, c1 = tc * C, min((tc + 1) * C, self.n_out)
        gp = np.full((r1 - r0, c1 - c0), self.g_min_s)
        gm = gp.copy()
        for r in range(r0, r1):
            p0, p1 = self.indptr[r], self.indptr[r + 1]
            cols = self.indices[p0:p1]
            sel = (cols >= c0) & (cols < c1)
            gp[r - r0, cols[sel] - c0] = self.gp_s[p0:p1][sel]
            gm[r - r0, cols[sel] - c0] = self.gm_s[p0:p1][sel]
        return gp, gm

    # --- reading ---------------------------------------------------------------------------
    def _rows(self, spiked_rows: ArrayLike) -> NDArray[np.int64]:
        r = np.asarray(spiked_rows)
        if r.dtype == bool:
            if r.size != self.n_in:
                raise StimulusError(f"spiked rows: boolean mask of {r.size} entries for {self.n_in} rows")
            return np.flatnonzero(r.ravel()).astype(np.int64)
        if r.size == 0:
            return np.zeros(0, dtype=np.int64)
        if not np.issubdtype(r.dtype, np.integer):
            raise StimulusError(f"spiked rows: expected row indices or a boolean mask, got dtype {r.dtype}")
        r = r.ravel().astype(np.int64)
        if r.min() < 0 or r.max() >= self.n_in:
            raise StimulusError(f"spiked rows: index out of range 0..{self.n_in - 1}")
        return r

    def read_conductance(self, spiked_rows: ArrayLike) -> NDArray[np.float64]:
        """One read step: sum of G+ - G- over the rows that spiked, per column (S).

        A row listed twice is read twice (two spikes in one step). Ticks the counters.
        """
        rows = self._rows(spiked_rows)
        out = np.zeros(self.n_out)
        self._stamp += 1
        self._steps += 1
        crossbar_read(rows, self.read_arrays(), out, self._stamp)
        return out

    # --- read disturb ----------------------------------------------------------------------
    def _init_read_disturb(self, seg_len: NDArray[np.int64]) -> None:
        """Reads per row (ticked by every read) and, when reads disturb the devices, the
        programmed M^2 of each stored device (what eq. 11 starts from)."""
        self.row_reads = np.zeros(self.n_in, dtype=np.int64)
        self._row_reads_applied = np.zeros(self.n_in, dtype=np.int64)
        self._seg_len = np.asarray(seg_len, dtype=np.int64)
        if self.config.read_flux_v_s > 0:
            self._m0sq_p = 1.0 / self.gp_s**2
            self._m0sq_m = 1.0 / self.gm_s**2

    def apply_read_disturb(self) -> int:
        """Move the devices of every row read since the last call to where its reads left
        them; returns the rows updated (0 without ``read_flux_v_s``).

        Every read puts V_read on the devices of a driven row for t_pulse with the columns at
        virtual ground (docs/design.md#read-disturb), so after n reads a device has taken the
        flux n phi_read. Eq. (11) from the programmed memristance M0: M^2 = M0^2 + 2 k n
        phi_read (k < 0: M falls), held at R_ON; M^2 is linear in the flux, so applying the
        reads in batches lands on the same M as one read at a time. Stuck devices do not
        move. G+ - G- and the segments' G+ + G- (the read energy) are updated in place,
        so the compiled read sees them at once. A crossbar without variability stores only
        its programmed cells: the others of a driven segment are G_min pairs, whose two
        devices move alike (no current); their read energy stays at G_min, a lower bound.
        """
        phi = self.config.read_flux_v_s
        if phi <= 0:
            return 0
        rows = np.flatnonzero(self.row_reads != self._row_reads_applied)
        if rows.size == 0:
            return 0
        self._row_reads_applied[rows] = self.row_reads[rows]
        cells = _ranges(self.indptr[rows], self.indptr[rows + 1])
        n_reads = np.repeat(self.row_reads[rows], self.indptr[rows + 1] - self.indptr[rows])
        dm2 = 2.0 * self.memristor.k_ohm_per_c * phi * n_reads      # eq. (11): M^2 - M0^2 = 2 k phi
        r_on2 = self.memristor.r_on_ohm ** 2
        for g, m0sq, fault in ((self.gp_s, self._m0sq_p, self.fault_p), (self.gm_s, self._m0sq_m, self.fault_m)):
            moved = 1.0 / np.sqrt(np.maximum(m0sq[cells] + dm2, r_on2))
            g[cells] = np.where(fault[cells] != 0, g[cells], moved)
        self.gdiff_s[cells] = self.gp_s[cells] - self.gm_s[cells]
        # a segment's G+ + G-: its stored cells (contiguous, in the order of its row's
        # pairs) and G_min pairs for the cells not stored
        pairs = _ranges(self._pair_ptr[rows], self._pair_ptr[rows + 1])
        starts = np.zeros(pairs.size, dtype=np.int64)
        np.cumsum(self._seg_len[pairs][:-1], out=starts[1:])
        self._pair_g_s[pairs] = (np.add.reduceat(self.gp_s[cells] + self.gm_s[cells], starts)
                                 + (self._pair_ncols[pairs] - self._seg_len[pairs]) * 2.0 * self.g_min_s)
        return int(rows.size)

    def read_arrays(self) -> ReadArrays:
        """The arrays of the compiled read (:func:`hwsim.kernels.crossbar_read`), for callers
        that fuse the read into their own compiled loop (with :meth:`advance_reads`). The
        counters among them are live and tick in place."""
        return ReadArrays(self.indptr, self.indices, self.gdiff_s, self._pair_ptr, self._pair_tile, self._pair_nnz,
                          self._pair_ncols, self._pair_g_s, self.tile_ncols, self._c_row, self._c_cell, self._c_col,
                          self._c_syn, self._c_g, self._tile_stamp, self.row_reads)

    def advance_reads(self, n_reads: int) -> int:
        """Account ``n_reads`` reads that a fused caller performs with stamps
        ``stamp + 1 .. stamp + n_reads``; returns ``stamp`` (the value before)."""
        stamp = self._stamp
        self._stamp += int(n_reads)
        self._steps += int(n_reads)
        return stamp

    def read(self, spiked_rows: ArrayLike, v_read_v: float) -> NDArray[np.float64]:
        """Column currents (A) with the columns at virtual ground: I = V_read sum (G+ - G-)."""
        return v_read_v * self.read_conductance(spiked_rows)

    def read_weighted(self, spiked_rows: ArrayLike) -> NDArray[np.float64]:
        """The same read in weight units: sum over spiked rows of the effective weights."""
        return self.read_conductance(spiked_rows) / self.gain_s_per_weight

    def count_output_spikes(self, spikes: ArrayLike) -> None:
        """Tick the output-spike counters with the spikes (bool or counts) of the n_out neurons."""
        s = np.asarray(spikes).ravel()
        if s.size != self.n_out:
            raise StimulusError(f"output spikes: {s.size} entries for {self.n_out} columns")
        band = np.arange(self.n_out) // self.config.tile_cols
        self._c_out += np.bincount(band, weights=s.astype(np.float64),
                                   minlength=self.n_tile_cols).astype(np.int64)

    # --- counters --------------------------------------------------------------------------
    def reset_counters(self) -> None:
        n = self.n_tiles
        self._c_row = np.zeros(n, dtype=np.int64)
        self._c_cell = np.zeros(n, dtype=np.int64)
        self._c_col = np.zeros(n, dtype=np.int64)
        self._c_syn = np.zeros(n, dtype=np.int64)
        self._c_g = np.zeros(n, dtype=np.float64)
        self._c_out = np.zeros(self.n_tile_cols, dtype=np.int64)
        self._tile_stamp = np.zeros(n, dtype=np.int64)
        self._stamp = 0
        self._steps = 0

    def counters(self) -> TileCounters:
        """A snapshot (copies) of the counters."""
        return TileCounters(
            tile_rows=self.config.tile_rows, tile_cols=self.config.tile_cols, tiles=self.tiles.copy(),
            steps=self._steps, n_neurons=self.n_out, row_activations=self._c_row.copy(),
            cell_reads=self._c_cell.copy(), column_integrations=self._c_col.copy(),
            synaptic_events=self._c_syn.copy(), read_conductance_s=self._c_g.copy(),
            output_spikes=self._c_out.copy())
