"""dask.distributed: a scheduler address (many machines) or a LocalCluster of N worker processes.

Each dask worker process keeps one runner per RunnerSpec in a module-level cache, so the FMU is
extracted and instantiated once per worker, as with the local processes. With a timeout, one task
is in flight per worker, which makes the submission time a fair start time: a run that overruns it
gets the status `timeout` and its worker is restarted through its nanny. Without a timeout two tasks
per worker are in flight, to hide the scheduler's round trip. A worker that dies makes its task fail
with KilledWorker, reported as `crashed` (our LocalCluster allows no silent rescheduling). Remote
workers must be able to import fmuq and read the FMU path. Unlike the local processes, a worker whose
FMU raised is not restarted (its runner replaces the instance): restarting from the client raced with
the tasks the scheduler was placing on it. If pythonfmu corrupted that worker's heap, it dies later, its
nanny starts a new one and the run in flight is reported `crashed` (and retried as configured).
"""

from __future__ import annotations

import hashlib
import logging
import pickle
import time
from collections.abc import Iterable
from typing import Any

from fmuq.execution.base import (Executor, OnResult, RunnerFactory, TaskFeed, available_cores,
                                 build_runner, default_runner, failure, run_guarded)
from fmuq.status import RunStatus

#: runner cache of this (worker) process: spec key -> [runner, startup error, runs so far]
_RUNNERS: dict[str, list[Any]] = {}


def _run_on_worker(key: str, spec: Any, factory: RunnerFactory, recycle_after: int | None,
                   task: Any) -> Any:
    """Executed on a dask worker: reuse this process's runner for `spec`, rebuilt every recycle_after runs."""
    entry = _RUNNERS.get(key)
    if entry is not None and recycle_after and entry[2] >= recycle_after:
        if entry[0] is not None:
            entry[0].close()
        entry = None
    if entry is None:
        runner, error = build_runner(factory, spec)
        entry = _RUNNERS[key] = [runner, error, 0]
    entry[2] += 1
    return run_guarded(entry[0], task, entry[1])


class DaskExecutor(Executor):
    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 timeout: float | None = None, retries: int = 0, recycle_after: int | None = 1000,
                 runner_factory: RunnerFactory = default_runner) -> None:
        self.workers = max(1, int(workers or available_cores()))
        self.scheduler = scheduler
        self.timeout = timeout if timeout and timeout > 0 else None
        self.retries = retries
        self.recycle_after = recycle_after
        self.runner_factory = runner_factory
        self._client = None
        self._cluster = None
        self.shares_filesystem = not scheduler  # a remote cluster cannot see our extraction folder

    @classmethod
    def from_spec(cls, spec: Any, runner_factory: RunnerFactory = default_runner) -> DaskExecutor:
        return cls(workers=getattr(spec, "workers", None), scheduler=getattr(spec, "scheduler", None),
                   timeout=getattr(spec, "timeout", None), retries=getattr(spec, "retries", 0) or 0,
                   recycle_after=getattr(spec, "recycle_after", 1000), runner_factory=runner_factory)

    def client(self):
        """Connect (or start the LocalCluster) on first use."""
        if self._client is None:
            import dask
            from distributed import Client, LocalCluster

            if self.scheduler:
                self._client = Client(self.scheduler)
            else:
                # no silent rescheduling of a task whose worker died; a task goes to a worker only
                # when a thread is free there, so "assigned to a worker" means "running"
                with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                                      "distributed.scheduler.worker-saturation": 1.0}):
                    self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                                 processes=True, dashboard_address=None,
                                                 silence_logs=logging.CRITICAL)
                self._client = Client(self._cluster)
        return self._client

    def map_runs(self, spec: Any, tasks: Iterable[Any], on_result: OnResult) -> None:
        from distributed import wait
        from distributed.client import FIRST_COMPLETED

        client = self.client()
        key = hashlib.sha256(pickle.dumps((spec, self.runner_factory))).hexdigest()
        # with a timeout, one task per worker keeps the submission time a fair start time; without,
        # a second one per worker hides the scheduler round trip
        per_worker = 1 if self.timeout else 2
        slots = per_worker * max(1, len(client.scheduler_info().get("workers", {})) or self.workers)
        feed = TaskFeed(tasks, self.retries)
        running: dict[Any, tuple[Any, float]] = {}  # future -> (task, submitted at)

        def submit() -> bool:
            task = feed.next()
            if task is None:
                return False
            future = client.submit(_run_on_worker, key, spec, self.runner_factory, self.recycle_after,
                                   task, pure=False, key=f"fmuq-run-{task.index}-{time.monotonic_ns()}")
            running[future] = (task, time.monotonic())
            return True

        while len(running) < slots and submit():
            pass
        while running:
            wait_for = None
            if self.timeout:
                oldest = min(t0 for _, t0 in running.values())
                wait_for = max(0.01, oldest + self.timeout - time.monotonic())
            try:
                done = wait(list(running), timeout=wait_for, return_when=FIRST_COMPLETED).done
            except TimeoutError:
                done = set()
            settled = [self._collect(future, *running.pop(future)) for future in done]
            settled += self._expire(client, running, feed.requeue)
            for result in settled:
                if (final := feed.settle(result)) is not None:
                    on_result(final)
            while len(running) < slots and submit():
                pass

    def _collect(self, future: Any, task: Any, submitted: float) -> Any:
        from distributed.scheduler import KilledWorker

        elapsed = time.monotonic() - submitted
        if future.status == "finished":
            return future.result()
        error = future.exception()
        if isinstance(error, KilledWorker):
            return failure(task.index, RunStatus.CRASHED, "dask worker process died during the run", elapsed)
        return failure(task.index, RunStatus.FAILED, f"{type(error).__name__}: {error}", elapsed)

    def _expire(self, client: Any, running: dict[Any, tuple[Any, float]], requeue: Any) -> list[Any]:
        """Time out overrunning runs: cancel them and restart the workers stuck in them."""
        if not self.timeout:
            return []
        now = time.monotonic()
        late = [f for f, (_, t0) in running.items() if now - t0 >= self.timeout and not f.done()]
        if not late:
            return []
        where = client.run_on_scheduler(_processing_on, keys=[f.key for f in running])
        for future in [f for f in late if where.get(f.key) is None]:
            running[future] = (running[future][0], now)  # still queued (e.g. workers restarting): not started
        late = [f for f in late if where.get(f.key) is not None]
        stuck = sorted({where[f.key] for f in late})
        results = []
        for future in late:
            task, t0 = running.pop(future)
            future.cancel()
            results.append(failure(task.index, RunStatus.TIMEOUT,
                                   f"no result after {self.timeout:g} s; dask worker restarted", now - t0))
        # runs queued on a worker we are about to restart go back to the feed, not counted as attempts
        for future in [f for f in running if where.get(f.key) in stuck]:
            task, _ = running.pop(future)
            future.cancel()
            requeue(task)
        if stuck:
            client.restart_workers(stuck, raise_for_error=False)
        return results

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None


def _processing_on(dask_scheduler: Any, keys: list[str]) -> dict[str, str | None]:
    """Runs on the scheduler: which worker is executing each task key."""
    out = {}
    for key in keys:
        state = dask_scheduler.tasks.get(key)
        out[key] = state.processing_on.address if state is not None and state.processing_on else None
    return out
