"""The energy-accuracy frontier of the memristive pose cells (issue 32, item 6; not a test).

    .venv/bin/python benchmarks/energy_frontier.py [--seeds 2] [--fraction 0.5] [--workers 2]
        [--wire-ohm 2] [--out benchmarks/results] [--price-only]

The knobs of a design (docs/devices.md#energy-and-accuracy), on the same flight
(``benchmarks/tolerance_flights/box_laps.tum``, its first ``--fraction``, ``--seeds`` seeds):

- the read: pulse voltage ``V_read`` and width ``t_pulse``. The weights are currents: a
  weight of W amperes delivers the charge W dt per step, so a read of V_read for t_pulse
  needs a differential conductance of ``gain = dt / (V_read t_pulse)`` siemens per ampere of
  weight (:func:`read_gain_s_per_a`). They change the read's energy, not the dynamics.
- the synapse device range, ``s`` x the paper's [R_ON, R_OFF] = [100 ohm, 20 kohm].
- the neuron family ``a``: C -> a C, every pose-cell current -> a I, the neuron memristor's
  R_ON, R_OFF, M0 -> R / a (so k -> k / a^2, M(phi) -> M(phi) / a): C dV/dt = I - V/M and
  phi = int V dt are unchanged, so every spike is (to the bit for a power of two,
  tests/test_frontier.py); the neurons' energy scales with a (:func:`design_profile`).
- dt is held at 1 ms: it is not energy-only (the steps per frame, the router's cells per
  step and the per-step kernel constants change with it, and the pose cells were tuned at
  1 ms); a dt point would be a retuned network, not a knob.

Feasibility (:func:`feasibility`): the largest weight, a W_max, must fit in the device range,
``gain a W_max <= G_max - G_min``; a read pulse no longer than dt; the neuron family inside
the parameter ranges and above a current floor (:data:`MIN_CELL_CURRENT_A`).

What is flown: without wire resistance every feasible design has the nominal dynamics (the
read current is the weight current), so one run's counters are re-priced for each (the read
conductance sum decomposes as 2 G_min N_cells + gain a sum|W|, :func:`read_sums`). With wires
of ``--wire-ohm`` ohm per cell the IR drop depends on r x G only (``hwsim.wire``: w = r L G),
so a design (s, used fraction u of the range) flies as the paper's devices with r / s per
cell and ``crossbar.w_scale = W_max / u`` (:func:`flown_config`): those are the runs.

Writes OUT/energy_frontier.json (command, date, every design: knobs, feasibility, energy
breakdown, RMSE medians; the Pareto front; the cheapest design within 1.1 x the nominal
RMSE against digital-loihi and digital-loihi-sanafe), OUT/energy_frontier.png, the runs in
OUT/energy_frontier/runs.jsonl (resumable) and the profiles of the front as TOML in
OUT/energy_frontier/profiles/.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hwsim.energy import (Profile, RunCounters, counters_from_dict, energy_report,  # noqa: E402
                          load_profile)
from hwsim.errors import ParameterError  # noqa: E402
from hwsim.params import MemristorParams, NeuronParams  # noqa: E402

FLIGHT = "benchmarks/tolerance_flights/box_laps.tum"
#: the nominal accuracy kept: median RMSE within this times the nominal's
ACCURACY_FACTOR = 1.1
#: the smallest current a pose cell may be given (A): 1 nA, a hundred times the pA leakage of
#: a small CMOS switch (the bias and the global inhibition, 0.5 and 0.4 uA at a = 1, set a)
MIN_CELL_CURRENT_A = 1e-9
#: the paper's read (memristive-paper): 0.1 V held for the whole 1 ms step
PAPER_V_READ_V, PAPER_T_PULSE_S = 0.1, 1e-3
#: the grids of the knobs
V_READ_GRID_V = (0.01, 0.02, 0.05, 0.1, 0.2)
T_PULSE_GRID_S = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
RANGE_SCALES = (1.0, 10.0, 100.0)
#: the neuron family a = 2^-k (powers of two: the same spikes to the bit)
A_GRID = tuple(2.0 ** -k for k in range(0, 9))
#: the flown wire designs: (range scale s, used fraction u of the device range; None: the
#: paper's read, 0.1 V for 1 ms, which uses 0.4 % of the paper's range)
WIRE_DESIGNS = ((1.0, 1.0), (1.0, None), (10.0, 1.0), (10.0, 0.1), (100.0, 1.0))


# ---------------------------------------------------------------------------------------
# The design and its feasibility
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Design:
    """One point of the design space (docs/devices.md#energy-and-accuracy).

    Attributes
    ----------
    v_read_v : read pulse voltage (V, > 0); the paper profile's 0.1 V.
    t_pulse_s : read pulse width (s, 0 < t <= dt); the paper's 1 ms (the whole step).
    range_scale : the synapse devices' [R_ON, R_OFF] is this times the paper's [100 ohm, 20 kohm].
    a : the neuron family: C, the pose-cell currents and 1 / the neuron memristor's resistances x a.
    wire_ohm_per_cell : the crossbar's wires (ohm per cell); 0: ideal.
    dt_s : the network step (s); 1 ms, held (module docstring).
    """

    v_read_v: float = PAPER_V_READ_V
    t_pulse_s: float = PAPER_T_PULSE_S
    range_scale: float = 1.0
    a: float = 1.0
    wire_ohm_per_cell: float = 0.0
    dt_s: float = 1e-3

    def synapse(self) -> MemristorParams:
        """The synapse devices: the paper's range times ``range_scale``."""
        m = MemristorParams()
        s = self.range_scale
        return MemristorParams(r_on_ohm=m.r_on_ohm * s, r_off_ohm=m.r_off_ohm * s, m0_ohm=m.m0_ohm * s,
                               mu_v_m2_per_v_s=m.mu_v_m2_per_v_s, d_m=m.d_m)


def read_gain_s_per_a(v_read_v: float, t_pulse_s: float, dt_s: float = 1e-3) -> float:
    """Differential conductance per ampere of weight (S/A): the read V_read for t_pulse must
    carry the charge W dt of a weight W held for the step, V_read t_pulse G = W dt."""
    return dt_s / (v_read_v * t_pulse_s)


def w_max_a(a: float = 1.0) -> float:
    """The largest |weight| of the pose cells' kernel (A) in the neuron family a."""
    from slam.pose_cells import PoseCellParams, recurrent_kernel

    import numpy as np
    return a * float(np.max(np.abs(recurrent_kernel(PoseCellParams()))))


def smallest_current_a(a: float) -> float:
    """The smallest constant current of a pose cell (bias, global inhibition per spike; A)."""
    from slam.pose_cells import PoseCellParams

    p = PoseCellParams()
    return a * min(p.bias_a, p.global_inh_a_per_spike)


def used_fraction(d: Design, w_max_1_a: float) -> float:
    """The fraction of the synapse range (G_max - G_min) the largest weight takes."""
    syn = d.synapse()
    dg = 1.0 / syn.r_on_ohm - 1.0 / syn.r_off_ohm
    return read_gain_s_per_a(d.v_read_v, d.t_pulse_s, d.dt_s) * d.a * w_max_1_a / dg


def feasibility(d: Design, w_max_1_a: float) -> str:
    """'' for a feasible design, else why not (one line)."""
    if not (d.v_read_v > 0 and d.t_pulse_s > 0 and d.range_scale > 0 and d.a > 0):
        return "a knob is not positive"
    if d.t_pulse_s > d.dt_s * (1 + 1e-12):
        return f"t_pulse = {d.t_pulse_s:g} s is longer than the step dt = {d.dt_s:g} s"
    u = used_fraction(d, w_max_1_a)
    if u > 1 + 1e-12:
        return (f"the largest weight needs {u:.3g} x the synapse range (G = I dt / (V_read t_pulse) above "
                f"1/R_ON = {1 / d.synapse().r_on_ohm:.3g} S)")
    if smallest_current_a(d.a) < MIN_CELL_CURRENT_A * (1 - 1e-12):
        return f"a = {d.a:g} puts a pose-cell current at {smallest_current_a(d.a):.3g} A, under the 1 nA floor"
    try:
        neuron_family(d.a)
    except ParameterError as exc:
        return f"the neuron family a = {d.a:g} leaves a parameter range: {exc}"
    return ""


def neuron_family(a: float, neuron: NeuronParams | None = None, memristor: MemristorParams | None = None
                  ) -> tuple[NeuronParams, MemristorParams]:
    """The dynamics-preserving family: C -> a C, the neuron memristor's R_ON, R_OFF, M0 -> R / a
    (k -> k / a^2, since k = (R_ON - R_OFF) mu_v R_ON / D^2, eq. 6); the currents -> a I
    go with it (:func:`family_config`)."""
    n = neuron if neuron is not None else NeuronParams(reset="alternating")
    m = memristor if memristor is not None else MemristorParams()
    return (replace(n, c_f=n.c_f * a),
            replace(m, r_on_ohm=m.r_on_ohm / a, r_off_ohm=m.r_off_ohm / a, m0_ohm=m.m0_ohm / a))


#: the pose-cell currents of :class:`slam.pose_cells.PoseCellParams` (A): every one scales with a
CURRENT_FIELDS = ("exc_current_a", "inh_current_a", "global_inh_a_per_spike", "bias_a", "view_current_a")


def family_config(a: float) -> dict[str, Any]:
    """The Rat-SLAM config tables of the neuron family a (over the defaults)."""
    from slam.run_config import RatSlamConfig

    cfg = RatSlamConfig()
    n, m = neuron_family(a, cfg.neuron, cfg.memristor)
    out: dict[str, Any] = {"neuron": {"c_f": n.c_f}, "memristor": {"r_on_ohm": m.r_on_ohm, "r_off_ohm": m.r_off_ohm,
                                                                   "m0_ohm": m.m0_ohm}}
    for table in ("pose_cells_xyz", "pose_cells_yaw"):
        p = getattr(cfg, table)
        out[table] = {f: getattr(p, f) * a for f in CURRENT_FIELDS}
    return out


def flown_config(range_scale: float, used: float, wire_ohm_per_cell: float, w_max_1_a: float) -> dict[str, Any]:
    """The config that flies a design of synapse range ``range_scale`` using the fraction
    ``used`` of it, with wires of ``wire_ohm_per_cell``: the paper's devices with wires of
    r / s (the IR drop w = r L G depends on r x G only, hwsim.wire) and w_scale = W_max / u
    (the largest weight then takes u of the range, as in the design)."""
    if wire_ohm_per_cell == 0:
        return {}
    return {"crossbar": {"wire_ohm_per_cell": wire_ohm_per_cell / range_scale, "w_scale": w_max_1_a / used}}


# ---------------------------------------------------------------------------------------
# Flights
# ---------------------------------------------------------------------------------------

def flight_params(seeds: int, fraction: float, wire_ohm: float, w_max_1_a: float) -> list[dict]:
    """The runs: the nominal and each wire design of :data:`WIRE_DESIGNS`, ``seeds`` each."""
    out = []
    for s, u in ((None, None),) + WIRE_DESIGNS:
        if u is None and s is not None:
            u = used_fraction(Design(range_scale=s), w_max_1_a)
        cfg = {} if s is None else flown_config(s, u, wire_ohm, w_max_1_a)
        for seed in range(seeds):
            out.append({"trajectory": FLIGHT, "seed": seed, "config": cfg, "flight_fraction": fraction})
    return out


def fly(params: list[dict], store_dir: Path, workers: int) -> list[dict]:
    """Fly the runs not yet in the store (resumable); the records of those that finished."""
    from slam.runs import RunsFailed, normalise_params, run_many
    from slam.runstore import RunStore, run_id

    store = RunStore(store_dir)
    try:
        return run_many(params, store, workers=workers, progress=False, desc="frontier")
    except RunsFailed as exc:
        print(f"energy_frontier: {exc}", file=sys.stderr)
        ids = [run_id(normalise_params(p)) for p in params]
        return [r for r in store.records([i for i in ids if i in store])]


# ---------------------------------------------------------------------------------------
# Pricing
# ---------------------------------------------------------------------------------------

def read_sums(read_conductance_s: float, cell_reads: int, g_min_s: float, gain_s_per_a: float
          ) -> tuple[float, float]:
    """The read conductance sum of an ideal crossbar split into its parts: every cell read
    is a pair G_min + gain max(+-W, 0), so sum(G+ + G-) = 2 G_min N_cells + gain sum|W|.
    Returns (2 G_min N_cells in S, sum|W| over the cells read in A)."""
    g_min_part = 2.0 * g_min_s * cell_reads
    return g_min_part, (read_conductance_s - g_min_part) / gain_s_per_a


PAPER_DRIVER_J = 1e-16   # memristive-paper: word line of 64 cells x 0.1 fF charged to 0.1 V, rounded up


def design_profile(d: Design, name: str = "design") -> Profile:
    """memristive-paper's prices for design ``d``: its read (V_read, t_pulse; the sensing runs
    for t_pulse, hwsim.energy), C = a x 0.9 uF (the ledger's C ratio then scales the neurons'
    source energy by a, the family's own scaling), and the word-line driver's C V^2 at
    V_read (the profile's 1e-16 J is for 0.1 V)."""
    paper = load_profile("memristive-paper")
    return replace(paper, name=name, description=f"memslam energy frontier design {name}",
                   sources=("memslam benchmarks/energy_frontier.py: memristive-paper with the design's knobs",),
                   v_read_v=d.v_read_v, t_pulse_s=d.t_pulse_s, neuron_c_f=d.a * paper.neuron_c_f,
                   driver_row_activation_j=PAPER_DRIVER_J * (d.v_read_v / PAPER_V_READ_V) ** 2)


def design_counters(run: RunCounters, d: Design, flown_scale: float | None, w_max_1_a: float) -> RunCounters:
    """The run's counters with the read conductance sum of design ``d``.

    Ideal wires (``flown_scale`` None, a run of the paper's full-range mapping): the sum
    decomposed by :func:`read_sums` and rebuilt with the design's G_min and gain a. A wire
    run flown for the design (:func:`flown_config`): the design's devices are the flown ones
    / s, so the sum (through the wires) is the flown one / s."""
    paper = MemristorParams()
    g_min_p, dg_p = 1.0 / paper.r_off_ohm, 1.0 / paper.r_on_ohm - 1.0 / paper.r_off_ohm
    syn = d.synapse()
    nets = {}
    for key, n in run.networks.items():
        if flown_scale is None:
            _, weight_a = read_sums(n.read_conductance_s, n.cell_reads, g_min_p, dg_p / w_max_1_a)
            g = 2.0 / syn.r_off_ohm * n.cell_reads + read_gain_s_per_a(d.v_read_v, d.t_pulse_s, d.dt_s) * d.a * weight_a
        else:
            g = n.read_conductance_s / flown_scale
        nets[key] = replace(n, read_conductance_s=g)
    return RunCounters(run.duration_s, nets)


def price(run: RunCounters, d: Design, flown_scale: float | None, w_max_1_a: float) -> dict[str, float]:
    """Energy breakdown (J) of the run under design ``d``."""
    rep = energy_report(design_counters(run, d, flown_scale, w_max_1_a), design_profile(d))
    return {"total_j": rep.total_energy_j, **{k: float(v) for k, v in rep.components_j.items()}}


# ---------------------------------------------------------------------------------------
# The front
# ---------------------------------------------------------------------------------------

def pareto_front(energy: Sequence[float], rmse: Sequence[float]) -> list[int]:
    """Indices of the undominated points (no other has energy <= and rmse <=, one of them <),
    by increasing energy; of equal points the first is kept."""
    order = sorted(range(len(energy)), key=lambda i: (energy[i], rmse[i], i))
    front, best = [], math.inf
    for i in order:
        if rmse[i] < best:
            front.append(i)
            best = rmse[i]
    return front


def cheapest_within(energy: Sequence[float], rmse: Sequence[float], nominal_rmse: float,
                    factor: float = ACCURACY_FACTOR) -> int | None:
    """The index of the cheapest point whose RMSE is within ``factor`` x the nominal's (None: none)."""
    ok = [i for i in range(len(energy)) if rmse[i] <= factor * nominal_rmse]
    return min(ok, key=lambda i: (energy[i], rmse[i], i)) if ok else None


def _median(xs: Sequence[float]) -> float:
    import statistics
    return float(statistics.median(xs)) if xs else math.nan


def _design_grid(wire_ohm: float, w1: float) -> list[tuple[Design, float | None, float]]:
    """(design, flown range scale or None, used fraction) for every grid point: the ideal-wire
    grid over V_read x t_pulse x s x a (t_pulse on its grid and the t that fills the range), and per flown wire design (s, u) the V_read x a grid,
    t_pulse then following from u (t = a W_max dt / (u (G_max - G_min) V_read))."""
    out = []
    for v in V_READ_GRID_V:
        for s in RANGE_SCALES:
            for a in A_GRID:
                edge = used_fraction(Design(v_read_v=v, t_pulse_s=1.0, range_scale=s, a=a), w1)  # the t that fills the range
                for t in T_PULSE_GRID_S + (edge,):
                    d = Design(v_read_v=v, t_pulse_s=t, range_scale=s, a=a)
                    out.append((d, None, used_fraction(d, w1)))
    for s, u in WIRE_DESIGNS:
        u = used_fraction(Design(range_scale=s), w1) if u is None else u
        syn = Design(range_scale=s).synapse()
        dg = 1.0 / syn.r_on_ohm - 1.0 / syn.r_off_ohm
        for v in V_READ_GRID_V:
            for a in A_GRID:
                t = a * w1 * 1e-3 / (u * dg * v)
                out.append((Design(v_read_v=v, t_pulse_s=t, range_scale=s, a=a, wire_ohm_per_cell=wire_ohm), s, u))
    return out


def _runs_by_config(records: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in records:
        out.setdefault(json.dumps(r["params"]["config"], sort_keys=True), []).append(r)
    return out


def _design_row(d: Design, s: float | None, u: float, why: str, recs: list[dict], w1: float) -> dict[str, Any]:
    row: dict[str, Any] = {"v_read_v": d.v_read_v, "t_pulse_s": d.t_pulse_s, "range_scale": d.range_scale,
                           "a": d.a, "c_f": d.a * NeuronParams().c_f, "wire_ohm_per_cell": d.wire_ohm_per_cell,
                           "used_fraction": u, "read_flux_v_s": d.v_read_v * d.t_pulse_s,
                           "feasible": not why, "why_not": why, "runs": len(recs),
                           "flown_config": {} if s is None else flown_config(s, u, d.wire_ohm_per_cell, w1)}
    if why or not recs:
        return row
    rm = [r["metrics"].get("rmse_m") for r in recs]
    silent = sum(x is None for x in rm)
    priced = [price(counters_from_dict(r["counters"]), d, s, w1) for r in recs if r["counters"]]
    row["silent_runs"] = silent
    row["rmse_m"] = _median([x for x in rm if x is not None]) if silent * 2 < len(rm) else math.inf
    if priced:
        e = {k: _median([p[k] for p in priced]) for k in priced[0]}
        e["dynamic_j"] = e["total_j"] - e["static"]
        row["energy_j"] = e
    return row


def evaluate(records: list[dict], wire_ohm: float, w1: float) -> dict[str, Any]:
    """Every design of the grid priced on its runs: the feasible ones (``designs``), the
    infeasible counted by reason, the Pareto fronts (total and dynamic energy against the
    median RMSE) and the cheapest design within 1.1 x the nominal RMSE: ``cheapest`` with the
    wires (when flown), ``cheapest_ideal_wires`` the bound of ideal wires."""
    runs = _runs_by_config(records)
    nominal = runs.get(json.dumps({}), [])
    nom_rmse = _median([r["metrics"]["rmse_m"] for r in nominal if r["metrics"].get("rmse_m") is not None])
    designs, infeasible, silent = [], {}, []
    for d, s, u in _design_grid(wire_ohm, w1):
        why = T_PULSE_FLOOR_REASON if d.t_pulse_s < T_PULSE_MIN_S * (1 - 1e-12) else feasibility(d, w1)
        recs = runs.get(json.dumps({} if s is None else flown_config(s, u, wire_ohm, w1), sort_keys=True), [])
        row = _design_row(d, s, u, why, recs, w1)
        if why:
            kind = why.split(":")[0] if "floor" in why or "range" not in why else "outside the synapse range"
            kind = "t_pulse longer than dt" if "longer than the step" in why else kind
            kind = "pose-cell current under the 1 nA floor" if "1 nA floor" in why else kind
            infeasible[kind] = infeasible.get(kind, 0) + 1
        elif row.get("energy_j"):
            designs.append(row)
        elif recs:
            silent.append(row)
    e = [r["energy_j"]["total_j"] for r in designs]
    e_dyn = [r["energy_j"]["dynamic_j"] for r in designs]
    q = [r["rmse_m"] for r in designs]
    ideal = [i for i, r in enumerate(designs) if r["wire_ohm_per_cell"] == 0]
    best_ideal = cheapest_within([e[i] for i in ideal], [q[i] for i in ideal], nom_rmse)
    wired = [i for i, r in enumerate(designs) if r["wire_ohm_per_cell"] > 0]
    best_wired = cheapest_within([e[i] for i in wired], [q[i] for i in wired], nom_rmse)
    return {"nominal_rmse_m": nom_rmse, "designs": designs, "infeasible_by_reason": infeasible,
            "silent_designs": silent, "front": pareto_front(e, q), "front_dynamic": pareto_front(e_dyn, q),
            # the design named: with the wires of a real crossbar when they were flown
            "cheapest": (wired[best_wired] if best_wired is not None else
                         None if wired else ideal[best_ideal] if best_ideal is not None else None),
            "cheapest_ideal_wires": ideal[best_ideal] if best_ideal is not None else None,
            "cheapest_with_wires": wired[best_wired] if best_wired is not None else None}


#: the shortest read pulse: 10 ns, the column conveyor's settling (memristive-scaled's 11 ns pulse)
T_PULSE_MIN_S = 1e-8
T_PULSE_FLOOR_REASON = "t_pulse under the 10 ns a column circuit needs to settle"


def reference_energies(records: list[dict]) -> dict[str, dict[str, float]]:
    """The nominal runs priced on the shipped profiles (median over the seeds)."""
    nominal = [r for r in records if r["params"]["config"] == {} and r["counters"]]
    out = {}
    for name in ("memristive-paper", "memristive-scaled", "digital-loihi", "digital-loihi-sanafe"):
        reps = [energy_report(counters_from_dict(r["counters"]), load_profile(name)) for r in nominal]
        out[name] = {"total_j": _median([x.total_energy_j for x in reps]),
                     **{k: _median([x.components_j[k] for x in reps]) for k in reps[0].components_j}}
        out[name]["dynamic_j"] = out[name]["total_j"] - out[name]["static"]
    return out


def comparison(result: Mapping[str, Any], refs: Mapping[str, Mapping[str, float]]) -> dict[str, Any]:
    """The cheapest designs against the digital profiles on the same flight: total and dynamic
    energy ratios (the digital profiles price no static power: their dynamic is their total)."""
    out = {}
    for tag in ("cheapest", "cheapest_ideal_wires", "cheapest_with_wires"):
        if result[tag] is None:
            continue
        e = result["designs"][result[tag]]["energy_j"]
        out[tag] = {name: {"digital_total_j": refs[name]["total_j"],
                           "design_total_j": e["total_j"], "design_dynamic_j": e["dynamic_j"],
                           "total_ratio_digital_over_design": refs[name]["total_j"] / e["total_j"],
                           "dynamic_ratio_digital_over_design": refs[name]["dynamic_j"] / e["dynamic_j"]}
                    for name in ("digital-loihi", "digital-loihi-sanafe")}
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v))


def write_profile(path: Path, profile: Profile) -> None:
    """The profile as a TOML file ``hwsim report --profile`` reads."""
    from dataclasses import fields

    lines = ["# memslam energy frontier design (benchmarks/energy_frontier.py): memristive-paper with the design's knobs"]
    lines += [f"{f.name} = {_toml_value(getattr(profile, f.name))}" for f in fields(profile)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_design_files(folder: Path, result: Mapping[str, Any], records: list[dict], w1: float) -> None:
    """Per cheapest design and per point of the front: its profile (TOML) and its counters
    (seed 0's run with the design's read conductance sum), so that ``hwsim report --counters
    C --profile P.toml`` prices it again."""
    from hwsim.energy import save_counters

    ds = result["designs"]
    named = [(tag, result[tag]) for tag in ("cheapest", "cheapest_ideal_wires", "cheapest_with_wires")
             if result[tag] is not None] + [(f"front_{k:02d}", i) for k, i in enumerate(result["front"])]
    for tag, i in named:
        r = ds[i]
        d = Design(r["v_read_v"], r["t_pulse_s"], r["range_scale"], r["a"], r["wire_ohm_per_cell"])
        write_profile(folder / "profiles" / f"{tag}.toml", design_profile(d, tag))
        rec = next((x for x in sorted(records, key=lambda x: x["params"]["seed"])
                    if x["params"]["config"] == r["flown_config"] and x["counters"]), None)
        if rec is not None:
            flown = r["range_scale"] if r["flown_config"] else None
            (folder / "counters").mkdir(parents=True, exist_ok=True)
            save_counters(folder / "counters" / f"{tag}.json",
                          design_counters(counters_from_dict(rec["counters"]), d, flown, w1))


def plot(path: Path, result: dict[str, Any], refs: dict[str, dict[str, float]]) -> None:
    """Two panels, median RMSE against the total and the dynamic (total - static) energy per
    flight: every feasible design, the Pareto front, the cheapest design, the shipped profiles."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds, nom = result["designs"], result["nominal_rmse_m"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), sharey=True)
    for ax, key, front in ((axes[0], "total_j", result["front"]), (axes[1], "dynamic_j", result["front_dynamic"])):
        for wired, colour in ((False, "tab:blue"), (True, "tab:red")):
            pts = [r for r in ds if (r["wire_ohm_per_cell"] > 0) == wired and math.isfinite(r["rmse_m"])]
            if not pts:
                continue
            label = (f"wires {pts[0]['wire_ohm_per_cell']:g} ohm/cell" if wired and pts else "ideal wires")
            ax.scatter([r["energy_j"][key] for r in pts], [r["rmse_m"] for r in pts], s=9, alpha=0.35, color=colour,
                       label=f"feasible designs, {label}")
        fr = [ds[i] for i in front]
        ax.plot([r["energy_j"][key] for r in fr], [r["rmse_m"] for r in fr], "k.-", label="Pareto front")
        for tag, marker in (("cheapest", "*"), ("cheapest_ideal_wires", "P")):
            if result[tag] is not None:
                c = ds[result[tag]]
                ax.plot(c["energy_j"][key], c["rmse_m"], marker, color="k", ms=13,
                        label=f"{tag.replace('_', ' ')} within {ACCURACY_FACTOR:g} x nominal")
        for name, marker in (("memristive-paper", "s"), ("memristive-scaled", "D"), ("digital-loihi", "^"),
                             ("digital-loihi-sanafe", "v")):
            x = refs[name][key] if key in refs[name] else refs[name]["total_j"] - refs[name]["static"]
            ax.plot(x, nom, marker, color="tab:green", ms=8, mfc="none", label=f"{name} (nominal run)")
        ax.axhline(ACCURACY_FACTOR * nom, color="grey", ls=":", lw=1)
        lost = sorted({(r["range_scale"], round(r["used_fraction"], 4)) for r in result["silent_designs"]})
        if lost:
            ax.text(0.02, 0.97, "silent at launch (no RMSE): " + ", ".join(f"s = {s:g}, u = {u:g}" for s, u in lost)
                    + f", wires {result['silent_designs'][0]['wire_ohm_per_cell']:g} ohm/cell", transform=ax.transAxes,
                    fontsize=7, va="top", color="tab:red")
        ax.set_xscale("log")
        ax.set_xlabel("energy per flight (J)" + (", without static leakage" if key == "dynamic_j" else ""))
    axes[0].set_ylabel("median RMSE (m)")
    axes[0].legend(fontsize=7, loc="upper right")
    fig.suptitle("memslam energy-accuracy frontier: box_laps, Rat-SLAM pose cells on memristive tiles", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _json_safe(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_json_safe(v) for v in x]
    return x


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--fraction", type=float, default=0.5, help="the first fraction of box_laps flown")
    ap.add_argument("--workers", type=int, default=2, help="Dask workers (0: serially here)")
    ap.add_argument("--wire-ohm", type=float, default=2.0, help="wire resistance of the wire designs (ohm per cell)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--fly-only", action="store_true", help="fly the runs, do not price")
    ap.add_argument("--price-only", action="store_true", help="price the runs already in the store")
    args = ap.parse_args(argv)
    out = Path(args.out)
    w1 = w_max_a(1.0)
    params = flight_params(args.seeds, args.fraction, args.wire_ohm, w1)
    t0 = time.perf_counter()
    if args.price_only:
        from slam.runs import normalise_params
        from slam.runstore import RunStore, run_id

        store = RunStore(out / "energy_frontier", create=False)
        ids = [run_id(normalise_params(p)) for p in params]
        records = store.records([i for i in ids if i in store])
    else:
        records = fly(params, out / "energy_frontier", args.workers)
    fly_s = time.perf_counter() - t0
    if args.fly_only:
        print(f"energy_frontier: {len(records)} runs in {fly_s:.0f} s", file=sys.stderr)
        return 0
    result = evaluate(records, args.wire_ohm, w1)
    refs = reference_energies(records)
    ds = result["designs"]
    write_design_files(out / "energy_frontier", result, records, w1)
    plot(out / "energy_frontier.png", result, refs)
    walls = [r["metrics"].get("wall_time_s") for r in records if r["metrics"].get("wall_time_s")]
    doc = {"command": "python benchmarks/energy_frontier.py " + " ".join(sys.argv[1:] if argv is None else argv),
           "note": "the runs are in energy_frontier/runs.jsonl; the command without --price-only flies what is missing",
           "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
           "flight": FLIGHT, "flight_fraction": args.fraction, "seeds": args.seeds, "wire_ohm_per_cell": args.wire_ohm,
           "w_max_a": w1, "accuracy_factor": ACCURACY_FACTOR, "runs": len(records),
           "run_wall_time_s": {"sum": sum(walls), "max": max(walls, default=0.0)},
           "runs_by_config": [{"config": r["params"]["config"], "seed": r["params"]["seed"],
                               "rmse_m": r["metrics"].get("rmse_m"), "loop_closures": r["metrics"].get("loop_closures"),
                               "network_silent": r["metrics"].get("network_silent"),
                               "wall_time_s": r["metrics"].get("wall_time_s")} for r in records],
           "references_nominal_run_j": refs,
           "comparison": comparison(result, refs), **result}
    (out / "energy_frontier.json").write_text(_dumps(_json_safe(doc)), encoding="utf-8")
    print(summary(doc), file=sys.stderr)
    return 0


def _dumps(doc: Mapping[str, Any]) -> str:
    """JSON, indented, with one design per line (the grid is long)."""
    head = json.dumps({k: v for k, v in doc.items() if k != "designs"}, indent=1)
    rows = ",\n  ".join(json.dumps(r, separators=(",", ":")) for r in doc["designs"])
    return head[:-2] + ',\n "designs": [\n  ' + rows + "\n ]\n}\n"


def summary(doc: Mapping[str, Any]) -> str:
    """A few lines: the nominal, the references, the cheapest designs."""
    ds, refs = doc["designs"], doc["references_nominal_run_j"]
    lines = [f"nominal median RMSE {doc['nominal_rmse_m']:.4f} m; front of {len(doc['front'])} designs"]
    lines += [f"  {k}: {v['total_j']:.4g} J" for k, v in refs.items()]
    for tag in ("cheapest", "cheapest_ideal_wires", "cheapest_with_wires"):
        if doc[tag] is not None:
            r = ds[doc[tag]]
            lines.append(f"{tag}: {r['energy_j']['total_j']:.4g} J, RMSE {r['rmse_m']:.4f} m: V_read {r['v_read_v']:g} V, "
                         f"t_pulse {r['t_pulse_s']:.3g} s, range x{r['range_scale']:g}, a {r['a']:g}, "
                         f"wires {r['wire_ohm_per_cell']:g} ohm/cell")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
