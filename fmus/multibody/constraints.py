"""Kinematic joints and driving constraints.

Every constraint writes, at its rows `row .. row + n_eq`, the values Phi, the nonzero Jacobian entries
Phi_q, nu = -Phi_t and gamma = -(Phi_q q_dot)_q q_dot - 2 Phi_qt q_dot - Phi_tt (Eq. 3.16).
Bodies are indices into System.bodies, GROUND (-1) for the fixed frame; local points s are in the
body's centroidal frame (for the ground: global coordinates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from .system import GROUND, point_state

Point = tuple[float, float]
#: a time function returning (value, first derivative, second derivative)
TimeFunction = Callable[[float], tuple[float, float, float]]


def cosine_driver(amplitude: float, period: float, offset: float = 0.0) -> TimeFunction:
    """f(t) = offset + amplitude cos(2 pi t / period), with its derivatives (the reference's driver)."""
    w = 2.0 * math.pi / period

    def f(t: float) -> tuple[float, float, float]:
        c, s = math.cos(w * t), math.sin(w * t)
        return offset + amplitude * c, -amplitude * w * s, -amplitude * w * w * c

    return f


def constant(value: float) -> TimeFunction:
    return lambda t: (value, 0.0, 0.0)


def _write_point_jacobian(J, r: int, body: int, ax: float, ay: float, sign: float) -> None:
    """d(r + A s)/dq for one body: [[1, 0, -(A s)_y], [0, 1, (A s)_x]] times sign."""
    if body == GROUND:
        return
    k = 3 * body
    J[r, k] = sign
    J[r + 1, k + 1] = sign
    J[r, k + 2] = -sign * ay
    J[r + 1, k + 2] = sign * ax


@dataclass
class Revolute:
    """Pin joint: point s_i of body i coincides with point s_j of body j (2 equations).

    Phi = r_i + A_i s_i - r_j - A_j s_j. The multipliers are the force on body j from body i.
    """

    i: int
    si: Point
    j: int = GROUND
    sj: Point = (0.0, 0.0)
    name: str = "revolute"
    n_eq: int = 2
    row: int = 0

    def eval(self, q, qd, t, Phi, J, nu, gamma) -> None:
        # inlined and unrolled point arithmetic: this is the innermost loop of every solver
        r = self.row
        i, j = self.i, self.j
        if i == GROUND:
            px, py, gx, gy = self.si[0], self.si[1], 0.0, 0.0
        else:
            k = 3 * i
            sx, sy = self.si
            c, s = math.cos(q[k + 2]), math.sin(q[k + 2])
            ax, ay = c * sx - s * sy, s * sx + c * sy
            w2 = qd[k + 2] * qd[k + 2]
            px, py, gx, gy = q[k] + ax, q[k + 1] + ay, ax * w2, ay * w2
            J[r, k] = 1.0
            J[r + 1, k + 1] = 1.0
            J[r, k + 2] = -ay
            J[r + 1, k + 2] = ax
        if j == GROUND:
            px -= self.sj[0]
            py -= self.sj[1]
        else:
            k = 3 * j
            sx, sy = self.sj
            c, s = math.cos(q[k + 2]), math.sin(q[k + 2])
            ax, ay = c * sx - s * sy, s * sx + c * sy
            w2 = qd[k + 2] * qd[k + 2]
            px -= q[k] + ax
            py -= q[k + 1] + ay
            gx -= ax * w2
            gy -= ay * w2
            J[r, k] = -1.0
            J[r + 1, k + 1] = -1.0
            J[r, k + 2] = ay
            J[r + 1, k + 2] = -ax
        Phi[r], Phi[r + 1] = px, py
        nu[r] = nu[r + 1] = 0.0
        gamma[r], gamma[r + 1] = gx, gy

    def point_on(self, body: int) -> Point:
        return self.si if body == self.i else self.sj


@dataclass
class Translational:
    """Slider: body i moves along an axis fixed in body j, without relative rotation (2 equations).

    Phi_1 = n_j . (P_i - P_j)  (collinearity: the point P_i stays on the line through P_j with normal
    n_j = A_j n'_j);  Phi_2 = phi_i - phi_j - theta0 (no relative rotation).
    """

    i: int
    j: int
    si: Point = (0.0, 0.0)
    sj: Point = (0.0, 0.0)
    normal: Point = (0.0, 1.0)  #: n'_j, local normal of the sliding axis in body j
    theta0: float = 0.0
    name: str = "translational"
    n_eq: int = 2
    row: int = 0

    def eval(self, q, qd, t, Phi, J, nu, gamma) -> None:
        r = self.row
        pix, piy, vix, viy, aix, aiy, wi = point_state(q, qd, self.i, self.si)
        pjx, pjy, vjx, vjy, ajx, ajy, wj = point_state(q, qd, self.j, self.sj)
        if self.j == GROUND:
            nx, ny = self.normal
            phij = 0.0
        else:
            k = 3 * self.j
            c, s = math.cos(q[k + 2]), math.sin(q[k + 2])
            nx = c * self.normal[0] - s * self.normal[1]
            ny = s * self.normal[0] + c * self.normal[1]
            phij = q[k + 2]
        phii = 0.0 if self.i == GROUND else q[3 * self.i + 2]
        dx, dy = pix - pjx, piy - pjy
        ddx, ddy = vix - vjx, viy - vjy
        nbx, nby = -ny, nx  # dn/dphi_j
        Phi[r] = nx * dx + ny * dy
        Phi[r + 1] = phii - phij - self.theta0
        if self.i != GROUND:
            k = 3 * self.i
            J[r, k] = nx
            J[r, k + 1] = ny
            J[r, k + 2] = -nx * aiy + ny * aix
            J[r + 1, k + 2] = 1.0
        if self.j != GROUND:
            k = 3 * self.j
            J[r, k] = -nx
            J[r, k + 1] = -ny
            J[r, k + 2] = nbx * dx + nby * dy + nx * ajy - ny * ajx
            J[r + 1, k + 2] = -1.0
        nu[r] = nu[r + 1] = 0.0
        gamma[r] = ((nx * dx + ny * dy) * wj * wj - 2.0 * wj * (nbx * ddx + nby * ddy)
                    + (nx * aix + ny * aiy) * wi * wi - (nx * ajx + ny * ajy) * wj * wj)
        gamma[r + 1] = 0.0

    def point_on(self, body: int) -> Point:
        return self.si if body == self.i else self.sj


@dataclass
class Angle:
    """phi_i - phi_j = f(t): an absolute (j = GROUND) or relative angle, constant or driven (1 equation).

    With a time function this is a rotational driver; its multiplier gives the driving torque.
    """

    i: int
    f: TimeFunction
    j: int = GROUND
    name: str = "angle"
    n_eq: int = 1
    row: int = 0

    def eval(self, q, qd, t, Phi, J, nu, gamma) -> None:
        r = self.row
        val, vel, acc = self.f(t)
        phii = q[3 * self.i + 2]
        phij = 0.0 if self.j == GROUND else q[3 * self.j + 2]
        Phi[r] = phii - phij - val
        J[r, 3 * self.i + 2] = 1.0
        if self.j != GROUND:
            J[r, 3 * self.j + 2] = -1.0
        nu[r] = vel
        gamma[r] = acc

    def point_on(self, body: int) -> Point:
        return (0.0, 0.0)


@dataclass
class Distance:
    """|P_j - P_i| = f(t): a distance driver, e.g. a hydraulic cylinder length (1 equation).

    Written as Phi = (d.d - f^2) / 2 so that it stays smooth; the multiplier times f is the axial force.
    """

    i: int
    si: Point
    j: int
    sj: Point
    f: TimeFunction
    name: str = "distance"
    n_eq: int = 1
    row: int = 0

    def eval(self, q, qd, t, Phi, J, nu, gamma) -> None:
        r = self.row
        val, vel, acc = self.f(t)
        pix, piy, vix, viy, aix, aiy, wi = point_state(q, qd, self.i, self.si)
        pjx, pjy, vjx, vjy, ajx, ajy, wj = point_state(q, qd, self.j, self.sj)
        dx, dy = pjx - pix, pjy - piy
        ddx, ddy = vjx - vix, vjy - viy
        Phi[r] = 0.5 * (dx * dx + dy * dy - val * val)
        if self.i != GROUND:
            k = 3 * self.i
            J[r, k] = -dx
            J[r, k + 1] = -dy
            J[r, k + 2] = -(-dx * aiy + dy * aix)
        if self.j != GROUND:
            k = 3 * self.j
            J[r, k] = dx
            J[r, k + 1] = dy
            J[r, k + 2] = -dx * ajy + dy * ajx
        nu[r] = val * vel
        gamma[r] = (-(ddx * ddx + ddy * ddy) - dx * (aix * wi * wi - ajx * wj * wj)
                    - dy * (aiy * wi * wi - ajy * wj * wj) + vel * vel + val * acc)

    def point_on(self, body: int) -> Point:
        return self.si if body == self.i else self.sj
