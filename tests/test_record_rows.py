"""The checkpoint's records are made once, in the bytes the file stores (fmuq.records.row_dtype: big-endian,
padded as netCDF-3 pads), their digests computed from those same bytes, and written as they are (one
pwritev of the blocks' buffers). Checked here against records built field by field with struct and hashlib
(test_record_digest's reference digest), as the last bytes of the file: the records section of a netCDF-3
file is its end."""

from __future__ import annotations

import os
import pickle
import struct

import numpy as np
from test_record_digest import CODES, reference_digest
from test_store import TIMES, FakeStudy, plan, result

from fmuq import nc3
from fmuq.fmu import RunResult
from fmuq.records import RecordPacker
from fmuq.store import ResultsStore, read_checkpoint

NAMES = ["y", "a.b[1]"]  # FakeStudy's outputs


def reference_record(r: RunResult, message: str | None = None) -> bytes:
    """One record as netCDF-3 lays out layout 3's record variables: run_index >i4, status_code >i1 and 3
    zero bytes, seconds >f8, message (240 bytes), each output (>f8 per time, NaN where none), checksum: the
    digest's two 4-byte words as big-endian int32 of their little-endian value."""
    text = (r.message if message is None else message).encode("utf-8")[:240].decode("utf-8", "ignore").encode()
    outputs = [np.asarray(r.outputs[n], ">f8") if r.outputs and n in r.outputs else np.full(len(TIMES), np.nan, ">f8")
               for n in NAMES]
    digest = reference_digest(r.index, CODES[r.status], r.seconds, text, outputs)
    words = struct.pack(">ii", *struct.unpack("<ii", digest))
    return struct.pack(">ib3xd", r.index, CODES[r.status], r.seconds) + text.ljust(240, b"\0") \
        + b"".join(v.tobytes() for v in outputs) + words


def runs() -> list[RunResult]:
    out = [result(i) for i in range(8)]
    out[2] = result(2, "failed", "é" * 130)  # cut at 240 bytes, whole characters
    out[5].outputs.pop("a.b[1]")             # an output not given: NaN
    out[6].outputs["y"] = list(out[6].outputs["y"])
    return out


def test_a_packed_block_holds_the_reference_records_and_the_store_writes_those_bytes(tmp_path):
    results = runs()
    pack = RecordPacker(NAMES, len(TIMES))
    first, second = pack(results[:5]), pickle.loads(pickle.dumps(pack(results[5:7])))  # as a worker sends it
    assert first.rows.tobytes() == b"".join(reference_record(r) for r in results[:5])
    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES, flush_seconds=1e9) as store:
        store.append_block(first)
        store.append(results[7])     # packed by the store itself
        store.append_block(second)
        store.flush()
        order = results[:5] + [results[7]] + results[5:7]
        expected = b"".join(reference_record(r) for r in order)
        data = (tmp_path / "checkpoint.nc").read_bytes()
        assert data[-len(expected):] == expected and struct.unpack(">i", data[4:8])[0] == len(order)
    assert read_checkpoint(tmp_path).status.values.tolist() == [r.status for r in results]


def test_a_restated_message_gets_its_digest_from_the_new_bytes():
    results = runs()
    block = RecordPacker(NAMES, len(TIMES))(results[:3])
    block.restate(2, "failed (after 2 attempts)")
    assert block.rows.tobytes() == reference_record(results[0]) + reference_record(results[1]) + \
        reference_record(results[2], "failed (after 2 attempts)")
    assert block.take([2, 0]).rows.tobytes() == reference_record(results[2], "failed (after 2 attempts)") + \
        reference_record(results[0])


def test_a_short_vectored_write_is_continued_to_the_last_byte(tmp_path, monkeypatch):
    """pwritev may write less than asked (a signal, a full pipe of the kernel's): the rest follows."""
    real = os.pwritev
    monkeypatch.setattr(os, "pwritev", lambda fd, buffers, offset: real(fd, [memoryview(buffers[0])[:3]], offset))
    path = tmp_path / "f"
    fd = os.open(path, os.O_RDWR | os.O_CREAT)
    try:
        nc3.pwritev(fd, [memoryview(b"abcdef"), memoryview(b"gh"), memoryview(b"ijk")], 2)
    finally:
        os.close(fd)
    assert path.read_bytes() == b"\0\0abcdefghijk"
