"""What `fmuq run` starts ahead of the moment it needs it, so that it overlaps the CLI's own work on the second
core: the process workers' fork server (before the CLI's imports), the run workers (once the study is loaded)
and dask.array's import (on a thread, during the runs). Split from fmuq.cli; imports nothing heavy itself.
"""

from __future__ import annotations

import sys


def _executor_named(args) -> str | None:
    """The executor `fmuq run` will use, read cheaply before the heavy imports: the command line's, else the
    study file's [execution] executor (default processes); None if the file cannot be read as TOML (the
    study's loading then says why)."""
    if args.executor or args.scheduler:
        return args.executor or "dask"
    import tomllib
    try:
        with open(args.study, "rb") as handle:
            execution = tomllib.load(handle).get("execution", {})
    except (OSError, ValueError):
        return None
    name = execution.get("executor", "processes") if isinstance(execution, dict) else None
    return name if isinstance(name, str) else None


def start_workers_early(args) -> bool:
    """`fmuq run` with process workers: start their fork server now, so that its imports run on the second
    core while this process imports and loads the study (fmuq.execution.prestart). True if it started one."""
    if getattr(args, "command", None) != "run" or _executor_named(args) != "processes":
        return False
    from fmuq.execution import prestart
    return prestart.start(report=True)   # the report's figure workers come from it too (fmuq.report.drawing)


def start_run_workers(study):
    """The process workers of a one-step study, started now (forked, the FMU loaded) so that their start-up
    overlaps the design, the store's opening and the preflight (fmuq.orchestrate.start_workers); None for
    another executor or an adaptive study. No warm-up run: the preflight's workers take both cores meanwhile,
    and a warm-up would also simulate when nothing is pending."""
    from fmuq.orchestrate import start_workers
    from fmuq.refine import is_adaptive
    return None if is_adaptive(study) else start_workers(study)


def import_beside(name: str) -> None:
    """Import module `name` (when installed) on a thread now, while this process mostly waits for its workers:
    xarray imports dask.array (when installed) on the first Dataset that indexes a variable, the results
    dataset after the last run (0.25 s of CPU, on the way from the runs to the analysis). The workers are
    forked from the fork server, not from this process, so the thread is harmless to them; the report's
    pool forks this process only when it has no other thread (fmuq.report.drawing)."""
    import importlib.util
    import threading
    if name.split(".")[0] in sys.modules or importlib.util.find_spec(name.split(".")[0]) is None:
        return
    threading.Thread(target=_quiet_import, args=(name,), name=f"import {name}", daemon=True).start()


def _quiet_import(name: str) -> None:
    import importlib
    try:
        importlib.import_module(name)
    except Exception:  # it is only an early start: the real import (xarray's) then says what is wrong
        pass
