"""One local worker process as the process executor's parent sees it: its process, pipe, shared progress and
queue of tasks, and how it is forked (split from processes.py, which schedules the runs over these workers).

A worker may be started ahead of its study (ProcessExecutor.start: `fmuq run` does it once the study is
loaded): it is forked and loads the FMU while the parent designs the plan, opens the store and
runs the preflight; the study's runs then find it ready (worker_process.Configure tells it the final spec and
the store's packer).
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, Pipe, wait
from typing import Any

from fmuq.execution.blocks import send_buffer
from fmuq.execution.worker_process import _main_not_imported, _worker_main

LOAD_WAIT = 60.0  # seconds a worker started ahead waits for an earlier one's FMU load at most


@dataclass(eq=False)
class Worker:
    process: Any
    conn: Connection
    progress: Any                                 # shared [run index, began at, resident bytes after its last block]
    started_at: float
    ready: bool = False
    queue: deque = field(default_factory=deque)  # tasks sent and not answered, in the order they run
    runs: int = 0
    successor: Worker | None = None  # spawned ahead of recycling, so no slot waits for a start-up
    resident_base: float = 0.0       # its resident size after its first block (the memory-growth guard)
    retiring: bool = False           # grown too much: no more blocks, replaced when its queue is done

    @property
    def busy(self) -> bool:
        return bool(self.queue) or not self.ready

    def running(self) -> tuple[Any | None, float]:
        """(the task this worker executes now, when it began) from its shared progress; (None, 0) if
        idle or just switching runs."""
        began = self.progress[1]
        index = int(self.progress[0])
        if began <= 0.0 or self.progress[1] != began:
            return None, 0.0
        return next((task for task in self.queue if task.index == index), None), began

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(5)
        self.conn.close()
        if self.successor is not None:
            self.successor.kill()
            self.successor = None


class WorkersAhead:
    """Workers forked before their map_runs (ProcessExecutor.start), asked for on a thread: a fork from the fork
    server waits until the server has imported its preload, which may still be going on.

    At most `at_once` of them load the FMU at a time (the cores the preparing parent leaves free): the next is
    forked when an earlier one is ready, or at once when map_runs takes them (take()). Why: two wheel-loader
    workers loading together beside the preparing parent made three busy processes on two cores; the parent's
    preparation waited about 0.04 s longer for a core than the serial side's (0.01 s one at a time), and that
    wait is the parallel side's (bench/bench_wheel_loader.py charges it)."""

    def __init__(self) -> None:
        self.workers: list[Worker] = []
        self._thread: threading.Thread | None = None
        self._hurry: tuple[Connection, Connection] | None = None  # (reader, writer): take() says "no more waiting"
        self._wanted = True  # False once close() took them: fork no more

    def start(self, spawn_one: Callable[[], Worker], count: int, at_once: int) -> None:
        self._hurry = Pipe(duplex=False)
        self._thread = threading.Thread(target=self._spawn, args=(spawn_one, count, max(1, at_once)),
                                        name="fmuq-start-workers", daemon=True)
        self._thread.start()

    def _spawn(self, spawn_one: Callable[[], Worker], count: int, at_once: int) -> None:
        try:
            while len(self.workers) < count:
                if len(self.workers) >= at_once:
                    earlier = self.workers[-at_once]  # its 'ready' (or its death) is left for map_runs to read
                    wait([earlier.conn, earlier.process.sentinel, self._hurry[0]], timeout=LOAD_WAIT)
                if not self._wanted:
                    return
                self.workers.append(spawn_one())
        except Exception:  # noqa: BLE001 - only an early start: map_runs starts the missing workers and says why
            pass

    def take(self, rest: bool = True) -> list[Worker]:
        """The workers started (the thread forks the rest at once, or none more if not `rest`, then is done);
        they are the caller's now."""
        if self._thread is not None:
            self._wanted = rest
            self._hurry[1].send_bytes(b"")
            self._thread.join()
            self._thread = None
            for end in self._hurry:
                end.close()
            self._hurry = None
        workers, self.workers = self.workers, []
        return workers

    def close(self) -> None:
        for worker in self.take(rest=False):
            worker.kill()


class Leaving:
    """Workers asked to leave and not awaited yet. Why not join each at once: a worker's exit took 4-5 ms that the
    parent spent waiting, at every recycling, at each worker's last result while the others still ran, and one
    worker after another at a study's end; asked together, they exit at the same time. (Awaited only after
    results.nc, their exits shared the cores with its writing: in one A/B of 6 rounds, 3 ms more storage in 3000
    short runs for 2.5 ms less of the wheel loader's tail, within this machine's noise; not kept.)"""

    def __init__(self) -> None:
        self.workers: list[Worker] = []

    def add(self, worker: Worker) -> None:
        """Ask a worker that has nothing queued to leave (killed if its pipe is gone); reap those that left."""
        try:
            worker.conn.send(None)
        except OSError:
            worker.kill()
            return
        for gone in [w for w in self.workers if not w.process.is_alive()]:  # (is_alive reaps)
            gone.kill()
            self.workers.remove(gone)
        self.workers.append(worker)

    def await_all(self, seconds: float) -> None:
        """Wait up to `seconds` in all for them to leave; kill the others."""
        deadline = time.monotonic() + seconds
        for worker in self.workers:
            worker.process.join(max(0.0, deadline - time.monotonic()))
            worker.kill()
        self.workers = []


def spawn(ctx: Any, spec: Any, factory: Any, packer: Any) -> tuple[Worker, int]:
    """Fork (or spawn) one worker for `spec`; (its handle, the largest results message it sends without
    waiting: blocks.send_buffer)."""
    parent, child = ctx.Pipe()
    result_bytes = send_buffer(child)
    progress = ctx.RawArray("d", 3)
    process = ctx.Process(target=_worker_main,
                          args=(child, spec, factory, os.getpid(), progress, dict(os.environ), packer),
                          daemon=True, name="fmuq-worker")
    with _main_not_imported(factory):
        process.start()
    child.close()
    return Worker(process, parent, progress, started_at=time.monotonic()), result_bytes


def death_message(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            return f"worker process killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"worker process killed by signal {-exitcode}"
    return f"worker process exited with code {exitcode}"
