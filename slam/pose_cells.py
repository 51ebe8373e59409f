"""PC-MLIF pose-cell networks: 3-D toroidal continuous attractors of MLIF neurons.

Two networks (paper Section 4, docs/errata.md#eq-26): one over (x', y', z') driven by the
linear velocity, one over (x', y', theta') driven by the planar velocity and the yaw rate.
Each is a torus of MLIF cells (:class:`hwsim.MLIFPopulation`) whose recurrent weights live
in memristive crossbar tiles. The pose is what the spikes say: nothing outside the network holds a
position (docs/design.md#path-integration).

Every neuron step (dt = 1 ms), as OpenRatSLAM's update reads (excite, inhibit,
normalise, path-integrate), in :meth:`PoseCellNetwork.step`:

1. path integration by shifted delivery (eqs. 22-25, as a circuit): the router holds, per
   axis, the commanded rate r (cells per step, eq. 23's k v) and a phase p in
   [-1/2, 1/2), the remainder under one cell. Each step p += r; when p reaches 1/2 the
   step's spikes are delivered one cell ahead (p -= 1), when it falls below -1/2 one cell
   behind (p += 1). A packet moves one cell per shifted delivery (measured:
   docs/design.md#path-integration, ``cells_per_shift``), so it moves at the commanded
   speed; the fractional split of eq. (24) instead pins it.
2. excite / inhibit: the (shifted) spikes are read through the crossbar, whose signed
   weights are the 3-D Gaussian excitation minus a broader Gaussian inhibition
   (eqs. 14-19); the read current is V_read (G+ - G-).
3. global inhibition and normalisation (eqs. 20-21), as a circuit can do them: a current
   subtracted from every cell in proportion to the step's spike count, and a slow gain
   control that steers the spike count to a set point.
4. view calibration (eq. 26): a familiar view injects a current into the cells linked to
   it (Hebbian links max(v, xi V P) learnt when the view was new; where and when:
   docs/design.md#view-calibration).
5. rectification: the column circuit only sources current, so inhibition lowers a cell's
   drive to zero and never below (RatSLAM clips negative activity, docs/errata.md#eq-20-21,
   docs/design.md#rectified-columns).
6. the MLIF step of every cell; its spikes are the next step's rows.
7. decode: the population vector of the step's spikes per torus axis (circular mean),
   plus the router's phase, is the network's pose at sub-cell resolution.

References
----------
Pirozzo et al. 2025, eqs. (14)-(26); Milford & Wyeth 2008 (RatSLAM); Ball et al. 2013
(OpenRatSLAM); Yu et al. 2019 (NeuroSLAM); Burak & Fiete 2009 (velocity-driven
continuous attractors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from hwsim import (Crossbar, CrossbarConfig, MemristorParams, MLIFPopulation, NeuronMismatch, NeuronParams,
                   StepEnergy, gaussian_kernel_3d, wraparound_weight_matrix)
from hwsim.rtl import EventCounterModel, RouterModel
from hwsim.support import ParameterError, check_field, check_integer

from ._pose_cells_numba import read_box  # the compiled box read, public for benchmarks/bench_pose_step.py
from .geometry import circular_centroid

__all__ = ["PoseCellParams", "PoseCellNetwork", "FrameActivity", "recurrent_kernel", "recurrent_weights",
           "router_shift", "read_box"]

#: largest current a pose cell takes from any source (A): a thousand times the paper's
#: 1.5 uA step (docs/design.md#pose-cell-parameters)
MAX_CELL_CURRENT_A = 1e-3
#: most neuron steps one decode may average (1,000 s of neuron time at the paper's dt of 1 ms)
MAX_DECODE_STEPS = 1_000_000


@dataclass(frozen=True)
class PoseCellParams:
    """One PC-MLIF network; why each default: docs/design.md#pose-cell-parameters.

    Attributes
    ----------
    shape : cells per axis (x', y', third axis), each at least 2 kernel_radius_cells + 1.
    exc_sigma_cells, inh_sigma_cells : s.d. of the excitatory and inhibitory Gaussians (eq. 14's "var",
        docs/errata.md#eq-14).
    kernel_radius_cells : the kernels span (2r + 1)^3 cells, an integer >= 0.
    exc_current_a, inh_current_a : current per spike at the kernel's centre (A), at most MAX_CELL_CURRENT_A.
    global_inh_a_per_spike : eq. (20) as a current: every cell receives -this x spikes (A).
    bias_a : constant drive, below the rheobase V_th / M0 = 1.25 uA (A).
    target_spikes : set point of the gain control (spikes per step), eq. (21)'s role.
    gain_tau_s : time constant of the gain control (s).
    view_current_a : current into a linked cell at full link strength (eq. 26) (A).
    hebb_rate : xi of eq. (26).
    link_threshold : cells whose normalised activity is below this are not linked to a view.
    cells_per_shift : measured packet displacement per shifted delivery (the path
        integration gain, docs/design.md#path-integration).
    decode_steps : steps whose decoded poses are averaged into the frame's pose.
    split_radius_cells : diagnostic: a frame whose spikes lie farther than this from their
        centroid (more than a quarter of them) counts as a split packet (metrics only).
    method : MLIF integrator: "incremental", "series", "exact" or "euler" (:class:`hwsim.MLIFPopulation`).
        "incremental", not the population's "series": the loop follows a spike-time difference
        of 1e-9 s into other closures, and reports/slam was flown with it (docs/design.md#integrators).
    kernel : implementation switch: "fused" runs a frame's steps in one compiled call
        (:mod:`slam._pose_cells_numba`), "reference" steps in Python (:meth:`PoseCellNetwork.step`);
        the same spikes (tested).
    router : "float" holds the router's rate and phase in float64; "rtl" in the words of the
        RTL ``event_router`` (:class:`hwsim.rtl.RouterModel`, RATE_W = 26 bits, FRAC = 24
        fractional: rates rounded to 2^-24 cells per step and saturated below 1/2), as the
        chip would (docs/design.md#rtl-router-in-the-loop).
    router_frac_bits : the RTL router's FRAC (its words are FRAC + 2 bits wide); at most 48,
        so that the fused kernel's float arithmetic on the words stays exact.
    """

    shape: tuple[int, int, int] = (24, 24, 24)
    exc_sigma_cells: float = 1.5
    inh_sigma_cells: float = 3.0
    kernel_radius_cells: int = 3
    exc_current_a: float = 4.5e-6
    inh_current_a: float = 0.5e-6
    global_inh_a_per_spike: float = 0.4e-6
    bias_a: float = 0.5e-6
    target_spikes: float = 80.0
    gain_tau_s: float = 5.0
    view_current_a: float = 20e-6
    hebb_rate: float = 1.0
    link_threshold: float = 0.05
    cells_per_shift: float = 1.0
    decode_steps: int = 20
    split_radius_cells: float = 4.0
    method: str = "incremental"
    kernel: str = "fused"
    router: str = "float"
    router_frac_bits: int = 24

    def __post_init__(self) -> None:
        try:
            shape = tuple(int(n) for n in self.shape)
        except (TypeError, ValueError, OverflowError):   # OverflowError: int(inf)
            raise ParameterError(f"PoseCellParams.shape: expected 3 integers, got {self.shape!r}") from None
        check_field(self, "kernel_radius_cells", _int_min, minimum=0)
        if (len(shape) != 3 or any(n != m for n, m in zip(shape, self.shape))
                or any(n < 2 * self.kernel_radius_cells + 1 for n in shape)):
            raise ParameterError(f"PoseCellParams.shape: need 3 integer axes of at least "
                                 f"{2 * self.kernel_radius_cells + 1} cells, got {self.shape!r}")
        object.__setattr__(self, "shape", shape)
        for name in ("exc_sigma_cells", "inh_sigma_cells", "target_spikes", "gain_tau_s",
                     "cells_per_shift", "split_radius_cells"):
            check_field(self, name, positive=True)
        check_field(self, "hebb_rate", nonneg=True)
        # a pose cell's currents are microamperes (the paper's 1.5 uA step); beyond
        # MAX_CELL_CURRENT_A a cell charges its membrane past threshold many times within
        # one dt, a circuit no tile is (and the reset loop of the kernels never ends)
        check_field(self, "exc_current_a", positive=True, maximum=MAX_CELL_CURRENT_A)
        for name in ("inh_current_a", "global_inh_a_per_spike", "bias_a", "view_current_a"):
            check_field(self, name, nonneg=True, maximum=MAX_CELL_CURRENT_A)
        check_field(self, "link_threshold", nonneg=True)
        if not self.link_threshold < 1:
            raise ParameterError(f"PoseCellParams.link_threshold: must be < 1, got {self.link_threshold!r}")
        check_field(self, "decode_steps", _int_min, minimum=1, maximum=MAX_DECODE_STEPS)
        if self.method not in ("incremental", "series", "exact", "euler"):
            raise ParameterError(f"PoseCellParams.method: 'incremental', 'series', 'exact' or 'euler', got {self.method!r}")
        if self.kernel not in ("fused", "reference"):
            raise ParameterError(f"PoseCellParams.kernel: 'fused' or 'reference', got {self.kernel!r}")
        if self.router not in ("float", "rtl"):
            raise ParameterError(f"PoseCellParams.router: 'float' or 'rtl', got {self.router!r}")
        check_field(self, "router_frac_bits", _int_min, minimum=2, maximum=48)


def _int_min(value, what: str, minimum: int, maximum: int | None = None) -> int:
    return check_integer(value, what, minimum=minimum, maximum=maximum)


def recurrent_kernel(p: PoseCellParams) -> NDArray[np.float64]:
    """Signed weight per offset, (2r + 1)^3 (in amperes per spike), of eqs. (14)-(19)."""
    r = p.kernel_radius_cells
    exc = gaussian_kernel_3d(p.exc_sigma_cells, r)
    inh = gaussian_kernel_3d(p.inh_sigma_cells, r)
    return p.exc_current_a * exc / exc.max() - p.inh_current_a * inh / inh.max()  # eq. (19)


def recurrent_weights(p: PoseCellParams):
    """Signed wrap-around weight matrix (in amperes per spike) of eqs. (14)-(19)."""
    return wraparound_weight_matrix(p.shape, recurrent_kernel(p))


def _foot_tiles(tiles: NDArray[np.int64], n_bands: int) -> NDArray[np.int64]:
    """Per column band, the index (into ``tiles``) of its lowest instantiated tile, where the
    band's neurons sit (hwsim.crossbar.TileCounters). Every band of a pose-cell crossbar
    has one: each cell excites itself."""
    foot = np.full(n_bands, -1, dtype=np.int64)
    for i, (tile_row, band) in enumerate(tiles):
        if foot[band] < 0 or tile_row > tiles[foot[band], 0]:
            foot[band] = i
    if np.any(foot < 0):
        raise ParameterError("pose-cell crossbar: a column band has no tile")
    return foot


def router_shift(phase: NDArray[np.float64], rate: NDArray[np.float64]) -> NDArray[np.int64]:
    """One router step in place (eqs. 22-25 as shifted delivery): phase += rate; a phase
    that reaches 1/2 shifts the delivery one cell ahead, one below -1/2 one cell behind."""
    phase += rate
    shift = np.where(phase >= 0.5, 1, np.where(phase < -0.5, -1, 0)).astype(np.int64)
    phase -= shift
    return shift


class FrameActivity(NamedTuple):
    """What a network did over one frame (for metrics and the experience map)."""

    pose_cells: NDArray[np.float64]   # (3,) decoded pose, cells in [0, n); NaN if silent
    spikes: int                       # spikes of the frame
    silent_steps: int                 # steps without a spike
    split: bool                       # the frame's spikes did not form one packet


def wraps_mean(phase0: NDArray[np.float64], rates: NDArray[np.float64]) -> NDArray[np.float64]:
    """The mean over a frame of the cells the router will have shifted the delivery by,
    per axis, from the phase ``phase0`` (3,) at the frame's start under the rates (n, 3)
    (cells per step) of its steps: W_i = floor(phase0 + sum_{m<=i} rate_m + 1/2), as
    :func:`router_shift` counts them (its phase stays in [-1/2, 1/2))."""
    rates = np.asarray(rates, dtype=np.float64).reshape(-1, 3)
    if rates.shape[0] == 0:
        return np.zeros(3)
    u = np.asarray(phase0, dtype=np.float64)[None, :] + np.cumsum(rates, axis=0)
    return np.floor(u + 0.5).mean(axis=0)


@dataclass
class _Links:
    """Hebbian view-cell links (eq. 26): per template, linked cells and strengths, and
    the decoded pose minus the pattern's own centroid when it was learnt (``offset``,
    cells per axis in [-n/2, n/2): the router's remainder the spikes did not carry)."""

    cells: dict[int, NDArray[np.int64]] = field(default_factory=dict)
    strength: dict[int, NDArray[np.float64]] = field(default_factory=dict)
    offset: dict[int, NDArray[np.float64]] = field(default_factory=dict)


class PoseCellNetwork:
    """A PC-MLIF network on crossbar tiles, stepped at the neuron's dt.

    Parameters
    ----------
    params : :class:`PoseCellParams`.
    neuron, memristor : device parameters (hwsim), the paper's by default.
    crossbar : tile configuration (:class:`hwsim.CrossbarConfig`).
    population : a factory ``(shape, neuron, memristor, method) -> population`` with the
        interface of :class:`hwsim.MLIFPopulation` (e.g. FMU tiles); the reference steps
        are then used.
    mismatch : :class:`hwsim.NeuronMismatch` of the network's cells (None: every cell the
        nominal one; not with ``population``, docs/devices.md#neuron-mismatch).
    """

    def __init__(self, params: PoseCellParams | None = None, neuron: NeuronParams | None = None,
                 memristor: MemristorParams | None = None, crossbar: CrossbarConfig | None = None,
                 population=None, mismatch: NeuronMismatch | None = None) -> None:
        self.params = p = params if params is not None else PoseCellParams()
        self.neuron = neuron if neuron is not None else NeuronParams()
        self.memristor = memristor if memristor is not None else MemristorParams()
        self.mismatch = mismatch
        if population is not None:
            if mismatch is not None and not mismatch.ideal:
                raise ParameterError("PoseCellNetwork: neuron mismatch needs memslam's own population "
                                     "(the population factory steps nominal cells)")
            self.pop = population(p.shape, self.neuron, self.memristor, method=p.method)
        else:
            self.pop = MLIFPopulation(p.shape, self.neuron, self.memristor, method=p.method, mismatch=mismatch)
        self._external_population = population is not None
        # the matrix of recurrent_weights(p), mapped from the kernel's offsets (hwsim.crossbar:
        # the same arrays as Crossbar.from_weights(recurrent_weights(p)), tested)
        self.crossbar = Crossbar.from_wraparound(p.shape, recurrent_kernel(p), crossbar, memristor)
        self._amps_per_siemens = 1.0 / self.crossbar.gain_s_per_weight  # A per S of G+ - G-
        # the crossbar's G+ - G- per kernel offset, when every row holds the same (an ideal or
        # quantised crossbar): the fused kernel then reads a dense box around the spikes
        self._dense_kernel = self.translation_invariant_kernel()
        self._box = np.zeros(int(np.prod(p.shape)))
        self.n_cells = int(np.prod(p.shape))
        self._n_f = np.array(p.shape, dtype=np.float64)
        self._n_i = np.array(p.shape, dtype=np.int64)
        # per-axis cos/sin tables of the cell angles, for the population vector (rows
        # padded to the longest axis, for the fused kernel)
        self._cos_tab = np.zeros((3, max(p.shape)))
        self._sin_tab = np.zeros((3, max(p.shape)))
        for ax, k in enumerate(p.shape):
            ang = 2 * np.pi * np.arange(k) / k
            self._cos_tab[ax, :k], self._sin_tab[ax, :k] = np.cos(ang), np.sin(ang)
        self.spikes = np.zeros(p.shape, dtype=bool)
        self.frame_counts = np.zeros(p.shape, dtype=np.int32)
        self.phase = np.zeros(3)               # the router: the remainder under one cell
        # the RTL router's model when p.router == "rtl": its phase words are self.phase x 2^FRAC
        self.router = (RouterModel(p.shape, rate_w=p.router_frac_bits + 2, frac=p.router_frac_bits)
                       if p.router == "rtl" else None)
        self.router_saturated_steps = 0        # steps whose rate the RTL router saturated
        # and the RTL event_counter's registers, ticked per frame (end_frame)
        self.rtl_counters = None
        if p.router == "rtl":
            self.rtl_counters = EventCounterModel(n_tiles=self.crossbar.n_tiles)
            self._rtl_seen = (np.zeros(self.crossbar.n_tiles, dtype=np.int64),
                              np.zeros(self.crossbar.n_tile_cols, dtype=np.int64))
            self._foot_tile = _foot_tiles(self.crossbar.tiles, self.crossbar.n_tile_cols)
        self.decoded = np.full(3, np.nan)      # the last step's decoded pose (cells)
        self._recent = np.full((p.decode_steps, 3), np.nan)   # decoded poses of the last steps
        self._recent_n = 0
        self.shift_events = 0
        self.gain = 1.0
        self.links = _Links()
        self.steps = 0
        self.spike_total = 0
        self.silent_steps = 0
        self._frame_silent = 0

    @property
    def dense_kernel(self) -> NDArray[np.float64]:
        """The crossbar's G+ - G- per kernel offset, (2r+1)^3 in S, that the fused kernel reads
        as a dense box around the spikes; empty when the rows do not all hold the same
        (:meth:`translation_invariant_kernel`). A copy."""
        return self._dense_kernel.copy()

    def translation_invariant_kernel(self, reference: bool = False) -> NDArray[np.float64]:
        """G+ - G- per offset (2r+1)^3 if every row of the crossbar holds it, else empty.

        A crossbar mapped from the kernel's offsets (:meth:`hwsim.Crossbar.from_wraparound`,
        ideal) holds it by construction: the conditions that remain are that no stored
        cell's pair cancels (a weight quantised to G_min - G_min leaves the row with fewer
        cells than the box reads). Any other crossbar, and every one with ``reference``, is
        scanned: every stored cell's offset from its row, checked; the same kernel (tested)."""
        xb, p = self.crossbar, self.params
        k = getattr(xb, "wraparound_gdiff_s", None)
        side = 2 * p.kernel_radius_cells + 1
        if reference or k is None or k.shape != (side,) * 3 or (xb.n_in, xb.n_out) != (int(np.prod(p.shape)),) * 2:
            return self._scanned_kernel()
        if not xb.config.ideal or np.count_nonzero(k) * xb.n_in != xb.gdiff_s.size:
            return np.zeros((0, 0, 0))
        return k.copy()

    def _scanned_kernel(self) -> NDArray[np.float64]:
        """The plain scan of :meth:`translation_invariant_kernel`."""
        xb, p = self.crossbar, self.params
        if not xb.config.ideal:
            return np.zeros((0, 0, 0))
        r = p.kernel_radius_cells
        n = np.array(p.shape)
        rows = np.repeat(np.arange(xb.n_in), np.diff(xb.indptr))
        src = np.array(np.unravel_index(rows, p.shape))
        dst = np.array(np.unravel_index(xb.indices, p.shape))
        off = (dst - src + (n // 2)[:, None]) % n[:, None] - (n // 2)[:, None] + r
        if np.any(off < 0) or np.any(off > 2 * r):
            return np.zeros((0, 0, 0))
        k = np.zeros((2 * r + 1,) * 3)
        k[tuple(off[:, : int(xb.indptr[1])])] = xb.gdiff_s[: int(xb.indptr[1])]
        if not np.array_equal(k[tuple(off)], xb.gdiff_s) or np.count_nonzero(k) * xb.n_in != xb.gdiff_s.size:
            return np.zeros((0, 0, 0))
        return k

    # --- set-up -----------------------------------------------------------------------
    def inject_packet(self, center_cells, radius_cells: float = 1.5) -> None:
        """Start a packet: cells within ``radius_cells`` of ``center_cells`` spike."""
        n = np.array(self.params.shape)
        grids = np.indices(self.params.shape).reshape(3, -1).T
        d = np.abs(grids - np.asarray(center_cells, dtype=np.float64))
        d = np.minimum(d, n - d)
        near = (np.sqrt((d**2).sum(axis=1)) <= radius_cells).reshape(self.params.shape)
        self.spikes = near.copy()
        self.decoded = np.asarray(center_cells, dtype=np.float64) % n

    # --- links (eq. 26) ---------------------------------------------------------------
    def learn_view(self, view_id: int, activity: float = 1.0) -> None:
        """eq. (26): v = max(v, xi V P) with P the frame's normalised spike counts."""
        counts = self.frame_counts.ravel().astype(np.float64)
        if counts.sum() == 0:
            return
        strength = self.params.hebb_rate * activity * counts / counts.max()
        cells = np.flatnonzero(strength > self.params.link_threshold)
        new = strength[cells]
        if view_id in self.links.cells:
            old = np.zeros(self.n_cells)
            old[self.links.cells[view_id]] = self.links.strength[view_id]
            old[cells] = np.maximum(old[cells], new)
            cells = np.flatnonzero(old > 0)
            new = old[cells]
        self.links.cells[view_id], self.links.strength[view_id] = cells, new
        # where the pattern sits against the pose it stands for (the spikes lack the
        # router's remainder): the pose decoded now minus the pattern's centroid
        pattern = np.zeros(self.n_cells)
        pattern[cells] = new
        pattern = pattern.reshape(self.params.shape)
        centre = np.array([circular_centroid(pattern, k, ax) for ax, k in enumerate(self.params.shape)])
        d = (self.pose_cells() - centre) % self._n_f
        self.links.offset[view_id] = np.where(d >= self._n_f / 2, d - self._n_f, d)

    def registered_shift(self, view_id: int, rates_cells: NDArray[np.float64],
                         pose_shift_cells=(0.0, 0.0, 0.0)) -> NDArray[np.float64]:
        """The (fractional) shift per axis that puts a view's linked pattern where this
        frame's spikes stand for the linked pose (plus ``pose_shift_cells``, e.g. the heading
        network's turn since): the pattern's offset from its pose when learnt, minus the
        router's remainder now, plus the delivery shifts the frame's steps will make at
        ``rates_cells`` (n, 3) (:func:`wraps_mean`; docs/design.md#registered-injection).
        The spikes of a step sit at the decoded pose minus the remainder."""
        off = self.links.offset.get(view_id)
        if off is None:
            return np.asarray(pose_shift_cells, dtype=np.float64)
        rates = np.asarray(rates_cells, dtype=np.float64).reshape(-1, 3) / self.params.cells_per_shift
        return off - self.phase + wraps_mean(self.phase, rates) + np.asarray(pose_shift_cells, dtype=np.float64)

    def injection(self, view_id: int | None, activity: float, shift_cells=(0, 0, 0)
                  ) -> tuple[NDArray[np.int64], NDArray[np.float64]] | None:
        """The cells a familiar view injects into and their currents (A), eq. (26); the
        linked pattern moved by ``shift_cells`` per axis (the heading network takes the
        drone's turn on its third axis). A fraction f of a cell moves that part f of each
        current one cell further (:meth:`registered_shift`). None when the view has no links."""
        if view_id is None or activity <= 0 or view_id not in self.links.cells:
            return None
        cells = self.links.cells[view_id]
        current = self.params.view_current_a * activity * self.links.strength[view_id]
        shift_f = np.asarray(shift_cells, dtype=np.float64)
        base = np.floor(shift_f)
        frac = shift_f - base
        if not frac.any():
            return self._shifted(cells, base.astype(np.int64)), current.astype(np.float64)
        # a fractional shift: the pattern split between its two neighbouring whole shifts
        # per axis, in proportion (linear interpolation; the total current is kept)
        parts_c, parts_i = [], []
        for corner in np.ndindex(*(2 if f else 1 for f in frac)):
            corner = np.array(corner, dtype=np.int64)
            w = float(np.prod(np.where(corner == 1, frac, 1.0 - frac)))
            parts_c.append(self._shifted(cells, base.astype(np.int64) + corner))
            parts_i.append(current * w)
        all_c = np.concatenate(parts_c)
        uniq, inv = np.unique(all_c, return_inverse=True)
        return uniq.astype(np.int64), np.bincount(inv, weights=np.concatenate(parts_i)).astype(np.float64)

    def _shifted(self, cells: NDArray[np.int64], shift: NDArray[np.int64]) -> NDArray[np.int64]:
        """Cells moved by a whole shift per axis on the torus."""
        if not shift.any():
            return cells.astype(np.int64)
        coords = np.array(np.unravel_index(cells, self.params.shape))
        coords = (coords + shift[:, None]) % self._n_i[:, None]
        return np.ravel_multi_index(tuple(coords), self.params.shape).astype(np.int64)

    # --- one neuron step (the reference) -----------------------------------------------
    def _centroid(self, rows: NDArray[np.int64]) -> NDArray[np.float64]:
        """Population vector of one step's spikes per axis (cells); NaN without spikes."""
        if rows.size == 0:
            return np.full(3, np.nan)
        coords = np.unravel_index(rows, self.params.shape)
        out = np.empty(3)
        for ax in range(3):  # sums in index order, as the compiled kernel adds them
            c = float(np.cumsum(self._cos_tab[ax, coords[ax]])[-1])
            s = float(np.cumsum(self._sin_tab[ax, coords[ax]])[-1])
            out[ax] = (math.atan2(s, c) % (2 * math.pi)) * self._n_f[ax] / (2 * math.pi)
        return out

    def step(self, rate_cells, injection=None) -> NDArray[np.bool_]:
        """Advance one dt with a commanded rate (cells per step, 3 axes) and an optional
        injection (cells, currents) from :meth:`injection`."""
        p = self.params
        rows = np.flatnonzero(self.spikes)
        # 1. path integration: the router shifts this step's delivery (eqs. 22-25)
        rate = np.asarray(rate_cells, dtype=np.float64) / p.cells_per_shift
        if self.router is not None:  # the RTL router's words (hwsim.rtl.RouterModel)
            self.router.phase_word = np.rint(np.ldexp(self.phase, self.router.frac)).astype(np.int64)
            self.router_saturated_steps += int(self.router.set_rates(rate))
            shift = self.router.step()
            self.phase[:] = self.router.phase_cells
            if rows.size:
                rows = self.router.route_rows(rows, shift)
        else:
            shift = router_shift(self.phase, rate)
            if rows.size:
                rows = self._shifted(rows, shift)
        self.shift_events += int(np.abs(shift).sum())
        # 2. eqs. (16), (18), (19): the crossbar read of the (shifted) spikes
        current = self.crossbar.read_conductance(rows) * self._amps_per_siemens
        n_spk = rows.size
        # 3. eqs. (20)-(21) as a circuit: gain towards the set point, global inhibition per spike
        dt = self.neuron.dt_s
        self.gain += dt / p.gain_tau_s * (p.target_spikes - n_spk) / p.target_spikes
        self.gain = min(max(self.gain, 0.5), 2.0)
        current *= self.gain
        current += p.bias_a - p.global_inh_a_per_spike * n_spk
        # 4. eq. (26): view calibration
        if injection is not None:
            cells, cur = injection
            np.add.at(current, cells, cur)
        # 5. the column circuit only sources current
        np.maximum(current, 0.0, out=current)
        # 6. the MLIF step
        spikes = self.pop.step(current.reshape(p.shape))
        self.spikes = spikes
        self.frame_counts += spikes
        self.steps += 1
        n_new = int(np.count_nonzero(spikes))
        self.spike_total += int(self.pop.spike_count.sum())   # resets: a cell may fire twice in a step
        # 7. decode: the spikes' population vector plus the router's remainder
        if n_new:
            self.decoded = (self._centroid(np.flatnonzero(spikes)) + self.phase) % self._n_f
            self._remember(self.decoded)
        else:  # a silent step decodes nothing (the heading is held from the last spikes)
            self.silent_steps += 1
            self._frame_silent += 1
            self._remember(np.full(3, np.nan))
        return spikes

    def _remember(self, pose: NDArray[np.float64]) -> None:
        self._recent[self._recent_n % self.params.decode_steps] = pose
        self._recent_n += 1

    # --- many steps -------------------------------------------------------------------
    def heading_rad(self, offset_rad: float = 0.0) -> float:
        """The heading this network's third axis decodes: offset + 2 pi theta' / n_theta."""
        return offset_rad + 2.0 * math.pi * float(self.decoded[2]) / self.params.shape[2]

    def run_steps(self, n_steps: int, body_velocity_m_s, cells_per_m: float, axis2_rate: float,
                  heading_rad: NDArray[np.float64] | None = None, heading_offset_rad: float = 0.0,
                  injection=None) -> NDArray[np.float64]:
        """``n_steps`` neuron steps with a planar velocity from a body velocity.

        Each step the planar rate is R(heading) (v_forward, v_left) x ``cells_per_m``
        (cells per step per m/s, eq. 23's k) and the third axis runs at ``axis2_rate``
        (cells per step). The heading of step i is ``heading_rad[i]`` or, when
        ``heading_rad`` is None, the heading this network decoded at the step before
        (:meth:`heading_rad`: the heading network). Returns the headings used.
        """
        n_steps = int(n_steps)
        v_fwd, v_left = (float(x) for x in body_velocity_m_s)
        own = heading_rad is None
        headings = np.empty(n_steps) if own else np.ascontiguousarray(heading_rad, dtype=np.float64)
        if headings.shape != (n_steps,):
            raise ParameterError(f"run_steps: {headings.size} headings for {n_steps} steps")
        if self.params.kernel == "fused" and not self._external_population and self.pop.backend == "numba":
            self._run_fused(n_steps, v_fwd, v_left, float(cells_per_m), float(axis2_rate), headings, own,
                            float(heading_offset_rad), injection)
            return headings
        for i in range(n_steps):
            if own:
                headings[i] = self.heading_rad(heading_offset_rad)
            c, s = math.cos(headings[i]), math.sin(headings[i])
            vx, vy = c * v_fwd - s * v_left, s * v_fwd + c * v_left  # eq. (23): k v cos, k v sin
            self.step((vx * cells_per_m, vy * cells_per_m, axis2_rate), injection)
        return headings

    def _run_fused(self, n_steps, v_fwd, v_left, cells_per_m, axis2_rate, headings, own, heading_offset_rad,
                   injection) -> None:
        from ._pose_cells_numba import FrameControl, NetworkArrays, run_frame

        p, pop, xb = self.params, self.pop, self.crossbar
        if injection is not None:
            inj_cells, inj_current = injection
        else:
            inj_cells, inj_current = np.zeros(0, dtype=np.int64), np.zeros(0)
        spikes = np.ascontiguousarray(self.spikes, dtype=np.bool_).ravel().copy()
        e = pop.energy_total
        energy = np.array([e.source_j, e.memristor_j, e.reset_j, 0.0, 0.0, 0.0])
        decoded = np.empty((n_steps, 3))
        sat = np.zeros(1, dtype=np.int64)
        net = NetworkArrays(self._n_i, spikes, self.phase, self.decoded, self._cos_tab, self._sin_tab,
                            self.frame_counts.reshape(-1), decoded, inj_cells, inj_current, headings, energy,
                            self._dense_kernel, self._box, sat)
        ctl = FrameControl(v_fwd, v_left, cells_per_m, axis2_rate, float(p.cells_per_shift), own, heading_offset_rad, float(self.gain), float(p.gain_tau_s), float(p.target_spikes),
                           float(p.bias_a), float(p.global_inh_a_per_spike), float(self._amps_per_siemens),
                           xb.advance_reads(n_steps), int(pop.steps), {"incremental": 0, "exact": 1, "euler": 2, "series": 3}[p.method],
                           self.router.frac if self.router is not None else 0)
        gain, shifts, n_spikes, silent, m_min = run_frame(n_steps, net, ctl, xb.read_arrays(), pop.state(),
                                                          pop.constants)
        if p.method == "euler":
            pop.check_euler_stable(m_min)
        self.gain = float(gain)
        self.router_saturated_steps += int(sat[0])
        self.shift_events += int(shifts)
        self.spike_total += int(n_spikes)
        self.silent_steps += int(silent)
        self._frame_silent += int(silent)
        self.steps += n_steps
        self.spikes = spikes.reshape(p.shape)
        for row in decoded[max(0, n_steps - p.decode_steps):]:
            self._remember(row)
        pop.record_steps(n_steps, StepEnergy(*energy[3:]), StepEnergy(*energy[:3]), int(n_spikes))

    # --- frame-level ------------------------------------------------------------------
    def start_frame(self) -> None:
        self.frame_counts[:] = 0
        self._frame_silent = 0

    def end_frame(self) -> FrameActivity:
        """Close the frame: tick the crossbar's output-spike counters, let the frame's reads
        disturb the synapses (``CrossbarConfig.read_flux_v_s``, from the next frame on), and say what the
        network did (its decoded pose, spikes, silent steps, whether the packet split)."""
        self.crossbar.count_output_spikes(self.frame_counts)
        self.crossbar.apply_read_disturb()   # the frame's reads move the synapses (read_flux_v_s > 0)
        if self.rtl_counters is not None:
            self._tick_rtl_counters()
        counts = self.frame_counts
        n = int(counts.sum())
        return FrameActivity(self.pose_cells(), n, self._frame_silent, n > 0 and self._split(counts))

    def _tick_rtl_counters(self) -> None:
        """The frame's counts into the RTL event_counter (hwsim.rtl.EventCounterModel.add):
        per tile its row activations, and the spikes of a column band at the band's foot
        tile, where its neurons sit. No event is dropped: a tile's aer_encoder needs N
        cycles per step for its N neurons, and a 1 ms step is 1e5 cycles at 100 MHz
        (rtl_models/README.md), so ``dropped`` stays 0."""
        c = self.crossbar.counters()
        rows, bands = c.row_activations - self._rtl_seen[0], c.output_spikes - self._rtl_seen[1]
        spikes = np.bincount(self._foot_tile, weights=bands, minlength=self.crossbar.n_tiles).astype(np.int64)
        self.rtl_counters.add(row_activations=rows, spikes=spikes)
        self._rtl_seen = (c.row_activations, c.output_spikes)

    def _split(self, counts: NDArray) -> bool:
        """More than a quarter of the frame's spikes farther than split_radius_cells (on the
        torus) from the frame's centroid: not one packet."""
        centre = np.array([circular_centroid(counts, k, ax) for ax, k in enumerate(self.params.shape)])
        idx = np.argwhere(counts > 0)
        d = np.abs(idx - centre[None, :])
        d = np.minimum(d, self._n_f[None, :] - d)
        far = np.sqrt((d * d).sum(axis=1)) > self.params.split_radius_cells
        return bool(counts[tuple(idx.T)][far].sum() > 0.25 * counts.sum())

    def shift_decoded(self, offset_cells) -> None:
        """Move the decoded poses of the last ``decode_steps`` steps by ``offset_cells`` (3,),
        wrapped on the torus: what a slip of the packet does to the decode (an ablation tool)."""
        off = np.asarray(offset_cells, dtype=np.float64)
        self._recent[:] = (self._recent + off[None, :]) % self._n_f[None, :]

    def pose_cells(self) -> NDArray[np.float64]:
        """The network's pose (cells, in [0, n)): the circular mean of the decoded poses of
        the last ``decode_steps`` steps (each the step's population vector plus the
        router's remainder). NaN when the network has not spiked in those steps."""
        k = min(self._recent_n, self.params.decode_steps)
        rows = self._recent[:k]
        rows = rows[np.all(np.isfinite(rows), axis=1)]
        if rows.size == 0:
            return np.full(3, np.nan)
        ang = rows * (2.0 * np.pi / self._n_f[None, :])
        mean = np.arctan2(np.sin(ang).sum(axis=0), np.cos(ang).sum(axis=0)) % (2.0 * np.pi)
        return mean * self._n_f / (2.0 * np.pi)
