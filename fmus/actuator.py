"""A hydraulic lift cylinder with a PI position controller, the actuator of the force-driven pendulum.

The controller tracks the reference work's driver angle phi_ref(t) = amplitude cos(2 pi t / period) from
the measured arm angle phi1; its command is the valve flow Q = Kp e + Ki int(e) (e = phi_ref - phi1,
clipped to +-Qmax). The cylinder is one chamber of volume V with effective bulk modulus beta and a
laminar leakage, p being the load pressure p_A - p_B of a double-acting cylinder (either sign):

    dp/dt = beta / V (Q - A l_dot - leak p),   f_act = -A p   (pressure-dependent force)

l_dot is the cylinder's extension rate from its mounting, the arm pin at radius `a` from O and the ground
pin G = (d, 0): l = |G - a (cos phi1, sin phi1)|, l_dot = a d sin(phi1) phi1_dot / l. f_act uses the
pendulum's sign (positive in tension), so a pressurised cylinder pushes (f_act < 0) and lifts the arm.
States (p, z = int e dt), integrated by classical RK4 on the grid t0 + k step with the inputs held over a
communication step, as FMI 2.0 co-simulation inputs are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


@dataclass
class ActuatorParameters:
    """Parameters (SI); p0 holds the pendulum at rest at phi1 = amplitude (its static pressure)."""

    amplitude: float = 0.17453
    period: float = 2.0 * math.pi
    Kp: float = 2.0e-2
    Ki: float = 2.0e-2
    A: float = 1.0e-3
    V: float = 1.0e-3
    beta: float = 1.0e7
    leak: float = 2.0e-9
    p0: float = 57851.6
    Qmax: float = 0.05
    a: float = 10.0 / 3.0
    d: float = 5.0
    step: float = 1e-3


PARAMETER_INFO: dict[str, tuple[str, str]] = {
    "amplitude": ("rad", "reference angle amplitude: phi_ref = amplitude cos(2 pi t / period)"),
    "period": ("s", "reference period"),
    "Kp": ("m3/(s.rad)", "PI controller: proportional gain (valve flow per rad of error)"),
    "Ki": ("m3/(s2.rad)", "PI controller: integral gain"),
    "A": ("m2", "piston area"),
    "V": ("m3", "effective chamber volume"),
    "beta": ("Pa", "effective bulk modulus of the oil (with entrained air and hose compliance)"),
    "leak": ("m3/(s.Pa)", "laminar leakage coefficient"),
    "p0": ("Pa", "initial load pressure (default: holds the pendulum at rest at phi1 = amplitude)"),
    "Qmax": ("m3/s", "valve flow limit"),
    "a": ("m", "arm pin of the cylinder: distance from O along the arm"),
    "d": ("m", "ground pin of the cylinder G = (d, 0)"),
    "step": ("s", "internal RK4 step"),
}
INPUT_INFO: dict[str, tuple[str, str]] = {
    "phi1": ("rad", "measured lift arm angle"),
    "phi1_dot": ("rad/s", "measured lift arm angular velocity"),
}
OUTPUT_INFO: dict[str, tuple[str, str]] = {
    "f_act": ("N", "cylinder force on the TSDA line, positive in tension (-A p)"),
    "p": ("Pa", "load pressure p_A - p_B"),
    "Q": ("m3/s", "valve flow command"),
    "phi_ref": ("rad", "reference angle"),
    "error": ("rad", "tracking error phi_ref - phi1"),
}
BOOLEAN_OUTPUT_INFO: dict[str, tuple[str, str]] = {"saturated": ("", "the valve flow is at its limit")}


def reference(p: ActuatorParameters, t: float) -> float:
    return p.amplitude * math.cos(2.0 * math.pi * t / p.period)


def extension_rate(p: ActuatorParameters, phi1: float, phi1_dot: float) -> float:
    """d|G - A|/dt for the arm pin A = a (cos phi1, sin phi1) and G = (d, 0)."""
    length = math.sqrt(p.a * p.a + p.d * p.d - 2.0 * p.a * p.d * math.cos(phi1))
    return p.a * p.d * math.sin(phi1) * phi1_dot / length


def flow(p: ActuatorParameters, t: float, z: float, phi1: float) -> float:
    e = reference(p, t) - phi1
    return min(max(p.Kp * e + p.Ki * z, -p.Qmax), p.Qmax)


def rhs(p: ActuatorParameters, t: float, pressure: float, z: float, phi1: float, phi1_dot: float):
    """(dp/dt, dz/dt): the actuator's equations, shared by the FMU and the monolithic reference."""
    dp = p.beta / p.V * (flow(p, t, z, phi1) - p.A * extension_rate(p, phi1, phi1_dot) - p.leak * pressure)
    return dp, reference(p, t) - phi1


class Actuator:
    """The actuator with a co-simulation interface: initialize(t0), set inputs, advance(t), outputs()."""

    def __init__(self, params: ActuatorParameters | None = None, **overrides):
        self.p = replace(params or ActuatorParameters(), **overrides)
        bad = [n for n in ("A", "V", "beta", "step", "period", "a", "d") if not getattr(self.p, n) > 0]
        if bad:
            raise ValueError(f"parameters must be positive: {', '.join(bad)}")
        self.phi1, self.phi1_dot = self.p.amplitude, 0.0

    def initialize(self, t0: float = 0.0) -> None:
        self.time, self.pressure, self.z = float(t0), float(self.p.p0), 0.0

    def _rk4(self, t: float, h: float) -> None:
        p, phi, w = self.p, self.phi1, self.phi1_dot
        x = np.array([self.pressure, self.z])

        def f(tt, xx):
            return np.array(rhs(p, tt, xx[0], xx[1], phi, w))

        k1 = f(t, x)
        k2 = f(t + h / 2, x + h / 2 * k1)
        k3 = f(t + h / 2, x + h / 2 * k2)
        k4 = f(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.pressure, self.z = float(x[0]), float(x[1])

    def advance(self, t_end: float) -> None:
        """RK4 steps of at most `step` up to t_end with the current inputs held."""
        span = t_end - self.time
        n = max(1, int(math.ceil(span / self.p.step - 1e-9)))
        h = span / n
        for i in range(n):
            self._rk4(self.time + i * h, h)
        self.time = float(t_end)

    def outputs(self) -> dict[str, float]:
        p, t = self.p, self.time
        q_raw = p.Kp * (reference(p, t) - self.phi1) + p.Ki * self.z
        return {"f_act": -p.A * self.pressure, "p": self.pressure, "Q": flow(p, t, self.z, self.phi1),
                "phi_ref": reference(p, t), "error": reference(p, t) - self.phi1,
                "saturated": abs(q_raw) >= p.Qmax}


#: variable name -> unit, written into the FMU's modelDescription by fmus.build
UNITS = {n: u for n, (u, _) in {**PARAMETER_INFO, **INPUT_INFO, **OUTPUT_INFO}.items() if u}
