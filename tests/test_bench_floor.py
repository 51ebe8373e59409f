"""benchmarks/bench_neuron.py's floor: the least work of a step, which the speed target is
judged against. It must compute the model's step (at a frozen M), or it is no floor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hwsim import MemristorParams, NeuronParams
from hwsim.kernels import exact_cell, neuron_constants
from script_helpers import load_benchmark


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("bench_neuron")


def test_the_floor_step_is_the_exact_step_at_a_frozen_m(bench):
    """Below the threshold the floor's affine step equals exact_cell's step of a cell whose
    memristor barely moves (k 1e-9 of the paper's: M within 1e-12 of M0 over the step), V
    and the flux to rounding; a cell that reaches V_th is reset to V_reset and counted.
    The ablation: with the coefficients of another M (M0 / 2) the step is off by far more."""
    shape = (5,)
    npar, mpar = NeuronParams(), MemristorParams()
    frozen = MemristorParams(mu_v_m2_per_v_s=mpar.mu_v_m2_per_v_s * 1e-9)   # k 1e-9 of the paper's
    cst = neuron_constants(npar, frozen)
    arrays = bench.floor_arrays(shape)
    v0 = np.array([0.0, 0.005, 0.012, 0.019, npar.v_th_v * 0.999])
    i_a = np.array([0.5e-6, 1.0e-6, 1.5e-6, 3.0e-6, 20e-6])
    arrays[0][:], arrays[3][:] = v0, i_a
    v, phi, count = arrays[0], arrays[1], arrays[8]
    bench.floor_steps(*arrays, 1, 4096)
    for j in range(v0.size):
        vv, pp, _, cnt, _, _, _, _ = exact_cell(v0[j], 0.0, 1.0, i_a[j], npar.dt_s, cst)
        if cnt == 0:
            assert count[j] == 0
            assert v[j] == pytest.approx(vv, rel=1e-11, abs=1e-18)
            assert phi[j] == pytest.approx(pp, rel=1e-11, abs=1e-22)
        else:   # the floor resets on the grid, as Euler does
            assert count[j] == 1 and v[j] == npar.v_reset_v
    assert count.sum() >= 1   # the last cell crosses in the step: the reset path is timed too
    # the ablation: the affine map of another M
    m = mpar.m0_ohm / 2
    e = math.exp(-npar.dt_s / (m * npar.c_f))
    wrong = (1.0 - e) * m * i_a[2] + e * v0[2]
    right = exact_cell(v0[2], 0.0, 1.0, i_a[2], npar.dt_s, cst)[0]
    assert abs(wrong - right) > 1e6 * 1e-11 * abs(right)
