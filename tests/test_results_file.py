"""results.nc written in two parts (fmuq.results_file): the same file as the one-shot writer, and what a kill
or a store closed early leaves behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr

from fmuq.diskio import write_netcdf4
from fmuq.results_file import ResultsFile
from fmuq.runtable import RunTable, coordinates
from fmuq.store import ResultsStore, StoreMeta
from test_store import TIMES, FakeStudy, plan, result

TESTS = Path(__file__).parent


def _library_view(path: Path) -> dict:
    """Everything the netCDF library says about a file, in its order: dimensions, variables (type,
    dimensions, attributes, values as bytes) and the global attributes."""
    with netCDF4.Dataset(path) as nc:
        nc.set_auto_maskandscale(False)
        return {"dims": [(name, len(d)) for name, d in nc.dimensions.items()],
                "vars": [(name, str(v.dtype), v.dimensions, [(k, repr(v.getncattr(k))) for k in v.ncattrs()],
                          np.asarray(v[:]).tobytes()) for name, v in nc.variables.items()],
                "attrs": [(k, repr(nc.getncattr(k))) for k in nc.ncattrs()]}


def _table() -> RunTable:
    """Two outputs of five runs: ok runs, a failure with a non-ASCII message, a run never recorded (pending),
    NaN outputs, and a run recorded twice (its last record holds)."""
    table = RunTable(5, 2, len(TIMES))
    rng = np.random.default_rng(7)
    message = np.zeros((5, 240), np.uint8)
    text = "déjà vu: solver failed".encode()
    message[2, :len(text)] = np.frombuffer(text, np.uint8)
    outputs = rng.normal(size=(2, 5, len(TIMES)))
    outputs[:, 2] = np.nan
    table.add(np.array([0, 1, 2, 3, 1]), np.array([1, 1, 2, 1, 1]), rng.random(5), message, outputs)
    return table


@pytest.mark.parametrize("background", [True, False])
def test_the_two_part_file_is_the_file_written_whole(tmp_path, background):
    """Prepared in a background thread (or on finish's thread) and finished, the file is byte for byte in
    the library's view what diskio.write_netcdf4 writes from the final dataset: same dimensions, variables,
    order, attributes and values; and the dataset the parts make is the one RunTable.dataset makes."""
    table, names = _table(), ["k", "c"]
    germ, physical = np.linspace(-1, 1, 10).reshape(5, 2), np.arange(10.0).reshape(5, 2)
    attrs = {"study_text": "[model]\nfmu = 'x.fmu'\n", "seed": 3, "flag": 1}
    variable_attrs = {"y": {"units": "m", "long_name": "position"}, "a.b[1]": {"units": "N"}}
    outputs = ["y", "a.b[1]"]
    whole = table.dataset(TIMES, outputs, names, germ, physical, attrs, variable_attrs)
    write_netcdf4(whole, tmp_path / "whole.nc")

    file = ResultsFile.of_store(tmp_path / "parts.nc", TIMES, outputs, variable_attrs,
                                coordinates(5, TIMES, names, germ, physical), attrs)
    if background:
        file.start()
    variables = table.variables(outputs, variable_attrs)
    file.finish(variables, {k: whole.attrs[k] for k in ("created", "status_counts")})
    file.sync().result()
    file.close()
    assert _library_view(tmp_path / "parts.nc") == _library_view(tmp_path / "whole.nc")
    made = xr.Dataset(variables, file.coords, whole.attrs)
    xr.testing.assert_identical(made, whole)
    xr.testing.assert_identical(xr.load_dataset(tmp_path / "parts.nc"), xr.load_dataset(tmp_path / "whole.nc"))
    assert xr.load_dataset(tmp_path / "parts.nc").message.values[2] == "déjà vu: solver failed"


KILLED_WRITER = textwrap.dedent("""
    import os, signal, sys
    sys.path.insert(0, {tests!r})
    from test_store import FakeStudy, plan, result, TIMES
    from fmuq.store import ResultsStore
    store = ResultsStore({folder!r}, FakeStudy(), plan(40), TIMES, block_size=5)
    store.prepare_results()
    store._results._prepared.result()  # results.nc.tmp holds its coordinates and definitions
    for i in range(20):
        store.append(result(i))
    store.flush()
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_a_kill_while_results_tmp_is_open_leaves_no_results_and_the_next_run_writes_the_right_one(tmp_path):
    """SIGKILL while results.nc's temporary file is open (prepared, the runs going): no results.nc appears,
    the checkpoint keeps its 20 runs, and the resumed study's results.nc equals an uninterrupted study's
    (the stale temporary file is overwritten, never renamed, and gone afterwards). Also a store closed
    without finalise() removes its prepared file."""
    folder = tmp_path / "killed"
    done = subprocess.run([sys.executable, "-c", KILLED_WRITER.format(tests=str(TESTS), folder=str(folder))],
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}, timeout=120)
    assert done.returncode == -signal.SIGKILL
    stale = folder / "results.nc.tmp"
    assert stale.exists() and not (folder / "results.nc").exists()
    stale_bytes = stale.read_bytes()
    with ResultsStore(folder, FakeStudy(), plan(40), TIMES) as store:
        assert store.pending() == list(range(20, 40))
        store.prepare_results()
        for i in range(20, 40):
            store.append(result(i))
        resumed = store.finalise()
    assert not stale.exists()

    with ResultsStore(tmp_path / "whole", FakeStudy(), plan(40), TIMES) as store:
        for i in range(40):
            store.append(result(i))
        whole = store.finalise()
    on_disk, reference = xr.load_dataset(folder / "results.nc"), xr.load_dataset(tmp_path / "whole" / "results.nc")
    for ds in (on_disk, reference, resumed, whole):
        ds.attrs.pop("created")
    xr.testing.assert_identical(on_disk, reference)
    xr.testing.assert_identical(resumed, whole)
    np.testing.assert_array_equal(on_disk["y"].values, np.arange(40)[:, None] + TIMES[None, :])  # result(i)'s
    assert list(on_disk.status.values) == ["ok"] * 40
    assert (folder / "results.nc").read_bytes() != stale_bytes

    with ResultsStore(tmp_path / "unfinished", FakeStudy(), plan(40), TIMES, meta=StoreMeta()) as store:
        store.prepare_results()
        store.append(result(0))
    assert sorted(p.name for p in (tmp_path / "unfinished").iterdir()) == [".lock", "checkpoint.nc"]
