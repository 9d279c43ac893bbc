"""Sparse Bayesian learning (fmuq.chaos.sparse_bayes): the fast evidence maximisation against brute-force
evidence, scikit-learn's ARDRegression (a peer implementation of the same model) and a known sparse polynomial."""

import numpy as np
import pytest

from fmuq import chaos
from fmuq.chaos.sparse_bayes import bayes_support, log_evidence, sbl
from fmuq.distributions import make_germ


def _linear(seed=3, n=80, p=20, noise=0.05):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, p))
    w = np.zeros(p)
    w[[1, 4, 9, 15]] = [2.0, -1.5, 1.0, 0.5]
    return X, X @ w + noise * rng.normal(size=n) + 3.0, w


def test_the_optimum_is_a_local_maximum_of_the_brute_force_evidence():
    """L from the N x N covariance C (no fast update): lower when any alpha or the noise moves, and no inactive
    candidate raises it at any precision."""
    X, y, _ = _linear()
    fit = sbl(X, y)
    t = y - y.mean()
    L0 = log_evidence(X, t, fit.active, fit.alpha, fit.beta)
    assert L0 == pytest.approx(fit.evidence)
    for k in range(len(fit.active)):
        for factor in (1 / 1.3, 1.3):
            alpha = fit.alpha.copy()
            alpha[k] *= factor
            assert log_evidence(X, t, fit.active, alpha, fit.beta) < L0
    for factor in (1 / 1.1, 1.1):
        assert log_evidence(X, t, fit.active, fit.alpha, fit.beta * factor) < L0
    for m in np.setdiff1d(np.arange(X.shape[1]), fit.active):
        for alpha_m in np.logspace(-2, 8, 21):
            L = log_evidence(X, t, np.r_[fit.active, m], np.r_[fit.alpha, alpha_m], fit.beta)
            assert L < L0 + 1e-6


def test_agrees_with_scikit_learn_ard_regression():
    """Same model (one precision per coefficient, evidence-optimal noise), a different algorithm (sklearn
    re-estimates every precision at once): the same relevant terms and precisions, posterior mean and noise."""
    linear_model = pytest.importorskip("sklearn.linear_model")
    X, y, w = _linear()
    fit = sbl(X, y)
    sk = linear_model.ARDRegression(max_iter=100000, tol=1e-12, threshold_lambda=1e9).fit(X, y)
    relevant = np.sort(fit.active[fit.alpha < 100])
    assert relevant.tolist() == [1, 4, 9, 15] == np.flatnonzero(sk.lambda_ < 100).tolist()
    order = np.argsort(fit.active)
    mine = dict(zip(fit.active[order].tolist(), fit.alpha[order]))
    assert np.allclose([mine[j] for j in relevant], sk.lambda_[relevant], rtol=0.05)
    mean = np.zeros(X.shape[1])
    mean[fit.active] = fit.mean
    assert np.max(np.abs(mean - sk.coef_)) < 5e-3                 # measured 1.9e-3 (coefficients 0.5 .. 2)
    assert fit.beta ** -0.5 == pytest.approx(sk.alpha_ ** -0.5, rel=0.02)
    active = np.flatnonzero(sk.lambda_ < 1e9)
    assert fit.evidence >= log_evidence(X, y - y.mean(), active, sk.lambda_[active], sk.alpha_) - 1e-6


def test_recovers_a_sparse_polynomial_from_noisy_samples():
    """5 terms of a 35-term Legendre basis (4 inputs, degree 3), 80 noisy runs: the 5 largest posterior terms
    are the true ones, their means within 4 posterior standard deviations, the noise estimated within 30 %."""
    rng = np.random.default_rng(7)
    families = [make_germ("legendre").polynomials() for _ in range(4)]
    basis = chaos.Basis(families, chaos.total_order_indices(4, 3))
    X = rng.uniform(-1, 1, (80, 4))
    A = basis.evaluate(X)
    true = np.zeros(basis.n_terms)
    terms = [1, 3, 7, 12, 30]
    true[terms] = [1.0, -0.8, 0.5, 0.3, -0.2]
    sigma = 0.02
    y = A @ true + 1.5 + sigma * rng.normal(size=80)
    fit = sbl(A[:, 1:], y)
    top = fit.ranked(A[:, 1:])[:5] + 1
    assert sorted(top.tolist()) == terms
    at = {int(j) + 1: k for k, j in enumerate(fit.active)}
    sd = np.sqrt(np.diag(fit.covariance))
    for j in terms:
        assert abs(fit.mean[at[j]] - true[j]) < 4 * sd[at[j]]
    assert fit.beta ** -0.5 == pytest.approx(sigma, rel=0.3)


def test_bayes_support_keeps_the_constant_first_and_stays_within_the_candidates():
    """A support and its forward neighbours; the constant row first, every kept row one of the candidates."""
    from fmuq.chaos.sequential import forward_neighbours
    rng = np.random.default_rng(2)
    families = [make_germ("legendre").polynomials() for _ in range(3)]
    X = rng.uniform(-1, 1, (40, 3))
    y = X[:, 0] + 0.5 * X[:, 0] * X[:, 1] + 0.2 * (1.5 * X[:, 2] ** 2 - 0.5)
    rows = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    kept = bayes_support(families, X, np.column_stack([y, 2 * y]), rows, order=3, q=1.0)
    allowed = {tuple(r) for r in np.vstack([rows, forward_neighbours(rows, 3)])}
    assert tuple(kept[0]) == (0, 0, 0) and all(tuple(r) in allowed for r in kept)
    assert {(1, 0, 0), (1, 1, 0), (0, 0, 2)} <= {tuple(r) for r in kept}


def _sequential_sbl_borehole(rule, seed, points=50):
    """The sequential design of tests/test_sparse.py with solver sbl: runs placed for the paths' supports."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    import borehole
    from fmuq.chaos.sequential import initial_points, sequential_design
    from fmuq.chaos.sparse_fit import sparse_fit
    dists = borehole.distributions()
    germs = [d.germ for d in dists]
    families = [g.polynomials() for g in germs]

    def fitted(xi, y):
        return sparse_fit(families, xi, y, solver="sbl", basis="hyperbolic", q=0.75, max_order=6)

    xi0 = np.asarray(chaos.design_nodes(rule, initial_points(points), germs, seed=seed), float)
    xi, y = sequential_design(families, germs, xi0, lambda x: borehole.at_germs(x, dists), points, 5,
                              lambda x, v: fitted(x, v).placed, 6, 0.75, seed)
    return borehole, xi, fitted(xi, y)


@pytest.mark.slow
def test_borehole_sequential_design_with_the_evidence_step():
    """solver sbl, 30 + 4 x 5 runs, the 30 designs of tests/test_sparse.py's admissible test (there 28 of 30
    within 1 %, worst 2.2 %, first order worst 0.0086), against the tensor Gauss reference (bench/borehole.py)."""
    var_err, s1_err = [], []
    for rule in ("lhs", "sobol", "halton"):
        for seed in range(10):
            borehole, _, sf = _sequential_sbl_borehole(rule, seed)
            _, var, first = borehole.reference()
            s1, _ = chaos.sobol_indices(sf.coefficients, sf.indices)
            var_err.append(abs(np.sum(sf.coefficients[1:] ** 2) / var - 1))
            s1_err.append(np.max(np.abs(s1 - first)))
            assert sf.placement is not None and len(sf.placement) < len(sf.indices) + 20
    var_err, s1_err = np.array(var_err), np.array(s1_err)
    # measured: 29 of 30 within 1 %, median 0.25 %, worst 1.64 %; first order median 0.0011, worst 0.0065
    assert np.sum(var_err < 0.01) >= 29 and var_err.max() < 0.018 and np.median(var_err) < 0.003
    assert s1_err.max() < 0.008


def test_sequential_study_with_solver_sbl_places_runs_for_the_paths_supports():
    """The study loop (fmuq.refine_sequential) equals sequential_design with placed supports; the statistics
    carry sparse_placement and the std of the evidence step's fit."""
    import test_sparse as ts
    from fmuq.refine import refine
    options = {"solver": "sbl", "points": 40, "sequential": True, "rule": "sobol", "seed": 2, "order": 6}
    refinement, _, results = refine(ts._borehole_method_study(options), ts._borehole_provider)
    assert [s.runs for s in refinement.steps] == [25, 30, 35, 40, 41]
    borehole, xi, sf = _sequential_sbl_borehole("sobol", 2, points=40)
    stored = np.column_stack([results[f"xi_{n}"].values for n in borehole.NAMES])[1:]
    assert np.array_equal(stored, xi)              # placed for sparse_placement, not for multi_index
    from fmuq.refine import analyze_adaptive
    stats = analyze_adaptive(results, ts._borehole_method_study(options))
    assert "sparse_placement" in stats and stats.attrs["solver"] == "sbl"
    assert float(stats["std"].values.ravel()[0]) ** 2 == pytest.approx(np.sum(sf.coefficients[1:] ** 2), rel=1e-9)
