"""fmuq's temporary folders are removed by a later sweep once their owner is gone, however it died, and never
while it lives (fmuq.fmu.tempdirs). The owners here are real processes: one killed with SIGKILL, one alive."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fmuq.fmu import tempdirs

pytestmark = pytest.mark.skipif(sys.platform.startswith("win"), reason="no flock: folders are never swept")

OWNER = """
import sys, time
from fmuq.fmu import tempdirs
folder = tempdirs.make()
(folder / "data").write_bytes(b"x" * 1000)
print(folder, flush=True)
time.sleep(float(sys.argv[1]))
"""


def _owner(tmp_path: Path, seconds: float) -> tuple[subprocess.Popen, Path]:
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    proc = subprocess.Popen([sys.executable, "-c", OWNER, str(seconds)], stdout=subprocess.PIPE, text=True, env=env)
    return proc, Path(proc.stdout.readline().strip())


def _age(folder: Path, seconds: float = 3600.0) -> None:
    old = time.time() - seconds
    os.utime(folder / tempdirs.ALIVE, (old, old))


def test_a_killed_owners_folder_is_swept_a_living_owners_is_not(tmp_path):
    killed, gone = _owner(tmp_path, 60)
    living, kept = _owner(tmp_path, 60)
    older = tmp_path / "fmuq-older"   # an older fmuq's folder, no lock file: nothing tells it is unused
    older.mkdir()
    other = tmp_path / "not-fmuq"
    other.mkdir()
    try:
        killed.send_signal(signal.SIGKILL)
        killed.wait(10)
        for folder in (gone, kept):
            _age(folder)
        assert tempdirs.sweep(tmp_path) == [gone]
        assert not gone.exists() and (kept / "data").is_file() and older.is_dir() and other.is_dir()
        living.send_signal(signal.SIGKILL)
        living.wait(10)
        assert tempdirs.sweep(tmp_path) == [kept] and not kept.exists() and older.is_dir()
    finally:
        for proc in (killed, living):
            proc.kill()
            proc.wait()


def test_a_young_folder_is_left_even_without_an_owner(tmp_path):
    """Between mkdtemp and the owner's lock a folder has no holder: a sweep leaves folders younger than
    MIN_AGE."""
    proc, folder = _owner(tmp_path, 0)
    proc.wait(10)
    assert tempdirs.sweep(tmp_path) == [] and folder.is_dir()
    _age(folder)
    assert tempdirs.sweep(tmp_path) == [folder]


def test_this_process_keeps_its_own_folders_until_it_removes_them(tmp_path, monkeypatch):
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    folder = tempdirs.make()
    _age(folder)
    assert tempdirs.sweep(tmp_path) == [] and folder.is_dir()  # our own lock conflicts with the sweep's
    tempdirs.remove(folder)
    assert not folder.exists() and str(folder) not in tempdirs._held


def test_a_temp_folder_is_swept_at_most_once_an_hour(tmp_path, monkeypatch):
    """sweep_once: the first study's extraction in a process sweeps, unless a sweep happened within SWEEP_EVERY
    (the marker's mtime): a study does not pay for scanning a crowded temp folder every time."""
    proc, folder = _owner(tmp_path, 0)
    proc.wait(10)
    _age(folder)
    marker = tmp_path / tempdirs.SWEPT
    marker.touch()  # some process swept a moment ago
    monkeypatch.setattr(tempdirs, "_swept", False)
    tempdirs.sweep_once(tmp_path)
    assert folder.is_dir()
    old = time.time() - 2 * tempdirs.SWEEP_EVERY
    os.utime(marker, (old, old))
    monkeypatch.setattr(tempdirs, "_swept", False)
    tempdirs.sweep_once(tmp_path)
    assert not folder.exists() and time.time() - marker.stat().st_mtime < 60  # swept, and the marker is new
    monkeypatch.setattr(tempdirs, "_swept", True)  # once per process: this one swept already
    proc, again = _owner(tmp_path, 0)
    proc.wait(10)
    _age(again)
    os.utime(marker, (old, old))
    tempdirs.sweep_once(tmp_path)
    assert again.is_dir()
