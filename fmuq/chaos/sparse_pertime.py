"""Per-time choice of the sparse support: a few candidate supports per output, the best one at every time.

One support chosen on the time-aggregated error (fmuq.chaos.sparse_fit) fits the times of large variance and
can be poor where the variance is small or other inputs act (the Mass_Damper with correlated stiffness and
damping, 40 runs: corrected LOO above 0.01 at 79 of 101 times). A path per time would cost T paths and
choose each support on very few numbers. Instead each output gets a small set of candidate supports:

- the time-aggregated support of every solver that was run (what sparse_fit chose before),
- the best support of the same solvers on a few groups of times, each time standardised to unit variance so
  that every time of the group weighs alike: times clustered by the shape of their dependence on the inputs
  (their loadings on the principal components of the standardised runs, sign ignored), and the half of the
  times with the smaller variance,
- the dense total-degree bases the run count allows (at most 0.6 N terms) and the constant alone.

At every time the candidate with the smallest corrected LOO (Blatman & Sudret 2011) is kept; on ties the
one with fewer terms. A fixed support's OLS refit and LOO are vectorised over all times (one SVD of its
collocation matrix: the hat matrix is shared), so scoring a candidate costs about as much as one refit.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb
from typing import Callable, Sequence

import numpy as np

from .basis import Basis
from .designs import DesignError
from .fit import fit as ols_fit
from .indices import total_order_indices
from .sparse import correction_factor
from .statistics import roundoff_variance

SHAPE_GROUPS = 3
"""Clusters of times by the shape of their dependence on the inputs (plus the low-variance half)."""


GROUP_COMPONENTS = 3
"""Principal components whose paths make a group of times' support (the whole output: up to 10). A group
is of one shape, so a few suffice; on the Mass_Damper (40 runs) 10 cost 4x the time for the same choice."""

GROUP_BREADTH = 5.0
"""A full path (lars, omp) may choose a group's support only if it searched at most this many candidate terms
per run (the admissible paths grow their own small pools). A support chosen on a few times is used at those
times only, where nothing averages out the terms that fit the runs by chance, and a greedy path finds more of
them the more candidates it scans per run. Measured: with <= 4.4 candidates per run (Mass_Damper, 3 inputs,
40 runs; a 10-input phased expansion to degree 4, 40 runs) these supports' corrected LOO was honest; with
>= 11 (20 inputs, degree >= 4, 60 runs) it was 10-50x below the error at independent points, and 68 of 72
times with an error above 1 % went unwarned (with this cap: 10 of 66)."""

MARGIN = 2.0
"""Another candidate replaces the time-aggregated support at a time only if its corrected LOO is this many
times smaller. The candidates were chosen on the same runs, so their LOO errors are optimistic by different
amounts; with no margin, 2 of 8 designs of a 20-input series (60 runs) got a 2-6x larger median validation
error than the aggregated support (margin 2: none; the median over designs is about the same)."""


@dataclass
class Candidate:
    """One candidate support of an output and its OLS refit at every time."""

    label: str                    # where it came from, e.g. "all times: lars", "dense 3", "shape 2 (31 times): omp"
    indices: np.ndarray           # (terms, d), row 0 the constant
    coefficients: np.ndarray      # (terms, T)
    loo_error: np.ndarray         # (T,) corrected relative LOO; inf where undefined
    condition: float
    warnings: list[str]
    searched: int = 0             # candidate terms the full path (lars, omp) that chose it scanned; 0: none


@dataclass
class PerTimeChoice:
    """The candidates of one output and which one each time uses."""

    candidates: list[Candidate]
    chosen: np.ndarray            # (T,) index into candidates

    @property
    def terms(self) -> np.ndarray:
        """(T,) number of terms (incl. the constant) of the support used at each time."""
        return np.array([len(self.candidates[k].indices) for k in self.chosen], int)


def flat_columns(Y: np.ndarray) -> np.ndarray:
    """(T,) True where a column's variance is round-off of its magnitude."""
    scale = np.max(np.abs(Y), axis=0) if Y.size else np.zeros(Y.shape[1])
    return roundoff_variance(np.var(Y, axis=0), np.mean(Y, axis=0), scale)


def standardised(Y: np.ndarray) -> np.ndarray:
    """Columns centred and scaled to unit variance; round-off columns set to 0 (they carry no information)."""
    flat = flat_columns(Y)
    std = np.where(flat, 1.0, np.std(Y, axis=0))
    return np.where(flat, 0.0, (Y - Y.mean(axis=0)) / std)


def shape_clusters(Y: np.ndarray, k: int = SHAPE_GROUPS, energy: float = 0.9999, iterations: int = 30
                   ) -> list[np.ndarray]:
    """Groups of time columns (index arrays) whose standardised runs point the same way, up to sign.

    Each time's direction is its row of loadings V S on the principal components of the standardised runs
    (unit norm): two times with the same direction are the same function of the inputs up to a factor.
    Clustered by |cosine| (k-means on the projective sphere; centre = leading eigenvector of the members'
    outer products), started from the largest-variance time and then the farthest times. Round-off columns
    belong to no group.
    """
    live = np.flatnonzero(~flat_columns(Y))
    if len(live) < 2 * k or k < 2:
        return []
    _, s, Vt = np.linalg.svd(standardised(Y[:, live]), full_matrices=False)
    keep = int(np.searchsorted(np.cumsum(s**2) / np.sum(s**2), energy) + 1)
    W = Vt[:keep].T * s[:keep]
    W /= np.linalg.norm(W, axis=1, keepdims=True)
    centres = [W[int(np.argmax(np.var(Y[:, live], axis=0)))]]
    while len(centres) < k:
        centres.append(W[int(np.argmin(np.max(np.abs(W @ np.array(centres).T), axis=1)))])
    C = np.array(centres)
    label = np.full(len(live), -1)
    for _ in range(iterations):
        new = np.argmax(np.abs(W @ C.T), axis=1)
        if np.array_equal(new, label):
            break
        label = new
        for j in range(k):
            members = W[label == j]
            if len(members):
                C[j] = np.linalg.eigh(members.T @ members)[1][:, -1]
    return [live[label == j] for j in range(k) if np.sum(label == j) >= 2]


def searched_within_cap(choice, settings: dict) -> bool:
    """True if a group's choice (fmuq.chaos.sparse_fit.GroupChoice) made under settings["max_candidates"] is
    the one an uncapped search makes: an admissible path (no degree loop), an exact fit, or a degree loop that
    ended by `patience` degrees without improvement or at max_order, not at a candidate basis over the cap."""
    if choice.solver.startswith("admissible") or choice.error <= 0:
        return True
    last = choice.history[-1][0]
    return last - choice.order >= settings["patience"] or last >= settings["max_order"]


def searched(choice) -> int:
    """Candidate terms a full path scanned for a GroupChoice (its widest degree); 0 for an admissible path."""
    return 0 if choice.solver.startswith("admissible") else max(h[1] for h in choice.history)


def time_groups(Y: np.ndarray, k: int = SHAPE_GROUPS) -> list[tuple[str, np.ndarray]]:
    """(label, time columns) of the groups of times whose own supports become candidates."""
    T = Y.shape[1]
    if T < 4:
        return []
    groups = [(f"shape {j + 1} ({len(cols)} times)", cols) for j, cols in enumerate(shape_clusters(Y, k))]
    live = np.flatnonzero(~flat_columns(Y))
    if len(live) >= 4:
        var = np.var(Y[:, live], axis=0)
        low = live[var <= np.median(var)]
        groups.append((f"low variance ({len(low)} times)", low))
    return groups


def group_values(Y: np.ndarray, groups: Sequence[tuple[str, np.ndarray]]) -> np.ndarray:
    """(N, len(groups), T): each group's times standardised, the other times zero (they add no error)."""
    Z = standardised(Y)
    out = np.zeros((Y.shape[0], len(groups), Y.shape[1]))
    for j, (_, cols) in enumerate(groups):
        out[:, j, cols] = Z[:, cols]
    return out


def dense_supports(d: int, n: int, limit: int) -> list[tuple[str, np.ndarray]]:
    """The constant and the total-degree bases with at most `limit` terms (and fewer than n)."""
    out = [("constant", np.zeros((1, d), int))]
    p = 1
    while comb(d + p, p) <= min(limit, n - 1):
        out.append((f"dense {p}", total_order_indices(d, p)))
        p += 1
    return out


def refit(label: str, families: Sequence, X: np.ndarray, Y: np.ndarray, rows: np.ndarray,
          sort: Callable[[np.ndarray], np.ndarray]) -> Candidate | None:
    """The OLS refit of Y (N, T) on the support rows at every time, with its corrected LOO; None if unfittable."""
    rows = sort(rows)
    A = Basis(tuple(families), rows).evaluate(X)
    try:
        result = ols_fit(A, Y, nodes=X)
    except DesignError:
        return None
    s = np.linalg.svd(A, compute_uv=False)
    factor = correction_factor(A.shape[0], len(rows), float(np.sum(1.0 / s**2)))
    loo = np.asarray(result.loo_error, float).reshape(-1) * factor
    loo = np.where(np.isfinite(loo), loo, np.inf)
    flat = np.asarray(result.flat, bool).reshape(-1)
    loo[flat] = 0.0
    return Candidate(label, rows, np.asarray(result.coefficients, float).reshape(len(rows), -1), loo,
                     float(result.condition), list(result.warnings))


def choose_per_time(families: Sequence, X: np.ndarray, Y: np.ndarray, supports: Sequence[tuple[str, np.ndarray]],
                    sort: Callable[[np.ndarray], np.ndarray], margin: float = MARGIN) -> PerTimeChoice:
    """Refit every distinct support on all times; per time keep supports[0] (the default: the time-aggregated
    choice) unless another candidate's corrected LOO is `margin` times smaller (or 0: a round-off time gets
    the constant), then the smallest one (ties: fewer terms). supports: (label, multi-indices incl. the constant)
    or (label, indices, candidate terms its full path scanned)."""
    seen: set[bytes] = set()
    candidates: list[Candidate] = []
    default = -1
    order = sorted(range(len(supports)), key=lambda j: (len(supports[j][1]), j))
    for j in order:
        label, rows, *searched = supports[j]
        key = sort(rows).tobytes()
        if key in seen:
            continue
        seen.add(key)
        cand = refit(label, families, X, Y, rows, sort)
        if cand is not None:
            cand.searched = int(searched[0]) if searched else 0
            candidates.append(cand)
            default = len(candidates) - 1 if j == 0 else default
    if not candidates:
        raise ValueError("sparse chaos: no candidate support could be fitted")
    errors = np.array([c.loo_error for c in candidates])          # (C, T), candidates by size
    best = np.argmin(errors, axis=0)
    if default >= 0:
        lowest = errors[best, np.arange(errors.shape[1])]
        best = np.where((lowest * margin < errors[default]) | (lowest == 0), best, default)
    return PerTimeChoice(candidates, best.astype(int))
