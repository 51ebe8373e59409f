"""The MLIF tile FMU (rtl_models/fmu, hwsim.fmu) against MLIFPopulation, and the cosim master.

The FMU is built once per test run into a temporary folder, one per tile size. Without a
C compiler or CMake the tests skip, except under ``MEMSLAM_REQUIRE_ALL=1`` (set by
``make test``, which installs both), where they fail.

Bounds, for the FMU against ``MLIFPopulation`` (numba, the default backend) on the same
seeded currents. Both evaluate the same IEEE operations in the same order
(rtl_models/fmu/README.md); the C code is compiled without contraction, and:

- ``exact``: numba compiles ``exact_cell`` without fast-math and calls glibc's exp,
  expm1 and log, as the C code does: every result is the same double (measured: 0 V).
- ``incremental`` and ``euler``: numba contracts a*b + c into one FMA, which changes a
  result by at most one rounding, 2^-53 = 1.1e-16 relative. Values: in the bursts V_inf =
  I M reaches 33 uA x 16 kohm = 0.53 V, so about 30 operations per step on values below
  0.6 V differ by at most 30 x 1.1e-16 x 0.6 = 2e-15 V per step. V's own error does not
  grow: the relaxation multiplies it by exp(-dt/(M C)) <= 0.933 per step (at M0), so the
  errors of all past steps sum to at most 1 / (1 - 0.933) = 15 times one step's: 3e-14 V.
  The incremental integrator's carried decay factor gains two roundings a step until
  the cell's next exact step (every spike, at the latest in the next burst, 50 steps):
  1.1e-14 relative, times |V - I M| < 0.05 V outside the bursts, 6e-16 V. The flux gains
  one rounding of |phi| <= 0.05 V s (2.5 s at <= 20 mV) a step, 2500 x 2 x 6.9e-18 =
  3.5e-14 V s, which moves M by |k| dphi / M, relative 2e8 x 3.5e-14 / (1.5e4)^2 = 3e-14,
  and V_inf = I M by at most 0.6 V x 3e-14 = 2e-14 V. Together below 5e-14 V: the
  acceptance bound of 1e-12 V holds with a margin of 20 (measured: at most 4.8e-15 V,
  for N = 64, incremental, paper reset; 2.6e-15 V with the alternating one; Euler
  7e-18 V). The alternating reset adds no rounding: its orientation s = +1 / -1 scales
  the flux increments exactly, and under it |phi| only shrinks.
- spikes: the same threshold comparisons on values within 5e-14 V of each other; a
  different outcome needs a membrane within 5e-14 V of V_th at a step's end, which on
  continuous random currents has probability ~ 5e-14 / (1 mV per step) per cell and
  step (2e5 cell-steps here: 1e-5). Every step's spike counts are compared exactly.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import zipfile

import numpy as np
import pytest

from hwsim import MemristorParams, MLIFPopulation, NeuronParams
from hwsim.errors import FMUError, ParameterError, StimulusError
from hwsim.fmu import (MAX_NEURONS, VR, FMUPopulation, build_fmu, find_toolchain, load_fmu, model_description_xml,
                       tile_fmu)

REQUIRE_ALL = os.environ.get("MEMSLAM_REQUIRE_ALL") == "1"
N = NeuronParams()
M = MemristorParams()


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """A folder for the FMUs of the test run; skip (or fail under MEMSLAM_REQUIRE_ALL=1) without a toolchain."""
    try:
        find_toolchain()
    except FMUError as exc:
        if REQUIRE_ALL:
            pytest.fail(f"MEMSLAM_REQUIRE_ALL=1 but the FMU cannot be built: {exc}")
        pytest.skip(f"cannot build the FMU: {exc} (`make test` installs the toolchain)")
    return tmp_path_factory.mktemp("fmu")


@pytest.fixture(scope="session")
def fmu_of(fmu_dir):
    """fmu_of(n): the tile FMU of n neurons, built at most once per test run."""
    return lambda n: tile_fmu(n, fmu_dir)


def random_currents(n_steps: int, n: int, seed: int):
    """Uniform 0-3 uA with bursts of 11x every 50 steps (several spikes per step), as
    tests/test_integrators.py drives the compiled kernels."""
    rng = np.random.default_rng(seed)
    for k in range(n_steps):
        yield rng.uniform(0.0, 3e-6, n) * (1.0 + 10.0 * (k % 50 < 5))


# ---------------------------------------------------------------------------------------
# the FMU as FMI tools see it
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 16])
def test_fmu_passes_fmpy_validation(fmu_of, n):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    path = fmu_of(n)
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path), validate=True, validate_variable_names=True,
                                validate_model_structure=True)
    assert md.fmiVersion == "2.0" and md.coSimulation.modelIdentifier == "mlif_tile"
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    by_name = {v.name: v for v in md.modelVariables}
    # 10 Real and 2 Enumeration parameters, 6 energies, 6 counters, last_error; 7 per neuron
    assert len(md.modelVariables) == 25 + 7 * n
    assert by_name["current_a[0]"].causality == "input" and by_name["current_a[0]"].valueReference == VR.STRIDE
    assert by_name[f"v_v[{n - 1}]"].valueReference == VR.V * VR.STRIDE + n - 1
    assert by_name["method"].type == "Enumeration" and by_name["method"].start == "1"
    assert by_name["neuron.reset"].type == "Enumeration" and by_name["neuron.reset"].start == "1"
    assert by_name["neuron.clock_period_s"].start == "0.1" and by_name[f"polarity[{n - 1}]"].type == "Real"
    assert {"toggles", "clock_ticks", "spike_total", "energy.reset_j"} <= set(by_name)
    assert not [name for name in by_name if "restor" in name]
    assert {v.causality for v in md.modelVariables} == {"parameter", "input", "output", "local"}
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    assert {"binaries/linux64/mlif_tile.so", "sources/mlif_fmu.c", "sources/mlif_kernels.c", "sources/mlif_config.h",
            "sources/fmi2Functions.h", "sources/LICENSE.txt", "documentation/licenses/fmi2-headers.txt"} <= names


def test_start_values_are_the_binary_defaults(fmu_dir):
    """The C defaults come from the build's mlif_config.h, the XML starts from the same
    dataclasses: an instance that sets nothing reports the model description's starts."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    neuron = NeuronParams(c_f=1e-11, v_th_v=0.03, reset="alternating", clock_period_s=0.05)
    memristor = MemristorParams(m0_ohm=12e3)
    path = build_fmu(fmu_dir / "custom.fmu", 3, method="exact", neuron=neuron, memristor=memristor).path
    md = read_model_description(str(path))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier="mlif_tile")
    slave.instantiate()
    try:
        for v in md.modelVariables:
            if v.causality != "parameter":
                continue
            got = slave.getReal([v.valueReference])[0] if v.type == "Real" else slave.getInteger([v.valueReference])[0]
            assert got == (float(v.start) if v.type == "Real" else int(v.start)), v.name
        assert slave.getReal([VR.C_F, VR.M0, VR.CLOCK_PERIOD]) == [1e-11, 12e3, 0.05]
        assert slave.getInteger([VR.RESET, VR.METHOD]) == [2, 2]
    finally:
        slave.freeInstance()


def test_simulates_with_fmpy_simulate_fmu(fmu_of):
    """fmpy's own master on the Fig. 2a step (1.5 uA): the first spike at 25.809 ms falls in
    the step [25, 26) ms, and every recorded sample equals MLIFPopulation's (exact)."""
    from fmpy import simulate_fmu

    res = simulate_fmu(str(fmu_of(1)), stop_time=0.2, output_interval=1e-3,
                       start_values={"current_a[0]": 1.5e-6, "method": 2},
                       output=["spike_count[0]", "spike_offset_s[0]", "v_v[0]", "m_ohm[0]", "energy.source_j"])
    assert res["time"].size == 201 and res["time"][-1] == pytest.approx(0.2)
    pop = MLIFPopulation(1, method="exact")
    counts, v = [], []
    for _ in range(200):
        pop.step(1.5e-6)
        counts.append(int(pop.spike_count[0]))
        v.append(float(pop.v_v[0]))
    assert np.array_equal(res["spike_count[0]"][1:], counts)
    first = int(np.flatnonzero(res["spike_count[0]"])[0])  # sample k is the end of step k - 1
    assert first - 1 == 25
    assert res["spike_offset_s[0]"][first] == pytest.approx(0.809e-3, abs=1e-6)
    assert np.max(np.abs(res["v_v[0]"][1:] - v)) <= 1e-12
    assert sum(counts) == 7 and res["energy.source_j"][-1] == pytest.approx(pop.energy_total.source_j, rel=1e-12)


# ---------------------------------------------------------------------------------------
# the FMU against MLIFPopulation
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("reset", ["paper", "alternating"])
@pytest.mark.parametrize("method", ["incremental", "exact", "euler"])
@pytest.mark.parametrize("n", [1, 16, 64])
def test_fmu_equals_mlif_population(fmu_of, n, method, reset):
    """Same spikes step for step, V within 1e-12 V (the derivation is at the top). With the
    alternating reset the H-bridges flip at every reset and, every 100 steps (the default
    clock of 0.1 s), all at once: 24 ticks in the 2500 steps; the orientations are the same
    after every step."""
    neuron = dataclasses.replace(N, reset=reset)
    ref = MLIFPopulation(n, neuron, M, method=method)
    fmu = FMUPopulation(n, neuron, M, method=method, fmu=fmu_of(n))
    assert (fmu.size, fmu.shape, fmu.method, fmu.neuron, fmu.memristor) == (n, (n,), method, neuron, M)
    dv = 0.0
    spikes = 0
    for cur in random_currents(2500, n, seed=n):
        s_ref = ref.step(cur)
        s_fmu = fmu.step(cur)
        assert s_fmu.dtype == np.bool_ and s_fmu.shape == (n,)
        assert np.array_equal(s_ref, s_fmu)
        assert np.array_equal(ref.spike_count, fmu.spike_count)
        assert np.array_equal(ref.polarity, fmu.polarity)
        dv = max(dv, float(np.max(np.abs(ref.v_v - fmu.v_v))))
        if s_ref.any():
            # the crossing time moves by dV / slope: 5e-14 V over a slope of at least
            # (I M - V_th) / (M C) ~ 1e-3 V/s (a cell within 1e-5 V of its asymptote
            # does not cross in one step) is 5e-11 s; 1e-9 s leaves room for rounding
            # inside the log of t_hit (measured: at most 3e-15 s)
            assert np.array_equal(np.isnan(ref.spike_offset_s), np.isnan(fmu.spike_offset_s))
            assert np.nanmax(np.abs(ref.spike_offset_s - fmu.spike_offset_s)) <= 1e-9
        spikes += int(ref.spike_count.sum())
    assert dv <= 1e-12
    if method == "exact":
        assert dv == 0.0  # the same doubles (see the top)
    assert spikes > 30 * n  # the test is about spiking cells: ~15-40 spikes per cell per second here
    # the flux (bound 3.5e-14 V s above) and M (eq. 11 of the same flux: |k| / M x 1e-13)
    assert np.max(np.abs(ref.phi_v_s - fmu.phi_v_s)) <= 1e-13
    assert np.max(np.abs(ref.m_ohm - fmu.m_ohm)) <= 1e-8
    assert fmu.t_s == ref.t_s and fmu.steps == ref.steps == 2500
    # the counters of the energy ledger, the FMUs' own
    assert (fmu.spike_total, fmu.clock_ticks, fmu.toggles) == (ref.spike_total, ref.clock_ticks, ref.toggles)
    assert fmu.spike_total == spikes and fmu.m_min_ohm == ref.m_min_ohm
    if reset == "alternating":
        assert ref.clock_ticks == 24 and fmu.toggles == spikes + 24 * n
        assert set(np.unique(fmu.polarity)) <= {-1.0, 1.0}
    else:
        assert fmu.clock_ticks == fmu.toggles == 0 and np.all(fmu.polarity == 1.0)
    # energies: sums over cells, which numba's reassociation may reorder (and in the
    # incremental pass source - C V^2/2 cancels to about 1/3): relative 1e-10 as
    # tests/test_integrators.py bounds the compiled kernels against numpy
    for name in ("source_j", "memristor_j", "reset_j"):
        for a, b in ((ref.energy_total, fmu.energy_total), (ref.energy, fmu.energy)):
            assert getattr(b, name) == pytest.approx(getattr(a, name), rel=1e-10, abs=1e-18), name
    assert fmu.energy_total.reset_j > 0
    fmu.close()


@pytest.mark.parametrize("method", ["incremental", "exact"])
def test_fmu_follows_the_drift_to_r_on(fmu_of, method):
    """A device 100 times more mobile than the paper's, driven at 0.8-3 times each cell's
    present rheobase V_th / M, so that M falls from M0 to R_ON (all cells by step ~600)
    and saturates there: the bound branches of eq. (11) and the incremental integrator's
    flags. The budget at the top changes in its flux term: k is 100 times the paper's and
    |k| dphi / M^2 grows as M falls; just above R_ON, with dphi <= 2000 x 2 x ulp(0.03 V s)
    = 1.4e-14 V s, dM / M <= 2e10 x 1.4e-14 / 100^2 = 2.8e-8, so V_inf = I M <= 0.06 V
    moves by 1.7e-9 V: the bound is 2e-9 V (measured: 1.3e-18 V). Saturated, M is R_ON in both."""
    mem = MemristorParams(mu_v_m2_per_v_s=1e-12)
    n = 16
    ref = MLIFPopulation(n, N, mem, method=method)
    fmu = FMUPopulation(n, N, mem, method=method, fmu=fmu_of(n))
    rng = np.random.default_rng(5)
    dv = 0.0
    for k in range(2000):
        if k % 50 == 0:
            level = rng.uniform(0.8, 3.0, n) * N.v_th_v / ref.m_ohm
        assert np.array_equal(ref.step(level), fmu.step(level))
        dv = max(dv, float(np.max(np.abs(ref.v_v - fmu.v_v))))
    assert dv <= 2e-9
    assert np.all(ref.m_ohm == mem.r_on_ohm) and np.array_equal(ref.m_ohm, fmu.m_ohm)  # saturated at R_ON
    fmu.close()


def test_fmu_refuses_unstable_euler_at_the_same_step_with_the_same_message(fmu_of):
    """Eq. (2) is refused once a step ran at M < dt / (2 C) = 556 ohm: the FMU refuses the
    same step as MLIFPopulation, with its words, as one line. The currents take two or
    three Euler steps to V_th (dt I / C = 9-17 mV per step): a cell that fired each step
    would start every step at 0 V and, by eq. (2)'s left-point rule, never gain flux."""
    mem = MemristorParams(mu_v_m2_per_v_s=1e-12)
    ref = MLIFPopulation(4, N, mem, method="euler")
    fmu = FMUPopulation(4, N, mem, method="euler", fmu=fmu_of(4))
    cur = np.array([1.5e-5, 1e-5, 1.2e-5, 0.8e-5])
    for k in range(20000):
        try:
            ref.step(cur)
        except ParameterError as exc:
            msg = str(exc)
            break
        fmu.step(cur)
    else:
        pytest.fail("Euler was never refused")
    assert k > 10
    with pytest.raises(ParameterError) as info:
        fmu.step(cur)
    assert str(info.value) == msg and "\n" not in msg and msg.startswith("forward Euler (eq. 2) is unstable")
    fmu.close()


@pytest.mark.parametrize("field, value, message", [
    ("clock_period_s", 0.0015,
     r"^neuron\.clock_period_s: must be a whole number of neuron\.dt_s = 0\.001 s, got 0\.0015$"),
    ("clock_period_s", -0.1, r"^neuron\.clock_period_s: must be >= 0, got -0\.1$"),
    ("dt_s", 0.0, r"^neuron\.dt_s: must be > 0, got 0$"),
])
def test_the_fmu_checks_its_parameters_as_neuron_params_does(fmu_of, field, value, message):
    """Parameters set by another FMI tool are checked when the instance leaves initialisation
    mode, as hwsim.params checks them (the dataclass refuses the same values)."""
    with pytest.raises(ParameterError):
        dataclasses.replace(N, **{field: value})
    bad = dataclasses.replace(N, reset="alternating")
    object.__setattr__(bad, field, value)  # past the dataclass's own check
    with pytest.raises(ParameterError, match=message):
        load_fmu(fmu_of(4)).instantiate("bad", bad, M, "exact")


@pytest.mark.parametrize("reset", ["paper", "alternating"])
def test_a_communication_step_is_k_neuron_steps(fmu_of, reset):
    """h = 10 dt is 10 neuron steps with the inputs held: the final state is the same
    doubles as 10 population steps (exact), the spikes add up, the first spike's offset is
    its step's start plus its offset in the step, the energies sum the steps. A clock of
    25 dt (alternating) ticks inside every other communication step, at the same neuron
    steps as the population's."""
    n = 16
    neuron = dataclasses.replace(N, reset=reset, clock_period_s=0.025)
    tile = load_fmu(fmu_of(n)).instantiate("t", neuron, M, "exact")
    ref = MLIFPopulation(n, neuron, M, method="exact")
    rng = np.random.default_rng(4)
    for _ in range(30):
        cur = rng.uniform(0.0, 2e-5, n)
        counts = np.zeros(n, dtype=np.int64)
        first = np.full(n, np.nan)
        e_src = 0.0
        for s in range(10):
            ref.step(cur)
            c = ref.spike_count
            new = (c > 0) & (counts == 0)
            first[new] = s * N.dt_s + ref.spike_offset_s[new]
            counts += c
            e_src += ref.energy.source_j
        got = tile.step(cur, 10 * N.dt_s).copy()
        assert np.array_equal(got, counts)
        off = tile.get_array(VR.SPIKE_OFFSET)
        assert np.array_equal(np.where(counts > 0, off, np.nan), first, equal_nan=True)
        assert np.all(off[counts == 0] == -1.0)
        assert np.array_equal(tile.get_array(VR.V), ref.v_v)
        assert np.array_equal(tile.get_array(VR.POLARITY), ref.polarity)
        last, total = tile.energies()
        assert last.source_j == pytest.approx(e_src, rel=1e-12)
        assert total.source_j == pytest.approx(ref.energy_total.source_j, rel=1e-12)
    assert tile.get_integer([VR.NEURON_STEPS]) == [300]
    ticks = 11 if reset == "alternating" else 0  # before steps 25, 50, ..., 275
    assert tile.counters() == {"neuron_steps": 300, "clock_ticks": ticks, "spike_total": ref.spike_total,
                               "toggles": ref.toggles, "m_min_ohm": M.m0_ohm}
    assert ref.clock_ticks == ticks
    with pytest.raises(ParameterError, match=r"^communication step 0\.0015 s is not a multiple of dt = 0\.001 s$"):
        tile.step(np.zeros(n), 1.5e-3)
    tile.close()


def test_an_error_reaches_the_instance_that_failed(fmu_of):
    """fmpy's native log proxy keeps one logger per process (and a dangling one once a
    failing instance's own last_error variable, also after another master registered its
    logger (fmpy.simulate_fmu does)."""
    from fmpy import simulate_fmu

    f = load_fmu(fmu_of(4))
    a, b = f.instantiate("a"), f.instantiate("b")
    simulate_fmu(str(fmu_of(1)), stop_time=0.002, output_interval=1e-3, logger=lambda *args: None)
    with pytest.raises(ParameterError, match=r"^communication step 0\.0025 s is not a multiple of dt = 0\.001 s$"):
        a.step(np.zeros(4), 2.5e-3)
    assert b.last_error() == ""
    b.step(np.zeros(4), 1e-3)
    a.close()
    b.close()


def test_population_of_several_tiles(fmu_dir):
    """40 cells as tiles of 16, 16 and 8 (two FMUs built on demand), a 2-D shape."""
    ref = MLIFPopulation((5, 8), method="incremental")
    fmu = FMUPopulation((5, 8), method="incremental", fmu_dir=fmu_dir, tile_neurons=16)
    assert fmu.tile_sizes == (16, 16, 8)
    for cur in random_currents(300, 40, seed=9):
        cur = cur.reshape(5, 8)
        assert np.array_equal(ref.step(cur), fmu.step(cur))
    assert fmu.v_v.shape == (5, 8) and np.max(np.abs(ref.v_v - fmu.v_v)) <= 1e-12
    assert fmu.energy_total.source_j == pytest.approx(ref.energy_total.source_j, rel=1e-10)
    assert fmu.backend == "fmu"
    with pytest.raises(StimulusError, match="non-finite"):
        fmu.step(np.full((5, 8), np.nan))
    with pytest.raises(StimulusError, match="does not match"):
        fmu.step(np.zeros(3))
    fmu.close()


def test_sources_in_the_fmu_rebuild_it(fmu_of, tmp_path):
    """sources/ and <SourceFiles> are complete: fmpy's build helper makes a working binary."""
    from fmpy import extract
    from fmpy.build import build_platform_binary

    cmake = find_toolchain().cmake
    unzipped = extract(str(fmu_of(16)), unzipdir=str(tmp_path / "x"))
    so = tmp_path / "x" / "binaries" / "linux64" / "mlif_tile.so"
    so.unlink()
    env_path = os.environ["PATH"]
    os.environ["PATH"] = f"{cmake.parent}{os.pathsep}{env_path}"  # fmpy runs "cmake" from PATH
    try:
        build_platform_binary(str(tmp_path / "x"))
    finally:
        os.environ["PATH"] = env_path
    assert so.is_file()
    rebuilt = tmp_path / "rebuilt.fmu"
    shutil.make_archive(str(rebuilt.with_suffix("")), "zip", unzipped)
    rebuilt.with_suffix(".zip").rename(rebuilt)
    a = FMUPopulation(16, fmu=rebuilt, method="exact")
    b = MLIFPopulation(16, method="exact")
    for cur in random_currents(100, 16, seed=1):
        assert np.array_equal(a.step(cur), b.step(cur))
    a.close()


# ---------------------------------------------------------------------------------------
# bad input: one clear line
# ---------------------------------------------------------------------------------------

class Run:
    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


@pytest.fixture
def run_cli(capsys):
    """Run the hwsim command in this process: run_cli(*argv) -> (returncode, stdout, stderr)."""
    from hwsim.cli import main

    def run(*args):
        capsys.readouterr()
        code = main([str(a) for a in args])
        out = capsys.readouterr()
        return Run(code, out.out, out.err)

    return run


@pytest.mark.parametrize("n", [0, -3, MAX_NEURONS + 1])
def test_bad_neuron_count_is_one_line(tmp_path, run_cli, n):
    with pytest.raises(ParameterError, match=r"^--neurons must be an integer in 1\.\.16384, got"):
        build_fmu(tmp_path / "x.fmu", n)
    r = run_cli("fmu", "build", "--neurons", str(n), "-o", str(tmp_path / "x.fmu"))
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("hwsim: error: --neurons must be an integer")
    assert not list(tmp_path.iterdir())
    with pytest.raises(ParameterError):
        build_fmu(tmp_path / "x.fmu", True)
    with pytest.raises(ParameterError, match="must end in .fmu"):
        build_fmu(tmp_path / "x.zip", 4)


def test_missing_compiler_or_cmake_is_one_line(tmp_path, monkeypatch, run_cli):
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(empty))
    with pytest.raises(FMUError, match=r"^no C compiler found \(cc, gcc or clang on PATH, or \$CC\)"):
        find_toolchain()
    r = run_cli("fmu", "build", "--neurons", "4", "-o", str(tmp_path / "x.fmu"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no C compiler found" in r.stderr
    assert not (tmp_path / "x.fmu").exists()
    monkeypatch.undo()
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(FMUError, match=r"^CC: C compiler '.*no-such-cc' not found or not executable$"):
        find_toolchain()
    monkeypatch.setenv("CC", "gcc -O2")
    with pytest.raises(FMUError, match="must be one executable"):
        find_toolchain()
    monkeypatch.delenv("CC")
    monkeypatch.setenv("MEMSLAM_CMAKE", str(tmp_path / "no-such-cmake"))
    with pytest.raises(FMUError, match=r"^MEMSLAM_CMAKE: cmake '.*' not found or not executable$"):
        find_toolchain()


def test_a_failing_compiler_is_one_line(tmp_path, monkeypatch, fmu_dir):
    """A compiler that runs but fails: CMake's error, as one line, and no FMU written."""
    bad = tmp_path / "cc"
    bad.write_text("#!/bin/sh\necho 'error: this compiler refuses everything' >&2\nexit 1\n")
    bad.chmod(0o755)
    with pytest.raises(FMUError) as info:
        build_fmu(tmp_path / "x.fmu", 4, cc=bad)
    assert str(info.value).startswith("cmake (configure) failed") and "\n" not in str(info.value)
    assert not (tmp_path / "x.fmu").exists() and not list(tmp_path.glob(".x.fmu*"))


def test_corrupt_fmu_paths_are_one_line(tmp_path, fmu_of, run_cli):
    good = fmu_of(4)
    garbage = tmp_path / "garbage.fmu"
    garbage.write_bytes(b"not a zip at all")
    truncated = tmp_path / "truncated.fmu"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    empty_zip = tmp_path / "empty.fmu"
    with zipfile.ZipFile(empty_zip, "w") as zf:
        zf.writestr("hello.txt", "x")
    bad_xml = tmp_path / "badxml.fmu"
    with zipfile.ZipFile(bad_xml, "w") as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription fmiVersion='2.0'")
    no_binary = tmp_path / "nobinary.fmu"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(no_binary, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    cases = {tmp_path / "missing.fmu": "FMU not found", garbage: "not an FMU (not a zip archive)",
             truncated: "not an FMU", empty_zip: "not an FMU (no modelDescription.xml)",
             bad_xml: "invalid modelDescription.xml", no_binary: "no binary for this platform",
             tmp_path: "not an FMU (not a zip archive)"}
    for path, text in cases.items():
        with pytest.raises(FMUError) as info:
            load_fmu(path)
        msg = str(info.value)
        assert msg.startswith(f"{path}: ") and text in msg and "\n" not in msg, msg
    out = tmp_path / "r.json"
    r = run_cli("cosim", "--fmu", str(garbage), "--duration-s", "0.01", "--bias-a", "1e-6", "-o", str(out))
    assert r.returncode == 2 and r.stderr == f"hwsim: error: {garbage}: not an FMU (not a zip archive)\n"
    assert not out.exists()


def test_a_tampered_guid_is_refused(tmp_path, fmu_of):
    good = fmu_of(4)
    md = load_fmu(good).guid
    tampered = tmp_path / "tampered.fmu"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(tampered, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(md.encode(), b"{11111111-1111-1111-1111-111111111111}")
            dst.writestr(item, data)
    with pytest.raises(FMUError, match="GUID .* does not match this binary's"):
        FMUPopulation(4, fmu=tampered)
    with pytest.raises(ParameterError, match="a tile of 4 neurons for a population of 5"):
        FMUPopulation(5, fmu=good)


def test_model_description_refuses_bad_sizes():
    with pytest.raises(ParameterError):
        model_description_xml(0, "{00000000-0000-0000-0000-000000000000}")
    with pytest.raises(ParameterError, match="unknown method"):
        model_description_xml(2, "{00000000-0000-0000-0000-000000000000}", method="rk4")


# ---------------------------------------------------------------------------------------
# the co-simulation master
# ---------------------------------------------------------------------------------------

def write_stimulus(path, times, values):
    lines = ["time_s," + ",".join(f"i{j}" for j in range(values.shape[1]))]
    lines += [f"{float(t)!r}," + ",".join(repr(float(x)) for x in row) for t, row in zip(times, values)]
    path.write_text("\n".join(lines) + "\n")


def test_cosim_stimulus_per_tile_equals_populations(fmu_of, tmp_path):
    """Two tiles of 16 from one FMU, a stimulus per tile and neuron held from row to row,
    communication step 2 dt: the same spikes and energies as two populations fed alike."""
    from hwsim.cosim import run_cosim

    rng = np.random.default_rng(11)
    times = np.arange(0, 0.2, 0.01)  # a new row every 10 ms
    values = rng.uniform(0.0, 4e-6, (times.size, 32))
    stim = tmp_path / "stim.csv"
    write_stimulus(stim, times, values)
    r = run_cosim([fmu_of(16)], tiles=2, duration_s=0.2, step_s=2e-3, stimulus=stim, method="exact")
    assert r.steps == 100 and r.neuron_steps_per_step == 2 and r.tile_sizes == [16, 16]
    pops = [MLIFPopulation(16, method="exact") for _ in range(2)]
    for k in range(100):
        row = int(np.searchsorted(times, k * 2e-3 + 1e-12, side="right")) - 1
        for q in range(2):
            c = 0
            for _ in range(2):
                pops[q].step(values[row, 16 * q:16 * (q + 1)])
                c += int(pops[q].spike_count.sum())
            assert r.spikes[k, q] == c
    for q in range(2):
        assert r.energy_j[-1, q, 0] == pytest.approx(pops[q].energy_total.source_j, rel=1e-12)
    assert r.spikes.sum() > 100
    assert sum(int(c.sum()) for c in r.spike_counts) == r.spikes.sum() == sum(ev[3] for ev in r.events)


def test_cosim_crossbar_feedback_equals_the_loop_in_python(fmu_of):
    """The crossbar read of the last step's spikes closes the loop: the master's run equals
    the same loop written with MLIFPopulation and hwsim.crossbar, spike for spike."""
    from hwsim.cosim import CROSSBAR_TARGET_A, run_cosim
    from hwsim.crossbar import Crossbar, CrossbarConfig

    r = run_cosim([fmu_of(16)], tiles=2, duration_s=0.3, crossbar=True, seed=3, bias_a=1.3e-6, method="exact")
    w = np.random.default_rng(3).uniform(-1.0, 1.0, (32, 32))
    xb = Crossbar.from_weights(w, CrossbarConfig(tile_rows=16, tile_cols=16))
    diff = xb.effective_weights().toarray() * xb.gain_s_per_weight
    gain = CROSSBAR_TARGET_A / (0.1 * max(np.maximum(diff, 0).sum(axis=0).max(), np.maximum(-diff, 0).sum(axis=0).max()))
    assert r.crossbar["gain"] == pytest.approx(gain, rel=1e-15)
    pop = MLIFPopulation(32, method="exact")
    counts = np.zeros(32, dtype=np.int64)
    for k in range(300):
        cur = np.maximum(1.3e-6 + gain * xb.read(np.repeat(np.arange(32), counts), 0.1), 0.0)
        pop.step(cur)
        counts = pop.spike_count.astype(np.int64)
        assert [int(counts[:16].sum()), int(counts[16:].sum())] == r.spikes[k].tolist()
    assert r.spikes.sum() > 200 and r.crossbar["synaptic_events"] > 0 and r.crossbar["read_energy_j"] > 0


def test_cosim_cli_writes_json_and_csv(fmu_of, tmp_path, run_cli):
    fmu = fmu_of(16)
    stim = tmp_path / "stim.csv"
    write_stimulus(stim, np.array([0.0, 0.05]), np.array([[2e-6] * 16, [0.0] * 16]))  # one column per neuron
    out = tmp_path / "r.json"
    spikes = tmp_path / "spikes.csv"
    r = run_cli("cosim", "--fmu", str(fmu), "--fmu", str(fmu), "--duration-s", "0.1", "--stimulus", str(stim),
                "--method", "euler", "-o", str(out), "--spikes", str(spikes))
    assert r.returncode == 0, r.stderr
    assert "cosim: 2 tile(s) x 16 neurons, 100 steps of 1 ms (0.1 s), euler integrator, paper reset" in r.stdout
    d = json.loads(out.read_text())
    assert d["format"] == "memslam-cosim" and d["steps"] == 100 and d["method"] == "euler"
    # 2 uA for 50 ms: a cell fires every ~14 steps (Euler), the same in both tiles
    assert d["tiles"][0]["spike_counts"] == d["tiles"][1]["spike_counts"] and d["tiles"][0]["spikes"] == 16 * 3
    ev = spikes.read_text().splitlines()
    assert ev[0] == "time_s,tile,neuron,count" and len(ev) == 1 + 96
    csv_out = tmp_path / "r.csv"
    r = run_cli("cosim", "--fmu", str(fmu), "--duration-s", "0.01", "--bias-a", "2e-6", "-o", str(csv_out))
    assert r.returncode == 0, r.stderr
    rows = csv_out.read_text().splitlines()
    assert rows[0] == "time_s,tile,spikes,source_j,memristor_j,reset_j" and len(rows) == 11
    table = np.array([[float(x) for x in row.split(",")] for row in rows[1:]])
    assert np.allclose(table[:, 0], np.arange(1, 11) * 1e-3, rtol=1e-12) and np.all(np.diff(table[:, 3]) > 0)
    assert [float(x) for x in ev[1].split(",")][1:] == [0.0, 0.0, 1.0]  # tile 0, neuron 0, one spike
    # the alternating reset from --params: the FMUs count the H-bridge flips
    params = tmp_path / "alt.toml"
    params.write_text('[neuron]\nreset = "alternating"\nclock_period_s = 0.02\n')
    alt_out = tmp_path / "alt.json"   # a new file: an existing output is replaced only with --force
    r = run_cli("cosim", "--fmu", str(fmu), "--duration-s", "0.1", "--bias-a", "2e-6", "--params", str(params),
                "-o", str(alt_out))
    assert r.returncode == 0, r.stderr
    d = json.loads(alt_out.read_text())
    assert d["reset"] == "alternating" and d["tiles"][0]["clock_ticks"] == 4  # before steps 20, 40, 60, 80
    assert d["toggles_total"] == d["spikes_total"] + 4 * 16 and d["spikes_total"] > 16
    assert f"H-bridge flips {d['toggles_total']} (4 clock ticks)" in r.stdout


@pytest.mark.parametrize("content, message", [
    ("time_s,a,b\n0,1e-6,1e-6\n", "2 current columns, expected 16"),
    ("t,a\n0,1\n", "expected a header row starting with time_s"),
    ("time_s," + ",".join(["x"] * 16) + "\n0.01," + ",".join(["0"] * 16) + "\n", "the first row must be at time_s = 0"),
    ("time_s," + ",".join(["x"] * 16) + "\n0," + ",".join(["abc"] * 16) + "\n", "not a number"),
    ("time_s," + ",".join(["x"] * 16) + "\n0," + ",".join(["nan"] * 16) + "\n", "values must be finite"),
])
def test_cosim_bad_stimulus_is_one_line(fmu_of, tmp_path, run_cli, content, message):
    stim = tmp_path / "s.csv"
    stim.write_text(content)
    out = tmp_path / "r.json"
    r = run_cli("cosim", "--fmu", str(fmu_of(16)), "--duration-s", "0.01", "--stimulus", str(stim), "-o", str(out))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and message in r.stderr, r.stderr
    assert not out.exists()


def test_cosim_bad_arguments_are_one_line(fmu_of, tmp_path, run_cli):
    fmu = str(fmu_of(16))
    out = str(tmp_path / "r.json")
    for args, message in [
        (["--step-s", "0.0015"], "--step-s = 0.0015 s is not a whole number of dt = 0.001 s"),
        (["--duration-s", "0.0105"], "is not a whole number of communication steps"),
        (["--tiles", "0"], "--tiles must be an integer in 1..1024"),
        (["-o", str(tmp_path / "r.txt")], "must end in .json or .csv"),
        (["--bias-a", "0"], "nothing drives the tiles"),
    ]:
        base = ["cosim", "--fmu", fmu, "--duration-s", "0.01", "--bias-a", "1e-6", "-o", out]
        for i in range(0, len(args), 2):  # later options override the base
            if args[i] in base:
                base[base.index(args[i]) + 1] = args[i + 1]
            else:
                base += args[i:i + 2]
        r = run_cli(*base)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and message in r.stderr, (args, r.stderr)
    assert not list(tmp_path.glob("r.*"))


# ---------------------------------------------------------------------------------------
# the backend switch of the pose-cell networks (slam run --backend)
# ---------------------------------------------------------------------------------------

def test_pose_cells_on_the_fmu_backend_equal_the_behavioural(fmu_dir):
    """A 6x6x8 pose-cell network (the smallest kernel radius of 2 fits 5 cells per axis)
    for 1 s of neuron time, 10 frames of 100 steps with a velocity on all three axes and
    the heading decoded by the network itself, the alternating reset with its clock (9
    ticks): the FMU tiles give the same spikes every frame, the same final spikes and the
    same decoded pose as MLIFPopulation on the reference path. The network turns spikes
    into currents and poses with the same code on both sides, so the only numeric
    difference is the neurons' (below 5e-14 V, the bound at the top), and a spike can
    differ only where a membrane ends a step within that of V_th: on 2.9e5 cell-steps of
    continuous currents, probability ~1e-5. So the comparisons are exact, the pose too.
    The currents are set here, not taken from the defaults (tuned for 24x24x24): with
    these the small torus holds one packet of about 50 spiking cells that moves."""
    from hwsim.fmu import population_factory
    from hwsim.kernels import V_SNAP_V
    from slam.pose_cells import PoseCellNetwork, PoseCellParams

    params = PoseCellParams(shape=(6, 6, 8), kernel_radius_cells=2, kernel="reference", exc_current_a=3.8e-6,
                            inh_current_a=0.3e-6, global_inh_a_per_spike=0.75e-6, bias_a=1.0e-6,
                            target_spikes=50.0, method="incremental")
    neuron = dataclasses.replace(N, reset="alternating")
    fmu_backend = population_factory("fmu", fmu_dir=fmu_dir)
    ref = PoseCellNetwork(params, neuron, M)
    fmu = PoseCellNetwork(params, neuron, M, population=fmu_backend)
    assert type(ref.pop) is MLIFPopulation and ref.pop.backend == "numba" and type(fmu.pop) is FMUPopulation
    spikes = 0
    poses = []
    for frame in range(10):
        for net in (ref, fmu):
            if frame == 0:
                net.inject_packet((3.0, 3.0, 4.0), 1.5)
            net.start_frame()
            net.run_steps(100, (0.6, 0.2), 0.03, 0.02)
        a, b = ref.end_frame(), fmu.end_frame()
        assert np.array_equal(ref.frame_counts, fmu.frame_counts), frame
        assert np.array_equal(ref.spikes, fmu.spikes), frame
        assert np.array_equal(ref.pose_cells(), fmu.pose_cells()) and np.all(np.isfinite(a.pose_cells)), frame
        assert (a.spikes, a.silent_steps, a.split) == (b.spikes, b.silent_steps, b.split)
        # the kernels set a relaxing membrane with no input to 0 once below V_SNAP_V (so quiet
        # cells can be skipped); the FMU lets it decay on. Each snap moves a cell by under
        # V_SNAP_V and the difference then decays with M C; a cell snaps again only after
        # relaxing, about a time constant or more, so the sum stays under
        # V_SNAP_V / (1 - 1/e) < 2 V_SNAP_V (measured 1.03e-9 V).
        assert np.max(np.abs(ref.pop.v_v - fmu.pop.v_v)) <= 2 * V_SNAP_V + 1e-12
        assert np.array_equal(ref.pop.polarity, fmu.pop.polarity)
        spikes += a.spikes
        poses.append(a.pose_cells)
    assert ref.steps == fmu.steps == fmu.pop.steps == 1000 and fmu.pop.clock_ticks == ref.pop.clock_ticks == 9
    assert (fmu.pop.spike_total, fmu.pop.toggles) == (ref.pop.spike_total, ref.pop.toggles)
    assert fmu.pop.energy_total.source_j == pytest.approx(ref.pop.energy_total.source_j, rel=1e-10)
    assert spikes > 10 * 100 * 20  # the packet lives: about 50 cells spike per step
    # and it moves: over the 10 frames the decoded pose spans more than a cell on every axis
    assert np.all(np.ptp(np.array(poses), axis=0) > 1.0)
    fmu.pop.close()


def test_population_factory_names_the_backends():
    from hwsim.fmu import POPULATION_BACKENDS, population_factory

    assert POPULATION_BACKENDS == ("behavioural", "fmu")
    assert population_factory("behavioural") is None
    with pytest.raises(ParameterError, match=r"^unknown backend 'spice' \(choose from behavioural, fmu\)$"):
        population_factory("spice")


@pytest.fixture
def small_dataset(tmp_path, capsys):
    """A 0.5 s recorded flight, simulated with 32x24 cameras (front and down)."""
    from slam.cli import main

    ds = tmp_path / "ds"
    flight = tmp_path / "rec.tum"
    flight.write_text("\n".join(f"{0.1 * k!r} {0.3 * k!r} 0.0 2.0 0 0 0 1" for k in range(6)) + "\n")
    small = tmp_path / "small.toml"
    small.write_text("[camera]\nwidth_px = 32\nheight_px = 24\n[down_camera]\nenabled = true\n"
                     "width_px = 32\nheight_px = 24\n")
    assert main(["simulate", "-t", str(flight), "-c", str(small), "--out", str(ds), "--no-progress"]) == 0
    capsys.readouterr()
    return ds


def test_slam_run_backend_fmu_equals_behavioural(fmu_dir, small_dataset, tmp_path, capsys):
    """`slam run --backend fmu` on 6x6x8 networks: the same estimate, byte for byte, and the
    same spikes as the behavioural backend (which runs the fused kernel: the same steps)."""
    from slam.cli import main

    config = tmp_path / "pc.toml"
    config.write_text("".join(f"[{t}]\nshape = [6, 6, 8]\nkernel_radius_cells = 2\n"
                              for t in ("pose_cells_xyz", "pose_cells_yaw")))
    runs = {}
    for backend in ("behavioural", "fmu"):
        out = tmp_path / backend
        args = ["run", "--dataset", str(small_dataset), "-c", str(config), "--out", str(out), "--no-progress",
                "--no-plot"]
        assert main(args + ["--backend", backend]) == 0, capsys.readouterr().err
        runs[backend] = (out / "estimate.tum").read_bytes(), json.loads((out / "metrics.json").read_text())
    (est_b, m_b), (est_f, m_f) = runs["behavioural"], runs["fmu"]
    assert est_b == est_f and m_b["spikes"] == m_f["spikes"] > 1000


def test_slam_run_backend_fmu_refuses_the_series_integrator_in_one_line(small_dataset, tmp_path, capsys):
    """The FMU's C code has no "series" integrator (MLIFPopulation's default, which a
    pose-cell network may be set to): `slam run --backend fmu` says so before it builds or
    flies anything, exit 2, one line naming the table and the value, nothing written."""
    from slam.cli import main

    config = tmp_path / "pc.toml"
    config.write_text('[pose_cells_yaw]\nmethod = "series"\n')
    out = tmp_path / "run"
    assert main(["run", "--dataset", str(small_dataset), "-c", str(config), "--backend", "fmu", "--out", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == ("slam: error: [pose_cells_yaw] method = 'series': the tile FMU (--backend fmu) has "
                   "incremental, exact, euler\n")
    assert not out.exists()


def test_slam_run_backend_fmu_without_a_compiler_is_one_line(small_dataset, tmp_path, monkeypatch, capsys):
    """`slam run --backend fmu` refuses as one line, exit 2, when the tile FMU cannot be
    built, and writes nothing; `slam run --backend` takes only the two names."""
    from slam.cli import main

    ds = small_dataset
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    out = tmp_path / "run"
    assert main(["run", "--dataset", str(ds), "--backend", "fmu", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == f"slam: error: CC: C compiler '{tmp_path / 'no-such-cc'}' not found or not executable\n"
    assert not out.exists()
    # a usage error is one line and exit status 2 as well (slam.cli catches argparse's exit)
    assert main(["run", "--dataset", str(ds), "--backend", "spice", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'spice'" in err and len(err.strip().splitlines()) == 1
