"""Sequential design for sparse chaos: the next runs chosen for the support a first sparse fit found.

A space-filling design of a few tens of runs spends them evenly over the germ space, whatever the model. Once a
first sparse fit has found a support S, the next runs can be placed where they determine S best (Fajraoui,
Marelli & Sudret, "Sequential design of experiment for sparse polynomial chaos expansions", SIAM/ASA JUQ 5,
2017). Two choices make that work with so few runs:

- The criterion is A-optimality, the trace of (A^T A)^-1. For an orthonormal basis it equals the average
  prediction variance over the input distribution (I-optimality), and it is the factor tr((A^T A)^-1) of the
  corrected LOO error. D-optimality (the determinant) instead puts the runs at the extremes of unbounded germs,
  where the Hermite polynomials are largest; measured on the 8-D borehole it helps less (24 vs 26 of 30
  designs within 1 %, and Fedorov D-optimal designs of all 50 runs made it worse than plain LHS).
- The terms S missed are not ignored: the admissible forward neighbours of S (a term one degree higher in one
  input, all of whose backward neighbours are in S) enter as "potential" terms with a prior precision
  (DuMouchel & Jones, "A simple Bayesian modification of D-optimal designs to reduce dependence on an assumed
  model", Technometrics 36, 1994): M = A^T A + diag(0 for S, prior for the neighbours). So the new runs also
  tell apart the terms a second fit may add, while there are more candidate terms than runs.

The runs are taken greedily, one at a time, from a fixed seeded pool of candidate points: adding the row a
lowers tr(M^-1) by |M^-1 a|^2 / (1 + a^T M^-1 a) (Sherman-Morrison), so each pick is one product with the pool.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from .basis import Basis
from .sparse_admissible import _within

PRIOR = 10.0
"""Prior precision of the potential terms, in runs' worth of information (an orthonormal term gets ~1 per run).
Measured on the 8-D borehole (30 + 4 x 5 runs, solver admissible, 90 designs, a pool of another seed):
1 -> 80, 3 -> 81, 10 -> 84, 30 -> 82 designs with the variance within 1 %; the same plain 50-run designs: 52."""


def forward_neighbours(support: np.ndarray, order: int, q: float = 1.0) -> np.ndarray:
    """The admissible forward neighbours of a support (alpha + e_i with every backward neighbour in it),
    within total degree <= order (q = 1) or q-norm <= order (q < 1)."""
    support = np.asarray(support, int)
    d = support.shape[1]
    have = {tuple(int(v) for v in a) for a in support}
    out: list[tuple[int, ...]] = []
    seen: set[tuple[int, ...]] = set()
    for a in sorted(have):
        for i in range(d):
            b = a[:i] + (a[i] + 1,) + a[i + 1:]
            if b in have or b in seen or not _within(b, order, q):
                continue
            seen.add(b)
            if all(b[k] == 0 or b[:k] + (b[k] - 1,) + b[k + 1:] in have for k in range(d)):
                out.append(b)
    return np.array(out, int).reshape(-1, d)


def a_optimal_additions(families: Sequence, xi: np.ndarray, support: np.ndarray, pool: np.ndarray, n_new: int,
                        order: int, q: float = 1.0, prior: float = PRIOR) -> np.ndarray:
    """Indices into pool (rows, germ space) of n_new points that, added to the runs xi one by one, most lower
    tr(M^-1), M = A^T A of the support plus its forward neighbours with precision `prior` (module docstring)."""
    support = np.asarray(support, int)
    extra = forward_neighbours(support, order, q)
    terms = np.vstack([support, extra]) if len(extra) else support
    basis = Basis(tuple(families), terms)
    A = basis.evaluate(np.asarray(xi, float))
    P = basis.evaluate(np.asarray(pool, float))
    n = max(len(xi), 1)
    precision = np.r_[np.full(len(support), 1e-8 * n), np.full(len(extra), float(prior))]
    M = A.T @ A + np.diag(precision)
    Minv = np.linalg.inv(M)
    free = np.ones(len(pool), bool)
    chosen: list[int] = []
    for _ in range(min(n_new, len(pool))):
        G = P @ Minv                                     # rows: (M^-1 a)^T for each pool point
        lever = np.einsum("ij,ij->i", G, P)
        gain = np.einsum("ij,ij->i", G, G) / (1.0 + lever)
        gain[~free] = -np.inf
        j = int(np.argmax(gain))
        chosen.append(j)
        free[j] = False
        g = G[j]
        Minv -= np.outer(g, g) / (1.0 + lever[j])        # Sherman-Morrison: (M + a a^T)^-1
    return np.array(chosen, int)


POOL = 2048
"""Candidate points per sequential design: a scrambled Sobol sequence, seeded apart from the first design."""


def candidate_pool(germs: Sequence, seed: int, size: int = POOL) -> np.ndarray:
    """The fixed pool (size, d) of germ-space points the later runs are picked from (seed + 1: not the
    first design's points)."""
    from .designs import design_nodes
    return np.asarray(design_nodes("sobol", size, germs, seed=int(seed) + 1), float)


def next_points(families: Sequence, xi: np.ndarray, support: np.ndarray, pool: np.ndarray, taken: Sequence[int],
                n_new: int, order: int, q: float = 1.0, prior: float = PRIOR) -> list[int]:
    """Pool indices of the next n_new runs: a_optimal_additions over the pool points not taken yet."""
    free = np.setdiff1d(np.arange(len(pool)), np.asarray(taken, int))
    picked = a_optimal_additions(families, xi, support, pool[free], n_new, order, q, prior)
    return [int(free[j]) for j in picked]


def initial_points(points: int) -> int:
    """Runs of the space-filling first step of a sequential design of `points` runs: 60 %, the rest placed
    for the supports found. Measured on the borehole (50 runs, prior 1, 30 designs): a first step of 20, 25,
    30, 35, 40 runs gave 27, 25, 29, 26, 24 designs within 1 %. Too small a first step misleads the later
    ones: 18 + 12 runs (30 in all) is within 1 % on 14 of 30 designs but its worst is -21 % (plain: 9, -7 %)."""
    return max(2, min(points, round(0.6 * points)))


def sequential_design(families: Sequence, germs: Sequence, xi: np.ndarray,
                      evaluate: Callable[[np.ndarray], np.ndarray], points: int, batch: int,
                      support_of: Callable[[np.ndarray, np.ndarray], np.ndarray], order: int, q: float = 1.0,
                      seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(nodes (points, d), values) grown from the first nodes xi in batches of `batch` runs, each batch chosen
    for support_of(nodes, values) (the multi-indices a sparse fit selects) by next_points. evaluate(nodes)
    returns the model's values at new nodes (rows first)."""
    xi = np.asarray(xi, float)
    y = np.asarray(evaluate(xi))
    pool = candidate_pool(germs, seed)
    taken: list[int] = []
    while len(xi) < points:
        new = next_points(families, xi, support_of(xi, y), pool, taken, min(batch, points - len(xi)), order, q)
        taken += new
        xi = np.vstack([xi, pool[new]])
        y = np.concatenate([y, np.asarray(evaluate(pool[new]))])
    return xi, y
