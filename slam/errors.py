"""Errors of the slam layer (all are :class:`hwsim.errors.MemslamError`)."""

from __future__ import annotations

from hwsim.errors import MemslamError

__all__ = ["InputError"]


class InputError(MemslamError, ValueError):
    """An input file, recording or name is missing, malformed or inconsistent.

    The message is one line and names the file and line, or the bag topic.
    """
