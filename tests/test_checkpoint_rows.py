"""The checkpoint's records written as whole byte rows (fmuq.checkpoint.RecordFile, fmuq.nc3) instead of
through netCDF-C: the file stays a netCDF file that the netCDF library reads record for record, checkpoints
written through netCDF-C (fmuq before) resume, and a SIGKILL at any moment of a row write loses nothing
that a resume does not recompute to the same bytes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr
from test_store import TIMES, FakeStudy, plan, result

from fmuq.checkpoint import record_sums
from fmuq.fmu import RunResult
from fmuq.records import CODES, RecordPacker
from fmuq.runtable import RunTable
from fmuq.store import ResultsStore, read_checkpoint, read_completed

REPO = Path(__file__).resolve().parents[1]
FIELDS = ("y", "a.b[1]", "status", "message", "seconds", "xi_k", "k")


def mixed(i: int) -> RunResult:
    """Run i as every writer here makes it: ok, failed with a message, or nonfinite with outputs."""
    status = ("ok", "ok", "failed", "ok", "nonfinite")[i % 5]
    r = result(i, "ok" if status == "nonfinite" else status, f"run {i}: é broke" if status == "failed" else "")
    if status == "nonfinite":
        r.status, r.outputs["y"] = "nonfinite", np.where(TIMES > 0.5, np.nan, r.outputs["y"])
    return r


def same(a: xr.Dataset, b: xr.Dataset) -> bool:
    return all(np.array_equal(a[name].values, b[name].values, equal_nan=a[name].dtype.kind == "f") for name in FIELDS)


def library_records(folder: Path) -> dict[str, np.ndarray]:
    """Every record variable as netCDF-C reads it (the independent reader)."""
    with netCDF4.Dataset(folder / "checkpoint.nc") as nc:
        nc.set_auto_mask(False)
        return {name: np.asarray(v[:]) for name, v in nc.variables.items() if v.dimensions[:1] == ("record",)}


@pytest.mark.parametrize("arrival", ["runs", "blocks"])
def test_rows_written_directly_are_the_records_the_netcdf_library_reads(tmp_path, arrival):
    """Runs handed over one by one, or as workers' blocks mixed with single runs (blocks split across the
    writes of at most block_size records, a write taking rows of several blocks)."""
    order = [5, 0, 7, 2, 3, 1, 4, 6, 2]  # run 2 twice: the later record wins
    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES, block_size=4, flush_seconds=1e9) as store:
        if arrival == "runs":
            for i in order:
                store.append(mixed(i))
        else:
            pack = store.packer()
            store.append_block(pack([mixed(i) for i in order[:3]]))
            store.append(mixed(order[3]))
            store.append_block(pack([mixed(i) for i in order[4:6]]))
            store.append_block(pack([mixed(i) for i in order[6:]]))
        ds = store.finalise()
    got = library_records(tmp_path)
    assert len(got["run_index"]) == len(order)
    np.testing.assert_array_equal(got["run_index"], order)
    truth = [mixed(i) for i in order]
    np.testing.assert_array_equal(got["status_code"], [CODES[r.status] for r in truth])
    np.testing.assert_array_equal(got["seconds"], [r.seconds for r in truth])
    for k, name in enumerate(["y", "a.b[1]"]):
        expected = np.array([r.outputs[name] if r.outputs else np.full(len(TIMES), np.nan) for r in truth])
        np.testing.assert_array_equal(got[f"output_{k}"], expected)
    text = [bytes(m).rstrip(b"\0").decode() for m in got["message"].view(np.uint8).reshape(len(order), -1)]
    assert text == [r.message for r in truth]
    message = got["message"].view(np.uint8).reshape(len(order), -1)
    np.testing.assert_array_equal(got["checksum"], record_sums(got["run_index"], got["status_code"], got["seconds"],
                                                               message, [got["output_0"], got["output_1"]]))
    on_disk = xr.load_dataset(tmp_path / "results.nc")
    assert same(ds, on_disk) and same(read_checkpoint(tmp_path), ds)
    assert list(ds.status.values) == [mixed(i).status for i in range(8)]


def write_through_netcdf_c(folder: Path, runs: list[int]) -> None:
    """A checkpoint whose records netCDF-C wrote, variable by variable, as fmuq did before the row writer."""
    ResultsStore(folder, FakeStudy(), plan(), TIMES).close()  # the empty checkpoint (created by netCDF-C)
    records = RecordPacker(["y", "a.b[1]"], len(TIMES))([mixed(i) for i in runs])
    with netCDF4.Dataset(folder / "checkpoint.nc", "a") as nc:
        nc.set_fill_off()
        for first in range(0, len(runs), 3):
            rows = slice(first, min(first + 3, len(runs)))
            nc["run_index"][rows] = records.index[rows].astype(np.int32)
            nc["status_code"][rows] = records.code[rows].astype(np.int8)
            nc["seconds"][rows] = records.seconds[rows]
            nc["message"][rows, :] = records.message[rows].view("S1")
            for k in range(2):
                nc[f"output_{k}"][rows, :] = records.outputs[k, rows]
            nc["checksum"][rows, :] = records.sums[rows]
            nc.sync()


def test_a_checkpoint_written_through_netcdf_c_resumes_and_grows_by_rows(tmp_path):
    write_through_netcdf_c(tmp_path / "old", [6, 1, 3, 0, 4])
    with ResultsStore(tmp_path / "old", FakeStudy(), plan(), TIMES, block_size=2) as store:
        assert store.completed == {0, 1, 3, 4, 6} and store.pending() == [2, 5, 7]
        for i in store.pending():
            store.append(mixed(i))
        resumed = store.finalise()
    with ResultsStore(tmp_path / "new", FakeStudy(), plan(), TIMES) as store:
        for i in range(8):
            store.append(mixed(i))
        uninterrupted = store.finalise()
    assert same(resumed, uninterrupted)
    got = library_records(tmp_path / "old")  # netCDF-C's records and the row writer's, one valid file
    np.testing.assert_array_equal(got["run_index"], [6, 1, 3, 0, 4, 2, 5, 7])
    assert same(read_checkpoint(tmp_path / "old"), uninterrupted)


def create_through_netcdf_c(path: Path, times, germ, physical, n_outputs: int, attrs: dict) -> None:
    """The empty checkpoint as netCDF-C writes it (fmuq's create before it wrote the header itself)."""
    from fmuq.checkpoint import LAYOUT, _header_digest, plan_digest

    with netCDF4.Dataset(path, "w", format="NETCDF3_64BIT_OFFSET") as nc:
        for name, size in (("record", None), ("time", len(times)), ("run", germ.shape[0]), ("germ", germ.shape[1]),
                           ("message_bytes", 240), ("checksum_words", 2)):
            nc.createDimension(name, size)
        nc.createVariable("time", "f8", ("time",))[:] = times
        nc.createVariable("germ", "f8", ("run", "germ"))[:] = germ
        nc.createVariable("physical", "f8", ("run", "germ"))[:] = physical
        for name, dtype, dims in (("run_index", "i4", ("record",)), ("status_code", "i1", ("record",)),
                                  ("seconds", "f8", ("record",)), ("message", "S1", ("record", "message_bytes")),
                                  *[(f"output_{k}", "f8", ("record", "time")) for k in range(n_outputs)],
                                  ("checksum", "i4", ("record", "checksum_words"))):
            nc.createVariable(name, dtype, dims)
        nc.setncatts({**attrs, "fmuq_checkpoint_layout": LAYOUT, "plan_checksum": plan_digest(times, germ, physical)})
        nc.setncattr("header_checksum", _header_digest(nc))


def view(path: Path) -> dict:
    """What the netCDF library reads of a file: dimensions, variables (type, dims, values), attributes."""
    with netCDF4.Dataset(path) as nc:
        nc.set_auto_mask(False)
        return {"format": nc.data_model,
                "dims": {name: (len(d), d.isunlimited()) for name, d in nc.dimensions.items()},
                "vars": {name: (v.dtype, v.dimensions, np.asarray(v[:]).tolist()) for name, v in nc.variables.items()},
                "attrs": {k: (type(nc.getncattr(k)), str(nc.getncattr(k))) for k in nc.ncattrs()}}


def test_the_checkpoint_header_fmuq_writes_is_the_one_netcdf_c_writes(tmp_path):
    from fmuq import checkpoint as ckpt

    rng = np.random.default_rng(2)
    times, germ = np.linspace(0, 2, 13), rng.standard_normal((9, 3))
    attrs = {"study_digest": "é" * 7, "runs_digest": "", "outputs": '["y", "a.b[1]", "z"]', "odd": "abc"}
    ckpt.create(tmp_path / "fmuq.nc", times, germ, germ * 2 + 1, 3, attrs)
    create_through_netcdf_c(tmp_path / "netcdf_c.nc", times, germ, germ * 2 + 1, 3, attrs)
    assert view(tmp_path / "fmuq.nc") == view(tmp_path / "netcdf_c.nc")  # header_checksum included
    with netCDF4.Dataset(tmp_path / "fmuq.nc") as nc:
        ckpt.verify_header(nc)


def test_the_table_keeps_the_last_record_of_each_run():
    rng = np.random.default_rng(4)
    table = RunTable(6, 1, 3)
    truth: dict[int, tuple] = {}
    for _ in range(5):
        index = rng.integers(0, 9, size=7)  # runs 6..8 are beyond the plan; repeats within a call
        code, seconds = rng.integers(1, 5, size=7), rng.random(7)
        message = np.zeros((7, 240), np.uint8)
        message[::2, 0] = rng.integers(65, 90, size=4)
        outputs = rng.random((1, 7, 3))
        table.add(index, code, seconds, message, outputs)
        for r, i in enumerate(index.tolist()):
            if i < 6:
                truth[i] = (code[r], seconds[r], bytes(message[r]).rstrip(b"\0"), outputs[0, r])
    assert table.done().tolist() == sorted(truth)
    for i, (code, seconds, text, values) in truth.items():
        assert table.code[i] == code and table.seconds[i] == seconds
        assert table.messages.get(i, b"") == text
        np.testing.assert_array_equal(table.outputs[0, i], values)


KILLED_WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_checkpoint_rows import mixed
    from test_store import FakeStudy, plan, TIMES
    from fmuq.store import ResultsStore
    store = ResultsStore({folder!r}, FakeStudy(), plan({runs}), TIMES, flush_seconds=0.0)
    pending = store.pending()
    packer = store.packer()
    rng = np.random.default_rng(len(pending))
    print("ready", flush=True)
    while pending:
        size = int(rng.integers(1, 400))
        store.append_block(packer([mixed(i) for i in pending[:size]]))  # a worker's block: one row write
        pending = pending[size:]
    store.finalise()
    store.close()
    print("done", flush=True)
""")


def test_sigkill_during_row_writes_then_resume_equals_an_uninterrupted_run(tmp_path):
    """Writers that append blocks of up to 400 rows (one pwrite each) are SIGKILLed at random moments,
    each resuming the last one's checkpoint; after every kill the file is a netCDF file whose valid
    records are runs 0.. in order, and the final results equal an uninterrupted run bit for bit."""
    runs = 12000
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    script = KILLED_WRITER.format(tests=str(Path(__file__).parent), folder=str(tmp_path / "killed"), runs=runs)
    rng = np.random.default_rng(11)
    kills, kept = 0, 0
    while kills < 5:
        writer = subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE)
        assert writer.stdout.readline().strip() == b"ready"
        time.sleep(float(rng.uniform(0.0, 0.25)))
        writer.send_signal(signal.SIGKILL)
        writer.wait()
        if writer.returncode == 0:
            break  # it finished first
        kills += 1
        done = read_completed(tmp_path / "killed")
        assert done == set(range(len(done)))  # no hole: blocks are written in order, each whole or not at all
        assert len(done) >= kept  # a kill never loses what an earlier one left
        kept = len(done)
        results = tmp_path / "killed" / "results.nc"  # killed while finalising: the old file or none
        assert not results.exists() or xr.load_dataset(results).sizes["run"] == runs
        with netCDF4.Dataset(tmp_path / "killed" / "checkpoint.nc") as nc:  # still a netCDF file
            assert len(nc.dimensions["record"]) >= len(done)
    assert kept > 0
    subprocess.run([sys.executable, "-c", script], env=env, check=True, capture_output=True, timeout=300)
    with ResultsStore(tmp_path / "whole", FakeStudy(), plan(runs), TIMES) as store:
        store.append_block(store.packer()([mixed(i) for i in range(runs)]))
        uninterrupted = store.finalise()
    resumed = xr.load_dataset(tmp_path / "killed" / "results.nc")
    assert same(resumed, uninterrupted)
    np.testing.assert_array_equal(library_records(tmp_path / "killed")["run_index"][-1:], [runs - 1])
