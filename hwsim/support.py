"""The plumbing every memslam command shares, in one place: errors, value checks, atomic
output, input and resource guards, and the CLI's argument helpers.

``slam`` and the scripts in ``benchmarks/`` take these by name from here
(``from hwsim.support import ParameterError, atomic_dir``) rather than from the modules
that define them, so that the modules can move without breaking their users. None of it
knows about devices or SLAM.

Errors (:mod:`hwsim.errors`)
    ``MemslamError`` is the base of every error memslam reports as one line and a non-zero
    exit; ``ParameterError`` (a bad value), ``StimulusError``, ``SpiceError``,
    ``RtlToolError``, ``FMUError``, ``UsageError``; ``MemslamWarning``; ``Terminated``
    (SIGTERM as an interrupt).
Checks (:mod:`hwsim.params`)
    ``check_number``, ``check_integer``, ``check_vector3``, ``check_bool``, ``check_field``
    validate one value and name it in the error; ``params_from_mapping`` builds a frozen
    parameter dataclass from a TOML table, refusing unknown keys; ``load_toml_table`` reads
    a TOML file with its errors named by file and line.
Output (:mod:`hwsim.io`)
    ``atomic_path``, ``atomic_write_text``, ``atomic_write_bytes``, ``atomic_dir``: a result
    appears whole or not at all; ``MARKER`` and ``is_memslam_folder`` mark the folders
    memslam may replace with ``--force``; ``dumps_json`` refuses NaN and infinity;
    ``write_error`` words a refused write (a full disk) naming the file.
Guards (:mod:`hwsim.guard`)
    ``check_input_file`` and ``read_text`` (regular files, bounded size),
    ``check_output_file``, ``check_output_folder``, ``probe_writable``, ``check_not_input``
    (no output is, holds or lies inside an input); ``check_memory``,
    ``check_disk`` and ``check_time`` refuse a job before it starts.
CLI (:mod:`hwsim.cliargs`)
    ``Parser`` (one-line usage errors; ``Parser.commands`` names its subcommands),
    ``integer`` and ``number`` (argument types with ranges), ``add_budget_options``
    (``--max-hours``, ``--max-memory-gb``), ``run_command`` (runs a parsed command: an error one
    line and status 2, SIGINT and SIGTERM unwinding it; ``hwsim`` and ``slam`` both run so).
"""

from __future__ import annotations

from .cliargs import Parser, add_budget_options, integer, number, run_command
from .errors import (FMUError, MemslamError, MemslamWarning, ParameterError, RtlToolError, SpiceError,
                     StimulusError, Terminated, UsageError)
from .guard import (check_disk, check_input_file, check_memory, check_not_input, check_output_file,
                    check_output_folder, check_time, format_bytes, format_seconds, probe_writable, read_text,
                    resolved)
from .io import (MARKER, atomic_dir, atomic_path, atomic_write_bytes, atomic_write_text, dumps_json,
                 folder_mode, is_memslam_folder, write_error)
from .params import (check_bool, check_field, check_integer, check_number, check_vector3, load_toml_table,
                     params_from_mapping)

__all__ = [
    # errors
    "MemslamError", "ParameterError", "StimulusError", "SpiceError", "RtlToolError", "FMUError",
    "UsageError", "MemslamWarning", "Terminated",
    # checks
    "check_number", "check_integer", "check_vector3", "check_bool", "check_field",
    "params_from_mapping", "load_toml_table",
    # output
    "atomic_path", "atomic_write_text", "atomic_write_bytes", "atomic_dir", "MARKER",
    "is_memslam_folder", "folder_mode", "dumps_json", "write_error",
    # guards
    "check_input_file", "read_text", "check_output_file", "check_output_folder", "probe_writable",
    "check_not_input", "resolved",
    "check_memory", "check_disk", "check_time", "format_bytes", "format_seconds",
    # CLI
    "Parser", "integer", "number", "add_budget_options", "run_command",
]
