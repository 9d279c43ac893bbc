"""The one error type of the FMU layer, so callers can turn it into a one-line message."""

from __future__ import annotations


class FmuError(ValueError):
    """An unusable FMU (missing, corrupt, unsafe, wrong platform, bad XML). The message is one line."""
