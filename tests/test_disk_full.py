"""Resource exhaustion while writing: a full disk (a small tmpfs, where it can be mounted), a file-size
limit (RLIMIT_FSIZE, as `ulimit -f`), a failing write in-process (ENOSPC, MemoryError, a read-only
folder). Always one line naming the folder and what to do, the documented exit code (75 for a full
disk or no memory, 2 for a file-size limit or a read-only folder), no segfault, every stored run intact."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import fmuq.checkpoint
import fmuq.diskio
import fmuq.nc3
import fmuq.results_file
from conftest import build_pythonfmu
from fmuq.store import ResultsStore, StoreResourceError, read_checkpoint, write_dataset
from test_resume import RUNS, evaluations, fmuq_run, write_study
from test_store import TIMES, FakeStudy, plan, result

REPO = Path(__file__).resolve().parents[1]
FMUS = Path(__file__).parent / "fmus"

LIMITED_WRITER = textwrap.dedent("""
    import os, resource, signal, sys
    sys.path.insert(0, {tests!r})
    from test_store import FakeStudy, plan, result, TIMES
    from fmuq.store import ResultsStore, StoreResourceError
    store = ResultsStore({folder!r}, FakeStudy(), plan(400), TIMES, block_size=7)
    limit = os.path.getsize(store.path) + 30000   # room for some blocks, not for 400 runs
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    try:
        for i in range(400):
            store.append(result(i))
        store.finalise()
    except StoreResourceError as exc:
        print(exc.exit_code)
        print(exc)
    store.close()
    store.close()  # the old segfault: netCDF closed twice after the failed write
    print("closed")
""")


def ignore_sigxfsz() -> None:
    import signal

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # then a write past the limit fails with EFBIG


def test_a_file_size_limit_mid_study_is_one_line_exit_2_and_keeps_every_stored_run(tmp_path):
    script = LIMITED_WRITER.format(tests=str(Path(__file__).parent), folder=str(tmp_path))
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                          preexec_fn=ignore_sigxfsz, timeout=120)
    assert done.returncode == 0, done.stderr  # not 139 (SIGSEGV)
    code, message, closed = done.stdout.strip().splitlines()
    assert code == "2" and closed == "closed"
    assert message.startswith(f"{tmp_path}: file too large while writing checkpoint.nc") and "ulimit -f" in message
    stored = read_checkpoint(tmp_path)
    ok = np.flatnonzero(stored.status.values == "ok")
    assert 0 < len(ok) < 400 and f"the {len(ok)} runs stored before are intact" in message
    assert set(stored.status.values) == {"ok", "pending"}
    np.testing.assert_array_equal(stored["y"].values[ok], ok[:, None] + TIMES[None, :])
    with ResultsStore(tmp_path, FakeStudy(), plan(400), TIMES) as store:  # without the limit: resume
        assert store.completed == set(ok.tolist())
        for i in store.pending():
            store.append(result(i))
        ds = store.finalise()
    np.testing.assert_array_equal(ds["y"].values, np.arange(400)[:, None] + TIMES[None, :])


@pytest.mark.parametrize("failure, code, words", [
    (RuntimeError("No space left on device"), 75, "no space left on device"),  # what netCDF-C says
    (MemoryError(), 75, "out of memory"),
    (OSError(errno.EROFS, "Read-only file system"), 2, "read-only file system"),
])
def test_a_failed_block_write_closes_the_store_without_losing_a_stored_run(tmp_path, monkeypatch, failure, code,
                                                                           words):
    store = ResultsStore(tmp_path, FakeStudy(), plan(), TIMES, block_size=2)
    for i in range(4):
        store.append(result(i))
    real = fmuq.checkpoint.RecordFile.append_blocks

    def half_then_fail(file, start, parts):
        # a torn record: its run index reaches the file, the rest never, and the record count is raised
        # as if the header had reached the disk first (the worst order a crash can leave)
        os.pwrite(file.fd, (7).to_bytes(4, "big"), file.begin + start * file.recsize)
        fmuq.nc3.write_numrecs(file.fd, start + 1)
        raise failure

    monkeypatch.setattr(fmuq.checkpoint.RecordFile, "append_blocks", half_then_fail)
    store.append(result(4))
    with pytest.raises(StoreResourceError) as info:
        store.append(result(5))
    assert info.value.exit_code == code and words in str(info.value) and "\n" not in str(info.value)
    assert str(info.value).startswith(str(tmp_path)) and "the 4 runs stored before are intact" in str(info.value)
    store.close()
    store.close()
    monkeypatch.setattr(fmuq.checkpoint.RecordFile, "append_blocks", real)
    assert read_checkpoint(tmp_path).status.values.tolist() == ["ok"] * 4 + ["pending"] * 4


@pytest.mark.parametrize("stage", ["finish", "preparation"])
def test_statistics_or_results_on_a_full_disk_are_one_line_and_leave_no_temp_file(tmp_path, monkeypatch, stage):
    """Also results.nc's: when its last part fails (finalise's own thread) and when its first part, prepared
    in the background while the runs go (fmuq.results_file), failed: the error is finalise's, in one line."""
    ds = xr.Dataset({"mean": ("time", TIMES)})

    def hdf_error(*args, **kwargs):
        raise RuntimeError("NetCDF: HDF error")  # HDF5 does not say why: the free space tells

    class Full:
        f_bavail, f_frsize = 0, 4096

    monkeypatch.setattr(xr.Dataset, "to_netcdf", hdf_error)
    monkeypatch.setattr(os, "statvfs", lambda path: Full())
    with pytest.raises(StoreResourceError, match="no space left on device while writing statistics.nc; the runs "
                                                 "are kept in results.nc") as info:
        write_dataset(ds, tmp_path / "statistics.nc")
    assert info.value.exit_code == 75 and list(tmp_path.iterdir()) == []

    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES) as store:
        if stage == "preparation":  # the temporary file is created, then its first variable fails
            monkeypatch.setattr(fmuq.results_file, "put_variable", hdf_error)
            store.prepare_results()
        for i in range(8):
            store.append(result(i))
        if stage == "finish":  # status, message and seconds are written by finalise's thread
            monkeypatch.setattr(fmuq.results_file, "put_variable", hdf_error)
        with pytest.raises(StoreResourceError, match="while writing results.nc; all 8 runs are stored in "
                                                     "checkpoint.nc"):
            store.finalise()
    assert not (tmp_path / "results.nc").exists() and not (tmp_path / "results.nc.tmp").exists()
    assert read_checkpoint(tmp_path).status.values.tolist() == ["ok"] * 8


def _mount_tmpfs(where: Path, size: str, remount: bool = False) -> bool:
    options = f"remount,size={size}" if remount else f"size={size}"
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True)
    return done.returncode == 0


@pytest.mark.parametrize("size, file", [("12k", ""), ("120k", "the report")])  # statistics.nc: above
def test_fmuq_run_on_a_full_tmpfs_exits_75_and_resumes_once_there_is_room(tmp_path, size, file):
    mount = tmp_path / "small"
    mount.mkdir()
    if not _mount_tmpfs(mount, size):
        pytest.skip("cannot mount a tmpfs here (not root, or no mount namespace)")
    try:
        fmu = build_pythonfmu(FMUS / "resume_counter.py", tmp_path / "build")
        study = write_study(tmp_path, fmu, "full")
        study.write_text(study.read_text().replace(str(tmp_path / "full"), str(mount / "out")))
        log = tmp_path / "evaluations.log"
        full = fmuq_run(study, log, "--executor", "serial", sleep=0.0)
        assert full.returncode == 75, full.stderr
        line = full.stderr.strip()
        assert "\n" not in line and "Traceback" not in line
        assert line.startswith(f"fmuq: error: {mount / 'out'}: no space left on device while writing {file}")
        assert "run the same command again" in line
        stored = read_checkpoint(mount / "out")
        nominal = float(stored["p"].values[-1])  # the checks before the runs (fmuq.preflight) evaluate it too
        kept = {float(p) for p, s in zip(stored["p"].values, stored.status.values) if s == "ok"} - {nominal}
        before = evaluations(log)
        assert _mount_tmpfs(mount, "20m", remount=True)
        again = fmuq_run(study, log, "--executor", "serial", sleep=0.0)
        assert again.returncode == 0, again.stderr
        after = evaluations(log)
        assert all(after[p] == before[p] == 1 for p in kept), "a run stored before the disk filled was run again"
        results = xr.load_dataset(mount / "out" / "results.nc")
        assert list(results.status.values) == ["ok"] * RUNS
        assert (mount / "out" / "summary.md").exists()
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)
