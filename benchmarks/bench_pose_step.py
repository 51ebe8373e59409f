"""Where a pose-cell step and an odometry frame go: each part of the fused network step
and the odometry's warp timed alone, beside its plain reference (not a test).

    .venv/bin/python benchmarks/bench_pose_step.py [--repeats 15] [--calls 300]

The (x', y', z') network of the default config (24^3 cells) is started with a packet and
flown for 30 frames at 1 m/s forward (3,000 steps, so the packet, its gain and its
memristors are those of a flight); then, on the state of its last step, each part of
:func:`slam._pose_cells_numba.run_frame` is called alone, on a copy of the state restored
after every call, and timed as the best of ``--repeats`` rounds of ``--calls`` calls
(this machine's speed varies with its load by 20-50 % from one minute to the next); these
times include Python's call into numba (a few us: every array of the arguments is
unboxed), so the box read and the tile counters are also timed inside a compiled loop
(``*_inside_us``), and a whole frame's step is the number that adds up:

- the box read of the step's spikes (:func:`slam._pose_cells_numba.read_box`) against the
  stored-cell read it equals (:func:`hwsim.kernels.crossbar_read_columns`);
- the tile counters of the read (:func:`hwsim.kernels.crossbar_mark_tiles`);
- the exact path of the spiking cells (:func:`hwsim.kernels.exact_batch`, what the
  incremental integrator hands them to) against the plain loop of ``exact_cell``
  (:func:`hwsim.kernels.exact_batch_plain`), the same doubles;
- the incremental step of every cell the read reached (:func:`hwsim.kernels.incremental_cells`,
  the exact path of the spiking cells included);
- a whole frame of 100 steps (:meth:`slam.pose_cells.PoseCellNetwork.run_steps`), per step;
- the odometry's warp of a 320 x 240 down image (:func:`slam.odometry.warp_bilinear_nearest`)
  against scipy's (:func:`slam.odometry.warp_reference`).

Writes benchmarks/results/pose_step.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numba as nb
import numpy as np

from hwsim.support import atomic_write_text
from hwsim.kernels import (crossbar_mark_tiles, crossbar_read_columns, exact_batch, exact_batch_plain,
                           incremental_cells)
from slam.pose_cells import read_box
from slam.odometry import warp_bilinear_nearest, warp_reference
from slam.pose_cells import PoseCellNetwork
from slam.ratslam import RatSlamConfig


@nb.njit(cache=False)
def _read_box_n(n, rows, shape, kernel, box, current, mark, work):
    for _ in range(n):
        read_box(rows, rows.size, shape, kernel, box, current, mark, work)


@nb.njit(cache=False)
def _mark_tiles_n(n, rows, xb, stamp0):
    for i in range(n):
        crossbar_mark_tiles(rows, rows.size, xb, stamp0 + i)


def inside_us(fn, repeats: int, calls: int) -> float:
    """The best over ``repeats`` rounds of ``fn(calls)`` (a compiled loop of ``calls`` calls),
    per call (us): the part without Python's call into numba (a few us for these arguments)."""
    fn(1)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(calls)
        best = min(best, (time.perf_counter() - t0) / calls)
    return 1e6 * best


def best_us(fn, repeats: int, calls: int, after=None) -> float:
    """The best over ``repeats`` rounds of the mean time of one of ``calls`` calls (us);
    ``after`` (untimed) runs after each call."""
    fn()
    if after is not None:
        after()
    best = math.inf
    for _ in range(repeats):
        total = 0.0
        for _ in range(calls):
            t0 = time.perf_counter()
            fn()
            total += time.perf_counter() - t0
            if after is not None:
                after()
        best = min(best, total / calls)
    return 1e6 * best


def flown_network(frames: int = 30) -> PoseCellNetwork:
    p = RatSlamConfig().pose_cells_xyz
    net = PoseCellNetwork(p)
    net.inject_packet(np.array(p.shape) / 2)
    for _ in range(frames):
        net.start_frame()
        net.run_steps(100, (1.0, 0.0), 0.01, 0.001, heading_rad=np.zeros(100))
        net.end_frame()
    return net


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--calls", type=int, default=300)
    args = ap.parse_args()
    r, c = args.repeats, args.calls
    net = flown_network()
    p = net.params
    n = net.n_cells
    rows = np.flatnonzero(net.spikes.ravel()).astype(np.int64)
    xb = net.crossbar.read_arrays()
    current = np.zeros(n)
    mark = np.zeros(n, dtype=np.bool_)
    work = np.empty(n, dtype=np.int64)
    # read_box's arguments as the network holds them: its shape, the dense kernel, a box
    # of scratch (read_box leaves it zeroed)
    n_i, kernel, box = np.array(p.shape, dtype=np.int64), net.dense_kernel, np.zeros(n)
    n_work = read_box(rows, rows.size, n_i, kernel, box, current, mark, work)
    sums = current.copy()
    box_cells = work[:n_work].copy()

    def clear():
        current[box_cells] = 0.0
        mark[:] = False

    t = {}
    t["read_box_us"] = best_us(lambda: read_box(rows, rows.size, n_i, kernel, box, current, mark, work), r, c, clear)
    t["crossbar_read_columns_us"] = best_us(lambda: crossbar_read_columns(rows, rows.size, xb, current, mark, work, 0),
                                            r, c, clear)
    stamp = [10**9]

    def mark_tiles():
        stamp[0] += 1
        crossbar_mark_tiles(rows, rows.size, xb, stamp[0])

    t["crossbar_mark_tiles_us"] = best_us(mark_tiles, r, c)
    # the same two inside a compiled loop: without the call from Python
    t["read_box_inside_us"] = inside_us(lambda k: _read_box_n(k, rows, n_i, kernel, box, current, mark, work), r, c)
    clear()

    def mark_tiles_inside(k):   # k reads, each with a stamp of its own
        _mark_tiles_n(k, rows, xb, stamp[0] + 1)
        stamp[0] += k

    t["crossbar_mark_tiles_inside_us"] = inside_us(mark_tiles_inside, r, c)
    # the step's input as run_frame makes it: gain, offset, rectification
    amps_per_siemens = 1.0 / net.crossbar.gain_s_per_weight   # A per S of G+ - G-, as the network converts
    cur = np.maximum(sums * amps_per_siemens * net.gain + p.bias_a - p.global_inh_a_per_spike * rows.size, 0.0)
    st, cst = net.pop.state(), net.pop.constants
    saved = [a.copy() for a in st if isinstance(a, np.ndarray)]

    def restore():
        for a, b in zip([a for a in st if isinstance(a, np.ndarray)], saved):
            a[:] = b

    t["exact_batch_spiking_us"] = best_us(lambda: exact_batch(st, cur, cst, rows, 0, rows.size, True, 0.0, 0.0, 0.0),
                                          r, c, restore)
    t["exact_batch_plain_spiking_us"] = best_us(
        lambda: exact_batch_plain(st, cur, cst, rows, 0, rows.size, True, 0.0, 0.0, 0.0), r, c, restore)
    exact_batch(st, cur, cst, rows, 0, rows.size, False, 0.0, 0.0, 0.0)
    spikes_per_cell = st.count[rows].astype(float)
    restore()
    idx = box_cells.copy()

    def incremental():
        idx[:] = box_cells
        incremental_cells(st, cur, cst, idx, box_cells.size)

    t["incremental_cells_box_us"] = best_us(incremental, r, c, restore)
    frame = []
    for _ in range(max(3, r // 3)):
        net.start_frame()
        t0 = time.perf_counter()
        net.run_steps(100, (1.0, 0.0), 0.01, 0.001, heading_rad=np.zeros(100))
        frame.append((time.perf_counter() - t0) / 100)
        net.end_frame()
    t["run_frame_per_step_us"] = 1e6 * min(frame)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (240, 320)).astype(np.float64) / 255.0
    ang, zoom = 0.02, 1.01
    mat = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]]) / zoom
    centre = np.array([119.5, 159.5])
    off = centre - mat @ centre
    t["warp_compiled_ms"] = 1e-3 * best_us(lambda: warp_bilinear_nearest(img, mat, off), r, max(10, c // 10))
    t["warp_scipy_ms"] = 1e-3 * best_us(lambda: warp_reference(img, mat, off), r, max(10, c // 10))
    shape = dict(cells=n, spikes=int(rows.size), spikes_per_spiking_cell_mean=float(spikes_per_cell.mean()),
                 spikes_per_spiking_cell_max=int(spikes_per_cell.max()), box_cells=int(n_work),
                 kernel_additions=int(rows.size * kernel.size),
                 tile_visits=int(np.diff(xb.pair_ptr)[rows].sum()))
    print(f"(x', y', z') network {p.shape}: {rows.size} spikes in the step ({shape['spikes_per_spiking_cell_mean']:.1f}"
          f" per spiking cell, at most {shape['spikes_per_spiking_cell_max']}), {n_work} cells in the box")
    for k, v in t.items():
        print(f"  {k:32s} {v:9.2f}")
    out = dict(cpu_count=os.cpu_count(), machine=platform.machine(), repeats=r, calls=c, step=shape, times=t)
    path = Path(__file__).parent / "results" / "pose_step.json"
    atomic_write_text(path, json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
