"""Karhunen-Loeve expansion against independent truths: the analytic exponential-kernel spectrum, the kernel
itself (sampled covariance), and the fully correlated one-variable limit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from fmuq.kl import captured_variance, kl_modes, pointwise_variance, realise, trapezoid_weights


def analytic_exponential_eigenvalues(T: float, ell: float, count: int) -> np.ndarray:
    """Eigenvalues of exp(-|t-s|/ell) on an interval of length T (Van Trees; Ghanem & Spanos 1991, 2.3.3).

    On [-a, a], c = 1/ell: lambda = 2c / (omega^2 + c^2) with omega the roots of
      even modes  c cos(omega a) - omega sin(omega a) = 0,  omega in ((n-1) pi/a, (n-1/2) pi/a)
      odd modes   omega cos(omega a) + c sin(omega a) = 0,  omega in ((n-1/2) pi/a, n pi/a)
    (the tan-forms written without their poles so that brentq sees a sign change in each bracket).
    """
    a, c = T / 2.0, 1.0 / ell
    omegas = []
    eps = 1e-12
    for n in range(1, count + 1):
        lo, mid, hi = (n - 1) * np.pi / a, (n - 0.5) * np.pi / a, n * np.pi / a
        omegas.append(brentq(lambda w: c * np.cos(w * a) - w * np.sin(w * a), lo + eps, mid - eps))
        omegas.append(brentq(lambda w: w * np.cos(w * a) + c * np.sin(w * a), mid + eps, hi - eps))
    lam = np.sort(2.0 * c / (np.asarray(omegas) ** 2 + c**2))[::-1]
    return lam[:count]


@pytest.mark.parametrize("ell", [0.2, 1.0, 5.0])
def test_exponential_eigenvalues_match_analytic(ell):
    T = 2.0
    t = np.linspace(0.0, T, 801)
    lam, _ = kl_modes(t, "exponential", ell, 8)
    exact = analytic_exponential_eigenvalues(T, ell, 8)
    rel = np.abs(lam - exact) / exact
    assert np.max(rel) < 2e-4, (lam, exact)  # measured 2e-5 .. 3e-5


def test_eigenvalues_on_non_uniform_grid():
    """Trapezoid weights handle a graded grid: same spectrum as the uniform one within quadrature error."""
    T, ell = 2.0, 0.5
    u = np.linspace(0.0, 1.0, 600)
    t = T * u**1.5  # fine near 0, coarse near T
    lam, modes = kl_modes(t, "exponential", ell, 5)
    exact = analytic_exponential_eigenvalues(T, ell, 5)
    assert np.max(np.abs(lam - exact) / exact) < 5e-3
    w = trapezoid_weights(t)
    gram = modes.T @ (w[:, None] * modes)
    assert np.allclose(gram, np.eye(5), atol=1e-10)  # W-orthonormal


@pytest.mark.parametrize("grid", ["uniform", "graded"])
def test_lanczos_paths_match_dense(grid, monkeypatch):
    """Large grids use eigsh (FFT Toeplitz products on a uniform grid, a dense matrix otherwise); both must
    agree with the dense eigh of the same discretisation (the limit is lowered so the test stays small)."""
    from fmuq import kl

    u = np.linspace(0.0, 1.0, 600)
    t = 100.0 * (u if grid == "uniform" else u**1.3)
    monkeypatch.setattr(kl, "_DENSE_LIMIT", 100)
    lam_l, modes_l = kl_modes(t, "exponential", 3.0, 6)
    monkeypatch.setattr(kl, "_DENSE_LIMIT", 10**9)
    lam_d, modes_d = kl_modes(t, "exponential", 3.0, 6)
    assert np.allclose(lam_l, lam_d, rtol=1e-9)
    assert np.allclose(modes_l, modes_d, atol=1e-6)


@pytest.mark.parametrize("kernel", ["exponential", "squared_exponential"])
def test_sampled_covariance_converges_to_kernel(kernel):
    T, ell = 10.0, 1.0
    t = np.linspace(0.0, T, 201)
    tau = t[:, None] - t[None, :]
    target = np.exp(-np.abs(tau) / ell) if kernel == "exponential" else np.exp(-0.5 * (tau / ell) ** 2)
    rng = np.random.default_rng(7)
    errors_exact, errors_sampled = [], []
    for m in (2, 5, 20, 80):
        lam, phi = kl_modes(t, kernel, ell, m)
        exact_cov = (phi * lam) @ phi.T
        errors_exact.append(np.max(np.abs(exact_cov - target)))
        z = realise(lam, phi, rng.standard_normal((40000, m)))
        errors_sampled.append(np.max(np.abs(np.cov(z, rowvar=False) - target)))
    # the truncated covariance converges monotonically to the kernel ...
    assert all(a > b for a, b in zip(errors_exact, errors_exact[1:])), errors_exact
    assert errors_exact[-1] < (0.05 if kernel == "exponential" else 1e-6)
    # ... and the sampled one follows it down to the Monte Carlo noise (~ 4 / sqrt(40000) = 0.02)
    assert errors_sampled[0] > 0.2
    assert errors_sampled[-1] < 0.05 + 0.02


def test_captured_variance_grows_to_one():
    t = np.linspace(0.0, 10.0, 301)
    lam, phi = kl_modes(t, "exponential", 1.0, 301)
    fractions = [captured_variance(lam[:m], t) for m in (1, 2, 5, 10, 50, 301)]
    assert all(a < b for a, b in zip(fractions, fractions[1:]))
    assert fractions[-1] == pytest.approx(1.0, abs=1e-10)
    assert np.allclose(pointwise_variance(lam, phi), 1.0, atol=1e-8)


def test_long_correlation_one_mode_is_the_one_variable_study():
    """correlation_time >> T: Z(t) = xi * (constant ~ 1), so mean + std*Z == mean + std*xi (the 'u = mean +
    std * xi' study of the reference)."""
    t = np.concatenate([np.linspace(0.0, 26.0, 14), np.linspace(26.7, 26.9, 11), np.linspace(27.0, 100.0, 30)])
    lam, phi = kl_modes(t, "exponential", 1e6, 1)
    assert captured_variance(lam, t) == pytest.approx(1.0, abs=1e-4)
    shape = realise(lam, phi, np.array([1.0]))
    assert np.allclose(shape, 1.0, atol=1e-4)
    mean = 100.0 * np.exp(-((t - 26.8) / 0.05) ** 2)
    std = 0.2 * mean + 1.0
    xi = np.array([[-1.7], [0.0], [0.4], [2.5]])
    u_kl = mean + std * realise(lam, phi, xi)
    u_one = mean + std * xi
    assert np.allclose(u_kl, u_one, rtol=0.0, atol=1e-4 * np.max(std) * 2.5)


def test_signs_are_fixed_and_rescale_keeps_unit_variance():
    t = np.linspace(0.0, 5.0, 101)
    lam, phi = kl_modes(t, "squared_exponential", 0.7, 4)
    for k in range(4):
        col = phi[:, k]
        first = col[np.flatnonzero(np.abs(col) > 1e-3 * np.abs(col).max())[0]]
        assert first > 0
    z = realise(lam, phi, np.eye(4), rescale=True)
    assert np.allclose(np.sum(z**2, axis=0), 1.0)
    assert realise(lam, phi, np.zeros(4)).shape == (101,)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(correlation_time=0.0), "correlation_time"),
        (dict(correlation_time=-1.0), "correlation_time"),
        (dict(n_modes=0), "n_modes"),
        (dict(n_modes=11), "n_modes"),
        (dict(kernel="matern"), "exponential, squared_exponential"),
        (dict(times=[0.0, 1.0, 1.0, 2.0]), "increasing"),
        (dict(times=[0.0, 2.0, 1.0]), "increasing"),
    ],
)
def test_bad_arguments(kwargs, message):
    args = dict(times=np.linspace(0.0, 1.0, 10), kernel="exponential", correlation_time=0.1, n_modes=3)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        kl_modes(**args)


def test_realise_shape_errors():
    lam, phi = kl_modes(np.linspace(0, 1, 10), "exponential", 0.3, 3)
    with pytest.raises(ValueError, match="shape"):
        realise(lam, phi, np.zeros(4))


def impact_table() -> tuple[np.ndarray, np.ndarray]:
    """A rack-stop-like std profile: four 0.12 s pulses, zero in between, on a non-uniform grid."""
    t = [np.arange(0.0, 101.0, 1.0)]
    for c in (26.78, 50.16, 70.26, 92.06):
        t.append(np.round(np.arange(c - 0.15, c + 0.151, 0.01), 2))
    t = np.unique(np.concatenate(t))
    std = np.zeros_like(t)
    for c in (26.78, 50.16, 70.26, 92.06):
        x = (t - (c - 0.05)) / 0.12
        std += np.where((x > 0) & (x < 1), 20.0 * np.sin(np.pi * x) ** 2, 0.0)
    return t, std


def test_std_weighted_expansion_equals_plain_for_unit_std():
    t = np.linspace(0.0, 3.0, 151)
    lam0, phi0 = kl_modes(t, "exponential", 0.4, 6)
    lam1, phi1 = kl_modes(t, "exponential", 0.4, 6, std=np.ones_like(t))
    assert np.allclose(lam0, lam1) and np.allclose(phi0, phi1)


def test_std_weighted_long_correlation_is_one_variable():
    """On the impact table, correlation_time >> T: one mode, std * Z = std * xi (the reference's study)."""
    t, std = impact_table()
    lam, phi = kl_modes(t, "exponential", 1e7, 1, std=std)
    assert captured_variance(lam, t, std=std) == pytest.approx(1.0, abs=1e-5)
    xi = np.array([[-2.0], [0.5], [1.3]])
    assert np.allclose(std * realise(lam, phi, xi), std * xi, atol=1e-4 * std.max())


def test_std_weighted_modes_follow_the_impacts():
    """correlation_time 5 s: the four impacts (20 s apart) are nearly independent, each nearly rigid, so four
    modes keep almost all of int std^2 dt, while the unweighted expansion would need hundreds of modes."""
    t, std = impact_table()
    lam, phi = kl_modes(t, "exponential", 5.0, 8, std=std)
    frac4 = captured_variance(lam[:4], t, std=std)
    assert frac4 > 0.97
    assert captured_variance(lam[:3], t, std=std) < 0.8
    # the sampled covariance of std * Z converges to std(t) std(s) k(t - s)
    rng = np.random.default_rng(3)
    u = std * realise(lam, phi, rng.standard_normal((40000, 8)))
    target = std[:, None] * std[None, :] * np.exp(-np.abs(t[:, None] - t[None, :]) / 5.0)
    assert np.max(np.abs(np.cov(u, rowvar=False) - target)) < 0.05 * std.max() ** 2
    assert np.all(phi[std == 0.0] == 0.0)


def test_std_errors():
    t = np.linspace(0.0, 1.0, 10)
    with pytest.raises(ValueError, match="std"):
        kl_modes(t, "exponential", 0.1, 2, std=np.zeros(10))
    with pytest.raises(ValueError, match="std"):
        kl_modes(t, "exponential", 0.1, 2, std=-np.ones(10))
    with pytest.raises(ValueError, match="n_modes"):
        kl_modes(t, "exponential", 0.1, 3, std=np.r_[np.zeros(8), 1.0, 1.0])
