"""Exceptions shared by the whole toolkit."""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad user input: a scenario, plan or option that is malformed.

    The message always names the offending field and its value, so that the CLI can print it
    as a one-line error (exit status 2) without a traceback.
    """
