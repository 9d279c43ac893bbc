"""A whole system of FMUs behind the FmuRunner contract: run(task) -> RunResult, tainted, close().

The executors cannot tell a SystemRunner from an FmuRunner, so process isolation, timeouts, retries,
resume and dask apply to a system unchanged. Task parameters, input tables and outputs are addressed
"component.variable".
"""

from __future__ import annotations

import time as _time

import numpy as np

from fmuq.fmu import RunResult, RunTask, output_grid

from .master import ComponentFailure, Master, MasterTimeout
from .spec import SystemSpec, split_name
from .validate import check_system

OK, FAILED, TIMEOUT, NONFINITE = "ok", "failed", "timeout", "nonfinite"  # = RunStatus values


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class SystemRunner:
    """One loaded system for many runs (one per worker process; not thread-safe)."""

    def __init__(self, spec: SystemSpec):
        self.spec = spec
        self.info = check_system(spec, check_values=False)  # the study checked the values (it knows the tasks)
        self.grid = output_grid(spec.start, spec.stop, spec.output_interval)
        self.master = Master(spec, self.info)
        self.tainted = False  # a component raised in this process: executors replace the worker soon

    def _unknown(self, task: RunTask) -> list[str]:
        names = list(task.parameters) + list(task.inputs)
        return [n for n in names if n not in self.info.variables]

    def run(self, task: RunTask) -> RunResult:
        """Co-simulate one node; component errors become a status, never an exception."""
        began = _time.perf_counter()
        unknown = self._unknown(task)
        if unknown:
            return RunResult(task.index, FAILED, f"unknown variable(s) {', '.join(unknown)} in the system",
                             None, _time.perf_counter() - began)
        tables = {name: (np.asarray(t, float), np.asarray(u, float)) for name, (t, u) in task.inputs.items()}
        try:
            outputs = self.master.simulate(dict(task.parameters), tables, self.grid, began)
        except MasterTimeout as exc:
            self._retire()
            return RunResult(task.index, TIMEOUT, str(exc), None, _time.perf_counter() - began)
        except (ComponentFailure, Exception) as exc:
            self._retire()
            message = str(exc) if isinstance(exc, ComponentFailure) else _one_line(exc)
            return RunResult(task.index, FAILED, message, None, _time.perf_counter() - began)
        for name, values in outputs.items():
            bad = ~np.isfinite(values)
            if bad.any():
                first = int(np.argmax(bad))
                return RunResult(task.index, NONFINITE, f"output {name!r} is {values[first]} at "
                                 f"t={self.grid[first]:.6g} ({int(bad.sum())} non-finite values)", outputs,
                                 _time.perf_counter() - began)
        return RunResult(task.index, OK, "", outputs, _time.perf_counter() - began)

    def _retire(self) -> None:
        self.tainted = True
        self.master.retire()

    def close(self) -> None:
        self.master.close()

    def __enter__(self) -> "SystemRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def system_runner(spec: SystemSpec) -> SystemRunner:
    """The runner factory of a system (module-level, so it pickles for process and dask workers)."""
    return SystemRunner(spec)


__all__ = ["SystemRunner", "system_runner", "split_name"]
