"""The lean drivers against fmpy.simulate_fmu (driver = "fmpy") and against analytic solutions.

Both drivers run on the same reused instance type, so the comparison is bit for bit: the lean loops
make FMPy's FMU calls in FMPy's order with FMPy's arguments, and the reused CVode is re-initialised
to the state of a new one (every run after the first one of a runner uses the re-initialised solver,
every fmpy run a new solver), so model exchange is identical too, not only within the tolerance.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import build_pythonfmu, vendor_fmu
from fmuq.fmu import FmuRunner, RunnerSpec, RunTask, output_grid

BOUNCING_BALL = '''
from pythonfmu3 import Fmi3Causality, Fmi3Variability, Fmi3SlaveBase, Fmi3Initial, Float64, ModelExchange
from pythonfmu3.modelexchange import Fmi3UpdateDiscreteStatesResult


class DriverBall3(Fmi3SlaveBase, ModelExchange):
    """FMI 3.0 model exchange: h'' = -g; the state event h = 0 reverses the velocity, v := -e v."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.h, self.v, self.derh, self.derv, self.g, self.e = 1.0, 0.0, 0.0, 0.0, 9.81, 0.7
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("h", causality=Fmi3Causality.output, start=1.0,
                                       variability=Fmi3Variability.continuous, initial=Fmi3Initial.exact),
                               has_event_indicator=True)
        self.register_variable(Float64("derh", causality=Fmi3Causality.local,
                                       variability=Fmi3Variability.continuous, derivative=1))
        self.register_variable(Float64("v", causality=Fmi3Causality.output, start=0.0,
                                       variability=Fmi3Variability.continuous, initial=Fmi3Initial.exact))
        self.register_variable(Float64("derv", causality=Fmi3Causality.local,
                                       variability=Fmi3Variability.continuous, derivative=3))
        self.register_variable(Float64("g", causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed))
        self.register_variable(Float64("e", causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed))

    def get_continuous_state_derivatives(self):
        self.derh, self.derv = self.v, -self.g
        return [self.derh, self.derv]

    def get_event_indicators(self):
        return [self.h]

    def update_discrete_states(self):
        if self.h <= 0.0 and self.v < 0.0:
            self.h, self.v = 0.0, -self.e * self.v
        return Fmi3UpdateDiscreteStatesResult(valuesOfContinuousStatesChanged=True)
'''

GAIN3 = '''
from pythonfmu3 import Fmi3Slave, Fmi3Causality, Fmi3Variability, Float64


class DriverGain3(Fmi3Slave):
    """FMI 3.0 co-simulation: x' = k * u (u held over each step), y = u."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time, self.k, self.u, self.x, self.y = 0.0, 1.0, 0.0, 0.0, 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("k", causality=Fmi3Causality.parameter, variability=Fmi3Variability.tunable))
        self.register_variable(Float64("u", causality=Fmi3Causality.input))
        self.register_variable(Float64("x", causality=Fmi3Causality.output))
        self.register_variable(Float64("y", causality=Fmi3Causality.output))

    def do_step(self, current_time, step_size):
        self.y = self.u
        self.x += step_size * self.k * self.u
        return True
'''


def both(fmu: Path, fmi_type: str, outputs: list[str], tasks: list[RunTask], **spec) -> dict:
    """Run the tasks with each driver; assert every run ok and the two identical bit for bit."""
    runs = {}
    for driver in ("fmpy", "lean"):
        settings = {"start": 0.0, "stop": 1.0, "output_interval": 0.01, **spec}
        with FmuRunner(RunnerSpec(fmu, fmi_type, outputs=outputs, driver=driver, **settings)) as runner:
            results = [runner.run(task) for task in tasks]
        assert [r.status for r in results] == ["ok"] * len(tasks), [r.message for r in results]
        runs[driver] = np.array([[r.outputs[name] for name in outputs] for r in results])
    np.testing.assert_array_equal(runs["lean"], runs["fmpy"])
    return runs["lean"]


@pytest.fixture(scope="module")
def vendor(vendor_dir):
    return lambda name: vendor_fmu(name, vendor_dir)


@pytest.mark.parametrize("fmi_type", ["CoSimulation", "ModelExchange"])
def test_mass_damper_nodes_identical(vendor, fmi_type):
    rng = np.random.default_rng(3)
    stiff = (80.0, 120.0) if fmi_type == "CoSimulation" else (8000.0, 12000.0)
    tasks = [RunTask(i, {"spring.c": rng.uniform(*stiff), "mass.m": rng.uniform(0.9, 1.1)}) for i in range(6)]
    runs = both(vendor("Mass_Damper"), fmi_type, ["y", "mass.v"], tasks)
    assert np.ptp(runs[:, 0, -1]) > 1e-4  # the nodes differ, so equality is not trivial


def test_mass_damper_euler_communication_step_and_reinstantiate(vendor):
    fmu = vendor("Mass_Damper")
    tasks = [RunTask(0, {"spring.c": 9000.0}), RunTask(1, {"mass.m": 1.1})]
    both(fmu, "ModelExchange", ["y"], tasks, solver="Euler", step_size=1e-3)
    both(fmu, "ModelExchange", ["y"], tasks, reuse="reinstantiate")
    soft = [RunTask(0, {"spring.c": 90.0})]
    # the OpenModelica co-simulation wrapper steps with explicit Euler: at 1 ms steps it follows CVode
    fine = both(fmu, "CoSimulation", ["y"], soft, communication_step=0.001, reuse="reinstantiate")
    exact = both(fmu, "ModelExchange", ["y"], soft, tolerance=1e-8)
    assert np.max(np.abs(fine - exact)) < 0.005 < np.max(np.abs(exact))


def test_mass_spring_system_identical(vendor):
    tasks = [RunTask(0, {"k1": 2.0}), RunTask(1, {"m2": 3.0, "k3": 0.5})]
    for fmi_type in ("CoSimulation", "ModelExchange"):
        both(vendor("MassSpringSystem"), fmi_type, ["x1", "x2", "v1"], tasks)


def test_ramp_state_events(vendor):
    """Modelica's Ramp has two event indicators (time < startTime, time < startTime + duration): CVode
    finds the roots, the event iteration runs, and the output is the analytic ramp."""
    fmu = vendor("ramp")
    tasks = [RunTask(0, {"ramp.startTime": 0.305, "ramp.duration": 0.25, "ramp.height": 2.0}),
             RunTask(1, {"ramp.startTime": 0.123, "ramp.offset": -1.0})]
    runs = both(fmu, "ModelExchange", ["out"], tasks)
    both(fmu, "CoSimulation", ["out"], tasks)
    t = output_grid(0.0, 1.0, 0.01)
    np.testing.assert_allclose(runs[0, 0], 2.0 * np.clip((t - 0.305) / 0.25, 0.0, 1.0), atol=1e-9)
    np.testing.assert_allclose(runs[1, 0], -1.0 + np.clip((t - 0.123) / 1.0, 0.0, 1.0), atol=1e-9)


def test_input_tables_interpolated_as_fmpy(vendor):
    """Two tables on different time points (merged), a kink between output points: y = k1 u1 + k2 u2."""
    t1, u1 = np.array([0.0, 0.305, 0.6, 1.0]), np.array([0.0, 1.0, 3.0, 2.0])
    t2, u2 = np.array([0.0, 0.5, 1.0]), np.array([1.0, 1.0, 5.0])
    tasks = [RunTask(0, {"add.k1": 2.0}, {"u1": (t1, u1), "u2": (t2, u2)}),
             RunTask(1, {"add.k2": -1.0}, {"u1": (t1, -u1)})]
    runs = both(vendor("add"), "ModelExchange", ["y"], tasks)
    both(vendor("add"), "CoSimulation", ["y"], tasks)
    t = output_grid(0.0, 1.0, 0.01)
    np.testing.assert_allclose(runs[0, 0], 2.0 * np.interp(t, t1, u1) + np.interp(t, t2, u2), atol=1e-12)
    np.testing.assert_allclose(runs[1, 0], -np.interp(t, t1, u1), atol=1e-12)


def test_fmi3_bouncing_ball_events(tmp_path):
    script = tmp_path / "DriverBall3.py"
    script.write_text(BOUNCING_BALL)
    fmu = build_pythonfmu(script, tmp_path / "out", fmi3=True)
    tasks = [RunTask(0, {"e": 0.7}), RunTask(1, {"e": 0.5, "g": 9.0})]
    runs = both(fmu, "ModelExchange", ["h", "v"], tasks, stop=1.5, tolerance=1e-8)
    t = output_grid(0.0, 1.5, 0.01)
    for (h, v), g, e in zip(runs, (9.81, 9.0), (0.7, 0.5)):
        bounce = np.sqrt(2.0 / g)
        up = e * g * bounce  # speed after the first bounce
        before, after = t < bounce - 0.005, (t > bounce + 0.005) & (t < bounce + 2 * up / g - 0.005)
        np.testing.assert_allclose(h[before], 1.0 - 0.5 * g * t[before] ** 2, atol=1e-6)
        np.testing.assert_allclose(v[after], up - g * (t[after] - bounce), atol=1e-5)
        assert h[t < bounce + 2 * up / g].min() > -1e-6  # not through the floor (until Zeno chatter)


def test_fmi3_cosimulation_with_input_table(tmp_path):
    script = tmp_path / "DriverGain3.py"
    script.write_text(GAIN3)
    fmu = build_pythonfmu(script, tmp_path / "out", fmi3=True)
    t, u = np.array([0.0, 0.25, 1.0]), np.array([1.0, 3.0, -1.0])
    runs = both(fmu, "CoSimulation", ["x", "y"], [RunTask(0, {"k": 2.0}, {"u": (t, u)})], output_interval=0.05)
    grid = output_grid(0.0, 1.0, 0.05)
    held = np.interp(grid[:-1], t, u)  # the input at the start of each step
    np.testing.assert_allclose(runs[0, 1, 1:], held, atol=1e-12)
    np.testing.assert_allclose(runs[0, 0, 1:], np.cumsum(0.05 * 2.0 * held), atol=1e-12)


def test_study_key_driver(vendor, tmp_path):
    from fmuq.study import StudyError, load_study

    def study(extra: str):
        path = tmp_path / "md.toml"
        path.write_text(f'''
[model]
fmu = "{vendor("Mass_Damper")}"
stop = 1.0
output_interval = 0.01
[uncertain.c]
variable = "spring.c"
distribution = "uniform"
lower = 90.0
upper = 110.0
[outputs]
variables = ["y"]
[method]
name = "montecarlo"
[execution]
{extra}
''')
        return load_study(path)

    assert study("").runner_spec().driver == "lean"
    reference = study('driver = "fmpy"')
    assert reference.runner_spec().driver == "fmpy"
    assert reference.digest == study("").digest  # the same numbers either way: not part of the digest
    with pytest.raises(StudyError, match=r"\[execution\] driver.*'simulate' is not valid; valid: lean, fmpy"):
        study('driver = "simulate"')


def test_sample_buffers_that_grow_keep_every_row(vendor):
    """The raw getters write through row addresses made with the buffers: buffers that start at two rows
    and grow during the run (in the fixed-step loop before it starts, in the general loop at each sample)
    must still give FMPy's rows, bit for bit (a stale address would write into freed memory)."""
    from fmuq.fmu.calls import Samples

    cases = [("Mass_Damper", ["y", "mass.v"], [RunTask(0, {"spring.c": 95.0}), RunTask(1, {"mass.m": 1.05})]),
             ("add", ["y"], [RunTask(0, {"add.k1": 2.0}, {"u1": (np.array([0.0, 0.5, 1.0]),
                                                               np.array([0.0, 2.0, -1.0]))})])]
    for name, outputs, tasks in cases:
        fmu = vendor(name)
        settings = dict(start=0.0, stop=1.0, output_interval=0.01, outputs=outputs)
        with FmuRunner(RunnerSpec(fmu, "CoSimulation", driver="fmpy", **settings)) as runner:
            expected = [runner.run(task).outputs for task in tasks]
        with FmuRunner(RunnerSpec(fmu, "CoSimulation", **settings)) as runner:
            runner.driver.samples = Samples(runner.description, outputs, 2)  # bound at the first run
            got = [runner.run(task).outputs for task in tasks]
            assert runner.driver.samples.rows >= 102
        for want, have in zip(expected, got):
            for output in outputs:
                np.testing.assert_array_equal(have[output], want[output])
        assert np.ptp(expected[0][outputs[0]]) > 0.01  # a moving output, not a constant one


def test_the_c_step_loop_gives_the_python_loops_bits(vendor, tmp_path, monkeypatch):
    """The fixed-step FMI 2 loop in C (fmu/steploop.c) makes the Python loop's calls with its doubles:
    the same rows bit for bit (and FMPy's), the same soft timeout; without a compiler, or when its
    build fails, load() gives None and the Python loop runs."""
    from fmuq.fmu import drivers_cs, steploop

    fmu = vendor("Mass_Damper")
    tasks = [RunTask(0, {"spring.c": 95.0}), RunTask(1, {"mass.m": 1.05, "spring.c": 120.0})]
    settings = dict(start=0.0, stop=1.0, output_interval=0.01, outputs=["y", "mass.v"])
    with FmuRunner(RunnerSpec(fmu, "CoSimulation", driver="fmpy", **settings)) as runner:
        expected = [runner.run(task).outputs for task in tasks]
    c_loop = steploop.load()
    if c_loop is None:
        pytest.skip("no C compiler here: the Python loop is the only one")
    for loop in (c_loop, None):
        with FmuRunner(RunnerSpec(fmu, "CoSimulation", **settings)) as runner:
            assert runner.driver.c_loop is c_loop
            runner.driver.c_loop = loop
            for task, want in zip(tasks, expected):
                got = runner.run(task).outputs
                for name in settings["outputs"]:
                    np.testing.assert_array_equal(got[name], want[name])
        if loop is not None:  # the C loop returns to Python after each step (C_SLICE 0): the same rows
            monkeypatch.setattr(drivers_cs, "C_SLICE", 0.0)
            with FmuRunner(RunnerSpec(fmu, "CoSimulation", **settings)) as runner:
                got = runner.run(tasks[1]).outputs
            monkeypatch.undo()
            for name in settings["outputs"]:
                np.testing.assert_array_equal(got[name], expected[1][name])
        with FmuRunner(RunnerSpec(fmu, "CoSimulation", timeout=0.0, **settings)) as runner:
            runner.driver.c_loop = loop  # no time allowed: the check before the first step stops the run
            result = runner.run(tasks[0])
            assert result.status == "timeout" and "at t=0 " in result.message, result.message
    assert np.ptp(expected[1]["y"]) > 0.01
    monkeypatch.setattr(steploop, "_loaded", [])
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # a compiler that fails
    assert steploop.load() is None and not list(tmp_path.rglob("*.so"))
    monkeypatch.setattr(steploop, "_loaded", [])
    monkeypatch.delenv("CC")
    assert steploop.load() is not None and len(list((tmp_path / "fmuq").glob("steploop-*.so"))) == 1


def test_the_c_loops_soft_timeout_does_not_assume_perf_counter_is_its_clock(vendor, monkeypatch):
    """The C loop compares CLOCK_MONOTONIC with its deadline; perf_counter is that clock on Linux only. With a
    perf_counter a million seconds off (as another clock would be), the soft timeout and the slices still hold:
    no time allowed stops the run before its first step, and a generous limit runs it to the end."""
    import time
    import types

    from fmuq.fmu import drivers_cs, steploop

    if steploop.load() is None:
        pytest.skip("no C compiler here: the Python loop is the only one")
    fmu = vendor("Mass_Damper")
    settings = dict(start=0.0, stop=1.0, output_interval=0.01, outputs=["y"])
    for shift in (1e6, -1e6):
        monkeypatch.setattr(drivers_cs, "_time", types.SimpleNamespace(perf_counter=lambda s=shift: time.perf_counter() + s))
        with FmuRunner(RunnerSpec(fmu, "CoSimulation", timeout=0.0, **settings)) as runner:
            assert runner.driver.c_loop is not None
            result = runner.run(RunTask(0, {"spring.c": 95.0}))
        assert result.status == "timeout" and "at t=0 " in result.message, (shift, result.message)
        with FmuRunner(RunnerSpec(fmu, "CoSimulation", timeout=60.0, **settings)) as runner:
            result = runner.run(RunTask(0, {"spring.c": 95.0}))
        assert result.status == "ok" and len(result.outputs["y"]) == 101, (shift, result.status)
