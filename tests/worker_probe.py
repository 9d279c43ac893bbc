"""A runner for executor tests that reports, as each run's message, what its worker process sees:
an environment variable, its working directory and its parent's process id (small, so that worker
processes import only this)."""

from __future__ import annotations

import os

import numpy as np

from fmuq.fmu import RunResult


class Probe:
    def __init__(self, spec) -> None:
        self.spec = spec

    def run(self, task) -> RunResult:
        seen = f"{os.environ.get('FMUQ_PROBE', '-')} {os.getcwd()} {os.getppid()}"
        return RunResult(task.index, "ok", seen, {"y": np.full(2, float(task.index))}, 0.0)

    def close(self) -> None:
        pass


class SlowToLoad(Probe):
    """A Probe that takes a second to load in a worker started while FMUQ_PROBE_SLOW is set."""

    def __init__(self, spec) -> None:
        super().__init__(spec)
        if os.environ.get("FMUQ_PROBE_SLOW"):
            import time

            time.sleep(1.0)
