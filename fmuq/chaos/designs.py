"""Node designs: where in germ space the model is run, and checks of the collocation matrix they give.

Unit-cube rules are pushed through each germ's inverse CDF. Every rule is reproducible: the randomised ones
(sobol, halton, lhs, random) use `seed`, and seed=None means seed 0 so that a plan never changes silently.
"""

from __future__ import annotations

import itertools
import warnings
from typing import Sequence

import numpy as np
from scipy.stats import qmc

from .families import family_for_germ

RULES: tuple[str, ...] = ("hammersley", "gauss", "sobol", "halton", "lhs", "lhs_cd", "random")


class DesignError(ValueError):
    """A design whose collocation matrix cannot determine the coefficients (one-line message)."""


def _primes(count: int) -> list[int]:
    out: list[int] = []
    k = 2
    while len(out) < count:
        if all(k % p for p in out if p * p <= k):
            out.append(k)
        k += 1
    return out


def radical_inverse(k: np.ndarray, base: int) -> np.ndarray:
    """Van der Corput radical inverse of the integers k in `base`."""
    k = np.asarray(k, dtype=np.int64).copy()
    out = np.zeros(k.shape)
    scale = 1.0 / base
    while (k > 0).any():
        out += scale * (k % base)
        k //= base
        scale /= base
    return out


def hammersley(n: int, d: int) -> np.ndarray:
    """n Hammersley points in the open unit cube (0, 1)^d.

    Point k = 1..n is (k / (n + 1), phi_2(k), phi_3(k), ...) with phi_b the radical inverse in the b-th prime.
    Using k = 1..n and k / (n + 1) keeps every coordinate strictly inside (0, 1), so unbounded germs get finite
    nodes; in one dimension this is the reference work's psi = k / (N + 1) quantile rule.
    """
    if n < 1 or d < 1:
        raise ValueError(f"hammersley needs n >= 1 and d >= 1, got n={n}, d={d}")
    k = np.arange(1, n + 1)
    cols = [k / (n + 1.0)] + [radical_inverse(k, b) for b in _primes(d - 1)]
    return np.column_stack(cols)


def unit_design(rule: str, n: int, d: int, seed: int | None = None) -> np.ndarray:
    """n points of a unit-cube rule in (0, 1)^d."""
    seed = 0 if seed is None else seed
    if rule == "hammersley":
        return hammersley(n, d)
    if rule == "sobol":
        with warnings.catch_warnings():  # any n is allowed; balance is best for powers of 2
            warnings.simplefilter("ignore", UserWarning)
            u = qmc.Sobol(d, scramble=True, seed=seed).random(n)  # scrambled: no point on the boundary
    elif rule == "halton":
        u = qmc.Halton(d, scramble=True, seed=seed).random(n)
    elif rule == "lhs":
        u = qmc.LatinHypercube(d, seed=seed).random(n)
    elif rule == "lhs_cd":   # LHS whose centred discrepancy is lowered by coordinate swaps (scipy's random-cd)
        u = qmc.LatinHypercube(d, seed=seed, optimization="random-cd").random(n)
    elif rule == "random":
        u = np.random.default_rng(seed).random((n, d))
    else:
        raise ValueError(f"unknown design rule {rule!r}; valid: {', '.join(RULES)}")
    tiny = np.finfo(float).tiny
    return np.clip(u, tiny, 1 - np.finfo(float).epsneg)


def gauss_design(germs: Sequence, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Tensor Gauss rule: the roots of each germ's (order + 1)-th polynomial; nodes (n, d), weights (n,)."""
    rules = [family_for_germ(g).gauss(order + 1) for g in germs]
    nodes = np.array(list(itertools.product(*[r[0] for r in rules])))
    weights = np.prod(np.array(list(itertools.product(*[r[1] for r in rules]))), axis=1)
    return nodes.reshape(-1, len(germs)), weights


def design_nodes(rule: str, n: int, germs: Sequence, seed: int | None = None,
                 order: int | None = None) -> np.ndarray:
    """Germ-space nodes (n, d) for `rule`; "gauss" needs `order` and ignores n ((order + 1)^d nodes)."""
    d = len(germs)
    if d < 1:
        raise ValueError("a design needs at least one germ")
    if rule == "gauss":
        if order is None:
            raise ValueError("the gauss rule needs order (it uses the roots of the (order + 1)-th polynomial)")
        return gauss_design(germs, order)[0]
    if n is None or n < 1:
        raise ValueError(f"design rule {rule!r} needs n >= 1 nodes, got {n}")
    u = unit_design(rule, int(n), d, seed)
    xi = np.column_stack([g.ppf(u[:, k]) for k, g in enumerate(germs)])
    if not np.isfinite(xi).all():
        raise DesignError(f"design rule {rule!r} produced non-finite germ values")
    return xi


def condition_number(A: np.ndarray) -> float:
    """2-norm condition number of the collocation matrix (inf when rank deficient)."""
    s = np.linalg.svd(np.asarray(A, dtype=float), compute_uv=False)
    if s.size == 0 or s[-1] == 0:
        return float("inf")
    return float(s[0] / s[-1])


def matrix_rank(s: np.ndarray, shape: tuple[int, int]) -> int:
    """Numerical rank from singular values, with numpy's default tolerance."""
    if s.size == 0:
        return 0
    tol = s[0] * max(shape) * np.finfo(float).eps
    return int(np.sum(s > tol))


def check_design(A: np.ndarray) -> float:
    """Raise DesignError if A cannot determine all coefficients; return its condition number."""
    A = np.asarray(A, dtype=float)
    n, p = A.shape
    if n < p:
        raise DesignError(f"design has {n} nodes for {p} terms: need at least {p} (rank deficient)")
    s = np.linalg.svd(A, compute_uv=False)
    rank = matrix_rank(s, A.shape)
    if rank < p:
        raise DesignError(
            f"collocation matrix is rank deficient: rank {rank} < {p} terms "
            f"({n} nodes); choose distinct, better spread nodes or fewer terms")
    return float(s[0] / s[-1])
