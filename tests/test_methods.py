"""UQ methods on analytic functions with known moments: results datasets built by hand (ARCHITECTURE.md)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest
import xarray as xr
from scipy import stats as st

from fmuq.distributions import make_distribution
from fmuq.methods import METHOD_OPTIONS, MethodError, analyze_results, get_method

TIMES = np.linspace(0.0, 1.0, 11)


@dataclass
class Uncertain:
    name: str


@dataclass
class MethodSpec:
    name: str
    options: dict = field(default_factory=dict)


@dataclass
class FakeStudy:
    """The attributes of fmuq.study.Study that the methods read."""
    names: list[str]
    dists: list
    method: MethodSpec
    outputs: list[str]
    digest: str = "test"

    @property
    def germ_names(self):
        return list(self.names)

    @property
    def germs(self):
        return [d.germ for d in self.dists]

    @property
    def distributions(self):
        return list(self.dists)

    @property
    def uncertain(self):
        return [Uncertain(n) for n in self.names]


def make_results(study: FakeStudy, plan, fn, fail: tuple[int, ...] = ()) -> xr.Dataset:
    """Evaluate fn(physical values dict, t) -> {output: (runs, time)} at the plan's nodes."""
    xi = plan.germ
    phys = {n: d.to_physical(xi[:, k]) for k, (n, d) in enumerate(zip(study.names, study.dists))}
    out = fn(phys, TIMES)
    status = np.array(["ok"] * len(xi), dtype=object)
    data = {}
    for name, v in out.items():
        v = np.array(v, float)
        v[list(fail)] = np.nan
        data[name] = (("run", "time"), v, {"units": "N"})
    status[list(fail)] = "failed"
    coords = {"run": np.arange(len(xi)), "time": TIMES}
    for k, n in enumerate(study.names):
        coords[f"xi_{n}"] = ("run", xi[:, k])
        coords[n] = ("run", phys[n])
    ds = xr.Dataset(data, coords=coords)
    ds["status"] = ("run", status.astype(str))
    ds.attrs.update({k: v for k, v in plan.info.items()})
    return ds


def linear_fn(phys, t):
    """y = a(t) + b(t) x with a = 1 + t, b = 2 + sin(3 t); z = x^2."""
    x = phys["x"][:, None]
    return {"y": (1 + t) + (2 + np.sin(3 * t)) * x, "z": np.broadcast_to(x ** 2, (len(x), len(t)))}


def run(study, fn=linear_fn, fail=()):
    method = get_method(study.method.name)
    plan = method.design(study)
    results = make_results(study, plan, fn, fail)
    return plan, results, method.analyze(results, study)


def test_get_method_lists_valid_names():
    with pytest.raises(MethodError, match="collocation, linear, montecarlo"):
        get_method("kriging")
    assert set(METHOD_OPTIONS) == {"collocation", "montecarlo", "linear", "morris"}
    assert METHOD_OPTIONS["collocation"]["rule"] == "hammersley"
    assert METHOD_OPTIONS["collocation"]["samples"] == 4000


def test_unknown_option_is_refused():
    study = FakeStudy(["x"], [make_distribution("uniform", lower=0, upper=1)], MethodSpec("collocation", {"term": 5}),
                      ["y"])
    with pytest.raises(MethodError, match="unknown option.*term"):
        get_method("collocation").design(study)


@pytest.mark.parametrize("dist", [
    make_distribution("uniform", lower=0.9, upper=1.1),
    make_distribution("normal", mean=1.0, std=0.05),
    make_distribution("beta", alpha=2, beta=2, lower=0.9, upper=1.1),
])
def test_collocation_reference_setup_exact_for_linear_response(dist):
    """The reference's 5 terms on 15 Hammersley nodes: moments of a + b x exact, quantiles from 4000 samples."""
    study = FakeStudy(["x"], [dist], MethodSpec("collocation", {"terms": 5, "points": 15, "pdf_times": [0.1, 0.6]}),
                      ["y", "z"])
    plan, results, s = run(study)
    assert plan.germ.shape == (16, 1) and plan.info["nominal_run"] == 15
    a, b = 1 + TIMES, 2 + np.sin(3 * TIMES)
    mu, sd = dist.mean, dist.std
    np.testing.assert_allclose(s["mean"].sel(output="y"), a + b * mu, rtol=1e-10)
    np.testing.assert_allclose(s["std"].sel(output="y"), b * sd, rtol=1e-8)
    # z = x^2 is in the basis too: E x^2 = mu^2 + sd^2
    np.testing.assert_allclose(s["mean"].sel(output="z"), mu ** 2 + sd ** 2, rtol=1e-10)
    assert float(s["loo_error"].sel(output="y").max()) < 1e-12
    np.testing.assert_allclose(s["nominal"].sel(output="y"), a + b * mu, rtol=1e-12)
    assert s.sizes["sample"] == 4000
    np.testing.assert_allclose(s["pdf_time"], [0.1, 0.6])
    # median of the 4000 surrogate samples ~ a + b * median(x)
    med = s["quantiles"].sel(output="y", quantile=0.5)
    np.testing.assert_allclose(med, a + b * dist.ppf(0.5), atol=0.05 * float((b * sd).max()))
    # the PDF and every column of the temporal density integrate to ~1
    grid = s["pdf_grid"].sel(output="y").values
    area = np.trapezoid(s["pdf"].sel(output="y").values, grid, axis=-1)
    np.testing.assert_allclose(area, 1.0, atol=0.03)
    dg = s["density_grid"].sel(output="y").values
    cols = s["density"].sel(output="y").values.sum(axis=-1) * (dg[1] - dg[0])
    np.testing.assert_allclose(cols, 1.0, atol=1e-9)
    assert s.attrs["method"] == "collocation" and s.attrs["n_ok"] == 15


def test_collocation_sobol_grouped_and_additive():
    """y = x1 + 2 x2 + 3 x3 (normal, unit std) -> S_i = i^2 / 14 first = total; x1 x2 adds an interaction."""
    dists = [make_distribution("normal", mean=0.0, std=1.0) for _ in range(3)]
    study = FakeStudy(["x1", "x2", "x3"], dists, MethodSpec("collocation", {"order": 2}), ["y", "w"])

    def fn(p, t):
        y = p["x1"] + 2 * p["x2"] + 3 * p["x3"]
        w = p["x1"] + p["x2"] + p["x1"] * p["x2"]
        return {"y": np.repeat(y[:, None], len(t), 1), "w": np.repeat(w[:, None], len(t), 1)}

    plan, results, s = run(study, fn)
    assert plan.info["points"] == 30 and s.sizes["term"] == 10
    np.testing.assert_allclose(s["sobol_first"].sel(output="y").isel(time=0), [1 / 14, 4 / 14, 9 / 14], atol=1e-10)
    np.testing.assert_allclose(s["sobol_total"].sel(output="y").isel(time=0), [1 / 14, 4 / 14, 9 / 14], atol=1e-10)
    # w: var = 1 + 1 + 1; first 1/3 each for x1, x2; total 2/3; x3 zero
    np.testing.assert_allclose(s["sobol_first"].sel(output="w").isel(time=0), [1 / 3, 1 / 3, 0], atol=1e-10)
    np.testing.assert_allclose(s["sobol_total"].sel(output="w").isel(time=0), [2 / 3, 2 / 3, 0], atol=1e-10)
    assert list(s["variable"].values) == ["x1", "x2", "x3"]
    assert s["multi_index"].shape == (10, 3)


def test_collocation_gauss_rule_size():
    dists = [make_distribution("uniform", lower=-1, upper=1)] * 2
    study = FakeStudy(["x1", "x2"], dists, MethodSpec("collocation", {"order": 3, "rule": "gauss", "basis": "tensor",
                                                                      "nominal": False}), ["y"])
    plan = get_method("collocation").design(study)
    assert plan.germ.shape == (16, 2) and plan.info["nominal_run"] == -1


def test_collocation_refits_on_survivors_and_refuses_too_few():
    study = FakeStudy(["x"], [make_distribution("uniform", lower=0, upper=1)],
                      MethodSpec("collocation", {"terms": 5, "points": 15}), ["y"])
    plan, results, s = run(study, fail=(0, 3, 7))
    assert s.attrs["n_ok"] == 12
    assert "refit on 12 of 15 nodes; failed runs [0, 3, 7]" in s.attrs["warnings"]
    np.testing.assert_allclose(s["mean"].sel(output="y"), 1 + TIMES + (2 + np.sin(3 * TIMES)) * 0.5, rtol=1e-10)
    with pytest.raises(MethodError, match="only 4 of 15 runs succeeded; 5 terms need at least 5"):
        run(study, fail=tuple(range(11)))


def test_montecarlo_confidence_intervals():
    """Normal x: the 95 % CIs hold the true mean and std; SE(s) ~ s / sqrt(2 n) for a normal output."""
    dist = make_distribution("normal", mean=1.0, std=0.1)
    for sampling in ("random", "sobol", "halton", "lhs"):
        study = FakeStudy(["x"], [dist], MethodSpec("montecarlo", {"runs": 2000, "sampling": sampling, "seed": 3}),
                          ["y"])
        plan, results, s = run(study)
        assert plan.germ.shape == (2001, 1)
        a, b = 1 + TIMES, 2 + np.sin(3 * TIMES)
        y = s.sel(output="y")
        assert np.all((y["mean_ci_low"] <= a + b) & (a + b <= y["mean_ci_high"])), sampling
        assert np.all((y["std_ci_low"] <= 0.1 * b) & (0.1 * b <= y["std_ci_high"])), sampling
        half = (y["std_ci_high"] - y["std_ci_low"]) / 2 / 1.96
        np.testing.assert_allclose(half, y["std"] / np.sqrt(2 * 2000), rtol=0.15)
        np.testing.assert_allclose(y["nominal"], a + b, rtol=1e-12)
        assert s.sizes["sample"] == 2000
    # same seed, same nodes
    again = get_method("montecarlo").design(study)
    np.testing.assert_array_equal(again.germ, plan.germ)


def test_linear_fosm_and_quadratic_correction():
    """z = x^2, x ~ N(mu, s): FOSM mean mu^2, std 2 mu s (exact central differences); 2nd order mean mu^2 + s^2."""
    mu, sd = 2.0, 0.3
    dists = [make_distribution("normal", mean=mu, std=sd), make_distribution("uniform", lower=-1, upper=1)]
    for second in (False, True):
        study = FakeStudy(["x", "u"], dists, MethodSpec("linear", {"second_order": second}), ["y", "z"])

        def fn(p, t):
            x, u = p["x"][:, None], p["u"][:, None]
            return {"y": (1 + t) + 3 * x - 4 * u + 0 * t, "z": x ** 2 + 0 * t}

        plan, results, s = run(study, fn)
        assert plan.germ.shape == (5, 2)
        z = s.sel(output="z")
        np.testing.assert_allclose(z["mean"], mu ** 2 + (sd ** 2 if second else 0), rtol=1e-12)
        np.testing.assert_allclose(z["std"], 2 * mu * sd, rtol=1e-12)
        y = s.sel(output="y")
        var_y = 9 * sd ** 2 + 16 / 3
        np.testing.assert_allclose(y["std"], np.sqrt(var_y), rtol=1e-12)
        np.testing.assert_allclose(y["sobol_first"].isel(time=0), [9 * sd ** 2 / var_y, 16 / 3 / var_y], rtol=1e-12)
        np.testing.assert_allclose(y["quantiles"].sel(quantile=0.975).isel(time=0),
                                   y["mean"].isel(time=0) + st.norm.ppf(0.975) * np.sqrt(var_y), rtol=1e-3)
    with pytest.raises(MethodError, match="leaves the support"):
        get_method("linear").design(FakeStudy(["u"], [dists[1]], MethodSpec("linear", {"step": 2.0}), ["y"]))


def test_one_layout_for_all_methods(tmp_path):
    dist = make_distribution("uniform", lower=0.9, upper=1.1)
    layouts = {}
    for name, opts in (("collocation", {"terms": 5}), ("montecarlo", {"runs": 200}), ("linear", {})):
        study = FakeStudy(["x"], [dist], MethodSpec(name, {**opts, "pdf_times": [0.5], "samples": 500}), ["y"])
        _, results, s = run(study)
        path = tmp_path / f"{name}.nc"
        s.to_netcdf(path)
        back = xr.load_dataset(path)
        xr.testing.assert_allclose(back[["mean", "std", "density"]], s[["mean", "std", "density"]])
        layouts[name] = set(s.data_vars) - {"coefficients", "multi_index"}
        np.testing.assert_allclose(s["mean"].sel(output="y"), 1 + TIMES + 2 + np.sin(3 * TIMES), rtol=1.5e-2)
        again = analyze_results(results, study, pdf_times=[0.2, 0.8])
        np.testing.assert_allclose(again["pdf_time"], [0.2, 0.8])
    assert layouts["collocation"] == layouts["montecarlo"] == layouts["linear"]


def test_linear_with_no_uncertain_quantity_is_one_deterministic_run():
    study = FakeStudy([], [], MethodSpec("linear"), ["y"])
    plan = get_method("linear").design(study)
    assert plan.germ.shape == (1, 0)
    ds = xr.Dataset({"y": (("run", "time"), (1 + TIMES)[None, :])}, coords={"run": [0], "time": TIMES})
    ds["status"] = ("run", np.array(["ok"]))
    ds.attrs.update(plan.info)
    s = get_method("linear").analyze(ds, study)
    np.testing.assert_allclose(s["mean"].sel(output="y"), 1 + TIMES)
    assert float(abs(s["std"]).max()) == 0.0 and s.sizes["variable"] == 0


@dataclass
class KLUncertain:
    name: str
    germ_names: list


def test_sobol_groups_the_modes_of_one_input():
    """Two germs 'push_1', 'push_2' of one stochastic input form one Sobol group next to 'mass'."""
    dists = [make_distribution("normal", mean=0.0, std=1.0) for _ in range(3)]
    study = FakeStudy(["push_1", "push_2", "mass"], dists, MethodSpec("collocation", {"order": 1, "samples": 200}),
                      ["y"])
    study.__class__ = type("GroupedStudy", (FakeStudy,), {
        "uncertain": property(lambda self: [KLUncertain("push", ["push_1", "push_2"]), KLUncertain("mass", ["mass"])])})
    _, _, s = run(study, lambda p, t: {"y": (p["push_1"] + p["push_2"] + 2 * p["mass"])[:, None] + 0 * t})
    assert list(s["variable"].values) == ["push", "mass"]
    np.testing.assert_allclose(s["sobol_first"].sel(output="y").isel(time=0), [2 / 6, 4 / 6], atol=1e-10)
