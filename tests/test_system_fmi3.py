"""An FMI 3.0 co-simulation component (pythonfmu3) in a system with FMI 2.0 vendor FMUs (OpenModelica ramp, add):
Real -> Float64 -> Real connections both ways, both masters against the closed form of their schemes, and a
study over the system."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import build_pythonfmu, vendor_fmu
from fmuq.fmu import RunTask
from fmuq.system import Component, Connection, SystemDefinitionError, SystemRunner, SystemSpec, check_system

INTEGRATOR3 = '''
from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64, Int32


class Integrator3(Fmi3Slave):
    """FMI 3.0 co-simulation: x' = k u with u held over each step, so x <- x + k u h exactly; n counts steps."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time, self.k, self.u, self.x, self.n = 0.0, 1.0, 0.0, 0.0, 0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("k", causality=Fmi3Causality.parameter, variability=Fmi3Variability.tunable))
        self.register_variable(Float64("u", causality=Fmi3Causality.input))
        self.register_variable(Float64("x", causality=Fmi3Causality.output))
        self.register_variable(Int32("n", causality=Fmi3Causality.output))

    def do_step(self, current_time, step_size):
        self.x += step_size * self.k * self.u
        self.n += 1
        return True
'''


@pytest.fixture(scope="module")
def fmus(vendor_dir, tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("fmi3-system")
    script = folder / "Integrator3.py"
    script.write_text(INTEGRATOR3)
    out = {name: vendor_fmu(name, vendor_dir) for name in ("ramp", "add")}
    out["integrator"] = build_pythonfmu(script, folder / "out", fmi3=True)
    return out


def system(fmus, master: str, step: float) -> SystemSpec:
    """ramp (FMI 2.0) -> integrator (FMI 3.0) -> add.u1 (FMI 2.0); the ramp also feeds add.u2 directly."""
    return SystemSpec(
        components=[Component("r", fmus["ramp"], {"ramp.height": 2.0, "ramp.duration": 0.5}),
                    Component("integ", fmus["integrator"], {"k": 3.0}),
                    Component("add", fmus["add"], {"add.k2": -1.0})],
        connections=[Connection("r.out", "integ.u"), Connection("integ.x", "add.u1"), Connection("r.out", "add.u2")],
        start=0.0, stop=1.0, output_interval=0.1, communication_step=step,
        outputs=["add.y", "integ.x", "integ.n", "r.out"], master=master)


def ramp(t):
    return 2.0 * np.clip(t / 0.5, 0.0, 1.0)


@pytest.mark.parametrize("master", ["jacobi", "gauss-seidel"])
def test_fmi3_component_between_fmi2_components(fmus, master):
    """Jacobi holds u = ramp(t_n) over step n (left Riemann sum); Gauss-Seidel steps the ramp first, so the
    integrator gets ramp(t_{n+1}) (right sum). Both are exact closed forms of the scheme; their mean is the
    trapezoidal rule, which integrates the piecewise linear ramp exactly on this grid (kink at 0.5 s)."""
    h = 0.025
    fine = np.arange(0, 41) * h
    left = np.concatenate([[0.0], np.cumsum(h * ramp(fine[:-1]))])
    right = np.concatenate([[0.0], np.cumsum(h * ramp(fine[1:]))])
    grid = np.linspace(0.0, 1.0, 11)
    every = slice(None, None, 4)
    with SystemRunner(system(fmus, master, h)) as runner:
        runs = [runner.run(RunTask(i, {"integ.k": k, "add.add.k1": 1.0 + i})) for i, k in enumerate((3.0, 0.5))]
    integral = np.where(grid <= 0.5, 2.0 * grid ** 2, 0.5 + 2.0 * (grid - 0.5))  # int_0^t ramp
    for i, (result, k) in enumerate(zip(runs, (3.0, 0.5))):
        assert result.status == "ok", result.message
        x = k * (left if master == "jacobi" else right)[every]
        np.testing.assert_allclose(result.outputs["integ.x"], x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(result.outputs["add.y"], (1.0 + i) * x - ramp(grid), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(result.outputs["integ.n"], np.arange(0, 41, 4))  # an Int32 recorded
        # the scheme's error is first order: within k * max|ramp'| * h * t of the exact integral
        assert np.all(np.abs(result.outputs["integ.x"] - k * integral) <= k * 4.0 * h * grid + 1e-12)
    if master == "gauss-seidel":
        with SystemRunner(system(fmus, "jacobi", h)) as runner:
            jacobi = runner.run(RunTask(0, {"integ.k": 3.0})).outputs["integ.x"]
        np.testing.assert_allclose(0.5 * (jacobi + runs[0].outputs["integ.x"]), 3.0 * integral, atol=1e-12)


def test_fmi3_connection_types_checked(fmus):
    spec = system(fmus, "jacobi", 0.05)
    spec.connections = [Connection("integ.n", "add.u1")]  # Int32 -> Real
    with pytest.raises(SystemDefinitionError, match=r"type mismatch: 'integ.n' is Int32, 'add.u1' is Real"):
        check_system(spec)


def test_fmi3_system_study(fmus, tmp_path):
    """Through load_study and the orchestrator: k ~ U(1, 3), so the mean of integ.x is 2 * (the left sum)."""
    from fmuq.methods import get_method
    from fmuq.orchestrate import run_study
    from fmuq.study import load_study

    path = tmp_path / "fmi3.toml"
    path.write_text(f'''
[model]
stop = 1.0
output_interval = 0.1
communication_step = 0.05
master = "jacobi"

[[model.components]]
name = "r"
fmu = "{fmus['ramp']}"
parameters = {{ "ramp.height" = 2.0, "ramp.duration" = 0.5 }}

[[model.components]]
name = "integ"
fmu = "{fmus['integrator']}"

[[model.connections]]
from = "r.out"
to = "integ.u"

[uncertain.k]
variable = "integ.k"
distribution = "uniform"
lower = 1.0
upper = 3.0

[outputs]
variables = ["integ.x"]

[method]
name = "collocation"
order = 1
points = 3
nominal = false
''')
    study = load_study(path)
    results = run_study(study, get_method("collocation").design(study), progress=False, executor="serial")
    assert list(results.status.values) == ["ok"] * 3
    stats = get_method("collocation").analyze(results, study)
    fine = np.arange(0, 20) * 0.05
    left = np.concatenate([[0.0], np.cumsum(0.05 * ramp(fine))])[::2]
    np.testing.assert_allclose(stats["mean"].sel(output="integ.x").values, 2.0 * left, atol=1e-12)
    np.testing.assert_allclose(stats["std"].sel(output="integ.x").values, left / np.sqrt(3.0), atol=1e-12)


def test_pythonfmu_and_pythonfmu3_components_in_one_process(fmus, tmp_path):
    """Two embedded-Python FMUs of different FMI versions share the process: Dahlquist (pythonfmu, FMI 2.0,
    x = exp(-k t) exactly at every communication point) feeds the FMI 3.0 integrator; Jacobi gives the left
    Riemann sum of exp(-k t), exactly, over two runs (reset in between)."""
    dahlquist = build_pythonfmu(Path(__file__).parent / "fmus" / "dahlquist.py", tmp_path)
    h, k = 0.01, 2.0
    spec = SystemSpec(components=[Component("d", dahlquist, {"k": k}), Component("integ", fmus["integrator"])],
                      connections=[Connection("d.x", "integ.u")], start=0.0, stop=1.0, output_interval=0.1,
                      communication_step=h, outputs=["integ.x", "d.x"], master="jacobi")
    left = np.concatenate([[0.0], np.cumsum(h * np.exp(-k * np.arange(100) * h))])[::10]
    with SystemRunner(spec) as runner:
        for index in range(2):
            result = runner.run(RunTask(index, {}))
            assert result.status == "ok", result.message
            np.testing.assert_allclose(result.outputs["integ.x"], left, rtol=0, atol=1e-12)
            np.testing.assert_allclose(result.outputs["d.x"], np.exp(-k * np.linspace(0, 1, 11)), atol=1e-12)
