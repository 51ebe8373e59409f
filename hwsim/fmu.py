"""The MLIF tile as an FMI 2.0 co-simulation FMU: build, load, and a population on it.

The FMU (C sources in ``rtl_models/fmu/``) holds one tile of N MLIF neurons with the
arithmetic of :mod:`hwsim.kernels`, operation for operation, and needs no Python at run
time. Its inputs are the N membrane currents (A), held over a communication step; a
step of h seconds advances round(h / dt) neuron steps. Its outputs are each cell's spikes
in the last communication step and the offset of its first one (s, -1 without a spike),
the membrane voltages, memristor fluxes, memristances and H-bridge orientations (+1/-1),
the energies of the last communication step and since the start (source, memristor,
reset, J), and the tile's counters since the start (neuron steps, spikes, clock ticks,
H-bridge flips, the smallest M of an Euler step). The device and neuron parameters (C,
V_th, V_reset, dt, the reset, the alternating reset's clock period, R_ON, R_OFF, M0,
mu_v, D) and the integrator (incremental, exact, euler) are FMI parameters.

N is fixed when the FMU is built: FMI 2.0 has only scalar variables, each with its own
value reference in modelDescription.xml, which an importer reads before it instantiates
the FMU (structural parameters and arrays came with FMI 3.0). So one FMU is one tile
size; :class:`FMUPopulation` builds (and caches) the sizes it needs.

    build_fmu("tile.fmu", n_neurons=64)           # CMake and the system C compiler
    pop = FMUPopulation((6, 6, 8), method="exact")  # the interface of MLIFPopulation
    spikes = pop.step(current_a)

References
----------
Modelica Association, Functional Mock-up Interface 2.0.1 (2019), chapter 4 (co-simulation);
Pirozzo et al. 2025, eqs. (1)-(2), (10)-(11).
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import dataclasses
import hashlib
import itertools
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
import weakref
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence
from xml.sax.saxutils import quoteattr

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import FMUError, MemslamError, ParameterError
from .io import atomic_path
from .neuron import PopulationBase, StepEnergy
from .params import MemristorParams, NeuronParams

__all__ = ["build_fmu", "BuildResult", "find_toolchain", "Toolchain", "load_fmu", "TileFMU", "FMUPopulation",
           "model_description_xml", "population_factory", "POPULATION_BACKENDS", "FMU_METHODS", "MODEL_IDENTIFIER",
           "MAX_NEURONS", "VR"]

MODEL_IDENTIFIER = "mlif_tile"
# the largest tile: the model description holds 7 scalar variables per neuron (about 1 kB),
# so 16384 neurons are a 16 MB XML that fmpy reads in seconds
MAX_NEURONS = 16384
# a larger population is stepped as several tiles of at most this many cells by default
# (a quarter of MAX_NEURONS: a 4 MB model description per tile size)
DEFAULT_TILE_NEURONS = 4096

METHOD_CODES = {"incremental": 1, "exact": 2, "euler": 3}   # hwsim.kernels.METHOD_CODES less "series"
# the integrators the FMU's C code has (hwsim.neuron.METHODS less "series", which it does not)
FMU_METHODS = tuple(METHOD_CODES)
RESET_CODES = {"paper": 1, "alternating": 2}


class VR:
    """Value references of the tile FMU (rtl_models/fmu/src/mlif_fmu.c has the same)."""

    C_F, V_TH, V_RESET, DT, CLOCK_PERIOD = 0, 1, 2, 3, 4
    R_ON, R_OFF, M0, MU_V, D = 5, 6, 7, 8, 9
    RESET, METHOD = 10, 11
    E_SOURCE, E_MEMRISTOR, E_RESET = 20, 21, 22             # since the start
    STEP_E_SOURCE, STEP_E_MEMRISTOR, STEP_E_RESET = 23, 24, 25  # of the last communication step
    SPIKES, NEURON_STEPS, CLOCK_TICKS = 30, 31, 32          # Integer
    SPIKE_TOTAL, TOGGLES, M_MIN = 33, 34, 35                # Real (counts exact to 2^53)
    LAST_ERROR = 40  # String (local): the message of the FMU's last error
    STRIDE = 1_000_000  # array variable j of block b has value reference b * STRIDE + j
    CURRENT, SPIKE_COUNT, SPIKE_OFFSET, V, PHI, M, POLARITY = 1, 2, 3, 4, 5, 6, 7


# (name, value reference, unit, description, NeuronParams / MemristorParams field)
_REAL_PARAMETERS = (
    ("neuron.c_f", VR.C_F, "F", "membrane capacitance C", "c_f"),
    ("neuron.v_th_v", VR.V_TH, "V", "threshold voltage V_th", "v_th_v"),
    ("neuron.v_reset_v", VR.V_RESET, "V", "reset voltage V_reset", "v_reset_v"),
    ("neuron.dt_s", VR.DT, "s", "neuron step dt (a communication step is a whole number of them)", "dt_s"),
    ("neuron.clock_period_s", VR.CLOCK_PERIOD, "s",
     "the alternating reset's clock: flips every H-bridge once per period (0: no clock; a whole number of dt)",
     "clock_period_s"),
    ("memristor.r_on_ohm", VR.R_ON, "Ohm", "R_ON, fully doped", "r_on_ohm"),
    ("memristor.r_off_ohm", VR.R_OFF, "Ohm", "R_OFF, undoped", "r_off_ohm"),
    ("memristor.m0_ohm", VR.M0, "Ohm", "initial memristance M0", "m0_ohm"),
    ("memristor.mu_v_m2_per_v_s", VR.MU_V, "m2/(V.s)", "dopant mobility mu_v", "mu_v_m2_per_v_s"),
    ("memristor.d_m", VR.D, "m", "film thickness D", "d_m"),
)
_ENERGIES = ("source", "memristor", "reset")
_UNITS = {  # name: SI base-unit exponents
    "A": {"A": 1}, "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "F": {"kg": -1, "m": -2, "s": 4, "A": 2},
    "s": {"s": 1}, "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2}, "V.s": {"kg": 1, "m": 2, "s": -2, "A": -1},
    "J": {"kg": 1, "m": 2, "s": -2}, "m": {"m": 1}, "m2/(V.s)": {"kg": -1, "s": 2, "A": 1},
}
_SOURCES = ("src/mlif_fmu.c", "src/mlif_kernels.c", "src/mlif_kernels.h", "include/fmi2Functions.h",
            "include/fmi2FunctionTypes.h", "include/fmi2TypesPlatform.h", "include/LICENSE.txt")


def fmu_source_dir() -> Path:
    """``rtl_models/fmu`` of this source tree (the C sources and CMakeLists.txt)."""
    d = Path(__file__).resolve().parent.parent / "rtl_models" / "fmu"
    if not (d / "CMakeLists.txt").is_file():
        raise FMUError(f"the FMU sources are not beside this memslam ({d} is missing): install memslam from its "
                       "source tree (pip install -e .)")
    return d


# ---------------------------------------------------------------------------------------
# the toolchain
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Toolchain:
    """The CMake and C compiler executables of a build."""

    cmake: Path
    cc: Path


def _executable(name: str, what: str, origin: str) -> Path:
    if not name or any(c.isspace() for c in name) or "\0" in name:
        raise FMUError(f"{origin}: {what} {name!r} must be one executable (a name or a path, no arguments)")
    found = shutil.which(name)
    if found is None:
        raise FMUError(f"{origin}: {what} {name!r} not found or not executable")
    return Path(found).resolve()


def find_toolchain(cc: str | os.PathLike | None = None, cmake: str | os.PathLike | None = None) -> Toolchain:
    """Find CMake and a C compiler; a missing one is a one-line :class:`FMUError`.

    The C compiler is ``cc`` if given, else ``$CC``, else the first of ``cc``, ``gcc``,
    ``clang`` on ``PATH``. CMake is ``cmake`` if given, else ``$MEMSLAM_CMAKE``, else
    ``cmake`` on ``PATH``, else the one that the ``cmake`` package (a dependency of fmpy)
    installs beside this Python.
    """
    if cc is not None:
        cc_path = _executable(str(cc), "C compiler", "cc")
    elif os.environ.get("CC"):
        cc_path = _executable(os.environ["CC"], "C compiler", "CC")
    else:
        for name in ("cc", "gcc", "clang"):
            found = shutil.which(name)
            if found:
                cc_path = Path(found).resolve()
                break
        else:
            raise FMUError("no C compiler found (cc, gcc or clang on PATH, or $CC): install one "
                           "(Debian: apt-get install gcc; `make system` does it)")
    if cmake is not None:
        cmake_path = _executable(str(cmake), "cmake", "cmake")
    elif os.environ.get("MEMSLAM_CMAKE"):
        cmake_path = _executable(os.environ["MEMSLAM_CMAKE"], "cmake", "MEMSLAM_CMAKE")
    else:
        found = shutil.which("cmake") or shutil.which("cmake", path=str(Path(sys.executable).parent))
        if found is None:
            raise FMUError("cmake not found (on PATH, or $MEMSLAM_CMAKE): install it "
                           "(Debian: apt-get install cmake; `make system` does it)")
        cmake_path = Path(found).resolve()
    return Toolchain(cmake=cmake_path, cc=cc_path)


# ---------------------------------------------------------------------------------------
# the model description and the build configuration
# ---------------------------------------------------------------------------------------

def _check_neurons(n_neurons) -> int:
    if isinstance(n_neurons, bool) or not isinstance(n_neurons, (int, np.integer)) \
            or not 1 <= n_neurons <= MAX_NEURONS:
        raise ParameterError(f"--neurons must be an integer in 1..{MAX_NEURONS}, got {n_neurons!r}")
    return int(n_neurons)


def _check_method(method: str) -> str:
    if method not in FMU_METHODS:
        raise ParameterError(f"unknown method {method!r} (choose from {', '.join(FMU_METHODS)})")
    return method


def _c_double(x: float) -> str:
    r = repr(float(x))
    if not re.fullmatch(r"-?[0-9.]+(e[-+]?[0-9]+)?", r):  # finite by the dataclasses' checks
        raise ParameterError(f"parameter {x!r} is not a finite number")
    return r


def config_header(n_neurons: int, guid: str, method: str, neuron: NeuronParams, memristor: MemristorParams) -> str:
    """``mlif_config.h`` of a build: N, the GUID and the parameters' start values."""
    n = _check_neurons(n_neurons)
    if not re.fullmatch(r"\{[0-9a-f-]{36}\}", guid):
        raise ParameterError(f"GUID {guid!r} is not of the form {{uuid}}")
    lines = ["/* written by hwsim fmu build: the N, GUID and start values of modelDescription.xml */",
             "#ifndef MLIF_CONFIG_H", "#define MLIF_CONFIG_H", "",
             f"#define MLIF_N {n}", f'#define MLIF_GUID "{guid}"',
             f"#define MLIF_DEFAULT_METHOD {METHOD_CODES[_check_method(method)]}",
             f"#define MLIF_DEFAULT_RESET {RESET_CODES[neuron.reset]}"]
    for _, _, _, _, field in _REAL_PARAMETERS:
        obj = neuron if hasattr(neuron, field) else memristor
        lines.append(f"#define MLIF_DEFAULT_{field.upper()} {_c_double(getattr(obj, field))}")
    return "\n".join(lines + ["", "#endif", ""])


def model_description_xml(n_neurons: int, guid: str, method: str = "incremental", neuron: NeuronParams | None = None,
                          memristor: MemristorParams | None = None) -> str:
    """The ``modelDescription.xml`` of a tile of ``n_neurons`` (FMI 2.0, co-simulation)."""
    from . import __version__

    n = _check_neurons(n_neurons)
    neuron = neuron if neuron is not None else NeuronParams()
    memristor = memristor if memristor is not None else MemristorParams()
    method = _check_method(method)
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="2.0" modelName="memslam MLIF tile" guid="{guid}"',
           f'  description={quoteattr(f"{n} memristive leaky integrate-and-fire neurons (Pirozzo et al. 2025, eq. 1)")}',
           f'  generationTool="memslam {__version__}" variableNamingConvention="structured" '
           'numberOfEventIndicators="0">',
           f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" needsExecutionTool="false" '
           'canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false" maxOutputDerivativeOrder="0" '
           'canRunAsynchronuously="false" canBeInstantiatedOnlyOncePerProcess="false" '
           'canNotUseMemoryManagementFunctions="false" canGetAndSetFMUstate="false" canSerializeFMUstate="false" '
           'providesDirectionalDerivative="false">',
           '    <SourceFiles>', '      <File name="mlif_fmu.c"/>', '      <File name="mlif_kernels.c"/>',
           '    </SourceFiles>', '  </CoSimulation>', '  <UnitDefinitions>']
    for name, exps in _UNITS.items():
        attrs = " ".join(f'{k}="{v}"' for k, v in exps.items())
        out.append(f'    <Unit name={quoteattr(name)}><BaseUnit {attrs}/></Unit>')
    out += ['  </UnitDefinitions>', '  <TypeDefinitions>',
            '    <SimpleType name="ResetKind">', '      <Enumeration>',
            '        <Item name="paper" value="1" description="the membrane to V_reset"/>',
            '        <Item name="alternating" value="2" '
            'description="also flips the memristor\'s H-bridge, at each reset and each clock tick"/>',
            '      </Enumeration>', '    </SimpleType>',
            '    <SimpleType name="Integrator">', '      <Enumeration>',
            '        <Item name="incremental" value="1" description="exact segments, carried M, 1/M and decay"/>',
            '        <Item name="exact" value="2" description="closed form per segment, crossings inside the step"/>',
            '        <Item name="euler" value="3" description="eq. (2), spikes on the step grid"/>',
            '      </Enumeration>', '    </SimpleType>', '  </TypeDefinitions>',
            '  <LogCategories>', '    <Category name="logEvents"/>', '    <Category name="logStatusError"/>',
            '  </LogCategories>',
            f'  <DefaultExperiment startTime="0.0" stopTime="1.0" stepSize="{_c_double(neuron.dt_s)}"/>',
            '  <ModelVariables>']
    index = 0
    outputs: list[int] = []

    def var(name, vr, causality, variability, body, description, initial=None):
        nonlocal index
        index += 1
        init = f' initial="{initial}"' if initial else ""
        out.append(f'    <ScalarVariable name={quoteattr(name)} valueReference="{vr}" causality="{causality}" '
                   f'variability="{variability}"{init} description={quoteattr(description)}>{body}</ScalarVariable>')
        if causality == "output":
            outputs.append(index)

    for name, vr, unit, desc, field in _REAL_PARAMETERS:
        obj = neuron if hasattr(neuron, field) else memristor
        var(name, vr, "parameter", "fixed", f'<Real unit="{unit}" start="{_c_double(getattr(obj, field))}"/>', desc,
            "exact")
    var("neuron.reset", VR.RESET, "parameter", "fixed",
        f'<Enumeration declaredType="ResetKind" start="{RESET_CODES[neuron.reset]}"/>', "reset kind", "exact")
    var("method", VR.METHOD, "parameter", "fixed",
        f'<Enumeration declaredType="Integrator" start="{METHOD_CODES[method]}"/>', "integrator", "exact")
    for k, e in enumerate(_ENERGIES):
        var(f"energy.{e}_j", VR.E_SOURCE + k, "output", "continuous", '<Real unit="J"/>',
            f"{e} energy since the start")
    for k, e in enumerate(_ENERGIES):
        var(f"step_energy.{e}_j", VR.STEP_E_SOURCE + k, "output", "discrete", '<Real unit="J"/>',
            f"{e} energy of the last communication step")
    var("spikes", VR.SPIKES, "output", "discrete", "<Integer/>", "spikes of the tile in the last communication step")
    var("neuron_steps", VR.NEURON_STEPS, "output", "discrete", "<Integer/>", "neuron steps since the start")
    var("clock_ticks", VR.CLOCK_TICKS, "output", "discrete", "<Integer/>",
        "ticks of the alternating reset's clock since the start")
    var("spike_total", VR.SPIKE_TOTAL, "output", "discrete", "<Real/>", "spikes of the tile since the start")
    var("toggles", VR.TOGGLES, "output", "discrete", "<Real/>",
        "H-bridge flips of the alternating reset since the start (at resets and clock ticks)")
    var("m_min_ohm", VR.M_MIN, "output", "discrete", '<Real unit="Ohm"/>',
        "the smallest M a forward-Euler step ran at (M0 before any)")
    var("last_error", VR.LAST_ERROR, "local", "discrete", "<String/>", "the message of the last error")
    arrays = (
        ("current_a", VR.CURRENT, "input", "continuous", '<Real unit="A" start="0.0"/>', "membrane current"),
        ("spike_count", VR.SPIKE_COUNT, "output", "discrete", "<Integer/>", "spikes in the last communication step"),
        ("spike_offset_s", VR.SPIKE_OFFSET, "output", "discrete", '<Real unit="s"/>',
         "time of the first spike from the start of the last communication step (-1: none)"),
        ("v_v", VR.V, "output", "continuous", '<Real unit="V"/>', "membrane voltage"),
        ("phi_v_s", VR.PHI, "output", "continuous", '<Real unit="V.s"/>', "memristor flux"),
        ("m_ohm", VR.M, "output", "continuous", '<Real unit="Ohm"/>', "memristance, eq. (11)"),
        ("polarity", VR.POLARITY, "output", "discrete", "<Real/>",
         "orientation s (+1 / -1) of the memristor in its H-bridge: dphi/dt = s V"),
    )
    for name, block, causality, variability, body, desc in arrays:
        for j in range(n):
            var(f"{name}[{j}]", block * VR.STRIDE + j, causality, variability, body, desc)
    out += ['  </ModelVariables>', '  <ModelStructure>', '    <Outputs>']
    # no direct feedthrough: an output at a communication point follows from the state
    out += [f'      <Unknown index="{i}" dependencies=""/>' for i in outputs]
    out += ['    </Outputs>', '    <InitialUnknowns>']
    out += [f'      <Unknown index="{i}"/>' for i in outputs]
    out += ['    </InitialUnknowns>', '  </ModelStructure>', '</fmiModelDescription>', '']
    return "\n".join(out)


# ---------------------------------------------------------------------------------------
# building
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BuildResult:
    """What :func:`build_fmu` made: the FMU, its tile size, default integrator, GUID and build time."""

    path: Path
    n_neurons: int
    method: str
    guid: str
    build_s: float


def _platform() -> tuple[str, str]:
    import fmpy

    return fmpy.platform, fmpy.sharedLibraryExtension


def _run(cmd: list[str], what: str, cwd: Path) -> None:
    try:
        proc = subprocess.run(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              timeout=600, check=False)
    except OSError as exc:
        raise FMUError(f"{what}: cannot run {cmd[0]}: {exc.strerror}") from None
    except subprocess.TimeoutExpired:
        raise FMUError(f"{what}: {cmd[0]} did not finish in 600 s") from None
    if proc.returncode != 0:
        lines = [ln.strip() for ln in proc.stdout.splitlines() if ln.strip()]
        errs = [ln for ln in lines if "error" in ln.lower()]
        detail = (errs or lines or ["no output"])[0]
        raise FMUError(f"{what} failed (exit {proc.returncode}): {detail[:300]}")


def build_fmu(out: str | os.PathLike, n_neurons: int = 64, method: str = "incremental",
              neuron: NeuronParams | None = None, memristor: MemristorParams | None = None, *,
              cc: str | os.PathLike | None = None, cmake: str | os.PathLike | None = None) -> BuildResult:
    """Build the tile FMU of ``n_neurons`` with CMake and the system C compiler; write ``out`` atomically.

    ``method`` is the integrator's start value (the FMU parameter ``method`` changes it);
    ``neuron`` and ``memristor`` give the parameters' start values (the paper's by
    default). The archive holds modelDescription.xml, binaries/<platform>/mlif_tile.so
    and sources/ (with the configuration header, so the sources rebuild the same FMU).
    """
    t0 = time.perf_counter()
    n = _check_neurons(n_neurons)
    method = _check_method(method)
    neuron = neuron if neuron is not None else NeuronParams()
    memristor = memristor if memristor is not None else MemristorParams()
    dest = Path(out)
    if dest.suffix.lower() != ".fmu":
        raise ParameterError(f"{dest}: the output must end in .fmu")
    tools = find_toolchain(cc=cc, cmake=cmake)
    src = fmu_source_dir()
    platform, ext = _platform()
    # the GUID names this configuration and these sources
    h = hashlib.sha256()
    h.update(config_header(n, "{" + "0" * 8 + "-0000-0000-0000-" + "0" * 12 + "}", method, neuron, memristor).encode())
    for rel in _SOURCES:
        h.update((src / rel).read_bytes())
    guid = "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"
    header = config_header(n, guid, method, neuron, memristor)
    xml = model_description_xml(n, guid, method, neuron, memristor)
    with tempfile.TemporaryDirectory(prefix="memslam-fmu-") as tmp_name:
        tmp = Path(tmp_name)
        cfg = tmp / "config"
        cfg.mkdir()
        (cfg / "mlif_config.h").write_text(header, encoding="utf-8")
        build = tmp / "build"
        _run([str(tools.cmake), "-S", str(src), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release",
              f"-DCMAKE_C_COMPILER={tools.cc}", f"-DMLIF_CONFIG_DIR={cfg}"], "cmake (configure)", tmp)
        _run([str(tools.cmake), "--build", str(build), "--config", "Release"], "cmake (build)", tmp)
        lib = build / f"{MODEL_IDENTIFIER}{ext}"
        if not lib.is_file():
            raise FMUError(f"cmake (build) made no {lib.name}")
        files: list[tuple[str, bytes]] = [
            ("modelDescription.xml", xml.encode("utf-8")),
            (f"binaries/{platform}/{MODEL_IDENTIFIER}{ext}", lib.read_bytes()),
            ("sources/mlif_config.h", header.encode("utf-8")),
        ]
        for rel in _SOURCES:
            files.append((f"sources/{Path(rel).name}", (src / rel).read_bytes()))
        files.append(("documentation/licenses/fmi2-headers.txt", (src / "include/LICENSE.txt").read_bytes()))
        with atomic_path(dest) as part:
            with zipfile.ZipFile(part, "w", compression=zipfile.ZIP_DEFLATED) as zf:
                for name, data in files:
                    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
                    info.compress_type = zipfile.ZIP_DEFLATED
                    info.external_attr = 0o644 << 16
                    zf.writestr(info, data)
    return BuildResult(path=dest, n_neurons=n, method=method, guid=guid, build_s=time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------

class TileFMU:
    """A tile FMU on disk, checked and extracted; :meth:`instantiate` makes instances.

    Use :func:`load_fmu`. Attributes: ``path``, ``n_neurons``, ``guid``, ``model_description``
    (fmpy's), ``unzip_dir``.
    """

    def __init__(self, path: Path, model_description, unzip_dir: Path) -> None:
        self.path = path
        self.model_description = model_description
        self.guid = model_description.guid
        self.unzip_dir = unzip_dir
        self.n_neurons = sum(1 for v in model_description.modelVariables if v.causality == "input")
        self._cleanup = weakref.finalize(self, shutil.rmtree, str(unzip_dir), True)

    def instantiate(self, name: str = "tile", neuron: NeuronParams | None = None,
                    memristor: MemristorParams | None = None, method: str | None = None) -> "TileInstance":
        return TileInstance(self, name, neuron, memristor, method)


def load_fmu(path: str | os.PathLike) -> TileFMU:
    """Open a tile FMU; a missing, corrupt or foreign file is a one-line :class:`FMUError`."""
    import fmpy

    p = Path(path)
    if not p.exists():
        raise FMUError(f"{p}: FMU not found")
    if not p.is_file() or not zipfile.is_zipfile(p):
        raise FMUError(f"{p}: not an FMU (not a zip archive)")
    try:
        with zipfile.ZipFile(p) as zf:
            names = set(zf.namelist())
            bad = zf.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise FMUError(f"{p}: not an FMU (corrupt archive: {exc})") from None
    if bad is not None:
        raise FMUError(f"{p}: corrupt FMU (bad CRC in {bad})")
    if "modelDescription.xml" not in names:
        raise FMUError(f"{p}: not an FMU (no modelDescription.xml)")
    try:
        md = fmpy.read_model_description(str(p), validate=True)
    except Exception as exc:  # fmpy raises plain Exceptions and lxml errors
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise FMUError(f"{p}: invalid modelDescription.xml: {msg[:200]}") from None
    if md.fmiVersion != "2.0" or md.coSimulation is None or md.coSimulation.modelIdentifier != MODEL_IDENTIFIER:
        raise FMUError(f"{p}: not a memslam MLIF tile (FMI 2.0 co-simulation FMU {MODEL_IDENTIFIER!r})")
    platform, ext = _platform()
    lib = f"binaries/{platform}/{MODEL_IDENTIFIER}{ext}"
    if lib not in names:
        raise FMUError(f"{p}: no binary for this platform ({lib}); rebuild it with `hwsim fmu build`")
    by_vr = {v.valueReference: v for v in md.modelVariables}
    n = sum(1 for v in md.modelVariables if v.causality == "input")
    for block, vtype in ((VR.CURRENT, "Real"), (VR.SPIKE_COUNT, "Integer"), (VR.V, "Real"), (VR.PHI, "Real"),
                         (VR.POLARITY, "Real")):
        for j in (0, n - 1):
            v = by_vr.get(block * VR.STRIDE + j)
            if v is None or v.type != vtype:
                raise FMUError(f"{p}: not a memslam MLIF tile (value reference {block * VR.STRIDE + j} is missing)")
    unzip = Path(tempfile.mkdtemp(prefix="memslam-fmu-"))
    try:
        fmpy.extract(str(p), unzipdir=str(unzip))
    except Exception as exc:
        shutil.rmtree(unzip, ignore_errors=True)
        raise FMUError(f"{p}: cannot extract: {str(exc).splitlines()[0][:200]}") from None
    return TileFMU(p, md, unzip)


class TileInstance:
    """One instance of a tile FMU, initialised with the given parameters.

    :meth:`step` sets the currents, advances one communication step and reads the spike
    counts into ``counts``; the other outputs are read on request. An error of the FMU is
    a one-line :class:`~hwsim.errors.ParameterError` with the FMU's own message.
    """

    def __init__(self, fmu: TileFMU, name: str, neuron: NeuronParams | None, memristor: MemristorParams | None,
                 method: str | None) -> None:
        from fmpy.fmi2 import FMU2Slave

        self.fmu = fmu
        self.n = n = fmu.n_neurons
        self.neuron = neuron if neuron is not None else NeuronParams()
        self.memristor = memristor if memristor is not None else MemristorParams()
        self.method = _check_method(method) if method is not None else None
        self.name = name = _unique_name(name)
        try:
            self.slave = FMU2Slave(guid=fmu.guid, unzipDirectory=str(fmu.unzip_dir), modelIdentifier=MODEL_IDENTIFIER,
                                   instanceName=name)
        except Exception as exc:
            raise FMUError(f"{fmu.path}: cannot load the binary: {str(exc).splitlines()[0][:200]}") from None
        self._alive = False
        self._callbacks = _callbacks()
        try:
            self._call(self.slave.instantiate, "instantiate", callbacks=self._callbacks)
        except MemslamError:
            with contextlib.suppress(Exception):
                self.slave.freeLibrary()
            raise
        self._alive = True
        self._finalizer = weakref.finalize(self, _free_slave, self.slave)
        self._call(self.slave.setupExperiment, "setupExperiment", startTime=0.0)
        self._call(self.slave.enterInitializationMode, "enterInitializationMode")
        real = [(vr, float(getattr(self.neuron if hasattr(self.neuron, f) else self.memristor, f)))
                for _, vr, _, _, f in _REAL_PARAMETERS]
        self._call(self.slave.setReal, "setReal", [vr for vr, _ in real], [x for _, x in real])
        ints = [(VR.RESET, RESET_CODES[self.neuron.reset])]
        if self.method is not None:
            ints.append((VR.METHOD, METHOD_CODES[self.method]))
        self._call(self.slave.setInteger, "setInteger", [vr for vr, _ in ints], [x for _, x in ints])
        self._call(self.slave.exitInitializationMode, "exitInitializationMode")
        if self.method is None:
            code = self.get_integer([VR.METHOD])[0]
            self.method = {v: k for k, v in METHOD_CODES.items()}[int(code)]
        self.dt_s = self.neuron.dt_s
        self.t_s = 0.0
        # value references and buffers, built once: a step makes three calls into the FMU
        self._vr = {b: (ctypes.c_uint * n)(*range(b * VR.STRIDE, b * VR.STRIDE + n))
                    for b in (VR.CURRENT, VR.SPIKE_COUNT, VR.SPIKE_OFFSET, VR.V, VR.PHI, VR.M, VR.POLARITY)}
        self.counts = np.zeros(n, dtype=np.intc)
        self._counts_p = self.counts.ctypes.data_as(ctypes.POINTER(ctypes.c_int))
        self._dbl_p = ctypes.POINTER(ctypes.c_double)
        self._cur = np.zeros(n)
        self._cur_p = self._cur.ctypes.data_as(self._dbl_p)

    def last_error(self) -> str:
        """The FMU's message of its last error ('' if none)."""
        from fmpy.fmi2 import fmi2String

        vr = (ctypes.c_uint * 1)(VR.LAST_ERROR)
        out = (fmi2String * 1)()
        try:
            self.slave.fmi2GetString(self.slave.component, vr, 1, out)
        except Exception:
            return ""
        return out[0].decode("utf-8", "replace") if out[0] else ""

    def _call(self, fn, what: str, *args, **kwargs):
        from fmpy.fmi1 import FMICallException

        try:
            return fn(*args, **kwargs)
        except FMICallException:
            msg = self.last_error()
            raise ParameterError(msg if msg else f"FMU {self.fmu.path.name}: {what} failed") from None
        except MemslamError:
            raise
        except Exception as exc:  # fmpy: "Failed to instantiate model"
            logged = _LOG.pop(self.name, [])
            msg = logged[-1] if logged else (str(exc).splitlines()[0] if str(exc) else what)
            raise FMUError(f"FMU {self.fmu.path.name}: {msg}") from None

    def step(self, current_a: NDArray[np.float64], h_s: float) -> NDArray[np.intc]:
        """Hold ``current_a`` (n,) for ``h_s`` seconds; returns the spike counts (a live buffer)."""
        self._cur[:] = current_a
        s = self.slave
        c = s.component
        self._call(s.fmi2SetReal, "fmi2SetReal", c, self._vr[VR.CURRENT], self.n, self._cur_p)
        self._call(s.fmi2DoStep, "fmi2DoStep", c, self.t_s, h_s, 1)
        self.t_s += h_s
        self._call(s.fmi2GetInteger, "fmi2GetInteger", c, self._vr[VR.SPIKE_COUNT], self.n, self._counts_p)
        return self.counts

    def get_array(self, block: int) -> NDArray:
        """One output array of floats (VR.V, VR.PHI, VR.M, VR.POLARITY, VR.SPIKE_OFFSET)."""
        s = self.slave
        out = np.empty(self.n)
        self._call(s.fmi2GetReal, "fmi2GetReal", s.component, self._vr[block], self.n, out.ctypes.data_as(self._dbl_p))
        return out

    def get_real(self, vrs: Sequence[int]) -> list[float]:
        return self._call(self.slave.getReal, "getReal", list(vrs))

    def get_integer(self, vrs: Sequence[int]) -> list[int]:
        return self._call(self.slave.getInteger, "getInteger", list(vrs))

    def energies(self) -> tuple[StepEnergy, StepEnergy]:
        """(last communication step, since the start), J."""
        e = self.get_real(range(VR.E_SOURCE, VR.STEP_E_RESET + 1))
        return StepEnergy(*e[3:]), StepEnergy(*e[:3])

    def counters(self) -> dict[str, float]:
        """The tile's counters since the start: neuron_steps, clock_ticks, spike_total,
        toggles (H-bridge flips) and m_min_ohm (the smallest M of an Euler step)."""
        steps, ticks = self.get_integer([VR.NEURON_STEPS, VR.CLOCK_TICKS])
        spikes, toggles, m_min = self.get_real([VR.SPIKE_TOTAL, VR.TOGGLES, VR.M_MIN])
        return {"neuron_steps": int(steps), "clock_ticks": int(ticks), "spike_total": int(spikes),
                "toggles": int(toggles), "m_min_ohm": float(m_min)}

    def close(self) -> None:
        if self._alive:
            self._alive = False
            self._finalizer()


_LOG: dict[str, list[str]] = {}  # the FMUs' log messages by instance name (the last few)
_NAMES = itertools.count()
_CB: list = []


def _unique_name(name: str) -> str:
    return f"{name}#{next(_NAMES)}"


def _log_message(env, instance, status, category, message) -> None:
    name = instance.decode("utf-8", "replace") if instance else ""
    msgs = _LOG.setdefault(name, [])
    msgs.append(message.decode("utf-8", "replace").replace("%%", "%") if message else "")
    del msgs[:-5]
    if len(_LOG) > 1000:  # instances that never failed
        _LOG.pop(next(iter(_LOG)))


def _callbacks():
    """FMI callbacks with memslam's logger. It takes the message as it comes: the tile
    FMU's messages are formats without arguments ('%' doubled), so fmpy's native proxy,
    which keeps one logger per process, is not needed."""
    import fmpy
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                           fmi2CallbackLoggerTYPE)

    if not _CB:
        _CB.extend([fmi2CallbackLoggerTYPE(_log_message), fmi2CallbackAllocateMemoryTYPE(fmpy.calloc),
                    fmi2CallbackFreeMemoryTYPE(fmpy.free)])
    cb = fmi2CallbackFunctions()
    cb.logger, cb.allocateMemory, cb.freeMemory = _CB
    return cb


def _free_slave(slave) -> None:
    with contextlib.suppress(Exception):
        slave.terminate()
    with contextlib.suppress(Exception):
        slave.freeInstance()


# ---------------------------------------------------------------------------------------
# the population
# ---------------------------------------------------------------------------------------

_BUILD_CACHE: dict[tuple[Path, int], Path] = {}
_PROCESS_DIR: list[Path] = []


def _process_dir() -> Path:
    if not _PROCESS_DIR:
        d = Path(tempfile.mkdtemp(prefix="memslam-fmu-cache-"))
        atexit.register(shutil.rmtree, str(d), True)
        _PROCESS_DIR.append(d)
    return _PROCESS_DIR[0]


def tile_fmu(n_neurons: int, fmu_dir: str | os.PathLike | None = None) -> Path:
    """The tile FMU of ``n_neurons``: built once into ``fmu_dir`` (a temporary folder of this
    process by default) and reused while its sources are unchanged."""
    n = _check_neurons(n_neurons)
    d = Path(fmu_dir) if fmu_dir is not None else _process_dir()
    if not d.is_dir():
        raise ParameterError(f"{d}: FMU folder does not exist")
    src = fmu_source_dir()
    h = hashlib.sha256()
    for rel in _SOURCES:
        h.update((src / rel).read_bytes())
    path = d / f"{MODEL_IDENTIFIER}_n{n}_{h.hexdigest()[:12]}.fmu"
    key = (path, n)
    if key not in _BUILD_CACHE or not path.is_file():
        if not path.is_file():
            build_fmu(path, n)
        _BUILD_CACHE[key] = path
    return path


def _fmu_array(block: int, doc: str) -> property:
    """A state array of :class:`FMUPopulation` read from its FMUs' output ``block``, shaped."""
    return property(lambda self: self._array(block).reshape(self.shape), doc=doc)


class FMUPopulation(PopulationBase):
    """An MLIF population stepped through tile FMUs: the interface of :class:`hwsim.MLIFPopulation`.

    Parameters
    ----------
    shape : int or tuple of int
        Shape of the state arrays.
    neuron, memristor : parameter dataclasses (the paper's by default), set as the FMUs'
        parameters (``neuron.reset`` and ``neuron.clock_period_s`` included).
    method : ``"incremental"`` (default: the FMU's C code has no ``"series"``, and this one
        agrees with ``"exact"`` to about 4e-9 s, docs/design.md#integrators), ``"exact"`` or ``"euler"``.
    fmu : a tile FMU built by ``hwsim fmu build`` whose N equals the population's size;
        by default the FMUs are built (once per process, or once into ``fmu_dir``).
    fmu_dir : the folder the built FMUs are kept in (default: a temporary one of the process).
    tile_neurons : cells per tile (1..MAX_NEURONS; default: the whole population up to
        ``DEFAULT_TILE_NEURONS``); a larger population is several FMU instances.

    Attributes and methods as :class:`~hwsim.MLIFPopulation`: ``step(current_a)`` -> bool
    spikes; ``v_v``, ``phi_v_s``, ``m_ohm``, ``polarity``, ``spike_count``,
    ``spike_offset_s``, ``energy``, ``energy_total`` (source, memristor, reset), ``t_s``,
    ``steps``, ``spike_total``, ``clock_ticks``, ``toggles``, ``m_min_ohm``,
    ``clock_flips()``, ``size``, ``shape``, ``neuron``, ``memristor``, ``method``,
    ``constants``; ``backend`` is ``"fmu"``. The counters are the FMUs' own. The state is
    the FMUs' and is read-only here (``state()`` and ``record_steps()`` refuse: there is
    no fused path). ``close()`` frees the instances.
    """

    backend = "fmu"

    def __init__(self, shape: int | Sequence[int], neuron: NeuronParams | None = None,
                 memristor: MemristorParams | None = None, method: str = "incremental", *,
                 fmu: str | os.PathLike | None = None, fmu_dir: str | os.PathLike | None = None,
                 tile_neurons: int | None = None) -> None:
        self._setup("FMUPopulation", shape, neuron, memristor, method, FMU_METHODS)
        n = int(np.prod(self.shape))
        self._n = n
        if fmu is not None:
            tiles = [n]
            fmus = {n: load_fmu(fmu)}
            if fmus[n].n_neurons != n:
                raise ParameterError(f"{fmu}: a tile of {fmus[n].n_neurons} neurons for a population of {n}")
        else:
            per = min(n, DEFAULT_TILE_NEURONS) if tile_neurons is None else _check_neurons(tile_neurons)
            tiles = [per] * (n // per) + ([n % per] if n % per else [])
            fmus = {k: load_fmu(tile_fmu(k, fmu_dir)) for k in set(tiles)}
        self._fmus = fmus
        self._tiles: list[tuple[int, int, TileInstance]] = []
        lo = 0
        try:
            for k, size in enumerate(tiles):
                inst = fmus[size].instantiate(f"tile{k}", self.neuron, self.memristor, method)
                self._tiles.append((lo, lo + size, inst))
                lo += size
        except BaseException:
            self.close()
            raise
        self._counts = np.zeros(n, dtype=np.int32)
        self.t_s = 0.0
        self.steps = 0
        self._cache: dict = {}

    # --- stepping (the clock: PopulationBase.clock_flips; each FMU flips its tile there) ---
    def step(self, current_a: ArrayLike, spike_log: list | None = None) -> NDArray[np.bool_]:
        """Advance one step of ``neuron.dt_s`` with ``current_a`` (A) held; returns the cells
        that spiked. ``spike_log`` is MLIFPopulation's numpy-only option, refused here."""
        if spike_log is not None:
            raise ParameterError("spike_log needs MLIFPopulation(backend='numpy')")
        i = self._current(current_a)
        if not self._tiles:
            raise ParameterError("FMUPopulation: closed")
        dt = self.neuron.dt_s
        for lo, hi, inst in self._tiles:
            self._counts[lo:hi] = inst.step(i[lo:hi], dt)
        self._cache.clear()
        self.t_s += dt
        self.steps += 1
        return self.spike_count > 0

    def state(self):
        raise ParameterError("FMUPopulation: the state lives in the FMUs; step it with step()")

    def record_steps(self, *args, **kwargs) -> None:
        raise ParameterError("FMUPopulation: steps are made and counted by the FMUs; step it with step()")

    # --- state, read from the FMUs --------------------------------------------------------
    def _array(self, block: int) -> NDArray:
        if block not in self._cache:
            parts = [inst.get_array(block) for _, _, inst in self._tiles]
            self._cache[block] = np.concatenate(parts) if len(parts) > 1 else parts[0]
        return self._cache[block]

    @property
    def size(self) -> int:
        return self._n

    @property
    def tile_sizes(self) -> tuple[int, ...]:
        """Cells of each FMU instance, in the order of the flat state (none once closed)."""
        return tuple(hi - lo for lo, hi, _ in self._tiles)

    v_v = _fmu_array(VR.V, "Membrane voltages (V).")
    phi_v_s = _fmu_array(VR.PHI, "Memristor flux (V s).")
    m_ohm = _fmu_array(VR.M, "Memristance (ohm), eq. (11).")
    polarity = _fmu_array(VR.POLARITY, "Orientation (+1 / -1) of each memristor in its H-bridge.")

    @property
    def spike_count(self) -> NDArray[np.int32]:
        return self._counts.reshape(self.shape)

    @property
    def spike_offset_s(self) -> NDArray[np.float64]:
        off = self._array(VR.SPIKE_OFFSET)
        return np.where(self._counts > 0, off, np.nan).reshape(self.shape)

    def _energies(self) -> tuple[StepEnergy, StepEnergy]:
        if "energies" not in self._cache:
            last, total = StepEnergy(), StepEnergy()
            for k, (_, _, inst) in enumerate(self._tiles):
                a, b = inst.energies()
                last, total = (a, b) if k == 0 else (last + a, total + b)
            self._cache["energies"] = last, total
        return self._cache["energies"]

    @property
    def energy(self) -> StepEnergy:
        """Energy of the last step (J), summed over the tiles."""
        return self._energies()[0]

    @property
    def energy_total(self) -> StepEnergy:
        """Energy since construction (J): each FMU accumulates its steps as MLIFPopulation does."""
        return self._energies()[1]

    def _counters(self) -> list[dict[str, float]]:
        if "counters" not in self._cache:
            self._cache["counters"] = [inst.counters() for _, _, inst in self._tiles]
        return self._cache["counters"]

    @property
    def spike_total(self) -> int:
        """Spikes since construction, as the FMUs counted them."""
        return sum(c["spike_total"] for c in self._counters())

    @property
    def clock_ticks(self) -> int:
        """Ticks of the alternating reset's clock since construction (every tile ticks alike)."""
        c = self._counters()
        return c[0]["clock_ticks"] if c else 0

    @property
    def toggles(self) -> int:
        """H-bridge flips of the alternating reset since construction (0 with the paper's
        reset), as the FMUs counted them: each reset flips its cell's, each tick every one."""
        return sum(c["toggles"] for c in self._counters())

    @property
    def m_min_ohm(self) -> float:
        """The smallest M a forward-Euler step ran at (M0 before any, and for the other integrators)."""
        return min((c["m_min_ohm"] for c in self._counters()), default=float(self.memristor.m0_ohm))

    # --- lifetime -------------------------------------------------------------------------
    def close(self) -> None:
        """Free the FMU instances (also done when the population is collected)."""
        for _, _, inst in self._tiles:
            inst.close()
        self._tiles = []
        self._cache = {}

    def __enter__(self) -> "FMUPopulation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------------------------
# the backend switch of the pose-cell networks
# ---------------------------------------------------------------------------------------

POPULATION_BACKENDS = ("behavioural", "fmu")


def population_factory(backend: str = "behavioural", *, fmu_dir: str | os.PathLike | None = None):
    """The neuron-population factory of a backend, for ``slam run --backend``.

    ``"behavioural"``: None (the pose-cell networks' own :class:`hwsim.MLIFPopulation`).
    ``"fmu"``: a factory ``(shape, neuron, memristor, method=...) -> FMUPopulation`` whose
    tile FMUs are built on first use (once per process, or into ``fmu_dir``); the toolchain
    is checked here, so that a missing C compiler or CMake is a one-line :class:`FMUError`
    before anything runs.
    """
    if backend not in POPULATION_BACKENDS:
        raise ParameterError(f"unknown backend {backend!r} (choose from {', '.join(POPULATION_BACKENDS)})")
    if backend == "behavioural":
        return None
    find_toolchain()
    fmu_source_dir()

    def make(shape, neuron: NeuronParams | None = None, memristor: MemristorParams | None = None,
             method: str = "incremental") -> FMUPopulation:
        return FMUPopulation(shape, neuron, memristor, method=method, fmu_dir=fmu_dir)

    return make
