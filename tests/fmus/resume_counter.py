"""Test FMU that appends its parameter p to the file named by $FMUQ_EVAL_LOG at every evaluation,
and takes a little while ($FMUQ_EVAL_SLEEP seconds per run), so that a study can be killed mid-way."""
import os
import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class resume_counter(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.p = 1.0
        self.y = 0.0
        self.register_variable(Real("p", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        log = os.environ.get("FMUQ_EVAL_LOG")
        if log:
            with open(log, "a") as f:
                f.write(f"{self.p!r}\n")
        time.sleep(float(os.environ.get("FMUQ_EVAL_SLEEP", "0")))
        self.y = self.p

    def do_step(self, current_time, step_size):
        self.y = self.p ** 2 + current_time + step_size
        return True
