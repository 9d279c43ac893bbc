"""The dask executor recovers from hung and dead workers, and a study on a cluster always ends.

The FMU is tests/fmus/iso_misbehave.py: p = 4 hangs in doStep, anything in {1, 7, 8} gives y = p (1 + t).
No timing is asserted: a killed worker comes back in 0.2 s on an idle machine and in 20 s on a loaded one.
"""

from __future__ import annotations

import random
from dataclasses import replace

import numpy as np
import pytest

from dask_processes import separate_cluster
from fmuq.execution.dask import DaskExecutor
from fmuq.orchestrate import run_study
from test_isolation import misbehaving_fmu, plan_for, study_for  # noqa: F401 - the fixture

HEALTHY = (1, 7, 8)


def exact(ds, ok) -> None:
    """y = p (1 + t) for the runs that ended ok (the FMU's own formula, to rounding)."""
    np.testing.assert_allclose(ds["y"].values[ok], ds["p"].values[ok, None] * (1 + ds.time.values[None, :]),
                               rtol=1e-14, atol=0)


@pytest.mark.slow
def test_twelve_hanging_runs_of_41_end_with_every_healthy_run_ok_and_exact(misbehaving_fmu, tmp_path):
    rng = random.Random(10)
    p_values = [4] * 12 + [rng.choice(HEALTHY) for _ in range(29)]
    rng.shuffle(p_values)
    study = study_for(tmp_path, misbehaving_fmu, "dask", timeout=5.0, retries=0)
    executor = DaskExecutor(workers=2, timeout=5.0)
    try:
        ds = run_study(study, plan_for(p_values), progress=False, executor=executor)
    finally:
        executor.close()
    hung = np.array(p_values) == 4
    assert list(ds.status.values[hung]) == ["timeout"] * 12
    assert list(ds.status.values[~hung]) == ["ok"] * 29
    assert all(m == "no result after 5 s; dask worker killed" for m in ds.message.values[hung])
    exact(ds, ~hung)
    # each run was submitted once: no healthy run was queued behind a hung one, killed with it, rerun
    assert executor.events["runs"] == 41 and executor.events["requeued"] == 0
    assert executor.events["killed"] == 12  # one worker per hang, no other
    # and the healthy runs are the same bits as the local processes give
    reference_study = study_for(tmp_path, misbehaving_fmu, "processes", timeout=30.0, retries=0)
    reference = run_study(reference_study, plan_for(np.array(p_values)[~hung]), progress=False)
    assert np.array_equal(ds["y"].values[~hung], reference["y"].values)


def test_a_study_ends_when_no_worker_comes_back(misbehaving_fmu, tmp_path):
    """One worker without a nanny: killed for its hanging run, nobody restarts it; the watchdog ends the
    study and records the run that could not start as `crashed`, saying why."""
    with separate_cluster(tmp_path / "cluster", workers=1, nanny=False) as address:
        study = study_for(tmp_path, misbehaving_fmu, "dask", timeout=3.0, retries=0)
        study = replace(study, execution=replace(study.execution, scheduler=address))
        executor = DaskExecutor(workers=1, scheduler=address, timeout=3.0, worker_wait=2.0)
        try:
            ds = run_study(study, plan_for([1, 4, 7]), progress=False, executor=executor)
        finally:
            executor.close()
    assert list(ds.status.values) == ["ok", "timeout", "crashed"]
    exact(ds, ds.status.values == "ok")
    assert ds.message.values[2] == (f"not run: the dask scheduler {address} had no worker for 2 s; run again "
                                    "with --retry-failed once it has workers")
    assert executor.events["runs"] == 2 and executor.events["killed"] == 1


def test_a_local_cluster_that_lost_its_workers_is_rebuilt(misbehaving_fmu, tmp_path):
    import time

    executor = DaskExecutor(workers=2, timeout=20.0, worker_wait=1.0)
    try:
        client = executor.client()
        executor.pool.cluster.scale(0)  # every nanny closed: nothing would ever run
        while client.scheduler_info()["workers"]:
            time.sleep(0.1)
        study = study_for(tmp_path, misbehaving_fmu, "dask", timeout=20.0, retries=0)
        ds = run_study(study, plan_for([1, 7, 8]), progress=False, executor=executor)
    finally:
        executor.close()
    assert executor.events["rebuilt"] == 1
    assert list(ds.status.values) == ["ok"] * 3
    exact(ds, ds.status.values == "ok")
