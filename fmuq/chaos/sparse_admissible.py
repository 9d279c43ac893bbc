"""Orthogonal matching pursuit restricted to downward-closed supports (the "admissible" path).

A term alpha may enter only once every backward neighbour alpha - e_i (alpha_i > 0) is in the support, so the
candidates at each step are the reduced margin of the support (Migliorati, Nobile et al., adaptive polynomial
spaces; Jakeman, Eldred & Sargsyan, J. Comput. Phys. 2015, forward-neighbour basis adaptivity). Why: with a
few tens of runs a greedy path over hundreds of candidates picks terms that correlate with the residual by
chance (on the 8-D borehole with 50 runs, 10-15 of the first 40 OMP picks have true variance < 1e-5),
while the small but real interaction terms (products of the influential inputs, variance ~1e-4 each, which
still move the variance by 1-3 % when left out) have their parents in the support early. Restricting the
candidates to the margin keeps the pool small (at most d new terms per step) and needs no degree loop: the
candidate set grows where the support grows, up to the degree / q-norm limit.

Its blind spot: a term whose backward neighbours all have zero coefficients (Ishigami's x1 x3^2, with x3
acting only through that interaction) is never reached. sparse_fit's solver "auto" therefore also runs the
unrestricted LARS and OMP paths, whose support it keeps when its corrected LOO is clearly smaller
(sparse_fit.choose_solver).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .sparse import _GramSchmidt


def univariate_values(families: Sequence, X: np.ndarray, order: int) -> list[np.ndarray]:
    """Per input k the (n, order + 1) values of its orthonormal polynomials of degree 0..order at X[:, k]."""
    return [fam.evaluate(X[:, k], order) for k, fam in enumerate(families)]


def _within(alpha: tuple[int, ...], order: int, q: float) -> bool:
    """Total degree <= order (q = 1) or q-norm <= order (the hyperbolic set of fmuq.chaos.indices)."""
    if q >= 1:
        return sum(alpha) <= order
    return sum(float(a) ** q for a in alpha if a) <= order**q * (1 + 1e-12)


def admissible_omp(values: list[np.ndarray], y: np.ndarray, limit: int, order: int,
                   q: float = 1.0, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(indices (k + 1, d), columns (n, k + 1)): constant first, then the terms in OMP activation order.

    values: univariate_values(); limit: most terms incl. the constant; order, q: the candidate limit
    (total degree <= order, or q-norm <= order for q < 1 — the hyperbolic set, as the full paths use).
    """
    n, d = values[0].shape[0], len(values)
    y = np.asarray(y, float).reshape(-1)
    limit = min(limit, n - 1)
    zero = (0,) * d
    support: set[tuple[int, ...]] = {zero}
    indices: list[tuple[int, ...]] = [zero]
    columns = [np.ones(n)]
    gs = _GramSchmidt(n, max(limit, 1))
    gs.add(columns[0])
    r = y - gs.Q[:, 0] * (gs.Q[:, 0] @ y)
    pool: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}   # candidate -> (column, unit centred)

    def offer(alpha: tuple[int, ...]) -> None:
        """Put alpha in the pool if it is within the limit, new and all its backward neighbours are in."""
        if alpha in support or alpha in pool or not _within(alpha, order, q):
            return
        for i in range(d):
            if alpha[i] and not any(alpha[:i] + (alpha[i] - jump,) + alpha[i + 1:] in support
                                    for jump in range(1, min(alpha[i], step) + 1)):
                return
        col = np.ones(n)
        for i in range(d):
            if alpha[i]:
                col = col * values[i][:, alpha[i]]
        centred = col - col.mean()
        norm = float(np.linalg.norm(centred))
        if norm > 1e-12 * max(1.0, float(np.linalg.norm(col))):
            pool[alpha] = (col, centred / norm)

    def grow(alpha: tuple[int, ...]) -> None:
        for i in range(d):
            for jump in range(1, step + 1):
                offer(alpha[:i] + (alpha[i] + jump,) + alpha[i + 1:])

    grow(zero)
    scale = max(1.0, float(np.linalg.norm(y)))
    while gs.k < limit and pool:
        keys = list(pool)
        corr = np.abs(np.column_stack([pool[a][1] for a in keys]).T @ r)
        j = int(np.argmax(corr))
        alpha = keys[j]
        col, _ = pool.pop(alpha)
        if corr[j] <= 1e-14 * scale:
            break                                   # the residual is exhausted
        if not gs.add(col):
            continue                                # numerically in the span of the support: skip it
        q_new = gs.Q[:, gs.k - 1]
        r = r - q_new * (q_new @ r)
        support.add(alpha)
        indices.append(alpha)
        columns.append(col)
        grow(alpha)
    return np.array(indices, int).reshape(-1, d), np.column_stack(columns)
