"""Test FMU whose fmi2Reset does not restore the start state, like the vendor FMU of issue 9
(after reset s(0) = 0 instead of 0.5): x(0) = 0.5, dx/dt = p.

pythonfmu's reset builds a new slave object from the class it holds, while a new instance looks the class
up in this module again. So every construction binds a new subclass here: a fresh instance starts clean
(x = 0.5), a reset instance inherits the state its class kept at the last step of the previous run.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class sticky_reset(Fmi2Slave):
    kept = None  # the state at the last step, kept by the instance's class across reset()

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cls = type(self)
        globals()["sticky_reset"] = type("sticky_reset", (_Base,), {"kept": None})  # for the next new instance
        self.start = 0.5 if cls.kept is None else cls.kept
        self.p = 1.0
        self.x = self.start
        self.register_variable(Real("p", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.x = self.start

    def do_step(self, current_time, step_size):
        self.x += self.p * step_size
        type(self).kept = self.x
        return True


_Base = sticky_reset
