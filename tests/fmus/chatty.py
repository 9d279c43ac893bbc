"""Test FMU that talks: every step prints to stdout and stderr and logs through the FMI logger.

p rounds to 2: after printing its last words, the step raises (the run fails); otherwise y = p * t.
"""
import sys

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class chatty(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.p = 1.0
        self.y = 0.0
        self.register_variable(Real("p", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        t = current_time + step_size
        print(f"chatty stdout p={self.p} t={t:.2f} " + "blah " * 20)
        print(f"chatty stderr p={self.p} t={t:.2f}", file=sys.stderr)
        if round(self.p) == 2 and t > 0.45:
            print("chatty last words: the bearing seized", flush=True)
            self.log("chatty logger: bearing temperature 900 K", Fmi2Status.error)
            raise RuntimeError("seized")
        self.y = self.p * t
        return True
