"""Report figures and tables: files exist and hold content; figures on data with a known answer."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from matplotlib.image import imread

from fmuq.distributions import make_distribution
from fmuq.report import compare_methods, evolution, histogram_pdf, sobol, temporal_distribution, write_report
from test_methods import TIMES, FakeStudy, MethodSpec, run

LOWER, UPPER = 0.5, 1.5      # x ~ U(0.5, 1.5): y = a + b x is uniform on [a + b/2, a + 3b/2]


def a_of(t):
    return 1 + t


def b_of(t):
    return 2 + np.sin(3 * t)


def fn(p, t):
    x = p["x"][:, None]
    return {"y": a_of(t) + b_of(t) * x}


@pytest.fixture(scope="module")
def uniform_case():
    study = FakeStudy(["x"], [make_distribution("uniform", lower=LOWER, upper=UPPER)],
                      MethodSpec("collocation", {"terms": 5, "points": 15, "pdf_times": [0.2, 0.6]}), ["y"])
    plan, results, stats = run(study, fn, fail=(4,))
    results["message"] = ("run", np.where(results["status"].values == "ok", "", "solver diverged"))
    results.attrs["study_text"] = "[model]\nfmu = 'x.fmu'\n"
    results.attrs["study_path"] = "studies/uniform.toml"
    return results, stats


def _png_content(path):
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
    rgb = img[..., :3]
    assert rgb.std() > 0.05, f"{path} looks empty"
    return rgb


def test_write_report_files_and_summary(uniform_case, tmp_path):
    results, stats = uniform_case
    summary = write_report(results, stats, tmp_path, times=[0.2, 0.6])
    text = summary.read_text()
    pngs = sorted((tmp_path / "figures").glob("*.png"))
    names = {p.name for p in pngs}
    assert names == {"temporal_y.png", "distributions_y.png", "loo_error.png"}
    for p in pngs:
        _png_content(p)
        assert f"figures/{p.name}" in text
    assert "## Plan" in text and "collocation" in text and "failed: 1" in text and "solver diverged" in text
    assert "refit on 14 of 15 nodes" in text and "```toml" in text
    rows = list(csv.DictReader((tmp_path / "moments.csv").open()))
    assert len(rows) == 2 and abs(float(rows[0]["mean"]) - (a_of(0.2) + b_of(0.2))) < 1e-9


def test_heat_map_known_answer(uniform_case, tmp_path):
    """Uniform output: at every time the density is 1/b on [a + b/2, a + 3b/2] and 0 outside; magenta nominal."""
    _, stats = uniform_case
    fig = temporal_distribution(stats, "y")
    ax = fig.axes[0]
    mesh = ax.images[0]                    # a uniform time grid: drawn as an image (value x time cells)
    dens = np.asarray(mesh.get_array()).reshape(len(stats["density_grid"].sel(output="y")), len(TIMES))
    grid = stats["density_grid"].sel(output="y").values
    step = grid[1] - grid[0]
    for i, t in enumerate(TIMES):
        lo, hi = a_of(t) + b_of(t) * LOWER, a_of(t) + b_of(t) * UPPER
        inside = (grid > lo + step) & (grid < hi - step)
        outside = (grid < lo - step) | (grid > hi + step)
        assert np.all(dens[outside, i] == 0)
        np.testing.assert_allclose(dens[inside, i].mean(), 1 / b_of(t), rtol=0.1)
    line = ax.lines[0]
    np.testing.assert_allclose(line.get_ydata(), a_of(TIMES) + b_of(TIMES) * 1.0, rtol=1e-12)
    path = tmp_path / "heat.png"
    fig.savefig(path, dpi=80)
    rgb = _png_content(path)
    magenta = (rgb[..., 0] > 0.9) & (rgb[..., 1] < 0.2) & (rgb[..., 2] > 0.9)
    assert magenta.sum() > 50


def test_evolution_and_histogram_known_answer(uniform_case):
    _, stats = uniform_case
    sd = b_of(TIMES) / np.sqrt(12)
    mean = a_of(TIMES) + b_of(TIMES)
    fig = evolution(stats, "y", times=[0.6])
    ax = fig.axes[0]
    mean_line = next(line for line in ax.lines if line.get_label() == "mean")
    np.testing.assert_allclose(mean_line.get_ydata(), mean, rtol=1e-10)
    two = next(c for c in ax.collections if c.get_label() == "mean +- 2 std")
    verts = two.get_paths()[0].vertices
    assert verts[:, 1].max() == pytest.approx((mean + 2 * sd).max(), rel=1e-9)
    assert verts[:, 1].min() == pytest.approx((mean - 2 * sd).min(), rel=1e-9)
    assert ax.get_xlabel() == "time [s]" and ax.get_ylabel() == "y [N]"

    fig = histogram_pdf(stats, "y", 0.6)
    left, right = fig.axes[:2]
    (steps,) = left.patches                       # one step patch (ax.stairs), 100 bins
    heights = steps.get_data().values
    assert len(heights) == 100 and heights.sum() == 4000
    assert "t = 0.6 s" in left.get_title() and right.get_ylabel() == "PDF [1/N]"
    kde = next(line for line in right.lines if line.get_label() == "kernel density")
    x, y = kde.get_xdata(), kde.get_ydata()
    b = b_of(0.6)
    centre = (x > a_of(0.6) + 0.7 * b) & (x < a_of(0.6) + 1.3 * b)
    np.testing.assert_allclose(y[centre], 1 / b, rtol=0.12)


def test_sobol_figure_only_with_several_quantities(uniform_case):
    _, stats = uniform_case
    assert sobol(stats, "y") is None
    dists = [make_distribution("normal", mean=0.0, std=1.0) for _ in range(3)]
    study = FakeStudy(["k", "m", "d"], dists, MethodSpec("collocation", {"order": 2, "samples": 300}), ["y"])
    _, _, s = run(study, lambda p, t: {"y": (p["k"] + 2 * p["m"] + 3 * p["d"])[:, None] * (1 + t)})
    fig = sobol(s, "y")
    ax = fig.axes[0]
    assert len(ax.lines) == 6
    s1 = {line.get_label(): line.get_ydata() for line in ax.lines}
    np.testing.assert_allclose(s1["S1 d"], 9 / 14, atol=1e-10)


def test_compare_methods_table(tmp_path):
    dist = make_distribution("normal", mean=1.0, std=0.05)
    stats_list = []
    for name, opts in (("linear", {}), ("montecarlo", {"runs": 500}), ("collocation", {"terms": 5})):
        study = FakeStudy(["x"], [dist], MethodSpec(name, {**opts, "samples": 200}), ["y"])
        stats_list.append(run(study, fn)[2])
    table = compare_methods(stats_list, [0.1, 0.6], ci=True)
    assert table.columns[:4] == ["output", "time [s]", "linear/quadratic mean", "linear/quadratic std"]
    assert len(table.rows) == 2
    row = table.rows[1]
    assert row[2] == pytest.approx(a_of(0.6) + b_of(0.6), rel=1e-12)
    assert row[3] == pytest.approx(0.05 * b_of(0.6), rel=1e-9)
    md = table.markdown()
    assert md.count("\n") == 4 and "Monte Carlo mean" in md and "[" in md
    path = table.write_csv(tmp_path / "t.csv")
    back = list(csv.reader(path.open()))
    assert back[0] == table.columns and len(back) == 3


def test_histogram_of_an_output_that_does_not_scatter(uniform_case):
    """Samples spread over a few ulps (an output the input does not reach at that time) still plot:
    all of them in one bin, instead of numpy's 'too many bins' error."""
    _, stats = uniform_case
    flat = stats.copy(deep=True)
    j = int(np.abs(flat["pdf_time"].values - 0.6).argmin())
    base = 5.4e5
    samples = base + base * 1e-15 * np.arange(flat.sizes["sample"]) % 7
    values = flat["samples"].values
    values[list(flat["output"].values).index("y"), j] = samples
    fig = histogram_pdf(flat, "y", 0.6)
    heights = fig.axes[0].patches[0].get_data().values
    assert len(heights) == 1 and heights[0] == flat.sizes["sample"]


def test_requested_times_are_moved_with_a_note(uniform_case):
    """Stored histogram times 0.2 and 0.6 on an output grid of 0.1 s: every moved time says so, and why."""
    from fmuq.report.summary import resolve_times
    _, stats = uniform_case
    times, notes = resolve_times(stats, [0.21, 0.6, 0.7, 5.0])
    assert times == pytest.approx([0.2, 0.6], abs=1e-12)
    assert notes[0] == "t = 0.21 s is not an output time: drew the nearest one, t = 0.2 s"
    assert notes[1].startswith("no samples stored at t = 0.7 s: drew the nearest stored time t = 0.6 s")
    assert notes[2] == "t = 5 s is outside the simulated span [0, 1] s" and len(notes) == 4
    assert resolve_times(stats, None)[1] == [] and len(resolve_times(stats, None)[0]) == 2


def test_moments_table_loo_bound_covers_the_closed_form_errors():
    """y = exp(c x), c = 1 + 5 t, x ~ U(0, 1), a 3-term chaos on 8 points (too low an order for large c):
    the table's '± LOO bound' (sqrt(LOO) x std) holds the errors of the surrogate's mean and std against
    E[e^(cx)] = (e^c - 1) / c and E[e^(2cx)] = (e^(2c) - 1) / (2c) at every time, and is not vacuous (under
    half the std); Monte Carlo has no fit, so no such column."""
    from fmuq.report import moments_table
    from fmuq.report.tables import LOO_BOUND_TITLE

    def exp_fn(p, t):
        return {"y": np.exp(p["x"][:, None] * (1 + 5 * t))}

    c = 1 + 5 * TIMES
    mean = (np.exp(c) - 1) / c
    std = np.sqrt((np.exp(2 * c) - 1) / (2 * c) - mean ** 2)
    dist = [make_distribution("uniform", lower=0.0, upper=1.0)]
    study = FakeStudy(["x"], dist, MethodSpec("collocation", {"terms": 3, "points": 8}), ["y"])
    _, _, stats = run(study, exp_fn)
    table = moments_table(stats, list(TIMES), ["y"])
    column = [k for k, name in enumerate(table.columns) if name.startswith(LOO_BOUND_TITLE)]
    assert len(column) == 1
    bound = np.array([row[column[0]] for row in table.rows])
    got_mean = np.array([row[table.columns.index("mean [N]")] for row in table.rows])
    got_std = np.array([row[table.columns.index("std [N]")] for row in table.rows])
    assert (bound > 0).all() and (bound < 0.5 * std).all(), bound / std
    assert (np.abs(got_mean - mean) <= bound).all() and (np.abs(got_std - std) <= bound).all()
    assert np.abs(got_std - std).max() > 1e-4 * std.max()   # a truncated fit: there is an error to bound
    mc = FakeStudy(["x"], dist, MethodSpec("montecarlo", {"runs": 200}), ["y"])
    _, _, mc_stats = run(mc, exp_fn)
    assert not any(name.startswith(LOO_BOUND_TITLE) for name in moments_table(mc_stats, [0.5], ["y"]).columns)


def test_sobol_table_loo_bound_covers_the_closed_form_indices():
    """y = exp(a x1) exp(b x2), a = 1 + 2 t, b = 0.5 + t, x ~ U(0, 1)^2. With g = E[e^(a x1)], h = E[e^(b x2)] and
    their second moments G, H: V = G H - (g h)^2, S1 x1 = (G - g^2) h^2 / V, S1 x2 = (H - h^2) g^2 / V,
    ST x1 = 1 - S1 x2, ST x2 = 1 - S1 x1. For an order-2 and an order-4 chaos and a sparse order-4 fit every
    index is within the table's '± LOO bound' of the truth at every time, and the truncated fits do have an
    error to bound; the bound is a worst case, not vacuous where the fit is good (order 4: under 0.05) and
    shrinking with the LOO error (order 4 under a third of order 2's)."""
    from fmuq.chaos.statistics import index_interval
    from fmuq.report.tables import LOO_BOUND_TITLE, sobol_table

    def moment(c, k):
        return (np.exp(k * c) - 1) / (k * c)

    def exp_fn(p, t):
        return {"y": np.exp(p["x1"][:, None] * (1 + 2 * t) + p["x2"][:, None] * (0.5 + t))}

    a, b = 1 + 2 * TIMES, 0.5 + TIMES
    g, G, h, H = moment(a, 1), moment(a, 2), moment(b, 1), moment(b, 2)
    V = G * H - (g * h) ** 2
    s1 = np.array([(G - g ** 2) * h ** 2 / V, (H - h ** 2) * g ** 2 / V])
    truth = np.concatenate([s1, 1 - s1[::-1]])          # S1 x1, S1 x2, ST x1, ST x2
    dist = [make_distribution("uniform", lower=0.0, upper=1.0)] * 2
    bounds = {}
    for name, options in (("order 2", {"order": 2}), ("order 4", {"order": 4}),
                          ("sparse", {"order": 4, "points": 24, "sparse": True})):
        study = FakeStudy(["x1", "x2"], dist, MethodSpec("collocation", options), ["y"])
        _, _, stats = run(study, exp_fn)
        table = sobol_table(stats, "y", list(TIMES))
        assert table.columns[-1] == LOO_BOUND_TITLE and "sqrt(S) - e" in table.caption
        got = np.array([row[1:5] for row in table.rows]).T
        bounds[name] = bound = np.array([row[5] for row in table.rows])
        error = np.abs(got - truth)
        assert (error <= bound).all(), (name, error.max(axis=0), bound)
        assert error.max() > 1e-4, name                    # truncated fits: there is an error to bound
        low, high = index_interval(got, stats["loo_error"].sel(output="y").values)
        assert (low <= truth).all() and (truth <= high).all()
    assert (bounds["order 4"] < 0.05).all() and (bounds["order 4"] < bounds["order 2"] / 3).all()


def test_moments_table_quantile_intervals_are_the_runs_order_statistics():
    """Monte Carlo, 200 runs (and the nominal one): each quantile column of the moments table comes with its 95 % interval, which is
    the sorted runs at the binomial ranks (computed here from scipy's binom and the stored results), holds
    the table's own estimate, and is explained in the caption of the output's section."""
    from scipy.stats import binom

    from fmuq.report.summary import output_section
    from fmuq.report.tables import QUANTILE_CI_NOTE, moments_table

    dist = [make_distribution("uniform", lower=0.0, upper=1.0)]
    study = FakeStudy(["x"], dist, MethodSpec("montecarlo", {"runs": 200, "seed": 4}), ["y"])
    _, results, stats = run(study, lambda p, t: {"y": p["x"][:, None] * (1 + t)})
    table = moments_table(stats, [0.5], ["y"])
    row = dict(zip(table.columns, table.rows[0]))
    i = int(np.argmin(np.abs(results["time"].values - 0.5)))
    ordered = np.sort(results["y"].values[:-1, i])                # every run but the nominal one (the last)
    n = ordered.size
    for level, name in ((0.025, "q 2.5 %"), (0.975, "q 97.5 %")):
        r, s = int(binom.ppf(0.025, n, level)), int(binom.ppf(0.975, n, level)) + 1
        assert row[f"{name} CI low [N]"] == ordered[r - 1] and row[f"{name} CI high [N]"] == ordered[s - 1]
        assert row[f"{name} CI low [N]"] <= row[f"{name} [N]"] <= row[f"{name} CI high [N]"]
    assert QUANTILE_CI_NOTE in output_section(stats, "y", [0.5]).items[0].caption


def test_too_few_runs_to_bound_a_quantile_is_a_warning():
    """Monte Carlo with 100 runs: no order statistic bounds the 2.5 % quantile from below (the chance that
    all n runs lie above it, 0.975^n, must be below 0.025: n > log 0.025 / log 0.975 = 145.7) nor the 97.5 %
    one from above, so their interval cells are empty and a [quantile_interval] warning names both sides
    and the 146 samples that would bound them; with 150 runs every interval is bounded and nothing is said."""
    from fmuq import findings
    from fmuq.methods.checks import quantile_interval_finding

    dist = [make_distribution("uniform", lower=0.0, upper=1.0)]
    fewest = int(np.floor(np.log(0.025) / np.log(0.975))) + 1
    for runs in (100, 150):
        study = FakeStudy(["x"], dist, MethodSpec("montecarlo", {"runs": runs, "seed": 4}), ["y"])
        stats = run(study, lambda p, t: {"y": p["x"][:, None] * (1 + t)})[2]
        n = stats.sizes["sample"]                                  # the runs but the nominal one
        assert n == runs
        found = [f for f in findings.load(stats.attrs) if f.check == "quantile_interval"]
        low = stats["quantiles_ci_low"].sel(output="y")
        high = stats["quantiles_ci_high"].sel(output="y")
        assert "quantile_interval" in findings.checks(stats.attrs)
        if n < fewest:
            (f,) = found
            assert f.value == n and f.limit == fewest == 146
            assert "2.5 % quantile from below" in f.message and "97.5 % quantile from above" in f.message
            assert "5 % quantile" not in f.message.replace("97.5 %", "").replace("2.5 %", "")
            assert np.isnan(low.sel(quantile=0.025)).all() and np.isnan(high.sel(quantile=0.975)).all()
            assert np.isfinite(low.sel(quantile=0.05)).all() and np.isfinite(high.sel(quantile=0.95)).all()
        else:
            assert not found and np.isfinite(low).all() and np.isfinite(high).all()
    # one sample, the 10 % quantile: bounded from below by n > log 0.025 / log 0.9 samples, from above by
    # n >= log 0.025 / log 0.1 (all n samples below it: 0.1^n <= 0.025)
    f = quantile_interval_finding([0.1], 1, "montecarlo")
    below, above = int(np.floor(np.log(0.025) / np.log(0.9))) + 1, int(np.ceil(np.log(0.025) / np.log(0.1)))
    assert f"from below (>= {below} samples would)" in f.message and f"from above (>= {above} samples" in f.message


def test_a_wide_sobol_bound_is_a_warning():
    """The same exp(a x1) exp(b x2) case: the order-2 fit's indices have a worst-case error above 0.1 at its
    later times while its LOO error stays below loo_warning there, so a [sobol_bound] warning says so, with
    the largest bound of the Sobol table and where it is; the order-4 fit's bound stays under 0.05 and has
    none. With one uncertain quantity (S = 1, no Sobol table) the check does not run."""
    from fmuq import findings
    from fmuq.report.tables import sobol_bound

    def exp_fn(p, t):
        return {"y": np.exp(p["x1"][:, None] * (1 + 2 * t) + p["x2"][:, None] * (0.5 + t))}

    dist = [make_distribution("uniform", lower=0.0, upper=1.0)] * 2
    _, _, coarse = run(FakeStudy(["x1", "x2"], dist, MethodSpec("collocation", {"order": 2}), ["y"]), exp_fn)
    _, _, fine = run(FakeStudy(["x1", "x2"], dist, MethodSpec("collocation", {"order": 4}), ["y"]), exp_fn)
    (found,) = [f for f in findings.load(coarse.attrs) if f.check == "sobol_bound"]
    bound = sobol_bound(coarse, "y")
    assert found.value == pytest.approx(bound.max()) and found.time == pytest.approx(TIMES[bound.argmax()])
    assert found.extra["times_exceeding"] == int((bound > 0.1).sum()) > 0
    assert (coarse["loo_error"].values[..., bound > 0.1] < 0.01).any()   # no [loo] warning covers those times
    assert not [f for f in findings.load(fine.attrs) if f.check == "sobol_bound"]
    assert "sobol_bound" in findings.checks(fine.attrs)
    one = run(FakeStudy(["x1"], dist[:1], MethodSpec("collocation", {"order": 2}), ["y"]),
              lambda p, t: {"y": np.exp(p["x1"][:, None] * (1 + 2 * t))})[2]
    assert "sobol_bound" not in findings.checks(one.attrs)
