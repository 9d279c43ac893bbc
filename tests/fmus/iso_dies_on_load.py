"""Test FMU whose instantiation kills the process when $FMUQ_DIE_ON_LOAD is set (as a broken native
runtime would); building it (which instantiates the class) works."""
import os

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class iso_dies_on_load(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.p = 1.0
        self.y = 0.0
        self.register_variable(Real("p", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        if os.environ.get("FMUQ_DIE_ON_LOAD"):
            os.abort()

    def do_step(self, current_time, step_size):
        self.y = self.p
        return True
