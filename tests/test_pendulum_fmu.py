"""The Pendulum and ReducedMoments FMUs built by `python -m fmus.build`, run through FMPy."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import instantiate_fmu, read_model_description, simulate_fmu  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from fmus.pendulum import OUTPUTS, PARAMETER_INFO, Pendulum  # noqa: E402
from fmus.reduced import fr2y_cross_product, fr2y_decomposition  # noqa: E402


@pytest.fixture(scope="module")
def pendulum_fmu(reference_fmus):
    return str(reference_fmus / "Pendulum.fmu")


@pytest.fixture(scope="module")
def reduced_fmu(reference_fmus):
    return str(reference_fmus / "ReducedMoments.fmu")


def test_validate_fmu_reports_nothing(pendulum_fmu, reduced_fmu):
    assert validate_fmu(pendulum_fmu) == []
    assert validate_fmu(reduced_fmu) == []


def test_variables_as_documented(pendulum_fmu, reduced_fmu):
    md = read_model_description(pendulum_fmu)
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    by = {v.name: v for v in md.modelVariables}
    for name in PARAMETER_INFO:
        assert by[name].causality == "parameter" and by[name].description
    assert by["mode"].type == "Integer"
    assert by["amplitude"].start == "0.17453" and by["L1"].unit == "m"
    assert by["f_act"].causality == "input" and by["f_act"].unit == "N"
    assert {v.name for v in md.modelVariables if v.causality == "output"} == set(OUTPUTS)
    red = read_model_description(reduced_fmu)
    rby = {v.name: v for v in red.modelVariables}
    assert {n for n, v in rby.items() if v.causality == "input"} == {"Fr3x", "Fr3y", "Fr2x", "phi1", "phi1_ddot"}
    assert {n for n, v in rby.items() if v.causality == "output"} == {"Fr2y", "Fr2y_cross"}
    for out in red.outputs:  # direct feedthrough declared in ModelStructure
        assert {v.name for v in out.dependencies} == {"Fr3x", "Fr3y", "Fr2x", "phi1", "phi1_ddot"}


def _compare(res, ref, names=OUTPUTS):
    assert np.array_equal(res["time"], ref["time"])
    worst = max(np.max(np.abs(res[n] - ref[n])) for n in names)
    assert worst <= 1e-12, worst
    return worst


def test_driven_fmu_equals_in_process(pendulum_fmu):
    res = simulate_fmu(pendulum_fmu, stop_time=1.0, output_interval=0.01, output=list(OUTPUTS))
    ref = Pendulum().simulate(1.0, 0.01)
    _compare(res, ref)
    assert res["Fr2y"][10] == pytest.approx(8.099, abs=1e-3)


def test_force_driven_fmu_with_input_equals_in_process(pendulum_fmu):
    dt = 0.01
    times = np.arange(0, 101) * dt
    table = np.array(list(zip(times, 150.0 * np.sin(2 * np.pi * times))), dtype=[("time", float), ("f_act", float)])
    start = {"mode": 1, "m2": 1.5, "c": 20.0, "step": 5e-4}
    res = simulate_fmu(pendulum_fmu, stop_time=1.0, output_interval=dt, input=table, start_values=start,
                       output=list(OUTPUTS))
    ref = Pendulum(mode=1, m2=1.5, c=20.0, step=5e-4).simulate(1.0, dt, f_act=lambda t: np.interp(t, times, table["f_act"]))
    _compare(res, ref)
    assert np.max(res["constraint_violation"]) < 1e-10


def test_fmu_output_grid_independent_of_internal_step(pendulum_fmu):
    a = simulate_fmu(pendulum_fmu, stop_time=0.3, output_interval=0.01, start_values={"mode": 1}, output=["phi1", "Fr2y"])
    b = simulate_fmu(pendulum_fmu, stop_time=0.3, output_interval=0.003, start_values={"mode": 1}, output=["phi1", "Fr2y"])
    for t in (0.03, 0.3):
        ia, ib = int(round(t / 0.01)), int(round(t / 0.003))
        assert a["phi1"][ia] == pytest.approx(b["phi1"][ib], abs=1e-12)
        assert a["Fr2y"][ia] == pytest.approx(b["Fr2y"][ib], abs=1e-12)


def test_fmu_runs_from_its_own_resources_and_resets(pendulum_fmu, tmp_path):
    """In a fresh interpreter outside the repository: the packaged engine is what runs; reset() works."""
    code = f"""
import fmpy, numpy as np
from fmpy import read_model_description, extract, instantiate_fmu
path = {pendulum_fmu!r}
md = read_model_description(path)
vr = {{v.name: v.valueReference for v in md.modelVariables}}
fmu = instantiate_fmu(extract(path), md, fmi_type="CoSimulation")
def run():
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode(); fmu.exitInitializationMode()
    for k in range(20):
        fmu.doStep(k * 0.01, 0.01)
    return fmu.getReal([vr["Fr2y"], vr["phi1"]])
first = run(); fmu.reset(); second = run()
import fmus.pendulum  # fmus is a namespace package in the FMU: ask the module where it came from
print(repr(first[0]), repr(first[1]), repr(second[0]), repr(second[1]), fmus.pendulum.__file__, flush=True)
# End without exit handlers: at exit() pythonfmu 0.7's library destructor (finalizePythonInterpreter)
# reads an instance block that an earlier exit handler already freed (valgrind: use after free), which
# aborts now and then ("corrupted double-linked list", SIGABRT). Load, steps and reset() are under test.
import os; os._exit(0)
"""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    # -X faulthandler: should the child die on a signal, its stderr says where (load, step, reset or exit)
    proc = subprocess.run([sys.executable, "-X", "faulthandler", "-c", code], cwd=tmp_path, env=env,
                          capture_output=True, text=True)
    assert proc.returncode == 0, (f"subprocess exited with {proc.returncode}\nstdout: {proc.stdout}\n"
                                  f"stderr: {proc.stderr}")
    out = proc.stdout.split()
    f1, p1, f2, p2 = map(float, out[:4])
    assert "resources" in out[4] and "/work/main" not in out[4]
    ref = Pendulum().simulate(0.2, 0.01)
    assert f1 == pytest.approx(ref["Fr2y"][-1], abs=1e-12) and p1 == pytest.approx(ref["phi1"][-1], abs=1e-12)
    assert (f1, p1) == (f2, p2)


def test_reduced_fmu_direct_feedthrough(reduced_fmu, pendulum_fmu):
    """Outputs follow the inputs at the same point, before any doStep, and agree with fmus.reduced."""
    md = read_model_description(reduced_fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = instantiate_fmu(fmpy.extract(reduced_fmu), md, fmi_type="CoSimulation")
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    full = Pendulum().simulate(1.0, 0.1)
    names = ["Fr3x", "Fr3y", "Fr2x", "phi1", "phi1_ddot"]
    for i, t in enumerate(full["time"]):
        u = [float(full[n][i]) for n in names]
        fmu.setReal([vr[n] for n in names], u)
        got = fmu.getReal([vr["Fr2y"], vr["Fr2y_cross"]])
        assert got[0] == pytest.approx(fr2y_decomposition(*u, 10.0, 10.0, 9.81), abs=1e-12)
        assert got[1] == pytest.approx(fr2y_cross_product(u[0], u[1], u[3], u[4], 10.0, 10.0, 9.81, 5.0), abs=1e-12)
        fmu.doStep(t, 0.1)
        assert fmu.getReal([vr["Fr2y"]])[0] == got[0]
    fmu.terminate()
    fmu.freeInstance()
    # the reduced model misses the driver torque: at t = 0.1 s its Fr2y differs from the full model's
    i = 1
    gap = full["Fr2y"][i] - fr2y_decomposition(*[full[n][i] for n in names], 10.0, 10.0, 9.81)
    assert gap == pytest.approx(full["driver_torque"][i] / (10.0 * math.cos(full["phi1"][i])), abs=1e-9)
