"""SIGTERM and Ctrl-C in every phase of `fmuq run` (runs, analysis, report): the study stops at the next
safe point with 128 + the signal number, one line on stderr says what is kept, and nothing stored is lost
or computed again. One study folder goes through all the phases in turn."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr

from conftest import build_pythonfmu
from fmuq.store import read_checkpoint, read_completed
from test_resume import RUNS, evaluations, write_study

REPO = Path(__file__).resolve().parents[1]
FMUS = Path(__file__).parent / "fmus"


def start(study: Path, log: Path, sleep: float, pause: str = "") -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO), "FMUQ_EVAL_LOG": str(log), "FMUQ_EVAL_SLEEP": str(sleep),
           "FMUQ_TEST_PAUSE": pause}
    return subprocess.Popen([sys.executable, "-m", "fmuq.cli", "run", str(study), "--quiet"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop_when_paused(run: subprocess.Popen, signum: int) -> tuple[int, str]:
    """Send `signum` once the CLI says it is holding the phase; (exit code, the rest of stderr)."""
    line = run.stderr.readline()
    assert "pausing" in line, line + run.stderr.read()
    run.send_signal(signum)
    _, err = run.communicate(timeout=120)
    return run.returncode, err


def exact(ds: xr.Dataset, runs) -> None:
    """The test FMU's outputs: y(0) = p, y(t) = p^2 + t afterwards."""
    p, t = ds["p"].values[runs, None], ds.time.values[None, 1:]
    np.testing.assert_allclose(ds["y"].values[runs, 1:], p ** 2 + t, rtol=1e-12)
    np.testing.assert_array_equal(ds["y"].values[runs, 0], ds["p"].values[runs])


def test_sigterm_and_ctrl_c_in_each_phase_stop_cleanly_and_lose_nothing(tmp_path):
    fmu = build_pythonfmu(FMUS / "resume_counter.py", tmp_path / "build")
    study = write_study(tmp_path, fmu, "phases")
    folder, log = tmp_path / "phases", tmp_path / "evaluations.log"

    # 1. runs: SIGTERM while the workers run (slow runs), once a few blocks are stored
    run = start(study, log, sleep=0.15)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and run.poll() is None:
        try:
            if len(read_completed(folder)) >= 6:
                break
        except ValueError:
            pass  # being created
        time.sleep(0.02)
    run.send_signal(signal.SIGTERM)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 143, err
    assert err.strip().splitlines() == [err.strip()] and "stopped by SIGTERM during the runs" in err
    assert "checkpoint.nc" in err and "Traceback" not in err
    stored = read_checkpoint(folder)
    done = np.flatnonzero(stored.status.values == "ok")
    assert 6 <= len(done) < RUNS and set(stored.status.values) == {"ok", "pending"}
    exact(stored, done)
    assert not (folder / "results.nc").exists()
    evaluated_before = sum(evaluations(log).values())

    # 2. analysis: the remaining runs resume, then SIGTERM while the analysis is held
    code, err = stop_when_paused(start(study, log, sleep=0.0, pause="analysis:3"), signal.SIGTERM)
    assert code == 143, err
    assert "stopped by SIGTERM during the analysis" in err and "results.nc" in err and "Traceback" not in err
    results = xr.load_dataset(folder / "results.nc")
    assert list(results.status.values) == ["ok"] * RUNS
    exact(results, slice(None))
    np.testing.assert_array_equal(results["y"].values[done], stored["y"].values[done])
    assert not (folder / "statistics.nc").exists()
    evaluated = evaluations(log)
    nominal = float(stored["p"].values[-1])  # the checks before the runs (fmuq.preflight) evaluate it too
    stored_p = {float(p) for p in stored["p"].values[done]} - {nominal}
    assert all(evaluated[p] == 1 for p in stored_p), "a run stored before SIGTERM was computed again"
    assert sum(evaluated.values()) - evaluated_before <= RUNS - len(done) + 4  # + the runs in flight at 1.

    # 3. report: Ctrl-C while the report is held: the statistics are complete, exit 130
    code, err = stop_when_paused(start(study, log, sleep=0.0, pause="report:3"), signal.SIGINT)
    assert code == 130, err
    assert "stopped by SIGINT during the report" in err and "fmuq report" in err and "Traceback" not in err
    stats = xr.load_dataset(folder / "statistics.nc")
    assert stats.attrs["n_runs"] == RUNS

    # 4. and once more without a signal: nothing is computed again, exit 0
    count = sum(evaluations(log).values())
    final = start(study, log, sleep=0.0)
    out, err = final.communicate(timeout=120)
    assert final.returncode == 0, err
    assert sum(evaluations(log).values()) == count
    assert (folder / "summary.md").exists()
    xr.testing.assert_identical(xr.load_dataset(folder / "results.nc").drop_attrs(), results.drop_attrs())
