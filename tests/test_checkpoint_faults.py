"""Fault injection: a checkpoint truncated, zeroed or overwritten with garbage at random offsets.

The truth is the dataset of the same runs stored without damage. For every damaged copy, a store opened
on it either refuses it with one line (a damaged header) or reads back only runs equal to their truth,
every other run pending; completing the pending runs then gives a dataset bit-identical to the truth.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from fmuq.plan import Plan
from fmuq.store import ResultsStore, StoreError, read_checkpoint
from test_store import TIMES, FakeStudy, result

RUNS = 24
CASES_PER_KIND = 80
STATUS = {3: "failed", 10: "timeout", 17: "crashed"}  # the other runs are ok


def the_plan() -> Plan:
    return Plan("montecarlo", np.linspace(-1, 1, RUNS)[:, None], ["k"], {"seed": 3})


def truth_result(i: int):
    r = result(i, STATUS.get(i, "ok"), f"run {i} broke" if i in STATUS else "")
    r.seconds = 0.25 + i / 7  # not a round number: a damaged seconds field shows
    return r


def fill(folder: Path, indices) -> xr.Dataset:
    with ResultsStore(folder, FakeStudy(), the_plan(), TIMES, block_size=5) as store:
        for i in indices:
            store.append(truth_result(i))
        return store.finalise()


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """A checkpoint holding every run (in a scrambled order, as workers finish), and the truth."""
    folder = tmp_path_factory.mktemp("pristine")
    order = np.random.default_rng(0).permutation(RUNS)
    truth = fill(folder, order)
    (folder / "results.nc").unlink()
    return (folder / "checkpoint.nc").read_bytes(), truth


def damage(data: bytes, kind: str, rng: np.random.Generator) -> bytes:
    offset = int(rng.integers(0, len(data)))
    if kind == "truncate":
        return data[:offset]
    length = int(rng.integers(1, 600))
    region = bytes(length) if kind == "zero" else rng.bytes(length)
    return (data[:offset] + region + data[offset + length:])[: max(len(data), offset + length)]


def same(a: xr.Dataset, b: xr.Dataset, runs) -> bool:
    return all(np.array_equal(a[name].values[runs], b[name].values[runs], equal_nan=a[name].dtype.kind == "f")
               for name in ("y", "a.b[1]", "status", "message", "seconds"))


def test_no_damaged_record_is_ever_read_back_and_resume_is_exact(pristine, tmp_path, monkeypatch):
    data, truth = pristine
    monkeypatch.setattr("os.fsync", lambda fd: None)  # durability is not the question here: speed
    folder = tmp_path / "case"
    folder.mkdir()
    outcomes: Counter = Counter()
    lost_runs = 0
    for kind in ("truncate", "zero", "garbage"):
        for case in range(CASES_PER_KIND):
            rng = np.random.default_rng([case, len(kind)])
            (folder / "checkpoint.nc").write_bytes(damage(data, kind, rng))
            try:
                store = ResultsStore(folder, FakeStudy(), the_plan(), TIMES, block_size=5)
            except StoreError as exc:
                text = str(exc)
                assert "\n" not in text and "checkpoint.nc" in text and "--fresh" in text, text
                outcomes[f"{kind}: refused"] += 1
                continue
            with store:
                stored = store.dataset()
                kept = np.flatnonzero(stored.status.values != "pending")
                assert same(stored, truth, kept), f"{kind} case {case}: a damaged run read back as stored"
                assert sorted(store.completed) == kept.tolist()
                assert read_checkpoint(folder).status.values[kept].tolist() == truth.status.values[kept].tolist()
                lost_runs += RUNS - len(kept)
                outcomes[f"{kind}: " + ("detected" if len(kept) < RUNS or store.rebuilt else "harmless")] += 1
                for i in store.pending():
                    store.append(truth_result(i))
                final = store.finalise()
            assert same(final, truth, slice(None)), f"{kind} case {case}: resume differs from the truth"
            assert final.attrs["study_digest"] == truth.attrs["study_digest"]
    print(f"\n{3 * CASES_PER_KIND} damaged checkpoints: {dict(sorted(outcomes.items()))}; "
          f"{lost_runs} runs recomputed")
    assert sum(outcomes.values()) == 3 * CASES_PER_KIND
    detected = sum(n for k, n in outcomes.items() if not k.endswith("harmless"))
    assert detected >= CASES_PER_KIND  # most damage lands in records: it must be seen, not just survived


def test_a_torn_block_between_its_fields_is_not_a_result(tmp_path):
    """The old window: status written, run index not yet. Any subset of a record's fields written
    (here: a later record's outputs and status over an earlier record's place) fails its digest."""
    import netCDF4

    fill(tmp_path, range(6))
    with netCDF4.Dataset(tmp_path / "checkpoint.nc", "a") as nc:
        nc.set_auto_mask(False)
        nc["output_0"][2, :] = nc["output_0"][4, :]
        nc["status_code"][2] = nc["status_code"][4]
    with ResultsStore(tmp_path, FakeStudy(), the_plan(), TIMES) as store:
        assert store.completed == {0, 1, 3, 4, 5}
        assert store.dataset().status.values[2] == "pending"


def test_a_damaged_plan_is_rebuilt_from_the_same_plan_or_refused(tmp_path):
    import netCDF4

    fill(tmp_path, range(RUNS))
    with netCDF4.Dataset(tmp_path / "checkpoint.nc", "a") as nc:
        nc["germ"][5, 0] = 0.123  # a scribbled plan: the records are intact, the plan is not
    with pytest.raises(StoreError, match="plan stored in the checkpoint is damaged.*--fresh"):
        ResultsStore(tmp_path, FakeStudy(), Plan("montecarlo", np.linspace(-1, 1, 30)[:, None], ["k"]), TIMES)
    with ResultsStore(tmp_path, FakeStudy(), the_plan(), TIMES) as store:
        assert store.rebuilt == "repaired" and store.completed == set(range(RUNS))
        np.testing.assert_array_equal(store.dataset()["xi_k"].values, np.linspace(-1, 1, RUNS))
    with netCDF4.Dataset(tmp_path / "checkpoint.nc", "a") as nc:
        nc.setncattr("study_digest", "digest-0")  # the header no longer matches its checksum
    with pytest.raises(StoreError, match="header is damaged"):
        ResultsStore(tmp_path, FakeStudy(), the_plan(), TIMES)
    with pytest.raises(StoreError, match="header is damaged"):
        read_checkpoint(tmp_path)
