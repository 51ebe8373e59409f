"""MLIF neuron population: a capacitor in parallel with an HP memristor, reset at V_th.

The membrane node is shared by C and the memristor, so the memristor sees the membrane
voltage: its flux is the integral of V and its charge the integral of V/M (ERRATA.md).
Per cell the state is the membrane voltage ``v_v`` and the memristor flux ``phi_v_s``;
the memristance follows from the flux by eq. (11) (:func:`hwsim.memristor.m_from_flux`).

    C dV/dt = I - V/M(phi),   dphi/dt = V,   V >= V_th  ->  V := V_reset      (eq. 1)

Two integrators:

``"euler"``
    eq. (2) exactly as the paper: V += dt/(M C) (-V + I M), threshold tested at the end of
    the step, so spikes fall on the step grid.
``"exact"``
    accurate within a step: with M frozen over a segment the membrane relaxes
    exponentially towards I M with tau = M C, which is solved in closed form, as are the
    flux (integral of V) and the energies. M is taken at the segment's midpoint flux
    (a second-order predictor places it; the error is second order in the drift of M,
    which is 1e-5 of M per step with the paper's devices), the threshold
    crossing is located inside the step, the cell is reset there and integrated on to
    the end of the step (several spikes per step if the current is large).

Energies (joules, per step, summed over the population):
``source_j`` = int I V dt delivered by the current source, ``memristor_j`` = int V^2/M dt
dissipated in the memristor, ``reset_j`` = C (V^2 - V_reset^2)/2 dumped by each reset.
With the exact integrator source = memristor + reset + change of C V^2/2, to rounding.

Two backends run the same mathematics and are tested against each other: ``"numpy"``
(the reference, masked array code) and ``"numba"`` (a compiled, parallel kernel; the
default when numba imports).

References
----------
Pirozzo et al. 2025, Section 3.2, eqs. (1)-(2); ERRATA.md (check values of Fig. 2a).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError, StimulusError
from .memristor import m_from_flux
from .params import MemristorParams, NeuronParams

__all__ = ["MLIFPopulation", "NeuronTrace", "StepEnergy", "simulate_neuron", "METHODS", "BACKENDS"]

METHODS = ("exact", "euler")
BACKENDS = ("numpy", "numba")


@dataclass(frozen=True)
class StepEnergy:
    """Energy terms of one step (or a sum of steps), in joules, over the population."""

    source_j: float = 0.0
    memristor_j: float = 0.0
    reset_j: float = 0.0

    def __add__(self, other: "StepEnergy") -> "StepEnergy":
        return StepEnergy(self.source_j + other.source_j, self.memristor_j + other.memristor_j,
                          self.reset_j + other.reset_j)


@dataclass(frozen=True)
class NeuronTrace:
    """Result of :func:`simulate_neuron` (and of :func:`hwsim.spice.simulate_neuron`).

    ``t_s``, ``v_v`` and ``m_ohm`` are sampled on the stimulus grid, t = 0, dt, ..., N dt
    (N + 1 samples; v after any reset at that instant). ``spike_times_s`` holds every
    threshold crossing.
    """

    t_s: NDArray[np.float64]
    v_v: NDArray[np.float64]
    m_ohm: NDArray[np.float64]
    spike_times_s: NDArray[np.float64]
    energy: StepEnergy = StepEnergy()

    @property
    def n_spikes(self) -> int:
        return int(self.spike_times_s.size)


# ---------------------------------------------------------------------------------------
# Reference kernels (numpy). Arguments are flat float64 arrays; state is updated in place.
# ---------------------------------------------------------------------------------------

def _segment(v, vinf, tau, m, h):
    """Closed-form relaxation over ``h`` with constant tau and V_inf (eq. 1 with M frozen).

    Returns (v_end, flux = int V dt, dissipation = int V^2/M dt).
    """
    a = v - vinf
    one_minus_e = -np.expm1(-h / tau)
    v_end = vinf + a * (1.0 - one_minus_e)
    flux = vinf * h + a * tau * one_minus_e
    one_minus_e2 = one_minus_e * (2.0 - one_minus_e)  # 1 - exp(-2h/tau)
    diss = (vinf * vinf * h + 2.0 * vinf * a * tau * one_minus_e + 0.5 * a * a * tau * one_minus_e2) / m
    return v_end, flux, diss


def _predict_flux(v, vinf, tau, h):
    """Second-order estimate of the flux over ``h``, used only to place M at the midpoint."""
    return h * (v + 0.5 * (vinf - v) * h / tau)


def _exact_step_numpy(v, phi, i_a, dt_s, npar: NeuronParams, mpar: MemristorParams,
                      count, first, spike_log=None):
    """One exact step of every cell. ``count``/``first`` receive spikes and first offsets."""
    c, v_th, v_reset = npar.c_f, npar.v_th_v, npar.v_reset_v
    count[:] = 0
    first[:] = np.nan
    e_src = e_mem = e_rst = 0.0
    idx = np.arange(v.size)
    h_left = np.full(v.size, dt_s)
    t_in = np.zeros(v.size)
    while idx.size:
        vv, pp, ii, hl = v[idx], phi[idx], i_a[idx], h_left[idx]
        # predictor: M at the start; corrector: M at the midpoint flux of the segment
        m = m_from_flux(pp, mpar)
        m = m_from_flux(pp + 0.5 * _predict_flux(vv, ii * m, m * c, hl), mpar)
        tau, vinf = m * c, ii * m
        v_end, _, _ = _segment(vv, vinf, tau, m, hl)
        # the relaxation is monotonic, so V_th is crossed within the segment iff v_end >= V_th
        spiked = (v_end >= v_th) | (vv >= v_th)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_hit = np.where(vv >= v_th, 0.0, tau * np.log((vinf - vv) / (vinf - v_th)))
        h = np.where(spiked, np.minimum(t_hit, hl), hl)
        v_end, flux, diss = _segment(vv, vinf, tau, m, h)
        v_end = np.where(spiked, np.maximum(vv, v_th), v_end)  # exactly at the crossing
        e_src += float(np.sum(ii * flux))
        e_mem += float(np.sum(diss))
        e_rst += float(np.sum(np.where(spiked, 0.5 * c * (v_end**2 - v_reset**2), 0.0)))
        phi[idx] = pp + flux
        v[idx] = np.where(spiked, v_reset, v_end)
        t_spk = t_in[idx] + h
        s_idx = idx[spiked]
        first[s_idx] = np.where(count[s_idx] == 0, t_spk[spiked], first[s_idx])
        count[s_idx] += 1
        if spike_log is not None:
            spike_log.extend(zip(s_idx.tolist(), t_spk[spiked].tolist()))
        t_in[idx] = t_spk
        h_left[idx] = hl - h
        # cells that spiked go on with the rest of the step; the others are done
        idx = s_idx[h_left[s_idx] > 0.0]
    return e_src, e_mem, e_rst


def _euler_step_numpy(v, phi, i_a, dt_s, npar: NeuronParams, mpar: MemristorParams,
                      count, first, spike_log=None):
    """One forward-Euler step, eq. (2); spikes are reported at the end of the step."""
    c, v_th, v_reset = npar.c_f, npar.v_th_v, npar.v_reset_v
    m = m_from_flux(phi, mpar)
    tau = m * c
    v_new = dt_s / tau * (-v + i_a * m) + v  # eq. (2)
    e_src = float(np.sum(i_a * v)) * dt_s
    e_mem = float(np.sum(v * v / m)) * dt_s
    phi += v * dt_s  # dphi/dt = V, with the same left-point rule
    spiked = v_new >= v_th
    e_rst = float(np.sum(np.where(spiked, 0.5 * c * (v_new**2 - v_reset**2), 0.0)))
    v[:] = np.where(spiked, v_reset, v_new)
    count[:] = spiked
    first[:] = np.where(spiked, dt_s, np.nan)
    if spike_log is not None:
        spike_log.extend((int(j), dt_s) for j in np.flatnonzero(spiked))
    return e_src, e_mem, e_rst


_NUMPY_KERNELS = {"exact": _exact_step_numpy, "euler": _euler_step_numpy}


def _numba_kernels():
    """The compiled kernels, or None when numba is not available."""
    try:
        from . import _neuron_numba
    except ImportError:  # pragma: no cover - numba is a pinned dependency
        return None
    return {"exact": _neuron_numba.exact_step, "euler": _neuron_numba.euler_step}


class MLIFPopulation:
    """A population of MLIF cells with per-cell membrane voltage and memristor state.

    Parameters
    ----------
    shape : int or tuple of int
        Shape of the state arrays (e.g. ``(30, 30, 36)`` for a pose-cell network).
    neuron, memristor : parameter dataclasses; the paper's defaults when omitted.
    method : ``"exact"`` (default) or ``"euler"`` (eq. 2).
    backend : ``"numba"`` (default when available) or ``"numpy"`` (reference).

    Attributes
    ----------
    v_v : membrane voltages (V), shape ``shape``.
    phi_v_s : memristor flux (V s); ``m_ohm`` is derived from it.
    spike_count : spikes of each cell in the last step.
    spike_offset_s : time of each cell's first spike within the last step (NaN if none).
    energy : :class:`StepEnergy` of the last step; ``energy_total`` since construction.
    t_s : time at the end of the last step.
    """

    def __init__(self, shape: int | Sequence[int], neuron: NeuronParams | None = None,
                 memristor: MemristorParams | None = None, method: str = "exact",
                 backend: str | None = None) -> None:
        self.shape = (int(shape),) if np.isscalar(shape) else tuple(int(s) for s in shape)
        if any(s < 1 for s in self.shape) or not self.shape:
            raise ParameterError(f"MLIFPopulation: shape must be positive, got {self.shape}")
        self.neuron = neuron if neuron is not None else NeuronParams()
        self.memristor = memristor if memristor is not None else MemristorParams()
        if method not in METHODS:
            raise ParameterError(f"MLIFPopulation: unknown method {method!r} (choose from {', '.join(METHODS)})")
        self.method = method
        numba_kernels = _numba_kernels()
        if backend is None:
            backend = "numba" if numba_kernels is not None else "numpy"
        if backend not in BACKENDS:
            raise ParameterError(f"MLIFPopulation: unknown backend {backend!r} (choose from {', '.join(BACKENDS)})")
        if backend == "numba" and numba_kernels is None:
            raise ParameterError("MLIFPopulation: backend 'numba' requested but numba is not importable")
        self.backend = backend
        kernels = numba_kernels if backend == "numba" else _NUMPY_KERNELS
        self._kernel = kernels[method]
        n = int(np.prod(self.shape))
        self._v = np.full(n, self.neuron.v_reset_v)
        self._phi = np.zeros(n)
        self._count = np.zeros(n, dtype=np.int32)
        self._first = np.full(n, np.nan)
        self.t_s = 0.0
        self.energy = StepEnergy()
        self.energy_total = StepEnergy()

    # state views, shaped like the population
    @property
    def size(self) -> int:
        return self._v.size

    @property
    def v_v(self) -> NDArray[np.float64]:
        return self._v.reshape(self.shape)

    @v_v.setter
    def v_v(self, value: ArrayLike) -> None:
        self._v[:] = np.broadcast_to(np.asarray(value, dtype=np.float64), self.shape).ravel()

    @property
    def phi_v_s(self) -> NDArray[np.float64]:
        return self._phi.reshape(self.shape)

    @phi_v_s.setter
    def phi_v_s(self, value: ArrayLike) -> None:
        self._phi[:] = np.broadcast_to(np.asarray(value, dtype=np.float64), self.shape).ravel()

    @property
    def m_ohm(self) -> NDArray[np.float64]:
        return m_from_flux(self._phi, self.memristor).reshape(self.shape)

    @property
    def spike_count(self) -> NDArray[np.int32]:
        return self._count.reshape(self.shape)

    @property
    def spike_offset_s(self) -> NDArray[np.float64]:
        if self.method == "euler":  # spikes are reported at the end of the step
            return np.where(self._count > 0, self.neuron.dt_s, np.nan).reshape(self.shape)
        return self._first.reshape(self.shape)

    def state_arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int32]]:
        """The live flat state (v, phi, spike count), for callers that fuse the step into
        their own compiled loop; they then account their steps with :meth:`record_steps`."""
        return self._v, self._phi, self._count

    def record_steps(self, n_steps: int, last: StepEnergy, total: StepEnergy) -> None:
        """Account ``n_steps`` steps made on :meth:`state_arrays` outside :meth:`step`:
        ``last`` is the energy of the last of them, ``total`` the new running total."""
        if n_steps <= 0:
            return
        self.energy, self.energy_total = last, total
        for _ in range(n_steps):  # one dt at a time, as step() adds it
            self.t_s += self.neuron.dt_s

    def _current(self, current_a: ArrayLike) -> NDArray[np.float64]:
        i = np.asarray(current_a, dtype=np.float64)
        if i.shape != self.shape:
            try:
                i = np.broadcast_to(i, self.shape)
            except ValueError:
                raise StimulusError(f"current of shape {i.shape} does not match population shape {self.shape}") from None
        i = np.ascontiguousarray(i).ravel()
        # one reduction instead of an elementwise test: any NaN or inf makes the sum non-finite
        if not math.isfinite(float(np.add.reduce(i))):
            raise StimulusError("current contains non-finite values")
        return i

    def step(self, current_a: ArrayLike, spike_log: list | None = None) -> NDArray[np.bool_]:
        """Advance one step of ``neuron.dt_s`` with ``current_a`` (A) held constant.

        Returns the boolean array of cells that spiked in the step. ``spike_log``, if a
        list, receives ``(flat_index, offset_s)`` for every spike (numpy backend only).
        """
        i = self._current(current_a)
        dt = self.neuron.dt_s
        if spike_log is not None and self.backend != "numpy":
            raise ParameterError("spike_log needs backend='numpy'")
        if self.backend == "numpy":
            e = self._kernel(self._v, self._phi, i, dt, self.neuron, self.memristor,
                             self._count, self._first, spike_log)
        else:
            m = self.memristor
            e = self._kernel(self._v, self._phi, i, dt, self.neuron.c_f, self.neuron.v_th_v,
                             self.neuron.v_reset_v, m.m0_ohm, m.k_ohm_per_c, m.r_on_ohm,
                             m.r_off_ohm, self._count, self._first)
        self.energy = StepEnergy(*e)
        self.energy_total = self.energy_total + self.energy
        self.t_s += dt
        return self.spike_count > 0


def _check_stimulus(current_a: ArrayLike, dt_s: float) -> NDArray[np.float64]:
    try:
        i = np.asarray(current_a, dtype=np.float64)
    except (TypeError, ValueError):
        raise StimulusError("current_a: not a numeric array") from None
    if i.ndim != 1:
        raise StimulusError(f"current_a: expected a 1-D array of samples, got shape {i.shape}")
    if i.size == 0:
        raise StimulusError("current_a: the stimulus is empty")
    if not np.all(np.isfinite(i)):
        bad = int(np.flatnonzero(~np.isfinite(i))[0])
        raise StimulusError(f"current_a: sample {bad} is not finite ({i[bad]!r})")
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
        raise StimulusError(f"dt_s: must be a positive finite number, got {dt_s!r}")
    return i


def simulate_neuron(current_a: ArrayLike, *, dt_s: float, neuron: NeuronParams | None = None,
                    memristor: MemristorParams | None = None, method: str = "exact") -> NeuronTrace:
    """Simulate one MLIF cell driven by ``current_a`` (A), sampled every ``dt_s``.

    Sample k is held constant on [k dt, (k+1) dt). The cell starts at V_reset with
    M = M0. Returns a :class:`NeuronTrace` on the stimulus grid.
    """
    i = _check_stimulus(current_a, dt_s)
    npar = dataclasses.replace(neuron if neuron is not None else NeuronParams(), dt_s=float(dt_s))
    pop = MLIFPopulation(1, npar, memristor, method=method, backend="numpy")
    n = i.size
    v = np.empty(n + 1)
    m = np.empty(n + 1)
    v[0], m[0] = pop.v_v[0], pop.m_ohm[0]
    spikes: list[float] = []
    log: list = []
    for k in range(n):
        log.clear()
        pop.step(i[k : k + 1], spike_log=log)
        spikes.extend(k * dt_s + off for _, off in log)
        v[k + 1] = pop.v_v[0]
        m[k + 1] = pop.m_ohm[0]
    return NeuronTrace(t_s=np.arange(n + 1) * dt_s, v_v=v, m_ohm=m,
                       spike_times_s=np.asarray(spikes, dtype=np.float64), energy=pop.energy_total)
