"""The run-status vocabulary shared by the runner, the executors, the store and the methods (no fmuq imports)."""

from __future__ import annotations

from enum import Enum


class RunStatus(str, Enum):
    PENDING = "pending"
    OK = "ok"
    FAILED = "failed"        # the FMU or FMPy raised
    TIMEOUT = "timeout"      # exceeded the per-run wall-time limit; the worker was killed
    NONFINITE = "nonfinite"  # finished but an output holds NaN/inf
    CRASHED = "crashed"      # the worker process died (abort, segfault, out of memory)

    def __str__(self) -> str:
        return self.value


#: statuses worth another attempt: the same inputs may succeed in a fresh process
RETRYABLE = frozenset({RunStatus.FAILED, RunStatus.TIMEOUT, RunStatus.CRASHED})
