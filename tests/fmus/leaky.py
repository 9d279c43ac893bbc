"""Test FMU that leaks memory on purpose: every initialisation keeps `leak_mb` MiB (written, so resident) in a
module-level list that lives as long as the process, like an FMU runtime that never frees a per-run buffer.
y = p * (1 + t)."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

_KEPT = []


class leaky(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.p = 1.0
        self.leak_mb = 0.0
        self.y = 0.0
        self.register_variable(Real("p", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Real("leak_mb", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        if self.leak_mb > 0:
            _KEPT.append(b"\x01" * int(self.leak_mb * 2 ** 20))
        self.y = self.p

    def do_step(self, current_time, step_size):
        self.y = self.p * (1.0 + current_time + step_size)
        return True
