"""fmuq's temporary folders (FMU extractions), each with a lock its owner holds while it lives.

Why: a process that is killed (SIGKILL, a crash, the out-of-memory killer) never removes its folders. Measured
on one machine, a day of test runs and killed studies had left 3831 folders, 6.8 GB, in /tmp (a wheel-loader
extraction alone is 16.7 MB). So each folder holds a file, ALIVE, on which its owner keeps a shared flock; the
kernel releases it when the owner dies, however it dies. sweep() removes the fmuq folders whose lock nobody
holds. Folders without that file (made by an older fmuq) are never touched: nothing tells whether they are in
use. Where there is no fcntl (Windows) folders are made and removed as before, and never swept.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no locks, no sweeping
    fcntl = None

PREFIX = "fmuq-"
ALIVE = ".fmuq-alive"
MIN_AGE = 60.0  # seconds: a younger folder may be between its creation and its owner's lock, so it is left alone
SWEPT = ".fmuq-swept"  # in the temp folder: touched by each sweep_once that sweeps
SWEEP_EVERY = 3600.0  # seconds between two sweeps of a temp folder

_held: dict[str, int] = {}  # folder -> the descriptor of its ALIVE file, locked by this process
_swept = False


def make() -> Path:
    """A new temporary folder owned by this process (removed by remove(), or by a sweep once we are gone)."""
    folder = Path(tempfile.mkdtemp(prefix=PREFIX))
    if fcntl is None:
        return folder
    fd = os.open(folder / ALIVE, os.O_RDWR | os.O_CREAT, 0o600)
    fcntl.flock(fd, fcntl.LOCK_SH)
    _held[str(folder)] = fd
    return folder


def remove(folder: Path) -> None:
    """Delete a folder (best effort: a loaded DLL may still hold files on Windows), then release its lock."""
    shutil.rmtree(folder, ignore_errors=True)
    fd = _held.pop(str(folder), None)
    if fd is not None:
        os.close(fd)


def sweep(root: Path | None = None, min_age: float = MIN_AGE) -> list[Path]:
    """Remove the fmuq folders in `root` (the temp folder) whose owner is gone: their ALIVE file exists, is older
    than `min_age` and no process holds its lock. Returns what was removed."""
    if fcntl is None:
        return []
    root = Path(root) if root is not None else Path(tempfile.gettempdir())
    removed = []
    try:
        entries = [e for e in os.scandir(root) if e.name.startswith(PREFIX) and e.is_dir(follow_symlinks=False)]
    except OSError:
        return []
    now = time.time()
    for entry in entries:
        try:
            fd = os.open(os.path.join(entry.path, ALIVE), os.O_RDWR)
        except OSError:  # no lock file (an older fmuq's folder) or not ours to open
            continue
        try:
            if _abandoned(fd, now - min_age):
                shutil.rmtree(entry.path, ignore_errors=True)  # (the lock is held until the folder is gone)
                removed.append(Path(entry.path))
        finally:
            os.close(fd)
    return removed


def _abandoned(fd: int, made_before: float) -> bool:
    """Is the ALIVE file open as `fd` older than `made_before` and its owner gone (its lock now ours)?"""
    try:
        if os.fstat(fd).st_mtime >= made_before:
            return False
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:  # its owner lives
        return False
    return True


def sweep_once(root: Path | None = None) -> None:
    """sweep() the temp folder the first time a process asks (a study's first extraction does), unless some
    process swept it within SWEEP_EVERY (the mtime of SWEPT there): a temp folder full of an older fmuq's
    folders took 43 ms to sweep (5186 entries), which a study should not pay every time."""
    global _swept
    if _swept:
        return
    _swept = True
    root = Path(root) if root is not None else Path(tempfile.gettempdir())
    marker = root / SWEPT
    try:
        if time.time() - marker.stat().st_mtime < SWEEP_EVERY:
            return
    except OSError:
        pass
    try:
        marker.touch()
    except OSError:
        return
    sweep(root)
