"""Force elements that add to the generalised applied forces Q^A (gravity is handled by System)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from .system import GROUND, point_state

Point = tuple[float, float]


def _add_point_force(Q, body: int, fx: float, fy: float, ax: float, ay: float) -> None:
    """Generalised force of a point force (fx, fy) at A s on a body: [F; (B s)^T F] (Eq. 3.10)."""
    if body == GROUND:
        return
    k = 3 * body
    Q[k] += fx
    Q[k + 1] += fy
    Q[k + 2] += ax * fy - ay * fx


@dataclass
class TSDA:
    """Translational spring-damper-actuator between P_i and P_j (Eqs. 3.6-3.10).

    f = k (l - l0) + c l_dot + f_act(t) is positive in tension: it pulls P_i towards P_j and P_j
    towards P_i. `actuator` gives f_act(t) (e.g. an FMU input); None means zero.
    """

    i: int
    si: Point
    j: int
    sj: Point
    k: float
    c: float = 0.0
    l0: float = 0.0
    actuator: Callable[[float], float] | None = None
    name: str = "tsda"

    def state(self, q, qd, t: float) -> tuple[float, float, float, float, float]:
        """(l, l_dot, f, d_x, d_y) with d = P_j - P_i."""
        pix, piy, vix, viy, _, _, _ = point_state(q, qd, self.i, self.si)
        pjx, pjy, vjx, vjy, _, _, _ = point_state(q, qd, self.j, self.sj)
        dx, dy = pjx - pix, pjy - piy
        length = math.hypot(dx, dy)
        ldot = (dx * (vjx - vix) + dy * (vjy - viy)) / length
        f = self.k * (length - self.l0) + self.c * ldot
        if self.actuator is not None:
            f += self.actuator(t)
        return length, ldot, f, dx, dy

    def force(self, q, qd, t: float) -> float:
        return self.state(q, qd, t)[2]

    def add_to(self, Q, q, qd, t: float) -> None:
        length, _, f, dx, dy = self.state(q, qd, t)
        fx, fy = f * dx / length, f * dy / length  # force on body i, towards P_j when f > 0
        _, _, _, _, aix, aiy, _ = point_state(q, qd, self.i, self.si)
        _, _, _, _, ajx, ajy, _ = point_state(q, qd, self.j, self.sj)
        _add_point_force(Q, self.i, fx, fy, aix, aiy)
        _add_point_force(Q, self.j, -fx, -fy, ajx, ajy)

    def potential(self, q, qd, t: float) -> float:
        """Spring energy only: damping and the actuator are not conservative."""
        length = self.state(q, qd, t)[0]
        return 0.5 * self.k * (length - self.l0) ** 2


@dataclass
class PointForce:
    """A force with global components fn(t) = (fx, fy) applied at point s of a body."""

    body: int
    s: Point
    fn: Callable[[float], tuple[float, float]]
    name: str = "point_force"

    def add_to(self, Q, q, qd, t: float) -> None:
        fx, fy = self.fn(t)
        _, _, _, _, ax, ay, _ = point_state(q, qd, self.body, self.s)
        _add_point_force(Q, self.body, fx, fy, ax, ay)

    def potential(self, q, qd, t: float) -> float:
        return 0.0
