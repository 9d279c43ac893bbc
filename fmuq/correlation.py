"""Correlated uncertain quantities: the Nataf transform (a Gaussian copula) from independent standard normals.

Given marginals X_1..X_k and a target correlation matrix (Pearson, or Spearman rank), the Nataf model is

    z = L u,  u ~ N(0, I) independent,  L L^T = R0  (Cholesky, lower),   x_i = F_i^-1(Phi(z_i))

with R0 the correlation of the normal-space variables z. For Spearman ranks R0 follows in closed form,
rho0 = 2 sin(pi rho_S / 6) (the rank correlation of a bivariate normal, whatever the marginals). For Pearson
it solves the Nataf integral equation rho_ij = E[(X_i - m_i)(X_j - m_j)] / (s_i s_j) under corr(z_i, z_j) =
rho0 (2-D Gauss-Hermite quadrature, then Brent's method on rho0); two normal marginals need no solve. The
chaos germs of correlated quantities are the independent u (Hermite), so Sobol indices computed from the
chaos coefficients are those of the independent germs u_1..u_k in the Cholesky order: u_1 drives z_1 alone,
u_2 the part of z_2 not explained by z_1, and so on. They are not Sobol indices of the dependent inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import optimize, stats

KINDS = ("pearson", "spearman")


class CorrelationError(ValueError):
    """A correlation matrix that is not a valid correlation, or not realisable for its marginals (one line)."""


def check_matrix(matrix, names: Sequence[str], where: str = "correlation") -> np.ndarray:
    """The matrix as a float array; CorrelationError unless square k x k, symmetric, unit diagonal, in [-1, 1]."""
    try:
        R = np.array(matrix, dtype=float)
    except (TypeError, ValueError):
        raise CorrelationError(f"{where}: matrix must be a list of rows of numbers") from None
    k = len(names)
    if R.shape != (k, k):
        raise CorrelationError(f"{where}: matrix must be {k} x {k} for names {list(names)}, got shape "
                               f"{'x'.join(map(str, R.shape))}")
    if not np.all(np.isfinite(R)):
        raise CorrelationError(f"{where}: matrix entries must be finite numbers")
    if len(set(names)) != k:
        raise CorrelationError(f"{where}: names must be distinct, got {list(names)}")
    bad = np.argwhere(np.abs(R - R.T) > 1e-12)
    if len(bad):
        i, j = bad[0]
        raise CorrelationError(f"{where}: matrix is not symmetric: [{names[i]}, {names[j]}] = {R[i, j]:g} but "
                               f"[{names[j]}, {names[i]}] = {R[j, i]:g}")
    diag = np.flatnonzero(np.abs(np.diag(R) - 1) > 1e-12)
    if len(diag):
        raise CorrelationError(f"{where}: diagonal must be 1, got {R[diag[0], diag[0]]:g} for {names[diag[0]]}")
    out = np.argwhere(np.abs(R) > 1)
    if len(out):
        i, j = out[0]
        raise CorrelationError(f"{where}: entries must be in [-1, 1], got {R[i, j]:g} for {names[i]}/{names[j]}")
    return R


_NODES, _WEIGHTS = np.polynomial.hermite_e.hermegauss(48)
_WEIGHTS = _WEIGHTS / _WEIGHTS.sum()


def _pearson_of_normal(f_i, f_j, rho0: float) -> float:
    """Pearson correlation of (f_i(z_i), f_j(z_j)) for standard normals with corr rho0 (Gauss-Hermite)."""
    z1 = _NODES[:, None]
    z2 = rho0 * _NODES[:, None] + np.sqrt(max(0.0, 1 - rho0**2)) * _NODES[None, :]
    w = _WEIGHTS[:, None] * _WEIGHTS[None, :]
    a = np.broadcast_to(f_i(z1), z2.shape)
    b = f_j(z2)
    ma, mb = np.sum(w * a), np.sum(w * b)
    cov = np.sum(w * (a - ma) * (b - mb))
    return float(cov / np.sqrt(np.sum(w * (a - ma) ** 2) * np.sum(w * (b - mb) ** 2)))


def normal_space(marginal):
    """x = F^-1(Phi(z)) of one marginal (exact maps for normal / lognormal, whose germ is already normal)."""
    kind = getattr(marginal, "_kind", "iso")
    if marginal.germ.family == "hermite" and kind in ("affine", "log"):
        return marginal.to_physical
    return lambda z: marginal.ppf(np.clip(stats.norm.cdf(z), 1e-16, 1 - 1e-16))


def nataf_correlation(rho: float, marginal_i, marginal_j, names: tuple[str, str] = ("x_i", "x_j")) -> float:
    """The normal-space correlation rho0 whose Nataf image has Pearson correlation rho."""
    if rho == 0:
        return 0.0
    if all(m.germ.family == "hermite" and getattr(m, "_kind", "") == "affine" for m in (marginal_i, marginal_j)):
        return float(rho)
    f_i, f_j = normal_space(marginal_i), normal_space(marginal_j)
    lo, hi = _pearson_of_normal(f_i, f_j, -0.9999), _pearson_of_normal(f_i, f_j, 0.9999)
    if not lo <= rho <= hi:
        raise CorrelationError(f"correlation: Pearson {rho:g} between {names[0]} and {names[1]} is not reachable "
                               f"for their marginals (attainable [{lo:.3g}, {hi:.3g}])")
    return float(optimize.brentq(lambda r: _pearson_of_normal(f_i, f_j, r) - rho, -0.9999, 0.9999, xtol=1e-12))


@dataclass
class Nataf:
    """The Nataf transform of k correlated marginals: independent normals u (n, k) -> physical x (n, k)."""

    names: list[str]
    marginals: list
    kind: str
    target: np.ndarray             # the matrix as given
    normal: np.ndarray             # R0, the correlation of z
    cholesky: np.ndarray           # L, R0 = L L^T

    def correlated_normals(self, u) -> np.ndarray:
        """z = L u per row: (n, k) or (k,)."""
        u = np.asarray(u, float)
        return u @ self.cholesky.T

    def to_physical(self, u) -> np.ndarray:
        """x_i = F_i^-1(Phi(z_i)) with z = L u; u (n, k) or (k,) independent standard normals."""
        z = np.atleast_2d(self.correlated_normals(u))
        x = np.column_stack([normal_space(m)(z[:, i]) for i, m in enumerate(self.marginals)])
        return x.reshape(np.shape(u))

    def sample(self, n: int, rng=None) -> np.ndarray:
        return self.to_physical(np.random.default_rng(rng).standard_normal((n, len(self.names))))

    @property
    def sobol_note(self) -> str:
        return (f"inputs {', '.join(self.names)} are correlated ({self.kind}, Nataf / Gaussian copula): their "
                f"Sobol indices are those of the independent germs in the Cholesky order {' -> '.join(self.names)}"
                f" (the first carries its own and shared variance, each later one only what is not explained by "
                f"the earlier ones); Sobol indices of dependent inputs are not defined")


def make_nataf(names: Sequence[str], marginals: Sequence, matrix, kind: str = "pearson",
               where: str = "correlation") -> Nataf:
    """Validate the matrix, solve for the normal-space correlation, factor it; CorrelationError (one line)."""
    if kind not in KINDS:
        raise CorrelationError(f"{where}: kind must be one of {', '.join(KINDS)}, got {kind!r}")
    names = list(names)
    R = check_matrix(matrix, names, where)
    if len(marginals) != len(names):
        raise CorrelationError(f"{where}: {len(names)} names but {len(marginals)} marginals")
    R0 = np.eye(len(names))
    for i in range(len(names)):
        for j in range(i):
            if kind == "spearman":
                r0 = 2 * np.sin(np.pi * R[i, j] / 6)
            else:
                r0 = nataf_correlation(R[i, j], marginals[i], marginals[j], (names[i], names[j]))
            R0[i, j] = R0[j, i] = r0
    try:
        L = np.linalg.cholesky(R0)
    except np.linalg.LinAlgError:
        smallest = float(np.linalg.eigvalsh(R0)[0])
        raise CorrelationError(f"{where}: matrix is not positive definite after the Nataf correction (smallest "
                               f"eigenvalue {smallest:.3g}); weaken the correlations") from None
    if np.min(np.diag(L)) < 1e-8:
        raise CorrelationError(f"{where}: matrix is singular (a quantity is a function of the others)")
    return Nataf(names, list(marginals), kind, R, R0, L)
