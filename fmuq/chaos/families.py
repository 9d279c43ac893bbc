"""Orthonormal 1-D polynomial families of the Wiener-Askey scheme.

Each family is orthonormal with respect to the *probability* measure of its germ, so phi_0 = 1, the PCE mean is
the first coefficient and the variance is the sum of the other squared coefficients. Polynomials are evaluated
by the three-term recurrence of the orthonormal polynomials,

    sqrt(b_{n+1}) phi_{n+1}(x) = (x - a_n) phi_n(x) - sqrt(b_n) phi_{n-1}(x),

with (a_n, b_n) the recurrence coefficients of the monic polynomials; this is stable to high order, unlike
power-basis expansions. Gauss rules come from the same coefficients (Golub-Welsch eigenvalues, one Newton
polish, weights from the Christoffel function), so rule and polynomials always agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import eigh_tridiagonal


@dataclass(frozen=True)
class Family:
    """Base class: subclasses supply the monic recurrence coefficients."""

    name = "family"

    def recurrence(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(a_0..a_{n-1}, b_0..b_{n-1}) of the monic recurrence; b_0 = 1 (total mass of the measure)."""
        raise NotImplementedError

    def evaluate(self, x, order: int) -> np.ndarray:
        """phi_0..phi_order at x: array (len(x), order + 1)."""
        return self._evaluate(x, order)[0]

    def evaluate_with_derivative(self, x, order: int) -> tuple[np.ndarray, np.ndarray]:
        """Values and first derivatives, both (len(x), order + 1)."""
        return self._evaluate(x, order, derivative=True)

    def _evaluate(self, x, order: int, derivative: bool = False):
        if order < 0:
            raise ValueError(f"order must be >= 0, got {order}")
        x = np.asarray(x, dtype=float).reshape(-1)
        a, b = self.recurrence(order + 1)
        sb = np.sqrt(b)
        out = np.empty((x.size, order + 1))
        dout = np.empty((x.size, order + 1)) if derivative else None
        out[:, 0] = 1.0
        prev, cur = np.zeros_like(x), out[:, 0]
        if derivative:
            dout[:, 0] = 0.0
            dprev, dcur = np.zeros_like(x), dout[:, 0]
        for n in range(order):
            back = sb[n] if n > 0 else 0.0
            nxt = ((x - a[n]) * cur - back * prev) / sb[n + 1]
            if derivative:
                dnxt = (cur + (x - a[n]) * dcur - back * dprev) / sb[n + 1]
                dout[:, n + 1] = dnxt
                dprev, dcur = dcur, dnxt
            out[:, n + 1] = nxt
            prev, cur = cur, nxt
        return out, dout

    def gauss(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """n-point Gauss rule of the germ measure: nodes ascending, weights summing to 1."""
        if n < 1:
            raise ValueError(f"a Gauss rule needs n >= 1 points, got {n}")
        a, b = self.recurrence(n)
        nodes = eigh_tridiagonal(a, np.sqrt(b[1:]), eigvals_only=True)
        # one Newton step on phi_n sharpens nodes lost to the eigen-solver's absolute accuracy
        vals, ders = self.evaluate_with_derivative(nodes, n)
        ok = ders[:, n] != 0
        nodes[ok] -= vals[ok, n] / ders[ok, n]
        phi = self.evaluate(nodes, n - 1)
        weights = 1.0 / np.sum(phi**2, axis=1)
        return nodes, weights / weights.sum()

    def roots(self, n: int) -> np.ndarray:
        """Roots of phi_n (the reference work's collocation points for order n - 1)."""
        return self.gauss(n)[0]


@dataclass(frozen=True)
class Legendre(Family):
    """Uniform measure on [-1, 1]: phi_n = sqrt(2n + 1) P_n."""

    name = "legendre"

    def recurrence(self, n):
        k = np.arange(n, dtype=float)
        b = k**2 / (4 * k**2 - 1)
        b[0] = 1.0
        return np.zeros(n), b


@dataclass(frozen=True)
class Hermite(Family):
    """Standard normal measure: phi_n = He_n / sqrt(n!) (probabilists' Hermite)."""

    name = "hermite"

    def recurrence(self, n):
        b = np.arange(n, dtype=float)
        b[0] = 1.0
        return np.zeros(n), b


@dataclass(frozen=True)
class Jacobi(Family):
    """Beta(alpha, beta) measure on [-1, 1], density ~ (1 - x)^(beta - 1) (1 + x)^(alpha - 1).

    alpha, beta are the Beta shape parameters (as for the germ); the classical Jacobi exponents are
    a = beta - 1 on (1 - x) and b = alpha - 1 on (1 + x). Jacobi(1, 1) is Legendre.
    """

    alpha: float = 1.0
    beta: float = 1.0
    name = "jacobi"

    def __post_init__(self):
        if not (self.alpha > 0 and self.beta > 0):
            raise ValueError(f"Jacobi needs alpha > 0 and beta > 0, got alpha={self.alpha}, beta={self.beta}")

    def recurrence(self, n):
        ea, eb = self.beta - 1.0, self.alpha - 1.0  # exponents of (1 - x) and (1 + x)
        a = np.empty(n)
        b = np.empty(n)
        b[0] = 1.0
        a[0] = (eb - ea) / (ea + eb + 2.0)
        if n > 1:
            k = np.arange(1, n, dtype=float)
            s = 2 * k + ea + eb
            a[1:] = (eb**2 - ea**2) / (s * (s + 2.0))
            num = 4 * k * (k + ea) * (k + eb) * (k + ea + eb)
            den = s**2 * (s + 1.0) * (s - 1.0)
            with np.errstate(invalid="ignore", divide="ignore"):
                b[1:] = num / den
            # k = 1: the general formula has 0/0 when ea + eb = -1; use the reduced form
            b[1] = 4 * (1 + ea) * (1 + eb) / ((2 + ea + eb) ** 2 * (3 + ea + eb))
        return a, b


@dataclass(frozen=True)
class Laguerre(Family):
    """Gamma(shape, 1) measure on [0, inf): generalized Laguerre L^(shape - 1), orthonormalised."""

    shape: float = 1.0
    name = "laguerre"

    def __post_init__(self):
        if not self.shape > 0:
            raise ValueError(f"Laguerre needs shape > 0, got {self.shape}")

    def recurrence(self, n):
        k = np.arange(n, dtype=float)
        b = k * (k + self.shape - 1.0)
        b[0] = 1.0
        return 2 * k + self.shape, b


def family_for_germ(germ) -> Family:
    """The orthonormal family of a fmuq.distributions.Germ."""
    if germ.family == "legendre":
        return Legendre()
    if germ.family == "hermite":
        return Hermite()
    if germ.family == "jacobi":
        return Jacobi(float(germ.params["alpha"]), float(germ.params["beta"]))
    if germ.family == "laguerre":
        return Laguerre(float(germ.params["shape"]))
    raise ValueError(f"no polynomial family for germ {germ.family!r}")
