"""Least-squares fit of the chaos coefficients, vectorised over every output and time step at once.

One SVD of the collocation matrix A = U S V^T serves all trailing dimensions: the coefficients are
V S^-1 U^T Y (the pseudo-inverse solution of the reference work, Eq. 2.23) and the hat matrix H = U U^T gives
the closed-form leave-one-out residuals e_i / (1 - H_ii) without refitting.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .designs import DesignError, matrix_rank


@dataclass
class Fit:
    """Result of fit(): coefficients (terms, ...), relative LOO error (...) and diagnostics."""

    coefficients: np.ndarray
    loo_error: np.ndarray
    condition: float
    n_used: int
    used: np.ndarray
    warnings: list[str] = field(default_factory=list)


def _relative_loo(loo_res: np.ndarray, values: np.ndarray) -> np.ndarray:
    """mean(LOO residual^2) / var(values), per column.

    A column whose values are constant (variance at round-off level) has LOO error 0 if its LOO residuals are
    at round-off level too (the constant term reproduces it exactly), and inf otherwise.
    """
    num = np.mean(loo_res**2, axis=0)
    var = np.var(values, axis=0)
    scale = np.max(np.abs(values), axis=0)
    tol = (values.shape[0] * np.finfo(float).eps * scale) ** 2
    flat = var <= tol
    with np.errstate(divide="ignore", invalid="ignore"):
        out = num / np.where(flat, 1.0, var)
    out = np.where(flat, np.where(num <= tol, 0.0, np.inf), out)
    return np.where(np.isnan(num), np.nan, out)


def fit(A: np.ndarray, values: np.ndarray, mask: np.ndarray | None = None, *,
        min_oversampling: float = 1.5, max_condition: float = 1e8) -> Fit:
    """Fit coefficients (terms, ...) to values (runs, ...) on the runs selected by mask (default: all).

    Runs with any non-finite value are left out (with a warning). Raises DesignError when the used rows of A
    are rank deficient; warns (Fit.warnings) when a subset leaves fewer than min_oversampling * terms runs, or
    the used design is ill-conditioned (condition > max_condition, or > 10x that of the full design).
    """
    A = np.asarray(A, dtype=float)
    values = np.asarray(values, dtype=float)
    if A.ndim != 2:
        raise ValueError(f"A must be 2-D (runs, terms), got shape {A.shape}")
    runs, terms = A.shape
    if values.shape[:1] != (runs,):
        raise ValueError(f"values must have shape ({runs}, ...) to match A, got {values.shape}")
    trailing = values.shape[1:]
    Y = values.reshape(runs, -1)
    warnings: list[str] = []

    used = np.ones(runs, bool) if mask is None else np.asarray(mask, dtype=bool).reshape(-1)
    if used.shape != (runs,):
        raise ValueError(f"mask must have shape ({runs},), got {np.shape(mask)}")
    finite = np.isfinite(Y).all(axis=1)
    dropped = used & ~finite
    if dropped.any():
        warnings.append(f"{int(dropped.sum())} run(s) with non-finite values left out of the fit")
    used = used & finite
    n_used = int(used.sum())
    if n_used < terms:
        raise DesignError(f"only {n_used} usable run(s) for {terms} terms: cannot fit (need >= {terms})")

    Au, Yu = A[used], Y[used]
    U, s, Vt = np.linalg.svd(Au, full_matrices=False)
    rank = matrix_rank(s, Au.shape)
    if rank < terms:
        raise DesignError(
            f"collocation matrix of the {n_used} used run(s) is rank deficient: rank {rank} < {terms} terms")
    condition = float(s[0] / s[-1])

    UtY = U.T @ Yu
    coeffs = Vt.T @ (UtY / s[:, None])
    resid = Yu - U @ UtY
    lever = 1.0 - np.sum(U**2, axis=1)
    if (lever <= 1e-10).any():
        warnings.append(f"LOO error undefined: {n_used} run(s) for {terms} terms leaves no redundancy")
        loo = np.full(Y.shape[1], np.nan)
    else:
        loo = _relative_loo(resid / lever[:, None], Yu)

    subset = n_used < runs
    if subset and n_used < min_oversampling * terms:
        warnings.append(
            f"fit on {n_used} of {runs} runs for {terms} terms (oversampling {n_used / terms:.2f} < "
            f"{min_oversampling:g}): coefficients are poorly determined")
    if condition > max_condition:
        warnings.append(f"ill-conditioned design: condition number {condition:.3g} > {max_condition:.3g}")
    elif subset:
        full = np.linalg.svd(A, compute_uv=False)
        full_cond = float(full[0] / full[-1]) if full[-1] > 0 else np.inf
        if condition > 10 * full_cond:
            warnings.append(
                f"fit on {n_used} of {runs} runs is ill-conditioned: condition {condition:.3g} vs "
                f"{full_cond:.3g} for the full design")

    return Fit(coeffs.reshape((terms,) + trailing), loo.reshape(trailing), condition, n_used, used,
               warnings)
