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
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from .params import MemristorParams, NeuronParams, check_field, check_integer

__all__ = ["NeuronMismatch", "CellParameters", "cell_parameters", "nominal_cells", "Z_MAX", "V_TH_MIN_FRACTION",
           "R_OFF_MIN_GAP", "M0_MARGIN"]

#: truncation of the standard normal deviates (|z| <= 3: 0.27 % of the draws are clipped)
Z_MAX = 3.0
#: a drawn threshold is at least this fraction of the nominal swing V_th - V_reset above V_reset
V_TH_MIN_FRACTION = 0.1
#: a drawn R_OFF is at least (1 + this) R_ON
R_OFF_MIN_GAP = 0.1
#: a drawn M0 keeps this relative distance from R_ON and R_OFF
M0_MARGIN = 0.01

_RANGES = {"c_sigma": 0.3, "v_th_sigma_v": 0.01, "m0_sigma": 1.0, "r_on_sigma": 1.0, "r_off_sigma": 1.0}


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
    """

    c_sigma: float = 0.0
    v_th_sigma_v: float = 0.0
    m0_sigma: float = 0.0
    r_on_sigma: float = 0.0
    r_off_sigma: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "seed":
                check_field(self, "seed", check_integer, minimum=0)
            else:
                check_field(self, f.name, minimum=0.0, maximum=_RANGES[f.name])

    @property
    def ideal(self) -> bool:
        """Whether every spread is zero (every cell the nominal one)."""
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
    ``mismatch.seed``, so a spread set to zero leaves the other draws as they were."""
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
    return CellParameters(c_f, v_th, m0, r_on, r_off, k)
