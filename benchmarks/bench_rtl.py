"""Icarus Verilog simulation time per 10,000 cycles, and Yosys cell counts, of rtl_models/.

For each module at its default parameters (hwsim.rtl_tools.SYNTH_PARAMS): compile the
generated testbench once (iverilog -g2005), run it on seeded random stimuli of 10,000
and 100,000 cycles (vvp; the wall time includes the testbench's file reading and
writing, one line per cycle each way) and time the Python cycle model on the same
10,000 cycles; then synthesise with Yosys (synth -flatten, generic cells). Also the step
rate of RouterModel.step_many, the form the SLAM loop calls.

    python benchmarks/bench_rtl.py [--repeat 3]

Writes benchmarks/results/rtl.json.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from hwsim import rtl, rtl_tools
from hwsim.support import atomic_write_text


def _bits(rng, n, p):
    return (rng.random(n) < p).astype(np.int64)


def stimulus(model, n: int, seed: int) -> dict:
    """Random stimuli with traffic on every port (the test suite's generators reach the corners)."""
    rng = np.random.default_rng(seed)
    if isinstance(model, rtl.AerEncoderModel):
        step = _bits(rng, n, 1.0 / model.n)
        spikes = [int(x) for x in rng.integers(0, 1 << 62, n)]
        return {"rst": np.zeros(n, dtype=np.int64), "step": step, "spikes": spikes,
                "clear": _bits(rng, n, 1e-3), "out_ready": _bits(rng, n, 0.8)}
    if isinstance(model, rtl.EventRouterModel):
        lim = (1 << (model.frac - 1)) - 1
        wdata = [rtl.to_unsigned(int(w), model.rate_w) for w in rng.integers(-lim, lim + 1, n)]
        xw, yw, zw = model.shape
        return {"rst": np.zeros(n, dtype=np.int64), "step": _bits(rng, n, 0.01), "reg_we": _bits(rng, n, 0.01),
                "reg_re": _bits(rng, n, 0.05), "reg_addr": rng.integers(0, 8, n), "reg_wdata": wdata,
                "in_valid": _bits(rng, n, 0.8), "in_x": rng.integers(0, xw, n), "in_y": rng.integers(0, yw, n),
                "in_z": rng.integers(0, zw, n), "out_ready": _bits(rng, n, 0.9)}
    w = model.n_tiles * model.inc_w
    return {"rst": np.zeros(n, dtype=np.int64), "clear": _bits(rng, n, 1e-4),
            "row_inc": [int(x) for x in rng.integers(0, 1 << w, n)],
            "spike_inc": [int(x) for x in rng.integers(0, 1 << w, n)],
            "drop_inc": [int(x) for x in rng.integers(0, 1 << w, n)],
            "rd_en": _bits(rng, n, 0.1), "rd_addr": rng.integers(0, 1 << model.addr_w, n)}


def models() -> dict:
    p = rtl_tools.SYNTH_PARAMS
    e, r, c = p["aer_encoder"], p["event_router"], p["event_counter"]
    return {"aer_encoder": lambda: rtl.AerEncoderModel(e["N"], e["DEPTH"], e["CNT_W"]),
            "event_router": lambda: rtl.EventRouterModel((r["NX"], r["NY"], r["NZ"]), r["RATE_W"], r["FRAC"]),
            "event_counter": lambda: rtl.EventCounterModel(c["N_TILES"], c["CNT_W"], c["INC_W"])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per measurement; the best is kept")
    args = ap.parse_args()
    rows = []
    print(f"{'module':14s} {'compile':>8s} {'vvp 10k':>8s} {'vvp 100k':>9s} {'per 10k':>8s} "
          f"{'python 10k':>10s} {'cells':>6s} {'FFs':>5s} {'synth':>6s}")
    for name, make in models().items():
        with tempfile.TemporaryDirectory(prefix="memslam-bench-rtl-") as tmp:
            m = make()
            t0 = time.perf_counter()
            exe, _ = rtl_tools.compile_testbench(m.module, m.verilog_params(), *m.ports(), tmp)
            t_compile = time.perf_counter() - t0
            timings = {}
            for n in (10_000, 100_000):
                stim = stimulus(m, n, seed=n)
                best = float("inf")
                for _ in range(args.repeat):
                    t0 = time.perf_counter()
                    got = rtl_tools.run_testbench(exe, *m.ports(), stim, tmp)
                    best = min(best, time.perf_counter() - t0)
                timings[n] = best
                if n == 10_000:
                    t0 = time.perf_counter()
                    exp = make().run(stim)
                    t_py = time.perf_counter() - t0
                    assert all(np.array_equal(exp[k], got[k]) for k in exp), f"{name}: RTL and model differ"
        t0 = time.perf_counter()
        syn = rtl_tools.synthesise(name)
        t_syn = time.perf_counter() - t0
        row = {"module": name, "params": syn.params, "compile_s": t_compile, "vvp_10k_cycles_s": timings[10_000],
               "vvp_100k_cycles_s": timings[100_000], "vvp_s_per_10k_cycles_long_run": timings[100_000] / 10,
               "python_model_10k_cycles_s": t_py, "cells": syn.cells, "flip_flops": syn.flip_flops,
               "transistors_cmos": syn.transistors_cmos, "synth_s": t_syn}
        rows.append(row)
        print(f"{name:14s} {t_compile:7.2f}s {timings[10_000]:7.2f}s {timings[100_000]:8.2f}s "
              f"{timings[100_000] / 10:7.3f}s {t_py:9.2f}s {syn.cells:6d} {syn.flip_flops:5d} {t_syn:5.1f}s")

    router = rtl.RouterModel((24, 24, 36))
    rates = np.random.default_rng(0).uniform(-0.4, 0.4, (100_000, 3))
    t0 = time.perf_counter()
    router.step_many(rates)
    t_many = time.perf_counter() - t0
    t0 = time.perf_counter()
    words = rtl.rate_words(rates[:10_000])
    for w in words:
        router.step(w)
    t_step = time.perf_counter() - t0
    print(f"RouterModel.step_many: {1e5 / t_many:.3g} steps/s; .step: {1e4 / t_step:.3g} steps/s")
    versions = rtl_tools.tool_versions()
    print(f"{versions['iverilog']}; {versions['yosys']}; cores available: {os.cpu_count()}")
    doc = {"tools": versions, "load_average": list(os.getloadavg()), "modules": rows,
           "router_model_steps_per_s": {"step_many": 1e5 / t_many, "step": 1e4 / t_step}}
    path = Path(__file__).parent / "results" / "rtl.json"
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
