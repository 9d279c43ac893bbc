"""Resume: `fmuq run` killed with SIGKILL mid-study, run again, equals an uninterrupted run, and no run
stored before the kill is evaluated again (the test FMU logs every evaluation)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import xarray as xr

from conftest import build_pythonfmu
from fmuq.store import read_completed

REPO = Path(__file__).resolve().parents[1]
FMUS = Path(__file__).parent / "fmus"
RUNS = 40 + 1  # montecarlo adds the nominal run


def write_study(folder: Path, fmu: Path, name: str, upper: float = 2.0) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(f"""
[model]
fmu = "{fmu}"
stop = 1.0
output_interval = 0.25

[uncertain.p]
distribution = "uniform"
lower = 1.0
upper = {upper}

[outputs]
variables = ["y"]

[method]
name = "montecarlo"
runs = 40
sampling = "random"
seed = 7
pdf_times = [0.5]

[execution]
executor = "processes"
workers = 2
block_size = 2

[results]
dir = "{folder / name}"
""")
    return path


def fmuq_run(study: Path, log: Path, *extra: str, wait: bool = True, sleep: float = 0.05):
    env = {**os.environ, "PYTHONPATH": str(REPO), "FMUQ_EVAL_LOG": str(log), "FMUQ_EVAL_SLEEP": str(sleep)}
    command = [sys.executable, "-m", "fmuq.cli", "run", str(study), "--quiet", *extra]
    if wait:
        return subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    return subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def evaluations(log: Path) -> Counter:
    return Counter(float(line) for line in log.read_text().split()) if log.exists() else Counter()


def test_sigkill_then_resume_equals_an_uninterrupted_run(tmp_path):
    fmu = build_pythonfmu(FMUS / "resume_counter.py", tmp_path / "build")
    killed_study = write_study(tmp_path, fmu, "killed")
    first_log, second_log, whole_log = tmp_path / "first.log", tmp_path / "second.log", tmp_path / "whole.log"

    run = fmuq_run(killed_study, first_log, wait=False)
    results = tmp_path / "killed"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and run.poll() is None:
        try:
            if len(read_completed(results)) >= 10:
                break
        except (OSError, RuntimeError):
            pass  # the checkpoint is being created
        time.sleep(0.02)
    os.kill(run.pid, signal.SIGKILL)
    run.wait()
    time.sleep(0.5)  # orphaned workers notice the closed pipe and exit
    stored = read_completed(results)
    assert 10 <= len(stored) < RUNS, "the kill did not land mid-study"
    assert not (results / "results.nc").exists()

    resumed = fmuq_run(killed_study, second_log)
    assert resumed.returncode == 0, resumed.stderr
    whole = fmuq_run(write_study(tmp_path, fmu, "whole"), whole_log)
    assert whole.returncode == 0, whole.stderr

    a = xr.load_dataset(results / "results.nc")
    b = xr.load_dataset(tmp_path / "whole" / "results.nc")
    assert list(a.status.values) == ["ok"] * RUNS
    for name in ("y", "xi_p", "p", "status"):
        np.testing.assert_array_equal(a[name].values, b[name].values)
    assert a.attrs["study_digest"] == b.attrs["study_digest"]

    p_of_run = {float(p): i for i, p in enumerate(a["p"].values)}
    first, second = evaluations(first_log), evaluations(second_log)
    stored_p = {float(a["p"][i]) for i in stored}
    assert not stored_p & set(second), "a run stored before the kill was evaluated again"
    assert all(n == 1 for n in second.values())
    assert set(first) | set(second) == set(p_of_run)
    nominal_p = float(a["p"][int(a.attrs["nominal_run"])])  # the preflight (first run) evaluates it too
    in_flight = (set(first) & set(second)) - {nominal_p}  # evaluated before the kill but not yet stored
    # lost at most: the unsynced part of a block (block_size - 1 = 1) and, per worker (2), the run
    # whose result was still in the pipe plus the one it had started (IN_FLIGHT = 2)
    assert len(in_flight) <= 1 + 2 * 2
    print(f"\nstored at kill {len(stored)}/{RUNS}, evaluations: first {sum(first.values())}, "
          f"resumed {sum(second.values())}, re-evaluated (in flight at the kill) {len(in_flight)}")

    # a changed study refuses to resume (one line, exit 2) unless --fresh
    changed = write_study(tmp_path, fmu, "killed", upper=2.5)
    refused = fmuq_run(changed, tmp_path / "refused.log")
    assert refused.returncode == 2
    assert refused.stderr.strip().count("\n") == 0 and "--fresh" in refused.stderr
    assert not (tmp_path / "refused.log").exists()


def test_a_damaged_checkpoint_is_recomputed_where_damaged_and_resume_equals_an_uninterrupted_run(tmp_path):
    """Through the real FMU and the CLI: a finished study's checkpoint truncated, zeroed or overwritten
    in its records; `fmuq run` again evaluates exactly the runs whose records failed their checksum."""
    from fmuq.store import read_checkpoint

    fmu = build_pythonfmu(FMUS / "resume_counter.py", tmp_path / "build")
    whole = fmuq_run(write_study(tmp_path, fmu, "whole"), tmp_path / "whole.log", "--executor", "serial",
                     sleep=0.0)
    assert whole.returncode == 0, whole.stderr
    truth = xr.load_dataset(tmp_path / "whole" / "results.nc")
    pristine = (tmp_path / "whole" / "checkpoint.nc").read_bytes()
    rng = np.random.default_rng(10)
    for kind in ("truncate", "zeroed-and-garbage"):
        study = write_study(tmp_path, fmu, kind)
        folder = tmp_path / kind
        folder.mkdir()
        offset = int(rng.integers(len(pristine) // 2, len(pristine) - 4000))  # inside the records
        if kind == "truncate":
            data = pristine[:offset]
        else:
            data = (pristine[:offset] + bytes(1500) + pristine[offset + 1500:offset + 2500] + rng.bytes(1000)
                    + pristine[offset + 3500:])
        (folder / "checkpoint.nc").write_bytes(data)
        shutil.copy(tmp_path / "whole" / "preflight.nc", folder)  # the checks before the runs are not redone
        damaged = read_checkpoint(folder)
        lost = {float(p) for p, s in zip(damaged["p"].values, damaged.status.values) if s == "pending"}
        assert 0 < len(lost) < RUNS
        log = tmp_path / f"{kind}.log"
        resumed = fmuq_run(study, log, "--executor", "serial", sleep=0.0)
        assert resumed.returncode == 0, resumed.stderr
        assert set(evaluations(log)) == lost and all(n == 1 for n in evaluations(log).values())
        again = xr.load_dataset(folder / "results.nc")
        for name in ("y", "xi_p", "p", "status", "message"):
            np.testing.assert_array_equal(again[name].values, truth[name].values)
        print(f"\n{kind} at byte {offset} of {len(pristine)}: {len(lost)} runs recomputed")
