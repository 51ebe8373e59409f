"""Errors of the slam layer (all are :class:`hwsim.support.MemslamError`)."""

from __future__ import annotations

from hwsim.support import MemslamError

__all__ = ["InputError"]


class InputError(MemslamError, ValueError):
    """An input file, recording or name is missing, malformed or inconsistent.

    The message is one line and names the file and line, or the bag topic.
    """
