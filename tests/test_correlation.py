"""Nataf transform (fmuq.correlation): matrix checks, sampled correlations, exact moments through the chaos,
a correlated lognormal pair against its closed form and Monte Carlo."""

import numpy as np
import pytest
from scipy import stats

from fmuq import chaos
from fmuq.correlation import CorrelationError, check_matrix, make_nataf, nataf_correlation
from fmuq.distributions import make_distribution, make_germ


@pytest.mark.parametrize("matrix, message", [
    ([[1, 0.5], [0.4, 1]], "not symmetric"),
    ([[1, 0.5], [0.5, 0.9]], "diagonal must be 1"),
    ([[1, 1.5], [1.5, 1]], r"in \[-1, 1\]"),
    ([[1, 0.5, 0.1], [0.5, 1, 0.2]], "must be 2 x 2|must be 3 x 3"),
    ([[1, "a"], ["a", 1]], "list of rows of numbers"),
])
def test_matrix_checks_are_one_line(matrix, message):
    names = ["a", "b"] if len(matrix) == 2 and len(matrix[0]) == 2 else ["a", "b", "c"]
    with pytest.raises(CorrelationError, match=message) as info:
        check_matrix(matrix, names)
    assert "\n" not in str(info.value)


def test_not_positive_definite_is_refused():
    normal = make_distribution("normal", mean=0, std=1)
    bad = [[1, 0.9, -0.9], [0.9, 1, 0.9], [-0.9, 0.9, 1]]
    with pytest.raises(CorrelationError, match="not positive definite"):
        make_nataf(["a", "b", "c"], [normal] * 3, bad)


def test_pearson_of_normals_is_the_matrix():
    R = np.array([[1, 0.6, -0.3], [0.6, 1, 0.2], [-0.3, 0.2, 1]])
    marg = [make_distribution("normal", mean=m, std=s) for m, s in ((1, 2), (-3, 0.5), (10, 4))]
    nataf = make_nataf(["a", "b", "c"], marg, R)
    assert np.allclose(nataf.normal, R) and np.allclose(nataf.cholesky @ nataf.cholesky.T, R)
    x = nataf.sample(200_000, rng=1)
    assert np.allclose(np.corrcoef(x.T), R, atol=0.01)
    assert np.allclose(x.mean(axis=0), [1, -3, 10], atol=0.03) and np.allclose(x.std(axis=0), [2, 0.5, 4], rtol=0.01)


def test_spearman_ranks_of_any_marginals_are_the_matrix():
    R = np.array([[1, 0.7, 0.4], [0.7, 1, -0.25], [0.4, -0.25, 1]])
    marg = [make_distribution("uniform", lower=0, upper=2), make_distribution("gamma", shape=2, scale=1),
            make_distribution("lognormal", mu=0, sigma=0.8)]
    x = make_nataf(["a", "b", "c"], marg, R, kind="spearman").sample(100_000, rng=2)
    rho, _ = stats.spearmanr(x)
    assert np.allclose(rho, R, atol=0.01)
    assert stats.kstest(x[:, 1], marg[1].cdf).statistic < 0.01            # marginals untouched


def test_linear_combination_of_correlated_normals_exact_through_the_chaos():
    """y = a . x with x ~ N(m, S R S): an order-1 Hermite chaos on the independent germs is exact."""
    R = np.array([[1, 0.5, 0.3], [0.5, 1, -0.4], [0.3, -0.4, 1]])
    m, s, a = np.array([2.0, -1.0, 0.5]), np.array([0.3, 1.2, 2.0]), np.array([1.0, -2.0, 0.7])
    nataf = make_nataf(list("abc"), [make_distribution("normal", mean=mi, std=si) for mi, si in zip(m, s)], R)
    germs = [make_germ("hermite")] * 3
    basis = chaos.Basis.for_germs(germs, 1)
    nodes, _ = chaos.gauss_design(germs, 1)
    y = nataf.to_physical(nodes) @ a
    coeffs = chaos.fit(basis.evaluate(nodes), y).coefficients
    cov = np.outer(s, s) * R
    assert chaos.mean(coeffs) == pytest.approx(a @ m, abs=1e-12)
    assert chaos.variance(coeffs) == pytest.approx(a @ cov @ a, rel=1e-12)


def test_lognormal_pair_closed_form_and_monte_carlo():
    s1, s2, rho = 0.5, 1.0, 0.6
    x1, x2 = make_distribution("lognormal", mu=0.2, sigma=s1), make_distribution("lognormal", mu=-0.1, sigma=s2)
    r0 = nataf_correlation(rho, x1, x2)
    exact = np.log(1 + rho * np.sqrt((np.exp(s1**2) - 1) * (np.exp(s2**2) - 1))) / (s1 * s2)
    assert r0 == pytest.approx(exact, abs=1e-6)
    nataf = make_nataf(["m", "c"], [x1, x2], [[1, rho], [rho, 1]])
    # chaos on the independent germs (tensor Gauss-Hermite, order 8) vs Monte Carlo of the closed-form law
    germs = [make_germ("hermite")] * 2
    nodes, _ = chaos.gauss_design(germs, 8)
    basis = chaos.Basis.for_germs(germs, 8, kind="tensor")
    x = nataf.to_physical(nodes)
    coeffs = chaos.fit(basis.evaluate(nodes), x[:, 0] * x[:, 1]).coefficients
    z = np.random.default_rng(5).multivariate_normal([0.2, -0.1], [[s1**2, r0 * s1 * s2], [r0 * s1 * s2, s2**2]],
                                                     size=400_000)
    mc = np.exp(z[:, 0]) * np.exp(z[:, 1])
    exact_mean = np.exp(0.1 + (s1**2 + s2**2 + 2 * r0 * s1 * s2) / 2)
    assert chaos.mean(coeffs) == pytest.approx(exact_mean, rel=1e-3)
    assert chaos.mean(coeffs) == pytest.approx(mc.mean(), rel=4 * mc.std() / mc.mean() / np.sqrt(len(mc)))
    sample = nataf.sample(400_000, rng=6)
    assert np.corrcoef(sample.T)[0, 1] == pytest.approx(rho, abs=0.02)
    assert chaos.std(coeffs) == pytest.approx(mc.std(), rel=0.05)


# ---------------------------------------------------------------- [correlation] in a study

STUDY = """
[model]
fmu = "{fmu}"
fmi_type = "ModelExchange"
stop = 0.2
output_interval = 0.01

[uncertain.stiffness]
variable = "spring.c"
distribution = "lognormal"
mu = 9.2103
sigma = 0.05

[uncertain.mass]
variable = "mass.m"
distribution = "uniform"
lower = 0.95
upper = 1.05

[uncertain.damping]
variable = "damper.d"
distribution = "normal"
mean = 10.0
std = 0.5

[correlation]
names = ["stiffness", "damping"]
matrix = {matrix}
kind = "{kind}"

[outputs]
variables = ["y"]

[method]
name = "collocation"
order = 2
points = 24

[execution]
executor = "serial"
"""


def _write(tmp_path, fmu, matrix="[[1.0, 0.7], [0.7, 1.0]]", kind="pearson", **replace):
    text = STUDY.format(fmu=fmu.as_posix(), matrix=matrix, kind=kind)
    for old, new in replace.items():
        text = text.replace(old, new)
    path = tmp_path / "correlated.toml"
    path.write_text(text)
    return path


def test_study_realises_the_correlated_pair(tmp_path, mass_damper_fmu):
    from fmuq.study import load_study
    study = load_study(_write(tmp_path, mass_damper_fmu))
    assert [g.family for g in study.germs] == ["hermite", "legendre", "hermite"]
    u = np.random.default_rng(3).standard_normal((50_000, 3))
    u[:, 1] = np.random.default_rng(4).uniform(-1, 1, 50_000)
    phys = study.physical_values(u)
    assert np.corrcoef(phys["stiffness"], phys["damping"])[0, 1] == pytest.approx(0.7, abs=0.01)
    assert abs(np.corrcoef(phys["stiffness"], phys["mass"])[0, 1]) < 0.02
    assert np.mean(phys["damping"]) == pytest.approx(10.0, abs=0.01)
    node = study.realise(u[0])
    assert node.parameters["spring.c"] == pytest.approx(phys["stiffness"][0])
    assert node.parameters["damper.d"] == pytest.approx(phys["damping"][0])


@pytest.mark.parametrize("matrix, replace, message", [
    ("[[1.0, 0.7], [0.6, 1.0]]", {}, "not symmetric"),
    ("[[1.0, 0.7], [0.7, 1.0]]", {'names = ["stiffness", "damping"]': 'names = ["stiffness", "nope"]'},
     "'nope' is not an \\[uncertain\\] quantity"),
    ("[[1.0, 0.7, 0.7], [0.7, 1.0, -0.7], [0.7, -0.7, 1.0]]",
     {'names = ["stiffness", "damping"]': 'names = ["stiffness", "damping", "mass"]'}, "not positive definite"),
    ("[[1.0, 0.7], [0.7, 1.0]]", {'kind = "pearson"': 'kind = "kendall"'}, "kind"),
    ("[[1.0, 0.7], [0.7, 1.0]]", {"[correlation]\n": "[correlation]\nfoo = 1\n"}, "unknown key 'foo'"),
])
def test_study_correlation_errors_are_one_line_exit_2(tmp_path, mass_damper_fmu, capsys, matrix, replace, message):
    from fmuq.cli import main
    path = _write(tmp_path, mass_damper_fmu, matrix=matrix, **replace)
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "[correlation]" in err and str(path) in err
    import re
    assert re.search(message, err), err


def test_mass_damper_with_correlated_stiffness_and_damping_end_to_end(tmp_path, mass_damper_fmu):
    """Collocation on the independent germs against plain Monte Carlo of the same correlated study."""
    import fmuq
    from fmuq.study import load_study
    study = load_study(_write(tmp_path, mass_damper_fmu, kind="spearman"))
    stats = fmuq.analyze(fmuq.run(study, progress=False), study)
    assert "Cholesky order stiffness -> damping" in stats.attrs["sobol_note"]
    assert "Sobol indices of dependent inputs are not defined" in stats.attrs["warnings"]
    mc_path = _write(tmp_path, mass_damper_fmu, kind="spearman", **{
        'name = "collocation"\norder = 2\npoints = 24': 'name = "montecarlo"\nruns = 300\nsampling = "sobol"'})
    mc_study = load_study(mc_path)
    mc_study.results_dir = tmp_path / "mc"
    mc = fmuq.analyze(fmuq.run(mc_study, progress=False), mc_study)
    y, ymc = stats.sel(output="y"), mc.sel(output="y")
    late = y["time"].values > 0.02
    assert np.all(np.abs(y["mean"] - ymc["mean"]).values[late] <= 3 * (ymc["mean_ci_high"] - ymc["mean_ci_low"]).values[late] / 2 / 1.96 + 1e-6)
    assert np.allclose(y["std"].values[late], ymc["std"].values[late], rtol=0.15)
