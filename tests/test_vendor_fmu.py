"""Real FMUs end to end: the OpenModelica Mass_Damper (CS and ME), an FMI 3.0 pythonfmu3 FMU, and a
time-varying stochastic input u(t) = mean(t) + std(t) * xi that must reach the FMU."""

from __future__ import annotations

import shutil
from pathlib import Path

import fmpy
import numpy as np
import pytest

from conftest import build_pythonfmu
from fmuq.fmu import FmuRunner, RunTask
from fmuq.methods import get_method
from fmuq.study import load_study

ECHO = '''
from pythonfmu import Fmi2Slave, Fmi2Causality, Real


class VendorEcho(Fmi2Slave):
    """y = u (sampled at the start of each step), z = integral of u."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.z = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Real("z", causality=Fmi2Causality.output))

    def do_step(self, t, dt):
        self.y = self.u
        self.z += dt * self.u
        return True
'''

GAIN3 = '''
from pythonfmu3 import Fmi3Slave, Fmi3Causality, Fmi3Variability, Float64


class VendorGain3(Fmi3Slave):
    """FMI 3.0: x' = k * (1 + u)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.k = 1.0
        self.u = 0.0
        self.x = 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("k", causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.tunable))
        self.register_variable(Float64("u", causality=Fmi3Causality.input))
        self.register_variable(Float64("x", causality=Fmi3Causality.output))

    def do_step(self, current_time, step_size):
        self.x += step_size * self.k * (1.0 + self.u)
        return True
'''

DECAY3 = '''
from pythonfmu3 import Fmi3Causality, Fmi3Variability, Fmi3SlaveBase, Fmi3Initial, Float64, ModelExchange


class VendorDecay3(Fmi3SlaveBase, ModelExchange):
    """FMI 3.0 model exchange: x' = -k x, x(0) = 1."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.k = 1.0
        self.x = 1.0
        self.derx = 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("x", causality=Fmi3Causality.output, start=1,
                                       variability=Fmi3Variability.continuous, initial=Fmi3Initial.exact))
        self.register_variable(Float64("derx", causality=Fmi3Causality.local,
                                       variability=Fmi3Variability.continuous, derivative=1))
        self.register_variable(Float64("k", causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed))

    def get_continuous_state_derivatives(self):
        self.derx = -self.k * self.x
        return [self.derx]
'''

# The OpenModelica co-simulation wrapper integrates with explicit Euler at the communication step, so the
# stiff default spring (c = 1e4 N/m, 100 rad/s) diverges at 0.01 s steps; CS uses a softer spring.
STIFFNESS = {"ModelExchange": (8000.0, 12000.0), "CoSimulation": (80.0, 120.0)}


def mass_damper_study(folder: Path, fmu: Path, fmi_type: str, extra: str = "") -> Path:
    lo, hi = STIFFNESS[fmi_type]
    shutil.copy(fmu, folder / "Mass_Damper.fmu")
    path = folder / f"md_{fmi_type}.toml"
    path.write_text(f'''
[model]
fmu = "Mass_Damper.fmu"
fmi_type = "{fmi_type}"
stop = 1.0
output_interval = 0.01

[uncertain.stiffness]
variable = "spring.c"
distribution = "uniform"
lower = {lo}
upper = {hi}

[uncertain.mass]
variable = "mass.m"
distribution = "normal"
mean = 1.0
std = 0.05

[outputs]
variables = ["y", "mass.v"]

[method]
name = "collocation"
terms = 6

[execution]
executor = "serial"
{extra}''')
    return path


def direct(fmu: Path, study, values: dict, signal=None):
    """The reference: one plain fmpy.simulate_fmu call with the same values and settings."""
    return fmpy.simulate_fmu(str(fmu), fmi_type=study.model.fmi_type, start_values=values, input=signal,
                             output=list(study.outputs), stop_time=study.model.stop,
                             output_interval=study.model.output_interval)


@pytest.mark.parametrize("fmi_type", ["CoSimulation", "ModelExchange"])
def test_mass_damper_runs_equal_direct_fmpy(mass_damper_fmu, tmp_path, fmi_type):
    study = load_study(mass_damper_study(tmp_path, mass_damper_fmu, fmi_type))
    plan = get_method(study.method.name).design(study)
    assert plan.runs >= 15 and study.germ_names == ["stiffness", "mass"]
    worst = 0.0
    with FmuRunner(study.runner_spec()) as runner:
        for i, xi in enumerate(plan.germ):
            inputs = study.realise(xi)
            assert set(inputs.parameters) == {"spring.c", "mass.m"}
            ours = runner.run(RunTask(i, inputs.parameters, inputs.inputs))
            assert ours.status == "ok", ours.message
            ref = direct(mass_damper_fmu, study, inputs.parameters)
            assert np.array_equal(ref["time"], study.times)
            for name in study.outputs:
                worst = max(worst, float(np.max(np.abs(ours.outputs[name] - ref[name]))))
    assert worst <= 1e-12


def test_mass_damper_study_end_to_end_serial(mass_damper_fmu, tmp_path):
    """Through the orchestrator and the store: the results file holds exactly the direct FMPy numbers."""
    from fmuq.orchestrate import run_study
    study = load_study(mass_damper_study(tmp_path, mass_damper_fmu, "ModelExchange"))
    plan = get_method(study.method.name).design(study)
    results = run_study(study, plan, progress=False)
    assert (results["status"].values.astype(str) == "ok").all()
    physical = study.physical_values(plan.germ)
    for i in (0, plan.runs // 2, plan.runs - 1):
        values = study.realise(plan.germ[i]).parameters
        assert values["spring.c"] == pytest.approx(physical["stiffness"][i], rel=1e-15)
        ref = direct(mass_damper_fmu, study, values)
        assert np.max(np.abs(results["y"].values[i] - ref["y"])) <= 1e-12


def test_fmi3_fmu_runs(tmp_path):
    script = tmp_path / "VendorGain3.py"
    script.write_text(GAIN3)
    fmu = build_pythonfmu(script, tmp_path, fmi3=True)
    path = tmp_path / "gain3.toml"
    path.write_text(f'''
[model]
fmu = "{fmu.name}"
stop = 1.0
output_interval = 0.1
[parameters]
u = 1.0
[uncertain.gain]
variable = "k"
distribution = "uniform"
lower = 1.0
upper = 3.0
[outputs]
variables = ["x"]
[method]
name = "montecarlo"
''')
    study = load_study(path)
    assert study.fmu.fmi_version.startswith("3.0") and study.model.fmi_type == "CoSimulation"
    plan = get_method("montecarlo").design(study)
    with FmuRunner(study.runner_spec()) as runner:
        for i, xi in enumerate(plan.germ[:8]):
            k = study.realise(xi).parameters["k"]
            result = runner.run(RunTask(i, {"k": k}))
            assert result.status == "ok", result.message
            assert result.outputs["x"] == pytest.approx(2.0 * k * study.times, abs=1e-12)
            ref = direct(fmu, study, {"k": k, "u": 1.0})
            assert np.max(np.abs(result.outputs["x"] - ref["x"])) <= 1e-12


def test_fmi3_model_exchange_runs(tmp_path):
    script = tmp_path / "VendorDecay3.py"
    script.write_text(DECAY3)
    fmu = build_pythonfmu(script, tmp_path, fmi3=True)
    path = tmp_path / "decay3.toml"
    path.write_text(f'''
[model]
fmu = "{fmu.name}"
stop = 1.0
output_interval = 0.1
tolerance = 1e-8
[uncertain.rate]
variable = "k"
distribution = "gamma"
shape = 4.0
scale = 0.5
[outputs]
variables = ["x"]
[method]
name = "linear"
''')
    study = load_study(path)
    assert study.model.fmi_type == "ModelExchange" and study.model.solver == "CVode"
    plan = get_method("linear").design(study)
    with FmuRunner(study.runner_spec()) as runner:
        for i, xi in enumerate(plan.germ):
            k = study.realise(xi).parameters["k"]
            result = runner.run(RunTask(i, {"k": k}))
            assert result.status == "ok", result.message
            assert result.outputs["x"] == pytest.approx(np.exp(-k * study.times), rel=1e-6)
            ref = fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange", start_values={"k": k}, output=["x"],
                                    stop_time=1.0, output_interval=0.1, relative_tolerance=1e-8)
            assert np.max(np.abs(result.outputs["x"] - ref["x"])) <= 1e-12


@pytest.fixture(scope="module")
def echo_fmu(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("echo")
    script = folder / "VendorEcho.py"
    script.write_text(ECHO)
    return build_pythonfmu(script, folder / "out")


def echo_study(folder: Path, fmu: Path, kl: str = "") -> Path:
    shutil.copy(fmu, folder / fmu.name)
    (folder / "force.csv").write_text("time,mean,std\n0.0,0.0,0.0\n0.5,10.0,2.0\n1.0,10.0,1.0\n")
    path = folder / "echo.toml"
    path.write_text(f'''
[model]
fmu = "{fmu.name}"
stop = 1.0
output_interval = 0.05
[uncertain.force]
variable = "u"
table = "force.csv"
{kl}
[outputs]
variables = ["y", "z"]
[method]
name = "montecarlo"
''')
    return path


def test_stochastic_input_reaches_the_fmu(echo_fmu, tmp_path):
    study = load_study(echo_study(tmp_path, echo_fmu))
    assert study.germ_names == ["force"] and study.distributions == [None]
    grid = study.times
    mean = np.interp(grid, [0.0, 0.5, 1.0], [0.0, 10.0, 10.0])
    std = np.interp(grid, [0.0, 0.5, 1.0], [0.0, 2.0, 1.0])
    with FmuRunner(study.runner_spec()) as runner:
        for i, xi in enumerate([-1.5, 0.0, 0.7, 2.0]):
            inputs = study.realise(np.array([xi]))
            result = runner.run(RunTask(i, inputs.parameters, inputs.inputs))
            assert result.status == "ok", result.message
            # co-simulation: the input at the start of a step is what the FMU saw during that step
            assert result.outputs["y"][1:] == pytest.approx(mean[:-1] + std[:-1] * xi, abs=1e-12)
    assert np.isnan(study.physical_values(np.zeros((2, 1)))["force"]).all()


def test_karhunen_loeve_input_reaches_the_fmu(echo_fmu, tmp_path):
    kl = "[uncertain.force.kl]\nkernel = \"exponential\"\ncorrelation_time = 0.3\nmodes = 4\n"
    study = load_study(echo_study(tmp_path, echo_fmu, kl))
    assert study.germ_names == ["force_1", "force_2", "force_3", "force_4"]
    xi = np.array([1.0, -0.5, 0.3, 2.0])
    t, u = study.realise(xi).inputs["u"]
    assert np.array_equal(t, study.times) and np.ptp(u - np.interp(t, [0, 0.5, 1], [0, 10, 10])) > 0.1
    with FmuRunner(study.runner_spec()) as runner:
        result = runner.run(RunTask(0, {}, {"u": (t, u)}))
    assert result.outputs["y"][1:] == pytest.approx(u[:-1], abs=1e-12)


def test_input_table_reaches_vendor_fmu(mass_damper_fmu, tmp_path):
    """The same table through Mass_Damper ME equals FMPy's own input handling."""
    table = '''
[uncertain.push]
variable = "f"
time = [0.0, 0.3, 1.0]
mean = [0.0, 200.0, 200.0]
std = [0.0, 50.0, 50.0]
'''
    path = mass_damper_study(tmp_path, mass_damper_fmu, "ModelExchange", table)
    path.write_text(path.read_text().replace("terms = 6", "terms = 10"))  # 3 germs: a total-order count
    study = load_study(path)
    xi = np.zeros(len(study.germ_names))
    xi[-1] = 1.5
    inputs = study.realise(xi)
    t, u = inputs.inputs["f"]
    signal = np.array(list(zip(t, u)), dtype=[("time", float), ("f", float)])
    with FmuRunner(study.runner_spec()) as runner:
        ours = runner.run(RunTask(0, inputs.parameters, inputs.inputs))
        quiet = runner.run(RunTask(1, inputs.parameters, {}))
    ref = direct(mass_damper_fmu, study, inputs.parameters, signal)
    assert np.max(np.abs(ours.outputs["y"] - ref["y"])) <= 1e-12
    assert np.max(np.abs(ours.outputs["y"] - quiet.outputs["y"])) > 1e-3  # the force moved the mass



def test_pendulum_end_to_end(reference_fmus, tmp_path):
    """The multibody Pendulum FMU of fmus/: the repo's reference study validates, runs equal direct FMPy,
    and a stochastic actuator force f_act(t) = mean(t) + std(t) xi reaches the force-driven mode."""
    from conftest import REPO
    text = (REPO / "studies" / "pendulum_uniform.toml").read_text()
    text = text.replace("../fmus/build/Pendulum.fmu", str(reference_fmus / "Pendulum.fmu"))
    (tmp_path / "pendulum.toml").write_text(text)
    study = load_study(tmp_path / "pendulum.toml")
    plan = get_method(study.method.name).design(study)
    assert plan.runs >= 15 and study.outputs == ["Fr2x", "Fr2y", "Fr3x", "Fr3y"]
    fmu = study.model.fmu
    with FmuRunner(study.runner_spec()) as runner:
        for i in (0, 7):
            values = study.realise(plan.germ[i]).parameters
            ours = runner.run(RunTask(i, values))
            ref = direct(fmu, study, values)
            assert ours.status == "ok" and max(np.max(np.abs(ours.outputs[n] - ref[n])) for n in study.outputs) <= 1e-12

    rack = text.split("[uncertain.amplitude]")[0] + '''
[parameters]
mode = 1
[uncertain.rack]
variable = "f_act"
time = [0.0, 0.5, 1.0]
mean = [0.0, 200.0, 200.0]
std = [0.0, 40.0, 40.0]
[outputs]
variables = ["tsda_force", "phi1"]
[method]
name = "montecarlo"
'''
    (tmp_path / "rack.toml").write_text(rack)
    study = load_study(tmp_path / "rack.toml")
    finals = []
    with FmuRunner(study.runner_spec()) as runner:
        for i, xi in enumerate([-1.0, 1.0]):
            inputs = study.realise(np.array([xi]))
            ours = runner.run(RunTask(i, inputs.parameters, inputs.inputs))
            t, u = inputs.inputs["f_act"]
            signal = np.array(list(zip(t, u)), dtype=[("time", float), ("f_act", float)])
            ref = direct(fmu, study, {"mode": 1}, signal)
            assert ours.status == "ok" and np.max(np.abs(ours.outputs["phi1"] - ref["phi1"])) <= 1e-12
            finals.append(ours.outputs["tsda_force"][-1])
    assert abs(finals[1] - finals[0]) > 1.0  # +-1 std of the force changes the mechanism's response
