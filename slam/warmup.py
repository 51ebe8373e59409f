"""Compile memslam's numba kernels into numba's on-disk cache before they are needed.

    python -m slam.warmup [--jobs N]

memslam's integrators and the pose-cell network's fused step are numba functions with
``cache=True``: the first process that calls one compiles it (the neuron step of
:mod:`hwsim.kernels` and the network's frame of ``slam._pose_cells_numba`` take about half
a minute each on one core) and writes the machine code beside the source, in
``__pycache__``; every later process loads it in milliseconds. A fresh checkout has no
cache, so the first ``make test`` had both test workers, and the command-line subprocesses
they start, compile the same kernels at the same time. This module compiles them once, in
``--jobs`` processes side by side (one group of kernels each), by running the public code
paths that call them on tiny inputs; it changes no result (the same functions, compiled for
the same argument types). A kernel that is already cached costs its loading only.
``make test`` and ``make demo`` run it first.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

__all__ = ["GROUPS", "warm_neurons", "warm_network", "main"]


def warm_neurons() -> None:
    """The population step of every integrator and reset (one compiled call covers the four
    integrators: ``hwsim.kernels.population_step``), and the single-cell simulation paths."""
    import numpy as np

    from hwsim import MLIFPopulation, NeuronParams, simulate_neuron

    for reset in ("paper", "alternating"):
        neuron = NeuronParams(reset=reset)
        for method in ("series", "incremental", "exact", "euler"):
            pop = MLIFPopulation(4, neuron, method=method)
            for _ in range(3):
                pop.step(np.full(4, 2e-6))
            simulate_neuron(np.full(30, 2e-6), dt_s=neuron.dt_s, neuron=neuron, method=method)


def warm_network() -> None:
    """A 2 s flight through the whole loop with the default configuration: the network's
    fused frame, the crossbar read, the experience map's relaxation and the odometry's warp."""
    import numpy as np

    from .datasets import simulate
    from .ratslam import run_ratslam
    from .run_config import simulation_config_for
    from .trajectories import write_tum

    t = np.linspace(0.0, 2.0, 21)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
    with tempfile.TemporaryDirectory(prefix="memslam-warmup-") as tmp:
        path = Path(tmp) / "warmup.tum"
        write_tum(path, t, np.stack([2.0 * s, 0.5 * s, 1.0 + 0.5 * s], axis=1), 0.5 * s)
        run_ratslam(simulate(str(path), seed=0, config=simulation_config_for(), progress=False))


#: the groups of kernels, each compiled in a process of its own
GROUPS = {"neurons": warm_neurons, "network": warm_network}


def _run(name: str) -> tuple[str, float]:
    t0 = time.perf_counter()
    GROUPS[name]()
    return name, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    from hwsim.support import MemslamError, Parser, UsageError, integer

    p = Parser(prog="python -m slam.warmup", description=__doc__.split("\n\n")[0])
    p.add_argument("--jobs", type=integer(minimum=1, maximum=len(GROUPS)), default=len(GROUPS),
                   help=f"processes side by side (1 to {len(GROUPS)}; default {len(GROUPS)})")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    t0 = time.perf_counter()
    try:
        args = p.parse_args(argv)
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            done = list(pool.map(_run, GROUPS))
    except MemslamError as exc:
        print(f"python -m slam.warmup: error: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, UsageError) else 1
    if not args.quiet:
        parts = ", ".join(f"{name} {s:.1f} s" for name, s in done)
        print(f"numba kernels compiled or loaded in {time.perf_counter() - t0:.1f} s ({parts})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
