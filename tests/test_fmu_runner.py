"""fmuq.fmu: archive checks, model info, and the reusable FmuRunner (instance reuse, inputs, failures)."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest

from conftest import REPO, build_pythonfmu
from fmuq.fmu import FmuError, FmuRunner, RunnerSpec, RunTask, extract_fmu, inspect_fmu, open_fmu, output_grid
from fmuq.fmu.runner import input_table, sample_on_grid

PROBE = '''
import math
import time
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real, Integer


class RunnerProbe(Fmi2Slave):
    """x' = k * u; y = u (echo); mode: 0 fine, 1 raise at t >= 0.5, 2 NaN at t >= 0.5, 3 slow steps."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k = 1.0
        self.x0 = 0.0
        self.mode = 0
        self.u = 0.0
        self.x = 0.0
        self.y = 0.0
        self.register_variable(Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Real("x0", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Integer("mode", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.x = self.x0

    def do_step(self, t, dt):
        if self.mode == 1 and t >= 0.5:
            raise RuntimeError("probe failure")
        if self.mode == 3:
            time.sleep(0.02)
        self.x += dt * self.k * self.u if self.mode != 2 or t < 0.5 else math.nan
        self.y = self.u
        return True
'''


@pytest.fixture(scope="module")
def probe_fmu(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("probe")
    script = folder / "RunnerProbe.py"
    script.write_text(PROBE)
    return build_pythonfmu(script, folder / "out")


def spec_for(fmu: Path, **kw) -> RunnerSpec:
    base = dict(fmu_path=fmu, fmi_type="CoSimulation", start=0.0, stop=1.0, output_interval=0.1,
                outputs=["x", "y"], parameters={})
    base.update(kw)
    return RunnerSpec(**base)


def test_output_grid_includes_stop_within_tolerance():
    assert np.allclose(output_grid(0.0, 1.0, 0.1), np.linspace(0, 1, 11))
    assert len(output_grid(0.0, 0.3, 0.1)) == 4  # 0.3 / 0.1 = 2.9999999999999996
    assert output_grid(0.0, 1.05, 0.1)[-1] == pytest.approx(1.0)


def test_sample_on_grid_copies_samples_and_keeps_post_event_value():
    t = np.array([0.0, 0.5, 0.5, 1.0])
    v = np.array([0.0, 1.0, 2.0, 3.0])
    out = sample_on_grid(t, v, np.array([0.0, 0.25, 0.5, 1.0]))
    assert out.tolist() == [0.0, 0.5, 2.0, 3.0]


def test_input_table_merges_time_grids():
    table = input_table({"a": (np.array([0.0, 1.0]), np.array([0.0, 1.0])),
                         "b": (np.array([0.0, 0.5, 1.0]), np.array([2.0, 2.0, 4.0]))})
    assert table["time"].tolist() == [0.0, 0.5, 1.0]
    assert table["a"].tolist() == [0.0, 0.5, 1.0]
    assert input_table({}) is None


def test_reset_reuse_gives_identical_runs(probe_fmu):
    with FmuRunner(spec_for(probe_fmu, parameters={"x0": 1.0})) as runner:
        t = np.array([0.0, 1.0])
        a1 = runner.run(RunTask(0, {"k": 2.0}, {"u": (t, np.array([1.0, 1.0]))}))
        b = runner.run(RunTask(1, {"k": 3.0, "x0": 0.0}, {"u": (t, np.array([1.0, 1.0]))}))
        a2 = runner.run(RunTask(2, {"k": 2.0}, {"u": (t, np.array([1.0, 1.0]))}))
    assert a1.status == b.status == a2.status == "ok"
    assert np.array_equal(a1.outputs["x"], a2.outputs["x"])
    assert a1.outputs["x"][-1] == pytest.approx(1.0 + 2.0)  # fixed x0 from the spec, k from the task
    assert b.outputs["x"][-1] == pytest.approx(3.0)          # the task overrides the spec


def test_runner_equals_direct_fmpy(probe_fmu):
    t = np.linspace(0.0, 1.0, 5)
    u = np.sin(3 * t)
    with FmuRunner(spec_for(probe_fmu)) as runner:
        ours = runner.run(RunTask(0, {"k": 1.5}, {"u": (t, u)}))
    signal = np.array(list(zip(t, u)), dtype=[("time", float), ("u", float)])
    direct = fmpy.simulate_fmu(str(probe_fmu), start_values={"k": 1.5}, input=signal, output=["x", "y"],
                               stop_time=1.0, output_interval=0.1)
    assert np.array_equal(ours.outputs["x"], direct["x"])


FAILURES = """
import json, os, sys
import numpy as np
from fmuq.fmu import FmuRunner, RunnerSpec, RunTask
spec = RunnerSpec(sys.argv[1], "CoSimulation", 0.0, 1.0, 0.1, ["x", "y"], timeout=0.05)
out = {}
with FmuRunner(spec) as runner:
    for name, task in [("raised", RunTask(0, {"mode": 1})), ("nan", RunTask(1, {"mode": 2})),
                       ("slow", RunTask(2, {"mode": 3})), ("unknown", RunTask(3, {"no_such_variable": 1.0})),
                       ("fine", RunTask(4, {"k": 1.0}, {"u": (np.array([0.0, 1.0]), np.array([1.0, 1.0]))}))]:
        r = runner.run(task)
        out[name] = [r.status, r.message, None if r.outputs is None else float(r.outputs["x"][-1])]
    out["tainted"] = runner.tainted
print(json.dumps(out), flush=True)
os._exit(0)  # pythonfmu may have corrupted the heap after the exception in do_step (see FmuRunner._retire)
"""


def test_failures_become_statuses_and_the_runner_recovers(probe_fmu):
    """In a child process: after pythonfmu raises in do_step the process is not trusted (FmuRunner._retire)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-c", FAILURES, str(probe_fmu)], capture_output=True, text=True,
                          env=env, timeout=120)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    raised, nan, slow, unknown, fine = (out[k] for k in ("raised", "nan", "slow", "unknown", "fine"))
    assert raised[0] == "failed" and raised[2] is None and "\n" not in raised[1]
    assert nan[0] == "nonfinite" and "'x'" in nan[1] and "t=0.6" in nan[1]
    assert slow[0] == "timeout" and "limit 0.05" in slow[1]
    assert unknown[0] == "failed" and "no_such_variable" in unknown[1]
    assert fine[0] == "ok" and fine[2] == pytest.approx(1.0)
    assert out["tainted"] is True


def test_soft_failures_keep_the_instance(probe_fmu):
    """NaN outputs and the soft timeout end the run normally: reset() and reuse go on, nothing is tainted."""
    with FmuRunner(spec_for(probe_fmu, timeout=0.05)) as runner:
        first = runner.instance
        statuses = [runner.run(RunTask(i, {"mode": m})).status for i, m in enumerate((2, 3, 0))]
        assert statuses == ["nonfinite", "timeout", "ok"]
        unknown = runner.run(RunTask(3, {"nope": 1.0}))
        assert unknown.status == "failed" and "unknown variable(s) nope" in unknown.message
        assert runner.instance is first and not runner.tainted


def test_runner_rejects_missing_interface(probe_fmu):
    with pytest.raises(FmuError, match="no ModelExchange interface"):
        FmuRunner(spec_for(probe_fmu, fmi_type="ModelExchange"))


def test_a_runner_on_the_study_extraction_reads_it_and_falls_back_to_the_archive_checks(probe_fmu, tmp_path):
    """With `extracted` (run_study's one extraction) the runner reads the description there; a folder that
    lacks the interface asked for gets open_fmu's one-line refusal, as the archive alone would."""
    import dataclasses

    folder = extract_fmu(probe_fmu, tmp_path / "x")
    task = RunTask(0, {"k": 2.0}, {"u": (np.array([0.0, 1.0]), np.array([1.0, 1.0]))})
    with FmuRunner(spec_for(probe_fmu)) as alone, \
            FmuRunner(dataclasses.replace(spec_for(probe_fmu), extracted=folder)) as shared:
        assert shared.folder == folder and alone.folder != folder
        a, b = alone.run(task), shared.run(task)
    assert a.status == b.status == "ok" and np.array_equal(a.outputs["x"], b.outputs["x"])
    assert folder.is_dir()  # the study's folder: the study removes it, not the runner
    with pytest.raises(FmuError, match="no ModelExchange interface"):
        FmuRunner(dataclasses.replace(spec_for(probe_fmu, fmi_type="ModelExchange"), extracted=folder))


def test_inspect_reports_variables(mass_damper_fmu):
    info = inspect_fmu(mass_damper_fmu)
    assert info.fmi_version == "2.0" and info.interfaces == ["CoSimulation", "ModelExchange"]
    assert "linux64" in info.platforms and len(info.sha256) == 64
    c = info.variables["spring.c"]
    assert (c.causality, c.type, c.unit, c.min) == ("parameter", "Real", "N/m", 0.0)
    assert info.variables["y"].why_not_settable().startswith("has causality 'output'")
    assert info.variables["spring.flange_b.s"].why_not_settable() is not None
    assert info.variables["damper.v_rel"].why_not_settable() is None  # start value of a state


def _rewrite(src: Path, dest: Path, rename=None, drop=(), extra=None) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            if item.filename in drop:
                continue
            name = rename(item.filename) if rename else item.filename
            zout.writestr(name, zin.read(item.filename))
        for name, data in (extra or {}).items():
            zout.writestr(name, data)
    return dest


def test_archive_checks(mass_damper_fmu, tmp_path):
    with pytest.raises(FmuError, match="not found"):
        open_fmu(tmp_path / "missing.fmu")
    (tmp_path / "text.fmu").write_text("hello")
    with pytest.raises(FmuError, match="not a valid FMU"):
        open_fmu(tmp_path / "text.fmu")
    slip = _rewrite(mass_damper_fmu, tmp_path / "slip.fmu", extra={"../evil.txt": "x"})
    with pytest.raises(FmuError, match=r"unsafe zip member '\.\./evil\.txt'"):
        open_fmu(slip)
    win = _rewrite(mass_damper_fmu, tmp_path / "win.fmu",
                   rename=lambda n: n.replace("linux64/Mass_Damper.so", "win64/Mass_Damper.dll"))
    with pytest.raises(FmuError, match="no binary for this platform .*win64"):
        open_fmu(win)
    assert "win64" in inspect_fmu(win).platforms  # inspect works without a binary
    no_md = _rewrite(mass_damper_fmu, tmp_path / "nomd.fmu", drop={"modelDescription.xml"})
    with pytest.raises(FmuError, match="no modelDescription.xml"):
        open_fmu(no_md)


def test_extract_once_and_safely(mass_damper_fmu, tmp_path):
    folder = extract_fmu(mass_damper_fmu, tmp_path / "x")
    assert (folder / "modelDescription.xml").is_file()
    assert (folder / "binaries" / "linux64" / "Mass_Damper.so").is_file()
    # what running needs is all there, the C sources (190 of the archive's 203 members) are not
    with zipfile.ZipFile(mass_damper_fmu) as archive:
        names = [n for n in archive.namelist() if not n.endswith("/")]
    assert sum(n.startswith("sources/") for n in names) > 100
    kept = sorted(n for n in names if not n.startswith(("sources/", "documentation/")))
    assert sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()) == kept
    assert "resources/Mass_Damper_info.json" in kept
    with FmuRunner(dataclasses.replace(spec_for(mass_damper_fmu, outputs=["y"]), extracted=folder)) as runner:
        assert runner.run(RunTask(0, {"spring.c": 95.0})).status == "ok"
    shutil.rmtree(folder)
