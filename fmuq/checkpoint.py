"""The checkpoint file (checkpoint.nc): an append-only netCDF-3 file whose every record proves itself.

Why netCDF-3 (64-bit offset) with an unlimited `record` dimension: every record is one contiguous row of
bytes at a known offset, appended in place, and the header's record count is one 4-byte field, so a
block is one write of its rows and then of the count (RecordFile: no netCDF handle writes the file, and
any netCDF reader still reads it record for record), and a SIGKILL leaves every block written before
readable. Why a checksum per record: a write can be torn by a kill or a crash, and a disk can be
truncated, zeroed or scribbled on, so the write order alone proves nothing. Each record carries a keyed
BLAKE2b digest of its run index, status, seconds, message and output bytes (fmuq.records, where worker
processes compute it for their runs); a record whose digest does not match (torn, zeroed, garbage) is not
a result and its run is computed again. The header (attributes, dimensions) and the plan (time grid,
germ, physical values) carry digests too: a damaged one is refused (or rebuilt from the same plan), never
trusted.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np
import xarray as xr

from fmuq import nc3
from fmuq.diskio import StoreError
from fmuq.records import CHECKSUM, MESSAGE_BYTES, STATUSES, record_sums, row_dtype, row_sums, rows_of
from fmuq.runtable import RunTable

NAME = "checkpoint.nc"
LAYOUT = 3  # bump when the layout changes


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

    def table(self, runs: int, times: int) -> RunTable:
        """The last record of each of the first `runs` runs."""
        table = RunTable(runs, len(self.outputs), times)
        table.add(self.index, self.code, self.seconds, self.message, self.outputs)
        return table

    @staticmethod
    def join(parts: list[Records]) -> Records:
        if len(parts) == 1:
            return parts[0]
        return Records(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("number", "index", "code",
                                                                                   "seconds", "message")),
                       [np.concatenate([p.outputs[k] for p in parts]) for k in range(len(parts[0].outputs))],
                       invalid=sum(p.invalid for p in parts))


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
    return _digest({name: (None if d.isunlimited() else len(d)) for name, d in nc.dimensions.items()},
                   {name: [str(v.dtype), list(v.dimensions)] for name, v in nc.variables.items()},
                   {k: nc.getncattr(k) for k in nc.ncattrs()})


def _digest(dims: dict, variables: dict, attrs: dict) -> str:
    content = {"dims": dims, "vars": variables, "attrs": {k: str(v) for k, v in attrs.items() if k != "header_checksum"}}
    return hashlib.blake2b(json.dumps(content, sort_keys=True).encode(), digest_size=16).hexdigest()


def create(path: Path, times: np.ndarray, germ: np.ndarray, physical: np.ndarray, n_outputs: int,
           attrs: dict[str, Any]) -> None:
    """Write an empty checkpoint at `path` (the caller renames it into place), as netCDF-C would write it
    (fmuq.nc3.create; tests/test_checkpoint_rows.py compares). `germ` and `physical` have at least one
    column (netCDF-3 reads a size-0 dimension as unlimited). Attribute values: str or int."""
    dims = [("record", 0), ("time", len(times)), ("run", germ.shape[0]), ("germ", germ.shape[1]),
            ("message_bytes", MESSAGE_BYTES), ("checksum_words", 2)]
    variables = [("time", ">f8", ("time",), times), ("germ", ">f8", ("run", "germ"), germ),
                 ("physical", ">f8", ("run", "germ"), physical), ("run_index", ">i4", ("record",), None),
                 ("status_code", ">i1", ("record",), None), ("seconds", ">f8", ("record",), None),
                 ("message", "S1", ("record", "message_bytes"), None),
                 *[(f"output_{k}", ">f8", ("record", "time"), None) for k in range(n_outputs)],
                 (CHECKSUM, ">i4", ("record", "checksum_words"), None)]
    attrs = {**attrs, "fmuq_checkpoint_layout": LAYOUT, "plan_checksum": plan_digest(times, germ, physical)}
    attrs["header_checksum"] = _digest({name: size or None for name, size in dims},
                                       {name: [str(np.dtype(dtype).newbyteorder("=")), list(vdims)]
                                        for name, dtype, vdims, _ in variables}, attrs)
    nc3.create(path, dims, attrs, variables)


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


class RecordFile:
    """A checkpoint's records as whole byte rows: a block is one pwrite at its offset, then the header's
    record count (fmuq.nc3); a read is one pread per chunk of records. No netCDF handle writes the file
    meanwhile (netCDF-C would write back its own, stale record count when it closes).

    The row layout is the one netCDF-3 gives the record variables that create() defines; a header whose
    record variables are not exactly these, contiguous, is refused (CheckpointDamaged)."""

    def __init__(self, path: Path, n_outputs: int, n_times: int, writable: bool = False) -> None:
        self.path = Path(path)
        self.fd = nc3.open_file(self.path, writable)
        try:
            self.begin, self.recsize, self.dtype = _row_layout(nc3.read_header(self.fd), n_outputs, n_times)
        except nc3.HeaderError as exc:
            self.close()
            raise CheckpointDamaged(f"its header is damaged ({exc})") from None
        except BaseException:
            self.close()
            raise
        self.n_outputs = n_outputs

    def count(self) -> int:
        """The records the header announces, capped by what the file holds (a damaged count cannot make
        a reader allocate more than the file)."""
        size = os.fstat(self.fd).st_size
        return int(max(0, min(nc3.read_numrecs(self.fd), (size - self.begin) // self.recsize)))

    def read(self, n_rec: int, runs: int, n_codes: int, chunk: int = 8192) -> Records:
        """Every record among the first n_rec whose digest matches, whose run index is in the plan and
        whose status code is one of the n_codes - 1 results (code 0 is 'pending')."""
        parts = []
        for first in range(0, n_rec, chunk):
            want = min(chunk, n_rec - first)
            data = nc3.pread(self.fd, want * self.recsize, self.begin + first * self.recsize)
            rows = np.frombuffer(data, self.dtype, count=len(data) // self.recsize)
            parts.append(_valid(rows, first, runs, n_codes, self.n_outputs))
            if len(rows) < want:
                break
        if not parts:
            parts = [_valid(np.empty(0, self.dtype), 0, runs, n_codes, self.n_outputs)]
        return Records.join(parts)

    def append(self, start: int, index: np.ndarray, code: np.ndarray, seconds: np.ndarray,
               message: np.ndarray, outputs: Any, sums: np.ndarray) -> None:
        """Write records start.. (their digests given), then the header's record count: a kill before
        the count leaves the old records and count; a record torn by a kill or a crash fails its digest."""
        rows = rows_of(index, code, seconds, message, outputs)  # (self.dtype: _row_layout checked it)
        rows[CHECKSUM] = sums
        nc3.pwrite(self.fd, memoryview(rows), self.begin + start * self.recsize)
        nc3.write_numrecs(self.fd, start + len(index))

    def append_blocks(self, start: int, parts: list[tuple[Any, int, int]]) -> list[np.ndarray]:
        """Write rows lo:hi of each (RecordBlock, lo, hi), in order, as records start.., then the record
        count (as append); their digests must be made. The blocks hold their records in this file's row
        layout (fmuq.records.row_dtype), so their bytes are written as they are: one pwritev of the blocks'
        buffers (no conversion, no joined copy). Returns the rows written (views of the blocks)."""
        rows = [block.rows[lo:hi] for block, lo, hi in parts]
        nc3.pwritev(self.fd, [memoryview(part.view(np.uint8)) for part in rows], self.begin + start * self.recsize)
        nc3.write_numrecs(self.fd, start + sum(len(part) for part in rows))
        return rows

    def fields(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
        """(run index, status code, seconds, message, outputs) of rows of this file (views)."""
        return (rows["run_index"], rows["status_code"], rows["seconds"], rows["message"],
                [rows[f"output_{k}"] for k in range(self.n_outputs)])

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


def _row_layout(header: nc3.Header, n_outputs: int, n_times: int) -> tuple[int, int, np.dtype]:
    """(offset of record 0, bytes per record, the numpy dtype of one record) from a checkpoint's header, which
    must lay the records out as records.row_dtype does (the rows RecordPacker makes are written as they are)."""
    expected = {"run_index": (">i4", ()), "status_code": (">i1", ()), "seconds": (">f8", ()),
                "message": ("S1", (MESSAGE_BYTES,)), **{f"output_{k}": (">f8", (n_times,)) for k in range(n_outputs)},
                CHECKSUM: (">i4", (2,))}
    found = header.record_variables()
    if {v.name: (v.dtype, v.shape) for v in found} != expected:
        raise CheckpointDamaged("its record variables are not those of this layout")
    begin = found[0].begin
    names, formats, offsets, end = [], [], [], begin
    for var in found:
        size = int(np.prod(var.shape, dtype=np.int64)) * np.dtype(var.dtype).itemsize
        if var.begin != end or var.vsize != -(-size // 4) * 4:
            raise CheckpointDamaged("its record layout is damaged")
        names.append(var.name)
        formats.append((">u1" if var.dtype == "S1" else var.dtype, var.shape))
        offsets.append(var.begin - begin)
        end += var.vsize
    layout = row_dtype(n_outputs, n_times)
    if np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": end - begin}) != layout:
        raise CheckpointDamaged("its record layout is damaged")
    return begin, end - begin, layout


def _valid(rows: np.ndarray, first: int, runs: int, n_codes: int, n_outputs: int) -> Records:
    """The records among `rows` (numbered from `first`) that prove themselves, as native arrays."""
    n = len(rows)
    index = rows["run_index"].astype(np.int64)
    code = rows["status_code"].astype(np.int64)
    seconds = rows["seconds"].astype(np.float64)
    message = np.ascontiguousarray(rows["message"], dtype=np.uint8).reshape(n, MESSAGE_BYTES)
    outputs = [rows[f"output_{k}"].astype(np.float64) for k in range(n_outputs)]
    good = np.all(rows[CHECKSUM] == row_sums(rows), axis=1)  # the digests of the bytes read (the disk layout)
    good &= (index >= 0) & (index < runs) & (code > 0) & (code < n_codes)
    keep = np.flatnonzero(good)
    return Records(first + keep, index[keep], code[keep], seconds[keep], message[keep],
                   [v[keep] for v in outputs], invalid=int(n - len(keep)))


def append_records(file: RecordFile, start: int, index: np.ndarray, code: np.ndarray, seconds: np.ndarray,
                   message: np.ndarray, outputs: Any, sums: np.ndarray | None = None) -> None:
    """Write records start.. and their digests (computed here unless given) to an open checkpoint."""
    file.append(start, index, code, seconds, message, outputs,
                record_sums(index, code, seconds, message, outputs) if sums is None else sums)


def _open_verified(directory: Path) -> tuple[netCDF4.Dataset, Path]:
    """A results folder's checkpoint opened read-only, header and plan verified (StoreError if not)."""
    path = Path(directory) / NAME
    try:
        nc = netCDF4.Dataset(path, "r")
    except Exception as exc:
        raise StoreError(f"{path}: unreadable checkpoint ({' '.join(str(exc).split())})") from None
    nc.set_auto_mask(False)
    try:
        verify_header(nc)
        if not stored_plan(nc)[3]:
            raise CheckpointDamaged("the plan stored in it is damaged")
    except Exception as exc:
        nc.close()
        raise StoreError(f"{path}: not a usable checkpoint ({' '.join(str(exc).split())})") from None
    return nc, path


def _records(directory: Path) -> tuple[netCDF4.Dataset, Records]:
    """A results folder's checkpoint, header and plan verified (StoreError if not), and its valid records."""
    nc, path = _open_verified(directory)
    try:
        file = RecordFile(path, len(json.loads(nc.outputs)), len(nc.dimensions["time"]))
        try:
            return nc, file.read(file.count(), len(nc.dimensions["run"]), len(STATUSES))
        finally:
            file.close()
    except Exception as exc:
        nc.close()
        raise StoreError(f"{path}: not a usable checkpoint ({' '.join(str(exc).split())})") from None


def read_checkpoint(directory: Path) -> xr.Dataset:
    """The results dataset held by a results folder's checkpoint, without the study: what a killed
    or still running study has stored so far (runs not done: status 'pending'). Read-only."""
    if not (Path(directory) / NAME).exists():
        raise StoreError(f"{Path(directory) / NAME}: no checkpoint (the study has not started here)")
    nc, records = _records(directory)
    with nc:
        names, outputs = json.loads(nc.germ_names), json.loads(nc.outputs)
        times, germ, physical, _ = stored_plan(nc)
        return records.table(len(germ), len(times)).dataset(times, outputs, names, germ[:, :len(names)], physical,
                                                          json.loads(nc.results_attrs), json.loads(nc.variable_attrs))


def read_completed(directory: Path) -> set[int]:
    """Run indices stored in a results folder's checkpoint (for tools and tests; read-only)."""
    if not (Path(directory) / NAME).exists():
        return set()
    nc, records = _records(directory)
    nc.close()
    return set(records.index.tolist())
