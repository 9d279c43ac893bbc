"""Least-squares fit of the chaos coefficients, vectorised over every output and time step at once.

One SVD of the collocation matrix A = U S V^T serves all trailing dimensions: the coefficients are
V S^-1 U^T Y (the pseudo-inverse solution of the reference work, Eq. 2.23) and the hat matrix H = U U^T gives
the closed-form leave-one-out residuals e_i / (1 - H_ii) without refitting.

Repeated nodes (the same germ point run twice, or two points closer than NEAR_DUPLICATE of the design's
extent) would make that LOO meaningless: leaving one copy out, the other still pins the fit there. Such
nodes form a group and are left out together (leave-one-group-out, e_G = (I - H_GG)^-1 r_G), and every
count that judges the design (terms, oversampling) counts distinct nodes, not rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .designs import DesignError, matrix_rank
from .statistics import roundoff_variance

NEAR_DUPLICATE = 1e-6
"""Nodes closer than this fraction of the design's extent (per germ dimension, max-norm) count as one."""


@dataclass
class Fit:
    """Result of fit(): coefficients (terms, ...), relative LOO error (...) and diagnostics.

    n_distinct: distinct nodes among the used runs; groups: (runs,) group label of each run (-1 unused),
    equal labels = repeated nodes; flat: (...) True where the output's variance is round-off (LOO 0 there).
    """

    coefficients: np.ndarray
    loo_error: np.ndarray
    condition: float
    n_used: int
    used: np.ndarray
    warnings: list[str] = field(default_factory=list)
    n_distinct: int = 0
    groups: np.ndarray | None = None
    flat: np.ndarray | None = None
    kinds: list[str] = field(default_factory=list)   # per warning: survivors | duplicate_nodes | loo | design


def node_groups(nodes: np.ndarray, tol: float = NEAR_DUPLICATE) -> np.ndarray:
    """Group labels (n,) joining nodes within tol x the design's extent of each other (max-norm)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    X = np.asarray(nodes, dtype=float).reshape(len(nodes), -1)
    n = X.shape[0]
    if n == 0:
        return np.zeros(0, int)
    extent = np.ptp(X, axis=0)
    extent = np.where(extent > 0, extent, 1.0)
    pairs = cKDTree(X / extent).query_pairs(tol, p=np.inf, output_type="ndarray")
    if len(pairs) == 0:
        return np.arange(n)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _relative_loo(loo_res: np.ndarray, values: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """mean(LOO residual^2) / var(values) per column; 0 where the values are constant to round-off."""
    num = np.mean(loo_res**2, axis=0)
    var = np.var(values, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = num / np.where(flat, 1.0, var)
    out = np.where(flat, 0.0, out)
    return np.where(np.isnan(num), np.nan, out)


def _loo_residuals(U: np.ndarray, resid: np.ndarray, labels: np.ndarray) -> np.ndarray | None:
    """Leave-one-group-out residuals (runs, m): r_i / (1 - h_ii) for single nodes, (I - H_GG)^-1 r_G for a
    group; None when leaving some group out makes the design rank deficient (LOO undefined)."""
    lever = 1.0 - np.sum(U**2, axis=1)
    out = np.empty_like(resid)
    _, inverse, sizes = np.unique(labels, return_inverse=True, return_counts=True)
    single = sizes[inverse] == 1
    if (lever[single] <= 1e-10).any():
        return None
    out[single] = resid[single] / lever[single, None]
    members: dict[int, list[int]] = {}
    for i in np.flatnonzero(~single):
        members.setdefault(int(inverse[i]), []).append(int(i))
    by_size: dict[int, list[list[int]]] = {}
    for rows in members.values():
        by_size.setdefault(len(rows), []).append(rows)
    for size, groups in by_size.items():
        idx = np.array(groups)                                   # (g, size)
        Ug = U[idx]                                              # (g, size, rank)
        M = np.eye(size)[None] - Ug @ np.swapaxes(Ug, 1, 2)      # I - H_GG
        if (np.linalg.svd(M, compute_uv=False)[:, -1] <= 1e-10).any():
            return None
        out[idx] = np.linalg.solve(M, resid[idx])
    return out


def fit(A: np.ndarray, values: np.ndarray, mask: np.ndarray | None = None, *, nodes: np.ndarray | None = None,
        scale: np.ndarray | float | None = None, min_oversampling: float = 1.5,
        max_condition: float = 1e8) -> Fit:
    """Fit coefficients (terms, ...) to values (runs, ...) on the runs selected by mask (default: all).

    nodes: the germ points (runs, d) of the rows, to find repeated nodes (default: the rows of A).
    scale: the magnitude of each output (broadcastable to values.shape[1:], e.g. max |value| over all times)
    for the round-off test of a column's variance (default: the column's own max |value|).
    Runs with any non-finite value are left out (with a warning). Raises DesignError when A has non-finite
    entries or the used rows are rank deficient; warns (Fit.warnings) when repeated nodes are found, when a
    subset leaves fewer than min_oversampling * terms distinct nodes, or the used design is ill-conditioned
    (condition > max_condition, or > 10x that of the full design).
    """
    A = np.asarray(A, dtype=float)
    values = np.asarray(values, dtype=float)
    if A.ndim != 2:
        raise ValueError(f"A must be 2-D (runs, terms), got shape {A.shape}")
    runs, terms = A.shape
    if values.shape[:1] != (runs,):
        raise ValueError(f"values must have shape ({runs}, ...) to match A, got {values.shape}")
    bad_rows = np.flatnonzero(~np.isfinite(A).all(axis=1))
    if bad_rows.size:
        raise DesignError(f"collocation matrix has non-finite entries in row(s) {bad_rows[:10].tolist()} "
                          "(non-finite germ values?)")
    trailing = values.shape[1:]
    Y = values.reshape(runs, -1)
    warnings: list[str] = []
    kinds: list[str] = []

    def warn(kind: str, text: str) -> None:
        kinds.append(kind)
        warnings.append(text)

    used = np.ones(runs, bool) if mask is None else np.asarray(mask, dtype=bool).reshape(-1)
    if used.shape != (runs,):
        raise ValueError(f"mask must have shape ({runs},), got {np.shape(mask)}")
    finite = np.isfinite(Y).all(axis=1)
    dropped = used & ~finite
    if dropped.any():
        warn("survivors", f"{int(dropped.sum())} run(s) with non-finite values left out of the fit")
    used = used & finite
    n_used = int(used.sum())
    if n_used < terms:
        raise DesignError(f"only {n_used} usable run(s) for {terms} terms: cannot fit (need >= {terms})")

    Au, Yu = A[used], Y[used]
    where = A if nodes is None else np.asarray(nodes, dtype=float).reshape(runs, -1)
    labels = node_groups(where[used])
    n_distinct = int(labels.max()) + 1 if labels.size else 0
    groups = np.full(runs, -1)
    groups[used] = labels
    if n_distinct < n_used:
        warn("duplicate_nodes", f"repeated nodes: {n_distinct} distinct of {n_used} used runs (oversampling "
                        f"{n_distinct / terms:.2f} distinct nodes per term); LOO leaves each group out")
    if n_distinct < terms:
        raise DesignError(f"only {n_distinct} distinct node(s) among {n_used} runs for {terms} terms: "
                          f"cannot fit (need >= {terms} distinct nodes)")
    U, s, Vt = np.linalg.svd(Au, full_matrices=False)
    rank = matrix_rank(s, Au.shape)
    if rank < terms:
        raise DesignError(
            f"collocation matrix of the {n_used} used run(s) is rank deficient: rank {rank} < {terms} terms")
    condition = float(s[0] / s[-1])

    UtY = U.T @ Yu
    coeffs = Vt.T @ (UtY / s[:, None])
    resid = Yu - U @ UtY
    col_scale = np.max(np.abs(Yu), axis=0)
    if scale is not None:
        col_scale = np.maximum(col_scale, np.broadcast_to(np.asarray(scale, float), trailing).reshape(-1))
    flat = roundoff_variance(np.var(Yu, axis=0), np.mean(Yu, axis=0), col_scale)
    loo_res = _loo_residuals(U, resid, labels)
    if loo_res is None:
        warn("loo", f"LOO error undefined: {n_distinct} distinct node(s) for {terms} terms leaves no "
                        "redundancy")
        loo = np.where(flat, 0.0, np.nan)
    else:
        loo = _relative_loo(loo_res, Yu, flat)

    subset = n_used < runs
    if subset and n_distinct < min_oversampling * terms:
        warn("survivors",
            f"fit on {n_used} of {runs} runs ({n_distinct} distinct nodes) for {terms} terms (oversampling "
            f"{n_distinct / terms:.2f} < {min_oversampling:g}): coefficients are poorly determined")
    if condition > max_condition:
        warn("design", f"ill-conditioned design: condition number {condition:.3g} > {max_condition:.3g}")
    elif subset:
        full = np.linalg.svd(A, compute_uv=False)
        full_cond = float(full[0] / full[-1]) if full[-1] > 0 else np.inf
        if condition > 10 * full_cond:
            warn("design",
                f"fit on {n_used} of {runs} runs is ill-conditioned: condition {condition:.3g} vs "
                f"{full_cond:.3g} for the full design")

    return Fit(coeffs.reshape((terms,) + trailing), loo.reshape(trailing), condition, n_used, used,
               warnings, n_distinct, groups, flat.reshape(trailing), kinds)
