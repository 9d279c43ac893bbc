"""Bootstrap confidence intervals of the chaos mean, std and Sobol indices: refit on resampled nodes.

The nodes are resampled with replacement as groups of repeated nodes (a cluster bootstrap: a run and its
twin stay together), each replicate is the weighted least-squares fit with the resampling counts as weights,
and the interval is the percentile interval of the replicates' statistics, widened about the full fit's
value by sqrt(N / (N - terms)) (N distinct nodes): the pairs bootstrap reproduces the HC0 sandwich variance
of least squares, which is low by (N - terms) / N; the factor is the HC1 correction (MacKinnon & White
1985). Over 300 random 40-node designs of a 10-term fit the mean interval covered the truth 0.91 of
the time without it, 0.93 with it (std: 0.94, 0.95). The replicates share one thin QR
of the used collocation matrix A = Q R: a replicate solves (Q^T W Q) d = Q^T W Y, c = R^-1 d, whose
conditioning is that of the resampled rows of Q (well-conditioned), not the square of A's. The fit stays
vectorised over every output and time; columns are processed in chunks to bound memory.

What it measures: how much the statistics move when the design's nodes are redrawn. That is the sampling
error of a random or quasi-random design; the truncation bias of a too-low order is not in it (that is the
LOO error's job).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.linalg import solve_triangular

from .statistics import roundoff_variance, sobol_indices


@dataclass
class BootstrapIntervals:
    """Percentile intervals (low, high), each (...) or (groups, ...) for the Sobol indices."""

    mean: tuple[np.ndarray, np.ndarray]
    std: tuple[np.ndarray, np.ndarray]
    sobol_first: tuple[np.ndarray, np.ndarray]
    sobol_total: tuple[np.ndarray, np.ndarray]
    n_boot: int          # replicates drawn (n_boot asked, capped by replicates_within)
    n_valid: int         # replicates whose resampled design could be fitted


MAX_WORK = 4e8
"""Multiply-adds the bootstrap may spend (about 0.3 s on one core); a large design gets fewer replicates."""
MIN_REPLICATES = 40


def replicates_within(n_boot: int, n: int, p: int, m: int) -> int:
    """n_boot, reduced (not below MIN_REPLICATES) so that n_boot refits cost at most MAX_WORK: one refit is
    Q^T W Q (n p^2), Q^T W Y (n p m) and the solve (p^2 m)."""
    per_refit = n * p * p + n * p * m + p * p * m
    return int(min(n_boot, max(MIN_REPLICATES, MAX_WORK // max(1, per_refit))))


def stacked_refit(R: np.ndarray, operators: list[np.ndarray]) -> np.ndarray:
    """R^-1 K for every operator K (terms, n) of the list, stacked: ((len * terms), n). A replicate's refit
    c = R^-1 (Q^T W Q)^-1 Q^T W Y is then one row block of (stacked @ Y): one matrix product per chunk
    of columns instead of a triangular solve per replicate and chunk (LAPACK calls that OpenBLAS's
    threads made 30x slower than the product on a busy machine). Same values to round-off
    (tests/test_bootstrap_refit.py)."""
    p, n = operators[0].shape
    solved = solve_triangular(R, np.hstack(operators))                  # (p, len * n)
    return solved.reshape(p, len(operators), n).transpose(1, 0, 2).reshape(-1, n)


def _widened(bounds: np.ndarray, point: np.ndarray, factor: float) -> np.ndarray:
    """Percentile bounds (2, ...) moved away from the point estimate by `factor` (HC1-style correction)."""
    return np.stack([point - factor * (point - bounds[0]), point + factor * (bounds[1] - point)])


def bootstrap_intervals(A: np.ndarray, values: np.ndarray, groups: np.ndarray, indices: np.ndarray,
                        sobol_groups: Sequence[Sequence[int]] | None = None, n_boot: int = 100,
                        confidence: float = 0.95, seed: int = 0, scale=None,
                        chunk_elements: int = 2_000_000) -> BootstrapIntervals:
    """Intervals over `n_boot` replicates for the used runs: A (n, terms), values (n, ...), groups (n,)
    labels of repeated nodes (chaos.fit's Fit.groups restricted to the used runs).

    A replicate whose resampled design is (numerically) rank deficient, cond(Q^T W Q) > 1e12, is dropped
    (BootstrapIntervals.n_valid counts the kept ones); with fewer than 10 kept the intervals are NaN.
    """
    A = np.asarray(A, float)
    n, p = A.shape
    trailing = np.shape(values)[1:]
    Y = np.asarray(values, float).reshape(n, -1)
    m = Y.shape[1]
    labels = np.unique(np.asarray(groups), return_inverse=True)[1]
    n_groups = int(labels.max()) + 1
    n_boot = replicates_within(n_boot, n, p, m)
    rng = np.random.default_rng(seed)
    Q, R = np.linalg.qr(A)
    solvers = []
    for _ in range(n_boot):
        drawn = np.bincount(rng.integers(0, n_groups, n_groups), minlength=n_groups)
        w = drawn[labels].astype(float)
        Qw = Q * w[:, None]
        M = Qw.T @ Q
        eig = np.linalg.eigvalsh(M)
        if not eig[0] > 1e-12 * eig[-1]:
            continue
        solvers.append(np.linalg.inv(M) @ Qw.T)
    n_valid = len(solvers)
    n_sobol = len(sobol_groups) if sobol_groups is not None else indices.shape[1]
    nan = np.full(m, np.nan)
    out = {key: (nan.copy(), nan.copy()) for key in ("mean", "std")}
    out.update({key: (np.full((n_sobol, m), np.nan), np.full((n_sobol, m), np.nan))
                for key in ("first", "total")})
    q = [0.5 - confidence / 2, 0.5 + confidence / 2]
    inflate = np.sqrt(n_groups / (n_groups - p)) if n_groups > p else np.nan
    if n_valid >= 10:
        col_scale = np.max(np.abs(Y), axis=0)
        if scale is not None:
            col_scale = np.maximum(col_scale, np.broadcast_to(np.asarray(scale, float), trailing).reshape(-1))
        refit = stacked_refit(R, solvers + [Q.T])       # the replicates, then the fit on all runs
        step = max(1, chunk_elements // max(1, n_valid * p))
        for lo in range(0, m, step):
            cols = slice(lo, min(m, lo + step))
            both = (refit @ Y[:, cols]).reshape(n_valid + 1, p, -1)
            c, full = both[:n_valid], both[n_valid]
            mean = c[:, 0]
            var = np.sum(c[:, 1:] ** 2, axis=1)
            flat = np.broadcast_to(roundoff_variance(np.var(Y[:, cols], axis=0), np.mean(Y[:, cols], axis=0),
                                                     col_scale[cols]), var.shape)
            point = {"mean": full[0], "std": np.sqrt(np.sum(full[1:] ** 2, axis=0))}
            for key, stat in (("mean", mean), ("std", np.sqrt(var))):
                bounds = _widened(np.quantile(stat, q, axis=0), point[key], inflate)
                out[key][0][cols], out[key][1][cols] = bounds
            coeffs = np.moveaxis(c, 0, 1).reshape(p, -1)                       # (terms, B * cols)
            first, total = sobol_indices(coeffs, indices, sobol_groups,
                                         scale=np.broadcast_to(col_scale[cols], var.shape).reshape(-1))
            full_first, full_total = sobol_indices(full, indices, sobol_groups, scale=col_scale[cols])
            for key, s, at in (("first", first, full_first), ("total", total, full_total)):
                s = s.reshape(n_sobol, n_valid, -1)
                s = np.where(flat[None], np.nan, s)
                with np.errstate(invalid="ignore"):
                    bounds = _widened(np.quantile(s, q, axis=1), at, inflate)
                out[key][0][:, cols], out[key][1][:, cols] = np.clip(bounds, 0.0, 1.0)

    def shaped(pair, lead=()):
        return tuple(x.reshape(lead + trailing) for x in pair)

    return BootstrapIntervals(shaped(out["mean"]), shaped(out["std"]), shaped(out["first"], (n_sobol,)),
                              shaped(out["total"], (n_sobol,)), int(n_boot), n_valid)
