"""Local worker processes (spawn), one reused FMU runner each, isolated from the study.

Tasks travel to a worker and results back in blocks: a block holds about BLOCK_SECONDS of runs (from
the measured run time; smaller near the end of the study, so that the workers finish together), a
worker has at most two blocks (the running one and the next; only the running one once no more runs
are left than workers, so that the last runs go to idle workers), and it sends
the results of a block as one message (outputs stacked in one array) when the block ends. So the
parent handles a few dozen messages per second instead of one per run, and a worker never waits
for the parent's round trip. Each worker publishes in shared memory which run it executes and since
when, so failure isolation stays per run: a worker that dies (abort, segfault) is noticed through
its process sentinel and the run it was executing gets `crashed`; one whose run overruns `timeout`
(counted from that run's start) is killed and that run gets `timeout`; the other tasks of its blocks
(done but unsent, or not started) go back to the feed, not counted as attempts, and a new worker
takes the slot. Workers are retired after `recycle_after` runs because FMU runtimes leak; the
successor is started ahead of time.

Start-up: on Linux workers are forked from multiprocessing's fork server, a clean process (not a fork
of the study's) that imported numpy, FMPy and fmuq's worker modules once (PRELOAD); a new worker then
only loads the FMU, so recycling every few hundred sub-millisecond runs and replacing crashed workers
cost milliseconds instead of an interpreter start each. `fmuq run` starts that server before its own
imports (fmuq.execution.prestart), run_study's warm_up() at the latest, so its imports overlap the parent's.
A worker takes the parent's current environment and working directory (the server's are from its start).
Elsewhere workers are spawned. A worker does not import the study's main
module (the spawn default) unless the runner factory lives there: a script's imports (matplotlib,
xarray ...) are not the worker's start-up.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from multiprocessing.connection import wait
from multiprocessing.reduction import ForkingPickler
from typing import Any

from fmuq.execution.base import (RECYCLE_GROWTH, Executor, OnResult, RunnerFactory, TaskFeed, available_cores,
                                 block_sink, default_runner, failure, memory_finding, recycle_limit,
                                 recycling)
from fmuq.execution.blocks import PlannedTasks, ResultBlock, TaskBlock, unpack
from fmuq.execution.local_workers import Worker as _Worker
from fmuq.execution.local_workers import death_message as _death_message
from fmuq.execution.local_workers import Leaving, WorkersAhead, spawn
from fmuq.execution.prestart import context
from fmuq.execution.worker_process import RETIRE, Configure, WorkerStartError
from fmuq.records import RecordBlock
from fmuq.signals import interruptible
from fmuq.status import RunStatus

STARTUP_TIMEOUT = 300.0  # seconds a fresh worker may take to import fmpy and open the FMU
BLOCK_SECONDS = 0.05     # runs per block: about this much work (never fewer than 1, never above MAX_BLOCK)
MAX_BLOCK = 256
PREFETCH_BYTES = 32768   # a queued block must fit the pipe buffer, or a hung worker would block the parent
MAX_START_FAILURES = 3   # workers dying in a row before they are ready: give up


class ProcessExecutor(Executor):
    def __init__(self, workers: int | None = None, timeout: float | None = None, retries: int = 0,
                 recycle_after: int | None = 1000, recycle_auto: bool = False,
                 runner_factory: RunnerFactory = default_runner) -> None:
        self.workers = max(1, int(workers or available_cores()))
        self.timeout = timeout if timeout and timeout > 0 else None
        self.retries = retries
        self.recycle_after = recycle_after if recycle_after and recycle_after > 0 else None
        self._recycle_auto = recycle_auto and self.recycle_after is not None  # lengthened for short runs
        self.runner_factory = runner_factory
        self._ctx = context()
        self._pool: list[_Worker] = []
        self._leaving = Leaving()  # workers told to leave (_let_go), awaited by close()
        self._ahead = WorkersAhead()  # started before map_runs (start())
        self._feed: TaskFeed | None = None
        self._exhausted = False
        self._start_failures = 0
        self._startup = 1.0   # seconds from spawn to ready (measured), to time the successors
        self._run_time = BLOCK_SECONDS  # running mean of a run's duration (unknown: one run per block at first)
        self._results = 0
        self._total: int | None = None  # tasks of this map_runs, when known
        self._packer: Any = None        # the receiver's RecordPacker (workers send RecordBlocks), or None
        self._columns: tuple[list[str], Any] | None = None  # tasks as parameter columns (TaskBlocks), or None
        self._result_bytes = 1 << 16    # the largest results message a worker can send without waiting (_spawn)
        self._bytes_per_run = 0.0       # of the results messages so far
        #: the growth (bytes) of each worker retired by the memory-growth guard (_grown), for findings()
        self.grown: list[float] = []
        #: worker processes started so far (first ones, successors and replacements)
        self.started = 0

    @classmethod
    def from_spec(cls, spec: Any, runner_factory: RunnerFactory = default_runner) -> ProcessExecutor:
        return cls(workers=getattr(spec, "workers", None), timeout=getattr(spec, "timeout", None),
                   retries=getattr(spec, "retries", 0) or 0,
                   recycle_after=recycling(spec, 1000)[0], recycle_auto=recycling(spec, 1000)[1],
                   runner_factory=runner_factory)

    # -- worker lifecycle ----------------------------------------------------------------------

    def _spawn(self, spec: Any) -> _Worker:
        worker, self._result_bytes = spawn(self._ctx, spec, self.runner_factory, self._packer)
        self.started += 1
        return worker

    def start(self, spec: Any, runs: int | None = None) -> None:
        """Fork the workers now, before map_runs (for at most `runs` runs), on a thread (a fork waits for the
        server's preload): each loads the FMU for `spec` while the caller prepares, one per core it leaves free
        at a time (WorkersAhead). map_runs uses them (a
        different spec rebuilds their runner); close() ends them if it never comes. Returns at once."""
        count = max(1, min(self.workers, runs)) if runs is not None else self.workers
        self._ahead.start(lambda: self._spawn(spec), count, at_once=available_cores() - 1)

    def _adopt(self, spec: Any, count: int) -> list[_Worker]:
        """The pool of a map_runs: the workers started ahead (up to `count`), told its spec and packer before
        their first block, and new ones for the rest."""
        pool = []
        for worker in self._ahead.take():
            if len(pool) < count and worker.process.is_alive():
                try:
                    worker.conn.send(Configure(spec, self._packer))
                    pool.append(worker)
                    continue
                except OSError:
                    pass
            worker.kill()
        return pool + [self._spawn(spec) for _ in range(count - len(pool))]

    def _requeue_all(self, worker: _Worker) -> None:
        while worker.queue:
            self._feed.requeue(worker.queue.pop())
            self._exhausted = False

    def _replace(self, worker: _Worker, spec: Any, graceful: bool = False) -> _Worker:
        """Put the successor (or a new process) in this worker's slot and end the old one; tasks
        still queued in the old one go back to the feed (they never ran, or their results were lost)."""
        fresh, worker.successor = worker.successor, None
        if fresh is None or not fresh.process.is_alive():
            if fresh is not None:
                fresh.kill()
            fresh = self._spawn(spec)
        self._pool[self._pool.index(worker)] = fresh
        self._requeue_all(worker)
        if graceful:
            self._let_go(worker)
        else:
            worker.kill()
        self._top_up(fresh)
        return fresh

    def _let_go(self, worker: _Worker) -> None:
        """Ask a worker that has nothing queued to leave, without waiting for it (local_workers.Leaving)."""
        if worker.successor is not None:
            worker.successor.kill()
            worker.successor = None
        self._leaving.add(worker)

    def _lead(self) -> int:
        """How many runs before its end a recycled worker's successor must start to be ready in time."""
        return int(self._startup / max(self._run_time, 1e-4)) + 2

    def _block_size(self) -> int:
        size = int(BLOCK_SECONDS / max(self._run_time, 1e-6))
        if self._bytes_per_run:  # a worker never waits for the parent to read its results (blocks.send_buffer)
            size = min(size, int(self._result_bytes / self._bytes_per_run))
        if self._total is not None:  # the last blocks shrink: no worker idles while another ends a long queue
            left = self._total - self._results - sum(len(w.queue) for w in self._pool)
            size = min(size, left // (2 * len(self._pool) or 1))
        return max(1, min(MAX_BLOCK, size))

    def _top_up(self, worker: _Worker) -> None:
        """Keep two blocks in a ready worker's pipe: the running one and the next (a queued one only
        if it is small, never past the worker's recycling point, and not at the study's end: _prefetch_pays)."""
        size = self._block_size()
        while worker.ready and not worker.retiring and len(worker.queue) < 2 * size and not self._exhausted:
            if worker.queue and not self._prefetch_pays():
                return
            room = size
            if self.recycle_after:
                room = min(room, self.recycle_after - worker.runs - len(worker.queue))
                if room <= 0:
                    return
            block = self._feed.take(room)
            if len(block) < room:
                self._exhausted = True
            if not block:
                return
            data = self._message(block)
            while worker.queue and len(data) > PREFETCH_BYTES and len(block) > 1:
                keep = len(block) // 2
                for task in reversed(block[keep:]):
                    self._feed.requeue(task)
                self._exhausted = False
                block = block[:keep]
                data = self._message(block)
            if worker.queue and len(data) > PREFETCH_BYTES:
                self._feed.requeue(block[0])
                self._exhausted = False
                return
            worker.queue.extend(block)
            try:
                worker.conn.send_bytes(data)
            except OSError:
                return  # died meanwhile: its sentinel reports the running task as crashed

    def _prefetch_pays(self) -> bool:
        """A block queued behind the running one saves its worker the parent's round trip (well under 1 ms),
        but it cannot move to another worker. At the study's end, once no more runs are left than workers, a
        queued run would wait in one worker's pipe while another idles (15 runs of 0.15 s on 2 workers: a whole
        run), so then the runs go to idle workers only."""
        left = self._left()
        return left is None or left > len(self._pool)

    def _message(self, block: list[Any]) -> bytes:
        """A block of tasks as the worker receives it (parameter columns travel as one array)."""
        if self._columns is not None:  # the feed holds Planned runs only (map_runs)
            return ForkingPickler.dumps(TaskBlock.of(block, *self._columns))
        return ForkingPickler.dumps(block)

    # -- the loop ------------------------------------------------------------------------------

    def map_runs(self, spec: Any, tasks: Iterable[Any], on_result: OnResult) -> None:
        """Run every task. A receiver that takes RecordBlocks (block_sink) gets each worker's block as
        one; tasks that offer parameter `columns` (and their `indices`) travel as TaskBlocks. A receiver
        with runs_started() is called once, the first time the parent would only wait (_only_waiting): every
        worker has its first tasks or is still loading its FMU."""
        sink = block_sink(on_result)
        self._packer = sink[0] if sink is not None else None
        self._columns = getattr(tasks, "columns", None)
        if self._columns is not None:
            tasks = PlannedTasks(tasks)
        self._feed = feed = TaskFeed(tasks, self.retries)
        self._exhausted = False
        self._total = len(tasks) if hasattr(tasks, "__len__") else None
        self._results = 0
        count = max(1, min(self.workers, self._total)) if self._total is not None else self.workers
        self._pool = self._adopt(spec, count)
        begun = getattr(on_result, "runs_started", None)  # told once every worker has its first tasks
        try:
            while not (self._exhausted and not any(w.queue for w in self._pool)):
                if begun is not None and self._only_waiting():
                    begun()  # the parent would only wait now: the receiver's own work delays no task
                    begun = None
                busy = [w for w in self._pool if w.busy]
                waiting = [w.successor for w in self._pool if w.successor and not w.successor.ready]
                now = time.monotonic()
                deadlines = []
                if self.timeout:
                    for w in busy:
                        began = w.progress[1]
                        deadlines.append((began if began > 0 else now) + self.timeout)
                deadlines += [w.started_at + STARTUP_TIMEOUT for w in busy + waiting if not w.ready]
                wait_for = max(0.0, min(deadlines) - now) if deadlines else None
                with interruptible():  # Ctrl-C / SIGTERM end this wait at once (fmuq.signals)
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
                        if isinstance(result, RecordBlock):
                            if len(final := feed.settle_block(result)):
                                sink[1](final)
                        elif (final := feed.settle(result)) is not None:
                            on_result(final)
                if self._exhausted and feed.has_retries:
                    self._exhausted = False  # a retry was queued after the feed ran dry
                for worker in self._pool:
                    self._top_up(worker)
        except BaseException:
            self.close()
            raise
        self.close()  # the workers are asked to leave together and awaited (local_workers.Leaving)

    def _only_waiting(self) -> bool:
        """Has every worker its tasks, or is it still loading (no 'ready' waiting to be read), or are all tasks
        out? Then the parent has nothing to hand out until a worker answers."""
        return self._exhausted or all(w.queue or (not w.ready and not w.conn.poll()) for w in self._pool)

    def _hello(self, worker: _Worker) -> bool:
        """Read a fresh worker's 'ready' (False if it died instead; its sentinel tells the rest)."""
        try:
            kind, loaded = worker.conn.recv()  # ("ready", when its FMU was loaded) | ("unstartable", why)
        except (EOFError, OSError):
            return False
        if kind != "ready":  # the study's extraction failed: no worker could run anything
            raise WorkerStartError(loaded)
        worker.ready = True
        self._startup = loaded - worker.started_at
        self._start_failures = 0
        return True

    def _died_starting(self, message: str) -> None:
        """A worker died before it was ready; several in a row mean no worker can load the FMU."""
        self._start_failures += 1
        if self._start_failures >= MAX_START_FAILURES:
            raise WorkerStartError(f"{self._start_failures} worker processes in a row died while loading "
                                   f"the FMU ({message}); try --executor serial --debug to see why")

    def _received(self, worker: _Worker, indices: list[int], seconds: list[float], spec: Any) -> None:
        """Book a block of results: they answer the first tasks of the worker's queue, in order."""
        queue, n = worker.queue, len(indices)
        answered = [queue.popleft().index for _ in range(n)]
        assert answered == indices, (answered, indices)
        # the running mean of the last ~50 run times, applied once for the block's mean
        keep = (1.0 - 1.0 / min(self._results + n, 50)) ** n if self._results + n > 1 else 0.0
        self._run_time = keep * self._run_time + (1.0 - keep) * sum(seconds) / max(n, 1)
        if self._recycle_auto:  # the default recycling, lengthened while runs are short (base.recycle_limit)
            self.recycle_after = recycle_limit(self._startup, self._run_time)
        self._results += n
        worker.runs += n
        worker.retiring = worker.retiring or self._grown(worker)
        if (self.recycle_after and worker.runs >= self.recycle_after) or (worker.retiring and not worker.queue):
            if worker.successor is None and not worker.queue and not self.retries and self._left() == 0:
                self._pool.remove(worker)  # nothing left to hand out: the slot ends with its worker
                self._exhausted = True
                self._let_go(worker)
                return
            self._replace(worker, spec, graceful=True)
            return
        self._top_up(worker)  # the next block goes out before the parent stores these results
        if (self.recycle_after and worker.successor is None and worker.queue
                and (worker.retiring or worker.runs + len(worker.queue) >= self.recycle_after - self._lead())
                and self._beyond_room()):
            worker.successor = self._spawn(spec)

    def _grown(self, worker: _Worker) -> bool:
        """The memory-growth guard of the default recycling: has this worker's resident size grown by more than
        RECYCLE_GROWTH since its first block (which sets the base)? A count the study gives is kept as it is."""
        resident = worker.progress[2]
        if not self._recycle_auto or resident <= 0.0:
            return False
        if not worker.resident_base:
            worker.resident_base = resident
            return False
        if resident - worker.resident_base <= RECYCLE_GROWTH:
            return False
        self.grown.append(resident - worker.resident_base)
        return True

    def findings(self) -> list:
        return memory_finding(self.grown, RECYCLE_GROWTH)

    def _beyond_room(self) -> bool:
        """Whether some runs not handed out yet find no room in the workers running now before they are
        recycled: only then is a successor started ahead (one that would get no run costs a worker's
        start-up, ~10 ms of CPU taken from the running workers)."""
        left = self._left()
        room = sum((0 if w.retiring else max(0, self.recycle_after - w.runs - len(w.queue)))
                   + (self.recycle_after if w.successor else 0) for w in self._pool)  # a successor started already takes a whole lifetime
        return left is None or left > room

    def _left(self) -> int | None:
        """Runs not handed out yet (None when unknown: an open-ended feed, or retries may add runs)."""
        if self._exhausted:
            return 0 if not self.retries else None
        if self._total is None or self.retries:
            return None
        return self._total - self._results - sum(len(w.queue) for w in self._pool)

    def _service(self, worker: _Worker, ready: set, spec: Any) -> list[Any]:
        """Handle whatever happened to one worker; return the results it produced."""
        if worker.conn in ready and not worker.ready:
            if self._hello(worker):
                self._top_up(worker)
                return []
        elif worker.conn in ready:
            try:
                message = worker.conn.recv_bytes()
            except (EOFError, OSError):
                message = None
            if message is not None:
                block = ForkingPickler.loads(message)
                if isinstance(block, str) and block == RETIRE:
                    self._replace(worker, spec)
                    return []
                n = len(block.results) if isinstance(block, ResultBlock) else len(block)
                if n:  # what a run adds to a results message (_block_size)
                    self._bytes_per_run = len(message) / n
                if isinstance(block, ResultBlock):
                    results = unpack(block)
                    self._received(worker, [r.index for r in results], [float(r.seconds) for r in results], spec)
                    return results
                self._received(worker, block.index.tolist(), block.seconds.tolist(), spec)  # a RecordBlock
                return [block]
        if worker.process.sentinel in ready or worker.conn in ready:
            task, began = worker.running() if worker.ready else (None, 0.0)
            worker.process.join(1)
            message = _death_message(worker.process.exitcode)
            if not worker.ready:
                self._died_starting(message)
            if task is not None:
                worker.queue.remove(task)
            self._replace(worker, spec)
            if task is None:
                return []
            return [failure(task.index, RunStatus.CRASHED, message, time.monotonic() - began)]
        now = time.monotonic()
        task, began = worker.running()
        if worker.queue and self.timeout and task is not None and now - began >= self.timeout:
            worker.queue.remove(task)
            self._replace(worker, spec)
            return [failure(task.index, RunStatus.TIMEOUT,
                            f"no result after {self.timeout:g} s; worker killed", now - began)]
        if not worker.ready and now - worker.started_at >= STARTUP_TIMEOUT:
            raise RuntimeError(f"a worker process did not start within {STARTUP_TIMEOUT:g} s")
        return []

    def _dismiss(self) -> None:
        """Let every idle worker go (_let_go: they exit at the same time) and end the others."""
        for worker in self._pool:
            if worker.process.is_alive() and worker.ready and not worker.queue:
                self._let_go(worker)
            else:
                worker.kill()
        self._pool = []

    def close(self) -> None:
        """End the workers: dismissed, then awaited (killed if they do not leave within 5 s)."""
        self._ahead.close()
        self._dismiss()
        self._leaving.await_all(5.0)
