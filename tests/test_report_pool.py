"""The report's figures drawn by workers forked from the run workers' fork server (`fmuq run` with process
workers, fmuq.execution.prestart.start(report=True)) are byte for byte the ones drawn in this process, and the
process that asked for them never imports matplotlib; the analysis' threads change no number."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from fmuq.distributions import make_distribution
from fmuq.execution.prestart import uses_fork_server
from fmuq.methods import statistics_dataset
from fmuq.report import write_report
from test_methods import FakeStudy, MethodSpec, run

REPO = Path(__file__).resolve().parents[1]

SERVED = """
import json, sys
from pathlib import Path
from fmuq.execution import prestart
prestart.start(report=True)          # as fmuq.cli does for `fmuq run` with process workers
import xarray as xr
from fmuq.report import PendingReport, drawing
folder = Path(sys.argv[1])
results, stats = xr.load_dataset(folder / "results.nc"), xr.load_dataset(folder / "statistics.nc")
report = PendingReport(results, stats, folder / "served", workers=2)
report.finish()
print(json.dumps({"matplotlib": "matplotlib" in sys.modules, "method": drawing._pool_context()[0].get_start_method(),
                  "processes": report.drawing.processes}))
"""


def three_outputs(p, t):
    x, z = p["x"][:, None], p["z"][:, None]
    return {"y": (1 + t) + (2 + np.sin(3 * t)) * x + 0.3 * z, "w": x * z * t, "v": np.exp(0.2 * x) + z ** 2 + 0.1 * t}


@pytest.mark.skipif(not uses_fork_server(), reason="workers fork from a fork server on Linux only")
def test_figures_from_the_fork_servers_workers_are_the_ones_drawn_here(tmp_path):
    study = FakeStudy(["x", "z"], [make_distribution("uniform", lower=0.5, upper=1.5),
                                   make_distribution("normal", mean=0.0, std=0.2)],
                      MethodSpec("collocation", {"order": 3, "pdf_times": [0.2, 0.6]}), ["y", "w", "v"])
    _, results, stats = run(study, three_outputs)
    results.attrs.update(study_text="[model]\nfmu = 'x.fmu'\n", study_path="studies/three.toml")
    results.to_netcdf(tmp_path / "results.nc")
    stats.to_netcdf(tmp_path / "statistics.nc")
    results, stats = xr.load_dataset(tmp_path / "results.nc"), xr.load_dataset(tmp_path / "statistics.nc")
    write_report(results, stats, tmp_path / "here", workers=1)          # drawn in this process
    out = subprocess.run([sys.executable, "-c", SERVED, str(tmp_path)], capture_output=True, text=True,
                         timeout=300, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got == {"matplotlib": False, "method": "forkserver", "processes": 2}
    here = sorted((tmp_path / "here" / "figures").glob("*.png"))
    served = sorted((tmp_path / "served" / "figures").glob("*.png"))
    kinds = {p.name.split("_")[0] for p in here}
    assert kinds == {"temporal", "distributions", "sobol", "loo"} and len(here) == 10   # every kind sent its data
    assert [p.name for p in served] == [p.name for p in here]
    differ = [p.name for p, q in zip(here, served) if p.read_bytes() != q.read_bytes()]
    assert not differ
    assert (tmp_path / "here" / "summary.md").read_text() == (tmp_path / "served" / "summary.md").read_text()


def test_the_pdfs_on_threads_are_the_ones_computed_one_by_one(monkeypatch):
    study = FakeStudy(["x", "z"], [make_distribution("uniform", lower=0.5, upper=1.5),
                                   make_distribution("normal", mean=0.0, std=0.2)],
                      MethodSpec("collocation", {"order": 3, "pdf_times": [0.2, 0.4, 0.6]}), ["y", "w", "v"])
    monkeypatch.setattr(statistics_dataset, "KDE_PARALLEL_FROM", 0)        # every PDF on the threads
    _, _, threaded = run(study, three_outputs)
    monkeypatch.setattr(statistics_dataset, "KDE_PARALLEL_FROM", float("inf"))
    _, _, serial = run(study, three_outputs)
    assert np.isfinite(threaded["pdf"].values).all()
    xr.testing.assert_identical(threaded, serial)
