"""The dask workers as the dask executor sees them: one slot per worker, each running one of our tasks
at a time, and the means to take a worker out (kill it so its nanny starts a new one).

A slot is one worker process (address + its scratch folder: a worker restarted at the same address
is a new slot). Our tasks are pinned to their slot's worker (`workers=[address],
allow_other_workers=False`) and a slot gets a task only when it holds none, so the task a worker holds
is the one it executes: a hung or dead worker never takes a bystander with it. The functions the
workers execute (warm_up, run_one) live here too; they are small and import nothing heavy.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import time
from dataclasses import dataclass
from typing import Any

from fmuq.execution.base import RunnerFactory, build_runner, run_guarded

#: runner cache of this (worker) process: spec key -> (runner, startup error)
_RUNNERS: dict[str, tuple[Any, str]] = {}


def warm_up(key: str, spec: Any, factory: RunnerFactory, rebuild: bool = False,
            shas: dict[str, str] | None = None, payload: dict[str, bytes] | None = None) -> dict[str, Any]:
    """Executed on a worker before its first run (and to recycle its runner): build the runner, so a
    run's clock measures the run alone. Returns where it ran and the start-up error, if any. With `shas`
    (a remote cluster: FMU path -> sha256) the FMUs come from this machine's cache (execution/fmu_cache.py);
    when some are not there yet, it returns {"missing": [sha256, ...]} instead and the executor sends them
    (`payload`)."""
    if rebuild or key not in _RUNNERS:
        if shas:
            from fmuq.execution.fmu_cache import localise

            spec, missing = localise(spec, shas, payload)
            if missing:
                return {"missing": missing}
        if key in _RUNNERS:
            runner, _ = _RUNNERS.pop(key)
            if runner is not None:
                runner.close()
        from fmuq.execution.capture import install

        capture = install()  # what the FMU prints while loading is the worker's, not the study's
        capture.begin()
        try:
            _RUNNERS[key] = build_runner(factory, spec)
        finally:
            capture.end()
    return {"pid": os.getpid(), "host": socket.gethostname(), "error": _RUNNERS[key][1]}


def run_one(key: str, task: Any) -> tuple[Any, bool]:
    """Executed on a worker: one run on its warmed-up runner; also whether the runner is tainted (an FMU
    raised: pythonfmu may have corrupted this process's heap, so the executor retires the worker)."""
    runner, error = _RUNNERS.get(key, (None, "the dask worker lost its runner (restarted?)"))
    result = run_guarded(runner, task, error)
    return result, bool(getattr(runner, "tainted", False))


def _kill_from_nanny(address: str, dask_worker: Any = None) -> bool:
    """Executed on a nanny: SIGKILL its worker process if it is still the one at `address` (the nanny
    then starts a new one)."""
    pid = getattr(dask_worker, "pid", None)
    if pid and getattr(dask_worker, "worker_address", None) == address:
        os.kill(pid, signal.SIGKILL)
        return True
    return False


def _exit_worker(dask_worker: Any = None) -> None:
    """Executed on a worker without a nanny (its event loop runs while a task hangs): end the process."""
    os._exit(1)


async def _forget(address: str, dask_scheduler: Any = None) -> None:
    """Executed on the scheduler: drop a worker that did not die when killed (its process may linger)."""
    await dask_scheduler.remove_worker(address=address, stimulus_id=f"fmuq-forget-{time.time()}", close=True)


@dataclass(eq=False)
class Slot:
    address: str
    ident: str
    nanny: str | None = None
    state: str = "new"       # new -> warming -> idle <-> busy; leaving once killed or dead
    future: Any = None       # the warm-up or run in flight
    task: Any = None         # the run in flight (state busy)
    since: float = 0.0       # when the future was submitted, or the slot began leaving
    runs: int = 0            # runs since the runner was (re)built
    pid: int | None = None
    host: str = ""
    rebuild: bool = False    # the next warm-up recycles the runner
    payload: Any = None      # FMU bytes sent to this worker (futures), released after its warm-up


LIVE = ("new", "warming", "idle", "busy")


class WorkerPool:
    """The cluster (a LocalCluster we own, or a scheduler address) and its slots."""

    def __init__(self, workers: int, scheduler: str | None) -> None:
        self.workers = workers
        self.scheduler = scheduler
        self.client: Any = None
        self.cluster: Any = None
        self.slots: dict[str, Slot] = {}
        self._gone: set[str] = set()  # idents taken out: never a slot again
        self._settings: Any = None     # our dask config while the LocalCluster lives (restored on close)

    def connect(self) -> Any:
        if self.client is None:
            from distributed import Client, LocalCluster

            if self.scheduler:
                self.client = Client(self.scheduler, timeout=60)
            else:
                self._configure()
                self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                            dashboard_address=None, silence_logs=logging.CRITICAL)
                self.client = Client(self.cluster)
        return self.client

    def _configure(self) -> None:
        """dask settings for our LocalCluster, for as long as it lives (dask reads some of them when a
        nanny restarts its worker, not when the cluster starts)."""
        import multiprocessing

        import dask

        settings = {
            # a task whose worker died fails at once (KilledWorker), it is never silently rerun
            "distributed.scheduler.allowed-failures": 0,
            # the cluster would close a nanny whose worker takes longer than this to come back (15 s
            # by default, easily reached on a loaded machine); our watchdog decides instead
            "distributed.deploy.lost-worker-timeout": "3600s",
        }
        if "forkserver" in multiprocessing.get_all_start_methods():
            # a restarted worker is a fork of a process that has imported dask already: ~0.2 s
            # instead of ~1.2 s for a fresh interpreter (measured on 2 loaded cores)
            settings["distributed.worker.multiprocessing-method"] = "forkserver"
        if self._settings is None:
            self._settings = dask.config.set(settings)

    def close(self) -> None:
        for slot in self.slots.values():
            if slot.future is not None:
                slot.future.cancel()
        self.slots = {}
        if self.client is not None:
            try:
                self.client.close(timeout=10)
            except Exception:  # noqa: BLE001 - closing a broken connection: nothing left to save
                pass
            self.client = None
        if self.cluster is not None:
            try:
                self.cluster.close(timeout=20)
            except Exception:  # noqa: BLE001
                pass
            self.cluster = None
        if self._settings is not None:
            self._settings.__exit__(None, None, None)
            self._settings = None

    def rebuild(self) -> None:
        """A new LocalCluster in place of one whose workers do not come back."""
        self.close()
        self._gone = set()
        self.connect()

    @property
    def local(self) -> bool:
        return self.cluster is not None

    def connected(self) -> bool:
        return self.client is not None and self.client.status == "running"

    def refresh(self) -> list[Slot]:
        """Sync the slots with the scheduler's workers: new workers become slots, slots whose worker
        left are returned (and removed)."""
        workers = self.client.scheduler_info().get("workers", {})
        present = {}
        for address, info in workers.items():
            # the address and the worker's own scratch folder: a worker restarted at the same address
            # (fixed port) is a new worker, and the scheduler's "id" is only the worker's name
            ident = f"{address}|{info.get('local_directory', '')}"
            present[ident] = address
            if ident not in self.slots and ident not in self._gone:
                self.slots[ident] = Slot(address, ident, nanny=info.get("nanny"))
        vanished = [slot for ident, slot in self.slots.items() if ident not in present]
        for slot in vanished:
            del self.slots[slot.ident]
            self._gone.add(slot.ident)
        return vanished

    def in_state(self, *states: str) -> list[Slot]:
        return [slot for slot in self.slots.values() if slot.state in states]

    def submit(self, slot: Slot, function: Any, *args: Any, state: str, task: Any = None) -> None:
        slot.future = self.client.submit(function, *args, workers=[slot.address], allow_other_workers=False,
                                         pure=False, key=f"fmuq-{function.__name__}-{time.monotonic_ns()}")
        slot.state, slot.task, slot.since = state, task, time.monotonic()

    def kill(self, slot: Slot) -> None:
        """Take a worker out: SIGKILL its process (directly when it runs on this machine for our own
        LocalCluster, else through its nanny, or by itself without one). Its nanny starts a new worker,
        which appears as a new slot."""
        if slot.future is not None:
            slot.future.cancel()
        slot.future, slot.task = None, None
        slot.state, slot.since = "leaving", time.monotonic()
        try:
            if self.local and slot.pid and slot.host == socket.gethostname():
                os.kill(slot.pid, signal.SIGKILL)
            elif slot.nanny:
                self.client.run(_kill_from_nanny, slot.address, workers=[slot.address], nanny=True,
                                on_error="ignore")
            else:
                self.client.run(_exit_worker, workers=[slot.address], on_error="ignore")
        except (OSError, ValueError, KeyError):
            pass  # gone already; the scheduler will tell

    def forget(self, slot: Slot) -> None:
        """A killed worker still registered after the grace time: the scheduler drops it."""
        self.slots.pop(slot.ident, None)
        self._gone.add(slot.ident)
        try:
            self.client.run_on_scheduler(_forget, slot.address)
        except (OSError, ValueError, KeyError):
            pass
