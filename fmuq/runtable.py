"""The last record of each run, kept in memory, and the results dataset (docs/ARCHITECTURE.md) made from it.

Why in memory: the store used to read its own records back from the checkpoint to write results.nc; it now
keeps, as it writes them, the records that decide each run (a run recorded twice reads as its last record),
so finalise() costs no read and no gather. The table holds what results.nc holds, so the memory is what
writing results.nc needs anyway (fmuq.study.resources checks it before the first run).
"""

from __future__ import annotations

import json
from datetime import datetime, timezone
from typing import Any

import numpy as np
import xarray as xr

from fmuq.diskio import netcdf_attr
from fmuq.records import MESSAGE_BYTES, STATUSES
from fmuq.version import __version__

_STATUS_TEXT = np.array(STATUSES)


class RunTable:
    """Per run of a plan: the status code (0 = pending), seconds, outputs and message of its last record."""

    def __init__(self, runs: int, n_outputs: int, n_times: int) -> None:
        self.runs = runs
        self.code = np.zeros(runs, dtype=np.int8)
        self.seconds = np.full(runs, np.nan)
        self.outputs = np.empty((n_outputs, runs, n_times))  # NaN where no record: set when read (variables)
        self.messages: dict[int, bytes] = {}  # runs whose last record says something
        self._row = np.zeros(runs, dtype=np.int64)  # scratch: finds a run given twice in one add()
        self._shared = False  # the outputs were handed to a dataset: copied before they change

    def add(self, index: np.ndarray, code: np.ndarray, seconds: np.ndarray, message: np.ndarray,
            outputs: Any) -> None:
        """Records in file order (later ones win); those of runs beyond this plan are ignored."""
        index = np.asarray(index, dtype=np.int64)
        if len(index) and index[0] >= 0 and index[-1] - index[0] == len(index) - 1 < self.runs - index[0] \
                and np.all(np.diff(index) == 1):  # the usual block: consecutive runs, written as slices
            self._put(slice(int(index[0]), int(index[-1]) + 1), code, seconds, message, outputs)
            return
        rows = None if not len(index) or index.max() < self.runs else np.flatnonzero(index < self.runs)
        where = index if rows is None else index[rows]
        if not len(where):
            return
        self._row[where] = np.arange(len(where))
        if not np.array_equal(self._row[where], np.arange(len(where))):  # a run twice: its last record
            last = {int(i): r for r, i in enumerate(where.tolist())}
            pick = np.sort(np.fromiter(last.values(), dtype=np.int64, count=len(last)))
            rows, where = (pick if rows is None else rows[pick]), where[pick]
        take = (lambda a: a) if rows is None else (lambda a: a[rows])
        self._put(where, take(code), take(seconds), take(message), [take(values) for values in outputs])

    def _put(self, where: np.ndarray | slice, code: np.ndarray, seconds: np.ndarray, message: np.ndarray,
             outputs: Any) -> None:
        """Records of the runs `where` (each once), replacing what those runs had."""
        if self._shared:
            self.outputs, self._shared = self.outputs.copy(), False
        self.code[where] = code
        self.seconds[where] = seconds
        for k, values in enumerate(outputs):
            self.outputs[k, where] = values
        said = message[:, 0] != 0
        if self.messages or said.any():
            runs = np.arange(self.runs)[where]
            for i in runs[~said].tolist():
                self.messages.pop(i, None)
            for i, text in zip(runs[said].tolist(), message[said]):
                self.messages[i] = bytes(text).rstrip(b"\0")

    def done(self) -> np.ndarray:
        """The runs that have a record."""
        return np.flatnonzero(self.code > 0)

    def dataset(self, times: np.ndarray, outputs: list[str], germ_names: list[str], germ: np.ndarray,
                physical: np.ndarray, attrs: dict, variable_attrs: dict, copy: bool = True) -> xr.Dataset:
        """The results layout for these runs; copy=False hands the outputs over (copied if added to later)."""
        return xr.Dataset(self.variables(outputs, variable_attrs, copy),
                          coordinates(self.runs, times, germ_names, germ, physical), self.attrs(attrs))

    def variables(self, outputs: list[str], variable_attrs: dict, copy: bool = True) -> dict[str, xr.Variable]:
        """The results' data variables (outputs, status, seconds, message), in the file's order: the message
        last, as results.nc defines it last (its width is known only at the end, fmuq.results_file)."""
        data_vars: dict[str, Any] = {}
        if (pending := self.code == 0).any():  # runs without a record: NaN (the array is made uninitialised)
            self.outputs[:, pending] = np.nan
        for k, name in enumerate(outputs):
            values = self.outputs[k].copy() if copy else self.outputs[k]
            data_vars[name] = xr.Variable(("run", "time"), values, dict(variable_attrs.get(name, {})))
        self._shared = self._shared or not copy
        data_vars["status"] = xr.Variable("run", _STATUS_TEXT[self.code],
                                          {"long_name": "run status", "flag_meanings": " ".join(STATUSES)})
        data_vars["seconds"] = xr.Variable("run", self.seconds.copy(), {"units": "s",
                                                                        "long_name": "wall time of the run"})
        message = np.zeros(self.runs, dtype="<U1")  # every message empty: what astype(str) makes of them
        if self.messages:  # (astype(str) of 3000 objects: 0.3 ms)
            message = np.full(self.runs, "", dtype=object)
            for i, text in self.messages.items():
                message[i] = text[:MESSAGE_BYTES].decode("utf-8", "replace")
            message = message.astype(str)
        data_vars["message"] = xr.Variable("run", message, {"long_name": "why the run failed"})
        return data_vars

    def attrs(self, attrs: dict) -> dict:
        """The dataset attributes: the study's and plan's, then when and what was stored."""
        counts = np.bincount(self.code, minlength=len(STATUSES))
        return {**attrs, "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "status_counts": json.dumps({s: int(n) for s, n in zip(STATUSES, counts) if n})}


def coordinates(runs: int, times: np.ndarray, germ_names: list[str], germ: np.ndarray,
                physical: np.ndarray) -> dict[str, Any]:
    """The results' coordinates: run, time, and per germ its germ and physical values (fixed by the plan)."""
    coords: dict[str, Any] = {
        "run": ("run", np.arange(runs, dtype=np.int64)),
        "time": ("time", times, {"units": "s", "long_name": "simulation time"}),
    }
    for j, name in enumerate(germ_names):
        coords[f"xi_{name}"] = ("run", germ[:runs, j], {"long_name": f"germ value of {name}"})
        coords[name] = ("run", physical[:runs, j], {"long_name": f"physical value of {name}"})
    return coords


def results_attrs(study: Any, plan: Any, meta: Any) -> dict:
    """The results' attributes a study, its plan and the FMU's StoreMeta give (without the per-file ones)."""
    attrs = {
        "study_text": study.text, "study_digest": study.digest,
        "study_path": str(study.path), "method": plan.method,
        "fmu_guid": meta.fmu_guid, "fmu_sha256": meta.fmu_sha256,
        "fmuq_version": __version__, "germ_names": json.dumps(list(plan.germ_names)),
    }
    for key, value in plan.info.items():
        attrs.setdefault(f"plan_{key}" if key in attrs else key, netcdf_attr(value))
    return attrs
