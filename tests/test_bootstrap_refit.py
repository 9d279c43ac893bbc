"""The bootstrap's stacked refit operator against the per-replicate triangular solve it replaced."""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from fmuq.chaos.bootstrap import stacked_refit


def test_stacked_refit_equals_a_solve_per_replicate():
    rng = np.random.default_rng(2)
    for n, p, m in ((15, 5, 40), (40, 10, 7), (30, 12, 3)):
        A = rng.standard_normal((n, p)) * np.logspace(0, 3, p)      # columns of different scales
        Q, R = np.linalg.qr(A)
        Y = rng.standard_normal((n, m)) * 1e5
        ops, expected = [], []
        for _ in range(30):
            w = np.bincount(rng.integers(0, n, n), minlength=n).astype(float)
            Qw = Q * w[:, None]
            M = Qw.T @ Q
            if not np.linalg.eigvalsh(M)[0] > 1e-12 * np.linalg.eigvalsh(M)[-1]:
                continue
            Minv = np.linalg.inv(M)
            ops.append(Minv @ Qw.T)
            expected.append(solve_triangular(R, Minv @ (Qw.T @ Y)))      # the earlier formulation
        expected.append(solve_triangular(R, Q.T @ Y))
        got = (stacked_refit(R, ops + [Q.T]) @ Y).reshape(len(ops) + 1, p, m)
        scale = np.abs(np.stack(expected)).max()
        np.testing.assert_allclose(got, np.stack(expected), rtol=0, atol=1e-10 * scale)
        assert not np.array_equal(got[0], expected[1])                     # the test tells replicates apart
