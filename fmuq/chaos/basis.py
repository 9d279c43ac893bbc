"""The multivariate chaos basis: tensor products of 1-D orthonormal families selected by a multi-index set."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .designs import DesignError
from .families import Family, family_for_germ
from .indices import hyperbolic_indices, tensor_indices, total_order_indices


@dataclass(frozen=True, eq=False)
class Basis:
    """phi_j(xi) = prod_k family_k.phi_{indices[j, k]}(xi_k); orthonormal for independent germs."""

    families: tuple[Family, ...]
    indices: np.ndarray

    def __post_init__(self):
        idx = np.asarray(self.indices, dtype=int)
        if idx.ndim != 2 or idx.shape[1] != len(self.families):
            raise ValueError(
                f"indices must have shape (terms, {len(self.families)}), got {np.shape(self.indices)}")
        if (idx < 0).any():
            raise ValueError("multi-indices must be >= 0")
        zero = np.flatnonzero(~idx.any(axis=1))
        if zero.tolist() != [0]:
            # mean = c_0 and variance = sum c_j^2 (j >= 1) rely on row 0 being the only constant term
            raise DesignError(f"the index set must start with the constant term (row 0 all zeros) and hold it "
                              f"once; constant rows found: {zero.tolist()}")
        object.__setattr__(self, "families", tuple(self.families))
        object.__setattr__(self, "indices", idx)

    @classmethod
    def for_germs(cls, germs: Sequence, order: int, kind: str = "total", q: float = 0.5) -> "Basis":
        """Basis of the germs' families with a total-order, tensor or hyperbolic (q-norm) index set."""
        d = len(germs)
        if kind == "total":
            idx = total_order_indices(d, order)
        elif kind == "tensor":
            idx = tensor_indices(d, order)
        elif kind == "hyperbolic":
            idx = hyperbolic_indices(d, order, q)
        else:
            raise ValueError(f"unknown basis kind {kind!r}; valid: total, tensor, hyperbolic")
        return cls(tuple(family_for_germ(g) for g in germs), idx)

    @property
    def n_terms(self) -> int:
        return self.indices.shape[0]

    @property
    def dim(self) -> int:
        return self.indices.shape[1]

    def evaluate(self, xi) -> np.ndarray:
        """Collocation matrix A (n, n_terms), A[i, j] = phi_j(xi_i); xi is (n, d) (or (n,) when d = 1)."""
        xi = np.asarray(xi, dtype=float)
        if xi.ndim == 1 and self.dim == 1:
            xi = xi[:, None]
        if xi.ndim != 2 or xi.shape[1] != self.dim:
            raise ValueError(f"xi must have shape (n, {self.dim}), got {xi.shape}")
        bad = np.flatnonzero(~np.isfinite(xi).all(axis=1))
        if bad.size:
            raise DesignError(f"non-finite germ value(s) at node(s) {bad[:10].tolist()}: the chaos basis is "
                              "defined on finite germ points only")
        A = np.ones((xi.shape[0], self.n_terms))
        for k, fam in enumerate(self.families):
            col = self.indices[:, k]
            top = int(col.max())
            if top == 0:
                continue
            A *= fam.evaluate(xi[:, k], top)[:, col]
        return A
