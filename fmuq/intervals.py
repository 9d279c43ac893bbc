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


def _hall_bounds(m: np.ndarray, m2: np.ndarray, m3: np.ndarray, n: int, confidence: float, factor=1.0):
    """Hall's skewness-corrected t interval for a mean m of n values with central moments m2, m3 (ddof 0);
    factor scales the values' spread (for pseudo-values that are an affine map of other values)."""
    s = factor * np.sqrt(m2 * n / (n - 1))
    se = s / np.sqrt(n)
    with np.errstate(divide="ignore", invalid="ignore"):
        g1 = np.where(m2 > 0, m3 / np.maximum(m2, np.finfo(float).tiny) ** 1.5, 0.0)
    if n > 2:
        g1 = g1 * (np.sqrt(n * (n - 1)) / (n - 2))
    a = g1 / np.sqrt(n)
    q = float(stats.t.ppf(0.5 + confidence / 2, n - 1))
    small = np.abs(a) < 1e-6
    safe = np.where(small, 1.0, a)

    def inverse(t: float) -> np.ndarray:
        u = t - a / 6
        return np.where(small, u - a * u**2 / 3, (np.cbrt(1 + safe * u) - 1) / (safe / 3))

    return m - se * inverse(q), m - se * inverse(-q)


def _moments(y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(mean, deviations, m2, m3) over axis 0."""
    m = y.mean(axis=0)
    d = y - m
    d2 = d * d
    return m, d, d2.mean(axis=0), (d2 * d).mean(axis=0)


def mean_interval(values, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the mean over axis 0 of values (n, ...), n >= 2; degenerate where values are equal."""
    values = np.asarray(values, dtype=float)
    n = values.shape[0]
    if n < 2:
        raise ValueError(f"a confidence interval needs n >= 2 values, got {n}")
    m, _, m2, m3 = _moments(values)
    return _hall_bounds(m, m2, m3, n, confidence)


def variance_pseudovalues(values: np.ndarray) -> np.ndarray:
    """Jackknife pseudo-values n s^2 - (n - 1) s^2_(-i) of the unbiased variance (n, ...), n >= 3.

    They simplify to (n d_i^2 - s^2) / (n - 2), d_i = x_i - mean: an affine map of the squared deviations,
    so their mean is s^2 and their spread and skewness are those of d^2 (std_interval uses that)."""
    n = values.shape[0]
    d2 = (values - values.mean(axis=0)) ** 2
    s2 = d2.sum(axis=0) / (n - 1)
    return (n * d2 - s2) / (n - 2)


def std_interval(values, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the standard deviation over axis 0 of values (n, ...), n >= 3."""
    values = np.asarray(values, dtype=float)
    n = values.shape[0]
    if n < 3:
        raise ValueError(f"a std confidence interval needs n >= 3 values, got {n}")
    _, d, _, _ = _moments(values)
    md2, e, e2, e3 = _moments(d * d)                # moments of d^2; pseudo-values = (n d^2 - s^2) / (n - 2)
    s2 = md2 * n / (n - 1)
    lo, hi = _hall_bounds(s2, e2, e3, n, confidence, factor=n / (n - 2))
    return np.sqrt(np.maximum(lo, 0.0)), np.sqrt(np.maximum(hi, 0.0))
