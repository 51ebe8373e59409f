"""Hardware profiles and the energy ledger: counted events times priced costs, plus analog terms.

A run writes its counters (:class:`RunCounters`, JSON): per network the crossbar's event
counts (:class:`hwsim.crossbar.TileCounters`) and the neuron population's analog energy
terms (:class:`hwsim.neuron.StepEnergy`). A profile (TOML, ``hwsim/profiles/``) prices
them; :func:`energy_report` turns both into an energy breakdown:

    neurons         analog: source energy x (profile C / run C)     digital: neuron steps x E_update
    synaptic_reads  memristive: V_read^2 t_pulse sum(G+ + G-) over cells read;  digital: events x E_synop
    drivers         word-line segments driven x E_row
    sensing         column integrations x P_sense x t_pulse
    routing         row reads delivered to tiles (segments) x (E_spike + mean hops x E_hop)
    static          (tiles x P_tile + neurons x P_neuron) x duration

Every event is a row read's: a crossbar reads a spiking row once per step, so the neurons'
spikes (a cell may fire twice in a step) price nothing themselves; they divide the energy
per spike, and 1 - row reads / spikes is the fraction the synapses do not see.

The C ratio is the scaling rule of ``memristive-scaled.toml``: same devices, voltages and
currents, every time scaled with C, so every dynamic energy scales with C.

References
----------
Davies et al. 2018 (Loihi, IEEE Micro 38(1), Table 1); Merolla et al. 2014 (TrueNorth,
Science 345:668); Pirozzo et al. 2025, Section 3.2 (C, V_th, dt).
"""

from __future__ import annotations

import json
import math
import os
import sys
import tomllib
from dataclasses import asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from .errors import MemslamError, ParameterError
from .guard import plain_limit_message, read_text
from .io import atomic_write_text, dumps_json
from .params import check_bool, check_number

__all__ = [
    "Profile",
    "NetworkCounters",
    "RunCounters",
    "EnergyReport",
    "COMPONENTS",
    "builtin_profiles",
    "load_profile",
    "network_counters",
    "save_counters",
    "load_counters",
    "counters_from_dict",
    "energy_report",
    "spike_line",
    "unseen_fraction",
]

COMPONENTS = ("neurons", "synaptic_reads", "drivers", "sensing", "routing", "h_bridges", "static")
COUNTERS_FORMAT = "memslam-counters"
COUNTERS_VERSION = 2
#: version 1 (before the neurons' spikes were counted) is read too: its ``spikes`` are unknown (None)
_READ_VERSIONS = (1, 2)


# ---------------------------------------------------------------------------------------
# Profiles
# ---------------------------------------------------------------------------------------

#: input guard: the largest value of a profile's price that makes physical sense (SI): a read
#: voltage of 100 V, a pulse of 1 s, a capacitor of 1 F, 1 J per event, 1 kW of static power
_PROFILE_MAX = {"v_read_v": 100.0, "t_pulse_s": 1.0, "neuron_c_f": 1.0, "neuron_step_j": 1.0,
                "synaptic_event_j": 1.0, "driver_row_activation_j": 1.0, "sensing_power_w": 1e3,
                "routing_delivery_j": 1.0, "routing_hop_j": 1.0, "routing_mean_hops": 1e6,
                "polarity_toggle_j": 1.0, "static_tile_w": 1e3, "static_neuron_w": 1e3}


@dataclass(frozen=True)
class Profile:
    """Prices of one hardware target (docs/design.md#energy-ledger; each number's source is in
    its TOML file). SI units; every price is >= 0 and at most its ``_PROFILE_MAX`` bound;
    0, the default, leaves that cost out.

    Attributes
    ----------
    name, kind, description, sources : the profile's name, ``"memristive"`` or
        ``"digital"``, one line on it, and where its numbers come from.
    v_read_v, t_pulse_s : a read's voltage (V) and pulse (s): a memristive profile prices each
        read V_read^2 t_pulse sum(G+ + G-); the pulse also times the sensing.
    analog_neuron : the neurons cost the run's analog source energy x neuron_c_f / the run's
        C (the scaling rule of memristive-scaled); False (default): no analog term.
    neuron_c_f : the profile's membrane capacitance (F), > 0 with analog_neuron.
    neuron_step_j : J per neuron update (digital neurons).
    synaptic_event_j : J per programmed cell read (digital synapses).
    driver_row_activation_j : J per word-line segment driven.
    sensing_power_w : W per column integration, for t_pulse.
    routing_delivery_j, routing_hop_j, routing_mean_hops : J per spike delivered to a tile,
        J per mesh hop, and the mean hops of a delivery.
    polarity_toggle_j : J per H-bridge flip of the alternating reset.
    static_tile_w, static_neuron_w : leakage per tile and per neuron (W), times the run's duration.
    """

    name: str = "custom"
    kind: str = "memristive"
    description: str = ""
    sources: tuple[str, ...] = ()
    v_read_v: float = 0.0
    t_pulse_s: float = 0.0
    analog_neuron: bool = False
    neuron_c_f: float = 0.0
    neuron_step_j: float = 0.0
    synaptic_event_j: float = 0.0
    driver_row_activation_j: float = 0.0
    sensing_power_w: float = 0.0
    routing_delivery_j: float = 0.0
    routing_hop_j: float = 0.0
    routing_mean_hops: float = 0.0
    polarity_toggle_j: float = 0.0
    static_tile_w: float = 0.0
    static_neuron_w: float = 0.0

    def __post_init__(self) -> None:
        where = f"profile {self.name!r}"
        for name in ("name", "kind", "description"):
            if not isinstance(getattr(self, name), str):
                raise ParameterError(f"{where}: {name} must be a string")
        if self.kind not in ("memristive", "digital"):
            raise ParameterError(f"{where}: kind must be 'memristive' or 'digital', got {self.kind!r}")
        if isinstance(self.sources, str) or not all(isinstance(s, str) for s in self.sources):
            raise ParameterError(f"{where}: sources must be a list of strings")
        object.__setattr__(self, "sources", tuple(self.sources))
        check_bool(self.analog_neuron, f"{where}: analog_neuron")
        for f in fields(self):
            if f.type == "float":
                object.__setattr__(self, f.name, check_number(getattr(self, f.name), f"{where}: {f.name}", nonneg=True,
                                                              maximum=_PROFILE_MAX.get(f.name)))
        if self.analog_neuron and not self.neuron_c_f > 0:
            raise ParameterError(f"{where}: analog_neuron needs neuron_c_f > 0")


def _profile_files() -> dict[str, Any]:
    folder = resources.files("hwsim") / "profiles"
    return {p.name[:-5]: p for p in folder.iterdir() if p.name.endswith(".toml")}


def builtin_profiles() -> list[str]:
    """Names of the profiles shipped with memslam."""
    return sorted(_profile_files())


def _profile_from_mapping(data: Mapping[str, Any], source: str) -> Profile:
    known = {f.name for f in fields(Profile)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ParameterError(f"{source}: unknown key {unknown[0]!r} for a profile (known: {', '.join(sorted(known))})")
    try:
        return Profile(**dict(data))
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from None


def load_profile(name: str) -> Profile:
    """A shipped profile by name, or a profile TOML file by path (ending in .toml)."""
    files = _profile_files()
    if name in files:
        try:
            data = tomllib.loads(files[name].read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as exc:  # pragma: no cover - shipped files are tested
            raise ParameterError(f"profile {name}: invalid TOML: {exc}") from None
        return _profile_from_mapping(data, f"profile {name}")
    if name.endswith(".toml"):
        from .params import load_toml_table

        p = Path(name)
        if not p.exists():
            raise ParameterError(f"{p}: profile file not found")
        return _profile_from_mapping(load_toml_table(p), str(p))
    raise ParameterError(f"unknown profile {name!r} (known: {', '.join(sorted(files))}; or a path to a .toml file)")


# ---------------------------------------------------------------------------------------
# Counters
# ---------------------------------------------------------------------------------------

_INT_COUNTS = ("n_tiles", "tile_rows", "tile_cols", "steps", "n_neurons", "row_activations",
               "cell_reads", "column_integrations", "synaptic_events", "output_spikes", "polarity_toggles")
_FLOAT_COUNTS = ("read_conductance_s", "neuron_c_f", "neuron_source_j", "neuron_memristor_j",
                 "neuron_reset_j")
#: what a counters file must hold per network, by version: every count memslam writes
#: (version 1 had no ``spikes``; in version 2 they may be null: not counted). A count left
#: out is not a count of zero: it is refused by name, never priced as nothing
_REQUIRED_COUNTS = {1: _INT_COUNTS + _FLOAT_COUNTS, 2: _INT_COUNTS + ("spikes",) + _FLOAT_COUNTS}
#: the shortest duration a counters file may give: the smallest normal double (2.2e-308 s);
#: a subnormal one (5e-324 s) turns every power into infinity
MIN_DURATION_S = sys.float_info.min


_MAX_COUNT = 2**63 - 1   # what a hardware counter of 64 bits holds
#: the largest conductance a cell read may add to read_conductance_s (1 kS: a 1 mohm device)
MAX_CELL_CONDUCTANCE_S = 1e3


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


@dataclass(frozen=True)
class NetworkCounters:
    """Totals of one network (one crossbar and its neuron population) over a run
    (docs/design.md#energy-ledger).

    ``spikes`` are the neurons' spikes, every firing (a cell may fire twice in a step); None:
    not counted (no population, a version-1 file). ``output_spikes`` are the row reads: per
    step one per neuron that fired, however often, the rows the synapses read at the next
    step. ``row_activations`` are the word-line segments those reads drive (one per tile).
    """

    n_tiles: int = 0
    tile_rows: int = 64
    tile_cols: int = 64
    steps: int = 0
    n_neurons: int = 0
    row_activations: int = 0
    cell_reads: int = 0
    column_integrations: int = 0
    synaptic_events: int = 0
    output_spikes: int = 0
    polarity_toggles: int = 0
    spikes: int | None = None
    read_conductance_s: float = 0.0
    neuron_c_f: float = 0.0
    neuron_source_j: float = 0.0
    neuron_memristor_j: float = 0.0
    neuron_reset_j: float = 0.0
    per_tile: Mapping[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        for name in _INT_COUNTS + ("spikes",) * (self.spikes is not None):
            v = getattr(self, name)
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= _MAX_COUNT:
                raise ParameterError(f"counter {name}: expected an integer in 0..2^63 - 1, got {_short(v)}")
            object.__setattr__(self, name, v)
        for name in _FLOAT_COUNTS:
            object.__setattr__(self, name, check_number(getattr(self, name), f"counter {name}", nonneg=True))
        if self.read_conductance_s > self.cell_reads * MAX_CELL_CONDUCTANCE_S:
            raise ParameterError(f"counter read_conductance_s: {self.read_conductance_s!r} S over {self.cell_reads} "
                                 f"cell reads is more than {MAX_CELL_CONDUCTANCE_S:g} S per read (no device conducts so)")
        if self.per_tile is not None and not isinstance(self.per_tile, Mapping):
            raise ParameterError(f"counter per_tile: expected an object, got {_short(self.per_tile)}")

    @property
    def neuron_steps(self) -> int:
        return self.n_neurons * self.steps


@dataclass(frozen=True)
class RunCounters:
    """Counters of a run: its duration (s) and one :class:`NetworkCounters` per network."""

    duration_s: float
    networks: Mapping[str, NetworkCounters]

    def __post_init__(self) -> None:
        object.__setattr__(self, "duration_s", check_number(self.duration_s, "counters: duration_s", positive=True))
        if not self.networks:
            raise ParameterError("counters: no networks")

    def total(self, name: str) -> float:
        return sum(getattr(n, name) for n in self.networks.values())

    def spikes(self) -> int | None:
        """The neurons' spikes of every network; None when a network did not count them."""
        counts = [n.spikes for n in self.networks.values()]
        return None if None in counts else int(sum(counts))

    def row_reads(self) -> int:
        """The crossbars' row reads (``output_spikes``): a spiking row once per step."""
        return int(self.total("output_spikes"))

    def spike_line(self) -> str:
        """The spikes against the row reads in words (:func:`spike_line`)."""
        return spike_line(self.spikes(), self.row_reads())

    def to_dict(self) -> dict[str, Any]:
        nets = {}
        for key, n in self.networks.items():
            d = asdict(n)
            if d["per_tile"] is None:
                del d["per_tile"]
            nets[key] = d
        return {"format": COUNTERS_FORMAT, "version": COUNTERS_VERSION, "duration_s": self.duration_s,
                "networks": nets}


def network_counters(crossbar, population=None, per_tile: bool = False) -> NetworkCounters:
    """Collect the counters of a :class:`~hwsim.crossbar.Crossbar` and its
    :class:`~hwsim.neuron.MLIFPopulation` (analog terms since the population was built)."""
    c = crossbar.counters()
    t = c.totals()
    kw: dict[str, Any] = {k: t[k] for k in ("n_tiles", "tile_rows", "tile_cols", "steps", "n_neurons",
                                            "row_activations", "cell_reads", "column_integrations",
                                            "synaptic_events", "output_spikes", "read_conductance_s")}
    if population is not None:
        e = population.energy_total
        kw.update(neuron_c_f=population.neuron.c_f, neuron_source_j=e.source_j,
                  neuron_memristor_j=e.memristor_j, neuron_reset_j=e.reset_j,
                  polarity_toggles=int(getattr(population, "toggles", 0)), spikes=int(population.spike_total))
    if per_tile:
        d = c.to_dict()
        kw["per_tile"] = dict(d["per_tile"], output_spikes_per_column_band=d["output_spikes_per_column_band"])
    return NetworkCounters(**kw)


def counters_from_dict(data: Any, source: str = "counters") -> RunCounters:
    """Validate a parsed counters document (the JSON form of :meth:`RunCounters.to_dict`)."""
    if not isinstance(data, dict):
        raise ParameterError(f"{source}: expected a JSON object at the top level")
    if data.get("format") != COUNTERS_FORMAT:
        raise ParameterError(f"{source}: not a memslam counters file (\"format\" must be {COUNTERS_FORMAT!r})")
    version = data.get("version")
    if type(version) is not int or version not in _READ_VERSIONS:   # True == 1 in Python
        raise ParameterError(f"{source}: unsupported counters version {version!r} "
                             f"(this memslam reads versions {', '.join(map(str, _READ_VERSIONS))})")
    for key in ("duration_s", "networks"):
        if key not in data:
            raise ParameterError(f"{source}: missing key {key!r}")
    try:
        duration_s = check_number(data["duration_s"], "duration_s", positive=True)
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from None
    if duration_s < MIN_DURATION_S:
        raise ParameterError(f"{source}: duration_s = {duration_s!r} s is subnormal (below {MIN_DURATION_S:.3g} s): "
                             "every power of the report would be infinite")
    if not isinstance(data["networks"], dict):
        raise ParameterError(f"{source}: \"networks\" must be an object of network name -> counters")
    known = {f.name for f in fields(NetworkCounters)}
    nets = {}
    for name, d in data["networks"].items():
        if not isinstance(d, dict):
            raise ParameterError(f"{source}: network {name!r}: expected an object of counters")
        unknown = sorted((set(d) - known) | (set(d) & {"spikes"} if version == 1 else set()))
        if unknown:
            raise ParameterError(f"{source}: network {name!r}: unknown counter {unknown[0]!r}")
        missing = [k for k in _REQUIRED_COUNTS[version] if k not in d]
        if missing:  # a count left out is not a count of zero
            raise ParameterError(f"{source}: network {name!r}: missing counter {missing[0]!r} (a count left out "
                                 f"is not a count of zero; version {version} files hold {len(_REQUIRED_COUNTS[version])} "
                                 "counters per network)")
        try:
            nets[str(name)] = NetworkCounters(**d)
        except ParameterError as exc:
            raise ParameterError(f"{source}: network {name!r}: {exc}") from None
    try:
        return RunCounters(duration_s=duration_s, networks=nets)
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from None


def save_counters(path: str | os.PathLike, counters: RunCounters) -> Path:
    """Write counters as JSON, atomically."""
    return atomic_write_text(path, dumps_json(counters.to_dict(), "counters", indent=1) + "\n")


def load_counters(path: str | os.PathLike) -> RunCounters:
    """Read counters from JSON; a missing file, bad JSON or a bad field is a one-line error."""
    p = Path(path)
    if p.suffix.lower() == ".parquet":
        raise MemslamError(f"{p}: Parquet counters are not supported yet (pyarrow is not a memslam "
                           "dependency); write JSON with hwsim.energy.save_counters")
    text = read_text(p, "counters file")
    try:
        data = json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise MemslamError(f"{p}: invalid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise MemslamError(f"{p}: invalid JSON: nested too deeply") from None
    except ValueError as exc:  # NaN or Infinity (not JSON), or an integer of too many digits
        raise MemslamError(f"{p}: invalid JSON: {plain_limit_message(exc)}") from None
    return counters_from_dict(data, str(p))


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number (JSON has no NaN or Infinity)")


def unseen_fraction(spikes: int | None, row_reads: int) -> float | None:
    """1 - row reads / spikes: the fraction of the neurons' spikes the synapses do not see (a
    cell's second spike in a step, docs/design.md#energy-ledger); None when the spikes were
    not counted or there were none."""
    return 1.0 - row_reads / spikes if spikes else None


def spike_line(spikes: int | None, row_reads: int) -> str:
    """``N spikes, R row reads (U % of the spikes unseen by the synapses)``: the neurons'
    spikes against the crossbar's reads, a spiking row once per step (docs/design.md#energy-ledger)."""
    if spikes is None:
        return f"spikes not counted (a counters file of version 1), {row_reads} row reads"
    u = unseen_fraction(spikes, row_reads)
    unseen = f"{u:.1%}" if u is not None else "n/a"
    return f"{spikes} spikes, {row_reads} row reads ({unseen} of the spikes unseen by the synapses)"


# ---------------------------------------------------------------------------------------
# The ledger
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class EnergyReport:
    """Energy breakdown of one run under one profile (J, W). ``spikes`` are the neurons'
    (None: not counted), ``row_reads`` the crossbars' (a spiking row once per step)."""

    profile: str
    duration_s: float
    components_j: Mapping[str, float]
    spikes: int | None
    synaptic_events: int
    row_reads: int = 0

    @property
    def total_energy_j(self) -> float:
        return float(sum(self.components_j.values()))

    @property
    def average_power_w(self) -> float:
        return self.total_energy_j / self.duration_s

    @property
    def energy_per_second_j(self) -> float:
        """Energy per second of run time (numerically the average power)."""
        return self.total_energy_j / self.duration_s

    @property
    def energy_per_spike_j(self) -> float:
        """The total per neuron spike (NaN without counted spikes)."""
        return self.total_energy_j / self.spikes if self.spikes else math.nan

    @property
    def spikes_unseen_fraction(self) -> float:
        """1 - row reads / spikes: the spikes the synapses do not see, a cell's second spike
        in a step (docs/design.md#energy-ledger); NaN without counted spikes."""
        u = unseen_fraction(self.spikes, self.row_reads)
        return u if u is not None else math.nan

    @property
    def energy_per_synaptic_event_j(self) -> float:
        return self.total_energy_j / self.synaptic_events if self.synaptic_events else math.nan

    @property
    def synaptic_read_energy_per_event_j(self) -> float:
        """The synaptic-read component alone per synaptic event (Loihi's 23.6 pJ compares to this)."""
        return self.components_j["synaptic_reads"] / self.synaptic_events if self.synaptic_events else math.nan

    def to_dict(self) -> dict[str, Any]:
        nan_none = lambda x: None if isinstance(x, float) and math.isnan(x) else x  # noqa: E731
        return {
            "profile": self.profile, "duration_s": self.duration_s,
            "total_energy_j": self.total_energy_j, "average_power_w": self.average_power_w,
            "energy_per_second_j": self.energy_per_second_j,
            "energy_per_spike_j": nan_none(self.energy_per_spike_j),
            "energy_per_synaptic_event_j": nan_none(self.energy_per_synaptic_event_j),
            "synaptic_read_energy_per_event_j": nan_none(self.synaptic_read_energy_per_event_j),
            "spikes": self.spikes, "row_reads": self.row_reads,
            "spikes_unseen_fraction": nan_none(self.spikes_unseen_fraction),
            "synaptic_events": self.synaptic_events, "breakdown_j": dict(self.components_j),
        }


def network_energy(n: NetworkCounters, profile: Profile, duration_s: float) -> dict[str, float]:
    """Energy of each component (J) for one network's counters under ``profile``."""
    p = profile
    if p.analog_neuron:
        if n.neuron_c_f <= 0 and n.neuron_source_j > 0:
            raise ParameterError("counters: neuron energies without neuron_c_f (the C of the run)")
        scale = p.neuron_c_f / n.neuron_c_f if n.neuron_c_f > 0 else 0.0  # scaling rule (memristive-scaled.toml)
        neurons = n.neuron_source_j * scale + n.neuron_steps * p.neuron_step_j
    else:
        neurons = n.neuron_steps * p.neuron_step_j
    if p.kind == "memristive":
        reads = p.v_read_v**2 * p.t_pulse_s * n.read_conductance_s  # E = V^2 G t over every cell read
    else:
        reads = 0.0
    reads += n.synaptic_events * p.synaptic_event_j
    return {
        "neurons": neurons,
        "synaptic_reads": reads,
        "drivers": n.row_activations * p.driver_row_activation_j,
        "sensing": n.column_integrations * p.sensing_power_w * p.t_pulse_s,
        "routing": n.row_activations * (p.routing_delivery_j + p.routing_mean_hops * p.routing_hop_j),
        # the H-bridges of the alternating reset (docs/design.md#alternating-reset)
        "h_bridges": n.polarity_toggles * p.polarity_toggle_j,
        "static": (n.n_tiles * p.static_tile_w + n.n_neurons * p.static_neuron_w) * duration_s,
    }


def energy_report(counters: RunCounters, profile: Profile) -> EnergyReport:
    """The energy ledger of a run under a profile, summed over its networks."""
    comp = dict.fromkeys(COMPONENTS, 0.0)
    for n in counters.networks.values():
        for k, v in network_energy(n, profile, counters.duration_s).items():
            comp[k] += v
    total = sum(comp.values())
    for k, v in list(comp.items()) + [("total", total)]:
        if not math.isfinite(v):
            raise ParameterError(f"profile {profile.name!r}: the {k} energy of these counters is not a finite "
                                 f"number ({v!r}): a counter or a price is out of any physical range")
    return EnergyReport(profile=profile.name, duration_s=counters.duration_s, components_j=comp,
                        spikes=counters.spikes(), synaptic_events=int(counters.total("synaptic_events")),
                        row_reads=counters.row_reads())
