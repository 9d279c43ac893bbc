"""Test FMU: a ball dropped from height h0 with initial velocity v0 under gravity g, bouncing with
restitution e (CS).

Each communication step is integrated exactly: free flight h + v t - g t^2 / 2 until the impact time (the
root of that quadratic), then v <- -e v; below a rest speed the ball stays on the ground. The height is a
kinked (non-smooth) function of e and v0 wherever the number of bounces so far changes, so a polynomial
chaos fits it badly (a large LOO error). `level` is h0 at every time and every node: a constant output.
"""
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class bouncing_ball(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.e = 0.8
        self.v0 = 0.0
        self.h0 = 1.0
        self.g = 9.81
        self.h = 1.0
        self.v = 0.0
        self.level = 1.0
        for name in ("e", "v0", "h0", "g"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
        for name in ("h", "v", "level"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.h, self.v, self.level = self.h0, self.v0, self.h0

    def do_step(self, current_time, step_size):
        left = step_size
        while left > 0:
            if self.h <= 0 and abs(self.v) < 1e-6:      # at rest
                self.h, self.v = 0.0, 0.0
                break
            hit = (self.v + math.sqrt(self.v**2 + 2 * self.g * max(self.h, 0.0))) / self.g
            if hit > left:
                self.h += self.v * left - 0.5 * self.g * left**2
                self.v -= self.g * left
                break
            self.v = -self.e * (self.v - self.g * hit)
            self.h = 0.0
            left -= hit
            if hit == 0.0 and self.v < 1e-6:
                self.v = 0.0
        return True
