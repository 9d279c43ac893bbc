"""Checks of the machine against a study before it runs: the results folder is writable, and the
results (runs x times x outputs) fit in the available memory and on the disk.

Called with the plan's run count (orchestrate.run_study and `fmuq validate`), so an impossible study ends
in one line saying the size instead of a MemoryError or a full disk after hours of runs.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from fmuq.study.schema import StudyError

if TYPE_CHECKING:  # pragma: no cover
    from fmuq.study.schema import Study

MEMORY_COPIES = 3   # the checkpoint's arrays, the results dataset and the copy its writer makes
DISK_COPIES = 2     # checkpoint.nc and results.nc


def existing_ancestor(path: Path) -> Path:
    """The deepest folder of path that exists (the results folder is created on the first run)."""
    path = Path(path).absolute()
    while not path.exists() and path.parent != path:
        path = path.parent
    return path


def check_results_dir(study: Study) -> None:
    """The results folder is a folder (or can be made) and this process can write in it."""
    where = f"{study.path}: [results] dir"
    target = Path(study.results_dir)
    base = existing_ancestor(target)
    if not base.is_dir():
        raise StudyError(f"{where}: {str(base)!r} is a file, not a folder; valid: a folder path")
    try:
        with tempfile.TemporaryFile(dir=base):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise StudyError(f"{where}: cannot write in {str(base)!r} ({reason}); valid: a writable folder") from None


def available_memory() -> int | None:
    """Bytes of memory available to new allocations (Linux MemAvailable), None if unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def result_bytes(study: Study, runs: int) -> int:
    """Bytes of the outputs of every run (float64)."""
    return int(runs) * study.n_times * len(study.outputs) * 8


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"  # pragma: no cover


def check_sizes(study: Study, runs: int, memory: int | None = None, free_disk: int | None = None) -> None:
    """runs x times x outputs fit in memory and on the disk of the results folder (memory/free_disk:
    override the measured values, for tests)."""
    n_times, n_outputs = study.n_times, len(study.outputs)
    need = result_bytes(study, runs)
    shape = f"{runs} runs x {n_times} times x {n_outputs} outputs = {_size(need)}"
    memory = available_memory() if memory is None else memory
    if memory is not None and need * MEMORY_COPIES > memory:
        raise StudyError(f"{study.path}: the results ({shape}) need about {_size(need * MEMORY_COPIES)} of "
                         f"memory, {_size(memory)} is available; valid: fewer runs, outputs or a longer "
                         "[model] output_interval")
    target = Path(study.results_dir)
    if free_disk is None:
        try:
            free_disk = shutil.disk_usage(existing_ancestor(target)).free
        except OSError:
            return
    stored = sum((target / name).stat().st_size for name in ("checkpoint.nc", "results.nc")
                 if (target / name).is_file())  # a resumed study already holds its space
    if need * DISK_COPIES - stored > free_disk:
        raise StudyError(f"{study.path}: the results ({shape}) need about {_size(need * DISK_COPIES)} on disk, "
                         f"{_size(free_disk)} is free in {str(existing_ancestor(target))!r}; valid: fewer runs, "
                         "outputs or a longer [model] output_interval")


def check_resources(study: Study, runs: int) -> None:
    """Everything this module checks, in the order a user would fix it."""
    check_results_dir(study)
    check_sizes(study, runs)
