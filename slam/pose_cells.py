"""PC-MLIF pose-cell networks: 3-D toroidal continuous attractors of MLIF neurons.

Two networks (paper Section 4): one over (x', y', z') driven by the linear velocity, one
over (x', y', theta') driven by the yaw rate. Each is a torus of MLIF cells from
:mod:`hwsim` whose recurrent weights live in memristive crossbar tiles.

Every neuron step (dt = 1 ms):

1. excite / inhibit: the spikes of the last step are read through the crossbar, whose
   signed weights are the 3-D Gaussian excitation minus a broader Gaussian inhibition
   (eqs. 14-19); the read current is V_read (G+ - G-).
2. global inhibition and normalisation (eqs. 20-21), as a circuit can do them: a current
   subtracted from every cell in proportion to the last step's spike count, plus a slow
   gain control that steers the total activity to a set point (the packet stays one
   packet of a fixed size instead of being divided by its sum).
3. path integration as shifted delivery (eqs. 22-25, changed): the router keeps the
   position where the packet should be, advanced every step by the commanded displacement
   (eq. 23, in cells), and shifts the delivery of every spike by one cell towards it while
   the packet (the population vector of the step's spikes) lags by more than half a cell.
   Two simpler forms fail with MLIF packets (measured in this module's development): the
   fractional split of eq. (24) pins the packet (DESIGN.md: 0 cells/s), and shifting one
   step's delivery each time an accumulator passes a whole cell moves a stiff packet only
   0.4-0.7 cells per shift, and not linearly in speed. The feedback form tracks the command
   to within half a cell at 0.5-30 cells/s. The router's position is the network's pose
   at sub-cell resolution; a familiar view (item 4) overrides it.
4. view-cell injection (eq. 26): a Hebbian link from each view template to the spike
   pattern seen when it was learnt, max(v, xi V P); seeing the template again injects a
   current into the linked cells.
5. MLIF step of all cells (hwsim.MLIFPopulation) with the summed column currents plus a
   bias just below rheobase; its spikes are the next step's rows.

The pose is decoded per network as the population vector of the frame's spike counts on
the torus (circular mean per axis), plus the router's remainder.

References
----------
Pirozzo et al. 2025, eqs. (14)-(26); Milford & Wyeth 2008 (RatSLAM); Yu et al. 2019
(NeuroSLAM, 36^3 grid cells); DESIGN.md (the router accumulator).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hwsim import MemristorParams, MLIFPopulation, NeuronParams
from hwsim.crossbar import Crossbar, CrossbarConfig, gaussian_kernel_3d, wraparound_weight_matrix
from hwsim.errors import ParameterError
from hwsim.neuron import StepEnergy

__all__ = ["PoseCellParams", "PoseCellNetwork", "circular_centroid"]


@dataclass(frozen=True)
class PoseCellParams:
    """One PC-MLIF network.

    Attributes
    ----------
    shape : cells per axis (x', y', third axis). 24^3 = 13,824 cells per network: the
        OpenRatSLAM 21x21x36 and NeuroSLAM 36^3 grids are 15,876 and 46,656 cells; 24^3
        keeps two networks at 1 ms above real time on two cores with a 7x7x7 kernel.
    exc_sigma_cells, inh_sigma_cells : s.d. of the excitatory and inhibitory Gaussians
        (eq. 14's "var"); kernel_radius_cells gives a (2r+1)^3 kernel.
    exc_current_a, inh_current_a : current per spike at the kernel's centre (A).
    global_inh_a_per_spike : eq. (20) as a current: every cell receives -this x spikes.
    bias_a : constant drive, below the rheobase V_th / M0 = 1.25 uA.
    target_spikes : set point of the gain control (spikes per step), eq. (21)'s role.
    gain_tau_s : time constant of the gain control.
    view_current_a : current injected into a linked cell at full link strength (eq. 26).
    hebb_rate : xi of eq. (26).
    router_reset_cells : when the packet is this far from where the router expects it (a
        view has moved it), the router takes the packet's position as the new expectation.
    method : MLIF integrator, "euler" (eq. 2, the paper's) or "exact".
    kernel : "fused" runs a frame's neuron steps in one compiled call
        (:mod:`slam._pose_cells_numba`, Euler only); "reference" steps in Python with
        :meth:`PoseCellNetwork.step`. Both give the same spikes (tested); with
        method "exact" the reference path is used.
    """

    shape: tuple[int, int, int] = (24, 24, 24)
    exc_sigma_cells: float = 1.5
    inh_sigma_cells: float = 3.0
    kernel_radius_cells: int = 3
    exc_current_a: float = 3.8e-6
    inh_current_a: float = 0.3e-6
    global_inh_a_per_spike: float = 0.75e-6
    bias_a: float = 1.0e-6
    target_spikes: float = 50.0
    gain_tau_s: float = 5.0
    view_current_a: float = 60e-6
    hebb_rate: float = 1.0
    router_reset_cells: float = 3.0
    method: str = "euler"
    kernel: str = "fused"

    def __post_init__(self) -> None:
        shape = tuple(int(n) for n in self.shape)
        if len(shape) != 3 or any(n < 2 * self.kernel_radius_cells + 1 for n in shape):
            raise ParameterError(f"PoseCellParams.shape: need 3 axes of at least {2 * self.kernel_radius_cells + 1} "
                                 f"cells, got {self.shape}")
        object.__setattr__(self, "shape", shape)
        for name in ("exc_sigma_cells", "inh_sigma_cells", "exc_current_a", "target_spikes", "gain_tau_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(f"PoseCellParams.{name}: must be > 0, got {v!r}")
        for name in ("inh_current_a", "global_inh_a_per_spike", "bias_a", "view_current_a", "hebb_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"PoseCellParams.{name}: must be >= 0, got {v!r}")
        if self.method not in ("euler", "exact"):
            raise ParameterError(f"PoseCellParams.method: 'euler' or 'exact', got {self.method!r}")
        if self.kernel not in ("fused", "reference"):
            raise ParameterError(f"PoseCellParams.kernel: 'fused' or 'reference', got {self.kernel!r}")


def circular_centroid(counts: NDArray, axis_len: int, axis: int) -> float:
    """Population-vector centroid of ``counts`` along one torus axis, in cells [0, n)."""
    other = tuple(a for a in range(counts.ndim) if a != axis)
    profile = counts.sum(axis=other)
    ang = 2.0 * np.pi * np.arange(axis_len) / axis_len
    c, s = float(np.dot(profile, np.cos(ang))), float(np.dot(profile, np.sin(ang)))
    if c == 0.0 and s == 0.0:
        return math.nan
    return (math.atan2(s, c) % (2.0 * np.pi)) * axis_len / (2.0 * np.pi)


def recurrent_weights(p: PoseCellParams):
    """Signed wrap-around weight matrix (in amperes per spike) of eqs. (14)-(19)."""
    r = p.kernel_radius_cells
    exc = gaussian_kernel_3d(p.exc_sigma_cells, r)
    inh = gaussian_kernel_3d(p.inh_sigma_cells, r)
    kernel = p.exc_current_a * exc / exc.max() - p.inh_current_a * inh / inh.max()  # eq. (19)
    return wraparound_weight_matrix(p.shape, kernel)


@dataclass
class _Links:
    """Hebbian view-cell links (eq. 26): per template, linked cells and strengths."""

    cells: dict[int, NDArray[np.int64]] = field(default_factory=dict)
    strength: dict[int, NDArray[np.float64]] = field(default_factory=dict)


class PoseCellNetwork:
    """A PC-MLIF network on crossbar tiles, stepped at the neuron's dt.

    Parameters
    ----------
    params : :class:`PoseCellParams`.
    neuron, memristor : device parameters (hwsim), the paper's by default.
    crossbar : tile configuration (hwsim.crossbar.CrossbarConfig).
    v_read_v : read voltage; the weights are scaled so that V_read (G+ - G-) gives the
        currents of :func:`recurrent_weights`.
    """

    def __init__(self, params: PoseCellParams | None = None, neuron: NeuronParams | None = None,
                 memristor: MemristorParams | None = None, crossbar: CrossbarConfig | None = None,
                 v_read_v: float = 0.1) -> None:
        self.params = p = params if params is not None else PoseCellParams()
        self.neuron = neuron if neuron is not None else NeuronParams()
        self.pop = MLIFPopulation(p.shape, self.neuron, memristor, method=p.method)
        w_a = recurrent_weights(p)
        self.crossbar = Crossbar.from_weights(w_a, crossbar, memristor)
        # read voltage that turns the programmed conductances back into the design currents
        self.v_read_v = float(v_read_v)
        self._amps_per_siemens = 1.0 / self.crossbar.gain_s_per_weight  # A per S of G+ - G-
        self.n_cells = int(np.prod(p.shape))
        self._n_f = np.array(p.shape, dtype=np.float64)
        self._n_i = np.array(p.shape, dtype=np.int64)
        # per-axis cos/sin tables of the cell angles, for the population vector
        # (rows padded to the longest axis, for the fused kernel)
        self._cos_tab = np.zeros((3, max(p.shape)))
        self._sin_tab = np.zeros((3, max(p.shape)))
        for ax, k in enumerate(p.shape):
            ang = 2 * np.pi * np.arange(k) / k
            self._cos_tab[ax, :k], self._sin_tab[ax, :k] = np.cos(ang), np.sin(ang)
        self._idx = np.arange(self.n_cells).reshape(p.shape)
        self.spikes = np.zeros(p.shape, dtype=bool)
        self.frame_counts = np.zeros(p.shape, dtype=np.int32)
        self.expected_cells = np.zeros(3)  # the router's expected packet position (cells)
        self.shift_events = 0
        self.gain = 1.0
        self.links = _Links()
        self.steps = 0
        self.spike_total = 0

    # --- set-up -----------------------------------------------------------------------
    def inject_packet(self, center_cells, radius_cells: float = 1.5) -> None:
        """Start a packet: cells within ``radius_cells`` of ``center_cells`` at threshold."""
        n = np.array(self.params.shape)
        grids = np.indices(self.params.shape).reshape(3, -1).T
        d = np.abs(grids - np.asarray(center_cells, dtype=np.float64))
        d = np.minimum(d, n - d)
        near = (np.sqrt((d**2).sum(axis=1)) <= radius_cells).reshape(self.params.shape)
        self.spikes = near.copy()
        self.expected_cells = np.asarray(center_cells, dtype=np.float64) % n

    def _injects(self, view_id: int | None, view_activity: float) -> bool:
        """Whether a view injects this step (eq. 26): a linked view with positive activity."""
        return view_id is not None and view_activity > 0 and view_id in self.links.cells

    # --- one neuron step --------------------------------------------------------------
    def _spike_centroid(self, rows: NDArray[np.int64]) -> NDArray[np.float64]:
        """Population vector of one step's spikes per axis (cells); NaN without spikes."""
        if rows.size == 0:
            return np.full(3, np.nan)
        coords = np.unravel_index(rows, self.params.shape)
        c = np.array([self._cos_tab[ax, coords[ax]].sum() for ax in range(3)])
        s = np.array([self._sin_tab[ax, coords[ax]].sum() for ax in range(3)])
        return (np.arctan2(s, c) % (2 * np.pi)) * self._n_f / (2 * np.pi)

    def step(self, displacement_cells, view_id: int | None = None, view_activity: float = 0.0) -> NDArray[np.bool_]:
        """Advance one dt with a commanded displacement (cells per step, 3 axes)."""
        p = self.params
        n = self._n_f
        rows = np.flatnonzero(self.spikes)
        # router (replaces eqs. 22-25, see the module doc): the expected packet position
        # advances by the commanded displacement; delivery is shifted one cell towards it
        # while the packet (the spikes' population vector) lags by more than half a cell
        d = np.asarray(displacement_cells, dtype=np.float64)
        self.expected_cells = (self.expected_cells + d) % n
        injecting = self._injects(view_id, view_activity)
        if rows.size:
            centre = self._spike_centroid(rows)
            if injecting:  # a familiar view is the authority: the router follows the packet
                self.expected_cells = (centre + d) % n
            err = (self.expected_cells - centre + n / 2) % n - n / 2
            moved = np.abs(err) > p.router_reset_cells  # the packet jumped: follow it
            self.expected_cells = np.where(moved, centre, self.expected_cells)
            err = np.where(moved, 0.0, err)
            shift = np.where(err > 0.5, 1, np.where(err < -0.5, -1, 0)).astype(np.int64)
            if shift.any():
                coords = np.array(np.unravel_index(rows, p.shape))
                coords = (coords + shift[:, None]) % self._n_i[:, None]
                rows = np.ravel_multi_index(tuple(coords), p.shape)
                self.shift_events += int(np.abs(shift).sum())
        # eqs. (16), (18), (19): the crossbar read of the (shifted) spikes
        current = self.crossbar.read_conductance(rows) * self._amps_per_siemens
        n_spk = rows.size
        # eqs. (20)-(21) as a circuit: global inhibition per spike, gain towards the set point
        dt = self.neuron.dt_s
        self.gain += dt / p.gain_tau_s * (p.target_spikes - n_spk) / p.target_spikes
        self.gain = min(max(self.gain, 0.5), 2.0)
        current *= self.gain
        current += p.bias_a - p.global_inh_a_per_spike * n_spk
        # eq. (26): view-cell injection
        if injecting:
            cells = self.links.cells[view_id]
            current[cells] += p.view_current_a * view_activity * self.links.strength[view_id]
        # the column circuit only sources current: inhibition lowers excitation down to
        # zero, never below (RatSLAM clips negative activity, ERRATA.md on eqs. 20-21); a
        # negative drive would pull every membrane outside the packet to -I M and burn
        # V^2/M in all of their memristors
        np.maximum(current, 0.0, out=current)
        spikes = self.pop.step(current.reshape(p.shape))
        self.spikes = spikes
        self.frame_counts += spikes
        self.steps += 1
        self.spike_total += int(np.count_nonzero(spikes))
        return spikes

    # --- many steps -------------------------------------------------------------------
    def run_steps(self, n_steps: int, body_velocity_m_s, cells_per_m: float, axis2_cells: float,
                  heading_rad: NDArray[np.float64] | None = None, heading_offset_rad: float = 0.0,
                  view_id: int | None = None, view_activity: float = 0.0) -> NDArray[np.float64]:
        """``n_steps`` neuron steps with a planar displacement from a body velocity.

        Each step the planar displacement is R(heading) (v_forward, v_left) x
        ``cells_per_m`` (cells per step per m/s, eq. 23's k) and the third axis moves by
        ``axis2_cells``. The heading of step i is ``heading_rad[i]`` or, when
        ``heading_rad`` is None, this network's own third-axis router position
        (``heading_offset_rad`` + 2 pi x / n_3: the heading network). Returns the headings used.
        The fused kernel runs when ``params.kernel == "fused"`` and the method is Euler;
        otherwise :meth:`step` is called ``n_steps`` times with the same arithmetic.
        """
        n_steps = int(n_steps)
        v_fwd, v_left = (float(x) for x in body_velocity_m_s)
        own = heading_rad is None
        headings = np.empty(n_steps) if own else np.ascontiguousarray(heading_rad, dtype=np.float64)
        if headings.shape != (n_steps,):
            raise ParameterError(f"run_steps: {headings.size} headings for {n_steps} steps")
        n_theta = self.params.shape[2]
        if self.params.kernel != "fused" or self.params.method != "euler" or self.pop.backend != "numba":
            for i in range(n_steps):
                if own:
                    headings[i] = heading_offset_rad + self.expected_cells[2] * 2.0 * math.pi / n_theta
                c, s = math.cos(headings[i]), math.sin(headings[i])
                vx, vy = c * v_fwd - s * v_left, s * v_fwd + c * v_left
                self.step((vx * cells_per_m, vy * cells_per_m, axis2_cells), view_id, view_activity)
            return headings
        self._run_fused(n_steps, v_fwd, v_left, float(cells_per_m), float(axis2_cells), headings, own,
                        float(heading_offset_rad), view_id, view_activity)
        return headings

    def _run_fused(self, n_steps, v_fwd, v_left, cells_per_m, axis2_cells, headings, own, heading_offset_rad,
                   view_id, view_activity) -> None:
        from ._pose_cells_numba import run_steps

        p, pop, xb = self.params, self.pop, self.crossbar
        injecting = self._injects(view_id, view_activity)
        if injecting:
            inj_cells, inj_strength = self.links.cells[view_id], self.links.strength[view_id]
        else:
            inj_cells, inj_strength = np.zeros(0, dtype=np.int64), np.zeros(0)
        spikes = np.ascontiguousarray(self.spikes, dtype=np.bool_).ravel().copy()
        mem = pop.memristor
        energy = np.zeros(6)
        energy[:3] = pop.energy_total.source_j, pop.energy_total.memristor_j, pop.energy_total.reset_j
        frame_counts = self.frame_counts.reshape(-1)
        gain, shifts, n_spikes = run_steps(
            n_steps, self._n_i, spikes, self.expected_cells, v_fwd, v_left, cells_per_m, axis2_cells,
            headings, own, heading_offset_rad, float(p.shape[2]), float(p.router_reset_cells),
            self._cos_tab, self._sin_tab, inj_cells, inj_strength, float(p.view_current_a * view_activity),
            injecting, float(self.gain), pop.neuron.dt_s, float(p.gain_tau_s), float(p.target_spikes),
            float(p.bias_a), float(p.global_inh_a_per_spike), float(self._amps_per_siemens),
            *xb.read_kernel_arrays(), xb.advance_reads(n_steps),
            *pop.state_arrays(), pop.neuron.c_f, pop.neuron.v_th_v, pop.neuron.v_reset_v,
            mem.m0_ohm, mem.k_ohm_per_c, mem.r_on_ohm, mem.r_off_ohm, frame_counts, energy)
        self.gain = float(gain)
        self.shift_events += int(shifts)
        self.spike_total += int(n_spikes)
        self.steps += n_steps
        self.spikes = spikes.reshape(p.shape)
        pop.record_steps(n_steps, StepEnergy(*energy[3:]), StepEnergy(*energy[:3]))

    # --- frame-level ------------------------------------------------------------------
    def start_frame(self) -> None:
        self.frame_counts[:] = 0

    def end_frame(self) -> None:
        """Tick the crossbar's output-spike counters with the frame's spikes (once per frame)."""
        self.crossbar.count_output_spikes(self.frame_counts)

    def centroid_cells(self) -> NDArray[np.float64]:
        """Decoded packet position per axis (cells, in [0, n)), with the router remainder."""
        counts = self.frame_counts if self.frame_counts.any() else self.spikes.astype(np.int32)
        n = np.array(self.params.shape)
        return np.array([circular_centroid(counts, int(k), ax) for ax, k in enumerate(n)])

    def pose_cells(self) -> NDArray[np.float64]:
        """The network's pose (cells): the router's expected packet position, which the
        packet tracks within half a cell, at sub-cell resolution."""
        return self.expected_cells.copy()

    def learn_view(self, view_id: int, activity: float = 1.0) -> None:
        """eq. (26): v = max(v, xi V P) with P the frame's normalised spike counts."""
        counts = self.frame_counts.ravel().astype(np.float64)
        if counts.sum() == 0:
            return
        pn = counts / counts.max()
        strength = self.params.hebb_rate * activity * pn
        cells = np.flatnonzero(strength > 0.05)
        new = strength[cells]
        if view_id in self.links.cells:
            old = np.zeros(self.n_cells)
            old[self.links.cells[view_id]] = self.links.strength[view_id]
            old[cells] = np.maximum(old[cells], new)
            cells = np.flatnonzero(old > 0)
            new = old[cells]
        self.links.cells[view_id], self.links.strength[view_id] = cells, new
