"""netCDF-3 files without the netCDF library: where the records lie (the header's variable table), the
record count, and a new file's header and fixed-size data.

Why: fmuq.checkpoint writes and reads its records as whole byte rows at their offsets (one pwrite per
block, one pread per read) instead of netCDF-C's strided per-variable accesses, which cost 10-18 us per
record on the study's thread; and writes its header itself (0.4 ms, against 1.6-2.4 ms through netCDF-C
for the same bytes). The format (the netCDF classic / 64-bit offset specification): magic
"CDF" + version (1 or 2), the record count (4 bytes, big-endian) at offset 4, then the dimensions, the
global attributes and the variables, each variable with its dimension ids, attributes, type, size and
begin (the offset of its data; 4 bytes in version 1, 8 in version 2). Record r of a record variable lies
at begin + r * (the sum of the record variables' sizes; each padded to 4 bytes when there are several).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

NUMRECS_OFFSET = 4
_TYPES = {1: ">i1", 2: "S1", 3: ">i2", 4: ">i4", 5: ">f4", 6: ">f8"}  # nc_type -> numpy dtype
_SIZES = {1: 1, 2: 1, 3: 2, 4: 4, 5: 4, 6: 8}
_DIMENSION, _VARIABLE, _ATTRIBUTE = 10, 11, 12
_CODES = {">i1": 1, "S1": 2, ">i2": 3, ">i4": 4, ">f4": 5, ">f8": 6}


class HeaderError(ValueError):
    """Bytes that are not a netCDF-3 header this module reads (one line)."""


@dataclass(frozen=True)
class Variable:
    name: str
    dtype: str              # numpy dtype of one value, big-endian
    shape: tuple[int, ...]  # per record for a record variable (the record dimension left out)
    record: bool            # whether its first dimension is the unlimited one
    vsize: int              # bytes per record (record variable) or in all, as the header says
    begin: int              # offset of its first value


@dataclass(frozen=True)
class Header:
    version: int
    numrecs: int
    variables: dict[str, Variable]

    def record_variables(self) -> list[Variable]:
        """The record variables in the order of their data within a record."""
        return sorted((v for v in self.variables.values() if v.record), key=lambda v: v.begin)


class _Reader:
    """Sequential big-endian reads over the first bytes of a file, reading more as the header needs."""

    def __init__(self, fd: int) -> None:
        self.fd, self.data, self.at = fd, b"", 0

    def take(self, n: int) -> bytes:
        while self.at + n > len(self.data):
            more = pread(self.fd, max(65536, 2 * len(self.data)), len(self.data))
            if not more:
                raise HeaderError("the file ends inside its header")
            self.data += more
        out = self.data[self.at:self.at + n]
        self.at += n
        return out

    def int32(self) -> int:
        return struct.unpack(">i", self.take(4))[0]

    def count(self) -> int:
        n = self.int32()
        if n < 0:
            raise HeaderError("a negative count in the header")
        return n

    def name(self) -> str:
        n = self.count()
        raw = self.take(n)
        self.take(-n % 4)
        return raw.decode("utf-8", "replace")

    def tag(self, expected: int) -> int:
        """The element count of a list with this tag (0 for an absent list)."""
        tag, n = self.int32(), self.count()
        if tag not in (0, expected) or (tag == 0 and n):
            raise HeaderError(f"unexpected list tag {tag} in the header")
        return n

    def attributes(self) -> None:
        for _ in range(self.tag(_ATTRIBUTE)):
            self.name()
            kind = self.int32()
            if kind not in _SIZES:
                raise HeaderError(f"unknown attribute type {kind}")
            size = self.count() * _SIZES[kind]
            self.take(size + (-size % 4))


def read_header(fd: int) -> Header:
    """The header of the netCDF-3 file open as `fd` (HeaderError if it is not one)."""
    r = _Reader(fd)
    magic = r.take(4)
    if magic[:3] != b"CDF" or magic[3] not in (1, 2):
        raise HeaderError("not a netCDF-3 classic or 64-bit offset file")
    version = magic[3]
    numrecs = r.int32()
    dims = []
    for _ in range(r.tag(_DIMENSION)):
        r.name()
        dims.append(r.count())
    r.attributes()
    variables = {}
    for _ in range(r.tag(_VARIABLE)):
        name = r.name()
        ids = [r.count() for _ in range(r.count())]
        if any(i >= len(dims) for i in ids):
            raise HeaderError(f"variable {name!r} names a dimension that does not exist")
        r.attributes()
        kind = r.int32()
        if kind not in _TYPES:
            raise HeaderError(f"variable {name!r} has an unknown type {kind}")
        vsize = r.count()
        begin = struct.unpack(">q" if version == 2 else ">i", r.take(8 if version == 2 else 4))[0]
        record = bool(ids) and dims[ids[0]] == 0
        shape = tuple(dims[i] for i in ids[1 if record else 0:])
        variables[name] = Variable(name, _TYPES[kind], shape, record, vsize, begin)
    return Header(version, numrecs, variables)


def write_numrecs(fd: int, count: int) -> None:
    """Set the header's record count (one 4-byte write: a reader sees the old count or the new one)."""
    pwrite(fd, struct.pack(">i", count), NUMRECS_OFFSET)


def read_numrecs(fd: int) -> int:
    data = pread(fd, 4, NUMRECS_OFFSET)
    if len(data) < 4:
        raise HeaderError("the file ends inside its header")
    return struct.unpack(">i", data)[0]


def open_file(path, writable: bool) -> int:
    return os.open(path, (os.O_RDWR if writable else os.O_RDONLY) | getattr(os, "O_BINARY", 0))


def pread(fd: int, n: int, offset: int) -> bytes:
    """Up to n bytes at offset (fewer at the end of the file)."""
    if hasattr(os, "pread"):
        return os.pread(fd, n, offset)
    os.lseek(fd, offset, os.SEEK_SET)  # Windows: no pread (one writer per file: no race on the position)
    return os.read(fd, n)


def pwrite(fd: int, data: bytes | memoryview, offset: int) -> None:
    """All of data at offset (a short write is continued; a failed one raises OSError)."""
    view = memoryview(data).cast("B")
    while len(view):
        if hasattr(os, "pwrite"):
            done = os.pwrite(fd, view, offset)
        else:
            os.lseek(fd, offset, os.SEEK_SET)
            done = os.write(fd, view)
        view, offset = view[done:], offset + done


def pwritev(fd: int, buffers: list[memoryview], offset: int) -> None:
    """All of the buffers, one after the other, at offset: one system call for up to IOV_MAX of them (a short
    write is continued with pwrite; a failed one raises OSError)."""
    most = getattr(os, "IOV_MAX", 1024) if hasattr(os, "pwritev") else 0
    while buffers:
        first, buffers = buffers[:most or 1], buffers[most or 1:]
        size = sum(len(b) for b in first)
        done = os.pwritev(fd, first, offset) if most else 0
        at = offset
        for view in first:  # what a short write (or no pwritev) left
            if done >= len(view):
                done -= len(view)
            else:
                pwrite(fd, view[done:], at + done)
                done = 0
            at += len(view)
        offset += size


def create(path, dims: list[tuple[str, int]], attrs: dict, variables: list[tuple[str, str, tuple[str, ...], Any]]) -> None:
    """A new 64-bit offset (version 2) file: dims as (name, size), size 0 for the record dimension; attrs
    str (NC_CHAR, UTF-8), int (NC_INT) or float (NC_DOUBLE); variables as (name, dtype of _TYPES' values,
    dimension names, data), the fixed-size ones first with their data, the record ones (data None) after.
    Laid out as netCDF-C lays it out: the fixed data after the header in order, 4-byte aligned, then the
    records (none yet)."""
    size = dict(dims)
    ids = {name: i for i, (name, _) in enumerate(dims)}
    head = [b"CDF\x02", _int(0), _list(_DIMENSION, len(dims))]
    for name, n in dims:
        head += [_name(name), _int(n)]
    head.append(_list(_ATTRIBUTE, len(attrs)))
    for key, value in attrs.items():
        head += [_name(key), _value(value)]
    head.append(_list(_VARIABLE, len(variables)))
    layout, seen_record = [], False
    for name, dtype, vdims, data in variables:
        record = bool(vdims) and size[vdims[0]] == 0
        if seen_record and not record:
            raise ValueError(f"fixed-size variable {name!r} after a record variable")
        seen_record |= record
        nbytes = int(np.prod([size[d] for d in vdims[int(record):]], dtype=np.int64)) * np.dtype(dtype).itemsize
        layout.append((name, dtype, vdims, data, nbytes + (-nbytes % 4)))
    length = sum(map(len, head)) + sum(len(_name(v[0])) + 4 * len(v[2]) + 28 for v in layout)
    begin = length + (-length % 4)
    body = [b"\0" * (-length % 4)]
    for name, dtype, vdims, data, vsize in layout:
        head += [_name(name), _int(len(vdims)), b"".join(_int(ids[d]) for d in vdims), _list(_ATTRIBUTE, 0),
                 _int(_CODES[dtype]), _int(vsize), struct.pack(">q", begin)]
        if data is not None:
            raw = np.ascontiguousarray(data, dtype=dtype).tobytes()
            body.append(raw + b"\0" * (vsize - len(raw)))
        begin += vsize
    with open(path, "wb") as out:
        out.write(b"".join(head + body))


def _int(n: int) -> bytes:
    return struct.pack(">i", n)


def _list(tag: int, n: int) -> bytes:
    """A list's tag and length (ABSENT, two zeros, when empty)."""
    return struct.pack(">ii", tag if n else 0, n)


def _name(text: str) -> bytes:
    raw = text.encode("utf-8")
    return _int(len(raw)) + raw + b"\0" * (-len(raw) % 4)


def _value(value: Any) -> bytes:
    """An attribute's type, count and padded values."""
    if isinstance(value, str):
        kind, raw, count = 2, value.encode("utf-8"), len(value.encode("utf-8"))
    elif isinstance(value, (bool, int, np.integer)):
        kind, raw, count = 4, struct.pack(">i", int(value)), 1
    else:
        kind, raw, count = 6, struct.pack(">d", float(value)), 1
    return _int(kind) + _int(count) + raw + b"\0" * (-len(raw) % 4)
