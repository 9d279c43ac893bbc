"""The one error type of the FMU layer, so callers can turn it into a one-line message."""

from __future__ import annotations


class FmuError(ValueError):
    """An unusable FMU (missing, corrupt, unsafe, wrong platform, bad XML). The message is one line."""


class StudyFolderError(FmuError):
    """The study's one extraction of its FMU could not be made (a full or read-only disk, an archive changed since
    the study was loaded): no run could start, so the study stops with this line instead of failing every run."""
