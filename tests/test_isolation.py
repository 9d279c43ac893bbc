"""Failure isolation: an FMU that raises, returns NaN, hangs or kills its process fails that run only."""

from __future__ import annotations

import io
from contextlib import redirect_stderr
from pathlib import Path

import numpy as np
import pytest

from conftest import build_pythonfmu
from fmuq.orchestrate import run_study
from fmuq.plan import Plan
from fmuq.study import load_study

FMUS = Path(__file__).parent / "fmus"
# p (rounded) -> what iso_misbehave.py does
EXPECTED = {1: "ok", 2: "failed", 3: "nonfinite", 4: "timeout", 5: "crashed", 6: "crashed", 7: "ok", 8: "ok"}


@pytest.fixture(scope="module")
def misbehaving_fmu(tmp_path_factory) -> Path:
    return build_pythonfmu(FMUS / "iso_misbehave.py", tmp_path_factory.mktemp("iso"))


def study_for(tmp: Path, fmu: Path, executor: str, timeout: float = 2.0, retries: int = 1):
    path = tmp / f"iso_{executor}.toml"
    path.write_text(f"""
[model]
fmu = "{fmu}"
stop = 1.0
output_interval = 0.1

[uncertain.p]
distribution = "uniform"
lower = 0.5
upper = 8.5

[outputs]
variables = ["y"]

[method]
name = "montecarlo"

[execution]
executor = "{executor}"
workers = 2
timeout = {timeout}
retries = {retries}

[results]
dir = "{tmp / executor}"
""")
    return load_study(path)


def plan_for(p_values) -> Plan:
    p = np.asarray(p_values, dtype=float)
    return Plan("montecarlo", ((p - 0.5) / 8.0 * 2.0 - 1.0)[:, None], ["p"])


def check(ds, p_values) -> None:
    status = list(ds.status.values)
    assert status == [EXPECTED[round(p)] for p in p_values]
    ok = ds.status.values == "ok"
    np.testing.assert_allclose(ds["y"].values[ok], ds["p"].values[ok, None] * (1 + ds.time.values[None, :]),
                               rtol=1e-12)
    assert np.isnan(ds["y"].values[ds.status.values != "ok"][:, -1]).all()
    assert all(m == "" for m in ds.message.values[ok])
    assert all(m for m in ds.message.values[~ok])


def test_processes_isolate_every_kind_of_failure(misbehaving_fmu, tmp_path):
    p_values = [1, 2, 3, 4, 5, 6, 7, 8, 1]
    study = study_for(tmp_path, misbehaving_fmu, "processes", timeout=1.5, retries=1)
    err = io.StringIO()
    with redirect_stderr(err):
        ds = run_study(study, plan_for(p_values), progress=True)
    check(ds, p_values)
    message = dict(zip(p_values, ds.message.values))
    assert "p == 2 is forbidden" in message[2] or "fmi2DoStep" in message[2]
    assert "(after 2 attempts)" in message[2] and "(after 2 attempts)" in message[5]
    assert "SIGABRT" in message[5] and "SIGSEGV" in message[6]
    assert "no result after 1.5 s" in message[4]
    assert "nan" in message[3].lower()  # NaN is deterministic: not retried
    assert "after" not in message[3]
    summary = err.getvalue().splitlines()
    assert summary[0].startswith("fmuq: 9 runs in")
    assert "5 failed (2 crashed, 1 failed, 1 nonfinite, 1 timeout)" in summary[0]
    assert any("run 3: timeout" in line for line in summary[1:])


def test_dask_isolates_crashes_and_hangs(misbehaving_fmu, tmp_path):
    p_values = [1, 2, 3, 4, 5, 7]
    # each worker holds one pinned task at a time, so the runs behind the hang (p = 4), the abort (p = 5)
    # and the raising FMU (p = 2, whose worker is retired) are never killed with them: the statuses are
    # deterministic. The clock starts after the worker's warm-up, so 6 s is ample even under load.
    study = study_for(tmp_path, misbehaving_fmu, "dask", timeout=6.0, retries=0)
    ds = run_study(study, plan_for(p_values), progress=False)
    check(ds, p_values)
    assert "died" in ds.message.values[4] and "no result after 6 s" in ds.message.values[3]


SERIAL_DRIVER = """
import os, sys
sys.path.insert(0, {tests!r})
from test_isolation import study_for, plan_for
from pathlib import Path
from fmuq.orchestrate import run_study
run_study(study_for(Path({tmp!r}), Path({fmu!r}), "serial", retries=2), plan_for({p!r}), progress=False)
os._exit(0)  # no interpreter clean-up: an FMU that raised may have corrupted this process's heap
"""


def test_serial_isolates_exceptions_and_nan(misbehaving_fmu, tmp_path):
    """Serial runs in the calling process, so this test gives it a process of its own: a pythonfmu FMU
    that raises can corrupt the heap of the process it runs in (the processes executor retires such a
    worker; serial cannot)."""
    import os
    import subprocess
    import sys
    import xarray as xr

    p_values = [1, 2, 3, 7]
    script = SERIAL_DRIVER.format(tests=str(Path(__file__).parent), tmp=str(tmp_path), fmu=str(misbehaving_fmu),
                                  p=p_values)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    subprocess.run([sys.executable, "-c", script], env=env, check=True, timeout=120)
    ds = xr.load_dataset(tmp_path / "serial" / "results.nc")
    check(ds, p_values)
    assert "(after 3 attempts)" in ds.message.values[1]


def test_processes_retire_a_worker_whose_fmu_raised(misbehaving_fmu, tmp_path):
    """After an FMU raised, its worker leaves; the runs queued behind it go to a new worker, none is lost."""
    p_values = [2, 1, 7, 8, 1, 7]
    study = study_for(tmp_path, misbehaving_fmu, "processes", timeout=30.0, retries=0)
    from dataclasses import replace
    study = replace(study, execution=replace(study.execution, workers=1))
    ds = run_study(study, plan_for(p_values), progress=False)
    check(ds, p_values)


DRIVER = """
import sys
sys.path.insert(0, {tests!r})
from test_isolation import study_for, plan_for
from pathlib import Path
from fmuq.orchestrate import run_study
run_study(study_for(Path({tmp!r}), Path({fmu!r}), "processes", timeout=600), plan_for([4]), progress=False)
"""


def test_workers_die_with_a_killed_study(misbehaving_fmu, tmp_path):
    """SIGKILL of the study while its worker hangs in the FMU: the kernel takes the worker down too."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import psutil

    script = DRIVER.format(tests=str(Path(__file__).parent), tmp=str(tmp_path), fmu=str(misbehaving_fmu))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    driver = subprocess.Popen([sys.executable, "-c", script], env=env)
    workers: list = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not workers:
        # spawned workers run spawn_main; on Linux they are forked from the fork server and share its
        # command line (the server, their parent, must go too)
        found = []
        for child in psutil.Process(driver.pid).children(recursive=True):
            try:  # a child may exit (or be a zombie not yet reaped) between the listing and the look
                line = " ".join(child.cmdline())
                if any(key in line for key in ("spawn_main", "forkserver")):
                    found.append((child, "spawn_main" in line or child.ppid() != driver.pid))
            except psutil.Error:
                continue
        if any(is_worker for _, is_worker in found):
            workers = [child for child, _ in found]
        time.sleep(0.1)
    assert workers, "no worker process appeared"
    time.sleep(1.5)  # the worker is now inside the hanging run
    os.kill(driver.pid, signal.SIGKILL)
    driver.wait()
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive


def test_workers_that_cannot_load_the_fmu_stop_the_study_with_one_line(tmp_path, monkeypatch):
    from fmuq.execution.worker_process import WorkerStartError

    fmu = build_pythonfmu(FMUS / "iso_dies_on_load.py", tmp_path / "build")
    path = tmp_path / "dies.toml"
    path.write_text(f"""
[model]
fmu = "{fmu}"
stop = 1.0
output_interval = 0.5

[uncertain.p]
distribution = "uniform"
lower = 0.5
upper = 8.5

[outputs]
variables = ["y"]

[method]
name = "montecarlo"

[results]
dir = "{tmp_path / 'dies'}"
""")
    study = load_study(path)
    monkeypatch.setenv("FMUQ_DIE_ON_LOAD", "1")
    with pytest.raises(WorkerStartError, match=r"3 worker processes in a row died while loading the FMU "
                                               r"\(worker process killed by SIGABRT\)"):
        run_study(study, plan_for([1.0, 2.0]), progress=False, executor="processes", workers=1)
