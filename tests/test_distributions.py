"""fmuq.distributions against scipy.stats (the independent truth) and the germ <-> physical maps."""

import pickle

import numpy as np
import pytest
from scipy import integrate, stats

from fmuq.distributions import (DISTRIBUTION_PARAMETERS, DistributionError, Germ, make_distribution,
                                make_germ)

CASES = [
    ("uniform", dict(lower=2.0, upper=5.0), stats.uniform(loc=2.0, scale=3.0), "legendre"),
    ("normal", dict(mean=10.0, std=0.5), stats.norm(10.0, 0.5), "hermite"),
    ("beta", dict(alpha=2, beta=2, lower=-1.0, upper=3.0), stats.beta(2, 2, loc=-1.0, scale=4.0), "jacobi"),
    ("beta", dict(alpha=5, beta=5, lower=0.0, upper=1.0), stats.beta(5, 5), "jacobi"),
    ("beta", dict(alpha=2, beta=5, lower=1.0, upper=2.0), stats.beta(2, 5, loc=1.0), "jacobi"),
    ("gamma", dict(shape=3.0, scale=2.0, loc=1.0), stats.gamma(3.0, loc=1.0, scale=2.0), "laguerre"),
    ("lognormal", dict(mu=0.3, sigma=0.4), stats.lognorm(0.4, scale=np.exp(0.3)), "hermite"),
    ("scipy", dict(dist="weibull_min", germ="uniform", c=1.5, scale=2.0), stats.weibull_min(1.5, scale=2.0),
     "legendre"),
    ("scipy", dict(dist="gumbel_r", germ="normal", loc=1.0, scale=0.3), stats.gumbel_r(1.0, 0.3), "hermite"),
]
IDS = [f"{c[0]}-{i}" for i, c in enumerate(CASES)]


@pytest.mark.parametrize("name,params,ref,family", CASES, ids=IDS)
def test_matches_scipy(name, params, ref, family):
    dist = make_distribution(name, **params)
    assert dist.germ.family == family
    q = np.linspace(0.01, 0.99, 41)
    x = ref.ppf(q)
    np.testing.assert_allclose(dist.ppf(q), x, rtol=1e-12)
    np.testing.assert_allclose(dist.cdf(x), q, rtol=1e-12)
    np.testing.assert_allclose(dist.pdf(x), ref.pdf(x), rtol=1e-12)
    assert dist.mean == pytest.approx(ref.mean(), rel=1e-12)
    assert dist.std == pytest.approx(ref.std(), rel=1e-12)
    assert dist.support == tuple(ref.support())
    # sampling: seeded, reproducible, and distributed as the scipy reference (KS test)
    s1 = dist.sample(4000, np.random.default_rng(7))
    np.testing.assert_array_equal(s1, dist.sample(4000, np.random.default_rng(7)))
    assert stats.kstest(s1, ref.cdf).pvalue > 1e-3


@pytest.mark.parametrize("name,params,ref,family", CASES, ids=IDS)
def test_germ_physical_round_trip(name, params, ref, family):
    dist = make_distribution(name, **params)
    q = np.linspace(0.02, 0.98, 25)
    xi = dist.germ.ppf(q)
    x = dist.to_physical(xi)
    # the map is iso-probabilistic: the germ quantile q lands on the physical quantile q
    np.testing.assert_allclose(x, ref.ppf(q), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(dist.to_germ(x), xi, rtol=1e-9, atol=1e-12)
    # distributions travel to worker processes
    clone = pickle.loads(pickle.dumps(dist))
    np.testing.assert_array_equal(clone.to_physical(xi), x)


def test_jacobi_convention():
    """Beta(alpha, beta) germ on [-1, 1]: density ~ (1 - x)^(beta - 1) (1 + x)^(alpha - 1)."""
    g = make_germ("jacobi", alpha=2.0, beta=5.0)
    x = np.linspace(-0.95, 0.95, 11)
    raw = (1 - x) ** 4 * (1 + x) ** 1
    norm = integrate.quad(lambda t: (1 - t) ** 4 * (1 + t), -1, 1)[0]
    np.testing.assert_allclose(g.pdf(x), raw / norm, rtol=1e-12)
    assert g.support == (-1.0, 1.0)
    assert g.mean == pytest.approx(-1 + 2 * 2 / 7, rel=1e-12)


@pytest.mark.parametrize("germ,ref", [
    (Germ("legendre"), stats.uniform(-1, 2)),
    (Germ("hermite"), stats.norm()),
    (Germ("jacobi", {"alpha": 5, "beta": 5}), stats.beta(5, 5, loc=-1, scale=2)),
    (Germ("laguerre", {"shape": 2.5}), stats.gamma(2.5)),
])
def test_germ_polynomials_orthonormal_under_germ_pdf(germ, ref):
    """The germ's family is orthonormal for the germ's own density (scipy quad, independent of Gauss)."""
    fam = germ.polynomials()
    lo, hi = ref.support()
    order = 4
    gram = np.empty((order + 1, order + 1))
    for i in range(order + 1):
        for j in range(i, order + 1):
            gram[i, j] = gram[j, i] = integrate.quad(
                lambda t: np.prod(fam.evaluate([t], order)[0, [i, j]]) * ref.pdf(t),
                lo, hi, epsabs=1e-13, epsrel=1e-13, limit=200)[0]
    np.testing.assert_allclose(gram, np.eye(order + 1), atol=1e-9)
    assert germ.mean == pytest.approx(ref.mean())
    assert germ.std == pytest.approx(ref.std())


@pytest.mark.parametrize("name,params,match", [
    ("normal", dict(mean=0, std=0), "normal: std must be > 0, got 0"),
    ("normal", dict(mean=0, std=-1), "std must be > 0"),
    ("uniform", dict(lower=1, upper=1), "uniform: lower must be < upper"),
    ("beta", dict(alpha=0, beta=2, lower=0, upper=1), "beta: alpha must be > 0"),
    ("beta", dict(alpha=2, beta=-1, lower=0, upper=1), "beta: beta must be > 0"),
    ("beta", dict(alpha=2, beta=2, lower=3, upper=1), "lower must be < upper"),
    ("gamma", dict(shape=-1, scale=1), "gamma: shape must be > 0"),
    ("lognormal", dict(mu=0, sigma=0), "lognormal: sigma must be > 0"),
    ("normal", dict(mean=0), "normal: missing parameter\\(s\\) std; expected mean, std"),
    ("normal", dict(mean=0, std=1, sd=2), "normal: unknown parameter\\(s\\) sd"),
    ("normal", dict(mean="a", std=1), "mean must be a number"),
    ("normal", dict(mean=float("nan"), std=1), "mean must be finite"),
    ("scipy", dict(dist="no_such"), "not a continuous distribution"),
    ("scipy", dict(dist="weibull_min", c=-1.0), "invalid parameter values"),
    ("scipy", dict(dist="weibull_min", c=1.0, germ="beta"), "germ must be 'uniform' or 'normal'"),
])
def test_invalid_parameters(name, params, match):
    with pytest.raises(DistributionError, match=match) as info:
        make_distribution(name, **params)
    assert "\n" not in str(info.value)
    assert isinstance(info.value, ValueError)


def test_unknown_name_lists_valid_names():
    with pytest.raises(DistributionError) as info:
        make_distribution("gauss", mean=0, std=1)
    msg = str(info.value)
    assert "unknown distribution 'gauss'" in msg and "\n" not in msg
    for name in DISTRIBUTION_PARAMETERS:
        assert name in msg


def test_germ_errors():
    with pytest.raises(DistributionError, match="unknown germ family 'chebyshev'; valid: legendre"):
        Germ("chebyshev")
    with pytest.raises(DistributionError, match="alpha must be > 0"):
        make_germ("jacobi", alpha=0, beta=1)
    with pytest.raises(DistributionError, match="takes no parameters"):
        make_germ("hermite", shape=2)
