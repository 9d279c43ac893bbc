"""Multi-index sets: which products of 1-D polynomials form the chaos basis.

Rows are sorted by total degree, then in reverse lexicographic order, so row 0 is the constant term and rows
1..d are the linear terms of germ dimensions 0..d-1.
"""

from __future__ import annotations

from math import comb

import numpy as np


def _enumerate(d: int, order: int, keep) -> np.ndarray:
    """All multi-indices with entries <= order that `keep` accepts, built dimension by dimension.

    `keep(partial)` must be monotone (if a partial index is rejected, so is every extension), which lets the
    recursion prune instead of filtering the full (order + 1)^d tensor set.
    """
    if d < 1:
        raise ValueError(f"need d >= 1 dimensions, got {d}")
    if order < 0:
        raise ValueError(f"order must be >= 0, got {order}")
    rows: list[tuple[int, ...]] = []

    def grow(prefix: tuple[int, ...]) -> None:
        if len(prefix) == d:
            rows.append(prefix)
            return
        for k in range(order + 1):
            cand = prefix + (k,)
            if not keep(cand):
                break
            grow(cand)

    grow(())
    out = np.array(rows, dtype=int).reshape(-1, d)
    keys = [tuple(-v for v in r) for r in out]  # reverse lexicographic within one degree
    order_ = sorted(range(len(out)), key=lambda i: (int(out[i].sum()), keys[i]))
    return out[order_]


def total_order_indices(d: int, order: int) -> np.ndarray:
    """|alpha|_1 <= order: comb(d + order, order) terms (the reference work's S = (n + P)! / (n! P!))."""
    return _enumerate(d, order, lambda a: sum(a) <= order)


def tensor_indices(d: int, order: int) -> np.ndarray:
    """max(alpha) <= order: (order + 1)^d terms."""
    return _enumerate(d, order, lambda a: True)


def hyperbolic_indices(d: int, order: int, q: float) -> np.ndarray:
    """(sum alpha_i^q)^(1/q) <= order, 0 < q <= 1: fewer interaction terms; q = 1 is total order."""
    if not 0 < q <= 1:
        raise ValueError(f"hyperbolic q must be in (0, 1], got {q}")
    limit = order**q * (1 + 1e-12)
    return _enumerate(d, order, lambda a: sum(float(v) ** q for v in a) <= limit)


def order_for_terms(d: int, terms: int) -> int:
    """Total-order degree P with exactly `terms` = comb(d + P, P) terms, else ValueError listing nearby sizes."""
    p = 0
    while comb(d + p, p) < terms:
        p += 1
    if comb(d + p, p) != terms:
        lower = comb(d + p - 1, p - 1) if p > 0 else None
        raise ValueError(
            f"no total-order basis in {d} dimension(s) has {terms} terms; nearest: "
            f"{lower} (order {p - 1}) or {comb(d + p, p)} (order {p})")
    return p
