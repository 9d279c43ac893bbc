"""Design loads against a closed form: y(t) = a(t) + b(t) x with x ~ N(1, 0.1) is normal, so
P(y > L) = 1 - Phi((L - mean)/std) and the value exceeded with probability p is mean + std z_(1-p)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from fmuq.distributions import make_distribution
from fmuq.report.design_loads import DesignLoadSpec, design_loads, exceedance_table, limit_table
from test_methods import TIMES, FakeStudy, MethodSpec, run

MU, SIGMA, LIMIT = 1.0, 0.1, 4.6
PROBS = [1e-2, 1e-3]
SPEC = DesignLoadSpec({"y": LIMIT}, PROBS)


def fn(p, t):
    return {"y": (1 + t) + (2 + np.sin(3 * t)) * p["x"][:, None]}


def truth():
    mean = (1 + TIMES) + (2 + np.sin(3 * TIMES)) * MU
    std = (2 + np.sin(3 * TIMES)) * SIGMA
    p = norm.sf((LIMIT - mean) / std)
    q = np.array([mean + std * norm.isf(pr) for pr in PROBS])
    return p, q, std


def case(name, **options):
    study = FakeStudy(["x"], [make_distribution("normal", mean=MU, std=SIGMA)],
                      MethodSpec(name, {"samples": 200, **options}), ["y"])
    _, results, stats = run(study, fn)
    return study, results, stats


def test_montecarlo_matches_closed_form_to_its_precision():
    _, results, stats = case("montecarlo", runs=20000, seed=5)
    loads, warnings = design_loads(results, stats, SPEC)
    p, q, std = truth()
    n = loads.attrs["n_samples"]
    assert n == 20000 and warnings == []
    got = loads["p_exceed"].sel(limit_output="y").values
    se = np.sqrt(p * (1 - p) / n)
    assert np.all(np.abs(got - p) <= 4 * se + 1e-12)
    lo, hi = loads["p_exceed_low"].values[0], loads["p_exceed_high"].values[0]
    assert np.mean((lo <= p) & (p <= hi)) >= 0.8 and np.all(lo <= got) and np.all(got <= hi)
    for b, pr in enumerate(PROBS):
        value = loads["exceeded_value"].sel(output="y").values[b]
        # the sample quantile's standard error: sqrt(p (1 - p) / n) / density at the quantile
        qse = np.sqrt(pr * (1 - pr) / n) / (norm.pdf(norm.isf(pr)) / std)
        assert np.all(np.abs(value - q[b]) <= 4 * qse)
        qlo, qhi = loads["exceeded_value_low"].values[0, b], loads["exceeded_value_high"].values[0, b]
        assert np.all(qlo <= value) and np.all(value <= qhi)


def test_montecarlo_with_few_runs_says_it_cannot_resolve_the_tail():
    _, results, stats = case("montecarlo", runs=2000, seed=1)     # n p = 20 for 1e-2, 2 for 1e-3
    loads, warnings = design_loads(results, stats, SPEC)
    assert any("cannot resolve exceedance probability 0.001" in w for w in warnings)
    assert np.isnan(loads["exceeded_value_high"].values[0, 1]).all()     # open interval, not a made-up bound
    assert not any("probability 0.01 " in w for w in warnings)


def test_pce_surrogate_matches_closed_form_to_1e_3():
    study, results, stats = case("collocation", order=2, points=9)
    loads, warnings = design_loads(results, stats, SPEC, study.germs)
    p, q, _ = truth()
    assert warnings == [] and loads.attrs["n_samples"] >= 100 / min(PROBS)
    got = loads["p_exceed"].values[0]
    resolved = p >= 1e-2
    assert resolved.sum() >= 5
    np.testing.assert_allclose(got[resolved], p[resolved], rtol=1e-3)
    np.testing.assert_allclose(loads["exceeded_value"].values[0], q, rtol=1e-3)
    # the fit is exact: the LOO band is (numerically) the answer itself
    np.testing.assert_allclose(loads["p_exceed_high"].values[0][resolved], got[resolved], rtol=1e-3)


def test_linear_normal_law_is_the_closed_form():
    _, results, stats = case("linear")
    loads, _ = design_loads(results, stats, SPEC)
    p, q, _ = truth()
    np.testing.assert_allclose(loads["p_exceed"].values[0], p, rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(loads["exceeded_value"].values[0], q, rtol=1e-12)


def test_tables_report_the_worst_time():
    _, results, stats = case("linear")
    loads, _ = design_loads(results, stats, SPEC)
    p, q, _ = truth()
    row = limit_table(loads).rows[0]
    assert row[0] == "y" and row[1] == "4.6 N" and row[2] == pytest.approx(p.max(), rel=1e-9)
    assert row[3] == pytest.approx(TIMES[p.argmax()])
    rows = exceedance_table(loads).rows
    assert [r[1] for r in rows] == PROBS
    assert rows[1][2] == pytest.approx(q[1].max(), rel=1e-12) and rows[1][3] == "N"


def test_unreliable_surrogate_is_flagged():
    """A strongly curved output fitted by a straight line: the LOO band is wide, the answer flagged."""
    study = FakeStudy(["x"], [make_distribution("normal", mean=0.0, std=1.0)],
                      MethodSpec("collocation", {"order": 1, "points": 12, "samples": 200}), ["y"])
    _, results, stats = run(study, lambda p, t: {"y": np.exp(2 * p["x"])[:, None] * (1 + 0 * t)})
    loads, warnings = design_loads(results, stats, DesignLoadSpec({"y": 20.0}, [1e-3]), study.germs)
    assert any("P(y > limit) from the PCE is unreliable" in w for w in warnings)
    assert any("exceeded with probability 0.001 from the PCE is unreliable" in w for w in warnings)


def test_unknown_output_is_named():
    _, results, stats = case("linear")
    loads, warnings = design_loads(results, stats, DesignLoadSpec({"FBx": 1.0}, []))
    assert loads is None and "FBx" in warnings[0] and "['y']" in warnings[0]


# ---------------------------------------------------------------- [report] in a study, end to end

STUDY = '''
[model]
fmu = "Mass_Damper.fmu"
stop = 0.5
output_interval = 0.01

[uncertain.stiffness]
variable = "spring.c"
distribution = "uniform"
lower = 80.0
upper = 120.0

[outputs]
variables = ["y"]

[method]
name = "montecarlo"
runs = 60
seed = 3

[execution]
executor = "serial"
'''


@pytest.fixture()
def md_study(tmp_path, mass_damper_fmu):
    import shutil
    shutil.copy(mass_damper_fmu, tmp_path / "Mass_Damper.fmu")
    return tmp_path


@pytest.mark.parametrize("report, message", [
    ("limits = { Y = 1.0 }", ["[report] limits 'Y'", "not an output of this study", "did you mean 'y'?"]),
    ("exceedance = [1e-3, 1.5]", ["[report] exceedance[1]", "probability in (0, 1)", "1.5"]),
    ("exceedence = [1e-3]", ["[report]", "unknown key 'exceedence'", "did you mean 'exceedance'?"]),
    ("limits = { y = \"big\" }", ["[report] limits 'y'", "finite number"]),
])
def test_report_table_is_validated_at_load(md_study, report, message):
    from fmuq.study import StudyError, load_study
    path = md_study / "bad.toml"
    path.write_text(STUDY + f"\n[report]\n{report}\n")
    with pytest.raises(StudyError) as info:
        load_study(path)
    text = str(info.value)
    assert "\n" not in text and str(path) in text and all(m in text for m in message), text


def test_report_design_loads_end_to_end(md_study, capsys):
    """`fmuq run` with [report]: the report's P(y > limit) is the count in results.nc; editing [report]
    changes no digest, and `fmuq report` answers the new question without running anything again."""
    import xarray as xr
    from fmuq.cli import main
    from fmuq.study import load_study
    path = md_study / "loads.toml"
    path.write_text(STUDY + "\n[report]\nlimits = { y = 0.0 }\nexceedance = [0.1]\n")
    digest = load_study(path).digest
    assert main(["run", str(path)]) == 0
    _, err = capsys.readouterr()
    assert "design loads" in err and "drawing" in err
    folder = md_study / "results" / "loads"
    results = xr.load_dataset(folder / "results.nc")
    y = results["y"].values[:-1]                                     # the last run is the nominal one
    p = (y > 0.0).mean(axis=0)
    html = (folder / "report.html").read_text()
    assert "Design loads" in html and "design_loads_y.png" in " ".join(p.name for p in (folder / "figures").iterdir())
    md = (folder / "summary.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| y | 0 |"))
    assert float(row.split("|")[3]) == pytest.approx(p.max(), rel=1e-6)
    path.write_text(STUDY + "\n[report]\nlimits = { y = 0.01 }\n")
    assert load_study(path).digest == digest
    assert main(["report", str(folder), "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert "drawing" not in err and "design loads" not in err and "summary.md" in out     # --quiet: no status
    md = (folder / "summary.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| y | 0.01 |"))
    assert float(row.split("|")[3]) == pytest.approx((y > 0.01).mean(axis=0).max(), rel=1e-6)
    assert "exceeded with the given probabilities" not in md


def test_pce_where_the_output_does_not_scatter_is_the_mean():
    """Before t = 0.5 the output is the constant 5 (no coefficient beyond the mean): P is 0 or 1 there, the
    exceeded value is 5; after it the closed form holds as before."""
    study = FakeStudy(["x"], [make_distribution("normal", mean=MU, std=SIGMA)],
                      MethodSpec("collocation", {"order": 1, "points": 6, "samples": 200}), ["y"])
    quiet = TIMES < 0.5

    def fn2(p, t):
        return {"y": np.where(quiet, 5.0, fn(p, t)["y"])}

    _, results, stats = run(study, fn2)
    loads, warnings = design_loads(results, stats, SPEC, study.germs)
    p, q, _ = truth()
    assert warnings == []
    np.testing.assert_array_equal(loads["p_exceed"].values[0][quiet], 1.0)          # 5 > 4.6
    np.testing.assert_allclose(loads["exceeded_value"].values[0][:, quiet], 5.0, rtol=1e-12)
    live = ~quiet & (p >= 1e-2)
    np.testing.assert_allclose(loads["p_exceed"].values[0][live], p[live], rtol=1e-3)
    np.testing.assert_allclose(loads["exceeded_value"].values[0][:, ~quiet], q[:, ~quiet], rtol=1e-3)
