"""The results store: block-wise checkpoint, survival of SIGKILL, resume, refusal of a changed study."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr

from fmuq.fmu import RunResult
from fmuq.plan import Plan
from fmuq.store import ResultsStore, StoreError, StoreMeta, read_checkpoint, read_completed

REPO = Path(__file__).resolve().parents[1]
TIMES = np.linspace(0.0, 1.0, 11)


@dataclass
class FakeStudy:
    """What the store needs of a Study (the store knows nothing of FMUs)."""

    digest: str = "digest-1"
    text: str = "[model]\nfmu = 'x.fmu'\n"
    path: Path = Path("study.toml")
    outputs: list = field(default_factory=lambda: ["y", "a.b[1]"])

    def physical_values(self, xi):
        return {"k": 10.0 + np.asarray(xi)[:, 0]}


def plan(runs: int = 8) -> Plan:
    return Plan("montecarlo", np.linspace(-1, 1, runs)[:, None], ["k"], {"seed": 3, "flag": True})


def result(i: int, status: str = "ok", message: str = "") -> RunResult:
    outputs = None if status != "ok" else {"y": i + TIMES, "a.b[1]": -i * TIMES}
    return RunResult(i, status, message, outputs, 0.001 * i)


def test_blocks_resume_and_final_dataset(tmp_path):
    meta = StoreMeta("{guid}", "abc", {"y": {"units": "m", "long_name": "position"}})
    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES, meta=meta, block_size=3) as store:
        for i in (5, 0, 2, 7):
            store.append(result(i))
        assert read_completed(tmp_path) == {5, 0, 2}  # one block of 3 is on disk, one run buffered
    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES, meta=meta, block_size=3) as store:
        assert store.completed == {0, 2, 5, 7}
        assert store.pending() == [1, 3, 4, 6]
        store.append(result(1, "timeout", "no result after 2 s; worker killed"))
        store.append(result(3, "crashed", "é" * 500))
        store.append(result(4))
        store.append(result(6, "nonfinite", "output 'y' is nan"))
        ds = store.finalise()
    on_disk = xr.load_dataset(tmp_path / "results.nc")
    with netCDF4.Dataset(tmp_path / "results.nc") as nc:
        assert nc.data_model == "NETCDF4"
    for d in (ds, on_disk):
        assert list(d.run.values) == list(range(8))
        assert list(d.status.values) == ["ok", "timeout", "ok", "crashed", "ok", "ok", "nonfinite", "ok"]
        assert d.message.values[1] == "no result after 2 s; worker killed"
        assert d.message.values[3].startswith("ééé") and len(d.message.values[3].encode()) <= 240
        ok = d.status.values == "ok"
        np.testing.assert_array_equal(d["y"].values[ok], d.run.values[ok, None] + TIMES[None, :])
        np.testing.assert_array_equal(d["a.b[1]"].values[ok], -d.run.values[ok, None] * TIMES[None, :])
        assert np.isnan(d["y"].values[~ok]).all()
        assert d["y"].attrs["units"] == "m" and d["y"].attrs["long_name"] == "position"
        np.testing.assert_array_equal(d["xi_k"].values, np.linspace(-1, 1, 8))
        np.testing.assert_array_equal(d["k"].values, 10 + np.linspace(-1, 1, 8))
        assert d.attrs["study_digest"] == "digest-1" and d.attrs["fmu_guid"] == "{guid}"
        assert d.attrs["seed"] == 3 and d.attrs["flag"] == 1 and d.attrs["created"].startswith("20")
        np.testing.assert_array_equal(d["seconds"].values, 0.001 * np.arange(8))


def test_a_checkpoint_reads_as_a_results_dataset_on_its_own(tmp_path):
    meta = StoreMeta("{guid}", "abc", {"y": {"units": "m"}})
    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES, meta=meta, block_size=2) as store:
        inode = (tmp_path / "checkpoint.nc").stat().st_ino
        for i in (3, 1, 6, 0):
            store.append(result(i, "ok" if i else "failed", "boom" if not i else ""))
        partial = read_checkpoint(tmp_path)  # while the writer still holds the file
        assert (tmp_path / "checkpoint.nc").stat().st_ino == inode  # appended in place, never rewritten
    assert list(partial.status.values) == ["failed", "ok", "pending", "ok", "pending", "pending", "ok",
                                           "pending"]
    assert partial.message.values[0] == "boom" and partial["y"].attrs["units"] == "m"
    np.testing.assert_array_equal(partial["y"].values[3], 3 + TIMES)
    np.testing.assert_array_equal(partial["k"].values, 10 + np.linspace(-1, 1, 8))
    assert partial.attrs["fmu_guid"] == "{guid}" and partial.attrs["seed"] == 3


def test_changed_study_or_design_refuses_to_resume(tmp_path):
    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES) as store:
        store.append(result(0))
    with pytest.raises(StoreError, match=r"different version of the study .*--fresh") as info:
        ResultsStore(tmp_path, FakeStudy(digest="digest-2"), plan(), TIMES)
    assert "\n" not in str(info.value)
    with pytest.raises(StoreError, match="different design"):
        ResultsStore(tmp_path, FakeStudy(), plan(9), TIMES)
    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES) as store:
        store.finalise()
    with ResultsStore(tmp_path, FakeStudy(digest="digest-2"), plan(), TIMES, fresh=True) as store:
        assert store.completed == set() and not (tmp_path / "results.nc").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".lock", "checkpoint.nc"]  # the old files are gone
    (tmp_path / ".results.nc.stale").write_bytes(b"left by a kill")
    ResultsStore(tmp_path, FakeStudy(digest="digest-2"), plan(), TIMES).close()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".lock", "checkpoint.nc"]


def test_one_writer_per_results_folder(tmp_path):
    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES):
        with pytest.raises(StoreError, match="another fmuq run"):
            ResultsStore(tmp_path, FakeStudy(), plan(), TIMES)


WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_store import FakeStudy, plan, result, TIMES
    from fmuq.store import ResultsStore
    store = ResultsStore({folder!r}, FakeStudy(), plan(100000), TIMES, block_size=7, flush_seconds=1e9)
    i = len(store.completed)
    print("ready", flush=True)
    while True:
        store.append(result(i))
        i += 1
""")


@pytest.mark.parametrize("delay", [0.05, 0.2, 0.5])
def test_sigkill_at_any_moment_leaves_every_synced_run_readable(tmp_path, delay):
    """A writer appending blocks as fast as it can is killed at an arbitrary moment, twice."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    script = WRITER.format(tests=str(Path(__file__).parent), folder=str(tmp_path))
    for _ in range(2):  # the second writer resumes after the first kill
        writer = subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE)
        assert writer.stdout.readline().strip() == b"ready"
        time.sleep(delay)
        writer.send_signal(signal.SIGKILL)
        writer.wait()
        done = read_completed(tmp_path)
        assert done == set(range(len(done))) and len(done) % 7 == 0
    assert len(done) > 0
    ds = read_checkpoint(tmp_path)  # readable without the study or a lock
    ok = ds.status.values == "ok"
    assert set(ds.status.values[~ok]) == {"pending"}
    assert ok.sum() == len(done)
    np.testing.assert_array_equal(ds["y"].values[ok], ds.run.values[ok, None] + TIMES[None, :])


def test_records_that_never_reached_the_disk_are_not_counted(tmp_path):
    """A record region past the data the kernel got reads as zeros: status code 0 ('pending')."""
    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES, block_size=1) as store:
        store.append(result(4))
    with netCDF4.Dataset(tmp_path / "checkpoint.nc", "a") as nc:  # simulate: numrecs grew, data did not
        nc["run_index"][1] = 0
        nc["status_code"][1] = 0
    assert read_completed(tmp_path) == {4}
    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES) as store:
        assert store.completed == {4} and 0 in store.pending()
        assert store.dataset().status.values[0] == "pending"


def nested(runs: int) -> Plan:
    """The first `runs` rows of one nested design (a Sobol-like sequence grows by appending rows)."""
    return Plan("montecarlo", np.sin(np.arange(1.0, 21.0))[:runs, None], ["k"], {"seed": 3})


def test_a_plan_that_extends_the_stored_one_keeps_every_run_and_adds_the_new_ones(tmp_path):
    with ResultsStore(tmp_path, FakeStudy(), nested(8), TIMES, block_size=3) as store:
        for i in range(8):
            store.append(result(i, "failed" if i == 3 else "ok", "boom" if i == 3 else ""))
    inode = (tmp_path / "checkpoint.nc").stat().st_ino
    with ResultsStore(tmp_path, FakeStudy(), nested(14), TIMES, block_size=3) as store:
        assert store.rebuilt == "extended"
        assert store.completed == set(range(8)) and store.pending() == list(range(8, 14))
        for i in store.pending():
            store.append(result(i))
        ds = store.finalise()
    assert (tmp_path / "checkpoint.nc").stat().st_ino != inode  # rebuilt beside and renamed into place
    assert list(ds.status.values) == ["ok"] * 3 + ["failed"] + ["ok"] * 10
    ok = ds.status.values == "ok"
    np.testing.assert_array_equal(ds["y"].values[ok], ds.run.values[ok, None] + TIMES[None, :])
    np.testing.assert_array_equal(ds["xi_k"].values, np.sin(np.arange(1.0, 15.0)))
    np.testing.assert_array_equal(ds["k"].values, 10 + np.sin(np.arange(1.0, 15.0)))
    np.testing.assert_array_equal(read_checkpoint(tmp_path)["seconds"].values, 0.001 * np.arange(14))

    # a shorter plan that begins the stored one sees its own runs; the file keeps the others
    with ResultsStore(tmp_path, FakeStudy(), nested(5), TIMES) as store:
        assert store.rebuilt == "" and store.completed == set(range(5)) and store.pending() == []
        assert store.dataset().sizes["run"] == 5
    with ResultsStore(tmp_path, FakeStudy(), nested(20), TIMES) as store:
        assert store.completed == set(range(14)) and store.pending() == list(range(14, 20))

    # not an extension: the first rows differ
    with pytest.raises(StoreError, match="different design"):
        ResultsStore(tmp_path, FakeStudy(), Plan("montecarlo", np.cos(np.arange(1.0, 21.0))[:, None], ["k"]),
                     TIMES)


def test_an_extension_that_fails_midway_leaves_the_stored_checkpoint(tmp_path, monkeypatch):
    import fmuq.checkpoint

    with ResultsStore(tmp_path, FakeStudy(), nested(6), TIMES) as store:
        for i in range(6):
            store.append(result(i))
    before = (tmp_path / "checkpoint.nc").read_bytes()

    def torn(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fmuq.checkpoint, "append_records", torn)
    with pytest.raises(StoreError, match=r"no space left on device while writing checkpoint.nc.*run the same"):
        ResultsStore(tmp_path, FakeStudy(), nested(12), TIMES)
    monkeypatch.undo()
    assert (tmp_path / "checkpoint.nc").read_bytes() == before
    assert not (tmp_path / "checkpoint.nc.tmp").exists()
    with ResultsStore(tmp_path, FakeStudy(), nested(12), TIMES) as store:
        assert store.completed == set(range(6)) and store.pending() == list(range(6, 12))


@dataclass
class RefinedStudy(FakeStudy):
    """A study whose design options changed (digest) while what makes a run did not (runs_digest)."""

    runs_digest: str = "runs-1"


def test_a_changed_design_that_extends_the_runs_is_accepted_only_with_the_same_runs_digest(tmp_path):
    with ResultsStore(tmp_path, RefinedStudy(), nested(4), TIMES) as store:
        for i in range(4):
            store.append(result(i))
    with pytest.raises(StoreError, match="different version of the study"):
        ResultsStore(tmp_path, RefinedStudy(digest="digest-2", runs_digest="runs-2"), nested(8), TIMES)
    with ResultsStore(tmp_path, RefinedStudy(digest="digest-2"), nested(8), TIMES) as store:
        assert store.completed == set(range(4)) and store.pending() == [4, 5, 6, 7]
        assert store.dataset().attrs["study_digest"] == "digest-2"
    assert read_checkpoint(tmp_path).attrs["study_digest"] == "digest-2"
    with pytest.raises(StoreError, match="different version of the study"):  # a study without runs_digest
        ResultsStore(tmp_path, FakeStudy(digest="digest-3"), nested(8), TIMES)


def test_blocks_by_time_and_by_buffer_size(tmp_path, monkeypatch):
    """Without block_size a block holds what arrived since the previous one (fast runs: one write for
    many; a run after flush_seconds is written at once), bounded by the size of the buffered outputs."""
    import fmuq.store as store_module

    with ResultsStore(tmp_path / "time", FakeStudy(), plan(8), TIMES, flush_seconds=0.3) as store:
        for i in range(3):
            store.append(result(i))
        assert read_completed(tmp_path / "time") == set()  # buffered: the previous block is recent
        time.sleep(0.35)
        store.append(result(3))
        assert read_completed(tmp_path / "time") == {0, 1, 2, 3}
    row = 8 * len(TIMES) * 2 + 240  # two outputs and the message
    monkeypatch.setattr(store_module, "BUFFER_BYTES", 3 * row)
    with ResultsStore(tmp_path / "size", FakeStudy(), plan(8), TIMES, flush_seconds=1e9) as store:
        for i in range(7):
            store.append(result(i))
        assert read_completed(tmp_path / "size") == set(range(6))  # two blocks of three
