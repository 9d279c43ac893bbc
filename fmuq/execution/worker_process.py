"""What runs inside a local worker process, and how the worker is started (the fork server or spawn).

Split from processes.py (the parent's side: the feed, blocks, timeouts, recycling). On Linux workers fork
from multiprocessing's fork server, a clean process that imported PRELOAD once, so a new worker only loads
the FMU. A worker takes the parent's current environment, dies with the study's process (PR_SET_PDEATHSIG),
ignores SIGINT, captures what the FMU prints, and sends the results of each block as one message.
The objects a worker has once its runner is built (the imports, the FMU's own start-up) are moved out of the
cyclic garbage collector's reach (gc.freeze): they live as long as the worker, and a run that allocates many
objects (a model filling its caches) otherwise pays full collections that traverse all of them again and
again (measured: the wheel-loader FMU's first run 0.37 -> 0.21 s of CPU); nor do those collections then
write to the pages a forked worker shares with the fork server.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.reduction import ForkingPickler
from typing import Any

from fmuq.execution.base import RunnerFactory, build_runner, run_guarded
from fmuq.execution.blocks import TaskBlock, pack
from fmuq.fmu.errors import StudyFolderError

RETIRE = "retire"        # a worker's last message when its runner is tainted


@dataclass
class Configure:
    """What a worker started ahead of its study (ProcessExecutor.start) learns when the study's runs begin:
    the RunnerSpec they need (a different one, e.g. with the preflight's reuse verdict, rebuilds the runner
    on a fresh instance) and the receiver's record packer (the store did not exist when it was forked)."""

    spec: Any
    packer: Any = None


class WorkerStartError(ValueError):
    """No worker process survives loading the FMU (one line, for the CLI)."""


def _die_with_parent(parent_pid: int) -> None:
    """Linux: have the kernel kill this worker when its parent dies (even by SIGKILL), so a hung FMU
    does not outlive an interrupted study. A forked worker's parent is the fork server, which exits
    when the study's process does. Elsewhere workers notice the closed pipe after their run."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001 - not Linux (no prctl, or no libc by that name)
        return
    _release_fork_server()
    try:
        os.kill(parent_pid, 0)  # the study's process died before prctl took effect?
    except ProcessLookupError:
        os._exit(1)
    except OSError:
        pass


def _release_fork_server() -> None:
    """Close a forked worker's copy of the fork server's "alive" pipe: the server exits when no process
    holds it, and its workers must not keep it alive once the study's process is gone."""
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    fd = getattr(server, "_forkserver_alive_fd", None)
    if fd is None:  # a spawned worker
        return
    try:
        os.close(fd)
    except OSError:
        pass
    server._forkserver_alive_fd = None


def _take_environment(environment: dict[str, str] | None) -> None:
    """The parent's environment as it is now (a forked worker inherits the fork server's, from its start)."""
    if environment is not None and environment != dict(os.environ):
        os.environ.clear()
        os.environ.update(environment)


def _worker_main(conn: Connection, spec: Any, factory: RunnerFactory, parent_pid: int, progress: Any,
                 environment: dict[str, str] | None = None, packer: Any = None) -> None:
    """Worker loop: build ONE runner, say ready, then run blocks of tasks until told to stop (None).

    A block is a list of RunTasks or a TaskBlock; its results go back as one message: packer(results)
    (the study's checkpoint records, fmuq.records) when the parent gave a packer, else pack(results).
    A Configure message (a worker started ahead of its study) replaces the packer, and the runner when its
    spec differs. progress[0] = index of the run executing, progress[1] = when it began
    (time.monotonic, the same clock as the parent's), 0 while idle; progress[2] = the worker's resident bytes
    after its last block (the parent's memory-growth guard)."""
    _die_with_parent(parent_pid)
    _take_environment(environment)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's business
    from fmuq.execution.capture import install

    install(permanent=True)  # what the FMU prints is this worker's, never the study's stdout/stderr
    gc.freeze()  # what the fork server imported, then what the FMU loaded: permanent (module docstring)
    try:
        runner, error = build_runner(factory, spec)
    except StudyFolderError as exc:  # the parent stops the study with this line (ProcessExecutor._hello)
        conn.send(("unstartable", str(exc)))
        return
    loaded = time.monotonic()  # the parent times the successors' start-up by it
    gc.freeze()
    packed = packer or pack
    conn.send(("ready", loaded))
    try:
        while (block := conn.recv()) is not None:
            if isinstance(block, Configure):
                packed = block.packer or pack
                if block.spec != spec:
                    if runner is not None:
                        runner.close()
                    spec = block.spec
                    try:
                        runner, error = build_runner(factory, spec)
                    except StudyFolderError as exc:  # (the folder was made for the first spec: not expected)
                        runner, error = None, f"could not start the FMU: {exc}"
                continue
            results = []
            for task in (block.tasks() if isinstance(block, TaskBlock) else block):
                progress[1] = 0.0  # (the parent reads 1, 0, 1: a changing pair is seen as changing)
                progress[0] = task.index
                progress[1] = time.monotonic()
                results.append(run_guarded(runner, task, error))
                if getattr(runner, "tainted", False):
                    # an FMU that raised may have corrupted this process's heap (pythonfmu does): send what
                    # is done, say so and leave without clean-up; the parent requeues the rest of the block
                    conn.send_bytes(ForkingPickler.dumps(packed(results)))
                    conn.send(RETIRE)
                    os._exit(0)
            progress[1] = 0.0
            progress[2] = _resident_bytes()  # before the results: the parent reads it when they arrive
            conn.send_bytes(ForkingPickler.dumps(packed(results)))
    except (EOFError, OSError):
        pass  # parent went away
    finally:
        if runner is not None:
            runner.close()


def _resident_bytes() -> float:
    """This process's resident memory now (Linux /proc/self/statm, ~10 us), 0 where unknown."""
    try:
        with open("/proc/self/statm", "rb") as handle:
            return float(int(handle.read().split()[1]) * _PAGE)
    except (OSError, ValueError, IndexError):
        return 0.0


_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


_HIDING_MAIN = threading.Lock()  # workers may be started on a thread (ProcessExecutor.start) and the main thread


@contextmanager
def _main_not_imported(factory: RunnerFactory):
    """Spawn without re-running the parent's __main__ in the child (multiprocessing does that so that
    objects defined there unpickle; only a runner factory defined there needs it)."""
    main = sys.modules.get("__main__")
    if main is None or getattr(factory, "__module__", None) == "__main__":
        yield
        return
    with _HIDING_MAIN:
        yield from _hidden(main)


def _hidden(main: Any):
    saved = {name: main.__dict__[name] for name in ("__spec__", "__file__") if name in main.__dict__}
    main.__dict__["__spec__"] = None
    main.__dict__.pop("__file__", None)
    try:
        yield
    finally:
        main.__dict__.pop("__spec__", None)
        main.__dict__.update(saved)
