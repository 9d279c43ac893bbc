"""Confidence intervals of a sample's mean and standard deviation, vectorised over every output and time.

Both intervals are Hall's (1992) skewness-corrected Student t interval for a mean, which removes the
first-order error that a skewed sample puts into the plain t interval:

    T = (m - mu) / se,   Q(T) = T + a T^2 / 3 + a^2 T^3 / 27 + a / 6 ~ t_{n-1},   a = G1 / sqrt(n)

(G1 the adjusted sample skewness of the averaged values); Q is monotone and inverted in closed form.
- mean: applied to the values themselves;
- std: applied to the jackknife pseudo-values of the unbiased variance s^2 (whose mean is s^2 and whose
  variance / n is the jackknife variance of s^2), then the square root of the bounds. This carries the
  kurtosis (through the spread of the pseudo-values) and the skewness of s^2 that a symmetric delta-method
  interval misses.

Coverage of nominal 95 % over 4000 (n = 1000: 2000) seeded samples (tests/test_credible_statistics.py):
    mean: lognormal(0, 0.5) 0.946 / 0.952 / 0.953 and chi-square(1) 0.945 / 0.949 / 0.948 at n = 50 / 200 / 1000;
    std:  lognormal(0, 0.5) 0.912 / 0.932 / 0.941 and chi-square(1) 0.935 / 0.941 / 0.948.
For comparison the delta-method std interval gave 0.81 / 0.88 / 0.93 and 0.79 / 0.88 / 0.92, Bonett's
(2006) log interval 0.90 / 0.92 / 0.94 and 0.89 / 0.92 / 0.95, a studentised bootstrap of log s 0.915 /
0.925 / 0.92 and 0.90 / 0.93 / -, BCa 0.86 / 0.92 and 0.82 / 0.90: no standard method we tried reaches 0.93
for the lognormal std at n = 50 (the sample rarely holds the tail that sets the std).
The formulas assume independent draws; for quasi-random sampling (sobol, halton, lhs) they are conservative.
"""

from __future__ import annotations

import numpy as np
from scipy import stats


def _hall_interval(y: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Hall's skewness-corrected t interval for E[y] over axis 0 of y (n, ...)."""
    n = y.shape[0]
    m = y.mean(axis=0)
    d = y - m
    m2 = (d**2).mean(axis=0)
    m3 = (d**3).mean(axis=0)
    s = np.sqrt(m2 * n / (n - 1))
    se = s / np.sqrt(n)
    with np.errstate(divide="ignore", invalid="ignore"):
        g1 = np.where(m2 > 0, m3 / m2**1.5, 0.0) * (np.sqrt(n * (n - 1)) / (n - 2) if n > 2 else 1.0)
    a = g1 / np.sqrt(n)
    q = float(stats.t.ppf(0.5 + confidence / 2, n - 1))

    def inverse(t: float) -> np.ndarray:
        u = t - a / 6
        small = np.abs(a) < 1e-6
        safe = np.where(small, 1.0, a)
        exact = (np.cbrt(1 + safe * u) - 1) / (safe / 3)
        return np.where(small, u - a * u**2 / 3, exact)

    return m - se * inverse(q), m - se * inverse(-q)


def mean_interval(values, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the mean over axis 0 of values (n, ...), n >= 2; degenerate where values are equal."""
    values = np.asarray(values, dtype=float)
    if values.shape[0] < 2:
        raise ValueError(f"a confidence interval needs n >= 2 values, got {values.shape[0]}")
    return _hall_interval(values, confidence)


def variance_pseudovalues(values: np.ndarray) -> np.ndarray:
    """Jackknife pseudo-values n s^2 - (n - 1) s^2_(-i) of the unbiased variance (n, ...), n >= 3."""
    n = values.shape[0]
    d2 = (values - values.mean(axis=0)) ** 2
    s2 = d2.sum(axis=0) / (n - 1)
    s2_without = ((n - 1) * s2 - n / (n - 1) * d2) / (n - 2)
    return n * s2 - (n - 1) * s2_without


def std_interval(values, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the standard deviation over axis 0 of values (n, ...), n >= 3."""
    values = np.asarray(values, dtype=float)
    if values.shape[0] < 3:
        raise ValueError(f"a std confidence interval needs n >= 3 values, got {values.shape[0]}")
    lo, hi = _hall_interval(variance_pseudovalues(values), confidence)
    return np.sqrt(np.maximum(lo, 0.0)), np.sqrt(np.maximum(hi, 0.0))
