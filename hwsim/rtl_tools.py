"""Icarus Verilog and Yosys runners for the RTL in ``rtl_models/``.

- :func:`simulate` compiles a module with a generated testbench (``iverilog -g2005``),
  feeds it a stimulus one cycle per line and returns every output port of every cycle,
  sampled before the clock edge, in the layout of the Python models' ``run``
  (:mod:`hwsim.rtl`): the tests compare the two arrays.
- :func:`synthesise` runs ``synth -flatten -top X`` to Yosys' generic cells, counts
  them (and Yosys' CMOS transistor estimate) and refuses a design with a latch;
  :func:`synthesise_all` writes the counts of every module to a JSON file.

The testbench drives one reset cycle before the stimulus; inputs change away from the
clock edge and outputs are written one line per cycle in hex, so an X or Z in any output
makes the parse fail instead of comparing equal.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from .errors import ParameterError, RtlToolError
from .io import atomic_write_text
from .rtl import stimulus_cycles

__all__ = [
    "MODULES",
    "SYNTH_PARAMS",
    "rtl_dir",
    "source_path",
    "find_tool",
    "tool_versions",
    "testbench_source",
    "compile_testbench",
    "run_testbench",
    "simulate",
    "simulate_model",
    "SynthResult",
    "synthesise",
    "synthesise_all",
]

MODULES = ("aer_encoder", "event_router", "event_counter")

# parameters of the synthesis report: the modules' defaults, written out so the report
# says what it measured
SYNTH_PARAMS: dict[str, dict[str, int]] = {
    "aer_encoder": {"N": 64, "DEPTH": 8, "CNT_W": 16},
    "event_router": {"NX": 24, "NY": 24, "NZ": 36, "RATE_W": 26, "FRAC": 24},
    "event_counter": {"N_TILES": 4, "CNT_W": 32, "INC_W": 1},
}

_TIMEOUT_S = 600


def rtl_dir() -> Path:
    """The Verilog sources (``rtl_models/`` of the repository; ``MEMSLAM_RTL`` overrides)."""
    env = os.environ.get("MEMSLAM_RTL")
    path = Path(env) if env else Path(__file__).resolve().parent.parent / "rtl_models"
    if not (path / "event_router.v").is_file():
        raise RtlToolError(f"{path}: the Verilog sources (event_router.v, ...) are not there")
    return path


def source_path(module: str) -> Path:
    """The file of one module (``rtl_models/<module>.v``)."""
    if module not in MODULES:
        raise ParameterError(f"unknown RTL module {module!r} (known: {', '.join(MODULES)})")
    return rtl_dir() / f"{module}.v"


def find_tool(name: str) -> str:
    """Path of ``iverilog``, ``vvp`` or ``yosys``; a missing tool is a one-line error."""
    path = shutil.which(name)
    if path is None:
        pkg = "yosys" if name == "yosys" else "iverilog"
        raise RtlToolError(f"{name} not found on PATH: `make system` installs it (Debian package {pkg})")
    return path


def _run(cmd: Sequence[str], cwd: Path | None = None) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(list(cmd), cwd=cwd, capture_output=True, text=True, timeout=_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        raise RtlToolError(f"{Path(cmd[0]).name}: no result within {_TIMEOUT_S} s") from None


def tool_versions() -> dict[str, str]:
    """First lines of ``iverilog -V`` and ``yosys -V``."""
    out = {}
    for name, flag in (("iverilog", "-V"), ("yosys", "-V")):
        r = _run([find_tool(name), flag])
        out[name] = (r.stdout or r.stderr).strip().splitlines()[0] if (r.stdout or r.stderr) else ""
    return out


# ---------------------------------------------------------------------------------------
# Simulation
# ---------------------------------------------------------------------------------------

Ports = Sequence[tuple[str, int]]


def _check_ports(inputs: Ports, outputs: Ports) -> None:
    names = [n for n, _ in inputs] + [n for n, _ in outputs]
    for n, w in list(inputs) + list(outputs):
        if not re.fullmatch(r"[a-z_][a-z0-9_]*", n) or n in ("clk", "tb_word"):
            raise ParameterError(f"port name {n!r} is not usable in the testbench")
        if int(w) < 1:
            raise ParameterError(f"port {n}: width {w} < 1")
    if len(set(names)) != len(names):
        raise ParameterError("port names repeat")
    if "rst" not in [n for n, _ in inputs]:
        raise ParameterError("the testbench drives a reset cycle first: an input named 'rst' is needed")


def testbench_source(module: str, params: Mapping[str, int], inputs: Ports, outputs: Ports) -> str:
    """Verilog-2005 testbench ``tb`` of ``module``: one stimulus word per line in, one
    line of hex outputs per cycle out (files from ``+stim=`` and ``+out=``)."""
    _check_ports(inputs, outputs)
    width = sum(int(w) for _, w in inputs)
    decl = lambda kind, n, w: f"    {kind} {'' if w == 1 else f'[{w - 1}:0] '}{n};"  # noqa: E731
    lines = ["module tb;", "    reg clk;", f"    reg [{width - 1}:0] tb_word;"]
    lines += [decl("reg", n, w) for n, w in inputs]
    lines += [decl("wire", n, w) for n, w in outputs]
    plist = ", ".join(f".{k}({int(v)})" for k, v in params.items())
    conns = ", ".join([".clk(clk)"] + [f".{n}({n})" for n, _ in list(inputs) + list(outputs)])
    lines.append(f"    {module} #({plist}) dut ({conns});" if plist else f"    {module} dut ({conns});")
    cat_in = "{" + ", ".join(n for n, _ in inputs) + "}"
    fmt = " ".join("%h" for _ in outputs)
    outs = ", ".join(n for n, _ in outputs)
    lines += [
        "    integer fin, fout, r, n;",
        "    reg [8*4096-1:0] stim_path, out_path;",
        "    initial begin",
        "        clk = 1'b0;",
        "        if (!$value$plusargs(\"stim=%s\", stim_path) || !$value$plusargs(\"out=%s\", out_path)) begin",
        "            $display(\"tb: need +stim=FILE +out=FILE\");",
        "            $finish;",
        "        end",
        "        fin = $fopen(stim_path, \"r\");",
        "        fout = $fopen(out_path, \"w\");",
        "        if (fin == 0 || fout == 0) begin",
        "            $display(\"tb: cannot open the stimulus or the output file\");",
        "            $finish;",
        "        end",
        f"        {cat_in} = {width}'d0;",
        "        rst = 1'b1;",
        "        #1 clk = 1'b1;",
        "        #1 clk = 1'b0;",
        "        n = 0;",
        "        r = $fscanf(fin, \"%h\\n\", tb_word);",
        "        while (r == 1) begin",
        f"            {cat_in} = tb_word;",
        "            #1;",
        f"            $fwrite(fout, \"{fmt}\\n\", {outs});",
        "            clk = 1'b1;",
        "            #1 clk = 1'b0;",
        "            n = n + 1;",
        "            r = $fscanf(fin, \"%h\\n\", tb_word);",
        "        end",
        "        $fclose(fout);",
        "        $display(\"tb: %0d cycles\", n);",
        "        $finish;",
        "    end",
        "endmodule",
    ]
    return "\n".join(lines) + "\n"


def compile_testbench(module: str, params: Mapping[str, int], inputs: Ports, outputs: Ports,
                      workdir: str | os.PathLike) -> tuple[Path, str]:
    """Write the testbench and compile it with ``iverilog -g2005 -Wall``: (vvp file, warnings)."""
    wd = Path(workdir)
    tb = wd / f"tb_{module}.v"
    tb.write_text(testbench_source(module, params, inputs, outputs), encoding="ascii")
    exe = wd / f"tb_{module}.vvp"
    r = _run([find_tool("iverilog"), "-g2005", "-Wall", "-o", str(exe), str(tb), str(source_path(module))])
    if r.returncode != 0:
        raise RtlToolError(f"iverilog refused {module}: {(r.stderr or r.stdout).strip()}")
    return exe, (r.stderr + r.stdout).strip()


def _pack_stimulus(inputs: Ports, stimulus: Mapping[str, Sequence[int]], n: int) -> list[str]:
    lines = []
    cols = [(stimulus.get(name), int(w)) for name, w in inputs]
    for t in range(n):
        word = 0
        for col, w in cols:
            v = 0 if col is None else int(col[t])
            word = (word << w) | (v & ((1 << w) - 1))
        lines.append(format(word, "x"))
    return lines


def run_testbench(exe: str | os.PathLike, inputs: Ports, outputs: Ports, stimulus: Mapping[str, Sequence[int]],
                  workdir: str | os.PathLike) -> dict[str, NDArray[np.int64]]:
    """Run a compiled testbench on ``stimulus`` (input port -> n ints; missing ports 0)."""
    n = stimulus_cycles(stimulus, [name for name, _ in inputs])
    wd = Path(workdir)
    stim, out = wd / "stim.hex", wd / "out.hex"
    stim.write_text("\n".join(_pack_stimulus(inputs, stimulus, n)) + "\n", encoding="ascii")
    r = _run([find_tool("vvp"), "-n", str(exe), f"+stim={stim}", f"+out={out}"])
    if r.returncode != 0 or f"tb: {n} cycles" not in r.stdout:
        raise RtlToolError(f"vvp: {(r.stdout + r.stderr).strip()[-2000:]}")
    rows = out.read_text(encoding="ascii").split("\n")[:n]
    result = {name: np.zeros(n, dtype=np.int64) for name, _ in outputs}
    names = [name for name, _ in outputs]
    for t, row in enumerate(rows):
        fields = row.split()
        if len(fields) != len(names):
            raise RtlToolError(f"vvp output line {t + 1}: {row!r}")
        for name, f in zip(names, fields):
            try:
                result[name][t] = int(f, 16)
            except ValueError:
                raise RtlToolError(f"cycle {t}: output {name} = {f!r} (X or Z in the RTL)") from None
    if len(rows) != n:
        raise RtlToolError(f"vvp wrote {len(rows)} lines for {n} cycles")
    return result


def simulate(module: str, params: Mapping[str, int], inputs: Ports, outputs: Ports,
             stimulus: Mapping[str, Sequence[int]], workdir: str | os.PathLike | None = None
             ) -> dict[str, NDArray[np.int64]]:
    """Compile and run ``module`` on ``stimulus``: every output port per cycle."""
    with tempfile.TemporaryDirectory(prefix="memslam-rtl-") as tmp:
        wd = Path(workdir) if workdir is not None else Path(tmp)
        exe, _ = compile_testbench(module, params, inputs, outputs, wd)
        return run_testbench(exe, inputs, outputs, stimulus, wd)


def simulate_model(model: Any, stimulus: Mapping[str, Sequence[int]],
                   workdir: str | os.PathLike | None = None) -> dict[str, NDArray[np.int64]]:
    """The RTL of a :mod:`hwsim.rtl` model (its module, parameters and ports) on ``stimulus``."""
    inputs, outputs = model.ports()
    return simulate(model.module, model.verilog_params(), inputs, outputs, stimulus, workdir)


# ---------------------------------------------------------------------------------------
# Synthesis
# ---------------------------------------------------------------------------------------

_LATCH_CELL = re.compile(r"dlatch|latch|\$_sr_|\$sr\b", re.IGNORECASE)
_LATCH_LOG = re.compile(r"^(?!.*\bno latch\b).*latch inferred", re.IGNORECASE | re.MULTILINE)


@dataclass(frozen=True)
class SynthResult:
    """Yosys' account of one module synthesised to generic cells."""

    module: str
    params: dict[str, int]
    cells: int
    cells_by_type: dict[str, int]
    flip_flops: int
    latches: int
    transistors_cmos: int | None
    yosys: str
    latch_log_lines: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["latch_log_lines"] = list(self.latch_log_lines)
        return d


def _is_flip_flop(cell: str) -> bool:
    c = cell.upper()
    return ("DFF" in c or "SDFF" in c or c.startswith("$_ALDFF")) and "LATCH" not in c


def synthesise(module: str, params: Mapping[str, int] | None = None, source: str | os.PathLike | None = None,
               workdir: str | os.PathLike | None = None) -> SynthResult:
    """``synth -flatten -top module`` on generic cells; raises if a latch is inferred.

    ``params`` override the module's parameters (``chparam``); ``source`` replaces
    ``rtl_models/<module>.v`` (for tests of the checker itself).
    """
    src = Path(source) if source is not None else source_path(module)
    prm = dict(SYNTH_PARAMS.get(module, {}) if params is None else params)
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", module):
        raise ParameterError(f"module name {module!r}")
    yosys = find_tool("yosys")
    with tempfile.TemporaryDirectory(prefix="memslam-yosys-") as tmp:
        wd = Path(workdir) if workdir is not None else Path(tmp)
        stat_json, stat_cmos, log = wd / f"{module}_stat.json", wd / f"{module}_cmos.txt", wd / f"{module}.log"
        chparam = "".join(f" -set {k} {int(v)}" for k, v in prm.items())
        script = (f"read_verilog -defer {src}; "
                  + (f"chparam{chparam} {module}; " if prm else "")
                  + f"hierarchy -check -top {module}; synth -flatten -top {module}; "
                  f"tee -q -o {stat_json} stat -json; tee -q -o {stat_cmos} stat -tech cmos")
        r = _run([yosys, "-q", "-l", str(log), "-p", script], cwd=wd)
        log_text = log.read_text(encoding="utf-8", errors="replace") if log.exists() else ""
        if r.returncode != 0:
            err = [ln for ln in (r.stderr + r.stdout + log_text).splitlines() if "ERROR" in ln]
            raise RtlToolError(f"yosys failed on {module}: {' '.join(err[-2:]) or r.stderr.strip()[-500:]}")
        data = json.loads(stat_json.read_text(encoding="utf-8"))
        cmos_text = stat_cmos.read_text(encoding="utf-8")
        ver = _run([yosys, "-V"]).stdout.strip()
    mods = data.get("modules", {})
    key = module if module in mods else next((k for k in mods if k.endswith(module)), None)
    if key is None:
        raise RtlToolError(f"yosys stat: no module {module} in {sorted(mods)}")
    stat = mods[key]
    by_type = {str(k): int(v) for k, v in sorted(stat.get("num_cells_by_type", {}).items())}
    m = re.findall(r"Estimated number of transistors:\s*(\d+)", cmos_text)
    latch_cells = sum(v for k, v in by_type.items() if _LATCH_CELL.search(k))
    latch_lines = tuple(m_.group(0).strip() for m_ in _LATCH_LOG.finditer(log_text))
    res = SynthResult(module=module, params=prm, cells=int(stat.get("num_cells", 0)), cells_by_type=by_type,
                      flip_flops=sum(v for k, v in by_type.items() if _is_flip_flop(k)),
                      latches=latch_cells, transistors_cmos=int(m[-1]) if m else None, yosys=ver,
                      latch_log_lines=latch_lines)
    if res.latches or res.latch_log_lines:
        raise RtlToolError(f"{module}: latch inferred ({res.latches} latch cells; "
                           f"{'; '.join(res.latch_log_lines[:3]) or 'no log line'})")
    return res


def synthesise_all(out: str | os.PathLike | None = None, modules: Sequence[str] = MODULES
                   ) -> dict[str, SynthResult]:
    """Synthesise every module at :data:`SYNTH_PARAMS`; write the counts as JSON to ``out``."""
    results = {m: synthesise(m) for m in modules}
    if out is not None:
        doc = {"format": "memslam-rtl-cells", "version": 1, "flow": "yosys synth -flatten -top X (generic cells)",
               "yosys": next(iter(results.values())).yosys if results else "",
               "modules": {m: {k: v for k, v in r.to_dict().items() if k not in ("module", "yosys",
                                                                                  "latch_log_lines")}
                           for m, r in results.items()}}
        atomic_write_text(out, json.dumps(doc, indent=1) + "\n")
    return results

