"""Per-time choice of the sparse support (fmuq.chaos.sparse_pertime): a known expansion whose active terms change
over time is recovered exactly at every time (the one time-aggregated support is not), the vectorised LOO of
a candidate against brute-force refits, the choice in the statistics dataset, and the Mass_Damper with
correlated stiffness and damping against independent Monte Carlo runs of the FMU."""

import numpy as np
import pytest

from fmuq import chaos
from fmuq.chaos.sparse import correction_factor
from fmuq.chaos.sparse_fit import _sort_rows, sparse_fit
from fmuq.chaos.sparse_pertime import refit, shape_clusters
from fmuq.distributions import make_germ

# orthonormal Legendre polynomials on U(-1, 1), written out (independent of fmuq.chaos.families)
LEGENDRE = [lambda x: np.ones_like(x), lambda x: np.sqrt(3) * x, lambda x: np.sqrt(5) * (3 * x**2 - 1) / 2,
            lambda x: np.sqrt(7) * (5 * x**3 - 3 * x) / 2]
# four phases of the time series, each a sum of (input, degree, input, degree, ...) terms with its coefficient;
# 24 terms in all (a single support of 40 runs holds at most 24 incl. the constant), 6 or 7 at any one time
PHASES = [[((0, 1), 1.0), ((1, 1), 0.8), ((0, 2), 0.5), ((0, 1, 1, 1), 0.4), ((2, 1), 0.3), ((1, 3), 0.2)],
          [((3, 1), 1.0), ((4, 2), 0.7), ((3, 1, 4, 1), 0.5), ((5, 1), 0.4), ((3, 3), 0.3), ((5, 2), 0.2)],
          [((6, 1), 1.0), ((7, 1), 0.8), ((6, 2, 7, 1), 0.6), ((8, 1), 0.5), ((8, 2), 0.3), ((7, 3), 0.2)],
          [((9, 1), 1.0), ((9, 2), 0.6), ((2, 1, 9, 1), 0.5), ((4, 1), 0.4), ((9, 3), 0.3), ((2, 2), 0.25)]]
AMPLITUDE = [1.0, 0.1, 0.01, 0.001]          # the variance falls 100x from phase to phase
TIMES = np.linspace(0, 1, 32, endpoint=False)
PHASE = np.minimum((TIMES * 4).astype(int), 3)


def _term(x, spec):
    out = np.ones(len(x))
    for i, p in zip(spec[::2], spec[1::2]):
        out = out * LEGENDRE[p](x[:, i])
    return out


def _phased(x):
    """2 + a(t) sum_j c_j Psi_j(x) with the terms of the phase t is in: mean 2, variance a(t)^2 sum c_j^2."""
    y = np.full((len(x), len(TIMES)), 2.0)
    for k, terms in enumerate(PHASES):
        at = PHASE == k
        y[:, at] += AMPLITUDE[k] * (1 + TIMES[at]) * sum(c * _term(x, s) for s, c in terms)[:, None]
    return y


def _exact_variance():
    return np.array([(AMPLITUDE[k] * (1 + t)) ** 2 * sum(c**2 for _, c in PHASES[k]) for k, t in zip(PHASE, TIMES)])


@pytest.mark.parametrize("seed", [0, 2])
def test_known_expansion_whose_terms_change_over_time_is_exact_at_every_time(seed):
    germs = [make_germ("legendre") for _ in range(10)]
    families = [g.polynomials() for g in germs]
    xi = np.asarray(chaos.design_nodes("sobol", 40, germs, seed=seed), float)
    y = _phased(xi)
    var = _exact_variance()
    per_time = sparse_fit(families, xi, y, solver="auto", max_order=4)
    error = np.abs(np.sum(per_time.coefficients[1:] ** 2, axis=0) / var - 1)
    assert np.all(error < 1e-8)                                     # every time: its own 7-term support, exact
    assert np.allclose(per_time.coefficients[0], 2.0, atol=1e-10)
    assert np.all(per_time.per_time[0].terms <= 13)                 # at most two phases' terms at a time
    assert np.all(per_time.loo_error < 1e-12)
    aggregated = sparse_fit(families, xi, y, solver="auto", max_order=4, per_time=False)
    old = np.abs(np.sum(aggregated.coefficients[1:] ** 2, axis=0) / var - 1)
    assert np.sum(old > 1e-3) >= 8                                  # one shared support misses a phase's terms
    assert len(aggregated.indices) <= 24 < 1 + sum(len(p) for p in PHASES)


def test_candidate_loo_of_all_times_equals_brute_force_refits():
    rng = np.random.default_rng(3)
    germs = [make_germ("legendre") for _ in range(4)]
    families = [g.polynomials() for g in germs]
    x = rng.uniform(-1, 1, (30, 4))
    Y = np.column_stack([np.exp(x[:, 0] * (1 + k / 4)) + k * x[:, 1] * x[:, 2] for k in range(5)])
    rows = chaos.total_order_indices(4, 2)
    cand = refit("dense 2", families, x, Y, rows, _sort_rows)
    A = chaos.Basis(families, cand.indices).evaluate(x)
    brute = np.empty_like(Y)
    for i in range(len(x)):
        keep = np.arange(len(x)) != i
        c, *_ = np.linalg.lstsq(A[keep], Y[keep], rcond=None)
        brute[i] = Y[i] - A[i] @ c
    s = np.linalg.svd(A, compute_uv=False)
    expected = np.mean(brute**2, axis=0) / np.var(Y, axis=0) * correction_factor(30, A.shape[1], np.sum(1 / s**2))
    assert np.allclose(cand.loo_error, expected, rtol=1e-9)
    assert np.allclose(A @ cand.coefficients, A @ np.linalg.lstsq(A, Y, rcond=None)[0], atol=1e-10)


def test_shape_clusters_group_times_that_are_one_function_up_to_a_factor():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (50, 3))
    f = [np.sin(2 * x[:, 0]), x[:, 1] ** 2 + x[:, 2], np.exp(x[:, 2]) * x[:, 0]]
    factors = [3.0, -0.01, 1e-4, 2.0, -5.0, 0.3, 7.0, 1.0, -1.0]
    Y = np.column_stack([a * f[j % 3] + 0.5 for j, a in enumerate(factors)] + [np.full(50, 4.0)])
    found = sorted(sorted(c.tolist()) for c in shape_clusters(Y, 3))
    assert found == [[0, 3, 6], [1, 4, 7], [2, 5, 8]]               # sign and scale ignored, constant left out


def test_statistics_say_which_support_each_time_uses():
    import xarray as xr
    from test_methods import FakeStudy, MethodSpec

    from fmuq.distributions import make_distribution
    from fmuq.methods import get_method
    names = [f"x{k + 1}" for k in range(10)]
    dists = [make_distribution("uniform", lower=-1, upper=1) for _ in names]
    study = FakeStudy(names, dists, MethodSpec("collocation", {"sparse": True, "points": 40, "order": 4,
                                                               "samples": 300}), ["y"])
    method = get_method("collocation")
    plan = method.design(study)
    coords = {"run": np.arange(plan.runs), "time": TIMES}
    coords.update({f"xi_{n}": ("run", plan.germ[:, k]) for k, n in enumerate(names)})
    ds = xr.Dataset({"y": (("run", "time"), _phased(plan.germ), {"units": "m"})}, coords=coords)
    ds["status"] = ("run", np.array(["ok"] * plan.runs))
    ds.attrs.update(plan.info)
    stats = method.analyze(ds, study)
    y = stats.sel(output="y")
    assert np.allclose(y["std"].values ** 2, _exact_variance(), rtol=1e-8)
    chosen, terms = y["sparse_support"].values, y["sparse_support_terms"].values
    coeffs = y["coefficients"].values                               # (term, time)
    assert np.array_equal(np.count_nonzero(coeffs, axis=0), terms)    # exactly 0 off the support in use
    listed = stats.attrs["sparse_supports"].split("; ")
    assert listed[0].startswith("y: 0 ") and len(listed) > max(chosen)
    for k in set(chosen.tolist()):                                  # the listed size is the one used
        assert f"{k} " in listed[k] and f"({terms[chosen == k][0]} terms, {np.sum(chosen == k)} times)" in listed[k]
    assert stats.attrs["sparse_terms"] == f"y={terms.min()}-{terms.max()}"
    from fmuq.report.tables import loo_table
    table = loo_table(stats, ranges=4)                              # the report's Fit quality table
    assert table.columns[-1] == "terms"
    ranges = [f"{terms[k:k + 8].min()} - {terms[k:k + 8].max()}" for k in (0, 8, 16, 24)]
    assert [row[-1] for row in table.rows] == ranges
    study.method.options["per_time"] = False                        # [method] per_time = false: one support
    single = method.analyze(ds, study).sel(output="y")
    assert np.all(single["sparse_support"].values == 0) and len(single.attrs["sparse_supports"].split("; ")) == 1
    assert np.sum(np.abs(single["std"].values ** 2 / _exact_variance() - 1) > 1e-3) >= 8


MASS_DAMPER = """
[model]
fmu = "{fmu}"
fmi_type = "ModelExchange"
stop = 0.5
output_interval = 0.005

[uncertain.stiffness]
variable = "spring.c"
distribution = "lognormal"
mu = 9.2103
sigma = 0.03

[uncertain.mass]
variable = "mass.m"
distribution = "uniform"
lower = 0.95
upper = 1.05

[uncertain.damping]
variable = "damper.d"
distribution = "normal"
mean = 10.0
std = 0.3

[correlation]
names = ["stiffness", "damping"]
matrix = [[1.0, 0.7], [0.7, 1.0]]
kind = "spearman"

[outputs]
variables = ["y"]

[method]
{method}

[execution]
executor = "serial"
"""


def _mass_damper(tmp_path, fmu, name, method):
    import fmuq
    from fmuq.study import load_study
    path = tmp_path / f"{name}.toml"
    path.write_text(MASS_DAMPER.format(fmu=fmu.as_posix(), method=method))
    study = load_study(path)
    study.results_dir = tmp_path / name
    return study, fmuq.run(study, progress=False)


def test_mass_damper_correlated_sparse_40_runs_against_monte_carlo_runs(tmp_path, mass_damper_fmu):
    """studies/mass_damper_correlated.toml with sparse = true, points = 40: the surrogate at 120 independent
    FMU runs, per time. The one time-aggregated support was off by > 1 % of the variance at most times."""
    import fmuq
    study, results = _mass_damper(tmp_path, mass_damper_fmu, "sparse",
                                  'name = "collocation"\nsparse = true\npoints = 40\nsamples = 200')
    stats = fmuq.analyze(results, study)
    _, mc = _mass_damper(tmp_path, mass_damper_fmu, "mc", 'name = "montecarlo"\nruns = 120\nseed = 7')
    names = list(study.germ_names)
    germ = lambda ds: np.column_stack([ds[f"xi_{n}"].values for n in names])
    truth = mc["y"].values[:, 1:]                                   # t = 0: no variance
    var = truth.var(axis=0)
    families = [g.polynomials() for g in study.germs]

    def validation(indices, coefficients):
        pred = chaos.Basis(families, indices).evaluate(germ(mc)) @ coefficients
        return np.mean((pred[:, 1:] - truth) ** 2, axis=0) / var

    y = stats.sel(output="y")
    val = validation(stats["multi_index"].values, y["coefficients"].values)
    loo = y["loo_error"].values[1:]
    assert np.median(val) < 2e-3 and np.sum(val > 0.01) <= 25     # 2000 runs: median 5e-4, 13 of 100
    assert np.sum(loo < val / 2) <= 10                              # the per-time LOO does not flatter the fit
    assert np.sum(loo > 0.01) < 50 and 0 < y["sparse_support_terms"].values.max() <= 24
    assert f"at {np.sum(loo > 0.01)} of 101 time(s)" in stats.attrs["warnings"]
    assert "use more points (the sparse fit chooses its terms" in stats.attrs["warnings"]   # not "raise the order"
    design = results["status"].values == "ok"
    design[-1] = False                                              # the nominal run is not a design node
    old = sparse_fit(families, germ(results)[design], results["y"].values[design], solver="auto", per_time=False)
    old_val = validation(old.indices, old.coefficients)
    assert np.median(old_val) > 5 * np.median(val)                  # 2000 runs: 2.6e-2 (67 of 100 above 0.01)


def test_hard_20_input_series_loo_is_honest_and_the_loo_selection_finding_names_the_misses(monkeypatch):
    """The hard 20-input series of bench/bench_sparse_pertime.py at 60 runs against 4000 independent points.
    Where the true error exceeds 1 %, the per-time LOO says so at most times: the supports chosen on a group
    of times come from narrow searches (GROUP_BREADTH candidate terms per run). Without that cap the full
    paths' supports on 5-6 times hid most of those times (LOO 10-50x too low). The few left are named by the
    loo_selection finding (LOO within 4x of the limit from a wide full-path search)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from bench_sparse_pertime import TIMES, series, validation

    import fmuq.chaos.sparse_fit as module
    from fmuq.methods.checks import fit_findings
    germs = [make_germ("legendre") for _ in range(20)]
    families = [g.polynomials() for g in germs]
    Xv = np.random.default_rng(99).uniform(-1, 1, (4000, 20))
    xi = np.asarray(chaos.design_nodes("sobol", 60, germs, seed=1), float)

    def misses(fit):
        true = validation(families, fit.indices, fit.coefficients, Xv, series(Xv, "hard"))
        loo = np.asarray(fit.loo_error, float).reshape(-1)
        return true > 0.01, (true > 0.01) & (loo <= 0.01), loo

    fit = sparse_fit(families, xi, series(xi, "hard"), solver="auto", max_order=10)
    bad, unwarned, loo = misses(fit)
    assert bad.sum() >= 5 and unwarned.sum() <= 0.25 * bad.sum()    # measured 1 of 11
    found = [f for f in fit_findings(fit, ["y"], TIMES, 0.01) if f.check == "loo_selection"]
    named = np.zeros(len(TIMES), bool)
    if found:
        pick = fit.per_time[0]
        wide = np.array([pick.candidates[k].searched > 5 * 60 for k in pick.chosen])
        named = wide & (loo <= 0.01) & (loo > 0.0025)
        assert found[0].extra["times_exceeding"] == named.sum()
    assert np.all(named[unwarned])                                  # every miss is named (6 designs: 10 of 10)
    monkeypatch.setattr(module, "GROUP_BREADTH", 1e9)               # full paths on groups of times, uncapped
    monkeypatch.setattr(module, "searched_within_cap", lambda choice, settings: True)
    bad_wide, unwarned_wide, _ = misses(sparse_fit(families, xi, series(xi, "hard"), solver="auto", max_order=10))
    assert unwarned_wide.sum() > 0.5 * bad_wide.sum()               # measured 12 of 16
