"""Per-cell neuron mismatch: each MLIF cell of a population with its own C, V_th, M0, R_ON, R_OFF.

Real chips differ from cell to cell (docs/devices.md#neuron-mismatch): the membrane
capacitor C and the comparator's threshold V_th (Gaussian: area mismatch, Pelgrom et al.
1989; comparator offsets, Kinget 2005), and the neuron memristor's initial memristance M0
and its range R_ON, R_OFF (lognormal: device-to-device spread of oxide memristors, Ielmini
2016; Yu 2018). :class:`NeuronMismatch` holds the spreads (all zero: the paper's ideal
cell everywhere); :func:`cell_parameters` draws the per-cell arrays, a pure function of
its arguments (numpy's PCG64 with the mismatch's seed: the same draw on every machine).

Every cell stays physical. The standard normal deviates are truncated at
:data:`Z_MAX` = 3 (clipped, not redrawn: the number of draws and so every other cell's
values do not depend on which cells were clipped), so C >= 0.1 C_nominal at the largest
c_sigma (0.3). The drawn values are then clipped (deterministic, and a clipped cell is
what a trimmed chip would hold): V_th >= V_reset + :data:`V_TH_MIN_FRACTION` (V_th -
V_reset) nominal, R_OFF >= (1 + :data:`R_OFF_MIN_GAP`) R_ON, and M0 into [(1 +
:data:`M0_MARGIN`) R_ON, R_OFF / (1 + M0_MARGIN)] (M0 must lie strictly inside the range
for eq. 11 to start on its middle branch). k = (R_ON - R_OFF) mu_v R_ON / D^2 (eq. 6) per
cell, with the nominal mu_v and D.

The remedy (docs/devices.md#remedy-threshold-trim): with ``trim_bits`` > 0 each comparator
has a trim DAC, set once at calibration (:func:`trim_thresholds`) so that every cell reaches
its threshold from V_reset in the nominal cell's time under the reference drive
``trim_current_a``; :func:`cell_parameters` returns the trimmed cells (the trim is part of
the chip).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from .errors import ParameterError
from .params import MemristorParams, NeuronParams, check_field, check_integer

__all__ = ["NeuronMismatch", "CellParameters", "cell_parameters", "nominal_cells", "Z_MAX", "V_TH_MIN_FRACTION",
           "R_OFF_MIN_GAP", "M0_MARGIN", "threshold_time_s", "threshold_for_time_v", "trim_codes",
           "trim_thresholds", "TRIM_CURRENT_A", "TRIM_RANGE_V", "MAX_TRIM_BITS"]

#: truncation of the standard normal deviates (|z| <= 3: 0.27 % of the draws are clipped)
Z_MAX = 3.0
#: a drawn threshold is at least this fraction of the nominal swing V_th - V_reset above V_reset
V_TH_MIN_FRACTION = 0.1
#: a drawn R_OFF is at least (1 + this) R_ON
R_OFF_MIN_GAP = 0.1
#: a drawn M0 keeps this relative distance from R_ON and R_OFF
M0_MARGIN = 0.01

_RANGES = {"c_sigma": 0.3, "v_th_sigma_v": 0.01, "m0_sigma": 1.0, "r_on_sigma": 1.0, "r_off_sigma": 1.0}

#: the trim's reference drive (A): the spike-weighted mean input current of the packet's
#: cells in the nominal (x', y', z') network at rest (docs/devices.md#remedy-threshold-trim)
TRIM_CURRENT_A = 46e-6
#: the trim DAC's full range (V): +-5 mV about the drawn threshold, a quarter of the paper's
#: 20 mV swing (docs/devices.md#remedy-threshold-trim)
TRIM_RANGE_V = 0.01
#: the widest trim DAC (bits)
MAX_TRIM_BITS = 12
#: the trim's ranges: full range up to the paper's whole threshold swing, I_ref up to the
#: largest cell current of the pose-cell networks (slam.pose_cells.MAX_CELL_CURRENT_A)
_TRIM_RANGES = {"trim_range_v": 0.02, "trim_current_a": 1e-3}


@dataclass(frozen=True)
class NeuronMismatch:
    """Cell-to-cell spread of the MLIF neurons (docs/devices.md#neuron-mismatch); all zero
    (the default) is the paper's ideal population.

    Attributes
    ----------
    c_sigma : relative standard deviation of C (Gaussian, 0..0.3); 0. Typical 0.1-1 % for
        large MIM/MOS capacitors (Pelgrom et al. 1989, IEEE JSSC 24).
    v_th_sigma_v : standard deviation of the threshold (comparator offset) in V (0..0.01,
        half the paper's 20 mV threshold); 0. Typical a few mV (Kinget 2005, IEEE JSSC 40).
    m0_sigma, r_on_sigma, r_off_sigma : lognormal sigmas (of ln x) of the neuron memristor's
        M0, R_ON and R_OFF (0..1, median the nominal value); 0. Typical device-to-device
        spread of TiO2 / RRAM cells 0.1-0.5 (Ielmini 2016, Semicond. Sci. Technol. 31;
        Yu 2018, Proc. IEEE 106).
    seed : seed of the draw (integer >= 0); 0.
    trim_bits : bits of each comparator's threshold trim DAC (0..12; 0 = no trim, the
        default). The trim (:func:`trim_thresholds`) is set once at calibration.
    trim_range_v : the DAC's full range (V, > 0, at most 0.02): codes -2^(b-1)..2^(b-1)-1 of
        LSB = trim_range_v / 2^b about the drawn threshold; 10 mV: +-5 mV, 2.5 sigma of a
        typical chip's 2 mV comparator offset with 1 % C (at I_ref the trim must undo about
        dV_th + V_th dC / C), and at most a quarter of the paper's 20 mV swing, so a
        trimmed cell stays a threshold circuit near its design point.
    trim_current_a : the reference drive I_ref at which every cell's time to threshold is
        trimmed to the nominal cell's (A, > 0, at most 1e-3, above the nominal rheobase
        V_th / M0); 46 uA, what the packet's cells see (docs/devices.md#remedy-threshold-trim).
    """

    c_sigma: float = 0.0
    v_th_sigma_v: float = 0.0
    m0_sigma: float = 0.0
    r_on_sigma: float = 0.0
    r_off_sigma: float = 0.0
    seed: int = 0
    trim_bits: int = 0
    trim_range_v: float = TRIM_RANGE_V
    trim_current_a: float = TRIM_CURRENT_A

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "seed":
                check_field(self, "seed", check_integer, minimum=0)
            elif f.name == "trim_bits":
                check_field(self, "trim_bits", check_integer, minimum=0, maximum=MAX_TRIM_BITS)
            elif f.name in _TRIM_RANGES:
                check_field(self, f.name, positive=True, maximum=_TRIM_RANGES[f.name])
            else:
                check_field(self, f.name, minimum=0.0, maximum=_RANGES[f.name])

    @property
    def ideal(self) -> bool:
        """Whether every spread is zero (every cell the nominal one; a trim of nominal cells
        is code 0 everywhere, so the trim does not matter)."""
        return all(getattr(self, name) == 0.0 for name in _RANGES)


class CellParameters(NamedTuple):
    """The per-cell parameters of a population (float64 arrays of its size, SI)."""

    c_f: np.ndarray
    v_th_v: np.ndarray
    m0_ohm: np.ndarray
    r_on_ohm: np.ndarray
    r_off_ohm: np.ndarray
    k_ohm_per_c: np.ndarray


def nominal_cells(n_cells: int, neuron: NeuronParams, memristor: MemristorParams) -> CellParameters:
    """``n_cells`` nominal cells: every array filled with the parameters' value."""
    n = int(n_cells)
    return CellParameters(*(np.full(n, float(x)) for x in (
        neuron.c_f, neuron.v_th_v, memristor.m0_ohm, memristor.r_on_ohm, memristor.r_off_ohm,
        memristor.k_ohm_per_c)))


def cell_parameters(n_cells: int, neuron: NeuronParams | None = None, memristor: MemristorParams | None = None,
                    mismatch: NeuronMismatch | None = None) -> CellParameters:
    """The parameters of ``n_cells`` cells drawn with ``mismatch`` around ``neuron`` and
    ``memristor`` (the paper's defaults when omitted); nominal cells when ``mismatch`` is
    None or ideal. Deterministic: five blocks of ``n_cells`` standard normal deviates
    (C, V_th, R_ON, R_OFF, M0, in this order) from numpy's PCG64 seeded with
    ``mismatch.seed``, so a spread set to zero leaves the other draws as they were. With
    ``mismatch.trim_bits`` > 0 the drawn thresholds are trimmed (:func:`trim_thresholds`):
    the trim draws nothing."""
    n = check_integer(n_cells, "cell_parameters: n_cells", minimum=0)
    neuron = neuron if neuron is not None else NeuronParams()
    memristor = memristor if memristor is not None else MemristorParams()
    if mismatch is None or mismatch.ideal:
        return nominal_cells(n, neuron, memristor)
    rng = np.random.Generator(np.random.PCG64(mismatch.seed))
    z = np.clip(rng.standard_normal((5, n)), -Z_MAX, Z_MAX)
    c_f = neuron.c_f * (1.0 + mismatch.c_sigma * z[0])
    v_floor = neuron.v_reset_v + V_TH_MIN_FRACTION * (neuron.v_th_v - neuron.v_reset_v)
    v_th = np.maximum(neuron.v_th_v + mismatch.v_th_sigma_v * z[1], v_floor)
    r_on = memristor.r_on_ohm * np.exp(mismatch.r_on_sigma * z[2])
    r_off = np.maximum(memristor.r_off_ohm * np.exp(mismatch.r_off_sigma * z[3]), (1.0 + R_OFF_MIN_GAP) * r_on)
    m0 = np.clip(memristor.m0_ohm * np.exp(mismatch.m0_sigma * z[4]), (1.0 + M0_MARGIN) * r_on,
                 r_off / (1.0 + M0_MARGIN))
    k = (r_on - r_off) * memristor.mu_v_m2_per_v_s * r_on / memristor.d_m**2  # eq. (6), per cell
    cells = CellParameters(c_f, v_th, m0, r_on, r_off, k)
    if mismatch.trim_bits > 0:   # the calibration is part of the chip
        cells = trim_thresholds(cells, neuron, mismatch.trim_current_a, mismatch.trim_bits, mismatch.trim_range_v,
                                memristor=memristor)
    return cells


# ---------------------------------------------------------------------------------------
# the remedy: threshold trim (docs/devices.md#remedy-threshold-trim)
# ---------------------------------------------------------------------------------------

def threshold_time_s(c_f, m0_ohm, v_th_v, v_reset_v, current_a):
    """Time (s) a cell takes from V_reset to V_th under the constant drive ``current_a`` with
    M held at M0 (the alternating reset keeps the flux near zero): eq. (1), C dV/dt = I - V/M0,
    gives V(t) = I M0 (1 - e^{-t/(M0 C)}) + V_reset e^{-t/(M0 C)}, so

        T = M0 C ln((I M0 - V_reset) / (I M0 - V_th));   inf where I M0 <= V_th (below rheobase).

    Array arguments broadcast (numpy)."""
    c, m0, v_th = (np.asarray(x, dtype=np.float64) for x in (c_f, m0_ohm, v_th_v))
    drive = current_a * m0                                   # I M0, the asymptote of V(t)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = m0 * c * np.log((drive - v_reset_v) / (drive - v_th))   # eq. (1) solved for V(T) = V_th
    return np.where(drive > v_th, t, np.inf)


def threshold_for_time_v(c_f, m0_ohm, v_reset_v, current_a, time_s):
    """The threshold (V) a cell with ``c_f``, ``m0_ohm`` reaches from V_reset in ``time_s``
    under ``current_a``: V(T) of eq. (1) with M = M0, the inverse of :func:`threshold_time_s`,

        V_th' = I M0 - (I M0 - V_reset) e^{-T/(M0 C)}."""
    c, m0 = np.asarray(c_f, dtype=np.float64), np.asarray(m0_ohm, dtype=np.float64)
    drive = current_a * m0
    return drive - (drive - v_reset_v) * np.exp(-time_s / (m0 * c))   # eq. (1), V(t) at t = T


def trim_codes(cells: CellParameters, neuron: NeuronParams, trim_current_a: float, trim_bits: int,
               trim_range_v: float, *, memristor: MemristorParams):
    """Each cell's trim DAC code (int64 array): the threshold V_th,j' that makes the cell's
    time to threshold at I_ref = ``trim_current_a`` the nominal cell's (:func:`threshold_for_time_v`
    of T_nominal), as a signed ``trim_bits`` code of LSB = trim_range_v / 2^b,

        code_j = clip(round((V_th,j' - V_th,j) / LSB), -2^(b-1), 2^(b-1) - 1).

    Raises ParameterError if the nominal cell does not fire at I_ref (I_ref M0 <= V_th)."""
    bits = check_integer(trim_bits, "trim_codes: trim_bits", minimum=1, maximum=MAX_TRIM_BITS)
    if not trim_current_a * memristor.m0_ohm > neuron.v_th_v:
        raise ParameterError(f"NeuronMismatch.trim_current_a: {trim_current_a!r} is below the nominal cell's "
                             f"rheobase V_th / M0 = {neuron.v_th_v / memristor.m0_ohm:.4g} A (it never fires there)")
    t_nom = threshold_time_s(neuron.c_f, memristor.m0_ohm, neuron.v_th_v, neuron.v_reset_v, trim_current_a)
    target = threshold_for_time_v(cells.c_f, cells.m0_ohm, neuron.v_reset_v, trim_current_a, t_nom)
    lsb = trim_range_v / 2.0**bits                                        # the DAC's step
    half = 2 ** (bits - 1)
    return np.clip(np.rint((target - cells.v_th_v) / lsb), -half, half - 1).astype(np.int64)  # quantised, clipped


def trim_thresholds(cells: CellParameters, neuron: NeuronParams, trim_current_a: float, trim_bits: int,
                    trim_range_v: float, *, memristor: MemristorParams) -> CellParameters:
    """``cells`` with their thresholds trimmed (the other arrays as they are):
    V_th,j + code_j LSB (:func:`trim_codes`), kept V_TH_MIN_FRACTION of the nominal swing above
    V_reset as the draw keeps it (binds only for a trim range near the swing). A pure function;
    nominal cells get code 0 and stay as they are."""
    code = trim_codes(cells, neuron, trim_current_a, trim_bits, trim_range_v, memristor=memristor)
    lsb = trim_range_v / 2.0**trim_bits
    v_floor = neuron.v_reset_v + V_TH_MIN_FRACTION * (neuron.v_th_v - neuron.v_reset_v)
    return cells._replace(v_th_v=np.maximum(cells.v_th_v + code * lsb, v_floor))   # the trimmed comparator
