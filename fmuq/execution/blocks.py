"""What travels between the study's process and a worker process, a block of runs at a time.

Tasks: a list of RunTasks, or (a study whose nodes are parameters only, PlannedTasks) a TaskBlock: the run indices
and one array of parameter values, the RunTasks made in the worker. Results: a RecordBlock
(fmuq.records) when the receiver gave a packer (the orchestrator does: the worker makes its runs'
checkpoint records and digests), else a ResultBlock: the RunResults with their outputs stacked in one
array (one pickle of one buffer instead of a dict of small arrays per run).
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

RESULT_BUFFER = 1 << 22  # bytes asked for a worker's send buffer (the kernel may give less: net.core.wmem_max)


class Planned(int):
    """A run the feed hands out before its RunTask exists (the worker makes it from a TaskBlock): its run
    index, as an int (made and turned into an array at C speed, tens of thousands per second)."""

    __slots__ = ()

    @property
    def index(self) -> int:
        return int(self)


@dataclass
class TaskBlock:
    index: np.ndarray    # (n,) run indices
    names: list[str]     # FMU variables
    values: np.ndarray   # (n, names) float64

    @classmethod
    def of(cls, planned: list[Planned], names: list[str], values: np.ndarray) -> TaskBlock:
        """The block of these runs; `values` holds one row per plan row (run index)."""
        index = np.array(planned, dtype=np.int64)
        return cls(index, list(names), np.ascontiguousarray(values[index], dtype=np.float64))

    def tasks(self) -> Iterator[Any]:
        """The RunTasks, as the orchestrator would have made them (same dicts, same floats)."""
        from fmuq.fmu import RunTask

        names = self.names
        for i, row in zip(self.index.tolist(), self.values.tolist()):
            yield RunTask(index=i, parameters=dict(zip(names, row)), inputs={})


@dataclass
class ResultBlock:
    results: list[Any]            # RunResults, outputs detached when stacked
    names: list[str]              # output names of the stacked rows
    rows: list[int]               # position in `results` of each stacked row
    values: np.ndarray | None     # (rows, names, time)


def pack(results: list[Any]) -> ResultBlock:
    """Stack the outputs of the results that share the first one's names and lengths."""
    names: list[str] = []
    rows: list[int] = []
    arrays: list[list[np.ndarray]] = []
    for i, result in enumerate(results):
        outputs = result.outputs
        if not outputs:
            continue
        if not names:
            names = list(outputs)
            length = len(next(iter(outputs.values()))) if outputs else 0
        if list(outputs) != names or any(np.shape(v) != (length,) for v in outputs.values()):
            continue  # kept as it is
        arrays.append([outputs[n] for n in names])
        rows.append(i)
        result.outputs = None
    values = np.asarray(arrays, dtype=np.float64) if rows and names else None
    return ResultBlock(results, names, rows, values)


def unpack(block: ResultBlock) -> list[Any]:
    """The results with their outputs back (views into the block's array)."""
    if block.values is not None:
        for j, i in enumerate(block.rows):
            row = block.values[j]
            block.results[i].outputs = {name: row[k] for k, name in enumerate(block.names)}
    return block.results


class PlannedTasks:
    """The tasks of a map_runs as Planned runs (index only): their parameters travel as TaskBlocks."""

    def __init__(self, tasks: Any) -> None:
        self.indices = list(tasks.indices)

    def __len__(self) -> int:
        return len(self.indices)

    def __iter__(self):
        return map(Planned, self.indices)


def send_buffer(conn: Connection) -> int:
    """Enlarge the send buffer of a worker's end of the pipe (a socket pair; set in the parent, before the
    worker exists) and return the largest results message it then takes without blocking: a quarter of
    what getsockopt reports (Linux reports twice the size asked for and counts its own overhead).

    Why: a worker whose results message does not fit waits until the parent has read it, and the parent
    may be busy writing the checkpoint (measured: a 220 kB message sent while the parent was busy for
    20 ms took 19 ms with the default 208 kB buffer, 0.08 ms with 4 MB)."""
    try:
        sock = socket.socket(fileno=conn.fileno())
    except OSError:  # not a socket (another platform's pipe): the default
        return 1 << 16
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, RESULT_BUFFER)
        return max(1 << 16, sock.getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF) // 4)
    except OSError:
        return 1 << 16
    finally:
        sock.detach()
