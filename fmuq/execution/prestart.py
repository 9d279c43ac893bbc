"""The local workers' fork server, started as early as a caller knows it will want process workers.

On Linux the process executor forks its workers from multiprocessing's fork server, a clean interpreter that
imports PRELOAD (numpy, FMPy, fmuq's worker modules: about 0.3 s of CPU) once. Started when `fmuq run`
begins (before the CLI's own imports of scipy, xarray and matplotlib, about 1.5 s) the server is ready by
the time the first worker is wanted, on the otherwise idle second core. This module imports nothing heavy
(no numpy) so that the start costs the caller milliseconds.

`fmuq run` also has it preload the report's modules (REPORT_PRELOAD: matplotlib, fmuq.report.drawing): the
report's figure workers are forked from it too (fmuq.report.drawing), so the CLI never imports matplotlib and
the server's imports of it overlap the CLI's own.

stop() ends a server this process started, also while it is still importing: a `fmuq run` that fails on
its study file, or is interrupted, leaves no process behind.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import threading
import time

#: what the fork server imports once for every worker it forks: fmuq's worker side and FMPy, then what a
#: worker would import while it builds its runner and does its first run (measured on the wheel-loader FMU:
#: 0.16 -> 0.11 s of CPU per worker beyond a warm run): FMPy's model-description reader (lxml, validation)
#: and the standard-library modules pythonfmu's runtime uses. Not pythonfmu itself, nor anything of an
#: FMU: a pythonfmu FMU ships its own copy in its resources, which must not be shadowed. A missing module
#: is skipped by the server.
PRELOAD = ["fmuq.execution.worker_process", "fmuq.execution.capture", "fmuq.fmu.preload",
           "lxml.etree", "fmpy.validation", "numpy.ma",
           "argparse", "gzip", "json", "logging", "mmap", "traceback", "uuid", "xml.dom.minidom",
           "xml.etree.ElementTree"]


#: what the fork server also imports when the caller will draw a report (`fmuq run`): the report's figure workers
#: are forked from it, so that the CLI itself never imports matplotlib (about 0.6 s of its CPU) and the
#: server's import (about 1 s of CPU with xarray) runs on the second core while the CLI imports scipy and xarray.
REPORT_PRELOAD = ["fmuq.report.drawing", "matplotlib.backends.backend_agg", "matplotlib.figure", "matplotlib.ticker",
                  "PIL.PngImagePlugin", "dask.array"]

#: imported last: freezes what the server imported, so that its children's collections never traverse it
FREEZE = "fmuq.execution.preloaded"

_serves_report = False


def uses_fork_server() -> bool:
    return sys.platform.startswith("linux") and "forkserver" in mp.get_all_start_methods()


def context(report: bool = False):
    """The multiprocessing context of the local workers: the fork server on Linux, else spawn. `report`: a
    server started now also preloads REPORT_PRELOAD (a running server keeps what it preloaded)."""
    if uses_fork_server():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD + (REPORT_PRELOAD if report or _serves_report else []) + [FREEZE])
        return ctx
    return mp.get_context("spawn")


def _server():
    from multiprocessing import forkserver

    return forkserver._forkserver


_launching: threading.Thread | None = None  # start()'s thread, until it has launched the server
_cancelled = False                          # stop() came before that thread launched it
TRACKER_WAIT = 0.1  # seconds the server's launch waits at most for multiprocessing's resource tracker to be up


def _settled():
    """The fork server, once a launch start() deferred has happened (or was cancelled)."""
    if _launching is not None:
        _launching.join()
    return _server()


def running() -> bool:
    """Has this process a fork server (started, maybe still importing)?"""
    return uses_fork_server() and _settled()._forkserver_pid is not None


def server_pid() -> int | None:
    """The fork server's process id, None without one."""
    return _server()._forkserver_pid if running() else None  # (running() waited for the launch)


def start(report: bool = False) -> bool:
    """Start the fork server now, if it is not running (it imports PRELOAD meanwhile, and REPORT_PRELOAD with
    `report`); returns at once. True when this call started it.

    multiprocessing's resource tracker (which the server needs; another interpreter start, about 30 ms of
    CPU here) is started first, and the server, on a thread, once the tracker is up. Why: both starting at
    once beside this process, which goes on importing, made three busy processes on two cores, and this
    process waited 16-33 ms for a core (0.6-4.6 ms one after the other; /proc/self/schedstat)."""
    global _serves_report, _launching, _cancelled
    if not uses_fork_server() or running():
        return False
    context(report)
    _serves_report = report
    from multiprocessing import resource_tracker
    resource_tracker.ensure_running()
    _cancelled = False
    _launching = threading.Thread(target=_launch, args=(getattr(resource_tracker._resource_tracker, "_pid", None),),
                                  name="fmuq-fork-server", daemon=True)
    _launching.start()
    return True


def _launch(tracker: int | None) -> None:
    """Launch the server once the resource tracker sleeps (waits for its pipe), TRACKER_WAIT at most."""
    deadline = time.monotonic() + TRACKER_WAIT
    while tracker is not None and time.monotonic() < deadline and _state(tracker) not in ("S", ""):
        time.sleep(0.003)
    if not _cancelled:
        try:
            _server().ensure_running()
        except Exception:  # noqa: BLE001 - the first worker's fork starts it again and says what is wrong
            pass


def _state(pid: int) -> str:
    """A process's scheduler state letter (R running, S sleeping, ...), "" if it is gone or unreadable."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return ""


def serves_report() -> bool:
    """Is this process's fork server running with the report's modules preloaded (start(report=True))?"""
    return _serves_report and running()


def stop() -> None:
    """End this process's fork server now, even in the middle of its imports (or before start() launched it),
    and reap it. Only when no worker of it is wanted any more: its workers die with it (PR_SET_PDEATHSIG)."""
    global _serves_report, _cancelled
    _serves_report = False
    _cancelled = True
    if not running():
        return
    server = _server()
    try:
        os.kill(server._forkserver_pid, signal.SIGTERM)  # it may still be importing: don't wait for that
    except ProcessLookupError:
        pass
    try:
        server._stop()  # closes its "alive" pipe, waits for it, removes its socket
    except (ChildProcessError, OSError):
        server._forkserver_pid = server._forkserver_alive_fd = server._forkserver_address = None
