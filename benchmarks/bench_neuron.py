"""Behavioural throughput of MLIFPopulation.step (neuron-updates per second), and Brian2's.

    .venv/bin/python benchmarks/bench_neuron.py [--shape 30 30 36] [--steps 2000] [--repeats 7]
                                               [--threads 2 1] [--no-brian2]

A 30x30x36 pose-cell population (32,400 cells) at dt = 1 ms with a constant 1.5 uA drive
(every cell spikes about every 26 steps, so the reset path is exercised). Target: >= 1e9
neuron-updates/s on 2 cores. memslam: the numba kernels of the four integrators
("series", the default; "incremental"; "exact"; "euler") with 2 threads and with 1, and
the numpy reference. Beside them the floor: the affine map of a step at a frozen M (two
multiply-adds per state variable over per-cell coefficients, the threshold test, a reset on
the grid), in the integrators' blocks and threads. An integrator of the exact model does at
least this per cell and step (and moves M, places the crossings inside the step and syncs),
so none runs faster: where the floor is near the target, the target is out of reach.

The peer: Brian2's C++ standalone device on the same equations, size, dt, steps and
stimulus (benchmarks/brian2_neuron.py, run by Brian2's own interpreter in
benchmarks/.brian2-venv, made here or by ``make brian2-venv`` from
benchmarks/brian2-requirements.txt; it needs g++, which ``make system`` installs).
Brian2's forward Euler is memslam's "euler" rule; memslam's "incremental" and "exact"
rules are written in Brian2's abstract code (no Brian2 integrator resets inside a step),
see brian2_neuron.py. "series" computes the exact model (spike times within 1e-13 s of
"exact"'s), so its peer is Brian2 running the exact rule. Each pair is timed interleaved, repeat by repeat (the machine is
shared), Brian2 by its own clock of the simulation loop (compilation and start-up
excluded), memslam by the wall time of ``steps`` calls of ``step`` and of the same kernels
with all steps in one compiled call (no Python between steps, as in Brian2's loop). The
figures printed are the best of the repeats, the least disturbed by other jobs; the JSON
also has the medians and every repeat.

Like for like: the same spikes. Per pair, each cell's spike count over the timed run
(uniform drive), and over a second run of the same length in which each cell gets its own
constant current (1.0 to 3.0 uA across the population, below the rheobase of 1.25 uA to an
interval of 8 steps) every spike's step, cell by cell.

Writes benchmarks/results/neuron.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from hwsim import MemristorParams, MLIFPopulation, NeuronParams, kernels
from hwsim.kernels import INCREMENTAL_D_MAX, METHOD_CODES
from hwsim.support import atomic_write_text

HERE = Path(__file__).resolve().parent
DRIVE_A = 1.5e-6
SPREAD_A = (1.0e-6, 3.0e-6)   # the agreement run's currents, across the population
BRIAN2_METHODS = ("incremental", "exact", "euler")   # written in Brian2 (brian2_neuron.py)
METHODS = ("series",) + BRIAN2_METHODS
# each memslam integrator's Brian2 peer: "series" computes the same model as "exact" (the
# same spikes, to 1e-13 s), so its peer is Brian2 running the exact rule
PEER = {"series": "exact", "incremental": "incremental", "exact": "exact", "euler": "euler"}
BRIAN2_VENV = HERE / ".brian2-venv"
BRIAN2_REQUIREMENTS = HERE / "brian2-requirements.txt"
BRIAN2_STAMP = BRIAN2_VENV / ".installed"   # holds the requirements it was made from


# ---------------------------------------------------------------------------------------
# memslam
# ---------------------------------------------------------------------------------------

def warm_population(shape, method, backend="numba"):
    pop = MLIFPopulation(shape, method=method, backend=backend)
    fresh = [a.copy() for a in pop.state()]
    current = np.full(shape, DRIVE_A)
    for _ in range(20):  # compile, warm caches
        pop.step(current)
    pop.fresh = fresh
    return pop, current


def restart(pop) -> None:
    """Back to the state at construction (V = V_reset, M = M0), as Brian2's every run: under
    the paper's reset M falls about 4 ohm per spike, and after some 14 s at 1.5 uA every
    cell has fallen silent (V_inf = I M < V_th) and M moves faster than the incremental
    integrator's carried values may follow (INCREMENTAL_D_MAX): another regime."""
    for a, b in zip(pop.state(), pop.fresh):
        a[:] = b


def time_population(pop, current, steps, threads=None) -> float:
    """neuron-updates/s of ``steps`` calls of ``pop.step`` from the fresh state."""
    restart(pop)
    if threads is not None:
        numba.set_num_threads(threads)
    t0 = time.perf_counter()
    for _ in range(steps):
        pop.step(current)
    return pop.size * steps / (time.perf_counter() - t0)


@numba.njit(nogil=True)
def _steps_compiled(st, current, cst, steps, method, spiked):
    """``steps`` calls of the kernel ``MLIFPopulation.step`` makes
    (:func:`hwsim.kernels.population_step`), in one compiled call (no Python between steps,
    as in Brian2's loop; the paper's reset, no clock)."""
    for _ in range(steps):
        kernels.population_step(st, current, cst, False, method, spiked)


def time_compiled(pop, current, steps, threads) -> float:
    """neuron-updates/s of the same kernels without Python between steps."""
    restart(pop)
    numba.set_num_threads(threads)
    st, i = pop.state(), np.ascontiguousarray(current, dtype=np.float64).reshape(-1)
    t0 = time.perf_counter()
    _steps_compiled(st, i, pop.constants, steps, METHOD_CODES[pop.method], np.empty(pop.size, dtype=np.bool_))
    rate = pop.size * steps / (time.perf_counter() - t0)
    pop.record_steps(steps, pop.energy, pop.energy_total)  # keep the population's clock right
    return rate


# ---------------------------------------------------------------------------------------
# the floor: the least work a step of any of the integrators does
# ---------------------------------------------------------------------------------------

@numba.njit(nogil=True, fastmath={"reassoc", "contract", "nsz"})
def floor_block(v, phi, pol, current, e, b, a, c, count, v_th, v_reset):
    """A step of the affine map that eq. (1) is over a step at a frozen M (V' = e V + b I,
    flux a V + c I), reset on the step's grid: what every integrator does per cell at the
    least (its loads, two multiply-adds per state variable, the threshold test, the stores),
    without M moving, the crossing inside the step or a sync."""
    src = 0.0
    for j in range(v.size):
        vv, ii = v[j], current[j]
        v1 = e[j] * vv + b[j] * ii
        flux = a[j] * vv + c[j] * ii
        fired = v1 >= v_th
        v[j] = v_reset if fired else v1
        phi[j] = phi[j] + pol[j] * flux
        count[j] = np.int32(1) if fired else np.int32(0)
        src += ii * flux
    return src


@numba.njit(nogil=True, parallel=True)
def floor_steps(v, phi, pol, current, e, b, a, c, count, v_th, v_reset, steps, block):
    """``steps`` floor steps, blocks of ``block`` cells in parallel as the integrators' steps."""
    n = v.size
    n_blocks = (n + block - 1) // block
    total = 0.0
    for _ in range(steps):
        acc = np.zeros(n_blocks)
        for k in numba.prange(n_blocks):
            lo, hi = k * block, min(n, (k + 1) * block)
            acc[k] = floor_block(v[lo:hi], phi[lo:hi], pol[lo:hi], current[lo:hi], e[lo:hi], b[lo:hi],
                                  a[lo:hi], c[lo:hi], count[lo:hi], v_th, v_reset)
        total += acc.sum()
    return total


def floor_arrays(shape):
    """The floor's arrays for the benchmark's population: the coefficients of the affine
    map at M0 (e = exp(-dt / (M C)), b = M (1 - e), a = C b, c = M (dt - a))."""
    npar, mpar = NeuronParams(), MemristorParams()
    n = int(np.prod(shape))
    m, dt, c_f = mpar.m0_ohm, npar.dt_s, npar.c_f
    e = np.exp(-dt / (m * c_f))
    b = m * (1.0 - e)
    coeffs = [np.full(n, x) for x in (e, b, c_f * b, m * (dt - c_f * b))]
    return ([np.full(n, npar.v_reset_v), np.zeros(n), np.ones(n), np.full(n, DRIVE_A)] + coeffs
            + [np.zeros(n, dtype=np.int32), npar.v_th_v, npar.v_reset_v])


def time_floor(arrays, steps, threads) -> float:
    numba.set_num_threads(threads)
    n = arrays[0].size
    t0 = time.perf_counter()
    floor_steps(*arrays, steps, kernels.BLOCK)   # the integrators' blocks
    return n * steps / (time.perf_counter() - t0)


def cpu_model() -> str:
    """The processor's model name and widest vector extension (the figures depend on both)."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or "unknown"
    fields = {}
    for line in info.splitlines():   # the first processor's fields
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    name, flags = fields.get("model name", "unknown"), fields.get("flags", "").split()
    simd = next((f for f in ("avx512f", "avx2", "avx", "sse4_2") if f in flags), "none")
    return f"{name} ({simd})"


def memslam_spikes(shape, method, currents, steps):
    """Every spike of a fresh population over ``steps``: (cell, step) arrays and the counts."""
    pop = MLIFPopulation(shape, method=method)
    cells, when = [], []
    for k in range(steps):
        pop.step(currents)
        count = pop.spike_count.ravel()
        hit = np.flatnonzero(count)
        cells.append(np.repeat(hit, count[hit]))
        when.append(np.full(int(count[hit].sum()), k))
    i, s = np.concatenate(cells), np.concatenate(when)
    return i, s, np.bincount(i, minlength=pop.size)


# ---------------------------------------------------------------------------------------
# Brian2 (its own interpreter)
# ---------------------------------------------------------------------------------------

def brian2_python() -> tuple[Path | None, str]:
    """Brian2's interpreter, the virtual environment made or updated if needed; or (None, why)."""
    if shutil.which("g++") is None:
        return None, "no C++ compiler (g++) for Brian2's standalone device: `make system` installs it"
    python = BRIAN2_VENV / "bin" / "python"
    wanted = BRIAN2_REQUIREMENTS.read_text()
    if not (python.exists() and BRIAN2_STAMP.exists() and BRIAN2_STAMP.read_text() == wanted):
        print(f"making benchmarks/{BRIAN2_VENV.name} ({BRIAN2_REQUIREMENTS.name}) ...", flush=True)
        steps = [[shutil.which("python3") or sys.executable, "-m", "venv", str(BRIAN2_VENV)],
                 [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                  "-r", str(BRIAN2_REQUIREMENTS)]]
        for cmd in steps:
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode:
                last = (r.stderr.strip().splitlines() or ["exit code %d" % r.returncode])[-1]
                return None, f"could not install Brian2 ({' '.join(cmd[1:4])}...: {last})"
        BRIAN2_STAMP.write_text(wanted)
    r = subprocess.run([str(python), "-c", "import brian2; print(brian2.__version__)"], capture_output=True, text=True)
    if r.returncode:
        return None, f"Brian2 does not import in {BRIAN2_VENV.name}: {(r.stderr.strip().splitlines() or ['?'])[-1]}"
    return python, r.stdout.strip()


def model_constants(drive_a: float) -> dict:
    n, m = NeuronParams(), MemristorParams()
    if n.reset != "paper":
        raise SystemExit("bench_neuron: the Brian2 models have the paper's reset")
    return dict(c_f=n.c_f, v_th_v=n.v_th_v, v_reset_v=n.v_reset_v, dt_s=n.dt_s, m0_ohm=m.m0_ohm,
                k_ohm_per_c=m.k_ohm_per_c, r_on_ohm=m.r_on_ohm, r_off_ohm=m.r_off_ohm,
                incremental_d_max=INCREMENTAL_D_MAX, drive_a=drive_a)


def brian2_build(python: Path, work: Path, n: int, steps: int, threads, currents: np.ndarray) -> dict:
    """Compile the Brian2 projects (and run each once: counts, agreement spikes)."""
    np.save(work / "currents.npy", currents)
    cfg = dict(n=n, steps=steps, repeats=1, threads=list(threads), models=list(BRIAN2_METHODS),
               params=model_constants(DRIVE_A), currents_file=str(work / "currents.npy"))
    (work / "config.json").write_text(json.dumps(cfg))
    subprocess.run([str(python), str(HERE / "brian2_neuron.py"), str(work / "config.json"), str(work)], check=True)
    return json.loads((work / "result.json").read_text())


def brian2_time(folder: Path) -> float:
    """One run of a built project; Brian2's own timing of the simulation loop (s)."""
    results = folder / "results"
    subprocess.run(["./main", "--results_dir", str(results) + os.sep], cwd=folder, check=True,
                   env=dict(os.environ, LD_BIND_NOW="1"), stdout=subprocess.DEVNULL)
    return float((results / "last_run_info.txt").read_text().split()[0])


# ---------------------------------------------------------------------------------------
# spike agreement
# ---------------------------------------------------------------------------------------

def compare_counts(a: np.ndarray, b: np.ndarray) -> dict:
    diff = np.abs(a.astype(np.int64) - b.astype(np.int64))
    return dict(cells=int(a.size), same_count=int(np.sum(diff == 0)), max_count_diff=int(diff.max()),
                spikes_memslam=int(a.sum()), spikes_brian2=int(b.sum()))


def compare_trains(i_a, s_a, i_b, s_b, n) -> dict:
    """Cell by cell: equal counts, and then the step difference of each spike."""
    ca, cb = np.bincount(i_a, minlength=n), np.bincount(i_b, minlength=n)
    out = compare_counts(ca, cb)
    oa, ob = np.lexsort((s_a, i_a)), np.lexsort((s_b, i_b))
    same = ca == cb   # the spikes of these cells, in order, pair up
    d = np.abs(s_a[oa][same[i_a[oa]]] - s_b[ob][same[i_b[ob]]])
    out.update(spikes_compared=int(d.size), max_step_diff=int(d.max()) if d.size else 0,
               spikes_off_by_1=int(np.sum(d == 1)), spikes_off_by_more=int(np.sum(d > 1)))
    return out


def agreement_line(what: str, r: dict) -> str:
    line = (f"{what:30s} {r['same_count']}/{r['cells']} cells same count (max diff {r['max_count_diff']}), "
            f"spikes {r['spikes_memslam']} / {r['spikes_brian2']}")
    if "max_step_diff" in r:
        line += (f"; {r['spikes_compared']} spikes compared: max {r['max_step_diff']} step(s) apart, "
                 f"{r['spikes_off_by_1']} off by 1, {r['spikes_off_by_more']} by more")
    return line


# ---------------------------------------------------------------------------------------

def brian2_setup(no_brian2: bool, work: Path, n: int, steps: int, threads) -> tuple[dict | None, str]:
    """Brian2's projects built in ``work`` (its result of the first runs), or None, and a note on it."""
    if no_brian2:
        return None, "not requested (--no-brian2)"
    python, info = brian2_python()
    if python is None:
        print(f"Brian2: not measured: {info}", flush=True)
        return None, info
    try:
        b2 = brian2_build(python, work, n, steps, threads, np.linspace(*SPREAD_A, n))
    except (subprocess.CalledProcessError, OSError, ValueError) as exc:
        note = f"the Brian2 run failed ({exc})"
        print(f"Brian2: not measured: {note}", flush=True)
        return None, note
    return b2, f"Brian2 {b2['brian2_version']}, C++ standalone, g++, float64"


def time_interleaved(shape, steps: int, repeats: int, threads, work: Path, brian2: bool) -> dict:
    """Per repeat, the floor, then each integrator and thread count: memslam through ``step``,
    in one compiled call, then Brian2. Returns the rates (neuron-updates/s) of every repeat,
    keyed "step", "loop", "brian2" by (method, threads) and "floor" by threads."""
    n = int(np.prod(shape))
    pops = {m: warm_population(shape, m) for m in METHODS}
    for m in METHODS:
        time_compiled(*pops[m], 2, threads[0])  # compile
    rates = {key: {(m, t): [] for m in METHODS for t in threads} for key in ("step", "loop", "brian2")}
    rates["floor"] = {t: [] for t in threads}
    floor = floor_arrays(shape)
    time_floor(floor, 2, threads[0])  # compile
    for _ in range(repeats):
        for t in threads:
            rates["floor"][t].append(time_floor(floor, steps, t))
        for m in METHODS:
            for t in threads:
                rates["step"][m, t].append(time_population(*pops[m], steps, t))
                rates["loop"][m, t].append(time_compiled(*pops[m], steps, t))
                if brian2:
                    rates["brian2"][m, t].append(n * steps / brian2_time(work / f"build-{PEER[m]}-{t}t"))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return rates


def result_rows(rates: dict, threads, brian2: bool) -> list[dict]:
    """The JSON's rows (printed as they are made): each integrator and thread count beside
    its Brian2 peer, then the floor."""
    rows = []
    for m in METHODS:
        for t in threads:
            step, loop = rates["step"][m, t], rates["loop"][m, t]
            rate, best_loop = max(step), max(loop)
            row = dict(backend="numba", method=m, threads=t, best_updates_per_s=rate,
                       median_updates_per_s=statistics.median(step), repeats=step,
                       compiled_loop_best_updates_per_s=best_loop,
                       compiled_loop_median_updates_per_s=statistics.median(loop), compiled_loop_repeats=loop)
            line = f"memslam {m:11s} {t} thread(s) {rate:9.3e} [{best_loop:9.3e}] neuron-updates/s"
            if brian2:
                b2 = rates["brian2"][m, t]
                peer, peer_med = max(b2), statistics.median(b2)
                row.update(brian2_best_updates_per_s=peer, brian2_median_updates_per_s=peer_med,
                           brian2_repeats=b2, ratio_memslam_to_brian2=rate / peer,
                           ratio_compiled_loop_to_brian2=best_loop / peer,
                           ratio_memslam_to_brian2_medians=row["median_updates_per_s"] / peer_med)
                row.update(brian2_peer=PEER[m])
                line += (f"   Brian2 {PEER[m]:11s} {peer:9.3e}   memslam/Brian2 {rate / peer:5.2f} "
                         f"[{best_loop / peer:5.2f}]")
            rows.append(row)
            print(line, flush=True)
    for t in threads:
        low = rates["floor"][t]
        rate = max(low)
        rows.append(dict(backend="numba", method="floor", threads=t, best_updates_per_s=rate,
                         median_updates_per_s=statistics.median(low), repeats=low))
        print(f"floor (a frozen-M affine step, reset on the grid) {t} thread(s) {rate:9.3e} neuron-updates/s"
              f"; series [one call] at {max(rates['loop']['series', t]) / rate:4.2f} of it", flush=True)
    return rows


def numpy_rows(shape, steps: int) -> list[dict]:
    """The numpy reference of each integrator, a twentieth of the steps (at least 20), best of 3."""
    rows = []
    for m in METHODS:
        pop, current = warm_population(shape, m, backend="numpy")
        rate = max(time_population(pop, current, max(steps // 20, 20)) for _ in range(3))
        rows.append(dict(backend="numpy", method=m, threads=1, best_updates_per_s=rate))
        print(f"numpy reference {m:11s} {rate:9.3e} neuron-updates/s", flush=True)
    return rows


def spike_agreement(shape, steps: int, threads, work: Path, b2: dict) -> dict:
    """memslam's spikes against its Brian2 peer's: the counts under the uniform drive, per
    thread count, and every spike's step under the spread of currents."""
    n = int(np.prod(shape))
    agreement = {}
    spread = np.linspace(*SPREAD_A, n).reshape(shape)
    for m in METHODS:
        _, _, counts = memslam_spikes(shape, m, np.full(shape, DRIVE_A), steps)
        for t in threads:
            r = compare_counts(counts, np.load(work / f"counts-{PEER[m]}-{t}t.npy"))
            agreement[f"{m}, 1.5 uA, {t} thread(s)"] = r
            print(agreement_line(f"spikes {m} 1.5 uA {t}t", r), flush=True)
        i_a, s_a, _ = memslam_spikes(shape, m, spread, steps)
        z = np.load(work / f"spikes-{PEER[m]}.npz")
        r = compare_trains(i_a, s_a, z["i"], z["step"], n)
        extra = next(a for a in b2["agreement"] if a["model"] == PEER[m])
        r.update(brian2_flagged_not_crossed=extra["flagged"] - extra["crossed"],
                 brian2_would_spike_twice=extra["twice"],
                 brian2_crossed_equals_spikes=extra["crossed"] == extra["spikes"])
        agreement[f"{m}, 1.0-3.0 uA"] = r
        print(agreement_line(f"spikes {m} 1.0-3.0 uA", r), flush=True)
    return agreement


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", type=int, nargs="+", default=[30, 30, 36])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, nargs="+", default=[2, 1], help="thread counts to time (numba, OpenMP)")
    ap.add_argument("--no-brian2", action="store_true", help="memslam only")
    args = ap.parse_args()
    shape = tuple(args.shape)
    n = int(np.prod(shape))
    threads = tuple(args.threads)
    load_start = os.getloadavg()
    print(f"{n} cells, dt = 1 ms, {args.steps} steps x {args.repeats} repeats, load average "
          f"{load_start[0]:.1f} on {os.cpu_count()} cores of {cpu_model()}", flush=True)

    work = Path(tempfile.mkdtemp(prefix="bench-neuron-brian2-"))
    try:
        b2, brian2_note = brian2_setup(args.no_brian2, work, n, args.steps, threads)
        rates = time_interleaved(shape, args.steps, args.repeats, threads, work, b2 is not None)
        print(f"best of {args.repeats} (the least disturbed by other jobs; medians in the JSON). memslam: "
              "MLIFPopulation.step per step, and [the same kernels, all steps in one compiled call]; "
              "Brian2: its C++ loop", flush=True)
        rows = result_rows(rates, threads, b2 is not None) + numpy_rows(shape, args.steps)
        agreement = {} if b2 is None else spike_agreement(shape, args.steps, threads, work, b2)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    load_end = os.getloadavg()
    out = dict(shape=shape, cells=n, dt_s=1e-3, steps=args.steps, repeats=args.repeats, drive_a=DRIVE_A,
               cpu_count=os.cpu_count(), machine=platform.machine(), cpu=cpu_model(), load_average_start=load_start[0],
               load_average_end=load_end[0], numba=numba.__version__, target_updates_per_s=1e9,
               brian2=brian2_note, brian2_compile_s={f"{r['model']}-{r['threads']}t": r["compile_s"]
                                                      for r in (b2 or {}).get("timed", [])},
               results=rows, spike_agreement=agreement)
    path = HERE / "results" / "neuron.json"
    atomic_write_text(path, json.dumps(out, indent=2) + "\n")
    print(f"load average {load_end[0]:.1f} at the end; wrote {path.relative_to(HERE.parent)}")


if __name__ == "__main__":
    main()
