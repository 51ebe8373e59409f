"""Command-line parsing shared by ``hwsim`` and ``slam``: one-line usage errors, checked values.

:class:`Parser` reports a usage error (an unknown flag, a missing or malformed value) as
one line, ``PROG: error: MESSAGE``, through :class:`~hwsim.errors.UsageError`, as every
other error of memslam; the argument types :func:`integer` and :func:`number` refuse what
argparse's ``int`` and ``float`` accept and no command can use (``nan``, ``inf``, ``-1``
seeds), worded as the flag. :func:`run_command` runs a parsed command the way every
memslam command runs: its errors one line, SIGINT and SIGTERM unwinding it.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import warnings
from typing import Callable

from .errors import MemslamError, MemslamWarning, Terminated, UsageError
from .guard import plain_limits, shown_value
from .io import terminate_as_interrupt
from .params import integer_wanted

__all__ = ["Parser", "integer", "number", "add_budget_options", "run_command"]


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (raised as UsageError; exit status 2)."""

    def error(self, message: str):  # noqa: D401 - argparse's name
        m = re.fullmatch(r"argument (\S+): (must .*)", message)
        if m:  # "argument -n/--runs: must be ..." -> "--runs must be ..."
            names = m.group(1).split("/")
            message = f"{max(names, key=len)} {m.group(2)}"
        message = " ".join(message.split())
        raise UsageError(f"{message} (see {self.prog} --help)")

    def _get_values(self, action, arg_strings):
        # argparse drops a lone "--" from an option's value ("--rows=--"), which leaves the
        # option holding an empty list that no type function has seen
        if action.option_strings and action.nargs is None and arg_strings == ["--"]:
            self.error(f"argument {'/'.join(action.option_strings)}: expected a value, got '--'")
        return super()._get_values(action, arg_strings)

    def add_subparsers(self, **kwargs):
        self._commands = super().add_subparsers(**kwargs)
        return self._commands

    @property
    def commands(self) -> tuple[str, ...]:
        """The subcommands' names, in the order they were added (none before ``add_subparsers``)."""
        action = getattr(self, "_commands", None)
        return tuple(action.choices) if action is not None else ()


def integer(minimum: int | None = None, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in [minimum, maximum] (either may be None)."""
    want = integer_wanted(minimum, maximum, "{}..{}")

    def parse(text: str) -> int:
        try:
            value = int(text.strip(), 10)
        except ValueError:   # also an integer of more digits than the interpreter reads
            raise argparse.ArgumentTypeError(f"must be {want}, got {shown_value(text)}") from None
        if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"must be {want}, got {shown_value(text)}")
        return value

    parse.__name__ = "integer"
    return parse


def number(*, positive: bool = False, nonneg: bool = False, maximum: float | None = None,
           minimum: float | None = None) -> Callable[[str], float]:
    """An argparse type: a finite number (``positive``: > 0; ``nonneg``: >= 0; within the bounds)."""
    if positive:
        want = "a positive number"
    elif nonneg:
        want = "a number >= 0"
    else:
        want = "a finite number"
    bounds = [f">= {minimum:g}"] if minimum is not None else []
    bounds += [f"<= {maximum:g}"] if maximum is not None else []
    if bounds:
        want += " " + " and ".join(bounds)

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {want}, got {shown_value(text)}") from None
        ok = math.isfinite(value) and not (positive and not value > 0) and not (nonneg and value < 0)
        ok = ok and (minimum is None or value >= minimum) and (maximum is None or value <= maximum)
        if not ok:
            raise argparse.ArgumentTypeError(f"must be {want}, got {shown_value(text)}")
        return value

    parse.__name__ = "number"
    return parse


def add_budget_options(p: argparse.ArgumentParser, time: bool = True, max_hours: float | None = None) -> None:
    """``--max-memory-gb`` (default: the machine's memory) and ``--max-hours`` (default
    ``max_hours``: none, or the limit of a command whose work grows with a flag)."""
    p.add_argument("--max-memory-gb", type=number(positive=True), metavar="GB",
                   help="refuse a request estimated to need more memory (default: the machine's)")
    if time:
        p.add_argument("--max-hours", type=number(positive=True), metavar="H", default=max_hours,
                       help="refuse a request estimated to take longer (default: "
                            f"{'no limit' if max_hours is None else f'{max_hours:g} h'})")


def _show_warning(prog: str):
    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ARG001
        text = " ".join(str(message).split())
        kind = "" if issubclass(category, MemslamWarning) else f" ({category.__name__})"
        print(f"{prog}: warning: {text}{kind}", file=sys.stderr)
    return show


def run_command(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse, dispatch to the subcommand's ``func``; a MemslamError is one line and status 2.

    SIGINT and SIGTERM both unwind the command (every writer removes its temporary output)
    and exit with 130 and 143; a warning is one line. Shared by ``hwsim`` and ``slam``.
    """
    with terminate_as_interrupt(), warnings.catch_warnings():
        warnings.showwarning = _show_warning(parser.prog)
        try:
            args = parser.parse_args(argv)
            if args.command is None:
                parser.print_help()
                return 0
            return int(args.func(args) or 0)
        except SystemExit as exc:  # --help
            return exc.code if isinstance(exc.code, int) else 0
        except MemslamError as exc:   # the interpreter's limits said for a user, wherever they were met
            message = plain_limits(" ".join(str(exc).split())) or type(exc).__name__
            print(f"{parser.prog}: error: {message}", file=sys.stderr)
            return 2
        except OSError as exc:  # the environment: a full disk, a file that vanished, a permission
            where = f"{exc.filename}: " if exc.filename else ""
            print(f"{parser.prog}: error: {where}{exc.strerror or exc}", file=sys.stderr)
            return 2
        except MemoryError:
            print(f"{parser.prog}: error: out of memory (lower the request, or see --max-memory-gb)", file=sys.stderr)
            return 2
        except Terminated:
            print(f"{parser.prog}: terminated", file=sys.stderr)
            return 143
        except KeyboardInterrupt:
            print(f"{parser.prog}: interrupted", file=sys.stderr)
            return 130
