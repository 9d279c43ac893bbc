"""Time tables of a study (inputs and stochastic inputs): from a CSV file or inline arrays, checked.

A CSV file's sha256 is recorded in Reader.files so that editing the table changes the study digest.
"""

from __future__ import annotations

import csv
import hashlib
from typing import Any

import numpy as np

from fmuq.study.reader import Reader
from fmuq.study.schema import ModelSpec


def read_csv(r: Reader, where: str, value: Any, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """A CSV file relative to the study: optional header naming the columns, else columns in order."""
    file = r.resolve(r.string(where, value))
    try:
        raw = file.read_bytes()
    except FileNotFoundError:
        raise r.fail(where, f"table file {str(file)!r} not found") from None
    except OSError as exc:
        raise r.fail(where, f"table file {str(file)!r} cannot be read ({exc.strerror or exc}); valid: a CSV "
                            "file") from None
    r.files[str(value)] = hashlib.sha256(raw).hexdigest()
    rows = [row for row in csv.reader(raw.decode("utf-8", "replace").splitlines())
            if row and not row[0].lstrip().startswith("#")]
    if not rows:
        raise r.fail(where, f"table file {file.name!r} is empty")
    names = list(columns)
    try:
        [float(x) for x in rows[0]]
    except ValueError:
        header = [h.strip() for h in rows[0]]
        missing = [n for n in columns if n not in header]
        if missing:
            raise r.fail(where, f"{file.name}: header {header} lacks column(s) {', '.join(missing)}; "
                                f"expected {', '.join(columns)}") from None
        names, rows = header, rows[1:]
    data: dict[str, list[float]] = {n: [] for n in names}
    for lineno, row in enumerate(rows, start=1):
        if len(row) != len(names):
            raise r.fail(where, f"{file.name}: data row {lineno} has {len(row)} columns, expected {len(names)}")
        for n, x in zip(names, row):
            try:
                data[n].append(float(x))
            except ValueError:
                raise r.fail(where, f"{file.name}: data row {lineno}: {x.strip()!r} is not a number") from None
    return {n: np.asarray(data[n], dtype=float) for n in columns}


def arrays(r: Reader, where: str, t: dict, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Inline arrays of numbers, one per column."""
    out = {}
    for col in columns:
        if col not in t:
            raise r.fail(where, f"missing key {col!r} (inline tables need {', '.join(columns)})")
        values = t[col]
        if not isinstance(values, list) or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in values):
            raise r.fail(f"{where} {col}", f"must be an array of numbers, got {values!r}")
        out[col] = np.asarray(values, dtype=float)
    return out


def time_table(r: Reader, where: str, t: dict, columns: tuple[str, ...], model: ModelSpec) -> dict[str, np.ndarray]:
    """The columns of a time table: finite, equal lengths, strictly increasing time covering the simulation."""
    if "table" in t:
        extra = [k for k in columns if k in t]
        if extra:
            raise r.fail(where, f"give either 'table' (a CSV file) or inline arrays, not both ({extra[0]!r})")
        cols = read_csv(r, f"{where} table", t["table"], columns)
    else:
        cols = arrays(r, where, t, columns)
    time = cols["time"]
    for col, values in cols.items():
        if len(values) != len(time):
            raise r.fail(where, f"{col!r} has {len(values)} values but 'time' has {len(time)}")
        if not np.all(np.isfinite(values)):
            raise r.fail(where, f"{col!r} contains non-finite values")
    if len(time) < 2:
        raise r.fail(where, "an input table needs at least 2 time points")
    steps = np.diff(time)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise r.fail(where, f"time must be strictly increasing; time[{i + 1}] = {time[i + 1]:g} follows {time[i]:g}")
    tol = 1e-9 * max(1.0, abs(model.start), abs(model.stop))
    if time[0] > model.start + tol or time[-1] < model.stop - tol:
        raise r.fail(where, f"the table covers [{time[0]:g}, {time[-1]:g}] but the simulation runs over "
                            f"[{model.start:g}, {model.stop:g}]")
    return cols
