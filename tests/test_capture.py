"""What an FMU prints or logs never reaches fmuq's streams; a failed run keeps it (issue 10, item 6)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from conftest import REPO, build_pythonfmu

FMUS = Path(__file__).parent / "fmus"


@pytest.fixture(scope="module")
def chatty_fmu(tmp_path_factory) -> Path:
    return build_pythonfmu(FMUS / "chatty.py", tmp_path_factory.mktemp("chatty"))


def chatty_study(folder: Path, fmu: Path, runs: int, executor: str) -> Path:
    path = folder / "chat.toml"
    path.write_text(f"""
[model]
fmu = "{fmu}"
stop = 1.0
output_interval = 0.05

[uncertain.p]
distribution = "uniform"
lower = 0.5
upper = 3.5

[outputs]
variables = ["y"]

[method]
name = "montecarlo"
runs = {runs}
seed = 4
nominal = false

[execution]
executor = "{executor}"
workers = 2

[results]
dir = "{folder / 'results'}"
""")
    return path


def test_chatty_fmu_through_a_closed_pipe(chatty_fmu, tmp_path):
    """`fmuq run study.toml | head -c 200`: the runs do not see the closed pipe, fmuq's stdout holds only
    fmuq's own lines, and the failed runs keep the FMU's last words and its logger's message."""
    study = chatty_study(tmp_path, chatty_fmu, runs=8, executor="processes")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "fmuq.cli", "run", str(study)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, cwd=tmp_path)
    head = proc.stdout.read(200)  # what `head -c 200` reads before it closes the pipe
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 0, err
    assert b"blah" not in head and head.startswith(b"runs ")
    assert "blah" not in err.replace("blah blah", "")  # only inside the messages of failed runs
    assert not [line for line in err.splitlines() if line.startswith("chatty")]
    ds = xr.load_dataset(tmp_path / "results" / "results.nc")
    p = ds["p"].values
    failing = np.round(p) == 2
    assert failing.any() and (~failing).any()
    assert list(ds.status.values) == ["failed" if f else "ok" for f in failing]
    ok = ~failing
    np.testing.assert_allclose(ds["y"].values[ok], p[ok, None] * ds.time.values[None, :], rtol=1e-12)
    for i in np.flatnonzero(failing):
        message = str(ds.message.values[i])
        assert "FMU log: [ERROR] chatty logger: bearing temperature 900 K" in message, message
        assert "the bearing seized" in message, message
        log = (tmp_path / "results" / "logs" / f"run_{i}.log").read_text()
        assert f"chatty stdout p={p[i]} t=0.05" in log and "chatty stderr" in log
    assert all(m == "" for m in ds.message.values[ok])
    assert sorted((tmp_path / "results" / "logs").iterdir()) == sorted(
        tmp_path / "results" / "logs" / f"run_{i}.log" for i in np.flatnonzero(failing))


def test_serial_runs_print_nothing(chatty_fmu, tmp_path, capfd):
    """In-process (serial): fd 1 and 2 point at the capture only while a run executes."""
    from fmuq.methods import get_method
    from fmuq.orchestrate import run_study
    from fmuq.study import load_study

    study = load_study(chatty_study(tmp_path, chatty_fmu, runs=4, executor="serial"))
    plan = get_method("montecarlo").design(study)
    plan.germ[:] = [[-0.9], [-0.7], [0.5], [0.8]]  # p = 0.65, 0.95, 2.75, 3.2: no failure (heap safe)
    print("before")
    ds = run_study(study, plan, progress=False)
    print("after")
    out, err = capfd.readouterr()
    assert out.splitlines() == ["before", "after"] and "blah" not in err
    assert list(ds.status.values) == ["ok"] * 4
