"""Shared fixtures: skip SPICE cases only where libngspice is genuinely absent.

`make test` installs ngspice, so in CI every SPICE test runs; the skip exists for a
developer running pytest on a machine without it, and says so.
"""

from __future__ import annotations

import pytest

from hwsim import spice
from hwsim.errors import SpiceError


def _have_ngspice() -> bool:
    try:
        spice.find_libngspice()
    except SpiceError:
        return False
    return True


HAVE_NGSPICE = _have_ngspice()


def pytest_collection_modifyitems(config, items):
    if HAVE_NGSPICE:
        return
    skip = pytest.mark.skip(reason="libngspice.so.0 not found (run `make test`, which installs it)")
    for item in items:
        if "spice" in item.keywords:
            item.add_marker(skip)
