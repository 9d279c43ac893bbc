"""Karhunen-Loeve expansion of a unit-variance stationary Gaussian process on a time grid.

An uncertain input table u(t) = mean(t) + std(t) * Z(t) needs a standard process Z with Var Z(t) = 1 and a
correlation kernel k(t - s). The KL expansion writes it with a few independent N(0, 1) germ variables:

    Z(t) = sum_k sqrt(lambda_k) * phi_k(t) * xi_k,      int k(t, s) phi_k(s) ds = lambda_k phi_k(t)

The integral operator is discretised by the Nystrom method with trapezoid weights w on the (possibly
non-uniform) grid: C W phi = lambda phi. Symmetrised as B = W^1/2 C W^1/2 (so eigh applies); phi = W^-1/2 u,
normalised so that sum_i w_i phi_k(t_i)^2 = 1 (the discrete L2[0, T] norm). Since trace(C W) = T for a unit
variance kernel, sum(lambda) / T is the fraction of the process variance kept by the truncation.

Only numpy and scipy: fmuq never imports fmus/.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy import linalg
from scipy.sparse.linalg import LinearOperator, eigsh

__all__ = ["KERNELS", "kernel_function", "trapezoid_weights", "kl_modes", "realise", "captured_variance",
           "pointwise_variance"]


def _exponential(tau: np.ndarray, ell: float) -> np.ndarray:
    """exp(-|tau| / ell): Ornstein-Uhlenbeck; ell is the integral correlation time."""
    return np.exp(-np.abs(tau) / ell)


def _squared_exponential(tau: np.ndarray, ell: float) -> np.ndarray:
    """exp(-tau^2 / (2 ell^2)): smooth (infinitely differentiable) realisations."""
    return np.exp(-0.5 * (tau / ell) ** 2)


KERNELS: dict[str, Callable[[np.ndarray, float], np.ndarray]] = {
    "exponential": _exponential,
    "squared_exponential": _squared_exponential,
}

# Above this many (supported) grid points the top modes come from Lanczos (eigsh) instead of a dense eigh: a
# dense eigendecomposition of a 5000-point grid costs tens of seconds, Lanczos well under one. On a uniform grid
# the matrix is Toeplitz and its products come from FFTs (no n x n matrix: 10^4 points need 800 MB dense);
# a non-uniform grid beyond _MATRIX_LIMIT points is refused rather than filling the memory.
_DENSE_LIMIT = 1500
_MATRIX_LIMIT = 8000


def kernel_function(kernel: str) -> Callable[[np.ndarray, float], np.ndarray]:
    """The correlation function k(tau, correlation_time) of a kernel name; ValueError listing valid ones."""
    try:
        return KERNELS[kernel]
    except (KeyError, TypeError):
        raise ValueError(f"unknown KL kernel {kernel!r}; valid kernels: {', '.join(sorted(KERNELS))}") from None


def _check_times(times) -> np.ndarray:
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"KL times must be a 1-D grid of at least 2 points, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("KL times must be finite")
    if np.any(np.diff(t) <= 0.0):
        raise ValueError("KL times must be strictly increasing (monotonic, no repeated points)")
    return t


def trapezoid_weights(times) -> np.ndarray:
    """Quadrature weights of the trapezoid rule on a possibly non-uniform grid (they sum to T)."""
    t = _check_times(times)
    dt = np.diff(t)
    w = np.zeros_like(t)
    w[:-1] += 0.5 * dt
    w[1:] += 0.5 * dt
    return w


def _fix_signs(modes: np.ndarray) -> np.ndarray:
    """Make each mode's first clearly non-zero value positive, so results do not depend on the LAPACK build.

    'Clearly' = larger than 1e-3 of the mode's largest magnitude: a near-zero first value (e.g. an odd mode at a
    symmetry point) could flip with rounding, a 1e-3 fraction cannot.
    """
    out = modes.copy()
    for k in range(out.shape[1]):
        col = out[:, k]
        big = np.flatnonzero(np.abs(col) > 1e-3 * np.max(np.abs(col)))
        if big.size and col[big[0]] < 0.0:
            out[:, k] = -col
    return out


def _toeplitz_operator(t: np.ndarray, k, ell: float, scale: np.ndarray) -> LinearOperator:
    """v -> D T D v with T_ij = k(t_i - t_j) on a uniform grid, by circulant embedding and FFTs."""
    n = t.size
    col = k(t - t[0], ell)
    circ = np.fft.rfft(np.concatenate([col, col[-2:0:-1]]))
    size = 2 * n - 2

    def matvec(v: np.ndarray) -> np.ndarray:
        x = np.zeros(size)
        x[:n] = scale * np.ravel(v)
        return scale * np.fft.irfft(circ * np.fft.rfft(x), size)[:n]

    return LinearOperator((n, n), matvec=matvec, dtype=float)


def kl_modes(times, kernel: str = "exponential", correlation_time: float = 1.0, n_modes: int = 5,
             std=None) -> tuple[np.ndarray, np.ndarray]:
    """The n_modes largest KL eigenpairs of a unit-variance stationary kernel on the grid `times`.

    Returns (eigenvalues (m,), modes (n_times, m)), eigenvalues in decreasing order (units of time: they sum
    to at most T = times[-1] - times[0]), modes normalised to unit discrete L2 norm with trapezoid weights and
    sign-fixed (first clearly non-zero value positive).

    std (n_times,), optional: expand the input perturbation std(t) Z(t) instead of Z, i.e. the covariance
    std(t) std(s) k(t - s). This is the optimal m-term expansion of an input table u = mean + std Z: the modes
    concentrate where the input scatters (a table of short impacts wastes no modes on the quiet time between
    them). The returned modes are those of std*Z divided by std (zero where std = 0), so u = mean +
    std * realise(eigenvalues, modes, xi) still holds; they are orthonormal with the weights w std^2.
    """
    t = _check_times(times)
    k = kernel_function(kernel)
    if isinstance(correlation_time, bool) or not np.isfinite(correlation_time) or correlation_time <= 0.0:
        raise ValueError(f"KL correlation_time must be a finite number > 0, got {correlation_time!r}")
    ell = float(correlation_time)
    sigma = _check_std(std, t)
    support = np.flatnonzero(sigma > 0.0)
    n = support.size
    if isinstance(n_modes, bool) or int(n_modes) != n_modes or not 1 <= n_modes <= n:
        where = "grid points" if std is None else "grid points with std > 0"
        raise ValueError(f"KL n_modes must be an integer in [1, {n}] (the number of {where}), got {n_modes!r}")
    m = int(n_modes)

    ts = t[support]
    scale = np.sqrt(trapezoid_weights(t)[support]) * sigma[support]
    contiguous = support[-1] - support[0] == n - 1
    uniform = contiguous and n > 2 and np.ptp(np.diff(ts)) <= 1e-9 * (ts[-1] - ts[0])
    if n <= _DENSE_LIMIT or m >= n // 4:
        if n > _MATRIX_LIMIT:
            raise ValueError(f"KL of {m} modes on {n} points needs a dense {n} x {n} matrix; use fewer modes")
        b = k(ts[:, None] - ts[None, :], ell) * scale[:, None] * scale[None, :]
        vals, vecs = linalg.eigh(b, subset_by_index=[n - m, n - 1])
    else:
        if uniform:
            op = _toeplitz_operator(ts, k, ell, scale)
        elif n <= _MATRIX_LIMIT:
            b = k(ts[:, None] - ts[None, :], ell) * scale[:, None] * scale[None, :]
            op = LinearOperator((n, n), matvec=lambda v: b @ v, dtype=float)
        else:
            raise ValueError(f"KL on a non-uniform grid of {n} points needs a dense {n} x {n} matrix; "
                             f"use a uniform grid or at most {_MATRIX_LIMIT} points")
        vals, vecs = eigsh(op, k=m, which="LA", tol=1e-12,
                           v0=np.ones(n) / np.sqrt(n))  # fixed start vector: reproducible
    order = np.argsort(vals)[::-1]
    vals, vecs = vals[order], vecs[:, order]
    # Round-off can make the smallest eigenvalues of a (positive semi-definite) kernel matrix slightly negative.
    vals = np.clip(vals, 0.0, None)
    modes = np.zeros((t.size, m))
    modes[support] = _fix_signs(vecs / scale[:, None])
    return vals, modes


def _check_std(std, t: np.ndarray) -> np.ndarray:
    if std is None:
        return np.ones_like(t)
    s = np.asarray(std, dtype=float)
    if s.shape != t.shape:
        raise ValueError(f"KL std must have one value per time point {t.shape}, got {s.shape}")
    if not np.all(np.isfinite(s)) or np.any(s < 0.0):
        raise ValueError("KL std must be finite and >= 0")
    if not np.any(s > 0.0):
        raise ValueError("KL std is zero everywhere: nothing to expand")
    return s


def realise(eigenvalues, modes, xi, rescale: bool = False) -> np.ndarray:
    """Z(t) = sum_k sqrt(lambda_k) phi_k(t) xi_k for one germ vector (m,) -> (n_times,) or many (runs, m) ->
    (runs, n_times).

    The truncated expansion has Var Z(t) = sum_k lambda_k phi_k(t)^2 <= 1 (see pointwise_variance). With
    rescale=True each time point is divided by its standard deviation so the marginal variance is exactly 1
    (the table's std is kept) while the correlation is the truncated one; the default keeps the plain KL.
    """
    lam = np.asarray(eigenvalues, dtype=float)
    phi = np.asarray(modes, dtype=float)
    if lam.ndim != 1 or phi.ndim != 2 or phi.shape[1] != lam.size:
        raise ValueError(f"KL eigenvalues (m,) and modes (n_times, m) do not match: {lam.shape} vs {phi.shape}")
    if np.any(lam < 0.0):
        raise ValueError("KL eigenvalues must be >= 0")
    x = np.asarray(xi, dtype=float)
    if x.shape[-1:] != (lam.size,) or x.ndim > 2:
        raise ValueError(f"KL germ xi must have shape ({lam.size},) or (runs, {lam.size}), got {x.shape}")
    scaled = phi * np.sqrt(lam)[None, :]
    if rescale:
        sd = np.sqrt(np.sum(scaled**2, axis=1))
        scaled = scaled / np.where(sd > 0.0, sd, 1.0)[:, None]
    return x @ scaled.T


def pointwise_variance(eigenvalues, modes) -> np.ndarray:
    """Var Z(t_i) = sum_k lambda_k phi_k(t_i)^2 of the truncated expansion (1 for the full expansion)."""
    lam = np.asarray(eigenvalues, dtype=float)
    phi = np.asarray(modes, dtype=float)
    return np.sum(lam[None, :] * phi**2, axis=1)


def captured_variance(eigenvalues, times, std=None) -> float:
    """Fraction of the process variance integrated over the grid kept by the m modes: sum(lambda) / T, or
    sum(lambda) / int std^2 dt for the modes of std * Z (kl_modes with std)."""
    t = _check_times(times)
    total = float(np.sum(trapezoid_weights(t) * _check_std(std, t) ** 2))
    return float(np.sum(np.asarray(eigenvalues, dtype=float)) / total)
