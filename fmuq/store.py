"""Where run results live: an append-only checkpoint while the study runs, results.nc at the end.

Why a classic-format checkpoint: netCDF-3 (64-bit offset) with an unlimited `record` dimension is
appended in place and its header (the record count) is only rewritten at sync, so a SIGKILL at any
moment leaves the file as it was at the last sync: every record written before is readable, the
half-written block after it is invisible. HDF5 (netCDF-4) files, by contrast, are often unreadable
after a kill mid-write. The checkpoint is created under a temporary name and renamed into place, so it
never exists half-initialised. Records are appended in blocks (never rewriting earlier ones); the
final, ordered NETCDF4 dataset is written once, atomically, by finalise().
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np
import xarray as xr

from fmuq.version import __version__
from fmuq.status import RunStatus
from fmuq.plan import Plan

CHECKPOINT = "checkpoint.nc"
RESULTS = "results.nc"
MESSAGE_BYTES = 240
_STATUSES = [s.value for s in RunStatus]
_LAYOUT = 2  # bump when the checkpoint layout changes


class StoreError(ValueError):
    """A results folder that cannot be used as asked (one line, names the file)."""


@dataclass
class StoreMeta:
    """What the results file says about its origin, beyond the study itself."""

    fmu_guid: str = ""
    fmu_sha256: str = ""
    variable_attrs: dict[str, dict[str, str]] = field(default_factory=dict)  # output -> units/long_name


def _attr(value: Any) -> Any:
    """A netCDF-storable attribute value (numbers and strings as is, the rest as JSON)."""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, (int, float, str, np.integer, np.floating)):
        return value
    if isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype.kind in "if":
        return value
    return json.dumps(value, default=str)


def _durable_replace(tmp: Path, target: Path) -> None:
    """Rename a finished file into place so that, after a machine crash, there is either the old
    file or the complete new one (fsync of the file, then of the folder holding the new name)."""
    _fsync_path(tmp)
    os.replace(tmp, target)
    _fsync_path(target.parent)


def _fsync_path(path: Path) -> None:
    """fsync a file or folder by name; best effort (Windows cannot fsync read-only handles or folders)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _clip(message: str) -> bytes:
    """UTF-8 bytes of a message, cut to the record width without splitting a character."""
    data = str(message).encode("utf-8", "replace")[:MESSAGE_BYTES]
    return data.decode("utf-8", "ignore").encode("utf-8")


class ResultsStore:
    """The results of one study in one folder: append while running, resume, finalise.

    `times` is the common output grid; `outputs` the recorded variables (named as in the study).
    """

    def __init__(self, directory: Path, study: Any, plan: Plan, times: np.ndarray,
                 meta: StoreMeta | None = None, fresh: bool = False, block_size: int = 64,
                 flush_seconds: float = 1.0, fsync_seconds: float = 5.0) -> None:
        if plan.runs < 1:
            raise StoreError(f"{directory}: the plan has no runs")
        self.directory = Path(directory)
        self.study, self.plan, self.meta = study, plan, meta or StoreMeta()
        self.times = np.asarray(times, dtype=np.float64)
        self.outputs = list(study.outputs)
        self.block_size = max(1, int(block_size or 64))
        self.flush_seconds = flush_seconds
        self.fsync_seconds = fsync_seconds
        self._last_fsync = time.monotonic()
        self._fd: int | None = None
        self.path = self.directory / CHECKPOINT
        self.results_path = self.directory / RESULTS
        self.directory.mkdir(parents=True, exist_ok=True)
        self._buffer: list[Any] = []
        self._last_flush = time.monotonic()
        self.seconds_writing = 0.0  # wall time spent in this store (benchmarks report it)
        self._nc: netCDF4.Dataset | None = None
        self._lock = self._take_lock()
        try:
            self._open(fresh)
        except BaseException:
            self.close()
            raise

    # -- opening -------------------------------------------------------------------------------

    def _open(self, fresh: bool) -> None:
        t0 = time.perf_counter()
        if fresh:
            for stale in (self.path, self.results_path):
                stale.unlink(missing_ok=True)
        if not self.path.exists():
            self._create()
        try:
            self._nc = netCDF4.Dataset(self.path, "a")
        except OSError as exc:
            raise StoreError(f"{self.path}: unreadable checkpoint ({exc}); run with --fresh "
                             f"(fresh=True) to discard it") from None
        self._nc.set_auto_mask(False)
        self._nc.set_fill_off()  # records are always written in full: no point filling them first
        self._fd = os.open(self.path, os.O_RDONLY)  # for fsync: the same inode as the netCDF handle
        self._check_same_study()
        self._records = len(self._nc.dimensions["record"])
        self.completed: set[int] = set(_valid_records(self._nc, self._records, self.plan.runs)[1].tolist())
        self.seconds_writing += time.perf_counter() - t0

    def _take_lock(self):
        """One writer per results folder: a second `fmuq run` of the same study stops at once.
        The lock goes with the process, however it ends."""
        handle = open(self.directory / ".lock", "a+")
        try:
            try:
                import fcntl
            except ImportError:  # Windows
                import msvcrt

                msvcrt.locking(handle.fileno(), msvcrt.LK_NBLCK, 1)
            else:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            raise StoreError(f"{self.directory}: another fmuq run is writing these results") from None
        return handle

    def _create(self) -> None:
        tmp = self.path.with_name(CHECKPOINT + ".tmp")
        nc = netCDF4.Dataset(tmp, "w", format="NETCDF3_64BIT_OFFSET")
        nc.createDimension("record", None)
        nc.createDimension("time", len(self.times))
        nc.createDimension("run", self.plan.runs)
        # netCDF-3 reads a size-0 dimension as unlimited: a plan without germ columns stores a dummy one
        nc.createDimension("germ", max(1, self.plan.germ.shape[1]))
        nc.createDimension("message_bytes", MESSAGE_BYTES)
        nc.createVariable("time", "f8", ("time",))[:] = self.times
        nc.createVariable("germ", "f8", ("run", "germ"))[:] = self._germ_record()
        nc.createVariable("run_index", "i4", ("record",))
        nc.createVariable("status_code", "i1", ("record",))
        nc.createVariable("seconds", "f8", ("record",))
        nc.createVariable("message", "S1", ("record", "message_bytes"))
        for k in range(len(self.outputs)):
            nc.createVariable(f"output_{k}", "f8", ("record", "time"))
        nc.createVariable("physical", "f8", ("run", "germ"))[:] = self._physical()
        # enough to rebuild the results dataset from this file alone (read_checkpoint)
        nc.setncatts({"fmuq_checkpoint_layout": _LAYOUT, "study_digest": self.study.digest,
                      "outputs": json.dumps(self.outputs), "statuses": json.dumps(_STATUSES),
                      "germ_names": json.dumps(list(self.plan.germ_names)),
                      "results_attrs": json.dumps(self._attrs(), default=str),
                      "variable_attrs": json.dumps(self.meta.variable_attrs)})
        nc.close()
        _durable_replace(tmp, self.path)

    def _physical(self) -> np.ndarray:
        values = self.study.physical_values(self.plan.germ)
        columns = [np.asarray(values.get(name, np.full(self.plan.runs, np.nan)), dtype=np.float64)
                   for name in self.plan.germ_names]
        return np.stack(columns, axis=1) if columns else np.zeros((self.plan.runs, 1))

    def _attrs(self) -> dict:
        """The dataset attributes this study and plan give (without the per-file ones)."""
        attrs = {
            "study_text": self.study.text, "study_digest": self.study.digest,
            "study_path": str(self.study.path), "method": self.plan.method,
            "fmu_guid": self.meta.fmu_guid, "fmu_sha256": self.meta.fmu_sha256,
            "fmuq_version": __version__, "germ_names": json.dumps(list(self.plan.germ_names)),
        }
        for key, value in self.plan.info.items():
            attrs.setdefault(f"plan_{key}" if key in attrs else key, _attr(value))
        return attrs

    def _germ_record(self) -> np.ndarray:
        germ = self.plan.germ
        return germ if germ.shape[1] else np.zeros((germ.shape[0], 1))

    def _check_same_study(self) -> None:
        nc = self._nc
        hint = "; run with --fresh (fresh=True) to discard them"
        if getattr(nc, "fmuq_checkpoint_layout", None) != _LAYOUT:
            raise StoreError(f"{self.path}: not a checkpoint of this fmuq version{hint}")
        if nc.study_digest != self.study.digest:
            raise StoreError(f"{self.path}: these results belong to a different version of the study "
                             f"(digest {nc.study_digest[:12]}, now {self.study.digest[:12]}){hint}")
        same = (json.loads(nc.outputs) == self.outputs and np.array_equal(nc["time"][:], self.times)
                and np.array_equal(nc["germ"][:], self._germ_record()))
        if not same:
            raise StoreError(f"{self.path}: these results were made with a different design or "
                             f"output grid{hint}")

    # -- writing -------------------------------------------------------------------------------

    def append(self, result: Any) -> None:
        """Keep one settled run; written with the next block (by count or by age)."""
        self._buffer.append(result)
        if (len(self._buffer) >= self.block_size
                or time.monotonic() - self._last_flush >= self.flush_seconds):
            self.flush()

    def flush(self) -> None:
        """Append the buffered runs as one block and sync, so a kill after this loses none of them."""
        self._last_flush = time.monotonic()
        if not self._buffer:
            return
        t0 = time.perf_counter()
        block, self._buffer = self._buffer, []
        n, start = len(block), self._records
        rows = slice(start, start + n)
        nc = self._nc
        for k, name in enumerate(self.outputs):
            values = np.full((n, len(self.times)), np.nan)
            for i, result in enumerate(block):
                if result.outputs is not None and name in result.outputs:
                    values[i] = result.outputs[name]
            nc[f"output_{k}"][rows, :] = values
        nc["seconds"][rows] = np.array([r.seconds for r in block], dtype=np.float64)
        messages = np.array([_clip(r.message) for r in block], dtype=f"S{MESSAGE_BYTES}")
        nc["message"][rows, :] = messages.view("S1").reshape(n, MESSAGE_BYTES)
        nc["status_code"][rows] = np.array([_STATUSES.index(str(r.status)) for r in block], dtype=np.int8)
        nc["run_index"][rows] = np.array([r.index for r in block], dtype=np.int32)
        nc.sync()  # enough for a killed process: the data is in the kernel
        if time.monotonic() - self._last_fsync >= self.fsync_seconds:
            self._fsync()  # and, every few seconds, on the disk (a machine crash)
        self._records += n
        self.completed.update(r.index for r in block)
        self.seconds_writing += time.perf_counter() - t0

    # -- reading -------------------------------------------------------------------------------

    def pending(self) -> list[int]:
        """Run indices not yet in the checkpoint, in plan order."""
        return [i for i in range(self.plan.runs) if i not in self.completed]

    def finalise(self) -> xr.Dataset:
        """Write <results_dir>/results.nc (NETCDF4, ordered by run) and return it, loaded."""
        self.flush()
        t0 = time.perf_counter()
        ds = self.dataset()
        tmp = self.results_path.with_name(RESULTS + ".tmp")
        write_netcdf4(ds, tmp, compress=self.outputs)
        _durable_replace(tmp, self.results_path)
        self.seconds_writing += time.perf_counter() - t0
        return ds

    def dataset(self) -> xr.Dataset:
        """The results dataset from the checkpoint (runs not yet done have status 'pending')."""
        return _assemble(self._nc, self._records, self.outputs, list(self.plan.germ_names), self.plan.germ,
                         self._physical(), self._attrs(), self.meta.variable_attrs)

    def _fsync(self) -> None:
        self._last_fsync = time.monotonic()
        if self._fd is not None:
            try:
                os.fsync(self._fd)
            except OSError:
                pass  # e.g. Windows: no fsync on a read-only handle

    def close(self) -> None:
        """Write what is buffered, put it on the disk and release the files (safe to call twice)."""
        if self._nc is not None and self._nc.isopen():
            try:
                self.flush()
                self._fsync()
            finally:
                self._nc.close()
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if getattr(self, "_lock", None) is not None:
            self._lock.close()
            self._lock = None

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _valid_records(nc: netCDF4.Dataset, n_rec: int, runs: int) -> tuple[np.ndarray, np.ndarray]:
    """(record numbers, run indices) of the records that hold a result. A record whose bytes never
    reached the disk reads as zeros, i.e. status code 0 = 'pending', which no result has: skipped."""
    index = np.asarray(nc["run_index"][:n_rec], dtype=np.int64)
    code = np.asarray(nc["status_code"][:n_rec], dtype=np.int64)
    good = (code > 0) & (code < len(_STATUSES)) & (index >= 0) & (index < runs)
    return np.flatnonzero(good), index[good]


def _assemble(nc: netCDF4.Dataset, n_rec: int, outputs: list[str], germ_names: list[str], germ: np.ndarray,
              physical: np.ndarray, attrs: dict, variable_attrs: dict) -> xr.Dataset:
    """The results layout (docs/ARCHITECTURE.md) from the first n_rec records of a checkpoint."""
    runs, times = germ.shape[0], np.asarray(nc["time"][:])
    records, index = _valid_records(nc, n_rec, runs)
    # the last record of a run wins (a run is only recorded twice if two writers raced)
    order = np.full(runs, -1, dtype=np.int64)
    order[index] = records
    have = order >= 0
    rec = order[have]
    status = np.full(runs, RunStatus.PENDING.value, dtype=object)
    status[have] = np.array(_STATUSES, dtype=object)[np.asarray(nc["status_code"][:n_rec])[rec]]
    message = np.full(runs, "", dtype=object)
    raw = np.ascontiguousarray(nc["message"][:n_rec], dtype="S1").view(f"S{MESSAGE_BYTES}")[:, 0]
    message[have] = [m.decode("utf-8", "replace") for m in raw[rec]]
    seconds = np.full(runs, np.nan)
    seconds[have] = np.asarray(nc["seconds"][:n_rec])[rec]

    data_vars: dict[str, Any] = {}
    for k, name in enumerate(outputs):
        values = np.full((runs, len(times)), np.nan)
        values[have] = np.asarray(nc[f"output_{k}"][:n_rec])[rec]
        data_vars[name] = xr.Variable(("run", "time"), values, dict(variable_attrs.get(name, {})))
    data_vars["status"] = xr.Variable("run", status.astype(str),
                                      {"long_name": "run status", "flag_meanings": " ".join(_STATUSES)})
    data_vars["message"] = xr.Variable("run", message.astype(str), {"long_name": "why the run failed"})
    data_vars["seconds"] = xr.Variable("run", seconds, {"units": "s", "long_name": "wall time of the run"})

    coords: dict[str, Any] = {
        "run": ("run", np.arange(runs, dtype=np.int64)),
        "time": ("time", times, {"units": "s", "long_name": "simulation time"}),
    }
    for j, name in enumerate(germ_names):
        coords[f"xi_{name}"] = ("run", germ[:, j], {"long_name": f"germ value of {name}"})
        coords[name] = ("run", physical[:, j], {"long_name": f"physical value of {name}"})

    counts = {s: int(np.sum(status == s)) for s in _STATUSES if np.any(status == s)}
    attrs = {**attrs, "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
             "status_counts": json.dumps(counts)}
    return xr.Dataset(data_vars, coords, attrs)


def read_checkpoint(directory: Path) -> xr.Dataset:
    """The results dataset held by a results folder's checkpoint, without the study: what a killed
    or still running study has stored so far (runs not done: status 'pending'). Read-only."""
    path = Path(directory) / CHECKPOINT
    if not path.exists():
        raise StoreError(f"{path}: no checkpoint (the study has not started here)")
    with netCDF4.Dataset(path, "r") as nc:
        nc.set_auto_mask(False)
        names = json.loads(nc.germ_names)
        germ = np.asarray(nc["germ"][:])[:, : len(names)]
        return _assemble(nc, len(nc.dimensions["record"]), json.loads(nc.outputs), names, germ,
                         np.asarray(nc["physical"][:]), json.loads(nc.results_attrs),
                         json.loads(nc.variable_attrs))


def write_dataset(dataset: xr.Dataset, path: Path) -> None:
    """Write any dataset (e.g. the statistics) next to the target and rename, so a crash never leaves
    a half-written file behind."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".nc.tmp", dir=path.parent)
    os.close(fd)
    try:
        dataset.to_netcdf(tmp, format="NETCDF4")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_netcdf4(ds: xr.Dataset, path: Path, compress: list[str] = ()) -> None:
    """Write a results dataset with netCDF4-python directly, in the layout xarray reads back.

    Why not Dataset.to_netcdf: its first call imports dask, distributed and scipy (about a second),
    which is most of the storage time of a short study.
    """
    with netCDF4.Dataset(path, "w", format="NETCDF4") as nc:
        for dim, size in ds.sizes.items():
            nc.createDimension(dim, size)
        extra = [name for name in ds.coords if name not in ds.dims]
        for name, var in {**ds.coords, **ds.data_vars}.items():
            values = var.values
            if values.dtype.kind in "OUS":
                out = nc.createVariable(name, str, var.dims)
                out[:] = values.astype(object)
            else:
                fill = np.nan if values.dtype.kind == "f" and name not in ds.dims else None
                out = nc.createVariable(name, values.dtype, var.dims, zlib=name in compress,
                                        complevel=1, fill_value=fill)
                out[:] = values
            attrs = dict(var.attrs)
            if name in ds.data_vars and "run" in var.dims and extra:
                attrs["coordinates"] = " ".join(extra)
            out.setncatts(attrs)
        nc.setncatts(ds.attrs)


def read_completed(directory: Path) -> set[int]:
    """Run indices stored in a results folder's checkpoint (for tools and tests; read-only)."""
    path = Path(directory) / CHECKPOINT
    if not path.exists():
        return set()
    with netCDF4.Dataset(path, "r") as nc:
        nc.set_auto_mask(False)
        records = len(nc.dimensions["record"])
        return set(_valid_records(nc, records, len(nc.dimensions["run"]))[1].tolist())
