"""results.nc in two parts: what the plan fixes, written while the workers start; what the runs give, at the end.

Why: written whole after the last run, results.nc took 10-13 ms for 3000 one-output runs, and little of it
was the values: opening the file, defining about ten variables (0.2-0.4 ms each), the coordinates, the
attributes and HDF5's first write (about 2 ms) cost the same for any outcome. At 5000 runs/s that alone is
2 % of a 3000-run study's wall time. ResultsFile.start() writes that part under the temporary name in a
background thread while the study's thread waits for its first results; finish() writes the outputs, status,
message and seconds and the last attributes, and closes. The store then has the file fsync'ed and renamed
(fmuq.store). The file is the one fmuq.diskio.write_netcdf4 writes from the final dataset
(tests/test_results_file.py compares them).

Threads: HDF5 as netCDF4-python loads it is not thread-safe. The preparation holds diskio.NETCDF_LOCK, and
a caller starts it only when its own thread has no other netCDF work before finish() (run_study: after the
preflight, before the runs). Nothing here renames: a kill leaves at most the temporary file, which the next
preparation overwrites.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np
import xarray as xr

from fmuq.diskio import (NETCDF_LOCK, define_variable, fsync_path, open_netcdf4, put_variable, start_writeback,
                         stored_values)
from fmuq.runtable import RunTable


class ResultsFile:
    """One results.nc under its temporary name `path`: the coordinates (fmuq.runtable.coordinates) and the
    dataset attributes known before the runs, and the variables `ahead()` gives (every data variable whose
    size does not depend on the runs' values: outputs, status, seconds; as one run's values), defined, with
    that run's row written as the last run's placeholder (HDF5 allocates their storage then: the first write
    of a variable cost 0.6-1 ms more than the next); finish() writes them whole, adds the rest (the
    message, its width known only then) and closes."""

    def __init__(self, path: Path, coords: dict[str, Any], attrs: dict,
                 ahead: Callable[[], dict[str, xr.Variable]]) -> None:
        self.path = Path(path)
        self._spec, self._attrs, self._ahead = coords, attrs, ahead
        self.coords: xr.Coordinates | None = None  # the results' coordinates, made by the preparation
        self._written: dict[str, tuple[int, ...]] = {}  # variables written ahead -> their stored shape
        self._nc: netCDF4.Dataset | None = None
        self._pool: ThreadPoolExecutor | None = None
        self._prepared: Future | None = None

    @classmethod
    def of_store(cls, path: Path, times: np.ndarray, outputs: list[str], variable_attrs: dict,
                 coords: dict[str, Any], attrs: dict) -> ResultsFile:
        """The file of a store's results: ahead, a pending run's variables but the message (one run:
        what they are, their attributes and width; the placeholder row)."""
        def ahead() -> dict[str, xr.Variable]:
            pending = RunTable(1, len(outputs), len(times))
            variables = pending.variables(outputs, variable_attrs, copy=False)
            return {name: var for name, var in variables.items() if name != "message"}
        return cls(path, coords, attrs, ahead)

    def start(self) -> None:
        """Prepare in a background thread, the variables given ahead included (returns at once; once)."""
        if self._prepared is None:
            self._prepared = self._thread().submit(self._yield_then_prepare)

    def _yield_then_prepare(self) -> None:
        """On the background thread: first give the GIL back (sleep(0)), so that the study's thread, which
        waits in Thread.start() for this thread to begin, goes on at once instead of after a switch interval
        (5 ms) of this thread's Python: measured, start() then took 0.2-0.4 ms instead of 0.3-1.3 ms."""
        time.sleep(0)
        self._prepare(self._ahead())

    def _prepare(self, ahead: dict[str, xr.Variable]) -> None:
        with NETCDF_LOCK:
            coords = xr.Coordinates(self._spec)
            self._nc = nc = open_netcdf4(self.path)
            for dim, size in coords.sizes.items():
                nc.createDimension(dim, size)
            taken = [*coords, *ahead, "message"]
            for name, var in coords.items():
                put_variable(nc, name, var.variable, [], taken)
            runs = coords.sizes["run"]
            for name, var in ahead.items():  # defined, and the last run's row written: HDF5 allocates the
                data = stored_values(var.values)  # variable's storage now, not in finish()
                width = data.shape[-1] if data.dtype == "S1" else 0
                out = define_variable(nc, name, var.dims, var.dtype, var.attrs, self._extra(coords), width, taken)
                out[runs - 1] = data[0]
                self._written[name] = (runs, *data.shape[1:])
            nc.setncatts(self._attrs)
            self.coords = coords

    def finish(self, variables: dict[str, xr.Variable], attrs: dict) -> None:
        """Write the runs' variables (`variables`: those given ahead, in the same order, then the others) and
        the attributes known only now, and close the file (prepared first on this thread if start() was not
        called: then every variable is written once, here)."""
        if self._prepared is None:
            self._prepare({})
        else:
            self._prepared.result()  # raises what the preparation raised
        with NETCDF_LOCK:
            nc, extra = self._nc, self._extra(self.coords)
            last = [name for name, var in variables.items() if "time" in var.dims][-1:]  # the last output
            for name, var in variables.items():
                if name in self._written:
                    data = stored_values(var.values)
                    if data.shape != self._written[name]:  # a string wider than its placeholder: not our layout
                        raise ValueError(f"{self.path}: {name} does not fit the variable written ahead")
                    nc[name][:] = data
                else:
                    put_variable(nc, name, var, extra, [*self.coords, *variables])
                if [name] == last:  # most of the bytes: on their way to the disk while the rest is written
                    start_writeback(self.path)
            nc.setncatts(attrs)
            self._nc = None
            nc.close()

    def publish(self, target: Path, variables: dict[str, xr.Variable], attrs: dict) -> xr.Dataset:
        """finish(), then fsync the file (in the background thread, while this one makes the dataset) and
        rename it to `target`: on the disk before its name, so after a machine crash there is the old file
        or this one, complete. The results dataset (the attributes: those given first, then `attrs`)."""
        self.finish(variables, attrs)
        synced = self.sync()
        ds = xr.Dataset(variables, self.coords, {**self._attrs, **attrs})
        synced.result()
        os.replace(self.path, target)
        return ds

    def sync(self) -> Future:
        """fsync the closed file in the background thread (the caller waits before renaming it)."""
        return self._thread().submit(fsync_path, self.path)

    def discard(self) -> None:
        """Close and remove the temporary file, whatever stage it reached (also after a failure)."""
        if self._prepared is not None:
            self._prepared.exception()  # waits; its error, if any, was reported by finish()
        with NETCDF_LOCK:
            if self._nc is not None:
                try:
                    self._nc.close()
                except Exception:
                    pass
                self._nc = None
        self.path.unlink(missing_ok=True)
        self.close()

    def close(self) -> None:
        """Stop the background thread (after what it was given)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _thread(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="fmuq-results")
        return self._pool

    @staticmethod
    def _extra(coords: xr.Coordinates) -> list[str]:
        return [name for name in coords if name not in coords.dims]
