"""The temporal density's histogram against numpy.histogram, column by column, including values that
fall exactly on bin edges (where a division-based bin index is most likely to be off by one)."""
from __future__ import annotations

import numpy as np

from fmuq.methods.statistics_dataset import _histogram_density


def test_histogram_density_equals_numpy_histogram():
    rng = np.random.default_rng(7)
    for _ in range(150):
        n, m, bins = int(rng.integers(1, 200)), int(rng.integers(1, 30)), int(rng.integers(1, 120))
        lo = rng.normal() * 10.0 ** rng.integers(-3, 7)
        hi = lo + (abs(rng.normal()) + 1e-3) * 10.0 ** rng.integers(-6, 6)
        edges = np.linspace(lo, hi, bins + 1)
        values = rng.uniform(lo, hi, (n, m))
        on_edge = rng.random((n, m)) < 0.3
        values[on_edge] = rng.choice(edges, size=int(on_edge.sum()))
        got = _histogram_density(values, edges)
        for j in range(m):
            expected, _ = np.histogram(values[:, j], bins=edges, density=False)
            np.testing.assert_array_equal(got[j], expected / (n * np.diff(edges)))
