"""dask.distributed: a scheduler address (many machines) or a LocalCluster of N worker processes.

Isolation is per run, as with the local processes, because each dask worker holds at most one of our
tasks, pinned to it (execution/dask_pool.py): the task a worker holds is the run it executes. Before
its first run a worker builds its runner in a warm-up task (the FMU extracted and instantiated once
per worker process), so the clock of a run, started when it is submitted, measures that run alone.
A run that overruns `timeout` gets `timeout` and its worker is killed; a worker that dies during a
run (abort, segfault) gets that run `crashed`; a worker whose FMU raised (pythonfmu may have corrupted
its heap) is retired after its result. Each nanny starts a new worker process, which warms up and
takes the next runs; nothing else was on the old one, so nothing else is lost or rerun. A study always
ends: when no worker is left for `worker_wait` seconds, our own LocalCluster is rebuilt (twice at
most), and then, or with a scheduler address at once, the runs not done are recorded `crashed` with
the reason (resume with --retry-failed once the cluster is back). A remote cluster needs no shared file
system: the FMUs travel to its workers by content (execution/fmu_cache.py).
"""

from __future__ import annotations

import hashlib
import pickle
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from fmuq.execution.base import (Executor, OnResult, RunnerFactory, TaskFeed, available_cores,
                                 default_runner, failure, one_line, recycling)
from fmuq.execution.dask_pool import LIVE, Slot, WorkerPool, run_one, warm_up
from fmuq.execution.fmu_cache import fingerprints
from fmuq.signals import interruptible
from fmuq.status import RunStatus

STARTUP_TIMEOUT = 300.0  # seconds a worker's warm-up (import fmpy, open the FMU) may take
WORKER_WAIT = 180.0      # seconds without any worker before the cluster is rebuilt or the study ends
KILL_GRACE = 30.0        # seconds a killed worker may stay registered before the scheduler drops it
REBUILDS = 2             # LocalCluster rebuilds before giving up
MAX_START_FAILURES = 3   # warm-ups in a row whose worker died: no worker can load the FMU
POLL = 0.25              # seconds between looks at the scheduler's worker list


class DaskClusterError(ValueError):
    """The cluster cannot run the study (one line, for the CLI); exit code 75: try again later."""

    exit_code = 75


class DaskExecutor(Executor):
    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 timeout: float | None = None, retries: int = 0, recycle_after: int | None = 1000,
                 runner_factory: RunnerFactory = default_runner, worker_wait: float = WORKER_WAIT) -> None:
        self.workers = max(1, int(workers or available_cores()))
        self.scheduler = scheduler
        self.timeout = timeout if timeout and timeout > 0 else None
        self.retries = retries
        self.recycle_after = recycle_after if recycle_after and recycle_after > 0 else None
        self.runner_factory = runner_factory
        self.worker_wait = worker_wait
        self.shares_filesystem = not scheduler  # a remote cluster cannot see our extraction folder
        self.pool = WorkerPool(self.workers, scheduler)
        #: what happened, for tests and the notes: runs submitted, runs put back (never ran), workers
        #: killed (timeouts, retired), LocalCluster rebuilds, warm-ups, FMU files sent to workers
        self.events = {"runs": 0, "requeued": 0, "killed": 0, "rebuilt": 0, "warmed": 0, "shipped": 0}

    @classmethod
    def from_spec(cls, spec: Any, runner_factory: RunnerFactory = default_runner) -> DaskExecutor:
        return cls(workers=getattr(spec, "workers", None), scheduler=getattr(spec, "scheduler", None),
                   timeout=getattr(spec, "timeout", None), retries=getattr(spec, "retries", 0) or 0,
                   recycle_after=recycling(spec, 1000)[0], runner_factory=runner_factory)

    def client(self) -> Any:
        """Connect (or start the LocalCluster) on first use."""
        return self.pool.connect()

    def map_runs(self, spec: Any, tasks: Iterable[Any], on_result: OnResult) -> None:
        self.pool.connect()
        self._spec = spec
        self._key = hashlib.sha256(pickle.dumps((spec, self.runner_factory))).hexdigest()
        self._feed = TaskFeed(tasks, self.retries)
        self._held: Any = None
        self._on_result = on_result
        self._start_failures = 0
        self._alone_since: float | None = None
        # a remote cluster sees none of our files: the FMUs travel by content (execution/fmu_cache.py)
        self._shas = None if self.shares_filesystem else fingerprints(spec)
        rebuilds = 0
        last_look = 0.0
        while True:
            now = time.monotonic()
            if now - last_look >= POLL or not self.pool.in_state("idle", "busy", "warming"):
                self._lost(self.pool.refresh())
                last_look = now
            for slot in self.pool.in_state("new"):
                self._warm(slot)
            for slot in self.pool.in_state("idle"):
                if (task := self._take()) is None:
                    break
                self.pool.submit(slot, run_one, self._key, task, state="busy", task=task)
                self.events["runs"] += 1
            busy = self.pool.in_state("busy", "warming")
            if not self.pool.in_state("busy") and not self._more():
                return
            self._wait([slot.future for slot in busy])
            for slot in busy:
                if slot.future is not None and slot.future.done():
                    self._finished(slot)
            self._overruns()
            if self._watchdog():
                if self.pool.local and rebuilds < REBUILDS:
                    rebuilds += 1
                    self.events["rebuilt"] += 1
                    self._requeue_running()
                    self.pool.rebuild()
                    self._alone_since = None
                else:
                    self._give_up()
                    return

    # -- the feed --------------------------------------------------------------------------------

    def _take(self) -> Any | None:
        task, self._held = (self._held if self._held is not None else self._feed.next()), None
        return task

    def _more(self) -> bool:
        if self._held is None:
            self._held = self._feed.next()
        return self._held is not None

    def _settle(self, result: Any) -> None:
        if (final := self._feed.settle(result)) is not None:
            self._on_result(final)

    # -- events ----------------------------------------------------------------------------------

    def _wait(self, futures: list[Any]) -> None:
        from distributed import wait
        from distributed.client import FIRST_COMPLETED

        deadline = POLL
        if self.timeout:
            for slot in self.pool.in_state("busy"):
                deadline = min(deadline, max(0.0, slot.since + self.timeout - time.monotonic()))
        with interruptible():  # Ctrl-C / SIGTERM end this wait at once (fmuq.signals)
            if not futures:
                time.sleep(deadline)
                return
            try:
                wait(futures, timeout=max(0.01, deadline), return_when=FIRST_COMPLETED)
            except TimeoutError:
                pass

    def _finished(self, slot: Slot) -> None:
        """A warm-up or a run came back (or failed)."""
        from distributed.scheduler import KilledWorker

        future, task, warming = slot.future, slot.task, slot.state == "warming"
        elapsed = time.monotonic() - slot.since
        slot.future = slot.task = None
        if future.status == "finished":
            if warming:
                info = future.result()
                if "missing" in info:
                    self._send_fmus(slot, info["missing"])
                    return
                slot.pid, slot.host, slot.runs, slot.rebuild = info["pid"], info["host"], 0, False
                slot.payload = None  # the worker has its copies: the sent bytes can go
                slot.state = "idle"
                self._start_failures = 0
                self.events["warmed"] += 1
                return
            result, tainted = future.result()
            slot.runs += 1
            self._settle(result)
            if tainted:
                self._kill(slot)  # nothing else is on it: retiring it loses nothing
            elif self.recycle_after and slot.runs >= self.recycle_after:
                slot.state, slot.rebuild = "new", True
            else:
                slot.state = "idle"
            return
        error = future.exception() if future.status == "error" else None
        died = isinstance(error, KilledWorker)
        if died:
            slot.state, slot.since = "leaving", time.monotonic()
        if warming:
            if died:
                self._start_failed("a dask worker died while loading the FMU")
                return
            raise DaskClusterError(f"a dask worker ({slot.address}) could not prepare the runs: "
                                   f"{one_line(error) if error else future.status}; does it have fmuq "
                                   "installed, and the same Python packages?")
        if died:
            self._settle(failure(task.index, RunStatus.CRASHED, "dask worker process died during the run",
                                 elapsed))
        elif error is None:  # cancelled under us (the scheduler dropped it): it never ran
            self._requeue(task)
            slot.state = "idle"
        else:
            self._settle(failure(task.index, RunStatus.FAILED, one_line(error), elapsed))
            slot.state = "idle"

    def _warm(self, slot: Slot) -> None:
        self.pool.submit(slot, warm_up, self._key, self._spec, self.runner_factory, slot.rebuild, self._shas,
                         slot.payload, state="warming")

    def _send_fmus(self, slot: Slot, missing: list[str]) -> None:
        """A remote worker lacks some FMUs: send their bytes to it (once) and warm it up again."""
        if slot.payload is not None:
            raise DaskClusterError(f"the dask worker {slot.address} did not keep the FMUs sent to it (sha256 "
                                   f"{', '.join(m[:12] for m in missing)}); is its cache folder writable? "
                                   "(FMUQ_CACHE, else ~/.cache/fmuq/fmus)")
        paths = {sha: path for path, sha in self._shas.items()}
        data = {sha: Path(paths[sha]).read_bytes() for sha in missing}
        slot.payload = self.pool.client.scatter(data, workers=[slot.address], hash=False)
        self.events["shipped"] += len(missing)
        self._warm(slot)

    def _lost(self, vanished: list[Slot]) -> None:
        """Workers that left the scheduler: a run they held crashed (unless its result is in)."""
        for slot in vanished:
            if slot.future is not None and slot.future.done():
                self._finished(slot)  # its answer (result or KilledWorker) arrived first
            elif slot.state == "busy":
                slot.future.cancel()
                self._settle(failure(slot.task.index, RunStatus.CRASHED,
                                     "dask worker process died during the run", time.monotonic() - slot.since))
            elif slot.state == "warming":
                slot.future.cancel()
                self._start_failed("a dask worker died while loading the FMU")

    def _overruns(self) -> None:
        now = time.monotonic()
        for slot in list(self.pool.slots.values()):
            if slot.state == "busy" and self.timeout and now - slot.since >= self.timeout:
                task = slot.task
                self._kill(slot)
                self._settle(failure(task.index, RunStatus.TIMEOUT,
                                     f"no result after {self.timeout:g} s; dask worker killed", now - slot.since))
            elif slot.state == "warming" and now - slot.since >= STARTUP_TIMEOUT:
                self._kill(slot)
                self._start_failed(f"a dask worker did not load the FMU within {STARTUP_TIMEOUT:g} s")
            elif slot.state == "leaving" and now - slot.since >= KILL_GRACE:
                self.pool.forget(slot)

    def _kill(self, slot: Slot) -> None:
        self.events["killed"] += 1
        self.pool.kill(slot)

    def _start_failed(self, message: str) -> None:
        self._start_failures += 1
        if self._start_failures >= MAX_START_FAILURES:
            from fmuq.execution.worker_process import WorkerStartError

            raise WorkerStartError(f"{self._start_failures} dask workers in a row died while loading the FMU "
                                   f"({message}); try --executor serial --debug to see why")

    def _requeue(self, task: Any) -> None:
        self.events["requeued"] += 1
        if self._held is not None:
            self._feed.requeue(self._held)
            self._held = None
        self._feed.requeue(task)

    # -- the watchdog ----------------------------------------------------------------------------

    def _watchdog(self) -> bool:
        """True when no worker has been alive for worker_wait seconds (or the scheduler is gone)."""
        alive = self.pool.connected() and bool(self.pool.in_state(*LIVE))
        if alive:
            self._alone_since = None
            return False
        if self._alone_since is None:
            self._alone_since = time.monotonic()
        return time.monotonic() - self._alone_since >= self.worker_wait

    def _requeue_running(self) -> None:
        for slot in self.pool.in_state("busy"):
            self._requeue(slot.task)

    def _give_up(self) -> None:
        """No worker came back: every run not done is recorded `crashed`, saying why."""
        where = f"the dask scheduler {self.scheduler}" if self.scheduler else "the dask LocalCluster"
        message = (f"not run: {where} had no worker for {self.worker_wait:g} s; run again with "
                   "--retry-failed once it has workers")
        for slot in self.pool.in_state("busy"):
            self._on_result(failure(slot.task.index, RunStatus.CRASHED, message))
            slot.task = None
        while (task := self._take()) is not None:
            self._on_result(failure(task.index, RunStatus.CRASHED, message))

    def close(self) -> None:
        self.pool.close()
