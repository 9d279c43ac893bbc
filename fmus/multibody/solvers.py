"""Solvers: position/velocity analysis, the index-1 augmented system, kinematic (0 DOF) analysis and
the HHT-alpha index-3 integrator (Negrut, Rampalli, Ottarsson, Sajdak, J. Comput. Nonlinear Dynam. 2,
2007) for systems with DOF > 0."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from .system import System


def _lu(A: np.ndarray):
    """LU factors by LAPACK getrf (numpy.linalg.solve costs several times more for 12 x 12)."""
    lu, piv, info = lapack.dgetrf(A)
    if info != 0:
        raise ConvergenceError("singular constraint Jacobian (a locked or singular configuration)")
    return lu, piv


def _lu_solve(f, b: np.ndarray, trans: int = 0) -> np.ndarray:
    return lapack.dgetrs(f[0], f[1], b, trans=trans)[0]


def _saddle_solve(mass_diag: np.ndarray, J: np.ndarray, b1: np.ndarray, b2: np.ndarray):
    """[[diag(m), J^T], [J, 0]] [x; y] = [b1; b2] by the Schur complement (m is diagonal)."""
    JMi = J / mass_diag
    S = JMi @ J.T
    _, _, y, info = lapack.dgesv(S, JMi @ b1 - b2)
    if info != 0:
        raise ConvergenceError("singular constraint Jacobian (redundant constraints or a singular configuration)")
    return (b1 - J.T @ y) / mass_diag, y


class ConvergenceError(RuntimeError):
    """Newton iterations did not converge (singular configuration or too large a step)."""


def solve_positions(system: System, q: np.ndarray, t: float, fixed: dict[int, float] | None = None,
                    tol: float = 1e-13, max_iter: int = 30) -> np.ndarray:
    """Newton-Raphson on Phi(q, t) = 0, from the guess q.

    fixed: coordinate index -> value for independent coordinates of a system with DOF > 0 (their rows
    are appended as q_k - value = 0, so the system is square when len(fixed) == DOF).
    """
    q = np.array(q, dtype=float)
    zeros = np.zeros(system.n)
    fixed = fixed or {}
    idx = np.array(list(fixed), dtype=int)
    vals = np.array(list(fixed.values()), dtype=float)
    scale = 1.0 + float(np.max(np.abs(q)))
    for it in range(max_iter):
        Phi, J, _, _ = system.assemble(q, zeros, t)
        if len(idx):
            A = np.vstack([J, np.eye(system.n)[idx]])
            b = -np.concatenate([Phi, q[idx] - vals])
        else:
            A, b = J, -Phi
        dq = _lu_solve(_lu(A), b) if A.shape[0] == A.shape[1] else np.linalg.lstsq(A, b, rcond=None)[0]
        q += dq
        step = float(np.max(np.abs(dq)))
        # Newton converges quadratically: after a correction below 1e-8 * scale the remaining error is
        # of the order of step^2 / scale, far below tol, so no further iteration is needed.
        if step <= tol * scale or step <= 1e-8 * scale:
            return q
    raise ConvergenceError(f"position analysis did not converge at t={t:g} (|dq|={step:.3g})")


def solve_velocities(system: System, q: np.ndarray, t: float,
                     fixed: dict[int, float] | None = None) -> np.ndarray:
    """Phi_q q_dot = nu (plus q_dot_k = value for the independent coordinates)."""
    _, J, nu, _ = system.assemble(q, np.zeros(system.n), t)
    fixed = fixed or {}
    if fixed:
        idx = list(fixed)
        A = np.vstack([J, np.eye(system.n)[idx]])
        b = np.concatenate([nu, list(fixed.values())])
    else:
        A, b = J, nu
    return np.linalg.solve(A, b) if A.shape[0] == A.shape[1] else np.linalg.lstsq(A, b, rcond=None)[0]


@dataclass
class State:
    """A consistent state with its accelerations, multipliers, Jacobian and |Phi|_2 at (q, t)."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    lam: np.ndarray
    J: np.ndarray
    phi_norm: float


def solve_dynamics(system: System, q: np.ndarray, qd: np.ndarray, t: float) -> State:
    """Accelerations and multipliers from [[M, Phi_q^T], [Phi_q, 0]] [qdd; lam] = [Q^A; gamma] (Eq. 3.17)."""
    Phi, J, _, gamma = system.assemble(q, qd, t)
    Q = system.applied_forces(q, qd, t)
    qdd, lam = _saddle_solve(system.mass_diag, J, Q, gamma)
    return State(t, q, qd, qdd, lam, J.copy(), float(np.linalg.norm(Phi)))


def kinematic_analysis(system: System, t: float, q_guess: np.ndarray, tol: float = 1e-13) -> State:
    """Full analysis of a kinematically driven (0 DOF) system at time t.

    Positions by Newton-Raphson, then q_dot = Phi_q^-1 nu, q_ddot = Phi_q^-1 gamma, and the multipliers
    from Phi_q^T lam = Q^A - M q_ddot (the first block row of Eq. 3.17; Phi_q is square and regular).
    """
    if system.dof != 0:
        raise ValueError(f"kinematic analysis needs 0 DOF, the system has {system.dof}")
    q = solve_positions(system, q_guess, t, tol=tol)
    _, J, nu, _ = system.assemble(q, np.zeros(system.n), t)
    J = J.copy()
    f = _lu(J)
    qd = _lu_solve(f, nu)
    Phi, _, _, gamma = system.assemble(q, qd, t)
    qdd = _lu_solve(f, gamma)
    Q = system.applied_forces(q, qd, t)
    lam = _lu_solve(f, Q - system.mass_diag * qdd, trans=1)
    return State(t, q, qd, qdd, lam, J, float(np.linalg.norm(Phi)))


class HHT:
    """HHT-alpha for the index-3 DAE  M q'' + Phi_q^T lam = Q^A,  Phi(q, t) = 0  (Negrut et al. 2007).

    Discretisation (alpha in [-1/3, 0], gamma = (1 - 2 alpha)/2, beta = (1 - alpha)^2/4):
        q_{n+1}  = q_n + h v_n + h^2/2 [(1 - 2 beta) a_n + 2 beta a_{n+1}]
        v_{n+1}  = v_n + h [(1 - gamma) a_n + gamma a_{n+1}]
        M a_{n+1}/(1 + alpha) + (Phi_q^T lam - Q)_{n+1} - alpha/(1 + alpha) (Phi_q^T lam - Q)_n = 0
        Phi(q_{n+1}, t_{n+1}) / (beta h^2) = 0
    solved for (a_{n+1}, lam_{n+1}) by Newton iterations with the approximate Jacobian
    [[M/(1 + alpha), Phi_q^T], [Phi_q, 0]] (the stiffness and damping terms of Negrut's Jacobian are
    O(h^2) and O(h) and only slow the contraction down; the converged step is the same).
    Stopping test: the position correction beta h^2 |da|_inf below `tol` (metres/radians).
    """

    def __init__(self, system: System, h: float, alpha: float = -0.1, tol: float = 1e-12, max_iter: int = 30):
        if not -1.0 / 3.0 <= alpha <= 0.0:
            raise ValueError(f"HHT alpha must lie in [-1/3, 0], got {alpha}")
        self.system, self.h, self.alpha, self.tol, self.max_iter = system, float(h), alpha, tol, max_iter
        self.gamma = 0.5 - alpha
        self.beta = 0.25 * (1.0 - alpha) ** 2
        self.iterations = 0  # Newton iterations of the last step (diagnostics)

    def initialize(self, t: float, q: np.ndarray, v: np.ndarray) -> None:
        """Start from a consistent state (q, v): a and lam from the index-1 system (Eq. 3.17)."""
        st = solve_dynamics(self.system, q, v, t)
        self.t0, self.k = t, 0
        self.t, self.q, self.v, self.a, self.lam = t, q.copy(), v.copy(), st.qdd, st.lam
        self._r = st.J.T @ st.lam - self.system.applied_forces(q, v, t)

    def peek(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Compute the next step without committing it: (t, q, v, a, lam, r)."""
        sys, h, alpha, beta, gam = self.system, self.h, self.alpha, self.beta, self.gamma
        t1 = self.t0 + (self.k + 1) * h  # grid times without round-off accumulation
        q_base = self.q + h * self.v + (0.5 - beta) * h * h * self.a
        v_base = self.v + (1.0 - gam) * h * self.a
        a, lam = self.a.copy(), self.lam.copy()
        M = sys.mass_diag
        Mh = M / (1.0 + alpha)
        bh2 = beta * h * h
        r_old = alpha / (1.0 + alpha) * self._r
        for it in range(1, self.max_iter + 1):
            q = q_base + bh2 * a
            v = v_base + gam * h * a
            Phi, J, _, _ = sys.assemble(q, v, t1)
            r = J.T @ lam - sys.applied_forces(q, v, t1)
            da, dlam = _saddle_solve(Mh, J, -(Mh * a + r - r_old), -Phi / bh2)
            a += da
            lam += dlam
            if bh2 * np.max(np.abs(da)) <= self.tol:
                break
        else:
            raise ConvergenceError(f"HHT Newton iterations did not converge at t={t1:g}")
        self.iterations = it
        q = q_base + bh2 * a
        v = v_base + gam * h * a
        # residual term (Phi_q^T lam - Q) of the accepted step for the next step's alpha-weighting: the
        # last correction moved q by less than tol, so only the multiplier update matters here
        r = r + J.T @ dlam
        return t1, q, v, a, lam, r

    def commit(self, step) -> None:
        self.t, self.q, self.v, self.a, self.lam, self._r = step
        self.k += 1

    def step(self) -> None:
        """Advance one step of size h."""
        self.commit(self.peek())
