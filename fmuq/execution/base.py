"""The one interface every execution backend implements, and the helpers they share.

The orchestrator hands an executor a picklable RunnerSpec and an iterable of RunTasks and gets every
RunResult back through a callback, in completion order. Backends differ only in where runs happen;
retries, the non-finite check and failure results are the same code for all of them.
"""

from __future__ import annotations

import importlib
import math
import os
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from itertools import islice
from typing import Any, Protocol

import numpy as np

from fmuq.execution.capture import install as _capture
from fmuq.status import RETRYABLE, RunStatus

OnResult = Callable[[Any], None]


class Runner(Protocol):
    """What a worker needs from fmuq.fmu.FmuRunner: run one task, release the FMU at the end."""

    def run(self, task: Any) -> Any: ...

    def close(self) -> None: ...


RunnerFactory = Callable[[Any], Runner]


def default_runner(spec: Any) -> Runner:
    """Build the real runner for a spec: an FmuRunner for one FMU, a SystemRunner for a system of FMUs
    (one black box to every executor). Imported lazily: workers pay for fmpy, the parent need not."""
    from fmuq.fmu import FmuRunner, RunnerSpec

    if not isinstance(spec, RunnerSpec):
        from fmuq.system import SystemSpec, system_runner

        if isinstance(spec, SystemSpec):
            return system_runner(spec)
    return FmuRunner(spec)


RECYCLE_RUNS = 500      # [execution] recycle_after's default: replace a worker after this many runs (FMU runtimes leak)
RECYCLE_SHARE = 0.02    # ... unless runs are so short that its start-up would be more than this share of its life
RECYCLE_CAP = 20 * RECYCLE_RUNS
#: ... and, with that default, a process worker whose resident memory grew by more than this over its size after its
#: first block of runs is replaced too (an FMU that leaks per run would otherwise grow up to RECYCLE_CAP runs long)
RECYCLE_GROWTH = 512 * 2 ** 20


def recycling(spec: Any, missing: int) -> tuple[int | None, bool]:
    """(runs before a worker is replaced, whether recycle_limit lengthens them) from a spec's
    recycle_after: None (the study default) -> RECYCLE_RUNS, lengthened; a count is kept as it is; 0: never;
    a spec without the attribute: `missing`."""
    configured = getattr(spec, "recycle_after", missing)
    if configured is None:
        return RECYCLE_RUNS, True
    return (configured if configured > 0 else None), False


def recycle_limit(startup: float, run_time: float) -> int:
    """The default recycling: RECYCLE_RUNS, lengthened for short runs until a replacement's start-up is at
    most RECYCLE_SHARE of a worker's life (at most RECYCLE_CAP runs). Why: at 0.3 ms per run, 500 runs last
    0.15 s, and a worker's start-up of ~10-30 ms of CPU every 0.15 s took 10 % of the cores."""
    needed = startup / (RECYCLE_SHARE * max(run_time, 1e-7))
    return int(min(RECYCLE_CAP, max(RECYCLE_RUNS, math.ceil(needed))))


def available_cores() -> int:
    """Cores this process may use (affinity-aware), the default worker count."""
    if hasattr(os, "process_cpu_count"):
        return os.process_cpu_count() or 1
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0)) or 1
    return os.cpu_count() or 1


def failure(index: int, status: RunStatus, message: str, seconds: float = 0.0) -> Any:
    """A RunResult for a run that produced no usable outputs."""
    from fmuq.fmu import RunResult

    return RunResult(index=index, status=str(status), message=message, outputs=None, seconds=seconds)


def run_guarded(runner: Runner | None, task: Any, startup_error: str = "") -> Any:
    """Run one task, turning exceptions and non-finite outputs into statuses instead of raising.

    What the process prints meanwhile is captured (fmuq.execution.capture), never shown; a run that
    does not end ok keeps it: the tail in its message (room permitting), all of it in result.log."""
    t0 = time.perf_counter()
    if runner is None:
        return failure(task.index, RunStatus.FAILED, startup_error or "no FMU runner", 0.0)
    capture = _capture()  # (imported at the top: an import statement here costs ~3 us per run)
    capture.begin()
    try:
        result = runner.run(task)
    except Exception as exc:  # noqa: BLE001 - any FMU error fails this run only
        result = failure(task.index, RunStatus.FAILED, one_line(exc), time.perf_counter() - t0)
    finally:
        printed = capture.end()
    checked = getattr(runner, "checks_finite", False)  # the FMU runner sets non-finite statuses itself
    if str(result.status) == RunStatus.OK and result.outputs is not None and not checked:
        bad = [name for name, values in result.outputs.items()
               if not np.all(np.isfinite(np.asarray(values, dtype=float)))]
        if bad:  # a runner that did not check: the values are kept, as the FMU runner does
            result.status, result.message = str(RunStatus.NONFINITE), f"non-finite values in {', '.join(bad)}"
    if str(result.status) != RunStatus.OK and printed.strip():
        _keep_output(result, printed)
    return result


MESSAGE_BYTES = 240  # a stored message's width (fmuq.store)


def _keep_output(result: Any, printed: str) -> None:
    """Attach what the run printed: its last line(s) to the message if there is room, all to .log."""
    log = getattr(result, "log", "") or ""
    try:
        result.log = (log + ("\n" if log else "") + "[output]\n" + printed)[-8192:]
    except AttributeError:  # a runner's own result type without a log field
        pass
    tail = " ".join(printed.split())
    room = MESSAGE_BYTES - len(result.message.encode("utf-8")) - len("; output: ")
    if room >= 20:
        tail = tail if len(tail) <= room else "..." + tail[-(room - 3):]
        result.message = f"{result.message}; output: {tail}" if result.message else f"output: {tail}"


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def build_runner(factory: RunnerFactory, spec: Any) -> tuple[Runner | None, str]:
    """Build a worker's runner; a failure becomes the message of every run this worker gets, but for the
    study's extraction failing (StudyFolderError: raised, it stops the study, since no run could start)."""
    from fmuq.fmu.errors import StudyFolderError

    try:
        return factory(spec), ""
    except StudyFolderError:
        raise
    except Exception as exc:  # noqa: BLE001
        return None, f"could not start the FMU: {one_line(exc)}"


class TaskFeed:
    """Tasks in order, with failed runs put back in front while attempts remain (retries).

    Attempts are counted only when there are retries (without them every run is tried once)."""

    def __init__(self, tasks: Iterable[Any], retries: int = 0) -> None:
        self._tasks: Iterator[Any] = iter(tasks)
        self._again: deque[Any] = deque()
        self._attempts: dict[int, int] = {}
        self._originals: dict[int, Any] = {}
        self.retries = max(0, int(retries))

    def next(self) -> Any | None:
        """The next task to run, or None when there is nothing left."""
        task = self._again.popleft() if self._again else next(self._tasks, None)
        if task is not None and self.retries:
            self._attempts[task.index] = self._attempts.get(task.index, 0) + 1
            self._originals[task.index] = task
        return task

    def take(self, n: int) -> list[Any]:
        """Up to n next tasks (fewer only when nothing is left): next() n times, without retries at C speed."""
        if self.retries or self._again:
            out = []
            while len(out) < n and (task := self.next()) is not None:
                out.append(task)
            return out
        return list(islice(self._tasks, n))

    @property
    def has_retries(self) -> bool:
        return bool(self._again)

    def requeue(self, task: Any) -> None:
        """Put back a task that never really ran (its worker was restarted for another run's sake)."""
        if self.retries:
            self._attempts[task.index] = self._attempts.get(task.index, 1) - 1
        self._again.appendleft(task)

    def settle(self, result: Any) -> Any | None:
        """The final result, or None when its task was queued for another attempt (retries)."""
        if not self.retries:
            return result
        status, message = self._settle(result.index, str(result.status), result.message)
        if status is None:
            return None
        result.message = message
        return result

    def settle_block(self, block: Any) -> Any:
        """settle() for a RecordBlock (fmuq.records): the block of its final runs (maybe empty)."""
        if not self.retries:
            return block
        keep = []
        for row in range(len(block)):
            message = block.notes.get(row, ("", ""))[0]
            status, final = self._settle(int(block.index[row]), block.status(row), message)
            if status is not None:
                keep.append(row)
                if final != message:
                    block.restate(row, final)
        return block if len(keep) == len(block) else block.take(keep)

    def _settle(self, index: int, status: str, message: str) -> tuple[str | None, str]:
        """(status, message) of a final run, (None, message) when it was queued again."""
        attempts = self._attempts.get(index, 1)
        if RunStatus(status) in RETRYABLE and attempts <= self.retries:
            self._again.append(self._originals[index])
            return None, message
        self._originals.pop(index, None)
        self._attempts.pop(index, None)
        if attempts > 1 and status != RunStatus.OK:
            message = f"{message} (after {attempts} attempts)"
        return status, message


def block_sink(on_result: OnResult) -> tuple[Any, Callable[[Any], None]] | None:
    """(packer, block) when the callback also takes runs as RecordBlocks (the orchestrator's does: its
    `packer` turns RunResults into its store's records, `block` takes them); None for a plain callable."""
    packer, block = getattr(on_result, "packer", None), getattr(on_result, "block", None)
    return (packer, block) if packer is not None and callable(block) else None


def memory_finding(grown: list[float], limit_bytes: float = RECYCLE_GROWTH) -> list:
    """A "memory" finding (fmuq.findings.Finding) when the memory-growth guard replaced workers, given each one's
    growth and the guard's limit in bytes: the FMU (or its runtime) leaks, which the results do not show, but a longer study or
    another executor may run out of memory."""
    if not grown:
        return []
    from fmuq.findings import Finding

    most, limit = max(grown) / 2 ** 20, limit_bytes / 2 ** 20
    return [Finding("memory", f"the resident memory of {len(grown)} worker process(es) grew by more than "
                    f"{limit:.0f} MiB (up to {most:.0f} MiB), so each was ended after its runs and, while runs were "
                    "left, replaced: the FMU leaks memory; no run was lost",
                    "set [execution] recycle_after to recycle the workers sooner, and report the leak to the "
                    "FMU's vendor", value=most, limit=limit, extra={"workers": len(grown)})]


class Executor(ABC):
    """Runs tasks somewhere and reports each result once, with retries already applied."""

    shares_filesystem: bool = True  # workers see this machine's files (the FMU is extracted once for them)

    @abstractmethod
    def map_runs(self, spec: Any, tasks: Iterable[Any], on_result: OnResult) -> None:
        """Run every task; call on_result(RunResult) in the calling thread as each run settles."""

    def close(self) -> None:
        """Release workers or connections (idempotent)."""

    def findings(self) -> list:
        """What the backend saw happen to its workers that the user should hear of (fmuq.findings.Finding),
        e.g. workers replaced because their memory grew; [] by default."""
        return []

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_BACKENDS = {
    "serial": "fmuq.execution.serial:SerialExecutor",
    "processes": "fmuq.execution.processes:ProcessExecutor",
    "dask": "fmuq.execution.dask:DaskExecutor",
}


def warm_up(spec: Any) -> None:
    """Start now what the workers of the backend named by an ExecutionSpec will need (processes: the
    fork server and its imports), so that it overlaps the parent's own preparation; returns at once."""
    if (getattr(spec, "executor", "processes") or "processes") == "processes":
        from fmuq.execution.prestart import start

        start()


def get_executor(spec: Any, runner_factory: RunnerFactory = default_runner) -> Executor:
    """The executor named by an ExecutionSpec (executor, workers, timeout, retries, recycle_after, scheduler)."""
    name = getattr(spec, "executor", "processes") or "processes"
    target = _BACKENDS.get(name)
    if target is None:
        raise ValueError(f"unknown executor {name!r} (choose one of {', '.join(_BACKENDS)})")
    module, cls = target.split(":")
    return getattr(importlib.import_module(module), cls).from_spec(spec, runner_factory)
