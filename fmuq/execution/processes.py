"""Local worker processes (spawn), one reused FMU runner each, isolated from the study.

The parent keeps one task in flight per worker over a pipe and waits on pipes and process sentinels
together, so a worker that dies (abort, segfault) is noticed at once, and one that overruns the
timeout is killed. Either way that run alone gets a status and the worker is replaced. Workers are
retired after `recycle_after` runs because FMU runtimes leak.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import time
from collections.abc import Iterable
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from fmuq.execution.base import (Executor, OnResult, RunnerFactory, TaskFeed, available_cores,
                                 build_runner, default_runner, failure, run_guarded)
from fmuq.execution.status import RunStatus

STARTUP_TIMEOUT = 300.0  # seconds a fresh worker may take to import fmpy and open the FMU


def _worker_main(conn: Connection, spec: Any, factory: RunnerFactory) -> None:
    """Worker loop: build ONE runner, say ready, then answer tasks until told to stop (None)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's business
    runner, error = build_runner(factory, spec)
    conn.send("ready")
    try:
        while (task := conn.recv()) is not None:
            conn.send(run_guarded(runner, task, error))
    except (EOFError, OSError):
        pass  # parent went away
    finally:
        if runner is not None:
            runner.close()


@dataclass
class _Worker:
    process: Any
    conn: Connection
    ready: bool = False
    task: Any = None
    sent_at: float = 0.0
    started_at: float = 0.0
    runs: int = 0

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(5)
        self.conn.close()


def _death_message(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            return f"worker process killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"worker process killed by signal {-exitcode}"
    return f"worker process exited with code {exitcode}"


class ProcessExecutor(Executor):
    def __init__(self, workers: int | None = None, timeout: float | None = None, retries: int = 0,
                 recycle_after: int | None = 1000,
                 runner_factory: RunnerFactory = default_runner) -> None:
        self.workers = max(1, int(workers or available_cores()))
        self.timeout = timeout if timeout and timeout > 0 else None
        self.retries = retries
        self.recycle_after = recycle_after if recycle_after and recycle_after > 0 else None
        self.runner_factory = runner_factory
        self._ctx = mp.get_context("spawn")
        self._pool: list[_Worker] = []
        #: worker processes started so far (first ones + replacements), for tests and reports
        self.started = 0

    @classmethod
    def from_spec(cls, spec: Any, runner_factory: RunnerFactory = default_runner) -> ProcessExecutor:
        return cls(workers=getattr(spec, "workers", None), timeout=getattr(spec, "timeout", None),
                   retries=getattr(spec, "retries", 0) or 0,
                   recycle_after=getattr(spec, "recycle_after", 1000), runner_factory=runner_factory)

    def _spawn(self, spec: Any) -> _Worker:
        parent, child = self._ctx.Pipe()
        process = self._ctx.Process(target=_worker_main, args=(child, spec, self.runner_factory),
                                    daemon=True, name="fmuq-worker")
        process.start()
        child.close()
        self.started += 1
        return _Worker(process, parent, started_at=time.monotonic())

    def _replace(self, worker: _Worker, spec: Any, graceful: bool = False) -> _Worker:
        if graceful:
            try:
                worker.conn.send(None)
                worker.process.join(10)
            except OSError:
                pass
        worker.kill()
        fresh = self._spawn(spec)
        self._pool[self._pool.index(worker)] = fresh
        return fresh

    def map_runs(self, spec: Any, tasks: Iterable[Any], on_result: OnResult) -> None:
        feed = TaskFeed(tasks, self.retries)
        count = max(1, min(self.workers, len(tasks))) if hasattr(tasks, "__len__") else self.workers
        self._pool = [self._spawn(spec) for _ in range(count)]
        exhausted = False

        def assign(worker: _Worker) -> None:
            nonlocal exhausted
            task = None if exhausted else feed.next()
            if task is None:
                exhausted = True
                worker.task = None
                return
            worker.task, worker.sent_at = task, time.monotonic()
            try:
                worker.conn.send(task)
            except OSError:
                pass  # died meanwhile: its sentinel reports the task as crashed

        try:
            while True:
                busy = [w for w in self._pool if w.task is not None or not w.ready]
                if exhausted and not any(w.task is not None for w in self._pool):
                    break
                now = time.monotonic()
                deadlines = [w.sent_at + self.timeout for w in busy if w.task is not None and self.timeout]
                deadlines += [w.started_at + STARTUP_TIMEOUT for w in busy if not w.ready]
                wait_for = max(0.0, min(deadlines) - now) if deadlines else None
                waitables = [w.conn for w in busy] + [w.process.sentinel for w in busy]
                ready = set(wait(waitables, wait_for))
                for worker in list(busy):
                    settled = self._service(worker, ready, spec, assign)
                    for result in settled:
                        if (final := feed.settle(result)) is not None:
                            on_result(final)
                    # a retry may have been queued after the feed ran dry
                    if exhausted and feed._again:
                        exhausted = False
                    idle = [w for w in self._pool if w.ready and w.task is None]
                    for w in idle:
                        if not exhausted:
                            assign(w)
        finally:
            self.close()

    def _service(self, worker: _Worker, ready: set, spec: Any, assign) -> list[Any]:
        """Handle whatever happened to one worker; return the results it produced (0 or 1)."""
        if worker.conn in ready:
            try:
                message = worker.conn.recv()
            except (EOFError, OSError):
                message = None
            if message == "ready":
                worker.ready = True
                assign(worker)
                return []
            if message is not None:
                worker.task = None
                worker.runs += 1
                if self.recycle_after and worker.runs >= self.recycle_after:
                    self._replace(worker, spec, graceful=True)
                else:
                    assign(worker)  # next task goes out before the parent stores this result
                return [message]
        if worker.process.sentinel in ready or worker.conn in ready:
            task = worker.task
            worker.process.join(1)
            message = _death_message(worker.process.exitcode)
            self._replace(worker, spec)
            if task is None:
                return []
            return [failure(task.index, RunStatus.CRASHED, message, time.monotonic() - worker.sent_at)]
        now = time.monotonic()
        if worker.task is not None and self.timeout and now - worker.sent_at >= self.timeout:
            task = worker.task
            self._replace(worker, spec)
            return [failure(task.index, RunStatus.TIMEOUT,
                            f"no result after {self.timeout:g} s; worker killed", now - worker.sent_at)]
        if not worker.ready and now - worker.started_at >= STARTUP_TIMEOUT:
            raise RuntimeError(f"a worker process did not start within {STARTUP_TIMEOUT:g} s")
        return []

    def close(self) -> None:
        for worker in self._pool:
            try:
                if worker.process.is_alive() and worker.ready and worker.task is None:
                    worker.conn.send(None)
                    worker.process.join(5)
            except OSError:
                pass
            worker.kill()
        self._pool = []
