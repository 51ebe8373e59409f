"""Device and neuron parameters: frozen dataclasses with the paper's defaults.

Units are SI and are part of every field name. Parameters load from and save to TOML;
unknown keys and out-of-range values are errors that name the key. The checks every
parameter class of memslam uses are here too: :func:`check_number`,
:func:`check_integer`, :func:`check_vector3`, :func:`check_bool`, and
:func:`check_field`, which checks a field of a frozen dataclass in place.

References
----------
Pirozzo et al. 2025, Sections 3.2 (MLIF neuron) and 3.3 (HP memristor, eqs. 3-12);
the corrected constants c5 and c6 follow docs/errata.md#memristor-constants.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable, Mapping, TypeVar

import numpy as np
import tomli_w

from .errors import MemslamError, ParameterError
from .io import atomic_write_text

__all__ = [
    "MemristorParams",
    "NeuronParams",
    "RESETS",
    "params_from_mapping",
    "load_toml_table",
    "load_params",
    "load_device_params",
    "save_params",
    "check_number",
    "check_integer",
    "integer_wanted",
    "check_vector3",
    "check_float_array",
    "check_bool",
    "check_field",
]

P = TypeVar("P")


# ---------------------------------------------------------------------------------------
# Checks of single values; ``what`` names the value in the message (e.g. "Cls.field")
# ---------------------------------------------------------------------------------------

def check_number(value: Any, what: str, *, positive: bool = False, nonneg: bool = False,
                 minimum: float | None = None, maximum: float | None = None, allow_inf: bool = False) -> float:
    """A finite real number (not a bool) as float; ``positive``: > 0, ``nonneg``: >= 0,
    and within [minimum, maximum] (the range that makes physical sense, when given).
    ``allow_inf``: +inf is taken too (a gate that is off)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{what}: expected a number, got {value!r}")
    try:
        finite = math.isfinite(value)
    except OverflowError:  # an integer beyond float
        finite = False
    if allow_inf and value == math.inf:
        return math.inf
    if not finite:
        raise ParameterError(f"{what}: must be finite{' or inf' if allow_inf else ''}, got {value!r}")
    if positive and not value > 0:
        raise ParameterError(f"{what}: must be > 0, got {value!r}")
    if nonneg and value < 0:
        raise ParameterError(f"{what}: must be >= 0, got {value!r}")
    if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        lo = "" if minimum is None else f"{minimum:g}"
        hi = "" if maximum is None else f"{maximum:g}"
        raise ParameterError(f"{what}: must be in [{lo or '-inf'}, {hi or 'inf'}], got {value!r}")
    # floats, so that equality and TOML round trips do not depend on int/float
    return float(value)


def check_integer(value: Any, what: str, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """An integer (not a bool) within [minimum, maximum] (either may be None)."""
    ok = not isinstance(value, bool) and isinstance(value, (int, np.integer))
    if ok and minimum is not None and value < minimum:
        ok = False
    if ok and maximum is not None and value > maximum:
        ok = False
    if not ok:
        raise ParameterError(f"{what}: expected {integer_wanted(minimum, maximum)}, got {value!r}")
    return int(value)


def integer_wanted(minimum: int | None, maximum: int | None, interval: str = "[{}, {}]") -> str:
    """What an integer check asks for, in words: "an integer in [1, 9]" (``interval`` formats
    the two bounds), "an integer >= 1", "an integer <= 9" or "an integer"."""
    if minimum is not None and maximum is not None:
        return "an integer in " + interval.format(minimum, maximum)
    if minimum is not None:
        return f"an integer >= {minimum}"
    if maximum is not None:
        return f"an integer <= {maximum}"
    return "an integer"


def check_vector3(value: Any, what: str, *, nonneg: bool = False) -> tuple[float, float, float]:
    """Three finite numbers (``nonneg``: each >= 0) as a tuple of floats."""
    try:
        vec = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ParameterError(f"{what}: expected 3 numbers, got {value!r}") from None
    if len(vec) != 3 or not all(math.isfinite(v) and (v >= 0 or not nonneg) for v in vec):
        raise ParameterError(f"{what}: expected 3 finite numbers{' >= 0' if nonneg else ''}, got {value!r}")
    return vec  # type: ignore[return-value]


def check_float_array(value: Any, what: str, ndim: int, expected: str, noun: str = "array",
                      error: type[MemslamError] = ParameterError) -> np.ndarray:
    """``value`` as a float64 array of ``ndim`` dimensions (``expected`` words them in the
    error, ``noun`` names a value that is no array of numbers); ``error`` is the layer's."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise error(f"{what}: not a numeric {noun}") from None
    if arr.ndim != ndim:
        raise error(f"{what}: expected {expected}, got shape {arr.shape}")
    return arr


def check_bool(value: Any, what: str) -> bool:
    """True or False (not 0/1 or a string)."""
    if not isinstance(value, bool):
        raise ParameterError(f"{what}: expected true or false, got {value!r}")
    return value


def check_field(obj: Any, name: str, check: Callable[..., Any] = check_number, **options: Any) -> Any:
    """Check field ``name`` of a (frozen) dataclass instance and store the checked value.

    The message names the field as ``Class.name``; ``options`` go to ``check``.
    """
    value = check(getattr(obj, name), f"{type(obj).__name__}.{name}", **options)
    object.__setattr__(obj, name, value)
    return value


#: physical ranges of the device parameters (SI): wide enough for any memristive device
#: and capacitor of the literature, narrow enough that no formula over- or underflows
#: (e.g. C = 1e300 F stalled ngspice for minutes)
_MEMRISTOR_RANGES = {"r_on_ohm": (1e-3, 1e12), "r_off_ohm": (1e-3, 1e12), "m0_ohm": (1e-3, 1e12),
                     "mu_v_m2_per_v_s": (1e-24, 1e-4), "d_m": (1e-10, 1e-3)}
_NEURON_RANGES = {"c_f": (1e-18, 1.0), "v_th_v": (1e-6, 100.0), "v_reset_v": (-100.0, 100.0),
                  "dt_s": (1e-12, 1.0), "clock_period_s": (0.0, 3600.0)}


@dataclass(frozen=True)
class MemristorParams:
    """HP linear-drift memristor (Strukov et al. 2008; paper Section 3.3); the defaults are the
    paper's device, with its constants as docs/errata.md#memristor-constants reads them.

    Attributes
    ----------
    r_on_ohm : resistance when fully doped, w = D (ohm, 1e-3..1e12); 100 ohm.
    r_off_ohm : resistance when undoped, w = 0 (ohm, 1e-3..1e12); 20 kohm.
    m0_ohm : initial memristance M(0) (ohm), strictly between R_ON and R_OFF; 16 kohm.
    mu_v_m2_per_v_s : average dopant mobility mu_v (m^2 V^-1 s^-1, 1e-24..1e-4); 1e-14.
    d_m : thickness D of the TiO2 film (m, 1e-10..1e-3); 10 nm.
    """

    r_on_ohm: float = 100.0
    r_off_ohm: float = 20e3
    m0_ohm: float = 16e3
    mu_v_m2_per_v_s: float = 1e-14
    d_m: float = 10e-9

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi = _MEMRISTOR_RANGES.get(f.name, (None, None))
            check_field(self, f.name, positive=True, minimum=lo, maximum=hi)
        if not self.r_on_ohm < self.m0_ohm < self.r_off_ohm:
            raise ParameterError(
                "MemristorParams: need r_on_ohm < m0_ohm < r_off_ohm, got "
                f"r_on_ohm={self.r_on_ohm:g}, m0_ohm={self.m0_ohm:g}, r_off_ohm={self.r_off_ohm:g}")

        if not all(math.isfinite(c) and c != 0 for c in (self.k_ohm_per_c, self.c5_v_s, self.c6_v_s)):
            raise ParameterError("MemristorParams: the drift constant k or the flux bounds c5, c6 (eqs. 6, 12) "
                                 "are not finite numbers for these values")

    # --- derived constants (all in SI) -------------------------------------------------
    @property
    def k_ohm_per_c(self) -> float:
        """k = (R_ON - R_OFF) mu_v R_ON / D^2 (eq. 6); negative (docs/errata.md#memristor-constants)."""
        return (self.r_on_ohm - self.r_off_ohm) * self.mu_v_m2_per_v_s * self.r_on_ohm / self.d_m**2

    @property
    def c1_c(self) -> float:
        """Charge at which M reaches R_OFF: c1 = (R_OFF - M0)/k (eq. 7)."""
        return (self.r_off_ohm - self.m0_ohm) / self.k_ohm_per_c

    @property
    def c2_c(self) -> float:
        """Charge at which M reaches R_ON: c2 = (R_ON - M0)/k (eq. 7)."""
        return (self.r_on_ohm - self.m0_ohm) / self.k_ohm_per_c

    @property
    def c3_v_s(self) -> float:
        """c3 = -(R_OFF - M0)^2 / (2k) (eq. 12, as printed)."""
        return -((self.r_off_ohm - self.m0_ohm) ** 2) / (2.0 * self.k_ohm_per_c)

    @property
    def c4_v_s(self) -> float:
        """c4 = -(R_ON - M0)^2 / (2k) (eq. 12, as printed)."""
        return -((self.r_on_ohm - self.m0_ohm) ** 2) / (2.0 * self.k_ohm_per_c)

    @property
    def c5_v_s(self) -> float:
        """Flux where M = R_OFF: c5 = (R_OFF^2 - M0^2)/(2k) (eq. 12 corrected, docs/errata.md#memristor-constants)."""
        return (self.r_off_ohm**2 - self.m0_ohm**2) / (2.0 * self.k_ohm_per_c)

    @property
    def c6_v_s(self) -> float:
        """Flux where M = R_ON: c6 = (R_ON^2 - M0^2)/(2k) (eq. 12 corrected, docs/errata.md#memristor-constants)."""
        return (self.r_on_ohm**2 - self.m0_ohm**2) / (2.0 * self.k_ohm_per_c)


RESETS = ("paper", "alternating")


@dataclass(frozen=True)
class NeuronParams:
    """MLIF neuron: membrane capacitor, threshold and reset (paper Section 3.2, Fig. 1); the
    defaults are the paper's circuit.

    Attributes
    ----------
    c_f : membrane capacitance C (F, 1e-18..1); 0.9 uF.
    v_th_v : threshold voltage V_th (V, 1e-6..100, above v_reset_v) at which the reset switch closes; 20 mV.
    v_reset_v : voltage the membrane is reset to (V, -100..100); 0 V.
    dt_s : sampling period of eq. (2) and of the network update (s, 1e-12..1); 1 ms
        (docs/design.md#time-and-dt).
    reset : "paper" (default: the membrane to V_reset) or "alternating" (also flips the
        memristor's orientation, docs/design.md#alternating-reset).
    clock_period_s : the alternating reset's clock, which flips every orientation once per
        period (s, 0..3600, a whole number of dt_s; 0: no clock); 0.1 s, so that a cell below
        the rheobase, which never resets, is driven back too (docs/design.md#alternating-reset).
    """

    c_f: float = 9e-7
    v_th_v: float = 0.02
    v_reset_v: float = 0.0
    dt_s: float = 1e-3
    reset: str = "paper"
    clock_period_s: float = 0.1

    def __post_init__(self) -> None:
        if self.reset not in RESETS:
            raise ParameterError(f"NeuronParams.reset: expected one of {', '.join(map(repr, RESETS))}, "
                                 f"got {self.reset!r}")
        for f in fields(self):
            if f.name != "reset":
                lo, hi = _NEURON_RANGES.get(f.name, (None, None))
                check_field(self, f.name, positive=f.name in ("c_f", "dt_s", "v_th_v"),
                            nonneg=f.name == "clock_period_s", minimum=lo, maximum=hi)
        ratio = self.clock_period_s / self.dt_s
        if self.clock_period_s > 0 and abs(ratio - round(ratio)) > 1e-9 * max(ratio, 1.0):
            raise ParameterError(f"NeuronParams.clock_period_s: must be a whole number of dt_s = {self.dt_s:g} s, "
                                 f"got {self.clock_period_s!r}")
        if not self.v_reset_v < self.v_th_v:
            raise ParameterError(
                f"NeuronParams: need v_reset_v < v_th_v, got v_reset_v={self.v_reset_v:g}, "
                f"v_th_v={self.v_th_v:g}")


def params_from_mapping(cls: type[P], data: Mapping[str, Any], source: str = "") -> P:
    """Build a parameter dataclass from a mapping; unknown keys are errors naming the key."""
    where = f"{source}: " if source else ""
    if not isinstance(data, Mapping):
        raise ParameterError(f"{where}expected a table of {cls.__name__} keys, got {data!r}")
    known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - known)
    if unknown:
        raise ParameterError(
            f"{where}unknown key {unknown[0]!r} for {cls.__name__} (known: {', '.join(sorted(known))})")
    try:
        return cls(**dict(data))
    except MemslamError as exc:   # any layer's check of a value: named with its source
        raise ParameterError(f"{where}{exc}") from None


def load_toml_table(path: str | os.PathLike) -> dict[str, Any]:
    """Read a TOML file; a missing, unreadable, non-UTF-8 or malformed file is a one-line
    ParameterError (the TOML error names the line and column)."""
    from .guard import read_text

    p = Path(path)
    try:
        text = read_text(p, "TOML file")
    except ParameterError:
        raise
    except MemslamError as exc:
        raise ParameterError(str(exc)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: invalid TOML: {exc}") from None
    except RecursionError:
        raise ParameterError(f"{p}: invalid TOML: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ParameterError(f"{p}: invalid TOML: {' '.join(str(exc).split())[:200]}") from None


def load_params(cls: type[P], path: str | os.PathLike, table: str | None = None) -> P:
    """Load ``cls`` from a TOML file, from its top level or from ``[table]``."""
    data: Any = load_toml_table(path)
    source = str(path)
    if table is not None:
        if table not in data:
            raise ParameterError(f"{path}: no [{table}] table")
        data = data[table]
        source = f"{path} [{table}]"
    return params_from_mapping(cls, data, source)


def load_device_params(path: str | os.PathLike) -> tuple[NeuronParams, MemristorParams]:
    """A neuron and its memristor from the ``[neuron]`` and ``[memristor]`` tables of a TOML file.

    Either table may be missing (defaults); another table is an error naming it.
    """
    data = load_toml_table(path)
    unknown = sorted(set(data) - {"neuron", "memristor"})
    if unknown:
        raise ParameterError(f"{path}: unknown table [{unknown[0]}] (known: [neuron], [memristor])")
    return (params_from_mapping(NeuronParams, data.get("neuron", {}), f"{path} [neuron]"),
            params_from_mapping(MemristorParams, data.get("memristor", {}), f"{path} [memristor]"))


def save_params(params: Any, path: str | os.PathLike, table: str | None = None) -> Path:
    """Write a parameter dataclass to TOML atomically (round-trips with :func:`load_params`)."""
    data = dataclasses.asdict(params)
    doc = {table: data} if table else data
    return atomic_write_text(path, tomli_w.dumps(doc))
