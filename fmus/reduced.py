"""The reduced models of the reference (Section 3.8): the lift arm's equation of moments about O.

Inputs use the Pendulum's output convention: Fr3 = force on the rod from the lift arm at A, Fr2 = force on
the bucket from the lift arm at B, so the arm itself feels -Fr3 and -Fr2 (Newton's third law). Both
methods keep the reference's assumptions: no other load on the arm than the pins A, B, O and gravity
(the driving torque at O is ignored) and J_O = m1 L1^2 / 3 (slender arm about O, Eq. 3.20).
"""

from __future__ import annotations

import math

INPUT_INFO: dict[str, tuple[str, str]] = {
    "Fr3x": ("N", "A pin: force on the rod from the lift arm, x (measured)"),
    "Fr3y": ("N", "A pin: force on the rod from the lift arm, y (measured)"),
    "Fr2x": ("N", "B pin: force on the bucket from the lift arm, x (measured)"),
    "phi1": ("rad", "lift arm angle"),
    "phi1_ddot": ("rad/s2", "lift arm angular acceleration"),
}
PARAMETER_INFO: dict[str, tuple[str, str]] = {
    "m1": ("kg", "mass of the lift arm"),
    "L1": ("m", "lift arm length O-B"),
    "g": ("m/s2", "gravity"),
    "d": ("m", "ground pin of the cylinder G = (d, 0) (cross-product method, Eq. 3.23)"),
}
OUTPUT_INFO: dict[str, tuple[str, str]] = {
    "Fr2y": ("N", "B pin vertical force on the bucket, decomposition method (Eqs. 3.19-3.21)"),
    "Fr2y_cross": ("N", "B pin vertical force on the bucket, cross-product method (Eqs. 3.22-3.28)"),
}
DEFAULTS = {"Fr3x": 0.0, "Fr3y": 0.0, "Fr2x": 0.0, "phi1": 0.17453, "phi1_ddot": 0.0,
            "m1": 10.0, "L1": 10.0, "g": 9.81, "d": 5.0}


def fr2y_decomposition(Fr3x: float, Fr3y: float, Fr2x: float, phi1: float, phi1_ddot: float,
                       m1: float, L1: float, g: float) -> float:
    """Eq. 3.19 about O for the arm loaded by -Fr3 at A (L1/3) and -Fr2 at B (L1), solved for Fr2y:

        -(L1/3)(c Fr3y - s Fr3x) - L1 (c Fr2y - s Fr2x) - m1 g (L1/2) c = (m1 L1^2 / 3) phi1_ddot

    which is Eq. 3.21 with the forces on the arm replaced by minus the pin reactions on bodies 3 and 2.
    """
    c, s = math.cos(phi1), math.sin(phi1)
    t = s / c
    return -Fr3y / 3.0 + t * Fr3x / 3.0 + t * Fr2x - m1 * g / 2.0 - m1 * L1 * phi1_ddot / (3.0 * c)


def fr2y_cross_product(Fr3x: float, Fr3y: float, phi1: float, phi1_ddot: float,
                       m1: float, L1: float, g: float, d: float) -> float:
    """The cross-product method (Eqs. 3.22-3.28) as Caterpillar uses it.

    Assumes the A force acts along the rod line G-A with the measured magnitude |Fr3| and the bucket
    load at B is vertical. phi3* is the angle between that line and the arm, which is what Eq. 3.24 is
    meant to give (evaluated literally, Eq. 3.24 gives sin(phi3*) = cos(beta - phi1) instead of
    sin(beta + phi1) for this geometry, see fmus/README.md); phi2* = pi/2 - phi1 (Eq. 3.25).
    """
    c, s = math.cos(phi1), math.sin(phi1)
    x3, y3 = d - L1 * c / 3.0, L1 * s / 3.0  # Eq. 3.23
    beta = math.atan2(y3, x3)
    sin3 = math.sin(beta + phi1)  # angle between the arm and the line from G to A
    sin2 = math.sin(math.pi / 2 - phi1)
    F3 = math.hypot(Fr3x, Fr3y)
    F2 = F3 * sin3 / (3.0 * sin2) - m1 * L1 * phi1_ddot / (3.0 * sin2) - m1 * g / 2.0  # Eq. 3.27
    return math.cos(phi1) * F2  # Eq. 3.28

#: variable name -> unit, written into the FMU's modelDescription by fmus.build
UNITS = {n: u for n, (u, _) in {**PARAMETER_INFO, **INPUT_INFO, **OUTPUT_INFO}.items()}
