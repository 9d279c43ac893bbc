"""Planar multibody system in Cartesian coordinates q = [x_i, y_i, phi_i] per body.

The system collects bodies, constraints and force elements and assembles, for a state (q, q_dot, t),
the quantities of the constrained equations of motion (the reference work's Eqs. 3.12-3.17):

    Phi(q, t) = 0,   Phi_q q_dot = nu = -Phi_t,   Phi_q q_ddot = gamma,
    [[M, Phi_q^T], [Phi_q, 0]] [q_ddot; lambda] = [Q^A; gamma].

Constraint and force objects write their entries into preallocated arrays with plain float arithmetic:
for the handful of joints of a linkage this is several times faster than small numpy operations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

GROUND = -1  #: body index of the ground (fixed global frame)


@dataclass
class Body:
    """A rigid body with its local frame at the centroid."""

    name: str
    mass: float
    inertia: float  #: polar moment of inertia about the centroid [kg m^2]


def point_state(q: list[float], qd: list[float], body: int, s: tuple[float, float]):
    """Global position, velocity, rotated local vector A s, and angular velocity of a body point.

    For the ground, s is already a global point and everything else is zero.
    Returns (px, py, vx, vy, ax, ay, w) with (ax, ay) = A(phi) s.
    """
    if body == GROUND:
        return s[0], s[1], 0.0, 0.0, 0.0, 0.0, 0.0
    k = 3 * body
    c, sn = math.cos(q[k + 2]), math.sin(q[k + 2])
    ax = c * s[0] - sn * s[1]
    ay = sn * s[0] + c * s[1]
    w = qd[k + 2]
    return q[k] + ax, q[k + 1] + ay, qd[k] - ay * w, qd[k + 1] + ax * w, ax, ay, w


@dataclass
class System:
    """Bodies, constraints and forces; assembles Phi, Phi_q, nu, gamma, M and Q^A."""

    gravity: tuple[float, float] = (0.0, -9.81)
    bodies: list[Body] = field(default_factory=list)
    constraints: list = field(default_factory=list)
    forces: list = field(default_factory=list)

    def add_body(self, name: str, mass: float, inertia: float) -> int:
        """Add a body, return its index (used by constraints and forces)."""
        self.bodies.append(Body(name, float(mass), float(inertia)))
        return len(self.bodies) - 1

    def add(self, constraint):
        """Add a constraint (joint or driver); returns it so it can be named for reactions."""
        self.constraints.append(constraint)
        return constraint

    def add_force(self, force):
        self.forces.append(force)
        return force

    def finalize(self) -> "System":
        """Fix the sizes and row offsets; call once after adding everything."""
        self.n = 3 * len(self.bodies)
        row = 0
        for con in self.constraints:
            con.row = row
            row += con.n_eq
        self.m = row
        self.mass_diag = np.array([v for b in self.bodies for v in (b.mass, b.mass, b.inertia)])
        self.M = np.diag(self.mass_diag)
        self._Phi = np.zeros(self.m)
        self._J = np.zeros((self.m, self.n))
        self._nu = np.zeros(self.m)
        self._gamma = np.zeros(self.m)
        return self

    @property
    def dof(self) -> int:
        return self.n - self.m

    def assemble(self, q: np.ndarray, qd: np.ndarray, t: float):
        """Phi, Phi_q, nu, gamma at (q, qd, t). The arrays are internal buffers: copy to keep them."""
        ql, qdl = q.tolist(), qd.tolist()
        Phi, J, nu, gamma = self._Phi, self._J, self._nu, self._gamma
        for con in self.constraints:
            con.eval(ql, qdl, t, Phi, J, nu, gamma)
        return Phi, J, nu, gamma

    def applied_forces(self, q: np.ndarray, qd: np.ndarray, t: float) -> np.ndarray:
        """Generalised applied forces Q^A: gravity at the centroids plus every force element."""
        Q = np.zeros(self.n)
        gx, gy = self.gravity
        Q[0::3] = self.mass_diag[0::3] * gx
        Q[1::3] = self.mass_diag[1::3] * gy
        if self.forces:
            ql, qdl = q.tolist(), qd.tolist()
            for f in self.forces:
                f.add_to(Q, ql, qdl, t)
        return Q

    def reaction(self, con, lam: np.ndarray, q: np.ndarray, body: int, t: float = 0.0,
                 J: np.ndarray | None = None) -> tuple[float, float, float]:
        """Force (global x, y) and torque on `body` exerted through constraint `con`.

        Sign convention: the generalised constraint force on body i is -Phi_{q_i}^T lambda (Eq. 3.18 with
        C = I, in global components), i.e. the force ON body i FROM the other body of the joint.
        The torque is taken about the joint point on that body (zero for a revolute joint).
        J: the Jacobian already assembled at (q, t), to skip a re-assembly in output loops.
        """
        if J is None:
            J = self.assemble(q, np.zeros(self.n), t)[1]
        k, r0 = 3 * body, con.row
        rows = J[r0:r0 + con.n_eq, k:k + 3].tolist()  # plain floats: a 2 x 3 block is cheaper than numpy ops
        lk = lam[r0:r0 + con.n_eq].tolist()
        gx = -sum(r[0] * l for r, l in zip(rows, lk))
        gy = -sum(r[1] * l for r, l in zip(rows, lk))
        gt = -sum(r[2] * l for r, l in zip(rows, lk))
        sx, sy = con.point_on(body)
        phi = float(q[k + 2])
        c, s = math.cos(phi), math.sin(phi)
        ax, ay = c * sx - s * sy, s * sx + c * sy
        return gx, gy, gt - (ax * gy - ay * gx)

    def energy(self, q: np.ndarray, qd: np.ndarray, t: float = 0.0) -> tuple[float, float]:
        """Kinetic and potential (gravity + springs) energy, for conservation checks."""
        kinetic = 0.5 * float(qd @ (self.mass_diag * qd))
        gx, gy = self.gravity
        potential = -float(self.mass_diag[0::3] @ (gx * q[0::3] + gy * q[1::3]))
        ql, qdl = q.tolist(), qd.tolist()
        for f in self.forces:
            potential += f.potential(ql, qdl, t)
        return kinetic, potential
