"""fmuq.chaos against independent truths: scipy/numpy polynomials and quadrature, analytic moments."""

from math import comb, factorial

import numpy as np
import pytest
from numpy.polynomial import hermite_e, legendre
from scipy import special, stats

from fmuq import chaos
from fmuq.distributions import Germ, make_distribution

FAMILIES = {
    "legendre": (chaos.Legendre(), lambda n: special.roots_legendre(n)),
    "hermite": (chaos.Hermite(), lambda n: special.roots_hermitenorm(n)),
    # Beta(alpha, beta) germ <-> Jacobi exponents a = beta - 1, b = alpha - 1
    "jacobi22": (chaos.Jacobi(2, 2), lambda n: special.roots_jacobi(n, 1, 1)),
    "jacobi55": (chaos.Jacobi(5, 5), lambda n: special.roots_jacobi(n, 4, 4)),
    "jacobi25": (chaos.Jacobi(2, 5), lambda n: special.roots_jacobi(n, 4, 1)),
    "jacobi_arcsine": (chaos.Jacobi(0.5, 0.5), lambda n: special.roots_jacobi(n, -0.5, -0.5)),
    "laguerre1": (chaos.Laguerre(1.0), lambda n: special.roots_genlaguerre(n, 0.0)),
    "laguerre3.5": (chaos.Laguerre(3.5), lambda n: special.roots_genlaguerre(n, 2.5)),
}
ISHIGAMI_A, ISHIGAMI_B = 7.0, 0.1


# ---------------------------------------------------------------- families


@pytest.mark.parametrize("order", [5, 25])
@pytest.mark.parametrize("key", FAMILIES)
def test_orthonormal_by_scipy_gauss_quadrature(key, order):
    """Gram matrix under scipy's Gauss rule (exact for degree 2 order) is the identity to 1e-12."""
    fam, roots = FAMILIES[key]
    x, w = roots(order + 1)
    w = w / w.sum()
    V = fam.evaluate(x, order)
    gram = V.T @ (w[:, None] * V)
    assert np.abs(gram - np.eye(order + 1)).max() < 1e-12


@pytest.mark.parametrize("key", FAMILIES)
def test_gauss_rule_matches_scipy(key):
    fam, roots = FAMILIES[key]
    x_ref, w_ref = roots(22)
    x, w = fam.gauss(22)
    np.testing.assert_allclose(x, x_ref, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(w, w_ref / w_ref.sum(), rtol=1e-9, atol=1e-15)
    assert w.sum() == pytest.approx(1.0, abs=1e-14)


def test_legendre_and_hermite_match_numpy_polynomial():
    x = np.linspace(-1, 1, 101)
    V = chaos.Legendre().evaluate(x, 22)
    for n in range(23):
        ref = np.sqrt(2 * n + 1) * legendre.legval(x, np.eye(23)[n])
        np.testing.assert_allclose(V[:, n], ref, rtol=1e-11, atol=1e-11)
    z = np.linspace(-6, 6, 121)
    H = chaos.Hermite().evaluate(z, 22)
    for n in range(23):
        ref = hermite_e.hermeval(z, np.eye(23)[n]) / np.sqrt(float(factorial(n)))
        np.testing.assert_allclose(H[:, n], ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


def test_jacobi_one_one_is_legendre_and_errors():
    x = np.linspace(-1, 1, 9)
    np.testing.assert_allclose(chaos.Jacobi(1, 1).evaluate(x, 12), chaos.Legendre().evaluate(x, 12), atol=1e-13)
    with pytest.raises(ValueError, match="alpha > 0"):
        chaos.Jacobi(0, 1)
    with pytest.raises(ValueError, match="order must be >= 0"):
        chaos.Hermite().evaluate(x, -1)


def test_roots_are_zeros_of_next_polynomial():
    """The reference's collocation points: roots of the (P+1)-th polynomial."""
    for fam in (chaos.Legendre(), chaos.Hermite(), chaos.Jacobi(5, 5), chaos.Laguerre(2.0)):
        r = fam.roots(9)
        assert np.abs(fam.evaluate(r, 9)[:, 9]).max() < 1e-10


# ---------------------------------------------------------------- indices and basis


def test_index_sets():
    for d, p in [(1, 4), (2, 3), (3, 10), (5, 3)]:
        idx = chaos.total_order_indices(d, p)
        assert idx.shape == (comb(d + p, p), d)
        assert len({tuple(r) for r in idx}) == len(idx)
        assert idx.sum(axis=1).max() == p
        assert (idx[0] == 0).all() and (idx[1:d + 1] == np.eye(d, dtype=int)).all()
        assert (np.diff(idx.sum(axis=1)) >= 0).all()
    assert chaos.tensor_indices(3, 2).shape == (27, 3)
    # hyperbolic: q = 1 is total order; q < 1 keeps all pure terms, drops high interactions
    np.testing.assert_array_equal(chaos.hyperbolic_indices(3, 5, 1.0), chaos.total_order_indices(3, 5))
    hyp = chaos.hyperbolic_indices(2, 4, 0.5)
    brute = [(i, j) for i in range(5) for j in range(5) if (i**0.5 + j**0.5) ** 2 <= 4 + 1e-9]
    assert {tuple(r) for r in hyp} == set(brute)
    assert chaos.order_for_terms(1, 5) == 4
    assert chaos.order_for_terms(3, 10) == 2
    with pytest.raises(ValueError, match="nearest: 4 \\(order 1\\) or 10 \\(order 2\\)"):
        chaos.order_for_terms(3, 7)


def test_basis_orthonormal_by_tensor_gauss():
    germs = [Germ("legendre"), Germ("hermite"), Germ("jacobi", {"alpha": 2, "beta": 5}),
             Germ("laguerre", {"shape": 3})]
    basis = chaos.Basis.for_germs(germs, 3)
    nodes, weights = chaos.gauss_design(germs, 3)
    assert nodes.shape == (4**4, 4) and weights.sum() == pytest.approx(1.0)
    A = basis.evaluate(nodes)
    assert np.abs(A.T @ (weights[:, None] * A) - np.eye(basis.n_terms)).max() < 1e-12


# ---------------------------------------------------------------- designs


def test_designs_reproducible_and_in_support():
    germs = [Germ("legendre"), Germ("hermite"), Germ("jacobi", {"alpha": 5, "beta": 5})]
    for rule in ("hammersley", "sobol", "halton", "lhs", "lhs_cd", "random"):
        a = chaos.design_nodes(rule, 50, germs, seed=3)
        np.testing.assert_array_equal(a, chaos.design_nodes(rule, 50, germs, seed=3))
        assert a.shape == (50, 3) and np.isfinite(a).all()
        assert (np.abs(a[:, 0]) < 1).all() and (np.abs(a[:, 2]) < 1).all()
    g = chaos.design_nodes("gauss", 0, germs[:2], order=4)
    assert g.shape == (25, 2)
    np.testing.assert_allclose(np.unique(g[:, 1]), special.roots_hermitenorm(5)[0], atol=1e-13)
    # Hammersley: k/(N+1) first coordinate, base-2 radical inverse second
    h = chaos.hammersley(4, 2)
    np.testing.assert_allclose(h, [[0.2, 0.5], [0.4, 0.25], [0.6, 0.75], [0.8, 0.125]])
    with pytest.raises(ValueError, match="unknown design rule 'grid'"):
        chaos.design_nodes("grid", 5, germs)


def test_lhs_cd_is_a_latin_hypercube_of_lower_discrepancy():
    """lhs_cd keeps one point per stratum in every coordinate and lowers scipy's centred discrepancy of
    the plain LHS of the same seed (what the swaps optimise), for each of several seeds."""
    from scipy.stats import qmc
    n, d = 40, 6
    for seed in range(4):
        u = chaos.unit_design("lhs_cd", n, d, seed=seed)
        for k in range(d):
            np.testing.assert_array_equal(np.sort(np.floor(u[:, k] * n)), np.arange(n))
        plain = chaos.unit_design("lhs", n, d, seed=seed)
        assert qmc.discrepancy(u, method="CD") < qmc.discrepancy(plain, method="CD")


def test_rank_deficient_design_refused():
    basis = chaos.Basis.for_germs([Germ("hermite")], 4)
    xi = np.repeat([-1.0, 0.0, 1.0], 5)  # 15 nodes but only 3 distinct: rank 3 < 5 terms
    A = basis.evaluate(xi)
    with pytest.raises(chaos.DesignError, match="rank deficient: rank 3 < 5 terms"):
        chaos.check_design(A)
    with pytest.raises(chaos.DesignError, match="only 3 distinct node\\(s\\) among 15 runs for 5 terms"):
        chaos.fit(A, np.ones(15))
    with pytest.raises(chaos.DesignError, match="3 nodes for 5 terms"):
        chaos.check_design(A[:3])
    assert chaos.condition_number(A) > 1e12
    good = basis.evaluate(chaos.design_nodes("hammersley", 15, [Germ("hermite")]))
    assert chaos.check_design(good) == pytest.approx(chaos.condition_number(good))


# ---------------------------------------------------------------- fit


def _truth_polynomial(germ, n):
    """Orthonormal polynomial of degree n from scipy.special, normalised by quadrature under the germ pdf."""
    if germ.family == "legendre":
        p = special.legendre(n)
    elif germ.family == "hermite":
        p = special.hermitenorm(n)
    elif germ.family == "jacobi":
        p = special.jacobi(n, germ.params["beta"] - 1, germ.params["alpha"] - 1)
    else:
        p = special.genlaguerre(n, germ.params["shape"] - 1)
    x, w = germ.polynomials().gauss(n + 2)
    norm = np.sqrt(np.sum(w * p(x) ** 2))
    return lambda t: np.sign(p.coeffs[0]) * p(t) / norm


def test_exact_polynomial_recovery_generic_design():
    germs = [Germ("legendre"), Germ("hermite"), Germ("jacobi", {"alpha": 2, "beta": 5}),
             Germ("laguerre", {"shape": 3})]
    idx = chaos.total_order_indices(4, 3)
    rng = np.random.default_rng(11)
    c_true = rng.normal(size=len(idx))
    xi = chaos.design_nodes("sobol", 2 * len(idx), germs, seed=5)
    truth = {(k, n): _truth_polynomial(g, n) for k, g in enumerate(germs) for n in range(4)}
    y = sum(c * np.prod([truth[k, n](xi[:, k]) for k, n in enumerate(row)], axis=0)
            for c, row in zip(c_true, idx))
    basis = chaos.Basis.for_germs(germs, 3)
    f = chaos.fit(basis.evaluate(xi), y)
    assert np.abs(f.coefficients - c_true).max() < 1e-10
    assert f.loo_error < 1e-20
    assert f.warnings == []


def test_fit_vectorised_equals_per_column_lstsq_and_brute_force_loo():
    germs = [Germ("hermite")]
    basis = chaos.Basis.for_germs(germs, 4)
    xi = chaos.design_nodes("hammersley", 15, germs)
    A = basis.evaluate(xi)
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 1000)
    x = xi[:, 0]
    values = np.stack([np.sin(3 * t[None, :] + x[:, None]), np.exp(0.3 * x[:, None] * t[None, :]),
                       x[:, None] ** 2 * t, rng.normal(size=(15, 1000))], axis=-1)
    f = chaos.fit(A, values)
    assert f.coefficients.shape == (5, 1000, 4) and f.loo_error.shape == (1000, 4)
    for ti, oi in [(0, 0), (500, 1), (999, 2), (123, 3)]:
        y = values[:, ti, oi]
        np.testing.assert_allclose(f.coefficients[:, ti, oi], np.linalg.lstsq(A, y, rcond=None)[0],
                                   rtol=1e-10, atol=1e-12)
        # closed-form LOO == refitting without each run in turn
        loo = [y[i] - A[i] @ np.linalg.lstsq(np.delete(A, i, 0), np.delete(y, i), rcond=None)[0]
               for i in range(15)]
        expected = np.mean(np.square(loo)) / np.var(y)
        assert f.loo_error[ti, oi] == pytest.approx(expected, rel=1e-8)
    # constant outputs (e.g. every run identical at t = 0): LOO error is defined as 0, not 0/0
    assert f.loo_error[0, 2] == 0.0


def test_loo_zero_for_polynomial_large_for_discontinuity():
    germs = [Germ("legendre")]
    basis = chaos.Basis.for_germs(germs, 4)
    xi = chaos.design_nodes("hammersley", 15, germs)[:, 0]
    A = basis.evaluate(xi)
    poly = chaos.fit(A, 1 + xi - 2 * xi**3 + 0.5 * xi**4)
    step = chaos.fit(A, np.where(xi > 0.1, 1.0, 0.0))
    assert poly.loo_error < 1e-24
    assert step.loo_error > 0.1  # measured 0.37: the step is far outside the basis
    assert step.loo_error > 1e20 * poly.loo_error


def test_subset_fit_warns_and_refuses():
    germs = [Germ("hermite")]
    basis = chaos.Basis.for_germs(germs, 4)
    xi = chaos.design_nodes("hammersley", 15, germs)[:, 0]
    A = basis.evaluate(xi)
    y = np.exp(xi)
    full = chaos.fit(A, y)
    assert full.warnings == [] and full.n_used == 15
    few = np.zeros(15, bool)
    few[[0, 3, 7, 10, 13, 14]] = True
    f = chaos.fit(A, y, mask=few)
    assert f.n_used == 6 and any("fit on 6 of 15 runs" in w for w in f.warnings)
    clustered = np.zeros(15, bool)
    clustered[5:13] = True  # 8 runs, but all in the middle of the germ range
    f = chaos.fit(A, y, mask=clustered)
    assert any("ill-conditioned" in w for w in f.warnings), f.warnings
    exact = np.zeros(15, bool)
    exact[[0, 4, 7, 10, 14]] = True
    f = chaos.fit(A, y, mask=exact)
    assert np.isnan(f.loo_error) and any("LOO error undefined" in w for w in f.warnings)
    with pytest.raises(chaos.DesignError, match="only 4 usable run\\(s\\) for 5 terms"):
        chaos.fit(A, y, mask=np.arange(15) < 4)
    # failed runs arrive as NaN: they are left out, with a warning
    y_nan = y.copy()
    y_nan[2] = np.nan
    f = chaos.fit(A, y_nan)
    assert f.n_used == 14 and not f.used[2] and any("non-finite" in w for w in f.warnings)


# ---------------------------------------------------------------- the reference work's 1-D setup


def _reference_setup():
    germs = [Germ("hermite")]
    basis = chaos.Basis.for_germs(germs, chaos.order_for_terms(1, 5))
    xi = chaos.design_nodes("hammersley", 15, germs)
    return germs, basis, xi


def test_reference_linear_exact():
    germs, basis, xi = _reference_setup()
    mu, sigma = 9.81, 0.37
    f = chaos.fit(basis.evaluate(xi), mu + sigma * xi[:, 0])
    assert abs(chaos.mean(f.coefficients) - mu) < 1e-12
    assert abs(chaos.std(f.coefficients) - sigma) < 1e-12
    assert f.loo_error < 1e-25


def test_reference_exp_biased_and_flagged_by_loo():
    """5 terms on 15 Hammersley nodes (|xi| <= 1.53): std of exp(xi) is 8.4 % low, mean 0.75 % low."""
    germs, basis, xi = _reference_setup()
    m_true, s_true = np.exp(0.5), np.sqrt((np.e - 1) * np.e)
    f = chaos.fit(basis.evaluate(xi), np.exp(xi[:, 0]))
    mean_bias = chaos.mean(f.coefficients) / m_true - 1
    std_bias = chaos.std(f.coefficients) / s_true - 1
    assert mean_bias == pytest.approx(-0.00747, abs=5e-5)
    assert std_bias == pytest.approx(-0.0835, abs=5e-4)
    # the LOO error flags the misfit: ~2.4e-4 against < 1e-25 for the linear case above
    assert f.loo_error > 1e-4
    # the 4000 surrogate samples (psi = k / 4001 through the inverse CDF) show the same low spread
    samples = chaos.sample_surrogate(basis, f.coefficients, germs)
    assert samples.shape == (4000,)
    assert np.std(samples) < 0.95 * s_true


def test_order8_gauss_hermite_accurate():
    germs = [Germ("hermite")]
    basis = chaos.Basis.for_germs(germs, 8)
    xi = chaos.design_nodes("gauss", 0, germs, order=8)
    f = chaos.fit(basis.evaluate(xi), np.exp(xi[:, 0]))
    assert abs(chaos.mean(f.coefficients) - np.exp(0.5)) < 1e-4
    assert abs(chaos.std(f.coefficients) - np.sqrt((np.e - 1) * np.e)) < 1e-4  # measured 9.0e-6
    # interpolation (9 nodes, 9 terms): LOO is undefined and says so, nothing else is flagged
    assert np.isnan(f.loo_error) and len(f.warnings) == 1 and "LOO error undefined" in f.warnings[0]


# ---------------------------------------------------------------- Ishigami and Sobol indices


def _ishigami(x):
    a, b = ISHIGAMI_A, ISHIGAMI_B
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def _ishigami_truth():
    a, b = ISHIGAMI_A, ISHIGAMI_B
    var = a**2 / 8 + b * np.pi**4 / 5 + b**2 * np.pi**8 / 18 + 0.5
    v1 = 0.5 * (1 + b * np.pi**4 / 5) ** 2
    v13 = b**2 * np.pi**8 * (1 / 18 - 1 / 50)
    return var, np.array([v1, a**2 / 8, 0.0]) / var, v13 / var


@pytest.mark.parametrize("rule", ["sobol", "lhs"])
def test_ishigami(rule):
    dist = make_distribution("uniform", lower=-np.pi, upper=np.pi)
    germs = [dist.germ] * 3
    basis = chaos.Basis.for_germs(germs, 10)  # total order 10: 286 terms
    xi = chaos.design_nodes(rule, 2 * basis.n_terms, germs, seed=1)  # 2x oversampling
    f = chaos.fit(basis.evaluate(xi), _ishigami(dist.to_physical(xi)))
    var, s1_true, st3_true = _ishigami_truth()
    assert chaos.mean(f.coefficients) == pytest.approx(3.5, rel=0.01)
    assert chaos.variance(f.coefficients) == pytest.approx(var, rel=0.01)
    s1, st = chaos.sobol_indices(f.coefficients, basis.indices)
    np.testing.assert_allclose(s1, s1_true, atol=0.01)
    assert abs(st[2] - st3_true) < 0.01
    assert abs(st[1] - s1_true[1]) < 0.01  # x2 has no interactions
    # groups: {x1, x3} as one variable (as for the modes of one KL input)
    g1, gt = chaos.sobol_indices(f.coefficients, basis.indices, groups=[[0, 2], [1]])
    assert g1[0] == pytest.approx(1 - s1_true[1], abs=0.01)
    assert gt[1] == pytest.approx(s1_true[1], abs=0.01)


def test_sobol_exact_small_case():
    """y = phi_1(x0) + 2 phi_1(x1) + 3 phi_1(x0) phi_1(x1): V = 14, S1 = (1, 4)/14, ST = (10, 13)/14."""
    idx = chaos.total_order_indices(3, 2)
    c = np.zeros((len(idx), 2))
    for row, val in [((1, 0, 0), 1.0), ((0, 1, 0), 2.0), ((1, 1, 0), 3.0), ((0, 0, 0), 5.0)]:
        c[[tuple(r) for r in idx].index(row), 0] = val
    c[0, 1] = 7.0  # second column: a constant -> undefined indices
    s1, st = chaos.sobol_indices(c, idx)
    np.testing.assert_allclose(s1[:, 0], [1 / 14, 4 / 14, 0.0], atol=1e-15)
    np.testing.assert_allclose(st[:, 0], [10 / 14, 13 / 14, 0.0], atol=1e-15)
    assert np.isnan(s1[:, 1]).all() and np.isnan(st[:, 1]).all()
    g1, gt = chaos.sobol_indices(c, idx, groups=[[0, 1], [2]])
    np.testing.assert_allclose([g1[0, 0], gt[0, 0], g1[1, 0]], [1.0, 1.0, 0.0], atol=1e-15)
    with pytest.raises(ValueError, match="group"):
        chaos.sobol_indices(c, idx, groups=[[3]])


# ---------------------------------------------------------------- surrogate, sampling, KDE


def test_surrogate_and_sampling():
    germs = [Germ("hermite"), Germ("legendre")]
    basis = chaos.Basis.for_germs(germs, 2)
    rng = np.random.default_rng(2)
    c = rng.normal(size=(basis.n_terms, 3, 2))
    pts = rng.normal(size=(7, 2))
    out = chaos.surrogate(basis, c, pts)
    assert out.shape == (7, 3, 2)
    np.testing.assert_allclose(out[:, 1, 0], basis.evaluate(pts) @ c[:, 1, 0])
    s = chaos.sample_surrogate(basis, c, germs, n=4000)
    assert s.shape == (4000, 3, 2)
    # sample moments converge to the coefficient moments (deterministic quasi-random rule)
    np.testing.assert_allclose(s.mean(axis=0), chaos.mean(c), atol=0.02)
    np.testing.assert_allclose(s.std(axis=0), chaos.std(c), rtol=0.02)
    r1 = chaos.sample_surrogate(basis, c, germs, n=100, seed=4)
    np.testing.assert_array_equal(r1, chaos.sample_surrogate(basis, c, germs, n=100, seed=4))
    # 1-D reference rule: psi = k / (N + 1) through the inverse CDF
    nodes = chaos.surrogate_nodes([Germ("hermite")], 4000)
    np.testing.assert_allclose(nodes[:, 0], stats.norm.ppf(np.arange(1, 4001) / 4001))
    q = chaos.quantiles(s, [0.05, 0.5, 0.95])
    assert q.shape == (3, 3, 2) and (np.diff(q, axis=0) > 0).all()


def test_kde_pdf_against_normal():
    rng = np.random.default_rng(9)
    samples = np.stack([rng.normal(2.0, 0.5, 4000), rng.normal(-1.0, 2.0, 4000), np.full(4000, 3.0)], 1)
    grid = np.linspace(-8, 8, 401)
    dens = chaos.kde_pdf(samples, grid)
    assert dens.shape == (401, 3)
    for k, (m, s) in enumerate([(2.0, 0.5), (-1.0, 2.0)]):
        # the same estimator as scipy's gaussian_kde at our (Silverman) bandwidth
        h = chaos.bandwidth(samples[:, k:k + 1])[0]
        ref = stats.gaussian_kde(samples[:, k], bw_method=h / samples[:, k].std(ddof=1))(grid)
        np.testing.assert_allclose(dens[:, k], ref, rtol=1e-10, atol=1e-14)
        # and close to the true density (statistical error of 4000 samples)
        assert np.abs(dens[:, k] - stats.norm.pdf(grid, m, s)).max() < 0.1 * stats.norm.pdf(m, m, s)
        assert np.trapezoid(dens[:, k], grid) == pytest.approx(1.0, abs=1e-3)
    assert np.isnan(dens[:, 2]).all()  # no spread: no density
    per_col = chaos.kde_pdf(samples[:, :2], np.stack([grid, 2 * grid], axis=1))
    np.testing.assert_allclose(per_col[:, 0], dens[:, 0])


def test_demo_prints_ishigami_table(capsys):
    from fmuq.chaos.__main__ import analytic, main

    assert main([]) == 0
    out = capsys.readouterr().out
    assert "Ishigami (a=7, b=0.1)" in out and "286 terms, 572 sobol runs" in out
    rows = {line.split()[0]: [float(v) for v in line.split()[1:3]]
            for line in out.splitlines()[2:] if line.split() and line.split()[0] in analytic(7, 0.1)}
    assert set(rows) == set(analytic(7, 0.1))
    assert rows["mean"][1] == 3.5 and abs(rows["ST3"][1] - 0.2437) < 1e-4
    for key, (pce, ref) in rows.items():
        assert abs(pce - ref) <= 0.01 * max(1.0, abs(ref))
