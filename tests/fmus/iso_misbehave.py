"""Test FMU that misbehaves on purpose, chosen by its parameter p (rounded):

2 raises, 3 returns NaN, 4 hangs, 5 aborts the process, 6 segfaults; anything else: y = p * (1 + t).
"""
import ctypes
import math
import os
import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class iso_misbehave(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.p = 1.0
        self.y = 0.0
        self.register_variable(Real("p", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.y = self.p

    def do_step(self, current_time, step_size):
        mode = round(self.p)
        if mode == 2:
            raise RuntimeError("p == 2 is forbidden")
        if mode == 4:
            time.sleep(3600)
        if mode == 5:
            os.abort()
        if mode == 6:
            ctypes.string_at(0)
        t = current_time + step_size
        self.y = math.nan if mode == 3 and t > 0.25 else self.p * (1.0 + t)
        return True
