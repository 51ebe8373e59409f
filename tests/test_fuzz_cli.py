"""Fuzz: generated bad inputs for every command, each refused as one line with nothing written.

For each command a hypothesis strategy builds a case: the files of a fresh folder (bad
configs, counters, trajectories, spike and weights files, damaged dataset folders,
obstacles where an output goes) and a command line that is valid except for one bad
input. Every case must give exit status 2, one line on stderr that starts with
``PROG: error:`` and names the bad input (its file or its flag), no traceback, and leave
the folder exactly as it was. The commands run in this process through their
``main(argv)``, with their work replaced by a stub that fails the case if reached
(:func:`hostile_helpers.no_work`): an input must be refused before any work.

The cases are the same on every run (``derandomize``), so that ``make test`` does not
depend on luck; ``MEMSLAM_FUZZ_SEED=N`` draws another set and ``MEMSLAM_FUZZ_SCALE=K``
runs K times as many. The last test checks that at least 200 cases ran.
"""

from __future__ import annotations

import collections
import dataclasses
import datetime
import io
import json
import math
import os
import re
import shutil
import string
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from hostile_helpers import assert_refused, call, chdir, no_work, snapshot, unwritable_folder
from hwsim.cli import main as hwsim_main
from slam.cli import main as slam_main

SCALE = max(1, int(os.environ.get("MEMSLAM_FUZZ_SCALE", "1")))
FUZZ_SEED = os.environ.get("MEMSLAM_FUZZ_SEED")
RAN: collections.Counter = collections.Counter()
#: examples per command (their sum is the suite's size; at least 200 must run)
EXAMPLES = {"validate": 25, "figures": 20, "report": 30, "profiles": 8, "netlist": 40, "rtl synth": 12,
            "fmu build": 15, "cosim": 30, "simulate": 30, "run": 30, "compare": 15, "stats": 20, "sweep": 20,
            "outputs": 40, "limits": 30}


def fuzz(command: str):
    """The settings of a command's fuzz test (and a fixed or chosen seed)."""
    s = settings(max_examples=EXAMPLES[command] * SCALE, deadline=None, database=None,
                 derandomize=FUZZ_SEED is None, suppress_health_check=list(HealthCheck), print_blob=True)

    def wrap(fn):
        fn = s(fn)
        return seed(int(FUZZ_SEED))(fn) if FUZZ_SEED is not None else fn
    return wrap


@dataclass
class Case:
    """A command line, the files it finds (bytes, or None for a folder) and what the error must name."""

    argv: list[str]
    files: dict[str, bytes | None] = field(default_factory=dict)
    names: tuple[str, ...] = ()


def run_case(command: str, case: Case, setup=None) -> None:
    """Run ``case`` in a fresh folder: refused, naming its input, leaving the folder as it was."""
    RAN[command] += 1
    run_case_as(command, case, setup)


def run_case_as(command: str, case: Case, setup=None) -> None:
    """:func:`run_case` without counting the case (its caller counts it)."""
    main, prog = (slam_main, "slam") if command in ("simulate", "run", "compare", "stats", "sweep") \
        else (hwsim_main, "hwsim")
    with tempfile.TemporaryDirectory(prefix="memslam-fuzz-") as d, chdir(d), no_work():
        root = Path(d)
        for rel, content in case.files.items():
            p = root / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            if content is None:
                p.mkdir(exist_ok=True)
            else:
                p.write_bytes(content)
        if setup is not None:
            setup(root)
        before = snapshot(root)
        result = call(main, case.argv)
        assert_refused(result, prog, *case.names)
        assert snapshot(root) == before, "the refused command left or changed a file"


# ---------------------------------------------------------------------------------------
# Bad values

WORD = st.text(alphabet=string.ascii_lowercase + "_", min_size=1, max_size=10)
NOT_A_NUMBER = st.sampled_from(["", " ", "x", "nan", "NaN", "inf", "-inf", "Infinity", "1e999", "-1e999", "1,5",
                                "0x1p3", "--", "1e", "one", "5 m", "\u00b5"])


def _int_like(text: str) -> bool:
    try:
        int(text.strip(), 10)
        return True
    except ValueError:
        return False


def _float_like(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def bad_int(minimum: int | None = None, maximum: int | None = None) -> st.SearchStrategy[str]:
    """Text that is not an integer within [minimum, maximum]."""
    options = [NOT_A_NUMBER, st.floats(allow_nan=False, allow_infinity=False).filter(
        lambda x: x != int(x) if math.isfinite(x) else True).map(repr),
        st.text(max_size=6).filter(lambda t: not _int_like(t))]
    if minimum is not None:
        options.append(st.integers(max_value=minimum - 1).map(str))
    if maximum is not None:
        options.append(st.integers(min_value=maximum + 1).map(str))
    return st.one_of(options)


def bad_number(*, positive: bool = False, nonneg: bool = False, maximum: float | None = None
               ) -> st.SearchStrategy[str]:
    """Text that is not a finite number of the kind asked for."""
    options = [NOT_A_NUMBER, st.text(max_size=6).filter(lambda t: not _float_like(t))]
    if positive:
        options.append(st.floats(max_value=0.0, allow_nan=False, allow_infinity=False).map(repr))
    elif nonneg:
        options.append(st.floats(max_value=-1e-300, allow_nan=False, allow_infinity=False).map(repr))
    if maximum is not None:
        options.append(st.floats(min_value=maximum * 1.01, allow_nan=False, allow_infinity=False).map(repr))
    return st.one_of(options)


def flag_case(flag: str, values: st.SearchStrategy[str]) -> st.SearchStrategy[tuple[list[str], tuple[str, ...]]]:
    """(``[flag=value]``, what the error names) for a bad value of ``flag``."""
    return values.map(lambda v: ([f"{flag}={v}"], (flag,)))


def unknown_flag(known: list[str]) -> st.SearchStrategy[tuple[list[str], tuple[str, ...]]]:
    """An option no parser knows (nor abbreviates), or a stray positional word."""
    flags = WORD.map(lambda w: f"--zz{w}").filter(lambda f: not any(k.startswith(f) for k in known))
    words = st.sampled_from(["extra", "stray", "x.toml", "T1"])
    return st.one_of(flags.map(lambda f: ([f], (f,))), words.map(lambda w: ([w], (w,))))


# ---------------------------------------------------------------------------------------
# Bad files

NOT_UTF8 = st.one_of(st.binary(min_size=1, max_size=40).map(lambda b: b"\xff" + b),
                     st.just("[neuron]\n# caf\xe9\nc_f = 1e-6\n".encode("latin-1")),
                     st.just(b"\x89PNG\r\n\x1a\n\x00\x00"),
                     st.just("x = 1\n".encode("utf-16")))
BROKEN_TOML = st.one_of(
    st.sampled_from(["x = ", "[a", "a = 1\na = 2\n", "= 1", "a = [1,", 'a = "open', "[[a]]\n[a]\n",
                     "a = 1979-13-45", "a.b = 1\na = 2\n", "x = " + "9" * 5000, "x = " + "[" * 3000 + "]" * 3000]),
    st.text(min_size=1, max_size=30).filter(lambda t: _toml_fails(t)))


def _toml_fails(text: str) -> bool:
    try:
        tomllib.loads(text)
        return False
    except Exception:
        return True


def toml_bytes(doc: dict) -> bytes:
    return tomli_w.dumps(doc).encode("utf-8")


DATE = datetime.date(2025, 1, 1)


def bad_values_for(default, *, physical: bool) -> st.SearchStrategy:
    """Values that a field with this default must refuse; ``physical``: also magnitudes
    beyond any physical range (the fields whose classes bound them)."""
    if isinstance(default, bool):
        return st.sampled_from([1, 0, "yes", "true", 0.5, [True], {"a": True}, DATE])
    if isinstance(default, (int, float)):
        base = [math.nan, -math.nan, math.inf, -math.inf, "1.0", "x", [1.0], {"v": 1.0}, True, DATE]
        if physical:
            base += [1e300, -1e300]
        return st.sampled_from(base)
    if isinstance(default, tuple):
        n = len(default)
        return st.sampled_from([[math.nan] * n, [1.0] * (n - 1), [1.0] * (n + 1), "x", [[1.0]] * n, {"a": 1},
                                [math.inf] * n, ["a"] * n])
    if isinstance(default, str):
        return st.one_of(WORD.map(lambda w: f"bogus-{w}"), st.sampled_from([3, 1.5, [default], {"a": default},
                                                                            True]))
    raise AssertionError(default)


def _defaults(cls) -> list[tuple[str, object]]:
    out = []
    obj = cls()
    for f in dataclasses.fields(cls):
        out.append((f.name, getattr(obj, f.name)))
    return out


def bad_table_doc(tables: dict[str, type], *, physical: set[str], top_level: dict[str, object] | None = None,
                  inf_ok: set[tuple[str, str]] = frozenset()) -> st.SearchStrategy[tuple[dict, tuple[str, ...]]]:
    """(a TOML document, the words its error names): an unknown table or key, or one bad value."""
    known = sorted(tables)
    unknown_table = WORD.filter(lambda w: w not in tables and w not in (top_level or {})).map(
        lambda w: ({w: {"x": 1}}, (w,)))
    unknown_key = st.tuples(st.sampled_from(known), WORD).filter(
        lambda tk: tk[1] not in {f.name for f in dataclasses.fields(tables[tk[0]])}).map(
        lambda tk: ({tk[0]: {tk[1]: 1.0}}, (tk[1],)))
    not_a_table = st.tuples(st.sampled_from(known), st.sampled_from([3, "x", [1, 2], True])).map(
        lambda tv: ({tv[0]: tv[1]}, (tv[0],)))

    def bad_value(table: str):
        fields_ = _defaults(tables[table])
        return st.sampled_from(fields_).flatmap(
            lambda kv: bad_values_for(kv[1], physical=table in physical).filter(
                lambda v: not (isinstance(v, float) and v == math.inf and (table, kv[0]) in inf_ok)).map(
                lambda v: ({table: {kv[0]: v}}, (kv[0],))))

    options = [unknown_table, unknown_key, not_a_table, st.sampled_from(known).flatmap(bad_value)]
    for key, default in (top_level or {}).items():
        options.append(bad_values_for(default, physical=True).map(lambda v, k=key: ({k: v}, (k,))))
    return st.one_of(options)


def bad_file(name: str, content_docs: st.SearchStrategy) -> st.SearchStrategy[tuple[dict, tuple[str, ...]]]:
    """({path: content}, names) for the file ``name``: bad contents, or no usable file at all."""
    def doc_case(d):
        doc, words = d
        return {name: toml_bytes(doc)}, (name, *words)
    return st.one_of(
        content_docs.map(doc_case),
        NOT_UTF8.map(lambda b: ({name: b}, (name,))),
        BROKEN_TOML.map(lambda t: ({name: t.encode("utf-8")}, (name,))),
        st.just(({name: None}, (name,))),    # a folder where the file should be
        st.just(({}, (name,))),              # no such file
    )


# the device parameters of validate, figures, fmu build and cosim
from hwsim import MemristorParams, NeuronParams, Profile  # noqa: E402

DEVICE_TABLES = {"neuron": NeuronParams, "memristor": MemristorParams}
DEVICE_DOCS = st.one_of(
    bad_table_doc(DEVICE_TABLES, physical={"neuron", "memristor"}),
    st.sampled_from([({"memristor": {"r_on_ohm": 2e4, "r_off_ohm": 100.0}}, ("r_on_ohm",)),
                     ({"memristor": {"m0_ohm": 50.0}}, ("m0_ohm",)),
                     ({"neuron": {"v_reset_v": 0.05}}, ("v_reset_v",)),
                     ({"neuron": {"clock_period_s": 0.0015}}, ("clock_period_s",)),
                     ({"neuron": {"c_f": 1e300}}, ("c_f",)),
                     ({"neuron": {"reset": "balanced"}}, ("reset",))]))

# slam configs: the simulated flight's tables, and the Rat-SLAM tables
from slam.run_config import RUN_TABLES  # noqa: E402
from slam.simconfig import SIM_TABLES  # noqa: E402

# the classes of hwsim and of the flight bound every magnitude; the Rat-SLAM classes bound
# those a run would choke on (pose-cell currents, template sizes, loop counts:
# tests/test_hostile.py), not yet every field, so they are fuzzed for types and signs only
SIM_PHYSICAL = set(SIM_TABLES)
RUN_PHYSICAL = {"neuron", "memristor", "crossbar"}
SIM_DOCS = bad_table_doc(SIM_TABLES, physical=SIM_PHYSICAL, top_level={"ground_truth_rate_hz": 100.0})
RUN_DOCS = bad_table_doc(RUN_TABLES, physical=RUN_PHYSICAL, inf_ok={("experience_map", "max_match_distance_m"),
                                                                        ("ratslam", "inject_max_cells")})
# every command takes one file shape (slam.config_file): the Rat-SLAM tables and the flight's
# [simulation.TABLE]; the flight's tables at the top (the shape slam simulate took) read as the same
COMBINED_DOCS = st.one_of(RUN_DOCS, SIM_DOCS.filter(lambda d: "ground_truth_rate_hz" not in d[0]).map(
    lambda d: ({"simulation": d[0]}, d[1])))
CONFIG_DOCS = st.one_of(COMBINED_DOCS, SIM_DOCS)


# trajectories (TUM)
def _tum(rows) -> bytes:
    return "".join(" ".join(repr(float(v)) if not isinstance(v, str) else v for v in r) + "\n"
                   for r in rows).encode("utf-8")


GOOD_POSE = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
BAD_TUM = st.one_of(
    st.just(_tum([GOOD_POSE])),                                                 # one pose
    st.just(b""),
    st.integers(1, 7).map(lambda n: _tum([GOOD_POSE, [1.0] + [0.0] * (n - 1)])),   # a short line
    st.sampled_from(["nan", "inf", "-inf", "x", "1e999"]).map(
        lambda v: _tum([GOOD_POSE, ["1.0", v, "0", "1", "0", "0", "0", "1"]])),
    st.floats(max_value=0.0, allow_nan=False, allow_infinity=False).map(        # time not increasing
        lambda t: _tum([GOOD_POSE, [t, 0.1, 0, 1, 0, 0, 0, 1]])),
    st.floats(min_value=1.1, max_value=100.0).map(                              # not a unit quaternion
        lambda q: _tum([GOOD_POSE, [1.0, 0.1, 0, 1, 0, 0, 0, q]])),
    st.floats(min_value=200.0, max_value=9e4).map(                              # faster than a drone
        lambda x: _tum([GOOD_POSE, [1.0, x, 0, 1, 0, 0, 0, 1]])),
    st.floats(min_value=2e5, max_value=1e300).map(                              # beyond the world
        lambda x: _tum([GOOD_POSE, [1e9, x, 0, 1, 0, 0, 0, 1]])),
    st.floats(min_value=1e7, max_value=1e12).map(                               # a flight of months
        lambda t: _tum([GOOD_POSE, [t, 1.0, 0, 1, 0, 0, 0, 1]])),
)


def bad_trajectory(name: str = "flight.tum") -> st.SearchStrategy[tuple[dict, tuple[str, ...]]]:
    return st.one_of(BAD_TUM.map(lambda b: ({name: b}, (name,))),
                     NOT_UTF8.map(lambda b: ({name: b}, (name,))),
                     st.just(({name: None}, (name,))),
                     st.just(({}, (name,))))


# output paths
def bad_output_file(name: str, suffixes: tuple[str, ...] = ()) -> st.SearchStrategy:
    """(path, files, names): an output file that cannot or may not be written."""
    options = [
        st.just((name, {name: None}, (name,))),                            # a folder is there
        st.just((f"no/{name}", {}, (f"no/{name}",))),                      # its folder does not exist
        st.just((f"f/{name}", {"f": b"a file"}, (f"f/{name}",))),          # its "folder" is a file
        st.just((name, {name: b"the user's file"}, (name, "--force"))),    # it exists (no --force)
        st.just(("UNWRITABLE/" + name, {}, ("UNWRITABLE",))),              # a folder no one may write to
    ]
    if suffixes:
        options.append(WORD.map(lambda w: (f"{w}.txt", {}, (f"{w}.txt", suffixes[0]))))
    return st.one_of(options)


def bad_output_folder(name: str) -> st.SearchStrategy:
    """(path, files, extra argv, names): an output folder that cannot or may not be written."""
    return st.one_of(
        st.just((name, {name: b"a file"}, [], (name,))),
        st.just((f"no/{name}", {}, [], (f"no/{name}",))),
        st.just((f"f/{name}", {"f": b"a file"}, [], (f"f/{name}",))),
        st.just((name, {f"{name}/.memslam": b"x", f"{name}/a.txt": b"x"}, [], (name, "--force"))),
        st.just((name, {f"{name}/notes.txt": b"mine"}, ["--force"], (name, "not written by memslam"))),
        st.just(("UNWRITABLE/" + name, {}, [], ("UNWRITABLE",))),
    )


def run_with_paths(command: str, case: Case) -> None:
    """:func:`run_case`, with UNWRITABLE standing for a folder no file can be created in:
    /sys for root (whom file modes do not stop), else a read-only folder of the case."""
    if not any("UNWRITABLE" in a for a in case.argv):
        run_case(command, case)
        return
    ro = str(unwritable_folder(Path("."))) if os.geteuid() == 0 else "ro"
    case.argv = [a.replace("UNWRITABLE", ro) for a in case.argv]
    case.names = tuple(n.replace("UNWRITABLE", ro) for n in case.names)

    def setup(root):
        if ro == "ro":
            (root / "ro").mkdir()
            (root / "ro").chmod(0o555)
    run_case(command, case, setup)


# ---------------------------------------------------------------------------------------
# hwsim

def _with_file(base: list[str], flag: str, name: str, files_names):
    files, names = files_names
    return Case(base + [flag, name], files, names)


@fuzz("validate")
@given(st.one_of(
    bad_file("p.toml", DEVICE_DOCS).map(lambda fn: _with_file(["validate", "--quick"], "--params", "p.toml", fn)),
    flag_case("--max-hours", bad_number(positive=True)).map(lambda a: Case(["validate", *a[0]], {}, a[1])),
    unknown_flag(["--quick", "--params", "--max-hours", "--help"]).map(lambda a: Case(["validate", *a[0]], {}, a[1])),
    st.just(Case(["validate", "--params", "/dev/null"], {}, ("/dev/null", "not a regular file"))),
))
def test_fuzz_validate(case):
    run_case("validate", case)


@fuzz("figures")
@given(st.one_of(
    bad_file("p.toml", DEVICE_DOCS).map(lambda fn: _with_file(["figures", "--out", "figs"], "--params", "p.toml", fn)),
    bad_output_folder("figs").map(lambda o: Case(["figures", "--out", o[0], *o[2]], o[1], o[3])),
    unknown_flag(["--out", "--params", "--force", "--help"]).map(lambda a: Case(["figures", *a[0]], {}, a[1])),
))
def test_fuzz_figures(case):
    run_with_paths("figures", case)


GOOD_COUNTERS = {"format": "memslam-counters", "version": 1, "duration_s": 1.0,   # a whole version-1 file
                 "networks": {"a": {"n_tiles": 1, "tile_rows": 64, "tile_cols": 64, "steps": 100, "n_neurons": 8,
                                    "row_activations": 3, "cell_reads": 24, "column_integrations": 3,
                                    "synaptic_events": 24, "output_spikes": 5, "polarity_toggles": 0,
                                    "read_conductance_s": 0.01, "neuron_c_f": 9e-7, "neuron_source_j": 1e-9,
                                    "neuron_memristor_j": 0.0, "neuron_reset_j": 0.0}}}
_COUNTER_KEYS = list(GOOD_COUNTERS["networks"]["a"])


def _counters_with(path: tuple, value) -> bytes:
    doc = json.loads(json.dumps(GOOD_COUNTERS))
    target = doc
    for key in path[:-1]:
        target = target[key]
    if value is _DELETE:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return json.dumps(doc).encode("utf-8")


_DELETE = object()


def _counters_without(key: str, version: int) -> bytes:
    """A counters file of ``version`` (2: with its spikes) whose network lacks ``key``."""
    doc = json.loads(json.dumps(GOOD_COUNTERS))
    doc["version"] = version
    if version == 2:
        doc["networks"]["a"]["spikes"] = 5
    del doc["networks"]["a"][key]
    return json.dumps(doc).encode("utf-8")
BAD_COUNTERS = st.one_of(
    st.sampled_from([b"{", b"[]", b"3", b'"x"', b"null", b"{}", b'{"format": 1}', b"[" * 5000 + b"]" * 5000,
                     b'{"format": "memslam-counters", "version": 1, "duration_s": NaN, "networks": {}}',
                     b'{"format": "memslam-counters", "version": 1, "duration_s": Infinity, "networks": {}}']),
    st.sampled_from([("format",), ("version",), ("duration_s",), ("networks",)]).map(
        lambda p: _counters_with(p, _DELETE)),
    st.sampled_from(["memslam", 2, None, [1]]).map(lambda v: _counters_with(("format",), v)),
    st.sampled_from([0, 3, "1", None, 1.5]).map(lambda v: _counters_with(("version",), v)),
    st.sampled_from([0, -1.0, "1", None, [1], 1e309 * 0]).map(lambda v: _counters_with(("duration_s",), v)),
    st.sampled_from([[], "x", 3, {}]).map(lambda v: _counters_with(("networks",), v)),
    st.sampled_from([[], "x", 3]).map(lambda v: _counters_with(("networks", "a"), v)),
    WORD.filter(lambda w: w not in _COUNTER_KEYS + ["per_tile", "tile_rows", "tile_cols", "polarity_toggles",
                                                    "column_integrations", "neuron_memristor_j",
                                                    "neuron_reset_j"]).map(
        lambda w: _counters_with(("networks", "a", w), 1)),
    st.tuples(st.sampled_from(_COUNTER_KEYS),
              st.sampled_from([-1, -0.5, "3", None, [1], {"a": 1}, True, 2**64, 10**400, 0.5])).filter(
        lambda kv: not (kv[0].startswith(("read_", "neuron_"))      # counters of energy and conductance
                        and (kv[1] == 0.5 or (kv[1] == 2**64 and kv[0] != "read_conductance_s")))).map(
        lambda kv: _counters_with(("networks", "a", kv[0]), kv[1])),
)

PROFILE_DOCS = st.one_of(
    WORD.filter(lambda w: w not in {f.name for f in dataclasses.fields(Profile)}).map(lambda w: ({w: 1.0}, (w,))),
    st.sampled_from(["v_read_v", "t_pulse_s", "synaptic_event_j", "static_tile_w"]).flatmap(
        lambda k: st.sampled_from([-1.0, math.nan, math.inf, "x", 1e300]).map(lambda v: ({k: v}, (k,)))),
    st.sampled_from([({"kind": "optical"}, ("kind",)), ({"analog_neuron": 1}, ("analog_neuron",)),
                     ({"sources": "one"}, ("sources",)), ({"name": 3}, ("name",))]),
)


@fuzz("report")
@given(st.one_of(
    st.one_of(BAD_COUNTERS, NOT_UTF8).map(lambda b: Case(["report", "--counters", "c.json"], {"c.json": b},
                                                         ("c.json",))),
    st.just(Case(["report", "--counters", "c.json"], {"c.json": None}, ("c.json",))),
    st.just(Case(["report", "--counters", "none.json"], {}, ("none.json",))),
    # a count left out (issue 33): refused by name in either version, never priced as zero
    st.tuples(st.sampled_from(_COUNTER_KEYS + ["spikes"]), st.sampled_from([1, 2])).filter(
        lambda kv: not (kv[0] == "spikes" and kv[1] == 1)).map(
        lambda kv: Case(["report", "--counters", "c.json"], {"c.json": _counters_without(kv[0], kv[1])},
                        ("c.json", kv[0], "missing"))),
    # a zero or subnormal duration: every power would be infinite
    st.sampled_from([5e-324, 1e-310, 2.2e-308, 0.0, -0.0]).map(
        lambda d: Case(["report", "--counters", "c.json"], {"c.json": _counters_with(("duration_s",), d)},
                       ("c.json", "duration_s"))),
    WORD.filter(lambda w: w not in ("digital", "memristive")).map(
        lambda w: Case(["report", "--counters", "c.json", "--profile", w],
                       {"c.json": json.dumps(GOOD_COUNTERS).encode()}, (w,))),
    bad_file("prof.toml", PROFILE_DOCS).map(
        lambda fn: Case(["report", "--counters", "c.json", "--profile", "prof.toml"],
                        {"c.json": json.dumps(GOOD_COUNTERS).encode(), **fn[0]}, fn[1])),
    bad_output_file("plot.png", (".png",)).map(
        lambda o: Case(["report", "--counters", "c.json", "--plot", o[0]],
                       {"c.json": json.dumps(GOOD_COUNTERS).encode(), **o[1]}, o[2])),
    WORD.filter(lambda w: w not in ("table", "csv", "json", "markdown")).map(
        lambda w: Case(["report", "--counters", "c.json", "--format", w], {}, ("--format",))),
))
def test_fuzz_report(case):
    run_with_paths("report", case)


@fuzz("profiles")
@given(unknown_flag(["--help"]).map(lambda a: Case(["profiles", *a[0]], {}, a[1])))
def test_fuzz_profiles(case):
    run_case("profiles", case)


NETLIST = ["netlist", "--rows", "2", "--cols", "2"]
_NETLIST_FLAGS = ["--rows", "--cols", "--weights", "--spikes", "--rate-hz", "--seed", "--duration-s", "--profile",
                  "--gain", "--title", "--network", "--sigma-cells", "--radius-cells", "--output", "--force",
                  "--max-memory-gb", "--help"]


def _npy(a) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


BAD_TITLES = st.one_of(
    st.tuples(st.text(max_size=5), st.sampled_from(["\n", "\r", "\t", "\x00", "\x1b", "\x7f"]), st.text(max_size=5)).map(
        "".join),
    st.sampled_from([".control", "x .endc", "run .include x", "shell", "SHELL rm", "x" * 201]))
BAD_SPIKES = st.one_of(
    st.sampled_from([b"time_s,row\n", b"0.001,5\n", b"0.001,a\n", b"-0.001,0\n", b"0.001,0,3\n", b"nan,0\n",
                     b"time_s,row\n0.002,1\n0.001,0\n"]),
    st.floats(min_value=0.1, max_value=1e300).map(lambda t: f"time_s,row\n0.0,0\n{t!r},1\n".encode()),  # late
    st.integers(min_value=2).map(lambda r: f"0.0,{r}\n".encode()),                                     # no such row
    NOT_UTF8,
)
BAD_WEIGHTS = st.one_of(
    st.sampled_from([_npy(np.ones((3, 2))), _npy(np.array([[1.0, np.nan], [0, 1]])), _npy(np.ones((2, 2, 2))),
                     _npy(np.array([[1 + 2j, 0], [0, 1]])), _npy(np.array([["a", "b"], ["c", "d"]])),
                     _npy(np.ones(4)), b"\x93NUMPY garbage", b"", _npy(np.array([[np.inf, 0], [0, 1]]))]),
    st.binary(max_size=30),
)


@fuzz("netlist")
@given(st.one_of(
    flag_case("--rows", bad_int(minimum=1)).map(lambda a: Case(["netlist", "--cols", "2", "-o", "t.cir", *a[0]],
                                                                {}, a[1])),
    flag_case("--cols", bad_int(minimum=1)).map(lambda a: Case(["netlist", "--rows", "2", "-o", "t.cir", *a[0]],
                                                                {}, a[1])),
    flag_case("--seed", bad_int(minimum=0)).map(lambda a: Case([*NETLIST, "-o", "t.cir", *a[0]], {}, a[1])),
    flag_case("--duration-s", st.one_of(bad_number(positive=True), st.floats(25.0, 1e300).map(repr))).map(
        lambda a: Case([*NETLIST, "-o", "t.cir", *a[0]], {}, a[1])),
    flag_case("--rate-hz", st.one_of(bad_number(nonneg=True), st.floats(1001.0, 1e300).map(repr))).map(
        lambda a: Case([*NETLIST, "-o", "t.cir", *a[0]], {}, a[1])),
    flag_case("--gain", bad_number(positive=True)).map(lambda a: Case([*NETLIST, "-o", "t.cir", *a[0]], {}, a[1])),
    flag_case("--sigma-cells", bad_number(positive=True)).map(
        lambda a: Case(["netlist", "--network", "6x6x8", "-o", "net", *a[0]], {}, a[1])),
    flag_case("--radius-cells", st.one_of(bad_int(minimum=0), st.integers(4, 10**6).map(str))).map(
        lambda a: Case(["netlist", "--network", "6x6x8", "-o", "net", *a[0]], {}, a[1])),
    BAD_TITLES.map(lambda t: Case([*NETLIST, "-o", "t.cir", f"--title={t}"], {}, ("title",))),
    st.one_of(st.text(max_size=12).filter(lambda g: not re.fullmatch(r"\s*\d+x\d+x\d+\s*", g)),
              st.sampled_from(["6.5x6x8", "0x6x8", "6x6", "6x6x8x2", "-6x6x8", "1000x1000x1000"])).map(
        lambda g: Case(["netlist", f"--network={g}", "-o", "net"], {}, ("network",))),
    WORD.filter(lambda w: w not in ("digital", "memristive")).map(
        lambda w: Case([*NETLIST, "--profile", w, "-o", "t.cir"], {}, (w,))),
    st.sampled_from(["digital-loihi", "digital-truenorth"]).map(
        lambda w: Case([*NETLIST, "--profile", w, "-o", "t.cir"], {}, (w,))),
    BAD_SPIKES.map(lambda b: Case([*NETLIST, "--spikes", "s.csv", "-o", "t.cir"], {"s.csv": b}, ("s.csv",))),
    BAD_WEIGHTS.map(lambda b: Case([*NETLIST, "--weights", "w.npy", "-o", "t.cir"], {"w.npy": b}, ("w.npy",))),
    st.sampled_from([b"1,2\n3,x\n", b"1,2,3\n4,5,6\n", b"nan,1\n1,1\n", b"\xff\xfe"]).map(
        lambda b: Case([*NETLIST, "--weights", "w.csv", "-o", "t.cir"], {"w.csv": b}, ("w.csv",))),
    st.just(Case([*NETLIST, "--weights", "none.npy", "-o", "t.cir"], {}, ("none.npy",))),
    st.just(Case(["netlist", "--network", "3x3x3", "--weights", "w.npy", "-o", "net"], {"w.npy": _npy(np.ones((2, 2)))},
                 ("--weights",))),
    bad_output_file("t.cir").map(lambda o: Case([*NETLIST, "-o", o[0]], o[1], o[2])),
    bad_output_folder("net").map(lambda o: Case(["netlist", "--network", "3x3x3", "-o", o[0], *o[2]], o[1], o[3])),
    # a deck estimated to take longer than --max-hours (12x12x12: about 13 s of deck text)
    st.floats(1e-9, 1e-4).map(lambda h: Case(["netlist", "--network", "12x12x12", "-o", "net", f"--max-hours={h!r}"],
                                             {}, ("--max-hours",))),
    unknown_flag(_NETLIST_FLAGS).map(lambda a: Case([*NETLIST, "-o", "t.cir", *a[0]], {}, a[1])),
))
def test_fuzz_netlist(case):
    run_with_paths("netlist", case)


@fuzz("rtl synth")
@given(st.one_of(
    bad_output_file("cells.json", (".json",)).map(lambda o: Case(["rtl", "synth", "--out", o[0]], o[1], o[2])),
    WORD.map(lambda w: Case(["rtl", "synth", "--module", w], {}, ("--module",))),
    unknown_flag(["--out", "--module", "--force", "--help"]).map(lambda a: Case(["rtl", "synth", *a[0]], {}, a[1])),
    st.just(Case(["rtl"], {}, ("RTL_COMMAND",))),
))
def test_fuzz_rtl_synth(case):
    run_with_paths("rtl synth", case)


@fuzz("fmu build")
@given(st.one_of(
    flag_case("--neurons", bad_int(minimum=1, maximum=16384)).map(
        lambda a: Case(["fmu", "build", "-o", "t.fmu", *a[0]], {}, a[1])),
    WORD.map(lambda w: Case(["fmu", "build", "--method", w, "-o", "t.fmu"], {}, ("--method",))),
    bad_file("p.toml", DEVICE_DOCS.filter(lambda d: "reset" not in d[1])).map(
        lambda fn: _with_file(["fmu", "build", "-o", "t.fmu"], "--params", "p.toml", fn)),
    bad_output_file("t.fmu", (".fmu",)).map(lambda o: Case(["fmu", "build", "-o", o[0]], o[1], o[2])),
))
def test_fuzz_fmu_build(case):
    run_with_paths("fmu build", case)


def _zip() -> bytes:
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
    return buf.getvalue()


FMU = {"t.fmu": _zip()}
COSIM = ["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--bias-a", "1e-6"]
BAD_STIMULI = st.one_of(
    st.sampled_from([b"", b"t,n0\n0,1e-6\n", b"time_s\n0\n", b"time_s,n0\n", b"time_s,n0\n0,x\n",
                     b"time_s,n0\n0,nan\n", b"time_s,n0\n0.5,1e-6\n", b"time_s,n0\n0,1e-6\n-1,1e-6\n",
                     b"time_s,n0\n0,1e-6,3\n", b"time_s,n0\n0,2.0\n"]),
    st.floats(min_value=1.01, max_value=1e300).map(lambda i: f"time_s,n0\n0,{i!r}\n".encode()),
    NOT_UTF8,
)
#: stimuli that drive no neuron with a positive current (issue 33: 0 spikes is no result)
NEGATIVE_STIMULI = st.lists(st.floats(min_value=-1.0, max_value=0.0), min_size=1, max_size=4).map(
    lambda c: ("time_s,n0\n" + "".join(f"{0.001 * k!r},{v!r}\n" for k, v in enumerate(c))).encode())


@fuzz("cosim")
@given(st.one_of(
    st.sampled_from([({}, "none.fmu"), ({"d.fmu": None}, "d.fmu"), ({"x.fmu": b"not a zip"}, "x.fmu")]).map(
        lambda fx: Case(["cosim", "--fmu", fx[1], "--duration-s", "0.01", "--bias-a", "1e-6", "-o", "r.json"],
                        fx[0], (fx[1],))),
    flag_case("--duration-s", bad_number(positive=True)).map(
        lambda a: Case(["cosim", "--fmu", "t.fmu", "--bias-a", "1e-6", "-o", "r.json", *a[0]], FMU, a[1])),
    flag_case("--step-s", bad_number(positive=True)).map(lambda a: Case([*COSIM, "-o", "r.json", *a[0]], FMU, a[1])),
    flag_case("--tiles", bad_int(minimum=1, maximum=1024)).map(
        lambda a: Case([*COSIM, "-o", "r.json", *a[0]], FMU, a[1])),
    flag_case("--seed", bad_int(minimum=0)).map(lambda a: Case([*COSIM, "-o", "r.json", *a[0]], FMU, a[1])),
    flag_case("--v-read-v", bad_number(positive=True, maximum=100.0)).map(
        lambda a: Case([*COSIM, "-o", "r.json", *a[0]], FMU, a[1])),
    flag_case("--bias-a", st.one_of(bad_number(), st.floats(1.01, 1e300).map(repr))).map(
        lambda a: Case(["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "-o", "r.json", *a[0]], FMU, a[1])),
    st.just(Case(["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "-o", "r.json"], FMU, ("nothing drives",))),
    NEGATIVE_STIMULI.map(lambda b: Case(["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--stimulus", "s.csv",
                                         "-o", "r.json"], {**FMU, "s.csv": b}, ("s.csv", "positive current"))),
    st.floats(min_value=-1.0, max_value=-1e-300).map(
        lambda i: Case(["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", f"--bias-a={i!r}", "-o", "r.json"], FMU,
                       ("--bias-a", "positive current"))),
    st.floats(min_value=5e-324, max_value=4.9e-4).map(
        lambda d: Case(["cosim", "--fmu", "t.fmu", f"--duration-s={d!r}", "--bias-a", "1e-6", "-o", "r.json"], FMU,
                       ("--duration-s", "shorter"))),
    BAD_STIMULI.map(lambda b: Case(["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--stimulus", "s.csv",
                                    "-o", "r.json"], {**FMU, "s.csv": b}, ("s.csv",))),
    bad_file("p.toml", DEVICE_DOCS.filter(lambda d: "reset" not in d[1])).map(
        lambda fn: Case([*COSIM, "--params", "p.toml", "-o", "r.json"], {**FMU, **fn[0]}, fn[1])),
    bad_output_file("r.json", (".json",)).map(lambda o: Case([*COSIM, "-o", o[0]], {**FMU, **o[1]}, o[2])),
    bad_output_file("s.csv", (".csv",)).map(lambda o: Case([*COSIM, "-o", "r.json", "--spikes", o[0]],
                                                           {**FMU, **o[1]}, o[2])),
    st.just(Case([*COSIM, "-o", "r.csv", "--spikes", "r.csv"], FMU, ("same file",))),
    st.tuples(st.floats(10.0, 1e4), st.floats(1e-9, 1e-5)).map(   # 1e4 steps and more: over 0.15 s
        lambda dh: Case(["cosim", "--fmu", "t.fmu", f"--duration-s={round(dh[0])}", "--bias-a", "1e-6", "-o",
                         "r.json", f"--max-hours={dh[1]!r}"], FMU, ("--max-hours",))),
    st.just(Case(["cosim", "--fmu", "t.fmu", "--fmu", "t.fmu", "--tiles", "2", "--duration-s", "0.01",
                  "--bias-a", "1e-6", "-o", "r.json"], FMU, ("--tiles",))),
))
def test_fuzz_cosim(case):
    run_with_paths("cosim", case)


# ---------------------------------------------------------------------------------------
# slam

@fuzz("simulate")
@given(st.one_of(
    bad_trajectory().map(lambda fn: Case(["simulate", "-t", "flight.tum", "--out", "ds"], fn[0], fn[1])),
    WORD.filter(lambda w: w.upper() not in {f"T{k}" for k in range(1, 7)} and w not in (
        "zigzag", "return_to_launch", "point_to_point", "square", "spiral", "return_home")).map(
        lambda w: Case(["simulate", "-t", w, "--out", "ds"], {}, (w,))),
    bad_file("c.toml", CONFIG_DOCS).map(lambda fn: _with_file(["simulate", "-t", "T1", "--out", "ds"], "--config",
                                                              "c.toml", fn)),
    flag_case("--seed", bad_int(minimum=0)).map(lambda a: Case(["simulate", "-t", "T1", "--out", "ds", *a[0]], {},
                                                               a[1])),
    flag_case("--max-memory-gb", bad_number(positive=True)).map(
        lambda a: Case(["simulate", "-t", "T1", "--out", "ds", *a[0]], {}, a[1])),
    st.floats(1e-9, 1e-2).map(lambda gb: Case(["simulate", "-t", "T1", "--out", "ds", f"--max-memory-gb={gb!r}"],
                                              {}, ("--max-memory-gb",))),
    bad_output_folder("ds").map(lambda o: Case(["simulate", "-t", "T1", "--out", o[0], *o[2]], o[1], o[3])),
    bad_output_file("fig.png", (".png",)).map(lambda o: Case(["simulate", "-t", "T1", "--plot", o[0]], o[1], o[2])),
    st.just(Case(["simulate", "-t", "T1"], {}, ("nothing to do",))),
    st.just(Case(["simulate", "-t", "T1", "--out", "ds", "-c", "c.toml"],
                 {"c.toml": b"[simulation.camera]\nenabled = false\n"}, ("c.toml", "enabled"))),
))
def test_fuzz_simulate(case):
    run_with_paths("simulate", case)


_DATASET: dict[str, Path] = {}


def tiny_dataset() -> Path:
    """A small dataset folder (2 s, 21 frames of 32 x 24 and their down views), written once."""
    if "ds" not in _DATASET:
        d = Path(tempfile.mkdtemp(prefix="memslam-fuzz-ds-"))
        import atexit

        atexit.register(shutil.rmtree, d, ignore_errors=True)
        (d / "tiny.tum").write_text("".join(f"{0.1 * k!r} {0.05 * k!r} 0.0 2.0 0 0 0 1\n" for k in range(21)))
        (d / "c.toml").write_text("[simulation.camera]\nwidth_px = 32\nheight_px = 24\n"
                                  "[simulation.down_camera]\nenabled = true\nwidth_px = 32\nheight_px = 24\n")
        with chdir(d):
            code, _, err = call(slam_main, ["simulate", "-t", "tiny.tum", "--out", "ds", "-c", "c.toml",
                                            "--no-progress"])
        assert code == 0, err
        _DATASET["ds"] = d / "ds"
    return _DATASET["ds"]


def _damage_lines(text: str, op: str, k: int) -> str:
    lines = text.splitlines(keepends=True)
    k = 1 + k % (len(lines) - 1)          # never the header
    if op == "truncate":
        return "".join(lines[:k])
    if op == "drop":
        return "".join(lines[:k] + lines[k + 1:])
    if op == "duplicate":
        return "".join(lines[:k + 1] + lines[k:])
    if op == "digit":
        line = lines[k].rstrip("\n")
        digits = [i for i, ch in enumerate(line) if ch.isdigit()]
        i = digits[k % len(digits)]
        line = line[:i] + str((int(line[i]) + 1) % 10) + line[i + 1:]
        lines[k] = line + "\n"
        return "".join(lines)
    raise AssertionError(op)


DAMAGES = st.one_of(
    st.tuples(st.sampled_from(["frames.csv", "imu.csv", "gps.csv", "altimeter.csv", "groundtruth.tum"]),
              st.sampled_from(["truncate", "drop", "duplicate", "digit"]), st.integers(0, 10**6)).map(
        lambda t: ("lines", t)),
    st.tuples(st.sampled_from(["front", "down"]), st.integers(0, 20), st.integers(0, 10**6)).map(
        lambda t: ("png", t)),
    st.sampled_from(["frames.csv", "imu.csv", "gps.csv", "groundtruth.tum", "front/000007.png",
                     "down/000011.png", "dataset.toml", "altimeter.csv"]).map(lambda n: ("delete", n)),
    st.tuples(st.sampled_from(["frames", "imu_samples", "gps_samples", "altimeter_samples", "ground_truth_samples",
                               "format_version", "frame_size_px", "down_camera"]),
              st.sampled_from([0, -1, 3, 10**6, "x", 2.5, [1], True])).map(lambda t: ("meta", t)),
    st.sampled_from(["files", "dataset"]).map(lambda t: ("drop_table", t)),
    NOT_UTF8.map(lambda b: ("toml_bytes", b)),
)


def _apply_damage(root: Path, damage) -> tuple[str, ...]:
    """Damage the dataset copied to ``root/ds``; returns what the error must name."""
    d = root / "ds"
    kind, arg = damage
    if kind == "lines":
        name, op, k = arg
        p = d / name
        p.write_text(_damage_lines(p.read_text(), op, k))
        return (f"ds/{name}",) if name != "groundtruth.tum" or op != "digit" else ("ds/groundtruth.tum",)
    if kind == "png":
        cam, i, k = arg
        p = d / cam / f"{i:06d}.png"
        data = bytearray(p.read_bytes())
        j = k % len(data)
        data[j] ^= 0x5A
        p.write_bytes(bytes(data))
        return (f"{i:06d}.png",)
    if kind == "delete":
        (d / arg).unlink()
        return (arg.split("/")[-1],)
    doc = tomllib.loads((d / "dataset.toml").read_text())
    if kind == "meta":
        key, value = arg
        if doc["dataset"].get(key) == value or (key == "down_camera" and value is True):
            value = "x"
        doc["dataset"][key] = value
        (d / "dataset.toml").write_text(tomli_w.dumps(doc))
        return ("ds",)
    if kind == "drop_table":
        del doc[arg]
        (d / "dataset.toml").write_text(tomli_w.dumps(doc))
        return ("dataset.toml",)
    if kind == "toml_bytes":
        (d / "dataset.toml").write_bytes(arg)
        return ("dataset.toml",)
    raise AssertionError(kind)


@fuzz("run")
@given(st.one_of(
    DAMAGES.map(lambda dm: ("dataset", dm)),
    bad_file("c.toml", CONFIG_DOCS).map(lambda fn: ("case", _with_file(["run", "-t", "T1", "--out", "o"], "--config",
                                                                         "c.toml", fn))),
    bad_trajectory().map(lambda fn: ("case", Case(["run", "-t", "flight.tum", "--out", "o"], fn[0], fn[1]))),
    bad_output_folder("o").map(lambda o: ("case", Case(["run", "-t", "T1", "--out", o[0], *o[2]], o[1], o[3]))),
    flag_case("--seed", bad_int(minimum=0)).map(lambda a: ("case", Case(["run", "-t", "T1", "--out", "o", *a[0]], {},
                                                                        a[1]))),
    st.sampled_from([Case(["run", "--out", "o"], {}, ("--trajectory",)),
                     Case(["run", "-t", "T1", "-d", "ds", "--out", "o"], {"ds": None}, ("--dataset ds",)),
                     Case(["run", "-d", "nods", "--out", "o"], {}, ("nods",)),
                     Case(["run", "-d", "ds", "--out", "o"], {"ds": None}, ("ds",)),
                     Case(["run", "-d", "f", "--out", "o"], {"f": b"x"}, ("f",))]).map(lambda c: ("case", c)),
))
def test_fuzz_run(item):
    kind, value = item
    if kind == "case":
        run_with_paths("run", value)
        return
    source = tiny_dataset()
    names: list[tuple[str, ...]] = []

    def setup(root):
        shutil.copytree(source, root / "ds")
        names.append(_apply_damage(root, value))

    # the names are known once the damage is applied: check them after the run
    RAN["run"] += 1
    with tempfile.TemporaryDirectory(prefix="memslam-fuzz-") as d, chdir(d), no_work():
        root = Path(d)
        setup(root)
        before = snapshot(root)
        result = call(slam_main, ["run", "--dataset", "ds", "--out", "o", "--no-progress"])
        assert_refused(result, "slam", *names[0])
        assert snapshot(root) == before


RUNS_FLAGS = st.one_of(
    flag_case("--seed0", bad_int(minimum=0)), flag_case("--workers", bad_int(minimum=0)),
    flag_case("--connect-timeout-s", bad_number(positive=True, maximum=3600.0)),
    flag_case("--max-hours", bad_number(positive=True)), flag_case("--max-memory-gb", bad_number(positive=True)),
    st.floats(1e-9, 1e-3).map(lambda h: ([f"--max-hours={h!r}"], ("--max-hours",))),
    st.integers(200, 10**6).map(lambda w: ([f"--workers={w}"], ("memory",))),
)


@fuzz("compare")
@given(st.one_of(
    bad_trajectory().map(lambda fn: Case(["compare", "-t", "flight.tum", "--out", "o"], fn[0], fn[1])),
    bad_file("c.toml", CONFIG_DOCS).map(lambda fn: _with_file(["compare", "-t", "T1", "--out", "o"], "--config",
                                                                "c.toml", fn)),
    bad_output_folder("o").map(lambda o: Case(["compare", "-t", "T1", "--out", o[0], *o[2]], o[1], o[3])),
    flag_case("--seed", bad_int(minimum=0)).map(lambda a: Case(["compare", "-t", "T1", "--out", "o", *a[0]], {}, a[1])),
))
def test_fuzz_compare(case):
    run_with_paths("compare", case)


def _results_folder_cases(command_argv: list[str]) -> st.SearchStrategy[Case]:
    return st.one_of(
        st.just(Case([*command_argv, "--out", "o"], {"o": b"a file"}, ("o",))),
        st.just(Case([*command_argv, "--out", "no/o"], {}, ("no/o",))),
        st.just(Case([*command_argv, "--out", "o"], {"o/notes.txt": b"mine"}, ("o", "not a results folder"))),
        st.just(Case([*command_argv, "--out", "UNWRITABLE/o"], {}, ("UNWRITABLE",))),
    )


STATS = ["stats", "-t", "T1", "--runs", "3"]


@fuzz("stats")
@given(st.one_of(
    flag_case("--runs", st.one_of(bad_int(minimum=1), st.integers(100_001, 10**12).map(str))).map(
        lambda a: Case(["stats", "-t", "T1", "--out", "o", *a[0]], {}, a[1])),
    flag_case("--reference", bad_number()).map(lambda a: Case([*STATS, "--out", "o", *a[0]], {}, a[1])),
    RUNS_FLAGS.map(lambda a: Case([*STATS, "--out", "o", *a[0]], {}, a[1])),
    bad_trajectory().map(lambda fn: Case(["stats", "-t", "flight.tum", "--runs", "2", "--out", "o"], fn[0], fn[1])),
    bad_file("c.toml", CONFIG_DOCS).map(lambda fn: _with_file([*STATS, "--out", "o"], "--config", "c.toml", fn)),
    _results_folder_cases(STATS),
    st.just(Case([*STATS, "--out", "o", "--workers", "2", "--scheduler", "tcp://x:1"], {}, ("--scheduler",))),
))
def test_fuzz_stats(case):
    run_with_paths("stats", case)


SWEEP = ["sweep", "-t", "T1", "-a", "noise_scale", "-v", "0.5,1", "--seeds", "1"]


@fuzz("sweep")
@given(st.one_of(
    st.one_of(st.text(max_size=10).filter(lambda a: a.strip() not in ("noise_scale", "flight_fraction")
                                          and "." not in a).map(lambda a: (a, "--axis")),
              st.sampled_from([("a.b.c", "--axis"), (".x", "--axis"), ("x.", "--axis"), ("simulation.imu", "--axis"),
                               ("simulation.imu.rate_hz.x", "--axis"), ("pose_cells_xyz.no_such_key", "no_such_key"),
                               ("nope.key", "nope"), ("simulation.nope.key", "nope"),
                               ("simulation.imu.no_key", "no_key")])).map(
        lambda an: Case(["sweep", "-t", "T1", f"--axis={an[0]}", "-v", "1", "--seeds", "1", "--out", "o"], {},
                        (an[1],))),
    st.sampled_from(["", ",", "1,,2", "1,1", "x y", "[1,", '"a', "1e999x"]).map(
        lambda v: Case(["sweep", "-t", "T1", "-a", "noise_scale", f"--values={v}", "--seeds", "1", "--out", "o"],
                       {}, ("--values",))),
    st.sampled_from(["-1", "nan", '"x"', "true", "[1]", "2.5"]).map(lambda v: (v, "flight_fraction" if v == "2.5"
                                                                                else "noise_scale")).map(
        lambda va: Case(["sweep", "-t", "T1", "-a", va[1], f"--values={va[0]}", "--seeds", "1", "--out", "o"], {},
                        (va[1],))),
    flag_case("--seeds", bad_int(minimum=1)).map(
        lambda a: Case(["sweep", "-t", "T1", "-a", "noise_scale", "-v", "1", "--out", "o", *a[0]], {}, a[1])),
    flag_case("--break-factor", st.one_of(bad_number(positive=True), st.floats(0.0, 1.0).map(repr))).map(
        lambda a: Case([*SWEEP, "--out", "o", *a[0]], {}, a[1])),
    WORD.filter(lambda w: w not in ("digital", "memristive")).map(
        lambda w: Case([*SWEEP, "--out", "o", "--profile", w], {}, (w,))),
    RUNS_FLAGS.map(lambda a: Case([*SWEEP, "--out", "o", *a[0]], {}, a[1])),
    bad_file("c.toml", CONFIG_DOCS).map(lambda fn: _with_file([*SWEEP, "--out", "o"], "--config", "c.toml", fn)),
    _results_folder_cases(SWEEP),
))
def test_fuzz_sweep(case):
    run_with_paths("sweep", case)


# ---------------------------------------------------------------------------------------
# An output that resolves to an input (issue 33): the same path, a link to it, a folder
# that holds it, a path inside an input folder; with or without --force

_INPUT_FILES = {"w.csv": b"1,0\n0,1\n", "s.csv": b"time_s,row\n0.001,0\n", "st.csv": b"time_s,n0\n0,1e-6\n",
                "p.toml": b"[neuron]\nc_f = 1e-6\n", "c.json": json.dumps(GOOD_COUNTERS).encode(),
                "f.tum": b"0 0 0 1 0 0 0 1\n1 0.1 0 1 0 0 0 1\n", "c.toml": b"[simulation.camera]\nwidth_px = 32\n",
                **FMU}
#: (command line with OUT for the output, the input it names, its flag, the output's suffix)
_FILE_OUTPUTS = [
    (["netlist", "--rows", "2", "--cols", "2", "--weights", "w.csv", "-o", "OUT"], "w.csv", "--weights", ".cir"),
    (["netlist", "--rows", "2", "--cols", "2", "--spikes", "s.csv", "-o", "OUT"], "s.csv", "--spikes", ".cir"),
    (["report", "--counters", "c.json", "--plot", "OUT"], "c.json", "--counters", ".png"),
    (["fmu", "build", "--params", "p.toml", "-o", "OUT"], "p.toml", "--params", ".fmu"),
    (["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--stimulus", "st.csv", "-o", "OUT"], "st.csv",
     "--stimulus", ".csv"),
    (["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--bias-a", "1e-6", "-o", "r.json", "--spikes", "OUT"],
     "t.fmu", "--fmu", ".csv"),
    (["simulate", "-t", "f.tum", "--plot", "OUT"], "f.tum", "--trajectory", ".png"),
    (["simulate", "-t", "T1", "-c", "c.toml", "--out", "OUT"], "c.toml", "--config", ""),
    (["stats", "-t", "f.tum", "--runs", "2", "--out", "OUT"], "f.tum", "--trajectory", ""),
]
#: (command line with OUT for a folder output, the input inside it, its flag)
_FOLDER_OUTPUTS = [
    (["netlist", "--network", "3x3x3", "--spikes", "OUT/s.csv", "-o", "OUT"], "s.csv", "--spikes"),
    (["figures", "--params", "OUT/p.toml", "--out", "OUT"], "p.toml", "--params"),
    (["simulate", "-t", "OUT/f.tum", "--out", "OUT"], "f.tum", "--trajectory"),
    (["run", "-t", "OUT/f.tum", "--out", "OUT"], "f.tum", "--trajectory"),
    (["run", "-t", "T1", "-c", "OUT/c.toml", "--out", "OUT"], "c.toml", "--config"),
    (["compare", "-t", "OUT/f.tum", "--out", "OUT"], "f.tum", "--trajectory"),
]


def _output_case(item) -> tuple[Case, list[tuple[str, str, str]]]:
    """(the case, the links to make: kind, link, target)."""
    kind, force, name = item[:3]
    if kind == "file":
        argv, target, flag, suffix = _FILE_OUTPUTS[item[3]]
        how = item[4]
        force = [] if argv[0] == "stats" else force   # a results folder is resumed: no --force
        out = target if how == "same" or not suffix else f"{name}{suffix}"
        links = [] if out == target else [(how, out, target)]
        return Case([out if a == "OUT" else a for a in argv] + force, dict(_INPUT_FILES), (out, flag)), links
    argv, inside, flag = _FOLDER_OUTPUTS[item[3]]
    files = {k: v for k, v in _INPUT_FILES.items() if k != inside}
    files.update({f"{name}/.memslam": b"x", f"{name}/{inside}": _INPUT_FILES[inside]})
    argv = [a.replace("OUT", name) for a in argv]
    return Case(argv + force, files, (name, f"{flag} {name}/{inside}")), []


OUTPUT_CASES = st.one_of(
    st.tuples(st.just("file"), st.sampled_from([[], ["--force"]]), WORD.map(lambda w: f"o{w}"),
              st.integers(0, len(_FILE_OUTPUTS) - 1), st.sampled_from(["same", "symlink", "hard"])),
    st.tuples(st.just("folder"), st.sampled_from([[], ["--force"]]), WORD.map(lambda w: f"o{w}"),
              st.integers(0, len(_FOLDER_OUTPUTS) - 1), st.just("holds")),
).map(_output_case)


@fuzz("outputs")
@given(OUTPUT_CASES)
def test_fuzz_outputs_are_never_inputs(case_links):
    case, links = case_links

    def setup(root):
        for how, link, target in links:
            if how == "hard":
                os.link(root / target, root / link)
            else:
                os.symlink(target, root / link)

    RAN["outputs"] += 1
    run_case_as(case.argv[0], case, setup)


# ---------------------------------------------------------------------------------------
# Inputs read with limits (issue 33): a FIFO in place of a file (refused, never opened),
# integers of more digits than the interpreter reads, CSV fields over the csv module's limit

#: (command line, the input that is made a FIFO: F)
_FIFO_INPUTS = [
    (["validate", "--params", "F"], "F"), (["figures", "--params", "F", "--out", "figs"], "F"),
    (["report", "--counters", "F"], "F"), (["fmu", "build", "--params", "F", "-o", "t.fmu"], "F"),
    (["netlist", "--rows", "2", "--cols", "2", "--weights", "F", "-o", "t.cir"], "F"),
    (["netlist", "--network", "3x3x3", "--spikes", "F", "-o", "net"], "F"),
    (["cosim", "--fmu", "t.fmu", "--duration-s", "0.01", "--stimulus", "F", "-o", "r.json"], "F"),
    (["simulate", "-t", "F", "--out", "ds"], "F"), (["simulate", "-t", "T1", "-c", "F", "--out", "ds"], "F"),
    (["run", "-t", "F", "--out", "o"], "F"), (["compare", "-t", "F", "--out", "o"], "F"),
    (["stats", "-t", "F", "--runs", "2", "--out", "o"], "F"),
]
_INTEGER_FLAGS = [(["netlist", "--cols", "2", "-o", "t.cir"], "--rows"), ([*NETLIST, "-o", "t.cir"], "--seed"),
                  (["netlist", "--network", "6x6x8", "-o", "net"], "--radius-cells"),
                  (["fmu", "build", "-o", "t.fmu"], "--neurons"), ([*COSIM, "-o", "r.json"], "--tiles"),
                  (["stats", "-t", "T1", "--out", "o"], "--runs"), ([*STATS, "--out", "o"], "--seed0"),
                  ([*STATS, "--out", "o"], "--workers"), (["simulate", "-t", "T1", "--out", "ds"], "--seed")]
_LONG_CSV = [(["netlist", *NETLIST[1:], "--spikes", "s.csv", "-o", "t.cir"], "time_s,row\n0.0,0\n0.1,{}\n"),
             ([*COSIM[:5], "--stimulus", "s.csv", "-o", "r.json"], "time_s,n0\n0,1e-6\n0.001,{}\n")]


def _fifo_case(argv_ext):
    argv, ext = argv_ext
    name = f"ff{ext}"
    return Case([name if a == "F" else a for a in argv], dict(FMU), (name, "not a regular file")), name


LIMIT_CASES = st.one_of(
    st.tuples(st.sampled_from([argv for argv, _ in _FIFO_INPUTS]),
              st.sampled_from(["", ".toml", ".csv", ".tum", ".json"])).map(_fifo_case),
    st.tuples(st.sampled_from(_INTEGER_FLAGS), st.integers(4301, 6000)).map(
        lambda fi: (Case([*fi[0][0], f"{fi[0][1]}={'9' * fi[1]}"], dict(FMU), (fi[0][1], f"{fi[1]} characters")), None)),
    st.tuples(st.sampled_from(_LONG_CSV), st.integers(131_073, 140_000), st.sampled_from("1x ")).map(
        lambda cn: (Case(cn[0][0], {**FMU, "s.csv": cn[0][1].format(cn[2] * cn[1]).encode()},
                         ("s.csv:3", "131,072 characters")), None)),
)


@fuzz("limits")
@given(LIMIT_CASES)
def test_fuzz_inputs_are_read_with_limits(case_fifo):
    case, fifo = case_fifo

    def setup(root):
        if fifo is not None:
            os.mkfifo(root / fifo)

    RAN["limits"] += 1
    run_case_as(case.argv[0], case, setup)


def test_zz_the_suite_ran_at_least_200_cases():
    """The fuzz tests above, when they all ran, generated at least 200 cases (``make test``)."""
    if set(RAN) != set(EXAMPLES):
        pytest.skip(f"only part of the fuzz suite ran ({', '.join(sorted(RAN)) or 'none'})")
    total = sum(RAN.values())
    print(f"fuzz cases by command: {dict(sorted(RAN.items()))}, total {total}")
    assert total >= 200, RAN
