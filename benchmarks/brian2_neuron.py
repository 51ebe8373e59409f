"""Brian2's C++ standalone device on the MLIF neuron: the peer of benchmarks/bench_neuron.py.

Runs under Brian2's own interpreter (``benchmarks/.brian2-venv``, made by
``make brian2-venv`` or by bench_neuron.py), not the project's: it imports neither hwsim
nor numba. bench_neuron.py writes a JSON configuration (the model's constants from
``hwsim.NeuronParams`` / ``MemristorParams``, size, dt, steps, stimulus) and reads back
``result.json`` and the spike files from the output folder:

    benchmarks/.brian2-venv/bin/python benchmarks/brian2_neuron.py CONFIG.json OUT_DIR

Three models, the same equations as hwsim.neuron (docs/errata.md#neuron-memristor-voltage):

    C dV/dt = I - V/M,  dphi/dt = V,  M = sqrt(clip(M0^2 + 2 k phi, R_ON^2, R_OFF^2)),
    V >= V_th  ->  V := V_reset      (the paper's reset; eq. 11 for M)

The flux form of the HP linear drift is the model's state (M from the integral of the
memristor's voltage; the charge form dq/dt = V/M, M = M0 + k q gives the same M for the
same history, eq. 9).

``euler``
    Brian2's own equations and integrator: ``method="euler"``, threshold ``v >= V_th``,
    reset ``v = V_reset``. Brian2's forward Euler is eq. (2) with the left-point flux, the
    update rule of memslam's ``"euler"``.
``incremental``
    memslam's default integrator written in Brian2's abstract code, because no Brian2
    integrator locates a threshold crossing inside a step and resets there: a
    ``run_regularly`` operation does the incremental pass over every cell (M, 1/M and
    exp(-dt/(M C)) carried, corrected by multiplications: hwsim.kernels.incremental_block);
    the cells it flags (crossing V_th, at a bound of M, M moved too far) are Brian2's
    "spikes", and the reset code does the exact path for them from the step's start
    (midpoint M, crossing time, reset there, on to the end of the step) and recomputes the
    carried values. The exact path here takes at most one spike per step (the stimuli's
    shortest interval is about 8 steps; a cell that would cross twice is counted, and
    bench_neuron.py reports the count).
``exact``
    memslam's ``"exact"`` in the same way: the closed-form segment with M at the predicted
    midpoint flux for every cell, the flagged cells' step redone as above.

The spike count of each cell is kept in the group (``nspk``, cheaper than a monitor) for
the timed runs; a second build per model with a SpikeMonitor records every spike for the
agreement check (the flagged cells of ``incremental`` / ``exact`` that did not cross are
recorded too, and told apart by ``crossed``).
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import brian2 as b2
from brian2 import NeuronGroup, SpikeMonitor, amp, farad, ohm, second, volt

# ---------------------------------------------------------------------------------------
# the exact path of one step from (v0, phi0), at most one reset: hwsim.kernels.exact_cell
# ---------------------------------------------------------------------------------------

def _segment(v0: str, phi0: str, h: str, n: str = "") -> str:
    """Brian2 code of a segment of ``h`` from (``v0``, ``phi0``), as exact_cell places it: M at
    the start (ms), the predicted flux (fp), M at its midpoint (mm), tau, V_inf and V - V_inf
    (av); ``n`` suffixes the names (a second segment's)."""
    return f"""
ms{n} = sqrt(clip(M02 + k2*{phi0}, Ron2, Roff2))
fp{n} = {h}*({v0} + 0.5*(I*ms{n} - {v0})*{h}/(ms{n}*C))
mm{n} = sqrt(clip(M02 + k2*({phi0} + 0.5*fp{n}), Ron2, Roff2))
tau{n} = mm{n}*C
vinf{n} = I*mm{n}
av{n} = {v0} - vinf{n}"""


_EXACT_STEP = _segment("v0", "phi0", "dt") + """
ome = -expm1(-dt/tau)
vfull = vinf + av*(1 - ome)
spk = int(vfull >= V_th or v0 >= V_th)
below = int(v0 < V_th)
ratio = (vinf - v0)/clip(vinf - V_th, 1e-30*volt, inf*volt)
h1 = spk*clip(below*tau*log(clip(ratio, 1, inf)), 0*second, dt) + (1 - spk)*dt
ome1 = -expm1(-h1/tau)
flux1 = vinf*h1 + av*tau*ome1
v1 = vinf + av*(1 - ome1)
p1 = phi0 + flux1
h2 = dt - h1""" + _segment("V_reset", "p1", "h2", "2") + """
ome2 = -expm1(-h2/tau2)
v2 = vinf2 + av2*(1 - ome2)
flux2 = vinf2*h2 + av2*tau2*ome2
v = spk*v2 + (1 - spk)*v1
phi = p1 + spk*flux2
nspk += spk
ntwice += spk*int(v2 >= V_th)
"""

# the carried values of the incremental path, from the flux (hwsim.kernels.sync_cache, one cell)
_SYNC = """
m = sqrt(clip(M02 + k2*phi, Ron2, Roff2))
g = 1/m
dec = exp(-dt/(m*C))
"""

# the incremental pass (one cell of hwsim.kernels.incremental_block, polarity +1: the paper's reset)
_INCREMENTAL_PASS = """
v0 = v
phi0 = phi
hg = a_c*g
s_mid = M02 + k2*(phi + 0.5*(dt*(v + 0.5*(I*m - v)*hg)))
m1 = 0.5*(m + s_mid*g)
d = m1*g - 1
g1 = g*(1 - d)
x = -hg*d
e1 = dec*(1 - x*(1 - 0.5*x))
vinf = I*m1
av = v - vinf
v_end = vinf + av*e1
flux = vinf*dt + av*(m1*C)*(1 - e1)
crossed = v_end >= V_th or v >= V_th
flag = crossed or abs(d) > D_MAX or s_mid <= Ron2 or s_mid >= Roff2
v = v_end
phi = phi + flux
m = m1
g = g1
dec = e1
"""

# the exact integrator's pass over every cell (hwsim.kernels.exact_cell without a spike)
_EXACT_PASS = """
v0 = v
phi0 = phi""" + _segment("v", "phi", "dt") + """
ome = -expm1(-dt/tau)
v_end = vinf + av*(1 - ome)
crossed = v_end >= V_th or v >= V_th
flag = crossed
v = v_end
phi = phi + vinf*dt + av*tau*ome
"""


def namespace(p: dict) -> dict:
    c = p["c_f"] * farad
    dt = p["dt_s"] * second
    return dict(C=c, V_th=p["v_th_v"] * volt, V_reset=p["v_reset_v"] * volt,
                M02=(p["m0_ohm"] * ohm) ** 2, k2=2.0 * p["k_ohm_per_c"] * ohm / (amp * second),
                Ron2=(p["r_on_ohm"] * ohm) ** 2, Roff2=(p["r_off_ohm"] * ohm) ** 2,
                a_c=dt / c, D_MAX=p["incremental_d_max"])


def build_group(model: str, n: int, p: dict):
    ns = namespace(p)
    if model == "euler":
        eqs = """
        dv/dt = (I - v/M)/C : volt
        dphi/dt = v : volt*second
        M = sqrt(clip(M02 + k2*phi, Ron2, Roff2)) : ohm
        I : amp (constant)
        nspk : integer
        """
        g = NeuronGroup(n, eqs, threshold="v >= V_th", reset="v = V_reset\nnspk += 1", method="euler",
                        namespace=ns, name="mlif")
    else:
        eqs = """
        v : volt
        phi : volt*second
        v0 : volt
        phi0 : volt*second
        m : ohm
        g : siemens
        dec : 1
        I : amp (constant)
        crossed : boolean
        flag : boolean
        nspk : integer
        ntwice : integer
        """
        g = NeuronGroup(n, eqs, threshold="flag", reset=_EXACT_STEP + (_SYNC if model == "incremental" else ""),
                        namespace=ns, name="mlif")
        g.run_regularly(_INCREMENTAL_PASS if model == "incremental" else _EXACT_PASS, when="groups",
                        name="mlif_pass")
    g.v = p["v_reset_v"] * volt
    g.phi = 0 * volt * second
    if model != "euler":
        m0 = p["m0_ohm"]
        g.m = m0 * ohm
        g.g = 1.0 / m0 / ohm
        g.dec = float(np.exp(-p["dt_s"] / (m0 * p["c_f"])))
    g.I = p["drive_a"] * amp
    return g


def one_build(model: str, cfg: dict, folder: Path, threads: int, monitor: bool):
    """Build (compile) one standalone project; returns (device, group, monitor, compile s)."""
    b2.device.reinit()
    b2.device.activate()
    b2.set_device("cpp_standalone", directory=str(folder), build_on_run=False)
    b2.prefs.devices.cpp_standalone.openmp_threads = threads if threads > 1 else 0  # 1: no OpenMP
    b2.defaultclock.dt = cfg["params"]["dt_s"] * second
    g = build_group(model, cfg["n"], cfg["params"])
    mon = SpikeMonitor(g, variables=[] if model == "euler" else ["crossed"], name="spikes") if monitor else None
    net = b2.Network(g) if mon is None else b2.Network(g, mon)
    net.run(cfg["steps"] * b2.defaultclock.dt)
    t0 = time.perf_counter()
    b2.device.build(run=False, directory=str(folder), with_output=False)
    return b2.device, g, mon, net, time.perf_counter() - t0


def timed(model: str, cfg: dict, out: Path, threads: int) -> dict:
    dev, g, _, _, compile_s = one_build(model, cfg, out / f"build-{model}-{threads}t", threads, monitor=False)
    times = []
    for _ in range(cfg["repeats"]):
        dev.run(with_output=False)
        times.append(dev._last_run_time)
    nspk = np.asarray(g.nspk[:], dtype=np.int64)
    np.save(out / f"counts-{model}-{threads}t.npy", nspk)
    rate = cfg["n"] * cfg["steps"] / statistics.median(times)
    return dict(model=model, threads=threads, compile_s=compile_s, run_s=times, updates_per_s=rate,
                spikes=int(nspk.sum()), twice=int(np.asarray(g.ntwice[:]).sum()) if model != "euler" else 0)


def monitored(model: str, cfg: dict, out: Path) -> dict:
    """The agreement run: every spike of the heterogeneous stimulus (``currents_file``)."""
    dev, g, mon, _, compile_s = one_build(model, cfg, out / f"build-{model}-mon", 1, monitor=True)
    currents = np.load(cfg["currents_file"])
    dev.run(with_output=False, run_args={g.I: currents * amp})
    i = np.asarray(mon.i[:], dtype=np.int64)
    step = np.rint(np.asarray(mon.t[:] / second) / cfg["params"]["dt_s"]).astype(np.int64)
    keep = np.ones(i.size, bool) if model == "euler" else np.asarray(mon.crossed[:], dtype=bool)
    nspk = np.asarray(g.nspk[:], dtype=np.int64)
    np.savez(out / f"spikes-{model}.npz", i=i[keep], step=step[keep], nspk=nspk)
    return dict(model=model, compile_s=compile_s, flagged=int(i.size), crossed=int(keep.sum()),
                spikes=int(nspk.sum()), twice=int(np.asarray(g.ntwice[:]).sum()) if model != "euler" else 0)


def main() -> None:
    cfg = json.loads(Path(sys.argv[1]).read_text())
    out = Path(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    b2.prefs.logging.file_log = False
    b2.prefs.logging.save_script = False
    b2.BrianLogger.suppress_name("openmp")  # "OpenMP code is not yet well tested": the spikes are compared
    res = dict(brian2_version=b2.__version__, timed=[], agreement=[])
    for model in cfg["models"]:
        for threads in cfg["threads"]:
            r = timed(model, cfg, out, threads)
            res["timed"].append(r)
            print(f"brian2: built {model} for {threads} thread(s) in {r['compile_s']:.0f} s", flush=True)
        if cfg.get("agreement", True):
            res["agreement"].append(monitored(model, cfg, out))
    (out / "result.json").write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    os.environ.setdefault("OMP_PROC_BIND", "false")
    main()
