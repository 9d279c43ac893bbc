"""Sparse polynomial chaos: least-angle regression (LARS) and orthogonal matching pursuit (OMP) paths over a
large candidate basis, the model on each path chosen by the corrected leave-one-out error.

Blatman & Sudret (J. Comput. Phys. 230, 2011), "hybrid LARS": the path only orders the candidate terms;
every prefix of the path is refitted by ordinary least squares and scored by its leave-one-out error times
the correction factor

    T(P, N) = N / (N - P) * (1 + tr((A^T A / N)^-1) / N)          (P terms incl. the constant, N runs)

which penalises supports that use up the design. Path, OLS refits and LOO errors share one incremental
Gram-Schmidt factorisation A_S = Q R, so scoring a whole path costs O(N^2 k) after the path itself.

Constant term: always in the model (row 0). The path works on the centred response and the centred,
unit-norm candidate columns, as LARS is defined (Efron et al., Ann. Statist. 2004).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SOLVERS = ("lars", "omp")


@dataclass
class PathScore:
    """One path scored: the ordered candidate columns, and the corrected LOO error of each prefix."""

    order: np.ndarray        # candidate column indices in the order the path activated them
    errors: np.ndarray       # (len(order) + 1,) corrected relative LOO of prefix k (k = 0: constant only)
    best: int                # prefix length with the smallest error

    @property
    def support(self) -> np.ndarray:
        return self.order[:self.best]


def _standardise(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centred unit-norm columns; columns constant over the design get norm 0 and are never picked."""
    Xc = X - X.mean(axis=0)
    norms = np.linalg.norm(Xc, axis=0)
    usable = norms > 1e-12 * max(1.0, float(norms.max(initial=0.0)))
    return np.where(usable, Xc / np.where(usable, norms, 1.0), 0.0), usable


def lars_path(X: np.ndarray, y: np.ndarray, max_steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Least-angle regression (no lasso drops) of y on the columns of X as given (no centring here).

    Returns (order, coefs): order (k,) the columns in activation order, coefs (k + 1, p) the LARS
    coefficients at the start of each step and at the end (row 0 = zeros), as sklearn's lars_path(method="lar").
    The Gram matrix of the active columns is kept as a Cholesky factor grown one row per step, and the
    correlations are updated (c -= gamma a), so a step costs one product X^T u and O(n k) besides.
    """
    from scipy.linalg import solve_triangular
    X = np.asarray(X, float)
    y = np.asarray(y, float).reshape(-1)
    n, p = X.shape
    steps = min(p, n - 1 if max_steps is None else max_steps, n)
    beta = np.zeros(p)
    coefs = [beta.copy()]
    active: list[int] = []
    inactive = np.ones(p, bool)
    XA = np.empty((n, steps))
    L = np.zeros((steps, steps))
    c = X.T @ y
    tiny = 1e-12 * max(1.0, float(np.abs(c).max(initial=0.0)))

    def enter(j: int) -> bool:
        k = len(active)
        x = X[:, j]
        row = solve_triangular(L[:k, :k], XA[:, :k].T @ x, lower=True) if k else np.zeros(0)
        d = float(x @ x - row @ row)
        if d <= 1e-12 * max(1.0, float(x @ x)):
            return False                      # in the span of the active columns
        L[k, :k], L[k, k] = row, np.sqrt(d)
        XA[:, k] = x
        active.append(j)
        inactive[j] = False
        return True

    j = int(np.argmax(np.abs(c))) if p else 0
    if p == 0 or np.abs(c[j]) <= tiny or not enter(j):
        return np.zeros(0, int), np.array(coefs)
    while True:
        k = len(active)
        C = float(np.abs(c[active]).max())
        if C <= tiny:
            break
        s = np.sign(c[active])
        g = solve_triangular(L[:k, :k].T, solve_triangular(L[:k, :k], s, lower=True), lower=False)
        total = float(s @ g)                  # 1^T (S G S)^-1 1 with S = diag(s)
        if not np.isfinite(total) or total <= 0:
            break
        AA = 1.0 / np.sqrt(total)
        w = AA * g                            # beta_A moves along w = S (S G S)^-1 1 AA
        u = XA[:, :k] @ w
        a = X.T @ u
        gamma, nxt = C / AA, -1
        if k < steps and inactive.any():
            with np.errstate(divide="ignore", invalid="ignore"):
                cand = np.column_stack([(C - c) / (AA - a), (C + c) / (AA + a)])
            cand = np.where(inactive[:, None] & (cand > 1e-14 * gamma), cand, np.inf)
            best = np.min(cand, axis=1)
            j = int(np.argmin(best))
            if np.isfinite(best[j]) and best[j] < gamma:
                gamma, nxt = float(best[j]), j
        beta[active] += gamma * w
        c = c - gamma * a
        coefs.append(beta.copy())
        if nxt < 0 or not enter(nxt):
            break
    return np.array(active, int), np.array(coefs)


class _GramSchmidt:
    """A_S = Q R grown one column at a time, with the LOO quantities of the OLS refit on A_S."""

    def __init__(self, n: int, capacity: int):
        self.Q = np.empty((n, capacity))
        self.Rinv = np.zeros((capacity, capacity))
        self.k = 0
        self.lever = np.zeros(n)      # diagonal of the hat matrix Q Q^T
        self.trace = 0.0              # tr((A^T A)^-1) = ||R^-1||_F^2

    def add(self, a: np.ndarray) -> bool:
        """Append column a; False (and nothing changes) if it is numerically in the span already."""
        k = self.k
        r = self.Q[:, :k].T @ a
        v = a - self.Q[:, :k] @ r
        r2 = self.Q[:, :k].T @ v          # re-orthogonalise once (classical Gram-Schmidt twice is stable)
        v -= self.Q[:, :k] @ r2
        r += r2
        rho = float(np.linalg.norm(v))
        if rho <= 1e-10 * max(1.0, float(np.linalg.norm(a))):
            return False
        self.Q[:, k] = v / rho
        top = -self.Rinv[:k, :k] @ r / rho
        self.Rinv[:k, k] = top
        self.Rinv[k, k] = 1.0 / rho
        self.trace += float(top @ top) + 1.0 / rho**2
        self.lever += self.Q[:, k] ** 2
        self.k = k + 1
        return True


def correction_factor(n: int, terms: int, trace: float) -> float:
    """T(P, N) = N/(N-P) (1 + tr((A^T A / N)^-1)/N) = N/(N-P) (1 + tr((A^T A)^-1)); inf when P >= N."""
    if terms >= n:
        return np.inf
    return n / (n - terms) * (1.0 + trace)


def _loo(gs: _GramSchmidt, residual: np.ndarray, variance: float, n: int) -> float:
    """Corrected relative LOO error of the current OLS refit (residual: its (n, m) residuals)."""
    lever = 1.0 - gs.lever
    if (lever <= 1e-10).any():
        return np.inf
    loo = np.sum((residual / lever[:, None]) ** 2) / n
    return loo / variance * correction_factor(n, gs.k, gs.trace)


def _total_variance(Y: np.ndarray) -> float:
    var = float(np.sum(np.var(Y, axis=0)))
    scale = float(np.max(np.abs(Y), initial=0.0))
    return var if var > (Y.shape[0] * np.finfo(float).eps * scale) ** 2 * Y.shape[1] else 0.0


def score_path(A: np.ndarray, Y: np.ndarray, order: np.ndarray, max_terms: int | None = None,
               early_stop: float = 0.1) -> PathScore:
    """Corrected LOO error of the OLS refit on every prefix of `order` (columns of the candidate matrix A).

    A's column 0 must be the constant term (always in). Y (n,) or (n, m): the error is aggregated over the m
    columns as sum of mean squared LOO residuals / sum of variances. Columns dependent on earlier ones are
    skipped (they would not change the refit). The path is abandoned once the error has not improved for
    early_stop * (N - 1) steps (UQLab's early stop): far along the path the support has been chosen to fit
    the very runs the LOO leaves out, and its LOO error is biased low (an OMP path reaching N - 1 terms
    interpolates the design and looks perfect).
    """
    A = np.asarray(A, float)
    Y = np.asarray(Y, float).reshape(A.shape[0], -1)
    n = A.shape[0]
    limit = min(n - 1, len(order) + 1 if max_terms is None else max_terms)
    gs = _GramSchmidt(n, limit)
    gs.add(A[:, 0])
    residual = Y - gs.Q[:, :1] @ (gs.Q[:, :1].T @ Y)
    variance = _total_variance(Y)
    kept: list[int] = []
    errors = [0.0 if variance == 0 else _loo(gs, residual, variance, n)]
    patience = max(2, int(np.ceil(early_stop * (n - 1))))
    if variance > 0:
        for j in order:
            if gs.k >= limit or len(errors) - 1 - int(np.argmin(errors)) >= patience:
                break
            if j == 0 or not gs.add(A[:, j]):
                continue
            q = gs.Q[:, gs.k - 1:gs.k]
            residual = residual - q @ (q.T @ residual)
            kept.append(int(j))
            errors.append(_loo(gs, residual, variance, n))
    errors_arr = np.array(errors)
    return PathScore(np.array(kept, int), errors_arr, int(np.argmin(errors_arr)))


def omp_order(A: np.ndarray, y: np.ndarray, max_terms: int | None = None) -> np.ndarray:
    """Orthogonal matching pursuit: repeatedly take the candidate most correlated with the OLS residual."""
    A = np.asarray(A, float)
    n = A.shape[0]
    X, usable = _standardise(A)
    limit = min(n - 1, A.shape[1], max_support(n) if max_terms is None else max_terms)
    gs = _GramSchmidt(n, limit)
    gs.add(A[:, 0])
    r = np.asarray(y, float).reshape(-1) - gs.Q[:, 0] * (gs.Q[:, 0] @ y)
    free = usable.copy()
    free[0] = False
    order: list[int] = []
    while gs.k < limit and free.any():
        c = np.where(free, np.abs(X.T @ r), -1.0)
        j = int(np.argmax(c))
        free[j] = False
        if c[j] <= 1e-14 * max(1.0, float(np.linalg.norm(y))):
            break                         # the residual is exhausted
        if not gs.add(A[:, j]):
            continue
        q = gs.Q[:, gs.k - 1]
        r = r - q * (q @ r)
        order.append(j)
    return np.array(order, int)


def path_order(A: np.ndarray, y: np.ndarray, solver: str = "lars") -> np.ndarray:
    """Candidate columns of A (column 0 = constant, excluded) in the order the solver's path activates them."""
    if solver not in SOLVERS:
        raise ValueError(f"unknown sparse solver {solver!r}; valid: {', '.join(SOLVERS)}")
    A = np.asarray(A, float)
    y = np.asarray(y, float).reshape(-1)
    if solver == "omp":
        return omp_order(A, y)
    X, usable = _standardise(A)
    X[:, 0] = 0.0
    X[:, ~usable] = 0.0
    order, _ = lars_path(X, y - y.mean(), max_steps=max_support(A.shape[0]))
    return order


def max_support(n: int) -> int:
    """Largest support scored on a path of n runs: n // 2 terms (incl. the constant).

    Beyond that, a support the path chose to fit these very runs has a LOO error biased far below its true
    error (an OMP path near n - 1 terms interpolates the design: LOO 1e-6, validation 5e-2 on the borehole).
    """
    return max(2, n // 2)


def best_support(A: np.ndarray, y: np.ndarray, solver: str = "lars") -> PathScore:
    """The path of one response y (n,) and its best prefix by corrected LOO (at most max_support(n) terms)."""
    return score_path(A, y, path_order(A, y, solver), max_terms=max_support(A.shape[0]))
