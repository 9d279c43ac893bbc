"""Where run results live: an append-only checkpoint while the study runs, results.nc at the end.

The checkpoint's file format (netCDF-3, one self-checking record per run) is fmuq.checkpoint, its records
fmuq.records. This module decides what a results folder may be used for (the rules: fmuq.store_match):
resume the same plan, extend it (nested designs: the stored runs are kept, the new ones are pending),
or refuse; it writes the runs as they settle, one block of records at a time; and it turns a full disk, a file-size
limit or a read-only folder into one line that names the folder (StoreResourceError). The final,
ordered NETCDF4 dataset is written once, atomically, by finalise().
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Collection

import netCDF4
import numpy as np
import xarray as xr

from fmuq import checkpoint as ckpt
from fmuq.checkpoint import read_checkpoint, read_completed
from fmuq.diskio import (NETCDF_LOCK, StoreError, StoreResourceError, Syncer, durable_replace, fsync_path,
                         one_column, resource_error, start_writeback, take_lock, write_dataset)
from fmuq.plan import Plan
from fmuq.records import RecordBlock, RecordPacker, writes
from fmuq.results_file import ResultsFile
from fmuq.runtable import RunTable, coordinates, results_attrs
from fmuq.signals import deferred
from fmuq.store_match import HINT, Verdict, judge

CHECKPOINT = ckpt.NAME
RESULTS = "results.nc"
MESSAGE_BYTES = ckpt.MESSAGE_BYTES
_STATUSES = ckpt.STATUSES
FLUSH_SECONDS = 0.5        # a block is written at the first result this long after the previous block
BUFFER_BYTES = 32 << 20    # ... or when the buffered outputs reach this size (block_size None: the only count bound)


@dataclass
class StoreMeta:
    """What the results file says about its origin, beyond the study itself."""

    fmu_guid: str = ""
    fmu_sha256: str = ""
    variable_attrs: dict[str, dict[str, str]] = field(default_factory=dict)  # output -> units/long_name


class ResultsStore:
    """The results of one study in one folder: append while running, resume, extend, finalise.

    `times` is the common output grid; `outputs` the recorded variables (named as in the study).
    A plan whose first rows are the stored plan (a nested design grown by refinement) extends the
    checkpoint: the stored runs are kept, the new ones are pending. A shorter plan whose rows begin the
    stored one sees only its own runs (the others stay in the file for a later, longer plan).
    """

    def __init__(self, directory: Path, study: Any, plan: Plan, times: np.ndarray,
                 meta: StoreMeta | None = None, fresh: bool = False, block_size: int | None = None,
                 flush_seconds: float = FLUSH_SECONDS, fsync_seconds: float = 5.0) -> None:
        if plan.runs < 1:
            raise StoreError(f"{directory}: the plan has no runs")
        self.directory = Path(directory)
        self.study, self.plan, self.meta = study, plan, meta or StoreMeta()
        self.runs = plan.runs
        self.times = np.asarray(times, dtype=np.float64)
        self.outputs = list(study.outputs)
        row_bytes = 8 * len(self.times) * max(1, len(self.outputs)) + MESSAGE_BYTES
        self.block_size = max(1, int(block_size)) if block_size else max(1, BUFFER_BYTES // row_bytes)
        self.flush_seconds = flush_seconds
        self.fsync_seconds = fsync_seconds
        self._last_fsync = time.monotonic()
        self._fsynced = 0  # records covered by the last fsync handed to the syncer
        self._syncer = Syncer()  # the fsyncs no kill can turn into a loss, off the study's thread (_write)
        self._file: ckpt.RecordFile | None = None  # the checkpoint's records (written as byte rows)
        self._writable = False  # False once closed, or after a failed write
        self._lock = None
        self.path = self.directory / CHECKPOINT
        self.results_path = self.directory / RESULTS
        self._pending: list[Any] = []  # RunResults and RecordBlocks not yet written, in arrival order
        self._rows = 0                  # ... the runs they hold
        self._pack = RecordPacker(self.outputs, len(self.times), digests=False)
        self._last_flush = time.monotonic()
        self.seconds_writing = 0.0  # wall time spent in this store (benchmarks report it)
        self._arrays: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._table = RunTable(0, len(self.outputs), len(self.times))  # the last record of each run
        self._results: ResultsFile | None = None  # results.nc's temporary file, once prepare_results() started it
        self.completed: set[int] = set()
        self.rebuilt = ""  # why the checkpoint was rewritten on opening ("extended", "repaired"), if it was
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._lock = take_lock(self.directory)
            self._open(fresh)
            self._last_flush = time.monotonic()
        except BaseException as exc:
            self.close()
            problem = resource_error(exc, self.directory, CHECKPOINT, "no run was lost") \
                if not isinstance(exc, StoreError) else None
            if problem is not None:
                raise problem from None
            raise

    # -- opening -------------------------------------------------------------------------------

    def _open(self, fresh: bool) -> None:
        t0 = time.perf_counter()
        for name in (CHECKPOINT, RESULTS):  # fresh: out of the way at once (a rename), unlinked in the
            stale = self.directory / f".{name}.stale"  # background (2-3 ms each); also one a kill left
            if fresh and os.path.exists(self.directory / name):
                os.replace(self.directory / name, stale)
            if os.path.exists(stale):
                self._syncer.submit(lambda stale=stale: stale.unlink(missing_ok=True))
        if not self.path.exists():  # a new, empty checkpoint of this plan: nothing to judge
            self._write(self._plan_arrays(), [])
            verdict, stored_runs = Verdict(), self.runs
        else:
            verdict, stored_runs = self._judge()
        records = self._record_file().read(self._file.count(), stored_runs, len(_STATUSES))
        if verdict.rebuild:
            records = self._rebuild(records, verdict.arrays, verdict.rebuild, verdict.moved)
        self._records = self._file.count()
        self._table = records.table(self.runs, len(self.times))
        self.completed = set(self._table.done().tolist())
        self._writable = True
        self.seconds_writing += time.perf_counter() - t0

    def _judge(self) -> tuple[Verdict, int]:
        """Whether the stored checkpoint belongs to this study and plan (fmuq.store_match: its header and
        plan, read with netCDF); the runs of its plan."""
        with NETCDF_LOCK:
            try:
                nc = netCDF4.Dataset(self.path, "r")
            except Exception as exc:
                raise StoreError(f"{self.path}: unreadable checkpoint ({' '.join(str(exc).split())}); run "
                                 "with --fresh (fresh=True) to discard it") from None
        with NETCDF_LOCK, nc:
            nc.set_auto_mask(False)
            return (judge(nc, self.path, self.study.digest, self._runs_digest(), self.outputs, self.times,
                          self._plan_arrays()), len(nc.dimensions["run"]))

    def _record_file(self) -> ckpt.RecordFile:
        """The checkpoint opened for its records (StoreError if their layout is not this version's)."""
        if self._file is not None:
            self._file.close()
        try:
            self._file = ckpt.RecordFile(self.path, len(self.outputs), len(self.times), writable=True)
        except ckpt.CheckpointDamaged as exc:
            raise StoreError(f"{self.path}: not a usable checkpoint of this fmuq version ({exc}){HINT}") from None
        return self._file

    def _plan_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times, germ, physical) of this store's plan, as the checkpoint stores them (made once)."""
        if self._arrays is None:
            values = self.study.physical_values(self.plan.germ)
            columns = [np.asarray(values.get(name, np.full(self.plan.runs, np.nan)), dtype=np.float64)
                       for name in self.plan.germ_names]
            physical = np.stack(columns, axis=1) if columns else np.zeros((self.plan.runs, 0))
            self._arrays = self.times, one_column(self.plan.germ), one_column(physical)
        return self._arrays

    def _header(self) -> dict[str, Any]:
        return {"study_digest": self.study.digest, "runs_digest": self._runs_digest(),
                "outputs": json.dumps(self.outputs), "statuses": json.dumps(_STATUSES),
                "germ_names": json.dumps(list(self.plan.germ_names)),
                "results_attrs": json.dumps(self._attrs(), default=str),
                "variable_attrs": json.dumps(self.meta.variable_attrs)}

    def _runs_digest(self) -> str:
        """The study's digest of what makes one run's outputs from its germ row (FMU, simulation,
        uncertain quantities, outputs: not the design), when the study provides one."""
        return str(getattr(self.study, "runs_digest", "") or "")

    def _write(self, arrays: tuple[np.ndarray, np.ndarray, np.ndarray], carried: list[tuple]) -> None:
        """A new checkpoint for `arrays`, holding the `carried` records, put in place atomically: complete
        in the kernel before its name is (a kill finds all of it or the old file). One that carries records
        is on the disk before its name; an empty one gets its fsyncs in the background while the runs
        start (a machine crash before them can leave a file whose header or plan digest fails: refused
        or rebuilt, and it held no run)."""
        tmp = self.path.with_name(CHECKPOINT + ".tmp")
        try:
            ckpt.create(tmp, *arrays, len(self.outputs), self._header())
            if carried and len(carried[0]):
                file = ckpt.RecordFile(tmp, len(self.outputs), len(self.times), writable=True)
                try:
                    ckpt.append_records(file, 0, *carried)
                finally:
                    file.close()
                durable_replace(tmp, self.path)
            else:
                os.replace(tmp, self.path)
                path = self.path
                self._syncer.submit(lambda: (fsync_path(path), fsync_path(path.parent)))
        finally:
            tmp.unlink(missing_ok=True)

    def _rebuild(self, records: ckpt.Records, arrays: tuple[np.ndarray, np.ndarray, np.ndarray], why: str,
                 moved: np.ndarray | None = None) -> ckpt.Records:
        """Rewrite the checkpoint for `arrays` with the last valid record of each of its runs (stored run
        i becomes run moved[i] when given); the records it holds."""
        pick = np.sort(records.latest(len(arrays[1])))
        pick = pick[pick >= 0]
        index = records.index[pick] if moved is None else moved[records.index[pick]]
        carried = ckpt.Records(np.arange(len(pick)), index, records.code[pick], records.seconds[pick],
                               records.message[pick], [v[pick] for v in records.outputs])
        self._write(arrays, [carried.index, carried.code, carried.seconds, carried.message, carried.outputs])
        self._record_file()
        self.rebuilt = why
        return carried

    def _attrs(self) -> dict:
        """The dataset attributes this study and plan give (without the per-file ones)."""
        return results_attrs(self.study, self.plan, self.meta)

    # -- writing -------------------------------------------------------------------------------

    def append(self, result: Any) -> None:
        """Keep one settled run; written with the next block: when block_size runs are buffered or
        at the first result flush_seconds after the previous block (so a block holds what arrived in
        that time: many fast runs per write, a slow run written as it arrives)."""
        self._pending.append(result)
        self._rows += 1
        self._maybe_flush()

    def append_block(self, block: RecordBlock) -> None:
        """Keep settled runs that arrive as records (a worker packed them with packer()), as append does."""
        if len(block):
            self._pending.append(block)
            self._rows += len(block)
            self._maybe_flush()

    def packer(self) -> RecordPacker:
        """What turns runs into this store's records, digests included (picklable: for worker processes)."""
        return RecordPacker(self.outputs, len(self.times))

    def _maybe_flush(self) -> None:
        if self._rows >= self.block_size or time.monotonic() - self._last_flush >= self.flush_seconds:
            self.flush()

    def flush(self) -> None:
        """Append the buffered runs (in writes of at most block_size records) and sync, so a kill after
        this loses none of them. SIGINT/SIGTERM wait until the block is written. A write that fails (full
        disk, file-size limit) leaves the store closed and raises StoreResourceError; every earlier block
        is intact."""
        self._last_flush = time.monotonic()
        if not self._pending:
            return
        if not self._writable:
            raise StoreError(f"{self.path}: the checkpoint is closed after a failed write")
        t0 = time.perf_counter()
        items, self._pending, self._rows = self._pending, [], 0
        try:
            blocks = RecordBlock.blocks(items, self._pack)
            for block in blocks:
                block.digests()
            with deferred():
                for parts in writes(blocks, self.block_size):
                    for rows in self._file.append_blocks(self._records, parts):
                        self._records += len(rows)
                        index, code, seconds, message, outputs = self._file.fields(rows)
                        self._table.add(index, code, seconds, message, outputs)
                        self.completed.update(index.tolist())
                if time.monotonic() - self._last_fsync >= self.fsync_seconds and not self._syncer.busy():
                    self._background_fsync()  # and, every few seconds, on the disk (a machine crash), in
                    # the background: close() waits for it
                else:  # else on its way there (the next fsync waits for less; about 0.1 ms)
                    start_writeback(self._file.fd)
        except BaseException as exc:
            self._writable = False  # write nothing more (close() releases the file)
            problem = resource_error(exc, self.directory, CHECKPOINT,
                                     f"the {len(self.completed)} runs stored before are intact")
            if problem is not None:
                raise problem from None
            raise
        self.seconds_writing += time.perf_counter() - t0

    # -- reading -------------------------------------------------------------------------------

    def pending(self, retry: Collection[str] = ()) -> list[int]:
        """Run indices not yet in the checkpoint, in plan order; with retry (statuses, e.g. RETRYABLE) also
        the runs whose last valid record has one of them (recorded again, the later record wins)."""
        again: set[int] = set()
        if retry:
            wanted = [code for code, status in enumerate(_STATUSES) if status in {str(s) for s in retry}]
            again = set(np.flatnonzero(np.isin(self._table.code, wanted)).tolist())
        return [i for i in range(self.runs) if i not in self.completed or i in again]

    def prepare_results(self, background: bool = True) -> None:
        """Start writing what results.nc holds besides the runs' values (fmuq.results_file) in a background
        thread, so that it overlaps the runs' start-up; finalise() writes the rest. Call it when the study's
        thread has no other netCDF work before finalise() (HDF5 is not thread-safe): run_study does, once the
        runs are under way (its receiver's runs_started)."""
        if self._results is None and self._writable:
            t0 = time.perf_counter()
            _, germ, physical = self._plan_arrays()
            names = list(self.plan.germ_names)
            coords = coordinates(self.runs, self.times, names, germ[:, :len(names)], physical)
            self._results = ResultsFile.of_store(self.results_path.with_name(RESULTS + ".tmp"), self.times,
                                                 self.outputs, self.meta.variable_attrs, coords, self._attrs())
            if background:  # (else finalise, which counts its own time)
                self._results.start()
                self.seconds_writing += time.perf_counter() - t0

    def finalise(self, attrs: dict | None = None) -> xr.Dataset:
        """Write <results_dir>/results.nc (NETCDF4, ordered by run) and return it, loaded; `attrs`: more
        dataset attributes (e.g. the executor's findings, fmuq.findings.store).

        Uncompressed: zlib took 10-60x the time of the write for 4 % less (19 % with shuffle) on smooth
        double trajectories, and the checkpoint beside it holds the same bytes uncompressed anyway."""
        self.flush()
        t0 = time.perf_counter()
        if not self._writable:
            raise StoreError(f"{self.path}: the checkpoint is closed")
        if self._records > self._fsynced:
            self._background_fsync()  # every record on the disk while results.nc is written (close waits)
        self.prepare_results(background=False)  # here, on this thread, unless it was started before
        file, self._results = self._results, None
        try:
            ds = file.publish(self.results_path, self._table.variables(self.outputs, self.meta.variable_attrs,
                                                                       copy=False), self._table.attrs(attrs or {}))
            self._syncer.submit(lambda: fsync_path(self.directory))  # the new name, in the background
        except BaseException as exc:
            file.discard()
            problem = resource_error(exc, self.directory, RESULTS,
                                     f"all {len(self.completed)} runs are stored in {CHECKPOINT}")
            if problem is not None:
                raise problem from None
            raise
        finally:
            file.close()
        self.seconds_writing += time.perf_counter() - t0
        return ds

    def dataset(self, copy: bool = True) -> xr.Dataset:
        """The results dataset of the records written (runs not yet done have status 'pending'), from the
        store's own copy of them (fmuq.runtable); copy=False shares the outputs' memory (finalise)."""
        if not self._writable:
            raise StoreError(f"{self.path}: the checkpoint is closed")
        _, germ, physical = self._plan_arrays()
        names = list(self.plan.germ_names)
        return self._table.dataset(self.times, self.outputs, names, germ[:, :len(names)], physical, self._attrs(),
                                   self.meta.variable_attrs, copy=copy)

    def _background_fsync(self) -> None:
        self._last_fsync, self._fsynced = time.monotonic(), self._records
        self._syncer.submit(self._fsync)

    def _fsync(self) -> None:
        self._last_fsync = time.monotonic()
        if self._file is not None:
            try:
                os.fsync(self._file.fd)
            except OSError:
                pass

    def close(self) -> None:
        """Write what is buffered, put it on the disk and release the files (safe to call twice,
        and after a failed write). Its time counts as writing: the study's wall includes it."""
        t0 = time.perf_counter()
        try:
            if self._writable:
                try:
                    self.flush()
                    self._syncer.drain()
                    if self._records > self._fsynced:  # not all on the disk yet
                        self._fsync()
                finally:
                    self._writable = False
        finally:
            if self._results is not None:  # prepared, never finalised: the temporary file goes
                self._results.discard()
                self._results = None
            self._syncer.close()  # before the fd it may be using is closed
            if self._file is not None:
                self._file.close()
                self._file = None
            if self._lock is not None:
                self._lock.close()
                self._lock = None
            self.seconds_writing += time.perf_counter() - t0

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["ResultsStore", "StoreError", "StoreMeta", "StoreResourceError", "read_checkpoint", "read_completed",
           "write_dataset"]
