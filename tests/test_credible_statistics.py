"""Credible statistics (issue 9): interval coverage, round-off variances, repeated nodes, germ choice."""

from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from fmuq import chaos
from fmuq.distributions import Germ, make_distribution
from fmuq.intervals import mean_interval, std_interval

# ---------------------------------------------------------------- Monte Carlo interval coverage

LOGNORMAL = (lambda rng, size: rng.lognormal(0.0, 0.5, size), np.exp(0.125),
             np.sqrt((np.exp(0.25) - 1) * np.exp(0.25)))
CHI2 = (lambda rng, size: rng.chisquare(1, size), 1.0, np.sqrt(2.0))


def _coverage(draw, n, reps, seed):
    """Share of `reps` seeded samples of size n whose 95 % intervals hold the true mean / std (one call,
    vectorised over the repetitions as the methods are over outputs x times)."""
    sample, mean, std = draw
    x = sample(np.random.default_rng(seed), (n, reps))
    mlo, mhi = mean_interval(x)
    slo, shi = std_interval(x)
    return np.mean((mlo <= mean) & (mean <= mhi)), np.mean((slo <= std) & (std <= shi))


@pytest.mark.parametrize("draw,name", [(LOGNORMAL, "lognormal"), (CHI2, "chi2")])
@pytest.mark.parametrize("n", [50, 200, 1000])
def test_interval_coverage(draw, name, n):
    reps = 4000 if n < 1000 else 2000          # coverage SE 0.0035 / 0.005
    mean_cov, std_cov = _coverage(draw, n, reps, seed=n + (0 if name == "chi2" else 7))
    assert 0.93 <= mean_cov <= 0.97, mean_cov
    if n == 50:
        # no standard method reaches 0.93 for these tails at n = 50 (see fmuq/intervals.py; measured
        # 0.92 for the lognormal, 0.93 for chi-square(1); the old delta-method interval gave 0.81 / 0.79)
        assert 0.90 <= std_cov <= 0.97, std_cov
    else:
        assert 0.93 <= std_cov <= 0.97, std_cov


def test_variance_pseudovalues_are_the_jackknife():
    from fmuq.intervals import variance_pseudovalues
    x = np.random.default_rng(2).lognormal(0.0, 0.5, (30, 4))
    s2 = x.var(axis=0, ddof=1)
    brute = np.array([30 * s2 - 29 * np.delete(x, i, axis=0).var(axis=0, ddof=1) for i in range(30)])
    np.testing.assert_allclose(variance_pseudovalues(x), brute, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(variance_pseudovalues(x).mean(axis=0), s2, rtol=1e-12)


def test_intervals_of_normal_sample_match_exact_formulas():
    """For a symmetric sample Hall's correction vanishes: the mean interval is the t interval."""
    x = np.random.default_rng(1).normal(3.0, 2.0, (30, 5))
    x = np.concatenate([x, 6.0 - x])                 # exactly symmetric about 3: skewness 0
    lo, hi = mean_interval(x)
    half = stats.t.ppf(0.975, 59) * x.std(axis=0, ddof=1) / np.sqrt(60)
    np.testing.assert_allclose(lo, 3.0 - half, rtol=1e-12)
    np.testing.assert_allclose(hi, 3.0 + half, rtol=1e-12)
    slo, shi = std_interval(np.ones((10, 3)))
    assert (slo == 0).all() and (shi == 0).all()


# ---------------------------------------------------------------- round-off variances, repeated nodes


def test_roundoff_constant_output_loo_zero_sobol_nan():
    """x(0) = 1 at every node, computed with round-off noise (std 5e-15): LOO 0 (not inf), Sobol NaN."""
    germs = [Germ("legendre"), Germ("hermite")]
    basis = chaos.Basis.for_germs(germs, 3)
    xi = chaos.design_nodes("hammersley", 30, germs)
    rng = np.random.default_rng(3)
    noisy_one = 1.0 + rng.normal(0.0, 5e-15, 30)              # var ~ 2.5e-29, as the 2.849e-29
    real = np.exp(0.3 * xi[:, 0]) + xi[:, 1] ** 2
    values = np.column_stack([noisy_one, np.zeros(30), real])
    f = chaos.fit(basis.evaluate(xi), values, nodes=xi)
    assert f.loo_error[0] == 0.0 and f.loo_error[1] == 0.0
    assert 0 < f.loo_error[2] < 1e-2
    assert f.flat.tolist() == [True, True, False]
    s1, st = chaos.sobol_indices(f.coefficients, basis.indices)
    assert np.isnan(s1[:, :2]).all() and np.isnan(st[:, :2]).all()
    assert np.isfinite(s1[:, 2]).all() and abs(st[:, 2].sum() - 1) < 0.1
    # the scale of the output elsewhere decides: 1e-9 of spread is round-off next to 1e4, not next to 1
    tiny = 1e-9 * xi[:, 0]
    assert chaos.fit(basis.evaluate(xi), tiny, scale=1e4).loo_error == 0.0
    assert chaos.fit(basis.evaluate(xi), tiny).loo_error < 1e-20     # a real (linear) scatter, fitted


def _logo_brute_force(A, y, groups):
    """Leave each group of repeated nodes out, refit, predict its members (the definition)."""
    res = np.empty(len(y))
    for g in np.unique(groups):
        out = groups == g
        c = np.linalg.lstsq(A[~out], y[~out], rcond=None)[0]
        res[out] = y[out] - A[out] @ c
    return res


def test_repeated_nodes_leave_group_out_and_flagged():
    germs = [Germ("legendre")]
    basis = chaos.Basis.for_germs(germs, 4)
    xi = chaos.design_nodes("hammersley", 12, germs)
    rows = np.concatenate([np.arange(12), [2, 5, 5, 9]])       # 16 runs, 12 distinct nodes
    x = xi[rows].copy()
    x[12] += 1e-9                                              # a near-duplicate of node 2
    A = basis.evaluate(x)
    y = np.exp(2 * x[:, 0])
    f = chaos.fit(A, y, nodes=x)
    assert f.n_distinct == 12 and any("repeated nodes: 12 distinct of 16" in w for w in f.warnings)
    groups = f.groups
    assert groups[12] == groups[2] and groups[13] == groups[14] == groups[5] and groups[15] == groups[9]
    logo = _logo_brute_force(A, y, groups)
    assert f.loo_error == pytest.approx(np.mean(logo**2) / np.var(y), rel=1e-6)
    # at the repeated nodes the row-wise closed form is far too optimistic: the twin still pins the fit
    U = np.linalg.svd(A, full_matrices=False)[0]
    rowwise = (y - U @ (U.T @ y)) / (1 - (U**2).sum(1))
    twins = np.isin(groups, groups[12:])
    assert np.sum(rowwise[twins] ** 2) < 0.5 * np.sum(logo[twins] ** 2)     # measured 0.35


def test_doubled_design_loo_undefined_not_tiny():
    """The issue's case: 35 nodes used twice for 35 terms gave LOO 1e-29 while the true error is 3 to 9."""
    germs = [Germ("legendre")] * 4
    basis = chaos.Basis.for_germs(germs, 3)
    xi = chaos.design_nodes("sobol", 35, germs, seed=1)
    x = np.vstack([xi, xi])
    g = lambda z: np.exp(2 * z.sum(1)) * np.sin(3 * z[:, 0])
    f = chaos.fit(basis.evaluate(x), g(x), nodes=x)
    assert np.isnan(f.loo_error) and f.n_distinct == 35
    assert any("LOO error undefined: 35 distinct node(s) for 35 terms" in w for w in f.warnings)
    zt = np.random.default_rng(0).uniform(-1, 1, (20000, 4))
    true = np.mean((basis.evaluate(zt) @ f.coefficients - g(zt)) ** 2) / np.var(g(zt))
    assert true > 1.0                                          # measured 3.09: nothing to be trusted
    with pytest.raises(chaos.DesignError, match="only 35 distinct node\\(s\\) among 70 runs for 70 terms"):
        chaos.fit(chaos.Basis.for_germs(germs, 4).evaluate(x), g(x), nodes=x)   # 70 terms: rows suffice


def test_non_finite_germ_and_misordered_index_set_are_design_errors():
    basis = chaos.Basis.for_germs([Germ("hermite")], 3)
    with pytest.raises(chaos.DesignError, match="non-finite germ value\\(s\\) at node\\(s\\) \\[1\\]"):
        basis.evaluate(np.array([0.0, np.inf, 1.0]))
    with pytest.raises(chaos.DesignError, match="non-finite entries in row\\(s\\) \\[2\\]"):
        chaos.fit(np.array([[1.0, 0.0], [1.0, 1.0], [1.0, np.nan]]), np.ones(3))
    families = basis.families
    with pytest.raises(chaos.DesignError, match="must start with the constant term"):
        chaos.Basis(families, np.array([[1], [0], [2]]))
    with pytest.raises(chaos.DesignError, match="constant rows found: \\[0, 2\\]"):
        chaos.Basis(families, np.array([[0], [1], [0]]))


# ---------------------------------------------------------------- the germ of a scipy target


def test_scipy_germ_from_support_weibull_std():
    weibull = make_distribution("scipy", dist="weibull_min", c=1.5, scale=2.0)
    assert weibull.params["germ"] == "normal" and weibull.germ.family == "hermite"
    bounded = make_distribution("scipy", dist="truncnorm", a=-1.0, b=2.0)
    assert bounded.params["germ"] == "uniform" and bounded.germ.family == "legendre"
    forced = make_distribution("scipy", dist="weibull_min", c=1.5, scale=2.0, germ="uniform")
    assert forced.germ.family == "legendre"
    errors = {}
    for name, dist in (("default", weibull), ("uniform", forced)):
        basis = chaos.Basis.for_germs([dist.germ], 12)
        xi = chaos.design_nodes("hammersley", 39, [dist.germ])     # the default rule, 3x oversampled
        f = chaos.fit(basis.evaluate(xi), dist.to_physical(xi[:, 0]))
        errors[name] = abs(chaos.std(f.coefficients) / stats.weibull_min(1.5, scale=2.0).std() - 1)
    assert errors["default"] < 1e-3                    # measured 2.2e-4
    assert errors["uniform"] > 0.01                    # measured 2.4e-2: why the default changed


# ---------------------------------------------------------------- end to end: a non-smooth FMU


def _ball_study(folder, fmu):
    path = folder / "ball.toml"
    path.write_text(f"""
[model]
fmu = "{fmu}"
stop = 2.0
output_interval = 0.05

[uncertain.e]
distribution = "uniform"
lower = 0.6
upper = 0.9

[uncertain.g]
distribution = "uniform"
lower = 9.7
upper = 9.9

[outputs]
variables = ["h", "v", "level"]

[method]
name = "collocation"
order = 4
rule = "sobol"

[execution]
executor = "serial"

[results]
dir = "{folder / 'out'}"
""")
    return path


def test_bouncing_ball_warns_about_loo_and_keeps_constants_out(tmp_path):
    import subprocess
    import sys

    import xarray as xr

    from conftest import REPO, build_pythonfmu
    fmu = build_pythonfmu(Path(__file__).parent / "fmus" / "bouncing_ball.py", tmp_path / "build")
    study = _ball_study(tmp_path, fmu)
    done = subprocess.run([sys.executable, "-m", "fmuq.cli", "run", str(study), "--quiet"], cwd=REPO,
                          capture_output=True, text=True, timeout=300, env={**__import__("os").environ,
                                                                           "PYTHONPATH": str(REPO)})
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    loo_lines = [ln for ln in lines if ln.strip().startswith("[loo] h at t = ")]
    assert loo_lines and lines.index(loo_lines[0]) > [i for i, ln in enumerate(lines) if ln.startswith("report")][0]
    stats = xr.load_dataset(tmp_path / "out" / "statistics.nc")
    loo = stats["loo_error"]
    assert float(loo.sel(output="h").max()) > 0.1          # the kinks: far outside a degree-4 basis
    assert (loo.sel(output="level") == 0).all()            # constant everywhere: LOO 0, not inf
    assert float(loo.sel(output="h").isel(time=0)) == 0    # h(0) = h0 at every node
    assert np.isnan(stats["sobol_first"].sel(output="level")).all()
    assert np.isnan(stats["sobol_total"].sel(output="h").isel(time=0)).all()
    assert np.isfinite(stats["sobol_first"].sel(output="h").isel(time=10)).all()
    assert 0.0 not in stats["pdf_time"].values             # nothing scatters at t = 0: no default histogram
    summary = (tmp_path / "out" / "summary.md").read_text()
    head = summary.split("## Plan")[0]
    assert "## Warnings" in head and "[loo] h at t = " in head
    assert "level does not scatter at any time" in head      # so no figure of it, and the report says so
    figures = {p.name for p in (tmp_path / "out" / "figures").glob("*.png")}
    assert not {"distributions_level.png", "temporal_level.png"} & figures and "distributions_h.png" in figures
    # bootstrap intervals are written for every output and bracket the estimates where they scatter
    t = 20
    for name in ("mean", "std"):
        est = stats[name].sel(output="h").isel(time=t)
        assert stats[f"{name}_ci_low"].sel(output="h").isel(time=t) <= est <= \
            stats[f"{name}_ci_high"].sel(output="h").isel(time=t)


# ---------------------------------------------------------------- bootstrap intervals of the chaos statistics


def test_pce_bootstrap_intervals_cover_the_truth():
    """f = exp(0.7 x1) + x1 x2 / 2, x ~ U[-1, 1]^2, order 3 on 40 random nodes, redrawn 150 times: the
    95 % bootstrap intervals of mean, std and S1 hold the closed-form values at about the nominal rate."""
    germs = [Germ("legendre")] * 2
    basis = chaos.Basis.for_germs(germs, 3)
    a = 0.7
    m1, m2 = np.sinh(a) / a, np.sinh(2 * a) / (2 * a)
    var_exp, var_cross = m2 - m1**2, 0.25 / 9
    truth = {"mean": m1, "std": np.sqrt(var_exp + var_cross), "s1": var_exp / (var_exp + var_cross)}
    hits = {k: 0 for k in truth}
    reps = 150
    for r in range(reps):
        xi = chaos.design_nodes("random", 40, germs, seed=100 + r)
        y = np.exp(a * xi[:, 0]) + 0.5 * xi[:, 0] * xi[:, 1]
        A = basis.evaluate(xi)
        f = chaos.fit(A, y, nodes=xi)
        b = chaos.bootstrap_intervals(A, y, f.groups, basis.indices, n_boot=100, seed=r)
        assert b.n_valid == b.n_boot == 100
        hits["mean"] += b.mean[0] <= truth["mean"] <= b.mean[1]
        hits["std"] += b.std[0] <= truth["std"] <= b.std[1]
        hits["s1"] += b.sobol_first[0][0] <= truth["s1"] <= b.sobol_first[1][0]
    coverage = {k: v / reps for k, v in hits.items()}
    # SE of a coverage estimate from 150 repetitions: 0.018
    assert all(0.88 <= c <= 0.99 for c in coverage.values()), coverage


def test_bootstrap_replicates_that_cannot_fit_are_dropped():
    """At 1.2 nodes per term most resampled designs are rank deficient: NaN intervals and a finding."""
    from fmuq.methods.checks import bootstrap_finding
    germs = [Germ("legendre")] * 2
    basis = chaos.Basis.for_germs(germs, 3)
    xi = chaos.design_nodes("hammersley", 12, germs)
    A = basis.evaluate(xi)
    b = chaos.bootstrap_intervals(A, np.exp(xi[:, 0]), np.arange(12), basis.indices, n_boot=50)
    assert b.n_valid < 10 and np.isnan(b.mean[0]) and np.isnan(b.sobol_total[1]).all()
    finding = bootstrap_finding(b.n_boot, b.n_valid)
    assert finding.check == "bootstrap" and "of 50 bootstrap replicates could be fitted" in finding.message


# ---------------------------------------------------------------- the methods' findings


def _collocation_stats(options, fn, duplicate=False, fail=()):
    from fmuq.methods import get_method
    from fmuq.plan import Plan
    from test_methods import FakeStudy, MethodSpec, make_results
    study = FakeStudy(["x"], [make_distribution("uniform", lower=0, upper=1)],
                      MethodSpec("collocation", {"samples": 200, **options}), ["y"])
    plan = get_method("collocation").design(study)
    if duplicate:          # every design node twice, the nominal run last
        nodes = plan.germ[:-1]
        plan = Plan("collocation", np.vstack([nodes, nodes, plan.germ[-1:]]), plan.germ_names,
                    {**plan.info, "nominal_run": 2 * len(nodes)})
    results = make_results(study, plan, fn, fail)
    return get_method("collocation").analyze(results, study)


def test_collocation_findings_loo_threshold_and_duplicates():
    from fmuq import findings
    kink = lambda p, t: {"y": np.abs(p["x"] - 0.4)[:, None] * (1 + t)}
    smooth = lambda p, t: {"y": (1 + p["x"])[:, None] * (1 + t)}
    s = _collocation_stats({"order": 3}, kink)
    found = findings.load(s.attrs)
    loo = [f for f in found if f.check == "loo"]
    assert len(loo) == 1 and loo[0].output == "y" and loo[0].value > 1e-2
    assert loo[0].value == pytest.approx(float(s["loo_error"].sel(output="y").max()))
    assert "loo" in findings.checks(s.attrs)
    quiet = _collocation_stats({"order": 3, "loo_warning": 10.0}, kink)      # the threshold is an option
    assert not [f for f in findings.load(quiet.attrs) if f.check == "loo"]
    clean = _collocation_stats({"order": 3}, smooth)
    assert findings.load(clean.attrs) == [] and findings.verdict(clean.attrs).startswith("None.")
    doubled = _collocation_stats({"order": 3}, smooth, duplicate=True)
    dup = [f for f in findings.load(doubled.attrs) if f.check == "duplicate_nodes"]
    assert dup and "12 distinct of 24" in dup[0].message
    assert doubled.attrs["n_distinct"] == 12 and doubled.attrs["n_used"] == 24
    # the bootstrap intervals of a smooth fit exist and hold the estimates
    y = clean.sel(output="y")
    assert (y["mean_ci_low"] <= y["mean"]).all() and (y["mean"] <= y["mean_ci_high"]).all()
    assert np.isfinite(y["sobol_total_ci_low"]).all()


def test_invalid_new_options_are_one_line_errors():
    from fmuq.methods import MethodError
    smooth = lambda p, t: {"y": (1 + p["x"])[:, None] * (1 + t)}
    for bad, match in (({"loo_warning": -1}, "loo_warning: must be a finite number in \\(0, 1e\\+06\\], got -1"),
                       ({"bootstrap": 2.5}, "bootstrap: must be an integer in \\[0, 100000\\], got 2.5"),
                       ({"confidence": 1.5}, "confidence: must be a finite number in \\(0, 1\\), got 1.5")):
        with pytest.raises(MethodError, match=match):
            _collocation_stats(bad, smooth)
