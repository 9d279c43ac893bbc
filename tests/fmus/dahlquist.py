"""Test FMU for Dahlquist's equation dx/dt = -k x, x(0) = x0 (co-simulation).

scheme 0 integrates every communication step exactly, x <- x exp(-k dt), so the only error is round-off
(the stand-in for a model-exchange run at tolerance 1e-10); scheme 1 takes one explicit Euler step per
communication step, x <- x (1 - k dt), so x(n dt) = x0 (1 - k dt)^n: an error that the communication step
alone controls. Both have closed forms the tests check against. The default experiment's stepSize 0.03
does not divide the tests' output interval 0.1 (fmuq then steps at 0.1 / 4 = 0.025). $FMUQ_EVAL_LOG, when
set, names a file that gets one line (k) per simulation, to count evaluations.
"""
import os
import math

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class dahlquist(Fmi2Slave):
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=0.03)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k = 1.0
        self.x0 = 1.0
        self.scheme = 0
        self.x = 1.0
        self.register_variable(Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Real("x0", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Integer("scheme", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.x = self.x0
        log = os.environ.get("FMUQ_EVAL_LOG")
        if log:
            with open(log, "a") as f:
                f.write(f"{self.k!r}\n")

    def do_step(self, current_time, step_size):
        if self.scheme == 1:
            self.x *= 1.0 - self.k * step_size
        else:
            self.x *= math.exp(-self.k * step_size)
        return True
