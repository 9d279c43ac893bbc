"""Adaptive sparse chaos for time series: one support per output group, chosen on the time-aggregated error.

A time-resolved output Y (N runs, T times) is first reduced to its principal components (SVD of the centred
runs: Y - mean = U S V^T, keeping the components that carry all but `1 - energy` of the variance), as in
Blatman & Sudret, "Sparse polynomial chaos expansions of vector-valued response quantities" (ICOSSAR 2013).
Each component's score U_k S_k gets its own LARS/OMP path and best prefix (corrected LOO); the supports are
concatenated in component order and the prefix of that concatenation with the smallest *time-aggregated*
corrected LOO of Y itself (sum over times of the mean squared LOO residual / sum of the variances) is the
support of the output. The degree of the candidate basis grows from `min_order` until that error has not
improved for `patience` degrees. That support is the default of every time; with per_time (default) a few
more candidates (the solvers' supports on groups of times, the dense bases that fit) may replace it where
their corrected LOO is clearly smaller (fmuq.chaos.sparse_pertime). The ordinary least-squares refit of a
support is done at every time at once (fmuq.chaos.fit, one SVD), so the statistics are those of an OLS
chaos on a few terms.

Solver "admissible" replaces the full path and the degree loop by OMP on downward-closed supports
(fmuq.chaos.sparse_admissible, two variants); "auto" runs LARS, OMP and both admissible paths. Between the
solvers' supports of an output, choose_solver keeps the one from the smallest search unless a larger search
is better by more than one standard error (on the 8-D borehole with 50 runs auto then keeps an admissible
path on most designs, on Ishigami the full paths, which reach x1 x3^2).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Sequence

import numpy as np

from .basis import Basis
from .indices import hyperbolic_indices, total_order_indices
from .sparse import best_support, correction_factor, max_support, score_path
from .sparse_admissible import admissible_omp, univariate_values
from .sparse_bayes import bayes_support
from .sparse_pertime import (
    GROUP_BREADTH,
    GROUP_COMPONENTS,
    PerTimeChoice,
    choose_per_time,
    dense_supports,
    group_values,
    searched,
    searched_within_cap,
    time_groups,
)

SOLVERS = ("lars", "omp", "admissible", "auto", "sbl")
AUTO = ("lars", "omp", "admissible1", "admissible2")
"""lars / omp: full paths over a candidate basis whose degree grows; admissible: OMP on downward-closed supports
(fmuq.chaos.sparse_admissible); auto: all three per output, chosen by choose_solver; sbl: the admissible
paths' choice pruned and extended by sparse Bayesian learning (bayes_choice)."""


@dataclass
class GroupChoice:
    """What the adaptation chose for one output group."""

    order: int                      # degree of the candidate basis the support came from
    indices: np.ndarray             # (terms, d) multi-indices of the support, row 0 the constant
    error: float                    # time-aggregated corrected LOO of the support
    history: list[tuple[int, int, int, float]] = field(default_factory=list)  # (degree, candidates, terms, error)
    solver: str = "lars"            # the path that chose it (lars, omp or admissible)


@dataclass
class SparseFit:
    """Result of sparse_fit(): coefficients on the union of the groups' supports, zeros where a group has none."""

    indices: np.ndarray             # (terms, d), union of the supports; row 0 the constant, sorted by degree
    coefficients: np.ndarray        # (terms,) + values.shape[1:]
    loo_error: np.ndarray           # values.shape[1:]: corrected relative LOO of the OLS refit, per column
    choices: list[GroupChoice]
    n_used: int
    used: np.ndarray
    condition: float
    warnings: list[str] = field(default_factory=list)
    per_time: list[PerTimeChoice] = field(default_factory=list)   # per group: candidates, chosen one per time
    placement: np.ndarray | None = None   # solver sbl: the paths' supports (union) a sequential design serves

    @property
    def placed(self) -> np.ndarray:
        """The multi-indices the next runs of a sequential design are placed for (fmuq.chaos.sequential)."""
        return self.indices if self.placement is None else self.placement


def candidate_indices(d: int, order: int, basis: str = "hyperbolic", q: float = 0.75) -> np.ndarray:
    """The candidate multi-index set of one degree (total or hyperbolic q-norm); a copy of a cached one."""
    return _candidates(int(d), int(order), str(basis), float(q)).copy()


@lru_cache(maxsize=64)
def _candidates(d: int, order: int, basis: str, q: float) -> np.ndarray:
    if basis == "total":
        return total_order_indices(d, order)
    if basis == "hyperbolic":
        return hyperbolic_indices(d, order, q)
    raise ValueError(f"sparse chaos: basis {basis!r} not supported; valid: total, hyperbolic")


def principal_scores(Y: np.ndarray, energy: float, max_components: int) -> np.ndarray:
    """Scores (N, K) of the leading principal components of the runs Y (N, T)."""
    Yc = Y - Y.mean(axis=0)
    U, s, _ = np.linalg.svd(Yc, full_matrices=False)
    total = float(np.sum(s**2))
    if total <= 0:
        return np.zeros((Y.shape[0], 0))
    keep = int(np.searchsorted(np.cumsum(s**2) / total, energy) + 1)
    keep = min(keep, max_components, len(s))
    return U[:, :keep] * s[:keep]


def choose_support(A: np.ndarray, Y: np.ndarray, solver: str, energy: float = 0.9999,
                   max_components: int = 10) -> tuple[np.ndarray, float]:
    """(columns of A incl. 0, time-aggregated corrected LOO) of the best support for the runs Y (N, T)."""
    ordering: list[int] = []
    for z in principal_scores(Y, energy, max_components).T:
        for j in best_support(A, z, solver).support:
            if j not in ordering:
                ordering.append(int(j))
    scored = score_path(A, Y, np.array(ordering, int), max_terms=max_support(A.shape[0]))
    return np.concatenate([[0], scored.order[:scored.best]]).astype(int), float(scored.errors[scored.best])


def _degree_adaptive_choices(families, X, Vu, solver, basis, q, min_order, max_order, patience, max_candidates,
                             energy, max_components, warnings) -> list[GroupChoice | None]:
    """Per group the best support of a full LARS/OMP path, the candidate degree grown while the error improves."""
    groups, d = Vu.shape[1], X.shape[1]
    best: list[GroupChoice | None] = [None] * groups
    stale = [0] * groups
    for order in range(min_order, max_order + 1):
        live = [g for g in range(groups) if stale[g] < patience]
        if not live:
            break
        cand = candidate_indices(d, order, basis, q)
        if len(cand) > max_candidates:
            note = (f"sparse chaos: degree {order} has {len(cand)} candidate terms > {max_candidates}; "
                    f"adaptation stopped at degree {order - 1}")
            if note not in warnings:
                warnings.append(note)
            break
        A = Basis(tuple(families), cand).evaluate(X)
        for g in live:
            cols, err = choose_support(A, Vu[:, g, :], solver, energy, max_components)
            prev = best[g]
            record = (order, len(cand), len(cols), err)
            if prev is None or err < prev.error * (1 - 1e-9):
                history = (prev.history if prev else []) + [record]
                best[g] = GroupChoice(order, cand[cols], err, history, solver)
                stale[g] = 0 if err > 0 else patience
            else:
                prev.history.append(record)
                stale[g] += 1
    return best


def admissible_support(values: list[np.ndarray], Y: np.ndarray, order: int, q: float, energy: float,
                       max_components: int, step: int = 1) -> tuple[np.ndarray, float]:
    """(multi-indices incl. the constant, time-aggregated corrected LOO) of the admissible-path support of Y."""
    n = Y.shape[0]
    limit = admissible_limit(n)
    found: dict[tuple[int, ...], np.ndarray] = {(0,) * len(values): np.ones(n)}
    for z in principal_scores(Y, energy, max_components).T:
        idx, cols = admissible_omp(values, z, limit, order, q, step)
        scored = score_path(cols, z, np.arange(1, len(idx)), max_terms=limit, early_stop=ADMISSIBLE_EARLY_STOP)
        for k in np.r_[0, scored.support]:
            found.setdefault(tuple(idx[k]), cols[:, k])
    keys = list(found)
    A = np.column_stack([found[k] for k in keys])
    scored = score_path(A, Y, np.arange(1, len(keys)), max_terms=limit, early_stop=ADMISSIBLE_EARLY_STOP)
    chosen = np.r_[0, scored.support].astype(int)
    return np.array(keys, int)[chosen], float(scored.errors[scored.best])


ADMISSIBLE_EARLY_STOP = 1.0


def admissible_limit(n: int) -> int:
    """Largest admissible support scored on n runs: 0.6 n terms (the pool is small, so the LOO stays honest
    further along the path than on a full one; measured on the borehole, 50 runs)."""
    return max(2, int(0.6 * n))


def _admissible_choices(families, X, Vu, basis, q, max_order, energy, max_components,
                        step: int) -> list[GroupChoice]:
    values = univariate_values(families, X, max_order)
    qq = 1.0 if basis == "total" else q
    out = []
    for g in range(Vu.shape[1]):
        rows, err = admissible_support(values, Vu[:, g, :], max_order, qq, energy, max_components, step)
        degree = int(rows.sum(axis=1).max(initial=0))
        out.append(GroupChoice(degree, rows, err, [(degree, -1, len(rows), err)], f"admissible{step}"))
    return out


def _sort_rows(rows: np.ndarray) -> np.ndarray:
    """Unique multi-indices, constant first, by total degree then reverse lexicographic (as fmuq.chaos.indices)."""
    rows = np.unique(np.asarray(rows, int), axis=0)
    keys = sorted(range(len(rows)), key=lambda i: (int(rows[i].sum()), tuple(-v for v in rows[i])))
    return rows[keys]


def sparse_fit(families: Sequence, xi: np.ndarray, values: np.ndarray, mask: np.ndarray | None = None, *,
               solver: str = "lars", basis: str = "hyperbolic", q: float = 0.75, min_order: int = 1,
               max_order: int = 10, patience: int = 2, max_candidates: int = 20000, energy: float = 0.9999,
               max_components: int = 10, per_time: bool = True) -> SparseFit:
    """Adaptive sparse chaos of values (runs,), (runs, T) or (runs, G, T) at the germ points xi (runs, d).

    Each of the G groups (outputs) gets its own support and degree, chosen on its T columns together; with
    per_time each column then uses the best of a few candidate supports (SparseFit.per_time says which).
    Runs outside mask or with any non-finite value are left out.
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown sparse solver {solver!r}; valid: {', '.join(SOLVERS)}")
    xi = np.atleast_2d(np.asarray(xi, float))
    if xi.shape[0] == 1 and len(families) == 1 and xi.shape[1] != 1:
        xi = xi.T
    values = np.asarray(values, float)
    runs, d = xi.shape
    if values.shape[:1] != (runs,):
        raise ValueError(f"values must have shape ({runs}, ...) to match xi, got {values.shape}")
    trailing = values.shape[1:]
    V = values.reshape(runs, 1, 1) if values.ndim == 1 else (
        values.reshape(runs, 1, -1) if values.ndim == 2 else values.reshape(runs, values.shape[1], -1))
    used = np.ones(runs, bool) if mask is None else np.asarray(mask, bool).reshape(-1)
    finite = np.isfinite(V).reshape(runs, -1).all(axis=1)
    warnings: list[str] = []
    if (used & ~finite).any():
        warnings.append(f"{int((used & ~finite).sum())} run(s) with non-finite values left out of the sparse fit")
    used = used & finite
    n = int(used.sum())
    if n < 3:
        raise ValueError(f"sparse chaos: only {n} usable run(s); need at least 3")
    X, Vu = xi[used], V[used]
    groups = Vu.shape[1]
    solvers = AUTO if solver == "auto" else ("admissible2", "admissible1") if solver in ("admissible", "sbl") \
        else (solver,)
    settings = {"basis": basis, "q": q, "min_order": min_order, "max_order": max_order, "patience": patience,
                "max_candidates": max_candidates, "energy": energy, "max_components": max_components}
    tried = _run_solvers(families, X, Vu, solvers, warnings, **settings)
    best = [choose_solver(families, X, Vu[:, g, :], [t[g] for t in tried if t[g] is not None])
            for g in range(groups)]
    if any(b is None for b in best):
        raise ValueError(f"sparse chaos: no candidate basis of degree >= {min_order} fits within "
                         f"{max_candidates} terms")
    placement = None
    if solver == "sbl":  # the paths' supports for the sequential design, then the evidence's for the estimate
        placement = _sort_rows(np.vstack([b.indices for b in best]))
        best = [bayes_choice(families, X, Vu[:, g, :], b, max_order, 1.0 if basis == "total" else q, energy,
                             max_components) for g, b in enumerate(best)]
    if per_time:
        supports = _candidate_supports(families, X, Vu, solvers, best, tried, warnings, settings)
    else:
        supports = [[(f"all times: {b.solver}", b.indices)] for b in best]
    picks = [choose_per_time(families, X, Vu[:, g, :], supports[g], _sort_rows) for g in range(groups)]
    fitted = _assemble(picks, list(best), n, used, trailing, warnings)
    fitted.placement = placement
    return fitted


PREFERENCE = ("admissible1", "admissible2", "lars", "omp")
"""The solvers from the smallest search to the largest: admissible1's candidates at each step are a subset of
admissible2's (jumps of 1 or 2 degrees), whose are a subset of the full candidate basis lars and omp search."""

ONE_SE = 1.0
"""choose_solver's margin in standard errors of the paired LOO difference (the one-standard-error rule)."""


def run_loo(families: Sequence, X: np.ndarray, Y: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Per run, its share of the time-aggregated corrected LOO of the OLS refit of Y (N, T) on the support rows:
    the error is the mean over runs (sum over times of (residual / (1 - leverage))^2, times the correction
    factor, over the sum of the variances)."""
    A = Basis(tuple(families), np.asarray(rows, int)).evaluate(X)
    n, p = A.shape
    variance = float(np.sum(np.var(Y, axis=0)))
    if p >= n or variance <= 0:
        return np.full(n, np.inf if variance > 0 else 0.0)
    Q, R = np.linalg.qr(A)
    lever = 1.0 - np.sum(Q**2, axis=1)
    if np.linalg.matrix_rank(R) < p or (lever <= 1e-10).any():
        return np.full(n, np.inf)
    residual = Y - Q @ (Q.T @ Y)
    trace = float(np.sum(np.linalg.inv(R) ** 2))
    return np.sum((residual / lever[:, None]) ** 2, axis=1) / variance * correction_factor(n, p, trace)


def choose_solver(families: Sequence, X: np.ndarray, Y: np.ndarray, choices: list[GroupChoice]) -> GroupChoice | None:
    """Of the solvers' supports for one output, the one from the smallest search (PREFERENCE) whose corrected
    LOO is within ONE_SE standard errors of the smallest, the difference taken run by run (paired).

    Why: a path that searched more candidates fits the very runs its LOO leaves out more closely, so its LOO is
    biased lower (on the 8-D borehole with 50 sequential runs, admissible2 beat admissible1 on the LOO while
    its variance was 1-2 % off on 8 of 180 designs); a small LOO difference is then noise and selection bias,
    not evidence. This is the one-standard-error rule of cross-validation (Hastie, Tibshirani & Friedman, The
    Elements of Statistical Learning, 7.10), applied to the paired per-run LOO terms.
    """
    if not choices:
        return None
    choices = sorted(choices, key=lambda c: PREFERENCE.index(c.solver))
    terms = [run_loo(families, X, Y, c.indices) for c in choices]
    means = np.array([t.mean() for t in terms])
    if not np.isfinite(means).any():
        return min(choices, key=lambda c: c.error)
    best = int(np.nanargmin(np.where(np.isfinite(means), means, np.nan)))
    for c, t in zip(choices, terms):
        if not np.isfinite(t).all():
            continue
        diff = t - terms[best]
        if diff.mean() <= ONE_SE * diff.std(ddof=1) / np.sqrt(len(diff)) + 1e-15 * max(means[best], 1e-300):
            return c
    return choices[best]


def bayes_choice(families, X, Y, choice: GroupChoice, order: int, q: float, energy: float,
                 max_components: int) -> GroupChoice:
    """The chosen support pruned and extended by sparse Bayesian learning (fmuq.chaos.sparse_bayes)."""
    rows = bayes_support(families, X, Y, choice.indices, order, q, energy, max_components)
    error = float(run_loo(families, X, Y, rows).mean())
    degree = int(rows.sum(axis=1).max(initial=0))
    return GroupChoice(degree, rows, error, choice.history + [(degree, -1, len(rows), error)], f"{choice.solver}+sbl")


def _run_solvers(families, X, Vu, solvers, warnings, *, basis, q, min_order, max_order, patience, max_candidates,
                 energy, max_components) -> list[list[GroupChoice | None]]:
    """Per solver, the time-aggregated choice of every group (column block Vu[:, g, :])."""
    tried: list[list[GroupChoice | None]] = []
    for name in solvers:
        if name.startswith("admissible"):
            tried.append(_admissible_choices(families, X, Vu, basis, q, max_order, energy, max_components,
                                             int(name[-1])))
        else:
            tried.append(_degree_adaptive_choices(families, X, Vu, name, basis, q, min_order, max_order, patience,
                                                  max_candidates, energy, max_components, warnings))
    return tried


def _candidate_supports(families, X, Vu, solvers, best, tried, warnings, settings
                        ) -> list[list[tuple[str, np.ndarray]]]:
    """Per group: the best aggregated support first (the default at every time), every other solver's, the
    best support on each group of times (fmuq.chaos.sparse_pertime.time_groups; a full path only if it searched
    at most GROUP_BREADTH candidate terms per run), the dense bases that fit."""
    n, groups = Vu.shape[0], Vu.shape[1]
    supports = [[(f"all times: {best[g].solver}", best[g].indices, searched(best[g]))] +
                [(f"all times: {t[g].solver}", t[g].indices, searched(t[g]))
                 for t in tried if t[g] is not None and t[g] is not best[g]]
                for g in range(groups)]
    owners, labels, blocks = [], [], []
    for g in range(groups):
        found = time_groups(Vu[:, g, :])
        if found:
            owners += [g] * len(found)
            labels += [label for label, _ in found]
            blocks.append(group_values(Vu[:, g, :], found))
    if blocks:
        pseudo = np.concatenate(blocks, axis=1)
        narrow = {**settings, "max_components": min(GROUP_COMPONENTS, settings["max_components"]),
                  "max_candidates": min(settings["max_candidates"], int(GROUP_BREADTH * n))}
        by_solver = _run_solvers(families, X, pseudo, solvers, [], **narrow)
        for j, g in enumerate(owners):
            pick = min((t[j] for t in by_solver if t[j] is not None and searched_within_cap(t[j], narrow)),
                       key=lambda c: c.error, default=None)
            if pick is not None:
                supports[g].append((f"{labels[j]}: {pick.solver}", pick.indices, searched(pick)))
    dense = dense_supports(X.shape[1], n, admissible_limit(n))
    return [s + dense for s in supports]


def _assemble(picks: list[PerTimeChoice], best: list[GroupChoice], n: int, used: np.ndarray, trailing: tuple,
              warnings: list[str]) -> SparseFit:
    """Coefficients on the union of the supports the times use (zeros elsewhere) and the chosen LOO."""
    groups, T = len(picks), len(picks[0].chosen)
    in_use = [[c for k, c in enumerate(p.candidates) if k in set(p.chosen.tolist())] for p in picks]
    indices = _sort_rows(np.vstack([c.indices for cands in in_use for c in cands]))
    row_of = {tuple(r): k for k, r in enumerate(indices)}
    coeffs = np.zeros((len(indices), groups, T))
    loo = np.zeros((groups, T))
    condition = 1.0
    for g, pick in enumerate(picks):
        for k, cand in enumerate(pick.candidates):
            at = pick.chosen == k
            if not at.any():
                continue
            coeffs[np.ix_([row_of[tuple(r)] for r in cand.indices], [g], np.flatnonzero(at))] = \
                cand.coefficients[:, at][:, None, :]
            loo[g, at] = cand.loo_error[at]
            condition = max(condition, cand.condition)
            warnings.extend(w for w in cand.warnings if w not in warnings)
    loo = np.where(np.isfinite(loo), loo, np.nan)
    return SparseFit(indices, coeffs.reshape((len(indices),) + trailing), loo.reshape(trailing), best, n, used,
                     condition, warnings, picks)
