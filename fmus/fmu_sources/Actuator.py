"""pythonfmu script: the hydraulic cylinder with its PI position controller (fmus/actuator.py), FMI 2.0 CS.

Built by `python -m fmus.build`; couples with the Pendulum FMU in its force-driven mode (mode = 1):
Pendulum.phi1, Pendulum.phi1_dot -> Actuator.phi1, Actuator.phi1_dot and Actuator.f_act -> Pendulum.f_act.
"""

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

from fmus.actuator import BOOLEAN_OUTPUT_INFO, INPUT_INFO, OUTPUT_INFO, PARAMETER_INFO, ActuatorParameters
from fmus.actuator import Actuator as ActuatorModel
from fmus.slave import ModelSlave


class Actuator(ModelSlave, Fmi2Slave):
    author = "fmuq"
    description = ("Hydraulic lift cylinder (load pressure, leakage, force -A p) with a PI position controller "
                   "tracking phi_ref = amplitude cos(2 pi t / period); RK4 on a fixed internal step")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        defaults = ActuatorParameters()
        for name, (_, text) in PARAMETER_INFO.items():
            setattr(self, name, getattr(defaults, name))
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed, description=text))
        self.phi1, self.phi1_dot = defaults.amplitude, 0.0
        for name, (_, text) in INPUT_INFO.items():
            self.register_variable(Real(name, causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous, description=text))
        self.register_outputs(OUTPUT_INFO)
        for name, (_, text) in BOOLEAN_OUTPUT_INFO.items():
            self.register_variable(Boolean(name, causality=Fmi2Causality.output,
                                           variability=Fmi2Variability.discrete, description=text,
                                           getter=lambda n=name: self._out[n]))
        self._start = 0.0
        self._start_model()

    def _start_model(self) -> None:
        self._model = ActuatorModel(ActuatorParameters(**{n: float(getattr(self, n)) for n in PARAMETER_INFO}))
        self._model.initialize(self._start)
        self._pass_inputs()
        self._out = self._model.outputs()

    def _pass_inputs(self) -> None:
        self._model.phi1, self._model.phi1_dot = float(self.phi1), float(self.phi1_dot)

    def do_step(self, current_time, step_size):
        self._pass_inputs()
        self._model.advance(current_time + step_size)
        self._out = self._model.outputs()
        return True
