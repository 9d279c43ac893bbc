"""A run that the FMU ends early names the time where the FMU stopped, not the last output-grid time.

The FMUs below stop at t_end = 8.7 on a 0.1 s communication step while outputs are recorded every
0.5 s: the last grid time before the stop is 8.5, the FMU's own last time 8.7 (issue 12).
"""
from __future__ import annotations

import pytest

from conftest import build_pythonfmu
from fmuq.fmu import FmuRunner, RunnerSpec, RunTask
from fmuq.status import RunStatus

STOPS_EARLY_3 = '''
from pythonfmu3 import Fmi3Slave, Fmi3Causality, Fmi3Variability, Float64
from pythonfmu3.fmi3slave import Fmi3StepResult


class StopsEarly3(Fmi3Slave):
    """FMI 3.0: y = t; the step that reaches t_end asks the importer to terminate."""
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time, self.t_end, self.y = 0.0, 1e9, 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("t_end", causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.tunable))
        self.register_variable(Float64("y", causality=Fmi3Causality.output))

    def do_step(self, current_time, step_size):
        self.y = current_time + step_size
        return Fmi3StepResult(terminateSimulation=self.y >= self.t_end - 1e-9)
'''

STOPS_EARLY_2 = '''
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real


class StopsEarly2(Fmi2Slave):
    """FMI 2.0: y = t; a step beyond t_end is refused, so the last successful time is t_end."""
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.t_end, self.y = 1e9, 0.0
        self.register_variable(Real("t_end", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if current_time + step_size > self.t_end + 1e-9:
            return False
        self.y = current_time + step_size
        return True
'''


@pytest.fixture(scope="module")
def stopping_fmus(tmp_path_factory):
    root = tmp_path_factory.mktemp("stops-early")
    built = {}
    for name, text, fmi3 in (("StopsEarly3", STOPS_EARLY_3, True), ("StopsEarly2", STOPS_EARLY_2, False)):
        script = root / f"{name}.py"
        script.write_text(text)
        built[name] = build_pythonfmu(script, root / name, fmi3=fmi3)
    return built


@pytest.mark.parametrize("driver", ["lean", "fmpy"])
@pytest.mark.parametrize("name", ["StopsEarly3", "StopsEarly2"])
def test_message_names_where_the_fmu_stopped(stopping_fmus, name, driver):
    spec = RunnerSpec(stopping_fmus[name], "CoSimulation", 0.0, 10.0, 0.5, ["y"],
                      communication_step=0.1, driver=driver)
    runner = FmuRunner(spec)
    try:
        stopped = runner.run(RunTask(0, {"t_end": 8.7}))
        whole = runner.run(RunTask(1, {"t_end": 20.0}))  # the same instance, reset: a full run still works
    finally:
        runner.close()
    assert stopped.status == RunStatus.FAILED
    assert stopped.message.startswith("simulation stopped early at t=8.7 ")
    assert whole.status == RunStatus.OK and whole.outputs["y"][-1] == pytest.approx(10.0, abs=1e-9)
