"""Run one FMU many times in one process: extract once, instantiate once, reset() between runs.

The simulation itself is FMPy's (simulate_fmu with a pre-instantiated fmu_instance), so a run is
bit-identical to a direct fmpy.simulate_fmu call with the same settings, minus the per-run
extraction, DLL loading and instantiation.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import simulate_fmu
from fmpy.simulation import instantiate_fmu

from .archive import extract_fmu, remove_extracted
from .errors import FmuError
from .model import open_fmu, read_description
from fmuq.status import RunStatus

OK, FAILED, TIMEOUT, NONFINITE = (s.value for s in (RunStatus.OK, RunStatus.FAILED, RunStatus.TIMEOUT, RunStatus.NONFINITE))
_TIME_TOL = 1e-9
REUSE_MODES = ("reset", "reinstantiate")


@dataclass
class RunnerSpec:
    """Everything a worker needs to build its FmuRunner (picklable, sent once per worker)."""

    fmu_path: Path
    fmi_type: str  # "CoSimulation" | "ModelExchange"
    start: float
    stop: float
    output_interval: float
    outputs: list[str]
    parameters: dict = field(default_factory=dict)  # fixed overrides, applied to every run
    solver: str = "CVode"  # ModelExchange only: "CVode" | "Euler"
    tolerance: float | None = None
    step_size: float | None = None
    timeout: float | None = None  # soft, checked by FMPy between steps; executors enforce the hard one
    extracted: Path | None = None  # the archive already extracted once for the study (shared, read-only)
    communication_step: float | None = None  # CoSimulation: doStep size (None: output_interval); sampled on the grid
    reuse: str = "reset"  # "reset": one instance, reset() between runs | "reinstantiate": a fresh instance per run

    def __post_init__(self) -> None:
        if self.reuse not in REUSE_MODES:
            raise FmuError(f"reuse {self.reuse!r} unknown; valid: {', '.join(REUSE_MODES)}")
        if self.communication_step is not None and not self.communication_step > 0:
            raise FmuError(f"communication_step must be > 0, got {self.communication_step}")

    @property
    def step(self) -> float:
        """The interval FMPy is asked for: the communication step (CS) or the output interval (ME)."""
        if self.fmi_type == "CoSimulation" and self.communication_step is not None:
            return float(self.communication_step)
        return float(self.output_interval)


@dataclass
class RunTask:
    """One evaluation: per-run parameter values and input tables name -> (t, u)."""

    index: int
    parameters: dict[str, float] = field(default_factory=dict)
    inputs: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


@dataclass
class RunResult:
    """The outcome of one run; outputs are on output_grid(spec) (None when the run produced nothing)."""

    index: int
    status: str
    message: str
    outputs: dict[str, np.ndarray] | None
    seconds: float


def output_grid(start: float, stop: float, interval: float) -> np.ndarray:
    """The common time grid of all runs: start + k * interval, up to stop inclusive (within 1e-9)."""
    n = int(np.floor((stop - start) / interval + 1e-9)) + 1
    return start + np.arange(n) * interval


def input_table(inputs: dict[str, tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
    """FMPy's structured input array; several tables are merged on the union of their time points."""
    if not inputs:
        return None
    times = np.unique(np.concatenate([np.asarray(t, float) for t, _ in inputs.values()]))
    dtype = [("time", np.float64)] + [(name, np.float64) for name in inputs]
    table = np.zeros(len(times), dtype=dtype)
    table["time"] = times
    for name, (t, u) in inputs.items():
        t, u = np.asarray(t, float), np.asarray(u, float)
        table[name] = u if len(t) == len(times) and np.array_equal(t, times) else np.interp(times, t, u)
    return table


def sample_on_grid(times: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Values at the grid times: FMPy's own samples where they fall on the grid, linear otherwise.

    At an event FMPy may record two rows at one time: a grid point at the event takes the later
    (post-event) row; between rows the interpolation uses the left and right limits.
    """
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if len(times) == 1:
        return np.full(len(grid), values[0])
    right = np.clip(np.searchsorted(times, grid, side="left"), 1, len(times) - 1)
    left = right - 1
    span = times[right] - times[left]
    weight = np.clip(np.divide(grid - times[left], span, out=np.zeros(len(grid)), where=span > 0), 0.0, 1.0)
    out = values[left] + weight * (values[right] - values[left])
    tol = _TIME_TOL * np.maximum(1.0, np.abs(grid))
    last = np.searchsorted(times, grid + tol, side="right") - 1
    hit = (last >= 0) & (np.abs(times[np.maximum(last, 0)] - grid) <= tol)
    out[hit] = values[last[hit]]
    return out


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class FmuRunner:
    """One FMU instance for many runs (one per worker process; not thread-safe)."""

    def __init__(self, spec: RunnerSpec):
        self.spec = spec
        self.info = open_fmu(spec.fmu_path)
        if spec.fmi_type not in self.info.interfaces:
            raise FmuError(f"{spec.fmu_path}: the FMU has no {spec.fmi_type} interface "
                           f"(it has: {', '.join(self.info.interfaces)})")
        self.description = read_description(spec.fmu_path)
        self.names = {v.name for v in self.description.modelVariables}
        self.grid = output_grid(spec.start, spec.stop, spec.output_interval)
        if spec.extracted is not None and Path(spec.extracted).is_dir():
            self.folder = Path(spec.extracted)  # extracted once per study; the study removes it
            self._own_folder = False
        else:
            self.folder = extract_fmu(spec.fmu_path, checked=True)  # open_fmu just checked the archive
            self._own_folder = True
        self.instance = None
        self._retired: list = []  # instances that failed: never called again (see _retire)
        self._folders: list[Path] = []  # their extraction folders, deleted on close
        self.tainted = False  # an FMU raised in this process: executors should replace the worker soon
        self._needs_reset = False
        self._instantiate()

    def _instantiate(self) -> None:
        try:
            self.instance = instantiate_fmu(str(self.folder), self.description, self.spec.fmi_type)
        except Exception as exc:
            raise FmuError(f"{self.spec.fmu_path}: cannot instantiate the FMU: {_one_line(exc)}") from None
        self._needs_reset = False

    def _free(self) -> None:
        if self.instance is not None:
            try:
                self.instance.freeInstance()
            except Exception:
                pass  # the instance is unusable anyway; a fresh one replaces it
            self.instance = None

    def _retire(self) -> None:
        """Set aside an instance that failed; the next run gets a new instance from a new copy of the FMU.

        An FMU in the error state is not trusted with anything: with pythonfmu, resetting or freeing
        an instance after an exception in do_step, or even instantiating again from the same loaded
        library, corrupts the heap (a later garbage collection or the interpreter exit crashes). So the
        failed instance is kept and never called again, and the replacement is loaded from a fresh
        extraction (its own library copy). This costs one extraction and one instance's memory per
        failure. Even so pythonfmu may have corrupted the process already, so the runner is marked
        `tainted`: a process executor should retire the worker after this run.
        """
        self.tainted = True
        if self.instance is not None:
            self._retired.append(self.instance)
            self.instance = None
            if self._own_folder:
                self._folders.append(self.folder)
            self.folder = extract_fmu(self.spec.fmu_path, checked=True)
            self._own_folder = True

    def _fresh_instance(self) -> None:
        """Reset between runs (or free and instantiate again with reuse = "reinstantiate", for an FMU
        whose reset() does not restore its start state); re-instantiate if the FMU cannot reset."""
        if self.instance is not None and self._needs_reset and self.spec.reuse == "reinstantiate":
            self._free()  # a healthy instance: freeing it is safe, and the extraction is reused
        if self.instance is not None and self._needs_reset:
            try:
                self.instance.reset()
                self._needs_reset = False
                return
            except Exception:
                self._retire()
        if self.instance is None:
            self._instantiate()

    def _simulate(self, task: RunTask):
        spec = self.spec
        return simulate_fmu(
            str(self.folder), validate=True, start_time=spec.start, stop_time=spec.stop, solver=spec.solver,
            step_size=spec.step_size, relative_tolerance=spec.tolerance, output_interval=spec.step,
            record_events=False, fmi_type=spec.fmi_type, start_values={**spec.parameters, **task.parameters},
            input=input_table(task.inputs), output=list(spec.outputs), timeout=spec.timeout,
            model_description=self.description, fmu_instance=self.instance,
        )

    def run(self, task: RunTask) -> RunResult:
        """Simulate one node; FMU errors become a status, never an exception."""
        began = _time.perf_counter()
        unknown = sorted(set(task.parameters) - self.names) + sorted(set(task.inputs) - self.names)
        if unknown:  # a caller's mistake, not the FMU's: the instance stays in service
            return RunResult(task.index, FAILED, f"unknown variable(s) {', '.join(unknown)} in "
                             f"{Path(self.spec.fmu_path).name}", None, _time.perf_counter() - began)
        try:
            self._fresh_instance()
            self._needs_reset = True
            result = self._simulate(task)
        except FmuError:
            raise
        except Exception as exc:
            self._retire()  # an FMU in the error state is replaced, not trusted
            return RunResult(task.index, FAILED, _one_line(exc), None, _time.perf_counter() - began)
        status, message, outputs = self._collect(result, began)
        return RunResult(task.index, status, message, outputs, _time.perf_counter() - began)

    def _collect(self, result, began: float):
        times = np.asarray(result["time"], dtype=np.float64)
        end = self.grid[-1]
        if len(times) == 0 or times[-1] < end - _TIME_TOL * max(1.0, abs(end)):
            reached = times[-1] if len(times) else self.spec.start
            elapsed = _time.perf_counter() - began
            if self.spec.timeout is not None and elapsed > self.spec.timeout:
                return TIMEOUT, f"timeout after {elapsed:.3g} s at t={reached:.6g} (limit {self.spec.timeout} s)", None
            return FAILED, f"simulation stopped early at t={reached:.6g} (FMU requested termination)", None
        outputs = {name: sample_on_grid(times, result[name], self.grid) for name in self.spec.outputs}
        for name, values in outputs.items():
            bad = ~np.isfinite(values)
            if bad.any():
                first = int(np.argmax(bad))
                return (NONFINITE, f"output {name!r} is {values[first]} at t={self.grid[first]:.6g} "
                        f"({int(bad.sum())} non-finite values)", outputs)
        return OK, "", outputs

    def close(self) -> None:
        """Free the healthy instance and delete the extracted files (a loaded library stays mapped)."""
        self._free()
        for folder in ([self.folder] if self._own_folder else []) + self._folders:
            remove_extracted(folder)

    def __enter__(self) -> "FmuRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
