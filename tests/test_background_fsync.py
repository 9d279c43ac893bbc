"""The store's fsyncs that run in the background (fmuq.diskio.Syncer): what a kill can lose, and what
close() guarantees.

A kill cannot lose what the kernel already has (the page cache outlives the process); an fsync only
guards against the machine crashing. So the empty checkpoint's fsyncs, the periodic fsync of the
records and the fsync of the results folder (the rename of results.nc) run in a thread, and close()
waits for them; results.nc itself is still on the disk before its name is.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import xarray as xr
from test_store import TIMES, FakeStudy, plan, result

from fmuq.store import ResultsStore, read_checkpoint, read_completed

REPO = Path(__file__).resolve().parents[1]

# a writer whose every fsync hangs for good: nothing it writes ever reaches the disk through an fsync
STUCK_WRITER = textwrap.dedent("""
    import os, sys, time
    sys.path.insert(0, {tests!r})
    os.fsync = lambda fd: time.sleep(1e6)
    from test_store import FakeStudy, plan, result, TIMES
    from fmuq.store import ResultsStore
    store = ResultsStore({folder!r}, FakeStudy(), plan(100000), TIMES, block_size=7, flush_seconds=1e9,
                         fsync_seconds=0.0)
    i = start = len(store.completed)
    while True:
        store.append(result(i))
        i += 1
        if i == start + 700:
            print("written", flush=True)
""")


def test_a_kill_while_every_fsync_hangs_loses_no_written_run(tmp_path):
    """The study's thread does not wait for the hanging fsyncs (it writes 100 blocks), and a SIGKILL then
    leaves every block it wrote readable, the checkpoint's header and plan intact; a second writer resumes."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    script = STUCK_WRITER.format(tests=str(Path(__file__).parent), folder=str(tmp_path))
    for round_ in range(2):
        writer = subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE)
        try:  # (a writer waiting for its fsyncs would never get there: 60 s is plenty)
            assert select.select([writer.stdout], [], [], 60.0)[0], "the writer waits for its fsyncs"
            assert writer.stdout.readline().strip() == b"written"
        finally:
            writer.send_signal(signal.SIGKILL)
            writer.wait()
        done = read_completed(tmp_path)
        assert len(done) >= 700 and done == set(range(len(done))) and len(done) % 7 == 0
        if round_ == 0:
            first = len(done)
    assert len(done) > first
    ds = read_checkpoint(tmp_path)
    ok = ds.status.values == "ok"
    assert ok.sum() == len(done)
    np.testing.assert_array_equal(ds["y"].values[ok], ds.run.values[ok, None] + TIMES[None, :])


def test_close_waits_for_every_background_fsync(tmp_path, monkeypatch):
    """Which file each fsync covered, on which thread and how much of it: the new checkpoint and the folder
    in the background; finalise() hands the fsync of every record to the background while results.nc is
    written, and results.nc is on the disk before its rename (fsync'ed by its writer's thread while the
    study's thread makes the dataset; finalise waits for it before the rename); the folder again (the
    rename) in the background; after close() all of them are done and the thread is gone. A store closed
    without finalise() fsyncs its records on the study's thread."""
    calls: list[tuple[int, str, bool, int]] = []
    real = os.fsync

    def fsync(fd: int) -> None:
        gate.wait(30.0)  # the background ones wait until the test lets them go (a study thread would hang)
        stat = os.fstat(fd)
        calls.append((stat.st_ino, threading.current_thread().name, (tmp_path / "results.nc").exists(),
                      stat.st_size))
        real(fd)

    gate = threading.Event()
    gate.set()
    monkeypatch.setattr(os, "fsync", fsync)
    gate.clear()
    main = threading.current_thread().name
    store = ResultsStore(tmp_path, FakeStudy(), plan(), TIMES, block_size=3)
    for i in range(8):
        store.append(result(i))  # not blocked by the creation's fsyncs, which wait on the gate
    assert calls == []
    gate.set()
    ds = store.finalise()
    store.close()
    checkpoint, folder = (tmp_path / "checkpoint.nc").stat().st_ino, tmp_path.stat().st_ino
    results, full = (tmp_path / "results.nc").stat().st_ino, (tmp_path / "checkpoint.nc").stat().st_size
    background = [(ino, exists) for ino, thread, exists, _ in calls if thread.startswith("fmuq-fsync")]
    writer = [(ino, exists) for ino, thread, exists, _ in calls if thread.startswith("fmuq-results")]
    assert background[:2] == [(checkpoint, False), (folder, False)]
    assert writer == [(results, False)]  # on the disk before it had its name
    assert (folder, True) in background[2:]  # the rename, after it
    last = [(thread, size) for ino, thread, _, size in calls if ino == checkpoint][-1]
    assert last[0] != main and last[1] == full  # every record, in the background, waited for by close
    assert not any(t.name.startswith(("fmuq-fsync", "fmuq-results")) for t in threading.enumerate())
    on_disk = xr.load_dataset(tmp_path / "results.nc")
    np.testing.assert_array_equal(on_disk["y"].values, ds["y"].values)
    assert list(on_disk.status.values) == ["ok"] * 8

    calls.clear()
    with ResultsStore(tmp_path / "unfinished", FakeStudy(), plan(), TIMES, block_size=3) as store:
        for i in range(5):
            store.append(result(i))
    full = (tmp_path / "unfinished" / "checkpoint.nc").stat()
    assert calls[-1][:2] == (full.st_ino, main) and calls[-1][3] == full.st_size
    assert read_completed(tmp_path / "unfinished") == set(range(5))
