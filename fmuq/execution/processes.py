"""Local worker processes (spawn), one reused FMU runner each, isolated from the study.

The parent keeps up to two tasks per worker in its pipe (the next one waits while the current one
runs, so a worker never idles for the parent's round trip) and waits on pipes and process sentinels
together: a worker that dies (abort, segfault) is noticed at once, one that overruns the timeout is
killed. Either way the run it was executing alone gets a status, the task queued behind it goes back
to the feed, and a new worker takes the slot. Workers are retired after `recycle_after` runs because
FMU runtimes leak; the successor is started ahead of time.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from multiprocessing.reduction import ForkingPickler
from typing import Any

from fmuq.execution.base import (Executor, OnResult, RunnerFactory, TaskFeed, available_cores,
                                 build_runner, default_runner, failure, run_guarded)
from fmuq.status import RunStatus

STARTUP_TIMEOUT = 300.0  # seconds a fresh worker may take to import fmpy and open the FMU
IN_FLIGHT = 2            # tasks per worker pipe: the running one and the next
PREFETCH_BYTES = 32768   # a queued task must fit the pipe buffer, or a hung worker would block the parent
MAX_START_FAILURES = 3   # workers dying in a row before they are ready: give up


class WorkerStartError(ValueError):
    """No worker process survives loading the FMU (one line, for the CLI)."""


RETIRE = "retire"  # a worker's last message when its runner is tainted


def _die_with_parent(parent_pid: int) -> None:
    """Linux: have the kernel kill this worker when the parent dies (even by SIGKILL), so a hung FMU
    does not outlive an interrupted study. Elsewhere workers notice the closed pipe after their run."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001 - not Linux (no prctl, or no libc by that name)
        return
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def _worker_main(conn: Connection, spec: Any, factory: RunnerFactory, parent_pid: int) -> None:
    """Worker loop: build ONE runner, say ready, then answer tasks until told to stop (None)."""
    _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's business
    runner, error = build_runner(factory, spec)
    conn.send("ready")
    try:
        while (task := conn.recv()) is not None:
            conn.send(run_guarded(runner, task, error))
            if getattr(runner, "tainted", False):
                # an FMU that raised may have corrupted this process's heap (pythonfmu does): say so and
                # leave without any clean-up; the parent requeues what is still in the pipe
                conn.send(RETIRE)
                os._exit(0)
    except (EOFError, OSError):
        pass  # parent went away
    finally:
        if runner is not None:
            runner.close()


@dataclass(eq=False)
class _Worker:
    process: Any
    conn: Connection
    started_at: float
    ready: bool = False
    queue: deque = field(default_factory=deque)  # tasks sent and not answered; queue[0] is running
    head_since: float = 0.0                       # when queue[0] started (its timeout counts from here)
    runs: int = 0
    successor: _Worker | None = None  # spawned ahead of recycling, so no slot waits for a start-up

    @property
    def busy(self) -> bool:
        return bool(self.queue) or not self.ready

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(5)
        self.conn.close()
        if self.successor is not None:
            self.successor.kill()
            self.successor = None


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
        self._feed: TaskFeed | None = None
        self._exhausted = False
        self._start_failures = 0
        self._startup = 1.0   # seconds from spawn to ready (measured), to time the successors
        self._run_time = 0.01  # running mean of a run's duration
        #: worker processes started so far (first ones, successors and replacements)
        self.started = 0

    @classmethod
    def from_spec(cls, spec: Any, runner_factory: RunnerFactory = default_runner) -> ProcessExecutor:
        return cls(workers=getattr(spec, "workers", None), timeout=getattr(spec, "timeout", None),
                   retries=getattr(spec, "retries", 0) or 0,
                   recycle_after=getattr(spec, "recycle_after", 1000), runner_factory=runner_factory)

    # -- worker lifecycle ----------------------------------------------------------------------

    def _spawn(self, spec: Any) -> _Worker:
        parent, child = self._ctx.Pipe()
        process = self._ctx.Process(target=_worker_main,
                                    args=(child, spec, self.runner_factory, os.getpid()),
                                    daemon=True, name="fmuq-worker")
        process.start()
        child.close()
        self.started += 1
        return _Worker(process, parent, started_at=time.monotonic())

    def _replace(self, worker: _Worker, spec: Any, graceful: bool = False) -> _Worker:
        """Put the successor (or a new process) in this worker's slot and end the old one; tasks
        still queued in the old one go back to the feed (they never ran)."""
        fresh, worker.successor = worker.successor, None
        if fresh is None or not fresh.process.is_alive():
            if fresh is not None:
                fresh.kill()
            fresh = self._spawn(spec)
        self._pool[self._pool.index(worker)] = fresh
        while worker.queue:
            self._feed.requeue(worker.queue.pop())
            self._exhausted = False
        if graceful:
            try:
                worker.conn.send(None)
                worker.process.join(10)
            except OSError:
                pass
        worker.kill()
        self._top_up(fresh)
        return fresh

    def _lead(self) -> int:
        """How many runs before its end a recycled worker's successor must start to be ready in time."""
        return int(self._startup / max(self._run_time, 1e-4)) + 2

    def _top_up(self, worker: _Worker) -> None:
        """Keep IN_FLIGHT tasks in a ready worker's pipe (only one if the task is large or the worker
        is about to be recycled)."""
        while worker.ready and len(worker.queue) < IN_FLIGHT and not self._exhausted:
            if worker.queue and self.recycle_after and worker.runs + len(worker.queue) >= self.recycle_after:
                return
            task = self._feed.next()
            if task is None:
                self._exhausted = True
                return
            data = ForkingPickler.dumps(task)
            if worker.queue and len(data) > PREFETCH_BYTES:
                self._feed.requeue(task)
                return
            if not worker.queue:
                worker.head_since = time.monotonic()
            worker.queue.append(task)
            try:
                worker.conn.send_bytes(data)
            except OSError:
                return  # died meanwhile: its sentinel reports the running task as crashed

    # -- the loop ------------------------------------------------------------------------------

    def map_runs(self, spec: Any, tasks: Iterable[Any], on_result: OnResult) -> None:
        self._feed = feed = TaskFeed(tasks, self.retries)
        self._exhausted = False
        count = max(1, min(self.workers, len(tasks))) if hasattr(tasks, "__len__") else self.workers
        self._pool = [self._spawn(spec) for _ in range(count)]
        try:
            while not (self._exhausted and not any(w.queue for w in self._pool)):
                busy = [w for w in self._pool if w.busy]
                waiting = [w.successor for w in self._pool if w.successor and not w.successor.ready]
                now = time.monotonic()
                deadlines = [w.head_since + self.timeout for w in busy if w.queue and self.timeout]
                deadlines += [w.started_at + STARTUP_TIMEOUT for w in busy + waiting if not w.ready]
                wait_for = max(0.0, min(deadlines) - now) if deadlines else None
                ready = set(wait([w.conn for w in busy + waiting]
                                 + [w.process.sentinel for w in busy], wait_for))
                for owner in self._pool:
                    successor = owner.successor
                    if successor in waiting and successor.conn in ready and not self._hello(successor):
                        successor.kill()  # died while starting: the next result spawns another
                        owner.successor = None
                        self._died_starting(_death_message(successor.process.exitcode))
                for worker in busy:
                    for result in self._service(worker, ready, spec):
                        if (final := feed.settle(result)) is not None:
                            on_result(final)
                if self._exhausted and feed.has_retries:
                    self._exhausted = False  # a retry was queued after the feed ran dry
                for worker in self._pool:
                    self._top_up(worker)
        finally:
            self.close()

    def _hello(self, worker: _Worker) -> bool:
        """Read a fresh worker's 'ready' (False if it died instead; its sentinel tells the rest)."""
        try:
            worker.conn.recv()
        except (EOFError, OSError):
            return False
        worker.ready = True
        self._startup = time.monotonic() - worker.started_at
        self._start_failures = 0
        return True

    def _died_starting(self, message: str) -> None:
        """A worker died before it was ready; several in a row mean no worker can load the FMU."""
        self._start_failures += 1
        if self._start_failures >= MAX_START_FAILURES:
            raise WorkerStartError(f"{self._start_failures} worker processes in a row died while loading "
                                   f"the FMU ({message}); try --executor serial --debug to see why")

    def _service(self, worker: _Worker, ready: set, spec: Any) -> list[Any]:
        """Handle whatever happened to one worker; return the results it produced (0 or 1)."""
        if worker.conn in ready and not worker.ready:
            if self._hello(worker):
                self._top_up(worker)
                return []
        elif worker.conn in ready:
            try:
                result = worker.conn.recv()
            except (EOFError, OSError):
                result = None
            if isinstance(result, str) and result == RETIRE:
                self._replace(worker, spec)
                return []
            if result is not None:
                worker.queue.popleft()
                worker.head_since = time.monotonic()  # the queued task starts now
                worker.runs += 1
                self._run_time += (float(result.seconds) - self._run_time) / min(worker.runs, 20)
                if self.recycle_after and worker.runs >= self.recycle_after:
                    self._replace(worker, spec, graceful=True)
                else:
                    self._top_up(worker)  # the next task goes out before the parent stores this result
                    if (self.recycle_after and worker.successor is None and worker.queue
                            and worker.runs >= self.recycle_after - self._lead()):
                        worker.successor = self._spawn(spec)
                return [result]
        if worker.process.sentinel in ready or worker.conn in ready:
            task = worker.queue.popleft() if worker.queue else None
            worker.process.join(1)
            message = _death_message(worker.process.exitcode)
            if not worker.ready:
                self._died_starting(message)
            self._replace(worker, spec)
            if task is None:
                return []
            return [failure(task.index, RunStatus.CRASHED, message, time.monotonic() - worker.head_since)]
        now = time.monotonic()
        if worker.queue and self.timeout and now - worker.head_since >= self.timeout:
            task = worker.queue.popleft()
            self._replace(worker, spec)
            return [failure(task.index, RunStatus.TIMEOUT,
                            f"no result after {self.timeout:g} s; worker killed", now - worker.head_since)]
        if not worker.ready and now - worker.started_at >= STARTUP_TIMEOUT:
            raise RuntimeError(f"a worker process did not start within {STARTUP_TIMEOUT:g} s")
        return []

    def close(self) -> None:
        for worker in self._pool:
            try:
                if worker.process.is_alive() and worker.ready and not worker.queue:
                    worker.conn.send(None)
                    worker.process.join(5)
            except OSError:
                pass
            worker.kill()
        self._pool = []
