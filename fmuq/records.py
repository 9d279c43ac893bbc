"""Run results as the checkpoint stores them: a block of records, one column per field, and each record's digest.

Split from fmuq.checkpoint (the file) and fmuq.store (the results folder) so that a worker process can
turn its runs into records itself (numpy and hashlib only: no netCDF, no xarray): the study's process
then concatenates blocks and writes them, instead of spending tens of microseconds per run on pickled
result objects, per-run copies and digests. One definition of a record's bytes and digest serves the
writer, the worker and the verifying reader.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fmuq.status import RunStatus

MESSAGE_BYTES = 240
STATUSES = [s.value for s in RunStatus]  # status code = index (0 = pending: never a result)
CODES = {status: code for code, status in enumerate(STATUSES)}
OK_CODE = CODES[RunStatus.OK.value]
_KEY = b"fmuq-checkpoint-record-v3"
_CHUNK = 2048  # records per digest buffer
_OUTPUTS = 16 + MESSAGE_BYTES  # offset of the outputs in a record (row_dtype)
CHECKSUM = "checksum"  # record variable: 8-byte digest as two int32 words
_KEYED = hashlib.blake2b(digest_size=8, key=_KEY)  # never updated itself: each record's digest starts from a copy


def clip(message: str) -> bytes:
    """UTF-8 bytes of a message, cut to the record width without splitting a character."""
    data = str(message).encode("utf-8", "replace")[:MESSAGE_BYTES]
    return data.decode("utf-8", "ignore").encode("utf-8")


def row_dtype(n_outputs: int, n_times: int) -> np.dtype:
    """One record as netCDF-3 lays out layout 3's record variables (checkpoint.create defines them in this
    order; each variable's bytes are padded to 4): run_index >i4, status_code >i1 (+3 zero bytes), seconds
    >f8, message (240 bytes), output_0.. (>f8 per time), checksum (>i4 x 2). checkpoint.RecordFile checks a
    file's header gives exactly this."""
    names = ["run_index", "status_code", "seconds", "message", *[f"output_{k}" for k in range(n_outputs)], CHECKSUM]
    formats = [">i4", ">i1", ">f8", (">u1", (MESSAGE_BYTES,)), *[(">f8", (n_times,))] * n_outputs, (">i4", (2,))]
    offsets = [0, 4, 8, 16, *[_OUTPUTS + 8 * n_times * k for k in range(n_outputs)], _OUTPUTS + 8 * n_times * n_outputs]
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": offsets[-1] + 8})


def record_sums(index: np.ndarray, code: np.ndarray, seconds: np.ndarray, message: np.ndarray,
                outputs: Any) -> np.ndarray:
    """(n, 2) int32: the keyed BLAKE2b-64 of each record over every field, in the bytes netCDF stores.

    The records of a chunk are laid out as on the disk in one buffer (row_dtype) and each digest reads its
    slices of it (row_sums). `outputs`: per output (n, time)."""
    out = np.empty((len(index), 2), dtype=np.int32)
    for first in range(0, len(index), _CHUNK):
        part = slice(first, min(len(index), first + _CHUNK))
        out[part] = row_sums(rows_of(index[part], code[part], seconds[part], message[part], [v[part] for v in outputs]))
    return out


def rows_of(index: np.ndarray, code: np.ndarray, seconds: np.ndarray, message: np.ndarray, outputs: Any) -> np.ndarray:
    """Records given field by field in the disk layout (row_dtype), the checksum words zero; `outputs`: per
    output (n, time)."""
    rows = np.zeros(len(index), row_dtype(len(outputs), np.shape(outputs[0])[1] if len(outputs) else 0))
    rows["run_index"], rows["status_code"], rows["seconds"], rows["message"] = index, code, seconds, message
    for k, values in enumerate(outputs):
        rows[f"output_{k}"] = values
    return rows


def row_sums(rows: np.ndarray) -> np.ndarray:
    """(n, 2) int32: the record digests of rows in the disk layout (row_dtype): each digest is of the bytes
    of every field but the checksum, without the padding after the status code: two updates of one keyed
    BLAKE2b (a streaming hash: the same digest as one update over the fields' bytes joined)."""
    width, n = rows.dtype.itemsize, len(rows)
    data = memoryview(np.ascontiguousarray(rows).view(np.uint8)).cast("B")
    keyed = _KEYED.copy  # a copy of the keyed state: the key block is not hashed again per record
    digests: list[bytes] = []
    keep = digests.append
    for start in range(0, n * width, width):
        h = keyed()
        h.update(data[start:start + 5])                  # run index, status code
        h.update(data[start + 8:start + width - 8])      # seconds, message, outputs
        keep(h.digest())
    return np.frombuffer(b"".join(digests), dtype="<i4").reshape(n, 2)


@dataclass
class RecordBlock:
    """Settled runs as checkpoint records, in the bytes the checkpoint stores (ResultsStore writes them
    as they are: no conversion on the study's thread), plus what the study's process reports for the
    runs that did not end ok (their full message and log). The fields are views of the rows."""

    rows: np.ndarray      # (n,) row_dtype: big-endian, padded; the checksum set once `digested`
    notes: dict[int, tuple[str, str]] = field(default_factory=dict)  # row -> (message, log), runs not ok
    digested: bool = False

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def index(self) -> np.ndarray:    # (n,) run index
        return self.rows["run_index"]

    @property
    def code(self) -> np.ndarray:     # (n,) status code (STATUSES)
        return self.rows["status_code"]

    @property
    def seconds(self) -> np.ndarray:  # (n,)
        return self.rows["seconds"]

    @property
    def message(self) -> np.ndarray:  # (n, MESSAGE_BYTES) uint8, the clipped UTF-8 message, zero padded
        return self.rows["message"]

    @property
    def outputs(self) -> np.ndarray:  # (outputs, n, time), NaN where a run gave none
        names = [name for name in self.rows.dtype.names if name.startswith("output_")]
        n, times = len(self.rows), (self.rows.dtype[names[0]].shape[0] if names else 0)
        if not n:
            return np.empty((len(names), 0, times), ">f8")
        return np.ndarray((len(names), n, times), ">f8", self.rows.view(np.uint8), _OUTPUTS,
                          (8 * times, self.rows.dtype.itemsize, 8))

    @property
    def sums(self) -> np.ndarray | None:  # (n, 2) int32 record digests (None: not computed yet)
        return self.rows[CHECKSUM].astype(np.int32) if self.digested else None

    def digests(self) -> np.ndarray:
        if not self.digested:
            self.rows[CHECKSUM] = row_sums(self.rows)
            self.digested = True
        return self.sums

    def status(self, row: int) -> str:
        return STATUSES[int(self.code[row])]

    def all_ok(self) -> bool:
        return not self.notes and bool(np.all(self.code == OK_CODE))

    def restate(self, row: int, message: str) -> None:
        """Replace one run's message (e.g. the attempts a retry took); its digest is made again."""
        text = clip(message)
        self.message[row] = 0
        self.message[row, :len(text)] = np.frombuffer(text, np.uint8)
        self.notes[row] = (message, self.notes.get(row, ("", ""))[1])
        if self.digested:
            self.rows[CHECKSUM][row] = row_sums(self.rows[row:row + 1])[0]

    def take(self, rows: np.ndarray) -> RecordBlock:
        """The block of the given rows (in that order)."""
        rows = np.asarray(rows, dtype=np.int64)
        where = {int(r): k for k, r in enumerate(rows)}
        return RecordBlock(self.rows[rows], {where[r]: note for r, note in self.notes.items() if r in where},
                           self.digested)

    @staticmethod
    def blocks(items: list[Any], pack: RecordPacker) -> list[RecordBlock]:
        """Blocks and single RunResults as blocks, in arrival order (consecutive RunResults packed as one)."""
        blocks, single = [], []
        for item in items:
            if isinstance(item, RecordBlock):
                if single:
                    blocks.append(pack(single))
                    single = []
                blocks.append(item)
            else:
                single.append(item)
        if single:
            blocks.append(pack(single))
        return blocks


@dataclass
class RecordPacker:
    """Turns a list of RunResults into a RecordBlock for a store with these outputs and this time grid
    (picklable: sent once to every worker process, which packs and digests its own runs)."""

    outputs: list[str]
    n_times: int
    digests: bool = True

    def __post_init__(self) -> None:
        self.dtype = row_dtype(len(self.outputs), self.n_times)

    def __call__(self, results: list[Any]) -> RecordBlock:
        n = len(results)
        rows = np.zeros(n, self.dtype)  # the padding stays the zeros netCDF-C writes, a message its zero padding
        rows["run_index"] = np.array([r.index for r in results], np.int64).reshape(n)
        rows["seconds"] = np.array([r.seconds for r in results], np.float64).reshape(n)
        status = [str(r.status) for r in results]
        rows["status_code"] = np.array([CODES[s] for s in status], np.int64).reshape(n)
        message = rows["message"]
        notes: dict[int, tuple[str, str]] = {}
        ok = RunStatus.OK.value
        for i in [i for i, r in enumerate(results) if r.message or status[i] != ok]:
            result = results[i]
            if result.message:
                text = clip(result.message)
                message[i, :len(text)] = np.frombuffer(text, np.uint8)
            notes[i] = (result.message, getattr(result, "log", "") or "")
        for k, name in enumerate(self.outputs):
            out = rows[f"output_{k}"]
            values = [None if r.outputs is None else r.outputs.get(name) for r in results]
            if self._fill(out, values):
                continue
            out[:] = np.nan
            for i, run in enumerate(values):  # some gave none (NaN) or not one value per time
                if run is not None:
                    out[i] = run
        block = RecordBlock(rows, notes)
        if self.digests:
            block.digests()
        return block

    def _fill(self, out: np.ndarray, rows: list[Any]) -> bool:
        """The usual block, every run gave this output with one value per time: its rows joined into one
        native array (np.concatenate: 4x faster than np.stack into the records' strided bytes), then cast
        into `out` (n, time; the records' bytes) in one step (True); else False, `out` to be filled row by
        row."""
        joined = np.empty(out.shape)
        try:
            if set(map(len, rows)) != {self.n_times}:
                return False
            np.concatenate(rows, out=joined.reshape(-1))  # 1-D rows only: any other shape raises
        except (ValueError, TypeError):
            return False
        out[:] = joined
        return True


def writes(blocks: list[RecordBlock], most: int) -> list[list[tuple[RecordBlock, int, int]]]:
    """The blocks' rows, in order, as writes of at most `most` rows each: lists of (block, lo, hi)
    (checkpoint.RecordFile.append_blocks takes one)."""
    out: list[list[tuple[RecordBlock, int, int]]] = [[]]
    room = most
    for block in blocks:
        lo = 0
        while lo < len(block):
            if not room:
                out.append([])
                room = most
            hi = min(len(block), lo + room)
            out[-1].append((block, lo, hi))
            room -= hi - lo
            lo = hi
    return [w for w in out if w]
