"""pythonfmu script: the reduced equation-of-moments models (fmus/reduced.py) as an FMI 2.0 CS FMU.

Direct feedthrough: the outputs are evaluated by their getters from the inputs' current values, so a
master that sets the inputs at a communication point and then reads the outputs gets the outputs for
those inputs (before or after doStep: the model has no state). modelDescription.xml lists the inputs
as the outputs' dependencies (added by fmus.build).
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

from fmus.reduced import (DEFAULTS, INPUT_INFO, OUTPUT_INFO, PARAMETER_INFO, fr2y_cross_product,
                          fr2y_decomposition)


class ReducedMoments(Fmi2Slave):
    author = "fmuq"
    description = ("Lift arm equation of moments about O (reference Eqs. 3.19-3.28): B-pin vertical force "
                   "from the measured A-pin force, B-pin horizontal force and the arm's kinematics")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, (_, text) in PARAMETER_INFO.items():
            setattr(self, name, DEFAULTS[name])
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed, description=text))
        for name, (_, text) in INPUT_INFO.items():
            setattr(self, name, DEFAULTS[name])
            self.register_variable(Real(name, causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous, description=text))
        self.register_variable(Real("Fr2y", causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous,
                                    description=OUTPUT_INFO["Fr2y"][1], getter=self._decomposition))
        self.register_variable(Real("Fr2y_cross", causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous,
                                    description=OUTPUT_INFO["Fr2y_cross"][1], getter=self._cross))

    def _decomposition(self) -> float:
        return fr2y_decomposition(self.Fr3x, self.Fr3y, self.Fr2x, self.phi1, self.phi1_ddot,
                                  self.m1, self.L1, self.g)

    def _cross(self) -> float:
        return fr2y_cross_product(self.Fr3x, self.Fr3y, self.phi1, self.phi1_ddot, self.m1, self.L1,
                                  self.g, self.d)

    def do_step(self, current_time, step_size):
        return True  # stateless: the outputs follow the inputs through the getters
