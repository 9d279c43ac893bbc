"""Morris screening (fmuq.screening, method "morris"): exact elementary effects of linear functions, inert
inputs found among twenty, the verdict in the statistics and the summary's findings."""


import numpy as np
import pytest
import xarray as xr

from fmuq.distributions import make_distribution
from fmuq.screening import elementary_effects, morris_design, morris_indices, screening_verdict


def test_elementary_effects_of_a_linear_function_are_slope_times_range():
    dists = [make_distribution("uniform", lower=0, upper=2), make_distribution("uniform", lower=-1, upper=3),
             make_distribution("normal", mean=1, std=0.5)]
    md = morris_design([d.germ for d in dists], trajectories=6, levels=4, seed=3)
    assert md.xi.shape == (6 * 4, 3) and np.all((md.unit > 0) & (md.unit < 1))
    x = np.column_stack([d.to_physical(md.xi[:, k]) for k, d in enumerate(dists)])
    y = 3.0 * x[:, 0] - 0.5 * x[:, 1]
    ind = morris_indices(md, y)
    assert np.allclose(ind.mu[:2], [3.0 * 2, -0.5 * 4]) and np.allclose(ind.sigma[:2], 0, atol=1e-12)
    assert np.allclose(ind.mu_star[2], 0.0)
    # one move per input per trajectory, each of +-1/2 in probability
    assert all(sorted(row) == [0, 1, 2] for row in md.moved) and np.allclose(np.abs(md.delta), 0.5)


def test_twenty_inputs_inert_ones_found_and_interactions_flagged():
    d = 20
    dists = [make_distribution("uniform", lower=-1, upper=1) for _ in range(d)]
    md = morris_design([g.germ for g in dists], trajectories=12, seed=1)
    x = np.column_stack([g.to_physical(md.xi[:, k]) for k, g in enumerate(dists)])
    t = np.linspace(0, 1, 5)
    y = (x[:, 0] * x[:, 1])[:, None] * t + (np.sin(x[:, 2]) + 0.002 * x[:, 3])[:, None]   # x4 nearly inert
    ind = morris_indices(md, y)
    names = [f"x{k + 1}" for k in range(d)]
    verdict = screening_verdict(ind.mu_star, names, threshold=0.05)
    assert verdict.influential == ["x1", "x2", "x3"]
    assert set(verdict.inert) == set(names[3:]) and np.allclose(verdict.score[4:], 0.0)
    assert np.all(ind.sigma[:2, -1] > 0.1) and np.allclose(ind.sigma[2], ind.sigma[2, 0])   # x3 additive
    ee = elementary_effects(md, y)
    assert ee.shape == (12, d, 5)


def _study(options):
    from test_methods import FakeStudy, MethodSpec  # the methods' view of a Study, shared by the tests

    names = ["mass", "length", "paint", "sticker"]
    dists = [make_distribution("normal", mean=10, std=1), make_distribution("uniform", lower=1, upper=2),
             make_distribution("uniform", lower=0, upper=1), make_distribution("lognormal", mu=0, sigma=0.1)]
    return FakeStudy(names, dists, MethodSpec("morris", options), ["force"])


def test_morris_method_reports_its_verdict():
    from fmuq.findings import load
    from fmuq.methods import get_method
    method = get_method("morris")
    study = _study({"trajectories": 8, "samples": 100})
    plan = method.design(study)
    assert plan.runs == 8 * 5 + 1 and plan.info["nominal_run"] == 40
    x = np.column_stack([d.to_physical(plan.germ[:, k]) for k, d in enumerate(study.dists)])
    times = np.linspace(0, 1, 4)
    force = (9.81 * x[:, 0] * x[:, 1])[:, None] * (1 + times) + 1e-6 * x[:, 2:3]
    coords = {"run": np.arange(plan.runs), "time": times}
    coords.update({f"xi_{n}": ("run", plan.germ[:, k]) for k, n in enumerate(study.names)})
    results = xr.Dataset({"force": (("run", "time"), force, {"units": "N"})}, coords=coords)
    results["status"] = ("run", np.array(["ok"] * plan.runs))
    results.attrs.update(plan.info)
    stats = method.analyze(results, study)
    assert stats.attrs["screening_inert"] == "paint, sticker"
    assert stats.attrs["screening_influential"] == "mass, length"
    assert stats["morris_mu_star"].dims == ("output", "variable", "time")
    # mu of the mass: d force / d mass * (probability units -> a jump between the 1/8 and 5/8 quantiles)
    found = [f for f in load(stats.attrs) if f.check == "screening"]
    assert len(found) == 1 and "inert paint, sticker" in found[0].message
    assert "sticker" in stats.attrs["warnings"]
    with pytest.raises(ValueError, match="levels"):
        method.design(_study({"levels": 3}))
