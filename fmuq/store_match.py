"""Whether a stored checkpoint belongs to this study and plan: resume it as it is, rebuild it (extended,
re-indexed, restated, repaired) or refuse it with one line.

Split from fmuq.store (which carries out the verdict): the rules of docs/ARCHITECTURE.md "Resume" and
"Nested plans" in one function of what the header and the plan say, without writing anything.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import netCDF4
import numpy as np

from fmuq import checkpoint as ckpt
from fmuq.diskio import StoreError

HINT = "; run with --fresh (fresh=True) to discard them"
PlanArrays = tuple[np.ndarray, np.ndarray, np.ndarray]  # (times, germ, physical) as the checkpoint stores them


@dataclass
class Verdict:
    """What to do with a stored checkpoint: nothing (rebuild = ""), or rewrite it for `arrays`
    ("extended", "repaired", "restated"), stored run i becoming run moved[i] when given."""

    rebuild: str = ""
    arrays: PlanArrays | None = None
    moved: np.ndarray | None = None


def rows_within(stored: np.ndarray, plan: np.ndarray) -> np.ndarray | None:
    """For each stored germ row, the index of an equal row (bit for bit) in a plan at least as long, each
    used once; None if some stored row is not in the plan."""
    if len(plan) < len(stored):
        return None
    where: dict[bytes, list[int]] = {}
    for j in range(len(plan) - 1, -1, -1):
        where.setdefault(plan[j].tobytes(), []).append(j)
    moved = np.empty(len(stored), dtype=np.int64)
    for i, row in enumerate(stored):
        free = where.get(row.tobytes())
        if not free:
            return None
        moved[i] = free.pop()
    return moved


def judge(nc: netCDF4.Dataset, path: Path, digest: str, runs_digest: str, outputs: list[str], times: np.ndarray,
          mine: PlanArrays) -> Verdict:
    """The verdict on the checkpoint open as `nc` for a study (digest, runs_digest, outputs, output grid)
    whose plan is `mine`; StoreError (one line naming `path`) when it must be refused."""
    try:
        ckpt.verify_header(nc)
        stored_digest, stored_runs_digest = str(nc.study_digest), str(nc.runs_digest)
        stored_outputs = json.loads(nc.outputs)
        stored_times, germ, physical, intact = ckpt.stored_plan(nc)
    except Exception as exc:  # noqa: BLE001 - a damaged header can fail in many ways
        raise StoreError(f"{path}: not a usable checkpoint of this fmuq version "
                         f"({' '.join(str(exc).split())}){HINT}") from None
    same = stored_digest == digest
    if not same and not (stored_runs_digest and stored_runs_digest == runs_digest):
        raise StoreError(f"{path}: these results belong to a different version of the study "
                         f"(digest {stored_digest[:12]}, now {digest[:12]}){HINT}")
    if not intact:
        if not (same and nc.plan_checksum == ckpt.plan_digest(*mine)):
            raise StoreError(f"{path}: the plan stored in the checkpoint is damaged{HINT}")
        return Verdict("repaired", mine)  # the same plan: its stored copy can be written again
    runs = len(mine[1])
    rows = min(len(germ), runs)
    if (stored_outputs != list(outputs) or not np.array_equal(stored_times, times)
            or germ.shape[1] != mine[1].shape[1]):
        raise StoreError(f"{path}: these results were made with a different design or output grid{HINT}")
    if not np.array_equal(germ[:rows], mine[1][:rows]):
        # every stored row elsewhere in a longer plan (Monte Carlo runs = 40 -> 80: the nominal run,
        # last, moves from 40 to 80): those runs are kept under their new index
        moved = rows_within(germ, mine[1])
        if moved is None:
            raise StoreError(f"{path}: these results were made with a different design (not a "
                             f"part of this one: seed, sampling or rule changed?){HINT}")
        return Verdict("extended", mine, moved)
    if runs > len(germ):
        return Verdict("extended", mine)
    if not same:  # a design that shrank: keep the stored rows, take this study's attributes
        return Verdict("restated", (stored_times, germ, physical))
    return Verdict()
