"""Run one FMU many times in one process: extract once, instantiate once, reset() between runs.

FmuRunner is the facade the executors use (its contract is in docs/ARCHITECTURE.md: failures,
tainted, retire, timeouts, non-finite values). The simulation itself is a driver's: the lean drivers
(fmuq.fmu.drivers_cs / drivers_me, the default) run FMPy's own co-simulation and model-exchange loops
on the reused instance without FMPy's per-run set-up; driver = "fmpy" calls fmpy.simulate_fmu with the
pre-instantiated instance (the reference the lean drivers are tested against).
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import sharedLibraryExtension
from fmpy.model_description import read_model_description
from fmpy.simulation import instantiate_fmu

from .archive import extract_fmu, extract_shared, remove_extracted
from .drivers_cs import StartValueError
from .errors import FmuError
from .inputs import input_table
from .log import FmuLog
from .model import host_binary_folders, open_fmu, read_description
from fmuq.status import RunStatus

OK, FAILED, TIMEOUT, NONFINITE = (s.value for s in (RunStatus.OK, RunStatus.FAILED, RunStatus.TIMEOUT, RunStatus.NONFINITE))
_TIME_TOL = 1e-9
REUSE_MODES = ("reset", "reinstantiate")
DRIVERS = ("lean", "fmpy")
MESSAGE_LIMIT = 240  # the width of a stored message (fmuq.store)
#: the log categories (FMI's suggested names, used by OpenModelica and pythonfmu) turned on per instance
PROBLEM_CATEGORIES = ("logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal")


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
    timeout: float | None = None  # soft, checked between steps; executors enforce the hard one
    extracted: Path | None = None  # the study's one extraction (shared, read-only): the first runner makes it
    communication_step: float | None = None  # CoSimulation: doStep size (None: output_interval); sampled on the grid
    reuse: str = "reset"  # "reset": one instance, reset() between runs | "reinstantiate": a fresh instance per run
    driver: str = "lean"  # "lean": fmuq's drivers on FMPy's FMI classes | "fmpy": fmpy.simulate_fmu per run

    def __post_init__(self) -> None:
        if self.reuse not in REUSE_MODES:
            raise FmuError(f"reuse {self.reuse!r} unknown; valid: {', '.join(REUSE_MODES)}")
        if self.communication_step is not None and not self.communication_step > 0:
            raise FmuError(f"communication_step must be > 0, got {self.communication_step}")
        if self.driver not in DRIVERS:
            raise FmuError(f"driver {self.driver!r} unknown; valid: {', '.join(DRIVERS)}")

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
    """The outcome of one run; outputs are on output_grid(spec) (None when the run produced nothing).

    log: for a run that did not end ok, what the FMU logged and the process printed during the run
    (bounded; the message holds its tail)."""

    index: int
    status: str
    message: str
    outputs: dict[str, np.ndarray] | None
    seconds: float
    log: str = ""


def output_grid(start: float, stop: float, interval: float) -> np.ndarray:
    """The common time grid of all runs: start + k * interval, up to stop inclusive (within 1e-9)."""
    n = int(np.floor((stop - start) / interval + 1e-9)) + 1
    return start + np.arange(n) * interval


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


def make_driver(spec: RunnerSpec, description, grid: np.ndarray):
    """The driver named by spec.driver for spec.fmi_type (imported lazily: a worker loads one)."""
    if spec.driver == "fmpy":
        from .driver_fmpy import FmpyDriver

        return FmpyDriver(spec, description, grid)
    if spec.fmi_type == "CoSimulation":
        from .drivers_cs import CoSimulationDriver

        return CoSimulationDriver(spec, description, grid)
    from .drivers_me import ModelExchangeDriver

    return ModelExchangeDriver(spec, description, grid)


def _extracted_description(spec: RunnerSpec):
    """The model description read from the folder the study extracted (and checked) once, if it declares
    spec.fmi_type and holds its binary for this machine; else None (open_fmu then checks the archive).

    Why: a worker starts every recycle_after runs, and open_fmu's archive CRC pass, its SHA-256 and a
    second XML parse cost ~25 ms of CPU each time, against ~0.5 ms per short co-simulation run."""
    folder = spec.extracted
    if folder is None or not Path(folder).is_dir():
        return None
    try:
        md = read_model_description(str(folder), validate=False)
    except Exception:  # noqa: BLE001 - open_fmu reports what is wrong
        return None
    kind = md.coSimulation if spec.fmi_type == "CoSimulation" else md.modelExchange
    if kind is None or md.fmiVersion.startswith("1"):
        return None
    binaries = Path(folder) / "binaries"
    library = kind.modelIdentifier + sharedLibraryExtension
    if not any((binaries / platform / library).is_file() for platform in host_binary_folders(md.fmiVersion)):
        return None
    return md


class FmuRunner:
    """One FMU instance for many runs (one per worker process; not thread-safe)."""

    checks_finite = True  # run() gives non-finite outputs their status itself (run_guarded need not look)

    def __init__(self, spec: RunnerSpec):
        self.spec = spec
        if spec.extracted is not None and not Path(spec.extracted).is_dir() and Path(spec.extracted).parent.is_dir():
            extract_shared(spec.fmu_path, Path(spec.extracted))  # the study's folder: the first runner fills it
        self.description = _extracted_description(spec)
        if self.description is None:  # not extracted for us, or not runnable here: open_fmu says why
            info = open_fmu(spec.fmu_path)
            if spec.fmi_type not in info.interfaces:
                raise FmuError(f"{spec.fmu_path}: the FMU has no {spec.fmi_type} interface "
                               f"(it has: {', '.join(info.interfaces)})")
            self.description = read_description(spec.fmu_path)
        self.names = {v.name for v in self.description.modelVariables}
        self._known: set[tuple[str, ...]] = set()  # sets of names already found in the FMU (a study repeats one)
        self.grid = output_grid(spec.start, spec.stop, spec.output_interval)
        try:
            self.driver = make_driver(spec, self.description, self.grid)
        except ValueError as exc:
            raise FmuError(f"{spec.fmu_path}: {exc}") from None
        if spec.extracted is not None and Path(spec.extracted).is_dir():
            self.folder = Path(spec.extracted)  # extracted once per study; the study removes it
            self._own_folder = False
        else:
            self.folder = extract_fmu(spec.fmu_path, checked=True)  # open_fmu just checked the archive
            self._own_folder = True
        self.instance = None
        self._bound = None  # the instance the driver's FMI functions belong to
        self._retired: list = []  # instances that failed: never called again (see _retire)
        self._folders: list[Path] = []  # their extraction folders, deleted on close
        self.tainted = False  # an FMU raised in this process: executors should replace the worker soon
        self._needs_reset = False
        self.log = FmuLog()
        self._instantiate()

    def _instantiate(self) -> None:
        v3 = self.description.fmiVersion.startswith("3")
        try:
            self.instance = instantiate_fmu(str(self.folder), self.description, self.spec.fmi_type,
                                            logger=self.log.fmi3 if v3 else self.log.fmi2)
        except Exception as exc:
            raise FmuError(f"{self.spec.fmu_path}: cannot instantiate the FMU: {_one_line(exc)}"
                           + self._log_suffix()) from None
        self._needs_reset = False
        self._log_problems()

    def _log_problems(self) -> None:
        """Ask the FMU to log its warnings and errors (only those categories: full debug logging costs
        more than the run), so that a failing call's reason reaches the run's message."""
        declared = {c.name for c in self.description.logCategories}
        wanted = [name for name in PROBLEM_CATEGORIES if name in declared]
        if wanted:
            try:
                self.instance.setDebugLogging(True, wanted)
            except Exception:  # noqa: BLE001 - an FMU that cannot log says less, nothing more
                pass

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
                lifecycle = getattr(self.driver, "lifecycle", None)  # a lean driver's raw fmi2Reset / fmi3Reset
                if lifecycle is not None and self._bound is self.instance:
                    lifecycle("Reset")
                else:
                    self.instance.reset()
                self._needs_reset = False
                return
            except Exception:
                self._retire()
        if self.instance is None:
            self._instantiate()

    def _log_suffix(self, room: int = MESSAGE_LIMIT) -> str:
        return f"; FMU log: {self.log.tail(max(40, room - 11))}" if self.log.lines else ""

    def run(self, task: RunTask) -> RunResult:
        """Simulate one node; FMU errors become a status, never an exception."""
        began = _time.perf_counter()
        names = (*task.parameters, *task.inputs)
        if names not in self._known:
            unknown = sorted(set(task.parameters) - self.names) + sorted(set(task.inputs) - self.names)
            if unknown:  # a caller's mistake, not the FMU's: the instance stays in service
                return RunResult(task.index, FAILED, f"unknown variable(s) {', '.join(unknown)} in "
                                 f"{Path(self.spec.fmu_path).name}", None, _time.perf_counter() - began)
            self._known.add(names)
        self.log.clear()
        try:
            self._fresh_instance()
            self._needs_reset = True
            if self.instance is not self._bound:
                self.driver.bind(self.instance)
                self._bound = self.instance
            fixed = self.spec.parameters
            times, columns = self.driver.simulate(self.instance, {**fixed, **task.parameters} if fixed
                                                  else task.parameters, input_table(task.inputs))
        except FmuError:
            raise
        except StartValueError as exc:  # nothing reached the FMU
            return RunResult(task.index, FAILED, str(exc), None, _time.perf_counter() - began)
        except Exception as exc:
            self._retire()  # an FMU in the error state is replaced, not trusted
            text = _one_line(exc)
            return RunResult(task.index, FAILED, text + self._log_suffix(MESSAGE_LIMIT - len(text)), None,
                             _time.perf_counter() - began, log=self.log.text())
        status, message, outputs = self._collect(times, columns, began)
        log = self.log.text() if status != OK else ""
        if log:
            message += self._log_suffix(MESSAGE_LIMIT - len(message))
        return RunResult(task.index, status, message, outputs, _time.perf_counter() - began, log=log)

    def _collect(self, times: np.ndarray, columns: dict[str, np.ndarray], began: float):
        end = self.grid[-1]
        if len(times) == 0 or times[-1] < end - _TIME_TOL * max(1.0, abs(end)):
            reached = times[-1] if len(times) else self.spec.start
            elapsed = _time.perf_counter() - began
            if self.spec.timeout is not None and elapsed > self.spec.timeout:
                return TIMEOUT, f"timeout after {elapsed:.3g} s at t={reached:.6g} (limit {self.spec.timeout} s)", None
            return FAILED, f"simulation stopped early at t={reached:.6g} (FMU requested termination)", None
        if len(times) == len(self.grid) and (times == self.grid).all():
            outputs = columns  # every sample is a grid point (the usual case): nothing to interpolate
        else:
            outputs = {name: sample_on_grid(times, columns[name], self.grid) for name in self.spec.outputs}
        for name, values in outputs.items():
            if np.isfinite(values).all():
                continue
            bad = ~np.isfinite(values)
            if bad.any():
                first = int(np.argmax(bad))
                return (NONFINITE, f"output {name!r} is {values[first]} at t={self.grid[first]:.6g} "
                        f"({int(bad.sum())} non-finite values)", outputs)
        return OK, "", outputs

    def close(self) -> None:
        """Free the healthy instance and delete the extracted files (a loaded library stays mapped)."""
        close = getattr(self.driver, "close", None)
        if close is not None:
            close()
        self._free()
        for folder in ([self.folder] if self._own_folder else []) + self._folders:
            remove_extracted(folder)

    def __enter__(self) -> "FmuRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
