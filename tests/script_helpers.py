"""Helpers of the tests of the scripts in benchmarks/: load one as a module."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def load_benchmark(stem: str, module_name: str | None = None) -> ModuleType:
    """benchmarks/``stem``.py as a fresh module (named ``module_name``, by default the stem)."""
    path = BENCHMARKS / f"{stem}.py"
    spec = importlib.util.spec_from_file_location(module_name or stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
