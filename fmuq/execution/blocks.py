"""Results of several runs as one message: the outputs stacked in one array (one pickle of one buffer
instead of a dict of small arrays per run), the rest as they are."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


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
