"""The checkpoint file (checkpoint.nc): an append-only netCDF-3 file whose every record proves itself.

Why netCDF-3 (64-bit offset) with an unlimited `record` dimension: it is appended in place and its
header (the record count) is only rewritten at sync, so a SIGKILL leaves every record synced before
readable. Why a checksum per record: the netCDF library buffers pages and writes them in an order of
its own, and a disk can be truncated, zeroed or scribbled on, so the write order alone proves nothing.
Each record carries a keyed BLAKE2b digest of its run index, status, seconds, message and output bytes
(fmuq.records, where worker processes compute it for their runs), written last; a record whose digest does not match (torn, zeroed, garbage) is not a result and its run
is computed again. The header (attributes, dimensions) and the plan (time grid, germ, physical values)
carry digests too: a damaged one is refused (or rebuilt from the same plan), never trusted.
"""

from __future__ import annotations

import hashlib
import json
import os
from datetime import datetime, timezone
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np
import xarray as xr

from fmuq.diskio import StoreError
from fmuq.records import MESSAGE_BYTES, STATUSES, record_sums  # noqa: F401 - re-exported
from fmuq.status import RunStatus

NAME = "checkpoint.nc"
LAYOUT = 3  # bump when the layout changes
_SUMS = "checksum"  # record variable: 8-byte digest as two int32 words


class CheckpointDamaged(ValueError):
    """The header or the plan of a checkpoint does not match its own digest (one line)."""


@dataclass
class Records:
    """The valid records of a checkpoint, in file order (record number ascending)."""

    number: np.ndarray    # record numbers (int64)
    index: np.ndarray     # run index per record
    code: np.ndarray      # status code per record
    seconds: np.ndarray
    message: np.ndarray   # (n, MESSAGE_BYTES) uint8
    outputs: list[np.ndarray]  # per output (n, time)
    invalid: int = 0      # records present but failing their digest (torn, zeroed, garbage)

    def latest(self, runs: int) -> np.ndarray:
        """Per run of the first `runs`, the position in these arrays of its last valid record, or -1
        (a run recorded twice keeps its later record)."""
        where = np.full(runs, -1, dtype=np.int64)
        keep = self.index < runs
        where[self.index[keep]] = np.flatnonzero(keep)
        return where


def plan_digest(times: np.ndarray, germ: np.ndarray, physical: np.ndarray) -> str:
    """Digest of the plan as the checkpoint stores it (shapes and float64 bytes)."""
    h = hashlib.blake2b(digest_size=16)
    for array in (times, germ, physical):
        a = np.ascontiguousarray(array, dtype="<f8")
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _header_digest(nc: netCDF4.Dataset) -> str:
    """Digest of what the header says: dimensions (but the record count), variables, attributes."""
    content = {
        "dims": {name: (None if d.isunlimited() else len(d)) for name, d in nc.dimensions.items()},
        "vars": {name: [str(v.dtype), list(v.dimensions)] for name, v in nc.variables.items()},
        "attrs": {k: str(nc.getncattr(k)) for k in nc.ncattrs() if k != "header_checksum"},
    }
    blob = json.dumps(content, sort_keys=True).encode()
    return hashlib.blake2b(blob, digest_size=16).hexdigest()


def create(path: Path, times: np.ndarray, germ: np.ndarray, physical: np.ndarray, n_outputs: int,
           attrs: dict[str, Any]) -> None:
    """Write an empty checkpoint at `path` (the caller renames it into place). `germ` and `physical`
    have at least one column (netCDF-3 reads a size-0 dimension as unlimited)."""
    nc = netCDF4.Dataset(path, "w", format="NETCDF3_64BIT_OFFSET")
    try:
        nc.createDimension("record", None)
        nc.createDimension("time", len(times))
        nc.createDimension("run", germ.shape[0])
        nc.createDimension("germ", germ.shape[1])
        nc.createDimension("message_bytes", MESSAGE_BYTES)
        nc.createDimension("checksum_words", 2)
        nc.createVariable("time", "f8", ("time",))[:] = times
        nc.createVariable("germ", "f8", ("run", "germ"))[:] = germ
        nc.createVariable("physical", "f8", ("run", "germ"))[:] = physical
        nc.createVariable("run_index", "i4", ("record",))
        nc.createVariable("status_code", "i1", ("record",))
        nc.createVariable("seconds", "f8", ("record",))
        nc.createVariable("message", "S1", ("record", "message_bytes"))
        for k in range(n_outputs):
            nc.createVariable(f"output_{k}", "f8", ("record", "time"))
        nc.createVariable(_SUMS, "i4", ("record", "checksum_words"))
        nc.setncatts({**attrs, "fmuq_checkpoint_layout": LAYOUT,
                      "plan_checksum": plan_digest(times, germ, physical)})
        nc.setncattr("header_checksum", _header_digest(nc))
    finally:
        nc.close()


def verify_header(nc: netCDF4.Dataset) -> None:
    """Raise CheckpointDamaged unless the header matches its digest (ValueError for an old layout)."""
    if getattr(nc, "fmuq_checkpoint_layout", None) != LAYOUT:
        raise ValueError("not a checkpoint of this fmuq version")
    if getattr(nc, "header_checksum", None) != _header_digest(nc):
        raise CheckpointDamaged("its header is damaged (checksum mismatch)")


def stored_plan(nc: netCDF4.Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """(times, germ, physical, intact): the plan arrays and whether they match the header's digest."""
    times = np.asarray(nc["time"][:], dtype=np.float64)
    germ = np.asarray(nc["germ"][:], dtype=np.float64)
    physical = np.asarray(nc["physical"][:], dtype=np.float64)
    return times, germ, physical, plan_digest(times, germ, physical) == nc.plan_checksum


def _record_bytes(nc: netCDF4.Dataset) -> int:
    """Bytes per record of the record variables (each slab padded to 4 bytes, as netCDF-3 does)."""
    total = 0
    for var in nc.variables.values():
        if var.dimensions and var.dimensions[0] == "record":
            size = int(np.prod(var.shape[1:], dtype=np.int64)) * var.dtype.itemsize
            total += -(-size // 4) * 4
    return max(1, total)


def record_count(nc: netCDF4.Dataset, path: Path) -> int:
    """The records the header announces, capped by what the file can hold (a damaged count cannot
    make a reader allocate more than the file)."""
    announced = len(nc.dimensions["record"])
    try:
        size = os.path.getsize(path)
    except OSError:
        return announced
    return int(min(announced, size // _record_bytes(nc)))


def read_records(nc: netCDF4.Dataset, n_rec: int, n_outputs: int, runs: int, n_codes: int,
                 trusted_from: int | None = None) -> Records:
    """Every record among the first n_rec whose digest matches, whose run index is in the plan and
    whose status code is one of the n_codes - 1 results (code 0 is 'pending').

    Records from number `trusted_from` on were written by the calling process from records whose
    digests it computed: their digests are not computed again (the ranges are still checked)."""
    index = np.asarray(nc["run_index"][:n_rec], dtype=np.int64)
    code = np.asarray(nc["status_code"][:n_rec], dtype=np.int64)
    seconds = np.asarray(nc["seconds"][:n_rec], dtype=np.float64)
    message = np.ascontiguousarray(nc["message"][:n_rec], dtype="S1").view(np.uint8).reshape(n_rec, MESSAGE_BYTES)
    outputs = [np.asarray(nc[f"output_{k}"][:n_rec], dtype=np.float64) for k in range(n_outputs)]
    sums = np.asarray(nc[_SUMS][:n_rec], dtype=np.int32).reshape(n_rec, 2)
    check = n_rec if trusted_from is None else max(0, min(n_rec, trusted_from))
    good = np.ones(n_rec, dtype=bool)
    if check:
        good[:check] = np.all(sums[:check] == record_sums(index[:check], code[:check], seconds[:check],
                                                          message[:check], [v[:check] for v in outputs]), axis=1)
    good &= (index >= 0) & (index < runs) & (code > 0) & (code < n_codes)
    keep = np.flatnonzero(good)
    if len(keep) == n_rec:  # all valid (the usual case): no copies
        return Records(keep, index, code, seconds, message, outputs)
    return Records(keep, index[keep], code[keep], seconds[keep], message[keep],
                   [v[keep] for v in outputs], invalid=int(n_rec - good.sum()))


def append_records(nc: netCDF4.Dataset, start: int, index: np.ndarray, code: np.ndarray,
                   seconds: np.ndarray, message: np.ndarray, outputs: Any, sums: np.ndarray | None = None) -> None:
    """Write records start.. and their digests (last; computed here unless given), then sync the file
    to the kernel."""
    rows = slice(start, start + len(index))
    nc["run_index"][rows] = index.astype(np.int32)
    nc["status_code"][rows] = code.astype(np.int8)
    nc["seconds"][rows] = seconds
    nc["message"][rows, :] = message.view("S1")
    for k, values in enumerate(outputs):
        nc[f"output_{k}"][rows, :] = values
    nc[_SUMS][rows, :] = record_sums(index, code, seconds, message, outputs) if sums is None else sums
    nc.sync()


def close_quietly(nc: netCDF4.Dataset) -> None:
    """Close after a failed write without closing twice: netCDF-C keeps a handle whose close failed
    half-freed, and netCDF4-python would close it again when the object dies (a segfault)."""
    try:
        nc._close(False)  # marks the Dataset closed whatever nc_close returns
    except Exception:  # noqa: BLE001 - an unusable handle: nothing more to release
        pass


def assemble(records: Records, runs: int, times: np.ndarray, outputs: list[str], germ_names: list[str],
              germ: np.ndarray, physical: np.ndarray, attrs: dict, variable_attrs: dict) -> xr.Dataset:
    """The results layout (docs/ARCHITECTURE.md) for the first `runs` runs, from a checkpoint's records."""
    where = records.latest(runs)
    have = where >= 0
    rec = where[have]
    status = np.full(runs, RunStatus.PENDING.value, dtype=object)
    status[have] = np.array(STATUSES, dtype=object)[records.code[rec]]
    message = np.full(runs, "", dtype=object)
    said = rec[records.message[rec, 0] != 0] if len(rec) else rec  # most runs have no message: not decoded
    raw = np.ascontiguousarray(records.message[said]).view(f"S{MESSAGE_BYTES}")[:, 0] if len(said) else []
    message[records.index[said]] = [m.decode("utf-8", "replace") for m in raw]
    seconds = np.full(runs, np.nan)
    seconds[have] = records.seconds[rec]

    data_vars: dict[str, Any] = {}
    for k, name in enumerate(outputs):
        if len(rec) == runs:  # every run has a record (a finished study): gathered in place
            values = np.take(records.outputs[k], rec, axis=0)
        else:
            values = np.full((runs, len(times)), np.nan)
            values[have] = records.outputs[k][rec]
        data_vars[name] = xr.Variable(("run", "time"), values, dict(variable_attrs.get(name, {})))
    data_vars["status"] = xr.Variable("run", status.astype(str),
                                      {"long_name": "run status", "flag_meanings": " ".join(STATUSES)})
    data_vars["message"] = xr.Variable("run", message.astype(str), {"long_name": "why the run failed"})
    data_vars["seconds"] = xr.Variable("run", seconds, {"units": "s", "long_name": "wall time of the run"})

    coords: dict[str, Any] = {
        "run": ("run", np.arange(runs, dtype=np.int64)),
        "time": ("time", times, {"units": "s", "long_name": "simulation time"}),
    }
    for j, name in enumerate(germ_names):
        coords[f"xi_{name}"] = ("run", germ[:runs, j], {"long_name": f"germ value of {name}"})
        coords[name] = ("run", physical[:runs, j], {"long_name": f"physical value of {name}"})

    counts = {s: int(np.sum(status == s)) for s in STATUSES if np.any(status == s)}
    attrs = {**attrs, "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
             "status_counts": json.dumps(counts)}
    return xr.Dataset(data_vars, coords, attrs)


def _open_verified(directory: Path) -> tuple[netCDF4.Dataset, Path]:
    """A results folder's checkpoint opened read-only, header and plan verified (StoreError if not)."""
    path = Path(directory) / NAME
    try:
        nc = netCDF4.Dataset(path, "r")
    except Exception as exc:  # noqa: BLE001
        raise StoreError(f"{path}: unreadable checkpoint ({' '.join(str(exc).split())})") from None
    nc.set_auto_mask(False)
    try:
        verify_header(nc)
        if not stored_plan(nc)[3]:
            raise CheckpointDamaged("the plan stored in it is damaged")
    except Exception as exc:  # noqa: BLE001
        nc.close()
        raise StoreError(f"{path}: not a usable checkpoint ({' '.join(str(exc).split())})") from None
    return nc, path


def read_checkpoint(directory: Path) -> xr.Dataset:
    """The results dataset held by a results folder's checkpoint, without the study: what a killed
    or still running study has stored so far (runs not done: status 'pending'). Read-only."""
    if not (Path(directory) / NAME).exists():
        raise StoreError(f"{Path(directory) / NAME}: no checkpoint (the study has not started here)")
    nc, path = _open_verified(directory)
    with nc:
        names, outputs = json.loads(nc.germ_names), json.loads(nc.outputs)
        runs = len(nc.dimensions["run"])
        times, germ, physical, _ = stored_plan(nc)
        records = read_records(nc, record_count(nc, path), len(outputs), runs, len(STATUSES))
        return assemble(records, runs, times, outputs, names, germ[:, :len(names)], physical,
                         json.loads(nc.results_attrs), json.loads(nc.variable_attrs))


def read_completed(directory: Path) -> set[int]:
    """Run indices stored in a results folder's checkpoint (for tools and tests; read-only)."""
    if not (Path(directory) / NAME).exists():
        return set()
    nc, path = _open_verified(directory)
    with nc:
        records = read_records(nc, record_count(nc, path), len(json.loads(nc.outputs)),
                                    len(nc.dimensions["run"]), len(STATUSES))
        return set(records.index.tolist())


