"""Run a study's plan: skip what the checkpoint holds, execute the rest, store every result.

This is the only place that connects the study (what to run), an executor (where) and the store
(what is kept); it never looks at which executor it got.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np
import xarray as xr

from fmuq import signals
from fmuq.execution.base import Executor, RunnerFactory, default_runner, get_executor, warm_up
from fmuq.execution.progress import Progress
from fmuq.fmu.archive import remove_extracted
from fmuq.plan import Plan
from fmuq.status import RETRYABLE
from fmuq.store import ResultsStore, StoreMeta

if TYPE_CHECKING:  # pragma: no cover - the study and fmu packages are imported lazily at run time
    from fmuq.fmu import RunnerSpec, RunResult, RunTask
    from fmuq.study import Study

MAX_FAILURE_LINES = 5


def store_meta(study: Study) -> StoreMeta:
    """FMU identity and CF attributes (units, long_name) of the outputs, from the modelDescription."""
    from fmuq.fmu import inspect_fmu

    info = getattr(study, "fmu", None) or inspect_fmu(study.model.fmu)
    attrs: dict[str, dict[str, str]] = {}
    for name in study.outputs:
        variable = info.variables.get(name)
        entry = {"fmu_variable": name}
        if variable is not None and variable.unit:
            entry["units"] = variable.unit
        if variable is not None and variable.description:
            entry["long_name"] = variable.description
        attrs[name] = entry
    return StoreMeta(fmu_guid=info.guid, fmu_sha256=info.sha256, variable_attrs=attrs)


def write_run_log(results_dir: Path, index: int, status: str, message: str, log: str) -> None:
    """<results_dir>/logs/run_<index>.log: what the FMU logged and printed in a run that failed
    (the message holds only its tail)."""
    folder = Path(results_dir) / "logs"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"run_{index}.log").write_text(f"run {index}: {status}: {message}\n{log}\n", encoding="utf-8")
    except OSError:
        pass  # the message still holds the tail; a log that cannot be written loses no run


class _Tasks:
    """The pending runs as RunTasks, realised lazily (input tables can be large), with a length.

    A study whose uncertain quantities are all parameters also offers them as `columns` (names, one row
    of values per plan row): the physical values the checkpoint stores, so a run's parameters are its
    stored physical values bit for bit, and an executor may send a block of runs as one array."""

    def __init__(self, study: Study, plan: Plan, indices: list[int]) -> None:
        self.study, self.plan, self.indices = study, plan, indices
        self.columns = _parameter_columns(study, plan)

    def __len__(self) -> int:
        return len(self.indices)

    def __iter__(self) -> Iterator[RunTask]:
        from fmuq.fmu import RunTask

        if self.columns is not None:
            names, values = self.columns
            for i in self.indices:
                yield RunTask(index=i, parameters=dict(zip(names, values[i].tolist())), inputs={})
            return
        for i in self.indices:
            inputs = self.study.realise(self.plan.germ[i])
            yield RunTask(index=i, parameters=dict(inputs.parameters), inputs=dict(inputs.inputs))


def _parameter_columns(study: Study, plan: Plan) -> tuple[list[str], np.ndarray] | None:
    """(FMU variable names, (runs, names) values) when every node is parameters only (no input tables),
    else None. The values are study.physical_values, the same arrays the checkpoint's `physical` holds."""
    if study.inputs or any(u.kind != "parameter" or u.kl is not None for u in study.uncertain):
        return None
    names = [u.variable for u in study.uncertain]
    if len(set(names)) != len(names) or list(study.germ_names) != [u.name for u in study.uncertain]:
        return None
    physical = study.physical_values(plan.germ)
    values = np.stack([np.asarray(physical[u.name], dtype=np.float64) for u in study.uncertain], axis=1) \
        if names else np.zeros((plan.runs, 0))
    if not np.isfinite(values).all():  # a value only realise() knows how to make
        return None
    return names, values


class _Sink:
    """Where settled runs go: the store, the progress bar, the failure lines and logs. Called with one
    RunResult, or given a RecordBlock (block(); a process executor's workers pack them with `packer`)."""

    def __init__(self, study: Study, store: ResultsStore, bar: Progress, began: float) -> None:
        self.study, self.store, self.bar, self.began = study, store, bar, began
        self.packer = store.packer()
        self.failures: list[str] = []
        self.first_result = float("nan")  # seconds from the study's start to the first settled run
        self.prepare_results = False  # start results.nc's fixed part (store.prepare_results) once the runs go

    def __call__(self, result: RunResult) -> None:
        self._first()
        self.store.append(result)
        self._report(str(result.status), result.index, result.message, getattr(result, "log", ""))
        signals.check()  # a safe point: this run is stored (Ctrl-C, SIGTERM under the CLI)

    def block(self, block) -> None:
        self._first()
        self.store.append_block(block)
        if block.all_ok():
            self.bar.update("ok", len(block))
        else:
            for row in range(len(block)):
                message, log = block.notes.get(row, ("", ""))
                self._report(block.status(row), int(block.index[row]), message, log)
        signals.check()

    def runs_started(self) -> None:
        """The runs are under way: every worker has its first tasks or is still loading its FMU (a process
        executor says so; else the first result does). Now results.nc's fixed part is started, while this thread
        only waits. Not before: the preparation's thread holds the GIL in HDF5 for milliseconds, which delayed
        the first tasks of workers started ahead by 10-15 ms (the wheel loader); not later: then the storing of
        the first blocks waited for it."""
        if self.prepare_results:
            self.store.prepare_results()  # (once: the store starts it only once)

    def _first(self) -> None:
        if math.isnan(self.first_result):  # nothing settled yet
            self.first_result = time.perf_counter() - self.began
            self.runs_started()

    def _report(self, status: str, index: int, message: str, log: str) -> None:
        self.bar.update(status)
        if status != "ok" and len(self.failures) < MAX_FAILURE_LINES:
            self.failures.append(f"run {index}: {status}: {message}")
        if status != "ok" and log:
            write_run_log(self.study.results_dir, index, status, message, log)


class _Extraction:
    """The FMU extracted once for every local worker of this study (the preflight's and the runs', not
    remote dask workers, which cannot see this file system): each worker then only loads the library.
    The folder is named here and made by the first runner that needs it (fmuq.fmu.archive.extract_shared):
    a worker started early, not this process, pays for the extraction. Removed by close()."""

    def __init__(self, study: Study) -> None:
        self.study = study
        self.folder: Path | None = None

    def local(self) -> RunnerSpec:
        from fmuq.fmu import tempdirs

        runner_spec = self.study.runner_spec()
        if not hasattr(runner_spec, "extracted"):
            return runner_spec
        if self.folder is None:  # (owned by this process: swept by a later study if this one is killed)
            self.folder = tempdirs.make() / "fmu"
        return dataclasses.replace(runner_spec, extracted=self.folder)

    def for_backend(self, backend: Executor) -> RunnerSpec:
        return self.local() if backend.shares_filesystem else self.study.runner_spec()

    def close(self) -> None:
        if self.folder is not None:
            remove_extracted(self.folder.parent)
            self.folder = None


def _execution(study: Study, workers: int | None, executor: str | Executor | None):
    """The study's [execution] table with run_study's overrides."""
    spec = study.execution
    if workers is not None:
        spec = dataclasses.replace(spec, workers=workers)
    if isinstance(executor, str):
        spec = dataclasses.replace(spec, executor=executor)
    return spec


@dataclasses.dataclass
class StartedWorkers:
    """Process workers started for a study before run_study needs them (start_workers), with the FMU's
    extraction they load from; run_study(started=) takes both over and ends them. close() ends them if the
    study never runs (an error, a stop)."""

    backend: Executor
    extraction: _Extraction

    def close(self) -> None:
        self.backend.close()
        self.extraction.close()


def start_workers(study: Study, runs: int | None = None, workers: int | None = None,
                  executor: str | None = None,
                  runner_factory: RunnerFactory = default_runner) -> StartedWorkers | None:
    """Start the study's process workers now (None for another executor): each is forked and loads the FMU
    while the caller goes on preparing (designing the plan, opening the store, the preflight). Why: their
    start-up then overlaps the parent's preparation instead of following it (fmuq run: once the study is
    loaded). `workers` and `executor` as for run_study, which must get the same; `runs`: no more workers
    than that."""
    spec = _execution(study, workers, executor)
    if (spec.executor or "processes") != "processes":
        return None
    warm_up(spec)
    backend = get_executor(spec, runner_factory)
    extraction = _Extraction(study)
    try:
        backend.start(extraction.local(), runs)
    except BaseException:
        backend.close()
        extraction.close()
        raise
    return StartedWorkers(backend, extraction)


def run_study(study: Study, plan: Plan, fresh: bool = False, progress: bool = True,
              workers: int | None = None, executor: str | Executor | None = None,
              runner_factory: RunnerFactory = default_runner,
              timings: dict | None = None, preflight: bool = False,
              retry_failed: bool = False, started: StartedWorkers | None = None) -> xr.Dataset:
    """Evaluate every run of `plan` not yet stored and return the results dataset (also on disk).

    `workers` and `executor` (a backend name or an Executor instance) override the study's
    [execution] table; `fresh` discards stored results instead of resuming them; `retry_failed` runs again
    the stored runs that failed, timed out or crashed (RETRYABLE; the new record wins). A `timings` dict
    receives wall/storage/first_result seconds and the number of runs evaluated (for benchmarks).
    `preflight` (what `fmuq run` and fmuq.run do) first checks instance reuse and the model's numerical
    error on the nominal node (fmuq.preflight, stored for a resume) and applies the reuse verdict.
    `started`: the workers start_workers() started for this study (with the same workers and executor): the
    runs use them, and this call ends them.
    """
    began = time.perf_counter()
    try:
        if list(plan.germ_names) != list(study.germ_names):
            raise ValueError(f"the plan's germs {plan.germ_names} are not the study's {study.germ_names}")
        spec = _execution(study, workers, executor)
        if not isinstance(executor, Executor):
            warm_up(spec)  # worker start-up (imports) overlaps what follows
        from fmuq.study.resources import check_resources
        check_resources(study, plan.runs)  # a writable folder, memory and disk for every run: before the first
        store = ResultsStore(study.results_dir, study, plan, study.times, meta=store_meta(study),
                             fresh=fresh, block_size=getattr(spec, "block_size", None))
    except BaseException:
        if started is not None:
            started.close()
        raise
    extraction = started.extraction if started is not None else _Extraction(study)
    results = None
    try:
        reuse, attrs = None, {}
        if preflight:
            from fmuq.preflight import ensure_preflight
            reuse = ensure_preflight(study, fresh=fresh, runner_factory=runner_factory, progress=progress,
                                     execution=spec, runner_spec=extraction.local).reuse
        pending = store.pending(RETRYABLE if retry_failed else ())
        bar = Progress(plan.runs, done=plan.runs - len(pending), enabled=progress)
        sink = _Sink(study, store, bar, began)
        if pending:
            backend = (executor if isinstance(executor, Executor) else
                       started.backend if started is not None else get_executor(spec, runner_factory))
            from fmuq.execution.serial import SerialExecutor
            # runs elsewhere: results.nc's fixed part is written in the background once they have begun
            # (_Sink.runs_started; no netCDF on this thread until finalise)
            sink.prepare_results = not isinstance(backend, SerialExecutor)
            runner_spec = extraction.for_backend(backend)
            if reuse is not None:
                runner_spec = dataclasses.replace(runner_spec, reuse=reuse)
            try:
                backend.map_runs(runner_spec, _Tasks(study, plan, pending), sink)
            finally:
                found = backend.findings()
                if backend is not executor:
                    backend.close()
                extraction.close()
            if found:
                from fmuq import findings
                findings.store(attrs, found)
        results = store.finalise(attrs)
        failures = sink.failures
        if bar.failures > len(failures):
            failures.append(f"... and {bar.failures - len(failures)} more (see the status variable)")
        bar.close(failures)
        return results
    finally:
        if started is not None:
            started.backend.close()  # (nothing was pending: never used)
        extraction.close()
        store.close()
        if timings is not None and results is not None:  # the wall up to the return, the closing included
            timings.update(wall=time.perf_counter() - began, storage=store.seconds_writing,
                           runs=len(pending), first_result=sink.first_result)
